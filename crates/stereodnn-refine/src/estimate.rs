//! One estimate of a view's disparity with the network's confidence in it: what an engine hands
//! to the refinement, and how an estimate of the mirrored pair is brought back to the original.

use stereodnn_core::DisparityMap;

/// One estimate of a view's disparity, with the network's confidence in it where known: per pixel,
/// in [0, 1], row-major like the map (the probability mass of the readout's window, which the
/// runtime's soft argmax computes in the same pass as the disparity).
#[derive(Debug, Clone, Copy)]
pub struct Vote<'a> {
    /// The estimate.
    pub disparity: &'a DisparityMap,
    /// Its confidence per pixel; `None` weighs every pixel alike.
    pub confidence: Option<&'a [f32]>,
}

/// An owned estimate of a view's disparity and, where the network gives one, its confidence (as in
/// [`Vote`]): what the runtime's `Engine::infer_view_with_confidence` returns, and what the
/// commands build from any other engine's map.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// The disparity.
    pub disparity: DisparityMap,
    /// Its confidence per pixel, row-major; `None` where the network has none (ML-argmax).
    pub confidence: Option<Vec<f32>>,
}

impl Estimate {
    /// This estimate as one vote of [`crate::WeightedMedian::apply_votes`].
    pub fn vote(&self) -> Vote<'_> {
        Vote { disparity: &self.disparity, confidence: self.confidence.as_deref() }
    }

    /// The estimate of the first `width` columns (the image before a right-border extension).
    pub fn first_columns(self, width: usize) -> Estimate {
        let full = self.disparity.width();
        let disparity = self.disparity.first_columns(width);
        let kept = disparity.width();
        let confidence =
            self.confidence.map(|c| c.chunks_exact(full).flat_map(|r| &r[..kept]).copied().collect());
        Estimate { disparity, confidence }
    }

    /// The estimate mirrored left-right, its confidence with it: how an estimate of the mirrored
    /// pair is brought back to the original image.
    pub fn mirrored(mut self) -> Estimate {
        let width = self.disparity.width();
        for row in self.confidence.iter_mut().flat_map(|m| m.chunks_exact_mut(width)) {
            row.reverse();
        }
        Estimate { disparity: self.disparity.mirrored(), confidence: self.confidence }
    }
}
