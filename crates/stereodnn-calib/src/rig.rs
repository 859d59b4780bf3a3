//! The calibrated, unrectified stereo rig: two pinhole cameras with lens distortion and the pose
//! of the second camera relative to the first (OpenCV's `K1 D1 K2 D2 R T`).

use crate::linalg::{det, mat_mul, norm, transpose, Mat3, Vec3, IDENTITY};
use crate::{CalibError, Distortion};
use std::path::{Path, PathBuf};

/// Where values built in code (not read from a file) say they come from in errors.
pub const IN_MEMORY: &str = "<in memory>";

/// An image size in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ImageSize {
    /// Width, px.
    pub width_px: usize,
    /// Height, px.
    pub height_px: usize,
}

/// One camera: the camera matrix `K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]` (pixels) and its lens
/// distortion. As in OpenCV's rectification, the skew `s` is not used.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraModel {
    /// The camera matrix, px.
    pub k: Mat3,
    /// The lens distortion.
    pub distortion: Distortion,
}

impl CameraModel {
    /// Focal length along x, px.
    pub fn fx_px(&self) -> f64 {
        self.k[0][0]
    }

    /// Focal length along y, px.
    pub fn fy_px(&self) -> f64 {
        self.k[1][1]
    }

    /// Principal point x, px.
    pub fn cx_px(&self) -> f64 {
        self.k[0][2]
    }

    /// Principal point y, px.
    pub fn cy_px(&self) -> f64 {
        self.k[1][2]
    }

    /// The normalized, undistorted point seen at pixel `(u, v)`, as `cv::undistortPoints`
    /// computes it (the offset from the principal point times the reciprocal focal length, then
    /// the iteration).
    pub fn undistort_pixel(&self, u_px: f64, v_px: f64, iterations: usize) -> (f64, f64) {
        let x = (u_px - self.cx_px()) * (1.0 / self.fx_px());
        let y = (v_px - self.cy_px()) * (1.0 / self.fy_px());
        self.distortion.undistort(x, y, iterations)
    }

    /// The pixel where the camera sees the normalized point `(x, y)` (distortion applied).
    pub fn project_normalized(&self, x: f64, y: f64) -> (f64, f64) {
        let (xd, yd) = self.distortion.distort(x, y);
        (self.fx_px() * xd + self.cx_px(), self.fy_px() * yd + self.cy_px())
    }
}

/// The names under which a rig's values were found, for errors.
#[derive(Debug, Clone, Copy)]
pub(crate) struct RigKeys {
    pub k1: &'static str,
    pub k2: &'static str,
    pub r: &'static str,
    pub t: &'static str,
}

impl RigKeys {
    pub(crate) const CANONICAL: RigKeys = RigKeys { k1: "K1", k2: "K2", r: "R", t: "T" };
}

/// A calibrated stereo rig before rectification, in OpenCV's convention: a point `X₁` in the
/// first (left) camera's frame is `X₂ = R · X₁ + T` in the second's.
///
/// The unit of `T` is the unit of every depth and of the baseline computed from it: it must be
/// metres for the depth and point-cloud outputs to be in metres.
#[derive(Debug, Clone, PartialEq)]
pub struct StereoRig {
    /// The first (left) camera.
    pub left: CameraModel,
    /// The second (right) camera.
    pub right: CameraModel,
    /// `R`: rotation from the left camera's frame to the right camera's.
    pub right_from_left_rotation: Mat3,
    /// `T`: the left camera's frame origin seen from the right camera, metres.
    pub right_from_left_translation_m: Vec3,
    /// The size of the images the cameras were calibrated at.
    pub size: ImageSize,
}

impl StereoRig {
    /// Checks the rig (camera matrices, rotation, baseline, size) and returns it.
    pub fn new(
        left: CameraModel,
        right: CameraModel,
        right_from_left_rotation: Mat3,
        right_from_left_translation_m: Vec3,
        size: ImageSize,
    ) -> Result<Self, CalibError> {
        let rig = Self { left, right, right_from_left_rotation, right_from_left_translation_m, size };
        rig.validate(Path::new(IN_MEMORY), RigKeys::CANONICAL, "image size")?;
        Ok(rig)
    }

    /// The checks of [`StereoRig::new`], naming `path` and the keys in errors.
    pub(crate) fn validate(&self, path: &Path, keys: RigKeys, size_key: &str) -> Result<(), CalibError> {
        check_camera_matrix(path, keys.k1, &self.left.k)?;
        check_camera_matrix(path, keys.k2, &self.right.k)?;
        check_rotation(path, keys.r, &self.right_from_left_rotation)?;
        let t = &self.right_from_left_translation_m;
        if t.iter().any(|v| !v.is_finite()) {
            return Err(CalibError::BadValue {
                path: path.to_path_buf(),
                key: keys.t.into(),
                message: format!("non-finite value in {t:?}"),
            });
        }
        if norm(t) == 0.0 {
            return Err(CalibError::ZeroBaseline { path: path.to_path_buf(), key: keys.t.into() });
        }
        check_size(path, size_key, self.size)
    }

    /// The distance between the optical centres, in the unit of `T` (metres).
    pub fn baseline_m(&self) -> f64 {
        norm(&self.right_from_left_translation_m)
    }
}

/// Refuses a camera matrix with a non-finite value, a focal length that is not positive, or a
/// last row other than `[0, 0, 1]`.
pub(crate) fn check_camera_matrix(path: &Path, key: &str, k: &Mat3) -> Result<(), CalibError> {
    let bad = |message: String| CalibError::InvalidIntrinsics {
        path: path.to_path_buf(),
        key: key.to_string(),
        message,
    };
    if k.iter().flatten().any(|v| !v.is_finite()) {
        return Err(bad(format!("non-finite value in {k:?}")));
    }
    if k[0][0] <= 0.0 || k[1][1] <= 0.0 {
        return Err(bad(format!("fx = {} and fy = {} must be > 0 px", k[0][0], k[1][1])));
    }
    if k[1][0] != 0.0 || k[2] != [0.0, 0.0, 1.0] {
        return Err(bad(format!("must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {k:?}")));
    }
    Ok(())
}

/// Refuses a matrix that is not a rotation to within 1e-3 (files print 6 to 9 digits):
/// `R Rᵀ = I` and `det R = 1`.
pub(crate) fn check_rotation(path: &Path, key: &str, r: &Mat3) -> Result<(), CalibError> {
    let bad =
        |message: String| CalibError::NotRotation { path: path.to_path_buf(), key: key.to_string(), message };
    if r.iter().flatten().any(|v| !v.is_finite()) {
        return Err(bad(format!("non-finite value in {r:?}")));
    }
    let rrt = mat_mul(r, &transpose(r));
    let off =
        (0..3).flat_map(|i| (0..3).map(move |j| (i, j))).map(|(i, j)| (rrt[i][j] - IDENTITY[i][j]).abs());
    let off = off.fold(0.0f64, f64::max);
    let d = det(r);
    if off > 1e-3 || (d - 1.0).abs() > 1e-3 {
        return Err(bad(format!("R·Rᵀ differs from I by up to {off:.2e}, det R = {d:.6}")));
    }
    Ok(())
}

/// Refuses an empty image size.
pub(crate) fn check_size(path: &Path, key: &str, size: ImageSize) -> Result<(), CalibError> {
    if size.width_px < 2 || size.height_px < 2 {
        return Err(CalibError::BadValue {
            path: path.to_path_buf(),
            key: key.to_string(),
            message: format!("image size {}×{} px: must be at least 2×2", size.width_px, size.height_px),
        });
    }
    Ok(())
}

/// The path of a rig built in code.
pub(crate) fn in_memory() -> PathBuf {
    PathBuf::from(IN_MEMORY)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linalg::rotation_from_vector;

    fn camera(fx: f64) -> CameraModel {
        CameraModel { k: [[fx, 0.0, 320.0], [0.0, fx, 240.0], [0.0, 0.0, 1.0]], distortion: Distortion::NONE }
    }

    const SIZE: ImageSize = ImageSize { width_px: 640, height_px: 480 };

    #[test]
    fn accepts_a_good_rig_and_names_the_key_of_each_fault() {
        let r = rotation_from_vector(&[0.01, 0.02, -0.01]);
        let rig = StereoRig::new(camera(500.0), camera(510.0), r, [-0.1, 0.0, 0.0], SIZE).unwrap();
        assert!((rig.baseline_m() - 0.1).abs() < 1e-15);

        let e = StereoRig::new(camera(0.0), camera(510.0), r, [-0.1, 0.0, 0.0], SIZE).unwrap_err();
        assert!(matches!(&e, CalibError::InvalidIntrinsics { key, .. } if key == "K1"), "{e}");
        let e = StereoRig::new(camera(500.0), camera(f64::NAN), r, [-0.1, 0.0, 0.0], SIZE).unwrap_err();
        assert!(matches!(&e, CalibError::InvalidIntrinsics { key, .. } if key == "K2"), "{e}");
        let e = StereoRig::new(camera(500.0), camera(500.0), r, [0.0; 3], SIZE).unwrap_err();
        assert!(matches!(&e, CalibError::ZeroBaseline { key, .. } if key == "T"), "{e}");
        assert!(e.to_string().contains("<in memory>: key `T`: baseline is 0"), "{e}");
        let scaled = r.map(|row| row.map(|v| v * 1.1));
        let e = StereoRig::new(camera(500.0), camera(500.0), scaled, [-0.1, 0.0, 0.0], SIZE).unwrap_err();
        assert!(matches!(&e, CalibError::NotRotation { key, .. } if key == "R"), "{e}");
        let mirror = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]];
        assert!(StereoRig::new(camera(500.0), camera(500.0), mirror, [-0.1, 0.0, 0.0], SIZE).is_err());
        let tiny = ImageSize { width_px: 1, height_px: 480 };
        assert!(StereoRig::new(camera(500.0), camera(500.0), r, [-0.1, 0.0, 0.0], tiny).is_err());
    }

    #[test]
    fn undistort_pixel_inverts_project_normalized() {
        let mut cam = camera(480.0);
        cam.distortion = Distortion::from_coefficients(&[-0.2, 0.05, 0.001, 0.0005, 0.0]).unwrap();
        let (u, v) = cam.project_normalized(0.2, -0.15);
        let (x, y) = cam.undistort_pixel(u, v, 50);
        assert!((x - 0.2).abs() < 1e-10 && (y + 0.15).abs() < 1e-10);
    }
}
