//! The pure-Rust runtime and the Burn model compute the same disparities from the same weights file.
//!
//! For every preset, a randomly initialized Burn network is saved with `stereodnn_model::weights::save`
//! and loaded by `stereodnn_runtime`; both run the left view on a small pair with odd sizes (so the
//! padding and cropping rules are exercised) and must agree within [`TOLERANCE_PX`] (max abs; the
//! correlation preset [`CORRELATION_TOLERANCE_PX`]). A real pair (fixtures/aloe, downscaled) is
//! checked the same way.

use std::path::Path;

use burn::prelude::*;
use burn::tensor::TensorData;
use stereodnn_core::ImageRgb;
use stereodnn_model::weights::{save, WeightsMeta};
use stereodnn_model::{Preset as ModelPreset, StereoNetConfig};
use stereodnn_runtime::{Engine, Preset, View};

/// Largest difference, px. The runtime holds level 0's skip at half precision (2⁻¹¹ relative,
/// `stereodnn_kernels::half_store`), which Burn does not; on these random networks that moves the
/// output by up to 2 · 10⁻³ px (1e-3 px before; on the six real validation pairs with the shipped
/// weights, under 10⁻⁵ px of EPE and no change of D1). A wrong layer moves it by tenths of a pixel.
const TOLERANCE_PX: f32 = 5e-3;

/// The randomly initialised correlation network's soft argmax is saturated (its output spans the
/// whole 0 … D − 1 range) and so steep that the skip's rounding moves it by up to 0.02 px.
const CORRELATION_TOLERANCE_PX: f32 = 5e-2;

fn to_tensor(img: &ImageRgb, device: &Device) -> Tensor<4> {
    let (w, h) = (img.width(), img.height());
    Tensor::<4>::from_data(TensorData::new(img.data().to_vec(), [1, 3, h, w]), device)
}

/// Deterministic image in [0, 1] with some structure (a right view shifted by `shift` px).
fn synthetic(width: usize, height: usize, shift: usize, seed: u32) -> ImageRgb {
    let mut data = vec![0.0f32; 3 * width * height];
    for c in 0..3 {
        for y in 0..height {
            for x in 0..width {
                let u = (x + shift) as u32;
                let h =
                    (u.wrapping_mul(73_856_093) ^ (y as u32).wrapping_mul(19_349_663) ^ (c as u32 + seed))
                        .wrapping_mul(2_654_435_761);
                data[(c * height + y) * width + x] = (h >> 8) as f32 / 16_777_216.0;
            }
        }
    }
    ImageRgb::from_planar(width, height, data).unwrap()
}

/// Save a random Burn network of `preset`, run both engines for `view`, return the max abs
/// difference (px).
fn compare(
    preset: ModelPreset,
    max_disp: usize,
    left: &ImageRgb,
    right: &ImageRgb,
    dir: &Path,
    view: View,
) -> f32 {
    let device = Device::flex();
    let config = StereoNetConfig::preset(preset, max_disp);
    let net = config.init(&device);
    let path = dir.join(format!("{preset}.safetensors"));
    save(&net, &path, &WeightsMeta::for_config(&config)).unwrap();

    let (l, r) = (to_tensor(left, &device), to_tensor(right, &device));
    let burn_disp = match view {
        View::Left => net.infer_left(l, r),
        View::Right => net.forward(l, r).right_px.expect("a twin network has a right view"),
    };
    let burn_disp = burn_disp.into_data().try_into_vec::<f32>().unwrap();

    let runtime_preset: Preset = preset.to_string().parse().unwrap();
    let mut engine = Engine::from_file(&path, Some(runtime_preset)).unwrap();
    let ours = engine.infer_view(left, right, view).unwrap();
    assert_eq!(ours.values_px().len(), burn_disp.len());
    let spread = burn_disp.iter().cloned().fold(f32::MIN, f32::max)
        - burn_disp.iter().cloned().fold(f32::MAX, f32::min);
    assert!(burn_disp.iter().all(|v| v.is_finite()), "{preset}: Burn output not finite");
    let err = ours.values_px().iter().zip(&burn_disp).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
    eprintln!("{preset} {view:?}: max abs difference {err:.2e} px (Burn output spread {spread:.3} px)");
    err
}

/// Both engines on one small pair with odd sizes for each of `presets`, view `view`.
fn engines_agree(presets: impl Iterator<Item = ModelPreset>, view: View) {
    let dir = tempfile::tempdir().unwrap();
    for preset in presets {
        // Odd sizes: padded to 32 (4 stages) or 8 (2 stages); D/2 = 5 planes padded to 16 or 8.
        let (h, w) =
            if preset.to_string() == "small" || preset.to_string() == "tiny" { (13, 23) } else { (19, 37) };
        let left = synthetic(w, h, 0, 1);
        let right = synthetic(w, h, 3, 1);
        let err = compare(preset, 10, &left, &right, dir.path(), view);
        let tolerance =
            if preset.to_string() == "correlation" { CORRELATION_TOLERANCE_PX } else { TOLERANCE_PX };
        assert!(err <= tolerance, "{preset} {view:?}: runtime and Burn differ by {err} px");
    }
}

#[test]
fn runtime_matches_burn_for_every_preset() {
    engines_agree(ModelPreset::ALL.into_iter(), View::Left);
}

/// The runtime computes the right view by mirroring the left view's kernels; Burn builds the
/// right-view volume directly. Both must agree for every network trained with a right view.
#[test]
fn runtime_right_view_matches_burn_for_every_twin_preset() {
    engines_agree(ModelPreset::ALL.into_iter().filter(|p| p.twin()), View::Right);
}

/// Both engines' confidence (the softmax mass in the peak readout's window) agree, for each view,
/// and both have none for an ML-argmax network.
#[test]
fn runtime_confidence_matches_burn() {
    let device = Device::flex();
    let dir = tempfile::tempdir().unwrap();
    let (h, w) = (13, 23);
    let (left, right) = (synthetic(w, h, 0, 1), synthetic(w, h, 3, 1));
    let readout = stereodnn_core::Readout::Peak { radius_px: 1 };
    for preset in [ModelPreset::Tiny, ModelPreset::Small, ModelPreset::MlArgmax] {
        let config = StereoNetConfig::preset(preset, 10);
        let net = config.init(&device);
        let path = dir.path().join(format!("{preset}.safetensors"));
        save(&net, &path, &WeightsMeta::for_config(&config)).unwrap();
        let runtime_preset: Preset = preset.to_string().parse().unwrap();
        let mut engine = Engine::new(
            stereodnn_runtime::Network::load(&path, Some(runtime_preset)).unwrap().with_readout(readout),
        );
        for view in [View::Left, View::Right] {
            let ours = engine.infer_view_with_confidence(&left, &right, view).unwrap();
            let ours_px = ours.disparity.values_px().to_vec();
            let (theirs_px, theirs) = net
                .try_infer_view_with_confidence(
                    to_tensor(&left, &device),
                    to_tensor(&right, &device),
                    view,
                    readout,
                )
                .unwrap();
            match (ours.confidence, theirs) {
                (Some(ours), Some(theirs)) => {
                    let theirs = theirs.into_data().try_into_vec::<f32>().unwrap();
                    let theirs_px = theirs_px.into_data().try_into_vec::<f32>().unwrap();
                    assert_eq!(ours.len(), theirs.len());
                    assert_eq!(ours_px.len(), theirs_px.len());
                    // A random network's cost can hold two disparities within float rounding of
                    // each other at a pixel, where the engines may pick different peaks and so sum
                    // different windows (seen in about one run in four: 0.006–0.04 apart). Where
                    // both read the same disparity, the masses must agree; such ties stay rare.
                    let same_peak: Vec<bool> =
                        ours_px.iter().zip(&theirs_px).map(|(a, b)| (a - b).abs() <= 0.25).collect();
                    let ties = same_peak.iter().filter(|s| !**s).count();
                    assert!(ties * 100 <= ours.len(), "{preset} {view:?}: {ties} pixels read other peaks");
                    let err = ours
                        .iter()
                        .zip(&theirs)
                        .zip(&same_peak)
                        .filter(|(_, s)| **s)
                        .map(|((a, b), _)| (a - b).abs())
                        .fold(0.0, f32::max);
                    assert!(err <= 1e-4, "{preset} {view:?}: confidences differ by {err}");
                    // A random network is unsure: the mass is a fraction, not a constant 1.
                    assert!(
                        ours.iter().all(|m| (0.0..=1.0 + 1e-6).contains(m)) && ours.iter().any(|&m| m < 0.99)
                    );
                }
                (None, None) => assert_eq!(preset, ModelPreset::MlArgmax),
                (a, b) => panic!("{preset} {view:?}: runtime {:?} but Burn {:?}", a.is_some(), b.is_some()),
            }
        }
    }
}

/// Box-downscale by an integer factor.
fn downscale(img: &ImageRgb, factor: usize) -> ImageRgb {
    let (w, h) = (img.width() / factor, img.height() / factor);
    let mut data = vec![0.0f32; 3 * w * h];
    for c in 0..3 {
        for y in 0..h {
            for x in 0..w {
                let mut s = 0.0;
                for dy in 0..factor {
                    for dx in 0..factor {
                        s += img.get(c, x * factor + dx, y * factor + dy);
                    }
                }
                data[(c * h + y) * w + x] = s / (factor * factor) as f32;
            }
        }
    }
    ImageRgb::from_planar(w, h, data).unwrap()
}

#[test]
fn runtime_matches_burn_on_a_real_pair() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/aloe");
    let (lp, rp) = (root.join("left.png"), root.join("right.png"));
    if !lp.exists() || !rp.exists() {
        eprintln!("fixtures/aloe missing: skipped");
        return;
    }
    let pair = stereodnn_io::read_stereo_pair(&lp, &rp).unwrap();
    // About 60 px wide whatever the fixture's size.
    let factor = (pair.width() / 60).max(1);
    let left = downscale(pair.left(), factor);
    let right = downscale(pair.right(), factor);
    let dir = tempfile::tempdir().unwrap();
    for preset in [ModelPreset::Tiny, ModelPreset::Baseline] {
        let err = compare(preset, 16, &left, &right, dir.path(), View::Left);
        assert!(err <= TOLERANCE_PX, "{preset} on aloe: runtime and Burn differ by {err} px");
    }
}

/// Timing of both engines on the paper's Table 5 rows (random weights). Slow: run with
/// `cargo test -p stereodnn --test runtime_equivalence -- --ignored --nocapture`; the rows to run can
/// be limited with `STEREODNN_TABLE5_ROWS=0,1`.
#[test]
#[ignore]
fn table5_timing_burn_vs_runtime() {
    use std::time::Instant;
    let rows = [
        (ModelPreset::Tiny, 161, 513, 48),
        (ModelPreset::Small, 161, 513, 48),
        (ModelPreset::Small, 321, 1025, 96),
        (ModelPreset::Baseline, 321, 1025, 136),
    ];
    let only: Option<Vec<usize>> = std::env::var("STEREODNN_TABLE5_ROWS")
        .ok()
        .map(|s| s.split(',').filter_map(|x| x.parse().ok()).collect());
    let dir = tempfile::tempdir().unwrap();
    let device = Device::flex();
    for (i, &(preset, h, w, d)) in rows.iter().enumerate() {
        if only.as_ref().is_some_and(|o| !o.contains(&i)) {
            continue;
        }
        let config = StereoNetConfig::preset(preset, d);
        let net = config.init(&device);
        let path = dir.path().join("t.safetensors");
        save(&net, &path, &WeightsMeta::for_config(&config)).unwrap();
        let left = synthetic(w, h, 0, 1);
        let right = synthetic(w, h, 5, 1);
        let (lt, rt) = (to_tensor(&left, &device), to_tensor(&right, &device));
        let mut burn_ms = Vec::new();
        for k in 0..3 {
            let t = Instant::now();
            let out = net.infer_left(lt.clone(), rt.clone()).into_data();
            let ms = t.elapsed().as_secs_f64() * 1e3;
            assert!(!out.as_slice::<f32>().unwrap().is_empty());
            if k > 0 {
                burn_ms.push(ms);
            }
        }
        burn_ms.sort_by(f64::total_cmp);
        let mut engine = Engine::from_file(&path, None).unwrap();
        let timing = stereodnn_runtime::bench::time_inference(&mut engine, &left, &right, 1, 3).unwrap();
        eprintln!(
            "{preset} {w}x{h}x{d}: burn {:.0} ms, runtime {:.0} ms ({:.1} GFLOP/s eff), speed-up {:.2}x",
            burn_ms[0],
            timing.median_ms,
            timing.effective_gflops,
            burn_ms[0] / timing.median_ms
        );
    }
}
