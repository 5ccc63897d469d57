"""Issue 13's goal for BAgger on Reacher, from experiment directories (experiment.sh --task reacher):
per configuration, the queries against DAgger's, the worst episode of the mean reward curve as a
multiple of the expert's cost, and the expert's share of the steps over the last 10 episodes.
Goal: <= 25% of DAgger's queries, no mean-curve episode worse than 2x the expert's cost, <= 10%
expert share over the last 10 episodes.

    python -m sim_bridge.experts.reacher_query_curve DIR [DIR ...] [--label NAME ...] [--seeds N]

DIR is a runs directory (DIR/<config>/seed-<s>/metrics.csv, DIR/expert_only/ the reference on the
same seeds); `--seeds N` keeps seeds 0..N-1 only, so that directories compare on the same seeds.
Without a dagger configuration in DIR, DAgger's queries are --dagger-queries (default 5000: DAgger
labels every step of 100 episodes of 50).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from ..report import REFERENCE, Config, _mean_std, _per_episode, load


def goal_rows(configs: dict[str, Config], label: str, seeds: int | None,
              dagger_queries: float = math.nan) -> list[str]:
    # Unfinished runs (an experiment still going) are left out: only runs of the full length.
    full = max((len(r.returns) for c in configs.values() for r in c.runs), default=0)
    for c in configs.values():
        c.runs = [r for r in c.runs if len(r.returns) == full and (seeds is None or r.seed < seeds)]
    ref = configs.get(REFERENCE)
    if ref is None or not ref.runs:
        raise SystemExit(f"{label}: no {REFERENCE} runs (the expert's reference)")
    dagger = configs.get("dagger")
    rows = []
    for name, c in sorted(configs.items()):
        if name == REFERENCE or not c.runs:
            continue
        # The expert on exactly this configuration's seeds (the same targets).
        seed_set = {r.seed for r in c.runs}
        expert_ep = _mean_std([x for r in ref.runs if r.seed in seed_set for x in r.returns])[0]
        q, q_sd = _mean_std([float(r.total_queries) for r in c.runs])
        if dagger is not None and dagger.runs:
            dq = _mean_std([float(r.total_queries) for r in dagger.runs])[0]
        else:
            dq = dagger_queries
        mean_ep, _, _ = _per_episode(c.runs, "returns")
        worst = min(mean_ep)
        share, _, _ = _per_episode(c.runs, "expert_share")
        last10 = sum(share[-10:]) / len(share[-10:])
        mid = share[40:50]
        mid_s = f"{sum(mid) / len(mid):.1%}" if mid else "n/a"
        q_rel = f"{q / dq:.1%}" if not math.isnan(dq) else "n/a"
        # (a tolerance for the float sums: 750 of 7500 steps is the bound itself)
        eps = 1e-9
        goal = (not math.isnan(dq) and q / dq <= 0.25 + eps, worst >= 2 * expert_ep, last10 <= 0.10 + eps)
        rows.append(f"| {label} | {name} | {len(c.runs)} | {full} | {q:.0f} +- {q_sd:.0f} | {q_rel} | "
                    f"{worst:.2f} ({worst / expert_ep:.2f}x the expert's {expert_ep:.2f}) | "
                    f"{share[0]:.1%} / {mid_s} / {last10:.1%} | "
                    f"{sum(r.cumulative for r in c.runs) / len(c.runs):.1f} | "
                    f"{'/'.join('yes' if g else 'no' for g in goal)} |")
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dirs", nargs="+", type=Path)
    p.add_argument("--label", nargs="*", default=[])
    p.add_argument("--seeds", type=int, default=None)
    p.add_argument("--dagger-queries", type=float, default=5000.0,
                   help="DAgger's queries where DIR has no dagger runs (it labels every step: 100 x 50)")
    args = p.parse_args(argv)
    print("| expert | configuration | seeds | episodes | queries (mean +- std) | / DAgger's | worst mean-curve "
          "episode | expert share episode 0 / 40-49 / last 10 | cumulative reward | goal met "
          "(queries / 2x cost / share) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for i, d in enumerate(args.dirs):
        label = args.label[i] if i < len(args.label) else d.name
        for row in goal_rows(load(d), label, args.seeds, args.dagger_queries):
            print(row)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
