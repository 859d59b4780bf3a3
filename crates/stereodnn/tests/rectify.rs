//! Unrectified pairs from one's own calibrated camera (issue 40): `stereodnn rectify` and
//! `stereodnn infer --stereo-calib` against the real binary — the files they write, the refusals
//! of bad calibrations (exit 2, one line naming the key, no file written), and a round trip
//! through an invented calibration that must not change D1 by more than a point.

use std::path::{Path, PathBuf};
use std::process::Command;
use stereodnn_calib::linalg::{mat_mul, mat_vec, rotation_from_vector, Mat3, Vec3};
use stereodnn_calib::{bilinear_black, CalibratedRig, CameraModel, Distortion, ImageSize, StereoRig};
use stereodnn_core::{DisparityMap, ImageRgb};

struct Outcome {
    code: Option<i32>,
    stderr: String,
}

fn run(args: &[&str]) -> Outcome {
    let out = Command::new(env!("CARGO_BIN_EXE_stereodnn")).args(args).output().expect("running stereodnn");
    Outcome { code: out.status.code(), stderr: String::from_utf8_lossy(&out.stderr).into_owned() }
}

fn p(path: &Path) -> &str {
    path.to_str().expect("utf-8 temp path")
}

/// `--stereo-calib CALIB --left L --right R --out OUT`.
fn calib_args<'a>(calib: &'a Path, left: &'a Path, right: &'a Path, out: &'a Path) -> [&'a str; 8] {
    ["--stereo-calib", p(calib), "--left", p(left), "--right", p(right), "--out", p(out)]
}

/// The rig of the round trip: both cameras turned ∓0.6° about a tilted axis (R is 1.2°, i.e. H²
/// with H the half rotation), different focal lengths, principal points and barrel distortion,
/// baseline 0.1 m. `T = H · (−b, 0, 0)` makes OpenCV's half rotation `r_r = H⁻¹` and its baseline
/// `r_r · T` lie on the x axis already, so its global rotation is the identity and R1 = H, R2 = H⁻¹.
fn invented_rig(size: ImageSize) -> StereoRig {
    let (w, h) = (size.width_px as f64, size.height_px as f64);
    let cam = |f: f64, dcx: f64, dcy: f64, k1: f64| CameraModel {
        k: [[f, 0.0, w / 2.0 + dcx], [0.0, f * 1.004, h / 2.0 + dcy], [0.0, 0.0, 1.0]],
        distortion: Distortion::from_coefficients(&[k1, 0.02, 0.0005, -0.0003, 0.0]).unwrap(),
    };
    let half: Vec3 = [0.003, -0.009, 0.004];
    let h_rot = rotation_from_vector(&half);
    let r = mat_mul(&h_rot, &h_rot);
    let t = mat_vec(&h_rot, &[-0.1, 0.0, 0.0]);
    StereoRig::new(cam(0.9 * w, -3.0, 2.0, -0.08), cam(0.92 * w, 4.0, -2.5, -0.06), r, t, size).unwrap()
}

/// The raw image a camera would take of a scene whose rectified view is `rectified`: each raw
/// pixel undistorted (to convergence), rotated into the rectified frame by `r`, projected with
/// `p3` (`P[:, :3]`) and sampled bilinearly (black outside).
fn unrectify(rectified: &ImageRgb, cam: &CameraModel, r: &Mat3, p3: &Mat3) -> ImageRgb {
    let (w, h) = (rectified.width(), rectified.height());
    let m = mat_mul(p3, r);
    let n = w * h;
    let mut data = vec![0.0f32; 3 * n];
    for v in 0..h {
        for u in 0..w {
            let (x, y) = cam.undistort_pixel(u as f64, v as f64, 50);
            let q = mat_vec(&m, &[x, y, 1.0]);
            let (su, sv) = ((q[0] / q[2]) as f32, (q[1] / q[2]) as f32);
            for c in 0..3 {
                data[c * n + v * w + u] = bilinear_black(rectified.plane(c), w, h, su, sv);
            }
        }
    }
    ImageRgb::from_planar(w, h, data).unwrap()
}

fn p3(p: &[[f64; 4]; 3]) -> Mat3 {
    [[p[0][0], p[0][1], p[0][2]], [p[1][0], p[1][1], p[1][2]], [p[2][0], p[2][1], p[2][2]]]
}

fn save_png(path: &Path, img: &ImageRgb) {
    stereodnn_io::write_rgb_png(path, img.width(), img.height(), &img.to_interleaved_u8()).unwrap();
}

/// D1 (%, KITTI rule, holes filled as the devkit does) of `disparity.png` in `dir` against `gt`.
fn d1_pct(dir: &Path, gt: &DisparityMap) -> f64 {
    let est = stereodnn_io::read_kitti_disparity(&dir.join("disparity.png")).unwrap();
    let filled = stereodnn_metrics::interpolate_background(&est);
    stereodnn_metrics::kitti::d1_counts(&filled, est.valid(), gt, None).d1_all_pct().unwrap()
}

/// A raw pair and the calibration file of [`invented_rig`] in `dir`, made from a synthetic
/// rectified pair; returns (calibration, raw left, raw right, rectified left, rectified right, truth).
fn raw_pair(dir: &Path) -> (PathBuf, PathBuf, PathBuf, PathBuf, PathBuf, DisparityMap) {
    // Clean (noise-free) pairs: the two bilinear resamplings of the round trip filter sensor noise,
    // which made the raw run *better* than the original by 4–5 points on noisy pairs.
    let cfg =
        stereodnn_data::synth::SynthConfig { width: 256, height: 160, max_disp: 40.0, ..Default::default() }
            .clean();
    let sample = stereodnn_data::synth::generate(&cfg, 11, 0).unwrap();
    let size = ImageSize { width_px: cfg.width, height_px: cfg.height };
    let rig = invented_rig(size);
    let calibrated = CalibratedRig::from_rig(rig.clone()).unwrap();
    let rect = &calibrated.rectification;
    let raw_left = unrectify(&sample.left, &rig.left, &rect.r1, &p3(&rect.p1));
    let raw_right = unrectify(&sample.right, &rig.right, &rect.r2, &p3(&rect.p2));
    let names = ["calib.yaml", "raw_left.png", "raw_right.png", "left.png", "right.png"];
    let [calib, rl, rr, l, r] = names.map(|n| dir.join(n));
    std::fs::write(&calib, rig.to_opencv_yaml()).unwrap();
    save_png(&rl, &raw_left);
    save_png(&rr, &raw_right);
    save_png(&l, &sample.left);
    save_png(&r, &sample.right);
    (calib, rl, rr, l, r, sample.disp_left.unwrap())
}

/// Round trip: a synthetic rectified pair with dense truth is declared the rectified view of an
/// invented rig (1.2° relative rotation, distortion, different intrinsics), un-rectified into
/// the raw pair that rig would take, and run through `infer --stereo-calib`; D1 must stay within
/// one point of `infer` on the rectified pair itself.
///
/// The rectified frame OpenCV's algorithm picks (focal length, principal point, from the corners
/// and the alpha = 0 scale) is not the synthetic camera's. Rather than warp the truth into it,
/// the synthetic images are declared to be in that frame: any rectified pair is consistent with
/// any focal length and baseline (only the depth scale changes), so un-rectifying through the
/// algorithm's own R1, P1, R2, P2 gives raw images whose rectification is the original pair
/// pixel for pixel (up to the two bilinear resamplings), and the truth applies unchanged. That
/// the algorithm itself is OpenCV's is checked in `stereodnn-calib/tests/opencv.rs`.
#[test]
fn round_trip_through_an_invented_calibration_keeps_d1() {
    let dir = tempfile::tempdir().unwrap();
    let (calib, raw_l, raw_r, left, right, gt) = raw_pair(dir.path());
    let (out_raw, out_rect) = (dir.path().join("out_raw"), dir.path().join("out_rect"));
    let model = ["--model", "tiny-synth-v6"];
    let o =
        run(&[&["infer", "--left", p(&left), "--right", p(&right), "--out", p(&out_rect)][..], &model]
            .concat());
    assert_eq!(o.code, Some(0), "{}", o.stderr);
    let o = run(&[&["infer"][..], &calib_args(&calib, &raw_l, &raw_r, &out_raw), &model].concat());
    assert_eq!(o.code, Some(0), "{}", o.stderr);
    for f in ["disparity.png", "depth.png", "cloud.ply", "rectification.json", "left_rectified.png"] {
        assert!(out_raw.join(f).is_file(), "{f} missing");
    }
    let (d1_rect, d1_raw) = (d1_pct(&out_rect, &gt), d1_pct(&out_raw, &gt));
    eprintln!("D1: rectified pair {d1_rect:.2} %, raw pair through --stereo-calib {d1_raw:.2} %");
    assert!((d1_raw - d1_rect).abs() <= 1.0, "D1 {d1_raw:.2} % vs {d1_rect:.2} %");

    // The summary is the rectification's, and depth uses its focal length and baseline.
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out_raw.join("rectification.json")).unwrap()).unwrap();
    let rig = CalibratedRig::read_opencv(&calib).unwrap();
    let s = rig.summary();
    assert_eq!(json["focal_px"].as_f64(), Some(s.focal_px));
    assert!((json["baseline_m"].as_f64().unwrap() - 0.1).abs() < 1e-9, "{json}");
    assert_eq!((json["width"].as_u64(), json["height"].as_u64()), (Some(256), Some(160)));
    for key in ["cx_px", "cy_px", "R1", "R2", "P1", "P2", "Q"] {
        assert!(json.get(key).is_some(), "{key}");
    }
}

#[test]
fn rectify_writes_the_rectified_pair_and_refuses_bad_calibrations() {
    let dir = tempfile::tempdir().unwrap();
    let (calib, raw_l, raw_r, left, ..) = raw_pair(dir.path());
    let out = dir.path().join("rect");
    let o = run(&[&["rectify"][..], &calib_args(&calib, &raw_l, &raw_r, &out)].concat());
    assert_eq!(o.code, Some(0), "{}", o.stderr);
    let mut names: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["left.png", "rectification.json", "right.png"]);
    // The rectified left is the synthetic left again (two bilinear resamplings and 8-bit PNGs
    // apart), away from the outermost pixels.
    let (ours, orig) =
        (stereodnn_io::read_image(&out.join("left.png")).unwrap(), stereodnn_io::read_image(&left).unwrap());
    let (mut sum, mut count) = (0.0f64, 0usize);
    for c in 0..3 {
        for y in 2..orig.height() - 2 {
            for x in 2..orig.width() - 2 {
                sum += f64::from((ours.get(c, x, y) - orig.get(c, x, y)).abs());
                count += 1;
            }
        }
    }
    assert!(sum / (count as f64) < 0.03, "mean |rectified − original| = {}", sum / count as f64);

    // Refusals: exit 2, one error line naming the key, nothing written.
    let good = std::fs::read_to_string(&calib).unwrap();
    let k1_first = good.split("K1: !!opencv-matrix").nth(1).unwrap().split("data: [ ").nth(1).unwrap();
    let fx = k1_first.split(',').next().unwrap().to_string();
    let t_block = good.split("T: !!opencv-matrix").nth(1).unwrap().split("data: [ ").nth(1).unwrap();
    let t_values = t_block.split(" ]").next().unwrap().to_string();
    let cases = [
        ("missing key", good.replace("R: !!opencv-matrix", "Rx: !!opencv-matrix"), "missing key `R`"),
        (
            "singular K",
            good.replacen(&format!("data: [ {fx},"), "data: [ 0e0,", 1),
            "key `K1`: not a camera matrix",
        ),
        ("baseline 0", good.replace(&t_values, "0e0, 0e0, 0e0"), "key `T`: baseline is 0"),
        ("size", good.replace("image_width: 256", "image_width: 320"), "(key `image_width`)"),
        ("syntax", good.replace("cols: 3", "cols: [3"), "not a calibration file"),
    ];
    for (case, text, want) in cases {
        let bad = dir.path().join(format!("bad_{}.yaml", case.replace(' ', "_")));
        std::fs::write(&bad, &text).unwrap();
        let out = dir.path().join(format!("out_{}", case.replace(' ', "_")));
        for cmd in [&["rectify"][..], &["infer", "--model", "tiny-synth-v6"][..]] {
            let o = run(&[cmd, &calib_args(&bad, &raw_l, &raw_r, &out)].concat());
            assert_eq!(o.code, Some(2), "{case} {cmd:?}: {}", o.stderr);
            let errors: Vec<&str> =
                o.stderr.lines().filter(|l| l.starts_with("stereodnn: error: ")).collect();
            assert_eq!(errors.len(), 1, "{case}: {}", o.stderr);
            assert!(
                errors[0].contains(want) && errors[0].contains(p(&bad)),
                "{case}: want {want:?}: {}",
                errors[0]
            );
            assert!(!o.stderr.contains("panicked"), "{}", o.stderr);
            assert!(!out.exists(), "{case}: {} was written", out.display());
        }
    }

    // Conflicting and malformed options are usage errors.
    let o = run(&[
        "infer",
        "--stereo-calib",
        p(&calib),
        "--calib",
        p(&calib),
        "--left",
        p(&raw_l),
        "--right",
        p(&raw_r),
    ]);
    assert_eq!(o.code, Some(2), "{}", o.stderr);
    assert!(o.stderr.contains("cannot be used with"), "{}", o.stderr);
    let o = run(&["rectify", "--left", p(&raw_l), "--right", p(&raw_r), "--out", p(&out)]);
    assert_eq!(o.code, Some(2), "{}", o.stderr);
}

#[test]
fn ros_camera_info_pairs_are_read_and_their_matrices_used() {
    let dir = tempfile::tempdir().unwrap();
    let (calib, raw_l, raw_r, ..) = raw_pair(dir.path());
    // The same rig as ROS files: intrinsics, distortion, and the rectification computed above.
    let rig = CalibratedRig::read_opencv(&calib).unwrap();
    let flat = |rows: &[&[f64]]| {
        rows.iter().flat_map(|r| r.iter().map(|v| format!("{v:e}"))).collect::<Vec<_>>().join(", ")
    };
    let info = |cam: &CameraModel, r: &Mat3, pm: &[[f64; 4]; 3]| {
        format!(
            "image_width: 256\nimage_height: 160\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [{}]\n\
             distortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [{}]\n\
             rectification_matrix:\n  rows: 3\n  cols: 3\n  data: [{}]\nprojection_matrix:\n  rows: 3\n  cols: 4\n  data: [{}]\n",
            flat(&cam.k.iter().map(|r| &r[..]).collect::<Vec<_>>()),
            flat(&[cam.distortion.coefficients()]),
            flat(&r.iter().map(|r| &r[..]).collect::<Vec<_>>()),
            flat(&pm.iter().map(|r| &r[..]).collect::<Vec<_>>()),
        )
    };
    let rect = &rig.rectification;
    let (left_yaml, right_yaml) = (dir.path().join("left.yaml"), dir.path().join("right.yaml"));
    std::fs::write(&left_yaml, info(&rig.left, &rect.r1, &rect.p1)).unwrap();
    std::fs::write(&right_yaml, info(&rig.right, &rect.r2, &rect.p2)).unwrap();
    let (out_cv, out_ros) = (dir.path().join("cv"), dir.path().join("ros"));
    let base = ["--left", p(&raw_l), "--right", p(&raw_r), "--out"];
    let o = run(&[&["rectify", "--stereo-calib", p(&calib)][..], &base, &[p(&out_cv)]].concat());
    assert_eq!(o.code, Some(0), "{}", o.stderr);
    let o =
        run(&[&["rectify", "--stereo-calib", p(&left_yaml), p(&right_yaml)][..], &base, &[p(&out_ros)]]
            .concat());
    assert_eq!(o.code, Some(0), "{}", o.stderr);
    for f in ["left.png", "right.png"] {
        let (a, b) = (
            stereodnn_io::read_image(&out_cv.join(f)).unwrap(),
            stereodnn_io::read_image(&out_ros.join(f)).unwrap(),
        );
        let worst = a.data().iter().zip(b.data()).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
        assert!(worst <= 1.5 / 255.0, "{f}: ROS and OpenCV files rectify differently ({worst})");
    }
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out_ros.join("rectification.json")).unwrap()).unwrap();
    assert!(json["method"].as_str().unwrap().contains("ROS"), "{json}");
    assert!((json["baseline_m"].as_f64().unwrap() - 0.1).abs() < 1e-9);
}

/// `infer` of a rectified pair with `--calib CALIB` and the further flags `rest`.
fn infer_with_calib(left: &Path, right: &Path, calib: &Path, out: &Path, rest: &[&str]) -> Outcome {
    let args = ["infer", "--left", p(left), "--right", p(right), "--calib", p(calib), "--out", p(out)];
    run(&[&args[..], rest].concat())
}

/// The README's own-camera quick start on the bundled OAK-D pair: its rig as an OpenCV file
/// (`--stereo-calib`, identity rectification) and as stereodemo's JSON (`--calib`, no remap) give
/// the same focal length and baseline, the same disparity up to the remap's rounding, and depth;
/// the `rectification.json` written by the first reads back through `--calib` as the same rig.
#[test]
fn the_bundled_oakd_pair_runs_with_either_calibration_file() {
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/oakd");
    let (left, right) = (fixture.join("desk_left.png"), fixture.join("desk_right.png"));
    let dir = tempfile::tempdir().unwrap();
    let (out_cv, out_json, out_again) =
        (dir.path().join("cv"), dir.path().join("json"), dir.path().join("again"));
    // A quarter of the pixels keeps the test quick; the scale applies after rectification.
    let common = ["--model", "tiny-synth-v6", "--scale", "0.5", "--max-disp", "64"];
    let o =
        run(&[&["infer"][..], &calib_args(&fixture.join("stereo.yaml"), &left, &right, &out_cv), &common]
            .concat());
    assert_eq!(o.code, Some(0), "{}", o.stderr);
    let json_calib = fixture.join("stereodemo_calibration.json");
    let o = infer_with_calib(&left, &right, &json_calib, &out_json, &common);
    assert_eq!(o.code, Some(0), "{}", o.stderr);
    for f in ["disparity.png", "depth.png", "cloud.ply"] {
        assert!(out_cv.join(f).is_file() && out_json.join(f).is_file(), "{f} missing");
    }
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out_cv.join("rectification.json")).unwrap()).unwrap();
    assert!((summary["focal_px"].as_f64().unwrap() - 451.0344543457031).abs() < 1e-6, "{summary}");
    assert!((summary["baseline_m"].as_f64().unwrap() - 0.075).abs() < 1e-12, "{summary}");
    assert_eq!((summary["width"].as_u64(), summary["height"].as_u64()), (Some(640), Some(480)));

    let read = |dir: &Path| stereodnn_io::read_kitti_disparity(&dir.join("disparity.png")).unwrap();
    let (a, b) = (read(&out_cv), read(&out_json));
    let mut diffs: Vec<f32> = a
        .values_px()
        .iter()
        .zip(b.values_px())
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .map(|(x, y)| (x - y).abs())
        .collect();
    diffs.sort_by(f32::total_cmp);
    let (median, p99) = (diffs[diffs.len() / 2], diffs[diffs.len() * 99 / 100]);
    eprintln!(
        "OAK-D desk, --stereo-calib vs --calib: median |Δd| {median:.4} px, 99th percentile {p99:.4} px"
    );
    assert!(median <= 0.01 && p99 <= 0.5, "median {median} px, p99 {p99} px");

    // What --stereo-calib wrote is a rig --calib reads: the same depth to the bit.
    let o = infer_with_calib(&left, &right, &out_cv.join("rectification.json"), &out_again, &common);
    assert_eq!(o.code, Some(0), "{}", o.stderr);
    assert_eq!(
        std::fs::read(out_again.join("depth.png")).unwrap(),
        std::fs::read(out_json.join("depth.png")).unwrap()
    );
}
