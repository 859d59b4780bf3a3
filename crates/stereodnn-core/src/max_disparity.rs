//! The maximum disparity `D` a network is built for, validated once.

use std::fmt;

use crate::CoreError;

/// Maximum disparity `D` in pixels at network input resolution (disparities `0..D−1`).
///
/// The rule, from the networks' structure: the cost volume has `D/2` half-resolution planes, so
/// `D` is even and at least 2 (one plane). No larger multiple is needed: the planes are padded up to
/// a multiple of `2^S` for the `S` stride-2 stages ([`crate::preset::volume_planes`]) and the
/// upsampled cost is cut back to `D` planes. At most [`MaxDisparity::LIMIT_PX`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct MaxDisparity(usize);

impl MaxDisparity {
    /// Largest maximum disparity accepted, px: beyond any real rig at the image sizes this tool
    /// handles, and small enough that a weights file claiming more cannot make the ML-argmax reader
    /// allocate `D × D` kernels of hundreds of GB.
    pub const LIMIT_PX: usize = 2048;

    /// `max_disp_px` checked against the rule; `input` names where the value came from (a flag, a
    /// metadata key) for the error.
    pub fn new(max_disp_px: usize, input: &str) -> Result<Self, CoreError> {
        if max_disp_px < 2 || !max_disp_px.is_multiple_of(2) || max_disp_px > Self::LIMIT_PX {
            return Err(CoreError::InvalidMaxDisparity { input: input.to_string(), max_disp_px });
        }
        Ok(Self(max_disp_px))
    }

    /// The value in pixels.
    pub fn px(self) -> usize {
        self.0
    }
}

impl fmt::Display for MaxDisparity {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.0.fmt(f)
    }
}

impl From<MaxDisparity> for usize {
    fn from(d: MaxDisparity) -> usize {
        d.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn even_values_from_2_to_the_limit_only() {
        for ok in [2, 4, 96, 136, MaxDisparity::LIMIT_PX] {
            assert_eq!(MaxDisparity::new(ok, "t").unwrap().px(), ok);
        }
        for bad in [0, 1, 7, 95, MaxDisparity::LIMIT_PX + 2, 100_000] {
            let err = MaxDisparity::new(bad, "--max-disp").unwrap_err().to_string();
            assert!(err.contains("--max-disp") && err.contains(&bad.to_string()), "{err}");
        }
    }
}
