"""`bagger export BAG --out D.npz`: the arbiter's queries (D) as a NumPy archive.

The real loop (release arbiter recording to a bag, bagger novice, the Reacher expert and sim;
isolated.sh) runs 2 episodes; the export must load with numpy and hold one row per query the
arbiter acknowledged (its Decisions with query set, as the listener saw them), each row the
expert command the expert published for that (episode, step). Then `bagger train` and the
export agree on the count, and a directory without queries is a one-line error.

Run: PYTHONPATH=$PWD/sim_bridge launch_scripts/isolated.sh .venv/bin/python -m pytest -q tests/python/test_export.py
"""

from __future__ import annotations

import re
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from loop_harness import BAGGER


def export(bag: Path, out: Path) -> subprocess.CompletedProcess:
    return subprocess.run([str(BAGGER), "export", str(bag), "--out", str(out)], capture_output=True, text=True)


def test_export_without_queries_is_a_one_line_error(tmp_path: Path) -> None:
    if not BAGGER.is_file():
        pytest.skip(f"{BAGGER} missing")
    (tmp_path / "empty").mkdir()
    r = export(tmp_path / "empty", tmp_path / "D.npz")
    assert r.returncode == 1, r
    assert r.stderr.startswith("error: ") and "no queries" in r.stderr and r.stderr.count("\n") == 1, r.stderr
    assert not (tmp_path / "D.npz").exists()
    r = export(tmp_path / "missing", tmp_path / "D.npz")
    assert r.returncode == 1 and r.stderr.startswith("error: "), r


def test_export_of_a_recorded_bag_loads_with_numpy(tmp_path: Path, isolated_dds) -> None:
    from bagger_msgs.msg import Command
    from loop_harness import Listener, arbiter_available, logs, run_sim, start_loop, stop
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    record = tmp_path / "record"
    expert: dict[tuple[int, int], list[float]] = {}
    lock = threading.Lock()

    def on_expert(m: Command) -> None:
        with lock:
            expert[(m.episode, m.step)] = list(m.data)

    why = arbiter_available()
    if why:
        pytest.skip(why)
    # A loose tau (as test_expert_on_demand): the novice acts in part of episode 1, so the
    # queries are fewer than the steps.
    procs = start_loop(tmp_path, "/export", "--record-dir", record, params=("tau:=1.0",))
    listener = Listener("/export")
    try:
        deep = QoSProfile(depth=100_000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
        listener.node.create_subscription(Command, "expert/command", on_expert, deep)
        rc, _ = run_sim(tmp_path, "/export", 2, subscribers=4)
        assert rc == 0, logs(tmp_path)
        time.sleep(1.0)
        with listener._lock:
            queried = sorted((d.episode, d.step) for d in listener.decisions if d.query)
            steps = len(listener.decisions)
    finally:
        listener.close()
        for p in procs:
            stop(p)
    assert 0 < len(queried) < steps, (len(queried), steps)
    out = tmp_path / "D.npz"
    r = export(record, out)
    assert r.returncode == 0, r.stderr
    m = re.search(r"exported (\d+) queries \(obs_dim 10, act_dim 2, episodes (\d+)\)", r.stdout)
    assert m, r.stdout
    with np.load(out) as z:
        assert sorted(z.files) == ["episode", "expert_actions", "model_version", "mu", "sigma", "states", "step"]
        states, actions = z["states"], z["expert_actions"]
        episode, step = z["episode"], z["step"]
        assert states.dtype == np.float64 and states.shape == (len(queried), 10), states.shape
        assert actions.shape == (len(queried), 2)
        assert episode.dtype == np.uint32 and z["model_version"].dtype == np.uint64
        assert np.all(np.isfinite(states)) and np.all(np.isfinite(z["mu"]) | np.isnan(z["mu"]))
        rows = list(zip(episode.tolist(), step.tolist(), strict=True))
    assert int(m.group(1)) == len(queried) and int(m.group(2)) == len(set(e for e, _ in queried))
    assert sorted(rows) == queried, "one row per acknowledged query, no duplicates"
    with lock:
        for i, key in enumerate(rows):
            assert np.array_equal(actions[i], np.array(expert[key])), (key, actions[i], expert[key])
    # `bagger train` reads the same bag through the same reader: the same count.
    t = subprocess.run([str(BAGGER), "train", str(record), "--out", str(tmp_path / "m.safetensors")],
                       capture_output=True, text=True)
    assert t.returncode == 0, t.stderr
    print(f"[export] {len(queried)} queries of {steps} steps (2 episodes) exported; "
          f"train: {t.stdout.strip().splitlines()[0]}")
    assert re.search(rf"\b{len(queried)} (queries|samples)\b", t.stdout + t.stderr), t.stdout + t.stderr
