//! `stereodnn`: the command-line front end. Thin glue: each subcommand parses its arguments,
//! validates them into a run configuration, and calls the library crates.

use clap::{Parser, Subcommand};
use std::process::ExitCode;

mod cmd;
mod predict;
mod progress;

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
    /// Score one predicted disparity file against a ground-truth file.
    Score(cmd::score::Args),
    /// Render a disparity file with the KITTI or the paper's colour map.
    Colorize(cmd::colorize::Args),
    /// Train a network with the paper's semi-supervised loss.
    Train(cmd::train::Args),
    /// Write a synthetic stereo dataset with dense truth and simulated LIDAR.
    Synth(cmd::synth::Args),
    /// Weights, multiply-accumulates and memory of the network presets.
    Info(cmd::info::Args),
    /// Time inference (and training steps) of the network presets.
    Bench(cmd::bench::Args),
    /// Export a network to ONNX.
    ExportOnnx(cmd::export_onnx::Args),
    /// Reproduce the paper's experiments (supervision, architecture, mono versus stereo).
    Experiment(cmd::experiment::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Infer(a) => cmd::infer::run(a),
        Command::Demo(a) => cmd::demo::run(a),
        Command::Eval(a) => cmd::eval::run(a),
        Command::Score(a) => cmd::score::run(a),
        Command::Colorize(a) => cmd::colorize::run(a),
        Command::Train(a) => cmd::train::run(a),
        Command::Synth(a) => cmd::synth::run(a),
        Command::Info(a) => cmd::info::run(a),
        Command::Bench(a) => cmd::bench::run(a),
        Command::ExportOnnx(a) => cmd::export_onnx::run(a),
        Command::Experiment(a) => cmd::experiment::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            // One line with the whole cause chain: scripts grep it, people read it.
            eprintln!("stereodnn: error: {err:#}");
            ExitCode::from(2)
        }
    }
}
