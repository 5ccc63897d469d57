"""Offscreen rendering of a task (MuJoCo's renderer; headless with MUJOCO_GL=egl)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .tasks import Task

os.environ.setdefault("MUJOCO_GL", "egl")


class OffscreenRenderer:
    def __init__(self, task: Task, width: int = 480, height: int = 480) -> None:
        import mujoco

        self.task = task
        task.model.vis.global_.offwidth = max(task.model.vis.global_.offwidth, width)
        task.model.vis.global_.offheight = max(task.model.vis.global_.offheight, height)
        self._r = mujoco.Renderer(task.model, height=height, width=width)
        self._cam = mujoco.MjvCamera()
        mujoco.mjv_defaultFreeCamera(task.model, self._cam)
        if task.name == "reacher":  # look down on the table
            self._cam.elevation = -90.0
            self._cam.distance = 0.9
            self._cam.lookat[:] = (0.0, 0.0, 0.0)
        elif task.name == "pusher":  # the arm, the object and the goal from above and in front
            self._cam.elevation = -45.0
            self._cam.azimuth = 90.0
            self._cam.distance = 1.8
            self._cam.lookat[:] = (0.35, -0.25, -0.3)
        elif task.name == "hopper":  # follow the torso from the side
            self._cam.elevation = -10.0
            self._cam.azimuth = 90.0
            self._cam.distance = 3.5
        self._track_torso = task.name == "hopper"

    def frame(self) -> np.ndarray:
        if self._track_torso:
            self._cam.lookat[:] = (self.task.data.qpos[0], 0.0, 1.0)
        self._r.update_scene(self.task.data, camera=self._cam)
        return self._r.render().copy()


def save_frames(frames: list[np.ndarray], stem: Path, fps: float) -> Path:
    """Writes `stem`.gif (animated) and `stem`_last.png; returns the GIF's path."""
    import imageio.v3 as iio

    stem.parent.mkdir(parents=True, exist_ok=True)
    gif = stem.with_suffix(".gif")
    iio.imwrite(gif, np.stack(frames), duration=1000.0 / fps, loop=0)
    iio.imwrite(stem.parent / f"{stem.name}_last.png", frames[-1])
    return gif
