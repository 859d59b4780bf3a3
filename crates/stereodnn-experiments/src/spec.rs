//! What an experiment trains: its arms, and the training config of each arm.

use crate::ExperimentError;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use stereodnn_model::Preset;
use stereodnn_train::loss::LossPreset;
use stereodnn_train::RunConfig;

/// The three experiments of the paper.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum ExperimentKind {
    /// Table 2: lidar / photo / lidar+photo for three architectures, plus the mono baseline (photo).
    #[serde(rename = "supervision")]
    Supervision,
    /// Table 3: the seven presets at lidar+photo.
    #[serde(rename = "architecture")]
    Architecture,
    /// Mono baseline versus one stereo preset (photo and lidar+photo), with a Fig. 3-like picture.
    #[serde(rename = "mono-vs-stereo")]
    MonoVsStereo,
}

impl ExperimentKind {
    /// All experiments.
    pub const ALL: [ExperimentKind; 3] =
        [ExperimentKind::Supervision, ExperimentKind::Architecture, ExperimentKind::MonoVsStereo];

    /// The name used on the command line and in file names.
    pub fn name(self) -> &'static str {
        match self {
            ExperimentKind::Supervision => "supervision",
            ExperimentKind::Architecture => "architecture",
            ExperimentKind::MonoVsStereo => "mono-vs-stereo",
        }
    }
}

impl std::fmt::Display for ExperimentKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for ExperimentKind {
    type Err = ExperimentError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        ExperimentKind::ALL.into_iter().find(|k| k.name() == s).ok_or_else(|| ExperimentError::Config {
            key: "experiment".into(),
            reason: format!("{s:?}: expected supervision, architecture or mono-vs-stereo"),
        })
    }
}

/// Where the samples come from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum DataChoice {
    /// Pairs rendered on the fly by `stereodnn_data::synth`; validation uses another generator seed.
    Synthetic {
        /// Training pairs.
        train_count: usize,
        /// Image width, px.
        width: usize,
        /// Image height, px.
        height: usize,
        /// Generator seed of the training set.
        train_seed: u64,
        /// Generator seed of the held-out set.
        val_seed: u64,
    },
    /// A directory a loader reads (`auto` detects the layout); the last `holdout` fraction is held out.
    Directory {
        /// Root directory.
        path: PathBuf,
        /// Layout (`auto`, `kitti2015`, `synth`, …).
        layout: String,
        /// Fraction of the samples kept for validation.
        holdout: f32,
    },
}

/// Everything an experiment run depends on.
#[derive(Clone, Debug, PartialEq)]
pub struct ExperimentConfig {
    /// Which experiment.
    pub kind: ExperimentKind,
    /// The data.
    pub data: DataChoice,
    /// Output directory.
    pub out: PathBuf,
    /// Training steps of every arm.
    pub steps: u64,
    /// Held-out pairs scored.
    pub val_count: usize,
    /// Seed of the weight initialisation and of the data order (the same for every arm).
    pub seed: u64,
    /// D, px (even).
    pub max_disp: usize,
    /// Training crop width, px.
    pub crop_width: usize,
    /// Training crop height, px.
    pub crop_height: usize,
    /// Samples per step.
    pub batch_size: usize,
    /// Adam learning rate (cosine decay to 5 % over the run).
    pub lr: f64,
    /// Target of `E_lidar`: `lidar` (sparse, the paper's setting) or `dense`.
    pub supervision: String,
    /// The stereo preset of mono-vs-stereo.
    pub stereo_preset: Preset,
    /// Channels of the first stage of the mono network.
    pub mono_channels: usize,
    /// Keep each arm's final weights and checkpoint (otherwise only its log and curves stay).
    pub keep_weights: bool,
    /// Show progress bars.
    pub progress: bool,
    /// Only run the arms whose name contains one of these (empty: all).
    pub only: Vec<String>,
}

impl ExperimentConfig {
    /// The defaults of the committed CPU runs (synthetic 96×48 pairs, 64×32 crops, D = 16).
    pub fn new(kind: ExperimentKind, out: PathBuf) -> Self {
        Self {
            kind,
            data: DataChoice::Synthetic {
                train_count: 256,
                width: 96,
                height: 48,
                train_seed: 1,
                val_seed: 1001,
            },
            out,
            steps: 300,
            val_count: 8,
            seed: 42,
            max_disp: 16,
            crop_width: 64,
            crop_height: 32,
            batch_size: 1,
            lr: 1e-3,
            supervision: "lidar".into(),
            stereo_preset: Preset::Baseline,
            mono_channels: 16,
            keep_weights: false,
            progress: false,
            only: Vec::new(),
        }
    }
}

/// The network of an arm.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ArmModel {
    /// A stereo preset.
    Stereo(Preset),
    /// The monocular baseline.
    Mono,
}

impl ArmModel {
    /// The model's name in tables (`mono` or the preset name).
    pub fn name(&self) -> String {
        match self {
            ArmModel::Stereo(p) => p.to_string(),
            ArmModel::Mono => "mono".into(),
        }
    }
}

/// One trained and scored configuration.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Arm {
    /// The network.
    pub model: ArmModel,
    /// The λ preset.
    pub loss: LossPreset,
}

impl Arm {
    /// `model/loss`, e.g. `baseline/lidar+photo`.
    pub fn name(&self) -> String {
        format!("{}/{}", self.model.name(), self.loss)
    }

    /// A file-name-safe form of the name (`baseline_lidar-photo`).
    pub fn slug(&self) -> String {
        self.name().replace('/', "_").replace('+', "-")
    }
}

/// The arms of `kind`, in table order.
pub fn arms(kind: ExperimentKind, stereo_preset: Preset) -> Vec<Arm> {
    use LossPreset::{Lidar, LidarPhoto, Photo};
    let stereo = |p, loss| Arm { model: ArmModel::Stereo(p), loss };
    match kind {
        ExperimentKind::Supervision => {
            let mut v = vec![Arm { model: ArmModel::Mono, loss: Photo }];
            for p in [Preset::NoBottleneck, Preset::Correlation, Preset::Baseline] {
                for l in [Lidar, Photo, LidarPhoto] {
                    v.push(stereo(p, l));
                }
            }
            v
        }
        ExperimentKind::Architecture => [
            Preset::NoBottleneck,
            Preset::Correlation,
            Preset::Small,
            Preset::Tiny,
            Preset::SingleTower,
            Preset::Baseline,
            Preset::MlArgmax,
        ]
        .into_iter()
        .map(|p| stereo(p, LidarPhoto))
        .collect(),
        ExperimentKind::MonoVsStereo => vec![
            Arm { model: ArmModel::Mono, loss: Photo },
            Arm { model: ArmModel::Mono, loss: LidarPhoto },
            stereo(stereo_preset, Photo),
            stereo(stereo_preset, LidarPhoto),
        ],
    }
}

/// The training config of one arm: everything but the preset and the loss is shared by all arms.
pub fn run_config(
    cfg: &ExperimentConfig,
    arm: &Arm,
    out: &std::path::Path,
) -> Result<RunConfig, ExperimentError> {
    let preset = match arm.model {
        ArmModel::Stereo(p) => p.to_string(),
        // The mono arm uses the config for data, loss and optimiser only; the preset is not built.
        ArmModel::Mono => "tiny".to_string(),
    };
    let q = |s: &str| stereodnn_train::config::toml_string(s);
    let data = match &cfg.data {
        DataChoice::Synthetic { train_count, width, height, train_seed, val_seed } => format!(
            "[data.train]\nkind = \"synthetic\"\ncount = {train_count}\nwidth = {width}\nheight = {height}\nseed = {train_seed}\n\n\
             [data.val]\nkind = \"synthetic\"\ncount = {}\nwidth = {width}\nheight = {height}\nseed = {val_seed}\n",
            cfg.val_count
        ),
        DataChoice::Directory { path, layout, holdout } => format!(
            "[data.train]\nkind = {}\npath = {}\nholdout = {holdout}\n",
            q(layout),
            q(&path.display().to_string())
        ),
    };
    let text = format!(
        "[model]\npreset = {}\nmax_disp = {}\n\n[data]\nval_max_samples = {}\n\n{data}\n\
         [batch]\nsize = {}\ncrop_width = {}\ncrop_height = {}\n\n\
         [loss]\npreset = {}\nsupervision = {}\n\n\
         [optim]\nlr = {:e}\nschedule = \"cosine\"\nmin_factor = 0.05\n\n\
         [run]\nsteps = {}\nseed = {}\ndevice = \"cpu\"\nworkers = 1\nval_every = 0\ncheckpoint_every = 0\n\
         keep_checkpoints = 1\nprogress = {}\nout = {}\n",
        q(&preset),
        cfg.max_disp,
        cfg.val_count.max(1),
        cfg.batch_size,
        cfg.crop_width,
        cfg.crop_height,
        q(arm.loss.name()),
        q(&cfg.supervision),
        cfg.lr,
        cfg.steps,
        cfg.seed,
        cfg.progress,
        q(&out.display().to_string()),
    );
    RunConfig::from_toml_str(&text)
        .map_err(|e| ExperimentError::Config { key: arm.name(), reason: e.to_string() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arms_follow_the_paper_tables() {
        let s = arms(ExperimentKind::Supervision, Preset::Baseline);
        assert_eq!(s.len(), 10);
        assert_eq!(s[0].name(), "mono/photo");
        assert_eq!(s[9].name(), "baseline/lidar+photo");
        let a = arms(ExperimentKind::Architecture, Preset::Baseline);
        assert_eq!(a.len(), 7);
        assert!(a.iter().all(|x| x.loss == LossPreset::LidarPhoto));
        let m = arms(ExperimentKind::MonoVsStereo, Preset::Tiny);
        assert_eq!(m.iter().filter(|x| x.model == ArmModel::Mono).count(), 2);
        assert_eq!(m[3].name(), "tiny/lidar+photo");
        assert_eq!(m[3].slug(), "tiny_lidar-photo");
        assert!("nonsense".parse::<ExperimentKind>().is_err());
        assert_eq!("mono-vs-stereo".parse::<ExperimentKind>().unwrap(), ExperimentKind::MonoVsStereo);
    }

    #[test]
    fn arm_configs_differ_only_in_preset_and_loss() {
        let cfg = ExperimentConfig::new(ExperimentKind::Supervision, "/tmp/x".into());
        let out = std::path::Path::new("/tmp/x \"q\"/run");
        let a = run_config(&cfg, &arms(cfg.kind, cfg.stereo_preset)[1], out).unwrap();
        let b = run_config(&cfg, &arms(cfg.kind, cfg.stereo_preset)[9], out).unwrap();
        assert_eq!(a.model.preset, "no-bottleneck");
        assert_eq!(b.model.preset, "baseline");
        assert_eq!(a.loss.preset.as_deref(), Some("lidar"));
        assert_eq!(b.loss.preset.as_deref(), Some("lidar+photo"));
        assert_eq!((a.run.steps, a.run.seed, a.optim.lr), (b.run.steps, b.run.seed, b.optim.lr));
        assert_eq!(a.data, b.data);
        assert_eq!(a.run.out, out);
        let mut bad = cfg.clone();
        bad.max_disp = 15;
        assert!(run_config(&bad, &arms(cfg.kind, cfg.stereo_preset)[1], out).is_err());
    }
}
