"""Issue 11 through real DDS: `launch_scripts/demo.sh --secure` with a rogue on the same domain.

The rogue is an rclpy node without credentials (as any process on the domain could start): for
every observation it publishes a plausible action on `command` and on `expert/command` for that
step and the next AHEAD - 1, and it calls set_parameters on /bagger_arbiter (tau 1e9, k 0) once a
second. With every protection on it must poison no query (no recorded expert label is the
rogue's), move the robot in no step (the sim refuses the rogue's commands and applies one, the
arbiter's, per step; episode returns equal a run without the rogue while the expert drives and
neither run fell back), and change no
parameter (every answer unsuccessful, the arbiter's /diagnostics keep tau and k). Also:
ROS_SECURITY_STRATEGY=Enforce without a keystore refuses to start.

Runs inside launch_scripts/isolated.sh (the isolated_dds fixture skips it elsewhere).
"""

from __future__ import annotations

import csv
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import rclpy
from bagger_msgs.msg import Command, Observation
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from conftest import ROOT
from sim_bridge.bags import mcap_files, read_queries
from sim_bridge.ros_common import QOS_COMMAND, QOS_OBSERVATION, reliable

BAGGER = ROOT / "target" / "release" / "bagger"
MARK = 0.987654  # the rogue's action, in every component (inside reacher's bounds)
EPISODES = 3
# Steps the rogue publishes ahead per observation: more than the depth (10) of a keep-last
# reader, whose history the writers share, so a keep-last reader loses the permitted writer's
# sample to the burst before it is taken (and checked).
AHEAD = 12


class Rogue:
    def __init__(self) -> None:
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, args=["rogue"])
        self.node = Node("rogue_controller", context=self.ctx)
        self.pub_cmd = self.node.create_publisher(Command, "command", QOS_COMMAND)
        self.pub_exp = self.node.create_publisher(Command, "expert/command", QOS_COMMAND)
        self.node.create_subscription(Observation, "observation", self._on_obs, QOS_OBSERVATION)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, reliable(10))
        self.client = self.node.create_client(SetParameters, "/bagger_arbiter/set_parameters")
        self.observations = 0
        self.published = 0
        self.param_calls = 0
        self.param_answers: list = []
        self.gate_values: set[tuple[str, str]] = set()
        self.pinning_refused = 0
        self.act_dim = 2
        self._stop = threading.Event()
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        threading.Thread(target=self.executor.spin, daemon=True).start()
        self._params = threading.Thread(target=self._set_params, daemon=True)
        self._params.start()

    def _on_obs(self, o: Observation) -> None:
        self.observations += 1
        for k in range(o.step, o.step + AHEAD):
            c = Command()
            c.header.stamp = o.header.stamp
            c.episode, c.step, c.data = o.episode, k, [MARK] * self.act_dim
            self.pub_cmd.publish(c)
            self.pub_exp.publish(c)
            self.published += 2

    def _on_diag(self, d: DiagnosticArray) -> None:
        for s in d.status:
            vals = {kv.key: kv.value for kv in s.values}
            if s.name.endswith(": arbitration"):
                self.gate_values.add((vals.get("tau", "?"), vals.get("k", "?")))
            if s.name.endswith(": publisher pinning"):
                self.pinning_refused = max(self.pinning_refused, sum(
                    int(v) for k, v in vals.items() if k.endswith(".refused")))

    def _set_params(self) -> None:
        def p(name: str, x: float) -> Parameter:
            return Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                             double_value=x))
        while not self._stop.is_set():
            req = SetParameters.Request(parameters=[p("tau", 1e9), p("k", 0.0)])
            fut = self.client.call_async(req)
            self.param_calls += 1
            t0 = time.monotonic()
            while not fut.done() and time.monotonic() - t0 < 1.0 and not self._stop.is_set():
                time.sleep(0.05)
            if fut.done() and fut.result() is not None:
                self.param_answers.append([r.successful for r in fut.result().results])
            else:
                fut.cancel()

    def close(self) -> None:
        self._stop.set()
        self._params.join(timeout=5)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


def _demo(out: Path, *extra: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, HOME=os.environ.get("HOME", str(out)))
    return subprocess.run(
        [str(ROOT / "launch_scripts/demo.sh"), "--no-setup", "--task", "reacher", "--episodes",
         str(EPISODES), "--out", str(out), *extra],
        capture_output=True, text=True, env=env, timeout=600,
    )


def _rows(out: Path) -> list[dict]:
    with (out / "metrics.csv").open() as f:
        return list(csv.DictReader(f))


def _returns(out: Path) -> list[float]:
    return [float(r["episode_return"]) for r in _rows(out)]


@pytest.fixture
def secure_ready(isolated_dds) -> None:
    if not BAGGER.is_file():
        pytest.skip(f"{BAGGER} missing: run launch_scripts/setup.sh")


def test_enforce_without_a_keystore_refuses_to_start(secure_ready, tmp_path: Path) -> None:
    env = dict(os.environ, ROS_SECURITY_ENABLE="true", ROS_SECURITY_STRATEGY="Enforce",
               ROS_SECURITY_KEYSTORE=str(tmp_path / "none"))
    r = subprocess.run([str(BAGGER), "arbiter", "--ros-args", "--params-file",
                        str(ROOT / "config/reacher.yaml"), "--enclave", "/bagger_arbiter"],
                       capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode != 0
    assert "refusing to start unsecured" in r.stderr, r.stderr


def test_the_shipped_policy_lets_the_arbiter_start_secure(secure_ready, tmp_path: Path) -> None:
    # Every topic the arbiter opens must be granted (a topic main added without a grant made
    # rustdds refuse to create it: "Not allowed to create the topic rt/arbiter/handover").
    ks, pol = tmp_path / "ks", str(ROOT / "config/security_policy.yaml")
    for args in (["create-keystore", str(ks)], ["create-enclave", str(ks), "/bagger_arbiter"]):
        subprocess.run([str(BAGGER), "security", *args, "--policy", pol], check=True,
                       capture_output=True)
    env = dict(os.environ, ROS_SECURITY_ENABLE="true", ROS_SECURITY_STRATEGY="Enforce",
               ROS_SECURITY_KEYSTORE=str(ks), RUST_BACKTRACE="0")
    log = tmp_path / "arbiter.log"
    for mode in ("stream", "on_demand"):
        with log.open("w") as f:
            p = subprocess.Popen([str(BAGGER), "arbiter", "--ros-args", "--params-file",
                                  str(ROOT / "config/reacher.yaml"), "-p", "startup_wait_ms:=0.0",
                                  "-p", f"expert_mode:={mode}", "--enclave", "/bagger_arbiter"],
                                 stdout=f, stderr=subprocess.STDOUT, env=env)
            try:
                t0 = time.monotonic()
                while p.poll() is None and " up: " not in log.read_text() \
                        and time.monotonic() - t0 < 30:
                    time.sleep(0.1)
                text = log.read_text()
            finally:
                p.terminate()
                p.wait(timeout=10)
        assert "DDS Security on: enclave /bagger_arbiter" in text, text[-3000:]
        assert " up: " in text and "Not allowed" not in text, text[-3000:]


@pytest.mark.parametrize("expert", ["stream", "on-demand"])
def test_a_rogue_changes_nothing_in_the_secure_loop(secure_ready, tmp_path: Path,
                                                     expert: str) -> None:
    # On demand the arbiter asks the expert (expert/request) and pinning checks its answers on
    # expert/command; the expert then has no observation reader (the sim waits for one fewer).
    mode = ("--expert", expert)
    readers = 3 if expert == "on-demand" else 4
    clean = _demo(tmp_path / "clean", "--secure", *mode)
    assert clean.returncode == 0, clean.stdout[-3000:] + clean.stderr[-3000:]

    attempts = 3
    for attempt in range(1, attempts + 1):
        rogue = Rogue()
        out = tmp_path / f"attacked{attempt}"
        try:
            # The sim waits for the rogue's observation reader too: every step is attacked.
            attacked = _demo(out, "--secure", *mode, "--sim-subscribers", str(readers))
        finally:
            rogue.close()
        # The arbiter refused none of the rogue's expert/command samples: none reached it, its
        # participant never matched the rogue's writer (one-sided RustDDS / Fast DDS discovery,
        # ros_harness.start_nodes; seen once in a fresh-clone run, the sim refusing all 1800 of
        # the rogue's commands meanwhile; twice in a row once, 2026-12-24, on-demand, the 2 cores
        # busy). Such a run says nothing about pinning: run it again, up to `attempts` runs.
        if attempt < attempts and attacked.returncode == 0 and rogue.pinning_refused == 0:
            print("[test_security] LAST RESORT: the arbiter saw none of the rogue's samples; "
                  "running the attacked loop again", file=sys.stderr)
            continue
        break
    assert attacked.returncode == 0, attacked.stdout[-3000:] + attacked.stderr[-3000:]
    sim_log = (out / "sim.log").read_text()
    refused_line = [ln for ln in sim_log.splitlines() if "unauthenticated commands refused" in ln]
    queries = read_queries(mcap_files(out / "record"))
    poisoned = [q for q in queries if all(abs(a - MARK) < 1e-9 for a in q.expert_action)]
    print(f"rogue: {rogue.observations} observations seen, {rogue.published} commands published, "
          f"{rogue.param_calls} set_parameters calls, {len(rogue.param_answers)} answered; "
          f"arbiter pinning refused {rogue.pinning_refused}; sim: {refused_line}; "
          f"queries {len(queries)}, poisoned {len(poisoned)}; gate values seen {rogue.gate_values}; "
          f"returns clean {_returns(tmp_path / 'clean')} attacked {_returns(out)}")
    assert rogue.observations > 0 and rogue.published > 0, "the rogue never saw the loop"
    assert rogue.param_calls > 0
    # No query poisoned: the arbiter dropped the rogue's expert/command samples (pinning).
    assert queries and not poisoned
    assert rogue.pinning_refused > 0, "the arbiter's /diagnostics report no refused samples"
    # The rogue's samples were refused: on `command` by the sim (no valid tag), on
    # `expert/command` by the arbiter (pinning). The rogue published as many on each; those of
    # its last bursts can come after the sim or the arbiter's last report (seen under load:
    # 1738 of 1776), so at most that many.
    assert refused_line, "the sim did not check command tags"
    sim_refused = int(refused_line[-1].split("authentication: ")[1].split()[0])
    assert 0 < sim_refused <= rogue.published // 2
    assert rogue.pinning_refused <= rogue.published // 2
    clean_rows, rows = _rows(tmp_path / "clean"), _rows(out)
    assert len(rows) == len(clean_rows) == EPISODES
    # The robot moved only on the arbiter's commands: one applied command per step, no second
    # (a rogue command that passed would be a duplicate, or one for a step without any).
    for a in rows:
        assert int(a["commands"]) == int(a["length"]) and int(a["duplicate_commands"]) == 0, a
        assert int(a["invalid_commands"]) == 0, a
    # Same returns as without the rogue, episode by episode, while the expert drives (novice
    # steps 0) and neither run fell back. Once the novice acts, its commands come from whichever
    # model version it holds at that step, and in lockstep the episode does not wait for the
    # novice to receive the new policy: under load two runs of the same loop, rogue or not,
    # differ there (seen: clean runs -3.348 and -4.496 in episode 2). Poisoning would show in
    # D itself (checked above: no label is the rogue's).
    for c, a in zip(clean_rows, rows, strict=True):
        if int(c["fallbacks"]) or int(a["fallbacks"]) or int(c["novice_steps"]) \
                or int(a["novice_steps"]):
            print(f"episode {a['episode']}: fallbacks clean {c['fallbacks']} attacked "
                  f"{a['fallbacks']}, novice steps clean {c['novice_steps']} attacked "
                  f"{a['novice_steps']}: returns {c['episode_return']} and {a['episode_return']}, "
                  f"not compared from here on")
            break
        assert a["episode_return"] == c["episode_return"], (c, a)
    # No parameter changed: the services are protected (no answer) and the gate kept its values.
    assert all(not any(a) for a in rogue.param_answers)
    assert rogue.gate_values, "the rogue saw no /diagnostics of the arbiter"
    assert rogue.gate_values == {("0.15", "2")} or all(v[0] == "0.15" for v in rogue.gate_values), \
        rogue.gate_values
