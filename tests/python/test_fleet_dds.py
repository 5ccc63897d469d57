"""The fleet through real DDS (issue 15): two `bagger arbiter` (learner:=fleet, each in its
own namespace, novice in process) and one `bagger learner` (/fleet), driven by two scripted
sims. Both robots finish two lockstep rounds, and both gate with the learner's model: their
status says the learner's version, and the decisions of round 1 carry model 1.

Run by tests/fleet_dds.rs inside a network namespace with only loopback."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import rclpy

from ros_harness import DISCOVERY_S, REPO, Proc, ScriptedSim, bagger_bin
from bagger_msgs.msg import EpisodeEvent

ROBOTS = ["robot_0", "robot_1"]
STEPS = 15


@pytest.fixture
def ros(isolated_dds):
    rclpy.init()
    yield
    rclpy.shutdown()


def start_learner(tmp: Path) -> Proc:
    return Proc([bagger_bin(), "learner", "--ros-args",
                 "--params-file", str(REPO / "config" / "reacher.yaml"),
                 "-r", "__ns:=/fleet", "-p", f"robots:={len(ROBOTS)}",
                 "-p", f"record_dir:={tmp / 'fleet_bag'}"], tmp / "learner.log")


def start_robot(tmp: Path, name: str, attempt: int = 1) -> Proc:
    suffix = "" if attempt == 1 else f".retry{attempt - 1}"
    return Proc([bagger_bin(), "arbiter", "--ros-args",
                 "--params-file", str(REPO / "config" / "reacher.yaml"),
                 "-r", f"__ns:=/{name}", "-p", "novice:=in_process", "-p", "learner:=fleet",
                 "-p", "learner_timeout_ms:=120000.0", "-p", "expert_timeout_ms:=2000.0",
                 "-p", f"record_dir:={tmp / (name + '_bag' + suffix.replace('.', '_'))}"],
                tmp / f"{name}{suffix}.log")


def missing(sim: ScriptedSim, robot: str) -> list[str]:
    """The arbiter's endpoints the sim has not discovered yet (an observation published before
    the arbiter's reader matched is lost: volatile). The parameter services are left out: the
    graph's names for them are the root namespace's."""
    g = sim.graph(ns="/" + robot, novice=False)
    return [k for k, v in g.items() if not v and "set_parameters" not in k]


def start_robots(sims: dict, tmp: Path, procs: dict, attempts: int = 3) -> None:
    """Starts each robot's arbiter and waits for its endpoints and its latched status, starting it again (a new
    participant) when the status does not come: the one-sided RustDDS / Fast DDS discovery that
    ros_harness.start_nodes documents (Fast DDS never lists one SEDP stream of a participant that
    started next to it; a new participant is discovered normally). Each restart is said on
    stderr ("[test_fleet_dds] LAST RESORT"), so a log shows how often it was needed."""
    for r, sim in sims.items():
        for attempt in range(1, attempts + 1):
            procs[r] = start_robot(tmp, r, attempt)
            if sim.spin_until(lambda s=sim, r=r: s.status is not None and not missing(s, r),
                              DISCOVERY_S):
                break
            print(f"[test_fleet_dds] LAST RESORT start {attempt} of {r}: after {DISCOVERY_S:.0f} s "
                  f"status {'received' if sim.status else 'missing'}, endpoints missing "
                  f"{missing(sim, r)}; starting it again", file=sys.stderr)
            sim.status = None
            procs[r].stop()
        else:
            raise AssertionError(f"{r}: no arbiter/status after {attempts} starts\n"
                                 f"{procs[r].text()[-3000:]}")


def test_two_robots_and_a_learner_finish_two_rounds_with_the_fleet_model(ros, tmp_path):
    sims = {r: ScriptedSim(ns="/" + r) for r in ROBOTS}
    procs = {"learner": start_learner(tmp_path)}
    try:
        start_robots(sims, tmp_path, procs)
        for e in range(2):
            for sim in sims.values():
                sim.episode_event(EpisodeEvent.START, e)
                for k in range(STEPS):
                    sim.step(e, k, timeout=10.0)
                sim.episode_event(EpisodeEvent.END, e, -1.0, STEPS)
            for r, sim in sims.items():
                ok = sim.spin_until(
                    lambda s=sim, e=e: s.status is not None and s.status.last_episode_processed >= e,
                    120.0)
                logs = "\n".join(f"--- {n}\n{p.text()[-2500:]}" for n, p in procs.items())
                assert ok, f"{r}: round {e} not done\n{logs}"
        versions = {r: sim.status.model_version for r, sim in sims.items()}
        assert versions == {r: 2 for r in ROBOTS}, versions
        for sim in sims.values():
            # Round 1 was gated by the fleet's model of round 0, in both robots.
            round1 = [d for (e, _), d in sim.decisions.items() if e == 1]
            assert len(round1) == STEPS
            assert all(d.model_version == 1 for d in round1), [d.model_version for d in round1]
        text = procs["learner"].text()
        assert "round 0" in text and "round 1" in text, text[-3000:]
        assert "learner away" not in procs["robot_0"].text() + procs["robot_1"].text()
    finally:
        for sim in sims.values():
            sim.destroy_node()
        codes = {n: p.stop() for n, p in procs.items()}
    assert all(c == 0 for c in codes.values()), codes
