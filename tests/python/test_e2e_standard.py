"""End to end in io standard (issue 12): three Reacher episodes through real DDS, the robot side
as ros2_control speaks it.

`sim_bridge sim --io standard` publishes /joint_states (JointState) and takes
Float64MultiArray efforts on /forward_effort_controller/commands; `sim_bridge expert --io
standard` and `bagger novice` (config/ros2_control_example.yaml) answer on expert/commands and
novice/commands; the arbiter (the release binary) numbers the steps itself and frames episodes by
its ~/start_episode and ~/end_episode Trigger services, which the sim calls. This test is one
more participant: it counts the states and the output commands, records the Decisions, and holds
a std_msgs/Bool lock (lock_topic:=lock), set for ten states in the middle of episode 1.

Checks: one command per state message (the sim's per-step counts and this listener's), one
Decision per step with the arbiter's own (episode, step) numbers, the queries in the MCAP are
the Decisions that acknowledged one, and the locked steps got the safe command (zero torque)
with a FALLBACK Decision, reason `locked`.
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import pytest
import rclpy
from bagger_msgs.msg import Decision
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray

from conftest import ROOT
from loop_harness import BAGGER, arbiter_available, expert_matched, logs, ros_args, run_sim, spawn, stop
from sim_bridge.bags import mcap_files, read_queries
from sim_bridge.metrics import read_metrics

NS = "/e2e_standard"
EPISODES = 3
STEPS = 50  # Reacher
LOCKED = range(STEPS + 20, STEPS + 30)  # the 21st to 30th states of episode 1
PARAMS = "ros2_control_example"  # config/ros2_control_example.yaml


def deep() -> QoSProfile:
    return QoSProfile(depth=100_000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)


class StandardListener:
    """Counts states and output commands, records Decisions, and publishes the lock."""

    def __init__(self) -> None:
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, args=["e2e", "--ros-args", "-r", f"__ns:={NS}"])
        self.node = Node("e2e_standard_listener", context=self.ctx)
        self.lock = threading.Lock()
        self.states = 0
        self.commands: list[list[float]] = []
        self.decisions: list[Decision] = []
        self.node.create_subscription(JointState, "/joint_states", self._on_state, deep())
        self.node.create_subscription(Float64MultiArray, "/forward_effort_controller/commands",
                                      self._on_command, deep())
        self.node.create_subscription(Decision, "decision", self._on_decision, deep())
        self.pub_lock = self.node.create_publisher(Bool, "lock", 10)
        self.node.create_timer(0.05, self._publish_lock)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        threading.Thread(target=self.executor.spin, daemon=True).start()

    def locked(self) -> bool:
        return self.states in LOCKED

    def _publish_lock(self) -> None:
        with self.lock:
            msg = Bool(data=self.locked())
        self.pub_lock.publish(msg)

    def _on_state(self, _msg: JointState) -> None:
        with self.lock:
            self.states += 1
            msg = Bool(data=self.locked())
        # At once: the lock follows the state count, not the 20 Hz timer.
        self.pub_lock.publish(msg)

    def _on_command(self, msg: Float64MultiArray) -> None:
        with self.lock:
            self.commands.append(list(msg.data))

    def _on_decision(self, msg: Decision) -> None:
        with self.lock:
            self.decisions.append(msg)

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.ctx.try_shutdown()


@pytest.fixture
def loop(isolated_dds, tmp_path: Path):
    why = arbiter_available()
    if why:
        pytest.skip(why)
    record = tmp_path / "record"
    record.mkdir()
    listener = StandardListener()
    # The lock is heard before the nodes start: unlocked from the first state on.
    procs = [
        spawn([BAGGER, "arbiter", "--record-dir", record,
               *ros_args(NS, "mode:=lockstep", "seed:=0", "lock_topic:=lock", "lock_timeout_ms:=2000.0",
                         task=PARAMS)], tmp_path / "arbiter.log"),
        spawn([BAGGER, "novice", *ros_args(NS, task=PARAMS)], tmp_path / "novice.log"),
        spawn([sys.executable, "-m", "sim_bridge", "expert", "--task", "reacher", "--io", "standard",
               "--ros-args", "-r", f"__ns:={NS}"], tmp_path / "expert.log"),
    ]
    if not expert_matched(tmp_path / "arbiter.log", timeout_s=60.0):
        print("[loop] the arbiter announced without matching the expert's publisher")
    try:
        yield tmp_path, record, listener
    finally:
        listener.close()
        for p in procs:
            stop(p)


def test_three_reacher_episodes_in_io_standard(loop) -> None:
    tmp, record, listener = loop
    # subscribers=4: the sim also waits for this test's listener of /joint_states (it saw 0 of
    # 150 states once, the run over before its reader matched).
    rc, csv = run_sim(tmp, NS, EPISODES, "--io", "standard", "--first-episode", "0", task="reacher",
                      subscribers=4)
    assert rc == 0, "the sim failed\n" + logs(tmp)
    time.sleep(1.0)  # the last commands and decisions on their way to the listener
    rows = read_metrics(csv)
    assert [int(r["episode"]) for r in rows] == list(range(EPISODES))
    # One command per state message, as the sim counted them (per step, no duplicates).
    for r in rows:
        assert r["length"] == STEPS
        counts = tuple(int(r[k]) for k in ("commands", "duplicate_commands", "missing_commands",
                                           "invalid_commands"))
        assert counts == (STEPS, 0, 0, 0), r
        assert r["decisions"] == STEPS, r
        # The streamed expert's unstamped commands are counted (they read 0 before).
        assert 0 < int(r["expert_calls"]) <= STEPS, r
    with listener.lock:
        states, commands, decisions = listener.states, list(listener.commands), list(listener.decisions)
    assert states == EPISODES * STEPS
    assert len(commands) == states, "one output command per state message"
    # The arbiter numbered the steps itself: 0..49 in each episode framed by the services.
    steps = sorted((d.episode, d.step) for d in decisions)
    assert steps == [(e, k) for e in range(EPISODES) for k in range(STEPS)]
    # Queries: what the Decisions acknowledged is what the MCAP holds.
    acked = sorted((d.episode, d.step) for d in decisions if d.query)
    recorded = sorted((q.episode, q.step) for q in read_queries(mcap_files(record)))
    assert acked and recorded == acked
    assert all(len(q.observation) == 8 for q in read_queries(mcap_files(record)))
    # The lock: the ten steps of episode 1 decided while it was set went out as zero torque.
    locked = [d for d in decisions if d.reason == "locked"]
    assert 5 <= len(locked) <= 12, [(d.episode, d.step) for d in locked]
    assert all(d.episode == 1 and d.source == Decision.SOURCE_FALLBACK for d in locked)
    zeros = sum(1 for c in commands if c == [0.0, 0.0])
    assert zeros >= len(locked)
    text = (tmp / "arbiter.log").read_text()
    assert "io standard: /joint_states" in text
    assert rows[-1]["model_version_after"] >= 1, "retrained between episodes"
    print(f"[e2e standard] {states} states, {len(commands)} commands, {len(acked)} queries, "
          f"{len(locked)} locked steps; arbiter log {ROOT.name}")
