//! `stereodnn eval`: not available yet in this build.

/// Arguments of `stereodnn eval`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs the subcommand.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`eval` is not available in this build yet")
}
