//! Training of the stereo networks of Smolyanskiy, Kamenev & Birchfield (CVPR-W 2018).
//!
//! - [`loss`]: the semi-supervised loss of Eq. 1–5 (warps, SSIM, LIDAR L1, left-right consistency,
//!   edge-aware smoothness) and the λ presets of the paper.
//! - [`config`]: the TOML run configuration with `--set key=value` overrides.
//! - [`trainer`]: the loop (progress, JSONL log, validation, plot, best weights).
//! - [`checkpoint`]: atomic checkpoints that resume exactly.
//! - [`bench`]: timing of training steps per stage.
//! - [`adapt`]: fine-tuning a trained network on one camera's pairs without truth, with a
//!   validation that needs none.
#![deny(missing_docs)]

pub mod adapt;
pub mod bench;
pub mod checkpoint;
pub mod config;
pub mod data;
mod error;
pub mod loss;
pub mod plot;
pub mod trainer;
pub mod validate;

pub use config::RunConfig;
pub use error::TrainError;
pub use trainer::{train, TrainOptions, TrainSummary};
