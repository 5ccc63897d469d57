//! `bagger`: the arbiter node, the novice node, and the offline tools.

mod cli;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "bagger",
    version,
    about = "BAgger runtime safety arbiter for ROS 2"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The ROS 2 arbiter node: gates novice against expert, records queries, retrains.
    Arbiter(cli::arbiter::Args),
    /// The ROS 2 novice node: serves the policy the arbiter trains.
    Novice(cli::novice::Args),
    /// The fleet's learner: the queries of N arbiters (learner:=fleet), one model for all.
    Learner(cli::learner::Args),
    /// Replays MCAP bags through a gate offline; sweeps and calibrates tau.
    Replay(cli::replay::Args),
    /// Trains a model file from the queries in recordings.
    Train(cli::train::Args),
    /// Rewrites the cut-off or damaged files of a bag as complete MCAP files.
    Recover(cli::recover::Args),
    /// Writes the queries of a recording (the training set D) as a NumPy .npz.
    Export(cli::export::Args),
    /// DDS Security: creates a keystore and enclaves (`ros2 security` layout).
    Security(cli::security::Args),
    /// The fleet's expert allocator: K experts shared by N robots' arbiters (issue 15).
    Allocator(cli::allocator::Args),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Arbiter(a) => cli::arbiter::run(a),
        Command::Novice(a) => cli::novice::run(a),
        Command::Learner(a) => cli::learner::run(a),
        Command::Replay(a) => cli::replay::run(a),
        Command::Train(a) => cli::train::run(a),
        Command::Recover(a) => cli::recover::run(a),
        Command::Export(a) => cli::export::run(a),
        Command::Security(a) => cli::security::run(a),
        Command::Allocator(a) => cli::allocator::run(a),
    }
}
