"""The experts are measured, not assumed: scores over fixed seeds."""

from __future__ import annotations

import numpy as np

from sim_bridge.__main__ import rollout_expert
from sim_bridge.experts.reacher_ik import ik_solutions, L1, L2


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
