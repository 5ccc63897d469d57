//! `bagger novice`.

use std::path::PathBuf;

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
    let argv = args.ros_args.clone();
    super::run_node(
        "bagger novice",
        &args.ros_args,
        run_novice(NoviceOptions {
            model: args.model,
            argv,
        }),
    )
}
