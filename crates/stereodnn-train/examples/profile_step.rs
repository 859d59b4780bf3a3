//! Times the parts of a training step: `cargo run -p stereodnn-train --example profile_step -- tiny 96 48 24 3`.

use burn::optim::GradientsParams;
use std::time::Instant;
use stereodnn_model::{Preset, StereoNetConfig};
use stereodnn_train::bench::{synthetic_batch, train_step_timing};
use stereodnn_train::loss::{semi_supervised_loss, LossInputs, LossPreset};

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let preset: Preset = a.get(1).map(|s| s.parse().expect("preset")).unwrap_or(Preset::Tiny);
    let w: usize = a.get(2).and_then(|s| s.parse().ok()).unwrap_or(96);
    let h: usize = a.get(3).and_then(|s| s.parse().ok()).unwrap_or(48);
    let d: usize = a.get(4).and_then(|s| s.parse().ok()).unwrap_or(24);
    let n: usize = a.get(5).and_then(|s| s.parse().ok()).unwrap_or(3);
    let device = burn::tensor::Device::flex().autodiff();
    let fused = std::env::var("UNFUSED").is_err();
    let cfg = StereoNetConfig::preset(preset, d).with_fused_first_layer(fused);
    let macs = cfg.layer_table().expect("a preset's table").macs(h, w);
    println!("MACs per view {:.3} G (fused {fused})", macs as f64 / 1e9 / 2.0);
    let net = cfg.init(&device);
    let batch = synthetic_batch(w, h, d, &device);
    for _ in 0..n {
        let t = Instant::now();
        let out = net.forward(batch.left.clone(), batch.right.clone());
        let tf = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let g = (out.left_px.mean() + out.right_px.unwrap().mean()).backward();
        let tb = t.elapsed().as_secs_f64();
        let _ = GradientsParams::from_grads(g, &net);
        // Loss alone on a leaf disparity.
        let dl = burn::tensor::Tensor::<4>::full([1, 1, h, w], 3.3, &device).require_grad();
        let dr = burn::tensor::Tensor::<4>::full([1, 1, h, w], 3.3, &device).require_grad();
        let t = Instant::now();
        let inputs = LossInputs {
            left: batch.left.clone(),
            right: batch.right.clone(),
            disp_left_px: dl.clone(),
            disp_right_px: Some(dr),
            target_left: batch.target_left.clone(),
            target_right: batch.target_right.clone(),
            max_disp_px: d as f32,
            photo_scales: 1,
        };
        let terms = semi_supervised_loss(&inputs, &LossPreset::LidarPhoto.weights());
        let _ = terms.values();
        let tl = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let _ = terms.total.backward();
        let tlb = t.elapsed().as_secs_f64();
        println!("net fwd {tf:.3} s, net bwd (mean loss) {tb:.3} s, loss fwd {tl:.4} s, loss bwd {tlb:.4} s");
    }
    let t = train_step_timing(preset, d, w, h, 1, n, "cpu").unwrap();
    println!(
        "step {:.3} s (min {:.3}), CPU {:.2} s, forward {:.3} s, loss {:.3} s, backward {:.3} s, peak {:.0} MiB",
        t.mean.step_s,
        t.min_step_s,
        t.cpu_s_per_step.unwrap_or(f64::NAN),
        t.mean.forward_s,
        t.mean.loss_s,
        t.mean.backward_s,
        t.peak_rss_bytes.unwrap_or(0) as f64 / 1048576.0
    );
    let custom: f64 = t.ops.iter().map(|o| o.s_per_step).sum();
    for o in &t.ops {
        println!(
            "  {:<32} {:7.3} s  {:5.1} calls ({:.1} on Burn's kernels)",
            o.op, o.s_per_step, o.calls_per_step, o.fallback_calls_per_step
        );
    }
    println!("  {:<32} {:7.3} s", "(custom ops)", custom);
    println!("  {:<32} {:7.3} s", "(rest)", t.mean.step_s - custom);
}
