//! The official stereo metrics, defined once.
//!
//! | metric | estimate used | pixels | rule |
//! |---|---|---|---|
//! | KITTI D1-bg/fg/all ([`kitti`]) | holes filled by the devkit's `interpolateBackground` | valid gt; bg = `obj_map == 0` | outlier if `|e| > 3 px` and `|e|/|gt| > 5 %` |
//! | density | raw | valid gt | valid estimates / gt pixels |
//! | Middlebury bad-0.5/1/2/4, invalid, totbad, avgerr ([`middlebury`]) | raw, clipped to `[0, max_disp]` | valid gt (∩ mask) | `evaldisp.cpp` |
//! | EPE, bad-1, bad-3 ([`epe`]) | raw | valid gt ∩ valid estimate | mean `|e|`, share of `|e| > N` |
//! | filled EPE ([`epe`]) | holes filled as for D1 | valid gt | mean `|e|`: comparable between sparse and dense methods |
//! | photometric ([`photometric`], no truth needed) | raw | 3×3 windows of valid estimates with sources in view | the paper's image term (Eq. 2) of the warped right view |
//! | left–right inconsistent ([`consistency`], no truth needed) | raw, both views | left pixels whose match is in view | `|d_L(x) − d_R(x − d_L(x))| > 1 px` |
//!
//! Each metric is computed for two regions: **all** (every valid ground-truth pixel, KITTI's
//! "occ"/"All") and **noc** (only pixels of the non-occlusion mask), when a mask is given.
//!
//! **Aggregation.** An [`Evaluator`] keeps integer counts and error sums per image and adds them
//! up; dataset values are ratios of these sums (as the KITTI devkit does), never the mean of
//! per-image ratios. Per-image values are kept too ([`Evaluator::images`]).
#![deny(missing_docs)]

pub mod consistency;
pub mod epe;
pub mod kitti;
pub mod middlebury;
pub mod photometric;

use serde::Serialize;
use stereodnn_core::DisparityMap;

pub use consistency::{lr_consistency_counts, ConsistencyCounts, LR_THRESHOLD_PX};
pub use epe::EpeCounts;
pub use kitti::{interpolate_background, is_d1_outlier, D1Counts};
pub use middlebury::{MiddleburyCounts, MIDDLEBURY_THRESHOLDS_PX};
pub use photometric::{photometric_counts, PhotometricCounts};

/// Errors of the metrics: inputs that cannot be compared.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum MetricsError {
    /// An input does not have the ground truth's size.
    #[error("{what} is {width}×{height} but the ground truth is {gt_width}×{gt_height}")]
    SizeMismatch {
        /// Which input.
        what: &'static str,
        /// Its width.
        width: usize,
        /// Its height.
        height: usize,
        /// Ground-truth width.
        gt_width: usize,
        /// Ground-truth height.
        gt_height: usize,
    },
    /// An input of a photometric check does not have the left image's size.
    #[error("{what} is {width}×{height} but the left image is {left_width}×{left_height}")]
    ViewSizeMismatch {
        /// Which input.
        what: &'static str,
        /// Its width.
        width: usize,
        /// Its height.
        height: usize,
        /// Left image width.
        left_width: usize,
        /// Left image height.
        left_height: usize,
    },
    /// A configuration value that makes no sense.
    #[error("{0}")]
    Config(String),
}

/// Settings of an evaluation.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct EvalConfig {
    /// Middlebury only: valid estimates are clipped to `[0, max_disp_px]` (ground-truth pixels).
    pub max_disp_px: Option<f32>,
}

/// Optional masks of one image, each of the ground truth's size.
#[derive(Debug, Clone, Copy, Default)]
pub struct EvalMasks<'a> {
    /// Non-occlusion mask: `true` where the pixel is visible in both views.
    pub noc: Option<&'a [bool]>,
    /// KITTI object map: `0` = background, `> 0` = foreground.
    pub obj_map: Option<&'a [u8]>,
}

/// All counters of one region of one image (or of a whole dataset).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct RegionCounts {
    /// KITTI D1 counters.
    pub kitti: D1Counts,
    /// Middlebury counters.
    pub middlebury: MiddleburyCounts,
    /// EPE counters.
    pub epe: EpeCounts,
    /// EPE counters of the estimate with its holes filled as for D1 (every gt pixel counts).
    pub epe_filled: EpeCounts,
}

impl RegionCounts {
    /// Adds another image's counters.
    pub fn add(&mut self, o: &RegionCounts) {
        self.kitti.add(&o.kitti);
        self.middlebury.add(&o.middlebury);
        self.epe.add(&o.epe);
        self.epe_filled.add(&o.epe_filled);
    }

    /// The metric values of these counters.
    pub fn summary(&self) -> RegionSummary {
        let m = &self.middlebury;
        RegionSummary {
            d1_bg_pct: self.kitti.d1_bg_pct(),
            d1_fg_pct: self.kitti.d1_fg_pct(),
            d1_all_pct: self.kitti.d1_all_pct(),
            d1_est_pct: self.kitti.d1_est_pct(),
            density_pct: self.kitti.density_pct(),
            epe_px: self.epe.epe_px(),
            epe_filled_px: self.epe_filled.epe_px(),
            bad_1_pct: self.epe.bad_1_pct(),
            bad_3_pct: self.epe.bad_3_pct(),
            mb_bad_0_5_pct: m.bad_pct(0),
            mb_bad_1_pct: m.bad_pct(1),
            mb_bad_2_pct: m.bad_pct(2),
            mb_bad_4_pct: m.bad_pct(3),
            mb_invalid_pct: m.invalid_pct(),
            mb_totbad_0_5_pct: m.total_bad_pct(0),
            mb_totbad_1_pct: m.total_bad_pct(1),
            mb_totbad_2_pct: m.total_bad_pct(2),
            mb_totbad_4_pct: m.total_bad_pct(3),
            mb_avgerr_px: m.avgerr_px(),
        }
    }
}

/// Metric values of one region; `None` where the denominator is zero.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RegionSummary {
    /// KITTI D1 over background pixels, %.
    pub d1_bg_pct: Option<f64>,
    /// KITTI D1 over foreground pixels, %.
    pub d1_fg_pct: Option<f64>,
    /// KITTI D1 over all pixels, %.
    pub d1_all_pct: Option<f64>,
    /// KITTI D1 over the pixels the raw estimate covers, %.
    pub d1_est_pct: Option<f64>,
    /// Valid estimates / ground-truth pixels, %.
    pub density_pct: Option<f64>,
    /// Mean absolute error where both are valid, px.
    pub epe_px: Option<f64>,
    /// Mean absolute error over all valid gt pixels of the estimate with its holes filled as for
    /// D1, px: equal to `epe_px` for a dense estimate, and the figure that compares a sparse one
    /// (SGBM's) with a dense one.
    pub epe_filled_px: Option<f64>,
    /// Share of errors above 1 px where both are valid, %.
    pub bad_1_pct: Option<f64>,
    /// Share of errors above 3 px where both are valid, %.
    pub bad_3_pct: Option<f64>,
    /// Middlebury bad-0.5, %.
    pub mb_bad_0_5_pct: Option<f64>,
    /// Middlebury bad-1, %.
    pub mb_bad_1_pct: Option<f64>,
    /// Middlebury bad-2, %.
    pub mb_bad_2_pct: Option<f64>,
    /// Middlebury bad-4, %.
    pub mb_bad_4_pct: Option<f64>,
    /// Middlebury invalid estimates, %.
    pub mb_invalid_pct: Option<f64>,
    /// Middlebury bad-0.5 + invalid, %.
    pub mb_totbad_0_5_pct: Option<f64>,
    /// Middlebury bad-1 + invalid, %.
    pub mb_totbad_1_pct: Option<f64>,
    /// Middlebury bad-2 + invalid, %.
    pub mb_totbad_2_pct: Option<f64>,
    /// Middlebury bad-4 + invalid, %.
    pub mb_totbad_4_pct: Option<f64>,
    /// Middlebury avgerr, px.
    pub mb_avgerr_px: Option<f64>,
}

/// Counters of one image.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ImageCounts {
    /// The image's name.
    pub name: String,
    /// All valid ground-truth pixels.
    pub all: RegionCounts,
    /// Non-occluded pixels, when a mask was given.
    pub noc: Option<RegionCounts>,
}

/// Metric values of one image or of a dataset.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// Images that went in.
    pub images: usize,
    /// Images that had a non-occlusion mask (the `noc` values cover only these).
    pub noc_images: usize,
    /// Values over all valid ground-truth pixels.
    pub all: RegionSummary,
    /// Values over non-occluded pixels.
    pub noc: Option<RegionSummary>,
}

fn check_size(what: &'static str, len: usize, gt: &DisparityMap) -> Result<(), MetricsError> {
    if len != gt.width() * gt.height() {
        return Err(MetricsError::Config(format!(
            "{what} has {len} pixels but the ground truth is {}×{} = {}",
            gt.width(),
            gt.height(),
            gt.width() * gt.height()
        )));
    }
    Ok(())
}

/// Computes every counter of one image.
pub fn evaluate_image(
    name: &str,
    est: &DisparityMap,
    gt: &DisparityMap,
    masks: &EvalMasks<'_>,
    config: &EvalConfig,
) -> Result<ImageCounts, MetricsError> {
    if (est.width(), est.height()) != (gt.width(), gt.height()) {
        return Err(MetricsError::SizeMismatch {
            what: "estimate",
            width: est.width(),
            height: est.height(),
            gt_width: gt.width(),
            gt_height: gt.height(),
        });
    }
    if let Some(m) = masks.noc {
        check_size("non-occlusion mask", m.len(), gt)?;
    }
    if let Some(o) = masks.obj_map {
        check_size("object map", o.len(), gt)?;
    }
    if let Some(m) = config.max_disp_px {
        if !(m.is_finite() && m > 0.0) {
            return Err(MetricsError::Config(format!("max disparity must be > 0 px, got {m}")));
        }
    }
    let filled = interpolate_background(est);
    let region = |mask: Option<&[bool]>| -> Result<RegionCounts, MetricsError> {
        let gt_region = match mask {
            Some(m) => gt.masked(m).map_err(|e| MetricsError::Config(e.to_string()))?,
            None => gt.clone(),
        };
        Ok(RegionCounts {
            kitti: kitti::d1_counts(&filled, est.valid(), &gt_region, masks.obj_map),
            middlebury: middlebury::middlebury_counts(est, &gt_region, None, config.max_disp_px),
            epe: epe::epe_counts(est, &gt_region, None),
            epe_filled: epe::epe_counts(&filled, &gt_region, None),
        })
    };
    Ok(ImageCounts {
        name: name.to_string(),
        all: region(None)?,
        noc: masks.noc.map(|m| region(Some(m))).transpose()?,
    })
}

/// Brings an estimate at 1/1, 1/2 or 1/4 of the ground truth's resolution to that resolution,
/// as `evaldisp.cpp` does: nearest pixel (`est(x / s, y / s)`) and values times `s`. Returns
/// the factor used; any other ratio is an error.
pub fn match_resolution(
    est: &DisparityMap,
    gt_width: usize,
    gt_height: usize,
) -> Result<(DisparityMap, usize), MetricsError> {
    let (w, h) = (est.width(), est.height());
    let scale = gt_width / w.max(1);
    if !matches!(scale, 1 | 2 | 4) || scale * w != gt_width || scale * h != gt_height {
        return Err(MetricsError::SizeMismatch {
            what: "estimate",
            width: w,
            height: h,
            gt_width,
            gt_height,
        });
    }
    if scale == 1 {
        return Ok((est.clone(), 1));
    }
    let n = gt_width * gt_height;
    let (mut values, mut valid) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for y in 0..gt_height {
        for x in 0..gt_width {
            let i = (y / scale) * w + x / scale;
            values.push(est.values_px()[i] * scale as f32);
            valid.push(est.valid()[i]);
        }
    }
    let up = DisparityMap::new(gt_width, gt_height, values, valid)
        .map_err(|e| MetricsError::Config(e.to_string()))?;
    Ok((up, scale))
}

/// Accumulates images and reports dataset metrics as ratios of sums.
#[derive(Debug, Clone, Default)]
pub struct Evaluator {
    config: EvalConfig,
    images: Vec<ImageCounts>,
    all: RegionCounts,
    noc: RegionCounts,
    noc_images: usize,
}

impl Evaluator {
    /// An empty evaluator.
    pub fn new(config: EvalConfig) -> Self {
        Self { config, ..Default::default() }
    }

    /// Evaluates one image and adds its counters; returns them.
    pub fn add(
        &mut self,
        name: &str,
        est: &DisparityMap,
        gt: &DisparityMap,
        masks: &EvalMasks<'_>,
    ) -> Result<&ImageCounts, MetricsError> {
        let counts = evaluate_image(name, est, gt, masks, &self.config)?;
        self.add_counts(counts);
        Ok(&self.images[self.images.len() - 1])
    }

    /// Adds counters computed elsewhere (e.g. on worker threads).
    pub fn add_counts(&mut self, counts: ImageCounts) {
        self.all.add(&counts.all);
        if let Some(noc) = &counts.noc {
            self.noc.add(noc);
            self.noc_images += 1;
        }
        self.images.push(counts);
    }

    /// The counters of every image added so far.
    pub fn images(&self) -> &[ImageCounts] {
        &self.images
    }

    /// Per-image metric values.
    pub fn image_summary(counts: &ImageCounts) -> Summary {
        Summary {
            images: 1,
            noc_images: usize::from(counts.noc.is_some()),
            all: counts.all.summary(),
            noc: counts.noc.map(|n| n.summary()),
        }
    }

    /// Summed counters over all images: `(all, noc)`.
    pub fn totals(&self) -> (RegionCounts, Option<RegionCounts>) {
        (self.all, (self.noc_images > 0).then_some(self.noc))
    }

    /// Dataset metric values (ratios of the summed counters).
    pub fn summary(&self) -> Summary {
        Summary {
            images: self.images.len(),
            noc_images: self.noc_images,
            all: self.all.summary(),
            noc: (self.noc_images > 0).then(|| self.noc.summary()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map(w: usize, v: &[f32]) -> DisparityMap {
        DisparityMap::new(
            w,
            v.len() / w,
            v.iter().map(|x| x.max(0.0)).collect(),
            v.iter().map(|x| *x >= 0.0).collect(),
        )
        .unwrap()
    }

    #[test]
    fn evaluator_sums_before_dividing() {
        let mut ev = Evaluator::new(EvalConfig::default());
        // Image A: 1 of 2 pixels is an outlier. Image B: 0 of 8.
        let gt_a = map(2, &[10.0, 10.0]);
        let est_a = map(2, &[10.0, 20.0]);
        let gt_b = map(4, &[10.0; 8]);
        ev.add("a", &est_a, &gt_a, &EvalMasks::default()).unwrap();
        let b = ev.add("b", &gt_b, &gt_b, &EvalMasks::default()).unwrap();
        assert_eq!(b.all.kitti.outliers_all, 0);
        let s = ev.summary();
        assert_eq!(s.images, 2);
        assert_eq!(s.all.d1_all_pct, Some(10.0)); // 1/10, not (50 % + 0 %)/2
        assert_eq!(s.all.epe_px, Some(1.0)); // 10 px / 10 px
        assert_eq!(Evaluator::image_summary(&ev.images()[0]).all.d1_all_pct, Some(50.0));
        assert!(s.noc.is_none());
    }

    #[test]
    fn noc_region_and_obj_map() {
        let gt = map(4, &[10.0, 10.0, 10.0, 10.0]);
        let est = map(4, &[20.0, 10.0, 20.0, -1.0]); // hole at x=3 filled with 20 (row extension)
        let noc = [true, true, false, false];
        let obj = [1u8, 0, 0, 0];
        let c = evaluate_image(
            "x",
            &est,
            &gt,
            &EvalMasks { noc: Some(&noc), obj_map: Some(&obj) },
            &EvalConfig::default(),
        )
        .unwrap();
        assert_eq!((c.all.kitti.outliers_all, c.all.kitti.pixels_all), (3, 4));
        assert_eq!((c.all.kitti.outliers_fg, c.all.kitti.pixels_fg), (1, 1));
        assert_eq!(c.all.kitti.density_pct(), Some(75.0));
        let noc = c.noc.unwrap();
        assert_eq!((noc.kitti.outliers_all, noc.kitti.pixels_all), (1, 2));
        assert_eq!((noc.middlebury.evaluated, noc.middlebury.invalid), (2, 0));
        assert_eq!(c.all.middlebury.invalid, 1);
        assert_eq!(c.all.epe.pixels, 3);
    }

    #[test]
    fn size_errors_and_resolution_matching() {
        let gt = map(4, &[8.0; 8]);
        let small = map(2, &[1.0, 2.0]);
        let err =
            evaluate_image("x", &small, &gt, &EvalMasks::default(), &EvalConfig::default()).unwrap_err();
        assert!(err.to_string().contains("2×1 but the ground truth is 4×2"), "{err}");
        let (up, s) = match_resolution(&small, 4, 2).unwrap();
        assert_eq!(s, 2);
        assert_eq!(up.values_px(), &[2.0, 2.0, 4.0, 4.0, 2.0, 2.0, 4.0, 4.0]);
        assert!(match_resolution(&small, 6, 3).is_err());
        assert!(match_resolution(&small, 4, 3).is_err());
        let bad_mask = [true; 3];
        assert!(evaluate_image(
            "x",
            &gt,
            &gt,
            &EvalMasks { noc: Some(&bad_mask), obj_map: None },
            &EvalConfig::default()
        )
        .is_err());
        let cfg = EvalConfig { max_disp_px: Some(-1.0) };
        assert!(evaluate_image("x", &gt, &gt, &EvalMasks::default(), &cfg).is_err());
    }
}
