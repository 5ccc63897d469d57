//! The replay engine: determinism, who acts, fallbacks, the summary's counts, and the check
//! against recorded decisions.

mod replay_support;

use bagger::core::dataset::Dataset;
use bagger::core::gate::{build_gate, GateConfig, GateKind};
use bagger::core::learner::{Learner, LearnerConfig};
use bagger::core::model::Model;
use bagger::msgs::Source;
use bagger::replay::bag::{read_roles_bytes, BagOptions};
use bagger::replay::engine::{decision_msg, replay, same_decision, summarize, NoviceSource};
use bagger::replay::steps::{assemble_steps, Step};
use bagger::replay::sweep;
use replay_support::*;

fn model_and_steps() -> (Model, Vec<Step>) {
    let bytes = bagger_bag(4, 60, Some(8192));
    let o = BagOptions::default();
    let steps = assemble_steps(&read_roles_bytes("e.mcap", &bytes, &o).unwrap(), 0, &o);
    let mut data = Dataset::new(11, 2);
    for s in steps.iter().filter(|s| s.episode < 2) {
        data.push(&s.state, s.expert.as_deref().unwrap()).unwrap();
    }
    let (m, _) = Learner::new(LearnerConfig::default())
        .train(&data, 3, 1)
        .unwrap();
    (m, steps)
}

#[test]
fn deterministic_per_seed_and_counted() {
    let (model, mut steps) = model_and_steps();
    // No expert at some steps, no novice at others.
    for (i, s) in steps.iter_mut().enumerate() {
        if i % 17 == 5 {
            s.expert = None;
        }
        if i % 13 == 2 {
            s.novice = None;
        }
    }
    let tau = 0.3;
    let gate = build_gate(&GateConfig {
        tau,
        seed: 4,
        ..GateConfig::default()
    })
    .unwrap();
    let a = replay(
        gate.as_ref(),
        Some(&model),
        &steps,
        NoviceSource::Bag,
        true,
        &mut |_| {},
    );
    let b = replay(
        gate.as_ref(),
        Some(&model),
        &steps,
        NoviceSource::Bag,
        true,
        &mut |_| {},
    );
    assert!(a
        .iter()
        .zip(&b)
        .all(|(x, y)| x.decision.same_bits(&y.decision)));
    let other = build_gate(&GateConfig {
        tau,
        seed: 5,
        ..GateConfig::default()
    })
    .unwrap();
    let c = replay(
        other.as_ref(),
        Some(&model),
        &steps,
        NoviceSource::Bag,
        true,
        &mut |_| {},
    );
    assert!(
        a.iter()
            .zip(&c)
            .any(|(x, y)| x.decision.mu != y.decision.mu),
        "seed changes the dropout masks"
    );

    let mut progress = Vec::new();
    let _ = replay(
        gate.as_ref(),
        Some(&model),
        &steps,
        NoviceSource::Bag,
        true,
        &mut |n| progress.push(n),
    );
    assert_eq!(progress.last(), Some(&(steps.len() as u64)));

    for (s, r) in steps.iter().zip(&a) {
        if s.novice.is_none() {
            assert_ne!(r.source, Source::Novice);
        }
        if r.source == Source::Fallback {
            assert!(s.expert.is_none());
            assert_eq!(r.reason, "expert_missing");
            assert!(!r.query);
        }
        if r.source == Source::Novice {
            assert!(r.decision.ucb <= tau);
        }
        assert_eq!(r.error.is_some(), s.expert.is_some() && s.novice.is_some());
    }
    let sum = summarize(gate.as_ref(), tau, 4, &steps, &a, &[]);
    assert_eq!(sum.steps, steps.len());
    assert_eq!(sum.novice + sum.expert + sum.fallback, steps.len());
    assert!(
        sum.fallback > 0 && sum.novice > 0 && sum.expert > 0,
        "{sum:?}"
    );
    assert_eq!(sum.queries, a.iter().filter(|r| r.query).count());
    assert!(!sum.miss_rate_complete);
    // The sweep's rule at the gate's own tau and k gives the same misses.
    let evals: Vec<_> = a.iter().map(|r| r.eval()).collect();
    let row = sweep::row(&evals, tau, 2.0);
    assert_eq!(row.misses, sum.misses);
    assert_eq!(row.labelled, sum.labelled);
}

#[test]
fn model_novice_source_uses_the_policy() {
    let (model, steps) = model_and_steps();
    let gate = build_gate(&GateConfig {
        tau: 10.0,
        ..GateConfig::default()
    })
    .unwrap();
    let r = replay(
        gate.as_ref(),
        Some(&model),
        &steps,
        NoviceSource::Model,
        true,
        &mut |_| {},
    );
    for (s, x) in steps.iter().zip(&r).take(20) {
        assert_eq!(x.source, Source::Novice);
        let a = model.novice.act(&s.state);
        let e = s.expert.as_deref().unwrap();
        let want = ((a[0] - e[0]).powi(2) + (a[1] - e[1]).powi(2)).sqrt();
        assert_eq!(x.error, Some(want));
    }
    // Auto uses the policy only when the bags have no novice topic.
    let bag = replay(
        gate.as_ref(),
        Some(&model),
        &steps,
        NoviceSource::Auto,
        true,
        &mut |_| {},
    );
    assert_ne!(bag[0].error, r[0].error);
    let auto = replay(
        gate.as_ref(),
        Some(&model),
        &steps,
        NoviceSource::Auto,
        false,
        &mut |_| {},
    );
    assert_eq!(auto[0].error, r[0].error);
}

#[test]
fn recorded_decisions_are_compared_bit_for_bit() {
    let (model, steps) = model_and_steps();
    let gate = build_gate(&GateConfig {
        tau: 0.2,
        seed: 9,
        ..GateConfig::default()
    })
    .unwrap();
    let r = replay(
        gate.as_ref(),
        Some(&model),
        &steps,
        NoviceSource::Bag,
        true,
        &mut |_| {},
    );
    let mut recorded: Vec<_> = steps
        .iter()
        .zip(&r)
        .map(|(s, x)| decision_msg(s, x, model.version))
        .collect();
    let sum = summarize(gate.as_ref(), 0.2, 9, &steps, &r, &recorded);
    assert_eq!(
        (sum.recorded_compared, sum.recorded_identical),
        (steps.len(), steps.len())
    );
    assert!(sum.first_difference.is_none());
    // One ulp off in sigma is a difference.
    recorded[7].sigma = f64::from_bits(recorded[7].sigma.to_bits() + 1);
    assert!(!same_decision(
        &recorded[7],
        &decision_msg(&steps[7], &r[7], model.version)
    ));
    let sum = summarize(gate.as_ref(), 0.2, 9, &steps, &r, &recorded);
    assert_eq!(sum.recorded_identical, steps.len() - 1);
    let d = sum.first_difference.unwrap();
    assert!(
        d.starts_with(&format!(
            "episode {} step {}",
            steps[7].episode, steps[7].step
        )),
        "{d}"
    );
}

#[test]
fn other_gates_run_too() {
    let (model, steps) = model_and_steps();
    for kind in [GateKind::Dagger, GateKind::ExpertOnly, GateKind::NoviceOnly] {
        let gate = build_gate(&GateConfig {
            gate: kind,
            ..GateConfig::default()
        })
        .unwrap();
        let r = replay(
            gate.as_ref(),
            Some(&model),
            &steps,
            NoviceSource::Bag,
            true,
            &mut |_| {},
        );
        assert_eq!(r.len(), steps.len());
        let s = summarize(gate.as_ref(), 0.15, 0, &steps, &r, &[]);
        match kind {
            GateKind::ExpertOnly => assert_eq!(s.expert, steps.len()),
            GateKind::NoviceOnly => assert_eq!(s.novice, steps.len()),
            _ => assert!(s.expert > 0),
        }
    }
}
