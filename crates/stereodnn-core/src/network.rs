//! The network as data: one layer table per architecture, the only place that names the layers.
//!
//! Every engine reads it: the Burn model builds its modules from it, the CPU runtime packs its
//! kernels from it, the ONNX exporter writes its graph and weight names from it, and the size and
//! cost counts ([`LayerTable::param_count`], [`LayerTable::layer_costs`]) walk it. A layer's name is
//! the prefix of its tensors in a weights file (`{name}.weight`, `{name}.bias`; docs/WEIGHTS.md).
//!
//! ```text
//! features (per image)  conv1 5×5/2 ELU → 8 residual blocks + conv_out  |  4 × conv 3×3 ELU
//! cost_volume           [F, h, w] × 2 → [2F or 1, P, h, w]
//! matching              down.s (conv_a, conv_b, conv_c/2) … mid (conv_a, conv_b) … up.s (+ down.s.conv_b)
//! upsampler             deconv/2 → cost [D, H, W]
//! aggregator            soft argmax  |  4 × conv 3×3 D→D ELU, conv 3×3 D→1, D · sigmoid
//! ```

use serde::{Deserialize, Serialize};

use crate::max_disparity::MaxDisparity;
use crate::preset::{padded_size, volume_planes, Preset};
use crate::CoreError;

/// Number of feature channels of the 2D tower (F in the paper), in every preset.
pub const FEATURES: usize = 32;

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

    /// Channels of the volume for `features` feature channels per view.
    pub fn channels(self, features: usize) -> usize {
        match self {
            CostVolumeKind::Concat => 2 * features,
            CostVolumeKind::Correlation => 1,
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

/// The structure of one network, from which its [`LayerTable`] is built: a preset's
/// ([`Architecture::preset`]) or a training variant of it (another cost volume).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Architecture {
    /// The 2D feature tower.
    pub features: FeatureTowerKind,
    /// The cost volume.
    pub cost_volume: CostVolumeKind,
    /// Widths of the 3D encoder-decoder; `len − 1` stride-2 stages.
    pub widths: Vec<usize>,
    /// The aggregator.
    pub aggregator: AggregatorKind,
}

impl Architecture {
    /// The paper's network of `preset` (appendix tables 6–11).
    pub fn preset(preset: Preset) -> Self {
        Self {
            features: if preset.residual_tower() {
                FeatureTowerKind::Residual { blocks: 8 }
            } else {
                FeatureTowerKind::Plain { convs: 4 }
            },
            cost_volume: if preset.correlation() {
                CostVolumeKind::Correlation
            } else {
                CostVolumeKind::Concat
            },
            widths: preset.widths().to_vec(),
            aggregator: if preset.ml_argmax() {
                AggregatorKind::MlArgmax
            } else {
                AggregatorKind::SoftArgmax
            },
        }
    }

    /// The layer table at maximum disparity `max_disp` (the ML-argmax's convs have D channels).
    ///
    /// # Errors
    /// [`CoreError::InvalidWidths`] for empty widths or a zero width.
    pub fn layers(&self, max_disp: MaxDisparity) -> Result<LayerTable, CoreError> {
        if self.widths.is_empty() || self.widths.contains(&0) {
            return Err(CoreError::InvalidWidths { widths: self.widths.clone() });
        }
        Ok(LayerTable::build(self, max_disp))
    }
}

impl Preset {
    /// The preset's network structure ([`Architecture::preset`]).
    pub fn architecture(self) -> Architecture {
        Architecture::preset(self)
    }

    /// The preset's layer table at maximum disparity `max_disp`.
    pub fn layers(self, max_disp: MaxDisparity) -> LayerTable {
        LayerTable::build(&Architecture::preset(self), max_disp)
    }
}

/// What a layer computes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LayerKind {
    /// 2D convolution; weight `[out, in, k, k]`.
    Conv2d,
    /// 3D convolution over (plane, y, x); weight `[out, in, k, k, k]`.
    Conv3d,
    /// 3D transposed convolution that doubles every axis (output padding 1); weight
    /// `[in, out, k, k, k]`.
    ConvTranspose3d,
    /// Two 2D convolutions `{name}.conv_a` (then ELU) and `{name}.conv_b`, plus the block's input,
    /// then the layer's activation; weights `[out, in, k, k]` each.
    ResidualBlock,
    /// The cost volume of both views' features over `P` half-resolution planes (no weights).
    CostVolume(CostVolumeKind),
    /// `sum_d d · softmax(−cost)_d` over the `D` planes of the cost (no weights).
    SoftArgmax,
}

/// What is applied to a layer's output.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    /// Nothing (features out, logits).
    Identity,
    /// `x` for `x > 0`, `eˣ − 1` otherwise.
    Elu,
    /// `D · sigmoid(x)`: the ML-argmax's regression to `0..D` px.
    ScaledSigmoid,
}

/// A skip edge: after its own activation, a layer adds the output of layer `from`, then applies
/// `activation`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Skip {
    /// Name of the layer whose output is added.
    pub from: String,
    /// Applied to the sum.
    pub activation: Activation,
}

/// One row of the table.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Layer {
    /// Weight-name prefix (`matching.down.0.conv_a`) or, for steps without weights, a step name.
    pub name: String,
    /// What it computes.
    pub kind: LayerKind,
    /// Input channels.
    pub channels_in: usize,
    /// Output channels.
    pub channels_out: usize,
    /// Kernel size along each spatial axis (1 for steps without weights).
    pub kernel: usize,
    /// Stride along each spatial axis.
    pub stride: usize,
    /// Zero padding on each side of each spatial axis.
    pub padding: usize,
    /// Applied to the output.
    pub activation: Activation,
    /// A skip (U-Net) edge into this layer, if any.
    pub skip: Option<Skip>,
}

impl Layer {
    fn conv2d(
        name: String,
        channels: (usize, usize),
        kernel: usize,
        stride: usize,
        activation: Activation,
    ) -> Self {
        let (channels_in, channels_out) = channels;
        let padding = kernel / 2;
        Self {
            name,
            kind: LayerKind::Conv2d,
            channels_in,
            channels_out,
            kernel,
            stride,
            padding,
            activation,
            skip: None,
        }
    }

    fn conv3d(name: String, channels: (usize, usize), stride: usize) -> Self {
        let (channels_in, channels_out) = channels;
        let kind = LayerKind::Conv3d;
        Self {
            name,
            kind,
            channels_in,
            channels_out,
            kernel: 3,
            stride,
            padding: 1,
            activation: Activation::Elu,
            skip: None,
        }
    }

    fn deconv3d(name: String, channels: (usize, usize), activation: Activation) -> Self {
        let (channels_in, channels_out) = channels;
        let kind = LayerKind::ConvTranspose3d;
        Self {
            name,
            kind,
            channels_in,
            channels_out,
            kernel: 3,
            stride: 2,
            padding: 1,
            activation,
            skip: None,
        }
    }

    fn step(name: &str, kind: LayerKind, channels: (usize, usize)) -> Self {
        let (channels_in, channels_out) = channels;
        let activation = Activation::Identity;
        Self {
            name: name.into(),
            kind,
            channels_in,
            channels_out,
            kernel: 1,
            stride: 1,
            padding: 0,
            activation,
            skip: None,
        }
    }

    /// Weight shape of one convolution of this layer (`None` for steps without weights).
    pub fn weight_shape(&self) -> Option<Vec<usize>> {
        let (i, o, k) = (self.channels_in, self.channels_out, self.kernel);
        match self.kind {
            LayerKind::Conv2d | LayerKind::ResidualBlock => Some(vec![o, i, k, k]),
            LayerKind::Conv3d => Some(vec![o, i, k, k, k]),
            LayerKind::ConvTranspose3d => Some(vec![i, o, k, k, k]),
            LayerKind::CostVolume(_) | LayerKind::SoftArgmax => None,
        }
    }

    /// The names of this layer's convolutions: `[name]`, or for a residual block
    /// `[{name}.conv_a, {name}.conv_b]`; empty for steps without weights.
    pub fn conv_names(&self) -> Vec<String> {
        match self.kind {
            LayerKind::ResidualBlock => {
                vec![format!("{}.conv_a", self.name), format!("{}.conv_b", self.name)]
            }
            LayerKind::CostVolume(_) | LayerKind::SoftArgmax => Vec::new(),
            _ => vec![self.name.clone()],
        }
    }

    /// Every tensor of this layer with its shape: `{conv}.weight` and `{conv}.bias` (`[out]`) per
    /// convolution.
    pub fn tensors(&self) -> Vec<(String, Vec<usize>)> {
        let Some(shape) = self.weight_shape() else { return Vec::new() };
        self.conv_names()
            .into_iter()
            .flat_map(|conv| {
                [(format!("{conv}.weight"), shape.clone()), (format!("{conv}.bias"), vec![self.channels_out])]
            })
            .collect()
    }
}

/// The feature tower's layers, as the modules hold them.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FeatureLayers {
    /// 5×5 stride-2 conv from RGB, ELU.
    pub conv1: Layer,
    /// Residual blocks (residual tower), else empty.
    pub blocks: Vec<Layer>,
    /// Plain 3×3 convs with ELU (small, tiny), else empty.
    pub convs: Vec<Layer>,
    /// The residual tower's last, linear conv.
    pub conv_out: Option<Layer>,
}

/// One encoder stage `s` of the 3D encoder-decoder at `P/2^s × h/2^s × w/2^s`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DownStage {
    /// Stride 1; stage 0's reads the cost volume.
    pub conv_a: Layer,
    /// Stride 1; its output is the skip into `up.s`.
    pub conv_b: Layer,
    /// Stride 2, to the next width.
    pub conv_c: Layer,
}

/// The layer table of one network at one maximum disparity.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LayerTable {
    /// The maximum disparity D.
    pub max_disp: MaxDisparity,
    /// The feature tower, run on each image.
    pub features: FeatureLayers,
    /// Feature maps to cost volume.
    pub cost_volume: Layer,
    /// Encoder stages, `s = 0 … S−1`.
    pub down: Vec<DownStage>,
    /// The two stride-1 convs at the coarsest level; with S = 0 the first reads the cost volume.
    pub mid: [Layer; 2],
    /// Decoder `up[s]` back to stage `s`'s level, run `s = S−1 … 0`.
    pub up: Vec<Layer>,
    /// The deconvolution to full resolution: the cost.
    pub upsampler: Layer,
    /// Cost to disparity: a soft argmax, or the ML-argmax's convs.
    pub aggregator: Vec<Layer>,
}

/// One layer (or step) of one inference, as counted by [`LayerTable::layer_costs`].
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

impl LayerTable {
    fn build(arch: &Architecture, max_disp: MaxDisparity) -> Self {
        use Activation::{Elu, Identity};
        let f = FEATURES;
        let conv1 = Layer::conv2d("features.conv1".into(), (3, f), 5, 2, Elu);
        let conv3x3 = |name: String, act| Layer::conv2d(name, (f, f), 3, 1, act);
        let features = match arch.features {
            FeatureTowerKind::Residual { blocks } => FeatureLayers {
                conv1,
                blocks: (0..blocks)
                    .map(|i| Layer {
                        kind: LayerKind::ResidualBlock,
                        ..conv3x3(format!("features.blocks.{i}"), Elu)
                    })
                    .collect(),
                convs: Vec::new(),
                conv_out: Some(conv3x3("features.conv_out".into(), Identity)),
            },
            FeatureTowerKind::Plain { convs } => FeatureLayers {
                conv1,
                blocks: Vec::new(),
                convs: (0..convs).map(|i| conv3x3(format!("features.convs.{i}"), Elu)).collect(),
                conv_out: None,
            },
        };
        let c_in = arch.cost_volume.channels(f);
        let cost_volume = Layer::step("cost_volume", LayerKind::CostVolume(arch.cost_volume), (f, c_in));
        let w = &arch.widths;
        let stages = w.len() - 1;
        let down = (0..stages)
            .map(|s| DownStage {
                conv_a: Layer::conv3d(
                    format!("matching.down.{s}.conv_a"),
                    (if s == 0 { c_in } else { w[s] }, w[s]),
                    1,
                ),
                conv_b: Layer::conv3d(format!("matching.down.{s}.conv_b"), (w[s], w[s]), 1),
                conv_c: Layer::conv3d(format!("matching.down.{s}.conv_c"), (w[s], w[s + 1]), 2),
            })
            .collect();
        let mid_in = if stages == 0 { c_in } else { w[stages] };
        let mid = [
            Layer::conv3d("matching.mid.conv_a".into(), (mid_in, w[stages]), 1),
            Layer::conv3d("matching.mid.conv_b".into(), (w[stages], w[stages]), 1),
        ];
        let up = (0..stages)
            .map(|s| Layer {
                skip: Some(Skip { from: format!("matching.down.{s}.conv_b"), activation: Elu }),
                ..Layer::deconv3d(format!("matching.up.{s}.deconv"), (w[s + 1], w[s]), Elu)
            })
            .collect();
        // Its output is the matching cost (logits of the soft argmax): no activation.
        let upsampler = Layer::deconv3d("upsampler.deconv".into(), (w[0], 1), Identity);
        let d = max_disp.px();
        let aggregator = match arch.aggregator {
            AggregatorKind::SoftArgmax => {
                vec![Layer::step("aggregator.soft_argmax", LayerKind::SoftArgmax, (d, 1))]
            }
            AggregatorKind::MlArgmax => (0..5)
                .map(|i| {
                    let (out, act) = if i < 4 { (d, Elu) } else { (1, Activation::ScaledSigmoid) };
                    Layer::conv2d(format!("aggregator.convs.{i}"), (d, out), 3, 1, act)
                })
                .collect(),
        };
        Self { max_disp, features, cost_volume, down, mid, up, upsampler, aggregator }
    }

    /// The kind of the cost volume (of the [`LayerTable::cost_volume`] row).
    pub fn cost_volume_kind(&self) -> CostVolumeKind {
        match self.cost_volume.kind {
            LayerKind::CostVolume(kind) => kind,
            // Every table is built with a volume row; a concat volume is the preset default.
            _ => CostVolumeKind::Concat,
        }
    }

    /// Number of stride-2 stages `S` of the 3D encoder-decoder.
    pub fn stages(&self) -> usize {
        self.down.len()
    }

    /// The feature tower's layers in the order they run.
    pub fn feature_layers(&self) -> impl Iterator<Item = &Layer> {
        let t = &self.features;
        std::iter::once(&t.conv1).chain(&t.blocks).chain(&t.convs).chain(&t.conv_out)
    }

    /// The 3D encoder-decoder's layers in the order they run (`up` from `S−1` down to 0).
    pub fn matching_layers(&self) -> impl Iterator<Item = &Layer> {
        self.down
            .iter()
            .flat_map(|s| [&s.conv_a, &s.conv_b, &s.conv_c])
            .chain(&self.mid)
            .chain(self.up.iter().rev())
    }

    /// The first 3D convolution: it reads the cost volume (`down.0.conv_a`, or `mid.conv_a` when
    /// S = 0).
    pub fn first_conv3d(&self) -> &Layer {
        self.down.first().map_or(&self.mid[0], |s| &s.conv_a)
    }

    /// Every layer in the order one inference runs them.
    pub fn layers(&self) -> impl Iterator<Item = &Layer> {
        self.feature_layers()
            .chain(std::iter::once(&self.cost_volume))
            .chain(self.matching_layers())
            .chain(std::iter::once(&self.upsampler))
            .chain(&self.aggregator)
    }

    /// Every tensor of the network's weights file with its shape, in the order the layers run.
    pub fn tensors(&self) -> Vec<(String, Vec<usize>)> {
        self.layers().flat_map(Layer::tensors).collect()
    }

    /// Number of weights and biases.
    pub fn param_count(&self) -> usize {
        self.tensors().iter().map(|(_, s)| s.iter().product::<usize>()).sum()
    }

    /// The steps of one left-disparity inference (both feature towers, one matching tower) at
    /// input size `height` × `width`, after padding, with the first 3D conv over the materialized
    /// volume (the paper's architecture). A residual block counts as its two convolutions.
    pub fn layer_costs(&self, height: usize, width: usize) -> Vec<LayerCost> {
        let stages = self.stages();
        let (hp, wp) = padded_size(stages, height, width);
        let (hp, wp) = (hp as u64, wp as u64);
        let mut out =
            vec![LayerCost { name: "input".into(), macs: 0, output_values: 2 * 3 * hp * wp, kept: true }];
        // Skip sources stay alive until the decoder reads them.
        let kept = |name: &str| self.up.iter().filter_map(|l| l.skip.as_ref()).any(|s| s.from == name);
        // The tower runs on both images; its output is kept for the volume of each view.
        let images = 2u64;
        let (mut rows, mut cols) = (hp, wp);
        let last_feature = self.feature_layers().count() - 1;
        for (i, layer) in self.feature_layers().enumerate() {
            let s = layer.stride as u64;
            (rows, cols) = (rows / s, cols / s);
            let k = layer.kernel as u64;
            let per_conv = images * (layer.channels_in * layer.channels_out) as u64 * k * k * rows * cols;
            let values = images * layer.channels_out as u64 * rows * cols;
            let names = layer.conv_names();
            let n = names.len();
            for (j, name) in names.into_iter().enumerate() {
                out.push(LayerCost {
                    name,
                    macs: per_conv,
                    output_values: values,
                    kept: i == last_feature && j + 1 == n,
                });
            }
        }
        let mut grid = (volume_planes(stages, self.max_disp.px()) as u64, rows, cols);
        let voxels = |g: (u64, u64, u64)| g.0 * g.1 * g.2;
        let cv = &self.cost_volume;
        let corr_macs = match cv.kind {
            LayerKind::CostVolume(CostVolumeKind::Correlation) => cv.channels_in as u64 * voxels(grid),
            _ => 0,
        };
        out.push(LayerCost {
            name: cv.name.clone(),
            macs: corr_macs,
            output_values: cv.channels_out as u64 * voxels(grid),
            kept: false,
        });
        for layer in self.matching_layers().chain(std::iter::once(&self.upsampler)) {
            let taps = (layer.channels_in * layer.channels_out) as u64 * (layer.kernel as u64).pow(3);
            let macs = match layer.kind {
                LayerKind::ConvTranspose3d => {
                    // A transposed conv does in · out · k³ MACs per input voxel.
                    let macs = taps * voxels(grid);
                    grid = (grid.0 * 2, grid.1 * 2, grid.2 * 2);
                    macs
                }
                _ => {
                    let s = layer.stride as u64;
                    grid = (grid.0 / s, grid.1 / s, grid.2 / s);
                    taps * voxels(grid)
                }
            };
            let output_values = layer.channels_out as u64 * voxels(grid);
            out.push(LayerCost { name: layer.name.clone(), macs, output_values, kept: kept(&layer.name) });
        }
        // The cost's D planes become the aggregator's channels at full resolution.
        let pixels = hp * wp;
        for layer in &self.aggregator {
            let (macs, output_values) = match layer.kind {
                // The softmax holds all D planes.
                LayerKind::SoftArgmax => {
                    (layer.channels_in as u64 * pixels, layer.channels_in as u64 * pixels)
                }
                _ => {
                    let k = layer.kernel as u64;
                    (
                        (layer.channels_in * layer.channels_out) as u64 * k * k * pixels,
                        layer.channels_out as u64 * pixels,
                    )
                }
            };
            out.push(LayerCost { name: layer.name.clone(), macs, output_values, kept: false });
        }
        out
    }

    /// Multiply-accumulates of one left-disparity inference at `height` × `width` (see
    /// [`LayerTable::layer_costs`]; the paper's architecture, first 3D conv not fused).
    pub fn macs(&self, height: usize, width: usize) -> u64 {
        self.layer_costs(height, width).iter().map(|l| l.macs).sum()
    }

    /// Multiply-accumulates of the first 3D conv when computed fused, without building the volume
    /// (concat volumes only; `None` for correlation volumes, which are not fused).
    pub fn first_layer_fused_macs(&self, height: usize, width: usize) -> Option<u64> {
        if self.cost_volume.kind != LayerKind::CostVolume(CostVolumeKind::Concat) {
            return None;
        }
        let (hp, wp) = padded_size(self.stages(), height, width);
        let (h, w) = ((hp / 2) as u64, (wp / 2) as u64);
        let o = self.first_conv3d().channels_out as u64;
        let f = self.cost_volume.channels_in as u64;
        // 3 × (own conv 3×3 + slid conv 3×3 on w+1 columns + edge conv 3×1).
        Some(3 * o * f * h * (9 * w + 9 * (w + 1) + 3 * w))
    }

    /// Multiply-accumulates of one left-disparity inference with the first 3D conv fused where
    /// `fused` is set and the volume is a concatenation.
    pub fn macs_as_run(&self, height: usize, width: usize, fused: bool) -> u64 {
        let costs = self.layer_costs(height, width);
        let total: u64 = costs.iter().map(|l| l.macs).sum();
        match (fused, self.first_layer_fused_macs(height, width)) {
            (true, Some(fused)) => {
                let first = &self.first_conv3d().name;
                let first = costs.iter().find(|l| &l.name == first).map_or(0, |l| l.macs);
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
        let mut kept = 0u64;
        let mut peak = 0u64;
        let mut prev = 0u64;
        for l in &self.layer_costs(height, width) {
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
    use super::*;

    fn d(px: usize) -> MaxDisparity {
        MaxDisparity::new(px, "test").unwrap()
    }

    /// Counts of weights and biases of the appendix layers (Table 3 rounds them).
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
            assert_eq!(preset.layers(d(96)).param_count(), want, "{preset}");
        }
    }

    #[test]
    fn macs_by_hand_for_no_bottleneck() {
        // 64×64 input, D = 4: h = w = 32, P = 2 planes.
        let t = Preset::NoBottleneck.layers(d(4));
        let (h, w, p) = (32u64, 32u64, 2u64);
        let features = 2 * (32 * 3 * 25 + 17 * 32 * 32 * 9) * h * w;
        let matching = (64 * 32 + 32 * 32) * 27 * p * h * w;
        let upsampler = 32 * 27 * p * h * w;
        let soft = 4 * 64 * 64;
        assert_eq!(t.macs(64, 64), features + matching + upsampler + soft);
        // With more planes, fusing removes almost all of the first layer's cost.
        let t = Preset::NoBottleneck.layers(d(32));
        let first = 64 * 32 * 27 * 16 * h * w;
        assert!(t.macs_as_run(64, 64, true) < t.macs(64, 64) - first * 9 / 10);
        assert_eq!(t.macs_as_run(64, 64, false), t.macs(64, 64));
    }

    #[test]
    fn activation_estimates_grow_with_size() {
        let t = Preset::Tiny.layers(d(64));
        let small = t.activation_bytes(128, 256);
        let large = t.activation_bytes(256, 512);
        assert!(large > 3 * small && large < 5 * small);
        assert!(t.peak_inference_bytes(256, 512) < large);
        // The volume alone: 64 channels × 32 planes × 128 × 256 × 4 bytes.
        assert!(large > 64 * 32 * 128 * 256 * 4);
    }

    #[test]
    fn the_small_table_reads_like_table_10() {
        let t = Preset::Small.layers(d(96));
        let names: Vec<&str> = t.layers().map(|l| l.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "features.conv1",
                "features.convs.0",
                "features.convs.1",
                "features.convs.2",
                "features.convs.3",
                "cost_volume",
                "matching.down.0.conv_a",
                "matching.down.0.conv_b",
                "matching.down.0.conv_c",
                "matching.down.1.conv_a",
                "matching.down.1.conv_b",
                "matching.down.1.conv_c",
                "matching.mid.conv_a",
                "matching.mid.conv_b",
                "matching.up.1.deconv",
                "matching.up.0.deconv",
                "upsampler.deconv",
                "aggregator.soft_argmax",
            ]
        );
        assert_eq!(t.first_conv3d().channels_in, 64);
        assert_eq!(t.up[1].skip.as_ref().map(|s| s.from.as_str()), Some("matching.down.1.conv_b"));
        assert_eq!(t.down[1].conv_c.weight_shape(), Some(vec![128, 64, 3, 3, 3]));
        assert_eq!(t.up[1].weight_shape(), Some(vec![128, 64, 3, 3, 3]));
    }

    #[test]
    fn residual_blocks_name_two_convs_and_variants_change_the_first_conv() {
        let t = Preset::Baseline.layers(d(96));
        let names: Vec<String> = t.features.blocks[7].tensors().into_iter().map(|(n, _)| n).collect();
        assert_eq!(
            names,
            [
                "features.blocks.7.conv_a.weight",
                "features.blocks.7.conv_a.bias",
                "features.blocks.7.conv_b.weight",
                "features.blocks.7.conv_b.bias"
            ]
        );
        let mut arch = Preset::Baseline.architecture();
        arch.cost_volume = CostVolumeKind::Correlation;
        assert_eq!(arch.layers(d(96)).unwrap().first_conv3d().channels_in, 1);
        arch.widths.clear();
        assert!(matches!(arch.layers(d(96)), Err(CoreError::InvalidWidths { .. })));
    }
}
