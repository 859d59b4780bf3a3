//! Visualization: disparity colour maps (KITTI's and the paper's), the KITTI error map, depth,
//! point clouds (binary PLY) and bird's-eye views of them.
//!
//! Everything returns plain buffers (interleaved RGB8, `[H, W, 3]`) so that callers choose how
//! to write them; the writers here go through `stereodnn_io::atomic`.
#![deny(missing_docs)]

pub mod canvas;
pub mod chart;
pub mod cloud;
pub mod colormap;
pub mod depth;
pub mod error_map;
pub mod topdown;

pub use cloud::{encode_ply, point_cloud_from_disparity, write_ply, PointCloud};
pub use colormap::{colorize, default_max_disp, kitti_rgb, paper_rgb, Colormap};
pub use depth::{depth_from_disparity, encode_depth_values, write_depth_png};
pub use error_map::kitti_error_image;
pub use topdown::{render_topdown, TopDownConfig, TopDownView};

/// Errors of the visualization functions.
#[derive(Debug, thiserror::Error)]
pub enum VizError {
    /// Writing an output failed.
    #[error(transparent)]
    Io(#[from] stereodnn_io::IoError),
    /// An input does not have the disparity map's size.
    #[error("{what} is {width}×{height} but the disparity map is {disp_width}×{disp_height}")]
    SizeMismatch {
        /// Which input.
        what: &'static str,
        /// Its width.
        width: usize,
        /// Its height.
        height: usize,
        /// Disparity width.
        disp_width: usize,
        /// Disparity height.
        disp_height: usize,
    },
    /// Inconsistent arguments.
    #[error("{0}")]
    Config(String),
}
