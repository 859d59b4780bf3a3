//! `stereodnn experiment`: not available yet in this build.

/// Arguments of `stereodnn experiment`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs the subcommand.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`experiment` is not available in this build yet")
}
