"""Tasks by name. Adding a robot: one file with a class that satisfies `Task`, one line here."""

from __future__ import annotations

from collections.abc import Callable

from .base import StepResult, Task
from .hopper import Hopper
from .pusher import Pusher
from .reacher import Reacher
from .safety import SafetyEvents, step_safety

TASKS: dict[str, Callable[[], Task]] = {"reacher": Reacher, "hopper": Hopper, "pusher": Pusher}


def make_task(name: str) -> Task:
    try:
        return TASKS[name]()
    except KeyError:
        raise ValueError(f"unknown task {name!r}; known: {', '.join(sorted(TASKS))}") from None


__all__ = [
    "TASKS", "Hopper", "Pusher", "Reacher", "SafetyEvents", "StepResult", "Task", "make_task", "step_safety",
]
