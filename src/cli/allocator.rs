//! `bagger allocator`: the fleet's expert allocator (issue 15).

use bagger::fleet::allocator_dds::{run_allocator, AllocatorOptions};

/// Options of `bagger allocator`: its parameters (robots, experts, priority, min_int_steps,
/// seed, answer_timeout_ms, release_ms) follow `--ros-args` as `-p name:=value`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// `--ros-args ...` (and anything after it).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, num_args = 0.., value_name = "--ros-args ...")]
    pub ros_args: Vec<String>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let argv = args.ros_args.clone();
    super::run_node(
        "bagger allocator",
        &args.ros_args,
        run_allocator(AllocatorOptions { argv }),
    )
}
