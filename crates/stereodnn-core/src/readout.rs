//! How a soft-argmax network turns its cost volume into one disparity per pixel.
//!
//! The paper reads disparity out as the expectation over all `D` planes (`Σ d · softmax(−cost)`),
//! which training needs because it is differentiable everywhere. At an object's edge the
//! distribution has two modes, foreground and background, and the full expectation lands between
//! them: a disparity that belongs to neither surface, a D1 outlier and a "flying pixel" in the
//! point cloud. Taking the expectation only around the most probable plane keeps sub-pixel
//! precision on each surface and picks one of the two at edges (Chen et al., "On the over-smoothing
//! problem of CNN based disparity estimation", ICCV 2019, call this a single-modal weighted
//! average). It needs no retraining.

use std::fmt;

use serde::{Deserialize, Serialize};

/// The soft-argmax readout. ML-argmax networks regress disparity directly and have no readout.
/// In JSON: `{"kind": "full"}` or `{"kind": "peak", "radius_px": 6}`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Readout {
    /// The expectation over all `D` planes: the paper's soft argmax, and what training uses.
    Full,
    /// The expectation over the planes within `radius_px` of the most probable one (the first, on a
    /// tie), renormalized. `radius_px = 0` is the plain argmax; `radius_px ≥ D − 1` is [`Readout::Full`].
    Peak {
        /// Half-width of the window, in disparity planes (pixels at network resolution).
        radius_px: usize,
    },
}

impl Readout {
    /// Radius of the default readout, in planes: the best of 1, 2, 3, 4, 6 and 8 on our synthetic
    /// validation set (64 pairs at 384×192, D = 64) with the embedded small model; 4 to 8 are
    /// within 0.05 points of D1 of each other.
    pub const DEFAULT_RADIUS_PX: usize = 6;

    /// What the commands (`infer`, `demo`, `eval`, `export-onnx`) use unless told otherwise. Not a
    /// `Default`: the runtime's `Network` and training configs start from [`Readout::Full`], the
    /// network as trained.
    pub const DEFAULT: Readout = Readout::Peak { radius_px: Readout::DEFAULT_RADIUS_PX };

    /// Half-width in planes of the window around the least-cost plane, of a cost with `planes`
    /// planes: every plane for [`Readout::Full`].
    pub fn window_radius_px(self, planes: usize) -> usize {
        match self {
            Readout::Full => planes,
            Readout::Peak { radius_px } => radius_px.min(planes),
        }
    }
}

impl fmt::Display for Readout {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Readout::Full => f.write_str("full soft argmax"),
            Readout::Peak { radius_px } => write!(f, "soft argmax within ±{radius_px} px of the peak"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_is_the_peak_readout_with_its_named_radius() {
        assert_eq!(Readout::DEFAULT, Readout::Peak { radius_px: Readout::DEFAULT_RADIUS_PX });
        assert_eq!(Readout::DEFAULT.to_string(), "soft argmax within ±6 px of the peak");
        assert_eq!(Readout::Full.to_string(), "full soft argmax");
        assert_eq!((Readout::Full.window_radius_px(9), Readout::DEFAULT.window_radius_px(9)), (9, 6));
        assert_eq!(Readout::DEFAULT.window_radius_px(4), 4);
    }

    #[test]
    fn json_names_the_kind_and_the_radius() {
        let peak = serde_json::to_string(&Readout::Peak { radius_px: 4 }).unwrap();
        assert_eq!(peak, r#"{"kind":"peak","radius_px":4}"#);
        assert_eq!(serde_json::to_string(&Readout::Full).unwrap(), r#"{"kind":"full"}"#);
        assert_eq!(serde_json::from_str::<Readout>(&peak).unwrap(), Readout::Peak { radius_px: 4 });
    }
}
