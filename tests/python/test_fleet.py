"""launch_scripts/fleet.sh through real DDS across network namespaces (issue 15).

fleet.sh puts each robot (sim + arbiter) in its own network namespace and the experts (and, in
fleet mode, the allocator and the learner) in a "learner host" namespace, all joined by veths to
a bridge inside a fresh network namespace. These tests run it and check what came out:

1. --independent (the baseline): 3 robots x 2 episodes, one expert per robot on the learner
   host: every robot finished its episodes, every step the gate gave the expert was answered by
   its expert across the bridge (expert_calls == expert_steps, no fallback), each robot's
   queries are in its own bag, each robot's veth carried traffic both ways, and the report's
   fleet line adds up the robot lines.
2. Ctrl-C (SIGINT to fleet.sh) in the middle of a run: it exits, and no process it started is
   left.
3. The report (sim_bridge.fleet_report) on hand-written CSVs and logs: success and ROHE
   arithmetic, idle steps from the arbiter's per-episode line.

Run: launch_scripts/isolated.sh .venv/bin/python -m pytest -q tests/python/test_fleet.py
(fleet.sh makes its own namespaces; isolated.sh only keeps the rule that DDS never starts outside one.)
"""

from __future__ import annotations

import csv
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest

from sim_bridge import fleet_report
from sim_bridge.metrics import COLUMNS

ROOT = Path(__file__).resolve().parents[2]
FLEET = ROOT / "launch_scripts" / "fleet.sh"
BAGGER = ROOT / "target" / "release" / "bagger"
# Lockstep waits long enough that load on the machine cannot turn a slow expert into a fallback.
WAITS = ("-p", "expert_timeout_ms:=5000.0")


def can_make_namespaces() -> str | None:
    if not BAGGER.exists():
        return f"{BAGGER} not built"
    cmd = ["unshare", "-n", "true"] if os.geteuid() == 0 else ["unshare", "-r", "-n", "true"]
    try:
        ok = subprocess.run(cmd, capture_output=True).returncode == 0
    except OSError:
        ok = False
    return None if ok else "cannot create network namespaces here (unshare -n)"


def has_fleet_commands() -> bool:
    return all(
        subprocess.run([str(BAGGER), sub, "--help"], capture_output=True).returncode == 0
        for sub in ("learner", "allocator")
    )


def run_fleet(out: Path, *args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    cmd = [str(FLEET), "--no-setup", "--out", str(out), *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def parse_kv(line: str) -> dict[str, str]:
    return dict(re.findall(r"(\w+)=(\S+)", line))


def lines(stdout: str, prefix: str) -> list[dict[str, str]]:
    return [parse_kv(line) for line in stdout.splitlines() if line.startswith(prefix)]


def rows(path: Path) -> list[dict[str, str]]:
    return list(csv.DictReader(path.open()))


def still_running(out: Path) -> list[tuple[str, str]]:
    """The processes fleet.sh started (DIR/pids: PID NAME) that still run, and any naming DIR."""
    started = [line.split(maxsplit=1) for line in (out / "pids").read_text().splitlines()]
    left = [(pid, name) for pid, name in started if Path(f"/proc/{pid}").exists()]
    return left + [(pid, "?") for pid in subprocess.run(["pgrep", "-f", str(out)], capture_output=True,
                                                         text=True).stdout.split()]


def test_independent_robots_reach_their_experts_across_the_bridge(tmp_path: Path) -> None:
    why = can_make_namespaces()
    if why:
        pytest.skip(why)
    out = tmp_path / "indep"
    p = run_fleet(out, "--robots", "3", "--episodes", "2", "--independent", "--", *WAITS)
    log = p.stdout + p.stderr
    assert p.returncode == 0, log
    robots = lines(p.stdout, "robot robot_")
    assert len(robots) == 3, log
    fleet = lines(p.stdout, "fleet: ")
    assert len(fleet) == 1, log
    assert p.stdout.strip().splitlines()[-1].startswith("fleet: "), "the fleet line comes last"
    for i in range(3):
        r = f"robot_{i}"
        got = rows(out / r / "metrics.csv")
        assert [int(x["episode"]) for x in got] == [0, 1], (r, got)
        for x in got:
            assert int(x["length"]) == 50
            assert int(x["fallbacks"]) == 0, (r, x)
            # On demand, across the bridge: every step the gate gave the expert was answered.
            assert int(x["expert_calls"]) == int(x["expert_steps"]) > 0, (r, x)
        assert re.search(rf"^\[{r}\] episode 1:", p.stdout, re.M), f"{r}'s progress lines"
        bags = list((out / r / "record").glob("*.mcap"))
        assert bags and all(b.stat().st_size > 0 for b in bags), r
        # The arbiter trained locally (the baseline): the second episode ran with model v1.
        assert int(got[1]["model_version"]) >= 1, got
    # Each expert answered exactly its robot's requests (and printed its summary: it got the TERM).
    answers = fleet_report.expert_answers(out / "host")
    assert set(answers) == {f"expert_robot_{i}" for i in range(3)}, answers
    for i in range(3):
        calls = sum(int(x["expert_calls"]) for x in rows(out / f"robot_{i}" / "metrics.csv"))
        assert answers[f"expert_robot_{i}"][0] == calls, (i, answers, calls)
    assert not still_running(out), "every process fleet.sh started has stopped"
    net = {x["namespace"]: x for x in rows(out / "net.csv")}
    assert set(net) == {"host", "robot_0", "robot_1", "robot_2"}, net
    for ns, x in net.items():
        assert int(x["sent_bytes"]) > 0 and int(x["received_bytes"]) > 0, (ns, x)
    f = fleet[0]
    assert (f["robots"], f["experts"], f["episodes"], f["finished_episodes"]) == ("3", "3", "2", "6")
    for key in ("queries", "idle_steps", "safety_events", "successes", "expert_actions"):
        assert int(f[key]) == sum(int(r[key]) for r in robots), key
    assert int(f["queries"]) > 0
    report = rows(out / "fleet.csv")
    assert [x["robot"] for x in report] == ["robot_0", "robot_1", "robot_2", "fleet"]


def test_ctrl_c_stops_every_process_it_started(tmp_path: Path) -> None:
    why = can_make_namespaces()
    if why:
        pytest.skip(why)
    out = tmp_path / "int"
    p = subprocess.Popen([str(FLEET), "--no-setup", "--out", str(out), "--robots", "2", "--episodes", "200",
                          "--independent"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        # Once both robots have finished an episode, everything is up (robot_1 can start later
        # than robot_0: fleet.sh restarts an arbiter whose expert link matched one way only).
        robots = [out / f"robot_{i}" / "metrics.csv" for i in range(2)]
        while time.monotonic() < deadline and not all(m.is_file() for m in robots):
            time.sleep(0.2)
        time.sleep(1.0)
        assert p.poll() is None, p.communicate()[0]
        os.killpg(p.pid, signal.SIGINT)  # what a Ctrl-C in the terminal sends: the whole group
        stdout, _ = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode != 0, stdout
    assert len((out / "pids").read_text().splitlines()) >= 6  # 2 experts, 2 arbiters, 2 sims
    left = still_running(out)
    assert not left, f"processes left: {left}\n{stdout}"
    assert "fleet: robots=2" in stdout, "the report of what finished still comes"
    assert "[fleet] interrupted" in stdout and "exited early" not in stdout, stdout


def write_robot(d: Path, episodes: list[dict[str, float]], arbiter_lines: list[str]) -> None:
    d.mkdir(parents=True)
    with (d / "metrics.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        for i, e in enumerate(episodes):
            row: dict[str, object] = {c: 0 for c in COLUMNS}
            row.update(episode=i, length=50, **e)
            w.writerow(row)
    (d / "arbiter.log").write_text("\n".join(arbiter_lines) + "\n")


def test_a_run_cut_short_exits_nonzero(tmp_path: Path) -> None:
    """--timeout stops the sims before their 200 episodes: the report says which robots did not
    finish and fleet.sh exits 1 (it exited 0: the report's status was lost behind `| tee`)."""
    why = can_make_namespaces()
    if why:
        pytest.skip(why)
    r = run_fleet(tmp_path / "short", "--robots", "2", "--episodes", "200", "--independent", "--timeout", "4")
    assert r.returncode == 1, r.stdout + r.stderr
    assert "fleet: 2 robot(s) did not finish 200 episodes" in r.stderr, r.stderr
    assert still_running(tmp_path / "short") == [], r.stdout


def test_report_counts_successes_rohe_and_idle_steps(tmp_path: Path) -> None:
    line = ("[2026-12-15T13:23:58Z INFO  bagger::ros::arbiter_node] episode    {}  return     -3.02  "
            "steps    50  queries {}  idle {}  model v1")
    write_robot(tmp_path / "robot_0",
                [dict(episode_return=-4.0, queries=30, expert_steps=30, expert_calls=30, final_distance=0.01),
                 dict(episode_return=-2.0, queries=10, expert_steps=10, expert_calls=10, final_distance=0.05,
                      joint_limit_hits=2)],
                [line.format(0, 30, 5), "unrelated idle 99 line", line.format(1, 10, 7)])
    write_robot(tmp_path / "robot_1",
                [dict(episode_return=-1.0, queries=0, expert_steps=0, expert_calls=0, final_distance=0.001)],
                [line.format(0, 0, 0)])
    robots, fleet = fleet_report.report(tmp_path, 2, 1, 2)
    r0, r1 = robots
    assert (r0.episodes, r0.successes, r0.expert_actions, r0.idle_steps, r0.safety_events) == (2, 1, 40, 12, 2)
    assert r0.return_mean == pytest.approx(-3.0)
    assert (r1.episodes, r1.successes, r1.expert_actions) == (1, 1, 0)
    assert fleet.successes == 2 and fleet.expert_actions == 40
    assert fleet.rohe == pytest.approx(100 * 2 / 40)
    assert fleet.return_mean == pytest.approx(-7.0 / 3)
    assert fleet.idle_steps == 12 and fleet.queries == 40 and fleet.finished_episodes == 3
    assert [x["robot"] for x in rows(tmp_path / "fleet.csv")] == ["robot_0", "robot_1", "fleet"]
    # robot_1 did 1 of 2 episodes: the command line says so in its exit status.
    assert fleet_report.main([str(tmp_path), "--robots", "2", "--experts", "1", "--episodes", "2"]) == 1


def learner_seqs(record: Path) -> dict[str, set[int]]:
    """robot -> the query seqs in the learner's bag (its /fleet/queries, FleetQuery)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    seqs: dict[str, set[int]] = {}
    for path in sorted(record.rglob("*.mcap")):
        with path.open("rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _, channel, _, msg in reader.iter_decoded_messages():
                if channel.topic == "/fleet/queries":
                    seqs.setdefault(msg.robot, set()).add(int(msg.seq))
    return seqs


def test_fleet_of_three_shares_one_expert_and_one_learner(tmp_path: Path) -> None:
    why = can_make_namespaces()
    if why:
        pytest.skip(why)
    if not has_fleet_commands():
        pytest.skip("this bagger has no learner / allocator (issue 15's fleet-learner, fleet-alloc)")
    out = tmp_path / "fleet"
    p = run_fleet(out, "--robots", "3", "--experts", "1", "--episodes", "2", "--", *WAITS)
    log = p.stdout + p.stderr
    assert p.returncode == 0, log
    robots = lines(p.stdout, "robot robot_")
    (fleet,) = lines(p.stdout, "fleet: ")
    assert (fleet["robots"], fleet["experts"], fleet["episodes"], fleet["finished_episodes"]) == ("3", "1", "2", "6")
    calls = 0
    versions = set()
    # Every query of every robot reached the learner, durable in its bag, once.
    learned = learner_seqs(out / "host" / "learner_record")
    for i in range(3):
        got = rows(out / f"robot_{i}" / "metrics.csv")
        assert [int(x["episode"]) for x in got] == [0, 1], (i, got)
        calls += sum(int(x["expert_calls"]) for x in got)
        queries = sum(int(x["queries"]) for x in got)
        seqs = learned.get(f"robot_{i}", set())
        assert seqs == set(range(1, queries + 1)), (i, queries, sorted(seqs)[:5], len(seqs))
        # Episode 1 was gated with the learner's model of round 0, the same on every robot.
        versions.add(int(got[1]["model_version"]))
        arbiter = (out / f"robot_{i}" / "arbiter.log").read_text()
        assert "learner away" not in arbiter, arbiter[-2000:]
    assert len(versions) == 1 and versions.pop() >= 1, "every robot gated with the learner's one model"
    # One expert for three robots: it answered exactly the requests the allocator granted, and
    # each of them reached its robot (the robots' expert_calls); the rest waited (idle steps).
    answers = fleet_report.expert_answers(out / "host")
    assert set(answers) == {"expert_0"}, answers
    assert answers["expert_0"][0] == calls > 0, (answers, calls)
    # The allocator's shutdown lines: `robot R granted G deferred D answered A`.
    alloc = {m[0]: tuple(map(int, m[1:])) for m in re.findall(
        r"robot (robot_\d+) granted (\d+) deferred (\d+) answered (\d+)", (out / "host" / "allocator.log").read_text())}
    assert set(alloc) == {"robot_0", "robot_1", "robot_2"}, alloc
    assert sum(g for g, _, _ in alloc.values()) == answers["expert_0"][0], (alloc, answers)
    for i, r in enumerate(robots):
        granted, deferred, answered = alloc[f"robot_{i}"]
        robot_calls = sum(int(x["expert_calls"]) for x in rows(out / f"robot_{i}" / "metrics.csv"))
        assert granted == answered == robot_calls, (i, alloc, robot_calls)
        assert deferred >= int(r["idle_steps"]), (i, alloc, r)  # (a deferred label-only request idles nothing)
    assert int(fleet["idle_steps"]) == sum(int(r["idle_steps"]) for r in robots) > 0, fleet
    assert int(fleet["queries"]) > 0
    assert not still_running(out)
