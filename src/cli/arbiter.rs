//! `bagger arbiter`.

/// Options of `bagger arbiter`.
#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("bagger arbiter is not built yet")
}
