//! `stereodnn bench`: it times the readout the commands use unless told otherwise.

use std::process::Command;

fn bench(extra: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_stereodnn"))
        .args(["bench", "--model", "tiny", "--height", "24", "--width", "48", "--max-disp", "8"])
        .args(["--repeats", "1"])
        .args(extra)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

fn row(extra: &[&str]) -> serde_json::Value {
    let mut args = vec!["--json"];
    args.extend_from_slice(extra);
    let (code, stdout, stderr) = bench(&args);
    assert_eq!(code, 0, "{stderr}");
    let rows: Vec<serde_json::Value> = stdout.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(rows.len(), 1, "{stdout}");
    rows.into_iter().next().unwrap()
}

#[test]
fn bench_times_the_default_readout_unless_told() {
    let peak = row(&[]);
    assert_eq!(peak["row"], "tiny 48x24x8");
    assert_eq!(peak["readout"], "soft argmax within ±6 px of the peak");
    for engine in ["runtime_ms", "burn_ms", "refine_ms"] {
        assert!(peak[engine].as_f64().is_some_and(|ms| ms > 0.0), "{engine}: {peak}");
    }
    assert_eq!(row(&["--peak-radius-px", "2"])["readout"], "soft argmax within ±2 px of the peak");
    assert_eq!(row(&["--readout", "full"])["readout"], "full soft argmax");

    assert!(row(&["--refine", "none"])["refine_ms"].is_null(), "no refinement, no time");

    let (code, stdout, stderr) = bench(&[]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.starts_with("Readout: soft argmax within ±6 px of the peak"), "{stdout}");
    assert!(stdout.contains("Refinement: weighted median (radius 3 px"), "{stdout}");

    let (code, _, stderr) = bench(&["--readout", "full", "--peak-radius-px", "3"]);
    assert_eq!(code, 2, "a radius with the full readout is refused: {stderr}");
    assert!(stderr.contains("--peak-radius-px 3"), "{stderr}");
    // Training steps have no readout option to honour: refused rather than ignored.
    for extra in
        [["--readout", "peak"], ["--peak-radius-px", "2"], ["--refine", "none"], ["--refine-radius-px", "2"]]
    {
        let (code, _, stderr) = bench(&[&["--train"], &extra[..]].concat());
        assert_eq!(code, 2, "--train with {extra:?}: {stderr}");
        assert!(stderr.contains("cannot be used with"), "{stderr}");
    }
}

#[test]
fn a_time_budget_keeps_timing_and_a_bad_one_is_refused() {
    let one = row(&["--engine", "runtime"]);
    assert_eq!(one["runtime_runs"], 1, "--repeats 1 and no budget: one timed run: {one}");
    let more = row(&["--engine", "runtime", "--budget-s", "0.5"]);
    // A 48×24 tiny run takes a few ms: half a second holds many.
    assert!(more["runtime_runs"].as_u64().is_some_and(|n| n > 1), "{more}");
    let (code, _, stderr) = bench(&["--train", "--budget-s", "1"]);
    assert_eq!(code, 2, "training steps take no time budget: {stderr}");
    assert!(stderr.contains("cannot be used with"), "{stderr}");
    for bad in ["-1", "inf", "NaN"] {
        let (code, _, stderr) = bench(&["--engine", "runtime", "--budget-s", bad]);
        assert_eq!(code, 2, "--budget-s {bad}: {stderr}");
        assert!(stderr.contains("--budget-s"), "{stderr}");
    }
}
