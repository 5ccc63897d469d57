"""The tasks reproduce Gymnasium's environments exactly: same seed, same actions -> same numbers."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from sim_bridge.tasks import Hopper, Reacher, Task


def rollout_both(task: Task, env_id: str, seed: int, steps: int, action_seed: int):
    env = gym.make(env_id)
    try:
        obs_gym, _ = env.reset(seed=seed)
        obs_ours = task.reset(seed)
        pairs = [(obs_ours, obs_gym, 0.0, 0.0, False, False)]
        rng = np.random.default_rng(action_seed)
        for k in range(steps):
            a = rng.uniform(task.action_low, task.action_high)
            obs_gym, r_gym, term_gym, trunc_gym, _ = env.step(a)
            res = task.step(a)
            pairs.append((res.observation, obs_gym, res.reward, r_gym, res.terminated, term_gym))
            assert trunc_gym == (k + 1 == task.max_steps)
            if term_gym or trunc_gym:
                break
        return pairs
    finally:
        env.close()


@pytest.mark.parametrize("seed", [0, 1, 7, 12345])
def test_reacher_matches_gymnasium_reacher_v5(seed: int) -> None:
    task = Reacher()
    pairs = rollout_both(task, "Reacher-v5", seed, Reacher.max_steps, action_seed=seed + 100)
    assert len(pairs) == Reacher.max_steps + 1  # 50 steps, then Gymnasium truncates
    for obs_ours, obs_gym, r_ours, r_gym, t_ours, t_gym in pairs:
        assert obs_ours.shape == (10,)
        np.testing.assert_array_equal(obs_ours, obs_gym)
        assert r_ours == r_gym
        assert t_ours is False and t_gym is False


def test_reacher_seeds_differ_and_repeat() -> None:
    task = Reacher()
    a = task.reset(3).copy()
    b = task.reset(4).copy()
    c = task.reset(3).copy()
    assert not np.array_equal(a, b)
    np.testing.assert_array_equal(a, c)


@pytest.mark.parametrize("seed", [0, 5])
def test_hopper_matches_gymnasium_hopper_v5(seed: int) -> None:
    # Random torques make the hopper fall within a few dozen steps: termination is compared too.
    task = Hopper()
    pairs = rollout_both(task, "Hopper-v5", seed, Hopper.max_steps, action_seed=seed)
    assert pairs[-1][5] is True, "a random policy should fall (terminate) before 1000 steps"
    for obs_ours, obs_gym, r_ours, r_gym, t_ours, t_gym in pairs:
        assert obs_ours.shape == (11,)
        np.testing.assert_array_equal(obs_ours, obs_gym)
        assert r_ours == r_gym
        assert t_ours == t_gym


def test_hopper_zero_action_keeps_the_gymnasium_trajectory() -> None:
    task = Hopper()
    env = gym.make("Hopper-v5")
    obs_gym, _ = env.reset(seed=2)
    np.testing.assert_array_equal(task.reset(2), obs_gym)
    for _ in range(200):
        obs_gym, r_gym, term, _, _ = env.step(np.zeros(3))
        res = task.step(np.zeros(3))
        np.testing.assert_array_equal(res.observation, obs_gym)
        assert res.reward == r_gym and res.terminated == term
        if term:
            break
    env.close()


def test_wrong_length_or_nan_action_is_rejected() -> None:
    task = Reacher()
    task.reset(0)
    with pytest.raises(ValueError):
        task.step(np.zeros(3))
    with pytest.raises(ValueError):
        task.step(np.array([np.nan, 0.0]))
