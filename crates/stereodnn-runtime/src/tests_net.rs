//! Whole-network tests: the runtime against a naive planar reference of the network contract
//! (docs/WEIGHTS.md), weights loading and its errors.

use std::collections::HashMap;

use safetensors::tensor::TensorView;
use safetensors::Dtype;
use stereodnn_core::ImageRgb;

use crate::engine::{estimate_peak_bytes, Engine, View};
use crate::net::{Network, Preset, Readout, FEATURES};
use crate::testutil::{max_abs_diff, rand_vec};
use crate::RuntimeError;
use stereodnn_kernels::reference as r;
use stereodnn_kernels::Isa;

/// Random weights for every tensor the runtime asks for, scaled by fan-in.
pub(crate) fn random_weights(
    preset: Preset,
    max_disp: usize,
    seed: u64,
) -> HashMap<String, (Vec<usize>, Vec<f32>)> {
    let mut map = HashMap::new();
    let mut n = 0u64;
    Network::from_fn(preset, max_disp, Isa::portable(), |name, shape| {
        n += 1;
        let count: usize = shape.iter().product();
        let fan_in: usize = if shape.len() > 1 { shape[1..].iter().product() } else { 1 };
        let scale = if name.ends_with(".bias") { 0.1 } else { 1.7 / (fan_in as f32).sqrt() };
        let v: Vec<f32> = rand_vec(count, seed * 1000 + n).into_iter().map(|x| x * scale).collect();
        map.insert(name.to_string(), (shape.to_vec(), v.clone()));
        v
    })
    .unwrap();
    map
}

pub(crate) fn to_safetensors(
    weights: &HashMap<String, (Vec<usize>, Vec<f32>)>,
    preset: &str,
    max_disp: usize,
) -> Vec<u8> {
    to_safetensors_with(weights, preset, max_disp, &[])
}

/// [`to_safetensors`] with extra metadata entries.
fn to_safetensors_with(
    weights: &HashMap<String, (Vec<usize>, Vec<f32>)>,
    preset: &str,
    max_disp: usize,
    extra: &[(&str, &str)],
) -> Vec<u8> {
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = weights
        .iter()
        .map(|(k, (s, v))| (k.clone(), s.clone(), v.iter().flat_map(|x| x.to_le_bytes()).collect()))
        .collect();
    let views: Vec<(String, TensorView)> = bytes
        .iter()
        .map(|(k, s, b)| (k.clone(), TensorView::new(Dtype::F32, s.clone(), b).unwrap()))
        .collect();
    let meta: HashMap<String, String> = [
        ("stereodnn.preset", preset.to_string()),
        ("stereodnn.max_disp", max_disp.to_string()),
        ("stereodnn.input", "rgb01".to_string()),
        ("stereodnn.format_version", "1".to_string()),
    ]
    .into_iter()
    .chain(extra.iter().map(|&(k, v)| (k, v.to_string())))
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    safetensors::serialize(views, Some(meta)).unwrap()
}

fn elu_all(v: &mut [f32]) {
    r::epilogue(v, true, None);
}

/// The network contract, naively: planar tensors, f64 sums.
fn reference_forward(
    preset: Preset,
    max_disp: usize,
    wts: &HashMap<String, (Vec<usize>, Vec<f32>)>,
    (left, right): (&ImageRgb, &ImageRgb),
    readout: Readout,
    view: View,
) -> (Vec<f32>, Vec<bool>) {
    let (height, width) = (left.height(), left.width());
    let (left, right) = (left.data(), right.data());
    let wb = |n: &str| (&wts[&format!("{n}.weight")].1, &wts[&format!("{n}.bias")].1);
    let (hp, wp) = preset.padded_size(height, width);
    let pad = |img: &[f32]| {
        let mut o = vec![0.0; 3 * hp * wp];
        for c in 0..3 {
            for y in 0..hp {
                for x in 0..wp {
                    o[(c * hp + y) * wp + x] =
                        img[(c * height + y.min(height - 1)) * width + x.min(width - 1)];
                }
            }
        }
        o
    };
    let (h, w) = (hp / 2, wp / 2);
    let f = FEATURES;
    let tower = |img: &[f32]| {
        let (w1, b1) = wb("features.conv1");
        let mut x = r::conv2d(&pad(img), (3, hp, wp), w1, f, b1, r::Window { k: 5, stride: 2, pad: 2 });
        elu_all(&mut x);
        if preset.residual_tower() {
            for i in 0..8 {
                let (wa, ba) = wb(&format!("features.blocks.{i}.conv_a"));
                let mut t = r::conv2d(&x, (f, h, w), wa, f, ba, r::Window { k: 3, stride: 1, pad: 1 });
                elu_all(&mut t);
                let (wbb, bb) = wb(&format!("features.blocks.{i}.conv_b"));
                let mut y = r::conv2d(&t, (f, h, w), wbb, f, bb, r::Window { k: 3, stride: 1, pad: 1 });
                r::epilogue(&mut y, false, Some(&x));
                x = y;
            }
            let (wo, bo) = wb("features.conv_out");
            r::conv2d(&x, (f, h, w), wo, f, bo, r::Window { k: 3, stride: 1, pad: 1 })
        } else {
            for i in 0..4 {
                let (wc, bc) = wb(&format!("features.convs.{i}"));
                x = r::conv2d(&x, (f, h, w), wc, f, bc, r::Window { k: 3, stride: 1, pad: 1 });
                elu_all(&mut x);
            }
            x
        }
    };
    let (fl, fr) = (tower(left), tower(right));
    let planes = preset.volume_planes(max_disp);
    let (vol, cin) = if preset.correlation() {
        (r::correlation_volume(&fl, &fr, (f, h, w), planes, view), 1)
    } else {
        (r::concat_volume(&fl, &fr, (f, h, w), planes, view), 2 * f)
    };
    let widths = preset.widths();
    let s_count = preset.stages();
    let conv3 = |name: &str, x: &[f32], dims: (usize, usize, usize, usize), co: usize, s: usize| {
        let (wt, b) = wb(name);
        let mut y = r::conv3d(x, dims, wt, co, b, s, 1);
        elu_all(&mut y);
        y
    };
    let grid = |s: usize| (planes >> s, h >> s, w >> s);
    let mut x = vol;
    let mut xc = cin;
    let mut skips = Vec::new();
    for s in 0..s_count {
        let (d_, h_, w_) = grid(s);
        let a = conv3(&format!("matching.down.{s}.conv_a"), &x, (xc, d_, h_, w_), widths[s], 1);
        let b = conv3(&format!("matching.down.{s}.conv_b"), &a, (widths[s], d_, h_, w_), widths[s], 1);
        x = conv3(&format!("matching.down.{s}.conv_c"), &b, (widths[s], d_, h_, w_), widths[s + 1], 2);
        xc = widths[s + 1];
        let mut b = b;
        if s == 0 {
            // The engine holds level 0's skip at half precision between its passes.
            stereodnn_kernels::half_store::round_trip(Isa::portable(), &mut b);
        }
        skips.push(b);
    }
    let (d_, h_, w_) = grid(s_count);
    let m = conv3("matching.mid.conv_a", &x, (xc, d_, h_, w_), widths[s_count], 1);
    let mut u = conv3("matching.mid.conv_b", &m, (widths[s_count], d_, h_, w_), widths[s_count], 1);
    for s in (0..s_count).rev() {
        let (d_, h_, w_) = grid(s + 1);
        let (wt, b) = wb(&format!("matching.up.{s}.deconv"));
        let mut y = r::deconv3d(&u, (widths[s + 1], d_, h_, w_), wt, widths[s], b);
        r::epilogue(&mut y, true, Some(&skips[s]));
        u = y;
    }
    let (wt, b) = wb("upsampler.deconv");
    let cost = r::deconv3d(&u, (widths[0], planes, h, w), wt, 1, b);
    let cost = &cost[..max_disp * hp * wp];
    let disp_full = if preset.ml_argmax() {
        let mut x = cost.to_vec();
        for i in 0..4 {
            let (wt, b) = wb(&format!("aggregator.convs.{i}"));
            x = r::conv2d(&x, (max_disp, hp, wp), wt, max_disp, b, r::Window { k: 3, stride: 1, pad: 1 });
            elu_all(&mut x);
        }
        let (wt, b) = wb("aggregator.convs.4");
        let y = r::conv2d(&x, (max_disp, hp, wp), wt, 1, b, r::Window { k: 3, stride: 1, pad: 1 });
        y.iter().map(|v| max_disp as f32 / (1.0 + (-(*v as f64)).exp() as f32)).collect()
    } else {
        match readout {
            Readout::Full => r::soft_argmax(cost, max_disp, hp, wp),
            Readout::Peak { radius_px } => r::soft_argmax_peak(cost, max_disp, hp, wp, radius_px),
        }
    };
    // The peak readout jumps where two planes tie for least cost, so a pixel whose two least costs
    // lie closer than the runtime's rounding may legitimately differ: mark the clear ones.
    let clear_full: Vec<bool> = (0..hp * wp)
        .map(|p| {
            if preset.ml_argmax() || readout == Readout::Full {
                return true;
            }
            let mut c: Vec<f32> = (0..max_disp).map(|d| cost[d * hp * wp + p]).collect();
            c.sort_by(f32::total_cmp);
            c[1] - c[0] > 1e-3
        })
        .collect();
    let mut out = vec![0.0; height * width];
    let mut clear = vec![false; height * width];
    for y in 0..height {
        out[y * width..(y + 1) * width].copy_from_slice(&disp_full[y * wp..y * wp + width]);
        clear[y * width..(y + 1) * width].copy_from_slice(&clear_full[y * wp..y * wp + width]);
    }
    (out, clear)
}

pub(crate) fn image(width: usize, height: usize, seed: u64) -> ImageRgb {
    let v: Vec<f32> = rand_vec(3 * width * height, seed).into_iter().map(|x| 0.5 + 0.5 * x).collect();
    ImageRgb::from_planar(width, height, v).unwrap()
}

/// Largest difference from the naive reference, px: 1e-3 before level 0's skip was held at half
/// precision. The reference rounds that skip too, but from f64 sums, so a few values round to the
/// neighbouring half (2⁻¹¹ relative), and the random weights' steep costs amplify it (up to
/// 0.003 px for correlation, whose random soft argmax spans the whole range). A wrong layer or
/// border moves the output by tenths of a pixel or more.
const REFERENCE_TOLERANCE_PX: f32 = 5e-3;

/// One preset against the naive reference (one test per preset keeps each test short).
fn preset_matches_the_naive_reference(preset: Preset) {
    {
        // Odd sizes (padding), D/2 not a multiple of 2^S (extra real planes).
        let (height, width, max_disp) = if preset.stages() >= 4 { (19, 29, 10) } else { (13, 21, 10) };
        let wts = random_weights(preset, max_disp, 3);
        let bytes = to_safetensors(&wts, preset.name(), max_disp);
        let left = image(width, height, 61);
        // Right = left shifted by 2 px plus noise, so the costs are not flat.
        let right = image(width, height, 62);
        // Every instruction set on the cheapest preset (the kernels test them all), the best elsewhere;
        // the peak readout on the cheapest and on ML-argmax (which must ignore it).
        let isas = if preset == Preset::Tiny { Isa::available() } else { vec![Isa::detect()] };
        let readouts = if preset == Preset::Tiny || preset.ml_argmax() {
            vec![Readout::Full, Readout::Peak { radius_px: 2 }]
        } else {
            vec![Readout::Full]
        };
        let mut outputs = Vec::new();
        for readout in readouts {
            let (want, clear) =
                reference_forward(preset, max_disp, &wts, (&left, &right), readout, View::Left);
            let n_clear = clear.iter().filter(|c| **c).count();
            assert!(n_clear * 10 >= clear.len() * 9, "{preset} {readout:?}: only {n_clear} clear pixels");
            for &isa in &isas {
                let net =
                    Network::from_bytes_with_isa(&bytes, Some(preset), isa).unwrap().with_readout(readout);
                let mut engine = Engine::new(net);
                let got = engine.infer(&left, &right).unwrap();
                let err = got
                    .values_px()
                    .iter()
                    .zip(&want)
                    .zip(&clear)
                    .filter(|(_, c)| **c)
                    .map(|((a, b), _)| (a - b).abs())
                    .fold(0.0, f32::max);
                let spread = want.iter().cloned().fold(f32::MIN, f32::max)
                    - want.iter().cloned().fold(f32::MAX, f32::min);
                assert!(
                    err < REFERENCE_TOLERANCE_PX,
                    "{preset} {isa:?} {readout:?}: max abs error {err} px (output spread {spread})"
                );
                assert!(spread > 0.05, "{preset}: degenerate output, spread {spread}");
                // A second frame through the same workspace gives the same answer.
                let again = engine.infer(&left, &right).unwrap();
                assert_eq!(again.values_px(), got.values_px(), "{preset}: workspace carries state");
                outputs.push(got.values_px().to_vec());
            }
        }
        // The right view, built from its own definition in the reference (the runtime gets it
        // by mirroring), on the best instruction set.
        let (want, _) =
            reference_forward(preset, max_disp, &wts, (&left, &right), Readout::Full, View::Right);
        let net = Network::from_bytes_with_isa(&bytes, Some(preset), Isa::detect()).unwrap();
        let mut engine = Engine::new(net);
        let left_view = engine.infer(&left, &right).unwrap();
        let got = engine.infer_view(&left, &right, View::Right).unwrap();
        let err = max_abs_diff(got.values_px(), &want);
        assert!(err < REFERENCE_TOLERANCE_PX, "{preset} right view: max abs error {err} px");
        let gap = max_abs_diff(left_view.values_px(), &want);
        assert!(gap > 0.05, "{preset}: the right view equals the left view (max gap {gap} px)");
        // The mirrored pair's estimate is the right view of the mirrored, swapped pair, mirrored.
        if preset.twin() {
            let (want, _) = reference_forward(
                preset,
                max_disp,
                &wts,
                (&right.mirrored(), &left.mirrored()),
                Readout::Full,
                View::Right,
            );
            let got = engine.infer_mirrored(&left, &right).unwrap().mirrored();
            let err = max_abs_diff(got.values_px(), &want);
            assert!(err < REFERENCE_TOLERANCE_PX, "{preset} mirrored pair: max abs error {err} px");
        } else {
            let err = engine.infer_mirrored(&left, &right).unwrap_err();
            assert!(err.to_string().contains("no trained right view"), "{err}");
        }
        // The right view's in-place mirroring leaves nothing behind for the next left view.
        let again = engine.infer(&left, &right).unwrap();
        assert_eq!(
            again.values_px(),
            left_view.values_px(),
            "{preset}: the right view changed the next left view"
        );
        // The two readouts must differ where they apply and agree where they do not.
        if let (Some(first), Some(last)) = (outputs.first(), outputs.last()) {
            let gap = first.iter().zip(last).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
            if preset.ml_argmax() {
                assert_eq!(gap, 0.0, "ml-argmax must ignore the readout");
            } else if preset == Preset::Tiny {
                assert!(gap > 0.05, "the peak readout changed nothing (max gap {gap} px)");
            }
        }
    }
}

macro_rules! preset_tests {
    ($($name:ident => $preset:expr),* $(,)?) => {
        $(
            #[test]
            fn $name() {
                preset_matches_the_naive_reference($preset);
            }
        )*
    };
}

preset_tests! {
    baseline_matches_the_naive_reference => Preset::Baseline,
    ml_argmax_matches_the_naive_reference => Preset::MlArgmax,
    correlation_matches_the_naive_reference => Preset::Correlation,
    no_bottleneck_matches_the_naive_reference => Preset::NoBottleneck,
    single_tower_matches_the_naive_reference => Preset::SingleTower,
    small_matches_the_naive_reference => Preset::Small,
    tiny_matches_the_naive_reference => Preset::Tiny,
}

#[test]
fn every_preset_has_a_test() {
    assert_eq!(Preset::ALL.len(), 7, "add the new preset to preset_tests!");
}

#[test]
fn loading_errors_are_typed() {
    let preset = Preset::Tiny;
    let wts = random_weights(preset, 8, 5);
    let ok = to_safetensors(&wts, "tiny", 8);
    assert!(Network::from_bytes(&ok, Some(Preset::Tiny)).is_ok());
    assert!(matches!(Network::from_bytes(&ok, Some(Preset::Small)), Err(RuntimeError::WrongVariant { .. })));
    let mut missing = wts.clone();
    missing.remove("matching.mid.conv_b.bias");
    let e = Network::from_bytes(&to_safetensors(&missing, "tiny", 8), None).unwrap_err();
    assert!(matches!(&e, RuntimeError::MissingTensor(n) if n == "matching.mid.conv_b.bias"), "{e}");
    let mut shape = wts.clone();
    shape.insert("features.conv1.weight".into(), (vec![32, 3, 3, 3], vec![0.0; 32 * 27]));
    let e = Network::from_bytes(&to_safetensors(&shape, "tiny", 8), None).unwrap_err();
    assert!(matches!(e, RuntimeError::TensorShape { .. }), "{e}");
    let mut nan = wts.clone();
    nan.get_mut("upsampler.deconv.weight").unwrap().1[3] = f32::NAN;
    let e = Network::from_bytes(&to_safetensors(&nan, "tiny", 8), None).unwrap_err();
    assert!(matches!(e, RuntimeError::NonFinite { index: 3, .. }), "{e}");
    let mut extra = wts.clone();
    extra.insert("features.conv_out.weight".into(), (vec![1], vec![0.0]));
    let e = Network::from_bytes(&to_safetensors(&extra, "tiny", 8), None).unwrap_err();
    assert!(matches!(e, RuntimeError::Format { .. }), "{e}");
    let e = Network::from_bytes(&to_safetensors(&wts, "huge", 8), None).unwrap_err();
    assert!(matches!(e, RuntimeError::UnknownPreset(_)), "{e}");
    let e = Network::from_bytes(&to_safetensors(&wts, "tiny", 7), None).unwrap_err();
    assert!(matches!(e, RuntimeError::Metadata { .. }), "{e}");
    let e = Network::from_bytes(b"not a safetensors file", None).unwrap_err();
    assert!(matches!(e, RuntimeError::Format { .. }), "{e}");
    // A curriculum stage (tiny trained with a correlation volume) is not a paper network.
    let variant = to_safetensors_with(&wts, "tiny", 8, &[("stereodnn.cost_volume", "correlation")]);
    let e = Network::from_bytes(&variant, None).unwrap_err();
    assert!(matches!(&e, RuntimeError::Metadata { key, .. } if key == "stereodnn.cost_volume"), "{e}");
}

#[test]
fn bad_inputs_are_reported_and_memory_is_estimated() {
    let wts = random_weights(Preset::Tiny, 8, 6);
    let net = Network::from_bytes(&to_safetensors(&wts, "tiny", 8), None).unwrap();
    let mut engine = Engine::new(net);
    let e = engine.infer(&image(8, 8, 1), &image(9, 8, 2)).unwrap_err();
    assert!(matches!(e, RuntimeError::BadSize(_)));
    engine.prepare(13, 21).unwrap();
    let est = estimate_peak_bytes(Preset::Tiny, 8, 13, 21).unwrap();
    let ws = engine.workspace_bytes() as u64;
    // Beyond the workspace: the packed weights, the kernels' per-call buffers, the images and the
    // rest of the process.
    let extra = (engine.network().weight_bytes() + crate::engine::transient_bytes()) as u64
        + crate::engine::PROCESS_BYTES as u64;
    assert!(est >= ws + crate::engine::PROCESS_BYTES as u64, "the process allowance is counted");
    assert!(ws > 0 && ws <= est && est < ws + extra + (1 << 20), "workspace {ws} vs estimate {est}");
    // The paper's largest row stays within a few GB.
    let big = estimate_peak_bytes(Preset::Baseline, 136, 321, 1025).unwrap();
    assert!(big < 4 << 30, "{big}");
    assert!(estimate_peak_bytes(Preset::Tiny, 7, 10, 10).is_err());
}
