//! Network configuration: the seven presets of the paper as values of one [`StereoNetConfig`].

use serde::{Deserialize, Serialize};
pub use stereodnn_core::network::{AggregatorKind, CostVolumeKind, FeatureTowerKind};
pub use stereodnn_core::Preset;
use stereodnn_core::{Architecture, LayerTable, MaxDisparity};

use crate::error::ModelError;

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
        let Architecture { features, cost_volume, widths, aggregator } = preset.architecture();
        Self {
            preset,
            max_disp,
            features,
            cost_volume,
            widths,
            aggregator,
            twin: preset.twin(),
            fused_first_layer: true,
        }
    }

    /// The network structure the layer table is built from.
    pub fn architecture(&self) -> Architecture {
        Architecture {
            features: self.features,
            cost_volume: self.cost_volume,
            widths: self.widths.clone(),
            aggregator: self.aggregator,
        }
    }

    /// The layer table of this network: every layer's name, shape and connections, from which the
    /// modules are built and the sizes and costs counted.
    ///
    /// # Errors
    /// As [`StereoNetConfig::validate`].
    pub fn layer_table(&self) -> Result<LayerTable, ModelError> {
        let max_disp = MaxDisparity::new(self.max_disp, "max_disp")?;
        Ok(self.architecture().layers(max_disp)?)
    }

    /// Same configuration with the fused first layer switched on or off.
    pub fn with_fused_first_layer(mut self, fused: bool) -> Self {
        self.fused_first_layer = fused;
        self
    }

    /// Checks the values a network cannot be built with.
    pub fn validate(&self) -> Result<(), ModelError> {
        self.layer_table().map(|_| ())
    }

    /// Number of stride-2 stages of the 3D encoder-decoder (S).
    pub fn stages(&self) -> usize {
        self.widths.len() - 1
    }

    /// Input channels of the first 3D conv: 2F for concat, 1 for correlation.
    pub fn volume_channels(&self) -> usize {
        self.cost_volume.channels(crate::FEATURES)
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
        assert!(StereoNetConfig::preset(Preset::MlArgmax, MaxDisparity::LIMIT_PX).validate().is_ok());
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
