"""Pusher expert: whole-episode planning over controllers, in the expert's own copy of the task.

At an episode's first step the observation gives the full state (the arm's joints and
velocities, the object's and the goal's positions; the object and the goal are at rest, and
the reset's mj_forward leaves no lag between the observed bodies and the physics). The planner
sets that state on its own copy of the task (pusher_v5.xml, the same physics) and rolls each
candidate controller out to the episode's end: candidates are the scripted experts
(`pusher_jacobian`'s inner corner, `pusher_knuckle`'s knuckle, `pusher_sweep`'s corner with
the joints synchronised on the way) under a few settings of their approach and joint loop,
then `pusher_knuckle`'s knuckle at the bottom of an upright bar over a grid of 24 settings
(for the objects near the arm's base).
Candidates are tried in a fixed order; the first whose rollout ends
within `accept` of the goal with no safety event (no joint past its stop, no arm-table or
arm-arm contact, the object on the table: the task's own checker, every step) is taken, else
the safe one that ends nearest the goal. A rollout is cut short at its first safety event, and
once the goal is out of reach in the time left (`v_cut`); where no rollout is complete and
safe, the cut ones are rolled out to the end, nearest first, and the first safe one is taken
(an unsafe one only where all are). Where the one chosen ends 4 cm or more from the goal,
`pusher_refine` searches around the joint paths of the rollouts ending within 12 cm (the
unsafe and cut ones rolled on through their events first) for a safe plan ending nearer.

Executing: while the observation equals the plan's (within `match_tol`), the planned torque of
the step is sent (it is what the chosen controller would compute there: the same controller in
the same state). Once the observation leaves the plan (a novice acted, or the state is not the
one planned), the chosen controller runs closed-loop from its own internal state at that step
(kept from the rollout), as the scripted expert would, for the rest of the episode. (A first
call mid-episode, the object moving, plans as if it were at rest: the next observation is off
the plan, and the chosen controller takes over.)

Measured (docs/RESULTS.md, "A whole-episode planner"): held-out seeds 1000-1099, 77 of 100
within 5 cm with the first five candidates, no safety event (pusher_jacobian alone: 65, 6 of
them with a safety event); with the last three (the fork between level and tilted, two of
them with the joints moved together on the way) 84 of 100, no safety event, 12.4 ms a step
on average at a load of about 3 (the five: 9.1 ms on the tuning seeds on the same machine,
the eight 11.6); the misses: 13 objects near the arm's base that no candidate moves, 3
pushed short. With the search around the chosen plan 86 of 100; around the unsafe rollouts
too (their repair) 89; with 36 iterations a search **90 of 100**, no safety event, 78.3 ms a
step on average (34-129 s of planning on each of the 9 seeds refined); the misses: 10 objects
near the arm's base. On fresh seeds 3000-3099, measured once: 87 of 100 (docs/RESULTS.md, "A
refined plan"). With the upright knuckle's grid: held-out **99 of 100**, fresh 3000-3099 and
4000-4099 97 of 100 each, no safety event; planning at the first step 0.2 s in the median,
1.3-1.5 s at the 90th percentile, up to 75 s where the refiner searches (docs/RESULTS.md, "The
upright knuckle").

Cost: each rollout costs as much as running its controller for the episode's remaining steps
(11 ms a step for the scripted ones), the first candidate is taken on most seeds, and tracking
the plan costs a comparison; measured in docs/RESULTS.md ("A whole-episode planner").
`BAGGER_PUSHER_EXPERT` selects the task's expert (`python -m sim_bridge eval-expert`, `render`
and the expert node): `plan` (this) or `jacobian` (pusher_jacobian). Unset, the offline tools
(eval-expert, render) take this and the live expert node `jacobian`: the planning at the first
step (up to 75 s where the refiner searches) can be longer than the arbiter's expert timeout in
config/pusher.yaml (500 ms).
"""

from __future__ import annotations

import argparse
import itertools
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from typing import Any, Protocol

import mujoco
import numpy as np

from ..tasks.pusher import Pusher
from .pusher_jacobian import PusherJacobian
from .pusher_knuckle import PusherKnuckle
from .pusher_refine import Refiner
from .pusher_sweep import PusherSynced

ARM = 7


class _Controller(Protocol):
    name: str

    def reset(self) -> None: ...

    def act(self, observation: np.ndarray) -> np.ndarray: ...


def _upright(standoff: float, lead: float, omega: float, z_high: float) -> PusherKnuckle:
    """The knuckle at the bottom of an upright bar (pusher_knuckle.upright_frame): the wrist
    0.1 m above the push height, so the forearm and elbow clear the table behind objects near
    the arm's base; 20 IK starts; the joints kept off their stops (`guard`: swinging round to
    those objects, the saturated pan and lift press the upper-arm roll into its stop)."""
    return PusherKnuckle(upright=True, starts=20, standoff=standoff, lead=lead, omega=omega, z_high=z_high,
                         limit_margin=0.06, guard=0.02, guard_torque=2.0, guard_ahead=0.05)


# Its settings: (standoff, lead, omega, z_high), the first measured first. The push is narrow
# (a sphere on a cylinder: settings 5 mm apart take different objects home, docs/RESULTS.md),
# and a rollout costs about 0.5 s, so the planner tries the grid where nothing earlier did.
UPRIGHT_FIRST = (0.01, 0.01, 10.0, -0.24)
UPRIGHT_GRID = sorted(itertools.product((0.0, 0.005, 0.01), (0.005, 0.01), (10.0, 13.0), (-0.24, -0.25)),
                      key=lambda c: c != UPRIGHT_FIRST)

# Candidates in the order they are tried: (label, factory). Tuned on seeds 2000 and up.
CANDIDATES: list[tuple[str, Callable[[], _Controller]]] = [
    ("corner", lambda: PusherJacobian()),
    # The fork let tilt (level rows at a fifth of their weight): the arm reaches lower and
    # farther with the elbow clear; a stiffer joint loop (13 rad/s) and the object 4 mm deeper
    # in the corner: a faster approach and push.
    ("tilt_w13_s8", lambda: PusherJacobian(w_rot=0.03, omega=13.0, s=0.008)),
    ("corner_w13_s8", lambda: PusherJacobian(omega=13.0, s=0.008)),
    ("tilt_w15_s6", lambda: PusherJacobian(w_rot=0.03, omega=15.0, s=0.006)),
    ("knuckle", lambda: PusherKnuckle()),
    # The fork half as level (w_rot 0.06: between the level 0.15 and the tilted 0.03), stiffer
    # and 6 mm deeper: reaches some objects near the arm's base with the forearm clear of the
    # table, where the level fork does not get behind them and the tilted one hits the table.
    ("tilt6_w13_s6", lambda: PusherJacobian(w_rot=0.06, omega=13.0, s=0.006)),
    # The same between (w_rot 0.045) with the joints moved together on the way (the joint loop's
    # largest error held to `sync_max` rad, all joints scaled alike): the saturated shoulder pan
    # no longer lags the others into postures with the forearm on the table.
    ("sync_t45_w13_s6", lambda: PusherSynced(w_rot=0.045, omega=13.0, s=0.006, sync_max=0.5)),
    ("sync_t45_w12_s6", lambda: PusherSynced(w_rot=0.045, omega=12.0, s=0.006, sync_max=0.3)),
    # The knuckle at the bottom of an upright bar, over a grid of its settings (_upright).
    *[(f"upright_s{1000 * s:.0f}_l{1000 * le:.0f}_w{w:.0f}_z{-100 * z:.0f}", partial(_upright, s, le, w, z))
      for s, le, w, z in UPRIGHT_GRID],
]

# Attributes of a controller that are its model copy or scratch space, not its state.
_NOT_STATE = {"_model", "_data", "_mass"}


def _snapshot(ctrl: object) -> dict[str, Any]:
    """The controller's internal state (its private attributes but the model and scratch)."""
    out: dict[str, Any] = {}
    for k, v in vars(ctrl).items():
        if k.startswith("_") and k not in _NOT_STATE:
            out[k] = v.copy() if isinstance(v, np.ndarray) else v
    return out


def _restore(ctrl: object, snap: dict[str, Any]) -> None:
    for k, v in snap.items():
        setattr(ctrl, k, v.copy() if isinstance(v, np.ndarray) else v)


@dataclass
class Rollout:
    """One candidate's rollout from the planned state."""

    label: str
    observations: list[np.ndarray]  # the observation each planned action answers
    actions: list[np.ndarray]
    states: list[dict[str, Any]]  # the controller's state before each action, and after the last
    final_distance: float
    unsafe_step: int | None  # the first step with a safety event (the rollout stops there)
    cut_step: int | None = None  # cut short here: the goal out of reach in the time left
    refined: bool = False  # the candidate's plan refined by a search around it (pusher_refine)


@dataclass
class PusherPlan:
    accept: float = 0.04  # take the first candidate ending this near the goal (m)
    match_tol: float = 1e-7  # the observation is the plan's while within this (max abs)
    # A rollout is cut short once the object is farther from the goal than the success radius
    # plus this speed times the time left: faster than any push measured (the mocap knuckle's
    # 0.087 m/s at its deepest, docs/RESULTS.md "Pusher"), so no rollout cut could have ended
    # within the radius.
    v_cut: float = 0.12
    candidates: list[tuple[str, Callable[[], _Controller]]] = field(default_factory=lambda: list(CANDIDATES))
    # Where the chosen rollout ends `accept` or farther from the goal, the refiner searches
    # around the rollouts that end within `refine_within` of it (None: never); unsafe or cut
    # ones rolled on through their events first (`repair`). Farther off, the object was hardly
    # moved (near the arm's base), which no small change mends. Order and limits: _refine.
    refiner: Refiner | None = field(default_factory=Refiner)
    refine_within: float = 0.12
    repair: bool = True
    refine_rounds: int = 2  # searches around one rollout, each around the last one's result
    refine_budget: int = 4  # searches in a plan (about 33 s each on this machine)
    name: str = "pusher_plan"

    def __post_init__(self) -> None:
        self._sim = Pusher()
        self._ctrls: list[_Controller] = [f() for _, f in self.candidates]
        m, d = self._sim.model, self._sim.data
        mujoco.mj_resetData(m, d)
        mujoco.mj_forward(m, d)
        self._obj0 = d.xpos[m.body("object").id].copy()
        self._goal0 = d.xpos[m.body("goal").id].copy()
        self.reset()

    def reset(self) -> None:
        self._plan: Rollout | None = None
        self._chosen: _Controller | None = None
        self._t = 0
        self._tracking = False
        self.rollouts: list[Rollout] = []

    def _set_state(self, obs: np.ndarray) -> None:
        """The task's state at an episode's start from its observation (object, goal at rest)."""
        m, d = self._sim.model, self._sim.data
        mujoco.mj_resetData(m, d)
        d.qpos[:ARM] = obs[:ARM]
        d.qvel[:ARM] = obs[ARM:2 * ARM]
        # The slides: obj_slidey, obj_slidex, then the goal's likewise.
        obj, goal = obs[17:20], obs[20:23]
        d.qpos[ARM] = obj[1] - self._obj0[1]
        d.qpos[ARM + 1] = obj[0] - self._obj0[0]
        d.qpos[ARM + 2] = goal[1] - self._goal0[1]
        d.qpos[ARM + 3] = goal[0] - self._goal0[0]
        mujoco.mj_forward(m, d)

    def _rollout(self, label: str, ctrl: _Controller, obs0: np.ndarray, steps: int,
                 may_cut: bool = True, through: bool = False) -> Rollout:
        """`ctrl` from obs0 for `steps` steps; stopped at the first safety event unless
        `through` (then rolled on past it, unsafe_step the first), cut where `may_cut`."""
        self._set_state(obs0)
        ctrl.reset()
        obs = self._sim.observe()
        observations, actions, states = [], [], []
        unsafe: int | None = None
        cut: int | None = None
        radius, dt = self._sim.success_radius, self._sim.dt
        for t in range(steps):
            states.append(_snapshot(ctrl))
            observations.append(obs)
            a = np.asarray(ctrl.act(obs), dtype=np.float64)
            actions.append(a)
            obs = self._sim.step(a).observation
            if self._sim.safety().unsafe:
                unsafe = t if unsafe is None else unsafe
                if not through:
                    break
            if (may_cut and t % 10 == 9 and t < steps - 1
                    and self._sim.distance() > radius + self.v_cut * dt * (steps - 1 - t)):
                cut = t
                break
        states.append(_snapshot(ctrl))
        return Rollout(label, observations, actions, states, self._sim.distance(), unsafe, cut)

    def plan(self, obs0: np.ndarray, steps: int | None = None) -> Rollout:
        """Roll the candidates out from obs0 (an episode's first observation); the chosen one."""
        n = self._sim.max_steps if steps is None else steps
        self.rollouts = []
        for i, (label, _) in enumerate(self.candidates):
            r = self._rollout(label, self._ctrls[i], obs0, n)
            self.rollouts.append(r)
            if r.unsafe_step is None and r.cut_step is None and r.final_distance < self.accept:
                break

        def rank(i: int) -> tuple[int, float]:
            r = self.rollouts[i]
            kind = 2 if r.unsafe_step is not None else 1 if r.cut_step is not None else 0
            return kind, r.final_distance

        i = min(range(len(self.rollouts)), key=rank)
        if rank(i)[0] == 1:
            # No rollout complete and safe: the cut ones, best first, rolled out to the end
            # (a cut rollout was safe only as far as it went); the first safe one is taken.
            for j in sorted((j for j in range(len(self.rollouts)) if rank(j)[0] == 1), key=rank):
                self.rollouts[j] = self._rollout(self.rollouts[j].label, self._ctrls[j], obs0, n, may_cut=False)
                if self.rollouts[j].unsafe_step is None:
                    break
            i = min(range(len(self.rollouts)), key=rank)
        self._chosen = self._ctrls[i]
        self._plan = self.rollouts[i]
        if self.refiner is not None and self._plan.final_distance >= self.accept:
            self._refine(obs0, n)
        return self._plan

    def _refine(self, obs0: np.ndarray, n: int) -> None:
        """Searches around the rollouts that end near the goal: the complete and safe ones ending
        `accept` to `refine_within` from it, and (`repair`) the unsafe or cut ones whose rollout
        rolled on through its safety events, uncut, ends within `refine_within` (the search
        looks for a safe plan near it). Nearest first; a result still `accept` or farther is
        searched around again, `refine_rounds` searches a rollout, `refine_budget` in all,
        until a plan ends within `accept`. The nearest safe plan found is kept."""
        assert self.refiner is not None and self._plan is not None
        bases: list[tuple[int, Rollout]] = []
        for j, r in enumerate(self.rollouts):
            if r.unsafe_step is None and r.cut_step is None and len(r.actions) == n:
                if self.accept <= r.final_distance < self.refine_within:
                    bases.append((j, r))
            elif self.repair:
                through = self._rollout(r.label, self._ctrls[j], obs0, n, may_cut=False, through=True)
                if through.final_distance < self.refine_within:
                    bases.append((j, through))
        bases.sort(key=lambda b: b[1].final_distance)
        budget = self.refine_budget
        for j, base in bases:
            observations, actions = base.observations, base.actions
            for _ in range(self.refine_rounds):
                if budget <= 0:
                    return
                budget -= 1
                # A safe plan beats an unsafe one (chosen only where every rollout was unsafe).
                beat = self._plan.final_distance if self._plan.unsafe_step is None else float("inf")
                refined = self.refiner.refine(self._sim, lambda: self._set_state(obs0), observations, actions,
                                              beat=beat)
                if refined is None:
                    break
                # Off the refined plan, the candidate's controller takes over from its state there.
                self._chosen = self._ctrls[j]
                self._plan = Rollout(base.label, refined.observations, refined.actions, base.states,
                                     refined.final_distance, None, None, refined=True)
                if refined.final_distance < self.accept:
                    return
                observations, actions = refined.observations, refined.actions

    def act(self, observation: np.ndarray) -> np.ndarray:
        o = np.asarray(observation, dtype=np.float64)
        if self._plan is None:
            self.plan(o)
        assert self._plan is not None and self._chosen is not None
        t = self._t
        self._t += 1
        plan = self._plan
        on_plan = (not self._tracking and t < len(plan.actions)
                   and float(np.max(np.abs(o - plan.observations[t]))) <= self.match_tol)
        if on_plan:
            return plan.actions[t].copy()
        if not self._tracking:
            # Off the plan: the chosen controller from its own state at this step, closed-loop.
            self._tracking = True
            _restore(self._chosen, plan.states[min(t, len(plan.actions))])
        return np.asarray(self._chosen.act(o), dtype=np.float64)


ENV = "BAGGER_PUSHER_EXPERT"
VARIANTS = ("plan", "jacobian")
# Offline (eval-expert, render): the planner. Live (the expert node, answering each step within
# the arbiter's expert_timeout_ms): the scripted corner expert, as the planner's first step
# plans for 0.2 s in the median and up to 75 s where it searches (docs/RESULTS.md).
DEFAULT_VARIANT = "plan"
LIVE_VARIANT = "jacobian"


def make(variant: str | None = None, live: bool = False) -> _Controller:
    """The Pusher expert `variant` (or $BAGGER_PUSHER_EXPERT, else LIVE_VARIANT for the live
    expert node and DEFAULT_VARIANT offline)."""
    v = variant if variant is not None else os.environ.get(ENV, LIVE_VARIANT if live else DEFAULT_VARIANT)
    if v == "plan":
        return PusherPlan()
    if v == "jacobian":
        return PusherJacobian()
    raise ValueError(f"{ENV}={v!r}: expected one of {', '.join(VARIANTS)}")


def main(argv: list[str] | None = None) -> int:
    """Score the planner over seeds (experts/pusher_score.py): `success S of N` last."""
    from .pusher_score import score

    p = argparse.ArgumentParser(description="score the planning Pusher expert over seeds")
    p.add_argument("--first-seed", type=int, default=2000)
    p.add_argument("--seeds", type=int, default=10)
    args = p.parse_args(argv)
    expert = PusherPlan()

    def tried() -> str:
        plan = expert._plan
        refined = f"refined {plan.label}" if plan is not None and plan.refined else "not refined"
        tracked = f"tracked {not expert._tracking}; {refined}; tried "
        return tracked + " ".join(
            f"{r.label}:{r.final_distance:.3f}{'!' if r.unsafe_step is not None else ''}"
            f"{'~' if r.cut_step is not None else ''}" for r in expert.rollouts)

    return score(Pusher(), expert, args.first_seed, args.seeds, tried)


if __name__ == "__main__":
    raise SystemExit(main())
