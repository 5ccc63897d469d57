//! The arbiter's per-step logic under every fault the issue lists. The invariant checked
//! throughout: every observed step gets exactly one command, and that command is valid (right
//! length, finite, inside the bounds) and comes from an allowed source.

use std::collections::BTreeMap;
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use super::*;
use crate::core::dataset::Dataset;
use crate::core::gate::{build_gate, BaggerGate, ExpertOnly, GateConfig, GateKind};
use crate::core::learner::{Learner, LearnerConfig};
use crate::core::predictor::ErrorPredictor;
use crate::core::rng::step_key;
use crate::msgs::Source;

const OBS: usize = 4;
const ACT: usize = 2;
const SEED: u64 = 7;

fn cfg() -> ArbiterConfig {
    ArbiterConfig {
        obs_dim: OBS,
        bounds: Bounds {
            low: vec![-1.0; ACT],
            high: vec![1.0; ACT],
        },
        novice_timeout: Duration::from_millis(10),
        expert_timeout: Duration::from_millis(50),
        fallback: Fallback::Hold,
        mode: Mode::Lockstep,
        seed: SEED,
        early_buffer: 8,
        step_deadline: None,
        step_window: 1000,
    }
}

fn expert_action(s: &[f64]) -> Vec<f64> {
    vec![
        (0.5 * s[0] - 0.3 * s[1]).clamp(-1.0, 1.0),
        (0.4 * s[2] + 0.2 * s[3]).clamp(-1.0, 1.0),
    ]
}

fn state(e: u32, k: u32) -> Vec<f64> {
    let t = e as f64 * 0.37 + k as f64 * 0.11;
    vec![
        t.sin(),
        t.cos(),
        (2.0 * t).sin() * 0.5,
        (0.5 * t).cos() * 0.5,
    ]
}

/// A model trained by the real learner on expert data from the states above.
fn model(version: u64) -> Arc<Model> {
    static M: OnceLock<Model> = OnceLock::new();
    let m = M.get_or_init(|| {
        let mut d = Dataset::new(OBS, ACT);
        for e in 0..6 {
            for k in 0..50 {
                let s = state(e, k);
                d.push(&s, &expert_action(&s)).unwrap();
            }
        }
        let lc = LearnerConfig {
            action_low: Some(vec![-1.0; ACT]),
            action_high: Some(vec![1.0; ACT]),
            ..LearnerConfig::default()
        };
        Learner::new(lc).train(&d, 1, SEED).unwrap().0
    });
    let mut m = m.clone();
    m.version = version;
    Arc::new(m)
}

fn obs(e: u32, k: u32) -> Observation {
    Observation {
        episode: e,
        step: k,
        data: state(e, k),
        ..Default::default()
    }
}

fn cmd(e: u32, k: u32, version: u64, data: Vec<f64>) -> Command {
    Command {
        episode: e,
        step: k,
        model_version: version,
        data,
        ..Default::default()
    }
}

fn novice_cmd(m: &Model, e: u32, k: u32) -> Command {
    cmd(e, k, m.version, m.novice.act(&state(e, k)))
}

fn expert_cmd(e: u32, k: u32) -> Command {
    cmd(e, k, 0, expert_action(&state(e, k)))
}

impl Outcome {
    fn cmd(&self) -> &Command {
        self.command.as_ref().expect("an outcome with a command")
    }
}

/// Collects outcomes and checks the invariant as they come.
#[derive(Default)]
struct Log {
    by_step: BTreeMap<(u32, u32), Vec<Outcome>>,
    /// Decisions of refused observations (no command).
    refused: Vec<Outcome>,
}

impl Log {
    fn add(&mut self, outs: impl IntoIterator<Item = Outcome>) {
        for o in outs {
            let Some(c) = &o.command else {
                assert_eq!(o.source(), Some(Source::Refused), "{o:?}");
                assert!(o.decision.reason.starts_with("obs_rejected_"), "{o:?}");
                assert!(!o.decision.query && o.query.is_none());
                self.refused.push(o);
                continue;
            };
            assert_eq!(c.data.len(), ACT, "{o:?}");
            assert!(
                c.data
                    .iter()
                    .all(|x| x.is_finite() && (-1.0..=1.0).contains(x)),
                "{o:?}"
            );
            assert_eq!((c.episode, c.step), (o.decision.episode, o.decision.step));
            assert_eq!(o.decision.query, o.query.is_some());
            self.by_step.entry((c.episode, c.step)).or_default().push(o);
        }
    }

    /// Every step in `steps` has exactly one outcome, and no other step has any.
    fn exactly_once(&self, steps: &[(u32, u32)]) {
        for s in steps {
            let n = self.by_step.get(s).map_or(0, Vec::len);
            assert_eq!(n, 1, "step {s:?} got {n} commands");
        }
        assert_eq!(
            self.by_step.len(),
            steps.len(),
            "commands for unobserved steps"
        );
    }

    fn get(&self, e: u32, k: u32) -> &Outcome {
        &self.by_step[&(e, k)][0]
    }
}

fn bagger(tau: f64) -> Box<dyn Gate> {
    Box::new(BaggerGate {
        tau,
        k: 2.0,
        seed: SEED,
    })
}

/// Runs `n` lockstep steps of episode `e` with a cooperative novice and expert, using the
/// given clock; returns the log.
fn run_steps(arb: &mut Arbiter, e: u32, n: u32, t0: Instant, log: &mut Log) {
    run_steps_from(arb, e, 0, n, t0, log);
}

fn run_steps_from(arb: &mut Arbiter, e: u32, from: u32, to: u32, t0: Instant, log: &mut Log) {
    for k in from..to {
        let now = t0 + Duration::from_millis(k as u64);
        log.add(arb.on_observation(obs(e, k), now));
        if let Some(m) = arb.model().cloned() {
            log.add(arb.on_novice(novice_cmd(&m, e, k), now));
        }
        log.add(arb.on_expert(expert_cmd(e, k), now));
        log.add(arb.poll(now + Duration::from_secs(1)));
    }
}

#[test]
fn no_model_everything_goes_to_the_expert_and_is_queried() {
    let mut arb = Arbiter::new(cfg(), bagger(0.15));
    let mut log = Log::default();
    let t0 = Instant::now();
    run_steps(&mut arb, 0, 20, t0, &mut log);
    let steps: Vec<_> = (0..20).map(|k| (0, k)).collect();
    log.exactly_once(&steps);
    for k in 0..20 {
        let o = log.get(0, k);
        assert_eq!(o.source(), Some(Source::Expert));
        assert_eq!(o.decision.reason, "no_model");
        assert!(o.query.is_some());
        assert_eq!(o.cmd().data, expert_action(&state(0, k)));
        // With no model the novice is not waited for: decided as soon as the expert came.
        assert_eq!(o.latency, Duration::ZERO);
    }
    assert_eq!(arb.counters().queries, 20);
}

#[test]
fn decisions_follow_the_ucb_rule() {
    let m = model(3);
    let pred = m.predictor.as_ref().unwrap();
    // A tau between the smallest and largest UCB seen, so both branches occur.
    let mut ucbs: Vec<f64> = (0..60)
        .map(|k| pred.predict(&state(9, k), step_key(SEED, 9, k)).ucb(2.0))
        .collect();
    ucbs.sort_by(f64::total_cmp);
    let tau = ucbs[30];
    let mut arb = Arbiter::new(cfg(), bagger(tau));
    arb.set_model(Some(m.clone()));
    let mut log = Log::default();
    run_steps(&mut arb, 9, 60, Instant::now(), &mut log);
    let steps: Vec<_> = (0..60).map(|k| (9, k)).collect();
    log.exactly_once(&steps);
    let (mut nov, mut exp) = (0, 0);
    for k in 0..60 {
        let o = log.get(9, k);
        let est = pred.predict(&state(9, k), step_key(SEED, 9, k));
        let ucb = est.ucb(2.0);
        assert_eq!(o.decision.mu.to_bits(), est.mu.to_bits());
        assert_eq!(o.decision.ucb.to_bits(), ucb.to_bits());
        assert_eq!(o.decision.tau, tau);
        assert_eq!(o.decision.model_version, 3);
        if ucb <= tau {
            nov += 1;
            assert_eq!(o.source(), Some(Source::Novice), "step {k}");
            assert_eq!(o.decision.reason, "ucb_within_tau");
            assert!(o.query.is_none());
            assert_eq!(o.cmd().model_version, 3);
            assert_eq!(o.cmd().data, m.novice.act(&state(9, k)));
        } else {
            exp += 1;
            assert_eq!(o.source(), Some(Source::Expert), "step {k}");
            assert_eq!(o.decision.reason, "ucb_above_tau");
            let q = o.query.as_ref().unwrap();
            assert_eq!(q.observation, state(9, k));
            assert_eq!(q.expert_action, expert_action(&state(9, k)));
            assert_eq!(q.novice_action, m.novice.act(&state(9, k)));
        }
    }
    assert!(nov > 0 && exp > 0, "{nov} novice, {exp} expert");
}

#[test]
fn novice_killed_mid_episode() {
    let m = model(1);
    let mut arb = Arbiter::new(cfg(), bagger(1e9)); // the novice would always act
    arb.set_model(Some(m.clone()));
    let mut log = Log::default();
    let t0 = Instant::now();
    for k in 0..20u32 {
        let now = t0 + Duration::from_millis(100 * k as u64);
        log.add(arb.on_observation(obs(0, k), now));
        if k < 10 {
            log.add(arb.on_novice(novice_cmd(&m, 0, k), now));
        }
        log.add(arb.on_expert(expert_cmd(0, k), now));
        // Before the novice timeout nothing happens for a silent novice...
        if k >= 10 {
            assert!(arb.poll(now + Duration::from_millis(5)).is_none());
            assert_eq!(arb.next_deadline(), Some(now + Duration::from_millis(10)));
        }
        log.add(arb.poll(now + Duration::from_millis(10)));
    }
    let steps: Vec<_> = (0..20).map(|k| (0, k)).collect();
    log.exactly_once(&steps);
    for k in 0..20 {
        let o = log.get(0, k);
        if k < 10 {
            assert_eq!(o.source(), Some(Source::Novice));
        } else {
            assert_eq!(o.source(), Some(Source::Expert));
            assert_eq!(o.decision.reason, "novice_missing");
            assert_eq!(o.cmd().data, expert_action(&state(0, k)));
            assert_eq!(o.latency, Duration::from_millis(10));
        }
    }
}

#[test]
fn expert_silent_and_both_silent_fall_back() {
    let safe = vec![0.25; ACT];
    for fallback in [Fallback::Hold, Fallback::Zero, Fallback::Safe(safe.clone())] {
        let m = model(1);
        let mut c = cfg();
        c.fallback = fallback.clone();
        let mut arb = Arbiter::new(c, bagger(-1.0)); // the novice never acts
        arb.set_model(Some(m.clone()));
        let mut log = Log::default();
        let t0 = Instant::now();
        for k in 0..12u32 {
            let now = t0 + Duration::from_millis(100 * k as u64);
            log.add(arb.on_observation(obs(0, k), now));
            if k < 4 {
                log.add(arb.on_expert(expert_cmd(0, k), now)); // then the expert dies
            }
            if k < 8 {
                log.add(arb.on_novice(novice_cmd(&m, 0, k), now)); // then the novice too
            }
            assert!(arb.poll(now + Duration::from_millis(49)).is_none() || k < 4);
            log.add(arb.poll(now + Duration::from_millis(50)));
        }
        let steps: Vec<_> = (0..12).map(|k| (0, k)).collect();
        log.exactly_once(&steps);
        let last_expert = expert_action(&state(0, 3));
        for k in 4..12 {
            let o = log.get(0, k);
            assert_eq!(o.source(), Some(Source::Fallback), "{k}");
            assert_eq!(o.decision.reason, "expert_missing");
            assert!(o.query.is_none());
            match &fallback {
                Fallback::Hold => assert_eq!(o.cmd().data, last_expert),
                Fallback::Zero => assert_eq!(o.cmd().data, vec![0.0; ACT]),
                Fallback::Safe(c) => assert_eq!(&o.cmd().data, c),
            }
        }
        assert_eq!(arb.counters().fallback, 8);
    }
}

#[test]
fn no_model_and_no_expert_is_fallback_not_silence() {
    let mut arb = Arbiter::new(cfg(), bagger(0.15));
    let mut log = Log::default();
    let t0 = Instant::now();
    log.add(arb.on_observation(obs(0, 0), t0));
    assert_eq!(arb.next_deadline(), Some(t0 + Duration::from_millis(50)));
    log.add(arb.poll(t0 + Duration::from_millis(50)));
    log.exactly_once(&[(0, 0)]);
    assert_eq!(log.get(0, 0).source(), Some(Source::Fallback));
    assert_eq!(log.get(0, 0).cmd().data, vec![0.0; ACT]); // hold at an episode's start: zero
}

#[test]
fn malformed_novice_commands_never_reach_the_robot() {
    let m = model(2);
    let bad: Vec<(Vec<f64>, u64, &str)> = vec![
        (vec![f64::NAN, 0.0], 2, "novice_nonfinite"),
        (vec![0.0, f64::INFINITY], 2, "novice_nonfinite"),
        (vec![0.0], 2, "novice_wrong_length"),
        (vec![0.0; 3], 2, "novice_wrong_length"),
        (vec![0.0, 1.5], 2, "novice_out_of_bounds"),
        (vec![-1.0001, 0.0], 2, "novice_out_of_bounds"),
        (vec![0.1; 1 << 20], 2, "novice_wrong_length"), // a huge message
        (vec![0.1, 0.1], 1, "novice_version_mismatch"),
    ];
    let mut arb = Arbiter::new(cfg(), bagger(1e9));
    arb.set_model(Some(m));
    let mut log = Log::default();
    let t0 = Instant::now();
    for (k, (data, version, _)) in bad.iter().enumerate() {
        let k = k as u32;
        log.add(arb.on_observation(obs(0, k), t0));
        // The rejected command resolves the novice at once: no waiting for the timeout.
        log.add(arb.on_novice(cmd(0, k, *version, data.clone()), t0));
        log.add(arb.on_expert(expert_cmd(0, k), t0));
    }
    let steps: Vec<_> = (0..bad.len() as u32).map(|k| (0, k)).collect();
    log.exactly_once(&steps);
    for (k, (_, _, reason)) in bad.iter().enumerate() {
        let o = log.get(0, k as u32);
        assert_eq!(o.source(), Some(Source::Expert));
        assert_eq!(&o.decision.reason, reason);
        assert_eq!(o.latency, Duration::ZERO);
        assert!(o.query.is_some(), "the expert labelled the state");
        assert!(o.query.as_ref().unwrap().novice_action.is_empty());
    }
    assert_eq!(arb.counters().rejected["novice_nonfinite"], 2);
    assert_eq!(arb.counters().rejected["novice_wrong_length"], 3);
}

#[test]
fn malformed_expert_commands_fall_back() {
    let mut arb = Arbiter::new(cfg(), bagger(0.15));
    let mut log = Log::default();
    let t0 = Instant::now();
    let bad = [
        vec![f64::NAN, 0.0],
        vec![0.0],
        vec![2.0, 0.0],
        vec![0.0; 100_000],
    ];
    for (k, data) in bad.iter().enumerate() {
        let k = k as u32;
        log.add(arb.on_observation(obs(1, k), t0));
        log.add(arb.on_expert(cmd(1, k, 0, data.clone()), t0));
    }
    let steps: Vec<_> = (0..bad.len() as u32).map(|k| (1, k)).collect();
    log.exactly_once(&steps);
    let reasons: Vec<_> = (0..4)
        .map(|k| log.get(1, k).decision.reason.clone())
        .collect();
    assert_eq!(
        reasons,
        [
            "expert_nonfinite",
            "expert_wrong_length",
            "expert_out_of_bounds",
            "expert_wrong_length"
        ]
    );
    for k in 0..4 {
        assert_eq!(log.get(1, k).source(), Some(Source::Fallback));
        assert!(log.get(1, k).query.is_none());
    }
}

#[test]
fn invalid_observations_get_the_expert_or_the_fallback() {
    let m = model(1);
    let mut arb = Arbiter::new(cfg(), bagger(1e9));
    arb.set_model(Some(m.clone()));
    let mut log = Log::default();
    let t0 = Instant::now();
    let mut o0 = obs(0, 0);
    o0.data[2] = f64::NAN;
    let mut o1 = obs(0, 1);
    o1.data.push(0.0);
    let mut o2 = obs(0, 2);
    o2.data = vec![0.0; 1 << 18];
    for (k, o) in [o0, o1, o2].into_iter().enumerate() {
        let k = k as u32;
        log.add(arb.on_observation(o, t0));
        log.add(arb.on_novice(cmd(0, k, 1, vec![0.1, 0.1]), t0));
        if k < 2 {
            log.add(arb.on_expert(expert_cmd(0, k), t0));
        }
        log.add(arb.poll(t0 + Duration::from_secs(1)));
    }
    log.exactly_once(&[(0, 0), (0, 1), (0, 2)]);
    assert_eq!(log.get(0, 0).source(), Some(Source::Expert));
    assert_eq!(log.get(0, 0).decision.reason, "observation_nonfinite");
    assert!(
        log.get(0, 0).query.is_none(),
        "a broken state is never a training sample"
    );
    assert_eq!(log.get(0, 1).decision.reason, "observation_wrong_length");
    assert_eq!(log.get(0, 2).source(), Some(Source::Fallback));
}

#[test]
fn duplicate_and_out_of_order_steps() {
    let mut arb = Arbiter::new(cfg(), bagger(0.15));
    let mut log = Log::default();
    let t0 = Instant::now();
    // Steps 0..5 in order, each observation sent twice, with repeats of old steps in between.
    for k in 0..5u32 {
        log.add(arb.on_observation(obs(0, k), t0));
        log.add(arb.on_observation(obs(0, k), t0)); // duplicate while open
        log.add(arb.on_expert(expert_cmd(0, k), t0));
        log.add(arb.on_expert(expert_cmd(0, k), t0)); // duplicate command: stale now
        log.add(arb.on_observation(obs(0, k), t0)); // duplicate after decided
        if k > 1 {
            log.add(arb.on_observation(obs(0, k - 2), t0)); // out of order
        }
    }
    // Step 7 arrives before 6 (6 is lost): 6's later arrival is out of order.
    log.add(arb.on_expert(expert_cmd(0, 7), t0)); // a command before its observation
    log.add(arb.on_observation(obs(0, 7), t0)); // decided at once from the buffered command
    log.add(arb.on_observation(obs(0, 6), t0));
    log.add(arb.on_expert(expert_cmd(0, 6), t0));
    log.add(arb.poll(t0 + Duration::from_secs(1)));
    let steps: Vec<_> = (0..5).map(|k| (0, k)).chain([(0, 7)]).collect();
    log.exactly_once(&steps);
    assert_eq!(log.get(0, 7).source(), Some(Source::Expert));
    let c = arb.counters();
    assert_eq!(c.duplicate_observations, 10);
    assert_eq!(c.out_of_order_observations, 4);
    assert!(c.stale_commands >= 5);
}

#[test]
fn a_new_observation_closes_an_open_step() {
    let m = model(1);
    let mut arb = Arbiter::new(cfg(), bagger(-1.0));
    arb.set_model(Some(m));
    let mut log = Log::default();
    let t0 = Instant::now();
    // Real time: the next observation comes before the timeouts; nothing else arrives.
    for k in 0..10u32 {
        log.add(arb.on_observation(obs(0, k), t0 + Duration::from_millis(k as u64)));
    }
    log.add(arb.flush(t0 + Duration::from_millis(10)));
    let steps: Vec<_> = (0..10).map(|k| (0, k)).collect();
    log.exactly_once(&steps);
    assert!(steps
        .iter()
        .all(|s| log.get(s.0, s.1).source() == Some(Source::Fallback)));
}

#[test]
fn model_swap_is_per_step_and_versions_must_match() {
    let m1 = model(1);
    let m2 = model(2);
    let mut arb = Arbiter::new(cfg(), bagger(1e9));
    arb.set_model(Some(m1.clone()));
    let mut log = Log::default();
    let t0 = Instant::now();
    log.add(arb.on_observation(obs(0, 0), t0));
    // The swap happens while step 0 waits: step 0 stays gated by version 1.
    arb.set_model(Some(m2.clone()));
    log.add(arb.on_novice(novice_cmd(&m1, 0, 0), t0));
    log.add(arb.on_expert(expert_cmd(0, 0), t0));
    // Step 1: version 2 gates; a version-1 command is refused.
    log.add(arb.on_observation(obs(0, 1), t0));
    log.add(arb.on_novice(novice_cmd(&m1, 0, 1), t0));
    log.add(arb.on_expert(expert_cmd(0, 1), t0));
    log.add(arb.on_observation(obs(0, 2), t0));
    log.add(arb.on_novice(novice_cmd(&m2, 0, 2), t0));
    log.exactly_once(&[(0, 0), (0, 1), (0, 2)]);
    let o0 = log.get(0, 0);
    assert_eq!(
        (o0.source(), o0.decision.model_version),
        (Some(Source::Novice), 1)
    );
    assert_eq!(log.get(0, 1).decision.reason, "novice_version_mismatch");
    assert_eq!(log.get(0, 1).source(), Some(Source::Expert));
    let o2 = log.get(0, 2);
    assert_eq!(
        (o2.source(), o2.cmd().model_version),
        (Some(Source::Novice), 2)
    );
}

#[test]
fn high_ucb_does_not_wait_for_the_novice() {
    let m = model(1);
    let mut arb = Arbiter::new(cfg(), bagger(-1.0)); // UCB is never <= -1
    arb.set_model(Some(m));
    let t0 = Instant::now();
    assert!(arb.on_observation(obs(0, 0), t0).is_empty());
    let o = arb
        .on_expert(expert_cmd(0, 0), t0)
        .expect("decided without the novice");
    assert_eq!(o.decision.reason, "ucb_above_tau");
    assert_eq!(o.latency, Duration::ZERO);
}

#[test]
fn episodes_restart_and_stats() {
    let mut arb = Arbiter::new(cfg(), Box::new(ExpertOnly { label: true }));
    let mut log = Log::default();
    let t0 = Instant::now();
    run_steps(&mut arb, 3, 5, t0, &mut log);
    let (o, stats) = arb.end_episode(3, t0);
    assert!(o.is_empty());
    assert_eq!(
        stats,
        EpisodeStats {
            steps: 5,
            novice: 0,
            expert: 5,
            fallback: 0,
            queries: 5,
            idle: 0
        }
    );
    assert_eq!(stats.expert_share(), 1.0);
    // A simulator restarted at episode 0 is served again after its START; before it, its
    // observation is refused (with a Decision saying so).
    let refused = arb.on_observation(obs(0, 0), t0);
    assert_eq!(refused.len(), 1);
    assert!(refused[0].command.is_none());
    assert_eq!(refused[0].decision.reason, "obs_rejected_stale_episode");
    assert_eq!(arb.counters().out_of_order_observations, 1);
    arb.start_episode(0);
    log.add(arb.on_observation(obs(0, 0), t0));
    log.add(arb.on_expert(expert_cmd(0, 0), t0));
    assert_eq!(log.by_step.len(), 6);
}

#[test]
fn gates_from_config_all_keep_the_invariant() {
    let m = model(1);
    for kind in [
        GateKind::Bagger,
        GateKind::Dagger,
        GateKind::SafeDagger,
        GateKind::ExpertOnly,
        GateKind::NoviceOnly,
    ] {
        let gate = build_gate(&GateConfig {
            gate: kind,
            ..GateConfig::default()
        })
        .unwrap();
        let mut arb = Arbiter::new(cfg(), gate);
        arb.set_model(Some(m.clone()));
        let mut log = Log::default();
        let t0 = Instant::now();
        // Every third novice command is garbage, every fifth expert command is missing.
        for k in 0..30u32 {
            let now = t0 + Duration::from_millis(100 * k as u64);
            log.add(arb.on_observation(obs(0, k), now));
            let n = if k % 3 == 0 {
                cmd(0, k, 1, vec![f64::NAN; ACT])
            } else {
                novice_cmd(&m, 0, k)
            };
            log.add(arb.on_novice(n, now));
            if k % 5 != 0 {
                log.add(arb.on_expert(expert_cmd(0, k), now));
            }
            log.add(arb.poll(now + Duration::from_millis(60)));
        }
        let steps: Vec<_> = (0..30).map(|k| (0, k)).collect();
        log.exactly_once(&steps);
        for k in (0..30).step_by(3) {
            assert_ne!(
                log.get(0, k).source(),
                Some(Source::Novice),
                "{kind:?} step {k}"
            );
        }
    }
}

/// Every observation gets exactly one Decision: a command for each accepted step, a REFUSED
/// Decision (no command) for each refused one.
fn decisions_per_observation(log: &Log) -> usize {
    log.by_step.values().map(Vec::len).sum::<usize>() + log.refused.len()
}

#[test]
fn a_glitched_step_number_is_refused_and_changes_nothing() {
    // The user's fault: one Observation{episode 2, step u32::MAX} in the middle of episode 2
    // made the arbiter drop every later observation of the episode.
    let mut arb = Arbiter::new(cfg(), bagger(0.15));
    let mut log = Log::default();
    let t0 = Instant::now();
    arb.start_episode(2);
    let mut observations = 0;
    for k in 0..12u32 {
        let now = t0 + Duration::from_millis(10 * k as u64);
        log.add(arb.on_observation(obs(2, k), now));
        log.add(arb.on_expert(expert_cmd(2, k), now));
        observations += 1;
        if k == 4 {
            for glitch in [(2, u32::MAX), (2, 4 + 1001), (7, 3), (3, 0), (1, 9), (2, 4)] {
                log.add(arb.on_observation(obs(glitch.0, glitch.1), now));
                observations += 1;
            }
        }
    }
    let steps: Vec<_> = (0..12).map(|k| (2, k)).collect();
    log.exactly_once(&steps);
    assert_eq!(decisions_per_observation(&log), observations);
    let reasons: Vec<_> = log
        .refused
        .iter()
        .map(|o| o.decision.reason.as_str())
        .collect();
    assert_eq!(
        reasons,
        [
            "obs_rejected_out_of_window",
            "obs_rejected_out_of_window",
            "obs_rejected_unknown_episode",
            // The next episode while this one is running (no END, no START): a glitch.
            "obs_rejected_unknown_episode",
            "obs_rejected_stale_episode",
            "obs_rejected_duplicate",
        ]
    );
    for o in &log.refused {
        assert_eq!(o.source(), Some(Source::Refused));
    }
    assert_eq!(arb.counters().refused_observations, 6);
    assert_eq!(arb.counters().steps, 12);
    for k in 0..12 {
        assert_eq!(log.get(2, k).source(), Some(Source::Expert), "{k}");
    }
}

#[test]
fn the_next_episode_is_accepted_before_its_start_once_this_one_ended() {
    // START and the first observation travel on different topics: the observation may come
    // first. After END (or without any episode events) the next episode's first steps pass.
    let mut arb = Arbiter::new(cfg(), Box::new(ExpertOnly { label: true }));
    let mut log = Log::default();
    let t0 = Instant::now();
    arb.start_episode(0);
    run_steps(&mut arb, 0, 3, t0, &mut log);
    arb.end_episode(0, t0);
    run_steps(&mut arb, 1, 3, t0, &mut log);
    arb.start_episode(1); // late: changes nothing
    run_steps_from(&mut arb, 1, 3, 5, t0, &mut log);
    // A robot that sends no episode events at all.
    let mut plain = Arbiter::new(cfg(), Box::new(ExpertOnly { label: true }));
    let mut log2 = Log::default();
    run_steps(&mut plain, 0, 3, t0, &mut log2);
    run_steps(&mut plain, 1, 3, t0, &mut log2);
    assert!(log.refused.is_empty() && log2.refused.is_empty());
    assert_eq!(log.by_step.len(), 8);
    assert_eq!(log2.by_step.len(), 6);
}

#[test]
fn a_first_observation_far_into_an_episode_is_refused() {
    let mut arb = Arbiter::new(cfg(), Box::new(ExpertOnly { label: true }));
    let t0 = Instant::now();
    let o = arb.on_observation(obs(0, 4_000_000_000), t0);
    assert_eq!(o[0].decision.reason, "obs_rejected_out_of_window");
    // ... and the real start is served.
    let mut log = Log::default();
    run_steps(&mut arb, 0, 3, t0, &mut log);
    assert_eq!(log.by_step.len(), 3);
}

#[test]
fn gaps_in_step_numbers_are_counted() {
    let mut arb = Arbiter::new(cfg(), Box::new(ExpertOnly { label: true }));
    let mut log = Log::default();
    let t0 = Instant::now();
    for k in [0u32, 1, 4, 5, 9] {
        log.add(arb.on_observation(obs(0, k), t0));
        log.add(arb.on_expert(expert_cmd(0, k), t0));
    }
    assert_eq!(arb.counters().skipped_steps, 5);
    assert!(log.refused.is_empty());
}

#[test]
fn in_real_time_the_fallback_goes_out_at_the_step_deadline() {
    // The expert is dead: lockstep waits expert_timeout (500 ms here); real time decides at
    // the step deadline (15 ms), never later, with the safe command.
    for (deadline, due) in [(None, 500), (Some(15), 15)] {
        let mut c = cfg();
        c.expert_timeout = Duration::from_millis(500);
        c.novice_timeout = Duration::from_millis(20);
        c.step_deadline = deadline.map(Duration::from_millis);
        c.fallback = Fallback::Zero;
        let m = model(1);
        let mut arb = Arbiter::new(c, bagger(-1.0));
        arb.set_model(Some(m.clone()));
        let t0 = Instant::now();
        assert!(arb.on_observation(obs(0, 0), t0).is_empty());
        assert_eq!(
            arb.next_deadline().map(|d| d - t0),
            Some(Duration::from_millis(due))
        );
        assert!(arb.poll(t0 + Duration::from_millis(due - 1)).is_none());
        let o = arb
            .poll(t0 + Duration::from_millis(due))
            .expect("decided at the deadline");
        assert_eq!(o.source(), Some(Source::Fallback));
        assert_eq!(o.cmd().data, vec![0.0; ACT]);
        assert_eq!(o.latency, Duration::from_millis(due));
    }
}
