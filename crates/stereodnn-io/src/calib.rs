//! Calibration files: KITTI (raw `calib_cam_to_cam.txt` / `calib_velo_to_cam.txt`, KITTI 2015
//! per-frame `calib_cam_to_cam/000000.txt`, and the odometry/object style `P2:` / `R0_rect:` /
//! `Tr_velo_to_cam:` keys), Middlebury 2014 `calib.txt`, and rectified-rig JSON: the
//! `rectification.json` that `stereodnn infer --stereo-calib` writes (`focal_px`, `baseline_m`,
//! `cx_px`, `cy_px`, `doffs_px`) and the stereodemo / OAK-D export (`fx`, `baseline_meters`,
//! `cx0`, `cx1`, `cy`).
//!
//! Each yields a [`StereoCalibration`] (focal length in px, principal point, baseline in metres,
//! `doffs`). For KITTI the stereo pair is cameras 02 (left colour) and 03 (right colour):
//! `focal_px = P_rect_02[0,0]`, `baseline_m = (P_rect_02[0,3] − P_rect_03[0,3]) / P_rect_02[0,0]`
//! (about 0.54 m; `−P_rect_03[0,3]/f` alone would be the camera-0-to-3 distance).

use crate::IoError;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use stereodnn_core::StereoCalibration;

/// Largest calibration file read, in bytes (real ones are a few kB).
const MAX_CALIB_BYTES: u64 = 1 << 20;

fn read_text(path: &Path) -> Result<String, IoError> {
    let meta = std::fs::metadata(path).map_err(|e| IoError::io(path, e))?;
    if meta.len() > MAX_CALIB_BYTES {
        return Err(IoError::format(
            path,
            format!("calibration file of {} bytes is larger than {MAX_CALIB_BYTES}", meta.len()),
        ));
    }
    let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    String::from_utf8(bytes).map_err(|_| IoError::format(path, "calibration file is not UTF-8 text"))
}

/// `key: values` (KITTI) or `key=values` (Middlebury) lines, first occurrence wins.
fn key_values(text: &str, sep: char) -> HashMap<String, String> {
    let mut map = HashMap::new();
    for line in text.lines() {
        if let Some((k, v)) = line.split_once(sep) {
            map.entry(k.trim().to_string()).or_insert_with(|| v.trim().to_string());
        }
    }
    map
}

fn numbers<const N: usize>(path: &Path, key: &str, text: &str) -> Result<[f64; N], IoError> {
    let mut out = [0.0; N];
    let mut count = 0usize;
    for tok in text.split(|c: char| c.is_whitespace() || c == ';' || c == '[' || c == ']' || c == ',') {
        if tok.is_empty() {
            continue;
        }
        let v: f64 =
            tok.parse().map_err(|_| IoError::format(path, format!("{key}: {tok:?} is not a number")))?;
        if !v.is_finite() {
            return Err(IoError::format(path, format!("{key}: value {tok:?} is not finite")));
        }
        if count < N {
            out[count] = v;
        }
        count += 1;
    }
    if count != N {
        return Err(IoError::format(path, format!("{key}: expected {N} numbers, found {count}")));
    }
    Ok(out)
}

fn required<const N: usize>(
    path: &Path,
    map: &HashMap<String, String>,
    keys: &[&str],
) -> Result<[f64; N], IoError> {
    for k in keys {
        if let Some(v) = map.get(*k) {
            return numbers::<N>(path, k, v);
        }
    }
    Err(IoError::format(path, format!("missing key {}", keys.join(" / "))))
}

fn optional<const N: usize>(
    path: &Path,
    map: &HashMap<String, String>,
    key: &str,
) -> Result<Option<[f64; N]>, IoError> {
    map.get(key).map(|v| numbers::<N>(path, key, v)).transpose()
}

/// The rectified camera matrices of a KITTI `calib_cam_to_cam` file.
#[derive(Debug, Clone, PartialEq)]
pub struct KittiCamToCam {
    /// The file they were read from (for error messages).
    pub path: PathBuf,
    /// `P_rect_00 … P_rect_03`, each a row-major 3×4 projection matrix of the rectified camera.
    pub p_rect: [[f64; 12]; 4],
    /// `R_rect_00`, row-major 3×3 rectifying rotation of camera 0.
    pub r_rect_00: [f64; 9],
    /// `S_rect_02` (width, height of the rectified left colour image) when present.
    pub s_rect_02: Option<[f64; 2]>,
}

impl KittiCamToCam {
    /// Stereo calibration of the colour pair (cameras 02 and 03); see [`kitti_stereo_calibration`].
    pub fn stereo_calibration(&self) -> Result<StereoCalibration, IoError> {
        kitti_stereo_calibration(self)
    }
}

/// Reads a KITTI `calib_cam_to_cam.txt` (raw data or KITTI 2015 per frame; also accepts the
/// odometry/object keys `P0:`…`P3:` and `R0_rect:`).
pub fn read_kitti_cam_to_cam(path: &Path) -> Result<KittiCamToCam, IoError> {
    let text = read_text(path)?;
    parse_kitti_cam_to_cam(path, &text)
}

/// [`read_kitti_cam_to_cam`] of text in memory (`path` only names it in messages).
pub fn parse_kitti_cam_to_cam(path: &Path, text: &str) -> Result<KittiCamToCam, IoError> {
    let map = key_values(text, ':');
    let mut p_rect = [[0.0; 12]; 4];
    for (i, p) in p_rect.iter_mut().enumerate() {
        *p = required::<12>(path, &map, &[&format!("P_rect_0{i}"), &format!("P{i}")])?;
    }
    let r_rect_00 = required::<9>(path, &map, &["R_rect_00", "R0_rect"])?;
    let s_rect_02 = optional::<2>(path, &map, "S_rect_02")?;
    Ok(KittiCamToCam { path: path.to_path_buf(), p_rect, r_rect_00, s_rect_02 })
}

/// Stereo calibration of KITTI's colour pair: `focal_px = P_rect_02[0,0]`,
/// `(cx, cy) = (P_rect_02[0,2], P_rect_02[1,2])`,
/// `baseline_m = (P_rect_02[0,3] − P_rect_03[0,3]) / P_rect_02[0,0]`,
/// `doffs_px = P_rect_03[0,2] − P_rect_02[0,2]` (0 for KITTI).
pub fn kitti_stereo_calibration(cam: &KittiCamToCam) -> Result<StereoCalibration, IoError> {
    let (p2, p3) = (&cam.p_rect[2], &cam.p_rect[3]);
    let focal_px = p2[0];
    if !(focal_px.is_finite() && focal_px > 0.0 && p3[0].is_finite() && p3[0] > 0.0) {
        return Err(IoError::format(
            &cam.path,
            format!(
                "P_rect_02 / P_rect_03: focal length (first entry) must be > 0 px, got {focal_px} and {}",
                p3[0]
            ),
        ));
    }
    let baseline_m = (p2[3] - p3[3]) / focal_px;
    StereoCalibration::new(focal_px, p2[2], p2[6], baseline_m, p3[2] - p2[2])
        .map_err(|e| IoError::core(&cam.path, e))
}

/// The rigid transform of a KITTI `calib_velo_to_cam.txt`: `x_cam = R · x_velo + T` (camera 0,
/// unrectified frame; apply `R_rect_00` and then `P_rect_02` to reach image 2).
#[derive(Debug, Clone, PartialEq)]
pub struct KittiVeloToCam {
    /// Row-major 3×3 rotation.
    pub r: [f64; 9],
    /// Translation in metres.
    pub t: [f64; 3],
}

/// Reads a KITTI `calib_velo_to_cam.txt` (`R:` 9 and `T:` 3 values, or one
/// `Tr_velo_to_cam:` 3×4 matrix).
pub fn read_kitti_velo_to_cam(path: &Path) -> Result<KittiVeloToCam, IoError> {
    let text = read_text(path)?;
    parse_kitti_velo_to_cam(path, &text)
}

/// [`read_kitti_velo_to_cam`] of text in memory (`path` only names it in messages).
pub fn parse_kitti_velo_to_cam(path: &Path, text: &str) -> Result<KittiVeloToCam, IoError> {
    let map = key_values(text, ':');
    if !map.contains_key("R") && !map.contains_key("T") {
        if let Some(tr) = optional::<12>(path, &map, "Tr_velo_to_cam")? {
            let r = [tr[0], tr[1], tr[2], tr[4], tr[5], tr[6], tr[8], tr[9], tr[10]];
            return Ok(KittiVeloToCam { r, t: [tr[3], tr[7], tr[11]] });
        }
    }
    let r = required::<9>(path, &map, &["R"])?;
    let t = required::<3>(path, &map, &["T"])?;
    Ok(KittiVeloToCam { r, t })
}

/// A Middlebury 2014 / MiddEval3 `calib.txt`.
#[derive(Debug, Clone, PartialEq)]
pub struct MiddleburyCalib {
    /// The file it was read from.
    pub path: PathBuf,
    /// `cam0`, row-major 3×3 intrinsics of the left camera.
    pub cam0: [f64; 9],
    /// `cam1`, row-major 3×3 intrinsics of the right camera.
    pub cam1: [f64; 9],
    /// `doffs` = `cx1 − cx0` in px (computed from the matrices when the key is absent).
    pub doffs_px: f64,
    /// `baseline` in millimetres.
    pub baseline_mm: f64,
    /// `width`, `height` when present.
    pub size: Option<(usize, usize)>,
    /// `ndisp` (an upper bound of the disparities) when present.
    pub ndisp: Option<usize>,
}

impl MiddleburyCalib {
    /// `focal_px = cam0[0,0]`, `(cx, cy)` of `cam0`, `baseline_m = baseline / 1000`, `doffs`.
    pub fn stereo_calibration(&self) -> Result<StereoCalibration, IoError> {
        StereoCalibration::new(
            self.cam0[0],
            self.cam0[2],
            self.cam0[5],
            self.baseline_mm / 1000.0,
            self.doffs_px,
        )
        .map_err(|e| IoError::core(&self.path, e))
    }
}

/// Reads a Middlebury `calib.txt` (`cam0=[f 0 cx; 0 f cy; 0 0 1]`, `cam1=…`, `doffs=`,
/// `baseline=` in mm, optional `width=`, `height=`, `ndisp=`).
pub fn read_middlebury_calib(path: &Path) -> Result<MiddleburyCalib, IoError> {
    let text = read_text(path)?;
    parse_middlebury_calib(path, &text)
}

/// [`read_middlebury_calib`] of text in memory (`path` only names it in messages).
pub fn parse_middlebury_calib(path: &Path, text: &str) -> Result<MiddleburyCalib, IoError> {
    let map = key_values(text, '=');
    let cam0 = required::<9>(path, &map, &["cam0"])?;
    let cam1 = required::<9>(path, &map, &["cam1"])?;
    let [baseline_mm] = required::<1>(path, &map, &["baseline"])?;
    let doffs_px = match optional::<1>(path, &map, "doffs")? {
        Some([d]) => d,
        None => cam1[2] - cam0[2],
    };
    let int = |key: &str| -> Result<Option<usize>, IoError> {
        match optional::<1>(path, &map, key)? {
            None => Ok(None),
            Some([v]) if v >= 0.0 && v.fract() == 0.0 && v < 1e9 => Ok(Some(v as usize)),
            Some([v]) => Err(IoError::format(path, format!("{key}: {v} is not a whole number of pixels"))),
        }
    };
    let size = match (int("width")?, int("height")?) {
        (Some(w), Some(h)) => Some((w, h)),
        _ => None,
    };
    let ndisp = int("ndisp")?;
    Ok(MiddleburyCalib { path: path.to_path_buf(), cam0, cam1, doffs_px, baseline_mm, size, ndisp })
}

/// A rectified rig written as a JSON object: `stereodnn`'s own `rectification.json`
/// (`focal_px`, `baseline_m`, `cx_px`, `cy_px`, optional `doffs_px`) or the stereodemo export of
/// OAK-D and RealSense cameras (`fx`, `baseline_meters`, `cx0`, `cy`, optional `cx1`, giving
/// `doffs_px = cx1 − cx0`). Other keys are ignored.
pub fn parse_json_calibration(path: &Path, text: &str) -> Result<StereoCalibration, IoError> {
    let value: serde_json::Value =
        serde_json::from_str(text).map_err(|e| IoError::format(path, format!("not valid JSON: {e}")))?;
    let object =
        value.as_object().ok_or_else(|| IoError::format(path, "a JSON calibration must be an object"))?;
    let number = |key: &str| -> Result<Option<f64>, IoError> {
        match object.get(key) {
            None | Some(serde_json::Value::Null) => Ok(None),
            Some(v) => v
                .as_f64()
                .map(Some)
                .ok_or_else(|| IoError::format(path, format!("{key}: expected a number, found {v}"))),
        }
    };
    let required =
        |key: &str| number(key)?.ok_or_else(|| IoError::format(path, format!("missing key {key}")));
    let calib = if object.contains_key("focal_px") {
        StereoCalibration::new(
            required("focal_px")?,
            required("cx_px")?,
            required("cy_px")?,
            required("baseline_m")?,
            number("doffs_px")?.unwrap_or(0.0),
        )
    } else if object.contains_key("fx") {
        let cx0 = required("cx0")?;
        let doffs_px = number("cx1")?.map_or(0.0, |cx1| cx1 - cx0);
        StereoCalibration::new(required("fx")?, cx0, required("cy")?, required("baseline_meters")?, doffs_px)
    } else {
        return Err(IoError::format(
            path,
            "JSON calibration without focal_px (stereodnn rectification.json) or fx (stereodemo)",
        ));
    };
    calib.map_err(|e| IoError::core(path, e))
}

/// Reads any supported calibration file, recognised by its content: a JSON object (see
/// [`parse_json_calibration`]), a Middlebury `calib.txt` (has `cam0=`) or a KITTI cam-to-cam file
/// (has `P_rect_02:` or `P2:`).
pub fn read_stereo_calibration(path: &Path) -> Result<StereoCalibration, IoError> {
    parse_stereo_calibration(path, &read_text(path)?)
}

/// [`read_stereo_calibration`] of text in memory (`path` only names it in messages).
pub fn parse_stereo_calibration(path: &Path, text: &str) -> Result<StereoCalibration, IoError> {
    if text.trim_start().starts_with('{') {
        parse_json_calibration(path, text)
    } else if text.contains("cam0=") || text.contains("cam0 =") {
        parse_middlebury_calib(path, text)?.stereo_calibration()
    } else if text.contains("P_rect_02") || text.lines().any(|l| l.trim_start().starts_with("P2:")) {
        kitti_stereo_calibration(&parse_kitti_cam_to_cam(path, text)?)
    } else {
        Err(IoError::format(
            path,
            "not a known calibration file (expected a JSON rig, Middlebury calib.txt with cam0= or KITTI calib_cam_to_cam with P_rect_02:)",
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The rectified matrices of KITTI raw 2011_09_26 (public calibration values).
    const KITTI_RAW: &str = "calib_time: 09-Jan-2012 13:57:47
corner_dist: 9.950000e-02
S_00: 1.392000e+03 5.120000e+02
K_00: 9.842439e+02 0.000000e+00 6.900000e+02 0.000000e+00 9.808141e+02 2.331966e+02 0.000000e+00 0.000000e+00 1.000000e+00
S_rect_00: 1.242000e+03 3.750000e+02
R_rect_00: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01
P_rect_00: 7.215377e+02 0.000000e+00 6.095593e+02 0.000000e+00 0.000000e+00 7.215377e+02 1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
P_rect_01: 7.215377e+02 0.000000e+00 6.095593e+02 -3.875744e+02 0.000000e+00 7.215377e+02 1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
S_rect_02: 1.242000e+03 3.750000e+02
P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03
P_rect_03: 7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 1.728540e+02 2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03
";

    #[test]
    fn kitti_raw_cam_to_cam_gives_the_colour_baseline() {
        let cam = parse_kitti_cam_to_cam(Path::new("calib_cam_to_cam.txt"), KITTI_RAW).unwrap();
        assert_eq!(cam.p_rect[1][3], -3.875744e+02);
        assert_eq!(cam.r_rect_00[1], 9.837760e-03);
        assert_eq!(cam.s_rect_02, Some([1242.0, 375.0]));
        let c = cam.stereo_calibration().unwrap();
        assert_eq!(c.focal_px, 721.5377);
        assert_eq!((c.cx_px, c.cy_px), (609.5593, 172.854));
        // (44.85728 + 339.5242) / 721.5377 = 0.53272 m, not 339.5242 / 721.5377 = 0.4706 m.
        assert!((c.baseline_m - 0.532_72).abs() < 1e-5, "{}", c.baseline_m);
        assert_eq!(c.doffs_px, 0.0);
    }

    #[test]
    fn kitti_odometry_style_keys() {
        let text =
            "P0: 7 0 6 0 0 7 1 0 0 0 1 0\nP1: 7 0 6 -3 0 7 1 0 0 0 1 0\nP2: 7 0 6 0.7 0 7 1 0 0 0 1 0\n\
                    P3: 7 0 6 -3.5 0 7 1 0 0 0 1 0\nR0_rect: 1 0 0 0 1 0 0 0 1\n";
        let cam = parse_kitti_cam_to_cam(Path::new("000000.txt"), text).unwrap();
        assert!((cam.stereo_calibration().unwrap().baseline_m - 0.6).abs() < 1e-12);
        let velo =
            parse_kitti_velo_to_cam(Path::new("v.txt"), "Tr_velo_to_cam: 1 2 3 4 5 6 7 8 9 10 11 12\n")
                .unwrap();
        assert_eq!(velo.r, [1.0, 2.0, 3.0, 5.0, 6.0, 7.0, 9.0, 10.0, 11.0]);
        assert_eq!(velo.t, [4.0, 8.0, 12.0]);
    }

    #[test]
    fn kitti_velo_to_cam() {
        let text =
            "calib_time: 15-Mar-2012 11:37:16\nR: 7.533745e-03 -9.999714e-01 -6.166020e-04 1.480249e-02 \
                    7.280733e-04 -9.998902e-01 9.998621e-01 7.523790e-03 1.480755e-02\n\
                    T: -4.069766e-03 -7.631618e-02 -2.717806e-01\ndelta_f: 0 0\ndelta_c: 0 0\n";
        let v = parse_kitti_velo_to_cam(Path::new("calib_velo_to_cam.txt"), text).unwrap();
        assert_eq!(v.r[1], -9.999714e-01);
        assert_eq!(v.t, [-4.069766e-03, -7.631618e-02, -2.717806e-01]);
    }

    #[test]
    fn kitti_errors_name_file_and_key() {
        let p = Path::new("calib_cam_to_cam.txt");
        let missing = KITTI_RAW.replace("P_rect_03", "Q_rect_03");
        let err = parse_kitti_cam_to_cam(p, &missing).unwrap_err().to_string();
        assert!(err.contains("calib_cam_to_cam.txt") && err.contains("missing key P_rect_03"), "{err}");
        let short = KITTI_RAW.replace("1.000000e+00 2.745884e-03", "1.000000e+00");
        let err = parse_kitti_cam_to_cam(p, &short).unwrap_err().to_string();
        assert!(err.contains("P_rect_02: expected 12 numbers, found 11"), "{err}");
        let nan = KITTI_RAW.replace("4.485728e+01", "abc");
        let err = parse_kitti_cam_to_cam(p, &nan).unwrap_err().to_string();
        assert!(err.contains("\"abc\" is not a number"), "{err}");
        let err =
            parse_kitti_velo_to_cam(Path::new("v.txt"), "R: 1 0 0 0 1 0 0 0 1\n").unwrap_err().to_string();
        assert!(err.contains("missing key T"), "{err}");
        // Zero focal length: refused by StereoCalibration, with the file named.
        let zero = KITTI_RAW.replace("P_rect_02: 7.215377e+02", "P_rect_02: 0.0");
        let err = parse_kitti_cam_to_cam(p, &zero).unwrap().stereo_calibration().unwrap_err().to_string();
        assert!(err.contains("calib_cam_to_cam.txt") && err.contains("focal"), "{err}");
    }

    const MIDDLEBURY: &str = "cam0=[3997.684 0 1176.728; 0 3997.684 1011.728; 0 0 1]
cam1=[3997.684 0 1307.839; 0 3997.684 1011.728; 0 0 1]
doffs=131.111
baseline=193.001
width=2964
height=1988
ndisp=280
isint=0
vmin=31
vmax=257
dyavg=0.918
dymax=1.516
";

    #[test]
    fn middlebury_calib() {
        let m = parse_middlebury_calib(Path::new("calib.txt"), MIDDLEBURY).unwrap();
        assert_eq!(m.size, Some((2964, 1988)));
        assert_eq!(m.ndisp, Some(280));
        let c = m.stereo_calibration().unwrap();
        assert_eq!(c.focal_px, 3997.684);
        assert_eq!((c.cx_px, c.cy_px), (1176.728, 1011.728));
        assert!((c.baseline_m - 0.193001).abs() < 1e-12);
        assert_eq!(c.doffs_px, 131.111);
        // Z = baseline·f / (d + doffs).
        let z = c.depth_m(100.0).unwrap() as f64;
        assert!((z - 0.193001 * 3997.684 / 231.111).abs() < 1e-4);
        // Without doffs it is computed from the principal points.
        let no_doffs = MIDDLEBURY.replace("doffs=131.111\n", "");
        let m = parse_middlebury_calib(Path::new("calib.txt"), &no_doffs).unwrap();
        assert!((m.doffs_px - 131.111).abs() < 1e-9);
    }

    /// The calibration the OAK-D pairs of stereodemo ship with (`stereodemo_calibration.json`).
    const STEREODEMO: &str = r#"{
    "width": 640, "height": 480, "baseline_meters": 0.075,
    "fx": 451.0344543457031, "fy": 451.0344543457031,
    "cx0": 299.03839111328125, "cx1": 301.5, "cy": 255.16502380371094,
    "depth_range": [1.0, 5.0]
}"#;

    #[test]
    fn json_rigs_stereodemo_and_our_own() {
        let p = Path::new("calib.json");
        let c = parse_stereo_calibration(p, STEREODEMO).unwrap();
        assert_eq!(c.focal_px, 451.0344543457031);
        assert_eq!((c.cx_px, c.cy_px), (299.03839111328125, 255.16502380371094));
        assert_eq!(c.baseline_m, 0.075);
        assert!((c.doffs_px - (301.5 - 299.03839111328125)).abs() < 1e-12);
        // stereodnn's rectification.json, with keys it does not need.
        let own = r#"{"focal_px": 700.5, "baseline_m": 0.12, "width": 640, "height": 480,
            "cx_px": 320.25, "cy_px": 240.5, "doffs_px": 0, "method": "bouguet", "R1": [[1,0,0],[0,1,0],[0,0,1]]}"#;
        let c = parse_stereo_calibration(p, own).unwrap();
        assert_eq!(
            (c.focal_px, c.baseline_m, c.cx_px, c.cy_px, c.doffs_px),
            (700.5, 0.12, 320.25, 240.5, 0.0)
        );
        // Each failure names the file and the key.
        let err = |text: &str| parse_stereo_calibration(p, text).unwrap_err().to_string();
        assert!(err(&STEREODEMO.replace("\"baseline_meters\": 0.075,", ""))
            .contains("calib.json: missing key baseline_meters"));
        assert!(err(&STEREODEMO.replace("0.075", "\"a\"")).contains("baseline_meters: expected a number"));
        assert!(err(&STEREODEMO.replace("0.075", "0")).contains("baseline must be > 0"));
        assert!(err("{\"width\": 3}").contains("without focal_px"));
        assert!(err("{\"fx\": ").contains("not valid JSON"));
        assert!(err("[1, 2]").contains("calib.json: not a known calibration file"));
    }

    #[test]
    fn middlebury_errors_and_autodetect() {
        let p = Path::new("calib.txt");
        let err =
            parse_middlebury_calib(p, &MIDDLEBURY.replace("baseline=193.001\n", "")).unwrap_err().to_string();
        assert!(err.contains("calib.txt: missing key baseline"), "{err}");
        let err = parse_middlebury_calib(p, &MIDDLEBURY.replace("0 0 1]\ncam1", "0 0]\ncam1"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("cam0: expected 9 numbers, found 8"), "{err}");
        let err =
            parse_middlebury_calib(p, &MIDDLEBURY.replace("ndisp=280", "ndisp=2.5")).unwrap_err().to_string();
        assert!(err.contains("ndisp"), "{err}");

        let dir = tempfile::tempdir().unwrap();
        let (mb, kt, other) =
            (dir.path().join("calib.txt"), dir.path().join("k.txt"), dir.path().join("o.txt"));
        std::fs::write(&mb, MIDDLEBURY).unwrap();
        std::fs::write(&kt, KITTI_RAW).unwrap();
        std::fs::write(&other, "hello: 1\n").unwrap();
        assert_eq!(read_stereo_calibration(&mb).unwrap().doffs_px, 131.111);
        assert_eq!(read_stereo_calibration(&kt).unwrap().focal_px, 721.5377);
        assert!(read_stereo_calibration(&other).unwrap_err().to_string().contains("not a known calibration"));
        assert!(read_kitti_cam_to_cam(&dir.path().join("missing.txt"))
            .unwrap_err()
            .to_string()
            .contains("missing.txt"));
    }
}
