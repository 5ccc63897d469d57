//! The Rust side of `benches/run_core_peers.sh`, measured the way the Python peers measure:
//! - the p50 of one BAgger decision (11-d observation, psi 2x16, M = 32), timed call by call
//!   (as the NumPy peer times its decision), and of one novice action;
//! - GP fit + predict timings with held-out UCB coverage, one shot per size (a fit takes
//!   seconds, so criterion's repeated sampling is not used): exact, sparse (the library's
//!   defaults) and `sparse_loop` (the arbiter's in-loop settings, the `gp_*` parameters).
//!
//! Also writes the benchmark data (`train.csv`, `test.csv`) that the Python peers read, so both
//! sides fit the same samples.
//!
//! Environment: `CORE_PEERS_DIR` (default `target/core-peers`), `GP_THREADS` (threads of
//! the blocked Cholesky and inverse, default 1), `GP_EXACT_SIZES` (default `1000,2000`),
//! `GP_SPARSE_SIZES` (default `1000,5000,25000`), `GP_RESTARTS` (default 1).
//! Prints one JSON object per line.

#[path = "peers/reacher_task.rs"]
mod reacher_task;

use std::time::Instant;

use bagger::core::gate::{BaggerGate, Gate, StepInput};
use bagger::core::learner::{Learner, LearnerConfig};
use bagger::core::nn::TrainConfig;
use bagger::core::policy::PolicyConfig;
use bagger::core::predictor::{
    ErrorEstimate, ErrorPredictor, ExactGp, GpConfig, McDropoutConfig, PredictorConfig, SparseGp,
};
use bagger::core::Dataset;
use nalgebra::DMatrix;

fn p50(mut ns: Vec<u64>) -> f64 {
    ns.sort_unstable();
    ns[ns.len() / 2] as f64 * 1e-9
}

/// Per-call p50 of a BAgger decision and of a novice action, psi and novice trained 20 epochs
/// on 1000 samples of the task.
fn decision(x: &DMatrix<f64>, a: &DMatrix<f64>) {
    let mut d = Dataset::new(reacher_task::OBS, reacher_task::ACT);
    for j in 0..1000 {
        d.push(x.column(j).as_slice(), a.column(j).as_slice())
            .expect("finite data");
    }
    let train = TrainConfig {
        epochs: 20,
        patience: 0,
        ..TrainConfig::default()
    };
    let mc = McDropoutConfig {
        train: TrainConfig {
            l2: 0.01,
            ..train.clone()
        },
        ..McDropoutConfig::default()
    };
    let learner = Learner::new(LearnerConfig {
        novice: PolicyConfig {
            hidden: vec![16, 16],
            train,
        },
        predictor: Some(PredictorConfig::McDropout(mc)),
        ..LearnerConfig::default()
    });
    let (model, _) = learner.train(&d, 1, 1).expect("training");
    let gate = BaggerGate {
        tau: 0.15,
        k: 2.0,
        seed: 3,
    };
    let s: Vec<f64> = d.state(5).to_vec();
    let nov = model.novice.act(&s);
    let calls = 20_000u32;
    let mut ns = Vec::with_capacity(calls as usize);
    for step in 0..calls + 2000 {
        let inp = StepInput {
            episode: 1,
            step,
            state: std::hint::black_box(&s),
            novice: Some(&nov),
            expert_available: true,
        };
        let t0 = Instant::now();
        std::hint::black_box(gate.decide(Some(&model), &inp));
        let dt = t0.elapsed().as_nanos() as u64;
        if step >= 2000 {
            ns.push(dt);
        }
    }
    println!(
        "{{\"bench\": \"decision\", \"impl\": \"bagger\", \"seconds\": {:e}}}",
        p50(ns)
    );
    let mut ns = Vec::with_capacity(calls as usize);
    for _ in 0..calls {
        let t0 = Instant::now();
        std::hint::black_box(model.novice.act(std::hint::black_box(&s)));
        ns.push(t0.elapsed().as_nanos() as u64);
    }
    println!(
        "{{\"bench\": \"novice_act\", \"impl\": \"bagger\", \"seconds\": {:e}}}",
        p50(ns)
    );
}

fn sizes(var: &str, default: &str) -> Vec<usize> {
    std::env::var(var)
        .unwrap_or_else(|_| default.into())
        .split(',')
        .filter_map(|s| s.trim().parse().ok())
        .collect()
}

/// Fraction of held-out targets with `y <= mu + 2 sigma`.
fn coverage(est: &[ErrorEstimate], y: &[f64]) -> f64 {
    let hits = est
        .iter()
        .zip(y)
        .filter(|(e, y)| **y <= e.mu + 2.0 * e.sigma)
        .count();
    hits as f64 / y.len() as f64
}

fn rmse(est: &[ErrorEstimate], y: &[f64]) -> f64 {
    let s: f64 = est.iter().zip(y).map(|(e, y)| (e.mu - y).powi(2)).sum();
    (s / y.len() as f64).sqrt()
}

fn report(kind: &str, n: usize, fit_s: f64, p: &dyn ErrorPredictor, xt: &DMatrix<f64>, yt: &[f64]) {
    let t0 = Instant::now();
    let est = p.predict_batch(xt, 0);
    let pred_s = t0.elapsed().as_secs_f64();
    println!(
        "{{\"bench\": \"gp_{kind}/{n}\", \"impl\": \"bagger\", \"fit_s\": {fit_s:.6}, \"predict_s\": {pred_s:.6}, \"n_test\": {}, \"coverage\": {:.4}, \"rmse\": {:.5}}}",
        yt.len(),
        coverage(&est, yt),
        rmse(&est, yt)
    );
}

fn main() -> std::io::Result<()> {
    let dir = std::path::PathBuf::from(
        std::env::var("CORE_PEERS_DIR").unwrap_or_else(|_| "target/core-peers".into()),
    );
    std::fs::create_dir_all(&dir)?;
    // GP_THREADS: threads of the blocked Cholesky and inverse (default 1, the arbiter's)
    let threads: usize = std::env::var("GP_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1);
    bagger::core::linalg::set_threads(threads);
    eprintln!("GP linalg threads: {threads}");
    let exact = sizes("GP_EXACT_SIZES", "1000,2000");
    let sparse = sizes("GP_SPARSE_SIZES", "1000,5000,25000");
    let restarts: usize = std::env::var("GP_RESTARTS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1);
    let nmax = exact
        .iter()
        .chain(&sparse)
        .copied()
        .max()
        .unwrap_or(1000)
        .max(25_000);
    let (x, a, e) = reacher_task::generate(nmax, 5);
    let (xt, _, et) = reacher_task::generate(1000, 77);
    reacher_task::write_csv(
        &dir.join("train.csv"),
        &x,
        &[
            a.row(0).clone_owned().as_slice(),
            a.row(1).clone_owned().as_slice(),
            &e,
        ],
    )?;
    reacher_task::write_csv(&dir.join("test.csv"), &xt, &[&et])?;
    decision(&x, &a);
    let cfg = GpConfig {
        restarts,
        ..GpConfig::default()
    };
    eprintln!("GP config: {cfg:?}");
    for &n in &exact {
        let xn = x.columns(0, n).clone_owned();
        let t0 = Instant::now();
        let gp = ExactGp::fit(&cfg, &xn, &e[..n], 0).map_err(std::io::Error::other)?;
        report("exact", n, t0.elapsed().as_secs_f64(), &gp, &xt, &et);
    }
    for &n in &sparse {
        let xn = x.columns(0, n).clone_owned();
        let t0 = Instant::now();
        let gp = SparseGp::fit(&cfg, &xn, &e[..n], 0).map_err(std::io::Error::other)?;
        report("sparse", n, t0.elapsed().as_secs_f64(), &gp, &xt, &et);
    }
    // The arbiter's in-loop GP (`gp_*` parameter defaults, config/hopper.yaml): fewer inducing
    // points, hyperparameters on 300 samples, one L-BFGS start of at most 100 iterations.
    let lp = GpConfig::in_loop();
    for &n in &sparse {
        let xn = x.columns(0, n).clone_owned();
        let t0 = Instant::now();
        let gp = SparseGp::fit(&lp, &xn, &e[..n], 0).map_err(std::io::Error::other)?;
        report("sparse_loop", n, t0.elapsed().as_secs_f64(), &gp, &xt, &et);
    }
    Ok(())
}
