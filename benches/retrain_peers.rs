//! The Rust side of `benches/retrain_peers.sh`: one retrain of the learner (novice 11-16-16-2,
//! then psi 11-16-16-1 with dropout 0.2 on the novice's errors; Adam, batch 64, 20 epochs
//! each, no early stopping, psi's calibration and the novelty prior included), as
//! `benches/core.rs` times it, at each |D| of `RETRAIN_SIZES`; writes the samples
//! (`train.csv`) the JAX peer trains on.
//!
//! Also the learner's memory at each |D| (`/proc/self/status`): what holding D adds to the
//! resident size, and how far the retrain's peak rises above that (sizes run in increasing
//! order, so the process's high-water mark after each retrain is that size's peak).
//!
//! Each line also carries an FNV-1a hash of the model file (`Model::to_bytes`) and whether
//! every rep gave the same bytes (a retrain is a pure function of D, config and seed).
//!
//! Phases (`PHASES=1`, after the timed retrains, at sizes up to 100k): the same steps as
//! `Learner::train` called one by one through the public API, each timed once: the novice's
//! fit, its errors on D, psi's fit with its calibration, psi's fit without (the difference is
//! the calibration), as `phase_*_s` fields.
//!
//! Environment: `RETRAIN_DIR` (default `target/retrain-peers`), `RETRAIN_SIZES` (default
//! `1000,5000,25000`), `REPS` (default 3; 1 above 100k samples), `PHASES`. One JSON object
//! per line.

#[path = "peers/reacher_task.rs"]
mod reacher_task;

use std::time::Instant;

use bagger::core::learner::{errors_of, Learner, LearnerConfig};
use bagger::core::nn::TrainConfig;
use bagger::core::policy::{ActionBounds, NovicePolicy, PolicyConfig};
use bagger::core::predictor::{Calibration, McDropoutConfig, Predictor, PredictorConfig};
use bagger::core::Dataset;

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

/// The retrain's steps one by one (see the module docs): `phase_*_s` JSON fields.
fn phases(l: &Learner, d: &Dataset) -> Result<String, Box<dyn std::error::Error>> {
    let cfg = l.config();
    let x = d.states_matrix();
    let y = d.actions_matrix();
    let inf = vec![f64::INFINITY; y.nrows()];
    let bounds = ActionBounds::new(inf.iter().map(|v| -v).collect(), inf)?;
    let t = Instant::now();
    let (novice, _) = NovicePolicy::fit_matrices(&x, &y, &cfg.novice, bounds, 1)?;
    let novice_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let errors = errors_of(&novice, &x, &y);
    let errors_s = t.elapsed().as_secs_f64();
    let Some(PredictorConfig::McDropout(mc)) = &cfg.predictor else {
        return Err("the bench's psi is MC dropout".into());
    };
    let t = Instant::now();
    std::hint::black_box(Predictor::fit(
        &PredictorConfig::McDropout(mc.clone()),
        &x,
        &errors,
        2,
    )?);
    let psi_s = t.elapsed().as_secs_f64();
    let uncal = McDropoutConfig {
        calibration: Calibration::None,
        ..mc.clone()
    };
    let t = Instant::now();
    std::hint::black_box(Predictor::fit(
        &PredictorConfig::McDropout(uncal),
        &x,
        &errors,
        2,
    )?);
    let psi_uncal_s = t.elapsed().as_secs_f64();
    Ok(format!(
        ", \"phase_novice_s\": {novice_s:e}, \"phase_errors_s\": {errors_s:e}, \"phase_psi_s\": {psi_s:e}, \"phase_psi_uncalibrated_s\": {psi_uncal_s:e}"
    ))
}

/// FNV-1a of the model file's bytes (same seed, same data: the same file, every rep).
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// `VmRSS` and `VmHWM` of this process in MiB (NaN where /proc is not there).
fn mem_mib() -> (f64, f64) {
    let text = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |name: &str| {
        text.lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse::<f64>().ok())
            .map_or(f64::NAN, |kb| kb / 1024.0)
    };
    (field("VmRSS:"), field("VmHWM:"))
}

fn main() -> std::io::Result<()> {
    let dir = std::path::PathBuf::from(
        std::env::var("RETRAIN_DIR").unwrap_or_else(|_| "target/retrain-peers".into()),
    );
    std::fs::create_dir_all(&dir)?;
    let mut sizes: Vec<usize> = std::env::var("RETRAIN_SIZES")
        .unwrap_or_else(|_| "1000,5000,25000".into())
        .split(',')
        .filter_map(|s| s.trim().parse().ok())
        .collect();
    sizes.sort_unstable();
    let reps: usize = std::env::var("REPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3);
    let nmax = sizes.last().copied().unwrap_or(1000);
    let (x, a, e) = reacher_task::generate(nmax, 5);
    // the JAX peer reads the samples up to 25k (a 1M-row CSV would take longer to parse than
    // to train on)
    let ncsv = nmax.min(25_000);
    reacher_task::write_csv(
        &dir.join("train.csv"),
        &x.columns(0, ncsv).clone_owned(),
        &[
            a.row(0).columns(0, ncsv).clone_owned().as_slice(),
            a.row(1).columns(0, ncsv).clone_owned().as_slice(),
            &e[..ncsv],
        ],
    )?;
    let l = learner(20);
    for &n in &sizes {
        let (rss0, _) = mem_mib();
        let mut d = Dataset::new(reacher_task::OBS, reacher_task::ACT);
        for j in 0..n {
            d.push(x.column(j).as_slice(), a.column(j).as_slice())
                .map_err(std::io::Error::other)?;
        }
        let (rss_d, _) = mem_mib();
        let r = if n > 100_000 { 1 } else { reps.max(1) };
        let mut times = Vec::new();
        let mut hashes = Vec::new();
        for _ in 0..r {
            let t0 = Instant::now();
            let out = l.train(&d, 1, 1).map_err(std::io::Error::other)?;
            times.push(t0.elapsed().as_secs_f64());
            let bytes = out.0.to_bytes().map_err(std::io::Error::other)?;
            hashes.push(fnv1a(&bytes));
        }
        let same = hashes.windows(2).all(|w| w[0] == w[1]);
        let (_, hwm) = mem_mib();
        times.sort_by(|a, b| a.total_cmp(b));
        let phase = if std::env::var_os("PHASES").is_some() && n <= 100_000 {
            phases(&l, &d).map_err(|e| std::io::Error::other(e.to_string()))?
        } else {
            String::new()
        };
        println!(
            "{{\"bench\": \"retrain/{n}\", \"impl\": \"bagger\", \"seconds\": {:e}, \"reps\": {r}, \"dataset_mib\": {:.1}, \"retrain_peak_over_d_mib\": {:.1}, \"rss_peak_mib\": {hwm:.1}, \"model_fnv1a\": \"{:016x}\", \"same_model_bytes_every_rep\": {same}{phase}}}",
            times[times.len() / 2],
            rss_d - rss0,
            hwm - rss_d,
            hashes[0]
        );
    }
    Ok(())
}
