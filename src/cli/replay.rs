//! `bagger replay BAG...`: the gate offline over MCAP bags; tau sweeps and calibration.
//!
//! See docs/REPLAY.md for the options and the outputs.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{anyhow, Context};

use bagger::core::calibrate::conformal_k;
use bagger::core::gate::{build_gate, GateConfig, GateKind};
use bagger::core::learner::Learner;
use bagger::core::model::Model;
use bagger::record::{BagWriter, TopicQos};
use bagger::replay::engine::Replayed;
use bagger::replay::engine::{decision_msg, misses, replay, summarize, NoviceSource};
use bagger::replay::load::{dataset_from_steps, held_out, load_bags};
use bagger::replay::steps::Step;
use bagger::replay::sweep::{self, StepEval};

use super::{exit_on_error, learner_config, progress_bar, spinner, TopicArgs};

/// Options of `bagger replay`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// MCAP files or rosbag2 bag directories.
    #[arg(required = true)]
    pub bags: Vec<PathBuf>,
    /// Model file (from `bagger train` or the arbiter). Without it, a model is trained on the fly
    /// from the bags' expert labels.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Gate: bagger, dagger, safe_dagger, expert_only, novice_only.
    #[arg(long, default_value = "bagger")]
    pub gate: GateKind,
    /// The error bound tau.
    #[arg(long, default_value_t = 0.15)]
    pub tau: f64,
    /// k in mu + k sigma <= tau.
    #[arg(long, default_value_t = 2.0)]
    pub k: f64,
    /// Run seed: per-step randomness is step_key(seed, episode, step).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Novice action: auto (the bag's novice commands with --model; the model's policy for a
    /// model trained on the fly, or when the bags have no novice topic), bag, model.
    #[arg(long, default_value = "auto")]
    pub novice_source: NoviceSource,
    #[command(flatten)]
    pub topics: TopicArgs,
    /// Output directory: decisions/ (a rosbag2 bag), summary.json, sweep.csv (plot it with
    /// `python -m sim_bridge.sweep_plot DIR`: sweep.png).
    #[arg(long, default_value = "replay_out")]
    pub out: PathBuf,
    /// Topic of the decisions written.
    #[arg(long, default_value = "/replay/decision")]
    pub decision_topic: String,
    /// Sweep tau: tau=FROM:TO:N.
    #[arg(long)]
    pub sweep: Option<String>,
    /// Report the smallest tau whose query rate is at most this.
    #[arg(long)]
    pub target_query_rate: Option<f64>,
    /// Calibrate k (split conformal) for a miss rate of at most this.
    #[arg(long)]
    pub target_miss_rate: Option<f64>,
    /// With a model trained on the fly: the fraction of labelled steps held out of training,
    /// for the held-out miss rate and for calibration.
    #[arg(long, default_value_t = 0.3)]
    pub calibration_fraction: f64,
    /// Learner settings (YAML or JSON of core::learner::LearnerConfig) for on-the-fly training.
    #[arg(long)]
    pub learner_config: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Errors of this command print as one line on stderr, `error: FILE: what is wrong`, and exit
/// with status 1, whatever RUST_BACKTRACE says (the library errors carry their causes in their
/// message).
pub fn run(args: Args) -> anyhow::Result<()> {
    exit_on_error(run_inner(args))
}

fn run_inner(args: Args) -> anyhow::Result<()> {
    let opts = args.topics.bag_options();
    let sp = spinner(args.quiet, "reading".into());
    let loaded = load_bags(&args.bags, &opts, &mut |p| {
        sp.set_message(format!("reading {p}"))
    })
    .map_err(|e| anyhow!("{e}"))?;
    sp.finish_and_clear();
    for w in &loaded.warnings {
        eprintln!("warning: {w}");
    }
    if loaded.steps.is_empty() {
        return Err(anyhow!("the bags hold no steps"));
    }

    // The model: a file, or trained now on the labelled steps not held out (the held-out ones
    // give the miss rate the replay reports, and calibrate k).
    let trained_here = args.model.is_none();
    let mut trained_on = 0usize;
    let model: Model = match &args.model {
        Some(p) => Model::load(p).map_err(|e| anyhow!("{}: {e}", p.display()))?,
        None => {
            let frac = args.calibration_fraction;
            let (data, skipped) = dataset_from_steps(&loaded.steps, |s| {
                !held_out(args.seed, s.episode, s.step, frac)
            });
            let data = data.ok_or_else(|| {
                anyhow!("no --model given and the bags have no expert commands to train one")
            })?;
            if skipped > 0 {
                eprintln!("warning: {skipped} labelled steps skipped (wrong length or not finite)");
            }
            let learner = Learner::new(learner_config(&args.learner_config)?);
            let t = Instant::now();
            let sp = spinner(
                args.quiet,
                format!("training on {} labelled steps", data.len()),
            );
            let trained = learner.train(&data, 1, args.seed);
            sp.finish_and_clear();
            let (m, rep) =
                trained.map_err(|e| anyhow!("training on the bags' expert labels: {e}"))?;
            eprintln!(
                "trained a model on {} labelled steps in {:.2} s (novice val loss {:.4}, mean error {:.4})",
                rep.samples,
                t.elapsed().as_secs_f64(),
                rep.novice_val_loss,
                rep.error_mean
            );
            trained_on = rep.samples;
            m
        }
    };

    let cfg = GateConfig {
        gate: args.gate,
        tau: args.tau,
        k: args.k,
        seed: args.seed,
        ..GateConfig::default()
    };
    let gate = build_gate(&cfg).map_err(|e| anyhow!("gate: {e}"))?;

    let pb = progress_bar(loaded.steps.len() as u64, args.quiet, "replay");
    let t = Instant::now();
    // A model trained here did not drive the bags' novice: judge its own policy.
    let novice_source = match args.novice_source {
        NoviceSource::Auto if trained_here => NoviceSource::Model,
        other => other,
    };
    let replayed = replay(
        gate.as_ref(),
        Some(&model),
        &loaded.steps,
        novice_source,
        loaded.has_novice_topic,
        &mut |n| pb.set_position(n),
    );
    let secs = t.elapsed().as_secs_f64();
    pb.finish_and_clear();

    std::fs::create_dir_all(&args.out).with_context(|| format!("{}", args.out.display()))?;
    let dpath = write_decisions(
        &args.out.join("decisions"),
        &args.decision_topic,
        &loaded.steps,
        &replayed,
        model.version,
    )?;

    let mut summary = summarize(
        gate.as_ref(),
        args.tau,
        args.seed,
        &loaded.steps,
        &replayed,
        &loaded.recorded,
    );
    summary.bags = loaded.bags;
    summary.truncated_bags = loaded.truncated;

    println!(
        "{} steps from {} bag(s) in {:.3} s ({:.0} decisions/s), gate {} tau {} k {} seed {}",
        summary.steps,
        summary.bags,
        secs,
        summary.steps as f64 / secs.max(1e-9),
        summary.gate,
        args.tau,
        args.k,
        args.seed
    );
    println!(
        "queries {} ({:.2}%), novice {}, expert {}, fallback {}",
        summary.queries,
        100.0 * summary.query_rate,
        summary.novice,
        summary.expert,
        summary.fallback
    );
    // A model trained here has seen most labelled steps: the figure over them all is in-sample;
    // the held-out steps give the replay's miss rate.
    let held = trained_here.then(|| {
        misses(
            loaded
                .steps
                .iter()
                .zip(&replayed)
                .filter(|(s, _)| held_out(args.seed, s.episode, s.step, args.calibration_fraction))
                .map(|(_, r)| r),
        )
    });
    if let Some((labelled, missed)) = held {
        if labelled > 0 {
            println!(
                "held-out miss rate {:.3}% ({missed} of {labelled} labelled steps held out of training)",
                100.0 * missed as f64 / labelled as f64
            );
        } else {
            println!(
                "held-out miss rate: n/a (no labelled step held out of training; --calibration-fraction {})",
                args.calibration_fraction
            );
        }
    }
    let in_sample = if trained_here {
        format!("; in-sample: the model was trained on {trained_on} of them")
    } else {
        String::new()
    };
    match summary.miss_rate {
        Some(m) => println!(
            "miss rate {:.3}% ({} of {} labelled steps{}{in_sample})",
            100.0 * m,
            summary.misses,
            summary.labelled,
            if summary.miss_rate_complete {
                ", every step"
            } else {
                "; the expert's command is missing at some steps"
            }
        ),
        None => println!("miss rate: n/a (no expert commands in the bags)"),
    }
    if summary.recorded_compared > 0 {
        println!(
            "recorded decisions reproduced: {} of {}{}",
            summary.recorded_identical,
            summary.recorded_compared,
            summary
                .first_difference
                .as_ref()
                .map(|d| format!("; first difference: {d}"))
                .unwrap_or_default()
        );
    }

    let mut report = serde_json::to_value(&summary)?;
    report["miss_rate_in_sample"] = serde_json::json!(trained_here);
    if let Some((labelled, missed)) = held {
        report["held_out"] = serde_json::json!({
            "fraction": args.calibration_fraction,
            "labelled": labelled,
            "misses": missed,
            "miss_rate": (labelled > 0).then(|| missed as f64 / labelled as f64),
        });
    }
    let evals: Vec<StepEval> = replayed.iter().map(|r| r.eval()).collect();

    // Calibration on held-out labelled steps.
    let mut k_cal = None;
    if let Some(alpha) = args.target_miss_rate {
        let cal = loaded
            .steps
            .iter()
            .zip(&replayed)
            .filter(|(s, _)| {
                !trained_here || held_out(args.seed, s.episode, s.step, args.calibration_fraction)
            })
            .filter_map(|(_, r)| r.error.map(|e| (e, r.decision.mu, r.decision.sigma)));
        let c = conformal_k(cal, alpha).map_err(|e| anyhow!("calibration: {e}"))?;
        println!(
            "calibrated k = {:.4} for miss rate <= {} ({} held-out residuals, rank {}{})",
            c.k,
            alpha,
            c.n,
            c.rank,
            if trained_here {
                ""
            } else {
                "; the bags are assumed unseen by the model"
            }
        );
        let r = sweep::row(&evals, args.tau, c.k);
        println!(
            "at tau {} with k {:.4}: query rate {:.2}%, miss rate {}{}",
            args.tau,
            c.k,
            100.0 * r.query_rate,
            r.miss_rate
                .map(|m| format!("{:.3}%", 100.0 * m))
                .unwrap_or_else(|| "n/a".into()),
            if trained_here {
                " (over every step: in-sample)"
            } else {
                ""
            }
        );
        report["calibration"] = serde_json::json!({
            "k": c.k, "alpha": c.alpha, "n": c.n, "rank": c.rank, "skipped": c.skipped,
            "held_out_of_training": trained_here,
            "query_rate_at_tau": r.query_rate, "miss_rate_at_tau": r.miss_rate,
        });
        k_cal = Some(c.k);
    }
    if let Some(q) = args.target_query_rate {
        match sweep::tau_for_query_rate(&evals, args.k, q) {
            Some(t) => {
                let r = sweep::row(&evals, t, args.k);
                println!(
                    "tau for query rate <= {q}: {t:.6} (query rate {:.2}%, miss rate {})",
                    100.0 * r.query_rate,
                    r.miss_rate
                        .map(|m| format!("{:.3}%", 100.0 * m))
                        .unwrap_or_else(|| "n/a".into())
                );
                report["tau_for_target_query_rate"] = serde_json::json!(t);
            }
            None => println!(
                "no tau reaches query rate <= {q}: steps without a novice command are always queries"
            ),
        }
    }
    if let Some(spec) = &args.sweep {
        let taus = sweep::parse_sweep(spec)?;
        let base = sweep::sweep(&evals, &taus, args.k);
        let cal = k_cal.map(|k| sweep::sweep(&evals, &taus, k));
        print!("{}", sweep::table(&base, cal.as_deref()));
        if let (Some(a), Some(cal)) = (args.target_miss_rate, &cal) {
            let over: Vec<String> = base
                .iter()
                .filter(|r| r.miss_rate.is_some_and(|m| m > a))
                .map(|r| format!("{:.4}", r.tau))
                .collect();
            let over_cal = cal
                .iter()
                .filter(|r| r.miss_rate.is_some_and(|m| m > a))
                .count();
            println!(
                "miss rate over {a} with k {}: at {} of {} taus{}; with calibrated k: at {}",
                args.k,
                over.len(),
                base.len(),
                if over.is_empty() {
                    String::new()
                } else {
                    format!(" ({})", over.join(", "))
                },
                over_cal
            );
        }
        let mut rows = base.clone();
        if let Some(c) = &cal {
            rows.extend_from_slice(c);
        }
        let csv = args.out.join("sweep.csv");
        sweep::write_csv(&csv, &rows)?;
        println!(
            "wrote {} (plot: .venv/bin/python -m sim_bridge.sweep_plot {})",
            csv.display(),
            args.out.display()
        );
        report["sweep_marks"] = serde_json::json!({
            "tau": args.tau,
            "target_query_rate": args.target_query_rate,
            "target_miss_rate": args.target_miss_rate,
        });
        report["sweep"] = serde_json::to_value(
            rows.iter()
                .map(|r| serde_json::json!({"tau": r.tau, "k": r.k, "query_rate": r.query_rate, "miss_rate": r.miss_rate}))
                .collect::<Vec<_>>(),
        )?;
    }
    report["decisions_per_s"] = serde_json::json!(summary.steps as f64 / secs.max(1e-9));
    report["decisions_file"] = serde_json::json!(dpath.display().to_string());
    let spath = args.out.join("summary.json");
    std::fs::write(&spath, serde_json::to_string_pretty(&report)?)
        .with_context(|| format!("{}", spath.display()))?;
    println!("wrote {} and {}", dpath.display(), spath.display());
    Ok(())
}

/// Writes the decisions as a rosbag2 bag directory (the recorder's format: `<dir>/<name>_0.mcap`
/// and `metadata.yaml`), each with its observation's log time; a previous replay's output there
/// is replaced. Returns the MCAP file.
fn write_decisions(
    dir: &std::path::Path,
    topic: &str,
    steps: &[Step],
    replayed: &[Replayed],
    version: u64,
) -> anyhow::Result<PathBuf> {
    if dir.exists() {
        let entries: Vec<PathBuf> = std::fs::read_dir(dir)
            .with_context(|| format!("{}", dir.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .collect();
        let ours = |p: &PathBuf| {
            p.extension().is_some_and(|x| x == "mcap")
                || p.file_name().is_some_and(|n| n == "metadata.yaml")
        };
        if let Some(other) = entries.iter().find(|p| !ours(p)) {
            return Err(anyhow!(
                "{}: not a previous replay's output ({} is there); choose another --out",
                dir.display(),
                other.display()
            ));
        }
        for p in entries {
            std::fs::remove_file(&p).with_context(|| format!("{}", p.display()))?;
        }
    }
    let mut w = BagWriter::create(dir, Vec::new())?;
    let qos = TopicQos {
        reliable: true,
        transient_local: false,
        depth: 100,
    };
    for (s, r) in steps.iter().zip(replayed) {
        let d = decision_msg(s, r, version);
        w.write(topic, &qos, &d, s.log_time, s.stamp)?;
    }
    let path = w.path().to_owned();
    w.close()?;
    Ok(path)
}
