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
//! Environment: `RETRAIN_DIR` (default `target/retrain-peers`), `RETRAIN_SIZES` (default
//! `1000,5000,25000`), `REPS` (default 3; 1 above 100k samples). One JSON object per line.

#[path = "peers/reacher_task.rs"]
mod reacher_task;

use std::time::Instant;

use bagger::core::learner::{Learner, LearnerConfig};
use bagger::core::nn::TrainConfig;
use bagger::core::policy::PolicyConfig;
use bagger::core::predictor::{McDropoutConfig, PredictorConfig};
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
        for _ in 0..r {
            let t0 = Instant::now();
            let out = l.train(&d, 1, 1).map_err(std::io::Error::other)?;
            times.push(t0.elapsed().as_secs_f64());
            std::hint::black_box(out);
        }
        let (_, hwm) = mem_mib();
        times.sort_by(|a, b| a.total_cmp(b));
        println!(
            "{{\"bench\": \"retrain/{n}\", \"impl\": \"bagger\", \"seconds\": {:e}, \"reps\": {r}, \"dataset_mib\": {:.1}, \"retrain_peak_over_d_mib\": {:.1}, \"rss_peak_mib\": {hwm:.1}}}",
            times[times.len() / 2],
            rss_d - rss0,
            hwm - rss_d
        );
    }
    Ok(())
}
