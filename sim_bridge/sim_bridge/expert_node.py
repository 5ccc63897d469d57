"""The expert node: publishes the expert's Command on `expert/command` for every Observation.

Each command is stamped with the (episode, step) of the observation it answers and
model_version 0 (the expert is not versioned). A malformed observation (wrong length, NaN) is
logged and answered with nothing: the arbiter then treats the expert as missing for that step.
"""

from __future__ import annotations

import logging
import threading

import numpy as np
from bagger_msgs.msg import Command, Observation
from rclpy.node import Node

from .experts import Expert
from .ros_common import QOS_COMMAND, QOS_OBSERVATION

log = logging.getLogger("sim_bridge.expert")


class ExpertNode:
    def __init__(self, node: Node, expert: Expert, obs_dim: int) -> None:
        self.node = node
        self.expert = expert
        self.obs_dim = obs_dim
        self.answered = 0
        self.rejected = 0
        self._episode: int | None = None
        self._lock = threading.Lock()
        self.pub = node.create_publisher(Command, "expert/command", QOS_COMMAND)
        self.sub = node.create_subscription(Observation, "observation", self._on_obs, QOS_OBSERVATION)

    def _on_obs(self, msg: Observation) -> None:
        obs = np.asarray(msg.data, dtype=np.float64)
        if obs.shape != (self.obs_dim,) or not np.all(np.isfinite(obs)):
            self.rejected += 1
            log.warning("episode %d step %d: observation of %d numbers / not finite: ignored",
                        msg.episode, msg.step, obs.size)
            return
        with self._lock:
            if msg.episode != self._episode:
                self.expert.reset()
                self._episode = msg.episode
            action = self.expert.act(obs)
        out = Command()
        out.header.stamp = self.node.get_clock().now().to_msg()
        out.header.frame_id = msg.header.frame_id
        out.episode = msg.episode
        out.step = msg.step
        out.model_version = 0
        out.data = [float(x) for x in action]
        self.pub.publish(out)
        self.answered += 1
