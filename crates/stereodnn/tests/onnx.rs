//! `stereodnn export-onnx` (issue 7): the exported `tiny` and `ml-argmax` graphs run in ONNX
//! Runtime and give the Burn network's left disparity within 1e-3 px; errors are reported.
//!
//! ONNX Runtime comes from PyPI into `<repo>/.venv` through `scripts/onnx_venv.sh` (which .ci/run
//! calls first). If it cannot be set up, these tests FAIL with the reason: they do not skip.

use std::path::{Path, PathBuf};
use std::process::Command;

use burn::prelude::*;
use burn::tensor::TensorData;
use stereodnn_model::weights::{save, WeightsMeta};
use stereodnn_model::{Preset, StereoNetConfig};
use stereodnn_onnx::ort::{ensure_python, run_model, Array, RunOptions};
use stereodnn_onnx::Readout;

fn export_onnx(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_stereodnn")).arg("export-onnx").args(args).output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

fn python() -> PathBuf {
    ensure_python().unwrap_or_else(|e| {
        panic!(
            "ONNX Runtime is not available: {e}\n(needs python3 and PyPI the first time: run \
             scripts/onnx_venv.sh; .ci/run calls it before the tests)"
        )
    })
}

/// Deterministic values in [0, 1) from a 64-bit LCG.
fn uniform(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed.wrapping_add(0x9E37_79B9_7F4A_7C15);
    (0..n)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 40) as f32 / (1u64 << 24) as f32
        })
        .collect()
}

/// A stereo pair: the right image is the left moved 4 px to the left, plus a little noise.
fn pair(height: usize, width: usize) -> (Vec<f32>, Vec<f32>) {
    let n = 3 * height * width;
    let left = uniform(n, 7);
    let noise = uniform(n, 8);
    let right = (0..n)
        .map(|i| if i % width + 4 < width { left[i + 4] } else { left[i] } * 0.9 + 0.1 * noise[i])
        .collect();
    (left, right)
}

/// Saves a random network of `preset`, exports it with the CLI (`extra` arguments), runs both, Burn
/// with `readout`; returns the absolute differences in pixels, largest first.
fn cli_vs_burn(
    preset: Preset,
    max_disp: usize,
    (height, width): (usize, usize),
    (extra, readout): (&[&str], Readout),
    dir: &Path,
    py: &Path,
) -> Vec<f32> {
    let device = Device::flex();
    let net = StereoNetConfig::preset(preset, max_disp).init(&device);
    let weights = dir.join(format!("{preset}.safetensors"));
    save(&net, &weights, &WeightsMeta::for_config(net.config())).unwrap();
    let model = dir.join(format!("{preset}.onnx"));
    let (h, w) = (height.to_string(), width.to_string());
    let mut args = vec!["--model", weights.to_str().unwrap(), "--height", &h, "--width", &w, "--out"];
    args.push(model.to_str().unwrap());
    args.extend_from_slice(extra);
    let (code, stdout, stderr) = export_onnx(&args);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("Conv") && stdout.contains("opset 17"), "{stdout}");

    let (left, right) = pair(height, width);
    let shape = vec![1, 3, height, width];
    let burn_px = net
        .try_infer_left_with(
            Tensor::<4>::from_data(TensorData::new(left.clone(), shape.clone()), &device),
            Tensor::<4>::from_data(TensorData::new(right.clone(), shape.clone()), &device),
            readout,
        )
        .unwrap()
        .into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .unwrap();
    let (l, r) = (Array { shape: shape.clone(), values: left }, Array { shape, values: right });
    let ort = run_model(py, &model, &[("left", &l), ("right", &r)], &RunOptions::default())
        .unwrap_or_else(|e| panic!("{preset}: {e}"));
    assert_eq!(ort.shape, vec![1, 1, height, width]);
    let mut diffs: Vec<f32> = ort.values.iter().zip(&burn_px).map(|(a, b)| (a - b).abs()).collect();
    diffs.sort_by(|a, b| b.total_cmp(a));
    eprintln!("{preset} D={max_disp} {width}x{height} {readout:?}: max |ORT - Burn| = {:.2e} px", diffs[0]);
    diffs
}

#[test]
fn exported_tiny_and_ml_argmax_match_burn_in_onnx_runtime() {
    let py = python();
    let dir = tempfile::tempdir().unwrap();
    // 64 x 32 needs no padding for tiny (multiple of 8); 61 x 30 needs edge padding and a crop.
    let full: &[&str] = &["--readout", "full"];
    let unfused: &[&str] = &["--readout", "full", "--no-fused-first-layer"];
    for (preset, h, w, extra) in [
        (Preset::Tiny, 32, 64, full),
        (Preset::Tiny, 30, 61, full),
        (Preset::Tiny, 30, 61, unfused),
        (Preset::MlArgmax, 32, 64, &[][..]),
    ] {
        let err = cli_vs_burn(preset, 16, (h, w), (extra, Readout::Full), dir.path(), &py)[0];
        assert!(err <= 1e-3, "{preset} {w}x{h}: max |ONNX Runtime - Burn| = {err} px > 1e-3");
    }
    // The default graph reads out as `infer` does. The peak may flip where two planes' costs tie
    // within rounding: allow one pixel in a hundred.
    let diffs = cli_vs_burn(Preset::Tiny, 16, (30, 61), (&[], Readout::DEFAULT), dir.path(), &py);
    let flipped = diffs.iter().filter(|e| **e > 1e-3).count();
    assert!(flipped * 100 <= diffs.len(), "peak readout: {flipped} of {} pixels differ", diffs.len());
}

#[test]
fn preset_name_exports_a_random_network_of_that_shape() {
    let py = python();
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("small.onnx");
    let (code, stdout, stderr) = export_onnx(&[
        "--model",
        "small",
        "--height",
        "20",
        "--width",
        "36",
        "--max-disp",
        "10",
        "--out",
        model.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("small D=10"), "{stdout}");
    let (left, right) = pair(20, 36);
    let (l, r) = (
        Array { shape: vec![1, 3, 20, 36], values: left },
        Array { shape: vec![1, 3, 20, 36], values: right },
    );
    let out = run_model(&py, &model, &[("left", &l), ("right", &r)], &RunOptions::default()).unwrap();
    assert_eq!(out.shape, vec![1, 1, 20, 36]);
    assert!(out.values.iter().all(|v| (0.0..=9.0).contains(v)), "soft argmax outside 0..D-1");
}

#[test]
fn bad_arguments_fail_with_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.onnx");
    let out = out.to_str().unwrap();
    let (code, _, stderr) = export_onnx(&["--model", "huge", "--height", "8", "--width", "8", "--out", out]);
    assert_eq!(code, 2);
    assert!(stderr.contains("neither a preset") && stderr.contains("tiny"), "{stderr}");
    let (code, _, stderr) =
        export_onnx(&["--model", "tiny", "--height", "8", "--width", "8", "--max-disp", "7", "--out", out]);
    assert_eq!(code, 2);
    assert!(stderr.contains("max disparity 7"), "{stderr}");
    let (code, _, stderr) = export_onnx(&["--model", "tiny", "--height", "0", "--width", "8", "--out", out]);
    assert_eq!(code, 2, "{stderr}");

    // A weights file with a different --max-disp, and a file that is not safetensors.
    let device = Device::flex();
    let net = StereoNetConfig::preset(Preset::Tiny, 16).init(&device);
    let weights = dir.path().join("tiny.safetensors");
    save(&net, &weights, &WeightsMeta::for_config(net.config())).unwrap();
    let w = weights.to_str().unwrap();
    let (code, _, stderr) =
        export_onnx(&["--model", w, "--height", "8", "--width", "8", "--max-disp", "32", "--out", out]);
    assert_eq!(code, 2);
    assert!(stderr.contains("--max-disp 32 differs"), "{stderr}");
    let junk = dir.path().join("junk.safetensors");
    std::fs::write(&junk, b"not weights").unwrap();
    let (code, _, stderr) =
        export_onnx(&["--model", junk.to_str().unwrap(), "--height", "8", "--width", "8", "--out", out]);
    assert_eq!(code, 2);
    assert!(stderr.contains("not a valid safetensors"), "{stderr}");
    assert!(!Path::new(out).exists(), "no output on error");
}
