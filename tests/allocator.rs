//! The fleet's expert allocator without DDS: K experts for N robots, by each priority;
//! `min_int_steps`; no robot starved under random; an expert that never answers is freed after
//! `answer_timeout`; the same seed gives the same assignments.

mod common;

use std::time::{Duration, Instant};

use bagger::core::rng::{rng_from_key, uniform};
use bagger::fleet::allocator::{
    Action, Allocator, AllocatorConfig, DeferReason, Priority, Request,
};

fn cfg(robots: usize, experts: usize, priority: Priority, min_int_steps: u32) -> AllocatorConfig {
    AllocatorConfig {
        robots,
        experts,
        priority,
        min_int_steps,
        seed: 7,
        answer_timeout: Duration::from_millis(1000),
        release: Duration::from_millis(200),
    }
}

fn req(robot: usize, step: u32, ucb: f64) -> Request {
    Request {
        robot,
        episode: 0,
        step,
        ucb,
        tau: 0.15,
        sigma: f64::NAN,
        risk: f64::NAN,
        constraint: false,
    }
}

fn ms(t0: Instant, x: u64) -> Instant {
    t0 + Duration::from_millis(x)
}

/// The only action of a request (no timeouts pending).
fn one(a: Vec<Action>) -> Action {
    assert_eq!(a.len(), 1, "{a:?}");
    a[0]
}

fn forwarded(a: Action) -> Option<(usize, usize)> {
    match a {
        Action::Forward { expert, robot, .. } => Some((expert, robot)),
        _ => None,
    }
}

/// K=1, N=3: robot 0 takes the free expert; 1 and 2 ask and wait; after robot 0's answer
/// and its next request (the hold served: min_int_steps 1), the top-ranked waiting robot
/// (`winner`) takes the expert; the other waits. Returns who won.
fn contest(priority: Priority, r1: Request, r2: Request, holder_next: Request) -> usize {
    let t0 = Instant::now();
    let mut a = Allocator::new(cfg(3, 1, priority, 1));
    assert_eq!(
        forwarded(one(a.on_request(req(0, 0, 0.5), t0))),
        Some((0, 0))
    );
    for r in [r1, r2] {
        let d = one(a.on_request(r, ms(t0, 1)));
        assert!(
            matches!(d, Action::Defer { reason: DeferReason::NoExpertFree, robot, .. } if robot == r.robot),
            "{d:?}"
        );
    }
    assert!(matches!(
        one(a.on_answer(0, 0, 0, ms(t0, 2))),
        Action::Relay {
            robot: 0,
            expert: 0,
            ..
        }
    ));
    // The holder asks again, its hold served: it loses to the top waiting robot.
    let d = one(a.on_request(holder_next, ms(t0, 3)));
    let winner = a.holders()[0].unwrap();
    if winner == 0 {
        assert_eq!(forwarded(d), Some((0, 0)));
        return 0;
    }
    assert!(matches!(d, Action::Defer { robot: 0, .. }), "{d:?}");
    // The winner's next request is forwarded, the loser's deferred.
    let loser = 3 - winner;
    let next = |r: &Request| Request {
        step: r.step + 1,
        ..*r
    };
    let (rw, rl) = if winner == 1 { (r1, r2) } else { (r2, r1) };
    assert_eq!(
        forwarded(one(a.on_request(next(&rw), ms(t0, 4)))),
        Some((0, winner))
    );
    assert!(
        matches!(one(a.on_request(next(&rl), ms(t0, 5))), Action::Defer { robot, .. } if robot == loser)
    );
    let c = a.counters();
    assert_eq!(c[winner].granted, 1);
    assert_eq!(c[loser].deferred, 2);
    assert_eq!(c[0].answered, 1);
    winner
}

#[test]
fn ucb_ranks_by_the_margin() {
    // Robot 2's margin (ucb - tau) is the largest.
    let w = contest(
        Priority::Ucb,
        req(1, 0, 0.3),
        req(2, 0, 0.9),
        req(0, 1, 0.2),
    );
    assert_eq!(w, 2);
    let w = contest(
        Priority::Ucb,
        req(1, 0, 0.9),
        req(2, 0, 0.3),
        req(0, 1, 0.2),
    );
    assert_eq!(w, 1);
    // The holder's own margin tops them: it keeps the expert.
    let w = contest(
        Priority::Ucb,
        req(1, 0, 0.3),
        req(2, 0, 0.4),
        req(0, 1, 2.0),
    );
    assert_eq!(w, 0);
    // No estimate (NaN: no model yet) ranks first.
    let w = contest(
        Priority::Ucb,
        req(1, 0, 0.9),
        req(2, 0, f64::NAN),
        req(0, 1, 0.2),
    );
    assert_eq!(w, 2);
}

#[test]
fn cur_puts_constraints_first_then_uncertainty_then_risk() {
    let with = |r: usize, sigma: f64, risk: f64, constraint: bool| Request {
        sigma,
        risk,
        constraint,
        ..req(r, 0, 0.5)
    };
    let holder = Request {
        sigma: 0.01,
        ..req(0, 1, 0.5)
    };
    // A constraint violation beats any uncertainty.
    assert_eq!(
        contest(
            Priority::Cur,
            with(1, 5.0, 0.9, false),
            with(2, 0.1, 0.0, true),
            holder
        ),
        2
    );
    // No constraint: the larger sigma.
    assert_eq!(
        contest(
            Priority::Cur,
            with(1, 0.5, 0.0, false),
            with(2, 0.2, 0.9, false),
            holder
        ),
        1
    );
    // Same sigma: the larger risk.
    assert_eq!(
        contest(
            Priority::Cur,
            with(1, 0.5, 0.1, false),
            with(2, 0.5, 0.8, false),
            holder
        ),
        2
    );
    // The holder more uncertain than both keeps its expert.
    let sure = Request {
        sigma: 9.0,
        ..holder
    };
    assert_eq!(
        contest(
            Priority::Cur,
            with(1, 0.5, 0.1, false),
            with(2, 0.5, 0.8, false),
            sure
        ),
        0
    );
}

/// Three robots each asking every step; K experts. Returns, per event, the expert holders.
fn run_fleet(
    priority: Priority,
    experts: usize,
    min_int: u32,
    seed: u64,
    steps: u32,
) -> (Vec<Vec<Option<usize>>>, Allocator) {
    let t0 = Instant::now();
    let mut c = cfg(3, experts, priority, min_int);
    c.seed = seed;
    let mut a = Allocator::new(c);
    let mut rng = rng_from_key(99);
    let mut trace = Vec::new();
    let mut t = 0;
    for k in 0..steps {
        for r in 0..3 {
            t += 1;
            let ucb = uniform(&mut rng);
            for act in a.on_request(req(r, k, ucb), ms(t0, t)) {
                // The expert answers at once.
                if let Action::Forward {
                    expert,
                    robot,
                    step,
                    as_episode,
                    as_step,
                    ..
                } = act
                {
                    let relayed = a.on_answer(expert, as_episode, as_step, ms(t0, t));
                    assert_eq!(
                        relayed,
                        vec![Action::Relay {
                            expert,
                            robot,
                            episode: 0,
                            step
                        }]
                    );
                }
            }
            trace.push(a.holders());
        }
    }
    (trace, a)
}

#[test]
fn min_int_steps_keeps_the_expert_with_its_robot() {
    let min_int = 5;
    let (trace, a) = run_fleet(Priority::Random, 1, min_int, 3, 60);
    // The holder after each round of requests (one per robot per step).
    let holders: Vec<usize> = trace.iter().step_by(3).map(|h| h[0].unwrap()).collect();
    // Every hold lasts at least min_int_steps steps (the last one may be cut by the end).
    let mut runs = Vec::new();
    let mut run = 1;
    for w in holders.windows(2) {
        if w[0] == w[1] {
            run += 1;
        } else {
            runs.push(run);
            run = 1;
        }
    }
    assert!(runs.len() >= 3, "the expert moved: {holders:?}");
    assert!(
        runs.iter().all(|&n| n >= min_int as usize),
        "holds shorter than {min_int}: {runs:?} in {holders:?}"
    );
    let c = a.counters();
    let total: u64 = c.iter().map(|c| c.granted + c.deferred).sum();
    assert_eq!(total, 180);
    // One grant per step, each answered, except where the expert changed hands: the winner
    // may have asked in that step already (it gets the expert from its next request).
    let granted: u64 = c.iter().map(|c| c.granted).sum();
    let moved = a.fleet_counters().reassignments;
    assert!(granted <= 60 && granted + moved >= 60, "{granted} {moved}");
    assert!(c.iter().all(|c| c.answered == c.granted));
    // Without it (min 1), the expert moves more often.
    let (trace1, _) = run_fleet(Priority::Random, 1, 1, 3, 60);
    let moves = |t: &[Vec<Option<usize>>]| t.windows(2).filter(|w| w[0] != w[1]).count();
    assert!(
        moves(&trace1) > moves(&trace),
        "{} {}",
        moves(&trace1),
        moves(&trace)
    );
}

#[test]
fn random_starves_no_robot() {
    for seed in 0..5 {
        let (_, a) = run_fleet(Priority::Random, 1, 3, seed, 200);
        for (r, c) in a.counters().iter().enumerate() {
            assert!(
                c.granted >= 20,
                "seed {seed}: robot {r} granted {}",
                c.granted
            );
        }
    }
    // Under ucb with iid margins no robot is starved either; with K = 2 even less.
    let (_, a) = run_fleet(Priority::Ucb, 2, 3, 0, 200);
    assert!(a.counters().iter().all(|c| c.granted > 0));
}

#[test]
fn the_same_seed_gives_the_same_assignments() {
    let (a, _) = run_fleet(Priority::Random, 1, 2, 11, 100);
    let (b, _) = run_fleet(Priority::Random, 1, 2, 11, 100);
    assert_eq!(a, b);
    let (c, _) = run_fleet(Priority::Random, 1, 2, 12, 100);
    assert_ne!(a, c, "another seed, other assignments");
    let (a, _) = run_fleet(Priority::Cur, 2, 2, 11, 100);
    let (b, _) = run_fleet(Priority::Cur, 2, 2, 11, 100);
    assert_eq!(a, b);
}

#[test]
fn an_expert_that_never_answers_is_freed_after_the_timeout() {
    let t0 = Instant::now();
    let mut a = Allocator::new(cfg(2, 1, Priority::Ucb, 10));
    assert_eq!(
        forwarded(one(a.on_request(req(0, 0, 0.5), t0))),
        Some((0, 0))
    );
    // Robot 1 waits while the answer is outstanding.
    assert!(matches!(
        one(a.on_request(req(1, 0, 0.9), ms(t0, 500))),
        Action::Defer { robot: 1, .. }
    ));
    assert_eq!(a.next_deadline(), Some(ms(t0, 1000)));
    // At the timeout robot 0's step is deferred and the expert is free.
    let acts = a.on_tick(ms(t0, 1000));
    assert_eq!(
        acts,
        vec![Action::Defer {
            robot: 0,
            episode: 0,
            step: 0,
            reason: DeferReason::AnswerTimeout
        }]
    );
    assert_eq!(a.holders(), vec![None]);
    // The late answer is dropped; robot 1 gets the expert.
    assert!(a.on_answer(0, 0, 0, ms(t0, 1001)).is_empty());
    assert_eq!(a.fleet_counters().answers_dropped, 1);
    assert_eq!(
        forwarded(one(a.on_request(req(1, 1, 0.9), ms(t0, 1002)))),
        Some((0, 1))
    );
    let c = a.counters();
    assert_eq!(
        (c[0].granted, c[0].deferred, c[0].timeouts, c[0].answered),
        (1, 1, 1, 0)
    );
    assert_eq!((c[1].granted, c[1].deferred), (1, 1));
}

#[test]
fn a_holder_that_stops_asking_releases_its_expert() {
    let t0 = Instant::now();
    let mut a = Allocator::new(cfg(2, 1, Priority::Ucb, 100));
    a.on_request(req(0, 0, 0.5), t0);
    a.on_answer(0, 0, 0, ms(t0, 1));
    // Within min_int_steps and asking: robot 1 waits.
    assert!(matches!(
        one(a.on_request(req(1, 0, 9.0), ms(t0, 50))),
        Action::Defer { robot: 1, .. }
    ));
    // Robot 0 asks no more: after `release` the expert is free for robot 1.
    assert!(a.on_tick(ms(t0, 201)).is_empty());
    assert_eq!(a.holders(), vec![None]);
    assert_eq!(a.fleet_counters().releases, 1);
    assert_eq!(
        forwarded(one(a.on_request(req(1, 1, 9.0), ms(t0, 202)))),
        Some((0, 1))
    );
    // An answer from an expert index that does not exist, or for another step: dropped.
    assert!(a.on_answer(5, 0, 1, ms(t0, 203)).is_empty());
    assert!(a.on_answer(0, 0, 7, ms(t0, 203)).is_empty());
    assert_eq!(a.fleet_counters().answers_dropped, 2);
    // A robot index out of range is counted, not served.
    assert!(a.on_request(req(9, 0, 1.0), ms(t0, 204)).is_empty());
    assert_eq!(a.fleet_counters().unknown_robot, 1);
}

#[test]
fn two_experts_serve_two_robots_at_once() {
    let t0 = Instant::now();
    let mut a = Allocator::new(cfg(3, 2, Priority::Ucb, 10));
    assert_eq!(
        forwarded(one(a.on_request(req(0, 0, 0.5), t0))),
        Some((0, 0))
    );
    assert_eq!(
        forwarded(one(a.on_request(req(1, 0, 0.5), t0))),
        Some((1, 1))
    );
    assert!(matches!(
        one(a.on_request(req(2, 0, 0.5), t0)),
        Action::Defer { robot: 2, .. }
    ));
    // Answers go back to the robot each expert was asked for.
    assert!(matches!(
        one(a.on_answer(1, 0, 0, t0)),
        Action::Relay {
            robot: 1,
            expert: 1,
            ..
        }
    ));
    assert!(matches!(
        one(a.on_answer(0, 0, 0, t0)),
        Action::Relay {
            robot: 0,
            expert: 0,
            ..
        }
    ));
}

#[test]
fn the_expert_sees_its_own_numbering_and_answers_go_back_in_the_robots() {
    let t0 = Instant::now();
    let mut a = Allocator::new(cfg(2, 1, Priority::Ucb, 0));
    let ids = |acts: Vec<Action>| match one(acts) {
        Action::Forward {
            as_episode,
            as_step,
            robot,
            ..
        } => (robot, as_episode, as_step),
        other => panic!("{other:?}"),
    };
    // Robot 0, steps 7 and 8 of episode 3: the expert's episode 0, steps 0 and 1.
    let r = |robot, step| Request {
        episode: 3,
        ..req(robot, step, 1.0)
    };
    assert_eq!(ids(a.on_request(r(0, 7), t0)), (0, 0, 0));
    a.on_answer(0, 0, 0, t0);
    assert_eq!(ids(a.on_request(r(0, 8), t0)), (0, 0, 1));
    assert_eq!(
        one(a.on_answer(0, 0, 1, t0)),
        Action::Relay {
            expert: 0,
            robot: 0,
            episode: 3,
            step: 8
        }
    );
    // Robot 0 stops asking; robot 1 asks for the same (episode, step) robot 0 had: a new
    // episode for the expert (it resets), not a duplicate it would drop.
    a.on_tick(ms(t0, 300));
    assert_eq!(ids(a.on_request(r(1, 8), ms(t0, 301))), (1, 1, 0));
    assert_eq!(
        one(a.on_answer(0, 1, 0, ms(t0, 302))),
        Action::Relay {
            expert: 0,
            robot: 1,
            episode: 3,
            step: 8
        }
    );
    // The robot's numbers are not the expert's: an answer in them is dropped.
    a.on_request(r(1, 9), ms(t0, 303));
    assert!(a.on_answer(0, 3, 9, ms(t0, 304)).is_empty());
}

#[test]
fn a_fast_robot_that_stops_asking_releases_within_a_few_of_its_steps() {
    let t0 = Instant::now();
    let mut a = Allocator::new(cfg(2, 1, Priority::Ucb, 100));
    // Robot 0 steps every 2 ms, each step answered at once.
    for k in 0..10 {
        let t = ms(t0, 2 * u64::from(k));
        match one(a.on_request(req(0, k, 0.5), t)) {
            Action::Forward {
                as_episode,
                as_step,
                ..
            } => {
                one(a.on_answer(0, as_episode, as_step, t));
            }
            other => panic!("{other:?}"),
        }
    }
    // It stops (its episode ended, it retrains). Robot 1 waits a moment, not `release`.
    assert!(matches!(
        one(a.on_request(req(1, 0, 0.5), ms(t0, 19))),
        Action::Defer { robot: 1, .. }
    ));
    let release = a.next_deadline().unwrap();
    assert!(release <= ms(t0, 18 + 6), "{:?}", release - t0);
    assert!(a.on_tick(release).is_empty());
    assert_eq!(a.holders(), vec![None]);
    assert!(matches!(
        one(a.on_request(req(1, 1, 0.5), release)),
        Action::Forward { robot: 1, .. }
    ));
}

mod dds_free_parts {
    //! The DDS wrapper's pure parts: its parameters, diagnostics and shutdown lines.
    use super::*;
    use bagger::fleet::allocator_dds::{
        diagnostics, param_specs, summary_lines, AllocatorSettings,
    };
    use bagger::ros::params::ParamSet;

    fn load(overrides: &[(&str, &str)]) -> Result<AllocatorSettings, String> {
        let p = ParamSet::load(
            &param_specs(),
            &super::common::overrides(overrides),
            "/fleet/bagger_allocator",
        )
        .map_err(|e| e.to_string())?;
        AllocatorSettings::from_params(&p).map_err(|e| e.to_string())
    }

    #[test]
    fn parameters_of_the_contract() {
        let s = load(&[
            ("robots", "['robot_0','robot_1','robot_2']"),
            ("experts", "2"),
            ("priority", "cur"),
            ("min_int_steps", "7"),
            ("seed", "3"),
            ("answer_timeout_ms", "250"),
        ])
        .unwrap();
        assert_eq!(s.robots, ["robot_0", "robot_1", "robot_2"]);
        let c = &s.config;
        assert_eq!((c.robots, c.experts, c.min_int_steps, c.seed), (3, 2, 7, 3));
        assert_eq!(c.priority, Priority::Cur);
        assert_eq!(c.answer_timeout, Duration::from_millis(250));
        assert_eq!(c.release, Duration::from_millis(200));
        // Refused, each with the parameter named.
        for (bad, name) in [
            (vec![], "robots"),
            (vec![("robots", "['robot_0','robot_0']")], "robots"),
            (vec![("robots", "['/robot_0']")], "robots"),
            (vec![("robots", "['r']"), ("experts", "0")], "experts"),
            (vec![("robots", "['r']"), ("priority", "fifo")], "priority"),
        ] {
            let e = load(&bad).unwrap_err();
            assert!(e.contains(name), "{bad:?}: {e}");
        }
    }

    #[test]
    fn diagnostics_and_shutdown_lines_carry_the_counters() {
        let t0 = Instant::now();
        let names = vec!["robot_0".to_owned(), "robot_1".to_owned()];
        let mut a = Allocator::new(cfg(2, 1, Priority::Ucb, 10));
        a.on_request(req(0, 0, 0.5), t0);
        a.on_answer(0, 0, 0, t0);
        a.on_request(req(1, 0, 0.5), t0);
        let lines = summary_lines(&names, &a);
        assert_eq!(
            lines,
            [
                "robot robot_0 granted 1 deferred 0 answered 1",
                "robot robot_1 granted 0 deferred 1 answered 0"
            ]
        );
        let d = diagnostics("/fleet/bagger_allocator", &names, &a);
        assert_eq!(d.status.len(), 3);
        assert_eq!(d.status[0].name, "/fleet/bagger_allocator: robot_0");
        assert_eq!(d.status[0].message, "expert 0");
        let get = |i: usize, k: &str| {
            d.status[i]
                .values
                .iter()
                .find(|kv| kv.key == k)
                .map(|kv| kv.value.clone())
        };
        assert_eq!(get(1, "deferred").as_deref(), Some("1"));
        assert_eq!(get(2, "holders").as_deref(), Some("robot_0"));
    }
}
