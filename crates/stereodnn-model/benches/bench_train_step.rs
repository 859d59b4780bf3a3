//! Training-step throughput and peak memory of `tiny` and `small` at 256×128 and 512×256, D = 64
//! (batch 1, both views, Adam) on Burn flex.
//!
//! `cargo bench -p stereodnn-model --bench bench_train_step` (plain harness, no criterion: a
//! training step takes seconds). Environment:
//! - `STEREODNN_BENCH_STEPS`: timed steps per case after one warm-up step (default 1);
//! - `STEREODNN_BENCH_CASES`: comma-separated `preset:WxH` (default all four cases).
//!
//! The loss is a stand-in (masked L1 against a sparse random target on both views) so that the
//! model crate stays independent of the training crate; it costs milliseconds. The full
//! lidar+photo loss is benchmarked by `cargo bench -p stereodnn-train --bench bench_train_step`.
//! Peak memory is the process's `VmHWM` (Linux), reset before each case.

use std::time::Instant;

use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use burn::tensor::Distribution;
use stereodnn_model::{Preset, StereoNetConfig};

const MAX_DISP: usize = 64;

fn peak_rss_mb() -> Option<f64> {
    stereodnn_core::process::peak_rss_bytes().map(|b| b as f64 / 1048576.0)
}

fn case(preset: Preset, width: usize, height: usize, steps: usize) -> Result<(), Box<dyn std::error::Error>> {
    let device = Device::flex().autodiff();
    device.seed(1);
    let mut net = StereoNetConfig::preset(preset, MAX_DISP).try_init(&device)?;
    let shape = [1, 3, height, width];
    let left = Tensor::<4>::random(shape, Distribution::Default, &device);
    let right = Tensor::<4>::random(shape, Distribution::Default, &device);
    let target =
        Tensor::<4>::random([1, 1, height, width], Distribution::Uniform(0.0, MAX_DISP as f64), &device);
    let mask = Tensor::<4>::random([1, 1, height, width], Distribution::Bernoulli(0.05), &device);
    let mut optim = AdamConfig::new().init();
    stereodnn_core::process::reset_peak_rss();
    let mut times = Vec::new();
    for step in 0..=steps {
        let start = Instant::now();
        let out = net.try_forward(left.clone(), right.clone())?;
        let l1 =
            |d: Tensor<4>| ((d - target.clone()).abs() * mask.clone()).sum() / (mask.clone().sum() + 1.0);
        let mut loss = l1(out.left_px);
        if let Some(r) = out.right_px {
            loss = loss + l1(r);
        }
        let grads = GradientsParams::from_grads(loss.backward(), &net);
        net = optim.step(1e-4, net, grads);
        let _ = device.sync();
        if step > 0 {
            times.push(start.elapsed().as_secs_f64());
        }
    }
    let mean = times.iter().sum::<f64>() / times.len() as f64;
    let min = times.iter().copied().fold(f64::INFINITY, f64::min);
    let peak = peak_rss_mb().map_or_else(|| "-".to_string(), |m| format!("{m:.0}"));
    println!(
        "{:<6} {:>4}x{:<4} {:>3} {:>6} {:>9.3} {:>8.2} {:>8.2} {:>11}",
        preset.to_string(),
        width,
        height,
        MAX_DISP,
        times.len(),
        1.0 / mean,
        mean,
        min,
        peak
    );
    Ok(())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // `cargo bench` passes `--bench`; nothing else is accepted.
    let steps = std::env::var("STEREODNN_BENCH_STEPS").ok().and_then(|s| s.parse().ok()).unwrap_or(1);
    let cases = std::env::var("STEREODNN_BENCH_CASES")
        .unwrap_or_else(|_| "tiny:256x128,small:256x128,tiny:512x256,small:512x256".to_string());
    println!("preset size       D   steps   steps/s   mean_s    min_s peak_RSS_MB");
    for spec in cases.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let parsed = spec.split_once(':').and_then(|(p, size)| {
            let (w, h) = size.split_once('x')?;
            Some((p.parse::<Preset>().ok()?, w.parse::<usize>().ok()?, h.parse::<usize>().ok()?))
        });
        let Some((preset, w, h)) = parsed else {
            return Err(format!("STEREODNN_BENCH_CASES: bad case {spec:?} (expected preset:WxH)").into());
        };
        case(preset, w, h, steps.max(1))?;
    }
    Ok(())
}
