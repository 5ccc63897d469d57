//! Benchmarks of the learning core at the paper's sizes.
//!
//! - `decision/bagger_reacher`: one BAgger decision, 11-d observation, psi 2x16, M = 32.
//! - `retrain/{1000,5000,25000}`: one retrain (novice 2x16 + psi 2x16), 20 epochs each, no
//!   early stopping, batch 64 (the peers in benches/peers/ run the same epochs).
//! - `gp/*`: exact GP fit (hyperparameter search) and predict, the exact posterior at fixed
//!   hyperparameters, and the sparse GP (512 inducing points) fit and predict.
//!   The exact GP at 25k is not run: its 25k x 25k covariance alone is 5 GB and each
//!   likelihood evaluation O(n^3).

use std::hint::black_box;

use bagger::core::gate::{BaggerGate, Gate, StepInput};
use bagger::core::learner::{Learner, LearnerConfig};
use bagger::core::nn::TrainConfig;
use bagger::core::policy::PolicyConfig;
use bagger::core::predictor::{
    ErrorPredictor, ExactGp, GpConfig, McDropoutConfig, PredictorConfig, RbfHyper, SparseGp,
};
use bagger::core::{rng, Dataset};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use nalgebra::DMatrix;

const OBS: usize = 11;

fn reacher_data(n: usize, seed: u64) -> Dataset {
    let mut r = rng::rng_from_key(seed);
    let mut d = Dataset::new(OBS, 2);
    for _ in 0..n {
        let s: Vec<f64> = (0..OBS).map(|_| rng::normal(&mut r)).collect();
        let a = [(s[0] + 0.5 * s[1] * s[2]).tanh(), (s[3] - s[4]).sin() * 0.8];
        d.push(&s, &a).unwrap();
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
    let d = reacher_data(1000, 1);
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
}

fn bench_retrain(c: &mut Criterion) {
    let mut g = c.benchmark_group("retrain");
    g.sample_size(10);
    for n in [1000usize, 5000, 25000] {
        let d = reacher_data(n, 2);
        let l = learner(20);
        g.bench_with_input(BenchmarkId::from_parameter(n), &d, |b, d| {
            b.iter(|| black_box(l.train(d, 1, 1).unwrap()))
        });
    }
    g.finish();
}

fn gp_data(n: usize, seed: u64) -> (DMatrix<f64>, Vec<f64>) {
    let d = reacher_data(n, seed);
    let x = d.states_matrix();
    let mut r = rng::rng_from_key(seed + 1);
    let y = (0..n)
        .map(|j| {
            let c = x.column(j);
            0.3 + 0.2 * (2.0 * c[0]).sin() + 0.1 * c[1] * c[2] + 0.05 * rng::normal(&mut r)
        })
        .collect();
    (x, y)
}

fn bench_gp(c: &mut Criterion) {
    let mut g = c.benchmark_group("gp");
    g.sample_size(10);
    let cfg = GpConfig {
        restarts: 0,
        ..GpConfig::default()
    };
    let (xq, _) = gp_data(200, 99);
    let (x1, y1) = gp_data(1000, 5);
    g.bench_function("exact_fit/1000", |b| {
        b.iter(|| black_box(ExactGp::fit(&cfg, &x1, &y1, 0).unwrap()))
    });
    let hyper = RbfHyper {
        length_scales: vec![2.0; OBS],
        amplitude: 1.0,
        noise: 0.1,
    };
    for n in [1000usize, 5000] {
        let (x, y) = gp_data(n, 5);
        g.bench_function(format!("exact_posterior_fixed_hyper/{n}"), |b| {
            b.iter(|| black_box(ExactGp::fit_fixed(&cfg, &x, &y, hyper.clone()).unwrap()))
        });
        let gp = ExactGp::fit_fixed(&cfg, &x, &y, hyper.clone()).unwrap();
        g.bench_function(format!("exact_predict_200/{n}"), |b| {
            b.iter(|| black_box(gp.predict_batch(&xq, 0)))
        });
    }
    for n in [1000usize, 5000, 25000] {
        let (x, y) = gp_data(n, 5);
        g.bench_function(format!("sparse_fit/{n}"), |b| {
            b.iter(|| black_box(SparseGp::fit(&cfg, &x, &y, 0).unwrap()))
        });
        let gp = SparseGp::fit(&cfg, &x, &y, 0).unwrap();
        g.bench_function(format!("sparse_predict_200/{n}"), |b| {
            b.iter(|| black_box(gp.predict_batch(&xq, 0)))
        });
    }
    g.finish();
}

criterion_group!(benches, bench_decision, bench_retrain, bench_gp);
criterion_main!(benches);
