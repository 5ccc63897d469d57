"""Safety events of one control step, for the metrics' safety columns.

A task may implement `safety() -> SafetyEvents` (Pusher does); for the others the events are
zero, except that a task that terminates itself (Hopper's fall) is unsafe at that step.
"""

from __future__ import annotations

from dataclasses import dataclass

from .base import StepResult, Task


@dataclass(frozen=True)
class SafetyEvents:
    joint_limit_hits: int = 0  # joints past the end of their range
    arm_contacts: int = 0  # arm geoms touching the table or another arm geom (pairs)
    object_off_table: bool = False
    fall: bool = False  # the task terminated itself (Hopper fell)

    @property
    def unsafe(self) -> bool:
        return bool(self.joint_limit_hits or self.arm_contacts or self.object_off_table or self.fall)


def step_safety(task: Task, result: StepResult) -> SafetyEvents:
    """The events after `task.step(...)` returned `result`."""
    check = getattr(task, "safety", None)
    if check is None:
        return SafetyEvents(fall=bool(result.terminated))
    events: SafetyEvents = check()
    if result.terminated and not events.fall:
        return SafetyEvents(events.joint_limit_hits, events.arm_contacts, events.object_off_table, True)
    return events
