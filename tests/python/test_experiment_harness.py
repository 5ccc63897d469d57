"""The experiment harness end to end, reduced: one seed, two episodes per gate, through the real
nodes (launch_scripts/experiment.sh -> demo.sh, each run in its own network namespace), then
the report. The full protocol runs are in docs/RESULTS.md, not in CI."""

from __future__ import annotations

import csv
import json
import subprocess
from pathlib import Path

from conftest import ROOT

GATES = ["dagger", "safe_dagger", "bagger"]


def _run(out: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(ROOT / "launch_scripts" / "experiment.sh"), "--no-setup", "--task", "reacher",
         "--seeds", "1", "--episodes", "2", "--jobs", "1", "--gates", ",".join(GATES),
         "--out", str(out)],
        capture_output=True, text=True, timeout=900,
    )


def test_reduced_experiment_and_report(isolated_dds, tmp_path: Path) -> None:
    out = tmp_path / "exp"
    r = _run(out)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    for name in GATES + ["expert_only"]:
        run = out / name / "seed-0"
        assert (run / "done").is_file(), f"{name}: {(run / 'demo.log').read_text()[-2000:]}"
        rows = list(csv.DictReader((run / "metrics.csv").open()))
        assert [int(x["episode"]) for x in rows] == [0, 1]
        assert all(int(x["length"]) == 50 and int(x["decisions"]) == 50 for x in rows)
        assert (run / "record").is_dir()
    queries = {n: sum(int(x["queries"]) for x in csv.DictReader((out / n / "seed-0" / "metrics.csv").open()))
               for n in GATES + ["expert_only"]}
    assert queries["dagger"] == 100  # DAgger labels every visited state
    assert queries["expert_only"] == 0
    # With no model yet, every gate gives the whole first episode to the expert (50 queries).
    assert queries["bagger"] >= 50 and queries["safe_dagger"] >= 50
    summary = json.loads((out / "report" / "summary.json").read_text())
    assert set(summary["configs"]) == set(GATES)
    assert summary["configs"]["dagger"]["queries_mean"] == 100
    table = (out / "report" / "table.md").read_text()
    assert all(f"| {g} |" in table for g in GATES) and "Expert alone" in table
    for fig in ("fig1_reward.png", "fig2_expert_share.png"):
        assert (out / "report" / fig).read_bytes()[:4] == b"\x89PNG"
    # Resumable: finished runs are not redone.
    again = _run(out)
    assert again.returncode == 0
    assert again.stdout.count("done before, skipped") == len(GATES) + 1
    # Each invocation is kept; each run says which commit made it.
    calls = [json.loads(line) for line in (out / "invocations.jsonl").read_text().splitlines()]
    assert len(calls) == 2 and all(c["task"] == "reacher" and c["commit"] for c in calls)
    assert (out / "dagger" / "seed-0" / "commit.txt").read_text().strip()


def test_hopper_loop_with_the_shipped_config(isolated_dds, tmp_path: Path) -> None:
    """Three Hopper episodes through the real nodes with config/hopper.yaml: the GP psi (exact,
    then sparse past 300 samples) retrains after every episode without stalling the loop, and
    the run ends clean. (Before the in-loop GP settings, the first retrain on 1000 samples did
    not finish within 300 s.)"""
    out = tmp_path / "hopper"
    r = subprocess.run(
        [str(ROOT / "launch_scripts" / "demo.sh"), "--no-setup", "--task", "hopper",
         "--episodes", "3", "--seed", "0", "--out", str(out)],
        capture_output=True, text=True, timeout=300,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert [int(x["episode"]) for x in rows] == [0, 1, 2]
    # No model yet: the expert runs the whole first episode, and does not fall.
    assert int(rows[0]["length"]) == 1000 and int(rows[0]["queries"]) == 1000
    # A new model after every episode: each retrain (GP included) finished.
    assert [int(x["model_version_after"]) for x in rows] == [1, 2, 3]
    assert all(int(x["fallbacks"]) == 0 for x in rows)
    log = (out / "arbiter.log").read_text()
    assert "expert publisher on /expert/command matched after" in log
    assert " ERROR " not in log, log[-3000:]
