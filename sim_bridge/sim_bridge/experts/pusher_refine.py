"""Pusher expert: a planned episode refined by a search around its joint path.

The planner (`pusher_plan`) rolls scripted controllers out and keeps the best; where that one
ends short of the goal (pushed too slowly, or pushed off the line), small changes to its joint
path, or to another rollout's, may end nearer. The search is the cross-entropy method over offsets of the
planned joint path at a few knots (linear between them, none at the start), each sample
rolled out to the episode's end in the planner's own copy of the task with the torque

    u_t = clip(u*_t + M(q_t) (w^2 (q*_t + delta_t - q_t) + 2 w (qd*_t - qd_t)), -2, 2)

around the plan's torques u*, joints q* and velocities qd*: with no offset it is the plan
itself, step for step. A sample's cost is the object's final distance from the goal, plus
`late_weight` times its mean distance over the last 40 steps (a smoother measure of the push
than the last step alone), plus `penalty` times the depth by which an arm geom goes under the
table's surface plus `clearance`, or a joint past its range, summed over the steps (a proxy for
the task's checker, which is run on the winner). The best samples over all iterations are
rolled out again with the task's own safety checker, best first; the first with no safety
event that ends nearer than the planner's best so far is the refined plan. The plan searched
around need not be safe: the planner also hands over rollouts that it rolled on through their
safety events (an arm capsule on the table for a few steps), and the proxy steers the search
to a safe plan near them.

Measured (docs/RESULTS.md, "A refined plan"): about 33 s a search (48 samples x 36 iterations,
1,728 rollouts of 100 steps) on this machine; with the planner on the held-out seeds
1000-1099, 90 of 100 (84 without the search), 9 of them refined, 4 of those (3 home) near the arm's
base where no candidate moved the object more than 2.6 cm.

Hand-written (about 60 lines of NumPy): the search is small and its rollouts are the task's
own steps, which a general optimiser would still need as a callback.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from ..tasks.pusher import ARM_JOINTS, Pusher

TABLE_Z = -0.325  # pusher_v5.xml's table plane


@dataclass
class Refined:
    """A refined plan: the observation each action answers, the actions, where it ended."""

    observations: list[np.ndarray]
    actions: list[np.ndarray]
    final_distance: float
    unsafe: bool  # a safety event on some step (checked only in an exact rollout)
    cost: float  # the search's cost (distance, late mean and the safety proxy; 0 when exact)


@dataclass
class Refiner:
    sigma: float = 0.01  # the first spread of the offsets (rad)
    population: int = 48
    elites: int = 6
    iterations: int = 36
    omega: float = 10.0  # the tracking loop's natural frequency (rad/s), as the scripted experts'
    knots: tuple[int, ...] = (4, 8, 12, 16, 22, 30, 45, 65, 99)  # steps with an offset each
    late_weight: float = 0.3
    penalty: float = 50.0  # per m under the table's surface plus clearance, per rad past a stop
    clearance: float = 0.003  # m
    verify: int = 4  # the best this many samples are checked with the task's checker
    seed: int = 0

    def refine(self, sim: Pusher, set_state: Callable[[], None], observations: list[np.ndarray],
               actions: list[np.ndarray], beat: float | None = None) -> Refined | None:
        """Search around the plan (observations[t] answered by actions[t], every step of the
        episode, safe or not), its start set by `set_state` on `sim`. The refined plan, safe
        and ending nearer than `beat` (None: than the plan), or None."""
        n = len(actions)
        if n == 0 or len(observations) != n:
            return None
        q_ref = np.array([o[:ARM_JOINTS] for o in observations])
        qd_ref = np.array([o[ARM_JOINTS:2 * ARM_JOINTS] for o in observations])
        u_ref = np.array(actions)
        knots = np.array([k for k in self.knots if k < n] or [n - 1])
        if beat is None:
            beat = self._run(sim, set_state, q_ref, qd_ref, u_ref, knots, np.zeros((len(knots), ARM_JOINTS)),
                             True).final_distance
        rng = np.random.default_rng(self.seed)
        mean = np.zeros((len(knots), ARM_JOINTS))
        std = np.full_like(mean, self.sigma)
        tried: list[tuple[float, np.ndarray]] = []
        for _ in range(self.iterations):
            samples = mean + std * rng.standard_normal((self.population,) + mean.shape)
            samples[0] = mean
            costs = np.array([self._run(sim, set_state, q_ref, qd_ref, u_ref, knots, s, False).cost
                              for s in samples])
            order = np.argsort(costs)
            tried.extend((float(costs[i]), samples[i]) for i in order[:self.elites])
            elite = samples[order[:self.elites]]
            mean = elite.mean(axis=0)
            std = np.maximum(elite.std(axis=0), 0.25 * self.sigma)
        tried.sort(key=lambda c: c[0])
        for _, offsets in tried[:self.verify]:
            r = self._run(sim, set_state, q_ref, qd_ref, u_ref, knots, offsets, True)
            if not r.unsafe and r.final_distance < beat:
                return r
        return None

    def _run(self, sim: Pusher, set_state: Callable[[], None], q_ref: np.ndarray, qd_ref: np.ndarray,
             u_ref: np.ndarray, knots: np.ndarray, offsets: np.ndarray, exact: bool) -> Refined:
        """One rollout with `offsets` at `knots`. Exact: the task's safety checker every step,
        the observations and actions kept. Otherwise the search's cost (distance, late mean and
        the safety proxy) and no observations or actions."""
        m, d = sim.model, sim.data
        n = len(u_ref)
        t_knot = np.concatenate([[0], knots])
        delta = np.stack([np.interp(np.arange(n), t_knot, np.concatenate([[0.0], offsets[:, j]]))
                          for j in range(ARM_JOINTS)], axis=1)
        geoms = sim._safety._table_pairs
        half = np.where(m.geom_type[geoms] == mujoco.mjtGeom.mjGEOM_CAPSULE, m.geom_size[geoms, 1], 0.0)
        radius = m.geom_size[geoms, 0]
        lo, hi = m.jnt_range[:ARM_JOINTS, 0], m.jnt_range[:ARM_JOINTS, 1]
        w = self.omega
        mass = np.zeros((m.nv, m.nv))
        set_state()
        obs = sim.observe()
        observations: list[np.ndarray] = []
        acts: list[np.ndarray] = []
        unsafe, pen, late = False, 0.0, 0.0
        for t in range(n):
            q, qd = d.qpos[:ARM_JOINTS].copy(), d.qvel[:ARM_JOINTS].copy()
            mujoco.mj_fullM(m, d, mass)
            acc = w * w * (q_ref[t] + delta[t] - q) + 2.0 * w * (qd_ref[t] - qd)
            u = np.clip(u_ref[t] + mass[:ARM_JOINTS, :ARM_JOINTS] @ acc, sim.action_low, sim.action_high)
            if exact:
                observations.append(obs)
                acts.append(u)
            obs = sim.step(u).observation
            if exact:
                unsafe = unsafe or sim.safety().unsafe
                continue
            axis_z = np.abs(d.geom_xmat[geoms, 8])
            low = d.geom_xpos[geoms, 2] - axis_z * half - radius
            qq = d.qpos[:ARM_JOINTS]
            pen += float(np.sum(np.maximum(0.0, TABLE_Z + self.clearance - low))
                         + np.sum(np.maximum(0.0, lo - qq)) + np.sum(np.maximum(0.0, qq - hi)))
            if t >= n - 40:
                late += sim.distance() / 40
        dist = sim.distance()
        if exact:
            return Refined(observations, acts, dist, unsafe, 0.0)
        return Refined([], [], dist, False, dist + self.late_weight * late + self.penalty * pen)
