"""Turns an experiment directory (launch_scripts/experiment.sh) into Table I and Figures 1-2.

    python -m sim_bridge.report RUNS_DIR [--out DIR]

RUNS_DIR/<config>/seed-<s>/metrics.csv is one run (one row per episode, sim_bridge.metrics).
Writes to RUNS_DIR/report/ (or --out): table.md (Table I as Markdown: queries and cumulative
reward per configuration, mean +- std over seeds, with the expert's own return), fig1_reward.png
(reward per episode, mean and the 25-75% band over seeds, expert level), fig2_expert_share.png (share of
steps under expert control per episode), summary.json (the same numbers, machine-readable).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

ORDER = ["dagger", "safe_dagger", "bagger"]
REFERENCE = "expert_only"


@dataclass
class Run:
    seed: int
    returns: list[float]
    expert_share: list[float]
    queries: list[int]
    fallbacks: int
    wall_s: float
    terminated: list[bool] = field(default_factory=list)
    # Per episode: any safety event (metrics.csv's `unsafe`: a joint-limit hit, an arm contact,
    # the object off the table) or the task ending itself (Hopper's fall).
    unsafe: list[bool] = field(default_factory=list)
    # Per episode, for the arm: whether it had each kind of event (all False without the columns).
    joint_limit: list[bool] = field(default_factory=list)
    contact: list[bool] = field(default_factory=list)
    object_off: list[bool] = field(default_factory=list)

    @property
    def total_queries(self) -> int:
        return sum(self.queries)

    @property
    def cumulative(self) -> float:
        return sum(self.returns)


@dataclass
class Config:
    name: str
    runs: list[Run] = field(default_factory=list)


def _mean_std(xs: list[float]) -> tuple[float, float]:
    if not xs:
        return math.nan, math.nan
    m = sum(xs) / len(xs)
    if len(xs) < 2:
        return m, 0.0
    return m, math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1))


def _flag(text: str | None) -> bool:
    """A count or flag column: nonzero (absent or empty: False)."""
    if text is None or text.strip() in ("", "False"):
        return False
    try:
        return float(text) != 0
    except ValueError:
        return text.strip() == "True"


def load(root: Path) -> dict[str, Config]:
    configs: dict[str, Config] = {}
    for csv_path in sorted(root.glob("*/seed-*/metrics.csv")):
        name = csv_path.parent.parent.name
        seed = int(csv_path.parent.name.removeprefix("seed-"))
        with csv_path.open(newline="") as f:
            rows = list(csv.DictReader(f))
        if not rows:
            continue
        run = Run(
            seed=seed,
            returns=[float(r["episode_return"]) for r in rows],
            expert_share=[int(r["expert_steps"]) / max(int(r["length"]), 1) for r in rows],
            queries=[int(r["queries"]) for r in rows],
            fallbacks=sum(int(r["fallbacks"]) for r in rows),
            wall_s=sum(float(r["wall_s"]) for r in rows),
            terminated=[_flag(r.get("terminated")) for r in rows],
            unsafe=[_flag(r.get("unsafe")) or _flag(r.get("terminated")) for r in rows],
            joint_limit=[_flag(r.get("joint_limit_hits")) for r in rows],
            contact=[_flag(r.get("arm_contacts")) for r in rows],
            object_off=[_flag(r.get("object_off_table")) for r in rows],
        )
        configs.setdefault(name, Config(name)).runs.append(run)
    return configs


def _ordered(configs: dict[str, Config]) -> list[Config]:
    names = [n for n in ORDER if n in configs]
    names += sorted(n for n in configs if n not in ORDER and n != REFERENCE)
    return [configs[n] for n in names]


def _quantile(sorted_vals: list[float], q: float) -> float:
    """Linear-interpolation quantile (numpy's default) of an ascending list."""
    pos = q * (len(sorted_vals) - 1)
    i = int(math.floor(pos))
    j = min(i + 1, len(sorted_vals) - 1)
    return sorted_vals[i] + (pos - i) * (sorted_vals[j] - sorted_vals[i])


def _per_episode(runs: list[Run], attr: str) -> tuple[list[float], list[float], list[float]]:
    """Per episode: the mean over runs and the band of the middle half of the runs (25th to
    75th percentile; a min-max band over 15 seeds covers everything and says little)."""
    n = min(len(getattr(r, attr)) for r in runs)
    mean, lo, hi = [], [], []
    for e in range(n):
        vals = sorted(getattr(r, attr)[e] for r in runs)
        mean.append(sum(vals) / len(vals))
        lo.append(_quantile(vals, 0.25))
        hi.append(_quantile(vals, 0.75))
    return mean, lo, hi


def unsafe_episode(ret: float, expert: float) -> bool:
    """An episode is unsafe when it is worse than twice the expert's cost (negative rewards,
    Reacher) or below half the expert's return (positive rewards, Hopper)."""
    if expert < 0:
        return ret < 2 * expert
    if expert > 0:
        return ret < 0.5 * expert
    return False


def safety_rule(expert: float) -> str:
    if expert < 0:
        return "worse than 2x the expert's cost"
    return "below half the expert's return"


def summarise(configs: dict[str, Config]) -> dict:
    ref = configs.get(REFERENCE)
    expert_ep = _mean_std([x for r in ref.runs for x in r.returns])[0] if ref else math.nan
    out: dict = {"expert_return_per_episode": expert_ep, "safety_rule": safety_rule(expert_ep),
                 "expert_unsafe_episodes": sum(sum(r.unsafe) for r in ref.runs) if ref else 0,
                 "expert_episodes": sum(len(r.returns) for r in ref.runs) if ref else 0,
                 "configs": {}}
    dagger = configs.get("dagger")
    dagger_q = _mean_std([r.total_queries for r in dagger.runs])[0] if dagger else math.nan
    for c in _ordered(configs):
        q = _mean_std([float(r.total_queries) for r in c.runs])
        cum = _mean_std([r.cumulative for r in c.runs])
        mean_ep, _, _ = _per_episode(c.runs, "returns")
        # Safety: the episodes whose mean return is unsafe against the expert's mean.
        unsafe = [e for e, v in enumerate(mean_ep) if unsafe_episode(v, expert_ep)]
        # The same, run by run, against the expert on the same seed (the same targets).
        ref_by_seed = {r.seed: r.returns for r in ref.runs} if ref else {}
        paired = [
            (ret, ref_by_seed[r.seed][e])
            for r in c.runs if r.seed in ref_by_seed
            for e, ret in enumerate(r.returns) if e < len(ref_by_seed[r.seed])
        ]
        worse_paired = sum(1 for ret, exp in paired if unsafe_episode(ret, exp))
        out["configs"][c.name] = {
            "seeds": len(c.runs),
            "episodes": len(mean_ep),
            "queries_mean": q[0],
            "queries_std": q[1],
            "queries_vs_dagger": q[0] / dagger_q if dagger_q and not math.isnan(dagger_q) else None,
            "cumulative_reward_mean": cum[0],
            "cumulative_reward_std": cum[1],
            "fallbacks": sum(r.fallbacks for r in c.runs),
            "mean_curve_unsafe_episodes": unsafe,
            "run_episodes_unsafe_vs_same_seed_expert": worse_paired,
            "terminated_episodes": sum(sum(r.terminated) for r in c.runs),
            # The arm's "fall": an episode with any safety event.
            "unsafe_episodes": sum(sum(r.unsafe) for r in c.runs),
            "joint_limit_episodes": sum(sum(r.joint_limit) for r in c.runs),
            "arm_contact_episodes": sum(sum(r.contact) for r in c.runs),
            "object_off_episodes": sum(sum(r.object_off) for r in c.runs),
            "run_episodes_paired": len(paired),
            "worst_episode_return": min(x for r in c.runs for x in r.returns),
            "first_episode_return_mean": mean_ep[0] if mean_ep else math.nan,
        }
    return out


def table_markdown(summary: dict) -> str:
    rule = summary["safety_rule"]
    lines = [
        "| configuration | seeds | episodes | queries (mean +- std) | queries / DAgger's | "
        "cumulative reward (mean +- std) | worst episode | episodes ended by the task | "
        "unsafe episodes (joint limit / arm contact / object off) | "
        f"mean-curve episodes {rule} | run episodes {rule} on the same seed |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, s in summary["configs"].items():
        ratio = s["queries_vs_dagger"]
        lines.append(
            f"| {name} | {s['seeds']} | {s['episodes']} | {s['queries_mean']:.0f} +- {s['queries_std']:.0f} "
            f"| {'%.1f%%' % (100 * ratio) if ratio is not None else '-'} "
            f"| {s['cumulative_reward_mean']:.1f} +- {s['cumulative_reward_std']:.1f} "
            f"| {s['worst_episode_return']:.2f} "
            f"| {s['terminated_episodes']} "
            f"| {s['unsafe_episodes']} ({s['joint_limit_episodes']} / {s['arm_contact_episodes']} / "
            f"{s['object_off_episodes']}) "
            f"| {len(s['mean_curve_unsafe_episodes'])} "
            f"| {s['run_episodes_unsafe_vs_same_seed_expert']} of {s['run_episodes_paired']} |"
        )
    e = summary["expert_return_per_episode"]
    if not math.isnan(e):
        lines.append("")
        unsafe = summary.get("expert_unsafe_episodes", 0)
        tail = f"; unsafe episodes {unsafe} of {summary.get('expert_episodes', 0)}" if unsafe else ""
        lines.append(f"Expert alone (gate expert_only, same seeds and targets): {e:.2f} per episode{tail}.")
    return "\n".join(lines) + "\n"


def plot(configs: dict[str, Config], summary: dict, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    e = summary["expert_return_per_episode"]
    for attr, fname, ylabel, title in [
        ("returns", "fig1_reward.png", "reward per episode", "Figure 1: reward per training episode"),
        ("expert_share", "fig2_expert_share.png", "share of steps under expert control",
         "Figure 2: expert share per episode"),
    ]:
        # Rewards get a second panel near the expert's level, where the safe gates differ.
        zoom = attr == "returns" and not math.isnan(e) and e < 0
        fig, axes = plt.subplots(1, 2 if zoom else 1, figsize=(13 if zoom else 8, 4.5), dpi=110,
                                 squeeze=False)
        for i, ax in enumerate(axes[0]):
            for c in _ordered(configs):
                mean, lo, hi = _per_episode(c.runs, attr)
                xs = list(range(1, len(mean) + 1))
                (line,) = ax.plot(xs, mean, label=f"{c.name} ({len(c.runs)} seeds)", lw=1.4)
                ax.fill_between(xs, lo, hi, color=line.get_color(), alpha=0.15, lw=0)
            if attr == "returns" and not math.isnan(e):
                ax.axhline(e, color="k", ls="--", lw=1, label=f"expert ({e:.2f})")
                bound = 2 * e if e < 0 else 0.5 * e
                ax.axhline(bound, color="grey", ls=":", lw=1,
                           label="2x expert cost" if e < 0 else "half the expert's return")
            if i == 1:
                ax.set_ylim(4 * e, 0)
                ax.set_title("zoom: 0 to 4x the expert's cost")
            else:
                ax.set_title(title + "\n(mean over seeds; band = their middle half, 25-75%)")
            ax.set_xlabel("episode")
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
        fig.tight_layout()
        p = out / fname
        fig.savefig(p)
        plt.close(fig)
        paths.append(p)
    return paths


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim_bridge.report", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", type=Path, help="experiment directory (launch_scripts/experiment.sh --out)")
    ap.add_argument("--out", type=Path, help="report directory (default RUNS/report)")
    args = ap.parse_args(argv)
    configs = load(args.runs)
    if not configs:
        print(f"report: no */seed-*/metrics.csv with rows under {args.runs}", file=sys.stderr)
        return 1
    out = args.out or args.runs / "report"
    out.mkdir(parents=True, exist_ok=True)
    summary = summarise(configs)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    table = table_markdown(summary)
    (out / "table.md").write_text(table)
    figs = plot(configs, summary, out)
    print(table, end="")
    for p in [out / "table.md", out / "summary.json", *figs]:
        print(f"report: wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
