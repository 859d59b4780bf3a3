//! Core types shared by every stereodnn crate.
//!
//! Nothing here depends on a training framework: images, rectified stereo pairs, disparity maps
//! with an explicit validity mask, the calibration that turns disparity into metric depth, and the
//! names and structure of the paper's network presets, and how a soft-argmax network's cost volume
//! is read out as disparity.
//!
//! Conventions used everywhere in the project:
//! - images are planar RGB `f32` in `[0, 1]`, channel-major (`[3, H, W]`);
//! - disparity is in pixels of the image it belongs to, positive, with
//!   `left(x, y) ≈ right(x − d_left(x, y), y)`;
//! - depth is `depth_m = focal_px · baseline_m / (disparity_px + doffs_px)`.
#![deny(missing_docs)]

mod calib;
mod disparity;
mod error;
mod image;
mod max_disparity;
pub mod network;
pub mod preset;
pub mod process;
mod readout;
pub mod report;
pub mod table5;
pub mod weights_format;

pub use calib::StereoCalibration;
pub use disparity::{DisparityMap, View};
pub use error::CoreError;
pub use image::{ImageRgb, StereoPair};
pub use max_disparity::MaxDisparity;
pub use network::{Architecture, LayerTable, FEATURES};
pub use preset::Preset;
pub use readout::Readout;
pub use report::error_line;
