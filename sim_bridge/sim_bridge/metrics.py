"""Per-episode metrics, written as CSV one row per episode (flushed, so a cut-off run keeps its rows)."""

from __future__ import annotations

import csv
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import IO

from .tasks.safety import SafetyEvents


@dataclass
class EpisodeMetrics:
    episode: int
    seed: int
    episode_return: float
    length: int
    terminated: bool
    # Counted from the arbiter's `decision` topic (one Decision per step).
    decisions: int = 0
    novice_steps: int = 0
    expert_steps: int = 0
    fallbacks: int = 0
    # Acknowledged queries: labels on disk (fsynced) before their Decision.
    queries: int = 0
    # Actions the expert computed in the episode: its commands seen on `expert/command` (one
    # per observation when it streams, one per request when the arbiter asks on demand).
    expert_calls: int = 0
    # Labels the gate wanted that could not be recorded (full or read-only disk): not queries,
    # not in D. From the arbiter's status (its count after this episode less the one before).
    labels_unrecorded: int = 0
    # Observations the arbiter refused (Decision source REFUSED, no command).
    refused_observations: int = 0
    # The model version that gated this episode's steps (from the decisions; the largest seen),
    # and the version the arbiter announced after processing the episode's END.
    model_version: int = 0
    model_version_after: int = 0
    # Seen by the bridge on `command`: messages for this episode, steps with more than one,
    # steps with none (lockstep), commands that came after their step was taken (real time).
    commands: int = 0
    duplicate_commands: int = 0
    missing_commands: int = 0
    late_commands: int = 0
    invalid_commands: int = 0
    # Safety events (sim_bridge.tasks.safety), summed over the episode's steps: joints past the
    # end of their range (joint-steps), arm geoms touching the table or the arm (pair-steps),
    # steps with the object off the table; `unsafe` is 1 when the episode had any of them or
    # the task terminated itself (Hopper's fall). Zero for Reacher.
    joint_limit_hits: int = 0
    arm_contacts: int = 0
    object_off_table: int = 0
    unsafe: int = 0
    wall_s: float = 0.0
    # The task's distance() after the episode's last step, where it has one (Reacher: fingertip
    # to target, m; Pusher: object to goal on the table, m); NaN otherwise. Fleet success: < 0.02.
    final_distance: float = float("nan")

    @property
    def expert_share(self) -> float:
        return self.expert_steps / self.length if self.length else 0.0


COLUMNS = [f.name for f in fields(EpisodeMetrics)]


@dataclass
class SafetyCounts:
    """The safety columns of one episode, added up step by step."""

    joint_limit_hits: int = 0
    arm_contacts: int = 0
    object_off_table: int = 0
    unsafe: bool = False

    def add(self, events: SafetyEvents) -> None:
        self.joint_limit_hits += events.joint_limit_hits
        self.arm_contacts += events.arm_contacts
        self.object_off_table += int(events.object_off_table)
        self.unsafe = self.unsafe or events.unsafe


class MetricsWriter:
    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file: IO[str] = path.open("w", newline="")
        self._csv = csv.DictWriter(self._file, fieldnames=COLUMNS)
        self._csv.writeheader()
        self._file.flush()

    def write(self, m: EpisodeMetrics) -> None:
        row = asdict(m)
        row["episode_return"] = f"{m.episode_return:.6f}"
        row["wall_s"] = f"{m.wall_s:.3f}"
        row["terminated"] = int(m.terminated)
        self._csv.writerow(row)
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def read_metrics(path: Path) -> list[dict[str, float]]:
    with path.open(newline="") as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]
