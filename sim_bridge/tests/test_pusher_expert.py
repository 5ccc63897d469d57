"""The Pusher expert (experts/pusher_jacobian.py) on held-out seeds: safe, torque-capped, and it
moves the object to the goal in most seeds. Its success rate (65 of 100 on seeds 1000-1099)
is below issue 13's 90% target, near which the object's contact physics put an upper bound
(docs/RESULTS.md, "Pusher"); these tests pin what it does do."""

from __future__ import annotations

import re

import numpy as np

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


def test_the_expert_succeeds_on_half_of_a_handful_of_held_out_seeds() -> None:
    # Measured on seeds 1000-1009: 4 successes (1000, 1001, 1002, 1006), the mean final
    # distance 0.58 of the mean initial one; 65 of 100 on 1000-1099. The floors leave room.
    task, expert = Pusher(), PusherJacobian()
    d = np.array([run(seed, expert, task)[:2] for seed in SEEDS])
    successes = int((d[:, 1] < task.success_radius).sum())
    assert successes >= 3, d
    assert d[:, 1].mean() < 0.7 * d[:, 0].mean(), d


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
