//! Per-stage profile of one training step (both views, autodiff, Adam) of a preset.
//!
//! `cargo run -p stereodnn-model --example train_profile -- [PRESET] [WIDTH] [HEIGHT] [MAX_DISP] [REPEATS]`
//!
//! Two measurements, each repeated REPEATS times (min reported):
//! 1. The whole step as training runs it: `StereoNet::forward` (both views), a masked-L1 stand-in
//!    loss, `backward`, Adam; with the process's peak RSS (VmHWM) over the step.
//! 2. Each stage alone on detached inputs: forward (synced), then backward of `sum(out · probe)`
//!    (weights and input gradients, as in the full backward). Stages: features (both images),
//!    first layer (both views), each encoder / decoder stage, mid, upsampler, aggregator.

use std::time::Instant;

use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use burn::tensor::Distribution;
use stereodnn_model::{FeaturePair, Preset, StereoNet, StereoNetConfig, View};

fn sync<const D: usize>(t: &Tensor<D>) {
    let _ = t.device().sync();
}

fn peak_rss_mb() -> f64 {
    stereodnn_core::process::peak_rss_bytes().map_or(0.0, |b| b as f64 / 1048576.0)
}

fn reset_peak_rss() {
    stereodnn_core::process::reset_peak_rss();
}

/// Forward and backward seconds of `f` on a detached copy of `x` (gradients of `sum(f(x) · probe)`).
fn time_stage<const I: usize, const O: usize>(
    name: &str,
    x: &Tensor<I>,
    f: impl Fn(Tensor<I>) -> Tensor<O>,
    table: &mut Vec<(String, f64, f64)>,
) -> Tensor<O> {
    let input = x.clone().detach().require_grad();
    let t = Instant::now();
    let out = f(input);
    sync(&out);
    let fwd = t.elapsed().as_secs_f64();
    let probe = out.random_like(Distribution::Normal(0.0, 1.0)).detach();
    let loss = (out.clone() * probe).sum();
    let t = Instant::now();
    let grads = loss.backward();
    let bwd = t.elapsed().as_secs_f64();
    drop(grads);
    table.push((name.to_string(), fwd, bwd));
    out.detach()
}

fn stage_profile(net: &StereoNet, left: &Tensor<4>, right: &Tensor<4>) -> Vec<(String, f64, f64)> {
    let cfg = net.config().clone();
    let mut table = Vec::new();
    let both = Tensor::cat(vec![left.clone(), right.clone()], 0);
    let b = left.dims()[0];
    let feats = time_stage("features (2 images)", &both, |x| net.features.forward(x), &mut table);
    let planes = cfg.volume_planes();
    let first = time_stage(
        "first layer (2 views)",
        &feats,
        |f| {
            let pair = FeaturePair { left: f.clone().narrow(0, 0, b), right: f.narrow(0, b, b) };
            let views = [View::Left, View::Right];
            Tensor::cat(views.iter().map(|&v| net.first_layer(&pair, v, planes)).collect(), 0)
        },
        &mut table,
    );
    let m = &net.matching;
    let mut x = first;
    let mut skips = Vec::new();
    for (s, stage) in m.down.iter().enumerate() {
        if s > 0 {
            x = time_stage(&format!("down.{s}.conv_a"), &x, |x| net_elu(stage.conv_a.forward(x)), &mut table);
        }
        x = time_stage(&format!("down.{s}.conv_b"), &x, |x| net_elu(stage.conv_b.forward(x)), &mut table);
        skips.push(x.clone());
        x = time_stage(&format!("down.{s}.conv_c"), &x, |x| net_elu(stage.conv_c.forward(x)), &mut table);
    }
    if !m.down.is_empty() {
        x = time_stage("mid.conv_a", &x, |x| net_elu(m.mid.conv_a.forward(x)), &mut table);
    }
    x = time_stage("mid.conv_b", &x, |x| net_elu(m.mid.conv_b.forward(x)), &mut table);
    for (s, (stage, skip)) in m.up.iter().zip(skips).enumerate().rev() {
        x = time_stage(
            &format!("up.{s} (deconv, ELU, +skip, ELU)"),
            &x,
            |x| net_elu(net_elu(stage.deconv.forward(x)) + skip.clone()),
            &mut table,
        );
    }
    let d = cfg.max_disp;
    let cost = time_stage("upsampler", &x, |x| net.upsampler.forward(x).narrow(1, 0, d), &mut table);
    time_stage("aggregator", &cost, |c| net.aggregator.forward(c), &mut table);
    table
}

/// ELU as the network computes it (the public stage functions apply it inside; here we need it
/// standalone): `stereodnn_model::layers` is private, so use the exported helper.
fn net_elu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    stereodnn_model::elu(x)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let preset: Preset = args.first().map_or("tiny", String::as_str).parse()?;
    let width: usize = args.get(1).map_or(Ok(256), |s| s.parse())?;
    let height: usize = args.get(2).map_or(Ok(128), |s| s.parse())?;
    let max_disp: usize = args.get(3).map_or(Ok(64), |s| s.parse())?;
    let repeats: usize = args.get(4).map_or(Ok(2), |s| s.parse())?;
    let device = Device::flex().autodiff();
    device.seed(1);
    let mut net = StereoNetConfig::preset(preset, max_disp).try_init(&device)?;
    let left = Tensor::<4>::random([1, 3, height, width], Distribution::Default, &device);
    let right = Tensor::<4>::random([1, 3, height, width], Distribution::Default, &device);
    let target =
        Tensor::<4>::random([1, 1, height, width], Distribution::Uniform(0.0, max_disp as f64), &device);
    let mask = Tensor::<4>::random([1, 1, height, width], Distribution::Bernoulli(0.05), &device);
    let mut optim = AdamConfig::new().init();
    println!("{preset} {width}x{height} D={max_disp}, {repeats} repeats (min)");

    // 1. Whole step.
    let mut best = [f64::INFINITY; 5];
    let mut peak = 0.0f64;
    let mut infer = f64::INFINITY;
    for _ in 0..repeats {
        reset_peak_rss();
        let t = Instant::now();
        let out = net.forward(left.clone(), right.clone());
        sync(&out.left_px);
        let fwd = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let l1 =
            |d: Tensor<4>| ((d - target.clone()).abs() * mask.clone()).sum() / (mask.clone().sum() + 1.0);
        let mut loss = l1(out.left_px);
        if let Some(r) = out.right_px {
            loss = loss + l1(r);
        }
        sync(&loss);
        let tl = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let grads = loss.backward();
        let bwd = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let grads = GradientsParams::from_grads(grads, &net);
        net = optim.step(1e-4, net, grads);
        sync(&net.upsampler.deconv.weight.val());
        let opt = t.elapsed().as_secs_f64();
        peak = peak.max(peak_rss_mb());
        for (b, v) in best.iter_mut().zip([fwd, tl, bwd, opt, fwd + tl + bwd + opt]) {
            *b = b.min(v);
        }
        let valid = net.valid();
        let t = Instant::now();
        let out = valid.infer_left(left.clone().without_autodiff(), right.clone().without_autodiff());
        sync(&out);
        infer = infer.min(t.elapsed().as_secs_f64());
    }
    println!(
        "step: forward {:.3} s | loss {:.3} s | backward {:.3} s | adam {:.3} s | total {:.3} s | peak RSS {:.0} MB",
        best[0], best[1], best[2], best[3], best[4], peak
    );
    println!("inference (left view, no autodiff): {infer:.3} s");

    // 2. Stages alone.
    let mut rows: Vec<(String, f64, f64)> = Vec::new();
    for r in 0..repeats {
        let t = stage_profile(&net, &left, &right);
        if r == 0 {
            rows = t;
        } else {
            for (row, new) in rows.iter_mut().zip(t) {
                row.1 = row.1.min(new.1);
                row.2 = row.2.min(new.2);
            }
        }
    }
    println!("{:<34} {:>8} {:>8} {:>8}", "stage (both views)", "fwd s", "bwd s", "sum s");
    let (mut sf, mut sb) = (0.0, 0.0);
    for (name, f, b) in &rows {
        println!("{name:<34} {f:>8.3} {b:>8.3} {:>8.3}", f + b);
        sf += f;
        sb += b;
    }
    println!("{:<34} {sf:>8.3} {sb:>8.3} {:>8.3}", "sum of stages", sf + sb);
    Ok(())
}
