"""Pusher reproduces Gymnasium's Pusher-v5 exactly: same seed, same actions -> same numbers."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest

from sim_bridge.tasks import Pusher, make_task, step_safety


@pytest.mark.parametrize("seed", [0, 1, 7, 12345])
def test_pusher_matches_gymnasium_pusher_v5(seed: int) -> None:
    task = Pusher()
    env = gym.make("Pusher-v5")
    try:
        obs_gym, _ = env.reset(seed=seed)
        obs = task.reset(seed)
        assert obs.shape == (23,)
        np.testing.assert_array_equal(obs, obs_gym)
        rng = np.random.default_rng(seed + 100)
        for k in range(task.max_steps):
            # Past the bounds too: both clip to the ctrlrange [-2, 2] (Gymnasium in MuJoCo).
            a = rng.uniform(1.2 * task.action_low, 1.2 * task.action_high)
            obs_gym, r_gym, term, trunc, _ = env.step(a)
            res = task.step(a)
            np.testing.assert_array_equal(res.observation, obs_gym)
            assert res.reward == r_gym, f"step {k}"
            assert res.terminated is False and term is False
            assert trunc == (k + 1 == task.max_steps)
    finally:
        env.close()


def test_pusher_reset_draws_like_gymnasium() -> None:
    task = Pusher()
    starts = np.array([task.reset(s)[17:19] for s in range(200)])
    goal = task.reset(0)[20:22]
    # Object body origin (0.45, -0.05); Gymnasium's first draw, in [-0.3, 0], goes to the first
    # slide joint (obj_slidey), the second, in [-0.2, 0.2], to obj_slidex; >= 0.17 m from the goal.
    assert np.all(np.abs(starts[:, 0] - 0.45) <= 0.2 + 1e-12)
    assert np.all(starts[:, 1] >= -0.35 - 1e-12) and np.all(starts[:, 1] <= -0.05 + 1e-12)
    assert np.all(np.linalg.norm(starts - goal, axis=1) > 0.17)
    np.testing.assert_array_equal(task.reset(3), Pusher().reset(3))
    assert not np.array_equal(task.reset(3), task.reset(4))


def test_pusher_safety_events() -> None:
    task = Pusher()
    task.reset(0)
    calm = task.step(np.zeros(7))
    assert not step_safety(task, calm).unsafe, "the arm at rest near qpos0 has no event"
    # Full torque on the elbow's flex (upper end 0) drives it into its stop.
    hits = 0
    for _ in range(10):
        hits += step_safety(task, task.step(np.array([0, 0, 0, 2.0, 0, 0, 0]))).joint_limit_hits
    assert hits > 0
    # Shoulder lift down hard: the wrist reaches the table plane.
    task.reset(0)
    contacts = 0
    for _ in range(40):
        contacts += step_safety(task, task.step(np.array([0, 2.0, 0, 0, 0, 0, 0]))).arm_contacts
    assert contacts > 0
    # The object put past the table's edge (x = 1) counts as off the table.
    task.reset(0)
    assert not task.safety().object_off_table
    task.data.qpos[-3] = 0.7  # obj_slidex: x = 0.45 + 0.7 > 1
    mujoco.mj_forward(task.model, task.data)
    assert task.safety().object_off_table


def test_other_tasks_have_zero_arm_events_and_hopper_falls() -> None:
    reacher = make_task("reacher")
    reacher.reset(0)
    ev = step_safety(reacher, reacher.step(np.ones(2)))
    assert not ev.unsafe
    hopper = make_task("hopper")
    hopper.reset(0)
    rng = np.random.default_rng(0)
    fell = False
    for _ in range(1000):
        res = hopper.step(rng.uniform(-1, 1, 3))
        ev = step_safety(hopper, res)
        assert ev.fall == res.terminated and ev.joint_limit_hits == 0 and ev.arm_contacts == 0
        if res.terminated:
            fell = True
            break
    assert fell and ev.unsafe
