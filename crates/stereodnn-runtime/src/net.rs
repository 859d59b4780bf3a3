//! The networks, assembled from a safetensors weights file (docs/WEIGHTS.md).

use std::collections::{HashMap, HashSet};
use std::path::Path;

use safetensors::{Dtype, SafeTensors};

use stereodnn_kernels::conv::{Conv, ConvSpec, Deconv3d, Upsampler};
use stereodnn_kernels::first_layer::FusedConcatConv;
use stereodnn_kernels::Isa;

use crate::error::RuntimeError;

pub use stereodnn_core::{Preset, Readout};

/// Feature channels of every preset.
pub const FEATURES: usize = 32;

/// Multiply-accumulates of one left-disparity inference of the unfused network (both feature
/// towers, the `P`-plane volume, the upsampler as a dense transposed convolution, the aggregator),
/// at the padded size; the same count as `stereodnn_model`'s `StereoNetConfig::macs`.
pub fn macs(preset: Preset, max_disp: usize, height: usize, width: usize) -> u64 {
    let (hp, wp) = preset.padded_size(height, width);
    let (h, w) = ((hp / 2) as u64, (wp / 2) as u64);
    let f = FEATURES as u64;
    let mut total = 2 * f * 3 * 25 * h * w;
    let conv = 2 * f * f * 9 * h * w;
    total += if preset.residual_tower() { 17 * conv } else { 4 * conv };
    let p = preset.volume_planes(max_disp) as u64;
    let cin = if preset.correlation() { 1 } else { 2 * f };
    if preset.correlation() {
        total += f * p * h * w;
    }
    let widths: Vec<u64> = preset.widths().iter().map(|&x| x as u64).collect();
    let s_count = preset.stages();
    let level = |s: usize| (p >> s) * (h >> s) * (w >> s);
    for s in 0..s_count {
        let a_in = if s == 0 { cin } else { widths[s] };
        total += (a_in + widths[s]) * widths[s] * 27 * level(s);
        total += widths[s] * widths[s + 1] * 27 * level(s + 1);
    }
    let ws = widths[s_count];
    let mid_in = if s_count == 0 { cin } else { ws };
    total += (mid_in + ws) * ws * 27 * level(s_count);
    for s in 0..s_count {
        total += widths[s + 1] * widths[s] * 27 * level(s + 1);
    }
    total += widths[0] * 27 * level(0);
    let d = max_disp as u64;
    let (hp, wp) = (hp as u64, wp as u64);
    total += if preset.ml_argmax() { 4 * d * d * 9 * hp * wp + d * 9 * hp * wp } else { d * hp * wp };
    total
}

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
    pub(crate) max_disp: usize,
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

    /// `(weight, bias)` of layer `name` with weight shape `shape` and bias length `bias`.
    fn layer(
        &mut self,
        name: &str,
        shape: &[usize],
        bias: usize,
    ) -> Result<(Vec<f32>, Vec<f32>), RuntimeError> {
        Ok((self.get(&format!("{name}.weight"), shape)?, self.get(&format!("{name}.bias"), &[bias])?))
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

/// Reads named tensors, checking dtype, shape and finiteness, and remembers which were used.
struct TensorReader<'a> {
    st: SafeTensors<'a>,
    used: HashSet<String>,
}

impl WeightSource for TensorReader<'_> {
    fn get(&mut self, name: &str, shape: &[usize]) -> Result<Vec<f32>, RuntimeError> {
        let t = self.st.tensor(name).map_err(|_| RuntimeError::MissingTensor(name.to_string()))?;
        if t.dtype() != Dtype::F32 {
            return Err(RuntimeError::TensorDtype {
                name: name.to_string(),
                dtype: format!("{:?}", t.dtype()),
            });
        }
        if t.shape() != shape {
            return Err(RuntimeError::TensorShape {
                name: name.to_string(),
                expected: shape.to_vec(),
                got: t.shape().to_vec(),
            });
        }
        let v: Vec<f32> =
            t.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
        if let Some(index) = v.iter().position(|x| !x.is_finite()) {
            return Err(RuntimeError::NonFinite { name: name.to_string(), index });
        }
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
        let format_err = |e: safetensors::SafeTensorError| RuntimeError::Format {
            path: "<memory>".into(),
            reason: e.to_string(),
        };
        let (_, meta) = SafeTensors::read_metadata(bytes).map_err(format_err)?;
        let empty = HashMap::new();
        let meta = meta.metadata().as_ref().unwrap_or(&empty);
        let key = |k: &str| {
            meta.get(k).ok_or_else(|| RuntimeError::Metadata { key: k.to_string(), reason: "missing".into() })
        };
        let version = key("stereodnn.format_version")?;
        if version != "1" {
            return Err(RuntimeError::Metadata {
                key: "stereodnn.format_version".into(),
                reason: format!("version {version:?} not supported (expected \"1\")"),
            });
        }
        let input = key("stereodnn.input")?;
        if input != "rgb01" {
            return Err(RuntimeError::Metadata {
                key: "stereodnn.input".into(),
                reason: format!("{input:?} not supported (expected \"rgb01\")"),
            });
        }
        let preset: Preset = key("stereodnn.preset")?.parse().map_err(RuntimeError::UnknownPreset)?;
        if let Some(kind) = meta.get("stereodnn.cost_volume") {
            return Err(RuntimeError::Metadata {
                key: "stereodnn.cost_volume".into(),
                reason: format!(
                    "{kind:?}: a training variant of {preset} (a curriculum stage, docs/WEIGHTS.md), not one of \
                     the paper's networks, which are all this runtime builds; run it with `--engine burn`"
                ),
            });
        }
        if let Some(p) = expected {
            if p != preset {
                return Err(RuntimeError::WrongVariant {
                    expected: p.to_string(),
                    found: preset.to_string(),
                });
            }
        }
        let md = key("stereodnn.max_disp")?;
        let max_disp: usize = md.parse().map_err(|_| RuntimeError::Metadata {
            key: "stereodnn.max_disp".into(),
            reason: format!("{md:?} is not an integer"),
        })?;
        if max_disp < 2 || !max_disp.is_multiple_of(2) {
            return Err(RuntimeError::Metadata {
                key: "stereodnn.max_disp".into(),
                reason: format!("{max_disp} must be even and ≥ 2"),
            });
        }
        let st = SafeTensors::deserialize(bytes).map_err(format_err)?;
        let mut r = TensorReader { st, used: HashSet::new() };
        let net = Self::build(&mut r, preset, max_disp, isa)?;
        let mut extra: Vec<String> =
            r.st.names().into_iter().filter(|n| !r.used.contains(*n)).map(|n| n.to_string()).collect();
        extra.sort();
        if let Some(name) = extra.first() {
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
        if max_disp < 2 || !max_disp.is_multiple_of(2) {
            return Err(RuntimeError::BadSize(format!("max disparity {max_disp} must be even and ≥ 2")));
        }
        Self::build(&mut FnSource(weights), preset, max_disp, isa)
    }

    /// A network of zeros (for memory estimates).
    pub(crate) fn zeros(preset: Preset, max_disp: usize, isa: Isa) -> Result<Network, RuntimeError> {
        Self::from_fn(preset, max_disp, isa, |_, shape| vec![0.0; shape.iter().product()])
    }

    fn build(
        r: &mut dyn WeightSource,
        preset: Preset,
        max_disp: usize,
        isa: Isa,
    ) -> Result<Network, RuntimeError> {
        let f = FEATURES;
        let conv2d =
            |r: &mut dyn WeightSource, name: &str, ci: usize, co: usize| -> Result<Conv, RuntimeError> {
                let (w, b) = r.layer(name, &[co, ci, 3, 3], co)?;
                Ok(Conv::new(
                    isa,
                    ConvSpec {
                        name,
                        weight: &w,
                        bias: &b,
                        co,
                        ci,
                        kernel: [1, 3, 3],
                        stride_d: 1,
                        stride_hw: 1,
                        pad_d: 0,
                        pad_hw: 1,
                    },
                ))
            };
        let conv3d = |r: &mut dyn WeightSource,
                      name: &str,
                      ci: usize,
                      co: usize,
                      s: usize|
         -> Result<Conv, RuntimeError> {
            let (w, b) = r.layer(name, &[co, ci, 3, 3, 3], co)?;
            Ok(Conv::new(
                isa,
                ConvSpec {
                    name,
                    weight: &w,
                    bias: &b,
                    co,
                    ci,
                    kernel: [3, 3, 3],
                    stride_d: s,
                    stride_hw: s,
                    pad_d: 1,
                    pad_hw: 1,
                },
            ))
        };
        let (w1, b1) = r.layer("features.conv1", &[f, 3, 5, 5], f)?;
        let conv1 = Conv::new(
            isa,
            ConvSpec {
                name: "features.conv1",
                weight: &w1,
                bias: &b1,
                co: f,
                ci: 3,
                kernel: [1, 5, 5],
                stride_d: 1,
                stride_hw: 2,
                pad_d: 0,
                pad_hw: 2,
            },
        );
        let tower = if preset.residual_tower() {
            let mut blocks = Vec::with_capacity(8);
            for i in 0..8 {
                let a = conv2d(r, &format!("features.blocks.{i}.conv_a"), f, f)?;
                let b = conv2d(r, &format!("features.blocks.{i}.conv_b"), f, f)?;
                blocks.push((a, b));
            }
            Tower::Residual { blocks, conv_out: conv2d(r, "features.conv_out", f, f)? }
        } else {
            Tower::Plain(
                (0..4).map(|i| conv2d(r, &format!("features.convs.{i}"), f, f)).collect::<Result<_, _>>()?,
            )
        };
        let widths = preset.widths();
        let s_count = preset.stages();
        let cin = if preset.correlation() { 1 } else { 2 * f };
        let first_name =
            if s_count == 0 { "matching.mid.conv_a".to_string() } else { "matching.down.0.conv_a".into() };
        let first = {
            let co = widths[0];
            let (w, b) = r.layer(&first_name, &[co, cin, 3, 3, 3], co)?;
            if preset.correlation() {
                First::Correlation(Conv::new(
                    isa,
                    ConvSpec {
                        name: &first_name,
                        weight: &w,
                        bias: &b,
                        co,
                        ci: 1,
                        kernel: [3, 3, 3],
                        stride_d: 1,
                        stride_hw: 1,
                        pad_d: 1,
                        pad_hw: 1,
                    },
                ))
            } else {
                let mirrored = mirror_kernels_x(&w, 3);
                First::Concat {
                    conv: FusedConcatConv::new(isa, &first_name, f, co, &w, &b),
                    mirrored: FusedConcatConv::new(
                        isa,
                        &format!("{first_name} (mirrored)"),
                        f,
                        co,
                        &mirrored,
                        &b,
                    ),
                }
            }
        };
        let mut down = Vec::with_capacity(s_count);
        for s in 0..s_count {
            let ws = widths[s];
            let conv_a =
                if s == 0 { None } else { Some(conv3d(r, &format!("matching.down.{s}.conv_a"), ws, ws, 1)?) };
            let conv_b = conv3d(r, &format!("matching.down.{s}.conv_b"), ws, ws, 1)?;
            let conv_c = conv3d(r, &format!("matching.down.{s}.conv_c"), ws, widths[s + 1], 2)?;
            down.push(Stage { conv_a, conv_b, conv_c });
        }
        let wl = widths[s_count];
        let mid_a = if s_count == 0 { None } else { Some(conv3d(r, "matching.mid.conv_a", wl, wl, 1)?) };
        let mid_b = conv3d(r, "matching.mid.conv_b", wl, wl, 1)?;
        let mut up = Vec::with_capacity(s_count);
        for s in 0..s_count {
            let name = format!("matching.up.{s}.deconv");
            let (w, b) = r.layer(&name, &[widths[s + 1], widths[s], 3, 3, 3], widths[s])?;
            up.push(Deconv3d::new(isa, &name, (widths[s + 1], widths[s]), &w, &b));
        }
        let (wu, bu) = r.layer("upsampler.deconv", &[widths[0], 1, 3, 3, 3], 1)?;
        let upsampler = Upsampler::new(isa, "upsampler.deconv", widths[0], &wu, &bu);
        let mut aggregator = Vec::new();
        if preset.ml_argmax() {
            for i in 0..5 {
                let co = if i < 4 { max_disp } else { 1 };
                aggregator.push(conv2d(r, &format!("aggregator.convs.{i}"), max_disp, co)?);
            }
        }
        Ok(Network {
            preset,
            max_disp,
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
        self.max_disp
    }

    /// The same network run at another maximum disparity. Only soft-argmax presets allow it (their
    /// weights do not depend on D); the ML-argmax's 2D convs have D channels.
    pub fn with_max_disp(mut self, max_disp: usize) -> Result<Network, RuntimeError> {
        if max_disp < 2 || !max_disp.is_multiple_of(2) {
            return Err(RuntimeError::BadSize(format!("max disparity {max_disp} must be even and ≥ 2")));
        }
        if self.preset.ml_argmax() && max_disp != self.max_disp {
            return Err(RuntimeError::BadSize(format!(
                "the ml-argmax weights are for max disparity {} only (asked for {max_disp})",
                self.max_disp
            )));
        }
        self.max_disp = max_disp;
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

    /// Multiply-accumulates of the unfused network for an input size (see [`macs`]).
    pub fn macs(&self, height: usize, width: usize) -> u64 {
        macs(self.preset, self.max_disp, height, width)
    }
}
