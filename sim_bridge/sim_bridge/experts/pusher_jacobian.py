"""Pusher expert: the object held in an inner corner of the wrist's fork, by inverse kinematics on
MuJoCo's Jacobians and a joint-space computed-torque loop, torque-capped at the env's ctrlrange.

Why a corner (measured, docs/RESULTS.md "Pusher"): the object's contacts are soft in force,
because MuJoCo sizes a contact's regulariser by the bodies' `body_invweight0`, and the object's
body mass is 7.9e-6 kg (the 0.04 armature of its slides does not count there). One contact
pressed 5 cm into the object pushes it with about 0.02 N, and its slides' damping (0.5 N s/m)
caps its speed at about 0.04 m/s: 0.20 m in the episode's 5 s even when pressed from the first
step, less than most seeds need (the object starts 0.17-0.34 m from the goal, success is within
0.05 m). Two contacts push twice as hard: the fork's U has two inner corners (bar and prong, at
right angles), and the object held in one, pushed along the corner's bisector, moves at up to
0.07 m/s. The fork is kept at the object's mid-height (z -0.275), where a capsule can be pressed
deepest (at -0.26 the contact's normal turns vertical past 5.5 cm of overlap).

From the observation alone (arm joints and velocities, object and goal positions), on the
expert's own copy of pusher_v5.xml, every step:
  * d = unit(goal - object); the corner (which prong's, fork face up or down) is chosen at an
    episode's first step, from IK of the approach pose, and kept;
  * approach: the corner point (where the object's centre sits when pressed `s` from both the
    bar's and the prong's axes) `standoff` behind the object on the goal line, at `z_high` (the
    fork clear of the object's top) until within `descend_xy` of that point in the plane, then
    down to the object's mid-height; push (once there): the corner point `lead` ahead of the
    object's centre along d, moved off the bisector so that the two contacts' normal forces
    add up along d at the fork's present yaw (the arm's kinematics rarely give the bisector's);
  * inverse kinematics: bounded least squares (scipy's trust-region reflective, joints
    `limit_margin` inside their ranges) on the corner point's position, the fork's level
    (`w_rot`) and yaw (`w_yaw`) and the elbow above `elbow_min` (its capsule clear of the
    table), warm-started from the last step's solution;
  * torques: u = M (w^2 (q* - q) - 2 w qd) + D qd + qfrc_bias, with M, D and the bias of the
    model at the observed state; a joint that would reach its stop within `brake_s` is braked;
    clipped to +-u_max (the ctrlrange).
Measured (seeds 1000-1099): 65 of 100 within 5 cm of the goal, no safety event; the misses are
objects the arm reaches late or not at all with the fork level and the elbow clear of the
table, and the farthest objects (docs/RESULTS.md, "Pusher").
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np
from scipy.optimize import least_squares

from ..tasks.base import gymnasium_asset

ARM = 7
OBJECT_RADIUS = 0.05
BAR_RADIUS = 0.02
PRONG_Y = 0.1  # the prongs run along the fork's local x at y = +-0.1 from the bar's middle
OBJECT_Z = -0.275  # the object's centre (it slides on the table at this height)


def _rotvec(r: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix (axis * angle)."""
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, r.reshape(-1))
    vel = np.zeros(3)
    mujoco.mju_quat2Vel(vel, quat, 1.0)
    return vel


def _rot2(a: float, v: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def fork_frame(d: np.ndarray, side: float, face: float) -> np.ndarray:
    """The fork's orientation that pushes along d (unit, in the plane) with its `side` corner
    (+1: the +y prong's) and its local z along `face` (+1 up, -1 down): level, bisector on d.
    In the fork's frame the corner pushes along (1, -side)/sqrt(2)."""
    x = _rot2(side * face * np.pi / 4, d)
    xv = np.array([x[0], x[1], 0.0])
    z = np.array([0.0, 0.0, face])
    return np.column_stack([xv, np.cross(z, xv), z])


@dataclass
class PusherJacobian:
    s: float = 0.012  # pressed: the object's centre this far from the bar's and the prong's axes (m)
    lead: float = 0.01  # push target: the corner point this far ahead of the object's centre (m)
    standoff: float = 0.035  # approach point: the corner point this far behind the object (m)
    z_push: float = OBJECT_Z
    z_high: float = -0.19  # approach height: the fork's capsules clear the object's top (-0.225)
    descend_xy: float = 0.015  # within this of the approach point in the plane: go down (m)
    push_xy: float = 0.045  # push once this near the approach point in the plane (m) ...
    low_tol: float = 0.025  # ... and this near the push height (m)
    step_max: float = 0.4  # the IK goal at most this far from the corner point (m)
    omega: float = 10.0  # joint loop's natural frequency (rad/s); critically damped
    u_max: float = 2.0  # torque cap (N m): the actuators' ctrlrange
    damping: float = 0.02  # damped least squares
    w_rot: float = 0.15  # level rows' weight (m per rad) against the position rows
    w_yaw: float = 0.06  # yaw row's weight (approach)
    w_yaw_push: float = 0.06  # ... and while pushing
    elbow_min: float = -0.24  # lowest elbow height (m): the table is at -0.325
    limit_margin: float = 0.08  # rad: IK targets this far inside the joint ranges
    brake_s: float = 0.1  # look-ahead for the joint stops (s)
    w_elbow: float = 3.0
    nfev: int = 8  # IK evaluations per step (warm-started from the last step's solution)
    starts: int = 1  # IK starts per corner and face at an episode's first step
    name: str = "pusher_jacobian"
    _model: mujoco.MjModel = field(init=False, repr=False)
    _data: mujoco.MjData = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._model = mujoco.MjModel.from_xml_path(str(gymnasium_asset("pusher_v5.xml")))
        self._data = mujoco.MjData(self._model)
        self._tips = self._model.body("tips_arm").id
        self._elbow = self._model.body("r_elbow_flex_link").id
        self._range = self._model.jnt_range[:ARM].copy()
        self._joint_damping = self._model.dof_damping[:ARM].copy()
        self._mass = np.zeros((self._model.nv, self._model.nv))
        self._choice: tuple[float, float] | None = None
        self._q_ref: np.ndarray | None = None
        self._w_yaw_now = self.w_yaw
        self._pushing = False
        self._descending = False

    def reset(self) -> None:
        self._choice = None
        self._q_ref = None
        self._pushing = False
        self._descending = False

    def _command(self, q: np.ndarray, q_des: np.ndarray) -> np.ndarray:
        """The joint loop's target from the IK's solution (a subclass may shape the way there)."""
        return q_des

    def _corner(self, side: float, d_fork: np.ndarray | None = None) -> np.ndarray:
        """The corner point in the fork's frame: where the object's centre sits when the two
        contacts' normal forces add up along d_fork (d in the fork's frame; None: the
        bisector). The bar pushes along the fork's +x, the prong along -side y, each with a
        force that grows with its overlap (0.07 - the centre's distance from its axis)."""
        full = OBJECT_RADIUS + BAR_RADIUS - self.s
        r_bar, r_prong = full, full
        if d_fork is not None:
            a, b = max(float(d_fork[0]), 0.0), max(float(-side * d_fork[1]), 0.0)
            big = max(a, b, 1e-9)
            r_bar, r_prong = full * a / big, full * b / big
        s_bar = OBJECT_RADIUS + BAR_RADIUS - r_bar
        s_prong = OBJECT_RADIUS + BAR_RADIUS - r_prong
        return np.array([s_bar, side * (PRONG_Y - s_prong), 0.0])

    def _fk(self, q: np.ndarray, corner: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        dat = self._data
        dat.qpos[:ARM] = q
        mujoco.mj_kinematics(self._model, dat)
        r = dat.xmat[self._tips].reshape(3, 3).copy()
        return dat.xpos[self._tips] + r @ corner, r

    def _residual(self, q: np.ndarray, corner: np.ndarray, target: np.ndarray,
                  r_des: np.ndarray) -> np.ndarray:
        point, r = self._fk(q, corner)
        e_rot = _rotvec(r_des @ r.T)
        elbow_z = float(self._data.xpos[self._elbow][2])
        return np.concatenate([
            point - target, self.w_rot * e_rot[:2], [self._w_yaw_now * e_rot[2]],
            [self.w_elbow * max(0.0, self.elbow_min - elbow_z)],
        ])

    def _ik(self, q0: np.ndarray, corner: np.ndarray, target: np.ndarray, r_des: np.ndarray,
            nfev: int) -> tuple[np.ndarray, float]:
        """Bounded least squares (scipy's trust-region reflective) on the corner point's
        position, the fork's level and yaw and the elbow's height; (joints, cost)."""
        lo = self._range[:, 0] + self.limit_margin
        hi = self._range[:, 1] - self.limit_margin
        sol = least_squares(self._residual, np.clip(q0, lo + 1e-9, hi - 1e-9), bounds=(lo, hi),
                            args=(corner, target, r_des), max_nfev=nfev, diff_step=1e-4)
        return sol.x, float(sol.fun @ sol.fun)

    def _start(self, q: np.ndarray, obj: np.ndarray, d: np.ndarray) -> None:
        """The episode's first step: which corner and face, and a posture for the approach
        point, the best of several starts of the IK."""
        self._w_yaw_now = self.w_yaw
        rng = np.random.default_rng(0)
        lo = self._range[:, 0] + self.limit_margin
        hi = self._range[:, 1] - self.limit_margin
        pre = obj[:2] - d * self.standoff
        target = np.array([pre[0], pre[1], self.z_push])
        best: tuple[float, tuple[float, float], np.ndarray] | None = None
        for side in (1.0, -1.0):
            for face in (1.0, -1.0):
                for k in range(self.starts):
                    q0 = q if k == 0 else rng.uniform(lo, hi)
                    qs, cost = self._ik(q0, self._corner(side), target, fork_frame(d, side, face), 40)
                    if best is None or cost < best[0]:
                        best = (cost, (side, face), qs)
        assert best is not None
        self._choice, self._q_ref = best[1], best[2]

    def act(self, observation: np.ndarray) -> np.ndarray:
        o = np.asarray(observation, dtype=np.float64)
        q, qd = o[:ARM], o[ARM:2 * ARM]
        obj, goal = o[17:20], o[20:23]
        to_goal = goal[:2] - obj[:2]
        left = float(np.linalg.norm(to_goal))
        d = to_goal / left if left > 1e-9 else np.array([1.0, 0.0])
        if self._choice is None or self._q_ref is None:
            self._start(q, obj, d)
        assert self._choice is not None and self._q_ref is not None
        side, face = self._choice
        r_des = fork_frame(d, side, face)
        _, r_now = self._fk(q, np.zeros(3))
        # Steer (the corner point off the bisector) only while pushing: the approach point
        # stays put while the fork turns.
        if self._pushing:
            corner = self._corner(side, r_now.T @ np.array([d[0], d[1], 0.0]))
        else:
            corner = self._corner(side)
        point, _ = self._fk(q, corner)

        pre = obj[:2] - d * self.standoff
        rel = point[:2] - obj[:2]
        along = float(rel @ d)
        across = float(rel @ np.array([-d[1], d[0]]))
        low = abs(point[2] - self.z_push) < self.low_tol
        if self._pushing and (abs(across) > 0.03 or along < -self.standoff - 0.03 or not low):
            self._pushing = False
        if not self._pushing and low and float(np.linalg.norm(point[:2] - pre)) < self.push_xy:
            self._pushing = True
        if self._pushing:
            # Slow down in the last 2 cm so that the object stops on the goal.
            lead = self.lead * min(1.0, left / 0.02)
            xy = obj[:2] + d * lead
            target = np.array([xy[0], xy[1], self.z_push])
        else:
            off = float(np.linalg.norm(point[:2] - pre))
            if off < self.descend_xy:
                self._descending = True
            elif off > 2 * self.descend_xy:
                self._descending = False
            near = self._descending
            target = np.array([pre[0], pre[1], self.z_push if near else self.z_high])
            if not near and point[2] < self.z_high - 0.02:
                # Low and off the approach point: up first (the fork would sweep the object).
                target = np.array([point[0], point[1], self.z_high])
        step = target - point
        n = float(np.linalg.norm(step))
        if n > self.step_max:
            target = point + step * (self.step_max / n)
        self._w_yaw_now = self.w_yaw_push if self._pushing else self.w_yaw
        q_des, _ = self._ik(self._q_ref, corner, target, r_des, self.nfev)
        self._q_ref = q_des
        q_des = self._command(q, q_des)

        m, dat = self._model, self._data
        dat.qpos[:ARM] = q
        dat.qvel[:] = 0.0
        dat.qvel[:ARM] = qd
        mujoco.mj_forward(m, dat)
        mujoco.mj_fullM(m, dat, self._mass)
        mass = self._mass[:ARM, :ARM]
        w = self.omega
        acc = w * w * (q_des - q) - 2.0 * w * qd
        # A joint that would reach its stop within brake_s at its present speed is braked.
        ahead = q + qd * self.brake_s
        near_stop = ((ahead < self._range[:, 0] + 0.02) & (qd < 0)) | ((ahead > self._range[:, 1] - 0.02) & (qd > 0))
        acc = np.where(near_stop, np.minimum(acc * np.sign(qd), 0.0) * np.sign(qd) - qd / self.brake_s, acc)
        u = mass @ acc + self._joint_damping * qd + dat.qfrc_bias[:ARM]
        return np.clip(u, -self.u_max, self.u_max)
