//! `stereodnn bench`: not available yet in this build.

/// Arguments of `stereodnn bench`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs the subcommand.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`bench` is not available in this build yet")
}
