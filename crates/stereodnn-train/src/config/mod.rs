//! The run configuration: one TOML file, overridable from the command line with `--set key=value`,
//! saved as `config.toml` beside every checkpoint.
//!
//! ```toml
//! [model]
//! preset = "tiny"        # baseline, ml-argmax, correlation, no-bottleneck, single-tower, small, tiny
//! max_disp = 32          # D, px
//! # max_disp_from_truth = [1.1, 2.0]  # per step: D = largest target disparity × U(1.1, 2.0), ≤ max_disp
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
//! device = "cpu"         # cpu (Burn flex), wgpu (feature `wgpu`), cuda or cuda:N (feature `cuda`), auto
//! ```

mod extends;
mod schedule;
mod validate;

use extends::load_extended;
pub use extends::{apply_override, toml_string};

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
    /// `[lo, hi]`: each step whose batch has a target runs at its own D, the batch's largest
    /// target disparity times a factor drawn from `lo..hi`, rounded up to a multiple of 16 and at
    /// most `max_disp` (steps without a target, and validation, run at `max_disp`). Users set D a
    /// little above their scene's range, so the nearest surfaces sit near the top of the volume; a
    /// network trained only at a D far above its scenes' disparities loses that case (a fine-tune
    /// at D = 128 on scenes to 64 px cost 2 points of D1 on the D = 64 real pairs in 120 steps,
    /// the same run at D = 64 none). Unset: every step at `max_disp`. The loss keeps `max_disp` as
    /// its disparity scale, so only the cost volume changes from step to step.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_disp_from_truth: Option<[f32; 2]>,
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

impl DataSource {
    /// A `folder` source of rectified pairs without truth at `path`, every other setting unset.
    pub fn folder(path: impl Into<PathBuf>) -> Self {
        Self {
            kind: "folder".into(),
            path: Some(path.into()),
            split: None,
            count: None,
            width: None,
            height: None,
            seed: None,
            clean: false,
            holdout: 0.0,
            cache: None,
            scale: None,
            repeat: None,
        }
    }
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
    /// Levels of the photometric term's image pyramid (`loss::photometric_pyramid`, 1 to 6):
    /// `None` or 1, the paper's term on the full-size images only. Photometric training from
    /// scratch needs the coarse levels to pull estimates that start many pixels off.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub photo_scales: Option<usize>,
}

impl LossSection {
    /// Levels of the photometric term's pyramid (1: the paper's single scale).
    pub fn photo_scales(&self) -> usize {
        self.photo_scales.unwrap_or(1)
    }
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
            photo_scales: None,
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
    /// `cpu` (Burn flex), `wgpu`, `cuda`, `cuda:N` or `auto` (see `stereodnn_model::device`).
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
}

#[cfg(test)]
mod tests;
