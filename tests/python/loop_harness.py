"""The real loop for tests: sim_bridge sim + sim_bridge expert + `bagger novice` + `bagger
arbiter` (the release binary launch_scripts/setup.sh builds) in one isolated namespace, and a
listener participant that records every Command and Decision the arbiter publishes.

Used by test_e2e_reacher.py (the happy path) and test_arbiter_faults.py (faults injected into
the same loop)."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import pytest
import rclpy
from bagger_msgs.msg import ArbiterStatus, Command, Decision, Observation
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from conftest import ROOT
from sim_bridge.ros_common import QOS_COMMAND, QOS_DECISION, QOS_OBSERVATION

BAGGER = ROOT / "target" / "release" / "bagger"


def arbiter_available() -> str | None:
    """None when the release binary has a working arbiter; else why not."""
    if not BAGGER.is_file():
        return f"{BAGGER} missing: run launch_scripts/setup.sh"
    out = subprocess.run([str(BAGGER), "arbiter", "--help"], capture_output=True, text=True)
    if out.returncode != 0 or "--record-dir" not in out.stdout:
        return "this build's `bagger arbiter` has no --record-dir: the arbiter node is not merged yet"
    return None


class Listener:
    """One more participant: records every Command and Decision the arbiter publishes, and can
    publish observations of its own (a glitching sensor)."""

    def __init__(self, ns: str) -> None:
        self.ns = ns
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, args=["e2e", "--ros-args", "-r", f"__ns:={ns}"])
        self.node = Node("e2e_listener", context=self.ctx)
        self.commands: Counter = Counter()
        self.command_data: dict = {}
        self.decisions: list[Decision] = []
        self.observations: list[tuple[int, int]] = []
        # When this process saw each observation and its first command (time.monotonic()).
        self.observation_times: dict[tuple[int, int], float] = {}
        self.command_times: dict[tuple[int, int], float] = {}
        self._lock = threading.Lock()
        self._on_observation = None
        # A deep reader history: lockstep runs at a few ms per step and this Python executor can
        # fall behind under load; with the nodes' depth (10) its own cache would drop messages
        # that were delivered (seen: 14-16 commands of one episode).
        def deep(q: QoSProfile) -> QoSProfile:
            return QoSProfile(depth=100_000, reliability=q.reliability, durability=q.durability,
                              history=HistoryPolicy.KEEP_LAST)
        self.sub_cmd = self.node.create_subscription(Command, "command", self._on_cmd, deep(QOS_COMMAND))
        self.sub_dec = self.node.create_subscription(Decision, "decision", self._on_dec, deep(QOS_DECISION))
        self.sub_obs = self.node.create_subscription(Observation, "observation", self._on_obs,
                                                     deep(QOS_OBSERVATION))
        self.obs_pub = self.node.create_publisher(Observation, "observation", QOS_OBSERVATION)
        # The arbiter's latched status: receiving it shows that the arbiter's participant matched
        # this participant's readers (see heard_listener).
        self.status: ArbiterStatus | None = None
        self.sub_status = self.node.create_subscription(
            ArbiterStatus, "arbiter/status", self._on_status,
            QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL, history=HistoryPolicy.KEEP_LAST))
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        threading.Thread(target=self.executor.spin, daemon=True).start()

    def on_observation(self, callback) -> None:
        """Calls `callback(listener, msg)` for every observation seen (in the executor thread)."""
        self._on_observation = callback

    def publish_observation(self, episode: int, step: int, data) -> None:
        o = Observation()
        o.header.stamp = self.node.get_clock().now().to_msg()
        o.episode, o.step, o.data = episode, step, [float(x) for x in data]
        self.obs_pub.publish(o)

    def _on_cmd(self, m: Command) -> None:
        now = time.monotonic()
        with self._lock:
            self.command_times.setdefault((m.episode, m.step), now)
            self.commands[(m.episode, m.step)] += 1
            self.command_data[(m.episode, m.step)] = list(m.data)

    def _on_dec(self, m: Decision) -> None:
        with self._lock:
            self.decisions.append(m)

    def _on_status(self, m: ArbiterStatus) -> None:
        with self._lock:
            self.status = m

    def heard_arbiter(self) -> bool:
        with self._lock:
            return self.status is not None

    def _on_obs(self, m: Observation) -> None:
        now = time.monotonic()
        with self._lock:
            self.observation_times.setdefault((m.episode, m.step), now)
            self.observations.append((m.episode, m.step))
        if self._on_observation is not None:
            self._on_observation(self, m)

    def wait_for_arbiter(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        ns = self.ns
        while time.monotonic() < deadline:
            n = self.node
            if (self.sub_cmd.get_publisher_count() >= 1 and self.sub_dec.get_publisher_count() >= 1
                    # the graph: expert and novice publish, the arbiter listens to both
                    and n.count_publishers(f"{ns}/expert/command") >= 1
                    and n.count_publishers(f"{ns}/novice/command") >= 1
                    and n.count_subscribers(f"{ns}/expert/command") >= 1
                    and n.count_subscribers(f"{ns}/novice/command") >= 1):
                return True
            time.sleep(0.05)
        return False

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.ctx.try_shutdown()


def heard_listener(ns: str, timeout_s: float = 20.0, attempts: int = 3) -> Listener | None:
    """A Listener in `ns` whose readers the (running, announced) arbiter has matched: it got the
    arbiter's latched arbiter/status. Else None after `attempts` participants.

    Why: the listener's graph listing the arbiter's writers (count_publishers) says only that
    this participant (Fast DDS) knows them; a RustDDS writer sends to a reader only once it has
    that reader's SEDP announcement, and under load it sometimes never gets one participant's
    (ros_harness.start_nodes: one whole SEDP stream, for good). Such a listener sees nothing
    (CI, test_fleet_alloc: "robot_0's listener saw no Decision", twice in a row). Waiting longer
    does not help; a new participant does. Each retry says so on stderr (LAST RESORT)."""
    for attempt in range(1, attempts + 1):
        lst = Listener(ns)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not lst.heard_arbiter():
            time.sleep(0.05)
        if lst.heard_arbiter():
            return lst
        lst.close()
        print(f"[loop_harness] LAST RESORT: listener {attempt} in {ns} got no arbiter/status from the "
              f"arbiter within {timeout_s:.0f} s; a new participant", file=sys.stderr)
    return None


def expert_matched(arbiter_log: Path, timeout_s: float = 30.0) -> bool:
    """Whether the arbiter logged that it matched the expert's publisher (it logs that, or that
    it gave up, after at most 3 x its startup_wait_ms: two DDS rebuilds)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        text = arbiter_log.read_text(errors="replace") if arbiter_log.exists() else ""
        if "expert publisher on" in text:
            return True
        if "announcing anyway" in text:
            return False
        time.sleep(0.1)
    return False


def spawn(cmd: list, log: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1", RUST_LOG=os.environ.get("RUST_LOG", "info"))
    return subprocess.Popen([str(c) for c in cmd], stdout=log.open("w"), stderr=subprocess.STDOUT,
                            env=env, cwd=ROOT)


def stop(p: subprocess.Popen) -> int | None:
    if p.poll() is None:
        p.terminate()
        try:
            return p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
            return None
    return p.returncode


def kill9(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGKILL)
        p.wait()


def logs(tmp: Path) -> str:
    return "\n".join(f"--- {p.name}\n{p.read_text()[-2500:]}" for p in sorted(tmp.glob("*.log")))


def ros_args(ns: str, *params: str, task: str = "reacher") -> list[str]:
    """`--ros-args` for the loop's nodes: the namespace, the task's params file, then `-p`s."""
    out = ["--ros-args", "-r", f"__ns:={ns}"]
    params_file = ROOT / "config" / f"{task}.yaml"
    if params_file.is_file():
        out += ["--params-file", str(params_file)]
    for p in params:
        out += ["-p", p]
    return out


def start_arbiter(tmp: Path, ns: str, *args, params: tuple = (), prefix: tuple = (),
                  name: str = "arbiter", task: str = "reacher") -> subprocess.Popen:
    """`bagger arbiter ARGS` (after `prefix`, e.g. a wrapper that mounts its disk), lockstep."""
    return spawn([*prefix, BAGGER, "arbiter", *args,
                  *ros_args(ns, "mode:=lockstep", "seed:=0", *params, task=task)],
                 tmp / f"{name}.log")


def start_peers(tmp: Path, ns: str, expert_args: tuple = (), task: str = "reacher") -> list[subprocess.Popen]:
    """`bagger novice` and the task's expert."""
    return [
        spawn([BAGGER, "novice", *ros_args(ns, task=task)], tmp / "novice.log"),
        spawn([sys.executable, "-m", "sim_bridge", "expert", "--task", task, *expert_args,
               "--ros-args", "-r", f"__ns:={ns}"], tmp / "expert.log"),
    ]


def run_sim(tmp: Path, ns: str, episodes: int, *extra, seed: int = 100, name: str = "sim",
            timeout: float = 300, task: str = "reacher", subscribers: int = 3) -> tuple[int | None, Path]:
    """Runs the task's sim for `episodes` (lockstep unless `extra` says otherwise); returns its
    exit code (None: it did not finish in `timeout`) and its metrics CSV. The sim starts once
    `subscribers` readers of its observations matched (arbiter, novice, expert; 4 when a
    Listener must see every observation: it would miss those published before it matched)."""
    csv = tmp / f"{name}.csv"
    sim = spawn([sys.executable, "-m", "sim_bridge", "sim", "--task", task,
                 "--episodes", str(episodes), "--seed", str(seed), "--subscribers", str(subscribers),
                 "--csv", csv, *extra, "--ros-args", "-r", f"__ns:={ns}"], tmp / f"{name}.log")
    try:
        rc = sim.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        stop(sim)
        rc = None
    return rc, csv


def start_loop(tmp: Path, ns: str, *arbiter_args, params: tuple = (), prefix: tuple = (),
               expert_args: tuple = (), before_start=None, task: str = "reacher") -> list[subprocess.Popen]:
    """Starts the arbiter, the novice and the expert once: [arbiter, novice, expert].
    `before_start` runs before the start (e.g. to make the recording directory).

    No restarts: when the expert's publisher has not matched within startup_wait_ms the
    arbiter rebuilds its own DDS side (a new participant) and waits again
    (docs/BENCHMARKS.md, Startup). If it still announces without the expert, this prints one
    line (the test's own checks then say what that cost) instead of starting the nodes again."""
    if before_start is not None:
        before_start()
    procs = [start_arbiter(tmp, ns, *arbiter_args, params=params, prefix=prefix, task=task),
             *start_peers(tmp, ns, expert_args, task=task)]
    log = tmp / "arbiter.log"
    if not expert_matched(log, timeout_s=60.0):
        print(f"[loop] the arbiter announced without matching the expert's publisher ({log})")
    text = log.read_text(errors="replace") if log.exists() else ""
    rebuilds = text.count("rebuilding its DDS side")
    if rebuilds:
        print(f"[loop] the arbiter rebuilt its DDS side {rebuilds} time(s) at start")
    return procs


@contextlib.contextmanager
def running_loop(tmp: Path, ns: str, *arbiter_args, task: str = "reacher"):
    """The loop started once (`start_loop`) with a Listener on `ns`: yields (procs, listener),
    and stops everything after. Skips the test when the release binary has no arbiter."""
    why = arbiter_available()
    if why:
        pytest.skip(why)
    procs = start_loop(tmp, ns, *arbiter_args, task=task)
    listener = Listener(ns)
    try:
        yield procs, listener
    finally:
        listener.close()
        for p in procs:
            stop(p)
