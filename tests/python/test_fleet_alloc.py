"""Scarce experts through real DDS (issue 15): 2 Reacher sims, 2 arbiters (novice in_process,
expert on demand), 1 expert and `bagger allocator` in one isolated namespace.

Both robots' episodes finish; the expert answers only the requests the allocator granted (it
is forwarded exactly those, and the robots get exactly its answers back); every step deferred
(Decision reason expert_deferred) got the safe command (fallback zero: [0, 0]); the
allocator's counters agree with the arbiters' Decisions and idle counts.

Run: launch_scripts/isolated.sh .venv/bin/python -m pytest -q tests/python/test_fleet_alloc.py
"""

from __future__ import annotations

import re
import sys
from collections import Counter
import threading
import time
from pathlib import Path

import pytest
from bagger_msgs.msg import Command, Decision, ExpertRequest
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from loop_harness import BAGGER, Listener, arbiter_available, heard_listener, logs, spawn, start_arbiter, stop

ROBOTS = ("robot_0", "robot_1")
EPISODES = 5
# Lockstep waits long enough that load cannot turn a slow answer into a fallback: each step
# the gate gives the expert is answered or deferred.
WAITS = ("novice_timeout_ms:=5000.0", "expert_timeout_ms:=5000.0")
# A tight tau: the gate gives the expert every step, trained model or not, so the two robots
# ask at the same time and one of them waits.
TIGHT = ("tau:=0.001",)
# The expert takes 10 ms of CPU per answer (a person or a planner is slower still): a robot
# with the expert steps at most at 100 Hz, so the two runs overlap even when one sim starts
# a second after the other (a lockstep Reacher episode otherwise takes ~0.1 s).
EXPERT_COST_MS = 10


def deep() -> QoSProfile:
    return QoSProfile(depth=100_000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)


class Tap:
    """Counts the messages on one Command or ExpertRequest topic, as (episode, step)."""

    def __init__(self, listener: Listener, kind, topic: str) -> None:
        self.seen: list[tuple[int, int]] = []
        self._lock = threading.Lock()
        self._sub = listener.node.create_subscription(kind, topic, self._on, deep())

    def _on(self, m) -> None:
        with self._lock:
            self.seen.append((int(m.episode), int(m.step)))

    def get(self) -> list[tuple[int, int]]:
        with self._lock:
            return list(self.seen)


class DiscoveryMiss(Exception):
    """A run that says nothing: a test listener that no writer of the run ever matched (RustDDS /
    Fast DDS one-sided discovery, see ros_harness.start_nodes), or two robots' runs that hardly
    overlapped (one sim's discovery took seconds), so they never competed for the expert."""


@pytest.mark.parametrize("priority", ["ucb", "cur", "random"])
def test_two_robots_share_one_expert(tmp_path: Path, priority: str) -> None:
    why = arbiter_available()
    if why:
        pytest.skip(why)
    out = spawn([BAGGER, "allocator", "--help"], tmp_path / "help.log")
    if out.wait(timeout=30) != 0:
        pytest.skip("this build has no `bagger allocator`")
    for attempt in (1, 2):
        try:
            run_case(tmp_path / f"attempt{attempt}", priority)
            return
        except DiscoveryMiss as e:
            if attempt == 2:
                raise AssertionError(f"twice a listener saw nothing: {e}") from e
            print(f"[test_fleet_alloc] LAST RESORT: {e}; running the case again", file=sys.stderr)


def run_case(tmp_path: Path, priority: str) -> None:
    tmp_path.mkdir(parents=True, exist_ok=True)
    procs = []
    listeners: list[Listener] = []
    try:
        robots = "[" + ",".join(f"'{r}'" for r in ROBOTS) + "]"
        alloc = spawn([BAGGER, "allocator", "--ros-args", "-r", "__ns:=/fleet", "-p", f"robots:={robots}",
                       "-p", "experts:=1", "-p", f"priority:={priority}", "-p", "min_int_steps:=5", "-p", "seed:=0"],
                      tmp_path / "allocator.log")
        procs.append(alloc)
        procs.append(spawn([sys.executable, "-m", "sim_bridge", "expert", "--task", "reacher", "--mode",
                            "on-demand", "--cost-ms", str(EXPERT_COST_MS),
                            "--ros-args", "-r", "__ns:=/fleet/expert_0"], tmp_path / "expert.log"))
        fleet = Listener("/fleet")
        listeners.append(fleet)
        forwarded = Tap(fleet, ExpertRequest, "/fleet/expert_0/expert/request")
        answers = Tap(fleet, Command, "/fleet/expert_0/expert/command")
        for r in ROBOTS:
            procs.append(start_arbiter(tmp_path, f"/{r}", params=("novice:=in_process", "expert_mode:=on_demand",
                                                                   *WAITS, *TIGHT), name=f"arbiter_{r}"))
        # The taps on the expert's topics see their writers (allocator, expert) before the sims
        # start, so that they miss as little as possible (the check below tolerates a late match).
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not (
                fleet.node.count_publishers("/fleet/expert_0/expert/request") > 0
                and fleet.node.count_publishers("/fleet/expert_0/expert/command") > 0):
            time.sleep(0.1)
        # Both arbiters up (status announced) before the sims start, so that the two robots run
        # at the same time and compete for the expert.
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and not all(
                " up: " in (tmp_path / f"arbiter_{r}.log").read_text(errors="replace") for r in ROBOTS):
            time.sleep(0.1)
        taps = {}
        for r in ROBOTS:
            heard = heard_listener(f"/{r}")
            if heard is None:
                raise DiscoveryMiss(f"no listener in /{r} got the arbiter's status")
            listeners.append(heard)
            taps[r] = (heard, Tap(heard, Command, "expert/command"), Tap(heard, ExpertRequest, "expert/request"))
        # Each robot's listener is one whose readers the arbiter matched (it got the latched
        # status; a new participant if not), and sees the arbiter's decision and command writers (and the
        # arbiter its observation reader: the sim waits for 2 subscribers) before its sim starts:
        # the checks below count every Decision.
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not all(
                taps[r][0].node.count_publishers(f"/{r}/decision") > 0
                and taps[r][0].node.count_publishers(f"/{r}/command") > 0 for r in ROBOTS):
            time.sleep(0.1)
        sims = [spawn([sys.executable, "-m", "sim_bridge", "sim", "--task", "reacher", "--episodes", str(EPISODES),
                       "--seed", str(100 + 10 * i), "--subscribers", "2",
                       "--wait-topics", "expert/command,expert/request,expert/deferred",
                       "--csv", tmp_path / f"sim_{r}.csv", "--ros-args", "-r", f"__ns:=/{r}"],
                      tmp_path / f"sim_{r}.log") for i, r in enumerate(ROBOTS)]
        deadline = time.monotonic() + 300
        for s in sims:
            try:
                rc = s.wait(timeout=max(1.0, deadline - time.monotonic()))
            except Exception:
                stop(s)
                rc = None
            assert rc == 0, logs(tmp_path)
        time.sleep(1.0)  # the last messages to the listeners
        assert stop(alloc) == 0, logs(tmp_path)
        text = (tmp_path / "allocator.log").read_text()
        counts = {m[1]: tuple(int(x) for x in m.groups()[1:])
                  for m in re.finditer(r"robot (\S+) granted (\d+) deferred (\d+) answered (\d+)", text)}
        assert set(counts) == set(ROBOTS), text[-2000:]

        granted = sum(c[0] for c in counts.values())
        answered = sum(c[2] for c in counts.values())
        deferred_total = sum(c[1] for c in counts.values())
        # The expert was sent the granted requests and answered only those. (The taps are
        # Python readers of writers with a history of 10: under load they may miss a few of
        # what the nodes got; the arbiters' Decisions below are exact.)
        fwd, ans = forwarded.get(), answers.get()
        assert len(fwd) <= granted, (len(fwd), counts)
        # Each tap may have matched its writer late (it is not one of the peers the sims wait
        # for): compare from the first forwarded request the tap saw on (keys are the expert's
        # own numbering, increasing in time; the tap is reliable with a deep history after that).
        assert fwd, "the forwarded-request tap saw nothing"
        start = min(fwd)
        assert {a for a in ans if a >= start} <= set(fwd), "the expert answered a request it was not forwarded"
        assert len(ans) == len(set(ans)) <= answered <= granted, (len(ans), counts)
        spans = {}
        for r in ROBOTS:
            with taps[r][0]._lock:
                st = [d.header.stamp.sec + 1e-9 * d.header.stamp.nanosec for d in taps[r][0].decisions]
            if not st:
                raise DiscoveryMiss(f"{r}'s listener saw no Decision")
            spans[r] = (min(st), max(st))
        overlap = min(b for _, b in spans.values()) - max(a for a, _ in spans.values())
        if deferred_total == 0 and overlap < 0.5:
            # One sim started (discovery under load) after the other had nearly finished: the
            # robots never competed, so the case says nothing about sharing; run it again.
            raise DiscoveryMiss(f"the two robots' runs overlapped only {overlap:.2f} s")
        assert deferred_total > 0, ("one expert for two robots that both need it: some steps wait; "
                                    f"the runs overlapped {overlap:.2f} s")

        idle_logged = 0
        for r in ROBOTS:
            lst, relayed, asked = taps[r]
            g, d, a = counts[r]
            with lst._lock:
                decisions = list(lst.decisions)
                commands = dict(lst.command_data)
            rows = (tmp_path / f"sim_{r}.csv").read_text().splitlines()
            steps = sum(int(x.split(",")[rows[0].split(",").index("length")]) for x in rows[1:])
            assert len(rows) - 1 == EPISODES and len(decisions) == steps, (r, len(decisions), steps)
            # The robot got the expert's answers to its granted requests, nothing else.
            assert len(relayed.get()) <= a <= g
            assert len(asked.get()) <= g + d, (r, len(asked.get()), counts[r])
            deferred = [x for x in decisions if x.reason == "expert_deferred"]
            by_expert = [x for x in decisions if x.source == Decision.SOURCE_EXPERT]
            # Each step the robot asked for was answered (the expert acted) or deferred.
            assert len(deferred) == d, (r, len(deferred), counts[r])
            assert len(by_expert) == a, (r, len(by_expert), counts[r])
            # tau 0.001: the gate gives the expert every step, except where psi's bound itself is
            # below 0.001 (possible once it is trained: psi's mean is a regression output), where
            # the novice acts without a request; nothing else (no fallback other than deferral).
            by_novice = [x for x in decisions if x.source == Decision.SOURCE_NOVICE and x.reason == "ucb_within_tau"]
            others = Counter((x.source, x.reason) for x in decisions
                             if x.reason != "expert_deferred" and x.source != Decision.SOURCE_EXPERT)
            assert len(deferred) + len(by_expert) + len(by_novice) == steps, f"{r}: {others}"
            assert len(by_novice) <= steps // 20, f"tau 0.001 and the novice acted on {len(by_novice)} of {steps}"
            for x in deferred:
                assert x.source == Decision.SOURCE_FALLBACK and not x.query
                assert commands[(x.episode, x.step)] == [0.0, 0.0], (r, x.episode, x.step)
            log = (tmp_path / f"arbiter_{r}.log").read_text()
            idle = [int(m) for m in re.findall(r"  idle +(\d+)", log)]
            assert len(idle) == EPISODES, log[-2000:]
            assert sum(idle) == d
            idle_logged += sum(idle)
            print(f"[fleet-alloc {priority}] {r}: {steps} steps, granted {g}, deferred {d}, answered {a}, "
                  f"expert acted {len(by_expert)}, idle per episode {idle}; taps: requests "
                  f"{len(asked.get())}, answers relayed {len(relayed.get())}")
        assert idle_logged == deferred_total
        print(f"[fleet-alloc {priority}] expert: forwarded {len(fwd)} (tap) of {granted} granted, "
              f"answers {len(ans)} (tap)")
    finally:
        for lst in listeners:
            lst.close()
        for p in procs:
            stop(p)
