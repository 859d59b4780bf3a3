use thiserror::Error;

/// Errors raised when core values are built from inconsistent parts.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum CoreError {
    /// A buffer's length does not match the dimensions it was given with.
    #[error("{what}: buffer holds {actual} values but {width}×{height} needs {expected}")]
    BufferSize {
        /// What was being built.
        what: &'static str,
        /// Width in pixels.
        width: usize,
        /// Height in pixels.
        height: usize,
        /// Values the dimensions need.
        expected: usize,
        /// Values the buffer holds.
        actual: usize,
    },
    /// Two images that must have the same size do not.
    #[error("{what}: sizes differ ({a_width}×{a_height} vs {b_width}×{b_height})")]
    SizeMismatch {
        /// What was being paired.
        what: &'static str,
        /// Width of the first image.
        a_width: usize,
        /// Height of the first image.
        a_height: usize,
        /// Width of the second image.
        b_width: usize,
        /// Height of the second image.
        b_height: usize,
    },
    /// An image with zero width or height.
    #[error("{what}: empty image ({width}×{height})")]
    Empty {
        /// What was being built.
        what: &'static str,
        /// Width in pixels.
        width: usize,
        /// Height in pixels.
        height: usize,
    },
    /// A network preset name that is not one of [`crate::Preset::ALL`].
    #[error("unknown network preset {name:?} (expected one of: {expected})")]
    UnknownPreset {
        /// The name given.
        name: String,
        /// The valid names, comma separated.
        expected: String,
    },
    /// A maximum disparity the networks cannot be built for (see [`crate::MaxDisparity`]).
    #[error("{input}: max disparity {max_disp_px} px must be an even number from 2 to 2048")]
    InvalidMaxDisparity {
        /// Where the value came from (a flag, a metadata key, a config field).
        input: String,
        /// The value given.
        max_disp_px: usize,
    },
    /// Encoder-decoder widths that describe no network.
    #[error("bottleneck widths {widths:?} must be non-empty and positive")]
    InvalidWidths {
        /// The widths given.
        widths: Vec<usize>,
    },
    /// A calibration value that cannot describe a real stereo rig.
    #[error("calibration: {0}")]
    Calibration(String),
}
