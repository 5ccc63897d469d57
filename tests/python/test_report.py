"""The report step: Table I and the figures from an experiment directory."""

from __future__ import annotations

import csv
import json
from pathlib import Path

from sim_bridge.metrics import COLUMNS
from sim_bridge.report import main


def _write_run(path: Path, returns: list[float], queries: list[int], expert: list[int],
               terminated: list[int] | None = None, safety: list[dict] | None = None) -> None:
    path.mkdir(parents=True)
    with (path / "metrics.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        for e, (r, q, x) in enumerate(zip(returns, queries, expert, strict=True)):
            row = {c: 0 for c in COLUMNS}
            row.update(episode=e, episode_return=r, length=50, queries=q, expert_steps=x, wall_s=0.1,
                       terminated=(terminated or [0] * len(returns))[e])
            row.update((safety or [{}] * len(returns))[e])
            w.writerow(row)


def test_table_and_figures(tmp_path: Path) -> None:
    _write_run(tmp_path / "expert_only/seed-0", [-3.0, -4.0], [0, 0], [50, 50])
    _write_run(tmp_path / "expert_only/seed-1", [-3.0, -2.0], [0, 0], [50, 50])
    _write_run(tmp_path / "dagger/seed-0", [-20.0, -10.0], [50, 50], [40, 20])
    _write_run(tmp_path / "dagger/seed-1", [-30.0, -10.0], [50, 50], [40, 20])
    _write_run(tmp_path / "bagger/seed-0", [-3.0, -5.0], [50, 10], [50, 10])
    _write_run(tmp_path / "bagger/seed-1", [-3.0, -7.0], [50, 30], [50, 30])
    assert main([str(tmp_path)]) == 0
    out = tmp_path / "report"
    s = json.loads((out / "summary.json").read_text())
    assert s["expert_return_per_episode"] == -3.0
    b, d = s["configs"]["bagger"], s["configs"]["dagger"]
    assert b["queries_mean"] == 70 and d["queries_mean"] == 100
    assert abs(b["queries_vs_dagger"] - 0.7) < 1e-12
    assert b["cumulative_reward_mean"] == -9.0 and abs(b["cumulative_reward_std"] - 1.4142135) < 1e-6
    # bagger's mean episode 2 (-6) is exactly 2x the expert's cost: not worse; dagger's are.
    assert b["mean_curve_unsafe_episodes"] == []
    assert d["mean_curve_unsafe_episodes"] == [0, 1]
    # Paired with the expert on the same seed: bagger's seed-1 episode 1 (-7 vs -2) is worse.
    assert (b["run_episodes_unsafe_vs_same_seed_expert"], b["run_episodes_paired"]) == (1, 4)
    assert d["run_episodes_unsafe_vs_same_seed_expert"] == 4
    assert s["safety_rule"] == "worse than 2x the expert's cost"
    assert b["worst_episode_return"] == -7.0
    table = (out / "table.md").read_text()
    assert table.index("| dagger") < table.index("| bagger")
    assert "70.0%" in table
    for fig in ("fig1_reward.png", "fig2_expert_share.png"):
        data = (out / fig).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_positive_rewards_count_falls_and_episodes_below_half_the_expert(tmp_path: Path) -> None:
    # Hopper-like: the expert earns 3000; a fall ends an episode early with a low return.
    _write_run(tmp_path / "expert_only/seed-0", [3000.0, 3000.0], [0, 0], [50, 50])
    _write_run(tmp_path / "bagger/seed-0", [3000.0, 1400.0], [50, 5], [50, 5], terminated=[0, 1])
    _write_run(tmp_path / "dagger/seed-0", [1000.0, 2000.0], [50, 50], [50, 10], terminated=[1, 0])
    assert main([str(tmp_path)]) == 0
    s = json.loads((tmp_path / "report/summary.json").read_text())
    assert s["safety_rule"] == "below half the expert's return"
    b, d = s["configs"]["bagger"], s["configs"]["dagger"]
    assert b["terminated_episodes"] == 1 and d["terminated_episodes"] == 1
    assert b["unsafe_episodes"] == 1  # a fall is unsafe
    assert b["run_episodes_unsafe_vs_same_seed_expert"] == 1  # 1400 < 1500
    assert d["run_episodes_unsafe_vs_same_seed_expert"] == 1  # 1000 < 1500, 2000 is not
    assert d["mean_curve_unsafe_episodes"] == [0]
    assert "below half the expert's return" in (tmp_path / "report/table.md").read_text()


def test_the_arms_safety_events_are_its_falls(tmp_path: Path) -> None:
    # Pusher-like: an episode with a joint-limit hit, an arm contact or the object off the
    # table is unsafe (the arm's fall), counted per kind and in all.
    _write_run(tmp_path / "expert_only/seed-0", [-50.0, -50.0, -50.0], [0, 0, 0], [100] * 3,
               safety=[{}, {}, {"arm_contacts": 1, "unsafe": 1}])
    _write_run(tmp_path / "bagger/seed-0", [-50.0, -60.0, -70.0], [100, 5, 5], [100, 5, 5], safety=[
        {}, {"joint_limit_hits": 3, "arm_contacts": 2, "unsafe": 1}, {"object_off_table": 4, "unsafe": 1}])
    assert main([str(tmp_path)]) == 0
    b = json.loads((tmp_path / "report/summary.json").read_text())["configs"]["bagger"]
    assert (b["unsafe_episodes"], b["joint_limit_episodes"], b["arm_contact_episodes"],
            b["object_off_episodes"], b["terminated_episodes"]) == (2, 1, 1, 1, 0)
    table = (tmp_path / "report/table.md").read_text()
    assert "| 2 (1 / 1 / 1) |" in table
    assert "-50.00 per episode; unsafe episodes 1 of 3." in table


def test_empty_directory_is_a_clear_error(tmp_path: Path, capsys) -> None:
    assert main([str(tmp_path)]) == 1
    assert "no */seed-*/metrics.csv" in capsys.readouterr().err
