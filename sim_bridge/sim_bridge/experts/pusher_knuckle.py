"""Pusher expert, experimental: the object pushed with a knuckle of the wrist's fork (the end of
the bar where a prong starts), by the IK and joint loop of experts/pusher_jacobian.py.

Why (measured, `python -m sim_bridge.experts.pusher_oracle`, docs/RESULTS.md "Pusher"): the
bar's and the prong's capsules end in the same sphere at the knuckle, so the knuckle pressed
into the object makes two contacts of the same depth with the same normal, and their forces
add up along it (the inner corner's two contacts stand at right angles: sqrt(2) of one, not 2).
A mocap fork pushes the object at 0.075 m/s with the knuckle 5 cm in (the inner corner: 0.055)
and 0.087 m/s at 5.8 cm (0.063); a sphere's push does not depend on the fork's yaw, and at 5 cm
it stands the knuckle 1.5 cm off the object's mid-height.

What it does (as pusher_jacobian, with the knuckle for the corner): the knuckle's sphere
`standoff` behind the object on the goal line, low at once where the way there and the fork
are clear of the object, else over it; pushing, the knuckle `overlap + lead` into the object on
the goal line, the overlap going to 0 over the last `slow_in` before the goal; the fork's
yaw held where the last step's solution has it within `yaw_free` of the knuckle's bisector on
d; the IK solution's rate fed forward to the joint loop.

Measured on seeds 2000-2029 (tuning): 10 of 30 within 5 cm (pusher_jacobian: 23 of 30). Where
it pushes with the knuckle deep (6 cm) it leaves the object within 0.5 cm of the goal; the
misses are poses the IK does not reach with the fork level and its yaw near the bisector (the
arm's reach near its base), where it trades the knuckle's depth for them. Not an expert of
its own: a candidate of the planner (experts/pusher_plan.py), level once and upright over a grid.

Upright (`upright=True`, issue 13): the bar upright and the knuckle at its bottom, the prongs
level and pointing back from the push (`upright_frame`), in place of the level fork. The
knuckle is then the fork's lowest point and the wrist stands 0.1 m above the push height, so
the forearm and the elbow clear the table behind an object near the arm's base, where a level
fork puts them on it or cannot get behind the object; and the sphere pushes alike at any yaw,
so the contact holds while the forearm turns from pointing back at the base to pointing out.
Reaching those objects, the arm swings round with the pan and lift saturated and the coupling
presses the upper-arm roll into its stop; `guard` pushes a joint off a stop it is within
`guard` of (`guard_ahead` s ahead at its speed) whatever the loop asks. Measured on the tuning
objects near the base (docs/RESULTS.md, "The upright knuckle"): home from 0.26-0.33 m with no
safety event on 8 of 18 at the first settings, 15 of 18 over a grid of them; the planner
(experts/pusher_plan.py) tries the grid where its other candidates fail.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np
from scipy.optimize import least_squares

from ..tasks.base import gymnasium_asset

from .pusher_jacobian import ARM, BAR_RADIUS, OBJECT_RADIUS, OBJECT_Z, PRONG_Y, _rot2, _rotvec, fork_frame

# The fork's capsules in the frame of tips_arm (pusher_v5.xml): the bar and the two prongs.
FORK_SEGMENTS = [
    (np.array([0.0, -PRONG_Y, 0.0]), np.array([0.0, PRONG_Y, 0.0])),
    (np.array([0.0, -PRONG_Y, 0.0]), np.array([0.1, -PRONG_Y, 0.0])),
    (np.array([0.0, PRONG_Y, 0.0]), np.array([0.1, PRONG_Y, 0.0])),
]


def _seg_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance from point p to the segment a-b."""
    ab = b - a
    t = float(np.clip((p - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * ab)))


def upright_frame(d: np.ndarray, side: float, face: float) -> np.ndarray:
    """The fork's orientation with its bar upright and the `side` knuckle at its bottom, the
    prongs level and turned `face` * 45 degrees off d (unit, in the plane): the knuckle's
    sphere is the fork's lowest point, so the wrist stands a bar's half-length (0.1 m) above
    the push height and the forearm and elbow clear the table where a level fork's do not."""
    x = _rot2(face * np.pi / 4, d)
    xv = np.array([x[0], x[1], 0.0])
    y = np.array([0.0, 0.0, -side])
    return np.column_stack([xv, y, np.cross(xv, y)])


def _rotz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class PusherKnuckle:
    overlap: float = 0.055  # pushing: the knuckle's sphere this far into the object (m)
    lead: float = 0.01  # push target: the knuckle this much deeper than `overlap` (m)
    standoff: float = 0.02  # approach point: the knuckle's sphere this far clear of the object (m)
    z_push: float = OBJECT_Z
    z_high: float = -0.19  # approach height: the fork's capsules clear the object's top (-0.225)
    clearance: float = 0.015  # the fork goes low only this clear of the object in the plane (m)
    descend_xy: float = 0.015  # within this of the approach point in the plane: go down (m)
    push_xy: float = 0.03  # push once this near the approach point in the plane (m) ...
    low_tol: float = 0.012  # ... and this near the push height (m)
    stop_at: float = 0.005  # the overlap goes to 0 as the object gets this near the goal (m) ...
    slow_in: float = 0.02  # ... over this last stretch (m)
    step_max: float = 0.4  # the IK goal at most this far from the knuckle (m)
    omega: float = 10.0  # joint loop's natural frequency (rad/s); critically damped
    feedforward: float = 1.0  # the IK solution's rate fed forward to the joint loop (0: none)
    u_max: float = 2.0  # torque cap (N m): the actuators' ctrlrange
    w_z: float = 3.0  # the height row's weight against the plane's (the overlap needs the height)
    w_rot: float = 0.15  # level rows' weight (m per rad) against the position rows
    w_yaw: float = 0.06  # yaw row's weight
    yaw_free: float = 0.3  # rad: the fork's yaw free within this of the knuckle's bisector on d
    elbow_min: float = -0.24  # lowest elbow height (m): the table is at -0.325
    limit_margin: float = 0.08  # rad: IK targets this far inside the joint ranges
    brake_s: float = 0.1  # look-ahead for the joint stops (s)
    w_elbow: float = 3.0
    nfev: int = 8  # IK evaluations per step (warm-started from the last step's solution)
    starts: int = 1  # IK starts per knuckle and face at an episode's first step
    # The bar upright, the knuckle at its bottom (upright_frame), in place of the level fork.
    upright: bool = False
    # A joint within this of a stop is pushed off it (`guard_torque`, N m) whatever the loop asks:
    # the saturated pan and lift swinging the arm round press the upper-arm roll into its stop
    # through the coupling (None: no guard).
    guard: float | None = None
    guard_torque: float = 1.0
    guard_ahead: float = 0.0  # s: the guard looks at the joint this far ahead at its speed
    name: str = "pusher_knuckle"
    _model: mujoco.MjModel = field(init=False, repr=False)
    _data: mujoco.MjData = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._model = mujoco.MjModel.from_xml_path(str(gymnasium_asset("pusher_v5.xml")))
        self._data = mujoco.MjData(self._model)
        self._tips = self._model.body("tips_arm").id
        self._elbow = self._model.body("r_elbow_flex_link").id
        self._range = self._model.jnt_range[:ARM].copy()
        self._joint_damping = self._model.dof_damping[:ARM].copy()
        self._dt = self._model.opt.timestep * 5
        self._mass = np.zeros((self._model.nv, self._model.nv))
        self._choice: tuple[float, float] | None = None
        self._q_ref: np.ndarray | None = None
        self._pushing = False
        self._descending = False

    def reset(self) -> None:
        self._choice = None
        self._q_ref = None
        self._pushing = False
        self._descending = False

    def _fork_clear(self, centre: np.ndarray, radius: float) -> bool:
        """The fork's three capsules (axes, in the plane, at the last _fk's pose) all farther
        than `radius` from `centre`."""
        pos = self._data.xpos[self._tips]
        r = self._data.xmat[self._tips].reshape(3, 3)
        for a, b in FORK_SEGMENTS:
            pa, pb = (pos + r @ a)[:2], (pos + r @ b)[:2]
            if _seg_dist(centre, pa, pb) <= radius:
                return False
        return True

    def _frame(self, d: np.ndarray, side: float, face: float) -> np.ndarray:
        return upright_frame(d, side, face) if self.upright else fork_frame(d, side, face)

    @staticmethod
    def knuckle(side: float) -> np.ndarray:
        """The knuckle in the fork's frame: the end of the bar where the `side` prong starts."""
        return np.array([0.0, side * PRONG_Y, 0.0])

    def _fk(self, q: np.ndarray, point: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        dat = self._data
        dat.qpos[:ARM] = q
        mujoco.mj_kinematics(self._model, dat)
        r = dat.xmat[self._tips].reshape(3, 3).copy()
        return dat.xpos[self._tips] + r @ point, r

    def _residual(self, q: np.ndarray, point: np.ndarray, target: np.ndarray,
                  r_des: np.ndarray) -> np.ndarray:
        at, r = self._fk(q, point)
        e_rot = _rotvec(r_des @ r.T)
        elbow_z = float(self._data.xpos[self._elbow][2])
        err = at - target
        err[2] *= self.w_z
        return np.concatenate([
            err, self.w_rot * e_rot[:2], [self.w_yaw * e_rot[2]],
            [self.w_elbow * max(0.0, self.elbow_min - elbow_z)],
        ])

    def _ik(self, q0: np.ndarray, point: np.ndarray, target: np.ndarray, r_des: np.ndarray,
            nfev: int) -> tuple[np.ndarray, float]:
        """Bounded least squares (scipy's trust-region reflective) on the knuckle's position,
        the fork's level and yaw and the elbow's height; (joints, cost)."""
        lo = self._range[:, 0] + self.limit_margin
        hi = self._range[:, 1] - self.limit_margin
        sol = least_squares(self._residual, np.clip(q0, lo + 1e-9, hi - 1e-9), bounds=(lo, hi),
                            args=(point, target, r_des), max_nfev=nfev, diff_step=1e-4)
        return sol.x, float(sol.fun @ sol.fun)

    def _start(self, q: np.ndarray, obj: np.ndarray, d: np.ndarray) -> None:
        """The episode's first step: which knuckle and face, and a posture for the approach
        point, the best of several starts of the IK."""
        rng = np.random.default_rng(0)
        lo = self._range[:, 0] + self.limit_margin
        hi = self._range[:, 1] - self.limit_margin
        reach = OBJECT_RADIUS + BAR_RADIUS
        pre = obj[:2] - d * (reach + self.standoff)
        target = np.array([pre[0], pre[1], self.z_push])
        best: tuple[float, tuple[float, float], np.ndarray] | None = None
        for side in (1.0, -1.0):
            for face in (1.0, -1.0):
                r_des = self._frame(-d, side, face)
                for k in range(self.starts):
                    q0 = q if k == 0 else rng.uniform(lo, hi)
                    qs, cost = self._ik(q0, self.knuckle(side), target, r_des, 40)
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
        # The knuckle pushes along its outward bisector, the inner corner's reversed. Its
        # sphere pushes the same at any yaw: the yaw is held where the last step's solution
        # has it, within yaw_free of that bisector on d (past it a capsule turns to the object).
        r_des = self._frame(-d, side, face)
        _, r_ref = self._fk(self._q_ref, np.zeros(3))
        e_yaw = float(_rotvec(r_des @ r_ref.T)[2])
        r_des = _rotz(-float(np.clip(e_yaw, -self.yaw_free, self.yaw_free))) @ r_des
        kn = self.knuckle(side)
        point, _ = self._fk(q, kn)

        reach = OBJECT_RADIUS + BAR_RADIUS
        pre = obj[:2] - d * (reach + self.standoff)
        rel = point[:2] - obj[:2]
        along = float(rel @ d)
        across = float(rel @ np.array([-d[1], d[0]]))
        low = abs(point[2] - self.z_push) < self.low_tol
        if self._pushing and (abs(across) > 0.03 or along < -reach - self.standoff - 0.03 or not low):
            self._pushing = False
        if not self._pushing and low and float(np.linalg.norm(point[:2] - pre)) < self.push_xy:
            self._pushing = True
        if self._pushing:
            # The overlap goes to 0 over the last stretch so that the object stops on the goal.
            depth = (self.overlap + self.lead) * float(np.clip((left - self.stop_at) / self.slow_in, 0.0, 1.0))
            xy = obj[:2] - d * (reach - depth)
            target = np.array([xy[0], xy[1], self.z_push])
        else:
            # Down at once where the knuckle's straight way to the approach point, and the
            # fork now, stay clear of the object in the plane; else over it at z_high.
            clear = (_seg_dist(obj[:2], point[:2], pre) > reach + self.clearance
                     and self._fork_clear(obj[:2], reach + self.clearance))
            off = float(np.linalg.norm(point[:2] - pre))
            if off < self.descend_xy:
                self._descending = True
            elif off > 2 * self.descend_xy:
                self._descending = False
            near = self._descending or clear
            target = np.array([pre[0], pre[1], self.z_push if near else self.z_high])
            if not near and point[2] < self.z_high - 0.02:
                # Low and off the approach point: up first (the fork would sweep the object).
                target = np.array([point[0], point[1], self.z_high])
        step = target - point
        n = float(np.linalg.norm(step))
        if n > self.step_max:
            target = point + step * (self.step_max / n)
        q_prev = self._q_ref
        q_des, _ = self._ik(q_prev, kn, target, r_des, self.nfev)
        self._q_ref = q_des
        qd_des = self.feedforward * (q_des - q_prev) / self._dt

        m, dat = self._model, self._data
        dat.qpos[:ARM] = q
        dat.qvel[:] = 0.0
        dat.qvel[:ARM] = qd
        mujoco.mj_forward(m, dat)
        mujoco.mj_fullM(m, dat, self._mass)
        mass = self._mass[:ARM, :ARM]
        w = self.omega
        acc = w * w * (q_des - q) + 2.0 * w * (qd_des - qd)
        # A joint that would reach its stop within brake_s at its present speed is braked.
        ahead = q + qd * self.brake_s
        near_stop = ((ahead < self._range[:, 0] + 0.02) & (qd < 0)) | ((ahead > self._range[:, 1] - 0.02) & (qd > 0))
        acc = np.where(near_stop, np.minimum(acc * np.sign(qd), 0.0) * np.sign(qd) - qd / self.brake_s, acc)
        u = mass @ acc + self._joint_damping * qd + dat.qfrc_bias[:ARM]
        # The brake above shapes the acceleration, so a joint pressed into its stop at rest (qd
        # near 0) or by the coupling once other joints' torques clip escapes it; the guard acts on
        # the joint's own torque.
        if self.guard is not None:
            at = q + qd * self.guard_ahead
            u = np.where(at > self._range[:, 1] - self.guard, np.minimum(u, -self.guard_torque), u)
            u = np.where(at < self._range[:, 0] + self.guard, np.maximum(u, self.guard_torque), u)
        return np.clip(u, -self.u_max, self.u_max)
