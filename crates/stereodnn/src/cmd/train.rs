//! `stereodnn train`: not available yet in this build.

/// Arguments of `stereodnn train`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs the subcommand.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`train` is not available in this build yet")
}
