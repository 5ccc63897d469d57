"""Tasks by name. Adding a robot: one file with a class that satisfies `Task`, one line here."""

from __future__ import annotations

from collections.abc import Callable

from .base import StepResult, Task
from .hopper import Hopper
from .reacher import Reacher

TASKS: dict[str, Callable[[], Task]] = {"reacher": Reacher, "hopper": Hopper}


def make_task(name: str) -> Task:
    try:
        return TASKS[name]()
    except KeyError:
        raise ValueError(f"unknown task {name!r}; known: {', '.join(sorted(TASKS))}") from None


__all__ = ["TASKS", "Hopper", "Reacher", "StepResult", "Task", "make_task"]
