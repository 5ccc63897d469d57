"""Faults injected into the real loop (sim_bridge sim + expert + `bagger novice` + `bagger
arbiter`, lockstep Reacher, real DDS in an isolated namespace): what a glitching sensor, a
read-only or full disk, `kill -9` and a dead expert do to the arbiter.

The same faults are tested without DDS, event by event, in tests/arbiter_node.rs; this file
checks that the node on DDS behaves as that type does.
"""

from __future__ import annotations

import signal
import subprocess
import threading
import time
from collections import Counter
from pathlib import Path

import pytest
import yaml
from bagger_msgs.msg import Decision

from loop_harness import (BAGGER, Listener, arbiter_available, expert_matched, kill9, logs, run_sim, start_arbiter,
                          start_loop, start_peers, stop)
from conftest import ROOT
from sim_bridge.bags import mcap_files, read_queries
from sim_bridge.metrics import read_metrics

NS = "/faults"


def any_reader_count(bag: Path) -> int:
    """Messages in a bag directory as rosbags' AnyReader (the ROS tools' reader) sees them."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        return sum(1 for _ in r.messages())
IN_TMPFS = ROOT / "tests" / "python" / "in_tmpfs.sh"
GLITCH_STEP = 4294967295


@pytest.fixture
def loop(isolated_dds, tmp_path: Path):
    """Starts the loop with the arbiter arguments given; stops everything at the end."""
    why = arbiter_available()
    if why:
        pytest.skip(why)
    started: list = []
    listeners: list = []

    def start(*arbiter_args, params: tuple = (), prefix: tuple = (), before_start=None):
        procs = start_loop(tmp_path, NS, *arbiter_args, params=params, prefix=prefix,
                           before_start=before_start)
        started.extend(procs)
        if not listeners:
            listeners.append(Listener(NS))
        assert listeners[0].wait_for_arbiter(60), "the arbiter never came up\n" + logs(tmp_path)
        return procs, listeners[0]

    try:
        yield start
    finally:
        for listener in listeners:
            listener.close()
        for p in started:
            stop(p)


def one_command_per_step(rows, listener: Listener) -> None:
    for r in rows:
        assert r["commands"] == r["length"] and r["missing_commands"] == 0, r
        assert r["decisions"] == r["length"], r
    steps = sorted((int(r["episode"]), k) for r in rows for k in range(int(r["length"])))
    # The sim has its commands when it exits; the listener is one more reader, whose executor
    # may still be behind (a Python thread on a loaded machine): give it time to catch up.
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and len(listener.commands) < len(steps):
        time.sleep(0.05)
    assert sorted(listener.commands) == steps
    assert set(listener.commands.values()) == {1}


def test_a_glitched_observation_is_refused_and_the_run_goes_on(loop, tmp_path: Path) -> None:
    """One extra Observation{episode 2, step 4294967295} in the middle of episode 2 (the
    user's report: every later observation of the episode was dropped and the sim timed out)."""
    procs, listener = loop("--record-dir", tmp_path / "record")
    injected = []

    def glitch(lst: Listener, m) -> None:
        if (m.episode, m.step) == (2, 4) and not injected:
            injected.append(True)
            lst.publish_observation(2, GLITCH_STEP, m.data)

    listener.on_observation(glitch)
    # subscribers=4: the sim waits for the listener's observation reader too (on a loaded CI
    # machine it matched after episode 2 step 4 had gone by, and the glitch was never sent).
    rc, csv = run_sim(tmp_path, NS, 4, "--first-episode", "0", "--step-timeout", "5", subscribers=4)
    assert rc == 0, logs(tmp_path)
    assert injected, "the glitch was published"
    rows = read_metrics(csv)
    assert [int(r["episode"]) for r in rows] == [0, 1, 2, 3]
    one_command_per_step(rows, listener)
    assert [int(r["refused_observations"]) for r in rows] == [0, 0, 1, 0]
    refused = [d for d in listener.decisions if d.source == Decision.SOURCE_REFUSED]
    assert [(d.episode, d.step, d.reason) for d in refused] == [
        (2, GLITCH_STEP, "obs_rejected_out_of_window")]
    # Every observation the sim published, and the glitch, got exactly one Decision.
    per_obs = Counter((d.episode, d.step) for d in listener.decisions)
    published = Counter((int(r["episode"]), k) for r in rows for k in range(int(r["length"])))
    published[(2, GLITCH_STEP)] += 1
    assert per_obs == published, "one Decision per observation"
    for p in procs:
        assert p.poll() is None, logs(tmp_path)


def test_a_read_only_disk_acknowledges_no_query(loop, tmp_path: Path) -> None:
    """The recording directory is on a read-only file system (root writes through chmod, so a
    read-only mount): no Decision says query=true, D stays empty (the bag and D agree), the
    labels are counted as unrecorded."""
    record = tmp_path / "record"
    prefix = (IN_TMPFS, "64k", "ro", record, tmp_path / "record-copy", "--")
    procs, listener = loop("--record-dir", record, prefix=prefix)
    rc, csv = run_sim(tmp_path, NS, 2, "--first-episode", "0")
    assert rc == 0, logs(tmp_path)
    rows = read_metrics(csv)
    one_command_per_step(rows, listener)
    assert not any(d.query for d in listener.decisions), "a query acknowledged without a disk"
    assert sum(int(r["queries"]) for r in rows) == 0
    # No model can be trained on nothing: the expert labels every step, none recorded.
    assert [int(r["labels_unrecorded"]) for r in rows] == [int(r["length"]) for r in rows]
    text = (tmp_path / "arbiter.log").read_text()
    assert "Read-only file system" in text, text[-3000:]


def test_a_full_disk_acknowledges_only_what_is_on_disk(loop, tmp_path: Path) -> None:
    """The recording directory fills up mid-run (a 64 kB file system, DAgger labelling every
    step): every Decision with query=true is in the bag afterwards, the rest is counted."""
    record = tmp_path / "record"
    copy = tmp_path / "record-copy"
    prefix = (IN_TMPFS, "64k", "rw", record, copy, "--")
    procs, listener = loop("--record-dir", record, params=("gate:=dagger",), prefix=prefix)
    rc, csv = run_sim(tmp_path, NS, 6, "--first-episode", "0")
    assert rc == 0, logs(tmp_path)
    stop(procs[0])  # the wrapper copies the bag out once the arbiter has closed it
    rows = read_metrics(csv)
    one_command_per_step(rows, listener)
    acked = Counter((d.episode, d.step) for d in listener.decisions if d.query)
    on_disk = Counter((q.episode, q.step) for q in read_queries(mcap_files(copy)))
    unrecorded = sum(int(r["labels_unrecorded"]) for r in rows)
    print(f"full disk: {sum(acked.values())} acknowledged, {len(on_disk)} on disk, {unrecorded} not recorded "
          f"of {sum(int(r['length']) for r in rows)} labelled steps")
    assert unrecorded > 0, "the disk never filled: make it smaller"
    assert len(acked) > 0, "nothing was recorded before the disk filled"
    assert on_disk == acked, (len(on_disk), len(acked))
    assert sum(int(r["queries"]) for r in rows) == sum(acked.values())
    # DAgger labels every step: each was either recorded or counted as lost.
    assert sum(acked.values()) + unrecorded == sum(int(r["length"]) for r in rows)


def test_nodes_stopped_and_resumed_carry_on(isolated_dds, tmp_path: Path) -> None:
    """The arbiter, the novice and the expert, up and matched, each stopped (SIGSTOP) for 0.3 s
    and resumed (a debugger, Ctrl-Z then fg, a supervisor pausing a node) three times before the
    sim starts; then the three nodes once each after episode 0, while the sim runs: every step still
    gets one command and one Decision, and no node dies.

    A thread blocked in epoll_wait with nothing ready gets EINTR on the resume, on which upstream
    rustdds ended its event loop (vendor/README.md). The arbiter here, with peers and its own
    timers, did not hit it in 3 runs of the unpatched build (an idle arbiter with no peers did,
    at the first resume); test_novice_node.py is the patch's check (unpatched: 3 of 3 failed)."""
    why = arbiter_available()
    if why:
        pytest.skip(why)
    expert, arbiter, novice = None, None, None
    listener = None
    try:
        novice, expert = start_peers(tmp_path, NS)
        arbiter = start_arbiter(tmp_path, NS, "--record-dir", tmp_path / "record")
        assert expert_matched(tmp_path / "arbiter.log", timeout_s=60.0), logs(tmp_path)
        for _ in range(3):
            for p in (arbiter, novice, expert):
                p.send_signal(signal.SIGSTOP)
                time.sleep(0.3)
                p.send_signal(signal.SIGCONT)
        listener = Listener(NS)
        assert listener.wait_for_arbiter(60), "the arbiter never came up\n" + logs(tmp_path)
        procs = (arbiter, novice, expert)
        mid: list[str] = []

        def pause_each() -> None:
            for name, p in zip(("arbiter", "novice", "expert"), procs, strict=True):
                p.send_signal(signal.SIGSTOP)
                time.sleep(0.3)
                p.send_signal(signal.SIGCONT)
                mid.append(name)

        def after_episode_0() -> None:
            # The sim logs each episode as it ends; the pauses then fall in the next ones (the
            # listener's own reader is no trigger: it may match the sim's writer late).
            sim_log = tmp_path / "sim.log"
            deadline = time.monotonic() + 120.0
            while time.monotonic() < deadline:
                if sim_log.exists() and "episode 0:" in sim_log.read_text(errors="replace"):
                    mid.append("started")
                    pause_each()
                    return
                time.sleep(0.005)

        pauser = threading.Thread(target=after_episode_0, daemon=True)
        pauser.start()
        rc, csv = run_sim(tmp_path, NS, 6, "--first-episode", "0", "--step-timeout", "10", subscribers=4)
        assert rc == 0, logs(tmp_path)
        rows = read_metrics(csv)
        assert [int(r["episode"]) for r in rows] == list(range(6))
        one_command_per_step(rows, listener)
        pauser.join(10.0)
        assert mid == ["started", "arbiter", "novice", "expert"], mid
        for p in procs:
            assert p.poll() is None, logs(tmp_path)
        text = (tmp_path / "arbiter.log").read_text(errors="replace")
        assert "poll failed" not in text and "Failed in waiting of poll" not in text, text[-3000:]
    finally:
        if listener is not None:
            listener.close()
        for p in (arbiter, novice, expert):
            if p is not None:
                stop(p)


def test_kill_9_then_resume_continues_with_the_next_episode(loop, tmp_path: Path) -> None:
    record = tmp_path / "record"
    procs, listener = loop("--record-dir", record)
    rc, csv1 = run_sim(tmp_path, NS, 3, "--first-episode", "0", name="sim1")
    assert rc == 0, logs(tmp_path)
    kill9(procs[0])
    first = read_queries(mcap_files(record))
    assert first, "queries recorded before the crash"
    for p in procs[1:]:
        stop(p)
    # The file left by kill -9 has no summary: the ROS tools' readers refuse it until
    # `bagger recover` rewrites it (and metadata.yaml).
    from rosbags.highlevel import AnyReaderError

    with pytest.raises(AnyReaderError):
        any_reader_count(record)
    out = subprocess.run([str(BAGGER), "recover", str(record)], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr
    n = any_reader_count(record)
    assert n >= len(first) + 3, (n, len(first))  # the queries and the episode events
    meta = yaml.safe_load((record / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["message_count"] == n
    procs2, listener2 = loop("--resume", record)
    # No --first-episode: the sim continues after the arbiter's last_episode_processed.
    rc, csv2 = run_sim(tmp_path, NS, 2, name="sim2")
    assert rc == 0, logs(tmp_path)
    rows = read_metrics(csv2)
    assert [int(r["episode"]) for r in rows] == [3, 4], "resume continues after episode 2"
    stop(procs2[0])
    keys = Counter((q.episode, q.step) for q in read_queries(mcap_files(record)))
    assert max(keys.values()) == 1, "an (episode, step) recorded twice"
    assert {e for e, _ in keys} <= {0, 1, 2, 3, 4}
    text = (tmp_path / "arbiter.log").read_text()
    assert f"resumed {len(first)} queries, last episode 2" in text, text[-3000:]


def test_a_dead_expert_gets_zero_torque(loop, tmp_path: Path) -> None:
    """The expert is killed after episode 0: every later step the novice may not take gets the
    zero command (Reacher is torque-controlled: holding the last torque is not safe)."""
    procs, listener = loop("--record-dir", tmp_path / "record", params=("expert_timeout_ms:=100.0",))
    rc, _ = run_sim(tmp_path, NS, 1, "--first-episode", "0", name="sim1")
    assert rc == 0, logs(tmp_path)
    kill9(procs[2])
    rc, csv = run_sim(tmp_path, NS, 1, "--first-episode", "1", "--wait-topics", "novice/command",
                      "--subscribers", "2", name="sim2")
    assert rc == 0, logs(tmp_path)
    rows = read_metrics(csv)
    assert int(rows[0]["commands"]) == int(rows[0]["length"])
    fallback = [d for d in listener.decisions if d.episode == 1 and d.source == Decision.SOURCE_FALLBACK]
    assert fallback, "no fallback without an expert"
    for d in fallback:
        assert d.reason == "expert_missing", d.reason
        assert listener.command_data[(d.episode, d.step)] == [0.0, 0.0]
    assert int(rows[0]["fallbacks"]) == len(fallback)


def test_bad_parameters_exit_with_one_line(isolated_dds) -> None:
    """The user's list: each exits non-zero, before DDS, with one line naming the parameter."""
    for name, value in [("expert_timeout_ms", "1e300"), ("obs_dim", "0"), ("tau", "-1.0"),
                        ("k", "1e308"), ("novelty_std", "-1.0"), ("gp_inducing", "0")]:
        out = subprocess.run([str(BAGGER), "arbiter", "--ros-args", "-p", f"{name}:={value}"],
                             capture_output=True, text=True, timeout=30)
        assert out.returncode not in (0, 101), (name, out.returncode, out.stderr)
        lines = [line for line in out.stderr.splitlines() if line.strip()]
        assert len(lines) == 1 and name in lines[0], (name, out.stderr)


def test_in_real_time_the_fallback_is_on_time(loop, tmp_path: Path) -> None:
    """Real time at Reacher's 50 Hz with the expert killed after episode 0: the fallback goes
    out at the step deadline (step_deadline_ms, 15 ms of the 20 ms period), so the sim applies it
    at its tick; before, each fallback waited expert_timeout_ms (500 ms) and all were late."""
    procs, listener = loop("--record-dir", tmp_path / "record", params=("mode:=realtime",))
    rc, _ = run_sim(tmp_path, NS, 1, "--first-episode", "0", "--mode", "realtime", name="sim1")
    assert rc == 0, logs(tmp_path)
    kill9(procs[2])
    rc, csv = run_sim(tmp_path, NS, 1, "--first-episode", "1", "--mode", "realtime",
                      "--wait-topics", "novice/command", subscribers=3, name="sim2")
    assert rc == 0, logs(tmp_path)
    row = read_metrics(csv)[0]
    fallback = [d for d in listener.decisions if d.episode == 1 and d.source == Decision.SOURCE_FALLBACK]
    print(f"real time, expert dead: {len(fallback)} fallback steps, {int(row['late_commands'])} late "
          f"commands, {int(row['missing_commands'])} missing of {int(row['length'])}")
    assert fallback, "no fallback without an expert"
    for d in fallback:
        assert listener.command_data[(d.episode, d.step)] == [0.0, 0.0]
    # The sim counts a command late when it comes after its 20 ms tick. With the deadline at 15 ms
    # only scheduling makes one late: 0 of 50 on a quiet machine, 3-27 of 50 at load average 13-14
    # (six builds beside the suite). With the deadline past the period (step_deadline_ms:=400,
    # checked by hand) all 50 are late: each fallback then goes out when the next observation
    # comes. At most 80% late separates the two under any load seen here.
    waits = sorted(listener.command_times[k] - listener.observation_times[k]
                   for k in ((d.episode, d.step) for d in fallback) if k in listener.observation_times)
    if waits:
        print(f"median wait from observation to fallback command: {1000 * waits[len(waits) // 2]:.1f} ms")
    assert int(row["late_commands"]) <= 0.8 * int(row["length"]), row
