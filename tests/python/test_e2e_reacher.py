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

import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
from bagger_msgs.msg import Decision

from loop_harness import logs, running_loop, spawn, stop
from sim_bridge.__main__ import rollout_expert
from sim_bridge.bags import mcap_files, read_queries
from sim_bridge.metrics import read_metrics

EPISODES = 5
SEED = 100
EPISODE_MARGIN = 10.0  # any one episode, against the expert alone on the same seed
MEAN_MARGIN = 5.0  # the mean over the episodes
NS = "/e2e_reacher"


@pytest.fixture
def loop(isolated_dds, tmp_path: Path):
    record = tmp_path / "record"
    record.mkdir()
    # One start: the arbiter recovers a missed discovery by itself (loop_harness.start_loop).
    with running_loop(tmp_path, NS, "--record-dir", record) as (procs, listener):
        yield tmp_path, record, listener, procs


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
    assert all(b > a for a, b in zip(after, after[1:], strict=False)) and after[0] >= 1, after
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
