//! Choosing a model (embedded default, named bundled model, or a weights file) and an engine
//! (the pure-Rust runtime or the Burn model), and running it on a pair.

use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use stereodnn_core::{DisparityMap, ImageRgb, Readout};
use stereodnn_refine::{Estimate, SegmentPlanes, WeightedMedian};

/// A trained model compiled into the binary.
pub struct EmbeddedModel {
    /// Name accepted by `--model`.
    pub name: &'static str,
    /// One line on what it is and how it was trained.
    pub summary: &'static str,
    /// The safetensors bytes.
    pub bytes: &'static [u8],
}

/// The trained models bundled in this build, default first. Each file under `models/` comes with
/// its config, training log and the command that reproduces it (see `models/README.md`).
pub const EMBEDDED: &[EmbeddedModel] = &[
    EmbeddedModel {
        name: "small-synth-v22",
        summary: "small preset, D = 64: random dots (correlation warm start), then near/far synthetic pairs with lidar+photo, three cosine decays, two fine-tunes on larger crops, eighteen on whole frames, the last fifteen with thin blades, the last seven at half the rate, averaged with the stage before (models/small-synth-v22)",
        bytes: include_bytes!("../../../models/small-synth-v22/weights.safetensors"),
    },
    EmbeddedModel {
        name: "tiny-synth-v6",
        summary: "tiny preset, D = 64: the same curriculum, about 3× faster than small (models/tiny-synth-v6)",
        bytes: include_bytes!("../../../models/tiny-synth-v6/weights.safetensors"),
    },
];

/// Where a model's weights come from.
pub enum ModelSource {
    /// Bundled in the binary.
    Embedded(&'static EmbeddedModel),
    /// A weights file on disk.
    File(PathBuf, Vec<u8>),
}

impl ModelSource {
    /// Resolves `--model`: none = the embedded default; a bundled name; otherwise a file path.
    pub fn resolve(spec: Option<&str>) -> Result<Self> {
        let names = || EMBEDDED.iter().map(|m| m.name).collect::<Vec<_>>().join(", ");
        match spec {
            None => match EMBEDDED.first() {
                Some(m) => Ok(Self::Embedded(m)),
                None => bail!("this build has no embedded default model; pass --model FILE.safetensors"),
            },
            Some(s) => {
                if let Some(m) = EMBEDDED.iter().find(|m| m.name == s) {
                    return Ok(Self::Embedded(m));
                }
                let path = Path::new(s);
                if !path.exists() {
                    bail!(
                        "--model {s}: neither a bundled model ({}) nor an existing weights file",
                        if EMBEDDED.is_empty() { "none in this build".to_string() } else { names() }
                    );
                }
                let bytes =
                    std::fs::read(path).with_context(|| format!("reading model {}", path.display()))?;
                Ok(Self::File(path.to_path_buf(), bytes))
            }
        }
    }

    /// Bytes of the safetensors file.
    pub fn bytes(&self) -> &[u8] {
        match self {
            Self::Embedded(m) => m.bytes,
            Self::File(_, b) => b,
        }
    }

    /// Name for messages and reports.
    pub fn label(&self) -> String {
        match self {
            Self::Embedded(m) => format!("{} (embedded: {})", m.name, m.summary),
            Self::File(p, _) => p.display().to_string(),
        }
    }

    /// A path for error messages of readers that want one.
    pub fn path_for_errors(&self) -> PathBuf {
        match self {
            Self::Embedded(m) => PathBuf::from(format!("<embedded:{}>", m.name)),
            Self::File(p, _) => p.clone(),
        }
    }
}

/// The runtime network of `source`, with errors naming the model (the runtime reads bytes and
/// calls them `<memory>`).
fn runtime_network(source: &ModelSource, label: &str) -> Result<stereodnn_runtime::Network> {
    stereodnn_runtime::Network::from_bytes(source.bytes(), None).map_err(|e| match e {
        stereodnn_runtime::RuntimeError::Format { reason, .. } if reason.starts_with("unexpected") => {
            anyhow::anyhow!("loading model {label}: {reason}")
        }
        stereodnn_runtime::RuntimeError::Format { reason, .. } => {
            anyhow::anyhow!("loading model {label}: not a valid safetensors file: {reason}")
        }
        other => anyhow::Error::new(other).context(format!("loading model {label}")),
    })
}

/// Which implementation runs the network.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum EngineKind {
    /// The pure-Rust runtime (fast; no training framework).
    Runtime,
    /// The Burn model (the one training uses), on the CPU.
    Burn,
}

/// How soft-argmax networks read disparity out of their cost, on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ReadoutKind {
    /// Soft argmax within --peak-radius-px of the most probable disparity: one surface per pixel at
    /// object edges (no disparities between foreground and background).
    Peak,
    /// Soft argmax over every disparity, as the paper does (and training, unless its config says otherwise).
    Full,
}

/// The readout options that `infer`, `demo`, `eval` and `export-onnx` share.
#[derive(clap::Args, Debug, Clone, Copy)]
pub struct ReadoutArgs {
    /// How a soft-argmax network turns its cost into disparity (ML-argmax networks regress it and
    /// ignore this).
    #[arg(long, value_enum, default_value_t = ReadoutKind::Peak)]
    pub readout: ReadoutKind,
    /// Half-width of the peak readout's window, in disparities (px at network resolution);
    /// default 6.
    #[arg(long)]
    pub peak_radius_px: Option<usize>,
}

impl ReadoutArgs {
    /// The readout these options ask for; a radius given with `--readout full` is refused rather
    /// than ignored.
    pub fn readout(&self) -> Result<Readout> {
        match (self.readout, self.peak_radius_px) {
            (ReadoutKind::Peak, r) => {
                Ok(Readout::Peak { radius_px: r.unwrap_or(Readout::DEFAULT_RADIUS_PX) })
            }
            (ReadoutKind::Full, None) => Ok(Readout::Full),
            (ReadoutKind::Full, Some(r)) => {
                bail!("--peak-radius-px {r} applies to --readout peak only (given with --readout full)")
            }
        }
    }
}

/// The post-filter of the network's disparity, on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum RefineKind {
    /// The weighted median of `median`, its votes pooled from two estimates: the network's, and
    /// a second from the mirrored pair (both images mirrored left-right and swapped; the network's
    /// right view of it mirrored back), each vote also weighted by the network's confidence there
    /// (the probability mass of the readout's window, to the 4th power). The network runs twice;
    /// D1-all about 0.3 points lower on the synthetic sets than `median`. Needs a network trained
    /// with a right view (all presets but single-tower).
    MirrorMedian,
    /// A weighted median over the window of --refine-radius-px, each neighbour weighted by its
    /// colour's likeness to the centre pixel's (--refine-sigma-color): depth edges move onto
    /// colour edges, and no value between two surfaces is made up.
    Median,
    /// The network's disparity as it comes (as the paper reports it, and the ONNX graph gives it).
    None,
}

/// The refinement options that `infer`, `demo` and `eval` share.
#[derive(clap::Args, Debug, Clone, Copy)]
pub struct RefineArgs {
    /// Post-filter of the network's disparity, guided by the left image.
    #[arg(long, value_enum, default_value_t = RefineKind::MirrorMedian)]
    pub refine: RefineKind,
    /// Half-width of the median's window in pixels at network resolution; default 5.
    #[arg(long)]
    pub refine_radius_px: Option<usize>,
    /// Colour difference (RGB distance in 8-bit levels) at which a neighbour's weight falls to
    /// e^(-1/2); default 15.
    #[arg(long)]
    pub refine_sigma_color: Option<f32>,
    /// Leave out the plane fits that follow the median: by default, each plain colour region of
    /// the left image (neighbours within 2 levels, at least 500 px) whose estimate lies mostly
    /// (half or more within 1 px) on one plane is set to that plane, since the network has no cue
    /// to match inside a surface without texture.
    #[arg(long)]
    pub no_planes: bool,
}

impl RefineArgs {
    /// The refinement these options ask for (`None`: none); settings given with `--refine none`
    /// are refused rather than ignored.
    pub fn refine(&self) -> Result<Option<Refinement>> {
        let mirrored_pair = match self.refine {
            RefineKind::MirrorMedian => true,
            RefineKind::Median => false,
            RefineKind::None => {
                if self.refine_radius_px.is_some() || self.refine_sigma_color.is_some() || self.no_planes {
                    bail!("--refine-radius-px, --refine-sigma-color and --no-planes apply to --refine median and mirror-median only (given with --refine none)")
                }
                return Ok(None);
            }
        };
        let filter = WeightedMedian::new(
            self.refine_radius_px.unwrap_or(WeightedMedian::DEFAULT_RADIUS_PX),
            self.refine_sigma_color.unwrap_or(WeightedMedian::DEFAULT_SIGMA_COLOR_LEVELS),
        )?;
        // The confidences decide between the two estimates; over the single map they were measured
        // to change little, so `median` stays the filter it was.
        let filter = if mirrored_pair {
            filter.with_confidence_exponent(WeightedMedian::DEFAULT_CONFIDENCE_EXPONENT)?
        } else {
            filter
        };
        let planes = (!self.no_planes).then_some(SegmentPlanes::DEFAULT);
        Ok(Some(Refinement { filter, mirrored_pair, planes }))
    }
}

/// What runs after the network: the weighted median, over the network's map alone or pooled with
/// the mirrored pair's estimate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Refinement {
    /// The filter.
    pub filter: WeightedMedian,
    /// Whether the mirrored pair's estimate votes too (a second network run).
    pub mirrored_pair: bool,
    /// The plane fits over plain segments that follow the filter, if any.
    pub planes: Option<SegmentPlanes>,
}

/// The runtime's estimate of the left disparity: the network's own (`mirrored` false) or the
/// mirrored pair's, with its confidence when `confident`.
pub fn runtime_estimate(
    engine: &mut stereodnn_runtime::Engine,
    left: &ImageRgb,
    right: &ImageRgb,
    mirrored: bool,
    confident: bool,
) -> Result<Estimate> {
    let view = stereodnn_core::View::Left;
    let plain = |disparity| Estimate { disparity, confidence: None };
    Ok(match (mirrored, confident) {
        (false, false) => plain(engine.infer_view(left, right, view)?),
        (false, true) => engine.infer_view_with_confidence(left, right, view)?,
        (true, false) => plain(engine.infer_mirrored(left, right)?),
        (true, true) => engine.infer_mirrored_with_confidence(left, right)?,
    })
}

impl Refinement {
    /// Whether the filter weighs votes by the network's confidence (so the estimates need it).
    pub fn uses_confidence(&self) -> bool {
        self.filter.confidence_exponent() > 0.0
    }

    /// The refined map of the network's `raw` left disparity; `mirrored` computes the mirrored
    /// pair's estimate, called only when this refinement pools it.
    pub fn apply(
        &self,
        raw: &Estimate,
        left: &ImageRgb,
        mirrored: impl FnOnce() -> Result<Estimate>,
    ) -> Result<DisparityMap> {
        let filtered = if self.mirrored_pair {
            let second = mirrored()?;
            self.filter.apply_votes(&[raw.vote(), second.vote()], left)?
        } else {
            self.filter.apply_votes(&[raw.vote()], left)?
        };
        match &self.planes {
            Some(planes) => Ok(planes.apply(&filtered, left)?),
            None => Ok(filtered),
        }
    }
}

impl std::fmt::Display for Refinement {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.filter)?;
        if self.mirrored_pair {
            write!(f, " pooled with the mirrored pair's estimate")?;
        }
        if let Some(planes) = &self.planes {
            write!(f, ", then {planes}")?;
        }
        Ok(())
    }
}

/// How a refinement reads in messages.
pub fn refine_label(refine: Option<Refinement>) -> String {
    refine.map_or_else(|| "none".to_string(), |m| m.to_string())
}

enum Inner {
    Runtime(Box<stereodnn_runtime::Engine>),
    Burn(Box<stereodnn_model::StereoNet>, burn::prelude::Device),
}

/// A loaded model ready to predict left disparities.
pub struct Predictor {
    inner: Inner,
    preset: stereodnn_core::Preset,
    max_disp: usize,
    trained_max_disp: usize,
    readout: Readout,
    refine: Option<Refinement>,
    label: String,
}

impl Predictor {
    /// Loads `source` for `engine`; `max_disp` overrides the file's maximum disparity (soft-argmax
    /// presets only: their weights do not depend on it); soft-argmax networks read disparity out by
    /// `readout`.
    pub fn load(
        source: &ModelSource,
        engine: EngineKind,
        max_disp: Option<usize>,
        readout: Readout,
    ) -> Result<Self> {
        let label = source.label();
        match engine {
            EngineKind::Runtime => {
                let net = runtime_network(source, &label)?;
                let trained = net.max_disp();
                let net = match max_disp {
                    Some(d) if d != trained => {
                        net.with_max_disp(d).with_context(|| format!("model {label} at --max-disp {d}"))?
                    }
                    _ => net,
                };
                Ok(Self {
                    preset: net.preset(),
                    max_disp: net.max_disp(),
                    trained_max_disp: trained,
                    readout,
                    refine: None,
                    inner: Inner::Runtime(Box::new(stereodnn_runtime::Engine::new(
                        net.with_readout(readout),
                    ))),
                    label,
                })
            }
            EngineKind::Burn => {
                // The Burn reader allocates each parameter at the shape the metadata implies
                // before comparing it with the file's tensor: an ml-argmax file claiming D = 100000
                // asks for 360 GB and aborts. The runtime's reader checks names, shapes, dtypes and
                // values without allocating beyond the file's own tensors: let it vet the file.
                runtime_network(source, &label)?;
                let device = stereodnn_model::device_from_name("cpu")?;
                let (net, meta) =
                    stereodnn_model::weights::from_bytes(source.bytes(), &device, &source.path_for_errors())
                        .with_context(|| format!("loading model {label}"))?;
                let trained = meta.max_disp;
                if let Some(d) = max_disp.filter(|d| *d != trained) {
                    bail!("model {label} was trained at max disparity {trained}; --max-disp {d} is not supported yet");
                }
                Ok(Self {
                    preset: net.config().preset,
                    max_disp: net.config().max_disp,
                    trained_max_disp: trained,
                    readout,
                    refine: None,
                    inner: Inner::Burn(Box::new(net), device),
                    label,
                })
            }
        }
    }

    /// The network.
    pub fn preset(&self) -> stereodnn_core::Preset {
        self.preset
    }

    /// Maximum disparity this predictor runs at.
    pub fn max_disp(&self) -> usize {
        self.max_disp
    }

    /// Maximum disparity the weights were trained at.
    pub fn trained_max_disp(&self) -> usize {
        self.trained_max_disp
    }

    /// Whether the network ends in a soft argmax: every preset but ML-argmax, which regresses
    /// disparity with D-channel convolutions.
    fn is_soft_argmax(&self) -> bool {
        !self.preset.ml_argmax()
    }

    /// Whether the maximum disparity can be changed (soft-argmax weights do not depend on it).
    pub fn max_disp_is_free(&self) -> bool {
        self.is_soft_argmax()
    }

    /// The readout this predictor uses, `None` for ML-argmax networks (which have none).
    pub fn readout(&self) -> Option<Readout> {
        self.is_soft_argmax().then_some(self.readout)
    }

    /// This predictor with `refine` applied to every prediction (`None`: the network's own).
    /// The mirrored pair needs a network trained with a right view.
    pub fn with_refine(mut self, refine: Option<Refinement>) -> Result<Self> {
        if refine.is_some_and(|r| r.mirrored_pair) && !self.preset.twin() {
            bail!(
                "model {} is a {} network, trained for the left view only: it gives no estimate from \
                 the mirrored pair (--refine mirror-median, the default); use --refine median",
                self.label,
                self.preset
            );
        }
        self.refine = refine;
        Ok(self)
    }

    /// Model name for messages.
    pub fn label(&self) -> &str {
        &self.label
    }

    /// Left disparity of a rectified pair (same size), in pixels.
    pub fn predict(&mut self, left: &ImageRgb, right: &ImageRgb) -> Result<DisparityMap> {
        let Some(refine) = self.refine else {
            return Ok(self.estimate(left, right, false, false)?.disparity);
        };
        let confident = refine.uses_confidence();
        let raw = self.estimate(left, right, false, confident)?;
        refine.apply(&raw, left, || self.estimate(left, right, true, confident))
    }

    /// The network's own left disparity before any refinement (`mirrored` false), or the second
    /// one from the mirrored pair (see [`RefineKind::MirrorMedian`]), with its confidence when
    /// `confident` (and the network has one).
    fn estimate(
        &mut self,
        left: &ImageRgb,
        right: &ImageRgb,
        mirrored: bool,
        confident: bool,
    ) -> Result<Estimate> {
        use stereodnn_core::View;
        let readout = self.readout;
        match &mut self.inner {
            Inner::Runtime(engine) => runtime_estimate(engine, left, right, mirrored, confident),
            Inner::Burn(net, device) if mirrored => {
                let (l, r) = (right.mirrored(), left.mirrored());
                Ok(burn_estimate(net, device, (&l, &r), View::Right, readout, confident)?.mirrored())
            }
            Inner::Burn(net, device) => {
                burn_estimate(net, device, (left, right), View::Left, readout, confident)
            }
        }
    }
}

/// The Burn network's own disparity of `view` of the pair `(left, right)`, with its confidence when
/// `confident` (and the network has one).
fn burn_estimate(
    net: &stereodnn_model::StereoNet,
    device: &burn::prelude::Device,
    (left, right): (&ImageRgb, &ImageRgb),
    view: stereodnn_core::View,
    readout: Readout,
    confident: bool,
) -> Result<Estimate> {
    let (l, r) = (burn_image(left, device), burn_image(right, device));
    let (out, confidence) = if confident {
        net.try_infer_view_with_confidence(l, r, view, readout)?
    } else {
        (net.try_infer_view_with(l, r, view, readout)?, None)
    };
    let confidence = confidence.map(burn_values).transpose()?;
    Ok(Estimate {
        disparity: DisparityMap::from_dense(left.width(), left.height(), burn_values(out)?)?,
        confidence,
    })
}

/// An image as the Burn model's input, `[1, 3, H, W]`.
fn burn_image(img: &ImageRgb, device: &burn::prelude::Device) -> burn::tensor::Tensor<4> {
    use burn::tensor::{Tensor, TensorData};
    Tensor::<4>::from_data(TensorData::new(img.data().to_vec(), [1, 3, img.height(), img.width()]), device)
}

/// The values of one of the Burn model's `[1, 1, H, W]` outputs, row-major.
fn burn_values(out: burn::tensor::Tensor<4>) -> Result<Vec<f32>> {
    out.into_data().try_to_vec::<f32>().map_err(|e| anyhow::anyhow!("reading the Burn model's output: {e:?}"))
}

/// A maximum disparity that fits an image `width` pixels wide when the user gives none: a fifth
/// of the width (the range of KITTI and Middlebury scenes), rounded up to a multiple of 16, within
/// [16, 256].
pub fn auto_max_disp(width: usize) -> usize {
    (width / 5).div_ceil(16).clamp(1, 16) * 16
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_max_disp_is_a_fifth_of_the_width() {
        assert_eq!(auto_max_disp(320), 64);
        assert_eq!(auto_max_disp(1242), 256);
        assert_eq!(auto_max_disp(40), 16);
        assert_eq!(auto_max_disp(640), 128);
    }
}
