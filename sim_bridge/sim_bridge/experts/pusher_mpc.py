"""Pusher expert, experimental: sampling model-predictive control (MPPI) on the expert's own copy
of pusher_v5.xml, around the scripted Jacobian controller (experts/pusher_jacobian.py), which
also drives the approach until its descent to the object begins (`early`; else its push).

Every step, from the observation alone (arm joints and velocities, object and goal positions;
the object's velocity is estimated from the last two observations, and its position moved on
by one physics step: the observation's body positions are mj_step's kinematics, computed
before the step's last integration):
  * the decision is a sequence of `horizon` joint targets, one per control step; the torque of
    a step is the scripted controller's joint loop u = M (w^2 (target - q) - 2 w qd) + D qd (M
    at the observed pose), clipped to +-u_max and held over the step's 5 physics steps as the
    sim holds an action, so the rollouts apply exactly what the expert would send;
  * proposals: the last plan shifted by a step, and the scripted controller's IK target of
    this step moved on at its last rate; `samples` perturbations of each (Gaussian on 3 knots
    in the fork's x, y, z and yaw, mapped to the joints by the fork's Jacobian), rolled out
    with mujoco.rollout from the observed state;
  * cost per rollout, summed over its steps: the object's distance from the goal in the plane
    (weighted up toward the horizon), the fork's (its three capsules') gap to the object in
    the plane and height, the torques, and penalties for what the safety events count: joints
    near their stops, the elbow's and the forearm's capsules low over the table (they do not
    collide in the physics);
  * MPPI: the plan = the cost-weighted mean (exp(-(c - c_min) / lambda)) of the samples,
    `iters` times; the first target gives this step's torque.

Measured (docs/RESULTS.md, "Pusher", "An MPC expert"): on tuning seeds 2000-2019 it matches
the scripted controller (15 of 20 against 16), 90 ms per step alone on this machine; the
rollouts predict the sim to within 5% of a step's push (a test pins it). Not the task's expert.

    python -m sim_bridge.experts.pusher_mpc --first-seed 2000 --seeds 10
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field

import mujoco
import numpy as np
from mujoco import rollout

from ..tasks.base import gymnasium_asset

from .pusher_jacobian import ARM, PusherJacobian

TABLE_Z = -0.325
OBJECT_RADIUS = 0.05
CAPSULE_RADIUS = 0.02


def _seg_gap(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance (..., ) in the plane from points p (..., 2) to segments a-b (..., 2)."""
    ab = b - a
    t = np.clip(np.sum((p - a) * ab, axis=-1) / np.maximum(np.sum(ab * ab, axis=-1), 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)


def mpc_model() -> mujoco.MjModel:
    """pusher_v5.xml with sites on the fork's four ends and position sensors on them, the
    object, the elbow and the forearm capsule's end (the physics untouched)."""
    spec = mujoco.MjSpec.from_file(str(gymnasium_asset("pusher_v5.xml")))
    tips = spec.body("tips_arm")
    for name, pos in (("k_neg", [0.0, -0.1, 0.0]), ("k_pos", [0.0, 0.1, 0.0]),
                      ("p_neg", [0.1, -0.1, 0.0]), ("p_pos", [0.1, 0.1, 0.0])):
        tips.add_site(name=name, pos=pos)
    for name in ("k_neg", "k_pos", "p_neg", "p_pos"):
        spec.add_sensor(type=mujoco.mjtSensor.mjSENS_FRAMEPOS, objtype=mujoco.mjtObj.mjOBJ_SITE, objname=name)
    # The forearm capsule's end (fromto 0 .. 0.291 along the forearm's x, radius 0.05).
    spec.body("r_forearm_link").add_site(name="fa_end", pos=[0.291, 0.0, 0.0])
    for name in ("object", "r_elbow_flex_link"):
        spec.add_sensor(type=mujoco.mjtSensor.mjSENS_FRAMEPOS, objtype=mujoco.mjtObj.mjOBJ_BODY, objname=name)
    spec.add_sensor(type=mujoco.mjtSensor.mjSENS_FRAMEPOS, objtype=mujoco.mjtObj.mjOBJ_SITE, objname="fa_end")
    return spec.compile()


@dataclass
class PusherMPC:
    horizon: int = 10  # control steps (0.05 s each)
    samples: int = 16  # rollouts per proposal and iteration
    iters: int = 1
    sigma_xy: float = 0.02  # m: the knots' perturbation of the fork in the plane ...
    sigma_z: float = 0.01  # ... in height ...
    sigma_yaw: float = 0.1  # ... and in yaw (rad), mapped to the joints by the Jacobian
    lam: float = 0.02  # MPPI temperature (cost units)
    omega: float = 10.0  # PD: kp = M_ii omega^2, kv = 2 M_ii omega (M at the reference pose)
    u_max: float = 2.0
    w_goal: float = 1.0
    w_gap: float = 0.5
    w_u: float = 0.005
    w_track: float = 0.0  # the arm's distance (rad) at the horizon from the scripted target
    w_behind: float = 0.0  # the fork's gap to the object's back (on the goal line) ...
    behind: float = 0.03  # ... this far behind its centre (m)
    w_safe: float = 100.0
    elbow_min: float = TABLE_Z + 0.06 + 0.007  # the elbow's capsule (radius 0.06) clear of the table
    wrist_min: float = TABLE_Z + 0.05 + 0.007  # the forearm's capsule (0.05) at its end
    limit_margin: float = 0.03
    seed: int = 0
    early: bool = True  # MPC from the scripted descent on (else from its push on)
    extrapolate: float = 1.0  # the scripted proposal: its IK target moved on at its last rate
    name: str = "pusher_mpc"
    _model: mujoco.MjModel = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._model = mpc_model()
        self._data = mujoco.MjData(self._model)
        m = self._model
        self._spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self._nstate = mujoco.mj_stateSize(m, self._spec)
        self._range = m.jnt_range[:ARM].copy()
        self._obj0 = m.body("object").pos[:2].copy()
        self._goal0 = m.body("goal").pos[:2].copy()
        mujoco.mj_forward(m, self._data)
        full = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, self._data, full)
        mii = np.diag(full)[:ARM]
        self._kp = mii * self.omega ** 2
        self._kv = 2.0 * mii * self.omega
        self._tips = m.body("tips_arm").id
        self._joint_damping = m.dof_damping[:ARM].copy()
        self._mass = np.diag(mii)
        self._q_script_prev: np.ndarray | None = None
        self._script = PusherJacobian()
        self._rng = np.random.default_rng(self.seed)
        self._plan: np.ndarray | None = None
        self._obj_prev: np.ndarray | None = None
        self._pushing = False
        self.reset()

    def reset(self) -> None:
        self._script.reset()
        self._plan = None
        self._obj_prev = None
        self._q_script_prev = None
        self._pushing = False
        self._rng = np.random.default_rng(self.seed)

    def _state(self, q: np.ndarray, qd: np.ndarray, obj: np.ndarray, goal: np.ndarray,
               obj_vel: np.ndarray) -> np.ndarray:
        d = self._data
        mujoco.mj_resetData(self._model, d)
        d.qpos[:ARM] = q
        d.qvel[:ARM] = qd
        # The slides: obj_slidey then obj_slidex (and the goal's likewise). The observation's
        # body positions are mj_step's kinematics, from before its last physics step's
        # integration: the object is one timestep further on (0.5 mm at 0.05 m/s, which is 20%
        # of the push's force: the contact's force is steep in its depth).
        lag = self._model.opt.timestep
        d.qpos[ARM] = obj[1] - self._obj0[1] + lag * obj_vel[1]
        d.qpos[ARM + 1] = obj[0] - self._obj0[0] + lag * obj_vel[0]
        d.qvel[ARM] = obj_vel[1]
        d.qvel[ARM + 1] = obj_vel[0]
        d.qpos[ARM + 2] = goal[1] - self._goal0[1]
        d.qpos[ARM + 3] = goal[0] - self._goal0[0]
        s = np.zeros(self._nstate)
        mujoco.mj_getState(self._model, d, s, self._spec)
        return s

    def _pd(self, target: np.ndarray, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """The joint loop (the scripted controller's): u = M (w^2 (target - q) - 2 w qd) + D qd,
        M the arm's mass matrix at this step's observed pose (held over the horizon)."""
        w = self.omega
        acc = w * w * (target - q) - 2.0 * w * qd
        return np.clip(acc @ self._mass.T + self._joint_damping * qd, -self.u_max, self.u_max)

    def _set_mass(self, q: np.ndarray) -> None:
        m, d = self._model, self._data
        d.qpos[:ARM] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_crb(m, d)
        full = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, full)
        self._mass = full[:ARM, :ARM]

    def _rollout(self, s0: np.ndarray, plans: np.ndarray, goal: np.ndarray,
                 q_end: np.ndarray | None = None) -> np.ndarray:
        """Cost of each plan (n, horizon, 7) from state s0."""
        m = self._model
        n = plans.shape[0]
        state = np.tile(s0, (n, 1))
        cost = np.zeros(n)
        qadr = 1  # state layout: time, qpos, qvel, ...
        vadr = 1 + m.nq
        lo = self._range[:, 0] + self.limit_margin
        hi = self._range[:, 1] - self.limit_margin
        for t in range(self.horizon):
            q = state[:, qadr:qadr + ARM]
            qd = state[:, vadr:vadr + ARM]
            u = self._pd(plans[:, t], q, qd)
            st, sd = rollout.rollout(m, self._data, state, np.repeat(u[:, None, :], 5, axis=1))
            state = st[:, -1]
            s = sd[:, -1].reshape(n, 7, 3)
            k_neg, k_pos, p_neg, p_pos, obj, elbow, wrist = (s[:, i] for i in range(7))
            w = (t + 1) / self.horizon
            cost += w * self.w_goal * np.linalg.norm(obj[:, :2] - goal[:2], axis=1)
            gap = np.minimum(np.minimum(_seg_gap(obj[:, :2], k_neg[:, :2], k_pos[:, :2]),
                                        _seg_gap(obj[:, :2], k_neg[:, :2], p_neg[:, :2])),
                             _seg_gap(obj[:, :2], k_pos[:, :2], p_pos[:, :2]))
            if self.w_behind > 0:
                to_goal = goal[:2] - obj[:, :2]
                dirn = to_goal / np.maximum(np.linalg.norm(to_goal, axis=1, keepdims=True), 1e-9)
                back = obj[:, :2] - self.behind * dirn
                gap_b = np.minimum(np.minimum(_seg_gap(back, k_neg[:, :2], k_pos[:, :2]),
                                              _seg_gap(back, k_neg[:, :2], p_neg[:, :2])),
                                   _seg_gap(back, k_pos[:, :2], p_pos[:, :2]))
                cost += self.w_behind * gap_b
            fork_z = 0.25 * (k_neg[:, 2] + k_pos[:, 2] + p_neg[:, 2] + p_pos[:, 2])
            cost += self.w_gap * np.hypot(np.maximum(gap - OBJECT_RADIUS - CAPSULE_RADIUS, 0.0),
                                          fork_z - obj[:, 2])
            cost += self.w_u * np.sum(u * u, axis=1)
            qn = state[:, qadr:qadr + ARM]
            bad = np.sum(np.maximum(lo - qn, 0.0) + np.maximum(qn - hi, 0.0), axis=1)
            bad += np.maximum(self.elbow_min - elbow[:, 2], 0.0)
            bad += np.maximum(self.wrist_min - wrist[:, 2], 0.0)
            cost += self.w_safe * bad
        return cost

    def _task_map(self, q: np.ndarray) -> np.ndarray:
        """(7, 4): joint offsets for a fork offset (x, y, z, yaw), the fork held level (damped
        least squares on the fork's 6-D Jacobian at q)."""
        m, d = self._model, self._data
        d.qpos[:ARM] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        jp = np.zeros((3, m.nv))
        jr = np.zeros((3, m.nv))
        mujoco.mj_jacBody(m, d, jp, jr, self._tips)
        jac = np.vstack([jp[:, :ARM], jr[:, :ARM]])
        pinv = jac.T @ np.linalg.inv(jac @ jac.T + 1e-4 * np.eye(6))
        return pinv[:, [0, 1, 2, 5]]

    def _noise(self, n: int, task_map: np.ndarray) -> np.ndarray:
        scale = np.array([self.sigma_xy, self.sigma_xy, self.sigma_z, self.sigma_yaw])
        knots = self._rng.normal(0.0, 1.0, (n, 3, 4)) * scale
        x = np.linspace(0.0, 2.0, self.horizon)
        i = np.minimum(x.astype(int), 1)
        f = (x - i)[None, :, None]
        dx = knots[:, i] * (1 - f) + knots[:, i + 1] * f
        return dx @ task_map.T

    def act(self, observation: np.ndarray) -> np.ndarray:
        o = np.asarray(observation, dtype=np.float64)
        q, qd = o[:ARM], o[ARM:2 * ARM]
        obj, goal = o[17:20], o[20:23]
        dt = self._model.opt.timestep * 5
        obj_vel = np.zeros(2) if self._obj_prev is None else (obj[:2] - self._obj_prev) / dt
        self._obj_prev = obj[:2].copy()
        u_script = self._script.act(o)
        if not self._pushing and (self._script._pushing or (self.early and self._script._descending)):
            self._pushing = True
        if not self._pushing:
            return u_script
        q_script = self._script._q_ref
        assert q_script is not None
        rate = np.zeros(ARM) if self._q_script_prev is None else q_script - self._q_script_prev
        self._q_script_prev = q_script.copy()
        steps = np.arange(self.horizon)[:, None]
        scripted = q_script[None] + self.extrapolate * steps * rate[None]
        if self._plan is None:
            shifted = scripted
        else:
            shifted = np.concatenate([self._plan[1:], self._plan[-1:]])
        s0 = self._state(q, qd, obj, goal, obj_vel)
        self._last_s0 = s0
        self._set_mass(q)
        if self.iters == 0:
            self._plan = scripted
            return self._pd(scripted[0], q, qd)
        mean = shifted
        task_map = self._task_map(q)
        for it in range(self.iters):
            bases = [mean, scripted] if it == 0 else [mean]
            plans = [b[None] for b in bases]
            for b in bases:
                plans.append(b[None] + self._noise(self.samples, task_map))
            allp = np.concatenate(plans)
            c = self._rollout(s0, allp, goal, scripted[-1])
            if self.lam > 0:
                w = np.exp(-(c - c.min()) / self.lam)
                mean = np.tensordot(w / w.sum(), allp, axes=1)
            else:
                mean = allp[int(np.argmin(c))]
        self._plan = mean
        return self._pd(mean[0], q, qd)


def main(argv: list[str] | None = None) -> int:
    """Score this expert as eval-expert scores the task's: `success S of N` last."""
    from ..tasks import Pusher
    from .pusher_score import score

    p = argparse.ArgumentParser(description="score the experimental MPC Pusher expert over seeds")
    p.add_argument("--first-seed", type=int, default=2000)
    p.add_argument("--seeds", type=int, default=10)
    args = p.parse_args(argv)
    return score(Pusher(), PusherMPC(), args.first_seed, args.seeds)


if __name__ == "__main__":
    raise SystemExit(main())
