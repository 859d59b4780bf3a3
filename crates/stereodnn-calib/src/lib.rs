//! Stereo rectification of unrectified pairs from one's own calibrated camera.
//!
//! A calibrated stereo rig ([`StereoRig`]: `K1 D1 K2 D2 R T` and the image size, OpenCV's
//! convention `X₂ = R · X₁ + T`) is read from an OpenCV `cv::FileStorage` file (YAML or JSON) or
//! from a pair of ROS `camera_info` files ([`CalibratedRig::read_opencv`],
//! [`CalibratedRig::read_ros`]), rectified as OpenCV 5.1's
//! `cv2.stereoRectify(…, flags=CALIB_ZERO_DISPARITY, alpha=0)` does ([`stereo_rectify`]), and
//! turned into per-pixel maps ([`RectifyMap`], OpenCV's `initUndistortRectifyMap`) through which
//! raw images are remapped bilinearly ([`StereoRectifier`]). The result feeds the network as a
//! rectified pair, and depth as a [`stereodnn_core::StereoCalibration`].
//!
//! Units: pixels for the camera matrices and images; the unit of `T` is the unit of the baseline
//! and of every depth, and must be metres for the outputs to be in metres.
#![deny(missing_docs)]

mod distortion;
mod error;
mod formats;
pub mod linalg;
mod rectify;
mod remap;
mod rig;

pub use distortion::{Distortion, SUPPORTED_COUNTS, UNDISTORT_ITERATIONS};
pub use error::CalibError;
pub use rectify::{stereo_rectify, Rectification, RectificationSummary};
pub use remap::{bilinear_black, RectifyMap, StereoRectifier};
pub use rig::{CameraModel, ImageSize, StereoRig, IN_MEMORY};

use formats::node::Document;
use std::path::{Path, PathBuf};
use stereodnn_core::StereoCalibration;

/// How the rectification of an OpenCV calibration is computed (the `method` of the summary).
pub const METHOD_OPENCV: &str = "OpenCV 5.1 stereoRectify (Bouguet), CALIB_ZERO_DISPARITY, alpha 0";
/// How the rectification of a ROS pair is obtained (the `method` of the summary).
pub const METHOD_ROS: &str = "ROS camera_info rectification_matrix and projection_matrix, as given";

/// A calibration read from its file(s), with its rectification: everything needed to rectify a
/// raw pair and to turn disparity into depth.
#[derive(Debug, Clone)]
pub struct CalibratedRig {
    /// The calibration file (the left one for ROS), named in errors.
    pub path: PathBuf,
    /// The key of the image size in the file, named in size errors.
    pub size_key: String,
    /// The left camera.
    pub left: CameraModel,
    /// The right camera.
    pub right: CameraModel,
    /// The rig with its extrinsics (OpenCV files; ROS files carry only the rectification).
    pub rig: Option<StereoRig>,
    /// The rectification.
    pub rectification: Rectification,
    /// How the rectification was obtained ([`METHOD_OPENCV`] or [`METHOD_ROS`]).
    pub method: &'static str,
}

impl CalibratedRig {
    /// A rig built in code, rectified as OpenCV does.
    pub fn from_rig(rig: StereoRig) -> Result<Self, CalibError> {
        let path = PathBuf::from(IN_MEMORY);
        rig.validate(&path, rig::RigKeys::CANONICAL, "image size")?;
        Self::rectified(rig, path, "image size".into())
    }

    fn rectified(rig: StereoRig, path: PathBuf, size_key: String) -> Result<Self, CalibError> {
        let rectification = rectify::stereo_rectify_named(&rig, &path)?;
        Ok(Self {
            path,
            size_key,
            left: rig.left,
            right: rig.right,
            rig: Some(rig),
            rectification,
            method: METHOD_OPENCV,
        })
    }

    /// Reads an OpenCV `cv::FileStorage` stereo calibration (YAML, JSON if the file starts with
    /// `{`): `K1 D1 K2 D2 R T` (also `M1`/`M2` or `cameraMatrix1`/`cameraMatrix2`,
    /// `distCoeffs1`/`distCoeffs2`), the size from `image_width`/`image_height`, `width`/`height`
    /// or a `[w, h]` `imageSize`/`image_size`; checks it and rectifies it.
    pub fn read_opencv(path: &Path) -> Result<Self, CalibError> {
        let doc = Document::read(path)?;
        let (rig, size_key) = formats::opencv::read(&doc)?;
        Self::rectified(rig, doc.path, size_key.into())
    }

    /// Reads a left and a right ROS `camera_info` YAML file and uses their own rectification and
    /// projection matrices (as ROS `image_proc` does).
    pub fn read_ros(left: &Path, right: &Path) -> Result<Self, CalibError> {
        let (left_doc, right_doc) = (Document::read(left)?, Document::read(right)?);
        let (left_cam, right_cam, rectification) = formats::ros::read_pair(&left_doc, &right_doc)?;
        Ok(Self {
            path: left_doc.path,
            size_key: "image_width".into(),
            left: left_cam,
            right: right_cam,
            rig: None,
            rectification,
            method: METHOD_ROS,
        })
    }

    /// One OpenCV file, or two ROS files (left, then right).
    pub fn read(paths: &[PathBuf]) -> Result<Self, CalibError> {
        match paths {
            [one] => Self::read_opencv(one),
            [left, right] => Self::read_ros(left, right),
            _ => Err(CalibError::BadValue {
                path: PathBuf::from(IN_MEMORY),
                key: "stereo calibration".into(),
                message: format!(
                    "{} files given: one OpenCV file or two ROS camera_info files (left, right)",
                    paths.len()
                ),
            }),
        }
    }

    /// The size of the raw and the rectified images.
    pub fn size(&self) -> ImageSize {
        self.rectification.size
    }

    /// Refuses an image (named by `image`, e.g. its file) of another size than the calibration's.
    pub fn check_image_size(&self, image: &str, width_px: usize, height_px: usize) -> Result<(), CalibError> {
        let size = self.size();
        if (width_px, height_px) == (size.width_px, size.height_px) {
            return Ok(());
        }
        Err(CalibError::ImageSize {
            path: self.path.clone(),
            key: self.size_key.clone(),
            expected_width_px: size.width_px,
            expected_height_px: size.height_px,
            image: image.to_string(),
            width_px,
            height_px,
        })
    }

    /// Both cameras' undistort-rectify maps.
    pub fn rectifier(&self) -> Result<StereoRectifier, CalibError> {
        StereoRectifier::new(&self.left, &self.right, &self.rectification, &self.path)
    }

    /// The rectified rig for depth (see [`Rectification::stereo_calibration`]).
    pub fn stereo_calibration(&self) -> Result<StereoCalibration, CalibError> {
        self.rectification.stereo_calibration(&self.path)
    }

    /// What `rectification.json` holds.
    pub fn summary(&self) -> RectificationSummary {
        self.rectification.summary(self.method)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rig() -> StereoRig {
        let k = [[480.0, 0.0, 160.0], [0.0, 480.0, 120.0], [0.0, 0.0, 1.0]];
        let cam =
            CameraModel { k, distortion: Distortion::from_coefficients(&[-0.1, 0.01, 0.0, 0.0]).unwrap() };
        let r = linalg::rotation_from_vector(&[0.0, 0.01, 0.0]);
        StereoRig::new(cam, cam, r, [-0.08, 0.0, 0.0], ImageSize { width_px: 320, height_px: 240 }).unwrap()
    }

    #[test]
    fn files_are_read_by_count_and_sizes_checked() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("stereo.yaml");
        std::fs::write(&path, rig().to_opencv_yaml()).unwrap();
        let calib = CalibratedRig::read(std::slice::from_ref(&path)).unwrap();
        assert_eq!(calib.rig.as_ref(), Some(&rig()));
        assert_eq!(calib.rectification, CalibratedRig::from_rig(rig()).unwrap().rectification);
        calib.check_image_size("left.png", 320, 240).unwrap();
        let e = calib.check_image_size("left.png", 640, 480).unwrap_err().to_string();
        assert!(e.contains("left.png: 640×480 px") && e.contains("320×240 px (key `image_width`)"), "{e}");
        let s = calib.summary();
        assert_eq!(s.method, METHOD_OPENCV);
        let json = serde_json::to_value(&s).unwrap();
        for key in
            ["focal_px", "baseline_m", "width", "height", "cx_px", "cy_px", "R1", "R2", "P1", "P2", "Q"]
        {
            assert!(json.get(key).is_some(), "{key}");
        }
        let sc = calib.stereo_calibration().unwrap();
        assert!((sc.baseline_m - 0.08).abs() < 1e-12 && sc.focal_px == s.focal_px);
        let maps = calib.rectifier().unwrap();
        assert_eq!(maps.left_map().map_x_px().len(), 320 * 240);

        let missing = dir.path().join("nope.yaml");
        let e = CalibratedRig::read(&[missing]).unwrap_err();
        assert!(matches!(e, CalibError::Io { .. }), "{e}");
        assert!(CalibratedRig::read(&[]).is_err());
    }
}
