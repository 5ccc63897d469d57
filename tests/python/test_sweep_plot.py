"""`bagger replay --sweep` writes sweep.csv; `python -m sim_bridge.sweep_plot` draws it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from test_replay_rosbags import run, synthetic_spec, write_bag

from sim_bridge.sweep_plot import read_sweep


def test_the_sweep_csv_is_drawn(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "bag", synthetic_spec(300))
    model = tmp_path / "model.safetensors"
    run("train", str(tmp_path / "bag"), "--out", str(model), "--seed", "3")
    out = tmp_path / "out"
    p = run("replay", str(bag), "--model", str(model), "--out", str(out), "--sweep", "tau=0.05:0.5:6",
            "--target-query-rate", "0.4", "--target-miss-rate", "0.1")
    assert "sim_bridge.sweep_plot" in p.stdout, p.stdout
    sweep = read_sweep(out / "sweep.csv")
    assert len(sweep) == 2 and all(len(rows) == 6 for rows in sweep.values()), sweep
    r = subprocess.run([sys.executable, "-m", "sim_bridge.sweep_plot", str(out)], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    png = (out / "sweep.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    # A directory without a sweep says so.
    r = subprocess.run([sys.executable, "-m", "sim_bridge.sweep_plot", str(tmp_path)], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 1 and "sweep.csv" in r.stderr
