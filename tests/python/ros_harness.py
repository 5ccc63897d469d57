"""A scripted simulator in rclpy that drives `bagger arbiter` (and `bagger novice`) step by
step, and helpers to start and stop the nodes. Everything here runs inside an isolated network
namespace (see tests/ros_e2e.rs / tests/python/run_isolated.sh)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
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
# Deadlines of waits that depend on DDS discovery. On an idle machine discovery takes < 1 s;
# on 2 loaded cores a few seconds. See start_nodes() for the one failure a deadline cannot fix.
DISCOVERY_S = float(os.environ.get("BAGGER_TEST_DISCOVERY_S", "20"))
OBS_DIM = 10
ACT_DIM = 2


def bagger_bin() -> str:
    b = os.environ.get("BAGGER_BIN")
    if b:
        return b
    return str(REPO / "target" / "debug" / "bagger")


def _join(ns: str, topic: str) -> str:
    return ("/" + ns.strip("/") + "/" + topic).replace("//", "/")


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
        self.refused: list[Decision] = []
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
        if m.source == Decision.SOURCE_REFUSED:
            # A refused observation's Decision (no command): kept apart from the steps'.
            self.refused.append(m)
            return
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

    def graph(self, ns: str = "/", novice: bool = False,
              exclude: frozenset = frozenset()) -> dict[str, bool]:
        """What this participant's DDS discovery has seen of the arbiter (and novice): the
        endpoints the tests need, each on its own, so a failure says which one is missing.
        Endpoints of participants in `exclude` (GUID prefixes) are not counted."""
        def n(infos) -> int:
            return sum(bytes(i.endpoint_gid[:12]) not in exclude for i in infos)

        def pubs(topic: str) -> int:
            return n(self.get_publishers_info_by_topic(_join(ns, topic)))

        def subs(topic: str) -> int:
            return n(self.get_subscriptions_info_by_topic(_join(ns, topic)))

        g = {
            "arbiter subscribes to observation": subs("observation") > 0,
            "arbiter subscribes to expert/command": subs("expert/command") > 0,
            "arbiter subscribes to episode": subs("episode") > 0,
            "arbiter subscribes to novice/command": subs("novice/command") > 0,
            "arbiter publishes command": pubs("command") > 0,
            "arbiter publishes decision": pubs("decision") > 0,
            "arbiter publishes arbiter/status": pubs("arbiter/status") > 0,
            # The parameter services (tests set tau at run time): their DDS topics.
            "arbiter serves set_parameters": n(self.get_subscriptions_info_by_topic(
                "rq/bagger_arbiter/set_parametersRequest", no_mangle=True)) > 0
            and n(self.get_publishers_info_by_topic(
                "rr/bagger_arbiter/set_parametersReply", no_mangle=True)) > 0,
        }
        if novice:
            g["novice subscribes to observation"] = subs("observation") > 1
            g["novice subscribes to novice/policy"] = subs("novice/policy") > 0
            g["novice publishes novice/command"] = pubs("novice/command") > 0
        return g

    def participants_seen(self, ns: str = "/") -> frozenset:
        """GUID prefixes of every participant with an endpoint on the topics of graph()."""
        out = set()
        for t in ("observation", "expert/command", "episode", "novice/policy", "novice/command"):
            out.update(bytes(i.endpoint_gid[:12]) for i in self.get_subscriptions_info_by_topic(_join(ns, t)))
        for t in ("command", "decision", "arbiter/status", "novice/command"):
            out.update(bytes(i.endpoint_gid[:12]) for i in self.get_publishers_info_by_topic(_join(ns, t)))
        out.update(bytes(i.endpoint_gid[:12]) for i in self.get_publishers_info_by_topic(
            "rr/bagger_arbiter/set_parametersReply", no_mangle=True))
        return frozenset(out)

    def wait_for_arbiter(self, timeout: float = DISCOVERY_S, arbiter: "Proc | None" = None) -> None:
        """Waits until discovery shows every endpoint of the arbiter and its latched status has
        arrived. Discovery-dependent: the deadline is generous, and a failure names what is
        missing and shows the arbiter's log."""
        ok = self.spin_until(lambda: all(self.graph().values()) and self.status is not None, timeout)
        if not ok:
            missing = [k for k, v in self.graph().items() if not v]
            if self.status is None:
                missing.append("latched arbiter/status received")
            log = arbiter.text()[-4000:] if arbiter is not None else "(no process given)"
            raise AssertionError(
                f"the arbiter did not come up in {timeout:.0f} s: missing {missing}\n"
                f"--- arbiter log (tail)\n{log}")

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


def start_novice(tmp: Path, ros: list[str] | None = None, name: str = "novice") -> Proc:
    args = [bagger_bin(), "novice", "--ros-args",
            "--params-file", str(REPO / "config" / "reacher.yaml")] + (ros or [])
    return Proc(args, tmp / f"{name}.log")


def start_nodes(sim: ScriptedSim, tmp: Path, *extra: str, ros: list[str] | None = None,
                novice: bool = True, name: str = "arbiter", before_retry=None,
                attempts: int = 3) -> tuple[Proc, Proc | None]:
    """Starts the arbiter (and the novice) and waits until `sim` has discovered all their
    endpoints and received the latched status.

    Why a retry and not a longer wait: under CPU load a start of the RustDDS participants next
    to a running Fast DDS one sometimes ends with Fast DDS never listing all of the endpoints of
    one of them, typically every subscription or every publication of a participant (one whole
    SEDP stream). RustDDS's log shows it matched Fast DDS's SEDP readers, sent the DATA(r)/DATA(w)
    and their repair, and then saw nothing more to resend; the rclpy graph never shows them
    (watched for 60 s). Measured (arbiter + novice started 25 times next to one rclpy node, four
    busy loops on the 2 cores, load average 9-12): 3 and 5 of 25 starts, 0 of 12 without the
    busy loops; every one was discovered normally on the next start. Waiting longer never helped;
    a new participant does. So: a generous discovery deadline, then up to `attempts` starts, each
    logged to stderr, the stopped participants' endpoints not counted for the next start.
    `before_retry` runs between attempts (e.g. to empty a recording directory).

    Since issue 10 the arbiter rebuilds its own DDS side (a new participant) when the expert's
    publisher (here the sim's) has not matched within startup_wait_ms: the miss seen from the
    arbiter's side needs no restart (docs/BENCHMARKS.md, Startup). The restart here stays only
    as a last resort for the other direction (this rclpy participant not listing the nodes'
    endpoints), and says so on stderr ("[ros_harness] LAST RESORT")."""
    last = ""
    sim.spin_until(lambda: False, 0.0)
    own = sim.participants_seen()  # the sim's own endpoints (and anything already running)
    stale = frozenset()
    for attempt in range(1, attempts + 1):
        suffix = "" if attempt == 1 else f".retry{attempt - 1}"
        sim.status = None
        arb = start_arbiter(tmp, *extra, ros=ros, name=name + suffix)
        nov = start_novice(tmp, name="novice" + suffix) if novice else None
        ok = sim.spin_until(lambda ex=stale: all(sim.graph(novice=novice, exclude=ex).values()), DISCOVERY_S)
        if ok:
            sim.wait_for_arbiter(arbiter=arb)
            return arb, nov
        missing = [k for k, v in sim.graph(novice=novice, exclude=stale).items() if not v]
        last = arb.text()[-3000:]
        print(f"[ros_harness] LAST RESORT start {attempt}: after {DISCOVERY_S:.0f} s discovery still lacks "
              f"{missing}; stopping and starting the nodes again", file=sys.stderr)
        arb.stop()
        if nov is not None:
            nov.stop()
        # The stopped participants stay in the graph until their lease runs out: what they
        # had announced must not count for the next start.
        stale = stale | (sim.participants_seen() - own)
        if before_retry is not None:
            before_retry()
    raise AssertionError(f"the arbiter did not come up after {attempts} starts\n"
                         f"--- last arbiter log (tail)\n{last}")
