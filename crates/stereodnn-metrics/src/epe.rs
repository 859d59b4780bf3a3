//! End-point error and bad-N over pixels where both the ground truth and the (raw, not
//! interpolated) estimate are valid.

use serde::Serialize;
use stereodnn_core::DisparityMap;

/// Counters of EPE and bad-1 / bad-3 for one region.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct EpeCounts {
    /// Pixels with valid ground truth and a valid estimate.
    pub pixels: u64,
    /// Sum of `|d_est − d_gt|` over those pixels, px.
    pub sum_abs_err_px: f64,
    /// Pixels with an error above 1 px.
    pub bad_1: u64,
    /// Pixels with an error above 3 px.
    pub bad_3: u64,
}

impl EpeCounts {
    /// Adds another image's counters.
    pub fn add(&mut self, o: &EpeCounts) {
        self.pixels += o.pixels;
        self.sum_abs_err_px += o.sum_abs_err_px;
        self.bad_1 += o.bad_1;
        self.bad_3 += o.bad_3;
    }

    /// Mean absolute disparity error, px.
    pub fn epe_px(&self) -> Option<f64> {
        (self.pixels > 0).then(|| self.sum_abs_err_px / self.pixels as f64)
    }

    /// Percentage of pixels with an error above 1 px.
    pub fn bad_1_pct(&self) -> Option<f64> {
        (self.pixels > 0).then(|| 100.0 * self.bad_1 as f64 / self.pixels as f64)
    }

    /// Percentage of pixels with an error above 3 px.
    pub fn bad_3_pct(&self) -> Option<f64> {
        (self.pixels > 0).then(|| 100.0 * self.bad_3 as f64 / self.pixels as f64)
    }
}

/// Counts EPE and bad-N of `est` against `gt` (same size), limited to `mask` when given.
pub fn epe_counts(est: &DisparityMap, gt: &DisparityMap, mask: Option<&[bool]>) -> EpeCounts {
    let mut c = EpeCounts::default();
    let (e_v, e_ok, g_v, g_ok) = (est.values_px(), est.valid(), gt.values_px(), gt.valid());
    for i in 0..g_v.len() {
        if !g_ok[i] || !e_ok[i] || mask.is_some_and(|m| !m[i]) {
            continue;
        }
        let err = (e_v[i] - g_v[i]).abs();
        c.pixels += 1;
        c.sum_abs_err_px += f64::from(err);
        c.bad_1 += u64::from(err > 1.0);
        c.bad_3 += u64::from(err > 3.0);
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn epe_by_hand() {
        let gt = DisparityMap::new(4, 1, vec![5.0, 5.0, 5.0, 5.0], vec![true, true, true, false]).unwrap();
        let est = DisparityMap::new(4, 1, vec![5.5, 7.0, 0.0, 1.0], vec![true, true, false, true]).unwrap();
        let c = epe_counts(&est, &gt, None);
        assert_eq!((c.pixels, c.bad_1, c.bad_3), (2, 1, 0));
        assert_eq!(c.epe_px(), Some(1.25));
        assert_eq!(c.bad_1_pct(), Some(50.0));
        assert_eq!(epe_counts(&est, &gt, Some(&[false, true, true, true])).epe_px(), Some(2.0));
    }
}
