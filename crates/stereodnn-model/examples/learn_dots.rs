//! Does a preset learn to match? Adam on a fresh random-dot pair every step (so it cannot memorize),
//! left-view L1 to the true disparity, printed as a running mean.
//!
//! `cargo run --release -p stereodnn-model --example learn_dots -- [PRESET] [STEPS] [LR] [concat|correlation] [BATCH]`
//!
//! Switches of the random-dot learning experiments, set in the environment:
//! - `UNFUSED=1`: build the cost volume instead of the fused first layer;
//! - `DIFFERENCE_FIRST_CONV=1`: start the first 3D conv as a feature difference
//!   (`StereoNet::with_difference_first_conv`);
//! - `WARM_STEPS=N`: first train the correlation variant for N steps, then keep all of it but the
//!   first 3D conv (`StereoNet::warm_started_from`), as the curriculum's stages 1–2 do.

use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use burn::tensor::TensorData;
use stereodnn_model::{CostVolumeKind, Preset, StereoNet, StereoNetConfig};

struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f32 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((self.0 >> 33) as f32) / (1u64 << 31) as f32
    }
}

/// A random-dot pair, `[1, 3, h, w]` ×2, and its disparity `[1, 1, h, w]`: background at `d_bg`,
/// one rectangle at `d_fg`, both drawn per pair.
fn pair(rng: &mut Lcg, h: usize, w: usize, max_disp: usize, device: &Device) -> [Tensor<4>; 3] {
    let pad = max_disp;
    let rw = w + pad;
    let dots: Vec<f32> = (0..3 * h * rw).map(|_| rng.next()).collect();
    let d_bg = (rng.next() * 0.5 * max_disp as f32) as usize;
    let d_fg = (rng.next() * (max_disp - 1) as f32) as usize;
    let (x0, y0) = ((rng.next() * w as f32 * 0.6) as usize, (rng.next() * h as f32 * 0.6) as usize);
    let (rw_, rh) =
        (w / 4 + (rng.next() * w as f32 * 0.3) as usize, h / 4 + (rng.next() * h as f32 * 0.3) as usize);
    let mut left = vec![0.0f32; 3 * h * w];
    let mut right = vec![0.0f32; 3 * h * w];
    let mut disp = vec![0.0f32; h * w];
    for y in 0..h {
        for x in 0..w {
            let fg = (y0..y0 + rh).contains(&y) && (x0..x0 + rw_).contains(&x);
            let d = if fg { d_fg } else { d_bg };
            disp[y * w + x] = d as f32;
            for c in 0..3 {
                left[(c * h + y) * w + x] = dots[(c * h + y) * rw + x + pad - d];
                right[(c * h + y) * w + x] = dots[(c * h + y) * rw + x + pad];
            }
        }
    }
    let t = |v: Vec<f32>, c: usize| Tensor::<4>::from_data(TensorData::new(v, [1, c, h, w]), device);
    [t(left, 3), t(right, 3), t(disp, 1)]
}

fn train(
    mut net: StereoNet,
    steps: usize,
    lr: f64,
    batch_size: usize,
    rng: &mut Lcg,
    device: &Device,
) -> StereoNet {
    let mut optim = AdamConfig::new().init();
    let mut acc = 0.0f32;
    for step in 1..=steps {
        let batch: Vec<[Tensor<4>; 3]> = (0..batch_size).map(|_| pair(rng, 48, 96, 16, device)).collect();
        let cat = |k: usize| Tensor::cat(batch.iter().map(|p| p[k].clone()).collect(), 0);
        let (l, r, t) = (cat(0), cat(1), cat(2));
        let loss = (net.infer_left(l, r) - t).abs().mean();
        acc += loss.clone().into_scalar::<f32>();
        let grads = GradientsParams::from_grads(loss.backward(), &net);
        net = optim.step(lr, net, grads);
        if step % 25 == 0 {
            println!("step {step}: L1 {:.3} px", acc / 25.0);
            acc = 0.0;
        }
    }
    net
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let preset: Preset = a.first().map_or("tiny", String::as_str).parse()?;
    let steps: usize = a.get(1).map_or(Ok(300), |s| s.parse())?;
    let lr: f64 = a.get(2).map_or(Ok(1e-4), |s| s.parse())?;
    let batch_size: usize = a.get(4).map_or(Ok(1), |s| s.parse())?;
    let device = Device::flex().autodiff();
    device.seed(1);
    let mut cfg = StereoNetConfig::preset(preset, 16);
    if a.get(3).map(String::as_str) == Some("correlation") {
        cfg.cost_volume = CostVolumeKind::Correlation;
    }
    if std::env::var("UNFUSED").is_ok() {
        cfg = cfg.with_fused_first_layer(false);
    }
    let mut net = cfg.try_init(&device)?;
    if std::env::var("DIFFERENCE_FIRST_CONV").is_ok() {
        net = net.with_difference_first_conv()?;
    }
    let w0 = net.matching.first_conv().weight.val();
    let f0 = net.features.conv1.weight.val();
    let u0 = net.upsampler.deconv.weight.val();
    let mut rng = Lcg(7);
    if let Ok(warm) = std::env::var("WARM_STEPS") {
        // Warm start: train the correlation variant first, then keep everything but the first conv.
        let mut corr_cfg = cfg.clone();
        corr_cfg.cost_volume = CostVolumeKind::Correlation;
        let corr = train(corr_cfg.try_init(&device)?, warm.parse()?, lr, batch_size, &mut rng, &device);
        net = net.warm_started_from(corr)?;
        println!("warm start done");
    }
    let net = train(net, steps, lr, batch_size, &mut rng, &device);
    let mut r2 = Lcg(99);
    let [l, r, _] = pair(&mut r2, 48, 96, 16, &device);
    let [l_other, r_other, _] = pair(&mut r2, 48, 96, 16, &device);
    let base = net.infer_left(l.clone(), r.clone());
    let change = |x: Tensor<4>| (base.clone() - x).abs().mean().into_scalar::<f32>();
    eprintln!(
        "after training: new right image changes the output by {:.4} px, new left image by {:.4} px",
        change(net.infer_left(l.clone(), r_other)),
        change(net.infer_left(l_other, r))
    );
    let rel = |a: Tensor<5>, b: Tensor<5>| {
        ((a.clone() - b).powf_scalar(2.0).mean().sqrt() / a.powf_scalar(2.0).mean().sqrt())
            .into_scalar::<f32>()
    };
    let w1 = net.matching.first_conv().weight.val();
    let f1 = net.features.conv1.weight.val();
    eprintln!(
        "relative change: first 3D conv {}, conv1 {}, upsampler {}",
        rel(w0, w1),
        ((f0.clone() - f1).powf_scalar(2.0).mean().sqrt() / f0.powf_scalar(2.0).mean().sqrt())
            .into_scalar::<f32>(),
        rel(u0, net.upsampler.deconv.weight.val())
    );
    Ok(())
}
