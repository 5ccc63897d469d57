"""reacher_query_curve's goal numbers on a small experiment directory written here."""

from __future__ import annotations

import csv
from pathlib import Path

from sim_bridge.experts.reacher_query_curve import goal_rows
from sim_bridge.report import load

FIELDS = ["episode", "seed", "episode_return", "length", "terminated", "decisions", "novice_steps",
          "expert_steps", "fallbacks", "queries", "wall_s"]


def _run(root: Path, config: str, seed: int, returns: list[float], expert_steps: list[int]) -> None:
    d = root / config / f"seed-{seed}"
    d.mkdir(parents=True)
    with (d / "metrics.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        w.writeheader()
        for e, (ret, ex) in enumerate(zip(returns, expert_steps, strict=True)):
            q = 50 if config == "dagger" else ex
            w.writerow({"episode": e, "seed": seed, "episode_return": ret, "length": 50, "terminated": 0,
                        "decisions": 50, "novice_steps": 50 - ex, "expert_steps": ex, "fallbacks": 0,
                        "queries": q, "wall_s": 0.1})


def test_goal_numbers(tmp_path: Path) -> None:
    n = 20
    for s in (0, 1):
        _run(tmp_path, "expert_only", s, [-4.0] * n, [50] * n)
        _run(tmp_path, "dagger", s, [-6.0] * n, [5] * n)
        # Expert share 100% in episode 0, then 20% (10 of 50), 4% (2 of 50) over the last 10.
        _run(tmp_path, "bagger_x", s, [-4.0] + [-5.0] * 9 + [-9.0] + [-4.5] * 9,
             [50] + [10] * 9 + [2] * 10)
    # An unfinished run (fewer episodes) is left out.
    _run(tmp_path, "bagger_x", 2, [-40.0] * 5, [0] * 5)
    rows = {r.split(" | ")[1]: r for r in goal_rows(load(tmp_path), "t", None)}
    assert set(rows) == {"bagger_x", "dagger"}
    cells = [c.strip() for c in rows["bagger_x"].strip("| ").split(" | ")]
    queries = 50 + 9 * 10 + 10 * 2
    assert cells[2] == "2" and cells[3] == str(n)
    assert cells[4] == f"{queries} +- 0"
    assert cells[5] == f"{queries / (50 * n):.1%}"
    # The worst mean-curve episode: -9.0, 2.25x the expert's -4.0; over 2x, so that goal is missed.
    assert cells[6].startswith("-9.00 (2.25x")
    assert cells[7] == "100.0% / n/a / 4.0%"
    # 16% of DAgger's queries (yes), the worst episode over 2x (no), 4% share (yes).
    assert cells[9] == "yes/no/yes"
