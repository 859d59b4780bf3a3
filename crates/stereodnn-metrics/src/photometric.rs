//! The paper's image term (Eq. 2) as a check of a left disparity on a pair without truth.
//!
//! The right image is warped into the left view through the estimate, `Ĩ(x, y) = I_r(x − d, y)`
//! (bilinear in x), and compared with the left image by `α (1 − SSIM) / 2 + (1 − α) |I − Ĩ|`,
//! α = 0.85, SSIM on 3×3 windows, per channel and averaged over RGB. A pixel counts when its
//! whole 3×3 window has valid estimates whose sources lie inside the right image, so occluded
//! borders and holes neither help nor hurt. Lower is better; it rewards any disparity that
//! matches, so textureless areas say little: a proxy for accuracy where there is no truth, and
//! for comparing settings of one model, not a benchmark. (`stereodnn_data::check::warp_mae` is a
//! different check: the plain colour difference through a cubic warp, for validating datasets.)

use crate::MetricsError;
use serde::Serialize;
use stereodnn_core::{DisparityMap, ImageRgb};

/// Weight of the SSIM part (the paper's α, Eq. 2); the training loss uses the same.
pub const PHOTO_ALPHA: f64 = 0.85;
/// SSIM constant `c1` (paper, Eq. 5); the training loss uses the same.
pub const SSIM_C1: f64 = 1e-4;
/// SSIM constant `c2` (paper, Eq. 5); the training loss uses the same.
pub const SSIM_C2: f64 = 1e-3;

/// Sum of the per-pixel image term and the number of pixels it covers.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct PhotometricCounts {
    /// Pixels whose 3×3 window was fully reconstructed.
    pub pixels: u64,
    /// Sum of the image term over them.
    pub error_sum: f64,
}

impl PhotometricCounts {
    /// Adds another image's counters.
    pub fn add(&mut self, o: &PhotometricCounts) {
        self.pixels += o.pixels;
        self.error_sum += o.error_sum;
    }

    /// Mean image term (0 = a perfect reconstruction).
    pub fn mean(&self) -> Option<f64> {
        (self.pixels > 0).then(|| self.error_sum / self.pixels as f64)
    }
}

/// The right view warped into the left one through `disp_left`, as planar RGB, and where it is
/// defined: not where the estimate is invalid or its source `x − d` falls outside `[0, W − 1]`.
fn warp_right_to_left(right: &ImageRgb, disp_left: &DisparityMap) -> (ImageRgb, Vec<bool>) {
    let (w, h) = (right.width(), right.height());
    let (values, valid) = (disp_left.values_px(), disp_left.valid());
    let mut warped = right.clone();
    let mut defined = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let src = x as f64 - f64::from(values[i]);
            if !valid[i] || !src.is_finite() || src < 0.0 || src > (w - 1) as f64 {
                continue;
            }
            let x0 = (src.floor() as usize).min(w - 1);
            let x1 = (x0 + 1).min(w - 1);
            let t = (src - x0 as f64) as f32;
            for c in 0..3 {
                let (a, b) = (right.get(c, x0, y), right.get(c, x1, y));
                warped.set(c, x, y, a + (b - a) * t);
            }
            defined[i] = true;
        }
    }
    (warped, defined)
}

/// The image term of `disp_left` (left view, px) on the pair `left`, `right` (all of one size).
pub fn photometric_counts(
    left: &ImageRgb,
    right: &ImageRgb,
    disp_left: &DisparityMap,
) -> Result<PhotometricCounts, MetricsError> {
    let (w, h) = (left.width(), left.height());
    for (what, (ow, oh)) in [
        ("the right image", (right.width(), right.height())),
        ("the disparity", (disp_left.width(), disp_left.height())),
    ] {
        if (ow, oh) != (w, h) {
            return Err(MetricsError::ViewSizeMismatch {
                what,
                width: ow,
                height: oh,
                left_width: w,
                left_height: h,
            });
        }
    }
    let (warped, defined) = warp_right_to_left(right, disp_left);
    let mut counts = PhotometricCounts::default();
    for y in 1..h.saturating_sub(1) {
        for x in 1..w.saturating_sub(1) {
            let window = (0..9).map(|k| (x + k % 3 - 1, y + k / 3 - 1));
            if !window.clone().all(|(xx, yy)| defined[yy * w + xx]) {
                continue;
            }
            let mut term = 0.0;
            for c in 0..3 {
                let (mut sx, mut sy, mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
                for (xx, yy) in window.clone() {
                    let a = f64::from(left.get(c, xx, yy));
                    let b = f64::from(warped.get(c, xx, yy));
                    sx += a;
                    sy += b;
                    sxx += a * a;
                    syy += b * b;
                    sxy += a * b;
                }
                let (mx, my) = (sx / 9.0, sy / 9.0);
                let (vx, vy, cov) = (sxx / 9.0 - mx * mx, syy / 9.0 - my * my, sxy / 9.0 - mx * my);
                let ssim = ((2.0 * mx * my + SSIM_C1) * (2.0 * cov + SSIM_C2))
                    / ((mx * mx + my * my + SSIM_C1) * (vx + vy + SSIM_C2));
                let l1 = (f64::from(left.get(c, x, y)) - f64::from(warped.get(c, x, y))).abs();
                term += PHOTO_ALPHA * (1.0 - ssim) / 2.0 + (1.0 - PHOTO_ALPHA) * l1;
            }
            counts.pixels += 1;
            counts.error_sum += term / 3.0;
        }
    }
    Ok(counts)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A textured image: `value(c, x, y)` of a smooth-plus-hash pattern in [0, 1].
    fn textured(w: usize, h: usize, shift_px: f32) -> ImageRgb {
        let mut data = Vec::with_capacity(3 * w * h);
        for c in 0..3 {
            for y in 0..h {
                for x in 0..w {
                    let u = x as f32 + shift_px;
                    let v = 0.5 + 0.3 * (0.7 * u + 0.4 * y as f32 + c as f32).sin() + 0.15 * (2.3 * u).cos();
                    data.push(v.clamp(0.0, 1.0));
                }
            }
        }
        ImageRgb::from_planar(w, h, data).unwrap()
    }

    #[test]
    fn the_true_disparity_scores_near_zero_and_a_wrong_one_does_not() {
        let (w, h, d) = (40, 12, 3.0);
        // left(x) = right(x − d)  ⇔  right(x) = left(x + d)
        let left = textured(w, h, 0.0);
        let right = textured(w, h, d);
        let truth = DisparityMap::from_dense(w, h, vec![d; w * h]).unwrap();
        let good = photometric_counts(&left, &right, &truth).unwrap();
        // Columns x < d have no source; their windows (and those touching them) are left out.
        assert_eq!(good.pixels, ((w - 2 - 3) * (h - 2)) as u64);
        assert!(good.mean().unwrap() < 1e-9, "{good:?}");
        let wrong = DisparityMap::from_dense(w, h, vec![d + 1.5; w * h]).unwrap();
        let bad = photometric_counts(&left, &right, &wrong).unwrap();
        assert!(bad.mean().unwrap() > 0.05, "{bad:?}");
    }

    #[test]
    fn matches_the_terms_written_out_for_one_window() {
        // A 3×3 pair has one window; constant disparity 0 compares the images directly.
        let left = textured(3, 3, 0.0);
        let right = textured(3, 3, 5.0);
        let zero = DisparityMap::from_dense(3, 3, vec![0.0; 9]).unwrap();
        let got = photometric_counts(&left, &right, &zero).unwrap();
        let mut want = 0.0;
        for c in 0..3 {
            let a: Vec<f64> = left.plane(c).iter().map(|&v| f64::from(v)).collect();
            let b: Vec<f64> = right.plane(c).iter().map(|&v| f64::from(v)).collect();
            let mean = |v: &[f64]| v.iter().sum::<f64>() / 9.0;
            let (ma, mb) = (mean(&a), mean(&b));
            let var_a = a.iter().map(|v| (v - ma).powi(2)).sum::<f64>() / 9.0;
            let var_b = b.iter().map(|v| (v - mb).powi(2)).sum::<f64>() / 9.0;
            let cov = a.iter().zip(&b).map(|(x, y)| (x - ma) * (y - mb)).sum::<f64>() / 9.0;
            let ssim = ((2.0 * ma * mb + SSIM_C1) * (2.0 * cov + SSIM_C2))
                / ((ma * ma + mb * mb + SSIM_C1) * (var_a + var_b + SSIM_C2));
            want += (PHOTO_ALPHA * (1.0 - ssim) / 2.0 + (1.0 - PHOTO_ALPHA) * (a[4] - b[4]).abs()) / 3.0;
        }
        assert_eq!(got.pixels, 1);
        assert!((got.error_sum - want).abs() < 1e-9, "{} vs {want}", got.error_sum);
    }

    #[test]
    fn invalid_estimates_and_sources_outside_the_image_are_left_out() {
        let (w, h) = (10, 5);
        let img = textured(w, h, 0.0);
        let mut disp = DisparityMap::from_dense(w, h, vec![0.0; w * h]).unwrap();
        let all = photometric_counts(&img, &img, &disp).unwrap();
        assert_eq!(all.pixels, ((w - 2) * (h - 2)) as u64);
        disp.set(5, 2, None);
        // Pixel (5, 2) sits in the windows of (4..=6, 1..=3).
        assert_eq!(photometric_counts(&img, &img, &disp).unwrap().pixels, all.pixels - 9);
        disp.set(5, 2, Some(7.0)); // source x = −2
        assert_eq!(photometric_counts(&img, &img, &disp).unwrap().pixels, all.pixels - 9);
    }

    #[test]
    fn fractional_disparities_are_interpolated_linearly_and_sources_past_the_right_edge_left_out() {
        // A horizontal ramp: linear interpolation reconstructs it exactly at any fractional shift.
        let (w, h, d) = (16, 4, 2.25f32);
        let ramp = |shift: f32| {
            let v: Vec<f32> = (0..3 * w * h).map(|i| ((i % w) as f32 + shift) / 32.0).collect();
            ImageRgb::from_planar(w, h, v).unwrap()
        };
        let (left, right) = (ramp(0.0), ramp(d));
        let truth = DisparityMap::from_dense(w, h, vec![d; w * h]).unwrap();
        let c = photometric_counts(&left, &right, &truth).unwrap();
        // Sources x − 2.25 < 0 for x ≤ 2: windows centred at 4..=14 remain.
        assert_eq!(c.pixels, (11 * (h - 2)) as u64);
        assert!(c.mean().unwrap() < 1e-6, "{c:?}");
        // A negative disparity looks right of x; sources past W − 1 (x > 12) are left out, so
        // windows centred at 1..=11 remain.
        let back = DisparityMap::from_dense(w, h, vec![-3.0; w * h]).unwrap();
        assert_eq!(photometric_counts(&left, &left, &back).unwrap().pixels, (11 * (h - 2)) as u64);
    }

    #[test]
    fn refuses_inputs_of_another_size() {
        let img = textured(8, 4, 0.0);
        let small = textured(7, 4, 0.0);
        let disp = DisparityMap::from_dense(8, 4, vec![0.0; 32]).unwrap();
        assert!(matches!(
            photometric_counts(&img, &small, &disp),
            Err(MetricsError::ViewSizeMismatch { what: "the right image", .. })
        ));
        let disp_small = DisparityMap::from_dense(7, 4, vec![0.0; 28]).unwrap();
        let err = photometric_counts(&img, &img, &disp_small).unwrap_err();
        assert_eq!(err.to_string(), "the disparity is 7×4 but the left image is 8×4");
    }
}
