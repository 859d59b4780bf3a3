//! Training the monocular baseline (`stereodnn_model::mono`): the trainer's data path, loss
//! (`stereodnn_train::loss::semi_supervised_loss`, fed with the mono network's left and right
//! disparities) and Adam (`stereodnn_train::trainer::optimizer`), in a short loop of its own because
//! the trainer drives a `StereoNet`.

use crate::score::{score, Score};
use crate::ExperimentError;
use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use serde::Serialize;
use std::io::Write;
use std::time::Instant;
use stereodnn_data::BatchLoader;
use stereodnn_model::mono::{MonoNet, MonoNetConfig};
use stereodnn_train::data::{batch_config, batch_tensors, open_datasets, SharedDataset};
use stereodnn_train::loss::{semi_supervised_loss, LossInputs, LossValues};
use stereodnn_train::plot::{write_plot, Curves, COLOURS};
use stereodnn_train::trainer::{optimizer, training_device};
use stereodnn_train::RunConfig;

/// What a mono run did.
#[derive(Clone, Debug)]
pub struct MonoSummary {
    /// Score of the untrained network.
    pub first_val: Score,
    /// Score after the last step.
    pub last_val: Score,
    /// Loss of the last step.
    pub last_loss: LossValues,
    /// Mean seconds per step (the first step excluded when there are several).
    pub step_s: f64,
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
    score(val, |s| {
        let (w, h) = (s.width(), s.height());
        let left = Tensor::<4>::from_data(TensorData::new(s.left.data().to_vec(), [1, 3, h, w]), device);
        let out = net.try_forward(left).map_err(|e| err(arm, e))?;
        out.left_px.into_data().try_to_vec::<f32>().map_err(|e| err(arm, format!("{e:?}")))
    })
}

/// Trains the mono network of `mono` with the data, loss, optimiser, steps and seed of `cfg`; writes
/// `train.jsonl` and `curves.png` to `cfg.run.out`. Returns the trained network (validation copy on the
/// plain device), its summary and the held-out set.
pub fn train_mono(
    cfg: &RunConfig,
    mono: &MonoNetConfig,
    arm: &str,
) -> Result<(MonoNet, MonoSummary, SharedDataset), ExperimentError> {
    let train_err = |e| ExperimentError::Train { arm: arm.into(), source: e };
    cfg.validate().map_err(train_err)?;
    let out = &cfg.run.out;
    std::fs::create_dir_all(out).map_err(|e| ExperimentError::write(out, e))?;
    let device = training_device(cfg).map_err(train_err)?;
    let plain = stereodnn_model::device_from_name(&cfg.run.device).map_err(|e| err(arm, e))?;
    device.seed(cfg.run.seed);
    let mut net = mono.try_init(&device).map_err(|e| err(arm, e))?;
    let mut optim = optimizer(cfg);
    let weights = cfg.loss_weights().map_err(train_err)?;
    let (train_set, val_set) = open_datasets(cfg).map_err(train_err)?;
    let loader = BatchLoader::new(train_set, batch_config(&cfg.batch), cfg.run.seed, cfg.run.workers)
        .map_err(|e| ExperimentError::Data(e.to_string()))?;
    let target = cfg.loss.target();
    let first_val = score_mono(&net.valid(), val_set.as_ref(), &plain, arm)?;

    let log_path = out.join("train.jsonl");
    let mut log = std::fs::File::create(&log_path).map_err(|e| ExperimentError::write(&log_path, e))?;
    let mut total = Vec::new();
    let mut last_loss = None;
    let (mut sum_s, mut counted) = (0f64, 0u64);
    let mut batches = loader.iter_from(0);
    for step in 0..cfg.run.steps {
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
            sum_s += step_s;
            counted += 1;
        }
        let line =
            serde_json::to_string(&LogLine { kind: "train", step: step + 1, lr, loss: &values, step_s })
                .map_err(|e| ExperimentError::write(&log_path, e))?;
        writeln!(log, "{line}").map_err(|e| ExperimentError::write(&log_path, e))?;
        total.push(((step + 1) as f64, f64::from(values.total)));
        last_loss = Some(values);
    }
    drop(batches);
    let valid = net.valid();
    let last_val = score_mono(&valid, val_set.as_ref(), &plain, arm)?;
    let curves = Curves {
        train: vec![("total".into(), COLOURS[0], total)],
        val_epe: vec![(0.0, first_val.epe_px), (cfg.run.steps as f64, last_val.epe_px)],
        val_d1: vec![(0.0, first_val.d1_pct), (cfg.run.steps as f64, last_val.d1_pct)],
    };
    write_plot(&out.join("curves.png"), &curves).map_err(train_err)?;
    let summary = MonoSummary {
        first_val,
        last_val,
        last_loss: last_loss.ok_or_else(|| err(arm, "no step was run"))?,
        step_s: if counted > 0 { sum_s / counted as f64 } else { 0.0 },
    };
    Ok((valid, summary, val_set))
}
