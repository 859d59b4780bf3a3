//! The networks, assembled from a safetensors weights file (docs/WEIGHTS.md).

use std::collections::HashSet;
use std::path::Path;

use stereodnn_core::weights_format::WeightsFile;

use stereodnn_kernels::conv::{Conv, ConvSpec, Deconv3d, Upsampler};
use stereodnn_kernels::first_layer::FusedConcatConv;
use stereodnn_kernels::Isa;

use crate::error::RuntimeError;

use stereodnn_core::network::{CostVolumeKind, Layer, LayerKind};
pub use stereodnn_core::{LayerTable, MaxDisparity, Preset, Readout, FEATURES};

/// The feature tower after `conv1`.
#[derive(Clone, Debug)]
pub(crate) enum Tower {
    /// `(conv_a, conv_b)` per block, then `conv_out`.
    Residual { blocks: Vec<(Conv, Conv)>, conv_out: Conv },
    /// Plain 3×3 convolutions with ELU.
    Plain(Vec<Conv>),
}

/// The first 3D convolution (over the cost volume).
#[derive(Clone, Debug)]
pub(crate) enum First {
    /// Concat volume, computed fused; `mirrored` holds the same layer with its kernel reversed in
    /// x, for the right view (see `engine`'s right-view path).
    Concat { conv: FusedConcatConv, mirrored: FusedConcatConv },
    /// Correlation volume (built, one channel) then this conv.
    Correlation(Conv),
}

/// One encoder stage `s`: conv_a (None for s = 0, done by [`First`]), conv_b, conv_c.
#[derive(Clone, Debug)]
pub(crate) struct Stage {
    pub conv_a: Option<Conv>,
    pub conv_b: Conv,
    pub conv_c: Conv,
}

/// A loaded network, ready to run (see [`crate::Engine`]).
#[derive(Clone, Debug)]
pub struct Network {
    pub(crate) preset: Preset,
    /// The layers this network was packed from, at its maximum disparity.
    pub(crate) table: LayerTable,
    /// How the soft-argmax presets read disparity out of the cost (ignored by ML-argmax).
    pub(crate) readout: Readout,
    pub(crate) isa: Isa,
    pub(crate) conv1: Conv,
    pub(crate) tower: Tower,
    pub(crate) first: First,
    pub(crate) down: Vec<Stage>,
    /// `matching.mid.conv_a` unless S = 0 (then [`First`] is it).
    pub(crate) mid_a: Option<Conv>,
    pub(crate) mid_b: Conv,
    /// `matching.up.{s}.deconv`, indexed by s.
    pub(crate) up: Vec<Deconv3d>,
    pub(crate) upsampler: Upsampler,
    /// ML-argmax convs (empty for soft argmax).
    pub(crate) aggregator: Vec<Conv>,
}

/// A convolution weight with every kernel reversed along its last (x) axis of `kx` taps. A stride-1
/// convolution with symmetric padding of an x-mirrored input equals the x-mirrored output of the
/// reversed kernel.
fn mirror_kernels_x(weight: &[f32], kx: usize) -> Vec<f32> {
    let mut out = weight.to_vec();
    for row in out.chunks_exact_mut(kx) {
        row.reverse();
    }
    out
}

/// Where `build` gets each tensor from.
trait WeightSource {
    fn get(&mut self, name: &str, shape: &[usize]) -> Result<Vec<f32>, RuntimeError>;

    /// `(weight, bias)` of convolution `name` of table row `layer`.
    fn layer(&mut self, name: &str, layer: &Layer) -> Result<(Vec<f32>, Vec<f32>), RuntimeError> {
        let shape = layer.weight_shape().unwrap_or_default();
        Ok((
            self.get(&format!("{name}.weight"), &shape)?,
            self.get(&format!("{name}.bias"), &[layer.channels_out])?,
        ))
    }
}

/// Weights from a function of (name, shape).
struct FnSource<F>(F);

impl<F: FnMut(&str, &[usize]) -> Vec<f32>> WeightSource for FnSource<F> {
    fn get(&mut self, name: &str, shape: &[usize]) -> Result<Vec<f32>, RuntimeError> {
        let v = (self.0)(name, shape);
        let n: usize = shape.iter().product();
        if v.len() != n {
            return Err(RuntimeError::TensorShape {
                name: name.to_string(),
                expected: shape.to_vec(),
                got: vec![v.len()],
            });
        }
        if let Some(index) = v.iter().position(|x| !x.is_finite()) {
            return Err(RuntimeError::NonFinite { name: name.to_string(), index });
        }
        Ok(v)
    }
}

/// Reads named tensors through the weights format's checks and remembers which were used.
struct TensorReader<'a> {
    file: WeightsFile<'a>,
    used: HashSet<String>,
}

impl WeightSource for TensorReader<'_> {
    fn get(&mut self, name: &str, shape: &[usize]) -> Result<Vec<f32>, RuntimeError> {
        let v = self.file.tensor(name, shape)?;
        self.used.insert(name.to_string());
        Ok(v)
    }
}

impl Network {
    /// Load a weights file. With `expected = Some(p)` the file must hold preset `p`.
    pub fn load(path: &Path, expected: Option<Preset>) -> Result<Network, RuntimeError> {
        let bytes = std::fs::read(path)
            .map_err(|source| RuntimeError::Io { path: path.display().to_string(), source })?;
        Self::from_bytes(&bytes, expected).map_err(|e| match e {
            RuntimeError::Format { reason, .. } => {
                RuntimeError::Format { path: path.display().to_string(), reason }
            }
            other => other,
        })
    }

    /// Load from the bytes of a weights file.
    pub fn from_bytes(bytes: &[u8], expected: Option<Preset>) -> Result<Network, RuntimeError> {
        Self::from_bytes_with_isa(bytes, expected, Isa::detect())
    }

    /// Load with a given instruction set (tests and comparisons; `isa` must run on this CPU).
    pub fn from_bytes_with_isa(
        bytes: &[u8],
        expected: Option<Preset>,
        isa: Isa,
    ) -> Result<Network, RuntimeError> {
        let file = WeightsFile::parse(bytes)?;
        let header = file.header();
        header.require_paper_network("this runtime")?;
        let (preset, max_disp) = (header.preset, header.max_disp);
        if let Some(p) = expected {
            if p != preset {
                return Err(RuntimeError::WrongVariant {
                    expected: p.to_string(),
                    found: preset.to_string(),
                });
            }
        }
        let mut r = TensorReader { file, used: HashSet::new() };
        let net = Self::build(&mut r, preset, max_disp, isa)?;
        if let Some(name) = r.file.unexpected(|n| r.used.contains(n)) {
            return Err(RuntimeError::Format {
                path: "<memory>".into(),
                reason: format!("unexpected tensor {name} for preset {preset}"),
            });
        }
        Ok(net)
    }

    /// Build a network from a function giving each tensor (by name and PyTorch-layout shape, as in
    /// docs/WEIGHTS.md): for benches and tests with random weights.
    pub fn from_fn(
        preset: Preset,
        max_disp: usize,
        isa: Isa,
        weights: impl FnMut(&str, &[usize]) -> Vec<f32>,
    ) -> Result<Network, RuntimeError> {
        let max_disp = MaxDisparity::new(max_disp, "requested")?;
        Self::build(&mut FnSource(weights), preset, max_disp, isa)
    }

    /// A network of zeros (for memory estimates).
    pub(crate) fn zeros(preset: Preset, max_disp: usize, isa: Isa) -> Result<Network, RuntimeError> {
        Self::from_fn(preset, max_disp, isa, |_, shape| vec![0.0; shape.iter().product()])
    }

    fn build(
        r: &mut dyn WeightSource,
        preset: Preset,
        max_disp: MaxDisparity,
        isa: Isa,
    ) -> Result<Network, RuntimeError> {
        let table = preset.layers(max_disp);
        // One packed convolution of a table row (2D convs run as 3D ones with a depth-1 kernel).
        let conv = |r: &mut dyn WeightSource, name: &str, layer: &Layer| -> Result<Conv, RuntimeError> {
            let (w, b) = r.layer(name, layer)?;
            let (co, ci, k, s, p) =
                (layer.channels_out, layer.channels_in, layer.kernel, layer.stride, layer.padding);
            // A 3D conv strides and pads every axis alike; a 2D one has a depth-1 kernel and none.
            let (kernel, stride_d, pad_d) = match layer.kind {
                LayerKind::Conv3d => ([k, k, k], s, p),
                _ => ([1, k, k], 1, 0),
            };
            let spec = ConvSpec {
                name,
                weight: &w,
                bias: &b,
                co,
                ci,
                kernel,
                stride_d,
                stride_hw: s,
                pad_d,
                pad_hw: p,
            };
            Ok(Conv::new(isa, spec))
        };
        let of = |r: &mut dyn WeightSource, layer: &Layer| conv(r, &layer.name, layer);
        let t = &table.features;
        let conv1 = of(r, &t.conv1)?;
        let tower = if t.blocks.is_empty() {
            Tower::Plain(t.convs.iter().map(|c| of(r, c)).collect::<Result<_, _>>()?)
        } else {
            let mut blocks = Vec::with_capacity(t.blocks.len());
            for block in &t.blocks {
                let [a, b] =
                    block.conv_names().try_into().map_err(|_| RuntimeError::BadSize(block.name.clone()))?;
                blocks.push((conv(r, &a, block)?, conv(r, &b, block)?));
            }
            let conv_out = t.conv_out.as_ref().ok_or_else(|| RuntimeError::BadSize("conv_out".into()))?;
            Tower::Residual { blocks, conv_out: of(r, conv_out)? }
        };
        let first = {
            let layer = table.first_conv3d();
            if table.cost_volume.kind == LayerKind::CostVolume(CostVolumeKind::Correlation) {
                First::Correlation(of(r, layer)?)
            } else {
                let (w, b) = r.layer(&layer.name, layer)?;
                let (f, co, name) = (table.cost_volume.channels_in, layer.channels_out, &layer.name);
                let mirrored = mirror_kernels_x(&w, layer.kernel);
                First::Concat {
                    conv: FusedConcatConv::new(isa, name, f, co, &w, &b),
                    mirrored: FusedConcatConv::new(isa, &format!("{name} (mirrored)"), f, co, &mirrored, &b),
                }
            }
        };
        let mut down = Vec::with_capacity(table.stages());
        for (s, stage) in table.down.iter().enumerate() {
            let conv_a = if s == 0 { None } else { Some(of(r, &stage.conv_a)?) };
            down.push(Stage { conv_a, conv_b: of(r, &stage.conv_b)?, conv_c: of(r, &stage.conv_c)? });
        }
        let mid_a = if down.is_empty() { None } else { Some(of(r, &table.mid[0])?) };
        let mid_b = of(r, &table.mid[1])?;
        let mut up = Vec::with_capacity(table.stages());
        for layer in &table.up {
            let (w, b) = r.layer(&layer.name, layer)?;
            up.push(Deconv3d::new(isa, &layer.name, (layer.channels_in, layer.channels_out), &w, &b));
        }
        let u = &table.upsampler;
        let (wu, bu) = r.layer(&u.name, u)?;
        let upsampler = Upsampler::new(isa, &u.name, u.channels_in, &wu, &bu);
        let aggregator = table
            .aggregator
            .iter()
            .filter(|l| l.kind == LayerKind::Conv2d)
            .map(|l| of(r, l))
            .collect::<Result<_, _>>()?;
        Ok(Network {
            preset,
            table,
            readout: Readout::Full,
            isa,
            conv1,
            tower,
            first,
            down,
            mid_a,
            mid_b,
            up,
            upsampler,
            aggregator,
        })
    }

    /// The preset.
    pub fn preset(&self) -> Preset {
        self.preset
    }

    /// The maximum disparity D (px).
    pub fn max_disp(&self) -> usize {
        self.table.max_disp.px()
    }

    /// The layer table the network was packed from.
    pub fn layers(&self) -> &LayerTable {
        &self.table
    }

    /// The same network run at another maximum disparity. Only soft-argmax presets allow it (their
    /// weights do not depend on D); the ML-argmax's 2D convs have D channels.
    pub fn with_max_disp(mut self, max_disp: usize) -> Result<Network, RuntimeError> {
        let checked = MaxDisparity::new(max_disp, "requested")?;
        if !self.aggregator.is_empty() && max_disp != self.max_disp() {
            return Err(RuntimeError::BadSize(format!(
                "the ml-argmax weights are for max disparity {} only (asked for {max_disp})",
                self.max_disp()
            )));
        }
        self.table = self.preset.layers(checked);
        Ok(self)
    }

    /// How disparity is read out of the cost: [`Readout::Full`] (the paper's, as trained) unless
    /// [`Network::with_readout`] changed it. ML-argmax networks regress disparity and ignore it.
    pub fn readout(&self) -> Readout {
        self.readout
    }

    /// The same network with another soft-argmax readout.
    pub fn with_readout(mut self, readout: Readout) -> Network {
        self.readout = readout;
        self
    }

    /// The instruction set the kernels were packed for.
    pub fn isa(&self) -> Isa {
        self.isa
    }

    /// Bytes of the packed weights.
    pub fn weight_bytes(&self) -> usize {
        let mut n = self.conv1.weight_bytes();
        match &self.tower {
            Tower::Residual { blocks, conv_out } => {
                n += blocks.iter().map(|(a, b)| a.weight_bytes() + b.weight_bytes()).sum::<usize>();
                n += conv_out.weight_bytes();
            }
            Tower::Plain(c) => n += c.iter().map(Conv::weight_bytes).sum::<usize>(),
        }
        n += match &self.first {
            First::Concat { conv, mirrored } => conv.weight_bytes() + mirrored.weight_bytes(),
            First::Correlation(c) => c.weight_bytes(),
        };
        for s in &self.down {
            n += s.conv_a.as_ref().map_or(0, Conv::weight_bytes)
                + s.conv_b.weight_bytes()
                + s.conv_c.weight_bytes();
        }
        n += self.mid_a.as_ref().map_or(0, Conv::weight_bytes) + self.mid_b.weight_bytes();
        n += self.up.iter().map(Deconv3d::weight_bytes).sum::<usize>();
        n += self.upsampler.weight_bytes();
        n + self.aggregator.iter().map(Conv::weight_bytes).sum::<usize>()
    }

    /// Multiply-accumulates of the unfused network for an input size
    /// ([`LayerTable::macs`]).
    pub fn macs(&self, height: usize, width: usize) -> u64 {
        self.table.macs(height, width)
    }
}
