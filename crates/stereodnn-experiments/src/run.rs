//! Running an experiment: train every arm with the same budget, once per seed, score it on the same
//! held-out set (and the real pairs, when given), write `results.json`, `table.md`, `chart.png` (and
//! `topdown.png` for mono-vs-stereo).
//!
//! A run survives being killed. The options are stored in `OUT/experiment.json` (a rerun with
//! other options is refused); each arm × seed writes its scores to `<run_dir>/result.json`
//! (atomically) when it is done, and a rerun skips it; an arm killed half-way continues from its
//! last checkpoint, bit-exactly (the trainer's resume; the mono loop's own checkpoints). Seeds run
//! in the outer loop, so the first seed's whole table exists before the second seed starts.

use crate::mono_train::{predict_mono, train_mono};
use crate::options::store_or_check;
use crate::paper::paper_d1_pct;
use crate::real::{load_pairs, read_sgbm_json, score_dense, score_stereo_weights, LoadedPair, RealScores};
use crate::report::{chart_for, table_markdown};
use crate::results::{summarize, ArmResult, ExperimentResults};
use crate::score::Score;
use crate::spec::{arms, run_config, Arm, ArmModel, ExperimentConfig, ExperimentKind};
use crate::ExperimentError;
use burn::tensor::{Tensor, TensorData};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Instant;
use stereodnn_data::StereoSample;
use stereodnn_model::mono::MonoNetConfig;
use stereodnn_model::{device_from_name, weights, StereoNetConfig};
use stereodnn_train::checkpoint::{find_checkpoint, WEIGHTS_FILE};
use stereodnn_train::trainer::{LogRecord, TrainOptions, LOG_FILE};

/// Results file name.
pub const RESULTS_FILE: &str = "results.json";
/// Table file name.
pub const TABLE_FILE: &str = "table.md";
/// Chart file name.
pub const CHART_FILE: &str = "chart.png";
/// Fig. 3-like picture of mono-vs-stereo.
pub const TOPDOWN_FILE: &str = "topdown.png";
/// One arm × seed's scores inside its run directory; its presence marks the arm done.
pub const ARM_RESULT_FILE: &str = "result.json";
/// The arm's prediction for the top-down picture (first seed of mono-vs-stereo), beside its result.
pub const ARM_TOPDOWN_FILE: &str = "topdown-prediction.npy";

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
    let mut b = serde_json::json!({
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
    });
    // Keys of the multi-seed and real-pair runs only: one-seed budgets stay as they were.
    if cfg.seeds > 1 {
        b["seeds"] = serde_json::json!(cfg.seeds);
    }
    if cfg.photo_scales > 1 {
        b["photo_scales"] = serde_json::json!(cfg.photo_scales);
    }
    if !cfg.starts.is_empty() {
        b["starts"] = serde_json::json!(cfg
            .starts
            .iter()
            .map(|(m, f)| serde_json::json!({"model": m.name(), "weights": f.display().to_string()}))
            .collect::<Vec<_>>());
    }
    if !cfg.real_pairs.is_empty() {
        b["real_pairs"] = serde_json::json!(cfg
            .real_pairs
            .iter()
            .map(|p| serde_json::json!({"name": p.name, "max_disp_px": p.max_disp_px}))
            .collect::<Vec<_>>());
    }
    b
}

fn read_log(dir: &Path) -> Vec<LogRecord> {
    let text = std::fs::read_to_string(dir.join(LOG_FILE)).unwrap_or_default();
    text.lines().filter_map(|l| serde_json::from_str::<LogRecord>(l).ok()).collect()
}

fn last_train_loss(dir: &Path) -> Option<f32> {
    let text = std::fs::read_to_string(dir.join(LOG_FILE)).ok()?;
    text.lines().rev().find_map(|l| match serde_json::from_str::<LogRecord>(l) {
        Ok(LogRecord::Train { loss, .. }) => Some(loss.total),
        _ => None,
    })
}

fn val_at(records: &[LogRecord], at: u64) -> Option<Score> {
    records.iter().rev().find_map(|r| match r {
        LogRecord::Val { step, metrics, .. } if *step == at => Some(Score::from(*metrics)),
        _ => None,
    })
}

/// Mean step time over a whole (possibly resumed) run's log, the first step excluded when there
/// are several (it pays for the allocations), as the trainer reports it.
fn mean_step_s(records: &[LogRecord]) -> f64 {
    let times: Vec<f64> = records
        .iter()
        .filter_map(|r| match r {
            LogRecord::Train { step, time, .. } => Some((*step, time.step_s)),
            _ => None,
        })
        .filter(|(step, _)| *step > 1)
        .map(|(_, s)| s)
        .collect();
    if times.is_empty() {
        0.0
    } else {
        times.iter().sum::<f64>() / times.len() as f64
    }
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

fn remove_path(p: &Path) -> Result<(), ExperimentError> {
    if p.is_dir() {
        std::fs::remove_dir_all(p).map_err(|e| ExperimentError::write(p, e))?;
    } else if p.is_file() {
        std::fs::remove_file(p).map_err(|e| ExperimentError::write(p, e))?;
    }
    Ok(())
}

fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<(), ExperimentError> {
    let json = serde_json::to_vec_pretty(value).map_err(|e| ExperimentError::write(path, e))?;
    stereodnn_io::atomic::write_atomic(path, &json).map_err(|e| ExperimentError::write(path, e))
}

fn write_prediction(path: &Path, s: &StereoSample, values: &[f32]) -> Result<(), ExperimentError> {
    let array = stereodnn_io::npy::NpyArray { shape: vec![s.height(), s.width()], values: values.to_vec() };
    stereodnn_io::atomic::write_atomic(path, &stereodnn_io::npy::encode_npy_array(&array))
        .map_err(|e| ExperimentError::write(path, e))
}

fn read_prediction(path: &Path, s: &StereoSample) -> Result<Vec<f32>, ExperimentError> {
    let bad = |reason: String| ExperimentError::Data(format!("{}: {reason}", path.display()));
    let bytes = std::fs::read(path).map_err(|e| bad(e.to_string()))?;
    let array = stereodnn_io::npy::decode_npy_array(path, &bytes).map_err(|e| bad(e.to_string()))?;
    if array.shape != [s.height(), s.width()] {
        return Err(bad(format!("shape {:?}, the shown pair is {}×{}", array.shape, s.height(), s.width())));
    }
    Ok(array.values)
}

/// What is shared by every arm × seed of a run.
struct Shared<'a> {
    cfg: &'a ExperimentConfig,
    /// Whether the output folder's earlier arms may be continued (options stored and matching).
    resumable: bool,
    stop: &'a Arc<AtomicBool>,
    /// The held-out pair of the top-down picture (mono-vs-stereo only).
    shown: Option<StereoSample>,
    real: Vec<LoadedPair>,
}

/// One arm × seed: its result and, for the top-down picture, its prediction of the shown pair.
struct ArmOutcome {
    result: ArmResult,
    prediction: Option<Vec<f32>>,
}

/// The scores of a stereo arm trained (or continued) in `dir`.
struct StereoScores {
    untrained: Score,
    val: Score,
    step_s: f64,
    weights: PathBuf,
}

fn train_stereo(
    sh: &Shared<'_>,
    rc: &stereodnn_train::RunConfig,
    dir: &Path,
    resume: bool,
    label: &str,
) -> Result<StereoScores, ExperimentError> {
    let cfg = sh.cfg;
    let train_err = |e| ExperimentError::Train { arm: label.into(), source: e };
    let opts = TrainOptions {
        resume: resume.then(|| dir.to_path_buf()),
        stop: sh.stop.clone(),
        progress: Some(cfg.progress),
    };
    let s = stereodnn_train::train(rc, &opts).map_err(train_err)?;
    if s.interrupted {
        return Err(ExperimentError::Interrupted {
            arm: label.into(),
            step: s.end_step,
            out: cfg.out.clone(),
        });
    }
    let weights = match &s.last_checkpoint {
        Some(ck) => ck.clone(),
        None => find_checkpoint(dir).map_err(train_err)?,
    }
    .join(WEIGHTS_FILE);
    // A continued run has no untrained score of its own session, and one continued from its last
    // checkpoint validates nothing: the log of the earlier sessions has both.
    let records = read_log(dir);
    let missing = |what: &str| ExperimentError::Model {
        arm: label.into(),
        reason: format!("no {what} validation in {}", dir.join(LOG_FILE).display()),
    };
    let untrained = match s.first_val {
        Some(v) => Score::from(v),
        None => val_at(&records, 0).ok_or_else(|| missing("untrained"))?,
    };
    let val = match s.last_val {
        Some(v) if s.last_val_step == cfg.steps => Score::from(v),
        _ => match val_at(&records, cfg.steps) {
            Some(v) => v,
            None => {
                let device = device_from_name("cpu")
                    .map_err(|e| ExperimentError::Model { arm: label.into(), reason: e.to_string() })?;
                let (net, _) = weights::load(&weights, &device)
                    .map_err(|e| ExperimentError::Model { arm: label.into(), reason: e.to_string() })?;
                let (_, val_set) = stereodnn_train::data::open_datasets(rc).map_err(train_err)?;
                let m =
                    stereodnn_train::validate::validate(&net, val_set.as_ref(), &device, rc.model.readout)
                        .map_err(train_err)?;
                Score::from(m)
            }
        },
    };
    let step_s = if s.start_step == 0 { s.mean_time.step_s } else { mean_step_s(&records) };
    Ok(StereoScores { untrained, val, step_s, weights })
}

fn run_arm(
    sh: &Shared<'_>,
    arm: &Arm,
    seed: u64,
    log: &mut dyn FnMut(&str),
) -> Result<ArmOutcome, ExperimentError> {
    let cfg = sh.cfg;
    let t0 = Instant::now();
    let name = arm.name();
    let label = if cfg.seeds > 1 { format!("{name} seed {seed}") } else { name.clone() };
    let rel = cfg.run_dir(arm, seed);
    let dir = cfg.out.join(&rel);
    let result_path = dir.join(ARM_RESULT_FILE);
    let prediction_path = dir.join(ARM_TOPDOWN_FILE);
    let shown = if seed == cfg.seed { sh.shown.as_ref() } else { None };

    if sh.resumable && result_path.is_file() {
        let bytes = std::fs::read(&result_path).map_err(|e| ExperimentError::write(&result_path, e))?;
        let result: ArmResult = serde_json::from_slice(&bytes)
            .map_err(|e| ExperimentError::Data(format!("{}: {e}", result_path.display())))?;
        // A result restored without its prediction (kept from another machine before predictions
        // were kept) still counts; the top-down picture leaves that arm out.
        let prediction = match shown {
            Some(s) if prediction_path.is_file() => Some(read_prediction(&prediction_path, s)?),
            Some(_) => {
                log(&format!("{label}: no {rel}/{ARM_TOPDOWN_FILE}, left out of the top-down picture"));
                None
            }
            None => None,
        };
        log(&format!("{label}: done by an earlier run ({rel}/{ARM_RESULT_FILE}), not retrained"));
        return Ok(ArmOutcome { result, prediction });
    }
    let resume = sh.resumable && find_checkpoint(&dir).is_ok();
    if !resume && dir.exists() {
        // Left-overs without a checkpoint (a run killed before its first one) start afresh.
        std::fs::remove_dir_all(&dir).map_err(|e| ExperimentError::write(&dir, e))?;
    }
    let rc = run_config(cfg, arm, seed, &dir)?;
    let merr =
        |e: &dyn std::fmt::Display| ExperimentError::Model { arm: label.clone(), reason: e.to_string() };
    let (untrained, val, final_loss, step_s, params, prediction, real) = match arm.model {
        ArmModel::Stereo(p) => {
            let s = train_stereo(sh, &rc, &dir, resume, &label)?;
            let prediction =
                shown.map(|sample| left_prediction_of_stereo(&s.weights, sample, &name)).transpose()?;
            let real =
                if sh.real.is_empty() { None } else { Some(score_stereo_weights(&s.weights, &sh.real)?) };
            let params =
                StereoNetConfig::preset(p, cfg.max_disp).layer_table().map_err(|e| merr(&e))?.param_count();
            (s.untrained, s.val, last_train_loss(&dir), s.step_s, params, prediction, real)
        }
        ArmModel::Mono => {
            let mono = MonoNetConfig { max_disp: cfg.max_disp, channels: cfg.mono_channels };
            let (net, s, _) = train_mono(&rc, &mono, &label, sh.stop)?;
            let (Some(val), false) = (s.last_val, s.interrupted) else {
                return Err(ExperimentError::Interrupted {
                    arm: label,
                    step: s.end_step,
                    out: cfg.out.clone(),
                });
            };
            let device = device_from_name("cpu").map_err(|e| merr(&e))?;
            let prediction =
                shown.map(|sample| predict_mono(&net, &sample.left, &device, &name)).transpose()?;
            let real: Option<RealScores> = if sh.real.is_empty() {
                None
            } else {
                // The mono network's output is sigmoid × its trained D: that is its range on every pair.
                Some(score_dense(&sh.real, cfg.max_disp, |p| predict_mono(&net, &p.left, &device, &name))?)
            };
            let loss = s.last_loss.map(|l| l.total).or_else(|| last_train_loss(&dir));
            (s.first_val, val, loss, s.step_s, mono.param_count(), prediction, real)
        }
    };
    let result = ArmResult {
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
        seed: (cfg.seeds > 1).then_some(seed),
        real,
    };
    // The prediction first, then the result (the mark of a finished arm), then the weights: a kill
    // between two of these leaves a state the rerun handles.
    if let (Some(sample), Some(p)) = (shown, &prediction) {
        write_prediction(&prediction_path, sample, p)?;
    }
    write_json(&result_path, &result)?;
    if !cfg.keep_weights {
        remove_path(&dir.join(stereodnn_train::checkpoint::CHECKPOINTS_DIR))?;
        remove_path(&dir.join(stereodnn_train::trainer::BEST_WEIGHTS))?;
    }
    let real_note =
        result.real.as_ref().map_or(String::new(), |r| format!(", real pairs D1 {:.2} %", r.mean_d1_pct));
    log(&format!(
        "{label}: D1-all {:.2} % (untrained {:.2} %), EPE {:.3} px{real_note}, {:.3} s/step, {:.0} s",
        result.val.d1_pct, result.untrained.d1_pct, result.val.epe_px, result.step_s, result.wall_s
    ));
    Ok(ArmOutcome { result, prediction })
}

fn check(cfg: &ExperimentConfig) -> Result<(), ExperimentError> {
    let bad =
        |key: &str, reason: &str| Err(ExperimentError::Config { key: key.into(), reason: reason.into() });
    if cfg.seeds == 0 {
        return bad("seeds", "must be at least 1");
    }
    if cfg.sgbm_json.is_some() && cfg.real_pairs.is_empty() {
        return bad("sgbm-json", "the SGBM reference row is for the real pairs: give them too");
    }
    Ok(())
}

/// Runs the experiment of `cfg`; `log` receives one line per finished arm × seed.
pub fn run_experiment(
    cfg: &ExperimentConfig,
    log: &mut dyn FnMut(&str),
) -> Result<ExperimentResults, ExperimentError> {
    run_experiment_until(cfg, &Arc::new(AtomicBool::new(false)), log)
}

/// [`run_experiment`], stopping when `stop` is set: the arm in training finishes its step, writes a
/// checkpoint and the run returns [`ExperimentError::Interrupted`]; rerunning the same
/// configuration continues it. (Set between arms, the next arm stops after its first step.)
pub fn run_experiment_until(
    cfg: &ExperimentConfig,
    stop: &Arc<AtomicBool>,
    log: &mut dyn FnMut(&str),
) -> Result<ExperimentResults, ExperimentError> {
    let t_all = Instant::now();
    check(cfg)?;
    let out = &cfg.out;
    let selected: Vec<Arm> = arms(cfg.kind, cfg.stereo_preset)
        .into_iter()
        .filter(|a| cfg.only.is_empty() || cfg.only.iter().any(|o| a.name().contains(o.as_str())))
        .collect();
    if selected.is_empty() {
        return Err(ExperimentError::Config {
            key: "only".into(),
            reason: format!("{:?} selects none of the arms of {}", cfg.only, cfg.kind),
        });
    }
    // Inputs that can be wrong are read before any training.
    let real = load_pairs(&cfg.real_pairs)?;
    let sgbm = cfg.sgbm_json.as_deref().map(|p| read_sgbm_json(p, &cfg.real_pairs)).transpose()?;
    std::fs::create_dir_all(out).map_err(|e| ExperimentError::write(out, e))?;
    let resumable = store_or_check(out, cfg)?;

    let shown = if cfg.kind == ExperimentKind::MonoVsStereo {
        let rc = run_config(cfg, &selected[0], cfg.seed, &out.join("runs"))?;
        let train_err = |e| ExperimentError::Train { arm: selected[0].name(), source: e };
        let (_, val) = stereodnn_train::data::open_datasets(&rc).map_err(train_err)?;
        Some(val.get(0).map_err(|e| ExperimentError::Data(e.to_string()))?)
    } else {
        None
    };
    let sh = Shared { cfg, resumable, stop, shown, real };
    let seeds = cfg.seed_list();
    let mut done: Vec<(usize, usize, ArmOutcome)> = Vec::new();
    for (si, &seed) in seeds.iter().enumerate() {
        for (ai, arm) in selected.iter().enumerate() {
            done.push((ai, si, run_arm(&sh, arm, seed, log)?));
        }
    }
    done.sort_by_key(|(ai, si, _)| (*ai, *si));
    let predictions: Vec<(String, Vec<f32>)> = done
        .iter()
        .filter_map(|(_, _, o)| o.prediction.as_ref().map(|p| (o.result.name.to_uppercase(), p.clone())))
        .collect();
    let mut topdown = None;
    if let Some(sample) = &sh.shown {
        let path = out.join(TOPDOWN_FILE);
        crate::topdown::write_comparison(&path, sample, &predictions, cfg.max_disp as f32)?;
        topdown = Some(TOPDOWN_FILE.to_string());
    }
    let arms: Vec<ArmResult> = done.into_iter().map(|(_, _, o)| o.result).collect();
    let detailed = cfg.seeds > 1 || !cfg.real_pairs.is_empty();
    let res = ExperimentResults {
        experiment: cfg.kind,
        budget: budget(cfg),
        machine: machine(),
        summary: if detailed { summarize(&arms) } else { Vec::new() },
        arms,
        total_s: t_all.elapsed().as_secs_f64(),
        topdown,
        seeds: if cfg.seeds > 1 { seeds } else { Vec::new() },
        sgbm,
    };
    write_outputs(out, &res)?;
    Ok(res)
}

/// Writes `results.json`, `table.md` and `chart.png` of `res` into `out`.
pub fn write_outputs(out: &Path, res: &ExperimentResults) -> Result<(), ExperimentError> {
    write_json(&out.join(RESULTS_FILE), res)?;
    let table_path = out.join(TABLE_FILE);
    stereodnn_io::atomic::write_atomic(&table_path, table_markdown(res).as_bytes())
        .map_err(|e| ExperimentError::write(&table_path, e))?;
    stereodnn_viz::chart::write_chart(&out.join(CHART_FILE), &chart_for(res))
        .map_err(|e| ExperimentError::write(&out.join(CHART_FILE), e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::real::RealPair;
    use crate::spec::DataChoice;
    use std::sync::atomic::Ordering;
    use stereodnn_model::Preset;

    /// Weight initialisation draws from the device's one random generator after seeding it: two
    /// runs in parallel threads would interleave their draws.
    static ONE_RUN_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

    /// The test budget: 3 steps of 32×16 crops of 40×16 pairs at D = 8, one held-out pair.
    fn tiny_budget(kind: ExperimentKind, out: &Path) -> ExperimentConfig {
        let mut c = ExperimentConfig::new(kind, out.to_path_buf());
        c.data =
            DataChoice::Synthetic { train_count: 4, width: 40, height: 16, train_seed: 1, val_seed: 1001 };
        c.steps = 3;
        c.val_count = 1;
        c.max_disp = 8;
        c.crop_width = 32;
        c.crop_height = 16;
        c.stereo_preset = Preset::Tiny;
        c.checkpoint_every = Some(1);
        c
    }

    #[test]
    fn arms_started_from_weights_begin_where_those_weights_score() {
        let _one = ONE_RUN_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
        let dir = tempfile::tempdir().unwrap();
        let config = |out: &Path| {
            let mut c = tiny_budget(ExperimentKind::MonoVsStereo, out);
            c.only = vec!["/lidar+photo".into()];
            c.keep_weights = true;
            c
        };
        let first = run_experiment(&config(&dir.path().join("a")), &mut |_| {}).unwrap();
        let last = |slug: &str| {
            stereodnn_train::checkpoint::find_checkpoint(&dir.path().join("a/runs").join(slug)).unwrap()
        };
        let mut cfg = config(&dir.path().join("b"));
        cfg.starts = vec![
            (ArmModel::Mono, last("mono_lidar-photo").join(crate::mono_train::MONO_WEIGHTS_FILE)),
            (
                ArmModel::Stereo(Preset::Tiny),
                last("tiny_lidar-photo").join(stereodnn_train::checkpoint::WEIGHTS_FILE),
            ),
        ];
        let started = run_experiment(&cfg, &mut |_| {}).unwrap();
        assert_eq!(started.arms.len(), 2);
        for (a, b) in first.arms.iter().zip(&started.arms) {
            // Before training, the started arm scores what the first run's arm ended with.
            assert_eq!(b.untrained, a.val, "{}", a.name);
            assert_ne!(b.untrained, a.untrained, "{}", a.name);
        }
        let stored = std::fs::read_to_string(cfg.out.join(crate::options::OPTIONS_FILE)).unwrap();
        assert!(stored.contains("mono.bpk"), "{stored}");
        let table = crate::report::table_markdown(&started);
        assert!(table.contains("Starts: mono from `") && table.contains("tiny from `"), "{table}");
        assert!(!crate::report::table_markdown(&first).contains("Starts:"));
        // A start that is not a weights file fails the arm, naming it.
        cfg.out = dir.path().join("c");
        cfg.starts = vec![(ArmModel::Mono, dir.path().join("a").join(crate::options::OPTIONS_FILE))];
        let e = run_experiment(&cfg, &mut |_| {}).unwrap_err().to_string();
        assert!(e.contains("mono/lidar+photo") && e.contains("start"), "{e}");
    }

    #[test]
    fn a_stopped_run_continues_without_retraining_finished_arms() {
        let _one = ONE_RUN_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
        let dir = tempfile::tempdir().unwrap();
        crate::real::tests::write_pair(&dir.path().join("pairs").join("flat"), 32, 16, 3.0, Some(8));
        let pair = RealPair::from_dir(&dir.path().join("pairs").join("flat"), None).unwrap();
        let config = |out: &Path| {
            let mut c = tiny_budget(ExperimentKind::MonoVsStereo, out);
            c.only = vec!["mono".into(), "tiny/lidar+photo".into()];
            c.real_pairs = vec![pair.clone()];
            c
        };
        let whole = run_experiment(&config(&dir.path().join("a")), &mut |_| {}).unwrap();
        assert_eq!(whole.arms.len(), 3);

        let cfg = config(&dir.path().join("b"));
        let stop = Arc::new(AtomicBool::new(false));
        let session = |stop_after: &str| {
            let mut lines = Vec::new();
            stop.store(false, Ordering::SeqCst);
            let r = run_experiment_until(&cfg, &stop, &mut |l| {
                lines.push(l.to_string());
                if l.starts_with(stop_after) {
                    stop.store(true, Ordering::SeqCst);
                }
            });
            (r, lines)
        };
        let stopped_in = |r: &Result<ExperimentResults, ExperimentError>| match r {
            Err(ExperimentError::Interrupted { arm, step, .. }) => (arm.clone(), *step),
            other => panic!("expected a stop, got {other:?}"),
        };
        // Stopped once the first arm is done: the second (mono) stops after its first step.
        let (r, _) = session("mono/photo:");
        assert_eq!(stopped_in(&r), ("mono/lidar+photo".to_string(), 1));
        let first_result = cfg.out.join("runs/mono_photo").join(ARM_RESULT_FILE);
        let first_bytes = std::fs::read(&first_result).unwrap();
        // Continued: the first arm is not retrained, the second continues; stopped in the third (stereo).
        let (r, lines) = session("mono/lidar+photo:");
        assert_eq!(stopped_in(&r), ("tiny/lidar+photo".to_string(), 1));
        assert!(lines[0].starts_with("mono/photo: done by an earlier run"), "{lines:?}");
        // And finished.
        let (r, lines) = session("never");
        let resumed = r.unwrap();
        assert!(lines[0].contains("not retrained") && lines[1].contains("not retrained"), "{lines:?}");
        assert_eq!(std::fs::read(&first_result).unwrap(), first_bytes);

        // The same numbers as the run never stopped, hence the same table once the timings match.
        for (a, b) in whole.arms.iter().zip(&resumed.arms) {
            assert_eq!(
                (&a.name, a.untrained, a.val, a.final_loss),
                (&b.name, b.untrained, b.val, b.final_loss)
            );
            assert_eq!(a.real, b.real, "{}", a.name);
        }
        let mut timed = resumed.clone();
        for (b, a) in timed.arms.iter_mut().zip(&whole.arms) {
            (b.step_s, b.wall_s) = (a.step_s, a.wall_s);
        }
        timed.summary = summarize(&timed.arms);
        timed.total_s = whole.total_s;
        assert_eq!(crate::report::table_markdown(&timed), crate::report::table_markdown(&whole));
        let png = |r: &Path| std::fs::read(r.join(TOPDOWN_FILE)).unwrap();
        assert_eq!(png(&cfg.out), png(&dir.path().join("a")));
        // Finished arms keep their log and scores, not their checkpoints.
        assert!(!cfg.out.join("runs/tiny_lidar-photo/checkpoints").exists());

        // Other options are refused, naming the folder and the option.
        let mut other = cfg.clone();
        other.steps = 4;
        let e = run_experiment(&other, &mut |_| {}).unwrap_err();
        assert!(matches!(e, ExperimentError::OptionsMismatch { .. }), "{e}");
        assert!(e.to_string().contains("steps: 3 → 4"), "{e}");
    }

    #[test]
    fn several_seeds_run_each_arm_once_per_seed() {
        let _one = ONE_RUN_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
        let dir = tempfile::tempdir().unwrap();
        let mut cfg = tiny_budget(ExperimentKind::Architecture, dir.path());
        cfg.only = vec!["tiny".into()];
        cfg.seeds = 2;
        cfg.steps = 2;
        cfg.checkpoint_every = None;
        let res = run_experiment(&cfg, &mut |_| {}).unwrap();
        assert_eq!(res.seeds, [42, 43]);
        assert_eq!(res.arms.iter().map(|a| a.seed).collect::<Vec<_>>(), [Some(42), Some(43)]);
        assert!(dir.path().join("runs/tiny_lidar-photo/seed-43").join(ARM_RESULT_FILE).is_file());
        // Another seed, other initial weights.
        assert_ne!(res.arms[0].untrained, res.arms[1].untrained);
        let s = &res.summary[0];
        assert_eq!(s.d1_pct.n, 2);
        assert_eq!(s.d1_pct.mean, (res.arms[0].val.d1_pct + res.arms[1].val.d1_pct) / 2.0);
        let table = std::fs::read_to_string(dir.path().join(TABLE_FILE)).unwrap();
        assert!(table.contains("n = 2 seeds") && table.contains(" ± "), "{table}");
        let stored: ExperimentResults =
            serde_json::from_slice(&std::fs::read(dir.path().join(RESULTS_FILE)).unwrap()).unwrap();
        assert_eq!(stored, res);
        // A real-pair reference without real pairs is refused before anything runs.
        let mut bad = cfg.clone();
        bad.sgbm_json = Some(dir.path().join("sgbm.json"));
        assert!(matches!(run_experiment(&bad, &mut |_| {}), Err(ExperimentError::Config { .. })));
    }
}
