//! `bagger train BAG... --out FILE`: a model file from recordings.
//!
//! The training set is, for each bag, the queries it recorded (bagger_msgs/QueriedSample on the
//! queries topic: the aggregated D of the arbiter's earlier runs), or for a bag without queries
//! its expert-labelled steps (observation + expert command). The novice and the error predictor
//! are trained with core::learner (the Reacher defaults of the paper unless `--learner-config`),
//! and the model is written with `Model::save`, the file `bagger arbiter --model` and
//! `bagger novice --model` start from.

use std::path::PathBuf;

use anyhow::anyhow;

use bagger::core::learner::Learner;
use bagger::replay::load::{load_bags, training_set};

use super::{exit_on_error, learner_config, spinner, TopicArgs};

/// Options of `bagger train`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// MCAP files or rosbag2 bag directories (the arbiter's recordings or other bags).
    #[arg(required = true)]
    pub bags: Vec<PathBuf>,
    /// The model file to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Training seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Version number given to the model.
    #[arg(long, default_value_t = 1)]
    pub model_version: u64,
    /// Learner settings (YAML or JSON of core::learner::LearnerConfig).
    #[arg(long)]
    pub learner_config: Option<PathBuf>,
    #[command(flatten)]
    pub topics: TopicArgs,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    exit_on_error(run_inner(args))
}

fn run_inner(args: Args) -> anyhow::Result<()> {
    let opts = args.topics.bag_options();
    let loaded = load_bags(&args.bags, &opts, &mut |_| {}).map_err(|e| anyhow!("{e}"))?;
    for w in &loaded.warnings {
        eprintln!("warning: {w}");
    }
    let (data, skipped) = training_set(&loaded);
    let data = data.ok_or_else(|| {
        anyhow!("the bags hold no queries and no expert commands: nothing to train on")
    })?;
    if skipped > 0 {
        eprintln!("warning: {skipped} samples skipped (wrong length or not finite)");
    }
    let queries: usize = loaded.queries.iter().map(|q| q.len()).sum();
    let learner = Learner::new(learner_config(&args.learner_config)?);
    let sp = spinner(false, format!("training on {} samples", data.len()));
    let trained = learner.train(&data, args.model_version, args.seed);
    sp.finish_and_clear();
    let (model, rep) = trained.map_err(|e| anyhow!("training: {e}"))?;
    model
        .save(&args.out)
        .map_err(|e| anyhow!("{}: {e}", args.out.display()))?;
    println!(
        "trained model v{} on {} samples ({} recorded queries) from {} bag(s) in {:.2} s: \
         obs {} act {}, novice val loss {:.5}, error mean {:.4} max {:.4}, predictor {}",
        rep.version,
        rep.samples,
        queries,
        loaded.bags,
        rep.seconds,
        data.obs_dim(),
        data.act_dim(),
        rep.novice_val_loss,
        rep.error_mean,
        rep.error_max,
        rep.predictor.as_deref().unwrap_or("none")
    );
    println!("wrote {}", args.out.display());
    Ok(())
}
