//! Training the monocular baseline (`stereodnn_model::mono`): the trainer's data path, loss
//! (`stereodnn_train::loss::semi_supervised_loss`, fed with the mono network's left and right
//! disparities) and Adam (`stereodnn_train::trainer::optimizer`), in a short loop of its own because
//! the trainer drives a `StereoNet`.
//!
//! Checkpoints follow the trainer's layout and rules (`stereodnn_train::checkpoint`): every
//! `run.checkpoint_every` steps and after the last one, `checkpoints/step-…/` holds `mono.bpk`
//! (the network's record, which keeps the parameter ids the Adam moments are keyed by),
//! `optimizer.bpk` and `state.json`, written into a temporary folder and renamed; `latest` names
//! the newest. A run whose folder holds one continues from it, exactly as if never stopped: a
//! batch is a function of `(seed, step)` and the loop draws no other random numbers.

use crate::score::{score, Score};
use crate::ExperimentError;
use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;
use stereodnn_data::BatchLoader;
use stereodnn_model::mono::{MonoNet, MonoNetConfig};
use stereodnn_train::checkpoint::{
    begin_checkpoint, commit_checkpoint, find_checkpoint, list_checkpoints, CHECKPOINTS_DIR,
};
use stereodnn_train::data::{batch_config, batch_tensors, open_datasets, SharedDataset};
use stereodnn_train::loss::{semi_supervised_loss, LossInputs, LossValues};
use stereodnn_train::plot::{write_plot, Curves, COLOURS};
use stereodnn_train::trainer::{optimizer, training_device};
use stereodnn_train::RunConfig;

/// Version of the mono checkpoint's `state.json`.
pub const MONO_CHECKPOINT_FORMAT: u32 = 1;
/// The network's record inside a mono checkpoint.
pub const MONO_WEIGHTS_FILE: &str = "mono.bpk";
const OPTIMIZER_FILE: &str = "optimizer.bpk";
const STATE_FILE: &str = "state.json";
const LOG_FILE: &str = "train.jsonl";

/// What a mono run did.
#[derive(Clone, Debug)]
pub struct MonoSummary {
    /// Score of the untrained network.
    pub first_val: Score,
    /// Score after the last step (`None` when stopped before it).
    pub last_val: Option<Score>,
    /// Loss of the last step (`None` when this session ran no step).
    pub last_loss: Option<LossValues>,
    /// Mean seconds per step over all sessions (the run's first step excluded when there are several).
    pub step_s: f64,
    /// Steps done.
    pub end_step: u64,
    /// Stopped by the stop flag before the last step.
    pub interrupted: bool,
}

/// `state.json` of a mono checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct MonoState {
    format_version: u32,
    /// Steps done (the next step to run).
    step: u64,
    seed: u64,
    max_disp: usize,
    channels: usize,
    /// The untrained network's score (measured once, before step 1).
    first_val: Score,
    /// Sum and count of the step times that enter the mean.
    step_s_sum: f64,
    step_s_counted: u64,
    /// Loss of the last step done.
    last_loss: Option<LossValues>,
}

#[derive(Serialize)]
struct LogLine<'a> {
    kind: &'a str,
    step: u64,
    lr: f64,
    loss: &'a LossValues,
    step_s: f64,
}

fn err(arm: &str, e: impl std::fmt::Display) -> ExperimentError {
    ExperimentError::Model { arm: arm.into(), reason: e.to_string() }
}

/// Scores a mono network (a validation copy on a plain device) on `val`.
pub fn score_mono(
    net: &MonoNet,
    val: &dyn stereodnn_data::StereoDataset,
    device: &Device,
    arm: &str,
) -> Result<Score, ExperimentError> {
    score(val, |s| predict_mono(net, &s.left, device, arm))
}

/// The left disparity (px, row-major) the mono network `net` predicts from `left`.
pub fn predict_mono(
    net: &MonoNet,
    left: &stereodnn_core::ImageRgb,
    device: &Device,
    arm: &str,
) -> Result<Vec<f32>, ExperimentError> {
    let (w, h) = (left.width(), left.height());
    let t = Tensor::<4>::from_data(TensorData::new(left.data().to_vec(), [1, 3, h, w]), device);
    let out = net.try_forward(t).map_err(|e| err(arm, e))?;
    out.left_px.into_data().try_to_vec::<f32>().map_err(|e| err(arm, format!("{e:?}")))
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> ExperimentError + '_ {
    move |e| ExperimentError::write(path, e)
}

fn sync_file(path: &Path) -> Result<(), ExperimentError> {
    std::fs::OpenOptions::new().read(true).open(path).and_then(|f| f.sync_all()).map_err(io_err(path))
}

/// Writes a checkpoint of step `state.step` under `out/checkpoints` (temporary folder, then
/// rename, then `latest`), keeping only the newest.
fn save_checkpoint(
    out: &Path,
    net: &MonoNet,
    optim: &ModuleOptimizer,
    state: &MonoState,
    arm: &str,
) -> Result<PathBuf, ExperimentError> {
    let root = out.join(CHECKPOINTS_DIR);
    let ck_err = |e: stereodnn_train::TrainError| ExperimentError::Train { arm: arm.into(), source: e };
    let (name, tmp) = begin_checkpoint(&root, state.step).map_err(ck_err)?;
    let weights = tmp.join(MONO_WEIGHTS_FILE);
    net.clone().save_file(&weights).map_err(|e| err(arm, format!("saving {}: {e}", weights.display())))?;
    sync_file(&weights)?;
    let optim_path = tmp.join(OPTIMIZER_FILE);
    optim.save(&optim_path).map_err(|e| err(arm, format!("saving {}: {e}", optim_path.display())))?;
    sync_file(&optim_path)?;
    let state_path = tmp.join(STATE_FILE);
    let json = serde_json::to_vec_pretty(state).map_err(|e| ExperimentError::write(&state_path, e))?;
    stereodnn_io::atomic::write_atomic(&state_path, &json)
        .map_err(|e| ExperimentError::write(&state_path, e))?;
    let dest = commit_checkpoint(&root, &name, &tmp).map_err(ck_err)?;
    for (step, dir) in list_checkpoints(&root).map_err(ck_err)? {
        if step != state.step {
            std::fs::remove_dir_all(&dir).map_err(io_err(&dir))?;
        }
    }
    Ok(dest)
}

/// The checkpoint a run in `out` continues from, if it has one.
fn load_checkpoint(
    out: &Path,
    mono: &MonoNetConfig,
    seed: u64,
    device: &Device,
    optim: ModuleOptimizer,
    arm: &str,
) -> Result<Option<(MonoNet, ModuleOptimizer, MonoState)>, ExperimentError> {
    if !out.join(CHECKPOINTS_DIR).is_dir() {
        return Ok(None);
    }
    let Ok(dir) = find_checkpoint(out) else { return Ok(None) };
    let state_path = dir.join(STATE_FILE);
    let bad = |reason: String| err(arm, format!("checkpoint {}: {reason}", dir.display()));
    let bytes = std::fs::read(&state_path).map_err(|e| bad(e.to_string()))?;
    let state: MonoState = serde_json::from_slice(&bytes).map_err(|e| bad(e.to_string()))?;
    if state.format_version != MONO_CHECKPOINT_FORMAT {
        return Err(bad(format!(
            "format version {} (this build reads {MONO_CHECKPOINT_FORMAT})",
            state.format_version
        )));
    }
    if (state.seed, state.max_disp, state.channels) != (seed, mono.max_disp, mono.channels) {
        return Err(bad(format!(
            "holds seed {}, D = {}, {} channels; the run asks for seed {seed}, D = {}, {} channels",
            state.seed, state.max_disp, state.channels, mono.max_disp, mono.channels
        )));
    }
    let net = mono
        .try_init(device)
        .map_err(|e| err(arm, e))?
        .try_load_file(dir.join(MONO_WEIGHTS_FILE))
        .map_err(|e| bad(e.to_string()))?;
    let optim = optim.load(dir.join(OPTIMIZER_FILE)).map_err(|e| bad(e.to_string()))?;
    Ok(Some((net, optim, state)))
}

/// The log lines of steps up to `keep_until` (a resumed run rewrites what came after its
/// checkpoint) and their total losses.
fn kept_log(path: &Path, keep_until: u64) -> (String, Vec<(f64, f64)>) {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let mut kept = String::new();
    let mut total = Vec::new();
    for line in text.lines() {
        let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else { continue };
        let Some(step) = v["step"].as_u64() else { continue };
        if step <= keep_until {
            kept.push_str(line);
            kept.push('\n');
            if let Some(t) = v["loss"]["total"].as_f64() {
                total.push((step as f64, t));
            }
        }
    }
    (kept, total)
}

/// Trains the mono network of `mono` with the data, loss, optimiser, steps, seed and checkpoint
/// interval of `cfg`, continuing from the checkpoint in `cfg.run.out` when there is one; writes
/// `train.jsonl` and `curves.png` there. `stop` ends the run after the current step with a
/// checkpoint. Returns the trained network (validation copy on the plain device), its summary and
/// the held-out set.
pub fn train_mono(
    cfg: &RunConfig,
    mono: &MonoNetConfig,
    arm: &str,
    stop: &AtomicBool,
) -> Result<(MonoNet, MonoSummary, SharedDataset), ExperimentError> {
    let train_err = |e| ExperimentError::Train { arm: arm.into(), source: e };
    cfg.validate().map_err(train_err)?;
    let out = &cfg.run.out;
    std::fs::create_dir_all(out).map_err(|e| ExperimentError::write(out, e))?;
    let device = training_device(cfg).map_err(train_err)?;
    let plain = stereodnn_model::device_from_name(&cfg.run.device).map_err(|e| err(arm, e))?;
    let weights = cfg.loss_weights().map_err(train_err)?;
    let (train_set, val_set) = open_datasets(cfg).map_err(train_err)?;
    let loader = BatchLoader::new(train_set, batch_config(&cfg.batch), cfg.run.seed, cfg.run.workers)
        .map_err(|e| ExperimentError::Data(e.to_string()))?;
    let target = cfg.loss.target();

    let (mut net, mut optim, mut state) =
        match load_checkpoint(out, mono, cfg.run.seed, &device, optimizer(cfg), arm)? {
            Some(resumed) => resumed,
            None => {
                device.seed(cfg.run.seed);
                let mut net = mono.try_init(&device).map_err(|e| err(arm, e))?;
                if let Some(start) = &cfg.model.init_weights {
                    // A common start (`ExperimentConfig::starts`): a mono.bpk of the same channels.
                    net = net
                        .try_load_file(start)
                        .map_err(|e| err(arm, format!("start {}: {e}", start.display())))?;
                }
                let first_val = score_mono(&net.valid(), val_set.as_ref(), &plain, arm)?;
                let state = MonoState {
                    format_version: MONO_CHECKPOINT_FORMAT,
                    step: 0,
                    seed: cfg.run.seed,
                    max_disp: mono.max_disp,
                    channels: mono.channels,
                    first_val,
                    step_s_sum: 0.0,
                    step_s_counted: 0,
                    last_loss: None,
                };
                (net, optimizer(cfg), state)
            }
        };
    let start_step = state.step;

    let log_path = out.join(LOG_FILE);
    let (kept, mut total) = kept_log(&log_path, start_step);
    stereodnn_io::atomic::write_atomic(&log_path, kept.as_bytes())
        .map_err(|e| ExperimentError::write(&log_path, e))?;
    let mut log = std::fs::OpenOptions::new()
        .append(true)
        .open(&log_path)
        .map_err(|e| ExperimentError::write(&log_path, e))?;
    let mut batches = loader.iter_from(start_step);
    let mut interrupted = false;
    while state.step < cfg.run.steps {
        let step = state.step;
        let t0 = Instant::now();
        let batch = batches
            .next()
            .ok_or_else(|| ExperimentError::Data("the batch iterator ended".into()))?
            .map_err(|e| ExperimentError::Data(e.to_string()))?;
        let b = batch_tensors(&batch, target, &device);
        let pred = net.try_forward(b.left.clone()).map_err(|e| err(arm, e))?;
        let inputs = LossInputs {
            left: b.left,
            right: b.right,
            disp_left_px: pred.left_px,
            disp_right_px: Some(pred.right_px),
            target_left: b.target_left,
            target_right: b.target_right,
            max_disp_px: cfg.model.max_disp as f32,
            photo_scales: cfg.loss.photo_scales(),
        };
        let terms = semi_supervised_loss(&inputs, &weights);
        let values = terms.values();
        if !values.total.is_finite() {
            return Err(ExperimentError::Train {
                arm: arm.into(),
                source: stereodnn_train::TrainError::Diverged { step: step + 1, value: values.total },
            });
        }
        let lr = cfg.learning_rate(step);
        let grads = GradientsParams::from_grads(terms.total.backward(), &net);
        net = optim.step(lr, net, grads);
        let step_s = t0.elapsed().as_secs_f64();
        if step > 0 || cfg.run.steps == 1 {
            state.step_s_sum += step_s;
            state.step_s_counted += 1;
        }
        let line =
            serde_json::to_string(&LogLine { kind: "train", step: step + 1, lr, loss: &values, step_s })
                .map_err(|e| ExperimentError::write(&log_path, e))?;
        writeln!(log, "{line}").map_err(|e| ExperimentError::write(&log_path, e))?;
        total.push(((step + 1) as f64, f64::from(values.total)));
        state.step = step + 1;
        state.last_loss = Some(values);
        let last = state.step == cfg.run.steps;
        let every = cfg.run.checkpoint_every;
        let stopping = stop.load(Ordering::SeqCst);
        if last || stopping || (every > 0 && state.step % every == 0) {
            log.sync_all().map_err(|e| ExperimentError::write(&log_path, e))?;
            save_checkpoint(out, &net, &optim, &state, arm)?;
        }
        if stopping && !last {
            interrupted = true;
            break;
        }
    }
    drop(batches);
    let valid = net.valid();
    let last_val = if interrupted { None } else { Some(score_mono(&valid, val_set.as_ref(), &plain, arm)?) };
    let mut val_epe = vec![(0.0, state.first_val.epe_px)];
    let mut val_d1 = vec![(0.0, state.first_val.d1_pct)];
    if let Some(v) = last_val {
        val_epe.push((cfg.run.steps as f64, v.epe_px));
        val_d1.push((cfg.run.steps as f64, v.d1_pct));
    }
    let curves = Curves { train: vec![("total".into(), COLOURS[0], total)], val_epe, val_d1 };
    write_plot(&out.join("curves.png"), &curves).map_err(train_err)?;
    let summary = MonoSummary {
        first_val: state.first_val,
        last_val,
        last_loss: state.last_loss,
        step_s: if state.step_s_counted > 0 { state.step_s_sum / state.step_s_counted as f64 } else { 0.0 },
        end_step: state.step,
        interrupted,
    };
    Ok((valid, summary, val_set))
}
