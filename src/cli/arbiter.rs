//! `bagger arbiter`.

use std::path::PathBuf;

use bagger::ros::arbiter_node::{run_arbiter, ArbiterOptions};
use bagger::ros::arbiter_params;

/// Options of `bagger arbiter`. ROS arguments follow `--ros-args`
/// (`-r __ns:=/robot1 -r __node:=name -r from:=to -p tau:=0.2 --params-file FILE`).
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Run with --help for the declared parameters (-p NAME:=VALUE).",
    after_long_help = arbiter_params::help_text()
)]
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

/// Exit code of a command line whose parameters are refused (clap's for a usage error).
pub const BAD_PARAMETERS: i32 = 2;

pub fn run(args: Args) -> anyhow::Result<()> {
    // Read and check every parameter before anything opens DDS: a bad value costs nothing and
    // ends the process with one line on stderr that names the parameter.
    if args.ros_args.first().is_none_or(|a| a == "--ros-args") {
        if let Err(e) = arbiter_params::load_settings(&args.ros_args) {
            eprintln!("bagger arbiter: {}", one_line(&e.to_string()));
            std::process::exit(BAD_PARAMETERS);
        }
    }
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

/// `s` on one line (a YAML error may span several).
fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}
