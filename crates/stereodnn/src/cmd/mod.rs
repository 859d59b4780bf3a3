//! One module per subcommand; each exposes `Args` (clap) and `run`.

pub mod average;
pub mod bench;
pub mod colorize;
pub mod demo;
pub mod eval;
pub mod experiment;
pub mod export_onnx;
pub mod infer;
pub mod info;
pub mod score;
pub mod synth;
pub mod train;
