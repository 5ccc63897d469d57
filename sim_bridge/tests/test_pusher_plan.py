"""The whole-episode planning Pusher expert (experts/pusher_plan.py): on fixed tuning seeds it
picks a candidate that pushes the object home with no safety event, the episode then runs as
planned, and off the plan it hands over to the chosen controller in the state the plan had."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from sim_bridge.experts.pusher_jacobian import PusherJacobian
from sim_bridge.experts.pusher_plan import CANDIDATES, PusherPlan, make
from sim_bridge.experts.pusher_refine import Refiner
from sim_bridge.experts.pusher_score import episode
from sim_bridge.tasks import Pusher


# The candidates before the upright knuckles (which push some objects near the base home).
_BEFORE_UPRIGHT = [c for c in CANDIDATES if not c[0].startswith("upright")]


def _episode(task: Pusher, expert: PusherPlan | PusherJacobian, seed: int) -> tuple[float, int]:
    _, dist, _, events = episode(task, expert, seed)
    return dist, events


def _tried(expert: PusherPlan) -> list[tuple[str, float, int | None, int | None]]:
    return [(r.label, round(r.final_distance, 3), r.unsafe_step, r.cut_step) for r in expert.rollouts]


def _planned_home(seed: int, label: str, candidates: list = CANDIDATES) -> tuple[Pusher, PusherPlan]:
    """One planned episode on `seed` by the `candidates` alone (no refiner): the candidate
    `label` is chosen, complete and safe, and the episode runs as planned to within the success
    radius with no safety event."""
    task, expert = Pusher(), PusherPlan(refiner=None, candidates=list(candidates))
    dist, events = _episode(task, expert, seed)
    tried = _tried(expert)
    chosen = expert._plan
    assert chosen is not None and chosen.label == label, tried
    assert dist < task.success_radius and events == 0, (dist, events, tried)
    assert chosen.unsafe_step is None and chosen.cut_step is None and not expert._tracking
    return task, expert


def test_the_planner_pushes_home_where_the_scripted_expert_does_not() -> None:
    # Seed 2000 (tuning): the scripted corner expert leaves the object 6.3 cm from the goal;
    # another candidate gets it within 5 cm. Seed 2001: the scripted expert's own 0.6 cm.
    task, expert = Pusher(), PusherPlan()
    for seed in (2000, 2001):
        dist, events = _episode(task, expert, seed)
        assert dist < task.success_radius, (seed, dist, [(r.label, r.final_distance) for r in expert.rollouts])
        assert events == 0, (seed, events)
        assert not expert._tracking, seed  # the sim ran exactly as planned
        chosen = expert._plan
        assert chosen is not None and chosen.unsafe_step is None and chosen.cut_step is None
        assert len(chosen.actions) == task.max_steps
        for a in chosen.actions:
            assert np.all(np.abs(a) <= 2.0 + 1e-12)
    # Seed 2000 needs more than the first candidate (the scripted corner expert).
    scripted = PusherJacobian()
    dist, _ = _episode(task, scripted, 2000)
    assert dist > task.success_radius, dist


def test_the_half_level_fork_pushes_home_an_object_near_the_arms_base() -> None:
    # Seed 2046 (tuning): the object 0.46 m from the shoulder in the plane. Every earlier
    # candidate is cut or unsafe there (the level fork does not get behind it, the tilted one
    # puts the forearm on the table); the fork half as level (w_rot 0.06) pushes it home safely.
    task, expert = _planned_home(2046, "tilt6_w13_s6")
    # The earlier candidates' best there is far from the goal.
    assert min(r.final_distance for r in expert.rollouts[:-1]) > 0.2, [r.label for r in expert.rollouts]


def test_the_joints_moved_together_reach_an_object_near_the_arms_base() -> None:
    # Seed 2022 (tuning): the object 0.43 m from the shoulder in the plane, where no other
    # candidate moves it (cut or unsafe). The fork at w_rot 0.045 with the joints moved together
    # on the way (sync_max 0.5) pushes it home safely; the same without the synchronisation does
    # not (the saturated pan lags and the rollout is unsafe or short). Before the upright
    # knuckles: one of them ends nearer there (0.8 cm against 4.3), so it is chosen with them.
    task, expert = _planned_home(2022, "sync_t45_w13_s6", _BEFORE_UPRIGHT)
    unsynced = expert._rollout("unsynced", PusherJacobian(w_rot=0.045, omega=13.0, s=0.006), task.reset(2022), 100)
    assert unsynced.unsafe_step is not None or unsynced.final_distance > task.success_radius, unsynced.final_distance


def test_the_upright_knuckle_pushes_home_objects_near_the_arms_base() -> None:
    # Seeds 2012 and 2040 (tuning): objects near the arm's base that no earlier candidate moves
    # (every one cut or unsafe, or ending 25 cm or more off). The knuckle at the bottom of an
    # upright bar pushes them home with no safety event; on 2040 only with the joints kept off
    # their stops: unguarded, the swing round presses the upper-arm roll into its stop.
    # (The episode may leave the plan by more than match_tol there, the push's contacts
    # amplifying the start's round-off: the candidate then runs closed-loop, as planned.)
    task, expert = Pusher(), PusherPlan(refiner=None)
    for seed in (2012, 2040):
        dist, events = _episode(task, expert, seed)
        tried = _tried(expert)
        chosen = expert._plan
        assert chosen is not None and chosen.label == "upright_s10_l10_w10_z24", tried
        assert chosen.unsafe_step is None and chosen.final_distance < task.success_radius, tried
        assert dist < task.success_radius and events == 0, (seed, dist, events, tried)
        assert min(r.final_distance for r in expert.rollouts[:-1]) > 0.25, tried
    unguarded = replace(dict(CANDIDATES)["upright_s10_l10_w10_z24"](), guard=None)
    rollout = expert._rollout("unguarded", unguarded, task.reset(2040), 100, may_cut=False, through=True)
    assert rollout.unsafe_step is not None, rollout.final_distance


def test_an_unsafe_or_hopeless_rollout_is_never_chosen_over_a_safe_one() -> None:
    # Seed 2012 (tuning): the object near the arm's base, which no candidate reaches with the
    # elbow clear of the table: every rollout is cut (out of reach) or unsafe, and the one
    # chosen must not be unsafe (the scripted corner expert's rollout is safe there). The
    # candidates alone: the refiner's repair of an unsafe one is the next test's. The candidates
    # before the upright knuckles: the first pushes 2012 home itself (its own test above).
    task, expert = Pusher(), PusherPlan(refiner=None, candidates=_BEFORE_UPRIGHT)
    obs = task.reset(2012)
    expert.reset()
    chosen = expert.plan(obs)
    tried = [(r.label, r.unsafe_step, r.cut_step) for r in expert.rollouts]
    assert len(expert.rollouts) == len(expert.candidates), tried  # none was accepted
    assert chosen.unsafe_step is None, tried
    dist, events = _episode(task, expert, 2012)
    assert events == 0 and dist > task.success_radius, (dist, events)


def test_off_the_plan_the_chosen_controller_takes_over_in_the_plans_state() -> None:
    # A step the expert did not command (zero torque at step 10) takes the episode off the
    # plan; from then on the expert answers as the chosen controller run live on the same
    # observations from the episode's start would.
    task, expert = Pusher(), PusherPlan()
    obs = task.reset(2001)
    expert.reset()
    seen, ours = [], []
    for t in range(30):
        seen.append(obs)
        u = expert.act(obs)
        ours.append(u)
        obs = task.step(np.zeros(7) if t == 10 else u).observation
        assert expert._tracking == (t > 10), t
    assert expert._plan is not None
    live = dict(expert.candidates)[expert._plan.label]()
    live.reset()
    theirs = [live.act(o) for o in seen]
    # From the step after the perturbation on (the first answer off the plan), and before it.
    np.testing.assert_allclose(np.array(ours), np.array(theirs), atol=1e-9)


def test_the_variant_is_selectable(monkeypatch) -> None:
    assert isinstance(make("jacobian"), PusherJacobian)
    assert isinstance(make("plan"), PusherPlan)
    # Unset: the planner offline, the scripted expert live (the expert node); the variable
    # decides both where it is set.
    monkeypatch.delenv("BAGGER_PUSHER_EXPERT", raising=False)
    assert isinstance(make(), PusherPlan)
    assert isinstance(make(live=True), PusherJacobian)
    monkeypatch.setenv("BAGGER_PUSHER_EXPERT", "plan")
    assert isinstance(make(live=True), PusherPlan)
    monkeypatch.setenv("BAGGER_PUSHER_EXPERT", "jacobian")
    assert isinstance(make(), PusherJacobian)


def test_a_plan_short_of_the_goal_is_refined_home() -> None:
    # Seed 2017 (tuning): the best candidate (the knuckle) ends 5.4 cm from the goal, complete
    # and safe; the search around its joint path ends within 5 cm, safe, and the episode runs
    # exactly as refined. Without the refiner the same planner misses. (The candidates before
    # the upright knuckles: one of those pushes 2017 home by itself.)
    task = Pusher()
    plain = PusherPlan(refiner=None, candidates=_BEFORE_UPRIGHT)
    dist, events = _episode(task, plain, 2017)
    assert plain._plan is not None and not plain._plan.refined
    assert dist > task.success_radius and events == 0, dist
    expert = PusherPlan(candidates=_BEFORE_UPRIGHT)
    dist, events = _episode(task, expert, 2017)
    chosen = expert._plan
    assert chosen is not None and chosen.refined and chosen.label == plain._plan.label
    assert dist < task.success_radius and events == 0, dist
    assert not expert._tracking  # the task ran as the refined plan said
    assert abs(dist - chosen.final_distance) < 1e-9


def test_the_refiners_search_starts_at_the_plan_itself() -> None:
    # With no offsets the refiner's rollout is the plan, step for step: its torque is the
    # plan's wherever the joints are the plan's.
    task, expert = Pusher(), PusherPlan(refiner=None)
    obs0 = task.reset(2017)
    expert.reset()
    plan = expert.plan(obs0)
    refiner = Refiner()
    q = np.array([o[:7] for o in plan.observations])
    qd = np.array([o[7:14] for o in plan.observations])
    knots = np.array(refiner.knots)
    run = refiner._run(expert._sim, lambda: expert._set_state(obs0), q, qd, np.array(plan.actions), knots,
                       np.zeros((len(knots), 7)), True)
    np.testing.assert_allclose(np.array(run.actions), np.array(plan.actions), atol=1e-12)
    assert abs(run.final_distance - plan.final_distance) < 1e-12 and not run.unsafe


def test_an_unsafe_rollout_near_the_goal_is_repaired_into_a_safe_plan() -> None:
    # Seed 2012 (tuning): the object near the arm's base. The tilted fork's rollout, rolled on
    # through its safety events (the forearm's roll capsule on the table from step 11, while
    # the arm swings round), ends 5.7 cm from the goal; every safe rollout is 26 cm or more
    # off. The search around it finds a safe plan, and a second one around that ends within
    # 5 cm; the episode runs as planned with no safety event. (The candidates before the
    # upright knuckles, the first of which pushes 2012 home itself.)
    task, expert = Pusher(), PusherPlan(candidates=_BEFORE_UPRIGHT)
    dist, events = _episode(task, expert, 2012)
    chosen = expert._plan
    assert chosen is not None and chosen.refined and chosen.label == "tilt_w13_s8", chosen
    assert dist < task.success_radius and events == 0, (dist, events)
    assert not expert._tracking
    through = [r for r in expert.rollouts if r.label == "tilt_w13_s8"][0]
    assert through.unsafe_step is not None  # the candidate itself is unsafe there
