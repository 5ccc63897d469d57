"""expert_mode on_demand through real DDS (the release arbiter, bagger novice, sim_bridge expert
and sim in one isolated namespace).

1. Lockstep, the same seeds, stream vs on demand: identical Decisions (source, query, ucb to
   1e-9) for 3 Reacher episodes, and on demand the expert's commands equal the steps whose
   Decision needed it (it acted, or its label became a query); the CSV's expert_calls agree.
2. Real time, on demand, an expert far slower than the step deadline: every step the gate gave
   the expert gets the safe command (fallback hold: zero here), never a novice command; the
   latched arbiter/handover says SAFE, expert_pending.

Run: launch_scripts/isolated.sh .venv/bin/python -m pytest -q tests/python/test_expert_on_demand.py
"""

from __future__ import annotations

import csv
import math
import re
import subprocess
import threading
import time
from collections import Counter
from pathlib import Path

import pytest
from bagger_msgs.msg import Command, Decision, ExpertRequest, Handover
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from loop_harness import BAGGER, Listener, arbiter_available, logs, run_sim, start_loop, stop
from sim_bridge.ros_common import latched

EPISODES = 3
ON_DEMAND_SIM = ("--subscribers", "2", "--wait-topics", "expert/command,novice/command,expert/request")
# Lockstep waits long enough that load on the machine cannot turn a slow novice or expert into
# a different decision (the comparison is of the gate, not of the scheduler).
WAITS = ("novice_timeout_ms:=5000.0", "expert_timeout_ms:=5000.0")
# A loose tau: the novice acts in part of the steps from the second episode (else the two modes
# would only be compared on expert steps).
LOOSE = ("tau:=1.0",)


def deep() -> QoSProfile:
    return QoSProfile(depth=100_000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)


class ExpertTap:
    """Counts the expert's commands and the arbiter's requests, per (episode, step)."""

    def __init__(self, listener: Listener) -> None:
        self.commands: list[tuple[int, int]] = []
        self.novice: list[list[float]] = []
        self.requests: list[tuple[int, int, str]] = []
        self._lock = threading.Lock()
        # Publishers each reader has matched, on the reader's side: DDS matches the two sides on
        # their own, and a writer that has matched this reader (the expert's log) does not mean
        # that this reader has matched the writer (a CI run: the expert logged 2 matches, the tap
        # then saw none of the 50 expert commands).
        self.matched: dict[str, int] = {}
        n = listener.node

        def sub(kind, topic: str, cb):
            def on_matched(status, topic=topic) -> None:
                with self._lock:
                    self.matched[topic] = status.current_count
            return n.create_subscription(kind, topic, cb, deep(),
                                         event_callbacks=SubscriptionEventCallbacks(matched=on_matched))
        self._subs = [
            sub(Command, "expert/command", self._on_cmd),
            sub(ExpertRequest, "expert/request", self._on_req),
            sub(Command, "novice/command", self._on_novice),
        ]

    def wait_matched(self, topics: tuple[str, ...], timeout_s: float = 30.0) -> None:
        """Waits until each of this tap's readers on `topics` has matched a publisher."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                if all(self.matched.get(t, 0) >= 1 for t in topics):
                    return
            time.sleep(0.05)
        with self._lock:
            raise AssertionError(f"the tap's readers matched {self.matched}, wanted {topics}")

    def _on_cmd(self, m: Command) -> None:
        with self._lock:
            self.commands.append((m.episode, m.step))

    def _on_req(self, m: ExpertRequest) -> None:
        with self._lock:
            self.requests.append((m.episode, m.step, m.reason))

    def _on_novice(self, m: Command) -> None:
        with self._lock:
            self.novice.append([float(x) for x in m.data])


def wait_matched(log: Path, topic: str, n: int, timeout_s: float = 30.0) -> None:
    """Waits until the expert's log says its `topic` endpoint matched at least `n` peers."""
    pat = re.compile(re.escape(topic) + r": (\d+) (?:subscription|publisher)\(s\) matched")
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        text = log.read_text(errors="replace") if log.exists() else ""
        if any(int(m) >= n for m in pat.findall(text)):
            return
        time.sleep(0.05)
    raise AssertionError(f"{log}: {topic} did not match {n} peers in {timeout_s:.0f} s")


def run_loop(tmp: Path, ns: str, mode: str, *, arbiter_args: tuple = (), params: tuple = (),
             expert_args: tuple = (), sim_args: tuple = ()) -> tuple[list[Decision], ExpertTap, Listener,
                                                                     list[dict], list]:
    tmp.mkdir(parents=True, exist_ok=True)
    on_demand = mode == "on_demand"
    procs = start_loop(tmp, ns, *arbiter_args, params=(f"expert_mode:={mode}", *params),
                       expert_args=("--mode", "on-demand" if on_demand else "stream", *expert_args))
    listener = Listener(ns)
    tap = ExpertTap(listener)
    try:
        # The tap counts every expert action: the expert's writer must have matched it (and the
        # arbiter) before the first step. The expert logs its matches ("expert/command: N
        # subscription(s) matched"); a tap the writer never matched saw nothing on a CI run.
        wait_matched(tmp / "expert.log", "expert/command", 2)
        tap.wait_matched(("expert/command", "novice/command", *(("expert/request",) if on_demand else ())))
        rc, csv_path = run_sim(tmp, ns, EPISODES, *(ON_DEMAND_SIM if on_demand else ()), *sim_args)
        assert rc == 0, logs(tmp)
        time.sleep(1.0)  # the last messages to the listener
        rows = list(csv.DictReader(csv_path.open()))
        with listener._lock:
            decisions = list(listener.decisions)
        return decisions, tap, listener, rows, procs
    except BaseException:
        listener.close()
        for p in procs:
            stop(p)
        raise


def close(listener: Listener, procs: list) -> None:
    listener.close()
    for p in procs:
        stop(p)


def same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or abs(a - b) <= 1e-9


def test_on_demand_decides_as_stream_and_the_expert_computes_only_what_is_used(tmp_path: Path) -> None:
    why = arbiter_available()
    if why:
        pytest.skip(why)
    results = {}
    for mode in ("stream", "on_demand"):
        decisions, tap, listener, rows, procs = run_loop(tmp_path / mode, f"/od_{mode}", mode, params=(*WAITS, *LOOSE),
                                                          arbiter_args=("--record-dir", tmp_path / mode / "record"))
        close(listener, procs)
        results[mode] = (decisions, tap, rows)
    (ds, tap_s, rows_s), (dd, tap_d, rows_d) = results["stream"], results["on_demand"]
    key = lambda d: (d.episode, d.step)  # noqa: E731
    ds, dd = sorted(ds, key=key), sorted(dd, key=key)
    steps = sum(int(r["length"]) for r in rows_s)
    assert len(ds) == len(dd) == steps, (len(ds), len(dd), steps)
    for a, b in zip(ds, dd, strict=True):
        assert key(a) == key(b)
        assert (a.source, a.query, a.model_version) == (b.source, b.query, b.model_version), (
            f"{key(a)}: stream source {a.source} {a.reason} query {a.query}, "
            f"on_demand source {b.source} {b.reason} query {b.query}")
        assert same(a.ucb, b.ucb), (key(a), a.ucb, b.ucb)
    needed = sorted(key(d) for d in dd if d.source == Decision.SOURCE_EXPERT or d.query)
    assert sorted(tap_d.commands) == needed, "the expert computed exactly the actions used"
    assert sorted((e, k) for e, k, _ in tap_d.requests) == needed
    assert not tap_s.requests, "stream mode asks nothing"
    assert len(tap_s.commands) == steps, "streamed: one action per observation"
    assert [int(r["expert_calls"]) for r in rows_d] == [
        sum(1 for e, _ in needed if e == int(r["episode"])) for r in rows_d]
    assert [int(r["expert_calls"]) for r in rows_s] == [int(r["length"]) for r in rows_s]
    novice_steps = sum(1 for d in dd if d.source == Decision.SOURCE_NOVICE)
    assert novice_steps > 0, "the novice acted: the expert was not asked there"
    print(f"[on-demand] {steps} steps: stream expert calls {len(tap_s.commands)}, on demand "
          f"{len(tap_d.commands)} (queries {sum(d.query for d in dd)}, novice acted {novice_steps})")


def test_a_pending_expert_gets_the_safe_command_never_a_novice_command(tmp_path: Path) -> None:
    why = arbiter_available()
    if why:
        pytest.skip(why)
    # D from a short lockstep run, then a model: the novice sends commands in real time.
    decisions, _, listener, _, procs = run_loop(tmp_path / "seed", "/od_seed", "on_demand", params=WAITS,
                                                arbiter_args=("--record-dir", tmp_path / "seed" / "record"))
    close(listener, procs)
    model = tmp_path / "model.safetensors"
    out = subprocess.run([str(BAGGER), "train", str(tmp_path / "seed" / "record"), "--out", str(model),
                          "--seed", "0"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    # Real time; the expert takes 200 ms per action, the step deadline is 15 ms: it is always
    # pending. Hold fallback: the one that could re-send a novice command. A tight tau: the
    # gate gives the expert the steps (this model's psi is under 0.03 on the whole episode).
    rt = tmp_path / "rt"
    decisions, tap, listener, rows, procs = run_loop(
        rt, "/od_rt", "on_demand", arbiter_args=("--model", model),
        params=("mode:=realtime", "fallback:=hold", "min_samples:=100000", "tau:=0.0005"),
        expert_args=("--cost-ms", "200"), sim_args=("--mode", "realtime"))
    try:
        with listener._lock:
            commands = dict(listener.command_data)
        with tap._lock:
            novice = list(tap.novice)
        fallbacks = [d for d in decisions if d.source == Decision.SOURCE_FALLBACK]
        by_novice = [d for d in decisions if d.source == Decision.SOURCE_NOVICE]
        assert fallbacks, Counter((d.source, d.reason) for d in decisions)
        assert novice, "the novice sent commands"
        for d in fallbacks:
            sent = commands[(d.episode, d.step)]
            assert sent == [0.0, 0.0], (d.episode, d.step, sent)
            assert sent not in novice, "a novice command in the pending expert's place"
        for d in by_novice:
            assert commands[(d.episode, d.step)] in novice
        # A late joiner reads who is in control from the latched handover.
        got: list[Handover] = []
        sub = listener.node.create_subscription(Handover, "arbiter/handover", got.append, latched())
        deadline = time.monotonic() + 10
        while not got and time.monotonic() < deadline:
            time.sleep(0.05)
        assert got, "no latched handover"
        last = max(decisions, key=lambda d: (d.episode, d.step))
        expect = {Decision.SOURCE_NOVICE: Handover.IN_CONTROL_NOVICE,
                  Decision.SOURCE_FALLBACK: Handover.IN_CONTROL_SAFE,
                  Decision.SOURCE_EXPERT: Handover.IN_CONTROL_EXPERT}[last.source]
        assert got[-1].in_control == expect, (got[-1], last)
        if expect == Handover.IN_CONTROL_SAFE:
            assert got[-1].reason == "expert_pending"
        listener.node.destroy_subscription(sub)
        print(f"[on-demand realtime] {len(decisions)} decisions: fallback {len(fallbacks)}, "
              f"novice {len(by_novice)}, requests {len(tap.requests)}, expert answers {len(tap.commands)}")
    finally:
        close(listener, procs)
