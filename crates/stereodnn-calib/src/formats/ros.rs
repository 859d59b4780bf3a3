//! ROS `camera_info` YAML files (`camera_calibration`'s output), one per camera. As ROS's
//! `image_proc` does, the files' own rectification (`rectification_matrix`) and projection
//! (`projection_matrix`) are used, not recomputed.

use super::node::Document;
use super::opencv::distortion;
use crate::linalg::{Mat3, Mat34};
use crate::rectify::{reprojection_matrix, Rectification};
use crate::rig::{check_camera_matrix, check_rotation, check_size, CameraModel, ImageSize};
use crate::{CalibError, Distortion};

/// One camera's `camera_info`.
pub(crate) struct CameraInfo {
    pub size: ImageSize,
    pub camera: CameraModel,
    pub rectification: Mat3,
    pub projection: Mat34,
}

/// Reads one `camera_info` file.
pub(crate) fn read_camera_info(doc: &Document) -> Result<CameraInfo, CalibError> {
    let (wk, w) = doc.require(&["image_width"])?;
    let (hk, h) = doc.require(&["image_height"])?;
    let size = ImageSize { width_px: doc.count(wk, w)?, height_px: doc.count(hk, h)? };
    check_size(&doc.path, wk, size)?;
    let (kk, k) = doc.require(&["camera_matrix"])?;
    let k = doc.mat3(kk, k)?;
    check_camera_matrix(&doc.path, kk, &k)?;

    let model = match doc.find(&["distortion_model"]) {
        Some((key, super::node::Node::Str(s))) => Some((key, s.clone())),
        Some((key, _)) => return Err(doc.bad(key, "expected a string")),
        None => None,
    };
    let coeffs = match doc.find(&["distortion_coefficients"]) {
        Some((key, node)) => doc.vector(key, node)?,
        None => Vec::new(),
    };
    let dist_key = "distortion_coefficients";
    let d = match model.as_ref().map(|(_, m)| m.as_str()) {
        Some("plumb_bob" | "radtan") | None => distortion(doc, dist_key, &coeffs)?,
        Some("rational_polynomial") => distortion(doc, dist_key, &coeffs)?,
        Some("") if coeffs.iter().all(|c| *c == 0.0) => Distortion::NONE,
        Some(other) => {
            return Err(CalibError::UnsupportedDistortion {
                path: doc.path.clone(),
                key: "distortion_model".into(),
                message: format!(
                    "{other:?}; supported: \"plumb_bob\" (4 or 5 coefficients) and \
                     \"rational_polynomial\" (8)"
                ),
            })
        }
    };

    let (rk, r) = doc.require(&["rectification_matrix"])?;
    let rectification = doc.mat3(rk, r)?;
    check_rotation(&doc.path, rk, &rectification)?;
    let (pk, p) = doc.require(&["projection_matrix"])?;
    let p = doc.fixed_matrix(pk, p, 3, 4)?;
    let projection = [[p[0], p[1], p[2], p[3]], [p[4], p[5], p[6], p[7]], [p[8], p[9], p[10], p[11]]];
    let bad_p =
        |message: String| CalibError::InvalidIntrinsics { path: doc.path.clone(), key: pk.into(), message };
    if projection.iter().flatten().any(|v| !v.is_finite()) {
        return Err(bad_p(format!("non-finite value in {projection:?}")));
    }
    if projection[0][0] <= 0.0 || projection[1][1] <= 0.0 {
        return Err(bad_p(format!(
            "fx' = {} and fy' = {} must be > 0 px",
            projection[0][0], projection[1][1]
        )));
    }
    if projection[2] != [0.0, 0.0, 1.0, 0.0] {
        return Err(bad_p(format!("last row must be [0, 0, 1, 0], got {:?}", projection[2])));
    }
    Ok(CameraInfo { size, camera: CameraModel { k, distortion: d }, rectification, projection })
}

/// Reads a left and a right `camera_info` and checks that they form one rectified rig: the same
/// image size, rectified focal lengths and row; the left `Tx` 0 and the right one not.
pub(crate) fn read_pair(
    left_doc: &Document,
    right_doc: &Document,
) -> Result<(CameraModel, CameraModel, Rectification), CalibError> {
    let left = read_camera_info(left_doc)?;
    let right = read_camera_info(right_doc)?;
    if left.size != right.size {
        return Err(right_doc.bad(
            "image_width",
            format!(
                "{}×{} px, but the left camera's {} is {}×{} px",
                right.size.width_px,
                right.size.height_px,
                left_doc.path.display(),
                left.size.width_px,
                left.size.height_px
            ),
        ));
    }
    let (p1, p2) = (left.projection, right.projection);
    if p1[0][3] != 0.0 || p1[1][3] != 0.0 {
        return Err(
            left_doc.bad("projection_matrix", "the left camera's Tx, Ty (P[0][3], P[1][3]) must be 0")
        );
    }
    if p2[0][3] == 0.0 && p2[1][3] == 0.0 {
        return Err(CalibError::ZeroBaseline {
            path: right_doc.path.clone(),
            key: "projection_matrix".into(),
        });
    }
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-6 * a.abs().max(1.0);
    if !(close(p1[0][0], p2[0][0]) && close(p1[1][1], p2[1][1]) && close(p1[1][2], p2[1][2])) {
        return Err(right_doc.bad(
            "projection_matrix",
            format!(
                "not rectified with the left camera: fx' fy' cy' = {} {} {} vs the left's {} {} {}",
                p2[0][0], p2[1][1], p2[1][2], p1[0][0], p1[1][1], p1[1][2]
            ),
        ));
    }
    let idx = if p2[0][3] != 0.0 { 0 } else { 1 };
    let rect = Rectification {
        r1: left.rectification,
        r2: right.rectification,
        p1,
        p2,
        q: reprojection_matrix(&p1, &p2, idx),
        size: left.size,
    };
    Ok((left.camera, right.camera, rect))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    /// A `camera_info` as `camera_calibration` writes it (values from a 640×480 rig).
    pub(crate) fn camera_info(name: &str, tx: f64) -> String {
        format!(
            "image_width: 640\nimage_height: 480\ncamera_name: {name}\ncamera_matrix:\n  rows: 3\n  cols: 3\n  \
             data: [455.2, 0, 318.1, 0, 456.0, 241.3, 0, 0, 1]\ndistortion_model: plumb_bob\n\
             distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [-0.28, 0.07, 0.0004, -0.0002, 0]\n\
             rectification_matrix:\n  rows: 3\n  cols: 3\n  data: [0.99995, -0.0012, 0.0099, 0.0012, 1, 0.0003, -0.0099, -0.00031, 0.99995]\n\
             projection_matrix:\n  rows: 3\n  cols: 4\n  data: [430.5, 0, 322.4, {tx}, 0, 430.5, 240.9, 0, 0, 0, 1, 0]\n"
        )
    }

    fn read(left: &str, right: &str) -> Result<(CameraModel, CameraModel, Rectification), CalibError> {
        let l = Document::parse(Path::new("left.yaml"), left)?;
        let r = Document::parse(Path::new("right.yaml"), right)?;
        read_pair(&l, &r)
    }

    #[test]
    fn reads_a_pair_and_uses_its_matrices() {
        let (left, _, rect) = read(&camera_info("left", 0.0), &camera_info("right", -32.2875)).unwrap();
        assert_eq!(left.k[0][0], 455.2);
        assert_eq!(left.distortion.coefficients().len(), 5);
        assert_eq!(rect.p2[0][3], -32.2875);
        assert_eq!(rect.size, ImageSize { width_px: 640, height_px: 480 });
        let calib = rect.stereo_calibration(Path::new("left.yaml")).unwrap();
        assert!((calib.baseline_m - 32.2875 / 430.5).abs() < 1e-15);
        assert_eq!(calib.focal_px, 430.5);
    }

    #[test]
    fn faults_name_the_file_and_key() {
        let (l, r) = (camera_info("left", 0.0), camera_info("right", -32.2875));
        let cases = [
            (l.clone(), camera_info("right", 0.0), "right.yaml: key `projection_matrix`: baseline is 0"),
            (
                l.replace("distortion_model: plumb_bob", "distortion_model: equidistant"),
                r.clone(),
                "left.yaml: key `distortion_model`: unsupported",
            ),
            (
                l.replace("data: [455.2", "data: [0"),
                r.clone(),
                "left.yaml: key `camera_matrix`: not a camera matrix",
            ),
            (l.clone(), r.replace("image_height: 480", "image_height: 400"), "right.yaml: key `image_width`"),
            (l.replace("image_width: 640\n", ""), r.clone(), "left.yaml: missing key `image_width`"),
            (
                l.replace("data: [0.99995, -0.0012", "data: [1.5, -0.0012"),
                r.clone(),
                "left.yaml: key `rectification_matrix`: not a rotation",
            ),
            (l.clone(), r.replace("cols: 4", "cols: 3"), "right.yaml: key `projection_matrix`"),
        ];
        for (left, right, want) in cases {
            let e = read(&left, &right).unwrap_err().to_string();
            assert!(e.contains(want), "want {want:?}, got {e:?}");
        }
    }
}
