//! Agreement with OpenCV 5.1 (`opencv-python-headless==5.1.0.95`): on seeded random rigs, our
//! `stereo_rectify` gives `cv2.stereoRectify(…, flags=CALIB_ZERO_DISPARITY, alpha=0)`'s R1, R2,
//! P1, P2 and Q to 1e-6 (absolute), and our undistort-rectify maps give
//! `cv2.initUndistortRectifyMap(…, CV_32FC1)`'s to 0.01 px over every pixel.
//!
//! OpenCV comes from PyPI into `<repo>/.venv-python` through `scripts/python_venv.sh`
//! (`scripts/opencv_rectify_reference.py` runs it). If it cannot be set up, this test FAILS with
//! the reason: it does not skip.

use std::io::Write;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use stereodnn_calib::linalg::{rotation_from_vector, Mat3};
use stereodnn_calib::{CalibratedRig, CameraModel, Distortion, ImageSize, StereoRig};

fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The venv's python (created on first use), or a panic saying why there is none.
fn python() -> PathBuf {
    let script = repo_root().join("scripts/python_venv.sh");
    let out = Command::new("bash")
        .arg(&script)
        .output()
        .unwrap_or_else(|e| panic!("OpenCV is not available: cannot run bash {}: {e}", script.display()));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let last = stdout.lines().last().map(str::trim).unwrap_or_default().to_string();
    if !out.status.success() || last.is_empty() {
        panic!(
            "OpenCV is not available: scripts/python_venv.sh failed ({}): {}\n(needs python3, \
             python3-venv and PyPI the first time)",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    PathBuf::from(last)
}

/// Deterministic values in [0, 1) from a 64-bit LCG.
struct Lcg(u64);

impl Lcg {
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }

    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }
}

/// A random camera for `size`: focal length 0.8–1.6 × width, principal point near the centre,
/// `n_coeffs` distortion coefficients (k1 in ±0.3).
fn camera(rng: &mut Lcg, size: ImageSize, n_coeffs: usize) -> CameraModel {
    let (w, h) = (size.width_px as f64, size.height_px as f64);
    let fx = rng.range(0.8, 1.6) * w;
    let fy = fx * rng.range(0.99, 1.01);
    let k = [
        [fx, 0.0, w / 2.0 + rng.range(-20.0, 20.0)],
        [0.0, fy, h / 2.0 + rng.range(-15.0, 15.0)],
        [0.0, 0.0, 1.0],
    ];
    let all = [
        rng.range(-0.3, 0.3),
        rng.range(-0.1, 0.1),
        rng.range(-0.002, 0.002),
        rng.range(-0.002, 0.002),
        rng.range(-0.02, 0.02),
        rng.range(-0.05, 0.05),
        rng.range(-0.01, 0.01),
        rng.range(-0.005, 0.005),
    ];
    CameraModel { k, distortion: Distortion::from_coefficients(&all[..n_coeffs]).unwrap() }
}

/// A rotation of at most `max_deg` degrees about a random axis.
fn rotation(rng: &mut Lcg, max_deg: f64) -> Mat3 {
    let axis = [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)];
    let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
    let angle = rng.range(0.0, max_deg).to_radians();
    rotation_from_vector(&axis.map(|a| a / n * angle))
}

/// The test rigs: 640×480 and 1280×720, 0, 4, 5 and 8 coefficients, baselines 0.05–0.5 m mostly
/// along x, one with a large vertical offset, one stacked vertically.
fn rigs() -> Vec<StereoRig> {
    let mut rng = Lcg(20240611);
    let sizes = [ImageSize { width_px: 640, height_px: 480 }, ImageSize { width_px: 1280, height_px: 720 }];
    let mut out = Vec::new();
    for i in 0..10 {
        let size = sizes[i % 2];
        let n_coeffs = [5, 4, 8, 5, 0, 5, 8, 4, 5, 5][i];
        let left = camera(&mut rng, size, n_coeffs);
        let right = camera(&mut rng, size, n_coeffs);
        let r = rotation(&mut rng, 5.0);
        let b = rng.range(0.05, 0.5);
        let mut t = [-b, b * rng.range(-0.03, 0.03), b * rng.range(-0.03, 0.03)];
        if i == 8 {
            t[1] = 0.4 * b; // vertical-ish: a large y offset, still a horizontal rig
        }
        if i == 9 {
            t = [0.2 * b, -b, 0.01 * b]; // one above the other: OpenCV's vertical branch
        }
        out.push(StereoRig::new(left, right, r, t, size).unwrap());
    }
    out
}

fn rows<const N: usize>(m: &[[f64; N]]) -> serde_json::Value {
    serde_json::json!(m.iter().map(|r| r.to_vec()).collect::<Vec<_>>())
}

fn max_abs_diff<const N: usize>(ours: &[[f64; N]], theirs: &serde_json::Value) -> f64 {
    let mut worst = 0.0f64;
    for (i, row) in ours.iter().enumerate() {
        for (j, v) in row.iter().enumerate() {
            let t = theirs[i][j].as_f64().expect("OpenCV returned a number");
            worst = worst.max((v - t).abs());
        }
    }
    worst
}

fn read_f32(path: &std::path::Path) -> Vec<f32> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect()
}

#[test]
fn stereo_rectify_and_maps_agree_with_opencv() {
    let py = python();
    let rigs = rigs();
    let maps = tempfile::tempdir().unwrap();
    let cases: Vec<serde_json::Value> = rigs
        .iter()
        .map(|r| {
            serde_json::json!({
                "K1": rows(&r.left.k), "D1": r.left.distortion.coefficients(),
                "K2": rows(&r.right.k), "D2": r.right.distortion.coefficients(),
                "R": rows(&r.right_from_left_rotation), "T": r.right_from_left_translation_m,
                "size": [r.size.width_px, r.size.height_px],
            })
        })
        .collect();
    let request = serde_json::json!({"map_dir": maps.path(), "cases": cases});
    let script = repo_root().join("scripts/opencv_rectify_reference.py");
    let mut child = Command::new(&py)
        .arg(&script)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", py.display()));
    child.stdin.take().unwrap().write_all(request.to_string().as_bytes()).unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{}: {}", script.display(), String::from_utf8_lossy(&out.stderr));
    let reply: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(reply["opencv"], "5.1.0", "the agreement is with OpenCV 5.1.0");

    let (mut worst_r, mut worst_p, mut worst_q, mut worst_map) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for (i, rig) in rigs.iter().enumerate() {
        let cv = &reply["cases"][i];
        let calib = CalibratedRig::from_rig(rig.clone()).unwrap();
        let rect = &calib.rectification;
        let dr = max_abs_diff(&rect.r1, &cv["R1"]).max(max_abs_diff(&rect.r2, &cv["R2"]));
        let dp = max_abs_diff(&rect.p1, &cv["P1"]).max(max_abs_diff(&rect.p2, &cv["P2"]));
        let dq = max_abs_diff(&rect.q, &cv["Q"]);
        eprintln!(
            "case {i} ({}×{}, {} coefficients, vertical {}): R {dr:.2e}, P {dp:.2e}, Q {dq:.2e}",
            rig.size.width_px,
            rig.size.height_px,
            rig.left.distortion.coefficients().len(),
            rect.is_vertical()
        );
        assert!(
            dr <= 1e-6 && dp <= 1e-6 && dq <= 1e-6,
            "case {i}: R {dr:e}, P {dp:e}, Q {dq:e}\n{cv}\n{rect:?}"
        );
        (worst_r, worst_p, worst_q) = (worst_r.max(dr), worst_p.max(dp), worst_q.max(dq));

        let rectifier = calib.rectifier().unwrap();
        for (name, map) in [("left", rectifier.left_map()), ("right", rectifier.right_map())] {
            for (axis, ours) in [("x", map.map_x_px()), ("y", map.map_y_px())] {
                let theirs = read_f32(&maps.path().join(format!("case{i}_{name}_{axis}.f32")));
                assert_eq!(theirs.len(), ours.len(), "case {i} {name} {axis}");
                let d = ours.iter().zip(&theirs).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
                assert!(d <= 0.01, "case {i}: map_{axis} of the {name} camera differs by {d} px");
                worst_map = worst_map.max(f64::from(d));
            }
        }
    }
    eprintln!(
        "max |ours − OpenCV| over {} rigs: R {worst_r:.2e}, P {worst_p:.2e}, Q {worst_q:.2e}, maps {worst_map:.2e} px",
        rigs.len()
    );
}
