"""The experts are measured, not assumed: scores over fixed seeds."""

from __future__ import annotations

import json

import numpy as np

from sim_bridge.__main__ import rollout_expert
from sim_bridge.experts.reacher_ik import L1, L2, ik_solutions, wrap


def test_ik_solutions_reach_the_point() -> None:
    rng = np.random.default_rng(0)
    for _ in range(100):
        r = rng.uniform(0.02, 0.2)
        phi = rng.uniform(-np.pi, np.pi)
        x, y = r * np.cos(phi), r * np.sin(phi)
        for q0, q1 in ik_solutions(x, y):
            tip = (L1 * np.cos(q0) + L2 * np.cos(q0 + q1), L1 * np.sin(q0) + L2 * np.sin(q0 + q1))
            assert np.allclose(tip, (x, y), atol=1e-12)


def test_reacher_expert_over_100_seeds() -> None:
    # Reference on this machine (shared/mujoco-notes.md): -3.44 +- 1.27, final distance < 2 cm.
    # A random policy scores -42.6 +- 4.0.
    results = [rollout_expert("reacher", s) for s in range(100)]
    rets = np.array([r for r, _, _ in results])
    dists = np.array([d for _, _, d in results])
    assert rets.mean() >= -3.45, rets.mean()
    assert rets.min() > -8.0
    assert dists.max() < 0.02


def test_hopper_expert_hops_1000_steps_above_3000() -> None:
    # weights/hopper_ars.safetensors (train_hopper_ars.py). Random torques: about 18 in 23 steps.
    results = [rollout_expert("hopper", s) for s in (0, 1, 2)]
    assert all(n == 1000 for _, n, _ in results), results
    assert min(r for r, _, _ in results) >= 3000.0, results


def test_hopper_weights_record_how_they_were_made() -> None:
    from sim_bridge.experts.hopper_linear import HopperLinear

    e = HopperLinear.load()
    assert e.M.shape == (3, 11) and np.all(e.sd > 0)
    assert e.metadata["method"].startswith("ARS")
    assert float(e.metadata["eval_return_mean"]) >= 3000.0


def test_hopper_variant_by_name_and_environment(monkeypatch) -> None:
    import pytest

    from sim_bridge.experts import make_expert
    from sim_bridge.experts.hopper_linear import ENV, variant

    monkeypatch.delenv(ENV, raising=False)
    assert make_expert("hopper").name == "hopper_ars_linear"
    monkeypatch.setenv(ENV, "ars_robust")
    robust = make_expert("hopper")
    assert robust.name == "hopper_ars_robust_linear"
    assert not np.allclose(robust.M, variant("ars").M)
    # Trained on from the default policy with noisy actions; its mu and sd are the default's.
    args = json.loads(robust.metadata["args"])
    assert args["init"].endswith("hopper_ars.safetensors") and float(args["action_noise"]) > 0.0
    assert np.array_equal(robust.mu, variant("ars").mu) and np.array_equal(robust.sd, variant("ars").sd)
    monkeypatch.setenv(ENV, "nope")
    with pytest.raises(ValueError, match="ars_robust"):
        make_expert("hopper")


# (seed, first perturbed step, steps, noise): the first such episode of hopper_robustness where
# `ars` falls and `ars_robust` does not (seeds 0-2 hold 5 where `ars` falls; `ars_robust` falls in
# 1 of them).
PERTURBED = (1, 100, 30, 0.2)


def test_robust_hopper_expert_hops_and_recovers_where_the_default_falls(monkeypatch) -> None:
    from sim_bridge.experts.hopper_linear import ENV
    from sim_bridge.experts.hopper_robustness import _episode

    monkeypatch.setenv(ENV, "ars_robust")
    results = [rollout_expert("hopper", s) for s in (0, 1, 2)]
    assert all(n == 1000 for _, n, _ in results), results
    assert min(r for r, _, _ in results) >= 3000.0, results
    # One perturbed episode of `python -m sim_bridge.experts.hopper_robustness`.
    fell_default, _ = _episode(("ars", *PERTURBED))
    fell_robust, ret = _episode(("ars_robust", *PERTURBED))
    assert fell_default and not fell_robust, (fell_default, fell_robust, ret)


def _obs(q: tuple[float, float], target: tuple[float, float]) -> np.ndarray:
    """A Reacher-v5 observation with the arm at joints q, at rest, the target at `target`."""
    tip = np.array([L1 * np.cos(q[0]) + L2 * np.cos(q[0] + q[1]), L1 * np.sin(q[0]) + L2 * np.sin(q[0] + q[1])])
    t = np.asarray(target)
    return np.concatenate([np.cos(q), np.sin(q), t, [0.0, 0.0], tip - t])


def test_reacher_variants_keep_or_switch_the_ik_branch() -> None:
    from sim_bridge.experts.reacher_ik import make

    target = (0.12, 0.05)
    up, down = ik_solutions(*target)
    mid = (up + down) / 2.0
    # Joints a little nearer `up`, then a little nearer `down` (by 0.1 rad, under the margin).
    a = mid + 0.05 * (up - down) / np.linalg.norm(up - down)
    b = mid - 0.05 * (up - down) / np.linalg.norm(up - down)
    far_b = down + 0.01 * (up - down)
    for name, second, third in (("nearest", down, down), ("hysteresis", up, down), ("episode", up, up)):
        ex = make(name)
        ex.reset()
        for q, want in ((a, up), (b, second), (far_b, third)):
            u = ex.act(_obs((q[0], q[1]), target))
            expect = np.clip(ex.kp * np.asarray(wrap(want - q)), -ex.u_max, ex.u_max)
            assert np.allclose(u, expect), (name, q, u, expect)
        # reset() forgets the branch: the nearer one again.
        ex.reset()
        u = ex.act(_obs((b[0], b[1]), target))
        assert np.allclose(u, np.clip(ex.kp * np.asarray(wrap(down - b)), -ex.u_max, ex.u_max)), name


def test_reacher_variant_by_name_and_environment(monkeypatch) -> None:
    import pytest

    from sim_bridge.experts import make_expert
    from sim_bridge.experts.reacher_ik import DEFAULT_VARIANT, ENV, make

    monkeypatch.delenv(ENV, raising=False)
    assert make_expert("reacher").name == make(DEFAULT_VARIANT).name
    monkeypatch.setenv(ENV, "episode")
    assert make_expert("reacher").name == "reacher_ik_episode"
    monkeypatch.setenv(ENV, "nearest")
    assert make_expert("reacher").name == "reacher_ik"
    with pytest.raises(ValueError, match="no Reacher expert variant"):
        make("elbow_sideways")


def test_reacher_episode_variant_over_100_seeds(monkeypatch) -> None:
    # The branch fixed per episode: as good as the per-step choice on the expert's own episodes.
    from sim_bridge.experts.reacher_ik import ENV

    monkeypatch.setenv(ENV, "episode")
    results = [rollout_expert("reacher", s) for s in range(100)]
    rets = np.array([r for r, _, _ in results])
    assert rets.mean() >= -3.45, rets.mean()
    assert max(d for _, _, d in results) < 0.02
