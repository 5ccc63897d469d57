"""Scores an experimental Pusher expert over seeds as `eval-expert` scores the task's: one line
per seed (distance, return, steps with a safety event), then the mean return and `success S of
N` last. Shared by `python -m sim_bridge.experts.pusher_mpc` and `...pusher_plan`."""

from __future__ import annotations

import time
from typing import Callable, Protocol

import numpy as np

from ..tasks import Pusher, step_safety


class _Expert(Protocol):
    def reset(self) -> None: ...

    def act(self, obs: np.ndarray) -> np.ndarray: ...


def episode(task: Pusher, expert: _Expert, seed: int) -> tuple[float, float, float, int]:
    """One episode of `expert` on `seed`: (the object's distance to the goal at the start and at
    the end, the return, the steps with a safety event)."""
    obs = task.reset(seed)
    expert.reset()
    d0, ret, events = task.distance(), 0.0, 0
    for _ in range(task.max_steps):
        res = task.step(expert.act(obs))
        obs, ret = res.observation, ret + res.reward
        events += step_safety(task, res).unsafe
    return d0, task.distance(), ret, events


def score(task: Pusher, expert: _Expert, first_seed: int, seeds: int,
          describe: Callable[[], str] | None = None) -> int:
    """Runs `seeds` episodes from `first_seed`; `describe` adds to each seed's line. Returns 0."""
    rets, dists, unsafe, steps, t0 = [], [], 0, 0, time.perf_counter()
    for seed in range(first_seed, first_seed + seeds):
        ts = time.perf_counter()
        d0, dist, ret, events = episode(task, expert, seed)
        steps += task.max_steps
        dists.append(dist)
        rets.append(ret)
        unsafe += events > 0
        more = f", {time.perf_counter() - ts:.1f} s; {describe()}" if describe is not None else ""
        print(f"seed {seed}: {d0:.3f} -> {dists[-1]:.3f} m, return {ret:.2f}, "
              f"safety-event steps {events}{more}", flush=True)
    r = np.array(rets)
    print(f"{seeds} seeds from {first_seed}: return {r.mean():.3f} +- {r.std():.3f}, "
          f"{1e3 * (time.perf_counter() - t0) / steps:.1f} ms per step, episodes with a safety event {unsafe}")
    print(f"mean return {r.mean():.3f}")
    print(f"success {int(np.sum(np.array(dists) < task.success_radius))} of {seeds}")
    return 0
