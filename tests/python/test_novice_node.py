"""`bagger novice` through real DDS: a policy update that has arrived is in use for the next
observation, even when both were waiting when the node got to run.

The arbiter publishes a new policy before the status that lets a lockstep sim start the next
episode; a novice scheduled late (a loaded machine) finds both in its readers. Answering the
observation first sends a command of the old version, which the arbiter refuses
(novice_version_mismatch), so the expert's step becomes a query that timing decided. Here the
novice process is stopped (SIGSTOP) while a new policy and an observation are sent, then resumed:
both are in its sockets when it runs again. Each round with a select in random order would
answer with the old version half of the time; ROUNDS rounds make that a near-certain failure
(measured with the select unbiased: 4 of 8 rounds wrong, twice).

The stop and resume is also the check of the vendored rustdds's EINTR patch (vendor/README.md):
upstream, the first SIGCONT ended the participant's event loop, and the novice, alive, never
received anything again (round 2 had no command).

Run: launch_scripts/isolated.sh .venv/bin/python -m pytest -q tests/python/test_novice_node.py
"""

from __future__ import annotations

import signal
import threading
import time
from pathlib import Path

import rclpy
from bagger_msgs.msg import Command, Observation, PolicyUpdate
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from ros_harness import DISCOVERY_S, start_novice
from sim_bridge.ros_common import QOS_COMMAND, QOS_OBSERVATION, latched
from test_replay_rosbags import run, synthetic_spec, write_bag

NS = "/novice_order"
ROUNDS = 8


class Peer:
    """The arbiter's side of the novice: publishes policies and observations, collects commands."""

    def __init__(self) -> None:
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, args=["novice_order", "--ros-args", "-r", f"__ns:={NS}"])
        self.node = Node("novice_order_peer", context=self.ctx)
        self.policy_pub = self.node.create_publisher(PolicyUpdate, "novice/policy", latched())
        self.obs_pub = self.node.create_publisher(Observation, "observation", QOS_OBSERVATION)
        self.commands: dict[tuple[int, int], int] = {}
        self._lock = threading.Lock()
        self.node.create_subscription(Command, "novice/command", self._on_cmd, QOS_COMMAND)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        threading.Thread(target=self.executor.spin, daemon=True).start()

    def _on_cmd(self, m: Command) -> None:
        with self._lock:
            self.commands.setdefault((m.episode, m.step), m.model_version)

    def policy(self, model: bytes, version: int) -> None:
        u = PolicyUpdate()
        u.header.stamp = self.node.get_clock().now().to_msg()
        u.model_version, u.format, u.model = version, "bagger-safetensors-v1", model
        self.policy_pub.publish(u)

    def observation(self, episode: int, step: int) -> None:
        o = Observation()
        o.header.stamp = self.node.get_clock().now().to_msg()
        o.episode, o.step = episode, step
        o.data = [0.1 * (i + 1) * (episode + 1) for i in range(11)]
        self.obs_pub.publish(o)

    def command(self, episode: int, step: int, timeout_s: float) -> int | None:
        """The model_version of the first command for (episode, step), None if none came."""
        deadline = time.monotonic() + timeout_s
        while True:
            with self._lock:
                if (episode, step) in self.commands:
                    return self.commands[(episode, step)]
            if time.monotonic() >= deadline:
                return None
            time.sleep(0.01)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


def test_a_waiting_policy_update_is_used_for_the_waiting_observation(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    write_bag(bag, synthetic_spec(300))
    model_file = tmp_path / "model.safetensors"
    run("train", str(bag), "--out", str(model_file), "--seed", "0")
    # A whole model file is a valid PolicyUpdate payload: the novice reads its "novice" part.
    model = model_file.read_bytes()
    novice = start_novice(tmp_path, ros=["-r", f"__ns:={NS}", "-p", "obs_dim:=11"])
    peer = Peer()
    try:
        # Version 1, then observations until the novice answers one: both sides matched.
        peer.policy(model, 1)
        deadline = time.monotonic() + DISCOVERY_S
        step = 0
        peer.observation(0, step)
        while peer.command(0, step, 0.2) is None:
            assert time.monotonic() < deadline, f"the novice never answered:\n{novice.text()}"
            step += 1
            peer.observation(0, step)
        assert peer.command(0, step, 0.0) == 1
        wrong = []
        for r in range(1, ROUNDS + 1):
            novice.p.send_signal(signal.SIGSTOP)
            try:
                peer.policy(model, r + 1)
                time.sleep(0.2)  # the policy reaches the stopped process's socket first
                peer.observation(r, 0)
                time.sleep(0.2)
            finally:
                novice.p.send_signal(signal.SIGCONT)
            v = peer.command(r, 0, 10.0)
            assert v is not None, f"round {r}: no command\n{novice.text()}"
            if v != r + 1:
                wrong.append((r, v))
        assert not wrong, (f"(round, version used) where version round + 1 had arrived first: {wrong}\n"
                           f"{novice.text()}")
    finally:
        peer.close()
        assert novice.stop() == 0, novice.text()
