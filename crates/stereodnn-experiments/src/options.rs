//! The options an experiment's results depend on, stored in its output folder so that a rerun
//! continues only a run made with the same ones (a resumed arm with another budget or other data
//! would mix two experiments in one table).

use crate::real::RealPair;
use crate::spec::{DataChoice, ExperimentConfig, ExperimentKind};
use crate::ExperimentError;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The stored options' file in an output folder.
pub const OPTIONS_FILE: &str = "experiment.json";

/// What a rerun must share with the run it continues. Left out, because they change no number:
/// the output folder, `--only` (arms can be added by later runs), `--keep-weights`, progress,
/// the checkpoint interval (resuming is bit-exact) and the SGBM reference (read at the end).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StoredOptions {
    /// The experiment.
    pub experiment: ExperimentKind,
    /// The data.
    pub data: DataChoice,
    /// Steps per arm.
    pub steps: u64,
    /// Held-out pairs.
    pub val_count: usize,
    /// First seed.
    pub seed: u64,
    /// Seeds per arm.
    pub seeds: usize,
    /// D, px.
    pub max_disp_px: usize,
    /// Training crop, px.
    pub crop: [usize; 2],
    /// Samples per step.
    pub batch_size: usize,
    /// Learning rate.
    pub lr: f64,
    /// Target of the LIDAR term.
    pub supervision: String,
    /// Stereo preset of mono-vs-stereo.
    pub stereo_preset: String,
    /// Channels of the mono network.
    pub mono_channels: usize,
    /// Levels of the photometric pyramid; left out of the file at 1 (the runs before it existed).
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub photo_scales: usize,
    /// The start of each network's arms (`mono` or the preset, file); left out of the file when none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub starts: Vec<(String, String)>,
    /// The real pairs scored.
    pub real_pairs: Vec<RealPair>,
}

impl StoredOptions {
    /// The options of `cfg`.
    pub fn of(cfg: &ExperimentConfig) -> Self {
        Self {
            experiment: cfg.kind,
            data: cfg.data.clone(),
            steps: cfg.steps,
            val_count: cfg.val_count,
            seed: cfg.seed,
            seeds: cfg.seeds,
            max_disp_px: cfg.max_disp,
            crop: [cfg.crop_width, cfg.crop_height],
            batch_size: cfg.batch_size,
            lr: cfg.lr,
            supervision: cfg.supervision.clone(),
            stereo_preset: cfg.stereo_preset.to_string(),
            mono_channels: cfg.mono_channels,
            photo_scales: cfg.photo_scales,
            starts: cfg.starts.iter().map(|(m, f)| (m.name(), f.display().to_string())).collect(),
            real_pairs: cfg.real_pairs.clone(),
        }
    }
}

fn one() -> usize {
    1
}

fn is_one(n: &usize) -> bool {
    *n == 1
}

/// `key: stored → asked` for every top-level option that differs.
fn differences(stored: &serde_json::Value, asked: &serde_json::Value) -> Vec<String> {
    let empty = serde_json::Map::new();
    let (s, a) = (stored.as_object().unwrap_or(&empty), asked.as_object().unwrap_or(&empty));
    let mut keys: Vec<&String> = s.keys().chain(a.keys()).collect();
    keys.sort();
    keys.dedup();
    keys.into_iter()
        .filter(|k| s.get(*k) != a.get(*k))
        .map(|k| {
            let show = |v: Option<&serde_json::Value>| v.map_or("(none)".to_string(), |v| v.to_string());
            format!("{k}: {} → {}", show(s.get(k)), show(a.get(k)))
        })
        .collect()
}

/// Stores the options of `cfg` in `out`, or checks them against those stored by an earlier run.
/// Returns whether an earlier run's options were found (only then are its arms continued).
pub fn store_or_check(out: &Path, cfg: &ExperimentConfig) -> Result<bool, ExperimentError> {
    let path = out.join(OPTIONS_FILE);
    let asked = serde_json::to_value(StoredOptions::of(cfg)).map_err(|e| ExperimentError::write(&path, e))?;
    if path.is_file() {
        let text = std::fs::read_to_string(&path).map_err(|e| ExperimentError::write(&path, e))?;
        let stored: serde_json::Value = serde_json::from_str(&text).map_err(|e| ExperimentError::Config {
            key: "out".into(),
            reason: format!(
                "{}: not an options file ({e}); remove it or choose another --out",
                path.display()
            ),
        })?;
        let diff = differences(&stored, &asked);
        if diff.is_empty() {
            return Ok(true);
        }
        return Err(ExperimentError::OptionsMismatch {
            out: out.to_path_buf(),
            file: OPTIONS_FILE.into(),
            differences: diff.join("; "),
        });
    }
    let json = serde_json::to_vec_pretty(&asked).map_err(|e| ExperimentError::write(&path, e))?;
    stereodnn_io::atomic::write_atomic(&path, &json).map_err(|e| ExperimentError::write(&path, e))?;
    Ok(false)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_run_stores_and_a_rerun_must_match() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = ExperimentConfig::new(ExperimentKind::Architecture, dir.path().into());
        assert!(!store_or_check(dir.path(), &cfg).unwrap());
        assert!(store_or_check(dir.path(), &cfg).unwrap());
        // What changes no number may change.
        let mut same = cfg.clone();
        same.only = vec!["tiny".into()];
        same.keep_weights = true;
        same.checkpoint_every = Some(7);
        same.sgbm_json = Some("x.json".into());
        assert!(store_or_check(dir.path(), &same).unwrap());
        let mut other = cfg.clone();
        other.steps += 1;
        other.seeds = 3;
        let e = store_or_check(dir.path(), &other).unwrap_err();
        let text = e.to_string();
        assert!(matches!(e, ExperimentError::OptionsMismatch { .. }));
        assert!(text.contains(&dir.path().display().to_string()), "{text}");
        assert!(text.contains("steps: 300 → 301") && text.contains("seeds: 1 → 3"), "{text}");
    }
}
