"""The kinematic-fork bound (experts/pusher_oracle.py): the same object as Pusher-v5's, and the
contact physics that bound the expert (docs/RESULTS.md, "Pusher")."""

from __future__ import annotations

import numpy as np

from sim_bridge.experts.pusher_oracle import knuckle_offset, oracle_model, travel
from sim_bridge.tasks import Pusher


def test_the_oracle_keeps_pusher_v5s_object_and_physics() -> None:
    model, task = oracle_model(), Pusher()
    for name in ("object", "goal"):
        a, b = model.body(name), task.model.body(name)
        assert a.mass == b.mass and np.array_equal(a.pos, b.pos)
    np.testing.assert_array_equal(model.body("object").invweight0, task.model.body("object").invweight0)
    assert model.opt.timestep == task.model.opt.timestep
    assert np.array_equal(model.dof_damping, task.model.dof_damping[-4:])
    assert model.nmocap == 1 and model.nu == 0


def test_one_contact_is_slow_and_a_corner_about_40_percent_faster() -> None:
    model = oracle_model()
    one = travel(model, np.array([0.02, 0.0, 0.0]), 0.0, -0.275, 5.0)[-1]
    corner = travel(model, np.array([0.02, 0.08, 0.0]), np.pi / 4, -0.275, 5.0)[-1]
    # Measured: 0.193 m and 0.269 m in the episode's 5 s (5 cm of overlap each).
    assert 0.15 < one < 0.23, one
    assert 1.25 < corner / one < 1.55, (one, corner)


def test_past_the_top_face_the_contact_pushes_nothing() -> None:
    # Capsules at z -0.26 pressed 6 cm deep: the object's top face (-0.225) is nearer than its
    # side, the contact's normal turns vertical and the object stays put.
    model = oracle_model()
    assert travel(model, np.array([0.01, 0.0, 0.0]), 0.0, -0.26, 1.0)[-1] < 0.005
    assert travel(model, np.array([0.01, 0.0, 0.0]), 0.0, -0.275, 1.0)[-1] > 0.03


def test_a_knuckle_pushes_with_two_contacts_along_one_normal() -> None:
    # The bar's and the prong's capsules end in one sphere at the knuckle: pressed 5 cm in, two
    # contacts of one depth and one normal push the object about twice as hard as one capsule
    # (measured: 0.372 m in 5 s; the inner corner, two contacts at right angles, 0.269 m).
    model = oracle_model()
    one = travel(model, np.array([0.02, 0.0, 0.0]), 0.0, -0.275, 5.0)[-1]
    corner = travel(model, np.array([0.02, 0.08, 0.0]), np.pi / 4, -0.275, 5.0)[-1]
    knuckle = travel(model, knuckle_offset(0.02), 0.3, -0.275, 5.0)[-1]
    assert 1.3 < knuckle / corner < 1.5, (corner, knuckle)
    assert 1.7 < knuckle / one < 2.1, (one, knuckle)
