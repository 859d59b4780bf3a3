//! Adapting a trained network to one camera's footage, without any truth (`stereodnn adapt`).
//!
//! The paper's point (Smolyanskiy et al. 2018, Sec. 3) is that three of its four loss terms need
//! only the two images: the image term (SSIM + L1 through the warp), left–right consistency and
//! edge-aware smoothness. So a network trained on someone else's world can be fine-tuned on the
//! user's own pairs. [`adapt`] runs that fine-tuning with [`train_step`]:
//!
//! - **Data.** Random crops of the training pairs, the same window in both views (rows stay
//!   aligned, disparities unchanged), with photometric jitter drawn per camera. No flips (a
//!   mirrored pair is only a pair with its views swapped), no rotations and no rescaling (a
//!   rescaled pair changes the disparities the network must reach within D).
//! - **Loss.** The `photo` preset (λ1 = λ3 = 1, λ4 = 0.1); with sparse depth, `lidar+photo` on the
//!   frames that have some and `photo` on the others.
//! - **Validation without truth** ([`self_check`]) on frames held back from training, or on the
//!   whole uncropped pair when there is only one: the paper's image term of the warped right view
//!   ([`stereodnn_metrics::photometric`]) and the share of left–right inconsistent pixels
//!   ([`stereodnn_metrics::consistency`]), of the network's own output (no refinement) with the
//!   readout inference uses, computed by the runtime (the Burn model takes 7× longer).
//! - **Guard against collapse.** The base model is the first candidate: the run never hands back
//!   weights that validate worse than what it started from. A validation that is worse than the
//!   best by more than [`DEGRADE_TOLERANCE`], or that breaks the consistency or coverage limits,
//!   rolls the network back to the best weights with a fresh Adam at half the rate; after
//!   `patience` roll-backs the run stops and keeps the best.
//! - **Work folder.** Beside the output, `<out>.adapt/` holds the state (`adapt.json`), the best
//!   weights so far and the last checkpoint (network and Adam), written atomically after every
//!   validation: a killed run resumes from it, a stopped one (the stop flag: Ctrl-C) writes the
//!   best so far to the output first. It is removed when a run ends normally.
//! - **Output.** A weights file `infer --model` loads, written atomically, with its provenance in
//!   the metadata (`stereodnn.adapt.*`: base model, pairs, steps, loss, validation).

use crate::checkpoint::{self, TrainState, CHECKPOINT_FORMAT};
use crate::config::{
    BatchSection, DataSection, DataSource, LossSection, ModelSection, OptimSection, RunConfig, RunSection,
    Target,
};
use crate::data::batch_tensors;
use crate::trainer::{optimizer, train_step};
use crate::TrainError;
use burn::optim::ModuleOptimizer;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;
use stereodnn_core::Readout;
use stereodnn_data::{BatchLoader, InMemoryDataset, StereoSample};
use stereodnn_metrics::{
    lr_consistency_counts, photometric_counts, ConsistencyCounts, PhotometricCounts, LR_THRESHOLD_PX,
};
use stereodnn_model::{device_from_name, weights, StereoNet, WeightsMeta};

/// Metadata key: the model adapting started from (a bundled name or a file).
pub const KEY_ADAPT_BASE: &str = "stereodnn.adapt.base";
/// Metadata key: the footage, as the user named it.
pub const KEY_ADAPT_SOURCE: &str = "stereodnn.adapt.source";
/// Metadata key: pairs trained on.
pub const KEY_ADAPT_PAIRS: &str = "stereodnn.adapt.pairs";
/// Metadata key: pairs held back for validation (0: the one pair validated whole).
pub const KEY_ADAPT_VAL_PAIRS: &str = "stereodnn.adapt.val_pairs";
/// Metadata key: steps behind the weights in the file (the best validation's).
pub const KEY_ADAPT_STEPS: &str = "stereodnn.adapt.steps";
/// Metadata key: steps the run made in all.
pub const KEY_ADAPT_STEPS_RUN: &str = "stereodnn.adapt.steps_run";
/// Metadata key: the loss preset.
pub const KEY_ADAPT_LOSS: &str = "stereodnn.adapt.loss";
/// Metadata key: the settings (JSON of [`AdaptSettings`]).
pub const KEY_ADAPT_SETTINGS: &str = "stereodnn.adapt.settings";
/// Metadata key: validation of the base model and of the weights in the file (JSON).
pub const KEY_ADAPT_VALIDATION: &str = "stereodnn.adapt.validation";
/// Metadata key: `true` when the run was stopped before its budget was spent.
pub const KEY_ADAPT_INTERRUPTED: &str = "stereodnn.adapt.interrupted";

/// A validation whose photometric error exceeds the best's by more than this share degrades the
/// run (rolls back). The held-back frames are fixed and the runtime deterministic, so the signal
/// has no noise of its own; 2 % is a drift no single step of a settled run makes.
pub const DEGRADE_TOLERANCE: f64 = 0.02;
/// Weights whose left–right inconsistent share exceeds the base model's by more than this many
/// percentage points are never kept: a network can lower the image term of one view while the
/// other drifts, which the photometric check of the left view alone does not see.
pub const LR_SLACK_PCT: f64 = 2.0;
/// Weights whose photometric check covers less than this share of the base model's pixels are
/// never kept: the check skips pixels whose match leaves the image, so disparities driven out of
/// range would lower the mean by covering less.
pub const MIN_COVERAGE: f64 = 0.95;

/// Version of the work folder's `adapt.json`.
const STATE_FORMAT: u32 = 1;
/// Name of the state file in the work folder.
const STATE_FILE: &str = "adapt.json";
/// Checkpoints kept in the work folder: the state file names one of the last two, so a kill
/// between writing a checkpoint and the state leaves the one the state names.
const KEEP_CHECKPOINTS: usize = 2;

/// Name of the best weights of `step` in the work folder (a new name each time, so that the state
/// file, written last, always names a complete one).
fn best_file_name(step: u64) -> String {
    format!("best-{step:08}.safetensors")
}

/// How adapting runs; every field has a default chosen on real footage (docs/TRAINING.md).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdaptSettings {
    /// D the network is adapted at, px (even, below the crop width).
    pub max_disp: usize,
    /// Stop after this many steps.
    pub steps: Option<u64>,
    /// Stop when this much time (training and validation, all sessions) is spent, s.
    pub budget_s: Option<f64>,
    /// Crop width, px.
    pub crop_width: usize,
    /// Crop height, px.
    pub crop_height: usize,
    /// Adam's learning rate (constant after the warm-up; halved at each roll-back).
    pub lr: f64,
    /// Steps over which the rate ramps up at the start and after each roll-back (a fresh Adam's
    /// first updates are ~lr on every weight at once, whatever the gradient).
    pub warmup_steps: u64,
    /// Validate every this many steps; `None`: so that validation takes about a fifth of the time.
    pub val_every: Option<u64>,
    /// Roll-backs before the run stops.
    pub patience: u32,
    /// Seed of the crops and jitter.
    pub seed: u64,
}

impl AdaptSettings {
    /// The defaults for footage of `width × height` at D = `max_disp` with a budget of
    /// `budget_s` seconds: 384×192 crops (or the frame, if smaller, rounded down to 32 px), Adam
    /// at 5e-5 after a 10-step warm-up, validation every fifth of the time, two roll-backs.
    pub fn defaults(width: usize, height: usize, max_disp: usize, budget_s: f64) -> Self {
        let fit =
            |want: usize, have: usize| if have >= want { want } else { (have / 32 * 32).max(have.min(32)) };
        Self {
            max_disp,
            steps: None,
            budget_s: Some(budget_s),
            crop_width: fit(DEFAULT_CROP.0, width),
            crop_height: fit(DEFAULT_CROP.1, height),
            lr: DEFAULT_LR,
            warmup_steps: 10,
            val_every: None,
            patience: 2,
            seed: 1,
        }
    }

    /// Checks values and their combinations; each refusal names the command-line option.
    pub fn validate(&self) -> Result<(), TrainError> {
        let bad = |key: &str, reason: String| TrainError::Option { option: key.into(), reason };
        match (self.steps, self.budget_s) {
            (Some(0), _) => return Err(bad("steps", "must be at least 1".into())),
            (_, Some(t)) if !(t.is_finite() && t > 0.0) => {
                return Err(bad("minutes", format!("{} must be positive", t / 60.0)))
            }
            (None, None) => return Err(bad("steps", "give a number of steps or a time budget".into())),
            _ => {}
        }
        if self.val_every == Some(0) {
            return Err(bad("val-every", "must be at least 1".into()));
        }
        let d = self.max_disp;
        if d < 2 || !d.is_multiple_of(2) {
            return Err(bad("max-disp", format!("{d} must be an even number of pixels ≥ 2")));
        }
        if self.crop_width < 8 || self.crop_height < 8 {
            return Err(bad(
                "crop",
                format!("{}×{} is too small (≥ 8×8)", self.crop_width, self.crop_height),
            ));
        }
        if d >= self.crop_width {
            return Err(bad(
                "max-disp",
                format!(
                    "{d} px is not smaller than the crop width {} px: give a wider --crop",
                    self.crop_width
                ),
            ));
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err(bad("lr", format!("{} must be positive", self.lr)));
        }
        Ok(())
    }
}

/// Default crop, px: the size of the curriculum's late stages, wide enough for D = 128 with room
/// to match (see docs/TRAINING.md for the comparison with 256×128).
pub const DEFAULT_CROP: (usize, usize) = (384, 192);
/// Default learning rate (see docs/TRAINING.md for the comparison).
pub const DEFAULT_LR: f64 = 5e-5;

/// The model adapting starts from.
#[derive(Clone, Debug)]
pub struct BaseModel {
    /// A bundled name or a file path, for messages and the output's metadata.
    pub name: String,
    /// The safetensors bytes.
    pub bytes: Vec<u8>,
}

/// The footage.
#[derive(Clone, Debug)]
pub struct AdaptData {
    /// Pairs trained on (LIDAR, where a pair has some, in `lidar_left`).
    pub train: Vec<StereoSample>,
    /// Pairs validated on, whole; may be the training pairs themselves (one pair).
    pub val: Vec<StereoSample>,
    /// Whether `val` are frames held back from `train` (false: the training pairs validated whole).
    pub held_back: bool,
    /// How the user named the footage (for the metadata).
    pub source: String,
}

/// How a run is driven (what does not change its result).
#[derive(Clone, Debug, Default)]
pub struct AdaptOptions {
    /// The weights file to write.
    pub out: PathBuf,
    /// Continue the run of the work folder of `out`.
    pub resume: bool,
    /// Set (e.g. by a Ctrl-C handler) to stop after the current step, keeping the best so far.
    pub stop: Arc<AtomicBool>,
    /// Draw a progress bar.
    pub progress: bool,
}

/// The validation signal of a set of pairs, without truth.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SelfCheck {
    /// Mean image term (Eq. 2) of the right view warped through the left disparity; lower is better.
    pub photometric: f64,
    /// Pixels the image term covers.
    pub photometric_pixels: u64,
    /// Left pixels whose right-view match disagrees by more than 1 px, % of those checked (`None`
    /// for a single-tower network, which has no right view).
    pub lr_inconsistent_pct: Option<f64>,
    /// Left pixels checked for consistency.
    pub lr_checked: u64,
    /// Pairs.
    pub frames: usize,
}

impl std::fmt::Display for SelfCheck {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "photometric {:.4}", self.photometric)?;
        if let Some(lr) = self.lr_inconsistent_pct {
            write!(f, ", LR-inconsistent {lr:.2} %")?;
        }
        Ok(())
    }
}

/// Scores weights (safetensors bytes) on `frames` without truth: the runtime's left and right
/// disparity with the default readout, at `max_disp` when given, else the file's D.
pub fn self_check(
    weights_bytes: &[u8],
    frames: &[StereoSample],
    max_disp: Option<usize>,
) -> Result<SelfCheck, TrainError> {
    let model = |e: stereodnn_runtime::RuntimeError| TrainError::Model(e.to_string());
    let mut net = stereodnn_runtime::Network::from_bytes(weights_bytes, None).map_err(model)?;
    if let Some(d) = max_disp {
        net = net.with_max_disp(d).map_err(model)?;
    }
    let net = net.with_readout(Readout::DEFAULT);
    let twin = net.preset().twin();
    let mut engine = stereodnn_runtime::Engine::new(net);
    let (mut photo, mut lr) = (PhotometricCounts::default(), ConsistencyCounts::default());
    let check =
        |what: &str, e: stereodnn_metrics::MetricsError| TrainError::Validation(format!("{what}: {e}"));
    for f in frames {
        let left = engine.infer_view(&f.left, &f.right, stereodnn_runtime::View::Left).map_err(model)?;
        photo.add(&photometric_counts(&f.left, &f.right, &left).map_err(|e| check(&f.name, e))?);
        if twin {
            let right =
                engine.infer_view(&f.left, &f.right, stereodnn_runtime::View::Right).map_err(model)?;
            lr.add(&lr_consistency_counts(&left, &right, LR_THRESHOLD_PX).map_err(|e| check(&f.name, e))?);
        }
    }
    let photometric = photo.mean().ok_or_else(|| {
        TrainError::Validation("no pixel of the validation pairs could be checked photometrically".into())
    })?;
    Ok(SelfCheck {
        photometric,
        photometric_pixels: photo.pixels,
        lr_inconsistent_pct: lr.inconsistent_pct(),
        lr_checked: lr.checked,
        frames: frames.len(),
    })
}

/// A validation and the step it was taken after.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepCheck {
    /// Steps done.
    pub step: u64,
    /// The signal.
    pub check: SelfCheck,
}

/// What a run did.
#[derive(Clone, Debug)]
pub struct AdaptSummary {
    /// The file written.
    pub out: PathBuf,
    /// The base model's validation (step 0).
    pub base: SelfCheck,
    /// The kept weights' validation (step 0 when nothing beat the base model).
    pub best: StepCheck,
    /// The last validation.
    pub last: StepCheck,
    /// Steps done at the end (all sessions).
    pub end_step: u64,
    /// Step the session started at.
    pub start_step: u64,
    /// Stopped by the stop flag; the work folder is kept for `resume`.
    pub interrupted: bool,
    /// Why the run ended before its budget, if it did (roll-backs spent).
    pub stopped_early: Option<String>,
    /// Roll-backs made.
    pub rollbacks: u32,
    /// Validate every this many steps (as resolved).
    pub val_every: u64,
    /// Mean seconds of a training step in this session (the first excluded when there are more).
    pub mean_step_s: f64,
    /// Seconds of the whole run, validation included (all sessions).
    pub elapsed_s: f64,
    /// The work folder (removed unless interrupted).
    pub work_dir: PathBuf,
}

/// `adapt.json`: what the work folder's checkpoint does not hold.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct AdaptState {
    format_version: u32,
    base: String,
    train_names: Vec<String>,
    val_names: Vec<String>,
    settings: AdaptSettings,
    base_check: SelfCheck,
    best: StepCheck,
    last: StepCheck,
    rollbacks: u32,
    /// Factor on `settings.lr` after the roll-backs.
    lr_factor: f64,
    /// Step of the last (re)start of Adam: the warm-up counts from it.
    restart_step: u64,
    val_every: u64,
    /// Steps done: the checkpoint `checkpoints/step-<step>` goes with this state.
    step: u64,
    elapsed_s: f64,
    /// The file of the best weights in the work folder.
    best_file: String,
}

/// The work folder of an output file: `W.safetensors` → `W.adapt`.
pub fn work_dir_for(out: &Path) -> PathBuf {
    out.with_extension("adapt")
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> TrainError + '_ {
    move |e| TrainError::io(path, e)
}

fn model_err(e: stereodnn_model::ModelError) -> TrainError {
    TrainError::Model(e.to_string())
}

fn json_err(e: serde_json::Error) -> TrainError {
    TrainError::Data(e.to_string())
}

/// The run's config for [`train_step`] and the checkpoints: built here, never read from a file
/// (the data sections only describe the footage; the pairs come in memory).
fn run_config(
    s: &AdaptSettings,
    net: &StereoNet,
    lidar: bool,
    lr: f64,
    work: &Path,
) -> Result<RunConfig, TrainError> {
    let c = net.config();
    let cfg = RunConfig {
        model: ModelSection {
            preset: c.preset.to_string(),
            max_disp: s.max_disp,
            init_weights: None,
            fused_first_layer: true,
            cost_volume: Some(c.cost_volume),
            difference_first_conv: false,
            readout: Readout::Full,
            max_disp_from_truth: None,
        },
        data: DataSection {
            train: DataSource::folder("<adapt: training pairs>"),
            val: Some(DataSource::folder("<adapt: validation pairs>")),
            val_max_samples: 16,
            mix: Vec::new(),
        },
        batch: BatchSection {
            size: 1,
            crop_width: s.crop_width,
            crop_height: s.crop_height,
            scale_min: 1.0,
            scale_max: 1.0,
            photometric: true,
            paper_preprocess: false,
        },
        loss: LossSection {
            preset: Some(if lidar { "lidar+photo" } else { "photo" }.into()),
            without_target: lidar.then(|| "photo".into()),
            ..LossSection::default()
        },
        optim: OptimSection {
            lr,
            schedule: "constant".into(),
            warmup_steps: s.warmup_steps,
            ..OptimSection::default()
        },
        run: RunSection {
            // The loop stops itself; the config only needs room for the warm-up.
            steps: 1 << 40,
            seed: s.seed,
            device: "cpu".into(),
            workers: 1,
            val_every: 0,
            checkpoint_every: 0,
            keep_checkpoints: KEEP_CHECKPOINTS,
            out: work.to_path_buf(),
            progress: false,
        },
    };
    cfg.validate()?;
    Ok(cfg)
}

/// Whether `c` may be kept at all: no worse consistency or coverage than the base model allows.
fn acceptable(c: &SelfCheck, base: &SelfCheck) -> bool {
    let lr_ok = match (c.lr_inconsistent_pct, base.lr_inconsistent_pct) {
        (Some(x), Some(b)) => x <= b + LR_SLACK_PCT,
        _ => true,
    };
    lr_ok && c.photometric_pixels as f64 >= MIN_COVERAGE * base.photometric_pixels as f64
}

/// What a validation means for the run.
#[derive(Debug, PartialEq)]
enum Verdict {
    Better,
    Same,
    Degraded(String),
}

fn verdict(c: &SelfCheck, best: &SelfCheck, base: &SelfCheck) -> Verdict {
    if !acceptable(c, base) {
        return Verdict::Degraded(format!(
            "{c} covering {} pixels, against the base model's {base} covering {}",
            c.photometric_pixels, base.photometric_pixels
        ));
    }
    if c.photometric < best.photometric {
        Verdict::Better
    } else if c.photometric > best.photometric * (1.0 + DEGRADE_TOLERANCE) {
        Verdict::Degraded(format!(
            "photometric {:.4} against the best {:.4}",
            c.photometric, best.photometric
        ))
    } else {
        Verdict::Same
    }
}

/// The metadata of the output: the network's, with the provenance.
fn provenance(
    net: &StereoNet,
    base: &BaseModel,
    data: &AdaptData,
    s: &AdaptSettings,
    state: &AdaptState,
    lidar: bool,
    interrupted: bool,
) -> Result<WeightsMeta, TrainError> {
    #[derive(Serialize)]
    struct Validation<'a> {
        base: &'a SelfCheck,
        kept: &'a StepCheck,
        held_back: bool,
    }
    let validation = Validation { base: &state.base_check, kept: &state.best, held_back: data.held_back };
    Ok(WeightsMeta::for_config(net.config())
        .with_extra(KEY_ADAPT_BASE, base.name.clone())
        .with_extra(KEY_ADAPT_SOURCE, data.source.clone())
        .with_extra(KEY_ADAPT_PAIRS, data.train.len().to_string())
        .with_extra(KEY_ADAPT_VAL_PAIRS, if data.held_back { data.val.len() } else { 0 }.to_string())
        .with_extra(KEY_ADAPT_STEPS, state.best.step.to_string())
        .with_extra(KEY_ADAPT_STEPS_RUN, state.step.to_string())
        .with_extra(KEY_ADAPT_LOSS, if lidar { "lidar+photo (photo without LIDAR)" } else { "photo" })
        .with_extra(KEY_ADAPT_SETTINGS, serde_json::to_string(s).map_err(json_err)?)
        .with_extra(KEY_ADAPT_VALIDATION, serde_json::to_string(&validation).map_err(json_err)?)
        .with_extra(KEY_ADAPT_INTERRUPTED, interrupted.to_string())
        .with_extra(weights::KEY_TRAIN_STEP, state.best.step.to_string()))
}

fn write_state(work: &Path, state: &AdaptState) -> Result<(), TrainError> {
    let json = serde_json::to_vec_pretty(state).map_err(json_err)?;
    Ok(stereodnn_io::atomic::write_atomic(&work.join(STATE_FILE), &json)?)
}

fn names(samples: &[StereoSample]) -> Vec<String> {
    samples.iter().map(|s| s.name.clone()).collect()
}

/// A line on stderr above the progress bar, shown also when the bar is hidden (a log file).
fn say(pb: &indicatif::ProgressBar, line: String) {
    pb.suspend(|| eprintln!("{line}"));
}

fn progress_message(loss: f32, state: &AdaptState) -> String {
    format!(
        "L {loss:.4} | val photo {:.4} (best {:.4} @ {}){}",
        state.last.check.photometric,
        state.best.check.photometric,
        state.best.step,
        if state.rollbacks > 0 { format!(", {} roll-back(s)", state.rollbacks) } else { String::new() }
    )
}

/// The work folder: created for a fresh run (a left-over one without a checkpoint is cleared;
/// one with a checkpoint is refused), required for a resumed one.
fn prepare_work_dir(work: &Path, out: &Path, resume: bool) -> Result<(), TrainError> {
    if out.is_dir() {
        return Err(TrainError::Option {
            option: "out".into(),
            reason: format!("{} is a folder, not a weights file", out.display()),
        });
    }
    let has_checkpoint = checkpoint::find_checkpoint(work).is_ok();
    if resume {
        if !has_checkpoint || !work.join(STATE_FILE).is_file() {
            return Err(TrainError::Checkpoint {
                path: work.to_path_buf(),
                reason: "no interrupted run to resume here".into(),
            });
        }
        return Ok(());
    }
    if has_checkpoint {
        return Err(TrainError::Option {
            option: "out".into(),
            reason: format!(
                "{} holds an interrupted run: pass --resume to continue it, or remove the folder",
                work.display()
            ),
        });
    }
    if work.exists() {
        std::fs::remove_dir_all(work).map_err(io(work))?;
    }
    std::fs::create_dir_all(work).map_err(io(work))
}

/// Adapts `base` to `data`; see the module documentation. Writes `opts.out` (atomically) unless it
/// fails, and leaves the work folder only when stopped (for `resume`).
pub fn adapt(
    base: &BaseModel,
    data: &AdaptData,
    settings: &AdaptSettings,
    opts: &AdaptOptions,
) -> Result<AdaptSummary, TrainError> {
    settings.validate()?;
    if data.train.is_empty() || data.val.is_empty() {
        return Err(TrainError::Data("no pairs to adapt on".into()));
    }
    let work = work_dir_for(&opts.out);
    let fresh = !opts.resume;
    prepare_work_dir(&work, &opts.out, opts.resume)?;
    let result = run(base, data, settings, opts, &work);
    match &result {
        Ok(s) if !s.interrupted => {
            let _ = std::fs::remove_dir_all(&work);
        }
        // A fresh run that failed before its first checkpoint leaves nothing behind.
        Err(_) if fresh && checkpoint::find_checkpoint(&work).is_err() => {
            let _ = std::fs::remove_dir_all(&work);
        }
        _ => {}
    }
    result
}

fn run(
    base: &BaseModel,
    data: &AdaptData,
    requested: &AdaptSettings,
    opts: &AdaptOptions,
    work: &Path,
) -> Result<AdaptSummary, TrainError> {
    let plain = device_from_name("cpu").map_err(model_err)?;
    let device = plain.clone().autodiff();
    stereodnn_model::train_ops::prepare_for_training();
    let lidar = data.train.iter().any(|s| s.lidar_left.is_some());
    let plain_meta = |net: &StereoNet| WeightsMeta::for_config(net.config());

    // The network, its Adam, the run's state and the best weights so far (safetensors bytes):
    // fresh from the base model, or the work folder's.
    let (mut net, mut optim, mut state, mut best_bytes) = if opts.resume {
        let path = work.join(STATE_FILE);
        let state: AdaptState = serde_json::from_slice(&std::fs::read(&path).map_err(io(&path))?)
            .map_err(|e| TrainError::Checkpoint { path: path.clone(), reason: e.to_string() })?;
        let mismatch = |reason: String| TrainError::Checkpoint { path: work.to_path_buf(), reason };
        if state.format_version != STATE_FORMAT {
            return Err(mismatch(format!(
                "state format {} (this build reads {STATE_FORMAT})",
                state.format_version
            )));
        }
        if state.base != base.name {
            return Err(mismatch(format!("was adapting {}, not {}", state.base, base.name)));
        }
        if state.train_names != names(&data.train) || state.val_names != names(&data.val) {
            return Err(mismatch("was adapting on other pairs".into()));
        }
        let best_path = work.join(&state.best_file);
        let best_bytes = std::fs::read(&best_path).map_err(io(&best_path))?;
        let dir = work.join(checkpoint::CHECKPOINTS_DIR).join(checkpoint::checkpoint_name(state.step));
        let (probe, _) = weights::from_bytes(&best_bytes, &plain, &best_path).map_err(model_err)?;
        let cfg = run_config(&state.settings, &probe, lidar, state.settings.lr * state.lr_factor, work)?;
        let ck = checkpoint::load_checkpoint(&dir, &device, optimizer(&cfg))?;
        let mut state = state;
        // Only the budget may change on resuming (to run longer); the rest stays the run's.
        state.settings.steps = requested.steps;
        state.settings.budget_s = requested.budget_s;
        (ck.net, ck.optim, state, best_bytes)
    } else {
        let (net, _) = weights::from_bytes(&base.bytes, &device, Path::new(&base.name)).map_err(model_err)?;
        let net = net
            .with_max_disp(requested.max_disp)
            .map_err(|e| TrainError::Option {
                option: "max-disp".into(),
                reason: format!("{}: {e}", base.name),
            })?
            .with_fused_first_layer(true);
        let bytes = weights::to_bytes(&net, &plain_meta(&net)).map_err(model_err)?;
        let t = Instant::now();
        let base_check = self_check(&bytes, &data.val, None)?;
        let first = StepCheck { step: 0, check: base_check };
        let state = AdaptState {
            format_version: STATE_FORMAT,
            base: base.name.clone(),
            train_names: names(&data.train),
            val_names: names(&data.val),
            settings: requested.clone(),
            base_check,
            best: first,
            last: first,
            rollbacks: 0,
            lr_factor: 1.0,
            restart_step: 0,
            val_every: requested.val_every.unwrap_or(0),
            step: 0,
            elapsed_s: t.elapsed().as_secs_f64(),
            best_file: best_file_name(0),
        };
        let cfg = run_config(requested, &net, lidar, requested.lr, work)?;
        (net, optimizer(&cfg), state, bytes)
    };
    let s = state.settings.clone();
    let mut cfg = run_config(&s, &net, lidar, s.lr * state.lr_factor, work)?;
    let start_step = state.step;
    // The first validation of this session times the check for the budget; a fresh run's is the
    // base model's, already counted in `elapsed_s`.
    let mut last_val_s = if opts.resume { 0.0 } else { state.elapsed_s };

    // Written in the order best weights, checkpoint, state: the state is the commit, and what it
    // names exists whenever it is read.
    let save = |net: &StereoNet,
                optim: &ModuleOptimizer,
                state: &mut AdaptState,
                cfg: &RunConfig,
                best: Option<&[u8]>|
     -> Result<(), TrainError> {
        if let Some(bytes) = best {
            state.best_file = best_file_name(state.best.step);
            stereodnn_io::atomic::write_atomic(&work.join(&state.best_file), bytes)?;
        }
        let st = TrainState {
            format_version: CHECKPOINT_FORMAT,
            step: state.step,
            seed: s.seed,
            data_next_step: state.step,
            lr: cfg.learning_rate(state.step.saturating_sub(state.restart_step)),
            best: None,
            elapsed_s: state.elapsed_s,
            preset: cfg.model.preset.clone(),
            max_disp: cfg.model.max_disp,
        };
        checkpoint::save_checkpoint(work, net, optim, &st, cfg, KEEP_CHECKPOINTS)?;
        write_state(work, state)?;
        // Older best weights are not named any more.
        for entry in std::fs::read_dir(work).map_err(io(work))?.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            if name.starts_with("best-") && name.ends_with(".safetensors") && name != state.best_file {
                let _ = std::fs::remove_file(entry.path());
            }
        }
        Ok(())
    };
    if !opts.resume {
        save(&net, &optim, &mut state, &cfg, Some(&best_bytes))?;
    }

    let train_set = Arc::new(
        InMemoryDataset::new("adapt", data.train.clone()).map_err(|e| TrainError::Data(e.to_string()))?,
    );
    let loader = BatchLoader::new(train_set, crate::data::batch_config(&cfg.batch), s.seed, 1)
        .map_err(|e| TrainError::Data(e.to_string()))?;
    let mut batches = loader.iter_from(state.step);

    let pb = stereodnn_io::progress::bar(s.steps.unwrap_or(state.step + 1), "adapt", opts.progress);
    pb.set_position(state.step);
    let (mut step_sum_s, mut steps_counted) = (0.0, 0u64);
    let mut interrupted = false;
    let mut stopped_early = None;

    loop {
        let mean_step_s = if steps_counted > 0 { step_sum_s / steps_counted as f64 } else { 0.0 };
        // The budget: steps, or time with room for one more step and a closing validation.
        let spent = |state: &AdaptState, step_s: f64| match s.steps {
            Some(n) => state.step >= n,
            None => state.elapsed_s + step_s + last_val_s > s.budget_s.unwrap_or(0.0),
        };
        if state.step > start_step && spent(&state, 0.0) || s.steps.is_some_and(|n| state.step >= n) {
            break;
        }
        if s.steps.is_none() && mean_step_s > 0.0 {
            let left = (s.budget_s.unwrap_or(0.0) - state.elapsed_s - last_val_s) / mean_step_s;
            pb.set_length(state.step + left.max(1.0) as u64);
        }

        let t0 = Instant::now();
        let batch = match batches.next() {
            Some(b) => b.map_err(|e| TrainError::Data(e.to_string()))?,
            None => return Err(TrainError::Data("the batch iterator ended".into())),
        };
        let tensors = batch_tensors(&batch, Target::Lidar, &device);
        let local_step = state.step - state.restart_step;
        let (next, values, _) = train_step(net, &mut optim, &tensors, &cfg, local_step, &device)?;
        net = next;
        state.step += 1;
        let step_s = t0.elapsed().as_secs_f64();
        state.elapsed_s += step_s;
        // The first step of a session is slower (allocation, caches): the mean leaves it out.
        if state.step > start_step + 1 {
            step_sum_s += step_s;
            steps_counted += 1;
        }
        pb.set_position(state.step);
        pb.set_message(progress_message(values.total, &state));

        if state.val_every == 0 {
            // Validation about a fifth of the time: every 4 × (validation time / step time) steps.
            state.val_every = ((4.0 * last_val_s / step_s.max(1e-3)).ceil() as u64).clamp(1, 1000);
        }
        let diverged = !values.total.is_finite();
        let budget_spent = spent(&state, if steps_counted > 0 { mean_step_s.max(step_s) } else { step_s });
        let stop = opts.stop.load(Ordering::SeqCst);
        if stop && !budget_spent && !diverged {
            interrupted = true;
            save(&net, &optim, &mut state, &cfg, None)?;
            break;
        }
        if !(diverged || budget_spent || state.step % state.val_every == 0) {
            continue;
        }

        let verdict = if diverged {
            Verdict::Degraded(format!("the loss became {}", values.total))
        } else {
            let t = Instant::now();
            let bytes = weights::to_bytes(&net, &plain_meta(&net)).map_err(model_err)?;
            let check = self_check(&bytes, &data.val, None)?;
            last_val_s = t.elapsed().as_secs_f64();
            state.elapsed_s += last_val_s;
            state.last = StepCheck { step: state.step, check };
            let v = verdict(&check, &state.best.check, &state.base_check);
            if v == Verdict::Better {
                best_bytes = bytes;
            }
            v
        };
        let mut new_best = None;
        match verdict {
            Verdict::Better => {
                state.best = state.last;
                new_best = Some(best_bytes.as_slice());
                say(&pb, format!("stereodnn: step {}: {} (best)", state.step, state.last.check));
            }
            Verdict::Same => say(&pb, format!("stereodnn: step {}: {}", state.step, state.last.check)),
            Verdict::Degraded(why) => {
                if state.rollbacks >= s.patience {
                    let line = format!(
                        "step {}: {why}; {} roll-back(s) spent, the best (step {}) is kept",
                        state.step, state.rollbacks, state.best.step
                    );
                    say(&pb, format!("stereodnn: {line}"));
                    stopped_early = Some(line);
                    break;
                }
                state.rollbacks += 1;
                state.lr_factor *= 0.5;
                state.restart_step = state.step;
                let (back, _) = weights::from_bytes(&best_bytes, &device, &work.join(&state.best_file))
                    .map_err(model_err)?;
                net = back;
                cfg = run_config(&s, &net, lidar, s.lr * state.lr_factor, work)?;
                optim = optimizer(&cfg);
                say(
                    &pb,
                    format!(
                        "stereodnn: step {}: {why}: back to step {}'s weights, learning rate {:.1e}",
                        state.step, state.best.step, cfg.optim.lr
                    ),
                );
            }
        }
        save(&net, &optim, &mut state, &cfg, new_best)?;
        if budget_spent || stop {
            interrupted = stop && !budget_spent;
            break;
        }
    }
    drop(batches);
    pb.finish_and_clear();

    let (best_net, _) =
        weights::from_bytes(&best_bytes, &plain, &work.join(&state.best_file)).map_err(model_err)?;
    let meta = provenance(&best_net, base, data, &s, &state, lidar, interrupted)?;
    let bytes = weights::to_bytes(&best_net, &meta).map_err(model_err)?;
    stereodnn_io::atomic::write_atomic(&opts.out, &bytes)?;
    Ok(AdaptSummary {
        out: opts.out.clone(),
        base: state.base_check,
        best: state.best,
        last: state.last,
        end_step: state.step,
        start_step,
        interrupted,
        stopped_early,
        rollbacks: state.rollbacks,
        val_every: state.val_every,
        mean_step_s: if steps_counted > 0 { step_sum_s / steps_counted as f64 } else { 0.0 },
        elapsed_s: state.elapsed_s,
        work_dir: work.to_path_buf(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    fn check(photometric: f64, pixels: u64, lr_pct: Option<f64>) -> SelfCheck {
        SelfCheck {
            photometric,
            photometric_pixels: pixels,
            lr_inconsistent_pct: lr_pct,
            lr_checked: 100,
            frames: 1,
        }
    }

    #[test]
    fn the_verdict_keeps_only_weights_within_the_consistency_and_coverage_limits() {
        let base = check(0.10, 1000, Some(10.0));
        let best = check(0.08, 1000, Some(9.0));
        assert_eq!(verdict(&check(0.07, 1000, Some(11.9)), &best, &base), Verdict::Better);
        // Within the tolerance of the best: neither kept nor a roll-back.
        assert_eq!(verdict(&check(0.0815, 1000, Some(9.0)), &best, &base), Verdict::Same);
        assert!(matches!(verdict(&check(0.0817, 1000, Some(9.0)), &best, &base), Verdict::Degraded(_)));
        // A lower image term bought with inconsistency or with fewer pixels checked is a degradation.
        assert!(matches!(verdict(&check(0.05, 1000, Some(12.1)), &best, &base), Verdict::Degraded(_)));
        assert!(matches!(verdict(&check(0.05, 940, Some(9.0)), &best, &base), Verdict::Degraded(_)));
        // Without a right view only the image term and the coverage count.
        let mono = check(0.10, 1000, None);
        assert_eq!(verdict(&check(0.09, 1000, None), &mono, &mono), Verdict::Better);
    }

    fn repo(path: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").join(path)
    }

    /// Bundled Aloe, and the shipped tiny model's bytes.
    fn aloe_and_tiny() -> (StereoSample, BaseModel) {
        let (l, r) = (repo("fixtures/aloe/left.png"), repo("fixtures/aloe/right.png"));
        let (left, right) = stereodnn_io::read_stereo_pair(&l, &r).unwrap().into_parts();
        let path = repo("models/tiny-synth-v6/weights.safetensors");
        let bytes = std::fs::read(&path).unwrap();
        (StereoSample::from_images("aloe", left, right), BaseModel { name: "tiny-synth-v6".into(), bytes })
    }

    fn quick(steps: u64) -> AdaptSettings {
        AdaptSettings {
            steps: Some(steps),
            budget_s: None,
            crop_width: 96,
            crop_height: 64,
            val_every: Some(1),
            ..AdaptSettings::defaults(320, 277, 16, 1.0)
        }
    }

    #[test]
    fn a_run_that_only_degrades_rolls_back_stops_and_hands_back_the_base_model() {
        let (pair, base) = aloe_and_tiny();
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("w.safetensors");
        let data =
            AdaptData { train: vec![pair.clone()], val: vec![pair], held_back: false, source: "aloe".into() };
        // A rate of 1 wrecks a trained network in one Adam step (every weight moves by ~1).
        let settings = AdaptSettings { lr: 1.0, warmup_steps: 0, patience: 1, ..quick(50) };
        let opts = AdaptOptions { out: out.clone(), ..AdaptOptions::default() };
        let s = adapt(&base, &data, &settings, &opts).unwrap();
        assert_eq!((s.rollbacks, s.best.step, s.end_step), (1, 0, 2), "{s:?}");
        assert!(s.stopped_early.is_some() && !s.interrupted);
        assert!(!s.work_dir.exists());
        // The file holds the base model's tensors (at the run's D), with the run's provenance.
        let device = Device::flex();
        let (kept, meta) = weights::load(&out, &device).unwrap();
        let (start, _) = weights::from_bytes(&base.bytes, &device, Path::new("base")).unwrap();
        assert_eq!(weights::named_tensors(&kept), weights::named_tensors(&start));
        assert_eq!(meta.max_disp, 16);
        assert_eq!(meta.extra[KEY_ADAPT_STEPS], "0");
        assert_eq!(meta.extra[KEY_ADAPT_STEPS_RUN], "2");
    }

    #[test]
    fn a_stopped_run_resumes_only_on_its_own_pairs() {
        let (pair, base) = aloe_and_tiny();
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("w.safetensors");
        let data = AdaptData {
            train: vec![pair.clone()],
            val: vec![pair.clone()],
            held_back: false,
            source: "aloe".into(),
        };
        let stop = Arc::new(AtomicBool::new(true));
        let opts = AdaptOptions { out: out.clone(), stop, ..AdaptOptions::default() };
        let s = adapt(&base, &data, &quick(10), &opts).unwrap();
        assert!(s.interrupted && s.end_step == 1 && s.work_dir.is_dir(), "{s:?}");
        assert!(out.is_file());
        // Another pair (the views swapped and mirrored: same size) is refused.
        let other = StereoSample::from_images("other", pair.right.mirrored(), pair.left.mirrored());
        let moved = AdaptData { train: vec![other.clone()], val: vec![other], ..data.clone() };
        let resume = AdaptOptions { out: out.clone(), resume: true, ..AdaptOptions::default() };
        let e = adapt(&base, &moved, &quick(3), &resume).unwrap_err();
        assert!(e.to_string().contains("other pairs"), "{e}");
        // Its own pairs continue from step 1 to the new budget.
        let s = adapt(&base, &data, &quick(3), &resume).unwrap();
        assert_eq!((s.start_step, s.end_step, s.interrupted), (1, 3, false));
        assert!(!s.work_dir.exists());
    }
}
