//! What runs after the network: the weighted median over its estimate (alone or pooled with the
//! mirrored pair's), then plane fits over plain regions.

use crate::PredictError;
use stereodnn_core::{DisparityMap, ImageRgb};
use stereodnn_refine::{Estimate, OutOfViewFill, SegmentPlanes, WeightedMedian};

/// A refinement of the network's left disparity, engine-independent.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Refinement {
    /// The filter.
    pub filter: WeightedMedian,
    /// Whether the mirrored pair's estimate votes too (a second network run).
    pub mirrored_pair: bool,
    /// The plane fits over plain segments that follow the filter, if any.
    pub planes: Option<SegmentPlanes>,
    /// The fill of the left border's out-of-view strip, last, if any.
    pub border: Option<OutOfViewFill>,
}

impl Refinement {
    /// The default of the commands (`median`): the median over the network's estimate, the
    /// plane fits, then the out-of-view fill. Chosen by accuracy per second on the six real
    /// validation pairs (docs/RESULTS.md): pooling the mirrored pair's estimate runs the network
    /// twice for 0.18 points of mean D1 (3.39 → 3.21 %).
    pub const DEFAULT: Self = Self {
        filter: WeightedMedian::DEFAULT_UNWEIGHTED,
        mirrored_pair: false,
        planes: Some(SegmentPlanes::DEFAULT),
        border: Some(OutOfViewFill::DEFAULT),
    };

    /// Whether the filter weighs votes by the network's confidence (so the estimates need it).
    pub fn uses_confidence(&self) -> bool {
        self.filter.confidence_exponent() > 0.0
    }

    /// The refined map of the network's `raw` left estimate; `mirrored` computes the mirrored
    /// pair's estimate, called only when this refinement pools it.
    pub fn apply(
        &self,
        raw: &Estimate,
        left: &ImageRgb,
        mirrored: impl FnOnce() -> Result<Estimate, PredictError>,
    ) -> Result<DisparityMap, PredictError> {
        let filtered = if self.mirrored_pair {
            let second = mirrored()?;
            self.filter.apply_votes(&[raw.vote(), second.vote()], left)?
        } else {
            self.filter.apply_votes(&[raw.vote()], left)?
        };
        let planed = match &self.planes {
            Some(planes) => planes.apply(&filtered, left)?,
            None => filtered,
        };
        match &self.border {
            Some(fill) => Ok(fill.apply(&planed)?),
            None => Ok(planed),
        }
    }

    /// How a refinement (or none) reads in messages.
    pub fn label(refine: Option<Refinement>) -> String {
        refine.map_or_else(|| "none".to_string(), |m| m.to_string())
    }
}

impl std::fmt::Display for Refinement {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.filter)?;
        if self.mirrored_pair {
            write!(f, " pooled with the mirrored pair's estimate")?;
        }
        if let Some(planes) = &self.planes {
            write!(f, ", then {planes}")?;
        }
        if let Some(fill) = &self.border {
            write!(f, ", then {fill}")?;
        }
        Ok(())
    }
}
