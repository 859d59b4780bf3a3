//! What an evaluation gives: the protocol it follows, each image's outcome and the model's
//! report over the dataset (types shared by the run, the per-image sinks and the report).

use serde::Serialize;
use std::fmt::Display;
use stereodnn_metrics::{ImageCounts, PhotometricCounts, RegionCounts, Summary};

/// Which benchmark's table and conventions an evaluation follows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Protocol {
    /// KITTI 2015 / 2012: D1-bg / fg / all over noc and all pixels, density, EPE; predictions are
    /// quantised to the benchmark's 1/256 px PNG steps (when [`EvalOptions::quantize_kitti`]).
    Kitti,
    /// Middlebury: bad-0.5 / 1 / 2 / 4, invalid and avgerr at ground-truth resolution, clipped to
    /// `[0, ndisp]`.
    Middlebury,
    /// Dense synthetic truth (SceneFlow, our synthetic sets): EPE, bad-1 / 3, D1-all.
    Dense,
}

impl Protocol {
    /// Name of the metric images are ranked by (worst first).
    pub fn primary_metric(self) -> &'static str {
        match self {
            Protocol::Kitti => "D1-all % (all)",
            Protocol::Middlebury => "bad-2 % (noc if masked)",
            Protocol::Dense => "EPE px (all)",
        }
    }

    /// The ranking value of an image or a dataset (higher is worse): KITTI's D1-all over all
    /// pixels, Middlebury's bad-2 over non-occluded pixels (all without a mask), EPE otherwise.
    pub fn primary(self, s: &Summary) -> Option<f64> {
        match self {
            Protocol::Kitti => s.all.d1_all_pct,
            Protocol::Middlebury => s.noc.as_ref().unwrap_or(&s.all).mb_bad_2_pct,
            Protocol::Dense => s.all.epe_px,
        }
    }

    /// The tie-breaking value (higher is worse): EPE over all pixels for KITTI and Middlebury,
    /// D1-all for dense truth.
    pub fn secondary(self, s: &Summary) -> Option<f64> {
        match self {
            Protocol::Kitti | Protocol::Middlebury => s.all.epe_px,
            Protocol::Dense => s.all.d1_all_pct,
        }
    }
}

impl Display for Protocol {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Protocol::Kitti => "kitti",
            Protocol::Middlebury => "middlebury",
            Protocol::Dense => "dense",
        })
    }
}

/// The outcome of one image.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ImageResult {
    /// Index in the dataset.
    pub index: usize,
    /// Sample name.
    pub name: String,
    /// Width of the image (and of the evaluated prediction), px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// Time of the predictor call alone, ms.
    pub time_ms: f64,
    /// Middlebury clip used for this image, px (ground-truth resolution).
    pub max_disp_px: Option<f32>,
    /// Metric values; `None` without ground truth (e.g. KITTI testing).
    pub summary: Option<Summary>,
    /// The counts behind them.
    pub counts: Option<ImageCounts>,
    /// The paper's image term of the prediction ([`stereodnn_metrics::photometric`]); needs no
    /// truth, so it is there for every image.
    pub photometric: PhotometricCounts,
}

impl ImageResult {
    /// The ranking value of this image under `protocol` ([`Protocol::primary`]).
    pub fn primary(&self, protocol: Protocol) -> Option<f64> {
        self.summary.as_ref().and_then(|s| protocol.primary(s))
    }
}

/// The outcome of one model over a dataset.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelReport {
    /// Model name as shown in tables.
    pub model: String,
    /// Dataset name.
    pub dataset: String,
    /// Conventions used.
    pub protocol: Protocol,
    /// Factor the inputs were resized by before the predictor ([`EvalOptions::scale`]).
    pub scale: f64,
    /// Predictions quantised to KITTI's PNG steps.
    pub quantized_kitti: bool,
    /// Images run through the predictor.
    pub images_run: usize,
    /// Images with ground truth (scored).
    pub images_scored: usize,
    /// Mean time of a predictor call, ms.
    pub mean_time_ms: f64,
    /// Dataset values: ratios of the summed counts.
    pub summary: Summary,
    /// Summed counts over all valid ground-truth pixels.
    pub totals_all: RegionCounts,
    /// Summed counts over non-occluded pixels (images with a mask).
    pub totals_noc: Option<RegionCounts>,
    /// Mean photometric error over every image (ratio of the summed counts).
    pub photometric: Option<f64>,
    /// The summed photometric counts.
    pub totals_photometric: PhotometricCounts,
    /// One entry per image, in evaluation order.
    pub images: Vec<ImageResult>,
}

/// What images are ranked by when none has truth.
pub const PHOTOMETRIC_METRIC: &str = "photometric error (no truth)";

impl ModelReport {
    /// Without any truth, images are ranked by their photometric error instead.
    pub fn ranks_by_photometric(&self) -> bool {
        self.images_scored == 0
    }

    /// The name of the ranking value ([`ModelReport::rank_value`]).
    pub fn ranked_by(&self) -> &'static str {
        if self.ranks_by_photometric() {
            PHOTOMETRIC_METRIC
        } else {
            self.protocol.primary_metric()
        }
    }

    /// The value image `i` is ranked by (higher is worse): [`Protocol::primary`], or the
    /// photometric error when no image has truth.
    pub fn rank_value(&self, i: usize) -> Option<f64> {
        let r = &self.images[i];
        if self.ranks_by_photometric() {
            r.photometric.mean()
        } else {
            r.primary(self.protocol)
        }
    }

    /// Indices into [`ModelReport::images`], worst first by [`ModelReport::rank_value`], then
    /// [`Protocol::secondary`], then name; images without a value (no truth) last.
    pub fn worst_first(&self) -> Vec<usize> {
        use std::cmp::Ordering;
        let mut order: Vec<usize> = (0..self.images.len()).collect();
        let p = self.protocol;
        let key = |i: usize| {
            let s = self.images[i].summary.as_ref();
            (self.rank_value(i), s.and_then(|s| p.secondary(s)))
        };
        // Descending, `None` after every value.
        let desc = |x: Option<f64>, y: Option<f64>| match (x, y) {
            (Some(x), Some(y)) => y.total_cmp(&x),
            (Some(_), None) => Ordering::Less,
            (None, Some(_)) => Ordering::Greater,
            (None, None) => Ordering::Equal,
        };
        order.sort_by(|&a, &b| {
            let ((pa, sa), (pb, sb)) = (key(a), key(b));
            desc(pa, pb)
                .then_with(|| desc(sa, sb))
                .then_with(|| self.images[a].name.cmp(&self.images[b].name))
        });
        order
    }
}
