"""The bridge and the expert node (real processes, real DDS) against a scripted arbiter peer.

The peer plays the arbiter's side of the wire contract with the expert acting every step, so
the numbers are known exactly: the bridge's returns must equal the expert's offline rollouts.
It also delays `arbiter/status` after each END, to check that lockstep waits for it, and in real
time it withholds some commands, to check they are counted late and the last command is held.
The real arbiter is exercised by test_e2e_reacher.py.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import rclpy
from bagger_msgs.msg import ArbiterStatus, Command, Decision, EpisodeEvent, Observation
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from conftest import ROOT
from sim_bridge.__main__ import rollout_expert
from sim_bridge.metrics import read_metrics
from sim_bridge.ros_common import QOS_COMMAND, QOS_DECISION, QOS_EPISODE, QOS_OBSERVATION, QOS_STATUS


class ScriptedArbiter:
    """Relays expert/command to command, publishes a Decision per step and a latched status."""

    def __init__(self, ns: str, status_delay_s: float = 0.3, withhold=lambda e, k: False) -> None:
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, args=["peer", "--ros-args", "-r", f"__ns:={ns}"])
        self.node = Node("scripted_arbiter", context=self.ctx)
        n = self.node
        self.pub_cmd = n.create_publisher(Command, "command", QOS_COMMAND)
        self.pub_dec = n.create_publisher(Decision, "decision", QOS_DECISION)
        self.pub_status = n.create_publisher(ArbiterStatus, "arbiter/status", QOS_STATUS)
        self.sub_expert = n.create_subscription(Command, "expert/command", self._on_expert, QOS_COMMAND)
        n.create_subscription(Observation, "observation", self._on_obs, QOS_OBSERVATION)
        n.create_subscription(EpisodeEvent, "episode", self._on_episode, QOS_EPISODE)
        self.status_delay_s = status_delay_s
        self.withhold = withhold
        self.version = 0
        self.events: list[tuple[str, int, float]] = []  # (what, episode, monotonic time)
        self.observations: list[tuple[int, int]] = []
        self._publish_status(-1)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(n)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _publish_status(self, last: int) -> None:
        s = ArbiterStatus()
        s.model_version = self.version
        s.last_episode_processed = last
        s.gate = "expert_only"
        s.recording_ok = True
        self.pub_status.publish(s)

    def _on_obs(self, msg: Observation) -> None:
        self.observations.append((msg.episode, msg.step))

    def _on_expert(self, msg: Command) -> None:
        if self.withhold(msg.episode, msg.step):
            return
        d = Decision()
        d.episode, d.step, d.source, d.query = msg.episode, msg.step, Decision.SOURCE_EXPERT, True
        d.mu = d.sigma = d.ucb = float("nan")
        d.tau, d.reason, d.model_version = 0.15, "expert_only", self.version
        self.pub_dec.publish(d)
        out = Command()
        out.episode, out.step, out.model_version, out.data = msg.episode, msg.step, 0, list(msg.data)
        self.pub_cmd.publish(out)

    def _on_episode(self, msg: EpisodeEvent) -> None:
        now = time.monotonic()
        if msg.kind == EpisodeEvent.START:
            self.events.append(("start", msg.episode, now))
            return
        self.events.append(("end", msg.episode, now))

        def announce() -> None:
            self.version += 1
            self.events.append(("status", msg.episode, time.monotonic()))
            self._publish_status(msg.episode)

        threading.Timer(self.status_delay_s, announce).start()

    def wait_for_expert(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while self.sub_expert.get_publisher_count() < 1:
            assert time.monotonic() < deadline, "the expert node never matched expert/command"
            time.sleep(0.02)

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.ctx.try_shutdown()


def start(cmd: list[str], log: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(cmd, stdout=log.open("w"), stderr=subprocess.STDOUT, env=env, cwd=ROOT)


def stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.terminate()
        try:
            p.wait(timeout=5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def run_loop(tmp_path: Path, ns: str, sim_args: list[str], peer: ScriptedArbiter) -> list[dict]:
    py = sys.executable
    ros = ["--ros-args", "-r", f"__ns:={ns}"]
    csv = tmp_path / "metrics.csv"
    expert = start([py, "-m", "sim_bridge", "expert", "--task", "reacher", *ros], tmp_path / "expert.log")
    sim = None
    try:
        # Real time waits for nothing: the expert -> arbiter link must be up before the first step.
        peer.wait_for_expert(30)
        sim = start([py, "-m", "sim_bridge", "sim", "--task", "reacher", "--subscribers", "2",
                     "--wait-topics", "expert/command",
                     "--csv", str(csv), "--startup-timeout", "30", *sim_args, *ros],
                    tmp_path / "sim.log")
        rc = sim.wait(timeout=120)
    finally:
        if sim is not None:
            stop(sim)
        stop(expert)
        peer.close()
    assert rc == 0, (tmp_path / "sim.log").read_text()[-3000:]
    return read_metrics(csv)


def test_lockstep_reproduces_the_expert_and_waits_for_the_arbiter(isolated_dds, tmp_path: Path) -> None:
    peer = ScriptedArbiter("/lockstep_test", status_delay_s=0.3)
    rows = run_loop(tmp_path, "/lockstep_test", ["--episodes", "3", "--seed", "10"], peer)
    assert [int(r["episode"]) for r in rows] == [0, 1, 2]
    for r in rows:
        ret, n, _ = rollout_expert("reacher", int(r["seed"]))
        assert r["seed"] == 10 + r["episode"]
        assert r["length"] == n == 50
        assert r["episode_return"] == pytest.approx(ret, abs=1e-6)  # CSV keeps 6 decimals
        assert r["commands"] == 50 and r["duplicate_commands"] == 0 and r["missing_commands"] == 0
        assert r["decisions"] == 50 and r["expert_steps"] == 50 and r["queries"] == 50
        assert r["fallbacks"] == 0 and r["novice_steps"] == 0
        assert r["model_version_after"] == r["episode"] + 1
    # Every (episode, step) observed exactly once, in order.
    assert peer.observations == [(e, k) for e in range(3) for k in range(50)]
    # Lockstep: episode e+1 starts only after the status that processed episode e.
    t = {(what, e): at for what, e, at in peer.events}
    for e in range(2):
        assert t[("status", e)] - t[("end", e)] >= 0.25
        assert t[("start", e + 1)] >= t[("status", e)]


def test_realtime_counts_late_commands_and_holds_the_last(isolated_dds, tmp_path: Path) -> None:
    withheld = {5, 17, 30}
    peer = ScriptedArbiter("/realtime_test", status_delay_s=0.0,
                           withhold=lambda e, k: k in withheld)
    rows = run_loop(tmp_path, "/realtime_test",
                    ["--episodes", "2", "--mode", "realtime", "--rate", "25"], peer)
    assert len(rows) == 2
    for r in rows:
        assert r["length"] == 50
        # The withheld ones are late; on a busy machine others may be too (5 more of 50 at load
        # average 14); a sim that counted every command late would exceed the bound.
        assert len(withheld) <= r["late_commands"] <= len(withheld) + 10
        assert r["commands"] == 50 - len(withheld)
        assert r["decisions"] == 50 - len(withheld)
    # Holding the previous command for 3 steps costs little: still expert-like.
    ret, _, _ = rollout_expert("reacher", 0)
    assert rows[0]["episode_return"] == pytest.approx(ret, abs=1.0)
