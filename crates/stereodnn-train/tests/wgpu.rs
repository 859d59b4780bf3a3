//! The Burn model and a training step on Burn's wgpu backend (cargo feature `wgpu`) against the
//! CPU: the disparities of tiny and small equal the pure-Rust runtime's from the same weights file,
//! and three training steps give the losses of the same steps on flex (whose convolutions run on
//! the custom ops of `stereodnn_model::train_ops`; on wgpu every op is Burn's own).
//!
//! On a machine without a GPU, Mesa's software Vulkan driver (lavapipe) is the adapter. Where there
//! is no adapter at all each test says so and passes, unless `STEREODNN_REQUIRE_WGPU=1` (set by
//! `.ci/run` once it has installed lavapipe), which makes the missing adapter a failure.
//!
//! Run with `cargo test -p stereodnn-train --features wgpu --test wgpu -- --nocapture`.

use burn::prelude::*;
use burn::tensor::TensorData;
use std::path::Path;
use std::time::Instant;
use stereodnn_core::ImageRgb;
use stereodnn_model::{device_from_name, device_label, weights, Preset, StereoNetConfig, WeightsMeta};
use stereodnn_runtime::{Engine, Network, View};
use stereodnn_train::bench::synthetic_batch;
use stereodnn_train::config::RunConfig;
use stereodnn_train::trainer::{optimizer, train_step};

/// The wgpu device, or `None` (with the reason printed) where this machine has no adapter.
fn wgpu_or_skip(test: &str) -> Option<Device> {
    match device_from_name("wgpu") {
        Ok(device) => {
            eprintln!("{test}: wgpu adapter {}", device_label(&device));
            Some(device)
        }
        Err(e) if std::env::var("STEREODNN_REQUIRE_WGPU").is_ok_and(|v| v == "1") => {
            panic!("{test}: STEREODNN_REQUIRE_WGPU=1 but {e}")
        }
        Err(e) => {
            eprintln!("{test}: SKIPPED, no wgpu adapter on this machine: {e}");
            None
        }
    }
}

/// A deterministic textured image in [0, 1] whose content is shifted left by `shift` px.
fn synthetic(width: usize, height: usize, shift: usize) -> ImageRgb {
    let mut data = vec![0.0f32; 3 * width * height];
    for c in 0..3 {
        for y in 0..height {
            for x in 0..width {
                let u = ((x + shift) / 2) as u32;
                let h = (u.wrapping_mul(73_856_093) ^ ((y / 2) as u32).wrapping_mul(19_349_663) ^ c as u32)
                    .wrapping_mul(2_654_435_761);
                data[(c * height + y) * width + x] = (h >> 8) as f32 / 16_777_216.0;
            }
        }
    }
    ImageRgb::from_planar(width, height, data).unwrap()
}

fn to_tensor(img: &ImageRgb, device: &Device) -> Tensor<4> {
    Tensor::<4>::from_data(TensorData::new(img.data().to_vec(), [1, 3, img.height(), img.width()]), device)
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

/// Tiny and small with random weights on a 64×32 pair, D = 16: the Burn model on wgpu gives the
/// runtime's disparities (and flex's) within 1e-3 px.
#[test]
fn burn_on_wgpu_matches_the_cpu_runtime() {
    let Some(gpu) = wgpu_or_skip("burn_on_wgpu_matches_the_cpu_runtime") else { return };
    let (w, h, max_disp) = (64, 32, 16);
    let (left, right) = (synthetic(w, h, 0), synthetic(w, h, 5));
    for preset in [Preset::Tiny, Preset::Small] {
        let cpu = Device::flex();
        cpu.seed(7);
        let config = StereoNetConfig::preset(preset, max_disp);
        let net = config.try_init(&cpu).unwrap();
        let bytes = weights::to_bytes(&net, &WeightsMeta::for_config(&config)).unwrap();

        let (on_gpu, _) = weights::from_bytes(&bytes, &gpu, Path::new("random weights")).unwrap();
        let t = Instant::now();
        let gpu_disp = on_gpu.try_infer_left(to_tensor(&left, &gpu), to_tensor(&right, &gpu)).unwrap();
        let gpu_disp = gpu_disp.into_data().try_into_vec::<f32>().unwrap();
        let gpu_s = t.elapsed().as_secs_f64();
        let flex_disp = net.try_infer_left(to_tensor(&left, &cpu), to_tensor(&right, &cpu)).unwrap();
        let flex_disp = flex_disp.into_data().try_into_vec::<f32>().unwrap();

        let mut engine = Engine::new(Network::from_bytes(&bytes, Some(preset)).unwrap());
        let runtime = engine.infer_view(&left, &right, View::Left).unwrap();

        assert!(gpu_disp.iter().all(|v| v.is_finite()), "{preset}: wgpu output not finite");
        let spread = gpu_disp.iter().copied().fold(f32::MIN, f32::max)
            - gpu_disp.iter().copied().fold(f32::MAX, f32::min);
        let vs_runtime = max_abs_diff(&gpu_disp, runtime.values_px());
        let vs_flex = max_abs_diff(&gpu_disp, &flex_disp);
        eprintln!(
            "{preset} {w}x{h} D={max_disp}: max |Δd| wgpu vs runtime {vs_runtime:.2e} px, wgpu vs flex \
             {vs_flex:.2e} px (output spread {spread:.3} px; wgpu forward {gpu_s:.2} s incl. shader compilation)"
        );
        assert!(vs_runtime <= 1e-3, "{preset}: wgpu and the runtime differ by {vs_runtime} px");
        assert!(vs_flex <= 1e-3, "{preset}: wgpu and flex differ by {vs_flex} px");
    }
}

/// Three training steps of tiny (both views, every loss term, Adam) from the same weights and
/// batch: wgpu's losses equal flex's within float tolerance at every step, and they change.
#[test]
fn three_training_steps_on_wgpu_match_flex() {
    let Some(gpu) = wgpu_or_skip("three_training_steps_on_wgpu_match_flex") else { return };
    let (w, h, max_disp) = (64, 32, 16);
    let toml = format!(
        "[model]\npreset = \"tiny\"\nmax_disp = {max_disp}\n[data.train]\nkind = \"synthetic\"\ncount = 1\n\
         [data.val]\nkind = \"synthetic\"\ncount = 1\n[batch]\ncrop_width = {w}\ncrop_height = {h}\n\
         [optim]\nlr = 1e-3\n[run]\nprogress = false\n"
    );
    let cfg = RunConfig::from_toml_str(&toml).unwrap();
    let init = Device::flex();
    init.seed(3);
    let config = StereoNetConfig::preset(Preset::Tiny, max_disp);
    let bytes =
        weights::to_bytes(&config.try_init(&init).unwrap(), &WeightsMeta::for_config(&config)).unwrap();

    let losses = |device: Device| -> Vec<f32> {
        let device = device.autodiff();
        let (mut net, _) = weights::from_bytes(&bytes, &device, Path::new("random weights")).unwrap();
        let mut optim = optimizer(&cfg);
        let batch = synthetic_batch(w, h, max_disp, &device);
        let mut out = Vec::new();
        for step in 0..3 {
            let (next, values, _) = train_step(net, &mut optim, &batch, &cfg, step, &device).unwrap();
            net = next;
            out.push(values.total);
        }
        out
    };
    stereodnn_model::train_ops::prepare_for_training();
    let t = Instant::now();
    let flex = losses(Device::flex());
    let flex_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let wgpu = losses(gpu);
    let wgpu_s = t.elapsed().as_secs_f64();
    eprintln!("losses flex {flex:?} ({flex_s:.2} s), wgpu {wgpu:?} ({wgpu_s:.2} s)");
    for (step, (a, b)) in flex.iter().zip(&wgpu).enumerate() {
        let rel = (a - b).abs() / a.abs().max(1e-6);
        eprintln!("step {}: |Δloss| / loss = {rel:.2e}", step + 1);
        assert!(rel <= 1e-4, "step {}: flex loss {a}, wgpu loss {b} (relative difference {rel})", step + 1);
    }
    assert!(flex[0] != flex[2], "the steps changed nothing: {flex:?}");
}
