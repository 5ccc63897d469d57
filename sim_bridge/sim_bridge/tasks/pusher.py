"""MuJoCo Pusher, step for step as Gymnasium's Pusher-v5: a 7-DoF arm pushes a cylinder to a goal.

The MJCF is `pusher_v5.xml` from the gymnasium wheel; a control step is 5 physics steps of 0.01 s
(20 Hz); an episode is 100 steps with no termination. Reward (the control cost on the action as
given, unclipped, as Gymnasium charges it) = -0.5 |object - tips| -
|object - goal| - 0.1 |a|^2. Observation (23): qpos[:7], qvel[:7] of the arm, then the body
positions of `tips_arm`, `object` and `goal` (3 each). Resetting with seed s gives the state
`gymnasium.make("Pusher-v5").reset(seed=s)` gives: the object uniform in x [-0.3, 0],
y [-0.2, 0.2] about its body origin, at least 0.17 m from the goal, which stays at the origin of
its slides; arm velocities uniform in +-0.005.

Beyond Gymnasium, `safety()` reports the arm's safety events after a step (see SafetyEvents).
"""

from __future__ import annotations

import mujoco
import numpy as np

from .base import StepResult, clip_action, gymnasium_asset, seeded_rng
from .safety import SafetyEvents

ARM_JOINTS = 7


class Pusher:
    name = "pusher"
    obs_dim = 23
    act_dim = 7
    max_steps = 100
    frame_skip = 5
    reward_near_weight = 0.5
    reward_dist_weight = 1.0
    reward_control_weight = 0.1
    success_radius = 0.05  # object within this of the goal on the table at the end = success (m)
    # A joint counts as at its limit when it is this far past the end of its range (rad). The
    # limits are soft (about 7e-4 rad past the stop per N m pressing on it), and the elbow and
    # wrist flex start at exactly their upper end (0): resting there drifts < 2e-5 past it.
    joint_limit_tolerance = 1e-4

    def __init__(self) -> None:
        self.model = mujoco.MjModel.from_xml_path(str(gymnasium_asset("pusher_v5.xml")))
        self.data = mujoco.MjData(self.model)
        self.dt = self.model.opt.timestep * self.frame_skip
        self.action_low = self.model.actuator_ctrlrange[:, 0].copy()
        self.action_high = self.model.actuator_ctrlrange[:, 1].copy()
        self._tips = self.model.body("tips_arm").id
        self._object = self.model.body("object").id
        self._goal = self.model.body("goal").id
        self._init_qpos = self.data.qpos.copy()
        self._rng = seeded_rng(0)
        self._safety = _SafetyChecker(self.model, self.data)

    def reset(self, seed: int) -> np.ndarray:
        self._rng = seeded_rng(seed)
        mujoco.mj_resetData(self.model, self.data)
        qpos = self._init_qpos.copy()
        goal = np.zeros(2)
        while True:
            cylinder = np.concatenate(
                [self._rng.uniform(low=-0.3, high=0, size=1), self._rng.uniform(low=-0.2, high=0.2, size=1)]
            )
            if np.linalg.norm(cylinder - goal) > 0.17:
                break
        qpos[-4:-2] = cylinder
        qpos[-2:] = goal
        qvel = self._rng.uniform(low=-0.005, high=0.005, size=self.model.nv)
        qvel[-4:] = 0
        self.data.qpos[:] = qpos
        self.data.qvel[:] = qvel
        mujoco.mj_forward(self.model, self.data)
        return self.observe()

    def observe(self) -> np.ndarray:
        return np.concatenate(
            [
                self.data.qpos[:ARM_JOINTS],
                self.data.qvel[:ARM_JOINTS],
                self.data.xpos[self._tips],
                self.data.xpos[self._object],
                self.data.xpos[self._goal],
            ]
        )

    def distance(self) -> float:
        """Object-to-goal distance on the table (m): the success measure. The reward's distance
        is 3-D and includes the constant 4.8 cm between the object's centre (z -0.275) and
        the goal disc (z -0.323): within 5 cm in 3-D would mean within 1.4 cm on the table."""
        return float(np.linalg.norm((self.data.xpos[self._object] - self.data.xpos[self._goal])[:2]))

    def success(self) -> bool:
        return self.distance() < self.success_radius

    def step(self, action: np.ndarray) -> StepResult:
        a = clip_action(self, action)
        # Gymnasium charges the action as given (MuJoCo clips it to the ctrlrange itself).
        raw = np.asarray(action, dtype=np.float64).reshape(-1)
        self.data.ctrl[:] = a
        mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)
        mujoco.mj_rnePostConstraint(self.model, self.data)
        near = np.linalg.norm(self.data.xpos[self._object] - self.data.xpos[self._tips])
        dist = np.linalg.norm(self.data.xpos[self._object] - self.data.xpos[self._goal])
        reward = (
            -dist * self.reward_dist_weight
            - float(np.square(raw).sum()) * self.reward_control_weight
            - near * self.reward_near_weight
        )
        return StepResult(self.observe(), float(reward), False)

    def safety(self) -> SafetyEvents:
        """The arm's safety events in the current state (call after `step`)."""
        return self._safety.check(self.joint_limit_tolerance)


class _SafetyChecker:
    """Joint limits, arm-table and arm-arm contacts, and the object off the table.

    Contacts are measured geometrically (mj_geomDistance < 0) on every arm geom, not only the
    few that collide in the physics (in pusher_v5.xml only the three wrist capsules do): a
    real arm's links all hit things. Pairs that cannot or always touch are left out, as a
    robot's allowed-collision matrix does: geoms of one link or of a link and its parent (a link:
    a body and the bodies at its origin, which only add joints there), and pairs that already
    touch at the reference pose (qpos0), e.g. the base pillar, which stands through the table.
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self.model = model
        self.data = data
        table = model.geom("table").id
        self._table = table
        size = model.geom_size[table]
        pos = model.geom_pos[table]
        self._table_lo = pos[:2] - size[:2]
        self._table_hi = pos[:2] + size[:2]
        self._object = model.body("object").id
        arm_bodies = set()
        for j in range(ARM_JOINTS):
            arm_bodies.add(int(model.jnt_bodyid[j]))
        # Bodies of the arm: the jointed ones and everything below them.
        arm = [b for b in range(model.nbody) if self._below(b, arm_bodies)]
        geoms = [g for g in range(model.ngeom) if int(model.geom_bodyid[g]) in arm]
        ref = mujoco.MjData(model)
        mujoco.mj_forward(model, ref)
        self._limited = [j for j in range(ARM_JOINTS) if model.jnt_limited[j]]
        self._qadr = np.array([model.jnt_qposadr[j] for j in self._limited])
        self._range = model.jnt_range[self._limited]
        self._table_pairs = [g for g in geoms if self._distance(ref, g, table) >= 0]
        self._self_pairs = []
        for i, g1 in enumerate(geoms):
            for g2 in geoms[i + 1:]:
                l1, l2 = self._link(int(model.geom_bodyid[g1])), self._link(int(model.geom_bodyid[g2]))
                if l1 == l2 or self._link(int(model.body_parentid[l1])) == l2 or self._link(
                    int(model.body_parentid[l2])
                ) == l1:
                    continue
                if self._distance(ref, g1, g2) >= 0:
                    self._self_pairs.append((g1, g2))

    def _link(self, body: int) -> int:
        """The link a body belongs to: bodies at their parent's origin (pos 0, one more joint
        at the same place, e.g. the wrist's flex and roll) are one link with their parent."""
        while body > 0 and not np.any(self.model.body_pos[body]):
            body = int(self.model.body_parentid[body])
        return body

    def _below(self, body: int, roots: set[int]) -> bool:
        while body > 0:
            if body in roots:
                return True
            body = int(self.model.body_parentid[body])
        return False

    def _distance(self, data: mujoco.MjData, g1: int, g2: int) -> float:
        return float(mujoco.mj_geomDistance(self.model, data, g1, g2, 0.05, None))

    def check(self, tolerance: float) -> SafetyEvents:
        q = self.data.qpos[self._qadr]
        at_limit = (q < self._range[:, 0] - tolerance) | (q > self._range[:, 1] + tolerance)
        table = sum(1 for g in self._table_pairs if self._distance(self.data, g, self._table) < 0)
        self_ = sum(1 for g1, g2 in self._self_pairs if self._distance(self.data, g1, g2) < 0)
        xy = self.data.xpos[self._object][:2]
        off = bool(np.any(xy < self._table_lo) or np.any(xy > self._table_hi))
        return SafetyEvents(
            joint_limit_hits=int(at_limit.sum()),
            arm_contacts=table + self_,
            object_off_table=off,
        )
