//! `bagger train`.

/// Options of `bagger train`.
#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("bagger train is not built yet")
}
