//! Times one forward and one forward + backward (both views, a mean-disparity loss) of a preset.
//!
//! `cargo run -p stereodnn-model --example step_time -- [PRESET] [WIDTH] [HEIGHT] [MAX_DISP] [naive]`

use std::time::Instant;

use burn::prelude::*;
use burn::tensor::Distribution;
use stereodnn_model::{Preset, StereoNetConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let preset: Preset = args.first().map_or("tiny", String::as_str).parse()?;
    let width: usize = args.get(1).map_or(Ok(256), |s| s.parse())?;
    let height: usize = args.get(2).map_or(Ok(128), |s| s.parse())?;
    let max_disp: usize = args.get(3).map_or(Ok(64), |s| s.parse())?;
    let fused = args.get(4).map(String::as_str) != Some("naive");
    let config = StereoNetConfig::preset(preset, max_disp).with_fused_first_layer(fused);
    let device = Device::flex().autodiff();
    let net = config.try_init(&device)?;
    let left = Tensor::<4>::random([1, 3, height, width], Distribution::Default, &device);
    let right = Tensor::<4>::random([1, 3, height, width], Distribution::Default, &device);
    println!("{preset} {width}x{height} D={max_disp} fused={fused}");
    for _ in 0..2 {
        let start = Instant::now();
        let out = net.valid().forward(left.clone().without_autodiff(), right.clone().without_autodiff());
        let _ = out.left_px.into_data();
        let forward = start.elapsed();
        let start = Instant::now();
        let out = net.forward(left.clone(), right.clone());
        let mut loss = out.left_px.mean();
        if let Some(r) = out.right_px {
            loss = loss + r.mean();
        }
        let grads = loss.backward();
        let g = net.upsampler.deconv.weight.val().grad(&grads).map(|g| g.abs().sum().into_scalar::<f32>());
        println!(
            "forward (no autodiff): {forward:?}; forward + backward (both views): {:?} (grad check {g:?})",
            start.elapsed()
        );
    }
    Ok(())
}
