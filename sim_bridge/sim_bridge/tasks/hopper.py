"""MuJoCo Hopper, step for step as Gymnasium's Hopper-v5.

The MJCF is the one in the gymnasium wheel; a control step is 4 physics steps of 0.002 s; up
to 1000 steps; the episode terminates when the hopper is unhealthy (z <= 0.7, |pitch| >= 0.2
or any of state[2:] outside (-100, 100)). Reward = forward velocity + 1 while healthy
- 1e-3 |a|^2. Observation (11): qpos[1:] and qvel clipped to +-10.
"""

from __future__ import annotations

import mujoco
import numpy as np

from .base import StepResult, clip_action, gymnasium_asset, seeded_rng


class Hopper:
    name = "hopper"
    obs_dim = 11
    act_dim = 3
    max_steps = 1000
    frame_skip = 4
    reset_noise_scale = 5e-3
    ctrl_cost_weight = 1e-3
    healthy_reward = 1.0

    def __init__(self) -> None:
        self.model = mujoco.MjModel.from_xml_path(str(gymnasium_asset("hopper.xml")))
        self.data = mujoco.MjData(self.model)
        self.dt = self.model.opt.timestep * self.frame_skip
        self.action_low = self.model.actuator_ctrlrange[:, 0].copy()
        self.action_high = self.model.actuator_ctrlrange[:, 1].copy()
        self._rng = seeded_rng(0)

    def reset(self, seed: int) -> np.ndarray:
        self._rng = seeded_rng(seed)
        mujoco.mj_resetData(self.model, self.data)
        s = self.reset_noise_scale
        qpos = self.model.qpos0 + self._rng.uniform(low=-s, high=s, size=self.model.nq)
        qvel = self._rng.uniform(low=-s, high=s, size=self.model.nv)
        self.data.qpos[:] = qpos
        self.data.qvel[:] = qvel
        mujoco.mj_forward(self.model, self.data)
        return self.observe()

    def observe(self) -> np.ndarray:
        return observation_of(self.data.qpos, self.data.qvel)

    def is_healthy(self) -> bool:
        return is_healthy(self.data.qpos, self.data.qvel)

    def step(self, action: np.ndarray) -> StepResult:
        a = clip_action(self, action)
        x_before = float(self.data.qpos[0])
        self.data.ctrl[:] = a
        mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)
        mujoco.mj_rnePostConstraint(self.model, self.data)
        x_velocity = (float(self.data.qpos[0]) - x_before) / self.dt
        healthy = self.is_healthy()
        reward = (
            x_velocity
            + self.healthy_reward * healthy
            - self.ctrl_cost_weight * float(np.square(a).sum())
        )
        return StepResult(self.observe(), reward, not healthy)


def observation_of(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    return np.concatenate([qpos[1:], np.clip(qvel, -10.0, 10.0)])


def is_healthy(qpos: np.ndarray, qvel: np.ndarray) -> bool:
    z, angle = float(qpos[1]), float(qpos[2])
    state = np.concatenate([qpos, qvel])[2:]
    return bool(
        np.all((state > -100.0) & (state < 100.0)) and z > 0.7 and -0.2 < angle < 0.2
    )
