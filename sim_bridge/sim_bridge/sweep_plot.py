"""The tau sweep of `bagger replay --sweep` as a figure: query rate and miss rate against tau.

Reads OUT/sweep.csv and OUT/summary.json (written by `bagger replay ... --out OUT`) and writes
OUT/sweep.png: one line per k (the fixed k, and the calibrated k with --target-miss-rate), the
target query rate and the tau that meets it, the target miss rate and the tau replayed.

    python -m sim_bridge.sweep_plot OUT [--png FILE]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from collections import defaultdict
from pathlib import Path


def read_sweep(path: Path) -> dict[float, list[tuple[float, float, float]]]:
    """k -> [(tau, query_rate, miss_rate)] sorted by tau (miss rate NaN where nothing was labelled)."""
    by_k: dict[float, list[tuple[float, float, float]]] = defaultdict(list)
    with path.open() as f:
        for row in csv.DictReader(f):
            miss = row["miss_rate"]
            by_k[float(row["k"])].append(
                (float(row["tau"]), float(row["query_rate"]), float(miss) if miss not in ("", "NaN") else math.nan))
    return {k: sorted(v) for k, v in by_k.items()}


def plot(out: Path, png: Path | None = None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sweep = read_sweep(out / "sweep.csv")
    if not sweep:
        raise ValueError(f"{out / 'sweep.csv'} has no rows")
    summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").is_file() else {}
    marks = summary.get("sweep_marks", {})
    calibrated_k = (summary.get("calibration") or {}).get("k")
    fig, (ax_q, ax_m) = plt.subplots(2, 1, figsize=(8, 6.5), dpi=110, sharex=True)
    for k, rows in sweep.items():
        label = f"k = {k:.2f}" + (" (calibrated)" if calibrated_k is not None and math.isclose(k, calibrated_k)
                                   else "")
        taus = [r[0] for r in rows]
        ax_q.plot(taus, [100 * r[1] for r in rows], marker=".", label=label)
        ax_m.plot(taus, [100 * r[2] for r in rows], marker=".", label=label)
    if marks.get("target_query_rate") is not None:
        t = marks["target_query_rate"]
        ax_q.axhline(100 * t, color="tab:red", ls="--", lw=1, label=f"target {100 * t:.1f}%")
    if summary.get("tau_for_target_query_rate") is not None:
        t = summary["tau_for_target_query_rate"]
        ax_q.axvline(t, color="tab:green", ls=":", lw=1, label=f"tau = {t:.3f}")
    if marks.get("target_miss_rate") is not None:
        a = marks["target_miss_rate"]
        ax_m.axhline(100 * a, color="tab:red", ls="--", lw=1, label=f"target {100 * a:.1f}%")
    if marks.get("tau") is not None:
        ax_m.axvline(marks["tau"], color="grey", ls=":", lw=1, label=f"tau = {marks['tau']}")
    ax_q.set_ylabel("query rate (%)")
    ax_q.set_title("bagger replay: tau sweep")
    ax_m.set_ylabel("miss rate (%)\n(novice acted, error > tau)")
    ax_m.set_xlabel("tau")
    for ax in (ax_q, ax_m):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    png = png or out / "sweep.png"
    fig.savefig(png)
    plt.close(fig)
    return png


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim_bridge.sweep_plot", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path, help="the --out directory of `bagger replay --sweep`")
    ap.add_argument("--png", type=Path, help="figure to write (default OUT/sweep.png)")
    args = ap.parse_args(argv)
    if not (args.out / "sweep.csv").is_file():
        print(f"sweep_plot: {args.out / 'sweep.csv'} not found (run bagger replay --sweep ... --out DIR)",
              file=sys.stderr)
        return 1
    print(f"sweep_plot: wrote {plot(args.out, args.png)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
