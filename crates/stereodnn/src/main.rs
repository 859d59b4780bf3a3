//! `stereodnn`: the command-line front end. Thin glue: each subcommand parses its arguments,
//! validates them into a run configuration, and calls the library crates.

use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};
use std::process::ExitCode;

#[cfg(feature = "burn")]
mod burn_engine;
mod cmd;
mod disparity_input;
mod pair;
mod predict;

/// Depth from a rectified stereo pair (Smolyanskiy, Kamenev & Birchfield, CVPR-W 2018).
#[derive(Parser)]
#[command(name = "stereodnn", version, about, long_about = None, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Disparity, depth and point cloud of a stereo pair (or folders of pairs).
    Infer(cmd::infer::Args),
    /// Run the default model on the bundled Aloe pair and score it against its ground truth.
    Demo(cmd::demo::Args),
    /// Evaluate models on a dataset with the official metrics.
    Eval(cmd::eval::Args),
    /// Rectify a raw pair from a calibrated stereo camera (OpenCV or ROS calibration files).
    Rectify(cmd::rectify::Args),
    /// Score one predicted disparity file against a ground-truth file.
    Score(cmd::score::Args),
    /// Render a disparity file with the KITTI or the paper's colour map.
    Colorize(cmd::colorize::Args),
    /// Train a network with the paper's semi-supervised loss.
    #[cfg(feature = "burn")]
    Train(cmd::train::Args),
    /// Fine-tune a model on your own camera's pairs with the paper's self-supervised loss (no truth).
    #[cfg(feature = "burn")]
    Adapt(cmd::adapt::Args),
    /// Write a synthetic stereo dataset with dense truth and simulated LIDAR.
    Synth(cmd::synth::Args),
    /// Weights, multiply-accumulates and memory of the network presets.
    #[cfg(feature = "burn")]
    Info(cmd::info::Args),
    /// Time inference (and training steps) of the network presets.
    Bench(cmd::bench::Args),
    /// Export a network to ONNX.
    #[cfg(feature = "burn")]
    ExportOnnx(cmd::export_onnx::Args),
    /// Average several weights files of one network (e.g. a run's last checkpoints) into one.
    #[cfg(feature = "burn")]
    Average(cmd::average::Args),
    /// Reproduce the paper's experiments (supervision, architecture, mono versus stereo).
    #[cfg(feature = "burn")]
    Experiment(cmd::experiment::Args),
}

/// Parses the command line. Negative numbers are values (`--max-disp -2` reaches the check that
/// explains it); a usage error is one line on stderr and exit status 2, like every other error.
fn parse_cli() -> Result<Cli, ExitCode> {
    let command = Cli::command().mut_subcommands(|s| s.allow_negative_numbers(true));
    let parsed = command.try_get_matches().and_then(|m| Cli::from_arg_matches(&m));
    parsed.map_err(|err| {
        use clap::error::ErrorKind;
        if matches!(
            err.kind(),
            ErrorKind::DisplayHelp
                | ErrorKind::DisplayVersion
                | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
        ) {
            let _ = err.print();
            return if err.use_stderr() { ExitCode::from(2) } else { ExitCode::SUCCESS };
        }
        eprintln!("stereodnn: error: {} (see --help)", clap_first_line(&err.render().to_string()));
        ExitCode::from(2)
    })
}

/// The first paragraph of a rendered clap error on one line, without its `error: ` prefix (the
/// required-arguments error lists the arguments on the lines after the first).
fn clap_first_line(rendered: &str) -> String {
    let paragraph: Vec<&str> = rendered
        .lines()
        .skip_while(|l| l.trim().is_empty())
        .take_while(|l| !l.trim().is_empty())
        .map(str::trim)
        .collect();
    let line = paragraph.join(" ");
    let line = line.strip_prefix("error:").unwrap_or(&line).trim();
    if line.is_empty() {
        "invalid command line".to_string()
    } else {
        line.to_string()
    }
}

/// Rust ignores SIGPIPE, so a closed pipe (`stereodnn info | head -1`) turns the next `println!`
/// into a panic. Command-line tools are expected to end quietly instead, as the default action does.
fn default_sigpipe() {
    #[cfg(unix)]
    // SAFETY: called first thing in main, before any thread exists; SIG_DFL is a valid disposition.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

fn main() -> ExitCode {
    default_sigpipe();
    let cli = match parse_cli() {
        Ok(cli) => cli,
        Err(code) => return code,
    };
    let result = match cli.command {
        Command::Infer(a) => cmd::infer::run(a),
        Command::Demo(a) => cmd::demo::run(a),
        Command::Eval(a) => cmd::eval::run(a),
        Command::Rectify(a) => cmd::rectify::run(a),
        Command::Score(a) => cmd::score::run(a),
        Command::Colorize(a) => cmd::colorize::run(a),
        #[cfg(feature = "burn")]
        Command::Train(a) => cmd::train::run(a),
        #[cfg(feature = "burn")]
        Command::Adapt(a) => cmd::adapt::run(a),
        Command::Synth(a) => cmd::synth::run(a),
        #[cfg(feature = "burn")]
        Command::Info(a) => cmd::info::run(a),
        Command::Bench(a) => cmd::bench::run(a),
        #[cfg(feature = "burn")]
        Command::ExportOnnx(a) => cmd::export_onnx::run(a),
        #[cfg(feature = "burn")]
        Command::Average(a) => cmd::average::run(a),
        #[cfg(feature = "burn")]
        Command::Experiment(a) => cmd::experiment::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            // One line with the whole cause chain: scripts grep it, people read it. (A panic is a
            // bug, never an answer to bad input; see docs/ROBUSTNESS.md.)
            eprintln!("stereodnn: error: {}", stereodnn_core::error_line(err.as_ref()));
            ExitCode::from(2)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clap_errors_become_one_line() {
        let r = "error: unexpected argument '-1' found\n\n  tip: use '-- -1'\n\nUsage: stereodnn infer\n";
        assert_eq!(clap_first_line(r), "unexpected argument '-1' found");
        let r = "error: the following required arguments were not provided:\n  --right <RIGHT>\n\nUsage: x\n";
        assert_eq!(clap_first_line(r), "the following required arguments were not provided: --right <RIGHT>");
    }
}
