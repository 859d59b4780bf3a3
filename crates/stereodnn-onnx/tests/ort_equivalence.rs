//! Exported graphs run in ONNX Runtime give the Burn network's left disparity (every preset,
//! sizes that need image padding, extra cost-volume planes and cropping).
//!
//! Needs python3 and PyPI on first use: `scripts/onnx_venv.sh` creates `<repo>/.venv` with
//! onnxruntime, numpy and onnx. If that fails the test fails (CI installs it first).

use burn::prelude::*;
use burn::tensor::TensorData;
use stereodnn_model::weights::{from_bytes, to_bytes, WeightsMeta};
use stereodnn_model::StereoNet;
use stereodnn_model::{Preset, StereoNetConfig};
use stereodnn_onnx::ort::{ensure_python, run_model, Array, RunOptions};
use stereodnn_onnx::{export, read_weights_file, ExportSize, Readout};

/// Deterministic values in [0, 1) (64-bit LCG), no extra dependency.
fn uniform(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    (0..n)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 40) as f32 / (1u64 << 24) as f32
        })
        .collect()
}

fn python() -> std::path::PathBuf {
    match ensure_python() {
        Ok(p) => p,
        Err(e) => panic!(
            "ONNX Runtime is not available: {e}\n(the test needs python3 and PyPI the first time; \
             run scripts/onnx_venv.sh, which .ci/run calls before the tests)"
        ),
    }
}

/// A randomly initialized network whose upsampler weights are multiplied by `gain`, so that the
/// cost has a wide range and the softmax is peaked (a near-uniform softmax would hide errors).
/// Returns the network and its weights file bytes.
fn sharpened(preset: Preset, max_disp: usize, gain: f32, device: &Device) -> (StereoNet, Vec<u8>) {
    // A fixed seed, taken under a lock (the RNG is global to the device and the tests of this
    // binary run in parallel): the same weights every run, so the output-range check below cannot
    // pass or fail by chance.
    static INIT: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let net = {
        let _guard = INIT.lock().unwrap_or_else(|e| e.into_inner());
        device.seed(max_disp as u64 * 31 + preset.to_string().len() as u64);
        StereoNetConfig::preset(preset, max_disp).init(device)
    };
    let meta = WeightsMeta::for_config(net.config());
    let bytes = to_bytes(&net, &meta).unwrap();
    let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let tensors: Vec<(String, Vec<usize>, Vec<u8>)> = file
        .tensors()
        .into_iter()
        .map(|(name, view)| {
            let scale = if name.starts_with("upsampler.") { gain } else { 1.0 };
            let data = view
                .data()
                .chunks_exact(4)
                .flat_map(|b| (f32::from_le_bytes([b[0], b[1], b[2], b[3]]) * scale).to_le_bytes())
                .collect();
            (name, view.shape().to_vec(), data)
        })
        .collect();
    let views: Vec<(String, safetensors::tensor::TensorView)> = tensors
        .iter()
        .map(|(n, s, d)| {
            (n.clone(), safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), d).unwrap())
        })
        .collect();
    let bytes = safetensors::serialize(views, header.metadata().clone()).unwrap();
    let (net, _) = from_bytes(&bytes, device, "sharpened".as_ref()).unwrap();
    (net, bytes)
}

/// Exports `preset` with random weights and `readout`, runs it in ONNX Runtime and in Burn;
/// returns the absolute differences of the left disparity in pixels, largest first.
fn compare(
    preset: Preset,
    max_disp: usize,
    (height, width): (usize, usize),
    fused: bool,
    readout: Readout,
    python: &std::path::Path,
) -> Vec<f32> {
    let device = Device::flex();
    let (net, bytes) = sharpened(preset, max_disp, 50.0, &device);
    let dir = tempfile::tempdir().unwrap();
    let weights = dir.path().join(format!("{preset}.safetensors"));
    std::fs::write(&weights, bytes).unwrap();
    let model = dir.path().join(format!("{preset}.onnx"));
    let file = read_weights_file(&weights).unwrap();
    let config = file.config.with_fused_first_layer(fused);
    let summary = export(&config, &file.weights, ExportSize { height, width }, readout, &model).unwrap();
    assert_eq!(summary.op_types.contains(&"Gather".to_string()), fused && preset != Preset::Correlation);
    assert!(summary.nodes > 10, "{summary:?}");

    let n = 3 * height * width;
    let left = uniform(n, 1);
    // The right image is the left shifted by 3 px (plus noise), so the volume has structure.
    let right: Vec<f32> = (0..n)
        .map(|i| {
            let x = i % width;
            if x + 3 < width {
                left[i + 3]
            } else {
                left[i]
            }
        })
        .zip(uniform(n, 2))
        .map(|(v, r)| 0.9 * v + 0.1 * r)
        .collect();
    let shape = vec![1, 3, height, width];
    let burn_out = net
        .try_infer_left_with(
            Tensor::<4>::from_data(TensorData::new(left.clone(), shape.clone()), &device),
            Tensor::<4>::from_data(TensorData::new(right.clone(), shape.clone()), &device),
            readout,
        )
        .unwrap();
    assert_eq!(burn_out.dims(), [1, 1, height, width]);
    let burn_px = burn_out.into_data().convert::<f32>().try_to_vec::<f32>().unwrap();

    let l = Array { shape: shape.clone(), values: left };
    let r = Array { shape, values: right };
    let ort = run_model(python, &model, &[("left", &l), ("right", &r)], &RunOptions::default())
        .unwrap_or_else(|e| panic!("{preset}: ONNX Runtime failed: {e}"));
    assert_eq!(ort.shape, vec![1, 1, height, width], "{preset}");
    assert!(burn_px.iter().all(|v| v.is_finite() && *v >= 0.0 && *v <= max_disp as f32), "{preset}");
    let mut diffs: Vec<f32> = ort.values.iter().zip(&burn_px).map(|(x, y)| (x - y).abs()).collect();
    diffs.sort_by(|a, b| b.total_cmp(a));
    let err = diffs[0];
    let (lo, hi) = burn_px.iter().fold((f32::MAX, f32::MIN), |(lo, hi), v| (lo.min(*v), hi.max(*v)));
    eprintln!("{preset} fused={fused} {readout:?} D={max_disp} {height}x{width}: disparity {lo:.2}..{hi:.2} px, max abs difference {err:.2e} px");
    // A near-constant output would make the comparison weak (ml-argmax with random weights spreads
    // its sigmoid over ~10 % of D at most).
    assert!(
        hi - lo > 0.05 * max_disp as f32,
        "{preset}: output range {lo}..{hi} too narrow for a meaningful test"
    );
    diffs
}

#[test]
fn tiny_and_ml_argmax_match_burn_in_onnx_runtime() {
    let python = python();
    // 30 x 45 is not a multiple of 8 (edge padding + crop); D = 12 gives 6 planes padded to 8.
    // Tiny also with the literal concat volume (unfused first conv); no-bottleneck with D = 2 has a
    // single volume plane (the fused first conv's one-piece case).
    let cases = [
        (Preset::Tiny, 12, 30, 45, true),
        (Preset::Tiny, 12, 30, 45, false),
        (Preset::NoBottleneck, 2, 16, 24, true),
        (Preset::MlArgmax, 16, 32, 64, true),
    ];
    for (preset, d, h, w, fused) in cases {
        let err = compare(preset, d, (h, w), fused, Readout::Full, &python)[0];
        assert!(err <= 1e-3, "{preset}: max |ONNX Runtime - Burn| = {err} px");
    }
}

#[test]
fn the_peak_readout_matches_burn_in_onnx_runtime() {
    let python = python();
    // The peak may flip between two planes whose costs tie within rounding, so allow a few such
    // pixels (one in a hundred) and hold the rest to the full readout's tolerance.
    for (preset, d, h, w) in [(Preset::Tiny, 12, 30, 45), (Preset::Small, 16, 24, 40)] {
        let diffs = compare(preset, d, (h, w), true, Readout::Peak { radius_px: 2 }, &python);
        let flipped = diffs.iter().filter(|e| **e > 1e-3).count();
        assert!(
            flipped * 100 <= diffs.len(),
            "{preset}: {flipped} of {} pixels differ by > 1e-3 px",
            diffs.len()
        );
    }
    // ML-argmax has no readout: the option leaves its graph as it is.
    let err = compare(Preset::MlArgmax, 16, (32, 64), true, Readout::Peak { radius_px: 2 }, &python)[0];
    assert!(err <= 1e-3, "ml-argmax: max |ONNX Runtime - Burn| = {err} px");
}

#[test]
fn remaining_presets_match_burn_in_onnx_runtime() {
    let python = python();
    for preset in
        [Preset::Baseline, Preset::Correlation, Preset::NoBottleneck, Preset::SingleTower, Preset::Small]
    {
        let err = compare(preset, 10, (20, 37), true, Readout::Full, &python)[0];
        assert!(err <= 1e-3, "{preset}: max |ONNX Runtime - Burn| = {err} px");
    }
}

#[test]
fn an_ort_session_times_on_request_and_sums_its_runs() {
    use stereodnn_onnx::bench::{start_row, BenchRow};
    let dir = tempfile::tempdir().unwrap();
    let row =
        BenchRow { preset: Preset::Tiny, width: 40, height: 24, max_disp: 8, readout: Readout::DEFAULT };
    let py = python();
    let mut session = start_row(&py, &row, dir.path(), 2).unwrap();
    assert_eq!(session.time(2, 0.0, 1000).unwrap().len(), 2);
    let more = session.time(1, 0.2, 1000).unwrap();
    // One run is well under 0.2 s: the slice takes more than the one asked for.
    assert!(more.len() > 1 && more.iter().all(|&ms| ms > 0.0), "{more:?}");
    // A request's cap holds whatever the budget.
    assert_eq!(session.time(1, 0.5, 3).unwrap().len(), 3);
    assert!(session.time(1, f64::NAN, 3).is_err());
    let t = session.finish().unwrap();
    assert_eq!(t.runs, 2 + more.len() + 3);
    assert!(t.min_ms > 0.0 && t.min_ms <= t.median_ms && t.peak_rss_mib > t.base_rss_mib);
    // A file that is no model: the start fails with the helper's message, and nothing waits.
    let bad = dir.path().join("not-a-model.onnx");
    std::fs::write(&bad, b"not onnx").unwrap();
    assert!(stereodnn_onnx::ort::OrtSession::start(&py, &bad, 2).is_err());
}
