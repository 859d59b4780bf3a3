//! The stereo networks of Smolyanskiy, Kamenev and Birchfield, "On the Importance of Stereo for
//! Accurate Depth Estimation: An Efficient Semi-Supervised Deep Neural Network Approach" (CVPR
//! workshops 2018), in Burn 0.22.
//!
//! Seven variants of the paper (appendix tables 6–11) are [`Preset`]s of one [`StereoNetConfig`],
//! built from shared blocks:
//!
//! ```text
//! left, right [B,3,H,W] ── pad ──▶ features (shared tower) ──▶ FeaturePair [B,F,h,w] x2
//!   ──▶ cost volume (concat / correlation, left & right view) [B,C,P,h,w]
//!   ──▶ matching (3D encoder-decoder) ──▶ upsampler (3D deconv) ──▶ cost [B,D,H,W]
//!   ──▶ aggregator (soft argmax / ML-argmax) ──▶ disparity_px [B,1,H,W]
//! ```
//!
//! Tensor names, shapes and padding rules of the weights files are documented in `docs/WEIGHTS.md`.
#![deny(missing_docs)]

pub mod aggregator;
pub mod bottleneck;
pub mod config;
pub mod cost_volume;
pub mod device;
pub mod error;
pub mod features;
pub mod fused;
mod layers;
pub mod mono;
pub mod net;
pub mod train_ops;
pub mod upsampler;
pub mod weights;

pub use config::{AggregatorKind, CostVolumeKind, FeatureTowerKind, Preset, StereoNetConfig};
pub use cost_volume::{CostVolume, View};
pub use device::{device_from_name, device_label, DEVICE_NAMES};
pub use error::ModelError;
pub use features::FeaturePair;
pub use layers::elu;
pub use net::{StereoNet, StereoOutput};
pub use stereodnn_core::{LayerTable, MaxDisparity, FEATURES};
pub use weights::WeightsMeta;
