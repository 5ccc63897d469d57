"""End to end: two Pusher episodes (7-DoF arm, 100 steps each) in lockstep through the real nodes.

sim_bridge sim + sim_bridge expert (the Jacobian controller) + `bagger novice` + `bagger arbiter`
(release binary) with config/pusher.yaml (obs_dim 23, act_dim 7, torques in [-2, 2]), in one
namespace, with this test listening on `command` and `decision`. Checks: every step got exactly
one command and one decision; the first episode queries the expert (no model yet) and the model
version rises after each episode and gates the next; the safety columns are in metrics.csv and
`unsafe` is 1 exactly when an event was counted. Run inside launch_scripts/isolated.sh.
"""

from __future__ import annotations

import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from conftest import ROOT
from loop_harness import (
    BAGGER,
    Listener,
    arbiter_available,
    expert_matched,
    logs,
    spawn,
    stop,
)
from sim_bridge.metrics import read_metrics

EPISODES = 2
SEED = 1000
STEPS = 100
NS = "/e2e_pusher"
PARAMS = ROOT / "config" / "pusher.yaml"


def _ros_args(*params: str) -> list[str]:
    out = ["--ros-args", "-r", f"__ns:={NS}", "--params-file", str(PARAMS)]
    for p in params:
        out += ["-p", p]
    return out


def _start(tmp: Path) -> list[subprocess.Popen]:
    """One start, no restarts: the arbiter rebuilds its DDS side itself when the expert does not
    match in time (docs/BENCHMARKS.md, Startup)."""
    record = tmp / "record"
    record.mkdir()
    procs = [
        spawn([BAGGER, "arbiter", "--record-dir", record,
               *_ros_args("mode:=lockstep", "seed:=0")], tmp / "arbiter.log"),
        spawn([BAGGER, "novice", *_ros_args()], tmp / "novice.log"),
        spawn([sys.executable, "-m", "sim_bridge", "expert", "--task", "pusher",
               "--ros-args", "-r", f"__ns:={NS}"], tmp / "expert.log"),
    ]
    if not expert_matched(tmp / "arbiter.log", timeout_s=60.0):
        print("[e2e_pusher] the arbiter announced without matching the expert's publisher")
    return procs


@pytest.fixture
def loop(isolated_dds, tmp_path: Path):
    why = arbiter_available()
    if why:
        pytest.skip(why)
    procs = _start(tmp_path)
    listener = Listener(NS)
    try:
        yield tmp_path, listener, procs
    finally:
        listener.close()
        for p in procs:
            stop(p)


def test_two_pusher_episodes_through_the_real_nodes(loop) -> None:
    tmp, listener, procs = loop
    assert listener.wait_for_arbiter(60), "the arbiter never published command/decision\n" + logs(tmp)
    csv = tmp / "metrics.csv"
    sim = spawn([sys.executable, "-m", "sim_bridge", "sim", "--task", "pusher",
                 "--episodes", str(EPISODES), "--seed", str(SEED), "--first-episode", "0",
                 "--subscribers", "3", "--csv", csv, "--ros-args", "-r", f"__ns:={NS}"],
                tmp / "sim.log")
    try:
        rc = sim.wait(timeout=300)
    except subprocess.TimeoutExpired:
        stop(sim)
        pytest.fail(f"the loop did not finish {EPISODES} episodes in 300 s\n" + logs(tmp))
    assert rc == 0, logs(tmp)
    for p in procs:
        assert p.poll() is None, f"{p.args[:2]} died during the run\n" + logs(tmp)

    rows = read_metrics(csv)
    assert [int(r["episode"]) for r in rows] == list(range(EPISODES))
    steps = [(int(r["episode"]), k) for r in rows for k in range(int(r["length"]))]
    for r in rows:
        assert r["length"] == STEPS, r
        assert r["commands"] == STEPS and r["duplicate_commands"] == 0, r
        assert r["missing_commands"] == 0 and r["invalid_commands"] == 0, r
        assert r["decisions"] == STEPS and r["refused_observations"] == 0, r
        events = r["joint_limit_hits"] + r["arm_contacts"] + r["object_off_table"]
        assert r["unsafe"] == float(events > 0 or r["terminated"] > 0), r
    assert sorted(listener.commands) == sorted(steps)
    per_step = Counter((d.episode, d.step) for d in listener.decisions)
    assert sorted(per_step) == sorted(steps) and set(per_step.values()) == {1}
    # No model before the first episode: the expert drives it, and its labels train the novice.
    assert rows[0]["expert_steps"] == STEPS and rows[0]["queries"] > 0, rows[0]
    after = [int(r["model_version_after"]) for r in rows]
    assert after[0] >= 1 and after[1] > after[0], after
    versions = {d.model_version for d in listener.decisions if d.episode == 1}
    assert versions == {after[0]}, (versions, after)
