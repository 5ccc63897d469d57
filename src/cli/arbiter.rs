//! `bagger arbiter`.

use std::path::PathBuf;

use bagger::ros::arbiter_node::{run_arbiter, ArbiterOptions};

/// Options of `bagger arbiter`. ROS arguments follow `--ros-args`
/// (`-r __ns:=/robot1 -r __node:=name -r from:=to -p tau:=0.2 --params-file FILE`).
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Bag directory to record queries to (overrides the record_dir parameter).
    #[arg(long)]
    pub record_dir: Option<PathBuf>,
    /// Rebuild the training set from this bag directory and carry on recording into it.
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// Model file to start from.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// `--ros-args ...` (and anything after it).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, num_args = 0.., value_name = "--ros-args ...")]
    pub ros_args: Vec<String>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let argv = args.ros_args.clone();
    super::run_node(
        "bagger arbiter",
        &args.ros_args,
        run_arbiter(ArbiterOptions {
            record_dir: args.record_dir,
            resume: args.resume,
            model: args.model,
            argv,
        }),
    )
}
