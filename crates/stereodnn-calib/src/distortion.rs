//! Lens distortion: OpenCV's radial-tangential ("plumb bob") model and its rational extension,
//! applied to normalized image coordinates (`x = (u − cx) / fx`, `y = (v − cy) / fy`).

/// Distortion coefficients `k1 k2 p1 p2 k3 k4 k5 k6` in OpenCV's order; a file's 4 or 5
/// coefficients are padded with zeros (the plumb-bob model), 8 are the rational model.
///
/// With `r² = x² + y²`, a normalized point `(x, y)` is seen at
/// `x_d = x · k_r + 2 p1 x y + p2 (r² + 2x²)`, `y_d = y · k_r + p1 (r² + 2y²) + 2 p2 x y`,
/// `k_r = (1 + k1 r² + k2 r⁴ + k3 r⁶) / (1 + k4 r² + k5 r⁴ + k6 r⁶)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Distortion {
    coeffs: [f64; 8],
    count: usize,
}

/// The coefficient counts OpenCV's `stereoRectify` and `initUndistortRectifyMap` accept that this
/// crate supports (OpenCV also takes 12 and 14: thin-prism and tilted-sensor terms).
pub const SUPPORTED_COUNTS: [usize; 4] = [0, 4, 5, 8];

impl Distortion {
    /// No distortion.
    pub const NONE: Distortion = Distortion { coeffs: [0.0; 8], count: 0 };

    /// The coefficients as a file lists them (0, 4, 5 or 8 of them); `None` for another count.
    pub fn from_coefficients(values: &[f64]) -> Option<Self> {
        if !SUPPORTED_COUNTS.contains(&values.len()) {
            return None;
        }
        let mut coeffs = [0.0; 8];
        coeffs[..values.len()].copy_from_slice(values);
        Some(Self { coeffs, count: values.len() })
    }

    /// The coefficients as given (without the padding).
    pub fn coefficients(&self) -> &[f64] {
        &self.coeffs[..self.count]
    }

    /// All eight coefficients, `k1 k2 p1 p2 k3 k4 k5 k6`, zero where not given.
    pub fn padded(&self) -> [f64; 8] {
        self.coeffs
    }

    /// Whether every coefficient is zero (or none was given).
    pub fn is_zero(&self) -> bool {
        self.coeffs.iter().all(|c| *c == 0.0)
    }

    /// Where the lens shows the normalized point `(x, y)`: the distorted normalized point.
    #[inline]
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let [k1, k2, p1, p2, k3, k4, k5, k6] = self.coeffs;
        let (x2, y2) = (x * x, y * y);
        let r2 = x2 + y2;
        let xy2 = 2.0 * x * y;
        let kr = (1.0 + ((k3 * r2 + k2) * r2 + k1) * r2) / (1.0 + ((k6 * r2 + k5) * r2 + k4) * r2);
        (x * kr + p1 * xy2 + p2 * (r2 + 2.0 * x2), y * kr + p1 * (r2 + 2.0 * y2) + p2 * xy2)
    }

    /// The normalized point the lens shows at the distorted normalized point `(xd, yd)`, by
    /// OpenCV's fixed-point iteration (`cv::undistortPoints`, which runs 5 iterations by default
    /// and falls back to the distorted point where the radial factor turns negative).
    pub fn undistort(&self, xd: f64, yd: f64, iterations: usize) -> (f64, f64) {
        let [k1, k2, p1, p2, k3, k4, k5, k6] = self.coeffs;
        let (mut x, mut y) = (xd, yd);
        for _ in 0..iterations {
            let r2 = x * x + y * y;
            let icdist = (1.0 + ((k6 * r2 + k5) * r2 + k4) * r2) / (1.0 + ((k3 * r2 + k2) * r2 + k1) * r2);
            if icdist < 0.0 {
                return (xd, yd);
            }
            let dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
            let dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
            x = (xd - dx) * icdist;
            y = (yd - dy) * icdist;
        }
        (x, y)
    }
}

/// OpenCV's default iteration count of `cv::undistortPoints`.
pub const UNDISTORT_ITERATIONS: usize = 5;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_other_than_0_4_5_8_are_refused() {
        for n in [1, 2, 3, 6, 7, 9, 12, 14] {
            assert!(Distortion::from_coefficients(&vec![0.0; n]).is_none(), "{n}");
        }
        let d = Distortion::from_coefficients(&[0.1, 0.2, 0.3, 0.4]).unwrap();
        assert_eq!(d.padded(), [0.1, 0.2, 0.3, 0.4, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(d.coefficients().len(), 4);
        assert!(Distortion::NONE.is_zero());
    }

    #[test]
    fn distort_matches_the_textbook_formula() {
        // The naive reference: the model written out term by term.
        let (k1, k2, p1, p2, k3) = (-0.28, 0.09, 0.001, -0.002, -0.01);
        let d = Distortion::from_coefficients(&[k1, k2, p1, p2, k3]).unwrap();
        let (x, y) = (0.31, -0.22);
        let r2: f64 = x * x + y * y;
        let radial = 1.0 + k1 * r2 + k2 * r2.powi(2) + k3 * r2.powi(3);
        let want_x = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let want_y = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        let (gx, gy) = d.distort(x, y);
        assert!((gx - want_x).abs() < 1e-15 && (gy - want_y).abs() < 1e-15);
    }

    #[test]
    fn undistort_inverts_distort() {
        let models = [
            Distortion::from_coefficients(&[-0.25, 0.08, 0.001, -0.0015, 0.0]).unwrap(),
            Distortion::from_coefficients(&[0.2, -0.05, -0.001, 0.001]).unwrap(),
            Distortion::from_coefficients(&[0.1, 0.01, 0.0005, 0.0, 0.001, 0.05, 0.002, 0.0]).unwrap(),
        ];
        for d in models {
            for (x, y) in [(0.0, 0.0), (0.1, -0.05), (-0.3, 0.2), (0.4, 0.3)] {
                let (xd, yd) = d.distort(x, y);
                // Five iterations are OpenCV's default and are only approximate far out; many
                // iterations converge.
                let (ux, uy) = d.undistort(xd, yd, 60);
                assert!((ux - x).abs() < 1e-9 && (uy - y).abs() < 1e-9, "{d:?} ({x}, {y}) → ({ux}, {uy})");
                let (ux5, uy5) = d.undistort(xd, yd, UNDISTORT_ITERATIONS);
                assert!((ux5 - x).abs() < 2e-3 && (uy5 - y).abs() < 2e-3);
            }
        }
    }
}
