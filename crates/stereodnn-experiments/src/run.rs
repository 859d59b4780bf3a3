//! Running an experiment: train every arm with the same budget, score it on the same held-out set,
//! write `results.json`, `table.md`, `chart.png` (and `topdown.png` for mono-vs-stereo).

use crate::mono_train::train_mono;
use crate::paper::paper_d1_pct;
use crate::report::{chart_for, table_markdown};
use crate::results::{ArmResult, ExperimentResults};
use crate::score::Score;
use crate::spec::{arms, run_config, ArmModel, ExperimentConfig, ExperimentKind};
use crate::ExperimentError;
use burn::tensor::{Tensor, TensorData};
use std::path::Path;
use std::time::Instant;
use stereodnn_data::StereoSample;
use stereodnn_model::mono::MonoNetConfig;
use stereodnn_model::{device_from_name, weights, StereoNetConfig};
use stereodnn_train::checkpoint::WEIGHTS_FILE;
use stereodnn_train::trainer::{LogRecord, TrainOptions, LOG_FILE};

/// Results file name.
pub const RESULTS_FILE: &str = "results.json";
/// Table file name.
pub const TABLE_FILE: &str = "table.md";
/// Chart file name.
pub const CHART_FILE: &str = "chart.png";
/// Fig. 3-like picture of mono-vs-stereo.
pub const TOPDOWN_FILE: &str = "topdown.png";

fn machine() -> String {
    let cpus = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    format!("{cpus} CPU threads ({model}), Burn flex backend, f32")
}

fn budget(cfg: &ExperimentConfig) -> serde_json::Value {
    serde_json::json!({
        "steps": cfg.steps,
        "batch_size": cfg.batch_size,
        "crop": [cfg.crop_width, cfg.crop_height],
        "max_disp_px": cfg.max_disp,
        "lr": cfg.lr,
        "schedule": "cosine to 5 %",
        "seed": cfg.seed,
        "val_count": cfg.val_count,
        "supervision_target": cfg.supervision,
        "data": cfg.data,
        "stereo_preset": cfg.stereo_preset.to_string(),
        "mono_channels": cfg.mono_channels,
    })
}

fn last_train_loss(dir: &Path) -> Option<f32> {
    let text = std::fs::read_to_string(dir.join(LOG_FILE)).ok()?;
    text.lines().rev().find_map(|l| match serde_json::from_str::<LogRecord>(l) {
        Ok(LogRecord::Train { loss, .. }) => Some(loss.total),
        _ => None,
    })
}

fn left_prediction_of_stereo(
    weights_path: &Path,
    s: &StereoSample,
    arm: &str,
) -> Result<Vec<f32>, ExperimentError> {
    let merr = |e: &dyn std::fmt::Display| ExperimentError::Model { arm: arm.into(), reason: e.to_string() };
    let device = device_from_name("cpu").map_err(|e| merr(&e))?;
    let (net, _) = weights::load(weights_path, &device).map_err(|e| merr(&e))?;
    let t = |img: &stereodnn_core::ImageRgb| {
        Tensor::<4>::from_data(TensorData::new(img.data().to_vec(), [1, 3, s.height(), s.width()]), &device)
    };
    let pred = net.try_infer_left(t(&s.left), t(&s.right)).map_err(|e| merr(&e))?;
    pred.into_data().try_to_vec::<f32>().map_err(|e| merr(&format!("{e:?}")))
}

/// Runs the experiment of `cfg`; `log` receives one line per finished arm.
pub fn run_experiment(
    cfg: &ExperimentConfig,
    log: &mut dyn FnMut(&str),
) -> Result<ExperimentResults, ExperimentError> {
    let t_all = Instant::now();
    let out = &cfg.out;
    std::fs::create_dir_all(out).map_err(|e| ExperimentError::write(out, e))?;
    let selected: Vec<_> = arms(cfg.kind, cfg.stereo_preset)
        .into_iter()
        .filter(|a| cfg.only.is_empty() || cfg.only.iter().any(|o| a.name().contains(o.as_str())))
        .collect();
    if selected.is_empty() {
        return Err(ExperimentError::Config {
            key: "only".into(),
            reason: format!("{:?} selects none of the arms of {}", cfg.only, cfg.kind),
        });
    }
    let want_topdown = cfg.kind == ExperimentKind::MonoVsStereo;
    let mut shown: Option<StereoSample> = None;
    let mut predictions: Vec<(String, Vec<f32>)> = Vec::new();
    let mut results = Vec::new();
    for arm in &selected {
        let t0 = Instant::now();
        let name = arm.name();
        let rel = format!("runs/{}", arm.slug());
        let dir = out.join(&rel);
        if dir.exists() {
            std::fs::remove_dir_all(&dir).map_err(|e| ExperimentError::write(&dir, e))?;
        }
        let rc = run_config(cfg, arm, &dir)?;
        let train_err = |e| ExperimentError::Train { arm: name.clone(), source: e };
        if want_topdown && shown.is_none() {
            let (_, val) = stereodnn_train::data::open_datasets(&rc).map_err(train_err)?;
            shown = Some(val.get(0).map_err(|e| ExperimentError::Data(e.to_string()))?);
        }
        let (untrained, val, final_loss, step_s, params) = match arm.model {
            ArmModel::Stereo(p) => {
                let opts = TrainOptions { progress: Some(cfg.progress), ..TrainOptions::default() };
                let s = stereodnn_train::train(&rc, &opts).map_err(train_err)?;
                let (first, last) = match (s.first_val, s.last_val) {
                    (Some(a), Some(b)) => (a, b),
                    _ => {
                        return Err(ExperimentError::Model {
                            arm: name.clone(),
                            reason: "no validation was run".into(),
                        })
                    }
                };
                if let (Some(sample), Some(ck)) = (&shown, &s.last_checkpoint) {
                    predictions.push((
                        name.to_uppercase(),
                        left_prediction_of_stereo(&ck.join(WEIGHTS_FILE), sample, &name)?,
                    ));
                }
                let params = StereoNetConfig::preset(p, cfg.max_disp)
                    .layer_table()
                    .map_err(|e| ExperimentError::Model { arm: name.clone(), reason: e.to_string() })?
                    .param_count();
                (Score::from(first), Score::from(last), last_train_loss(&dir), s.mean_time.step_s, params)
            }
            ArmModel::Mono => {
                let mono = MonoNetConfig { max_disp: cfg.max_disp, channels: cfg.mono_channels };
                let (net, s, _) = train_mono(&rc, &mono, &name)?;
                if let Some(sample) = &shown {
                    let merr = |e: String| ExperimentError::Model { arm: name.clone(), reason: e };
                    let device = device_from_name("cpu").map_err(|e| merr(e.to_string()))?;
                    let data =
                        TensorData::new(sample.left.data().to_vec(), [1, 3, sample.height(), sample.width()]);
                    let o = net
                        .try_forward(Tensor::<4>::from_data(data, &device))
                        .map_err(|e| merr(e.to_string()))?;
                    let pred =
                        o.left_px.into_data().try_to_vec::<f32>().map_err(|e| merr(format!("{e:?}")))?;
                    predictions.push((name.to_uppercase(), pred));
                }
                (s.first_val, s.last_val, Some(s.last_loss.total), s.step_s, mono.param_count())
            }
        };
        if !cfg.keep_weights {
            for p in [
                dir.join(stereodnn_train::checkpoint::CHECKPOINTS_DIR),
                dir.join(stereodnn_train::trainer::BEST_WEIGHTS),
            ] {
                if p.is_dir() {
                    std::fs::remove_dir_all(&p).map_err(|e| ExperimentError::write(&p, e))?;
                } else if p.is_file() {
                    std::fs::remove_file(&p).map_err(|e| ExperimentError::write(&p, e))?;
                }
            }
        }
        let r = ArmResult {
            name: name.clone(),
            model: arm.model.name(),
            loss: arm.loss.name().into(),
            params,
            untrained,
            val,
            final_loss,
            step_s,
            wall_s: t0.elapsed().as_secs_f64(),
            paper_d1_pct: paper_d1_pct(arm),
            run_dir: rel,
        };
        log(&format!(
            "{name}: D1-all {:.2} % (untrained {:.2} %), EPE {:.3} px, {:.3} s/step, {:.0} s",
            r.val.d1_pct, r.untrained.d1_pct, r.val.epe_px, r.step_s, r.wall_s
        ));
        results.push(r);
    }
    let mut topdown = None;
    if let Some(sample) = &shown {
        let path = out.join(TOPDOWN_FILE);
        crate::topdown::write_comparison(&path, sample, &predictions, cfg.max_disp as f32)?;
        topdown = Some(TOPDOWN_FILE.to_string());
    }
    let res = ExperimentResults {
        experiment: cfg.kind,
        budget: budget(cfg),
        machine: machine(),
        arms: results,
        total_s: t_all.elapsed().as_secs_f64(),
        topdown,
    };
    write_outputs(out, &res)?;
    Ok(res)
}

/// Writes `results.json`, `table.md` and `chart.png` of `res` into `out`.
pub fn write_outputs(out: &Path, res: &ExperimentResults) -> Result<(), ExperimentError> {
    let json_path = out.join(RESULTS_FILE);
    let json = serde_json::to_vec_pretty(res).map_err(|e| ExperimentError::write(&json_path, e))?;
    stereodnn_io::atomic::write_atomic(&json_path, &json)
        .map_err(|e| ExperimentError::write(&json_path, e))?;
    let table_path = out.join(TABLE_FILE);
    stereodnn_io::atomic::write_atomic(&table_path, table_markdown(res).as_bytes())
        .map_err(|e| ExperimentError::write(&table_path, e))?;
    stereodnn_viz::chart::write_chart(&out.join(CHART_FILE), &chart_for(res))
        .map_err(|e| ExperimentError::write(&out.join(CHART_FILE), e))
}
