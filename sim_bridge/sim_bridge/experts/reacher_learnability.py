"""How well can the paper's novice (an MLP 2x16, ReLU) imitate the Reacher expert given all its
labels? An offline measurement for docs/RESULTS.md, "Reacher query curve": if the novice's
error stays above tau on a share of the states however many labels it has, BAgger must keep
handing those states to the expert, and its expert share plateaus there.

States come from episodes of the expert with its actions perturbed (Gaussian noise of std
0, 0.1 or 0.3, drawn per episode, clipped to the actuators' range: the spread of states a
DAgger run visits while its novice still errs), labelled with the expert's action; episodes
split 80/20 into training and test. sklearn's MLPRegressor stands in for the Rust learner
(same layers and loss: ReLU, MSE, Adam, early stopping on a 10% validation split).

    python -m sim_bridge.experts.reacher_learnability [--episodes 300] [--hidden 16,16 [64,64 ...]]
"""

from __future__ import annotations

import argparse

import numpy as np
from sklearn.neural_network import MLPRegressor
from sklearn.preprocessing import StandardScaler

from ..tasks.reacher import Reacher
from .reacher_ik import ReacherIK, ik_solutions, wrap


def collect(episodes: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(states, expert actions, episode index, the IK branches' cost gap) over `episodes`."""
    task, expert = Reacher(), ReacherIK()
    rng = np.random.default_rng(seed)
    xs, ys, ep, gap = [], [], [], []
    for e in range(episodes):
        obs = task.reset(seed * 100000 + e)
        noise = float(rng.choice([0.0, 0.1, 0.3]))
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
    return np.array(xs), np.array(ys), np.array(ep), np.array(gap)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=300)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tau", type=float, default=0.15)
    p.add_argument("--k", type=float, default=2.0)
    p.add_argument("--hidden", nargs="+", default=["16,16"])
    args = p.parse_args(argv)
    x, y, ep, gap = collect(args.episodes, args.seed)
    test = ep >= int(0.8 * args.episodes)
    scaler = StandardScaler().fit(x[~test])
    xs = scaler.transform(x)
    print(f"{len(x)} states ({int((~test).sum())} training, {int(test.sum())} test); "
          f"expert |u| at its cap 0.3 on {np.mean(np.abs(y) >= 0.3 - 1e-9):.0%} of the torques")
    near = gap[test] < np.quantile(gap, 0.1)
    print(f"hidden    | test error ||novice - expert||: median / p90 | > tau/k {args.tau / args.k:.3f} | "
          f"> tau {args.tau:.2f} | > tau near an IK branch switch (10% of states)")
    for h in args.hidden:
        layers = tuple(int(v) for v in h.split(","))
        net = MLPRegressor(hidden_layer_sizes=layers, activation="relu", max_iter=2000,
                           early_stopping=True, validation_fraction=0.1, n_iter_no_change=30,
                           random_state=args.seed)
        net.fit(xs[~test], y[~test])
        err = np.linalg.norm(np.clip(net.predict(xs[test]), -1.0, 1.0) - y[test], axis=1)
        big = err > args.tau
        print(f"{h:<9} | {np.median(err):.3f} / {np.quantile(err, 0.9):.3f}                     | "
              f"{np.mean(err > args.tau / args.k):.1%}          | {np.mean(big):.1%}      | "
              f"{np.mean(big[near]):.1%} (vs {np.mean(big[~near]):.1%} elsewhere)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
