//! Middlebury metrics, as the SDK's `evaldisp.cpp` computes them.
//!
//! - Pixels with unknown ground truth are skipped; with a mask, only mask pixels count (`n`).
//! - A valid estimate is clipped to `[0, max_disp]` (to `[0, ∞)` without a maximum).
//! - `badX = 100 · #(|d − gt| > X) / n` over valid estimates, for X ∈ {0.5, 1, 2, 4};
//!   invalid estimates are counted apart (`invalid = 100 · #invalid / n`) and added into
//!   `totbad = badX + invalid`.
//! - `avgerr = Σ|d − gt| / (n − #invalid)` (mean over the valid estimates; the SDK's 2014 rule).
//!
//! The SDK sums the absolute errors in `float`; here the sum is `f64` (same value up to the
//! SDK's rounding). An estimate at a lower resolution is brought to the ground truth's with
//! [`crate::match_resolution`] (nearest pixel, values times the factor), as the SDK does.

use serde::Serialize;
use stereodnn_core::DisparityMap;

/// The error thresholds of the Middlebury table, in pixels.
pub const MIDDLEBURY_THRESHOLDS_PX: [f32; 4] = [0.5, 1.0, 2.0, 4.0];

/// evaldisp's counters for one region.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct MiddleburyCounts {
    /// Evaluated pixels `n` (known ground truth, inside the mask).
    pub evaluated: u64,
    /// Evaluated pixels with an invalid estimate.
    pub invalid: u64,
    /// Valid estimates with an error above each of [`MIDDLEBURY_THRESHOLDS_PX`].
    pub bad: [u64; 4],
    /// Sum of absolute errors over valid estimates, px.
    pub sum_abs_err_px: f64,
}

impl MiddleburyCounts {
    /// Adds another image's counters.
    pub fn add(&mut self, o: &MiddleburyCounts) {
        self.evaluated += o.evaluated;
        self.invalid += o.invalid;
        for (a, b) in self.bad.iter_mut().zip(o.bad) {
            *a += b;
        }
        self.sum_abs_err_px += o.sum_abs_err_px;
    }

    /// `badX` in percent for threshold index `i` of [`MIDDLEBURY_THRESHOLDS_PX`].
    pub fn bad_pct(&self, i: usize) -> Option<f64> {
        (self.evaluated > 0).then(|| 100.0 * self.bad[i] as f64 / self.evaluated as f64)
    }

    /// Invalid estimates in percent.
    pub fn invalid_pct(&self) -> Option<f64> {
        (self.evaluated > 0).then(|| 100.0 * self.invalid as f64 / self.evaluated as f64)
    }

    /// `badX + invalid` in percent.
    pub fn total_bad_pct(&self, i: usize) -> Option<f64> {
        (self.evaluated > 0).then(|| 100.0 * (self.bad[i] + self.invalid) as f64 / self.evaluated as f64)
    }

    /// Mean absolute error over valid estimates, px.
    pub fn avgerr_px(&self) -> Option<f64> {
        let n = self.evaluated - self.invalid;
        (n > 0).then(|| self.sum_abs_err_px / n as f64)
    }
}

/// Counts evaldisp's statistics of `est` against `gt` (same size, checked by the caller);
/// `mask` limits the evaluated pixels; `max_disp_px` clips valid estimates from above.
pub fn middlebury_counts(
    est: &DisparityMap,
    gt: &DisparityMap,
    mask: Option<&[bool]>,
    max_disp_px: Option<f32>,
) -> MiddleburyCounts {
    let mut c = MiddleburyCounts::default();
    let (e_v, e_ok, g_v, g_ok) = (est.values_px(), est.valid(), gt.values_px(), gt.valid());
    for i in 0..g_v.len() {
        if !g_ok[i] || mask.is_some_and(|m| !m[i]) {
            continue;
        }
        c.evaluated += 1;
        if !e_ok[i] {
            c.invalid += 1;
            continue;
        }
        let d = e_v[i].min(max_disp_px.unwrap_or(f32::INFINITY)).max(0.0);
        let err = (d - g_v[i]).abs();
        c.sum_abs_err_px += f64::from(err);
        for (b, t) in c.bad.iter_mut().zip(MIDDLEBURY_THRESHOLDS_PX) {
            *b += u64::from(err > t);
        }
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn evaldisp_by_hand() {
        // gt:   10   10   10   10   unknown  10
        // est:  10.4 11.5 inv  30   5        -3 (clipped to 0: err 10)
        let gt = DisparityMap::new(
            6,
            1,
            vec![10.0, 10.0, 10.0, 10.0, 0.0, 10.0],
            vec![true, true, true, true, false, true],
        )
        .unwrap();
        let est = DisparityMap::new(
            6,
            1,
            vec![10.4, 11.5, 0.0, 30.0, 5.0, -3.0],
            vec![true, true, false, true, true, true],
        )
        .unwrap();
        // max_disp 20 clips 30 to 20: err 10.
        let c = middlebury_counts(&est, &gt, None, Some(20.0));
        assert_eq!(c.evaluated, 5);
        assert_eq!(c.invalid, 1);
        assert_eq!(c.bad, [3, 3, 2, 2]); // errors 0.4, 1.5, 10, 10
        assert!((c.sum_abs_err_px - 21.9).abs() < 1e-5);
        assert_eq!(c.bad_pct(1), Some(60.0));
        assert_eq!(c.invalid_pct(), Some(20.0));
        assert_eq!(c.total_bad_pct(2), Some(60.0));
        assert!((c.avgerr_px().unwrap() - 21.9 / 4.0).abs() < 1e-5);
        // Without a maximum the 30 stays: err 20; a mask keeps only the first two pixels.
        let c = middlebury_counts(&est, &gt, None, None);
        assert!((c.sum_abs_err_px - 31.9).abs() < 1e-5);
        let mask = [true, true, false, false, false, false];
        let c = middlebury_counts(&est, &gt, Some(&mask), None);
        assert_eq!((c.evaluated, c.invalid, c.bad), (2, 0, [1, 1, 0, 0]));
        assert_eq!(MiddleburyCounts::default().avgerr_px(), None);
    }
}
