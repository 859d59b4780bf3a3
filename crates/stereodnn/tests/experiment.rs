//! `stereodnn experiment`: a tiny supervision run finishes and writes its outputs.

use std::process::Command;

#[test]
fn a_tiny_supervision_experiment_writes_results_table_and_chart() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sup");
    let output = Command::new(env!("CARGO_BIN_EXE_stereodnn"))
        .args(["experiment", "supervision", "--data", "synthetic", "--steps", "2", "--val", "1"])
        .args([
            "--max-disp",
            "8",
            "--crop",
            "32x16",
            "--synth-size",
            "40x16",
            "--train-count",
            "4",
            "--quiet",
        ])
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "stderr:\n{stderr}");
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("results.json")).unwrap()).unwrap();
    let arms = json["arms"].as_array().unwrap();
    assert_eq!(arms.len(), 10, "mono + 3 architectures × 3 losses");
    for a in arms {
        let d1 = a["val"]["d1_pct"].as_f64().unwrap();
        assert!((0.0..=100.0).contains(&d1), "{a}");
    }
    let table = std::fs::read_to_string(out.join("table.md")).unwrap();
    assert!(table.contains("| baseline |") && table.contains("8.8 %"), "{table}");
    let png = std::fs::read(out.join("chart.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    // Weights are removed unless --keep-weights; the logs stay.
    assert!(out.join("runs/baseline_lidar-photo/train.jsonl").is_file());
    assert!(!out.join("runs/baseline_lidar-photo/checkpoints").exists());
    // A bad size is refused with a message.
    let bad = Command::new(env!("CARGO_BIN_EXE_stereodnn"))
        .args(["experiment", "architecture", "--crop", "64by32", "--out"])
        .arg(dir.path().join("x"))
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("WIDTHxHEIGHT"));
}

/// Two seeds, a separate held-out folder and a real pair: mean ± spread cells, per-seed folders,
/// the real-pair table without an SGBM row; a rerun continues (nothing retrained), other options
/// are refused.
#[test]
fn seeds_real_pairs_and_a_held_out_folder() {
    let dir = tempfile::tempdir().unwrap();
    let bin = env!("CARGO_BIN_EXE_stereodnn");
    for (name, seed, count) in [("train", "5", "4"), ("val", "6", "1")] {
        let synth = Command::new(bin)
            .args(["synth", "--count", count, "--seed", seed, "--width", "40", "--height", "16"])
            .args(["--max-disp", "7", "--quiet", "--out"])
            .arg(dir.path().join(name))
            .output()
            .unwrap();
        assert!(synth.status.success(), "{}", String::from_utf8_lossy(&synth.stderr));
    }
    // A real pair: the held-out synthetic pair's images with its truth, at D = 8.
    let pair = dir.path().join("pair");
    std::fs::create_dir_all(&pair).unwrap();
    let val = dir.path().join("val");
    let first = |sub: &str| {
        let mut files: Vec<_> =
            std::fs::read_dir(val.join("training").join(sub)).unwrap().map(|e| e.unwrap().path()).collect();
        files.sort();
        files[0].clone()
    };
    std::fs::copy(first("image_2"), pair.join("left.png")).unwrap();
    std::fs::copy(first("image_3"), pair.join("right.png")).unwrap();
    std::fs::copy(first("disp_occ_0"), pair.join("gt_disp.png")).unwrap();
    std::fs::write(pair.join("max_disp"), "8\n").unwrap();

    let out = dir.path().join("arch");
    let run = |steps: &str| {
        Command::new(bin)
            .args(["experiment", "architecture", "--only", "tiny", "--seeds", "2", "--steps", steps])
            .args(["--max-disp", "8", "--crop", "32x16", "--val", "1", "--quiet", "--layout", "synth"])
            .arg("--data")
            .arg(dir.path().join("train"))
            .arg("--val-data")
            .arg(&val)
            .arg("--real-pairs")
            .arg(&pair)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap()
    };
    let output = run("2");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "stderr:\n{stderr}");
    let table = std::fs::read_to_string(out.join("table.md")).unwrap();
    assert!(table.contains("n = 2 seeds") && table.contains(" ± "), "{table}");
    assert!(
        table.contains("| arm | pair | mean | held-out D1-all |") && table.contains("No SGBM row"),
        "{table}"
    );
    for seed in [42, 43] {
        assert!(out.join(format!("runs/tiny_lidar-photo/seed-{seed}/result.json")).is_file());
    }
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("results.json")).unwrap()).unwrap();
    assert_eq!(json["budget"]["data"]["val_path"].as_str(), Some(val.to_str().unwrap()));
    assert_eq!(json["arms"][1]["real"]["pairs"][0]["max_disp_px"], 8);

    let again = run("2");
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert!(again.status.success() && stderr.matches("not retrained").count() == 2, "stderr:\n{stderr}");
    let other = run("3");
    let stderr = String::from_utf8_lossy(&other.stderr);
    assert!(!other.status.success() && stderr.contains("steps: 2 → 3"), "stderr:\n{stderr}");
}
