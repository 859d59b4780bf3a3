//! Times the stages of one left-view inference (no autodiff) of a preset.
//!
//! `cargo run -p stereodnn-model --example stage_time -- [PRESET] [WIDTH] [HEIGHT] [MAX_DISP]`

use std::time::Instant;

use burn::prelude::*;
use burn::tensor::Distribution;
use stereodnn_model::{CostVolume, CostVolumeKind, Preset, StereoNetConfig, View};

fn sync<const D: usize>(t: &Tensor<D>) {
    let _ = t.clone().sum().into_scalar::<f32>();
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let preset: Preset = args.first().map_or("tiny", String::as_str).parse()?;
    let width: usize = args.get(1).map_or(Ok(256), |s| s.parse())?;
    let height: usize = args.get(2).map_or(Ok(128), |s| s.parse())?;
    let max_disp: usize = args.get(3).map_or(Ok(64), |s| s.parse())?;
    let device = Device::flex();
    let net = StereoNetConfig::preset(preset, max_disp).try_init(&device)?;
    let left = Tensor::<4>::random([1, 3, height, width], Distribution::Default, &device);
    let right = Tensor::<4>::random([1, 3, height, width], Distribution::Default, &device);
    let planes = net.config().volume_planes();
    for _ in 0..2 {
        let t = Instant::now();
        let f = net.features.forward_pair(left.clone(), right.clone());
        sync(&f.left);
        let t_feat = t.elapsed();
        let t = Instant::now();
        let first = net.first_layer(&f, View::Left, planes);
        sync(&first);
        let t_fused = t.elapsed();
        let t = Instant::now();
        let vol = CostVolume::build(&f, CostVolumeKind::Concat, View::Left, planes);
        sync(&vol.tensor);
        let t_vol = t.elapsed();
        let t = Instant::now();
        let naive = net.matching.first_conv().forward(vol.tensor);
        sync(&naive);
        let t_naive = t.elapsed();
        let t = Instant::now();
        let x = net.matching.forward_after_first(first);
        sync(&x);
        let t_match = t.elapsed();
        let t = Instant::now();
        let cost = net.upsampler.forward(x).narrow(1, 0, max_disp);
        sync(&cost);
        let t_up = t.elapsed();
        let t = Instant::now();
        let d = net.aggregator.forward(cost);
        sync(&d);
        let t_agg = t.elapsed();
        println!(
            "features {t_feat:?} | first fused {t_fused:?} (volume {t_vol:?} + conv3d {t_naive:?}) | rest of matching {t_match:?} | upsampler {t_up:?} | aggregator {t_agg:?}"
        );
    }
    Ok(())
}
