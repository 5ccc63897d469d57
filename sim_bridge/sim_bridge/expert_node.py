"""The expert node: publishes the expert's Command on `expert/command`.

Two modes (the arbiter's `expert_mode`):
- stream: one command for every Observation on `observation`;
- on-demand: one command for every ExpertRequest on `expert/request` (the arbiter asks only
  where the gate needs the expert), each request answered once.

Each command is stamped with the (episode, step) it answers and model_version 0 (the expert is
not versioned). A malformed state (wrong length, NaN) is logged and answered with nothing: the
arbiter then treats the expert as missing for that step.

`cost_ms` makes each action deliberately expensive, standing in for a planner: after computing
its action the expert evaluates itself on random perturbations of the state (a local
sensitivity estimate, real work on the CPU) until `cost_ms` of compute time has gone; the
action it sends is the unperturbed one, so decisions do not change. `compute_s` is the CPU
time (of the answering thread) spent computing actions.
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np
from bagger_msgs.msg import Command, ExpertRequest, Observation
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node

from .experts import Expert
from .ros_common import QOS_COMMAND, QOS_OBSERVATION

log = logging.getLogger("sim_bridge.expert")

MODES = ("stream", "on-demand")


class ExpertNode:
    def __init__(self, node: Node, expert: Expert, obs_dim: int, mode: str = "stream",
                 cost_ms: float = 0.0) -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, not {mode!r}")
        self.node = node
        self.expert = expert
        self.obs_dim = obs_dim
        self.mode = mode
        self.cost_s = max(0.0, cost_ms) / 1e3
        self.answered = 0
        self.rejected = 0
        self.duplicates = 0
        # Seconds of CPU time (this thread) spent computing actions (cost included).
        self.compute_s = 0.0
        self.sensitivity = 0.0
        self._episode: int | None = None
        self._answered_steps: set[tuple[str, str, int, int]] = set()
        self._rng = np.random.default_rng(0)
        self._lock = threading.Lock()
        # Matches logged both ways (see _on_matched): fleet.sh starts a robot once its arbiter is
        # matched on the expert's side too.
        self.pub = node.create_publisher(Command, "expert/command", QOS_COMMAND,
                                         event_callbacks=PublisherEventCallbacks(matched=self._on_pub_matched))
        if mode == "stream":
            self.sub = node.create_subscription(Observation, "observation", self._on_obs, QOS_OBSERVATION)
        else:
            # The publishers this reader matched, logged: a launcher can tell that the arbiter's
            # requests reach it (DDS matches each side on its own: an arbiter that has matched
            # the expert may still be unknown to the expert; seen across fleet.sh's bridge).
            self.sub = node.create_subscription(ExpertRequest, "expert/request", self._on_request,
                                                QOS_COMMAND,
                                                event_callbacks=SubscriptionEventCallbacks(matched=self._on_matched))

    def _on_matched(self, status) -> None:  # rmw_matched_status_t
        log.info("expert/request: %d publisher(s) matched", status.current_count)

    def _on_pub_matched(self, status) -> None:  # rmw_matched_status_t
        log.info("expert/command: %d subscription(s) matched", status.current_count)

    def _on_obs(self, msg: Observation) -> None:
        self._answer(msg.episode, msg.step, msg.data, msg.header.frame_id)

    def _on_request(self, msg: ExpertRequest) -> None:
        # One expert may serve a fleet (bagger allocator forwards every robot's requests): the
        # robots' steps are told apart by ExpertRequest.robot (bagger_msgs with issue 15's
        # fields) or else the header's frame (fleet.sh gives each arbiter its own frame_id).
        key = (str(getattr(msg, "robot", "")), msg.header.frame_id, int(msg.episode), int(msg.step))
        with self._lock:
            if key in self._answered_steps:
                self.duplicates += 1
                return
            if msg.episode != self._episode:
                self._answered_steps.clear()
            self._answered_steps.add(key)
        self._answer(msg.episode, msg.step, msg.data, msg.header.frame_id)

    def _answer(self, episode: int, step: int, data, frame_id: str) -> None:
        obs = np.asarray(data, dtype=np.float64)
        if obs.shape != (self.obs_dim,) or not np.all(np.isfinite(obs)):
            self.rejected += 1
            log.warning("episode %d step %d: state of %d numbers / not finite: ignored",
                        episode, step, obs.size)
            return
        with self._lock:
            if episode != self._episode:
                self.expert.reset()
                self._episode = episode
            t0 = time.thread_time()
            action = self.expert.act(obs)
            if self.cost_s > 0:
                self._expensive(obs, action, t0)
            self.compute_s += time.thread_time() - t0
        out = Command()
        out.header.stamp = self.node.get_clock().now().to_msg()
        out.header.frame_id = frame_id
        out.episode = episode
        out.step = step
        out.model_version = 0
        out.data = [float(x) for x in action]
        self.pub.publish(out)
        self.answered += 1

    def _expensive(self, obs: np.ndarray, action: np.ndarray, t0: float) -> None:
        """Evaluates the expert on perturbed states until cost_s of CPU time since t0."""
        worst = 0.0
        while time.thread_time() - t0 < self.cost_s:
            probe = obs + 1e-3 * self._rng.standard_normal(obs.shape)
            worst = max(worst, float(np.max(np.abs(self.expert.act(probe) - action))))
        self.sensitivity = max(self.sensitivity, worst)

    def summary(self) -> str:
        """The line the node prints when it stops (scripts read `compute_s`)."""
        return (f"expert {self.mode}: answered {self.answered}, rejected {self.rejected}, "
                f"duplicate requests {self.duplicates}, compute_s {self.compute_s:.3f}")
