"""End to end: five Reacher episodes in lockstep through the real nodes on real DDS.

sim_bridge sim + sim_bridge expert + `bagger novice` + `bagger arbiter` (the release binary that
launch_scripts/setup.sh builds), in one namespace, with this test listening on `command` and
`decision` as one more participant. Checks:
  * every step got exactly one command, and one decision;
  * the queries recorded in the arbiter's MCAP are exactly the EXPERT decisions with query=true;
  * the model version rises after each episode, and the steps of episode e+1 are gated by the
    version announced after episode e;
  * the arbiter's returns are no worse than the expert's alone on the same seeds by more than
    EPISODE_MARGIN in any episode, nor by more than MEAN_MARGIN on average.
The margins: the expert scores about -3.4 per episode and random torques -42.6 +- 4.0; in the
paper's Table I BAgger averages -8 per episode over 100 Reacher episodes (-0.8k), about 4 below
an expert, and "stays expert-like in every episode". So an episode more than 10 below the expert
(a quarter of the way to random torques) is unsafe, and the mean may trail by at most 5.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import pytest
import rclpy
from bagger_msgs.msg import Command, Decision
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from conftest import ROOT
from sim_bridge.__main__ import rollout_expert
from sim_bridge.bags import mcap_files, read_queries
from sim_bridge.metrics import read_metrics
from rclpy.qos import HistoryPolicy, QoSProfile  # noqa: E402
from sim_bridge.ros_common import QOS_COMMAND, QOS_DECISION

EPISODES = 5
START_ATTEMPTS = 3
SEED = 100
EPISODE_MARGIN = 10.0  # any one episode, against the expert alone on the same seed
MEAN_MARGIN = 5.0  # the mean over the episodes
NS = "/e2e_reacher"
BAGGER = ROOT / "target" / "release" / "bagger"
PARAMS = ROOT / "config" / "reacher.yaml"


def arbiter_available() -> str | None:
    """None when the release binary has a working arbiter; else why not."""
    if not BAGGER.is_file():
        return f"{BAGGER} missing: run launch_scripts/setup.sh"
    out = subprocess.run([str(BAGGER), "arbiter", "--help"], capture_output=True, text=True)
    if out.returncode != 0 or "--record-dir" not in out.stdout:
        return "this build's `bagger arbiter` has no --record-dir: the arbiter node is not merged yet"
    return None


class Listener:
    """One more participant: records every Command and Decision the arbiter publishes."""

    def __init__(self) -> None:
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, args=["e2e", "--ros-args", "-r", f"__ns:={NS}"])
        self.node = Node("e2e_listener", context=self.ctx)
        self.commands: Counter = Counter()
        self.decisions: list[Decision] = []
        self._lock = threading.Lock()
        # A deep reader history: lockstep runs at a few ms per step and this Python executor can
        # fall behind under load; with the nodes' depth (10) its own cache would drop messages
        # that were delivered (seen: 14-16 commands of one episode).
        deep_cmd = QoSProfile(depth=100_000, reliability=QOS_COMMAND.reliability,
                              durability=QOS_COMMAND.durability, history=HistoryPolicy.KEEP_LAST)
        deep_dec = QoSProfile(depth=100_000, reliability=QOS_DECISION.reliability,
                              durability=QOS_DECISION.durability, history=HistoryPolicy.KEEP_LAST)
        self.sub_cmd = self.node.create_subscription(Command, "command", self._on_cmd, deep_cmd)
        self.sub_dec = self.node.create_subscription(Decision, "decision", self._on_dec, deep_dec)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        threading.Thread(target=self.executor.spin, daemon=True).start()

    def _on_cmd(self, m: Command) -> None:
        with self._lock:
            self.commands[(m.episode, m.step)] += 1

    def _on_dec(self, m: Decision) -> None:
        with self._lock:
            self.decisions.append(m)

    def wait_for_arbiter(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            n = self.node
            if (self.sub_cmd.get_publisher_count() >= 1 and self.sub_dec.get_publisher_count() >= 1
                    # the graph: expert and novice publish, the arbiter listens to both
                    and n.count_publishers(f"{NS}/expert/command") >= 1
                    and n.count_publishers(f"{NS}/novice/command") >= 1
                    and n.count_subscribers(f"{NS}/expert/command") >= 1
                    and n.count_subscribers(f"{NS}/novice/command") >= 1):
                return True
            time.sleep(0.05)
        return False

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.ctx.try_shutdown()


def expert_matched(arbiter_log: Path, timeout_s: float = 30.0) -> bool:
    """Whether the arbiter logged that it matched the expert's publisher (it logs that, or that
    it gave up, after at most its startup_wait_ms, 5 s)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        text = arbiter_log.read_text(errors="replace") if arbiter_log.exists() else ""
        if "expert publisher on" in text:
            return True
        if "announcing anyway" in text:
            return False
        time.sleep(0.1)
    return False


def spawn(cmd: list[str], log: Path) -> subprocess.Popen:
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


def logs(tmp: Path) -> str:
    return "\n".join(f"--- {p.name}\n{p.read_text()[-2500:]}" for p in sorted(tmp.glob("*.log")))


@pytest.fixture
def loop(isolated_dds, tmp_path: Path):
    why = arbiter_available()
    if why:
        pytest.skip(why)
    common = ["--ros-args", "-r", f"__ns:={NS}"]
    if PARAMS.is_file():
        common += ["--params-file", str(PARAMS)]
    ros = [*common, "-p", "mode:=lockstep", "-p", "seed:=0", "-p", "obs_dim:=10", "-p", "act_dim:=2"]
    record = tmp_path / "record"
    for attempt in range(1, START_ATTEMPTS + 1):
        record.mkdir()
        procs = [
            spawn([BAGGER, "arbiter", "--record-dir", record, *ros], tmp_path / "arbiter.log"),
            spawn([BAGGER, "novice", *common], tmp_path / "novice.log"),
            spawn([sys.executable, "-m", "sim_bridge", "expert", "--task", "reacher",
                   "--ros-args", "-r", f"__ns:={NS}"], tmp_path / "expert.log"),
        ]
        if expert_matched(tmp_path / "arbiter.log") or attempt == START_ATTEMPTS:
            break
        # RustDDS <-> Fast DDS discovery can miss under load and not recover by waiting
        # (tests/python/ros_harness.py); a fresh start of the participants does.
        print(f"[e2e] start {attempt}: the arbiter never matched the expert; restarting the nodes")
        for p in procs:
            stop(p)
        shutil.rmtree(record, ignore_errors=True)
    listener = Listener()
    try:
        yield tmp_path, record, listener, procs
    finally:
        listener.close()
        for p in procs:
            stop(p)


def test_five_reacher_episodes_through_the_real_nodes(loop) -> None:
    tmp, record, listener, procs = loop
    assert listener.wait_for_arbiter(60), "the arbiter never published command/decision\n" + logs(tmp)
    csv = tmp / "metrics.csv"
    sim = spawn([sys.executable, "-m", "sim_bridge", "sim", "--task", "reacher",
                 "--episodes", str(EPISODES), "--seed", str(SEED), "--first-episode", "0",
                 "--subscribers", "3", "--csv", csv, "--ros-args", "-r", f"__ns:={NS}"],
                tmp / "sim.log")
    try:
        rc = sim.wait(timeout=300)
    except subprocess.TimeoutExpired:
        stop(sim)
        pytest.fail("the loop did not finish 5 episodes in 300 s\n" + logs(tmp))
    assert rc == 0, logs(tmp)
    for p in procs:
        assert p.poll() is None, f"{p.args[:2]} died during the run\n" + logs(tmp)
    # Stop the arbiter first: its recording is complete on disk before it exits.
    stop(procs[0])

    rows = read_metrics(csv)
    assert [int(r["episode"]) for r in rows] == list(range(EPISODES))

    # Every step got exactly one command (seen by the sim and by this listener) and one decision.
    steps = [(int(r["episode"]), k) for r in rows for k in range(int(r["length"]))]
    assert all(r["length"] == 50 for r in rows)
    for r in rows:
        assert r["commands"] == r["length"] and r["duplicate_commands"] == 0, r
        assert r["missing_commands"] == 0 and r["invalid_commands"] == 0, r
        assert r["decisions"] == r["length"], r
    assert sorted(listener.commands) == sorted(steps)
    assert set(listener.commands.values()) == {1}
    per_step = Counter((d.episode, d.step) for d in listener.decisions)
    assert sorted(per_step) == sorted(steps) and set(per_step.values()) == {1}

    # Queries on disk == EXPERT decisions with query=true, step for step.
    bags = mcap_files(record)
    assert bags, f"no MCAP under {record}\n" + logs(tmp)
    on_disk = Counter((q.episode, q.step) for q in read_queries(bags))
    acknowledged = Counter((d.episode, d.step) for d in listener.decisions
                           if d.query and d.source == Decision.SOURCE_EXPERT)
    assert sum(acknowledged.values()) > 0, "no queries at all: the first episode has no model"
    assert on_disk == acknowledged
    assert all(not d.query for d in listener.decisions if d.source != Decision.SOURCE_EXPERT)
    assert sum(r["queries"] for r in rows) == sum(acknowledged.values())

    # The model version rises after each episode and gates the next one.
    after = [int(r["model_version_after"]) for r in rows]
    assert all(b > a for a, b in zip(after, after[1:])) and after[0] >= 1, after
    for e in range(1, EPISODES):
        versions = {d.model_version for d in listener.decisions if d.episode == e}
        assert versions == {after[e - 1]}, (e, versions, after)

    # Safety in return: no worse than the expert alone by more than the margins.
    ours = [r["episode_return"] for r in rows]
    experts = [rollout_expert("reacher", int(r["seed"]))[0] for r in rows]
    worst = min(range(EPISODES), key=lambda i: ours[i] - experts[i])
    assert ours[worst] >= experts[worst] - EPISODE_MARGIN, (
        f"episode {worst}: return {ours[worst]:.2f}, the expert alone {experts[worst]:.2f}; "
        f"all: {[round(x, 2) for x in ours]} vs {[round(x, 2) for x in experts]}")
    assert sum(ours) / EPISODES >= sum(experts) / EPISODES - MEAN_MARGIN, (ours, experts)
