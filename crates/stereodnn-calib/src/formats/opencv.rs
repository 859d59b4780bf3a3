//! OpenCV `cv::FileStorage` stereo calibrations, YAML or JSON (what `stereo_calib.cpp` and most
//! calibration tools write): `K1 D1 K2 D2 R T` and the image size.

use super::node::{Document, Node};
use crate::linalg::{rotation_from_vector, Mat3};
use crate::rig::{CameraModel, ImageSize, RigKeys, StereoRig};
use crate::{CalibError, Distortion, SUPPORTED_COUNTS};

/// The accepted spellings of each key, the first one the name errors use.
const K1: &[&str] = &["K1", "M1", "cameraMatrix1"];
const D1: &[&str] = &["D1", "distCoeffs1"];
const K2: &[&str] = &["K2", "M2", "cameraMatrix2"];
const D2: &[&str] = &["D2", "distCoeffs2"];
const R: &[&str] = &["R"];
const T: &[&str] = &["T"];

/// Distortion coefficients from a vector; trailing zeros past the 8 supported coefficients (a
/// 12- or 14-coefficient file without thin-prism or tilt terms) are dropped.
pub(crate) fn distortion(doc: &Document, key: &str, values: &[f64]) -> Result<Distortion, CalibError> {
    let used = if values.len() > 8 && values[8..].iter().all(|v| *v == 0.0) { &values[..8] } else { values };
    if let Some(bad) = used.iter().find(|v| !v.is_finite()) {
        return Err(doc.bad(key, format!("non-finite coefficient {bad}")));
    }
    Distortion::from_coefficients(used).ok_or_else(|| CalibError::UnsupportedDistortion {
        path: doc.path.clone(),
        key: key.to_string(),
        message: format!(
            "{} coefficients; supported: {:?} (k1 k2 p1 p2 [k3 [k4 k5 k6]]; the thin-prism and \
             tilted-sensor terms of 12 and 14 coefficients are not)",
            values.len(),
            &SUPPORTED_COUNTS[1..]
        ),
    })
}

fn camera(
    doc: &Document,
    k_keys: &[&'static str],
    d_keys: &[&'static str],
) -> Result<(CameraModel, &'static str), CalibError> {
    let (k_key, k_node) = doc.require(k_keys)?;
    let k = doc.mat3(k_key, k_node)?;
    let distortion = match doc.find(d_keys) {
        Some((d_key, node)) => distortion(doc, d_key, &doc.vector(d_key, node)?)?,
        None => return Err(doc.missing(d_keys[0])),
    };
    Ok((CameraModel { k, distortion }, k_key))
}

/// The image size from `image_width`/`image_height`, `width`/`height`, or a `[w, h]` sequence
/// under `imageSize` or `image_size`; returns the size and its key.
pub(crate) fn image_size(doc: &Document) -> Result<(ImageSize, &'static str), CalibError> {
    for (wk, hk) in [("image_width", "image_height"), ("width", "height")] {
        if let Some(w) = doc.root.get(wk) {
            let h = doc.root.get(hk).ok_or_else(|| doc.missing(hk))?;
            let size = ImageSize { width_px: doc.count(wk, w)?, height_px: doc.count(hk, h)? };
            return Ok((size, wk));
        }
    }
    if let Some((key, node)) = doc.find(&["imageSize", "image_size"]) {
        let v = doc.vector_of(key, node, 2, "[width, height]")?;
        let size = ImageSize {
            width_px: doc.count(key, &Node::Num(v[0]))?,
            height_px: doc.count(key, &Node::Num(v[1]))?,
        };
        return Ok((size, key));
    }
    Err(doc.missing("image_width"))
}

/// `R` as a 3×3 matrix or a rotation vector (both are what `cv::stereoRectify` accepts).
fn rotation(doc: &Document) -> Result<Mat3, CalibError> {
    let (key, node) = doc.require(R)?;
    let (rows, cols, data) = doc.matrix(key, node)?;
    match (rows, cols) {
        (3, 3) => Ok([[data[0], data[1], data[2]], [data[3], data[4], data[5]], [data[6], data[7], data[8]]]),
        (1, 3) | (3, 1) => Ok(rotation_from_vector(&[data[0], data[1], data[2]])),
        _ => Err(CalibError::MatrixShape {
            path: doc.path.clone(),
            key: key.into(),
            expected: "a 3×3 matrix or a rotation vector of 3".into(),
            got: format!("{rows}×{cols}"),
        }),
    }
}

/// Reads an OpenCV stereo calibration and checks it; returns the rig and the key of its size.
pub(crate) fn read(doc: &Document) -> Result<(StereoRig, &'static str), CalibError> {
    let (left, k1) = camera(doc, K1, D1)?;
    let (right, k2) = camera(doc, K2, D2)?;
    let r = rotation(doc)?;
    let (t_key, t_node) = doc.require(T)?;
    let t = doc.vector_of(t_key, t_node, 3, "a vector of 3")?;
    let (size, size_key) = image_size(doc)?;
    let rig = StereoRig {
        left,
        right,
        right_from_left_rotation: r,
        right_from_left_translation_m: [t[0], t[1], t[2]],
        size,
    };
    rig.validate(&doc.path, RigKeys { k1, k2, r: "R", t: "T" }, size_key)?;
    Ok((rig, size_key))
}

fn matrix_yaml(name: &str, rows: usize, cols: usize, data: &[f64]) -> String {
    let values: Vec<String> = data.iter().map(|v| format!("{v:e}")).collect();
    format!(
        "{name}: !!opencv-matrix\n   rows: {rows}\n   cols: {cols}\n   dt: d\n   data: [ {} ]\n",
        values.join(", ")
    )
}

impl StereoRig {
    /// The rig as OpenCV's `FileStorage` writes a stereo calibration in YAML (`K1 D1 K2 D2 R T`,
    /// `image_width`, `image_height`); every value round-trips exactly.
    pub fn to_opencv_yaml(&self) -> String {
        let flat = |m: &Mat3| m.iter().flatten().copied().collect::<Vec<f64>>();
        let d1 = self.left.distortion.coefficients();
        let d2 = self.right.distortion.coefficients();
        let mut s = String::from("%YAML:1.0\n---\n");
        s.push_str(&format!("image_width: {}\nimage_height: {}\n", self.size.width_px, self.size.height_px));
        s.push_str(&matrix_yaml("K1", 3, 3, &flat(&self.left.k)));
        s.push_str(&matrix_yaml("D1", 1, d1.len(), d1));
        s.push_str(&matrix_yaml("K2", 3, 3, &flat(&self.right.k)));
        s.push_str(&matrix_yaml("D2", 1, d2.len(), d2));
        s.push_str(&matrix_yaml("R", 3, 3, &flat(&self.right_from_left_rotation)));
        s.push_str(&matrix_yaml("T", 3, 1, &self.right_from_left_translation_m));
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn rig() -> StereoRig {
        let k = [[501.25, 0.0, 321.5], [0.0, 502.0, 238.75], [0.0, 0.0, 1.0]];
        let d = Distortion::from_coefficients(&[-0.21, 0.043, 0.0011, -0.0007, 0.002]).unwrap();
        let cam = CameraModel { k, distortion: d };
        let r = rotation_from_vector(&[0.011, -0.02, 0.004]);
        StereoRig::new(cam, cam, r, [-0.1203, 0.0011, -0.0004], ImageSize { width_px: 640, height_px: 480 })
            .unwrap()
    }

    fn parse(text: &str) -> Result<StereoRig, CalibError> {
        read(&Document::parse(Path::new("stereo.yml"), text)?).map(|(r, _)| r)
    }

    #[test]
    fn yaml_round_trips_exactly() {
        let r = rig();
        assert_eq!(parse(&r.to_opencv_yaml()).unwrap(), r);
    }

    #[test]
    fn json_with_other_spellings_reads_the_same() {
        let r = rig();
        let m = |rows: usize, cols: usize, data: Vec<f64>| serde_json::json!({"type_id": "opencv-matrix", "rows": rows, "cols": cols, "dt": "d", "data": data});
        let flat = |m: &Mat3| m.iter().flatten().copied().collect::<Vec<f64>>();
        let json = serde_json::json!({
            "M1": m(3, 3, flat(&r.left.k)),
            "distCoeffs1": m(5, 1, r.left.distortion.coefficients().to_vec()),
            "cameraMatrix2": m(3, 3, flat(&r.right.k)),
            "D2": m(1, 5, r.right.distortion.coefficients().to_vec()),
            "R": m(3, 3, flat(&r.right_from_left_rotation)),
            "T": m(3, 1, r.right_from_left_translation_m.to_vec()),
            "imageSize": [640, 480],
        });
        assert_eq!(parse(&json.to_string()).unwrap(), r);
    }

    #[test]
    fn faults_name_their_key() {
        let good = rig().to_opencv_yaml();
        let cases = [
            (good.replace("K2: ", "K9: "), "missing key `K2`"),
            (good.replace("image_width: 640\n", ""), "missing key `image_width`"),
            (good.replace("   rows: 3\n   cols: 1\n", "   rows: 2\n   cols: 1\n"), "key `T`"),
            (good.replace("data: [ 5.0125e2", "data: [ -5.0125e2"), "key `K1`: not a camera matrix"),
            (
                good.replace("data: [ -1.203e-1, 1.1e-3, -4e-4 ]", "data: [ 0e0, 0e0, 0e0 ]"),
                "key `T`: baseline is 0",
            ),
            (
                good.replace("cols: 5", "cols: 6").replacen("2e-3 ]", "2e-3, 0.1 ]", 1),
                "key `D1`: unsupported distortion",
            ),
        ];
        for (text, want) in cases {
            let e = parse(&text).unwrap_err().to_string();
            assert!(e.starts_with("stereo.yml: ") && e.contains(want), "want {want:?}, got {e:?}");
        }
        // A rotation vector is accepted for R.
        let rvec = good.replace(
            &matrix_yaml(
                "R",
                3,
                3,
                &rig().right_from_left_rotation.iter().flatten().copied().collect::<Vec<_>>(),
            ),
            &matrix_yaml("R", 3, 1, &[0.011, -0.02, 0.004]),
        );
        let back = parse(&rvec).unwrap();
        for i in 0..3 {
            for j in 0..3 {
                assert!(
                    (back.right_from_left_rotation[i][j] - rig().right_from_left_rotation[i][j]).abs()
                        < 1e-15
                );
            }
        }
        // A scaled R is not a rotation.
        let scaled = rig().right_from_left_rotation.map(|row| row.map(|v| v * 1.01));
        let text = good.replace(
            &matrix_yaml(
                "R",
                3,
                3,
                &rig().right_from_left_rotation.iter().flatten().copied().collect::<Vec<_>>(),
            ),
            &matrix_yaml("R", 3, 3, &scaled.iter().flatten().copied().collect::<Vec<_>>()),
        );
        assert!(parse(&text).unwrap_err().to_string().contains("key `R`: not a rotation"));
    }
}
