"""How well can the paper's novice (an MLP 2x16, ReLU) imitate the Reacher expert given all its
labels? An offline measurement for docs/RESULTS.md, "Reacher query curve": if the novice's
error stays above tau on a share of the states however many labels it has, BAgger must keep
handing those states to the expert, and its expert share plateaus there.

States come from episodes of the expert with its actions perturbed (Gaussian noise of std
0, 0.1 or 0.3, drawn per episode, clipped to the actuators' range: the spread of states a
DAgger run visits while its novice still errs), labelled with the expert's action; episodes
split 80/20 into training and test. sklearn's MLPRegressor stands in for the Rust learner
(same layers and loss: ReLU, MSE, Adam, early stopping on a 10% validation split).

Each expert variant (reacher_ik.VARIANTS) is first evaluated alone on seeds 0..eval_seeds-1
(mean return, final distance, branch switches per episode), then measured on the same
episodes' seeds and noise draws, so the variants compare label for label.

    python -m sim_bridge.experts.reacher_learnability [--episodes 300 [100 ...]]
        [--experts nearest,hysteresis,episode] [--eval-seeds 100] [--noise 0 0.1 0.3]
        [--hidden 16,16 [64,64 ...]]
"""

from __future__ import annotations

import argparse

import numpy as np
from sklearn.neural_network import MLPRegressor
from sklearn.preprocessing import StandardScaler

from ..tasks.reacher import Reacher
from .reacher_ik import VARIANTS, ik_solutions, make, wrap


NOISE = (0.0, 0.1, 0.3)


def collect(episodes: int, seed: int, variant: str = "nearest", noise_levels: tuple[float, ...] = NOISE
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[float, list[int]]]:
    """(states, expert actions, episode index, the IK branches' cost gap) over `episodes`, and
    per noise level [episodes, episodes in which the expert's tracked IK solution changed]."""
    task, expert = Reacher(), make(variant)
    rng = np.random.default_rng(seed)
    xs, ys, ep, gap = [], [], [], []
    switched: dict[float, list[int]] = {n: [0, 0] for n in noise_levels}
    for e in range(episodes):
        obs = task.reset(seed * 100000 + e)
        expert.reset()
        noise = float(rng.choice(noise_levels))
        before = expert.switches
        for _ in range(task.max_steps):
            a = expert.act(obs)
            q = np.arctan2(obs[2:4], obs[0:2])
            costs = [float(np.sum(np.asarray(wrap(s - q)) ** 2)) for s in ik_solutions(obs[4], obs[5])]
            xs.append(obs.copy())
            ys.append(a)
            ep.append(e)
            gap.append(abs(costs[0] - costs[1]))
            act = np.clip(a + noise * rng.standard_normal(2), task.action_low, task.action_high)
            obs = task.step(act).observation
        switched[noise][0] += 1
        switched[noise][1] += int(expert.switches > before)
    return np.array(xs), np.array(ys), np.array(ep), np.array(gap), switched


def evaluate(variant: str, seeds: int) -> tuple[np.ndarray, np.ndarray, float]:
    """The expert alone (no noise) on seeds 0..seeds-1: returns, final distances, switches/episode."""
    task, expert = Reacher(), make(variant)
    rets, dists = [], []
    for s in range(seeds):
        obs = task.reset(s)
        expert.reset()
        ret = 0.0
        for _ in range(task.max_steps):
            res = task.step(expert.act(obs))
            obs, ret = res.observation, ret + res.reward
        rets.append(ret)
        dists.append(float(task.distance()))
    return np.array(rets), np.array(dists), expert.switches / max(seeds, 1)


def learnability(variant: str, episodes: int, args: argparse.Namespace) -> None:
    x, y, ep, gap, switched = collect(episodes, args.seed, variant, tuple(args.noise))
    test = ep >= int(0.8 * episodes)
    scaler = StandardScaler().fit(x[~test])
    xs = scaler.transform(x)
    near = gap[test] < np.quantile(gap, 0.1)
    sw = ", ".join(f"{n:g}: {k} of {m}" for n, (m, k) in switched.items())
    for h in args.hidden:
        layers = tuple(int(v) for v in h.split(","))
        net = MLPRegressor(hidden_layer_sizes=layers, activation="relu", max_iter=2000,
                           early_stopping=True, validation_fraction=0.1, n_iter_no_change=30,
                           random_state=args.seed)
        net.fit(xs[~test], y[~test])
        err = np.linalg.norm(np.clip(net.predict(xs[test]), -1.0, 1.0) - y[test], axis=1)
        big = err > args.tau
        print(f"| {variant} | {int((~test).sum())} ({episodes} episodes) | {h} | {np.median(err):.3f} | "
              f"{np.quantile(err, 0.9):.3f} | {np.mean(err > args.tau / args.k):.1%} | {np.mean(big):.1%} | "
              f"{np.mean(big[near]):.1%} / {np.mean(big[~near]):.1%} | {sw} |", flush=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, nargs="+", default=[300])
    p.add_argument("--experts", default="nearest", help=f"comma-separated, of {', '.join(VARIANTS)}")
    p.add_argument("--eval-seeds", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--noise", type=float, nargs="+", default=list(NOISE),
                   help="action noise std levels, one drawn per episode")
    p.add_argument("--tau", type=float, default=0.15)
    p.add_argument("--k", type=float, default=2.0)
    p.add_argument("--hidden", nargs="+", default=["16,16"])
    args = p.parse_args(argv)
    variants = [v for v in args.experts.split(",") if v]
    for v in variants:
        if v not in VARIANTS:
            p.error(f"unknown expert {v!r}; known: {', '.join(VARIANTS)}")
    if args.eval_seeds > 0:
        print(f"| expert | return over seeds 0-{args.eval_seeds - 1} (mean +- std) | min | "
              "final distance mean / max | branch switches per episode |")
        print("|---|---|---|---|---|")
        for v in variants:
            rets, dists, sw = evaluate(v, args.eval_seeds)
            print(f"| {v} | {rets.mean():.3f} +- {rets.std():.3f} | {rets.min():.3f} | "
                  f"{dists.mean() * 100:.2f} / {dists.max() * 100:.2f} cm | {sw:.2f} |", flush=True)
    print(f"\n| expert | labels | hidden | median error | p90 | > tau/k {args.tau / args.k:.3f} | "
          f"> tau {args.tau:.2f} | > tau near an IK branch switch (10% of states) / elsewhere | "
          "episodes with a branch change, by noise std |")
    print("|---|---|---|---|---|---|---|---|---|")
    for episodes in args.episodes:
        for v in variants:
            learnability(v, episodes, args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
