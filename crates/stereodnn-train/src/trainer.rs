//! The training loop: batches → forward (both views) → loss (Eq. 1–5) → backward → Adam, with a
//! progress bar, a JSONL log of every term and stage time, validation at intervals, a curves PNG,
//! atomic checkpoints, best-so-far weights and exact resumption (see [`crate::checkpoint`]).

use crate::checkpoint::{self, BestRecord, TrainState, CHECKPOINT_FORMAT};
use crate::config::RunConfig;
use crate::data::{batch_config, batch_tensors, open_datasets};
use crate::loss::{semi_supervised_loss, LossInputs, LossValues};
use crate::plot::{write_plot, Curves, COLOURS};
use crate::validate::{validate, ValMetrics};
use crate::TrainError;
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::Device;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;
use stereodnn_data::BatchLoader;
use stereodnn_model::{device_from_name, weights, Preset, StereoNet, StereoNetConfig, WeightsMeta};

/// Name of the log inside the run directory.
pub const LOG_FILE: &str = "train.jsonl";
/// Name of the curves plot inside the run directory.
pub const PLOT_FILE: &str = "curves.png";
/// Best weights by validation D1, inside the run directory.
pub const BEST_WEIGHTS: &str = "best.safetensors";

/// Seconds spent in each stage of one step (means when aggregated).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StageTimes {
    /// Waiting for the batch and uploading it.
    pub data_s: f64,
    /// Network forward, both views.
    pub forward_s: f64,
    /// Loss terms (warps, SSIM, …) and reading them back.
    pub loss_s: f64,
    /// Backward pass.
    pub backward_s: f64,
    /// Gradient collection and the Adam update.
    pub optim_s: f64,
    /// The whole step.
    pub step_s: f64,
}

impl StageTimes {
    fn add(&mut self, o: &StageTimes) {
        self.data_s += o.data_s;
        self.forward_s += o.forward_s;
        self.loss_s += o.loss_s;
        self.backward_s += o.backward_s;
        self.optim_s += o.optim_s;
        self.step_s += o.step_s;
    }

    fn scaled(&self, f: f64) -> StageTimes {
        StageTimes {
            data_s: self.data_s * f,
            forward_s: self.forward_s * f,
            loss_s: self.loss_s * f,
            backward_s: self.backward_s * f,
            optim_s: self.optim_s * f,
            step_s: self.step_s * f,
        }
    }
}

/// One line of `train.jsonl`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum LogRecord {
    /// A training step; `step` counts the steps done including this one.
    Train {
        /// Steps done.
        step: u64,
        /// Learning rate used.
        lr: f64,
        /// The loss terms.
        loss: LossValues,
        /// Stage times of this step.
        time: StageTimes,
        /// Training wall-clock seconds so far (all sessions).
        elapsed_s: f64,
        /// The D this step ran at, where `model.max_disp_from_truth` chose it.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        max_disp: Option<usize>,
    },
    /// A validation after `step` steps.
    Val {
        /// Steps done.
        step: u64,
        /// The metrics.
        metrics: ValMetrics,
        /// Whether these are the best weights so far (saved to `best.safetensors`).
        best: bool,
    },
}

impl LogRecord {
    fn step(&self) -> u64 {
        match self {
            LogRecord::Train { step, .. } | LogRecord::Val { step, .. } => *step,
        }
    }
}

/// How a run is driven (what is not in the config).
#[derive(Clone, Debug, Default)]
pub struct TrainOptions {
    /// Continue from this checkpoint (a checkpoint, a `checkpoints` folder or a run directory).
    pub resume: Option<PathBuf>,
    /// Set (e.g. by a Ctrl-C handler) to stop after the current step, saving a checkpoint.
    pub stop: Arc<AtomicBool>,
    /// Override `run.progress`.
    pub progress: Option<bool>,
}

/// What a run did.
#[derive(Clone, Debug)]
pub struct TrainSummary {
    /// The run directory.
    pub out_dir: PathBuf,
    /// Step the session started at (0, or the resumed checkpoint's).
    pub start_step: u64,
    /// Steps done at the end.
    pub end_step: u64,
    /// Stopped by the stop flag before `run.steps`.
    pub interrupted: bool,
    /// Validation before this session's first step (fresh runs only: the untrained network).
    pub first_val: Option<ValMetrics>,
    /// The last validation of this session (a stop between validations does not validate).
    pub last_val: Option<ValMetrics>,
    /// The step `last_val` was measured at.
    pub last_val_step: u64,
    /// Best validation of the run.
    pub best: Option<BestRecord>,
    /// The last checkpoint written.
    pub last_checkpoint: Option<PathBuf>,
    /// Mean stage times of this session's steps (the first step excluded when there are several).
    pub mean_time: StageTimes,
}

/// The config saved in a checkpoint, with `overrides` applied (for `--resume` without `--config`).
pub fn resume_config(resume: &Path, overrides: &[String]) -> Result<RunConfig, TrainError> {
    let dir = checkpoint::find_checkpoint(resume)?;
    RunConfig::load(&dir.join("config.toml"), overrides)
}

/// A fresh Adam of the run's settings.
pub fn optimizer(cfg: &RunConfig) -> ModuleOptimizer {
    AdamConfig::new()
        .with_beta_1(cfg.optim.beta1)
        .with_beta_2(cfg.optim.beta2)
        .with_epsilon(cfg.optim.epsilon)
        .init()
}

/// The training device of `cfg` (autodiff enabled).
pub fn training_device(cfg: &RunConfig) -> Result<Device, TrainError> {
    Ok(device_from_name(&cfg.run.device).map_err(|e| TrainError::Model(e.to_string()))?.autodiff())
}

/// The network of `cfg`, randomly initialised from `run.seed` or read from `model.init_weights`.
pub fn initial_network(cfg: &RunConfig, device: &Device) -> Result<StereoNet, TrainError> {
    let preset: Preset = cfg.model.preset.parse().map_err(|e: stereodnn_core::CoreError| {
        TrainError::Config { key: "model.preset".into(), reason: e.to_string() }
    })?;
    let mut config = StereoNetConfig::preset(preset, cfg.model.max_disp)
        .with_fused_first_layer(cfg.model.fused_first_layer);
    if let Some(kind) = cfg.model.cost_volume {
        config.cost_volume = kind;
    }
    let model_err = |e: stereodnn_model::ModelError| TrainError::Model(e.to_string());
    let fresh_first_conv = |net: StereoNet| {
        if cfg.model.difference_first_conv {
            net.with_difference_first_conv().map_err(|e| TrainError::Config {
                key: "model.difference_first_conv".into(),
                reason: e.to_string(),
            })
        } else {
            Ok(net)
        }
    };
    let Some(path) = &cfg.model.init_weights else {
        device.seed(cfg.run.seed);
        return fresh_first_conv(config.try_init(device).map_err(model_err)?);
    };
    let (net, meta) = weights::load(path, device).map_err(model_err)?;
    if meta.preset != preset {
        return Err(TrainError::Config {
            key: "model.init_weights".into(),
            reason: format!(
                "{} holds {} with D = {}, the config asks for {} with D = {}",
                path.display(),
                meta.preset,
                meta.max_disp,
                preset,
                cfg.model.max_disp
            ),
        });
    }
    // Soft-argmax weights do not depend on D: a run may start from weights trained at another D
    // (a curriculum from small, cheap steps); `with_max_disp` refuses it for ML-argmax.
    let net = net
        .with_max_disp(cfg.model.max_disp)
        .map_err(|e| TrainError::Config {
            key: "model.init_weights".into(),
            reason: format!("{}: {e}", path.display()),
        })?
        .with_fused_first_layer(cfg.model.fused_first_layer);
    if net.config().cost_volume == config.cost_volume {
        return Ok(net);
    }
    // A warm start across cost volumes: fresh first 3D conv, the rest from the file.
    device.seed(cfg.run.seed);
    let fresh = config.try_init(device).map_err(model_err)?;
    fresh_first_conv(fresh.warm_started_from(net).map_err(model_err)?)
}

fn sync(device: &Device) {
    // Stage times need the device to have finished (flex is eager; CUDA is not).
    let _ = device.sync();
}

/// One optimisation step on `batch` at the learning rate of step `step` (0-based), only on the
/// first 3D conv while the config says so (`optim.first_conv_only_steps`); returns the updated
/// network, the loss values and stage times (data time left 0 for the caller).
pub fn train_step(
    net: StereoNet,
    optim: &mut ModuleOptimizer,
    batch: &crate::data::BatchTensors,
    cfg: &RunConfig,
    step: u64,
    device: &Device,
) -> Result<(StereoNet, LossValues, StageTimes), TrainError> {
    let (lr, first_conv_only) = (cfg.learning_rate(step), cfg.first_conv_only(step));
    let weights = if batch.target_left.is_none() && batch.target_right.is_none() {
        cfg.loss_weights_without_target()?
    } else {
        cfg.loss_weights()?
    };
    let mut t = StageTimes::default();
    let t0 = Instant::now();
    let out = net
        .try_forward_with(batch.left.clone(), batch.right.clone(), cfg.model.readout)
        .map_err(|e| TrainError::Model(e.to_string()))?;
    sync(device);
    t.forward_s = t0.elapsed().as_secs_f64();

    let t1 = Instant::now();
    let inputs = LossInputs {
        left: batch.left.clone(),
        right: batch.right.clone(),
        disp_left_px: out.left_px,
        disp_right_px: out.right_px,
        target_left: batch.target_left.clone(),
        target_right: batch.target_right.clone(),
        max_disp_px: cfg.model.max_disp as f32,
        photo_scales: cfg.loss.photo_scales(),
    };
    let terms = semi_supervised_loss(&inputs, &weights);
    let values = terms.values();
    t.loss_s = t1.elapsed().as_secs_f64();

    let t2 = Instant::now();
    let grads = terms.total.backward();
    sync(device);
    t.backward_s = t2.elapsed().as_secs_f64();

    let t3 = Instant::now();
    let grads = if first_conv_only {
        let mut grads = grads;
        GradientsParams::from_module(&mut grads, net.matching.first_conv())
    } else {
        GradientsParams::from_grads(grads, &net)
    };
    let net = optim.step(lr, net, grads);
    sync(device);
    t.optim_s = t3.elapsed().as_secs_f64();
    t.step_s = t.forward_s + t.loss_s + t.backward_s + t.optim_s;
    Ok((net, values, t))
}

fn read_log(path: &Path) -> Vec<LogRecord> {
    // A line cut by a kill is dropped.
    std::fs::read_to_string(path)
        .map(|text| text.lines().filter_map(|l| serde_json::from_str(l).ok()).collect())
        .unwrap_or_default()
}

fn curves_from(records: &[LogRecord]) -> Curves {
    let mut total = Vec::new();
    let (mut image, mut lidar, mut lr, mut smooth) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut c = Curves::default();
    for r in records {
        match r {
            LogRecord::Train { step, loss, .. } => {
                let x = *step as f64;
                total.push((x, f64::from(loss.total)));
                image.push((x, f64::from(loss.image)));
                smooth.push((x, f64::from(loss.smooth)));
                if let Some(v) = loss.lidar {
                    lidar.push((x, f64::from(v)));
                }
                if let Some(v) = loss.lr {
                    lr.push((x, f64::from(v)));
                }
            }
            LogRecord::Val { step, metrics, .. } => {
                c.val_epe.push((*step as f64, metrics.epe_px));
                c.val_d1.push((*step as f64, metrics.d1_pct));
            }
        }
    }
    c.train = vec![
        ("total".into(), COLOURS[0], total),
        ("image".into(), COLOURS[1], image),
        ("lidar".into(), COLOURS[2], lidar),
        ("lr".into(), COLOURS[3], lr),
        ("smooth".into(), COLOURS[4], smooth),
    ];
    c
}

struct Log {
    path: PathBuf,
    file: std::fs::File,
    records: Vec<LogRecord>,
}

impl Log {
    /// Opens the log, keeping only records up to `keep_until` steps (a resumed run rewrites what
    /// came after its checkpoint).
    fn open(path: &Path, keep_until: Option<u64>) -> Result<Self, TrainError> {
        let records: Vec<LogRecord> = match keep_until {
            Some(s) => read_log(path).into_iter().filter(|r| r.step() <= s).collect(),
            None => Vec::new(),
        };
        let mut text = String::new();
        for r in &records {
            text.push_str(&serde_json::to_string(r).map_err(|e| TrainError::Data(e.to_string()))?);
            text.push('\n');
        }
        stereodnn_io::atomic::write_atomic(path, text.as_bytes())?;
        let file =
            std::fs::OpenOptions::new().append(true).open(path).map_err(|e| TrainError::io(path, e))?;
        Ok(Self { path: path.to_path_buf(), file, records })
    }

    fn push(&mut self, r: LogRecord) -> Result<(), TrainError> {
        let mut line = serde_json::to_string(&r).map_err(|e| TrainError::Data(e.to_string()))?;
        line.push('\n');
        self.file.write_all(line.as_bytes()).map_err(|e| TrainError::io(&self.path, e))?;
        self.records.push(r);
        Ok(())
    }
}

fn progress_bar(total: u64, start: u64, show: bool) -> indicatif::ProgressBar {
    let pb = stereodnn_io::progress::bar(total, "train", show);
    pb.set_position(start);
    pb.reset_eta();
    pb
}

fn fmt_terms(v: &LossValues) -> String {
    let mut s = format!("L {:.4} img {:.4}", v.total, v.image);
    if let Some(x) = v.lidar {
        s.push_str(&format!(" lidar {x:.4}"));
    }
    if let Some(x) = v.lr {
        s.push_str(&format!(" lr {x:.4}"));
    }
    s.push_str(&format!(" ds {:.4}", v.smooth));
    s
}

fn is_better(m: &ValMetrics, best: &Option<BestRecord>) -> bool {
    match best {
        None => true,
        Some(b) => m.d1_pct < b.d1_pct || (m.d1_pct == b.d1_pct && m.epe_px < b.epe_px),
    }
}

fn save_best(out: &Path, net: &StereoNet, step: u64, m: &ValMetrics) -> Result<BestRecord, TrainError> {
    let meta = WeightsMeta::for_config(net.config())
        .with_extra(weights::KEY_TRAIN_STEP, step.to_string())
        .with_extra("stereodnn.train.val_d1_pct", format!("{:.4}", m.d1_pct))
        .with_extra("stereodnn.train.val_epe_px", format!("{:.4}", m.epe_px));
    weights::save(net, out.join(BEST_WEIGHTS), &meta).map_err(|e| TrainError::Model(e.to_string()))?;
    let best = BestRecord { step, d1_pct: m.d1_pct, epe_px: m.epe_px };
    let json = serde_json::to_vec_pretty(&best).map_err(|e| TrainError::Data(e.to_string()))?;
    stereodnn_io::atomic::write_atomic(&out.join("best.json"), &json)?;
    Ok(best)
}

/// The network, optimizer and state a run starts from: the checkpoint of `opts.resume` (which
/// must be of the same network and seed), or fresh ones (refused where `out` already holds
/// checkpoints, so a run is never silently restarted over its own history).
fn starting_point(
    cfg: &RunConfig,
    opts: &TrainOptions,
    out: &Path,
    device: &Device,
) -> Result<(StereoNet, ModuleOptimizer, TrainState), TrainError> {
    Ok(match &opts.resume {
        Some(path) => {
            let dir = checkpoint::find_checkpoint(path)?;
            let ck = checkpoint::load_checkpoint(&dir, device, optimizer(cfg))?;
            if ck.state.preset != cfg.model.preset || ck.state.max_disp != cfg.model.max_disp {
                return Err(TrainError::Checkpoint {
                    path: dir,
                    reason: format!(
                        "holds {} with D = {}, the config asks for {} with D = {}",
                        ck.state.preset, ck.state.max_disp, cfg.model.preset, cfg.model.max_disp
                    ),
                });
            }
            if ck.state.seed != cfg.run.seed {
                return Err(TrainError::Checkpoint {
                    path: dir,
                    reason: format!(
                        "was trained with seed {}, the config says {}",
                        ck.state.seed, cfg.run.seed
                    ),
                });
            }
            (ck.net, ck.optim, ck.state)
        }
        None => {
            if !checkpoint::list_checkpoints(&out.join(checkpoint::CHECKPOINTS_DIR))?.is_empty() {
                return Err(TrainError::Config {
                    key: "run.out".into(),
                    reason: format!(
                        "{} already holds checkpoints: resume it or choose another output",
                        out.display()
                    ),
                });
            }
            let net = initial_network(cfg, device)?;
            (net, optimizer(cfg), state_at(cfg, 0, cfg.learning_rate(0), None, 0.0))
        }
    })
}

/// The state saved with a checkpoint at `step` (the data stream resumes where the step count is).
fn state_at(cfg: &RunConfig, step: u64, lr: f64, best: Option<BestRecord>, elapsed_s: f64) -> TrainState {
    TrainState {
        format_version: CHECKPOINT_FORMAT,
        step,
        seed: cfg.run.seed,
        data_next_step: step,
        lr,
        best,
        elapsed_s,
        preset: cfg.model.preset.clone(),
        max_disp: cfg.model.max_disp,
    }
}

/// Runs (or continues) a training run; see the module documentation.
pub fn train(cfg: &RunConfig, opts: &TrainOptions) -> Result<TrainSummary, TrainError> {
    cfg.validate()?;
    let out = cfg.run.out.clone();
    std::fs::create_dir_all(&out).map_err(|e| TrainError::io(&out, e))?;
    let device = training_device(cfg)?;
    let plain = device_from_name(&cfg.run.device).map_err(|e| TrainError::Model(e.to_string()))?;
    stereodnn_model::train_ops::prepare_for_training();

    let (mut net, mut optim, state) = starting_point(cfg, opts, &out, &device)?;
    let start_step = state.step;
    let mut best = state.best;
    stereodnn_io::atomic::write_atomic(&out.join("config.toml"), cfg.to_toml_string()?.as_bytes())?;
    let mut log = Log::open(&out.join(LOG_FILE), opts.resume.as_ref().map(|_| start_step))?;

    let (train_set, val_set) = open_datasets(cfg)?;
    let loader = BatchLoader::new(train_set, batch_config(&cfg.batch), cfg.run.seed, cfg.run.workers)
        .map_err(|e| TrainError::Data(e.to_string()))?;
    let target = cfg.loss.target();

    let run_validation =
        |net: &StereoNet| validate(&net.valid(), val_set.as_ref(), &plain, cfg.model.readout);
    let mut first_val = None;
    let mut last_val = None;
    let mut last_val_step = 0;
    if opts.resume.is_none() {
        let m = run_validation(&net)?;
        first_val = Some(m);
        last_val = Some(m);
        log.push(LogRecord::Val { step: 0, metrics: m, best: false })?;
    }

    let show = opts.progress.unwrap_or(cfg.run.progress);
    let pb = progress_bar(cfg.run.steps, start_step, show);
    let mut batches = loader.iter_from(start_step);
    let mut sum = StageTimes::default();
    let mut counted = 0u64;
    let mut elapsed_s = state.elapsed_s;
    let mut last_checkpoint = None;
    let mut step = start_step;
    let mut interrupted = false;
    let mut plot_dirty = false;

    let save = |net: &StereoNet, optim: &ModuleOptimizer, step: u64, lr: f64, best, elapsed_s| {
        let st = state_at(cfg, step, lr, best, elapsed_s);
        checkpoint::save_checkpoint(&out, net, optim, &st, cfg, cfg.run.keep_checkpoints)
    };

    while step < cfg.run.steps {
        let t0 = Instant::now();
        let batch = match batches.next() {
            Some(b) => b.map_err(|e| TrainError::Data(e.to_string()))?,
            None => return Err(TrainError::Data("the batch iterator ended".into())),
        };
        let tensors = batch_tensors(&batch, target, &device);
        let data_s = t0.elapsed().as_secs_f64();
        let lr = cfg.learning_rate(step);
        let run_d = cfg.model.max_disp;
        let step_d = cfg
            .model
            .max_disp_from_truth
            .map(|range| crate::data::step_max_disp(&batch, target, range, run_d, cfg.run.seed, step));
        let at_d = |net: StereoNet, d: usize| {
            if net.config().max_disp == d {
                return Ok(net);
            }
            net.with_max_disp(d).map_err(|e| TrainError::Model(e.to_string()))
        };
        let (next, values, mut times) =
            train_step(at_d(net, step_d.unwrap_or(run_d))?, &mut optim, &tensors, cfg, step, &device)?;
        // Validation, checkpoints and the next step's default see the run's D.
        net = at_d(next, run_d)?;
        times.data_s = data_s;
        times.step_s += data_s;
        step += 1;
        elapsed_s += times.step_s;
        if !values.total.is_finite() {
            return Err(TrainError::Diverged { step, value: values.total });
        }
        if step > start_step + 1 || cfg.run.steps - start_step == 1 {
            sum.add(&times);
            counted += 1;
        }
        log.push(LogRecord::Train { step, lr, loss: values, time: times, elapsed_s, max_disp: step_d })?;
        pb.set_position(step);
        pb.set_message(fmt_terms(&values));
        plot_dirty = true;

        let stop = opts.stop.load(Ordering::SeqCst);
        let last = step == cfg.run.steps;
        if (cfg.run.val_every > 0 && step % cfg.run.val_every == 0) || last {
            let m = run_validation(&net)?;
            last_val = Some(m);
            last_val_step = step;
            let better = is_better(&m, &best);
            if better {
                best = Some(save_best(&out, &net, step, &m)?);
            }
            log.push(LogRecord::Val { step, metrics: m, best: better })?;
            pb.println(format!(
                "step {step}: val EPE {:.3} px, D1 {:.2} %{}",
                m.epe_px,
                m.d1_pct,
                if better { " (best)" } else { "" }
            ));
            write_plot(&out.join(PLOT_FILE), &curves_from(&log.records))?;
            plot_dirty = false;
        }
        if (cfg.run.checkpoint_every > 0 && step % cfg.run.checkpoint_every == 0) || last || stop {
            last_checkpoint = Some(save(&net, &optim, step, lr, best, elapsed_s)?);
        }
        if stop && !last {
            interrupted = true;
            pb.println(format!("interrupted: checkpoint written at step {step}"));
            break;
        }
    }
    drop(batches);
    pb.finish_and_clear();
    if plot_dirty {
        write_plot(&out.join(PLOT_FILE), &curves_from(&log.records))?;
    }
    Ok(TrainSummary {
        out_dir: out,
        start_step,
        end_step: step,
        interrupted,
        first_val,
        last_val,
        last_val_step,
        best,
        last_checkpoint,
        mean_time: if counted > 0 { sum.scaled(1.0 / counted as f64) } else { sum },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small synthetic run: tiny preset, D = 16, 48×32 crops of 64×32 pairs.
    pub(crate) fn small_config(out: &Path, steps: u64) -> RunConfig {
        let text = format!(
            r#"
[model]
preset = "tiny"
max_disp = 16

[data.train]
kind = "synthetic"
count = 32
width = 64
height = 32
seed = 1

[data.val]
kind = "synthetic"
count = 4
width = 64
height = 32
seed = 1001

[batch]
size = 1
crop_width = 48
crop_height = 32

[loss]
preset = "lidar+photo"

[optim]
lr = 2e-3
schedule = "cosine"
min_factor = 0.1

[run]
steps = {steps}
seed = 7
workers = 1
val_every = 0
checkpoint_every = 0
progress = false
out = "{}"
"#,
            out.display()
        );
        RunConfig::from_toml_str(&text).unwrap()
    }

    fn tiny_config(out: &Path, steps: u64, checkpoint_every: u64) -> RunConfig {
        small_config(out, steps)
            .with_overrides(&[
                "model.max_disp=8".into(),
                "data.train.width=64".into(),
                "data.train.height=32".into(),
                "data.train.count=8".into(),
                "data.val.width=64".into(),
                "data.val.height=32".into(),
                "data.val.count=1".into(),
                "batch.crop_width=48".into(),
                "batch.crop_height=32".into(),
                "batch.size=2".into(),
                format!("run.checkpoint_every={checkpoint_every}"),
                "run.val_every=2".into(),
                "run.keep_checkpoints=10".into(),
            ])
            .unwrap()
    }

    fn weights_of(path: &Path) -> Vec<stereodnn_model::weights::NamedTensor> {
        let (net, _) = weights::load(path, &Device::flex()).unwrap();
        weights::named_tensors(&net)
    }

    #[test]
    fn difference_first_conv_starts_only_a_new_first_conv() {
        let dir = tempfile::tempdir().unwrap();
        let device = Device::flex().autodiff();
        let first = |net: &StereoNet| net.matching.first_conv().weight.val();
        // Halves of the first conv's input channels: reference features, then the other view's.
        let halves = |net: &StereoNet| {
            let w = first(net);
            let f = w.dims()[1] / 2;
            (w.clone().narrow(1, 0, f), w.narrow(1, f, f))
        };
        let base = tiny_config(dir.path(), 1, 0);
        let corr_cfg = base.with_overrides(&["model.cost_volume=\"correlation\"".into()]).unwrap();
        let corr = initial_network(&corr_cfg, &device).unwrap();
        let corr_path = dir.path().join("corr.safetensors");
        weights::save(&corr, &corr_path, &WeightsMeta::for_config(corr.config())).unwrap();
        let init = format!("model.init_weights={}", crate::config::toml_string(&corr_path.to_string_lossy()));

        // Warm start across volumes: the new first conv is a difference, the rest is loaded.
        let warm_cfg = base.with_overrides(&[init, "model.difference_first_conv=true".into()]).unwrap();
        let warm = initial_network(&warm_cfg, &device).unwrap();
        assert!(first(&warm).is_require_grad(), "the new first conv must train");
        let (reference, other) = halves(&warm);
        assert_eq!((reference.clone() + other).abs().max().into_scalar::<f32>(), 0.0);
        assert!(reference.abs().max().into_scalar::<f32>() > 0.0);
        let tower = |n: &StereoNet| n.features.conv1.weight.val();
        assert_eq!((tower(&warm) - tower(&corr)).abs().max().into_scalar::<f32>(), 0.0);

        // Weights that bring their own first conv keep it: the flag must not undo training.
        let concat_path = dir.path().join("concat.safetensors");
        let trained = initial_network(&base, &device).unwrap();
        weights::save(&trained, &concat_path, &WeightsMeta::for_config(trained.config())).unwrap();
        let init =
            format!("model.init_weights={}", crate::config::toml_string(&concat_path.to_string_lossy()));
        let same_cfg = base.with_overrides(&[init, "model.difference_first_conv=true".into()]).unwrap();
        let loaded = initial_network(&same_cfg, &device).unwrap();
        assert_eq!((first(&loaded) - first(&trained)).abs().max().into_scalar::<f32>(), 0.0);
        let (reference, other) = halves(&loaded);
        assert!((reference + other).abs().max().into_scalar::<f32>() > 0.0);
    }

    #[test]
    fn first_conv_only_steps_train_the_first_3d_conv_alone() {
        let (dir, init_dir) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        // The run starts from weights on file, so that the start is known exactly.
        let base = tiny_config(dir.path(), 2, 1);
        let net = initial_network(&base, &Device::flex()).unwrap();
        let init = init_dir.path().join("start.safetensors");
        weights::save(&net, &init, &WeightsMeta::for_config(net.config())).unwrap();
        let cfg = base
            .with_overrides(&[
                "optim.first_conv_only_steps=1".into(),
                "optim.first_conv_only_lr=5e-3".into(),
                format!("model.init_weights={}", crate::config::toml_string(&init.to_string_lossy())),
            ])
            .unwrap();
        assert_eq!(cfg.learning_rate(0), 5e-3);
        assert!(cfg.first_conv_only(0) && !cfg.first_conv_only(1));
        assert!(cfg.learning_rate(1) < 2e-3, "the run's own schedule after the warm-up");
        let first_shape = net.matching.first_conv().weight.val().dims().to_vec();
        let start = weights_of(&init);
        train(&cfg, &TrainOptions::default()).unwrap();
        let at = |s| {
            weights_of(
                &dir.path()
                    .join("checkpoints")
                    .join(checkpoint::checkpoint_name(s))
                    .join("weights.safetensors"),
            )
        };
        let changed = |a: &[weights::NamedTensor], b: &[weights::NamedTensor]| -> Vec<(String, Vec<usize>)> {
            a.iter().zip(b).filter(|(x, y)| x.2 != y.2).map(|(x, _)| (x.0.clone(), x.1.clone())).collect()
        };
        // Step 1: the first 3D conv (its weight; its bias too where the gradient reaches it), nothing else.
        let one = changed(&start, &at(1));
        assert!(one.iter().any(|(_, shape)| *shape == first_shape), "{one:?}");
        assert!(one.len() <= 2, "only the first 3D conv may move in step 1: {one:?}");
        // Step 2: the whole network.
        let two = changed(&at(1), &at(2));
        assert!(two.len() > 10, "{} tensors moved in step 2", two.len());
        let refused = tiny_config(dir.path(), 2, 1).with_overrides(&["optim.first_conv_only_steps=2".into()]);
        assert!(refused.unwrap_err().to_string().contains("first_conv_only_steps"));
    }

    #[test]
    fn resumed_run_ends_with_the_same_weights_as_an_uninterrupted_one() {
        let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let cfg_a = tiny_config(a.path(), 6, 3);
        let sa = train(&cfg_a, &TrainOptions::default()).unwrap();
        assert_eq!(sa.end_step, 6);
        // Run b: resume a's step-3 checkpoint into another directory.
        let mut cfg_b = cfg_a.clone();
        cfg_b.run.out = b.path().to_path_buf();
        let ck3 = a.path().join("checkpoints").join(checkpoint::checkpoint_name(3));
        let opts = TrainOptions { resume: Some(ck3), ..Default::default() };
        let sb = train(&cfg_b, &opts).unwrap();
        assert_eq!((sb.start_step, sb.end_step), (3, 6));
        let last =
            |d: &Path| d.join("checkpoints").join(checkpoint::checkpoint_name(6)).join("weights.safetensors");
        let (wa, wb) = (weights_of(&last(a.path())), weights_of(&last(b.path())));
        assert_eq!(wa.len(), wb.len());
        for ((na, _, va), (nb, _, vb)) in wa.iter().zip(&wb) {
            assert_eq!(na, nb);
            assert!(va == vb, "tensor {na} differs after resuming");
        }
        // The weights moved at all between step 3 and 6 (the comparison is not vacuous).
        let w3 = weights_of(
            &a.path().join("checkpoints").join(checkpoint::checkpoint_name(3)).join("weights.safetensors"),
        );
        assert!(w3.iter().zip(&wa).any(|(x, y)| x.2 != y.2));
        // The resumed log has every step once.
        let steps: Vec<u64> = read_log(&b.path().join(LOG_FILE))
            .iter()
            .filter_map(|r| if let LogRecord::Train { step, .. } = r { Some(*step) } else { None })
            .collect();
        assert_eq!(steps, vec![4, 5, 6]);
        // A fresh run refuses to write over a directory with checkpoints.
        assert!(matches!(train(&cfg_a, &TrainOptions::default()), Err(TrainError::Config { .. })));
    }

    #[test]
    fn steps_run_at_the_d_of_their_truth_and_the_run_keeps_its_own() {
        let dir = tempfile::tempdir().unwrap();
        // Frames rendered at 256×128 for D = 32 and loaded at a quarter: truth below 8 px, so
        // every step's D is 16, half the run's.
        let cfg = tiny_config(dir.path(), 4, 4)
            .with_overrides(&[
                "model.max_disp=32".into(),
                "model.max_disp_from_truth=[1.0, 1.0]".into(),
                "data.train.width=256".into(),
                "data.train.height=128".into(),
                "data.train.scale=0.25".into(),
            ])
            .unwrap();
        let s = train(&cfg, &TrainOptions::default()).unwrap();
        assert_eq!(s.end_step, 4);
        let ds: Vec<usize> = read_log(&dir.path().join(LOG_FILE))
            .iter()
            .filter_map(|r| {
                if let LogRecord::Train { max_disp, .. } = r {
                    Some(max_disp.unwrap())
                } else {
                    None
                }
            })
            .collect();
        assert_eq!(ds, vec![16; 4]);
        // The checkpoint's network is the run's: D = 32.
        let ck =
            dir.path().join("checkpoints").join(checkpoint::checkpoint_name(4)).join("weights.safetensors");
        let (net, meta) = weights::load(&ck, &Device::flex()).unwrap();
        assert_eq!((net.config().max_disp, meta.max_disp), (32, 32));
        // Without the setting no step records a D of its own.
        let plain = tempfile::tempdir().unwrap();
        train(&tiny_config(plain.path(), 1, 0), &TrainOptions::default()).unwrap();
        assert!(read_log(&plain.path().join(LOG_FILE))
            .iter()
            .all(|r| !matches!(r, LogRecord::Train { max_disp: Some(_), .. })));
    }

    #[test]
    fn the_stop_flag_saves_a_checkpoint_and_returns() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = tiny_config(dir.path(), 50, 0);
        let opts = TrainOptions::default();
        opts.stop.store(true, Ordering::SeqCst);
        let s = train(&cfg, &opts).unwrap();
        assert!(s.interrupted);
        assert_eq!(s.end_step, 1);
        // The one validation is the untrained network's, and is reported as step 0's.
        assert_eq!(s.last_val_step, 0);
        assert_eq!(s.last_val, s.first_val);
        let ck = checkpoint::find_checkpoint(dir.path()).unwrap();
        assert!(ck.ends_with(checkpoint::checkpoint_name(1)));
        // Resuming with a different preset is refused.
        let other = cfg.with_overrides(&["model.preset=small".into()]).unwrap();
        let opts = TrainOptions { resume: Some(dir.path().to_path_buf()), ..Default::default() };
        assert!(matches!(train(&other, &opts), Err(TrainError::Checkpoint { .. })));
    }

    /// Steps of the short run. A step of `tiny` at 48×32, D = 16 costs 0.13–0.3 s on 2 cores (the
    /// network's backward pass is 75 % of it), so a few hundred steps would not fit in a test; the
    /// validation EPE falls by half within 20 steps of this run (4.42 → 2.16 px, 1.77 px at 60).
    const STEPS: u64 = 60;

    #[test]
    fn short_cpu_run_lowers_validation_epe_by_at_least_30_percent() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = small_config(dir.path(), STEPS);
        let t = Instant::now();
        let s = train(&cfg, &TrainOptions::default()).unwrap();
        let (first, last) = (s.first_val.unwrap(), s.last_val.unwrap());
        assert_eq!(s.last_val_step, STEPS);
        eprintln!(
            "EPE {:.3} -> {:.3} px, D1 {:.1} -> {:.1} %, {:.1} s, step {:?}",
            first.epe_px,
            last.epe_px,
            first.d1_pct,
            last.d1_pct,
            t.elapsed().as_secs_f64(),
            s.mean_time
        );
        assert_eq!(s.end_step, STEPS);
        assert!(last.epe_px <= 0.7 * first.epe_px, "EPE {} -> {}", first.epe_px, last.epe_px);
        assert!(dir.path().join(BEST_WEIGHTS).is_file());
        assert!(dir.path().join(PLOT_FILE).is_file());
        let log = read_log(&dir.path().join(LOG_FILE));
        assert_eq!(log.iter().filter(|r| matches!(r, LogRecord::Train { .. })).count(), STEPS as usize);
    }

    /// Two 96×64 textured pairs without truth, `NAME_left.png` / `NAME_right.png`, the right view
    /// the left shifted by 3 px.
    fn write_photo_only_folder(dir: &Path) {
        let (w, h) = (96usize, 64usize);
        let mut state = 12345u32;
        for name in ["a", "b"] {
            let texture: Vec<u8> = (0..(w + 3) * h)
                .map(|_| {
                    state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                    (state >> 24) as u8
                })
                .collect();
            let view = |x0: usize| -> Vec<u8> {
                let t = &texture;
                (0..h).flat_map(|y| (0..w).flat_map(move |x| [t[y * (w + 3) + x + x0]; 3])).collect()
            };
            stereodnn_io::image_io::write_rgb_png(&dir.join(format!("{name}_left.png")), w, h, &view(3))
                .unwrap();
            stereodnn_io::image_io::write_rgb_png(&dir.join(format!("{name}_right.png")), w, h, &view(0))
                .unwrap();
        }
    }

    #[test]
    fn a_mixed_run_trains_photo_only_pairs_with_the_without_target_weights() {
        let (out, real) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        write_photo_only_folder(real.path());
        let mut cfg = tiny_config(out.path(), 12, 0)
            .with_overrides(&[
                "batch.size=1".into(),
                "loss.without_target=\"photo\"".into(),
                "loss.without_target_scale=0.5".into(),
            ])
            .unwrap();
        // 8 synthetic pairs + 2 real pairs at half size (48×32, the crop) shown 4 times: 16 a epoch.
        cfg.data.mix.push(crate::config::DataSource {
            cache: Some(true),
            scale: Some(0.5),
            repeat: Some(4),
            ..crate::config::DataSource::folder(real.path())
        });
        cfg.validate().unwrap();
        let (train_set, _) = crate::data::open_datasets(&cfg).unwrap();
        assert_eq!(train_set.len(), 8 + 2 * 4);
        let real_sample = train_set.get(8).unwrap();
        assert_eq!((real_sample.width(), real_sample.height()), (48, 32));
        assert!(real_sample.disp_left.is_none() && real_sample.lidar_left.is_none());

        train(&cfg, &TrainOptions::default()).unwrap();
        let (mut photo_only, mut supervised) = (0, 0);
        for r in read_log(&out.path().join(LOG_FILE)) {
            let LogRecord::Train { loss, .. } = r else { continue };
            let lr = loss.lr.unwrap_or(0.0);
            let expect = match loss.lidar {
                // `photo` (λ1 = λ3 = 1, λ4 = 0.1) times without_target_scale.
                None => {
                    photo_only += 1;
                    0.5 * (loss.image + lr + 0.1 * loss.smooth)
                }
                // `lidar+photo`: λ1 = 0.01, λ2 = 1, λ3 = λ4 = 0.1.
                Some(l) => {
                    supervised += 1;
                    0.01 * loss.image + l + 0.1 * lr + 0.1 * loss.smooth
                }
            };
            assert!((loss.total - expect).abs() <= 1e-4 * expect.abs().max(1.0), "{loss:?}");
        }
        assert!(photo_only > 0 && supervised > 0, "{photo_only} photo-only, {supervised} supervised steps");
    }
}
