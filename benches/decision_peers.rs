//! The Rust side of `benches/decision_peers.sh`: one BAgger decision (psi 11-16-16-1, dropout
//! 0.2, M = 32, `mu + 2 sigma <= tau`) timed call by call, as the Python peers time theirs; the
//! trained psi's weights go to `psi.json` so that NumPy and onnxruntime run the very same
//! network (same weights, same M).
//!
//! Also:
//! - `f32_vs_f64`: the hot path (f32, fused multiply-adds) against the f64 reference forward
//!   pass with the same masks ([`bagger::core::nn::Mlp::forward_masked`]) on held-out states:
//!   the largest difference of mu and sigma, and how many decisions flip with tau at the median
//!   UCB (the worst place for a flip);
//! - `kernels`: the p50 of each instruction-set path this CPU has (all give the same bits);
//! - `scaling` (with `SCALING=1`): decision p50 against psi width (16, 64, 256) and M (8, 32,
//!   128), untrained networks of the Reacher input size.
//!
//! Environment: `DECISION_DIR` (default `target/decision-peers`), `CALLS` (default 20000),
//! `SCALING=1`. Prints one JSON object per line.

#[path = "peers/reacher_task.rs"]
mod reacher_task;

use std::time::Instant;

use bagger::core::gate::{BaggerGate, Gate, StepInput};
use bagger::core::learner::{Learner, LearnerConfig};
use bagger::core::model::Model;
use bagger::core::nn::{Loss, Mlp, MlpSpec, TrainConfig};
use bagger::core::policy::PolicyConfig;
use bagger::core::predictor::{
    ErrorPredictor, McDropout, McDropoutConfig, McKernel, Predictor, PredictorConfig,
};
use bagger::core::{rng, Dataset};
use nalgebra::DMatrix;

fn p50(mut ns: Vec<u64>) -> f64 {
    ns.sort_unstable();
    ns[ns.len() / 2] as f64 * 1e-9
}

fn train(x: &DMatrix<f64>, a: &DMatrix<f64>) -> Model {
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
    learner.train(&d, 1, 1).expect("training").0
}

fn decision_p50(gate: &BaggerGate, model: &Model, s: &[f64], calls: u32) -> f64 {
    let nov = model.novice.act(s);
    let mut ns = Vec::with_capacity(calls as usize);
    for step in 0..calls + 2000 {
        let inp = StepInput {
            episode: 1,
            step,
            state: std::hint::black_box(s),
            novice: Some(&nov),
            expert_available: true,
        };
        let t0 = Instant::now();
        std::hint::black_box(gate.decide(Some(model), &inp));
        let dt = t0.elapsed().as_nanos() as u64;
        if step >= 2000 {
            ns.push(dt);
        }
    }
    p50(ns)
}

fn predict_p50(p: &McDropout, kernel: McKernel, s: &[f64], calls: u32) -> f64 {
    let mut out = vec![0.0; p.samples()];
    let mut ns = Vec::with_capacity(calls as usize);
    for k in 0..calls + 1000 {
        let t0 = Instant::now();
        p.sample_outputs_with(kernel, std::hint::black_box(s), k as u64, &mut out);
        std::hint::black_box(&out);
        let dt = t0.elapsed().as_nanos() as u64;
        if k >= 1000 {
            ns.push(dt);
        }
    }
    p50(ns)
}

fn json_vec(v: &[f64]) -> String {
    let parts: Vec<String> = v.iter().map(|x| format!("{x:e}")).collect();
    format!("[{}]", parts.join(","))
}

/// psi's weights, standardisers, M, dropout and one state with its deterministic output.
fn write_psi(path: &std::path::Path, p: &McDropout, s: &[f64]) -> std::io::Result<()> {
    let net = p.net();
    let mut layers = Vec::new();
    for (w, b) in net.weights().iter().zip(net.biases()) {
        let rows: Vec<String> = (0..w.nrows())
            .map(|o| json_vec(&w.row(o).iter().copied().collect::<Vec<_>>()))
            .collect();
        layers.push(format!(
            "{{\"w\": [{}], \"b\": {}}}",
            rows.join(","),
            json_vec(b.as_slice())
        ));
    }
    let det = net.forward(s);
    let text = format!(
        "{{\"layers\": [{}], \"x_mean\": {}, \"x_scale\": {}, \"y_mean\": {:e}, \"y_scale\": {:e}, \"dropout\": {}, \"samples\": {}, \"sigma_scale\": {:e}, \"k\": 2.0, \"state\": {}, \"deterministic\": {:e}}}\n",
        layers.join(","),
        json_vec(net.x_norm().mean.as_slice()),
        json_vec(net.x_norm().scale.as_slice()),
        net.y_norm().mean[0],
        net.y_norm().scale[0],
        net.spec().dropout,
        p.samples(),
        p.sigma_scale(),
        json_vec(s),
        det[0]
    );
    std::fs::write(path, text)
}

/// f32 hot path vs the f64 reference with the same masks on `n` held-out states.
fn f32_vs_f64(p: &McDropout, xt: &DMatrix<f64>) {
    let m = p.samples();
    let (ym, ys) = (p.net().y_norm().mean[0], p.net().y_norm().scale[0]);
    let mut out = vec![0.0; m];
    let (mut dmu, mut dsig, mut rel_out) = (0.0f64, 0.0f64, 0.0f64);
    let mut ucbs = Vec::new();
    for j in 0..xt.ncols() {
        let s: Vec<f64> = xt.column(j).iter().copied().collect();
        let key = rng::step_key(3, 1, j as u32);
        let xs = DMatrix::from_fn(s.len(), m, |i, _| s[i]);
        let r = p
            .net()
            .forward_masked(&xs, &p.masks(key))
            .expect("masks fit");
        let r: Vec<f64> = r.iter().map(|v| v * ys + ym).collect();
        p.sample_outputs(&s, key, &mut out);
        for (a, b) in out.iter().zip(&r) {
            rel_out = rel_out.max((a - b).abs() / b.abs().max(ys));
        }
        let stats = |v: &[f64]| {
            let mean = v.iter().sum::<f64>() / m as f64;
            let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (m - 1) as f64;
            (mean, p.sigma_scale() * var.sqrt())
        };
        let (mu64, sg64) = stats(&r);
        let e = p.predict(&s, key);
        dmu = dmu.max((e.mu - mu64).abs());
        dsig = dsig.max((e.sigma - sg64).abs());
        ucbs.push((e.mu + 2.0 * e.sigma, mu64 + 2.0 * sg64));
    }
    // tau at the midpoints between neighbouring f64 UCBs at every percentile 1..99
    let mut sorted: Vec<f64> = ucbs.iter().map(|u| u.1).collect();
    sorted.sort_by(|a, b| a.total_cmp(b));
    let n = sorted.len();
    let mut flips = 0;
    let mut min_gap = f64::INFINITY;
    for pct in 1..100 {
        let i = (pct * n / 100).clamp(1, n - 1);
        let tau = 0.5 * (sorted[i - 1] + sorted[i]);
        flips += ucbs.iter().filter(|u| (u.0 <= tau) != (u.1 <= tau)).count();
        min_gap = min_gap.min(
            ucbs.iter()
                .map(|u| (u.1 - tau).abs())
                .fold(f64::INFINITY, f64::min),
        );
    }
    println!(
        "{{\"bench\": \"f32_vs_f64\", \"states\": {}, \"max_abs_mu\": {dmu:e}, \"max_abs_sigma\": {dsig:e}, \"max_rel_output\": {rel_out:e}, \"taus\": 99, \"decision_flips\": {flips}, \"min_ucb_tau_gap\": {min_gap:e}}}",
        xt.ncols()
    );
}

fn scaling(calls: u32) {
    for &h in &[16usize, 64, 256] {
        for &m in &[8usize, 32, 128] {
            let net = Mlp::new(
                MlpSpec::new(reacher_task::OBS, &[h, h], 1, 0.2),
                Loss::Mse,
                11,
            )
            .expect("spec");
            let p = McDropout::new(net, m, 0.0, 1.0).expect("psi");
            let model_calls = if h >= 256 { calls / 10 } else { calls };
            let s: Vec<f64> = (0..reacher_task::OBS)
                .map(|i| (i as f64 * 0.3).sin())
                .collect();
            let t = predict_p50(&p, McKernel::Auto, &s, model_calls);
            let macs = reacher_task::OBS * h + h * h * m + h * m;
            println!(
                "{{\"bench\": \"scaling\", \"width\": {h}, \"samples\": {m}, \"macs\": {macs}, \"seconds\": {t:e}}}"
            );
        }
    }
}

fn main() -> std::io::Result<()> {
    let dir = std::path::PathBuf::from(
        std::env::var("DECISION_DIR").unwrap_or_else(|_| "target/decision-peers".into()),
    );
    std::fs::create_dir_all(&dir)?;
    let calls: u32 = std::env::var("CALLS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(20_000);
    let (x, a, _) = reacher_task::generate(1000, 5);
    let (xt, _, _) = reacher_task::generate(2000, 77);
    let model = train(&x, &a);
    let Some(Predictor::McDropout(psi)) = &model.predictor else {
        return Err(std::io::Error::other("expected an MC-dropout psi"));
    };
    let s: Vec<f64> = x.column(5).iter().copied().collect();
    write_psi(&dir.join("psi.json"), psi, &s)?;
    let gate = BaggerGate {
        tau: 0.15,
        k: 2.0,
        seed: 3,
    };
    println!(
        "{{\"bench\": \"decision\", \"impl\": \"bagger\", \"seconds\": {:e}}}",
        decision_p50(&gate, &model, &s, calls)
    );
    for (name, k) in [
        ("auto", McKernel::Auto),
        ("avx512", McKernel::Avx512),
        ("avx2_fma", McKernel::Avx2Fma),
        ("portable", McKernel::Portable),
    ] {
        if k.available() {
            let n = if k == McKernel::Portable {
                calls / 10
            } else {
                calls
            };
            println!(
                "{{\"bench\": \"kernel\", \"kernel\": \"{name}\", \"seconds\": {:e}}}",
                predict_p50(psi, k, &s, n)
            );
        }
    }
    f32_vs_f64(psi, &xt);
    if std::env::var("SCALING").is_ok_and(|v| v == "1") {
        scaling(calls);
    }
    // a long loop for a profiler (`LOOP_SECONDS=5 perf record ...`)
    if let Some(secs) = std::env::var("LOOP_SECONDS")
        .ok()
        .and_then(|v| v.parse::<f64>().ok())
    {
        let t0 = Instant::now();
        let mut step = 0u32;
        while t0.elapsed().as_secs_f64() < secs {
            for _ in 0..1000 {
                std::hint::black_box(psi.predict(&s, step as u64));
                step = step.wrapping_add(1);
            }
        }
    }
    Ok(())
}
