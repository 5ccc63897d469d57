"""A scripted simulator in rclpy that drives `bagger arbiter` (and `bagger novice`) step by
step, and helpers to start and stop the nodes. Everything here runs inside an isolated network
namespace (see tests/ros_e2e.rs / tests/python/run_isolated.sh)."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from bagger_msgs.msg import ArbiterStatus, Command, Decision, EpisodeEvent, Observation
from diagnostic_msgs.msg import DiagnosticArray

REPO = Path(__file__).resolve().parents[2]
OBS_DIM = 10
ACT_DIM = 2


def bagger_bin() -> str:
    b = os.environ.get("BAGGER_BIN")
    if b:
        return b
    return str(REPO / "target" / "debug" / "bagger")


def reliable(depth: int) -> QoSProfile:
    return QoSProfile(
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
    )


def latched() -> QoSProfile:
    return QoSProfile(
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
        history=HistoryPolicy.KEEP_LAST,
        depth=1,
    )


class Expert:
    """A smooth expert the novice can learn: a = clip(tanh(W s)), W fixed."""

    def __init__(self, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        self.w = rng.normal(0.0, 0.4, size=(ACT_DIM, OBS_DIM))

    def act(self, s: np.ndarray) -> list[float]:
        return [float(x) for x in np.clip(np.tanh(self.w @ s), -1.0, 1.0)]


def state(e: int, k: int) -> list[float]:
    """Deterministic states on a smooth trajectory (episodes revisit similar regions)."""
    rng = np.random.default_rng(1000 * e + 7)
    phase = rng.uniform(0, 2 * np.pi, OBS_DIM)
    t = 0.08 * k
    return [float(0.8 * np.sin(t + p)) for p in phase]


@dataclass
class Sent:
    obs: dict = field(default_factory=dict)  # (e, k) -> list
    expert: dict = field(default_factory=dict)


class ScriptedSim(Node):
    def __init__(self, ns: str = "/", expert: Expert | None = None) -> None:
        super().__init__("scripted_sim", namespace=ns)
        self.expert = expert or Expert()
        self.obs_pub = self.create_publisher(Observation, "observation", reliable(10))
        self.exp_pub = self.create_publisher(Command, "expert/command", reliable(10))
        self.ep_pub = self.create_publisher(EpisodeEvent, "episode", reliable(10))
        self.commands: dict = {}
        self.decisions: dict = {}
        self.duplicates = 0
        self.status: ArbiterStatus | None = None
        self.diagnostics: list[DiagnosticArray] = []
        self.sent = Sent()
        self.create_subscription(Command, "command", self._on_cmd, reliable(10))
        self.create_subscription(Decision, "decision", self._on_dec, reliable(100))
        self.create_subscription(ArbiterStatus, "arbiter/status", self._on_status, latched())
        self.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, reliable(10))

    def _on_cmd(self, m: Command) -> None:
        key = (m.episode, m.step)
        if key in self.commands:
            self.duplicates += 1
        self.commands[key] = m

    def _on_dec(self, m: Decision) -> None:
        key = (m.episode, m.step)
        if key in self.decisions:
            self.duplicates += 1
        self.decisions[key] = m

    def _on_status(self, m: ArbiterStatus) -> None:
        self.status = m

    def spin_until(self, cond, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return True
            rclpy.spin_once(self, timeout_sec=0.005)
        return cond()

    def wait_for_arbiter(self, timeout: float = 30.0) -> None:
        ok = self.spin_until(
            lambda: self.status is not None
            and self.obs_pub.get_subscription_count() > 0
            and self.count_publishers("command") > 0,
            timeout,
        )
        assert ok, "the arbiter did not come up"

    def publish_obs(self, e: int, k: int, data: list[float] | None = None) -> list[float]:
        s = state(e, k) if data is None else data
        o = Observation()
        o.header.stamp = self.get_clock().now().to_msg()
        o.episode, o.step, o.data = e, k, s
        self.obs_pub.publish(o)
        self.sent.obs[(e, k)] = list(s)
        return s

    def publish_expert(self, e: int, k: int, data: list[float]) -> None:
        c = Command()
        c.header.stamp = self.get_clock().now().to_msg()
        c.episode, c.step, c.model_version, c.data = e, k, 0, data
        self.exp_pub.publish(c)
        self.sent.expert[(e, k)] = list(data)

    def step(self, e: int, k: int, timeout: float = 5.0) -> Command:
        s = self.publish_obs(e, k)
        self.publish_expert(e, k, self.expert.act(np.asarray(s)))
        ok = self.spin_until(lambda: (e, k) in self.commands and (e, k) in self.decisions, timeout)
        assert ok, f"no command/decision for step {(e, k)}"
        return self.commands[(e, k)]

    def episode_event(self, kind: int, e: int, ret: float = 0.0, length: int = 0) -> None:
        ev = EpisodeEvent()
        ev.header.stamp = self.get_clock().now().to_msg()
        ev.kind, ev.episode, ev.episode_return, ev.length = kind, e, ret, length
        self.ep_pub.publish(ev)

    def end_episode_and_wait(self, e: int, length: int, timeout: float = 120.0) -> ArbiterStatus:
        self.episode_event(EpisodeEvent.END, e, -float(length), length)
        ok = self.spin_until(
            lambda: self.status is not None and self.status.last_episode_processed >= e, timeout
        )
        assert ok, f"the arbiter did not process the end of episode {e}"
        return self.status


class Proc:
    """A child process whose output goes to a log file; stopped with SIGINT (or killed)."""

    def __init__(self, args: list[str], log: Path, env: dict | None = None) -> None:
        self.log_path = log
        self.log = open(log, "wb")
        e = dict(os.environ)
        e.setdefault("RUST_LOG", "info")
        if env:
            e.update(env)
        self.p = subprocess.Popen(args, stdout=self.log, stderr=subprocess.STDOUT, env=e)

    def stop(self, timeout: float = 10.0) -> int:
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
            try:
                self.p.wait(timeout)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()
        self.log.close()
        return self.p.returncode

    def kill9(self) -> None:
        self.p.send_signal(signal.SIGKILL)
        self.p.wait()
        self.log.close()

    def text(self) -> str:
        if not self.log.closed:
            self.log.flush()
        return self.log_path.read_text(errors="replace")


def start_arbiter(tmp: Path, *extra: str, ros: list[str] | None = None, name: str = "arbiter") -> Proc:
    args = [bagger_bin(), "arbiter", *extra, "--ros-args",
            "--params-file", str(REPO / "config" / "reacher.yaml"),
            "-p", "novice_timeout_ms:=200.0", "-p", "expert_timeout_ms:=2000.0"]
    args += ros or []
    return Proc(args, tmp / f"{name}.log")


def start_novice(tmp: Path, ros: list[str] | None = None) -> Proc:
    args = [bagger_bin(), "novice", "--ros-args",
            "--params-file", str(REPO / "config" / "reacher.yaml")] + (ros or [])
    return Proc(args, tmp / "novice.log")
