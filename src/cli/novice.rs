//! `bagger novice`.

use std::path::PathBuf;

use anyhow::Context;

use bagger::ros::novice_node::{run_novice, NoviceOptions};

/// Options of `bagger novice`. ROS arguments follow `--ros-args`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Model (or bare policy) file to serve until the arbiter publishes one.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// `--ros-args ...` (and anything after it).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, num_args = 0.., value_name = "--ros-args ...")]
    pub ros_args: Vec<String>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if let Some(first) = args.ros_args.first() {
        anyhow::ensure!(
            first == "--ros-args",
            "unexpected argument {first:?} (ROS arguments go after --ros-args)"
        );
    }
    // ros2-client checks ROS_DISTRO against the distribution it speaks (Jazzy); set it before
    // any thread exists.
    if std::env::var_os("ROS_DISTRO").is_none() {
        std::env::set_var("ROS_DISTRO", "jazzy");
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    rt.block_on(run_novice(NoviceOptions {
        model: args.model,
        argv: args.ros_args,
    }))
    .context("bagger novice")?;
    rt.shutdown_timeout(std::time::Duration::from_millis(500));
    Ok(())
}
