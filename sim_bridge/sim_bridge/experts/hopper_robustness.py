"""How well a Hopper expert recovers from actions it did not choose.

Under a gate the novice acts for some steps and hands the robot back; the expert must then
recover from wherever the novice left it. This scores that directly, with no novice: on each
episode seed the expert runs alone, except that from step s0 on, for K steps, its actions get
N(0, noise^2) per joint added (then clipped to the actuators' range); then it runs alone to the
step limit. A fall (the task's healthy check) anywhere in the episode counts. Perturbations
start at steps 100, 200, ..., 900 of every seed.

    python -m sim_bridge.experts.hopper_robustness --variants ars,ars_robust --seeds 10

prints, per expert variant, the return of its own episodes (no perturbation) and one row per
(K, noise) with the episodes that fell, ending with a line
`robustness <variant>: fell in F of N perturbed episodes`.
"""

from __future__ import annotations

import argparse
import functools
import multiprocessing as mp
import time

import numpy as np

from ..tasks.hopper import Hopper
from .hopper_linear import HopperLinear
from .hopper_linear import variant as load_variant

PERTURBATIONS = ((3, 0.1), (3, 0.3), (3, 0.6), (10, 0.3), (30, 0.2))
STARTS = tuple(range(100, 1000, 100))


# One expert and one task per worker process, not per episode (reset() restores the task).
@functools.cache
def _expert(name: str) -> HopperLinear:
    return load_variant(name)


@functools.cache
def _task() -> Hopper:
    return Hopper()


def _episode(job: tuple[str, int, int, int, float]) -> tuple[bool, float]:
    name, seed, s0, k, noise = job
    expert = _expert(name)
    task = _task()
    rng = np.random.default_rng([seed, s0, k, int(noise * 1000)])
    obs = task.reset(900_000 + seed)
    total = 0.0
    for t in range(task.max_steps):
        a = expert.act(obs)
        if s0 <= t < s0 + k:
            a = np.clip(a + rng.normal(0.0, noise, a.shape), task.action_low, task.action_high)
        res = task.step(a)
        obs, total = res.observation, total + res.reward
        if res.terminated:
            return True, total
    return False, total


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--variants", default="ars", help="comma-separated Hopper expert variants")
    p.add_argument("--seeds", type=int, default=10, help="episode seeds 900000.. (default 10)")
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args()
    with mp.Pool(args.workers) as pool:
        for name in args.variants.split(","):
            t0 = time.time()
            own = pool.map(_episode, [(name, s, 0, 0, 0.0) for s in range(args.seeds)])
            rets = [r for _, r in own]
            print(f"{name}: own episodes {np.mean(rets):.1f} +- {np.std(rets):.1f}, "
                  f"fell in {sum(f for f, _ in own)} of {len(own)}")
            fell = total = 0
            for k, noise in PERTURBATIONS:
                jobs = [(name, s, s0, k, noise) for s in range(args.seeds) for s0 in STARTS]
                out = pool.map(_episode, jobs)
                f = sum(x for x, _ in out)
                fell, total = fell + f, total + len(out)
                print(f"  {k:3d} steps of N(0, {noise:.1f}^2): fell in {f:3d} of {len(out)}")
            print(f"robustness {name}: fell in {fell} of {total} perturbed episodes "
                  f"({time.time() - t0:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
