//! The run configuration: one TOML file, overridable from the command line with `--set key=value`,
//! saved as `config.toml` beside every checkpoint.
//!
//! ```toml
//! [model]
//! preset = "tiny"        # baseline, ml-argmax, correlation, no-bottleneck, single-tower, small, tiny
//! max_disp = 32          # D, px
//!
//! [data.train]
//! kind = "synthetic"     # synthetic (rendered on the fly), synth, kitti2015, kitti2012, kitti-raw, folder, …
//! count = 64             # synthetic: number of pairs
//! width = 128            # synthetic: image size
//! height = 64
//! seed = 1               # synthetic: generator seed
//! # path = "data/kitti"  # for the directory sources
//! # holdout = 0.1        # fraction of the set kept out of training for validation
//!
//! # scale = 0.5          # resize every sample on load (disparities follow)
//!
//! # [[data.mix]]         # optional, repeatable: more training sources mixed into each epoch
//! # kind = "folder"      # e.g. real pairs without truth for photometric fine-tuning
//! # path = "../shared/data/oakd-unlabeled"
//! # repeat = 25          # times its samples appear per epoch
//!
//! [data.val]             # optional: a separate held-out set (otherwise the holdout of data.train)
//! kind = "synthetic"
//! count = 8
//! width = 128
//! height = 64
//! seed = 1001
//!
//! [batch]
//! size = 1
//! crop_width = 128
//! crop_height = 64
//!
//! [loss]
//! preset = "lidar+photo" # lidar, photo, lidar+photo, kitti-submission; or image/lidar/lr/smooth = λ
//! # without_target = "photo"  # λ preset of batches without any target pixel (photo-only mix)
//! # without_target_scale = 0.2  # and a factor on those λ
//!
//! [optim]
//! lr = 1e-4
//! schedule = "step"      # constant, step, cosine
//! # decay_start = 5000   # cosine: hold lr until this step, then decay to the end
//! # warmup_steps = 200   # ramp lr up linearly first (a fresh Adam on trained weights)
//!
//! [run]
//! steps = 300
//! seed = 42
//! device = "cpu"         # cpu (Burn flex) or cuda (feature `cuda`)
//! ```

use crate::loss::{LossPreset, LossWeights};
use crate::TrainError;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use stereodnn_core::Readout;
use stereodnn_data::OcclusionWeights;

/// A whole training run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// The network.
    pub model: ModelSection,
    /// Training and validation data.
    pub data: DataSection,
    /// Batching and augmentation.
    #[serde(default)]
    pub batch: BatchSection,
    /// The loss weights.
    #[serde(default)]
    pub loss: LossSection,
    /// Adam and its learning-rate schedule.
    #[serde(default)]
    pub optim: OptimSection,
    /// Steps, intervals, seed, device, output.
    #[serde(default)]
    pub run: RunSection,
}

/// `[model]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSection {
    /// Preset name (see the network contract).
    pub preset: String,
    /// Maximum disparity D, px (even).
    pub max_disp: usize,
    /// Start from these weights (safetensors) instead of a random initialisation.
    #[serde(default)]
    pub init_weights: Option<PathBuf>,
    /// Compute the first 3D conv of a concat volume without the volume (same values, less memory);
    /// false builds the volume, as a reference.
    #[serde(default = "default_true")]
    pub fused_first_layer: bool,
    /// Train the preset with this cost volume instead of its own (`"correlation"` for the warm-up
    /// stage of a concat preset; its weights then seed a concat run through `init_weights`).
    #[serde(default)]
    pub cost_volume: Option<stereodnn_model::CostVolumeKind>,
    /// Start a fresh first 3D conv of a concat network (random init, or the one a warm start
    /// across cost volumes leaves new) as a feature difference
    /// (`StereoNet::with_difference_first_conv`); weights loaded with the conv are kept as they are.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub difference_first_conv: bool,
    /// The soft-argmax readout that training and validation use: the paper's `{ kind = "full" }`
    /// by default, or `{ kind = "peak", radius_px = R }`, the readout inference defaults to (the
    /// window follows the argmin, so gradients reach only the planes within R of the peak).
    #[serde(default = "full_readout", skip_serializing_if = "is_full_readout")]
    pub readout: Readout,
}

fn full_readout() -> Readout {
    Readout::Full
}

fn is_full_readout(r: &Readout) -> bool {
    *r == Readout::Full
}

fn default_true() -> bool {
    true
}

/// `[data]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataSection {
    /// The training set.
    pub train: DataSource,
    /// A separate validation set; without it, the `holdout` of the training set is used.
    #[serde(default)]
    pub val: Option<DataSource>,
    /// Validation pairs used at most (the first ones of the held-out set).
    #[serde(default = "default_val_count")]
    pub val_max_samples: usize,
    /// `[[data.mix]]`: further training sources mixed into the epochs of `train`, each `repeat`
    /// times (real pairs without truth for photometric fine-tuning beside synthetic ones).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub mix: Vec<DataSource>,
}

fn default_val_count() -> usize {
    16
}

/// Where samples come from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataSource {
    /// `synthetic` (rendered on the fly), or a layout of `stereodnn_data::loaders::open_dataset`:
    /// `synth` (a folder written by `stereodnn synth`), `kitti2015`, `kitti2012`, `kitti-raw`,
    /// `middlebury`, `sceneflow`, `folder`, `auto`.
    pub kind: String,
    /// Root directory of a directory source.
    #[serde(default)]
    pub path: Option<PathBuf>,
    /// `kitti-raw` only: a MonoDepth split list (one `left right` pair per line, relative to `path`).
    #[serde(default)]
    pub split: Option<PathBuf>,
    /// Synthetic: number of pairs.
    #[serde(default)]
    pub count: Option<usize>,
    /// Synthetic: image width, px.
    #[serde(default)]
    pub width: Option<usize>,
    /// Synthetic: image height, px.
    #[serde(default)]
    pub height: Option<usize>,
    /// Synthetic: generator seed (use different seeds for training and validation).
    #[serde(default)]
    pub seed: Option<u64>,
    /// Synthetic: photometrically ideal pairs (no gain, bias or noise between the views).
    #[serde(default)]
    pub clean: bool,
    /// Fraction of the samples (the last ones) kept out of training, used for validation when
    /// `[data.val]` is absent.
    #[serde(default)]
    pub holdout: f32,
    /// Keep decoded samples in memory (synthetic sources are cached when small).
    #[serde(default)]
    pub cache: Option<bool>,
    /// Resize every sample by this factor on load (disparities follow), e.g. 0.5 for 640×480
    /// indoor pairs whose near disparities exceed D.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scale: Option<f32>,
    /// `[[data.mix]]` only: how many times the source's samples appear per epoch (default 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub repeat: Option<usize>,
}

/// `[batch]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BatchSection {
    /// Samples per step.
    pub size: usize,
    /// Crop width, px.
    pub crop_width: usize,
    /// Crop height, px.
    pub crop_height: usize,
    /// Smallest random scale before cropping.
    pub scale_min: f32,
    /// Largest random scale before cropping.
    pub scale_max: f32,
    /// Photometric jitter per camera.
    pub photometric: bool,
    /// Resize every sample to the paper's 1024×320 first (KITTI runs).
    pub paper_preprocess: bool,
}

impl Default for BatchSection {
    fn default() -> Self {
        Self {
            size: 1,
            crop_width: 512,
            crop_height: 256,
            scale_min: 1.0,
            scale_max: 1.0,
            photometric: false,
            paper_preprocess: false,
        }
    }
}

/// `[loss]`: a preset, explicit weights, or a preset with some weights replaced.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LossSection {
    /// `lidar`, `photo`, `lidar+photo` or `kitti-submission`; `None` with all four λ given.
    pub preset: Option<String>,
    /// λ1 (photometric), replaces the preset's.
    pub image: Option<f32>,
    /// λ2 (LIDAR), replaces the preset's.
    pub lidar: Option<f32>,
    /// λ3 (left-right consistency), replaces the preset's.
    pub lr: Option<f32>,
    /// λ4 (smoothness), replaces the preset's.
    pub smooth: Option<f32>,
    /// The target of `E_lidar`: `lidar` (sparse LIDAR of the data) or `dense` (dense truth, when the
    /// data has it — synthetic sets; the paper's runs use LIDAR).
    pub supervision: String,
    /// The λ preset for batches without a single target pixel (the photo-only real pairs of a
    /// `[[data.mix]]` source): the paper trains such data with `photo` (λ1 = λ3 = 1), whereas
    /// `lidar+photo`'s λ1 = 0.01 would leave them almost no weight. `None`: the same λ as all
    /// other batches.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub without_target: Option<String>,
    /// A factor on all four λ of the batches without a target pixel. Their photometric loss is
    /// several times the supervised one of the other batches, so under
    /// Adam they set the step size and direction for the whole mix; a factor below 1 evens that
    /// out. `None`: 1.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub without_target_scale: Option<f32>,
    /// With `supervision = "dense"`: the weight of occluded pixels (found from the truth, both
    /// views) in `E_lidar`'s mean, the others weighing 1. `None`: 1, the plain mean.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub occluded_weight: Option<f32>,
    /// With `supervision = "dense"`: the weight of the occluded pixels whose match lies outside the
    /// other image (the border strip), in place of `occluded_weight`. `None`: `occluded_weight`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub out_of_view_weight: Option<f32>,
}

impl Default for LossSection {
    fn default() -> Self {
        Self {
            preset: Some("lidar+photo".into()),
            image: None,
            lidar: None,
            lr: None,
            smooth: None,
            supervision: "lidar".into(),
            without_target: None,
            without_target_scale: None,
            occluded_weight: None,
            out_of_view_weight: None,
        }
    }
}

impl LossSection {
    /// What `E_lidar` compares with (after [`RunConfig::validate`]).
    pub fn target(&self) -> Target {
        if self.supervision == "dense" {
            let hidden = self.occluded_weight.unwrap_or(1.0);
            Target::Dense(OcclusionWeights { hidden, out_of_view: self.out_of_view_weight.unwrap_or(hidden) })
        } else {
            Target::Lidar
        }
    }
}

/// The target of `E_lidar`, from `[loss] supervision`, `occluded_weight` and `out_of_view_weight`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Target {
    /// The sparse LIDAR of the data.
    Lidar,
    /// The dense truth, occluded pixels weighted so in the mean.
    Dense(OcclusionWeights),
}

/// The learning-rate schedule.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Schedule {
    /// `lr` throughout.
    Constant,
    /// `lr · gamma^⌊step / step_every⌋`.
    Step,
    /// `lr` until `decay_start`, then cosine from `lr` to `lr · min_factor` at the run's end.
    Cosine,
}

/// `[optim]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimSection {
    /// Initial learning rate (paper: 1e-4).
    pub lr: f64,
    /// `constant`, `step` or `cosine`.
    pub schedule: String,
    /// Step schedule: decay every this many steps (0: half of the run).
    pub step_every: u64,
    /// Step schedule: factor per decay.
    pub gamma: f64,
    /// Cosine schedule: final learning rate as a fraction of `lr`.
    pub min_factor: f64,
    /// Cosine schedule: the step where the decay starts, `lr` held constant before it (0: decay
    /// over the whole run). A run continued with `--resume --set optim.decay_start=…
    /// --set run.steps=…` anneals with its Adam state kept: a fresh start of the anneal from the
    /// weights alone lost ~500 steps to Adam's restart.
    #[serde(skip_serializing_if = "is_default")]
    pub decay_start: u64,
    /// Steps over which the learning rate ramps linearly up to the schedule's value (0: none).
    /// For a run started from trained weights with a fresh Adam: its first updates are ~`lr` on
    /// every weight at once, whatever the gradient's size, and a fresh-Adam anneal of ours lost
    /// ~500 steps recovering from them.
    #[serde(skip_serializing_if = "is_default")]
    pub warmup_steps: u64,
    /// Adam β1.
    pub beta1: f32,
    /// Adam β2.
    pub beta2: f32,
    /// Adam ε.
    pub epsilon: f32,
    /// Steps at the start of the run in which only the first 3D conv learns, the rest of the
    /// network frozen, at `first_conv_only_lr`. For a first conv that is new to a loaded 3D
    /// stack (a warm start across cost volumes): trained all at once from the first step, small
    /// settled on the mean disparity; the conv trained alone first learns to feed the stack a
    /// matching signal.
    #[serde(skip_serializing_if = "is_default")]
    pub first_conv_only_steps: u64,
    /// Learning rate of the `first_conv_only_steps` (constant; 0: `lr`).
    #[serde(skip_serializing_if = "is_default")]
    pub first_conv_only_lr: f64,
}

/// Keys left at their default stay out of a saved config (and out of older configs' diffs).
fn is_default<T: Default + PartialEq>(v: &T) -> bool {
    *v == T::default()
}

impl Default for OptimSection {
    fn default() -> Self {
        Self {
            lr: 1e-4,
            schedule: "step".into(),
            step_every: 0,
            gamma: 0.5,
            min_factor: 0.01,
            decay_start: 0,
            warmup_steps: 0,
            beta1: 0.9,
            beta2: 0.999,
            epsilon: 1e-8,
            first_conv_only_steps: 0,
            first_conv_only_lr: 0.0,
        }
    }
}

/// `[run]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunSection {
    /// Total optimisation steps.
    pub steps: u64,
    /// Seed of the weight initialisation and of the data order.
    pub seed: u64,
    /// `cpu` (Burn flex) or `cuda`.
    pub device: String,
    /// Data worker threads (0: batches made in the training thread).
    pub workers: usize,
    /// Validate every this many steps (0: only at the end).
    pub val_every: u64,
    /// Write a checkpoint every this many steps (0: only at the end and on Ctrl-C).
    pub checkpoint_every: u64,
    /// Checkpoints kept (the oldest are deleted).
    pub keep_checkpoints: usize,
    /// Output directory (log, plot, checkpoints, best weights).
    pub out: PathBuf,
    /// Show a progress bar (off when stderr is not a terminal).
    pub progress: bool,
}

impl Default for RunSection {
    fn default() -> Self {
        Self {
            steps: 1000,
            seed: 42,
            device: "cpu".into(),
            workers: 1,
            val_every: 100,
            checkpoint_every: 100,
            keep_checkpoints: 3,
            out: PathBuf::from("runs/train"),
            progress: true,
        }
    }
}

fn bad(key: &str, reason: impl Into<String>) -> TrainError {
    TrainError::Config { key: key.into(), reason: reason.into() }
}

impl RunConfig {
    /// Parses a TOML document.
    pub fn from_toml_str(text: &str) -> Result<Self, TrainError> {
        let value: toml::Value = toml::from_str(text).map_err(|e| bad("<toml>", e.to_string()))?;
        Self::from_value(value)
    }

    /// Reads a TOML file and applies `overrides` (`key=value`, dotted keys, TOML values; a value that is
    /// not valid TOML is taken as a string).
    ///
    /// A file may start from another: a top-level `extends = "base.toml"` (relative to the file that
    /// names it) loads the base first, then this file's tables are merged over it key by key, and
    /// any other value replaces the base's. So a curriculum stage states only what it changes.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Self, TrainError> {
        let mut value = load_extended(path, &mut Vec::new())?;
        for o in overrides {
            apply_override(&mut value, o)?;
        }
        Self::from_value(value).map_err(|e| match e {
            TrainError::Config { key, reason } if key == "<toml>" => {
                TrainError::ConfigFile { path: path.to_path_buf(), reason }
            }
            other => other,
        })
    }

    /// This config with `overrides` applied.
    pub fn with_overrides(&self, overrides: &[String]) -> Result<Self, TrainError> {
        let mut value = toml::Value::try_from(self).map_err(|e| bad("<toml>", e.to_string()))?;
        for o in overrides {
            apply_override(&mut value, o)?;
        }
        Self::from_value(value)
    }

    fn from_value(value: toml::Value) -> Result<Self, TrainError> {
        let cfg: RunConfig = value.try_into().map_err(|e: toml::de::Error| bad("<toml>", e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The config as TOML text (what is saved beside every checkpoint).
    pub fn to_toml_string(&self) -> Result<String, TrainError> {
        toml::to_string_pretty(self).map_err(|e| bad("<toml>", e.to_string()))
    }

    /// Checks values and their combinations.
    pub fn validate(&self) -> Result<(), TrainError> {
        let d = self.model.max_disp;
        if d < 2 || !d.is_multiple_of(2) {
            return Err(bad("model.max_disp", format!("{d} must be an even number of pixels ≥ 2")));
        }
        let b = &self.batch;
        if b.size == 0 {
            return Err(bad("batch.size", "must be at least 1"));
        }
        if b.crop_width < 8 || b.crop_height < 8 {
            return Err(bad(
                "batch.crop_width",
                format!("{}×{} is too small (≥ 8×8)", b.crop_width, b.crop_height),
            ));
        }
        if d >= b.crop_width {
            return Err(bad(
                "model.max_disp",
                format!("{d} px is not smaller than the crop width {}", b.crop_width),
            ));
        }
        if !(b.scale_min > 0.0 && b.scale_min <= b.scale_max && b.scale_max.is_finite()) {
            return Err(bad(
                "batch.scale_min",
                format!("({}, {}) must satisfy 0 < min ≤ max", b.scale_min, b.scale_max),
            ));
        }
        self.loss_weights()?;
        self.loss_weights_without_target()?;
        if !matches!(self.loss.supervision.as_str(), "lidar" | "dense") {
            return Err(bad(
                "loss.supervision",
                format!("{:?}: expected lidar or dense", self.loss.supervision),
            ));
        }
        for (key, weight) in [
            ("loss.occluded_weight", self.loss.occluded_weight),
            ("loss.out_of_view_weight", self.loss.out_of_view_weight),
        ] {
            let Some(w) = weight else { continue };
            if !(w.is_finite() && w > 0.0) {
                return Err(bad(key, format!("{w} must be positive")));
            }
            if self.loss.supervision != "dense" {
                return Err(bad(
                    key,
                    "needs supervision = \"dense\": occlusion is found from dense truth".to_string(),
                ));
            }
        }
        let o = &self.optim;
        if !(o.lr.is_finite() && o.lr > 0.0) {
            return Err(bad("optim.lr", format!("{} must be positive", o.lr)));
        }
        if !(o.first_conv_only_lr.is_finite() && o.first_conv_only_lr >= 0.0) {
            return Err(bad("optim.first_conv_only_lr", format!("{} must be ≥ 0", o.first_conv_only_lr)));
        }
        if o.first_conv_only_steps >= self.run.steps.max(1) {
            return Err(bad(
                "optim.first_conv_only_steps",
                format!(
                    "{} leaves no step of the run's {} for the whole network",
                    o.first_conv_only_steps, self.run.steps
                ),
            ));
        }
        self.schedule()?;
        if !(o.gamma > 0.0 && o.gamma <= 1.0) {
            return Err(bad("optim.gamma", format!("{} must be in (0, 1]", o.gamma)));
        }
        if !(o.min_factor >= 0.0 && o.min_factor <= 1.0) {
            return Err(bad("optim.min_factor", format!("{} must be in [0, 1]", o.min_factor)));
        }
        if o.decay_start > 0 && self.schedule()? != Schedule::Cosine {
            return Err(bad(
                "optim.decay_start",
                format!("applies to the cosine schedule, not {:?}", o.schedule),
            ));
        }
        if o.decay_start > 0 && o.decay_start >= self.run.steps {
            return Err(bad(
                "optim.decay_start",
                format!("{} leaves no step of the run's {} to decay over", o.decay_start, self.run.steps),
            ));
        }
        if o.warmup_steps > 0 && o.warmup_steps >= self.run.steps {
            return Err(bad(
                "optim.warmup_steps",
                format!(
                    "{} leaves no step of the run's {} after the warm-up",
                    o.warmup_steps, self.run.steps
                ),
            ));
        }
        if o.decay_start > 0 && o.warmup_steps > o.decay_start {
            return Err(bad(
                "optim.warmup_steps",
                format!(
                    "{} ends after the decay starts (optim.decay_start = {})",
                    o.warmup_steps, o.decay_start
                ),
            ));
        }
        if self.run.steps == 0 {
            return Err(bad("run.steps", "must be at least 1"));
        }
        if self.run.keep_checkpoints == 0 {
            return Err(bad("run.keep_checkpoints", "must be at least 1"));
        }
        if !matches!(self.run.device.as_str(), "cpu" | "cuda") {
            return Err(bad("run.device", format!("{:?}: expected cpu or cuda", self.run.device)));
        }
        validate_source("data.train", &self.data.train)?;
        for (k, m) in self.data.mix.iter().enumerate() {
            validate_source(&format!("data.mix[{k}]"), m)?;
        }
        if self.data.train.repeat.is_some() {
            return Err(bad("data.train.repeat", "only [[data.mix]] sources take a repeat count"));
        }
        if let Some(v) = &self.data.val {
            validate_source("data.val", v)?;
        } else if self.data.train.holdout <= 0.0 {
            return Err(bad("data.val", "no validation set: give [data.val] or data.train.holdout > 0"));
        }
        if self.data.val_max_samples == 0 {
            return Err(bad("data.val_max_samples", "must be at least 1"));
        }
        Ok(())
    }

    /// λ1..λ4: the preset's, with the explicitly given ones replaced.
    pub fn loss_weights(&self) -> Result<LossWeights, TrainError> {
        let l = &self.loss;
        let base = match &l.preset {
            Some(p) => p.parse::<LossPreset>()?.weights(),
            None => {
                if l.image.is_none() || l.lidar.is_none() || l.lr.is_none() || l.smooth.is_none() {
                    return Err(bad("loss", "without a preset, give all of image, lidar, lr, smooth"));
                }
                LossWeights { image: 0.0, lidar: 0.0, lr: 0.0, smooth: 0.0 }
            }
        };
        let w = LossWeights {
            image: l.image.unwrap_or(base.image),
            lidar: l.lidar.unwrap_or(base.lidar),
            lr: l.lr.unwrap_or(base.lr),
            smooth: l.smooth.unwrap_or(base.smooth),
        };
        for (k, v) in
            [("loss.image", w.image), ("loss.lidar", w.lidar), ("loss.lr", w.lr), ("loss.smooth", w.smooth)]
        {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(k, format!("λ = {v} must be finite and ≥ 0")));
            }
        }
        if w.image + w.lidar + w.lr + w.smooth == 0.0 {
            return Err(bad("loss", "all λ are 0: nothing to train"));
        }
        Ok(w)
    }

    /// λ1..λ4 for a batch without any target pixel: `loss.without_target`'s preset, else
    /// [`Self::loss_weights`], times `loss.without_target_scale`.
    pub fn loss_weights_without_target(&self) -> Result<LossWeights, TrainError> {
        let w = match &self.loss.without_target {
            Some(p) => p.parse::<LossPreset>().map(LossPreset::weights).map_err(|e| match e {
                TrainError::Config { reason, .. } => bad("loss.without_target", reason),
                other => other,
            })?,
            None => self.loss_weights()?,
        };
        let k = self.loss.without_target_scale.unwrap_or(1.0);
        if !(k.is_finite() && k > 0.0) {
            return Err(bad("loss.without_target_scale", format!("{k} must be finite and > 0")));
        }
        Ok(LossWeights { image: w.image * k, lidar: w.lidar * k, lr: w.lr * k, smooth: w.smooth * k })
    }

    /// The parsed schedule.
    pub fn schedule(&self) -> Result<Schedule, TrainError> {
        match self.optim.schedule.as_str() {
            "constant" => Ok(Schedule::Constant),
            "step" => Ok(Schedule::Step),
            "cosine" => Ok(Schedule::Cosine),
            other => Err(bad("optim.schedule", format!("{other:?}: expected constant, step or cosine"))),
        }
    }

    /// Whether step `step` (0-based) trains only the first 3D conv (`optim.first_conv_only_steps`).
    pub fn first_conv_only(&self, step: u64) -> bool {
        step < self.optim.first_conv_only_steps
    }

    /// The learning rate of `step` (0-based).
    pub fn learning_rate(&self, step: u64) -> f64 {
        let o = &self.optim;
        if self.first_conv_only(step) && o.first_conv_only_lr > 0.0 {
            return o.first_conv_only_lr;
        }
        let warmup = if step < o.warmup_steps { (step + 1) as f64 / o.warmup_steps as f64 } else { 1.0 };
        let scheduled = match self.schedule().unwrap_or(Schedule::Constant) {
            Schedule::Constant => o.lr,
            Schedule::Step => {
                let every = if o.step_every == 0 { (self.run.steps / 2).max(1) } else { o.step_every };
                o.lr * o.gamma.powi((step / every).min(i32::MAX as u64) as i32)
            }
            Schedule::Cosine => {
                let span = self.run.steps.saturating_sub(o.decay_start).max(1);
                let t = (step.saturating_sub(o.decay_start) as f64 / span as f64).min(1.0);
                let f = o.min_factor + (1.0 - o.min_factor) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos());
                o.lr * f
            }
        };
        scheduled * warmup
    }
}

fn validate_source(key: &str, s: &DataSource) -> Result<(), TrainError> {
    let kinds = || format!("synthetic, auto, {}", stereodnn_data::loaders::DATASET_KINDS.join(", "));
    match s.kind.as_str() {
        "synthetic" => {
            if s.count.unwrap_or(0) == 0 {
                return Err(bad(&format!("{key}.count"), "a synthetic source needs count ≥ 1"));
            }
        }
        k if k == "auto" || stereodnn_data::loaders::DATASET_KINDS.contains(&k) => {
            if s.path.is_none() {
                return Err(bad(&format!("{key}.path"), format!("a {k} source needs a path")));
            }
            if s.split.is_some() && k != "kitti-raw" {
                return Err(bad(&format!("{key}.split"), "only kitti-raw sources take a split list"));
            }
        }
        other => return Err(bad(&format!("{key}.kind"), format!("{other:?}: expected one of {}", kinds()))),
    }
    if let Some(f) = s.scale {
        if !(f.is_finite() && f > 0.0 && f <= 4.0) {
            return Err(bad(&format!("{key}.scale"), format!("{f} must be in (0, 4]")));
        }
    }
    if s.repeat == Some(0) {
        return Err(bad(&format!("{key}.repeat"), "must be at least 1"));
    }
    if !(0.0..1.0).contains(&s.holdout) {
        return Err(bad(&format!("{key}.holdout"), format!("{} must be in [0, 1)", s.holdout)));
    }
    Ok(())
}

/// How many files one `extends` chain may name: deeper than any curriculum needs, and a bound on
/// what a typo can make the loader read.
const MAX_EXTENDS_DEPTH: usize = 16;

/// `path` parsed, with its `extends` chain resolved; `chain` holds the files that led here, to
/// refuse a cycle by naming it.
fn load_extended(path: &Path, chain: &mut Vec<PathBuf>) -> Result<toml::Value, TrainError> {
    let file_error = |reason: String| TrainError::ConfigFile { path: path.to_path_buf(), reason };
    let text = std::fs::read_to_string(path).map_err(|e| TrainError::io(path, e))?;
    let mut value: toml::Value = toml::from_str(&text).map_err(|e| file_error(e.to_string()))?;
    let Some(table) = value.as_table_mut() else { return Ok(value) };
    let Some(base) = table.remove("extends") else { return Ok(value) };
    let base = base
        .as_str()
        .map(|b| path.parent().unwrap_or(Path::new("")).join(b))
        .ok_or_else(|| file_error(format!("`extends` must be a file name in quotes, not {base}")))?;
    // Canonical names, so that `a.toml` and `./a.toml` are seen as one file in a cycle.
    let me = std::fs::canonicalize(path).map_err(|e| TrainError::io(path, e))?;
    chain.push(me);
    let base_canonical = std::fs::canonicalize(&base).map_err(|e| TrainError::io(&base, e))?;
    let names = || {
        let names: Vec<String> =
            chain.iter().chain([&base_canonical]).map(|p| p.display().to_string()).collect();
        names.join(" → ")
    };
    if chain.contains(&base_canonical) {
        return Err(file_error(format!("`extends` goes round in a cycle: {}", names())));
    }
    if chain.len() >= MAX_EXTENDS_DEPTH {
        return Err(file_error(format!(
            "`extends` chain is deeper than {MAX_EXTENDS_DEPTH} files: {}",
            names()
        )));
    }
    let mut merged = load_extended(&base, chain)?;
    chain.pop();
    merge_over(&mut merged, value);
    Ok(merged)
}

/// Merges `top` over `base`: tables key by key, any other value (arrays included) replaces.
fn merge_over(base: &mut toml::Value, top: toml::Value) {
    match (base, top) {
        (toml::Value::Table(b), toml::Value::Table(t)) => {
            for (key, value) in t {
                match b.get_mut(&key) {
                    Some(slot) => merge_over(slot, value),
                    None => {
                        b.insert(key, value);
                    }
                }
            }
        }
        (slot, value) => *slot = value,
    }
}

/// Applies one `key=value` override to a TOML tree (creating tables on the way).
pub fn apply_override(root: &mut toml::Value, assignment: &str) -> Result<(), TrainError> {
    let (key, raw) = assignment
        .split_once('=')
        .ok_or_else(|| bad(assignment, "an override must look like key=value (e.g. run.steps=200)"))?;
    let key = key.trim();
    let raw = raw.trim();
    if key.is_empty() || key.split('.').any(str::is_empty) {
        return Err(bad(assignment, "empty key"));
    }
    // A TOML value (number, bool, string in quotes, array); anything else is a bare string.
    let value = toml::from_str::<toml::Table>(&format!("v = {raw}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.to_string()));
    let parts: Vec<&str> = key.split('.').collect();
    let mut node = root;
    for part in &parts[..parts.len() - 1] {
        let table = node.as_table_mut().ok_or_else(|| bad(key, format!("{part:?} is not inside a table")))?;
        node = table.entry(part.to_string()).or_insert_with(|| toml::Value::Table(Default::default()));
    }
    let table = node.as_table_mut().ok_or_else(|| bad(key, "the parent is not a table"))?;
    table.insert(parts[parts.len() - 1].to_string(), value);
    Ok(())
}

/// `s` as a TOML basic string literal (quoted, escaped): for `--set key=value` overrides built
/// from paths and names.
pub fn toml_string(s: &str) -> String {
    let mut out = String::from("\"");
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if c.is_control() => out.push_str(&format!("\\u{:04X}", c as u32)),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE: &str = r#"
[model]
preset = "tiny"
max_disp = 32

[data.train]
kind = "synthetic"
count = 64
width = 128
height = 64
seed = 1

[data.val]
kind = "synthetic"
count = 8
width = 128
height = 64
seed = 1001

[batch]
crop_width = 128
crop_height = 64

[run]
steps = 300
"#;

    #[test]
    fn parses_the_example_with_defaults() {
        let c = RunConfig::from_toml_str(EXAMPLE).unwrap();
        assert_eq!(c.model.preset, "tiny");
        assert_eq!(c.batch.size, 1);
        assert_eq!(c.optim.lr, 1e-4);
        assert_eq!(c.loss_weights().unwrap(), LossPreset::LidarPhoto.weights());
        assert_eq!(c.run.device, "cpu");
        // Round trip through the saved form.
        let again = RunConfig::from_toml_str(&c.to_toml_string().unwrap()).unwrap();
        assert_eq!(again, c);
    }

    #[test]
    fn the_training_readout_is_full_unless_set_and_round_trips() {
        let c = RunConfig::from_toml_str(EXAMPLE).unwrap();
        assert_eq!(c.model.readout, Readout::Full);
        assert!(!c.to_toml_string().unwrap().contains("readout"), "the default is not written out");
        let c = c.with_overrides(&["model.readout={ kind = \"peak\", radius_px = 4 }".into()]).unwrap();
        assert_eq!(c.model.readout, Readout::Peak { radius_px: 4 });
        let again = RunConfig::from_toml_str(&c.to_toml_string().unwrap()).unwrap();
        assert_eq!(again, c);
        assert!(c.with_overrides(&["model.readout={ kind = \"mode\" }".into()]).is_err());
    }

    #[test]
    fn the_occluded_weight_needs_dense_truth_and_sets_the_target() {
        let c = RunConfig::from_toml_str(EXAMPLE).unwrap();
        assert_eq!(c.loss.target(), Target::Lidar);
        let dense = c.with_overrides(&["loss.supervision=dense".into()]).unwrap();
        assert_eq!(dense.loss.target(), Target::Dense(OcclusionWeights::NONE));
        assert!(!dense.to_toml_string().unwrap().contains("_weight"), "unset is not written");
        let w = dense.with_overrides(&["loss.occluded_weight=4".into()]).unwrap();
        assert_eq!(w.loss.target(), Target::Dense(OcclusionWeights { hidden: 4.0, out_of_view: 4.0 }));
        assert_eq!(RunConfig::from_toml_str(&w.to_toml_string().unwrap()).unwrap(), w);
        let border = dense.with_overrides(&["loss.out_of_view_weight=3".into()]).unwrap();
        assert_eq!(border.loss.target(), Target::Dense(OcclusionWeights { hidden: 1.0, out_of_view: 3.0 }));
        for bad in ["loss.occluded_weight=0", "loss.occluded_weight=-2", "loss.out_of_view_weight=0"] {
            assert!(dense.with_overrides(&[bad.into()]).is_err(), "{bad} accepted");
        }
    }

    #[test]
    fn overrides_replace_values_and_create_keys() {
        let c = RunConfig::from_toml_str(EXAMPLE).unwrap();
        let c = c
            .with_overrides(&[
                "run.steps=20".into(),
                "optim.lr=3e-4".into(),
                "loss.preset=photo".into(),
                "loss.smooth=0.5".into(),
                "run.out=/tmp/x y".into(),
            ])
            .unwrap();
        assert_eq!(c.run.steps, 20);
        assert_eq!(c.optim.lr, 3e-4);
        let w = c.loss_weights().unwrap();
        assert_eq!((w.image, w.lidar, w.lr, w.smooth), (1.0, 0.0, 1.0, 0.5));
        assert_eq!(c.run.out, PathBuf::from("/tmp/x y"));
    }

    #[test]
    fn bad_values_name_the_key() {
        let c = RunConfig::from_toml_str(EXAMPLE).unwrap();
        for (o, key) in [
            ("model.max_disp=31", "model.max_disp"),
            ("optim.lr=-1", "optim.lr"),
            ("loss.preset=\"lidar-only\"", "loss.preset"),
            ("loss.without_target=\"photometric\"", "loss.without_target"),
            ("loss.without_target_scale=0", "loss.without_target_scale"),
            ("loss.without_target_scale=-0.5", "loss.without_target_scale"),
            ("loss.occluded_weight=4", "loss.occluded_weight"), // the example supervises with LIDAR
            ("loss.out_of_view_weight=4", "loss.out_of_view_weight"),
            ("data.train.scale=0", "data.train.scale"),
            ("data.train.repeat=2", "data.train.repeat"),
            ("optim.schedule=linear", "optim.schedule"),
            ("run.device=tpu", "run.device"),
            ("data.train.kind=kitti2015", "data.train.path"),
            ("data.train.kind=imagenet", "data.train.kind"),
        ] {
            match c.with_overrides(&[o.into()]) {
                Err(TrainError::Config { key: k, .. }) => assert_eq!(k, key, "override {o}"),
                other => panic!("override {o}: expected a config error, got {other:?}"),
            }
        }
        assert!(c.with_overrides(&["run.stepz=3".into()]).is_err(), "unknown keys are refused");
        assert!(c.with_overrides(&["nonsense".into()]).is_err());
    }

    #[test]
    fn a_config_extends_its_base_key_by_key() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("base.toml"), EXAMPLE).unwrap();
        std::fs::create_dir(dir.path().join("stages")).unwrap();
        let stage = dir.path().join("stages/next.toml");
        std::fs::write(&stage, "extends = \"../base.toml\"\n[run]\nseed = 77\n[optim]\nlr = 2e-5\n").unwrap();
        let base = RunConfig::from_toml_str(EXAMPLE).unwrap();
        let c = RunConfig::load(&stage, &["batch.size=2".into()]).unwrap();
        assert_eq!((c.run.seed, c.optim.lr, c.batch.size), (77, 2e-5, 2));
        // The base's `run.steps = 300` survives inside a table the stage names too.
        assert_eq!(c.run.steps, 300);
        let expected =
            base.with_overrides(&["run.seed=77".into(), "optim.lr=2e-5".into(), "batch.size=2".into()]);
        assert_eq!(c, expected.unwrap());
    }

    #[test]
    fn extends_refuses_cycles_missing_bases_and_non_strings() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a.toml"), dir.path().join("b.toml"));
        std::fs::write(&a, "extends = \"./b.toml\"\n").unwrap();
        std::fs::write(&b, "extends = \"a.toml\"\n").unwrap();
        match RunConfig::load(&a, &[]) {
            Err(TrainError::ConfigFile { reason, .. }) => assert!(reason.contains("cycle"), "{reason}"),
            other => panic!("expected a cycle to be refused, got {other:?}"),
        }
        // A chain without a cycle, one file longer than allowed: f0 → f1 → … → f16.
        for i in 0..MAX_EXTENDS_DEPTH {
            std::fs::write(dir.path().join(format!("f{i}.toml")), format!("extends = \"f{}.toml\"\n", i + 1))
                .unwrap();
        }
        std::fs::write(dir.path().join(format!("f{MAX_EXTENDS_DEPTH}.toml")), EXAMPLE).unwrap();
        match RunConfig::load(&dir.path().join("f0.toml"), &[]) {
            Err(TrainError::ConfigFile { reason, .. }) => {
                assert!(reason.contains("deeper") && !reason.contains("cycle"), "{reason}")
            }
            other => panic!("expected a too-deep chain to be refused, got {other:?}"),
        }
        // Sixteen files, f0 → … → f15, load.
        std::fs::write(dir.path().join(format!("f{}.toml", MAX_EXTENDS_DEPTH - 1)), EXAMPLE).unwrap();
        assert!(RunConfig::load(&dir.path().join("f0.toml"), &[]).is_ok());
        std::fs::write(&b, "extends = \"gone.toml\"\n").unwrap();
        match RunConfig::load(&a, &[]) {
            Err(TrainError::Io { path, .. }) => assert!(path.ends_with("gone.toml"), "{}", path.display()),
            other => panic!("expected the missing base to be named, got {other:?}"),
        }
        std::fs::write(&a, "extends = 3\n").unwrap();
        match RunConfig::load(&a, &[]) {
            Err(TrainError::ConfigFile { path, reason }) => {
                assert_eq!(path, a);
                assert!(reason.contains("extends"), "{reason}");
            }
            other => panic!("expected a non-string extends to be refused, got {other:?}"),
        }
    }

    #[test]
    fn the_example_configs_of_the_repository_parse() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
        let mut n = 0;
        let files = std::fs::read_dir(&dir)
            .unwrap()
            .chain(std::fs::read_dir(dir.join("curriculum")).unwrap())
            .map(|e| e.unwrap().path());
        for path in files {
            if path.extension().is_some_and(|e| e == "toml") {
                RunConfig::load(&path, &[]).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                n += 1;
            }
        }
        assert!(n >= 3, "configs/*.toml");
    }

    #[test]
    fn schedules_decay_as_documented() {
        let mut c = RunConfig::from_toml_str(EXAMPLE).unwrap();
        c.optim.schedule = "step".into();
        c.optim.step_every = 100;
        assert_eq!(c.learning_rate(0), 1e-4);
        assert_eq!(c.learning_rate(99), 1e-4);
        assert!((c.learning_rate(100) - 5e-5).abs() < 1e-18);
        assert!((c.learning_rate(250) - 2.5e-5).abs() < 1e-18);
        c.optim.schedule = "cosine".into();
        assert!((c.learning_rate(0) - 1e-4).abs() < 1e-18);
        assert!((c.learning_rate(300) - 1e-6).abs() < 1e-12);
        assert!(c.learning_rate(150) < 1e-4 && c.learning_rate(150) > 1e-6);
        // Held, then the whole cosine over the last 100 of the 300 steps.
        c.optim.decay_start = 200;
        c.validate().unwrap();
        assert_eq!(c.learning_rate(150), 1e-4);
        assert_eq!(c.learning_rate(200), 1e-4);
        let mid = 1e-6 + (1e-4 - 1e-6) * 0.5;
        assert!((c.learning_rate(250) - mid).abs() < 1e-12, "{}", c.learning_rate(250));
        assert!((c.learning_rate(300) - 1e-6).abs() < 1e-12);
        c.optim.decay_start = 300;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("optim.decay_start") && e.contains("no step"), "{e}");
        // Refused where it would do nothing, rather than ignored.
        c.optim.decay_start = 200;
        c.optim.schedule = "step".into();
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("optim.decay_start") && e.contains("cosine"), "{e}");
        // A linear warm-up scales whatever the schedule gives, and only its own steps.
        c.optim.schedule = "cosine".into();
        c.optim.warmup_steps = 50;
        c.validate().unwrap();
        assert!((c.learning_rate(0) - 1e-4 / 50.0).abs() < 1e-18);
        assert!((c.learning_rate(24) - 1e-4 / 2.0).abs() < 1e-18);
        assert_eq!(c.learning_rate(49), 1e-4);
        assert_eq!(c.learning_rate(150), 1e-4);
        assert!((c.learning_rate(250) - mid).abs() < 1e-12);
        c.optim.warmup_steps = 201;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("optim.warmup_steps") && e.contains("decay starts"), "{e}");
        c.optim.decay_start = 0;
        c.optim.warmup_steps = 300;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("optim.warmup_steps") && e.contains("after the warm-up"), "{e}");
    }
}
