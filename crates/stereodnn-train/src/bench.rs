//! Timing of training steps per stage (for `stereodnn bench --train` and the criterion bench).

use crate::config::RunConfig;
use crate::data::BatchTensors;
use crate::loss::Supervision;
use crate::trainer::{optimizer, train_step, StageTimes};
use crate::TrainError;
use burn::tensor::{Device, Tensor, TensorData};
use serde::Serialize;
use stereodnn_model::{Preset, StereoNetConfig};

/// What one training-step benchmark measured.
#[derive(Clone, Debug, Serialize)]
pub struct TrainStepTiming {
    /// Preset.
    pub preset: String,
    /// Input width, px.
    pub width: usize,
    /// Input height, px.
    pub height: usize,
    /// D, px.
    pub max_disp: usize,
    /// Loss preset used (`lidar+photo`: every term, both views).
    pub loss: String,
    /// Untimed steps before the timed ones.
    pub warmup: usize,
    /// Timed steps.
    pub steps: usize,
    /// Mean stage times (data is 0: batches are prepared beforehand).
    pub mean: StageTimes,
    /// Fastest whole step, s.
    pub min_step_s: f64,
    /// Steps per second (1 / mean step time).
    pub steps_per_s: f64,
    /// CPU seconds (user + system, all threads) per timed step (Linux; `None` elsewhere): unlike the
    /// wall time, it does not grow when other processes share the cores.
    pub cpu_s_per_step: Option<f64>,
    /// Peak resident memory of the process during the measurement, bytes (Linux; `None` elsewhere).
    pub peak_rss_bytes: Option<u64>,
    /// Wall seconds and calls per timed step of each custom flex op (convolutions, their
    /// gradients, ELU, the first layer's plane assembly), busiest first; the rest of the step is
    /// Burn's own ops (loss, reshapes, Adam) and autodiff bookkeeping.
    pub ops: Vec<OpTime>,
}

/// One custom op's share of a training step.
#[derive(Clone, Debug, Serialize)]
pub struct OpTime {
    /// The op (`stereodnn_model::train_ops::Op`).
    pub op: String,
    /// Wall seconds per step.
    pub s_per_step: f64,
    /// Calls per step.
    pub calls_per_step: f64,
    /// Of those, calls per step on Burn's generic kernel (a shape ours do not cover: the
    /// upsampler's transposed conv to one channel, for one).
    pub fallback_calls_per_step: f64,
}

pub use stereodnn_core::process::{peak_rss_bytes, process_cpu_s, reset_peak_rss};

fn pseudo_random(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed | 1;
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 40) as f32 / (1u64 << 24) as f32
        })
        .collect()
}

/// A batch of 1 at `width × height`: random images, 5 % of the pixels with a LIDAR target.
pub fn synthetic_batch(width: usize, height: usize, max_disp: usize, device: &Device) -> BatchTensors {
    let n = width * height;
    let t = |v: Vec<f32>, c: usize| Tensor::<4>::from_data(TensorData::new(v, [1, c, height, width]), device);
    let target = |seed: u64| {
        let u = pseudo_random(n, seed);
        let mask: Vec<f32> = u.iter().map(|v| if *v < 0.05 { 1.0 } else { 0.0 }).collect();
        let disp: Vec<f32> = u.iter().map(|v| v * (max_disp - 1) as f32).collect();
        Supervision { disparity_px: t(disp, 1), mask: t(mask, 1) }
    };
    BatchTensors {
        left: t(pseudo_random(3 * n, 1), 3),
        right: t(pseudo_random(3 * n, 2), 3),
        target_left: Some(target(3)),
        target_right: Some(target(4)),
    }
}

/// Times `steps` training steps (after `warmup` untimed ones) of `preset` at `width × height`, D =
/// `max_disp`, batch 1, the `lidar+photo` loss (every term, both views), Adam, on `device` (`cpu` or
/// `cuda`). The peak RSS covers the timed steps (its counter is reset after the warm-up).
pub fn train_step_timing(
    preset: Preset,
    max_disp: usize,
    width: usize,
    height: usize,
    warmup: usize,
    steps: usize,
    device: &str,
) -> Result<TrainStepTiming, TrainError> {
    let toml = format!(
        "[model]\npreset = \"{preset}\"\nmax_disp = {max_disp}\n[data.train]\nkind = \"synthetic\"\ncount = 1\n\
         [data.val]\nkind = \"synthetic\"\ncount = 1\n[batch]\ncrop_width = {width}\ncrop_height = {height}\n\
         [run]\ndevice = \"{device}\"\nprogress = false\n"
    );
    let cfg = RunConfig::from_toml_str(&toml)?;
    stereodnn_model::train_ops::prepare_for_training();
    let device = crate::trainer::training_device(&cfg)?;
    device.seed(1);
    let mut net = StereoNetConfig::preset(preset, max_disp)
        .try_init(&device)
        .map_err(|e| TrainError::Model(e.to_string()))?;
    let mut optim = optimizer(&cfg);
    let batch = synthetic_batch(width, height, max_disp, &device);
    for _ in 0..warmup {
        net = train_step(net, &mut optim, &batch, &cfg, 0, &device)?.0;
    }
    let tracked = reset_peak_rss();
    let _ = stereodnn_model::train_ops::take_op_times();
    let _ = stereodnn_model::train_ops::take_op_fallbacks();
    let cpu0 = process_cpu_s();
    let mut sum = StageTimes::default();
    let mut min_step_s = f64::INFINITY;
    for _ in 0..steps.max(1) {
        let (next, _, t) = train_step(net, &mut optim, &batch, &cfg, 0, &device)?;
        net = next;
        min_step_s = min_step_s.min(t.step_s);
        sum.data_s += t.data_s;
        sum.forward_s += t.forward_s;
        sum.loss_s += t.loss_s;
        sum.backward_s += t.backward_s;
        sum.optim_s += t.optim_s;
        sum.step_s += t.step_s;
    }
    let k = steps.max(1) as f64;
    let fallbacks = stereodnn_model::train_ops::take_op_fallbacks();
    let mut ops: Vec<OpTime> = stereodnn_model::train_ops::take_op_times()
        .into_iter()
        .filter(|&(_, _, calls)| calls > 0)
        .map(|(op, s, calls)| OpTime {
            op: format!("{op:?}"),
            s_per_step: s / k,
            calls_per_step: calls as f64 / k,
            fallback_calls_per_step: fallbacks.iter().find(|f| f.0 == op).map_or(0.0, |f| f.1 as f64 / k),
        })
        .collect();
    ops.sort_by(|a, b| b.s_per_step.total_cmp(&a.s_per_step));
    let cpu_s_per_step = match (cpu0, process_cpu_s()) {
        (Some(a), Some(b)) => Some((b - a) / k),
        _ => None,
    };
    let mean = StageTimes {
        data_s: sum.data_s / k,
        forward_s: sum.forward_s / k,
        loss_s: sum.loss_s / k,
        backward_s: sum.backward_s / k,
        optim_s: sum.optim_s / k,
        step_s: sum.step_s / k,
    };
    Ok(TrainStepTiming {
        preset: preset.to_string(),
        width,
        height,
        max_disp,
        loss: "lidar+photo".into(),
        warmup,
        steps: steps.max(1),
        steps_per_s: 1.0 / mean.step_s,
        mean,
        min_step_s,
        cpu_s_per_step,
        peak_rss_bytes: if tracked { peak_rss_bytes() } else { None },
        ops,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_a_small_step_and_reads_process_counters() {
        let t = train_step_timing(Preset::Tiny, 8, 32, 16, 1, 1, "cpu").unwrap();
        assert!(t.mean.step_s > 0.0 && t.mean.forward_s > 0.0 && t.mean.backward_s > 0.0);
        assert!(t.steps_per_s > 0.0);
        // Every transposed convolution, the upsampler's to one channel included, and its input
        // gradient run on our kernels, none on Burn's generic ones.
        for op in ["TrainConvTranspose3d", "TrainConvTranspose3dXBackward"] {
            let deconv = t.ops.iter().find(|o| o.op == op).expect("deconv timed");
            assert_eq!(deconv.fallback_calls_per_step, 0.0, "{op}: {:?}", t.ops);
        }
        if cfg!(target_os = "linux") {
            assert!(t.cpu_s_per_step.is_some());
            assert!(peak_rss_bytes().unwrap() > 1 << 20);
        }
    }
}
