//! `bagger replay`.

/// Options of `bagger replay`.
#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("bagger replay is not built yet")
}
