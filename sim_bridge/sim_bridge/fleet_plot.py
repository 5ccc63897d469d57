"""The fleet experiment's table and figure (launch_scripts/fleet_experiment.sh).

Reads DIR/<config>_s<seed>/fleet.csv (the `fleet` row of each finished run: a `done` file next
to it) and writes DIR/runs.csv (one row per run), DIR/table.md (one row per configuration:
mean and standard deviation over the seeds) and DIR/fleet.png (ROHE, return, queries and idle
steps per configuration, one dot per seed).

    python -m sim_bridge.fleet_plot DIR [--png FILE]
"""

from __future__ import annotations

import argparse
import csv
import math
import re
import statistics
import sys
from collections import defaultdict
from pathlib import Path

_RUN = re.compile(r"^(?P<config>.+)_s(?P<seed>\d+)$")
METRICS = ["rohe", "successes", "return_mean", "queries", "expert_actions", "idle_steps", "safety_events"]


def read_runs(root: Path) -> list[dict[str, object]]:
    runs: list[dict[str, object]] = []
    for d in sorted(p for p in root.iterdir() if p.is_dir()):
        m = _RUN.match(d.name)
        if not m or not (d / "done").is_file() or not (d / "fleet.csv").is_file():
            continue
        rows = list(csv.DictReader((d / "fleet.csv").open()))
        fleet = [r for r in rows if r["robot"] == "fleet"]
        if not fleet:
            continue
        f = fleet[0]
        robots = len(rows) - 1
        # The fleet row's episodes are the finished episodes of all robots.
        run: dict[str, object] = {"config": m["config"], "seed": int(m["seed"]), "robots": robots,
                                  "episodes": int(f["episodes"]) // max(robots, 1),
                                  "seconds": float((d / "done").read_text())}
        for k in METRICS:
            run[k] = float(f[k])
        runs.append(run)
    return runs


def order(config: str) -> tuple[int, str]:
    return (0 if config == "independent" else 1, config)


def by_config(runs: list[dict[str, object]]) -> dict[str, list[dict[str, object]]]:
    out: dict[str, list[dict[str, object]]] = defaultdict(list)
    for r in runs:
        out[str(r["config"])].append(r)
    return {c: out[c] for c in sorted(out, key=order)}


def num(x: float) -> str:
    return f"{x:.0f}" if abs(x) >= 100 else f"{x:.3g}"


def mean_sd(xs: list[float]) -> str:
    xs = [x for x in xs if not math.isnan(x)]
    if not xs:
        return "-"
    if len(xs) == 1:
        return num(xs[0])
    return f"{num(statistics.mean(xs))} ± {num(statistics.stdev(xs))}"


def label(config: str) -> str:
    if config == "independent":
        return "independent (1 expert per robot)"
    m = re.match(r"k(\d+)_(\w+)", config)
    return f"fleet K={m[1]}, {m[2]}" if m else config


def table(runs: list[dict[str, object]]) -> str:
    head = ["configuration", "runs", "robots x episodes", "ROHE (successes / 100 expert actions)", "successes",
            "return (mean per episode)", "queries", "expert actions", "idle steps", "safety events"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c, rs in by_config(runs).items():
        r0 = rs[0]
        cells = [label(c), str(len(rs)), f"{r0['robots']} x {r0['episodes']}"]
        cells += [mean_sd([float(str(r[k])) for r in rs]) for k in METRICS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_runs(path: Path, runs: list[dict[str, object]]) -> None:
    cols = ["config", "seed", "robots", "episodes", "seconds", *METRICS]
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in sorted(runs, key=lambda r: (order(str(r["config"])), r["seed"])):
            w.writerow(r)


def plot(runs: list[dict[str, object]], png: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = by_config(runs)
    names = list(groups)
    panels = [("rohe", "ROHE: successes per 100 expert actions"), ("return_mean", "return per episode"),
              ("queries", "queries (fleet total)"), ("idle_steps", "idle steps (fleet total)")]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 4.2))
    for ax, (key, title) in zip(axes, panels, strict=True):
        for x, c in enumerate(names):
            ys = [float(str(r[key])) for r in groups[c]]
            ax.bar(x, statistics.mean(ys), color="#bbbbbb" if c == "independent" else "#4c72b0", alpha=0.8)
            ax.plot([x] * len(ys), ys, "k.", markersize=6)
        ax.set_xticks(range(len(names)))
        ax.set_xticklabels([label(c).replace(" (1 expert per robot)", "").replace("fleet ", "") for c in names],
                           rotation=45, ha="right")
        ax.set_title(title, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    r0 = runs[0]
    fig.suptitle(f"Reacher fleet: {r0['robots']} robots x {r0['episodes']} episodes; bars: mean over seeds, "
                 "dots: seeds")
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim_bridge.fleet_plot", description=__doc__.split("\n")[0])
    ap.add_argument("dir", type=Path)
    ap.add_argument("--png", type=Path, help="figure path (default DIR/fleet.png)")
    a = ap.parse_args(argv)
    runs = read_runs(a.dir)
    if not runs:
        print(f"fleet_plot: no finished runs under {a.dir}", file=sys.stderr)
        return 1
    write_runs(a.dir / "runs.csv", runs)
    md = table(runs)
    (a.dir / "table.md").write_text(md)
    print(md, end="")
    print(f"figure: {plot(runs, a.png or a.dir / 'fleet.png')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
