"""The interface every task implements: a new robot is one new file behind this Protocol."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import mujoco
import numpy as np


@dataclass(frozen=True)
class StepResult:
    """What one control step returns."""

    observation: np.ndarray
    reward: float
    terminated: bool  # the task ended itself (e.g. Hopper fell); not set at the step limit


@runtime_checkable
class Task(Protocol):
    """A MuJoCo task at the granularity of control steps.

    `reset(seed)` starts an episode and returns the first observation; `step(action)` applies one
    command (clipped to the actuator bounds), advances the physics by one control period and
    returns the next observation, the reward and whether the task terminated. An episode also
    ends after `max_steps` steps (truncation), which the caller counts.
    """

    name: str
    obs_dim: int
    act_dim: int
    max_steps: int
    dt: float  # seconds of simulated time per control step
    action_low: np.ndarray
    action_high: np.ndarray
    model: mujoco.MjModel
    data: mujoco.MjData

    def reset(self, seed: int) -> np.ndarray: ...

    def observe(self) -> np.ndarray: ...

    def step(self, action: np.ndarray) -> StepResult: ...


def gymnasium_asset(name: str) -> Path:
    """Path of an MJCF file shipped in the gymnasium wheel (without importing gymnasium.envs)."""
    import importlib.util

    spec = importlib.util.find_spec("gymnasium")
    if spec is None or spec.origin is None:
        raise FileNotFoundError("gymnasium is not installed: its wheel ships the MJCF files")
    path = Path(spec.origin).parent / "envs" / "mujoco" / "assets" / name
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found in the gymnasium wheel")
    return path


def seeded_rng(seed: int) -> np.random.Generator:
    """The generator gymnasium's `reset(seed=...)` makes (PCG64 over SeedSequence(seed))."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed)))


def clip_action(task: Task, action: np.ndarray) -> np.ndarray:
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    if a.shape != (task.act_dim,):
        raise ValueError(f"{task.name}: action has {a.size} numbers, expected {task.act_dim}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{task.name}: action is not finite: {a}")
    return np.clip(a, task.action_low, task.action_high)
