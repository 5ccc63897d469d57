//! The subcommands of the `bagger` binary, one module each, and the helpers they share
//! (topic options, learner settings, progress display, one-line errors).
pub mod allocator;
pub mod arbiter;
pub mod export;
pub mod learner;
pub mod novice;
pub mod recover;
pub mod replay;
pub mod security;
pub mod train;

use std::path::PathBuf;

use anyhow::{anyhow, Context};

use bagger::core::learner::LearnerConfig;
use bagger::replay::bag::{BagOptions, JointField, MsgType};

/// Runs a ROS 2 node's future to completion: checks that ROS arguments start with
/// `--ros-args`, sets `ROS_DISTRO` (ros2-client checks it against the distribution it speaks,
/// Jazzy) before any thread exists, and drives `node` on a two-thread tokio runtime.
pub fn run_node<F, E>(what: &'static str, ros_args: &[String], node: F) -> anyhow::Result<()>
where
    F: std::future::Future<Output = Result<(), E>>,
    E: std::error::Error + Send + Sync + 'static,
{
    if let Some(first) = ros_args.first() {
        anyhow::ensure!(
            first == "--ros-args",
            "unexpected argument {first:?} (ROS arguments go after --ros-args)"
        );
    }
    if std::env::var_os("ROS_DISTRO").is_none() {
        std::env::set_var("ROS_DISTRO", "jazzy");
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    rt.block_on(node).context(what)?;
    // DDS threads may linger; the node is done.
    rt.shutdown_timeout(std::time::Duration::from_millis(500));
    Ok(())
}

/// Options shared by `replay` and `train`: which topics and types to read.
#[derive(Debug, Clone, clap::Args)]
pub struct TopicArgs {
    /// Observation topic (bagger_msgs/Observation, std_msgs/Float64MultiArray or
    /// sensor_msgs/JointState). A relative name also matches a namespaced one.
    #[arg(long, default_value = "observation")]
    pub observation_topic: String,
    /// Novice command topic.
    #[arg(long, default_value = "novice/command")]
    pub novice_topic: String,
    /// Expert command topic.
    #[arg(long, default_value = "expert/command")]
    pub expert_topic: String,
    /// The arbiter's queries topic (bagger_msgs/QueriedSample).
    #[arg(long, default_value = "queries")]
    pub queries_topic: String,
    /// The arbiter's decisions topic (bagger_msgs/Decision), compared with the replay.
    #[arg(long, default_value = "decision")]
    pub decisions_topic: String,
    /// Observation type, for channels without a schema (else it must match the schema).
    #[arg(long)]
    pub observation_type: Option<MsgType>,
    #[arg(long)]
    pub novice_type: Option<MsgType>,
    #[arg(long)]
    pub expert_type: Option<MsgType>,
    /// JointState fields read as the vector, in order.
    #[arg(long, value_delimiter = ',', default_value = "position")]
    pub joint_fields: Vec<JointField>,
    /// How long after an observation a command may come and still answer it, when steps are
    /// matched by time (bags without episode/step fields).
    #[arg(long, default_value_t = 50.0)]
    pub match_tolerance_ms: f64,
}

impl TopicArgs {
    pub fn bag_options(&self) -> BagOptions {
        BagOptions {
            observation_topic: self.observation_topic.clone(),
            novice_topic: self.novice_topic.clone(),
            expert_topic: self.expert_topic.clone(),
            queries_topic: self.queries_topic.clone(),
            decisions_topic: self.decisions_topic.clone(),
            observation_type: self.observation_type,
            novice_type: self.novice_type,
            expert_type: self.expert_type,
            joint_fields: self.joint_fields.clone(),
            match_tolerance_ns: (self.match_tolerance_ms.max(0.0) * 1e6) as u64,
        }
    }
}

pub fn learner_config(path: &Option<PathBuf>) -> anyhow::Result<LearnerConfig> {
    match path {
        None => Ok(LearnerConfig::default()),
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("{}", p.display()))?;
            serde_yaml::from_str(&text).map_err(|e| anyhow!("{}: {e}", p.display()))
        }
    }
}

pub fn progress_bar(len: u64, quiet: bool, what: &str) -> indicatif::ProgressBar {
    if quiet {
        return indicatif::ProgressBar::hidden();
    }
    let pb = indicatif::ProgressBar::new(len);
    let style = indicatif::ProgressStyle::with_template(
        "{msg} [{bar:40}] {human_pos}/{human_len} {rate} ETA {eta}",
    )
    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
    .with_key(
        "rate",
        |s: &indicatif::ProgressState, w: &mut dyn std::fmt::Write| {
            let _ = write!(w, "{:.0}/s", s.per_sec());
        },
    )
    .progress_chars("=> ");
    pb.set_style(style);
    pb.set_message(what.to_owned());
    pb
}

/// A spinner on stderr (hidden with `quiet` or when stderr is not a terminal).
pub fn spinner(quiet: bool, msg: String) -> indicatif::ProgressBar {
    if quiet {
        return indicatif::ProgressBar::hidden();
    }
    let sp = indicatif::ProgressBar::new_spinner();
    sp.set_message(msg);
    sp.enable_steady_tick(std::time::Duration::from_millis(120));
    sp
}

/// Prints `error: <one line>` and exits 1 on error.
pub fn exit_on_error(r: anyhow::Result<()>) -> anyhow::Result<()> {
    if let Err(e) = r {
        eprintln!("error: {}", one_line(&e));
        std::process::exit(1);
    }
    Ok(())
}

fn one_line(e: &anyhow::Error) -> String {
    e.chain()
        .map(|c| c.to_string())
        .collect::<Vec<_>>()
        .join(": ")
        .replace('\n', " ")
}
