//! Training end to end on the smallest preset: a few dozen Adam steps on one random-dot pair.
//!
//! In its own test binary: the weights come from the device's global RNG, which other tests
//! running in parallel would advance, making the start (and the outcome) vary from run to run.

use burn::prelude::*;
use burn::tensor::TensorData;
use std::time::Instant;
use stereodnn_model::{Preset, StereoNet, StereoNetConfig};

/// Random-dot stereo pair with disparity `d_bg` and a square of `d_fg`; returns (left,
/// right, disparity) as `[1, 3, h, w]`, `[1, 3, h, w]`, `[1, 1, h, w]`.
fn random_dot_pair(h: usize, w: usize, d_bg: usize, d_fg: usize, device: &Device) -> [Tensor<4>; 3] {
    let mut state = 12345u64;
    let mut next = || {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((state >> 33) as f32) / (1u64 << 31) as f32
    };
    // Right image: random dots, wider than needed so that x − d stays inside.
    let rw = w + d_fg.max(d_bg);
    let dots: Vec<f32> = (0..h * rw).map(|_| if next() < 0.5 { 0.1 } else { 0.9 }).collect();
    let mut left = vec![0.0f32; 3 * h * w];
    let mut right = vec![0.0f32; 3 * h * w];
    let mut disp = vec![0.0f32; h * w];
    for y in 0..h {
        for x in 0..w {
            let fg = (h / 4..3 * h / 4).contains(&y) && (w / 3..2 * w / 3).contains(&x);
            let d = if fg { d_fg } else { d_bg };
            disp[y * w + x] = d as f32;
            // left(x) = right(x − d): index the wide right image with an offset.
            let off = rw - w;
            for c in 0..3 {
                left[(c * h + y) * w + x] = dots[y * rw + x + off - d];
                right[(c * h + y) * w + x] = dots[y * rw + x + off];
            }
        }
    }
    let t = |v: Vec<f32>, c: usize| Tensor::<4>::from_data(TensorData::new(v, [1, c, h, w]), device);
    [t(left, 3), t(right, 3), t(disp, 1)]
}

/// A few dozen Adam steps on one random-dot pair at least halve the L1 disparity error.
#[test]
fn tiny_overfits_a_random_dot_pair() {
    use burn::optim::{AdamConfig, GradientsParams};
    let device = Device::flex().autodiff();
    device.seed(1);
    let [left, right, truth] = random_dot_pair(32, 64, 3, 7, &device);
    let mut net = StereoNetConfig::preset(Preset::Tiny, 16).init(&device);
    let mut optim = AdamConfig::new().init();
    let l1 = |net: &StereoNet| (net.infer_left(left.clone(), right.clone()) - truth.clone()).abs().mean();
    let start = Instant::now();
    let initial = l1(&net).into_scalar::<f32>();
    let mut last = initial;
    for _ in 0..30 {
        let loss = l1(&net);
        last = loss.clone().into_scalar::<f32>();
        let grads = GradientsParams::from_grads(loss.backward(), &net);
        net = optim.step(2e-3, net, grads);
    }
    let fin = l1(&net).into_scalar::<f32>();
    eprintln!("overfit: L1 {initial:.3} -> {fin:.3} (last step {last:.3}) in {:?}", start.elapsed());
    assert!(fin < 0.5 * initial, "L1 {initial} -> {fin}");
}
