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
