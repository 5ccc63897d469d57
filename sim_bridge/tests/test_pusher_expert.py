"""The Pusher expert (experts/pusher_jacobian.py) on held-out seeds: safe, torque-capped, and it
moves the object towards the goal. Its success rate (5 of 100 on seeds 1000-1099) is far below
issue 13's 90% target, which the object's contact physics put out of its reach in most seeds
(docs/RESULTS.md, "Pusher"); these tests pin what it does do."""

from __future__ import annotations

import re

import numpy as np
import pytest

from sim_bridge.__main__ import main, make_expert
from sim_bridge.experts.pusher_jacobian import PusherJacobian
from sim_bridge.tasks import Pusher, step_safety

SEEDS = range(1000, 1010)


def run(seed: int, expert: PusherJacobian, task: Pusher) -> tuple[float, float, int, float]:
    """(initial distance, final distance, steps with a safety event, largest |torque|)."""
    obs = task.reset(seed)
    expert.reset()
    d0, events, u_max = task.distance(), 0, 0.0
    for _ in range(task.max_steps):
        u = expert.act(obs)
        u_max = max(u_max, float(np.abs(u).max()))
        res = task.step(u)
        events += step_safety(task, res).unsafe
        obs = res.observation
    return d0, task.distance(), events, u_max


def test_the_expert_is_safe_capped_and_never_pushes_the_object_away() -> None:
    task, expert = Pusher(), PusherJacobian()
    for seed in SEEDS:
        d0, d1, events, u_max = run(seed, expert, task)
        assert events == 0, f"seed {seed}: {events} steps with a joint-limit hit, contact or object off"
        assert u_max <= expert.u_max + 1e-12
        assert d1 <= d0 + 0.005, f"seed {seed}: object pushed away ({d0:.3f} -> {d1:.3f} m)"


@pytest.mark.parametrize("seed", [1000])
def test_the_expert_pushes_the_object_most_of_the_way(seed: int) -> None:
    d0, d1, _, _ = run(seed, PusherJacobian(), Pusher())
    assert d1 < 0.5 * d0, f"seed {seed}: {d0:.3f} -> {d1:.3f} m"


def test_the_expert_moves_most_objects_5_cm_closer() -> None:
    # Measured: 7 of these 10 seeds, the mean distance 0.262 -> 0.194 m.
    task, expert = Pusher(), PusherJacobian()
    d = np.array([run(seed, expert, task)[:2] for seed in SEEDS])
    assert int((d[:, 1] < d[:, 0] - 0.05).sum()) >= 6, d
    assert d[:, 1].mean() < 0.8 * d[:, 0].mean(), d


def test_the_expert_sees_only_the_observation() -> None:
    # Same observation, same action: the expert keeps no state but its phase, which reset clears.
    task, expert = Pusher(), make_expert("pusher")
    obs = task.reset(1000)
    expert.reset()
    a = expert.act(obs)
    expert.reset()
    np.testing.assert_array_equal(a, expert.act(obs.copy()))


def test_eval_expert_ends_with_the_success_line(capsys) -> None:
    assert main(["eval-expert", "--task", "pusher", "--seeds", "2", "--first-seed", "1000"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert re.fullmatch(r"success [0-2] of 2", lines[-1]), lines
    assert lines[-2].startswith("mean return -"), lines
