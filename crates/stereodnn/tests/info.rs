//! `stereodnn info`: weight counts of the paper (issue 3) and the JSON output.

use std::process::Command;

fn info(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_stereodnn")).arg("info").args(args).output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

#[test]
fn json_reports_the_paper_weight_counts() {
    let (code, stdout, stderr) = info(&["--json", "--max-disp", "96"]);
    assert_eq!(code, 0, "{stderr}");
    let expected = [
        ("baseline", 2_788_321u64),
        ("ml-argmax", 3_121_346),
        ("correlation", 2_733_889),
        ("no-bottleneck", 243_521),
        ("single-tower", 2_788_321),
        ("small", 1_782_849),
        ("tiny", 489_505),
    ];
    let rows: Vec<serde_json::Value> = stdout.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(rows.len(), expected.len(), "{stdout}");
    for (name, params) in expected {
        let row = rows.iter().find(|r| r["name"] == name).unwrap_or_else(|| panic!("no {name} in {stdout}"));
        assert_eq!(row["params"].as_u64(), Some(params), "{name}");
        assert!(row["macs"].as_u64().unwrap() > 0);
        assert!(row["activation_bytes"].as_u64().unwrap() > 0);
    }
}

#[test]
fn one_preset_table_and_errors() {
    let (code, stdout, _) =
        info(&["--model", "tiny", "--height", "161", "--width", "513", "--max-disp", "48"]);
    assert_eq!(code, 0);
    assert!(stdout.contains("tiny") && stdout.contains("489505"), "{stdout}");
    let (code, _, stderr) = info(&["--model", "enormous"]);
    assert_eq!(code, 2);
    assert!(stderr.contains("stereodnn: error:") && stderr.contains("enormous"), "{stderr}");
    let (code, _, stderr) = info(&["--max-disp", "7"]);
    assert_eq!(code, 2, "{stderr}");
}
