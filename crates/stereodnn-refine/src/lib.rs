//! Edge-aware refinement of a disparity map, independent of the engine that made it.
//!
//! - [`WeightedMedian`]: a weighted median guided by the left image, over one map or pooled from
//!   several [`Vote`]s (the network's map and the mirrored pair's), each tap optionally weighted by
//!   the network's confidence there.
//! - [`SegmentPlanes`]: robust plane fits over the left image's plain colour regions, applied after
//!   the median.
//! - [`OutOfViewFill`]: the left border's strip whose match lies outside the right image, filled
//!   from the first matched pixels of each row.
//! - [`Estimate`]: a map with its confidence, what an engine hands over; [`Estimate::mirrored`]
//!   brings an estimate of the mirrored pair back to the original image.
#![deny(missing_docs)]

pub mod border;
pub mod estimate;
pub mod median;
pub mod planes;

#[cfg(test)]
pub(crate) mod testutil;

pub use border::OutOfViewFill;
pub use estimate::{Estimate, Vote};
pub use median::WeightedMedian;
pub use planes::SegmentPlanes;

use thiserror::Error;

/// A refinement setting out of its range, or maps and a guide that do not fit together.
#[derive(Debug, Error)]
pub enum RefineError {
    /// A setting of a filter is out of its range (the message names the setting and the range).
    #[error("{0}")]
    BadSetting(String),
    /// The maps, their confidences and the guide image differ in size (the message says which).
    #[error("bad input size: {0}")]
    BadSize(String),
}
