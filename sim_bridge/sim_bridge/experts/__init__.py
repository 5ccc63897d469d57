"""Experts by task name."""

from __future__ import annotations

from collections.abc import Callable

from .base import Expert
from .reacher_ik import ReacherIK
from .reacher_ik import make as _reacher


def _hopper() -> Expert:
    from .hopper_linear import variant

    return variant()


EXPERTS: dict[str, Callable[[], Expert]] = {"reacher": _reacher, "hopper": _hopper}


def make_expert(task: str) -> Expert:
    try:
        return EXPERTS[task]()
    except KeyError:
        raise ValueError(f"no expert for task {task!r}; known: {', '.join(sorted(EXPERTS))}") from None


__all__ = ["EXPERTS", "Expert", "ReacherIK", "make_expert"]
