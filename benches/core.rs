//! Benchmarks of the learning core at the paper's Reacher sizes (criterion), on the synthetic
//! Reacher-like task of `benches/peers/reacher_task.rs` (the NumPy peer reads the same samples
//! from the CSV that `benches/core_gp.rs` writes).
//!
//! - `decision/bagger_reacher`: one BAgger decision, 11-d observation, psi 2x16, M = 32.
//! - `novice/act`: one novice action (2x16 policy, clipped).
//! - `retrain/{1000,5000,25000}`: one retrain (novice 2x16 + psi 2x16), 20 epochs each, no
//!   early stopping, batch 64 (the NumPy peer runs the same epochs).
//!
//! The GP benchmarks (seconds per fit, with held-out coverage) are in `benches/core_gp.rs`.

#[path = "peers/reacher_task.rs"]
mod reacher_task;

use std::hint::black_box;

use bagger::core::gate::{BaggerGate, Gate, StepInput};
use bagger::core::learner::{Learner, LearnerConfig};
use bagger::core::nn::TrainConfig;
use bagger::core::policy::PolicyConfig;
use bagger::core::predictor::{McDropoutConfig, PredictorConfig};
use bagger::core::Dataset;
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};

fn reacher_data(n: usize) -> Dataset {
    let (x, a, _) = reacher_task::generate(n, 5);
    let mut d = Dataset::new(reacher_task::OBS, reacher_task::ACT);
    for j in 0..n {
        d.push(x.column(j).as_slice(), a.column(j).as_slice())
            .unwrap();
    }
    d
}

fn fixed_epochs(epochs: usize) -> TrainConfig {
    TrainConfig {
        epochs,
        batch_size: 64,
        patience: 0,
        val_fraction: 0.0,
        min_steps: 0,
        ..TrainConfig::default()
    }
}

fn learner(epochs: usize) -> Learner {
    let mc = McDropoutConfig {
        train: TrainConfig {
            l2: 0.01,
            ..fixed_epochs(epochs)
        },
        ..McDropoutConfig::default()
    };
    Learner::new(LearnerConfig {
        novice: PolicyConfig {
            hidden: vec![16, 16],
            train: fixed_epochs(epochs),
        },
        predictor: Some(PredictorConfig::McDropout(mc)),
        ..LearnerConfig::default()
    })
}

fn bench_decision(c: &mut Criterion) {
    let d = reacher_data(1000);
    let (model, _) = learner(20).train(&d, 1, 1).unwrap();
    let gate = BaggerGate {
        tau: 0.15,
        k: 2.0,
        seed: 3,
    };
    let s: Vec<f64> = d.state(5).to_vec();
    let nov = model.novice.act(&s);
    let mut step = 0u32;
    c.bench_function("decision/bagger_reacher", |b| {
        b.iter(|| {
            step = step.wrapping_add(1);
            let inp = StepInput {
                episode: 1,
                step,
                state: black_box(&s),
                novice: Some(&nov),
                expert_available: true,
            };
            black_box(gate.decide(Some(&model), &inp))
        })
    });
    c.bench_function("novice/act", |b| {
        b.iter(|| black_box(model.novice.act(black_box(&s))))
    });
}

fn bench_retrain(c: &mut Criterion) {
    let mut g = c.benchmark_group("retrain");
    g.sample_size(10);
    for n in [1000usize, 5000, 25000] {
        let d = reacher_data(n);
        let l = learner(20);
        g.bench_with_input(BenchmarkId::from_parameter(n), &d, |b, d| {
            b.iter(|| black_box(l.train(d, 1, 1).unwrap()))
        });
    }
    g.finish();
}

criterion_group!(benches, bench_decision, bench_retrain);
criterion_main!(benches);
