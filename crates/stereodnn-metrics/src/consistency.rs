//! Left–right consistency of a pair of disparity maps, a check that needs no truth.
//!
//! A left pixel `x` with disparity `d_L(x)` matches the right pixel `x − d_L(x)` (rounded to the
//! nearest pixel, as OpenCV's `disp12MaxDiff` check does); the pixel is *inconsistent* when the
//! right view's disparity there differs from `d_L(x)` by more than [`LR_THRESHOLD_PX`]. Pixels
//! whose match falls outside the right image, or where either map has no value, are not checked.
//! Occlusions are inconsistent by nature (a few percent of a typical frame), so the fraction is a
//! signal to compare two estimates of one pair, not a share of errors.

use crate::MetricsError;
use serde::Serialize;
use stereodnn_core::DisparityMap;

/// Largest disagreement between the two views, px, that still counts as consistent.
pub const LR_THRESHOLD_PX: f32 = 1.0;

/// Checked and inconsistent pixels of the left view.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct ConsistencyCounts {
    /// Left pixels whose match lies in the right image and has a value.
    pub checked: u64,
    /// Of those, the pixels where the views disagree by more than the threshold.
    pub inconsistent: u64,
}

impl ConsistencyCounts {
    /// Adds another image's counters.
    pub fn add(&mut self, o: &ConsistencyCounts) {
        self.checked += o.checked;
        self.inconsistent += o.inconsistent;
    }

    /// Inconsistent share of the checked pixels, %.
    pub fn inconsistent_pct(&self) -> Option<f64> {
        (self.checked > 0).then(|| 100.0 * self.inconsistent as f64 / self.checked as f64)
    }
}

/// Counts the left pixels of `disp_left` that `disp_right` contradicts by more than
/// `threshold_px` (both maps in px, of one size).
pub fn lr_consistency_counts(
    disp_left: &DisparityMap,
    disp_right: &DisparityMap,
    threshold_px: f32,
) -> Result<ConsistencyCounts, MetricsError> {
    let (w, h) = (disp_left.width(), disp_left.height());
    if (disp_right.width(), disp_right.height()) != (w, h) {
        return Err(MetricsError::ViewSizeMismatch {
            what: "the right disparity",
            width: disp_right.width(),
            height: disp_right.height(),
            left_width: w,
            left_height: h,
        });
    }
    if !(threshold_px.is_finite() && threshold_px >= 0.0) {
        return Err(MetricsError::Config(format!("consistency threshold {threshold_px} px must be ≥ 0")));
    }
    let mut counts = ConsistencyCounts::default();
    for y in 0..h {
        for x in 0..w {
            let Some(dl) = disp_left.get(x, y) else { continue };
            let xr = (x as f32 - dl).round();
            if !(xr >= 0.0 && xr <= (w - 1) as f32) {
                continue;
            }
            let Some(dr) = disp_right.get(xr as usize, y) else { continue };
            counts.checked += 1;
            counts.inconsistent += u64::from((dl - dr).abs() > threshold_px);
        }
    }
    Ok(counts)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map(w: usize, h: usize, f: impl Fn(usize, usize) -> f32) -> DisparityMap {
        let values = (0..h).flat_map(|y| (0..w).map(move |x| (x, y))).map(|(x, y)| f(x, y)).collect();
        DisparityMap::from_dense(w, h, values).unwrap()
    }

    #[test]
    fn agreeing_views_are_consistent_and_out_of_view_pixels_are_not_checked() {
        // A fronto-parallel plane at 3 px: every left pixel with x ≥ 3 matches inside the right image.
        let (w, h) = (10, 2);
        let left = map(w, h, |_, _| 3.0);
        let c = lr_consistency_counts(&left, &left, LR_THRESHOLD_PX).unwrap();
        assert_eq!(c, ConsistencyCounts { checked: (7 * h) as u64, inconsistent: 0 });
        assert_eq!(c.inconsistent_pct(), Some(0.0));
    }

    #[test]
    fn a_disagreement_counts_only_beyond_the_threshold() {
        let (w, h) = (10, 1);
        let left = map(w, h, |_, _| 2.0);
        // The right view agrees to 1 px at its pixels 0..4 and is off by 1.5 px from pixel 4 on;
        // left pixels 2..=9 match right pixels 0..=7: 4 agree, 4 do not.
        let right = map(w, h, |x, _| if x < 4 { 3.0 } else { 3.5 });
        let c = lr_consistency_counts(&left, &right, LR_THRESHOLD_PX).unwrap();
        assert_eq!(c, ConsistencyCounts { checked: 8, inconsistent: 4 });
        assert_eq!(c.inconsistent_pct(), Some(50.0));
        let loose = lr_consistency_counts(&left, &right, 2.0).unwrap();
        assert_eq!(loose.inconsistent, 0);
    }

    #[test]
    fn holes_are_skipped_and_sizes_must_agree() {
        let left = DisparityMap::new(3, 1, vec![0.0, 0.0, 0.0], vec![true, false, true]).unwrap();
        let right = DisparityMap::new(3, 1, vec![0.0, 0.0, 5.0], vec![true, true, false]).unwrap();
        let c = lr_consistency_counts(&left, &right, LR_THRESHOLD_PX).unwrap();
        assert_eq!(c, ConsistencyCounts { checked: 1, inconsistent: 0 });
        assert_eq!(ConsistencyCounts::default().inconsistent_pct(), None);
        let small = map(2, 1, |_, _| 0.0);
        assert!(matches!(
            lr_consistency_counts(&left, &small, 1.0),
            Err(MetricsError::ViewSizeMismatch { .. })
        ));
        assert!(lr_consistency_counts(&left, &left, f32::NAN).is_err());
    }
}
