//! Network configuration: the seven presets of the paper as values of one [`StereoNetConfig`].

use serde::{Deserialize, Serialize};
pub use stereodnn_core::Preset;

use crate::error::ModelError;

/// The 2D feature tower.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FeatureTowerKind {
    /// conv1, `blocks` residual blocks (conv_a ELU, conv_b, add, ELU), conv_out (layers 1–10).
    Residual {
        /// Number of residual blocks (paper: 8).
        blocks: usize,
    },
    /// conv1 then `convs` plain 3×3 convs with ELU (small, tiny: 4).
    Plain {
        /// Number of 3×3 convs after conv1.
        convs: usize,
    },
}

/// How the two feature maps are combined into a volume.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CostVolumeKind {
    /// `[f_main(x), f_other(x ∓ d)]`, 2F channels.
    Concat,
    /// `sum_c f_main(x) f_other(x ∓ d)`, 1 channel.
    Correlation,
}

impl CostVolumeKind {
    /// Both kinds.
    pub const ALL: [CostVolumeKind; 2] = [CostVolumeKind::Concat, CostVolumeKind::Correlation];

    /// The name in configs and weights metadata (as serde writes it).
    pub fn name(self) -> &'static str {
        match self {
            CostVolumeKind::Concat => "concat",
            CostVolumeKind::Correlation => "correlation",
        }
    }
}

/// How the cost `[B, D, H, W]` becomes a disparity.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AggregatorKind {
    /// `sum_d d · softmax(−cost)_d`.
    SoftArgmax,
    /// Table 7: 4 × (conv 3×3 D→D, ELU), conv 3×3 D→1, sigmoid, × D.
    MlArgmax,
}

/// Largest maximum disparity a configuration accepts, px: beyond any real rig at the image sizes
/// this tool handles, and small enough that a weights file claiming more cannot make the ML-argmax
/// reader allocate D × D kernels of hundreds of GB.
pub const MAX_DISP_LIMIT_PX: usize = 2048;

/// Structure of one stereo network. Build with [`StereoNetConfig::preset`], then
/// [`StereoNetConfig::init`].
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct StereoNetConfig {
    /// The preset this configuration came from (stored in weights metadata).
    pub preset: Preset,
    /// Maximum disparity D in pixels at input resolution (disparities 0..D−1). Even, ≥ 2.
    pub max_disp: usize,
    /// The 2D feature tower.
    pub features: FeatureTowerKind,
    /// The cost volume.
    pub cost_volume: CostVolumeKind,
    /// Widths of the 3D encoder-decoder; `len − 1` stride-2 stages.
    pub widths: Vec<usize>,
    /// The aggregator.
    pub aggregator: AggregatorKind,
    /// Whether `forward` also returns the right-view disparity (false for single-tower).
    pub twin: bool,
    /// Compute the first 3D conv of a concat volume without building the volume
    /// (see [`crate::fused`]). Same result; default true.
    pub fused_first_layer: bool,
}

impl StereoNetConfig {
    /// The configuration of a preset at maximum disparity `max_disp` (validated by
    /// [`StereoNetConfig::validate`] at `init`).
    pub fn preset(preset: Preset, max_disp: usize) -> Self {
        let features = if preset.residual_tower() {
            FeatureTowerKind::Residual { blocks: 8 }
        } else {
            FeatureTowerKind::Plain { convs: 4 }
        };
        let cost_volume =
            if preset.correlation() { CostVolumeKind::Correlation } else { CostVolumeKind::Concat };
        let aggregator =
            if preset.ml_argmax() { AggregatorKind::MlArgmax } else { AggregatorKind::SoftArgmax };
        Self {
            preset,
            max_disp,
            features,
            cost_volume,
            widths: preset.widths().to_vec(),
            aggregator,
            twin: preset.twin(),
            fused_first_layer: true,
        }
    }

    /// Same configuration with the fused first layer switched on or off.
    pub fn with_fused_first_layer(mut self, fused: bool) -> Self {
        self.fused_first_layer = fused;
        self
    }

    /// Checks the values a network cannot be built with.
    pub fn validate(&self) -> Result<(), ModelError> {
        if self.max_disp < 2 || self.max_disp % 2 == 1 || self.max_disp > MAX_DISP_LIMIT_PX {
            return Err(ModelError::InvalidMaxDisp { max_disp: self.max_disp });
        }
        if self.widths.is_empty() || self.widths.contains(&0) {
            return Err(ModelError::InvalidInput {
                reason: format!("bottleneck widths {:?} must be non-empty and positive", self.widths),
            });
        }
        Ok(())
    }

    /// Number of stride-2 stages of the 3D encoder-decoder (S).
    pub fn stages(&self) -> usize {
        self.widths.len() - 1
    }

    /// Input channels of the first 3D conv: 2F for concat, 1 for correlation.
    pub fn volume_channels(&self) -> usize {
        match self.cost_volume {
            CostVolumeKind::Concat => 2 * crate::FEATURES,
            CostVolumeKind::Correlation => 1,
        }
    }

    /// By how much the first 3D conv's initial weights are divided. A correlation sums F products
    /// of roughly independent features, so its spread is about √F times theirs; dividing by the
    /// full √F, though, delayed learning on random dots past 800 steps (it starts within ~150
    /// undivided), while undivided activations put the ONNX equivalence at 1.2e-3 px. 2 keeps
    /// most of the signal.
    pub fn volume_scale(&self) -> f64 {
        match self.cost_volume {
            CostVolumeKind::Concat => 1.0,
            CostVolumeKind::Correlation => 2.0,
        }
    }

    /// H and W of the input are padded to multiples of this (2^(S+1)).
    pub fn size_multiple(&self) -> usize {
        stereodnn_core::preset::size_multiple(self.stages())
    }

    /// Padded input size `(Hp, Wp)` for an input of `height` × `width`.
    pub fn padded_size(&self, height: usize, width: usize) -> (usize, usize) {
        stereodnn_core::preset::padded_size(self.stages(), height, width)
    }

    /// Number of half-resolution disparity planes P of the cost volume: D/2 rounded up to a
    /// multiple of 2^S.
    pub fn volume_planes(&self) -> usize {
        stereodnn_core::preset::volume_planes(self.stages(), self.max_disp)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn max_disp_is_bounded() {
        assert!(StereoNetConfig::preset(Preset::MlArgmax, MAX_DISP_LIMIT_PX).validate().is_ok());
        assert!(StereoNetConfig::preset(Preset::MlArgmax, 100_000).validate().is_err());
    }

    #[test]
    fn padding_rules() {
        let c = StereoNetConfig::preset(Preset::Tiny, 10);
        assert_eq!(c.size_multiple(), 8);
        assert_eq!(c.padded_size(33, 64), (40, 64));
        assert_eq!(c.volume_planes(), 8); // 5 planes padded to a multiple of 4
        let b = StereoNetConfig::preset(Preset::Baseline, 96);
        assert_eq!(b.size_multiple(), 32);
        assert_eq!(b.volume_planes(), 48);
        assert_eq!(StereoNetConfig::preset(Preset::Baseline, 136).volume_planes(), 80);
        assert_eq!(StereoNetConfig::preset(Preset::NoBottleneck, 10).volume_planes(), 5);
        assert!(StereoNetConfig::preset(Preset::Tiny, 7).validate().is_err());
        assert!(StereoNetConfig::preset(Preset::Tiny, 0).validate().is_err());
    }
}
