"""Pusher expert: a scripted Cartesian controller on MuJoCo's Jacobians, torque-capped.

From the observation alone (arm joints and velocities, object and goal positions), on its own
copy of pusher_v5.xml: forward kinematics at the observed joints, then mj_jac at the pusher
point on the wrist's fork (`tips_arm`: a bar across, two prongs forward; only these three
capsules touch the object). By default the pusher is the prong tip nearer the object.

Phases, chosen afresh every step from where the pusher point is (d = unit(goal - object)):
  * approach: to a point `standoff` behind the object on the goal line, lifted by `lift` while
    off that point (so the fork passes over the object), then down to FORK_Z;
  * push: the pusher pressed `depth` into the object on the goal line (less in the last 5 cm).
    The contact is soft: MuJoCo sizes its regulariser by the object's 8e-6 kg body mass
    (body_invweight0), so the push force is about 0.02 N per 4 cm of overlap and the object,
    on slides damped 0.5 N s/m, moves at most about 0.04-0.05 m/s. That caps what any pusher
    does in Pusher-v5's 100 steps (5 s): most objects start 0.18-0.35 m from the goal.
Rows of the task (damped least squares, weighted): the pusher's position; the fork level
(w_level) and, optionally, its yaw (w_yaw); the elbow kept above `elbow_min` (one-sided),
since a real arm's links would hit the table (they do not collide in pusher_v5.xml). Joints
whose position `brake_s` ahead is within `limit_margin` of a stop are frozen and the rest
solved again. Joint velocities become torques through each joint's damping plus an
inertia-scaled correction (a fixed gain is unstable at 20 Hz on the light wrist), clipped to
+-u_max.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from ..tasks.base import gymnasium_asset

ARM = 7
OBJECT_RADIUS = 0.05
BAR_RADIUS = 0.02
PRONG_Y = 0.1  # the prongs run along local x at y = +-0.1 from the bar's middle
OBJECT_Z = -0.275  # the object slides on the table at this height (its centre)
FORK_Z = -0.26  # the fork pushes this high: in the object's band, the forearm clear of the table


def _rotvec(r: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix (axis * angle)."""
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, r.reshape(-1))
    vel = np.zeros(3)
    mujoco.mju_quat2Vel(vel, quat, 1.0)
    return vel


def _frames(d: np.ndarray) -> list[np.ndarray]:
    """The two level frames with local x along d (local z up or down)."""
    out = []
    for sz in (1.0, -1.0):
        x = np.array([d[0], d[1], 0.0])
        z = np.array([0.0, 0.0, sz])
        out.append(np.column_stack([x, np.cross(z, x), z]))
    return out


@dataclass
class PusherJacobian:
    kp_pos: float = 10.0  # task-space gain (1/s): m/s per m of position error
    kp_rot: float = 3.0  # rad/s per rad of orientation error
    v_max: float = 1.0  # fingertip speed cap (m/s)
    kv: float = 0.5  # joint velocity loop: fraction of the velocity error closed per control step
    u_max: float = 1.0  # torque cap (N m): half the actuators' 2; the reward charges 0.1 |u|^2 per step
    damping: float = 0.05  # damped least squares
    standoff: float = 0.09  # approach point behind the object's centre (m)
    lift: float = 0.08  # approach height above the object while off the line (m)
    depth: float = 0.05  # how far the bar is pressed into the object while pushing (m)
    w_level: float = 0.5  # weight of keeping the fork level against its position
    w_yaw: float = 0.0  # weight of pointing the prongs along the push line
    # What touches the object: "prong" (a prong's tip), "bar" (its middle, w_yaw > 0), or
    # "corner" (an inner corner of the U: two contacts; w_yaw > 0).
    pusher: str = "prong"
    elbow_min: float = -0.2  # lowest elbow height (m): the table is at -0.325, the elbow's radius 0.06
    w_elbow: float = 3.0
    brake_s: float = 0.15  # look-ahead for the joint stops (s)
    limit_margin: float = 0.15  # rad: joints are kept this far inside their stops
    name: str = "pusher_jacobian"
    _model: mujoco.MjModel = field(init=False, repr=False)
    _data: mujoco.MjData = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._model = mujoco.MjModel.from_xml_path(str(gymnasium_asset("pusher_v5.xml")))
        self._data = mujoco.MjData(self._model)
        self._tips = self._model.body("tips_arm").id
        self._elbow = self._model.body("r_elbow_flex_link").id
        self._prong_tips = (self._model.geom("tip_arml").id, self._model.geom("tip_armr").id)
        self._joint_damping = self._model.dof_damping[:ARM].copy()
        self._period = self._model.opt.timestep * 5  # Pusher-v5's control period
        self._mass = np.zeros((self._model.nv, self._model.nv))
        self._range = self._model.jnt_range[:ARM].copy()
        self._pushing = False

    def reset(self) -> None:
        self._pushing = False

    def _target(self, tips: np.ndarray, obj: np.ndarray, goal: np.ndarray,
                contact: float = OBJECT_RADIUS + BAR_RADIUS) -> tuple[np.ndarray, np.ndarray]:
        """(pusher point's position, push direction) for this step; `contact`: the distance
        from the pusher point to the object's centre when they touch."""
        to_goal = goal[:2] - obj[:2]
        left = float(np.linalg.norm(to_goal))
        d = to_goal / left if left > 1e-9 else np.array([0.0, 1.0])
        rel = tips[:2] - obj[:2]
        along = float(rel @ d)  # negative: behind the object
        lateral = float(abs(rel @ np.array([-d[1], d[0]])))
        height = float(tips[2] - FORK_Z)
        behind = along < -contact + 0.03 and lateral < 0.04 and abs(height) < 0.03
        normal = np.array([-d[1], d[0]])
        off = float(rel @ normal)
        if self._pushing and (along > -contact + self.depth + 0.02 or abs(off) > 0.05 or along < -contact - 0.06):
            self._pushing = False
        if not self._pushing and behind:
            self._pushing = True
        if self._pushing:
            # The bar pressed `depth` into the object (the contact is soft: the push force grows
            # with the overlap), on the line through the object and the goal; less near the goal.
            depth = self.depth * min(1.0, max(left - 0.005, 0.0) / 0.05)
            xy = obj[:2] - d * (contact - depth)
            return np.array([xy[0], xy[1], FORK_Z]), d
        back = obj[:2] - d * self.standoff
        off_line = float(np.linalg.norm(tips[:2] - back))
        z = FORK_Z + (self.lift if off_line > 0.04 else 0.0)
        return np.array([back[0], back[1], z]), d

    def _corner(self, r_now: np.ndarray, obj: np.ndarray, goal: np.ndarray) -> tuple[float, np.ndarray]:
        """Which inner corner (+1: the +y prong's) and the fork's x axis that pushes along d."""
        to_goal = goal[:2] - obj[:2]
        n = float(np.linalg.norm(to_goal))
        d = to_goal / n if n > 1e-9 else np.array([0.0, 1.0])
        best: tuple[float, float, np.ndarray] | None = None
        for side in (1.0, -1.0):
            for sz in (1.0, -1.0):
                # With local z down the fork's y (and so the corner's side) is mirrored.
                turn = np.pi / 4 * side * sz
                x = np.array([np.cos(turn) * d[0] - np.sin(turn) * d[1],
                              np.sin(turn) * d[0] + np.cos(turn) * d[1]])
                r_des = _frames(x)[0 if sz > 0 else 1]
                err = float(np.linalg.norm(_rotvec(r_des @ r_now.T)))
                if best is None or err < best[0]:
                    best = (err, side, x)
        assert best is not None
        return best[1], best[2]

    def act(self, observation: np.ndarray) -> np.ndarray:
        o = np.asarray(observation, dtype=np.float64)
        q, qd = o[:ARM], o[ARM:2 * ARM]
        obj, goal = o[17:20], o[20:23]
        m, dat = self._model, self._data
        dat.qpos[:ARM] = q
        mujoco.mj_kinematics(m, dat)
        mujoco.mj_comPos(m, dat)
        jp = np.zeros((3, m.nv))
        jr = np.zeros((3, m.nv))
        r_now = dat.xmat[self._tips].reshape(3, 3)
        contact = OBJECT_RADIUS + BAR_RADIUS
        if self.pusher == "corner":
            # The object held in an inner corner of the U (against the bar and one prong): two
            # soft contacts push it, 45 degrees either side of d. The pusher point is where the
            # object's centre sits in that corner when both just touch.
            side, _ = self._corner(r_now, obj, goal)
            corner = np.array([BAR_RADIUS + OBJECT_RADIUS, side * (PRONG_Y - BAR_RADIUS - OBJECT_RADIUS), 0.0])
            point = dat.xpos[self._tips] + r_now @ corner
            contact = 0.0
        elif self.pusher == "bar":
            point = dat.xpos[self._tips].copy()
        else:
            # The prong tip nearer the object (a sphere of the bar's radius at its end).
            point = min((dat.geom_xpos[g].copy() for g in self._prong_tips),
                        key=lambda p: float(np.linalg.norm(p[:2] - obj[:2])))
        mujoco.mj_jac(m, dat, jp, jr, point, self._tips)
        je = np.zeros((3, m.nv))
        mujoco.mj_jacBody(m, dat, je, None, self._elbow)
        jac = np.vstack([jp[:, :ARM], jr[:, :ARM], je[2:3, :ARM]])

        target, d = self._target(point, obj, goal, contact)
        # Desired orientation: the fork level (local z vertical) with its bar (local y) across
        # the push line (local x along +-d), prongs pointing on from the forearm (not back at
        # it). The fork is symmetric about its x axis: of the two frames the nearer is taken.
        if self.pusher == "corner":
            _, x_des = self._corner(r_now, obj, goal)
        else:
            forearm = dat.xpos[self._tips] - dat.xpos[self._elbow]
            x_des = d if float(forearm[:2] @ d) >= 0 else -d
        e_rot = min(
            (_rotvec(r @ r_now.T) for r in _frames(x_des)), key=lambda e: float(np.linalg.norm(e))
        )
        v = self.kp_pos * (target - point)
        speed = float(np.linalg.norm(v))
        if speed > self.v_max:
            v *= self.v_max / speed
        # The elbow kept above elbow_min (the links do not collide in pusher_v5.xml, but a real
        # arm's would hit the table): a one-sided row, active only below it.
        elbow_z = float(dat.xpos[self._elbow][2])
        elbow_v = self.kp_pos * max(0.0, self.elbow_min - elbow_z)
        twist = np.concatenate([v, self.kp_rot * e_rot, [elbow_v]])
        # Weighted rows: position first, the fork level next, its yaw (bar across d) last.
        w = np.array([1.0, 1.0, 1.0, self.w_level, self.w_level, self.w_yaw,
                      self.w_elbow if elbow_z < self.elbow_min + 0.02 else 0.0])
        # Damped least squares that respects the joint stops: a joint near one of its ends whose
        # solution velocity points further out is frozen (its column dropped) and the rest
        # solved again, so that the other joints take up its share instead of the arm pressing
        # on the stop.
        lo = self._range[:, 0] + self.limit_margin
        hi = self._range[:, 1] - self.limit_margin
        # Where each joint will be in brake_s at its present speed: a fast joint is stopped early.
        ahead = q + qd * self.brake_s
        free = np.ones(ARM, dtype=bool)
        for _ in range(ARM):
            jw = w[:, None] * jac * free[None, :]
            jjt = jw @ jw.T + self.damping**2 * np.eye(len(w))
            qd_des = jw.T @ np.linalg.solve(jjt, w * twist)
            out = free & (((ahead <= lo) & (qd_des < 0)) | ((ahead >= hi) & (qd_des > 0)))
            if not out.any():
                break
            free &= ~out
        # Frozen joints are driven back inside by limit_margin.
        back = np.where(ahead < lo, lo - ahead, 0.0) + np.where(ahead > hi, hi - ahead, 0.0)
        qd_des = np.where(free, qd_des, 2.0 * back)
        # Velocity loop: the joint damping's torque at qd_des, plus a correction that would reach
        # qd_des in 1 / kv control periods given the joint's inertia (M's diagonal). A fixed gain
        # would be unstable at 20 Hz on the wrist, whose inertia is little more than its armature.
        mujoco.mj_crb(m, dat)
        mujoco.mj_fullM(m, dat, self._mass)
        inertia = np.diag(self._mass)[:ARM]
        u = self._joint_damping * qd_des + self.kv * inertia / self._period * (qd_des - qd)
        return np.clip(u, -self.u_max, self.u_max)
