//! `stereodnn synth`: not available yet in this build.

/// Arguments of `stereodnn synth`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs the subcommand.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`synth` is not available in this build yet")
}
