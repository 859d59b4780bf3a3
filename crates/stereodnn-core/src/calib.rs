use crate::CoreError;
use serde::{Deserialize, Serialize};

/// What a rectified stereo rig needs to turn disparity into metric depth.
///
/// `doffs_px` is the difference of the principal points (`cx_right − cx_left`, Middlebury's
/// `doffs`); it is zero for KITTI's rectified cameras.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StereoCalibration {
    /// Focal length of the rectified cameras, in pixels.
    pub focal_px: f64,
    /// Principal point x of the left camera, in pixels.
    pub cx_px: f64,
    /// Principal point y of the left camera, in pixels.
    pub cy_px: f64,
    /// Distance between the optical centres, in metres.
    pub baseline_m: f64,
    /// `cx_right − cx_left`, in pixels.
    pub doffs_px: f64,
}

impl StereoCalibration {
    /// Checks that the values describe a real rig (finite, positive focal length and baseline).
    pub fn new(
        focal_px: f64,
        cx_px: f64,
        cy_px: f64,
        baseline_m: f64,
        doffs_px: f64,
    ) -> Result<Self, CoreError> {
        let c = Self { focal_px, cx_px, cy_px, baseline_m, doffs_px };
        c.validate()?;
        Ok(c)
    }

    /// Checks the invariants of [`StereoCalibration::new`].
    pub fn validate(&self) -> Result<(), CoreError> {
        let all = [self.focal_px, self.cx_px, self.cy_px, self.baseline_m, self.doffs_px];
        if all.iter().any(|v| !v.is_finite()) {
            return Err(CoreError::Calibration(format!("non-finite value in {self:?}")));
        }
        if self.focal_px <= 0.0 {
            return Err(CoreError::Calibration(format!(
                "focal length must be > 0 px, got {}",
                self.focal_px
            )));
        }
        if self.baseline_m <= 0.0 {
            return Err(CoreError::Calibration(format!("baseline must be > 0 m, got {}", self.baseline_m)));
        }
        Ok(())
    }

    /// Depth in metres of a disparity in pixels; `None` where the disparity (plus `doffs`) is
    /// not positive, i.e. at infinity or invalid.
    #[inline]
    pub fn depth_m(&self, disparity_px: f32) -> Option<f32> {
        let d = f64::from(disparity_px) + self.doffs_px;
        (d > 0.0 && disparity_px.is_finite()).then(|| (self.focal_px * self.baseline_m / d) as f32)
    }

    /// Disparity in pixels of a point at `depth_m`.
    #[inline]
    pub fn disparity_px(&self, depth_m: f64) -> f64 {
        self.focal_px * self.baseline_m / depth_m - self.doffs_px
    }

    /// The same rig seen through images resized by `factor` (e.g. 0.5 for half resolution).
    pub fn scaled(&self, factor: f64) -> Self {
        Self {
            focal_px: self.focal_px * factor,
            cx_px: self.cx_px * factor,
            cy_px: self.cy_px * factor,
            baseline_m: self.baseline_m,
            doffs_px: self.doffs_px * factor,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_and_disparity_are_inverse() {
        let c = StereoCalibration::new(721.5, 609.6, 172.9, 0.5327, 0.0).unwrap();
        let d = c.disparity_px(10.0);
        assert!((c.depth_m(d as f32).unwrap() - 10.0).abs() < 1e-4);
        assert_eq!(c.depth_m(0.0), None);
    }

    #[test]
    fn rejects_bad_values() {
        assert!(StereoCalibration::new(0.0, 1.0, 1.0, 0.5, 0.0).is_err());
        assert!(StereoCalibration::new(700.0, 1.0, 1.0, -0.5, 0.0).is_err());
        assert!(StereoCalibration::new(f64::NAN, 1.0, 1.0, 0.5, 0.0).is_err());
    }
}
