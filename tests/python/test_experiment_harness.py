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
