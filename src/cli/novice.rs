//! `bagger novice`.

/// Options of `bagger novice`.
#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("bagger novice is not built yet")
}
