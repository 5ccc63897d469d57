"""rclpy <-> `bagger arbiter` / `bagger novice` end to end, inside an isolated network namespace.

Run through `cargo test --test ros_e2e` (which builds the binary and enters the namespace), or
by hand: tests/python/run_isolated.sh .venv/bin/python -m pytest tests/python/test_ros_e2e.py
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient

from bagger_msgs.msg import Decision, EpisodeEvent
import shutil

from ros_harness import ACT_DIM, OBS_DIM, ScriptedSim, start_arbiter, start_nodes

STEPS = 40
K = 2.0


@pytest.fixture()
def ros():
    rclpy.init()
    yield
    rclpy.shutdown()


def assert_one_valid_command_per_step(sim: ScriptedSim, steps) -> None:
    assert sim.duplicates == 0
    for key in steps:
        c = sim.commands[key]
        assert len(c.data) == ACT_DIM
        assert all(math.isfinite(x) and -1.0 <= x <= 1.0 for x in c.data), (key, c.data)
        assert key in sim.decisions
    assert set(sim.commands) == set(steps)


def check_rule(sim: ScriptedSim, key) -> None:
    """The decision at `key` follows the BAgger rule and says why."""
    d = sim.decisions[key]
    c = sim.commands[key]
    if d.source == Decision.SOURCE_NOVICE:
        assert d.reason == "ucb_within_tau"
        assert d.ucb <= d.tau
        assert math.isclose(d.ucb, d.mu + K * d.sigma, rel_tol=1e-12, abs_tol=1e-12)
        assert c.model_version == d.model_version > 0
        assert not d.query
    elif d.source == Decision.SOURCE_EXPERT:
        assert list(c.data) == sim.sent.expert[key]
        if d.reason == "ucb_above_tau":
            assert d.ucb > d.tau
        elif d.reason == "no_model":
            assert d.model_version == 0 and math.isnan(d.ucb)
        else:
            assert d.reason in ("novice_missing", "novice_version_mismatch"), d.reason
        assert d.query
    else:
        pytest.fail(f"fallback at {key}: {d.reason}")


def set_param(sim: ScriptedSim, name: str, value: float) -> None:
    client = AsyncParameterClient(sim, "/bagger_arbiter")
    # start_nodes() saw the service's DDS endpoints; matching the client's can still take a while.
    assert client.wait_for_services(timeout_sec=60.0), "the parameter services did not match in 60 s"
    fut = client.set_parameters([Parameter(name, Parameter.Type.DOUBLE, value)])
    assert sim.spin_until(fut.done, 10.0)
    assert fut.result().results[0].successful, fut.result().results[0].reason
    fut = client.get_parameters([name])
    assert sim.spin_until(fut.done, 10.0)
    assert fut.result().values[0].double_value == value
    # A read-only parameter is refused.
    fut = client.set_parameters([Parameter("obs_dim", Parameter.Type.INTEGER, 3)])
    assert sim.spin_until(fut.done, 10.0)
    assert not fut.result().results[0].successful
    # Values out of range are refused with the reason, and change nothing (the user's report:
    # tau=-1 and k=1e308 were accepted at run time).
    for bad_name, bad in (("tau", -1.0), ("tau", 0.0), ("k", 1e308), ("tau", math.nan)):
        fut = client.set_parameters([Parameter(bad_name, Parameter.Type.DOUBLE, bad)])
        assert sim.spin_until(fut.done, 10.0)
        r = fut.result().results[0]
        assert not r.successful, (bad_name, bad)
        assert bad_name in r.reason, r.reason
    fut = client.get_parameters([name])
    assert sim.spin_until(fut.done, 10.0)
    assert fut.result().values[0].double_value == value


def read_mcap_queries(bag: Path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out = []
    files = sorted(bag.glob("*.mcap"))
    for f in files:
        with open(f, "rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            header = reader.get_header()
            assert header.profile == "ros2"
            summary = reader.get_summary()
            assert summary is not None and summary.statistics is not None
            for ch in summary.channels.values():
                assert ch.message_encoding == "cdr"
                assert "offered_qos_profiles" in ch.metadata
                assert summary.schemas[ch.schema_id].encoding == "ros2msg"
            meta = {m.name: m.metadata for m in reader.iter_metadata()}
            assert "serialized_metadata" in meta["rosbag2"]
            for _schema, _channel, message, decoded in reader.iter_decoded_messages(topics=["/queries"]):
                assert message.data[:4] == b"\x00\x01\x00\x00"
                out.append(decoded)
    return out


def read_mcap_topic(bag: Path, topics: list[str]) -> dict:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict = {t: [] for t in topics}
    for f in sorted(bag.glob("*.mcap")):
        with open(f, "rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            for _schema, channel, _message, decoded in reader.iter_decoded_messages(topics=topics):
                assert "offered_qos_profiles" in channel.metadata
                out[channel.topic].append(decoded)
    return out


def read_rosbags_queries(bag: Path):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg

    store = get_typestore(Stores.ROS2_JAZZY)
    msg_dir = Path(__file__).resolve().parents[2] / "msg" / "msg"
    types = {}
    for f in msg_dir.glob("*.msg"):
        types.update(get_types_from_msg(f.read_text(), f"bagger_msgs/msg/{f.stem}"))
    store.register(types)
    out = []
    with Reader(bag) as r:
        conns = [c for c in r.connections if c.topic == "/queries"]
        for conn, _t, raw in r.messages(connections=conns):
            out.append(store.deserialize_cdr(raw, conn.msgtype))
    return out


def level(s) -> int:
    """diagnostic_msgs' `byte` level arrives as bytes in rclpy."""
    return s.level[0] if isinstance(s.level, bytes) else int(s.level)


def same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == b


def test_loop_ucb_recording_swaps_and_runtime_tau(ros, tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    sim = ScriptedSim()
    arb, nov = start_nodes(sim, tmp_path, "--record-dir", str(bag),
                           # The paper's gate (config/reacher.yaml turns the novelty prior on: far
                           # from D, as these scripted episodes are, the novice would never act).
                           ros=["-p", "record_inputs:=true", "-p", "record_decisions:=true",
                                "-p", "novelty_std:=0.0"],
                           before_retry=lambda: shutil.rmtree(bag, ignore_errors=True))
    try:
        episodes = 5
        new_tau = 0.05
        versions = []
        for e in range(episodes):
            if e == 3:
                set_param(sim, "tau", new_tau)
            sim.episode_event(EpisodeEvent.START, e)
            for k in range(STEPS):
                sim.step(e, k)
            st = sim.end_episode_and_wait(e, STEPS)
            vs = {sim.decisions[(e, k)].model_version for k in range(STEPS)}
            assert len(vs) == 1, f"the model changed inside episode {e}: {vs}"
            versions.append(vs.pop())
            assert st.model_version == e + 1, "a new model after every episode"
            assert st.recording_ok
        steps = [(e, k) for e in range(episodes) for k in range(STEPS)]
        assert_one_valid_command_per_step(sim, steps)
        # Models swap between episodes: episode e is gated by the model trained after e - 1.
        assert versions == list(range(episodes))
        for key in steps:
            check_rule(sim, key)
        taus = {sim.decisions[(e, k)].tau for e in (3, 4) for k in range(STEPS)}
        assert taus == {new_tau}
        assert {sim.decisions[(e, k)].tau for k in range(STEPS) for e in (1, 2)} == {0.15}
        # The novice got to act once it was trained.
        novice_steps = sum(sim.decisions[k].source == Decision.SOURCE_NOVICE for k in steps)
        assert novice_steps > 0
        assert sim.spin_until(lambda: len(sim.diagnostics) >= 2, 5.0)
        names = [s.name for s in sim.diagnostics[-1].status]
        assert names == ["/bagger_arbiter: arbitration", "/bagger_arbiter: recording"]
        assert level(sim.diagnostics[-1].status[1]) == 0
    finally:
        sim.destroy_node()
        assert arb.stop() == 0, arb.text()[-3000:]
        nov.stop()
    log = arb.text()
    assert log.count("episode ") >= episodes and "model v5" in log
    # The status that starts the run went out once the expert's publisher was matched.
    assert "expert publisher on /expert/command matched after" in log
    # A clean run ends clean: no ERROR at shutdown (the nodes' spinners once outlived their
    # participant and logged 13 "Cannot remove Reader/Writer" lines each).
    for name, text in (("arbiter", log), ("novice", nov.text())):
        errors = [line for line in text.splitlines() if " ERROR " in line]
        assert not errors, f"{name}: " + "\n".join(errors[:5])

    acked = [sim.decisions[k] for k in steps if sim.decisions[k].query]
    for reader in (read_mcap_queries, read_rosbags_queries):
        qs = reader(bag)
        assert len(qs) == len(acked), reader.__name__
        for q, d in zip(qs, acked, strict=True):
            key = (q.episode, q.step)
            assert key == (d.episode, d.step)
            assert list(q.observation) == sim.sent.obs[key]
            assert list(q.expert_action) == sim.sent.expert[key]
            assert q.model_version == d.model_version
            assert same(q.mu, d.mu) and same(q.sigma, d.sigma)
            assert len(q.novice_action) in (0, ACT_DIM)
    # record_inputs / record_decisions: every observation, expert command and decision, as sent.
    inputs = read_mcap_topic(bag, ["/observation", "/expert/command", "/decision", "/novice/command"])
    obs = {(m.episode, m.step): list(m.data) for m in inputs["/observation"]}
    assert obs == {k: sim.sent.obs[k] for k in steps}
    exp = {(m.episode, m.step): list(m.data) for m in inputs["/expert/command"]}
    assert exp == {k: sim.sent.expert[k] for k in steps}
    decs = {(m.episode, m.step): m for m in inputs["/decision"]}
    assert set(decs) == set(steps)
    for k in steps:
        assert (decs[k].source, decs[k].reason, decs[k].query) == (
            sim.decisions[k].source, sim.decisions[k].reason, sim.decisions[k].query)
    # The novice's commands arrive after a model exists (episodes 1..4).
    assert {(m.episode, m.step) for m in inputs["/novice/command"]} <= set(steps)
    assert len(inputs["/novice/command"]) > 0


def test_faults_every_step_gets_one_valid_command(ros, tmp_path: Path) -> None:
    sim = ScriptedSim()
    arb, nov = start_nodes(sim, tmp_path, ros=["-p", "novice_timeout_ms:=50.0", "-p", "expert_timeout_ms:=150.0",
                                               "-p", "fallback:=zero"])
    expected = []
    try:
        # Episode 0 trains a model.
        for k in range(STEPS):
            sim.step(0, k)
            expected.append((0, k))
        sim.end_episode_and_wait(0, STEPS)
        e = 1

        def custom(k, obs=None, expert="ok"):
            s = sim.publish_obs(e, k, obs)
            if expert == "ok":
                sim.publish_expert(e, k, sim.expert.act(np.asarray(s)))
            elif expert is not None:
                sim.publish_expert(e, k, expert)
            assert sim.spin_until(lambda: (e, k) in sim.commands and (e, k) in sim.decisions, 5.0), k
            expected.append((e, k))
            return sim.decisions[(e, k)]

        for k in range(5):
            custom(k)
        # Faulty expert commands: NaN, Inf, wrong length, out of bounds, huge.
        faults = {
            5: [math.nan, 0.0], 6: [0.0, math.inf], 7: [0.1], 8: [0.0, 3.0], 9: [0.5] * 200_000,
        }
        for k, bad in faults.items():
            d = custom(k, expert=bad)
            if d.source != Decision.SOURCE_NOVICE:
                assert d.source == Decision.SOURCE_FALLBACK, (k, d.reason)
                assert d.reason.startswith("expert_"), d.reason
                assert list(sim.commands[(e, k)].data) == [0.0, 0.0]
        # Broken observations: NaN, wrong length.
        d = custom(10, obs=[math.nan] * OBS_DIM, expert=[0.1, -0.1])
        assert d.reason == "observation_nonfinite" and d.source == Decision.SOURCE_EXPERT
        d = custom(11, obs=[0.0] * (OBS_DIM + 1), expert=[0.1, -0.1])
        assert d.reason == "observation_wrong_length"
        # Expert silent.
        d = custom(12, expert=None)
        assert d.source in (Decision.SOURCE_NOVICE, Decision.SOURCE_FALLBACK)
        # Duplicate and out-of-order observations produce no second command, and a Decision
        # each that says they were refused.
        sim.publish_obs(e, 12)
        sim.publish_obs(e, 3)
        custom(13)
        assert sim.spin_until(lambda: len(sim.refused) >= 2, 5.0), sim.refused
        assert [(d.step, d.reason) for d in sim.refused] == [
            (12, "obs_rejected_duplicate"), (3, "obs_rejected_stale")]
        # The novice is killed mid-episode: the expert takes over.
        nov.kill9()
        time.sleep(0.3)
        for k in range(14, 20):
            d = custom(k)
            assert d.source == Decision.SOURCE_EXPERT, d.reason
            assert d.reason in ("novice_missing", "ucb_above_tau")
        # Both silent.
        for k in range(20, 23):
            d = custom(k, expert=None)
            assert d.source == Decision.SOURCE_FALLBACK and d.reason == "expert_missing"
        sim.spin_until(lambda: False, 0.5)  # anything late would show up as a duplicate
        assert_one_valid_command_per_step(sim, expected)
    finally:
        sim.destroy_node()
        assert arb.stop() == 0, arb.text()[-3000:]
        nov.stop()


def test_kill9_and_resume_loses_no_acknowledged_query(ros, tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    sim = ScriptedSim()
    arb, _ = start_nodes(sim, tmp_path, "--record-dir", str(bag), name="arbiter1", novice=False,
                         before_retry=lambda: shutil.rmtree(bag, ignore_errors=True))
    try:
        for e in range(2):
            for k in range(STEPS):
                sim.step(e, k)
            sim.end_episode_and_wait(e, STEPS)
        for k in range(STEPS // 2):  # mid-episode
            sim.step(2, k)
        arb.kill9()
        acked = sum(d.query for d in sim.decisions.values())
        assert acked > 0
        # The file has no footer now; the resumed arbiter reads what was synced.
        arb2 = start_arbiter(tmp_path, "--resume", str(bag), name="arbiter2")
        sim.status = None
        # The killed arbiter's endpoints stay in the graph until its lease runs out, so the
        # graph cannot tell the new one is up; its latched status with a model can.
        sim.spin_until(lambda: sim.status is not None and sim.status.model_version > 0, 90.0)
        assert sim.status is not None, "the resumed arbiter never published its status\n" + arb2.text()[-3000:]
        assert sim.status.dataset_size == acked
        assert sim.status.queries_total == acked
        assert "resumed %d queries" % acked in arb2.text()
        # ... and carries on: the model trained on D gates the next steps.
        for k in range(STEPS // 2, STEPS):
            sim.step(2, k)
        assert all(sim.decisions[(2, k)].model_version == sim.status.model_version
                   for k in range(STEPS // 2 + 1, STEPS))
        assert arb2.stop() == 0
        files = sorted(p.name for p in bag.glob("*.mcap"))
        assert files == ["bag_0.mcap", "bag_1.mcap"]
        assert "bag_0.mcap" in (bag / "metadata.yaml").read_text()
    finally:
        sim.destroy_node()


def test_unwritable_recording_dir_arbitration_goes_on(ros, tmp_path: Path) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    sim = ScriptedSim()
    arb, _ = start_nodes(sim, tmp_path, "--record-dir", str(blocker / "bag"), novice=False)
    try:
        for k in range(10):
            sim.step(0, k)
        assert_one_valid_command_per_step(sim, [(0, k) for k in range(10)])
        assert sim.status is not None and not sim.status.recording_ok
        assert sim.spin_until(lambda: len(sim.diagnostics) >= 1, 5.0)
        rec = sim.diagnostics[-1].status[1]
        assert level(rec) == 2 and "NOT recording" in rec.message
    finally:
        sim.destroy_node()
        assert arb.stop() == 0


def diag_values(sim: ScriptedSim) -> dict:
    arb = sim.diagnostics[-1].status[0]
    return {kv.key: kv.value for kv in arb.values}


def test_calibrated_k_mode_gates_with_the_conformal_k(ros, tmp_path: Path) -> None:
    """k_mode:=calibrated: after a retrain with enough held-out queries the gate's k is the
    split-conformal one the diagnostics report, every decision's ucb is mu + k sigma with it,
    and the episode log line shows it."""
    sim = ScriptedSim()
    arb, nov = start_nodes(sim, tmp_path, ros=["-p", "k_mode:=calibrated", "-p", "target_miss_rate:=0.1",
                                               "-p", "calibration_fraction:=0.25"])
    try:
        for e in range(3):
            sim.episode_event(EpisodeEvent.START, e)
            for k in range(STEPS):
                sim.step(e, k)
            sim.end_episode_and_wait(e, STEPS)
            if e == 1:
                # Model 2 was trained on the fitting part of ~80 queries; ~20 held out >= 9.
                sim.diagnostics.clear()
                assert sim.spin_until(
                    lambda: sim.diagnostics and diag_values(sim)["k_source"].startswith("calibrated for model 2"),
                    10.0), (diag_values(sim) if sim.diagnostics else None, arb.text()[-2000:])
                vals = diag_values(sim)
                assert vals["k_mode"] == "calibrated"
                k_cal = float(vals["k"])
                assert k_cal >= 0.0 and k_cal != K
        gated = [sim.decisions[(2, k)] for k in range(STEPS)]
        assert all(d.model_version == 2 for d in gated)
        evaluated = [d for d in gated if math.isfinite(d.mu) and math.isfinite(d.sigma)]
        assert evaluated, "no decision of episode 2 evaluated the predictor"
        for d in evaluated:
            assert math.isclose(d.ucb, d.mu + k_cal * d.sigma, rel_tol=1e-12, abs_tol=1e-12), (d, k_cal)
            if d.source == Decision.SOURCE_NOVICE:
                assert d.ucb <= d.tau
    finally:
        sim.destroy_node()
        assert arb.stop() == 0, arb.text()[-3000:]
        nov.stop()
    assert f"model v2  k {k_cal:.3f}" in arb.text()
