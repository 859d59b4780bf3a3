//! KITTI 2015 stereo metrics, as the devkit's `evaluate_scene_flow.cpp` computes them.
//!
//! - The estimate's holes are filled first ([`interpolate_background`]).
//! - A pixel with valid ground truth is a D1 outlier when `|d_gt − d_est| > 3 px` **and**
//!   `|d_gt − d_est| / |d_gt| > 5 %` ([`is_d1_outlier`]).
//! - Counts are kept for background (`obj_map == 0`), foreground (`> 0`) and all pixels, and again
//!   for the pixels where the original (uninterpolated) estimate was valid; density is
//!   `valid estimated pixels / ground-truth pixels`.
//! - Over a dataset the counts are summed and divided at the end (ratio of sums).
//!
//! Estimates are used as given: no quantisation to the 1/256 px steps of the PNG format, and a
//! valid negative estimate stays valid (a KITTI PNG cannot hold one; the devkit would never see it).

use serde::Serialize;
use stereodnn_core::DisparityMap;

/// Absolute threshold of a D1 outlier, in pixels.
pub const D1_ABS_THRESH_PX: f32 = 3.0;
/// Relative threshold of a D1 outlier (fraction of the true disparity).
pub const D1_REL_THRESH: f32 = 0.05;

/// The devkit's outlier test. Evaluated like the C++ (`float` differences, compared against the
/// `double` thresholds), so pixels exactly at a threshold fall the same way.
#[inline]
pub fn is_d1_outlier(d_est_px: f32, d_gt_px: f32) -> bool {
    let err = (d_gt_px - d_est_px).abs();
    f64::from(err) > f64::from(D1_ABS_THRESH_PX) && f64::from(err / d_gt_px.abs()) > 0.05
}

/// Fills the invalid pixels of an estimate exactly as the devkit's
/// `DisparityImage::interpolateBackground`:
/// 1. in each row, a run of invalid pixels with a valid pixel on both sides (so not touching
///    the left or right border) takes the **smaller** of those two neighbours;
/// 2. then, in each row, the pixels left of the first valid pixel take its value and the pixels
///    right of the last valid pixel take that one's value;
/// 3. then, in each column, the same extension up and down.
///
/// Rows without any valid pixel are therefore filled only above the first and below the last
/// row that has one; an empty row **between** two such rows stays invalid (as in the devkit,
/// which then compares its `-1` marker, see [`d1_counts`]). An estimate with no valid pixel
/// stays all invalid.
pub fn interpolate_background(est: &DisparityMap) -> DisparityMap {
    let (w, h) = (est.width(), est.height());
    let mut d = est.values_px().to_vec();
    let mut ok = est.valid().to_vec();
    for y in 0..h {
        let row = y * w;
        // 1. Interior gaps: the minimum of the two bounding valid values.
        let mut count = 0usize;
        for x in 0..w {
            if ok[row + x] {
                if count >= 1 {
                    let (x1, x2) = (x - count, x - 1);
                    if x1 > 0 {
                        let fill = d[row + x1 - 1].min(d[row + x2 + 1]);
                        for xc in x1..=x2 {
                            d[row + xc] = fill;
                            ok[row + xc] = true;
                        }
                    }
                }
                count = 0;
            } else {
                count += 1;
            }
        }
        // 2. Extend the first and last valid value to the borders.
        if let Some(first) = (0..w).find(|&x| ok[row + x]) {
            for x in 0..first {
                d[row + x] = d[row + first];
                ok[row + x] = true;
            }
        }
        if let Some(last) = (0..w).rev().find(|&x| ok[row + x]) {
            for x in last + 1..w {
                d[row + x] = d[row + last];
                ok[row + x] = true;
            }
        }
    }
    // 3. Columns, up then down.
    for x in 0..w {
        if let Some(first) = (0..h).find(|&y| ok[y * w + x]) {
            for y in 0..first {
                d[y * w + x] = d[first * w + x];
                ok[y * w + x] = true;
            }
        }
        if let Some(last) = (0..h).rev().find(|&y| ok[y * w + x]) {
            for y in last + 1..h {
                d[y * w + x] = d[last * w + x];
                ok[y * w + x] = true;
            }
        }
    }
    // Same size as the input, so this cannot fail; fall back to the input for safety.
    DisparityMap::new(w, h, d, ok).unwrap_or_else(|_| est.clone())
}

/// D1 counts of one region (`noc` or all), as the devkit's twelve numbers plus density.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct D1Counts {
    /// Outliers among background ground-truth pixels.
    pub outliers_bg: u64,
    /// Background ground-truth pixels.
    pub pixels_bg: u64,
    /// Outliers among foreground ground-truth pixels.
    pub outliers_fg: u64,
    /// Foreground ground-truth pixels.
    pub pixels_fg: u64,
    /// Outliers among all ground-truth pixels.
    pub outliers_all: u64,
    /// All ground-truth pixels.
    pub pixels_all: u64,
    /// Outliers among ground-truth pixels where the original estimate is valid.
    pub outliers_est: u64,
    /// Ground-truth pixels where the original estimate is valid.
    pub pixels_est: u64,
}

fn pct(num: u64, den: u64) -> Option<f64> {
    (den > 0).then(|| 100.0 * num as f64 / den as f64)
}

impl D1Counts {
    /// Adds another image's counts (dataset aggregation is a ratio of sums).
    pub fn add(&mut self, o: &D1Counts) {
        self.outliers_bg += o.outliers_bg;
        self.pixels_bg += o.pixels_bg;
        self.outliers_fg += o.outliers_fg;
        self.pixels_fg += o.pixels_fg;
        self.outliers_all += o.outliers_all;
        self.pixels_all += o.pixels_all;
        self.outliers_est += o.outliers_est;
        self.pixels_est += o.pixels_est;
    }

    /// D1-bg in percent (`None` without background pixels).
    pub fn d1_bg_pct(&self) -> Option<f64> {
        pct(self.outliers_bg, self.pixels_bg)
    }

    /// D1-fg in percent.
    pub fn d1_fg_pct(&self) -> Option<f64> {
        pct(self.outliers_fg, self.pixels_fg)
    }

    /// D1-all in percent.
    pub fn d1_all_pct(&self) -> Option<f64> {
        pct(self.outliers_all, self.pixels_all)
    }

    /// D1 over the pixels the estimate covers, in percent.
    pub fn d1_est_pct(&self) -> Option<f64> {
        pct(self.outliers_est, self.pixels_est)
    }

    /// Density: ground-truth pixels with a valid original estimate, in percent.
    pub fn density_pct(&self) -> Option<f64> {
        pct(self.pixels_est, self.pixels_all)
    }
}

/// Counts D1 outliers of `est_filled` (already interpolated) against `gt`; `est_valid` is the
/// validity of the estimate **before** interpolation; `obj_map` (0 = background) defaults to
/// all background. All buffers must have `gt`'s size (the caller checks).
pub fn d1_counts(
    est_filled: &DisparityMap,
    est_valid: &[bool],
    gt: &DisparityMap,
    obj_map: Option<&[u8]>,
) -> D1Counts {
    let mut c = D1Counts::default();
    let (est, gt_v, gt_ok) = (est_filled.values_px(), gt.values_px(), gt.valid());
    for i in 0..gt_v.len() {
        if !gt_ok[i] {
            continue;
        }
        // An estimate with no valid pixel stays invalid after interpolation; the devkit then
        // reads its -1 marker as the disparity.
        let d_est = if est_filled.valid()[i] { est[i] } else { -1.0 };
        let err = is_d1_outlier(d_est, gt_v[i]);
        let fg = obj_map.is_some_and(|o| o[i] != 0);
        if fg {
            c.outliers_fg += u64::from(err);
            c.pixels_fg += 1;
        } else {
            c.outliers_bg += u64::from(err);
            c.pixels_bg += 1;
        }
        c.outliers_all += u64::from(err);
        c.pixels_all += 1;
        if est_valid[i] {
            c.outliers_est += u64::from(err);
            c.pixels_est += 1;
        }
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map(w: usize, h: usize, v: &[f32]) -> DisparityMap {
        // Negative entries mark invalid pixels, like the devkit's -1.
        DisparityMap::new(w, h, v.iter().map(|x| x.max(0.0)).collect(), v.iter().map(|x| *x >= 0.0).collect())
            .unwrap()
    }

    fn values(d: &DisparityMap) -> Vec<f32> {
        d.values_px().iter().zip(d.valid()).map(|(v, ok)| if *ok { *v } else { -1.0 }).collect()
    }

    #[test]
    fn outlier_rule_needs_both_thresholds() {
        assert!(!is_d1_outlier(10.0, 13.0)); // 3 px: not > 3
        assert!(is_d1_outlier(10.0, 13.5)); // 3.5 px and 26 %
        assert!(!is_d1_outlier(100.0, 104.0)); // 4 px but 3.8 %
        assert!(is_d1_outlier(100.0, 106.0)); // 6 px and 5.7 %
        assert!(is_d1_outlier(-1.0, 50.0));
    }

    #[test]
    fn interpolation_by_hand() {
        // Row 0: interior gap between 5 and 3 takes min = 3; the leading gap is not interior and
        // is extended from the first valid value (5); the trailing gap from the last (2).
        // Row 1: no valid pixel, and between two rows that have some: the column pass only
        // extends above the first and below the last valid row, so the devkit leaves it invalid.
        // Row 2: a gap between 4 and 6 takes 4.
        let est = map(
            7,
            3,
            &[
                -1.0, 5.0, -1.0, -1.0, 3.0, 2.0, -1.0, //
                -1.0, -1.0, -1.0, -1.0, -1.0, -1.0, -1.0, //
                4.0, -1.0, 6.0, 6.0, 6.0, 6.0, 6.0,
            ],
        );
        let filled = interpolate_background(&est);
        assert_eq!(
            values(&filled),
            vec![
                5.0, 5.0, 3.0, 3.0, 3.0, 2.0, 2.0, //
                -1.0, -1.0, -1.0, -1.0, -1.0, -1.0, -1.0, //
                4.0, 4.0, 6.0, 6.0, 6.0, 6.0, 6.0,
            ]
        );
        // Column extension goes up first, so a top empty row takes the row below.
        let est = map(2, 2, &[-1.0, -1.0, 7.0, -1.0]);
        assert_eq!(values(&interpolate_background(&est)), vec![7.0, 7.0, 7.0, 7.0]);
        // Nothing valid: nothing to interpolate from.
        let est = map(2, 1, &[-1.0, -1.0]);
        assert_eq!(values(&interpolate_background(&est)), vec![-1.0, -1.0]);
    }

    #[test]
    fn counts_by_hand() {
        // gt:  10 10 10 | 100 100 -   (one invalid gt pixel)
        // est: 10 20  - |  90 104 50  (one hole at x=2 -> filled with min(20, 90) = 20)
        let gt = map(6, 1, &[10.0, 10.0, 10.0, 100.0, 100.0, -1.0]);
        let est = map(6, 1, &[10.0, 20.0, -1.0, 90.0, 104.0, 50.0]);
        let filled = interpolate_background(&est);
        assert_eq!(values(&filled), vec![10.0, 20.0, 20.0, 90.0, 104.0, 50.0]);
        let obj = [0u8, 0, 0, 1, 1, 1];
        let c = d1_counts(&filled, est.valid(), &gt, Some(&obj));
        // Outliers: x=1 (10 px, 100 %), x=2 (filled 20), x=3 (10 px, 10 %); x=4 is 4 %.
        assert_eq!(
            c,
            D1Counts {
                outliers_bg: 2,
                pixels_bg: 3,
                outliers_fg: 1,
                pixels_fg: 2,
                outliers_all: 3,
                pixels_all: 5,
                outliers_est: 2,
                pixels_est: 4,
            }
        );
        assert_eq!(c.d1_all_pct(), Some(60.0));
        assert_eq!(c.density_pct(), Some(80.0));
        let mut total = c;
        total.add(&D1Counts { pixels_all: 5, pixels_bg: 5, pixels_est: 5, ..Default::default() });
        assert_eq!(total.d1_all_pct(), Some(30.0)); // ratio of sums, not mean of 60 % and 0 %
        assert_eq!(D1Counts::default().d1_fg_pct(), None);
    }
}
