//! `bagger learner`: the fleet's learner (issue 15).

use std::path::PathBuf;

use bagger::fleet::learner_dds::{run_learner, LearnerOptions};
use bagger::fleet::learner_params;

/// Options of `bagger learner`. ROS arguments follow `--ros-args`
/// (`-r __ns:=/fleet -p robots:=4 -p record_dir:=DIR --params-file config/reacher.yaml`).
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Run with --help for the declared parameters (-p NAME:=VALUE).",
    after_long_help = learner_params::help_text()
)]
pub struct Args {
    /// Bag directory of the fleet's D (overrides the record_dir parameter); resumed when it
    /// holds a bag.
    #[arg(long)]
    pub record_dir: Option<PathBuf>,
    /// `--ros-args ...` (and anything after it).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, num_args = 0.., value_name = "--ros-args ...")]
    pub ros_args: Vec<String>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    // Every parameter checked before DDS opens: one line on stderr naming the parameter.
    if args.ros_args.first().is_none_or(|a| a == "--ros-args") {
        if let Err(e) = learner_params::load_settings(&args.ros_args) {
            let line = e
                .to_string()
                .split_whitespace()
                .collect::<Vec<_>>()
                .join(" ");
            eprintln!("bagger learner: {line}");
            std::process::exit(super::arbiter::BAD_PARAMETERS);
        }
    }
    let argv = args.ros_args.clone();
    super::run_node(
        "bagger learner",
        &args.ros_args,
        run_learner(LearnerOptions {
            record_dir: args.record_dir,
            argv,
        }),
    )
}
