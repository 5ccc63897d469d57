"""The simulator node: runs a MuJoCo task and speaks the arbiter's wire contract.

Per control step k of episode e (docs/ARCHITECTURE.md):
  publish Observation{e, k} on `observation`; the arbiter answers on `command` with the action for
  (e, k); apply it, step the physics, publish step k + 1. Episodes are framed by EpisodeEvent
  START / END on `episode`.

Lockstep mode waits for the command of every step and, after an episode's END, for the arbiter's
latched `arbiter/status` with last_episode_processed >= e before the next episode starts.
Real-time mode steps at a fixed rate and waits for nothing: a command that has not arrived by the
next tick is counted as late and the last valid command is held (zeros before the first).

Per-episode metrics are counted from the arbiter's `decision` topic and written as CSV.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from bagger_msgs.msg import ArbiterStatus, Command, Decision, EpisodeEvent, Observation
from rclpy.node import Node

from . import command_mac
from .metrics import EpisodeMetrics, MetricsWriter, SafetyCounts
from .ros_common import QOS_COMMAND, QOS_DECISION, QOS_EPISODE, QOS_OBSERVATION, QOS_STATUS, Stop
from .tasks import Task, step_safety

log = logging.getLogger("sim_bridge")


class BridgeError(RuntimeError):
    """The loop cannot go on (a peer is missing or silent past its timeout)."""


@dataclass
class BridgeConfig:
    episodes: int = 20
    mode: str = "lockstep"  # lockstep | realtime
    seed: int = 0  # episode e is reset with seed + e
    first_episode: int | None = None  # None: the one after the arbiter's last_episode_processed
    rate_hz: float | None = None  # real time: control rate (default 1 / task.dt)
    subscribers: int = 3  # observation subscribers to wait for (arbiter, novice, expert)
    # Topics (relative) that must show a publisher and a subscriber in the ROS graph before the
    # first step: the links novice -> arbiter and expert -> arbiter.
    wait_topics: tuple[str, ...] = ("expert/command", "novice/command")
    # Real time: seconds to wait once the peers are seen, before the first step. The links between
    # the other nodes (expert -> arbiter) are matched by DDS out of the sim's sight.
    settle_s: float = 1.0
    startup_timeout_s: float = 60.0
    step_timeout_s: float = 10.0  # lockstep: longest wait for one command
    episode_timeout_s: float = 300.0  # lockstep: longest wait for the arbiter after an END
    csv_path: Path | None = None
    video_dir: Path | None = None
    video_episodes: tuple[int, ...] = ()
    frame_id: str = "sim"


@dataclass
class _EpisodeCounts:
    decisions: Counter = field(default_factory=Counter)
    max_version: int = 0
    commands_per_step: Counter = field(default_factory=Counter)
    invalid: int = 0
    expert_calls: int = 0


class SimBridge:
    """Wires a Task to the topics of the contract. The control loop runs in the caller's thread."""

    def __init__(self, node: Node, task: Task, config: BridgeConfig) -> None:
        if config.mode not in ("lockstep", "realtime"):
            raise ValueError(f"mode must be lockstep or realtime, not {config.mode!r}")
        self.node = node
        self.task = task
        self.cfg = config
        self._cv = threading.Condition()
        self._commands: dict[tuple[int, int], np.ndarray] = {}
        self._status: ArbiterStatus | None = None
        self._counts: dict[int, _EpisodeCounts] = defaultdict(_EpisodeCounts)
        # Issue 11: with BAGGER_COMMAND_KEY set, only commands the arbiter tagged are applied.
        self._mac_key = command_mac.key_from_env()
        self.unauthenticated_commands = 0
        self._make_io()
        self.sub_status = node.create_subscription(
            ArbiterStatus, "arbiter/status", self._on_status, QOS_STATUS
        )
        self.sub_decision = node.create_subscription(
            Decision, "decision", self._on_decision, QOS_DECISION
        )
        # The expert's own commands: what it computed (metrics' expert_calls).
        self.sub_expert = node.create_subscription(
            Command, "expert/command", self._on_expert_command, QOS_COMMAND
        )
        self.results: list[EpisodeMetrics] = []

    def _make_io(self) -> None:
        """The state / command / episode endpoints (standard_io.StandardSimBridge has its own)."""
        self.pub_obs = self.node.create_publisher(Observation, "observation", QOS_OBSERVATION)
        self.pub_episode = self.node.create_publisher(EpisodeEvent, "episode", QOS_EPISODE)
        qos = QOS_COMMAND if self._mac_key is None else command_mac.QOS_CHECKED_COMMAND
        self.sub_cmd = self.node.create_subscription(Command, "command", self._on_command, qos)

    # ------------------------------------------------------------------ callbacks (executor thread)
    def _on_command(self, msg: Command) -> None:
        if self._mac_key is not None and not command_mac.verify(self._mac_key, msg):
            with self._cv:
                self.unauthenticated_commands += 1
                first = self.unauthenticated_commands == 1
            if first:
                log.error("refused a command for episode %d step %d on '%s': no valid tag from the "
                          "arbiter (BAGGER_COMMAND_KEY); counting the rest", msg.episode, msg.step,
                          self.sub_cmd.topic_name)
            return
        data = np.asarray(msg.data, dtype=np.float64)
        with self._cv:
            counts = self._counts[msg.episode]
            counts.commands_per_step[msg.step] += 1
            if data.shape != (self.task.act_dim,) or not np.all(np.isfinite(data)):
                counts.invalid += 1
                return
            self._commands.setdefault((msg.episode, msg.step), data)
            self._cv.notify_all()

    def _on_expert_command(self, msg: Command) -> None:
        with self._cv:
            self._counts[msg.episode].expert_calls += 1

    def _on_status(self, msg: ArbiterStatus) -> None:
        with self._cv:
            self._status = msg
            self._cv.notify_all()

    def _on_decision(self, msg: Decision) -> None:
        with self._cv:
            counts = self._counts[msg.episode]
            if msg.source == Decision.SOURCE_REFUSED:
                # An observation the arbiter refused (no command): not a step's decision.
                counts.decisions["refused"] += 1
                self._cv.notify_all()
                return
            counts.decisions["all"] += 1
            counts.decisions[msg.source] += 1
            if msg.query:
                counts.decisions["query"] += 1
            counts.max_version = max(counts.max_version, int(msg.model_version))
            self._cv.notify_all()

    # ------------------------------------------------------------------ waiting
    def _wait(self, predicate, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while not predicate():
                left = deadline - time.monotonic()
                if left <= 0:
                    raise BridgeError(f"timed out after {timeout_s:.0f} s waiting for {what}")
                self._cv.wait(timeout=min(left, 0.05))

    def _wait_for_peers(self) -> None:
        t0 = time.monotonic()
        deadline = t0 + self.cfg.startup_timeout_s

        def left() -> float:
            return max(0.0, deadline - time.monotonic())

        log.info("waiting for %d observation subscribers and the arbiter", self.cfg.subscribers)
        while self.pub_obs.get_subscription_count() < self.cfg.subscribers:
            if left() == 0:
                raise BridgeError(
                    f"only {self.pub_obs.get_subscription_count()} of {self.cfg.subscribers} "
                    f"subscribers to '{self.pub_obs.topic_name}' after {self.cfg.startup_timeout_s:.0f} s "
                    "(is the arbiter / novice / expert running in the same namespace and network?)"
                )
            time.sleep(0.02)
        while self.sub_cmd.get_publisher_count() < 1:
            if left() == 0:
                raise BridgeError(f"no publisher on '{self.sub_cmd.topic_name}' (the arbiter)")
            time.sleep(0.02)
        own_expert_sub = self.node.resolve_topic_name("expert/command")
        for rel in self.cfg.wait_topics:
            name = self.node.resolve_topic_name(rel)
            # This node's own expert/command subscription (expert_calls) is not the arbiter's.
            subs = 1 + int(name == own_expert_sub)
            while self.node.count_publishers(name) < 1 or self.node.count_subscribers(name) < subs:
                if left() == 0:
                    raise BridgeError(
                        f"'{name}' has {self.node.count_publishers(name)} publishers and "
                        f"{self.node.count_subscribers(name)} subscribers after "
                        f"{self.cfg.startup_timeout_s:.0f} s (need one each besides this node)"
                    )
                time.sleep(0.02)
        if self.cfg.mode == "lockstep" or self.cfg.first_episode is None:
            self._wait(lambda: self._status is not None, left(), "arbiter/status (latched)")
        if self.cfg.mode == "realtime" and self.cfg.settle_s > 0:
            time.sleep(self.cfg.settle_s)
        log.info("peers up after %.2f s", time.monotonic() - t0)

    # ------------------------------------------------------------------ messages out
    def _stamp(self, msg) -> None:
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.header.frame_id = self.cfg.frame_id

    def _publish_obs(self, episode: int, step: int, obs: np.ndarray) -> None:
        msg = Observation()
        self._stamp(msg)
        msg.episode = episode
        msg.step = step
        msg.data = [float(x) for x in obs]
        self.pub_obs.publish(msg)

    def _publish_episode(self, kind: int, episode: int, ret: float = 0.0, length: int = 0) -> None:
        msg = EpisodeEvent()
        self._stamp(msg)
        msg.kind = kind
        msg.episode = episode
        msg.episode_return = float(ret)
        msg.length = length
        self.pub_episode.publish(msg)

    # ------------------------------------------------------------------ the loop
    def run(self) -> list[EpisodeMetrics]:
        writer = MetricsWriter(self.cfg.csv_path) if self.cfg.csv_path else None
        try:
            self._wait_for_peers()
            first = self.cfg.first_episode
            if first is None:
                with self._cv:
                    last = int(self._status.last_episode_processed) if self._status else -1
                first = last + 1
            for e in range(first, first + self.cfg.episodes):
                m = self._run_episode(e)
                self.results.append(m)
                if writer:
                    writer.write(m)
                log.info(
                    "episode %d: return %.3f, length %d, expert %d, queries %d, fallbacks %d, "
                    "model v%d -> v%d",
                    m.episode, m.episode_return, m.length, m.expert_steps, m.queries,
                    m.fallbacks, m.model_version, m.model_version_after,
                )
        finally:
            if writer:
                writer.close()
            if self._mac_key is not None:
                log.info("command authentication: %d unauthenticated commands refused",
                         self.unauthenticated_commands)
        return self.results

    def _run_episode(self, e: int) -> EpisodeMetrics:
        seed = self.cfg.seed + e
        t0 = time.monotonic()
        obs = self.task.reset(seed)
        frames = self._frames_for(e)
        with self._cv:
            unrecorded_before = int(self._status.labels_unrecorded) if self._status else 0
        self._publish_episode(EpisodeEvent.START, e)
        ret, length, terminated = 0.0, 0, False
        late = 0
        safety = SafetyCounts()
        held = np.zeros(self.task.act_dim)
        period = 1.0 / (self.cfg.rate_hz or 1.0 / self.task.dt)
        next_tick = time.monotonic()
        if frames is not None:
            frames.append(self._render())
        for k in range(self.task.max_steps):
            self._publish_obs(e, k, obs)
            action: np.ndarray | None
            if self.cfg.mode == "lockstep":
                self._wait(
                    lambda key=(e, k): key in self._commands,
                    self.cfg.step_timeout_s,
                    f"the command for episode {e} step {k} on '{self.sub_cmd.topic_name}'",
                )
                with self._cv:
                    action = self._commands.pop((e, k))
            else:
                next_tick += period
                delay = next_tick - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                with self._cv:
                    action = self._commands.pop((e, k), None)
                if action is None:
                    late += 1
                    action = held
                held = action
            res = self.task.step(action)
            safety.add(step_safety(self.task, res))
            obs = res.observation
            ret += res.reward
            length += 1
            if frames is not None:
                frames.append(self._render())
            if res.terminated:
                terminated = True
                break
        distance = getattr(self.task, "distance", None)
        final_distance = float(distance()) if callable(distance) else float("nan")
        self._publish_episode(EpisodeEvent.END, e, ret, length)
        version_after = 0
        if self.cfg.mode == "lockstep":
            self._wait(
                lambda: self._status is not None and self._status.last_episode_processed >= e,
                self.cfg.episode_timeout_s,
                f"arbiter/status with last_episode_processed >= {e}",
            )
            # Decisions travel on their own topic: give the last ones a moment to arrive.
            try:
                self._wait(lambda: self._counts[e].decisions["all"] >= length, 2.0, "decisions")
            except BridgeError:
                log.warning("episode %d: %d decisions for %d steps", e, self._counts[e].decisions["all"], length)
        else:
            time.sleep(min(2 * period, 0.1))
        unrecorded = 0
        with self._cv:
            if self._status is not None:
                version_after = int(self._status.model_version)
                unrecorded = max(0, int(self._status.labels_unrecorded) - unrecorded_before)
            counts = self._counts.pop(e, _EpisodeCounts())
            # Drop commands that came for steps already taken (real time: late).
            stale = [key for key in self._commands if key[0] <= e]
            for key in stale:
                del self._commands[key]
        if frames is not None:
            self._save_frames(e, frames)
        per_step = counts.commands_per_step
        return EpisodeMetrics(
            episode=e,
            seed=seed,
            episode_return=ret,
            length=length,
            terminated=terminated,
            decisions=counts.decisions["all"],
            novice_steps=counts.decisions[Decision.SOURCE_NOVICE],
            expert_steps=counts.decisions[Decision.SOURCE_EXPERT],
            fallbacks=counts.decisions[Decision.SOURCE_FALLBACK],
            queries=counts.decisions["query"],
            expert_calls=counts.expert_calls,
            labels_unrecorded=unrecorded,
            refused_observations=counts.decisions["refused"],
            model_version=counts.max_version,
            model_version_after=version_after,
            commands=sum(per_step.values()),
            duplicate_commands=sum(c - 1 for c in per_step.values() if c > 1),
            missing_commands=sum(1 for k in range(length) if per_step[k] == 0),
            late_commands=late,
            invalid_commands=counts.invalid,
            joint_limit_hits=safety.joint_limit_hits,
            arm_contacts=safety.arm_contacts,
            object_off_table=safety.object_off_table,
            unsafe=int(safety.unsafe),
            wall_s=time.monotonic() - t0,
            final_distance=final_distance,
        )

    # ------------------------------------------------------------------ rendering
    def _frames_for(self, e: int) -> list[np.ndarray] | None:
        if self.cfg.video_dir is None or e not in self.cfg.video_episodes:
            return None
        if not hasattr(self, "_renderer"):
            from .render import OffscreenRenderer

            self._renderer = OffscreenRenderer(self.task)
        return []

    def _render(self) -> np.ndarray:
        return self._renderer.frame()

    def _save_frames(self, e: int, frames: list[np.ndarray]) -> None:
        from .render import save_frames

        assert self.cfg.video_dir is not None
        path = save_frames(frames, self.cfg.video_dir / f"episode_{e:04d}", fps=1.0 / self.task.dt)
        log.info("episode %d rendered to %s", e, path)


def summary(results: list[EpisodeMetrics]) -> str:
    if not results:
        return "no episodes"
    steps = sum(m.length for m in results)
    expert = sum(m.expert_steps for m in results)
    queries = sum(m.queries for m in results)
    fallbacks = sum(m.fallbacks for m in results)
    rets = np.array([m.episode_return for m in results])
    return (
        f"{len(results)} episodes, {steps} steps: queries {queries}, expert share "
        f"{expert / steps:.1%}, fallbacks {fallbacks}, mean return {rets.mean():.3f} "
        f"(+- {rets.std():.3f}), cumulative return {rets.sum():.2f}, final model v"
        f"{results[-1].model_version_after}"
    )


__all__ = ["BridgeConfig", "BridgeError", "SimBridge", "Stop", "summary"]
