//! CLI tests of `stereodnn synth` (owned by the data engineer).

use std::path::Path;
use std::process::Command;

fn synth(out: &Path, extra: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_stereodnn"))
        .arg("synth")
        .arg("--out")
        .arg(out)
        .args(["--width", "64", "--height", "32", "--max-disp", "16", "--quiet"])
        .args(extra)
        .output()
        .expect("run stereodnn")
}

fn files(root: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p.strip_prefix(root).unwrap().to_path_buf());
            }
        }
    }
    out.sort();
    out
}

#[test]
fn synth_writes_the_kitti_layout_deterministically() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    for (out, threads) in [(&a, "1"), (&b, "3")] {
        let o = synth(out, &["--count", "3", "--seed", "5", "--threads", threads]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let listed = files(&a);
    assert_eq!(listed, files(&b));
    for folder in [
        "image_2",
        "image_3",
        "disp_occ_0",
        "disp_noc_0",
        "obj_map",
        "disp_occ_right",
        "lidar_left",
        "lidar_right",
    ] {
        for i in 0..3 {
            let p = Path::new("training").join(folder).join(format!("00000{i}_10.png"));
            assert!(listed.contains(&p), "missing {}", p.display());
        }
    }
    assert!(listed.contains(&Path::new("training/calib_cam_to_cam/000002.txt").to_path_buf()));
    assert!(listed.contains(&Path::new("README.md").to_path_buf()));
    // Same seed, any thread count: byte-identical files.
    for f in &listed {
        assert_eq!(std::fs::read(a.join(f)).unwrap(), std::fs::read(b.join(f)).unwrap(), "{}", f.display());
    }
    // The disparity PNGs are KITTI 16-bit and below --max-disp.
    let d = stereodnn_io::read_kitti_disparity(&a.join("training/disp_occ_0/000001_10.png")).unwrap();
    assert_eq!((d.width(), d.height(), d.valid_count()), (64, 32, 64 * 32));
    assert!(d.max_valid().unwrap() < 16.0);
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("synth.json")).unwrap()).unwrap();
    assert_eq!(manifest["count"], 3);
    assert_eq!(manifest["seed"], 5);

    // Another seed gives other pairs.
    let c = dir.path().join("c");
    assert!(synth(&c, &["--count", "1", "--seed", "6"]).status.success());
    let img = "training/image_2/000000_10.png";
    assert_ne!(std::fs::read(a.join(img)).unwrap(), std::fs::read(c.join(img)).unwrap());
}

#[test]
fn synth_refuses_bad_settings_with_exit_code_2() {
    let dir = tempfile::tempdir().unwrap();
    let o = synth(&dir.path().join("x"), &["--count", "0"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--count"));
    let o = Command::new(env!("CARGO_BIN_EXE_stereodnn"))
        .args(["synth", "--count", "1", "--width", "4", "--height", "4", "--out"])
        .arg(dir.path().join("y"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.starts_with("stereodnn: error:") && err.contains("4×4"), "{err}");
}

#[test]
fn synth_sensor_flags_change_the_images_and_keep_the_truth() {
    let dir = tempfile::tempdir().unwrap();
    let (plain, real, one) = (dir.path().join("plain"), dir.path().join("real"), dir.path().join("one"));
    assert!(synth(&plain, &["--count", "2", "--seed", "3"]).status.success());
    let o =
        synth(&real, &["--count", "2", "--seed", "3", "--sensor", "realistic", "--jpeg-quality", "80..90"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // A flag without a value switches its effect on at the realistic setting.
    let o = synth(&one, &["--count", "1", "--seed", "3", "--vertical-misalign-px", "--grey-fraction", "1"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let read = |root: &Path, f: &str| std::fs::read(root.join("training").join(f)).unwrap();
    for f in ["image_2/000001_10.png", "image_3/000001_10.png"] {
        assert_ne!(read(&plain, f), read(&real, f), "{f}");
    }
    for f in ["disp_occ_0/000001_10.png", "disp_noc_0/000001_10.png", "lidar_left/000001_10.png"] {
        assert_eq!(read(&plain, f), read(&real, f), "{f}");
    }
    let manifest = |root: &Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(root.join("synth.json")).unwrap()).unwrap()
    };
    assert!(manifest(&plain)["config"].get("sensor").is_none(), "no sensor section while it is off");
    let sensor = &manifest(&real)["config"]["sensor"];
    assert_eq!(
        (sensor["jpeg_quality"][0].as_u64(), sensor["grey_probability"].as_f64()),
        (Some(80), Some(0.3))
    );
    let sensor = &manifest(&one)["config"]["sensor"];
    assert_eq!(sensor["vertical_misalign_max_px"].as_f64(), Some(0.3));
    assert_eq!(
        (sensor["grey_probability"].as_f64(), sensor["jpeg_probability"].as_f64()),
        (Some(1.0), Some(0.0))
    );
    let grey = image::open(one.join("training/image_2/000000_10.png")).unwrap().to_rgb8();
    assert!(grey.pixels().all(|p| p[0] == p[1] && p[1] == p[2]));
}

#[test]
fn synth_refuses_bad_sensor_settings_with_one_line_and_exit_code_2() {
    let dir = tempfile::tempdir().unwrap();
    for (flag, value, says) in [
        ("--grey-fraction", "1.5", "grey probability"),
        ("--jpeg-quality", "95..90", "JPEG quality"),
        ("--full-well-e", "10..abc", "not a number"),
        ("--vertical-misalign-px", "9", "vertical misalignment"),
        ("--motion-blur-px", "-1", "motion blur"),
    ] {
        let o = synth(&dir.path().join("x"), &["--count", "1", flag, value]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{flag} {value}: {err}");
        assert!(
            err.starts_with("stereodnn: error:") && err.contains(says) && err.lines().count() == 1,
            "{err}"
        );
    }
}
