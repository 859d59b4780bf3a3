//! One module per subcommand; each exposes `Args` (clap) and `run`.

#[cfg(feature = "burn")]
pub mod adapt;
#[cfg(feature = "burn")]
pub mod average;
pub mod bench;
pub mod colorize;
pub mod demo;
pub mod eval;
#[cfg(feature = "burn")]
pub mod experiment;
#[cfg(feature = "burn")]
pub mod export_onnx;
pub mod infer;
#[cfg(feature = "burn")]
pub mod info;
pub mod rectify;
pub mod score;
pub mod synth;
#[cfg(feature = "burn")]
pub mod train;
