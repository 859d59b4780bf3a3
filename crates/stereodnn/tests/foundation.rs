//! End-to-end tests of `stereodnn score` and `stereodnn colorize` on the bundled Aloe fixture.
//!
//! The metrics are recomputed here with plain loops written from the devkit / evaldisp rules
//! (independently of `stereodnn-metrics`), and must agree with the binary to 1e-6.

use std::path::{Path, PathBuf};
use std::process::Command;
use stereodnn_core::DisparityMap;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_stereodnn"))
}

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/aloe").join(name)
}

/// Deterministic pseudo-random numbers in [0, 1) (64-bit LCG, top bits).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A perturbed copy of the ground truth: small noise everywhere, large errors on ~10 % of the
/// pixels, holes (invalid) on ~5 %, including whole runs touching the left border.
fn perturb(gt: &DisparityMap) -> Vec<f32> {
    let mut rng = Lcg(2018);
    let (w, h) = (gt.width(), gt.height());
    let mut out = vec![f32::INFINITY; w * h];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let base = gt.get(x, y).unwrap_or(20.0);
            let r = rng.next();
            out[i] = if r < 0.05 || (y % 50 == 7 && x < 12) {
                f32::INFINITY
            } else if r < 0.15 {
                base + (rng.next() * 20.0 - 10.0) as f32
            } else {
                base + (rng.next() * 1.6 - 0.8) as f32
            };
        }
    }
    out
}

/// The devkit's interpolateBackground, written over a `-1 = invalid` buffer like the C++.
fn devkit_interpolate(d: &mut [f32], w: usize, h: usize) {
    for v in 0..h {
        let mut count = 0;
        for u in 0..w {
            if d[v * w + u] >= 0.0 {
                if count >= 1 {
                    let (u1, u2) = (u - count, u - 1);
                    if u1 > 0 && u2 < w - 1 {
                        let ipol = d[v * w + u1 - 1].min(d[v * w + u2 + 1]);
                        for uc in u1..=u2 {
                            d[v * w + uc] = ipol;
                        }
                    }
                }
                count = 0;
            } else {
                count += 1;
            }
        }
        if let Some(u) = (0..w).find(|&u| d[v * w + u] >= 0.0) {
            for u2 in 0..u {
                d[v * w + u2] = d[v * w + u];
            }
        }
        if let Some(u) = (0..w).rev().find(|&u| d[v * w + u] >= 0.0) {
            for u2 in u + 1..w {
                d[v * w + u2] = d[v * w + u];
            }
        }
    }
    for u in 0..w {
        if let Some(v) = (0..h).find(|&v| d[v * w + u] >= 0.0) {
            for v2 in 0..v {
                d[v2 * w + u] = d[v * w + u];
            }
        }
        if let Some(v) = (0..h).rev().find(|&v| d[v * w + u] >= 0.0) {
            for v2 in v + 1..h {
                d[v2 * w + u] = d[v * w + u];
            }
        }
    }
}

fn write_pfm(path: &Path, w: usize, h: usize, values: &[f32]) {
    let mut bytes = format!("Pf\n{w} {h}\n-1.0\n").into_bytes();
    for y in (0..h).rev() {
        for x in 0..w {
            bytes.extend_from_slice(&values[y * w + x].to_le_bytes());
        }
    }
    std::fs::write(path, bytes).unwrap();
}

#[test]
fn score_matches_an_independent_computation_on_aloe() {
    let gt_path = fixture("gt_disp.png");
    let gt = stereodnn_io::read_kitti_disparity(&gt_path).unwrap();
    let (w, h) = (gt.width(), gt.height());
    assert_eq!((w, h), (320, 277));
    let pred = perturb(&gt);
    let dir = tempfile::tempdir().unwrap();
    let pred_path = dir.path().join("pred.pfm");
    write_pfm(&pred_path, w, h, &pred);

    // Independent computation.
    let mut ipol: Vec<f32> = pred.iter().map(|d| if d.is_finite() { *d } else { -1.0 }).collect();
    devkit_interpolate(&mut ipol, w, h);
    let (mut n_gt, mut n_d1, mut n_est) = (0u64, 0u64, 0u64);
    let (mut n_mb, mut n_bad2, mut n_inv, mut mb_sum) = (0u64, 0u64, 0u64, 0f64);
    let (mut n_epe, mut epe_sum, mut filled_sum) = (0u64, 0f64, 0f64);
    for i in 0..w * h {
        if !gt.valid()[i] {
            continue;
        }
        let g = gt.values_px()[i];
        n_gt += 1;
        let e = (g - ipol[i]).abs();
        filled_sum += f64::from(e);
        if e > 3.0 && e / g.abs() > 0.05 {
            n_d1 += 1;
        }
        n_mb += 1;
        if pred[i].is_finite() {
            n_est += 1;
            let err = (pred[i].max(0.0) - g).abs();
            mb_sum += f64::from(err);
            if err > 2.0 {
                n_bad2 += 1;
            }
            n_epe += 1;
            epe_sum += f64::from((pred[i] - g).abs());
        } else {
            n_inv += 1;
        }
    }
    let d1 = 100.0 * n_d1 as f64 / n_gt as f64;
    let bad2 = 100.0 * n_bad2 as f64 / n_mb as f64;
    let epe = epe_sum / n_epe as f64;
    let epe_filled = filled_sum / n_gt as f64;
    let density = 100.0 * n_est as f64 / n_gt as f64;
    let avgerr = mb_sum / (n_mb - n_inv) as f64;
    assert!(d1 > 1.0 && d1 < 50.0 && n_inv > 0, "the perturbation must produce outliers and holes: {d1}");

    let out =
        bin().args(["score", "--json", "--pred"]).arg(&pred_path).arg("--gt").arg(&gt_path).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let s = &json["summary"]["all"];
    let get = |k: &str| s[k].as_f64().unwrap_or_else(|| panic!("{k} missing in {s}"));
    for (name, got, want) in [
        ("d1_all_pct", get("d1_all_pct"), d1),
        ("d1_bg_pct", get("d1_bg_pct"), d1),
        ("mb_bad_2_pct", get("mb_bad_2_pct"), bad2),
        ("epe_px", get("epe_px"), epe),
        ("epe_filled_px", get("epe_filled_px"), epe_filled),
        ("density_pct", get("density_pct"), density),
        ("mb_avgerr_px", get("mb_avgerr_px"), avgerr),
    ] {
        assert!((got - want).abs() < 1e-6, "{name}: binary {got} vs independent {want}");
    }
    assert!(json["summary"]["all"]["d1_fg_pct"].is_null());
    assert_eq!(json["counts"]["all"]["kitti"]["pixels_all"].as_u64(), Some(n_gt));

    // The table form prints the same D1.
    let out = bin().args(["score", "--pred"]).arg(&pred_path).arg("--gt").arg(&gt_path).output().unwrap();
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains(&format!("{d1:.4}")) && text.contains(&format!("{epe_filled:.4}")), "{text}");
    assert!((epe_filled - epe).abs() > 1e-3, "holes must change the EPE: {epe_filled} vs {epe}");
}

#[test]
fn score_with_noc_mask_and_identity() {
    let gt_path = fixture("gt_disp.png");
    let dir = tempfile::tempdir().unwrap();
    // A noc mask with the left 40 columns "occluded" (Middlebury convention: 255 = visible).
    let (w, h) = (320u32, 277u32);
    let mask = image::GrayImage::from_fn(w, h, |x, _| image::Luma([if x < 40 { 128 } else { 255 }]));
    let mask_path = dir.path().join("mask0nocc.png");
    mask.save(&mask_path).unwrap();
    let out = bin()
        .args(["score", "--json", "--pred"])
        .arg(&gt_path)
        .arg("--gt")
        .arg(&gt_path)
        .arg("--noc-mask")
        .arg(&mask_path)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for region in ["all", "noc"] {
        let s = &json["summary"][region];
        assert_eq!(s["d1_all_pct"].as_f64(), Some(0.0), "{region}");
        assert_eq!(s["epe_px"].as_f64(), Some(0.0), "{region}");
        assert_eq!(s["epe_filled_px"].as_f64(), Some(0.0), "{region}");
        assert_eq!(s["density_pct"].as_f64(), Some(100.0), "{region}");
    }
    let all = json["counts"]["all"]["kitti"]["pixels_all"].as_u64().unwrap();
    let noc = json["counts"]["noc"]["kitti"]["pixels_all"].as_u64().unwrap();
    assert!(noc < all && noc > all / 2, "{noc} vs {all}");
}

fn assert_fails_cleanly(args: &[&std::ffi::OsStr], needle: &str) {
    let out = bin().args(args).output().unwrap();
    assert_eq!(out.status.code(), Some(2), "args {args:?}");
    assert!(out.stdout.is_empty(), "no partial output expected: {}", String::from_utf8_lossy(&out.stdout));
    let err = String::from_utf8(out.stderr).unwrap();
    assert_eq!(err.lines().count(), 1, "one line expected: {err}");
    assert!(err.starts_with("stereodnn: error: ") && err.contains(needle), "{err} (wanted {needle})");
}

#[test]
fn bad_inputs_exit_2_with_one_line_and_no_output() {
    let dir = tempfile::tempdir().unwrap();
    let gt = fixture("gt_disp.png");
    let junk = dir.path().join("junk.pfm");
    std::fs::write(&junk, b"Pf\n10 10\n-1\n\0\0").unwrap();
    let small = dir.path().join("small.pfm");
    write_pfm(&small, 3, 2, &[1.0; 6]);
    let missing = dir.path().join("missing.png");
    let os = |s: &str| std::ffi::OsString::from(s);
    let p = |p: &Path| p.as_os_str().to_owned();

    let cases: Vec<(Vec<std::ffi::OsString>, &str)> = vec![
        (vec![os("score"), os("--pred"), p(&junk), os("--gt"), p(&gt)], "truncated"),
        (vec![os("score"), os("--pred"), p(&missing), os("--gt"), p(&gt)], "missing.png"),
        (vec![os("score"), os("--pred"), p(&small), os("--gt"), p(&gt)], "3×2"),
        (
            vec![os("score"), os("--pred"), p(&gt), os("--gt"), p(&gt), os("--gt-scale"), os("0")],
            "--gt-scale",
        ),
        (
            vec![os("score"), os("--pred"), p(&gt), os("--gt"), p(&gt), os("--noc-mask"), p(&small)],
            "non-occlusion",
        ),
    ];
    for (args, needle) in &cases {
        let refs: Vec<&std::ffi::OsStr> = args.iter().map(|a| a.as_os_str()).collect();
        assert_fails_cleanly(&refs, needle);
    }

    // colorize: the error map's ground truth has the wrong size, so neither output may appear.
    let out_png = dir.path().join("out.png");
    let err_png = dir.path().join("err.png");
    let args = [
        os("colorize"),
        os("--disp"),
        p(&gt),
        os("--out"),
        p(&out_png),
        os("--error-vs"),
        p(&small),
        os("--error-out"),
        p(&err_png),
    ];
    let refs: Vec<&std::ffi::OsStr> = args.iter().map(|a| a.as_os_str()).collect();
    assert_fails_cleanly(&refs, "3×2");
    // A bird's-eye view without a calibration.
    let args = [os("colorize"), os("--disp"), p(&gt), os("--out"), p(&out_png), os("--topdown"), p(&err_png)];
    let refs: Vec<&std::ffi::OsStr> = args.iter().map(|a| a.as_os_str()).collect();
    assert_fails_cleanly(&refs, "calibration");
    assert!(!out_png.exists() && !err_png.exists());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2, "only the two inputs remain");
}

#[test]
fn colorize_writes_all_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let (out, err, top, ply, depth) = (
        dir.path().join("c.png"),
        dir.path().join("e.png"),
        dir.path().join("t.png"),
        dir.path().join("c.ply"),
        dir.path().join("d.png"),
    );
    let status = bin()
        .args(["colorize", "--colormap", "paper", "--disp"])
        .arg(fixture("gt_disp.png"))
        .arg("--out")
        .arg(&out)
        .arg("--error-vs")
        .arg(fixture("gt_disp.png"))
        .arg("--error-out")
        .arg(&err)
        .arg("--topdown")
        .arg(&top)
        .arg("--overlay")
        .arg(fixture("gt_disp.png"))
        .arg("--ply")
        .arg(&ply)
        .arg("--depth-png")
        .arg(&depth)
        .arg("--image")
        .arg(fixture("left.png"))
        .args(["--focal-px", "935", "--baseline-m", "0.16"])
        .output()
        .unwrap();
    assert!(status.status.success(), "{}", String::from_utf8_lossy(&status.stderr));
    let colour = image::open(&out).unwrap().into_rgb8();
    assert_eq!(colour.dimensions(), (320, 277));
    // The largest disparity is drawn white, an unknown pixel black.
    let gt = stereodnn_io::read_kitti_disparity(&fixture("gt_disp.png")).unwrap();
    let max = gt.max_valid().unwrap();
    let i = gt.values_px().iter().position(|d| *d == max).unwrap();
    assert_eq!(colour.get_pixel((i % 320) as u32, (i / 320) as u32).0, [255, 255, 255]);
    let j = gt.valid().iter().position(|v| !v).unwrap();
    assert_eq!(colour.get_pixel((j % 320) as u32, (j / 320) as u32).0, [0, 0, 0]);
    // Error map of the truth against itself: every known pixel has the lowest error colour.
    let e = image::open(&err).unwrap().into_rgb8();
    assert_eq!(e.get_pixel((i % 320) as u32, (i / 320) as u32).0, [49, 54, 149]);
    let ply_bytes = std::fs::read(&ply).unwrap();
    let header = String::from_utf8_lossy(&ply_bytes[..300.min(ply_bytes.len())]).to_string();
    assert!(header.contains(&format!("element vertex {}", gt.valid_count())), "{header}");
    let top = image::open(&top).unwrap();
    assert_eq!(top.width().max(top.height()), 640);
    let d = stereodnn_io::read_kitti_disparity(&depth).unwrap();
    // depth = 935 · 0.16 / d, stored × 256.
    let z = d.get((i % 320) as usize, i / 320).unwrap();
    assert!((z - 935.0 * 0.16 / max).abs() < 1.0 / 256.0, "{z}");
}
