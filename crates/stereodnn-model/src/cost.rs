//! Analytic size and cost of a network: parameters, multiply-accumulates and activation memory,
//! computed from the configuration alone (no tensors).

use crate::config::{AggregatorKind, CostVolumeKind, FeatureTowerKind, StereoNetConfig};
use crate::layers::{conv2d_params, conv3d_params};
use crate::FEATURES;

/// One layer (or tensor-producing step) of one inference.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LayerCost {
    /// Weight-name prefix (e.g. `matching.down.0.conv_a`) or a step name (`cost_volume`).
    pub name: String,
    /// Multiply-accumulates of this step (both images for the feature tower).
    pub macs: u64,
    /// f32 values this step outputs.
    pub output_values: u64,
    /// Whether the output stays alive until a later step (skip connections, features).
    pub kept: bool,
}

impl StereoNetConfig {
    /// Number of weights and biases (equals `StereoNet::num_params()`).
    pub fn param_count(&self) -> usize {
        let f = FEATURES;
        let features = conv2d_params(3, f, 5)
            + match self.features {
                FeatureTowerKind::Residual { blocks } => (2 * blocks + 1) * conv2d_params(f, f, 3),
                FeatureTowerKind::Plain { convs } => convs * conv2d_params(f, f, 3),
            };
        let w = &self.widths;
        let s_count = self.stages();
        let cin = self.volume_channels();
        let mut matching = 0;
        for s in 0..s_count {
            let a_in = if s == 0 { cin } else { w[s] };
            matching += conv3d_params(a_in, w[s]) + conv3d_params(w[s], w[s]) + conv3d_params(w[s], w[s + 1]);
            matching += conv3d_params(w[s + 1], w[s]); // up.{s}.deconv
        }
        let mid_in = if s_count == 0 { cin } else { w[s_count] };
        matching += conv3d_params(mid_in, w[s_count]) + conv3d_params(w[s_count], w[s_count]);
        let upsampler = conv3d_params(w[0], 1);
        let d = self.max_disp;
        let aggregator = match self.aggregator {
            AggregatorKind::SoftArgmax => 0,
            AggregatorKind::MlArgmax => 4 * conv2d_params(d, d, 3) + conv2d_params(d, 1, 3),
        };
        features + matching + upsampler + aggregator
    }

    /// The steps of one left-disparity inference (both feature towers, one matching tower, as in
    /// `StereoNet::infer_left`) at input size `height` × `width`, after padding, with the first 3D
    /// conv over the materialized volume (the paper's architecture).
    pub fn layer_costs(&self, height: usize, width: usize) -> Vec<LayerCost> {
        let (hp, wp) = self.padded_size(height, width);
        let (hp, wp) = (hp as u64, wp as u64);
        let (h, w) = (hp / 2, wp / 2);
        let f = FEATURES as u64;
        let mut out = Vec::new();
        let mut push = |name: String, macs: u64, output_values: u64, kept: bool| {
            out.push(LayerCost { name, macs, output_values, kept })
        };
        push("input".into(), 0, 2 * 3 * hp * wp, true);
        // Feature tower, for both images.
        push("features.conv1".into(), 2 * f * 3 * 25 * h * w, 2 * f * h * w, false);
        let conv = 2 * f * f * 9 * h * w;
        match self.features {
            FeatureTowerKind::Residual { blocks } => {
                for i in 0..blocks {
                    push(format!("features.blocks.{i}.conv_a"), conv, 2 * f * h * w, false);
                    push(format!("features.blocks.{i}.conv_b"), conv, 2 * f * h * w, false);
                }
                push("features.conv_out".into(), conv, 2 * f * h * w, true);
            }
            FeatureTowerKind::Plain { convs } => {
                for i in 0..convs {
                    push(format!("features.convs.{i}"), conv, 2 * f * h * w, i + 1 == convs);
                }
            }
        }
        let p = self.volume_planes() as u64;
        let cin = self.volume_channels() as u64;
        let corr_macs = match self.cost_volume {
            CostVolumeKind::Concat => 0,
            CostVolumeKind::Correlation => f * p * h * w,
        };
        push("cost_volume".into(), corr_macs, cin * p * h * w, false);
        let widths: Vec<u64> = self.widths.iter().map(|&x| x as u64).collect();
        let s_count = self.stages();
        let level = |s: usize| (p >> s) * (h >> s) * (w >> s); // voxels at level s
        for s in 0..s_count {
            let a_in = if s == 0 { cin } else { widths[s] };
            let n = level(s);
            push(format!("matching.down.{s}.conv_a"), a_in * widths[s] * 27 * n, widths[s] * n, false);
            push(format!("matching.down.{s}.conv_b"), widths[s] * widths[s] * 27 * n, widths[s] * n, true);
            let n2 = level(s + 1);
            push(
                format!("matching.down.{s}.conv_c"),
                widths[s] * widths[s + 1] * 27 * n2,
                widths[s + 1] * n2,
                false,
            );
        }
        let ws = widths[s_count];
        let n = level(s_count);
        let mid_in = if s_count == 0 { cin } else { ws };
        push("matching.mid.conv_a".into(), mid_in * ws * 27 * n, ws * n, false);
        push("matching.mid.conv_b".into(), ws * ws * 27 * n, ws * n, false);
        for s in (0..s_count).rev() {
            // A transposed conv does in · out · 27 MACs per input voxel.
            let macs = widths[s + 1] * widths[s] * 27 * level(s + 1);
            push(format!("matching.up.{s}.deconv"), macs, widths[s] * level(s), false);
        }
        push("upsampler.deconv".into(), widths[0] * 27 * level(0), 2 * p * hp * wp, false);
        let d = self.max_disp as u64;
        match self.aggregator {
            AggregatorKind::SoftArgmax => {
                push("aggregator.soft_argmax".into(), d * hp * wp, d * hp * wp, false)
            }
            AggregatorKind::MlArgmax => {
                for i in 0..4 {
                    push(format!("aggregator.convs.{i}"), d * d * 9 * hp * wp, d * hp * wp, false);
                }
                push("aggregator.convs.4".into(), d * 9 * hp * wp, hp * wp, false);
            }
        }
        out
    }

    /// Multiply-accumulates of one left-disparity inference at `height` × `width` (see
    /// [`StereoNetConfig::layer_costs`]; the paper's architecture, first 3D conv not fused).
    pub fn macs(&self, height: usize, width: usize) -> u64 {
        self.layer_costs(height, width).iter().map(|l| l.macs).sum()
    }

    /// Multiply-accumulates of the first 3D conv when computed fused (concat volumes only; `None`
    /// for correlation volumes, where it is not fused).
    pub fn first_layer_fused_macs(&self, height: usize, width: usize) -> Option<u64> {
        if self.cost_volume != CostVolumeKind::Concat {
            return None;
        }
        let (hp, wp) = self.padded_size(height, width);
        let (h, w) = ((hp / 2) as u64, (wp / 2) as u64);
        let o = self.widths[0] as u64; // output channels of the first conv (down.0 or mid)
        let f = FEATURES as u64;
        // 3 × (own conv 3×3 + slid conv 3×3 on w+1 columns + edge conv 3×1).
        Some(3 * o * f * h * (9 * w + 9 * (w + 1) + 3 * w))
    }

    /// Multiply-accumulates of one left-disparity inference as `StereoNet` runs it (fused first
    /// layer when enabled and applicable).
    pub fn macs_as_run(&self, height: usize, width: usize) -> u64 {
        let costs = self.layer_costs(height, width);
        let total: u64 = costs.iter().map(|l| l.macs).sum();
        match (self.fused_first_layer, self.first_layer_fused_macs(height, width)) {
            (true, Some(fused)) => {
                let first = costs.iter().find(|l| l.name.starts_with("matching.")).map_or(0, |l| l.macs);
                total - first + fused
            }
            _ => total,
        }
    }

    /// Bytes of all activations (f32) of one left-disparity inference: the sum of every step's
    /// output, including the padded input and the cost volume. This is what an autodiff forward
    /// keeps per sample and view (a training step with both views needs about twice this, plus
    /// gradients of similar size), and an upper bound of what an inference needs.
    pub fn activation_bytes(&self, height: usize, width: usize) -> u64 {
        4 * self.layer_costs(height, width).iter().map(|l| l.output_values).sum::<u64>()
    }

    /// Estimated peak bytes of activations of one inference without autodiff: the largest
    /// consecutive input + output pair plus everything kept alive (features, skips) at that point.
    pub fn peak_inference_bytes(&self, height: usize, width: usize) -> u64 {
        let costs = self.layer_costs(height, width);
        let mut kept = 0u64;
        let mut peak = 0u64;
        let mut prev = 0u64;
        for l in &costs {
            peak = peak.max(kept + prev + l.output_values);
            if l.kept {
                kept += l.output_values;
                prev = 0;
            } else {
                prev = l.output_values;
            }
        }
        4 * peak
    }
}

#[cfg(test)]
mod tests {
    use crate::config::{Preset, StereoNetConfig};

    /// Counts of weights and biases of the appendix layers (issue 3; Table 3 rounds them).
    #[test]
    fn param_counts_match_the_paper() {
        let expected = [
            (Preset::NoBottleneck, 243_521),
            (Preset::Correlation, 2_733_889),
            (Preset::Small, 1_782_849),
            (Preset::Tiny, 489_505),
            (Preset::SingleTower, 2_788_321),
            (Preset::Baseline, 2_788_321),
            (Preset::MlArgmax, 3_121_346),
        ];
        for (preset, want) in expected {
            assert_eq!(StereoNetConfig::preset(preset, 96).param_count(), want, "{preset}");
        }
    }

    #[test]
    fn macs_by_hand_for_no_bottleneck() {
        // 64×64 input, D = 4: h = w = 32, P = 2 planes.
        let c = StereoNetConfig::preset(Preset::NoBottleneck, 4);
        let (h, w, p) = (32u64, 32u64, 2u64);
        let features = 2 * (32 * 3 * 25 + 17 * 32 * 32 * 9) * h * w;
        let matching = (64 * 32 + 32 * 32) * 27 * p * h * w;
        let upsampler = 32 * 27 * p * h * w;
        let soft = 4 * 64 * 64;
        assert_eq!(c.macs(64, 64), features + matching + upsampler + soft);
        // With more planes, fusing removes almost all of the first layer's cost.
        let c = StereoNetConfig::preset(Preset::NoBottleneck, 32);
        let first = 64 * 32 * 27 * 16 * h * w;
        assert!(c.macs_as_run(64, 64) < c.macs(64, 64) - first * 9 / 10);
        assert_eq!(c.clone().with_fused_first_layer(false).macs_as_run(64, 64), c.macs(64, 64));
    }

    #[test]
    fn activation_estimates_grow_with_size() {
        let c = StereoNetConfig::preset(Preset::Tiny, 64);
        let small = c.activation_bytes(128, 256);
        let large = c.activation_bytes(256, 512);
        assert!(large > 3 * small && large < 5 * small);
        assert!(c.peak_inference_bytes(256, 512) < large);
        // The volume alone: 64 channels × 32 planes × 128 × 256 × 4 bytes.
        assert!(large > 64 * 32 * 128 * 256 * 4);
    }
}
