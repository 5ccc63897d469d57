"""End to end: two Pusher episodes (7-DoF arm, 100 steps each) in lockstep through the real nodes.

sim_bridge sim + sim_bridge expert (the Jacobian controller) + `bagger novice` + `bagger arbiter`
(release binary) with config/pusher.yaml (obs_dim 23, act_dim 7, torques in [-2, 2]), in one
namespace, with this test listening on `command` and `decision`. Checks: every step got exactly
one command and one decision; the first episode queries the expert (no model yet) and the model
version rises after each episode and gates the next; the safety columns are in metrics.csv and
`unsafe` is 1 exactly when an event was counted. Run inside launch_scripts/isolated.sh.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest

from loop_harness import logs, run_sim, running_loop
from sim_bridge.metrics import read_metrics

EPISODES = 2
SEED = 1000
STEPS = 100
NS = "/e2e_pusher"


@pytest.fixture
def loop(isolated_dds, tmp_path: Path):
    with running_loop(tmp_path, NS, "--record-dir", tmp_path / "record", task="pusher") as (procs, listener):
        yield tmp_path, listener, procs


def test_two_pusher_episodes_through_the_real_nodes(loop) -> None:
    tmp, listener, procs = loop
    assert listener.wait_for_arbiter(60), "the arbiter never published command/decision\n" + logs(tmp)
    rc, csv = run_sim(tmp, NS, EPISODES, "--first-episode", "0", seed=SEED, task="pusher")
    assert rc == 0, f"the loop did not finish {EPISODES} episodes (rc {rc})\n" + logs(tmp)
    for p in procs:
        assert p.poll() is None, f"{p.args[:2]} died during the run\n" + logs(tmp)

    rows = read_metrics(csv)
    assert [int(r["episode"]) for r in rows] == list(range(EPISODES))
    steps = [(int(r["episode"]), k) for r in rows for k in range(int(r["length"]))]
    for r in rows:
        assert r["length"] == STEPS, r
        assert r["commands"] == STEPS and r["duplicate_commands"] == 0, r
        assert r["missing_commands"] == 0 and r["invalid_commands"] == 0, r
        assert r["decisions"] == STEPS and r["refused_observations"] == 0, r
        events = r["joint_limit_hits"] + r["arm_contacts"] + r["object_off_table"]
        assert r["unsafe"] == float(events > 0 or r["terminated"] > 0), r
    assert sorted(listener.commands) == sorted(steps)
    per_step = Counter((d.episode, d.step) for d in listener.decisions)
    assert sorted(per_step) == sorted(steps) and set(per_step.values()) == {1}
    # No model before the first episode: the expert drives it, and its labels train the novice.
    assert rows[0]["expert_steps"] == STEPS and rows[0]["queries"] > 0, rows[0]
    after = [int(r["model_version_after"]) for r in rows]
    assert after[0] >= 1 and after[1] > after[0], after
    versions = {d.model_version for d in listener.decisions if d.episode == 1}
    assert versions == {after[0]}, (versions, after)
