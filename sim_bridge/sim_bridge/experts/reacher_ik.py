"""Reacher expert: closed-form 2-link inverse kinematics, then a torque-capped joint PD.

From the observation: the joint angles (atan2 of their sin, cos), the joint velocities and
the target position. Of the two IK solutions (elbow up / down) one is tracked by the PD
`u = clip(kp (q* - q) - kd qd, +-u_max)`. Capping the torque well below the actuator's 1.0 pays
because Reacher's reward charges |u|^2 every step.

Which solution (the variant, `BAGGER_REACHER_EXPERT` or `make(variant)`):
- `nearest` (the expert of every table up to issue 13's query-curve study): the solution nearer
  the present joints, chosen afresh every step. Stateless, but discontinuous where the two are
  equally near: the novice's errors above tau concentrate there (docs/RESULTS.md).
- `hysteresis`: the nearer one at the episode's first step, then kept unless the other is nearer
  by more than `margin` rad (joint-space distance).
- `episode`: the nearer one at the episode's first step, kept for the whole episode.
The last two remember the branch between steps: `reset()` (every episode) clears it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

L1, L2 = 0.1, 0.11  # link lengths in reacher.xml (shoulder-elbow, elbow-fingertip)


def wrap(angle: np.ndarray | float) -> np.ndarray | float:
    """Angle difference wrapped into [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def ik_solutions(x: float, y: float) -> list[np.ndarray]:
    """Joint angles (q0, q1) that put the fingertip at (x, y); clamped to the reachable ring."""
    r2 = x * x + y * y
    c2 = np.clip((r2 - L1 * L1 - L2 * L2) / (2.0 * L1 * L2), -1.0, 1.0)
    sols = []
    for s in (1.0, -1.0):
        q1 = s * np.arccos(c2)
        q0 = np.arctan2(y, x) - np.arctan2(L2 * np.sin(q1), L1 + L2 * np.cos(q1))
        sols.append(np.array([q0, q1]))
    return sols


@dataclass
class ReacherIK:
    kp: float = 0.35
    kd: float = 0.06
    u_max: float = 0.3
    name: str = "reacher_ik"
    # None: the nearer solution every step (stateless). A number: switch to the other solution
    # only when it is nearer by more than this (rad); inf: never within an episode.
    margin: float | None = None
    # 0 or 1: always that solution (elbow +acos / -acos), whatever the joints; overrides margin.
    fixed: int | None = None
    # > 0: the two solutions' PD torques blended, weight sigmoid((d_other - d_this) / blend)
    # by their joint-space distances d (rad): continuous in the state; overrides the rest.
    blend: float = 0.0
    # Changes of the tracked solution within episodes, counted over the expert's life (for
    # blend: of the one with the larger weight). Counting changes no action.
    switches: int = field(default=0, init=False)
    _branch: int | None = field(default=None, init=False, repr=False)
    _last: int | None = field(default=None, init=False, repr=False)

    def reset(self) -> None:
        self._branch = None
        self._last = None

    def branch(self, cost: list[float]) -> int:
        """The solution this step tracks, from the squared joint-space distances `cost` to the
        two (and, with a margin, the one it tracked before)."""
        if self.fixed is not None:
            return self.fixed
        nearest = 0 if cost[0] <= cost[1] else 1
        if self.margin is None:
            return nearest
        if self._branch is None:
            self._branch = nearest
        elif nearest != self._branch and np.sqrt(cost[nearest]) + self.margin < np.sqrt(cost[self._branch]):
            self._branch = nearest
        return self._branch

    def _track(self, i: int) -> None:
        if self._last is not None and i != self._last:
            self.switches += 1
        self._last = i

    def act(self, observation: np.ndarray) -> np.ndarray:
        o = np.asarray(observation, dtype=np.float64)
        q = np.arctan2(o[2:4], o[0:2])
        qd = o[6:8]
        # Fingertip-to-target in the observation gives the target relative to the arm base
        # exactly as the target joints do (the arm base is at the origin).
        tx, ty = o[4], o[5]
        sols = ik_solutions(tx, ty)
        cost = [float(np.sum(np.asarray(wrap(s - q)) ** 2)) for s in sols]
        if self.blend > 0.0:
            d = np.sqrt(cost)
            w = 1.0 / (1.0 + np.exp(np.clip((d[0] - d[1]) / self.blend, -50.0, 50.0)))
            us = [np.clip(self.kp * np.asarray(wrap(s - q)) - self.kd * qd, -self.u_max, self.u_max) for s in sols]
            self._track(0 if w >= 0.5 else 1)
            return w * us[0] + (1.0 - w) * us[1]
        i = self.branch(cost)
        self._track(i)
        err = wrap(sols[i] - q)
        u = self.kp * err - self.kd * qd
        return np.clip(u, -self.u_max, self.u_max)


# Variants by name (module docstring). The default is what `make()` gives without a name.
HYSTERESIS_MARGIN = 0.5
VARIANTS: dict[str, dict[str, float | int | None]] = {
    "nearest": {},
    "hysteresis": {"margin": HYSTERESIS_MARGIN},
    "episode": {"margin": float("inf")},
    "elbow_pos": {"fixed": 0},
    "elbow_neg": {"fixed": 1},
    "blend": {"blend": 0.1},
    "blend_0.2": {"blend": 0.2},
    "blend_0.3": {"blend": 0.3},
}
DEFAULT_VARIANT = "nearest"
ENV = "BAGGER_REACHER_EXPERT"


def make(variant: str | None = None) -> ReacherIK:
    """The Reacher expert `variant` (or $BAGGER_REACHER_EXPERT, else DEFAULT_VARIANT)."""
    name = variant or os.environ.get(ENV) or DEFAULT_VARIANT
    if name not in VARIANTS:
        raise ValueError(f"no Reacher expert variant {name!r}; known: {', '.join(VARIANTS)}")
    suffix = "" if name == "nearest" else f"_{name}"
    return ReacherIK(name=f"reacher_ik{suffix}", **VARIANTS[name])  # type: ignore[arg-type]
