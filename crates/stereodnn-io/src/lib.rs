//! Readers and writers for stereo data, each with a typed error naming the file and the problem.
//!
//! Every writer goes through [`atomic::write_atomic`]: the bytes land in a temporary file beside
//! the target, which is renamed over it only when complete, so a crash never leaves half a file.
#![deny(missing_docs)]

pub mod atomic;
pub mod calib;
pub mod disparity;
mod error;
pub mod image_io;
pub mod kitti_png;
pub mod masks;
pub mod middlebury_png;
pub mod npy;
pub mod pfm;
pub mod progress;

pub use disparity::{read_disparity, read_disparity_with_format, DisparityFormat, DisparityHint};
pub use error::IoError;
pub use image_io::{read_image, read_stereo_pair, rgb_from_dynamic, write_rgb_png};
pub use kitti_png::{read_kitti_disparity, write_kitti_disparity};
