//! `stereodnn demo`: not available yet in this build.

/// Arguments of `stereodnn demo`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs the subcommand.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`demo` is not available in this build yet")
}
