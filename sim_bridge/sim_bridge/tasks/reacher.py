"""MuJoCo Reacher, step for step as Gymnasium's Reacher-v5.

The MJCF is the one in the gymnasium wheel; a control step is 2 physics steps of 0.01 s;
an episode is 50 steps with no termination; the reward is -|fingertip - target| - |a|^2
(Gymnasium's code uses a control weight of 1). The observation has 10 numbers:
cos q0, cos q1, sin q0, sin q1, target x, target y, qd0, qd1, (fingertip - target) x, y.
Resetting with seed s gives the state `gymnasium.make("Reacher-v5").reset(seed=s)` gives.
"""

from __future__ import annotations

import mujoco
import numpy as np

from .base import StepResult, clip_action, gymnasium_asset, seeded_rng


class Reacher:
    name = "reacher"
    obs_dim = 10
    act_dim = 2
    max_steps = 50
    frame_skip = 2
    link_lengths = (0.1, 0.11)  # shoulder to elbow, elbow to fingertip (reacher.xml)

    def __init__(self) -> None:
        self.model = mujoco.MjModel.from_xml_path(str(gymnasium_asset("reacher.xml")))
        self.data = mujoco.MjData(self.model)
        self.dt = self.model.opt.timestep * self.frame_skip
        self.action_low = self.model.actuator_ctrlrange[:, 0].copy()
        self.action_high = self.model.actuator_ctrlrange[:, 1].copy()
        self._fingertip = self.model.body("fingertip").id
        self._target = self.model.body("target").id
        self._rng = seeded_rng(0)

    def reset(self, seed: int) -> np.ndarray:
        self._rng = seeded_rng(seed)
        mujoco.mj_resetData(self.model, self.data)
        qpos = self._rng.uniform(low=-0.1, high=0.1, size=self.model.nq) + self.model.qpos0
        while True:
            goal = self._rng.uniform(low=-0.2, high=0.2, size=2)
            if np.linalg.norm(goal) < 0.2:
                break
        qpos[-2:] = goal
        qvel = self._rng.uniform(low=-0.005, high=0.005, size=self.model.nv)
        qvel[-2:] = 0
        self.data.qpos[:] = qpos
        self.data.qvel[:] = qvel
        mujoco.mj_forward(self.model, self.data)
        return self.observe()

    def observe(self) -> np.ndarray:
        theta = self.data.qpos[:2]
        return np.concatenate(
            [
                np.cos(theta),
                np.sin(theta),
                self.data.qpos[2:],
                self.data.qvel[:2],
                (self.data.xpos[self._fingertip] - self.data.xpos[self._target])[:2],
            ]
        )

    def distance(self) -> float:
        """Fingertip-to-target distance (m)."""
        return float(np.linalg.norm(self.data.xpos[self._fingertip] - self.data.xpos[self._target]))

    def step(self, action: np.ndarray) -> StepResult:
        a = clip_action(self, action)
        self.data.ctrl[:] = a
        mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)
        mujoco.mj_rnePostConstraint(self.model, self.data)
        reward = -self.distance() - float(np.square(a).sum())
        return StepResult(self.observe(), reward, False)
