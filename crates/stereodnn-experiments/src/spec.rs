//! What an experiment trains: its arms, and the training config of each arm.

use crate::real::RealPair;
use crate::ExperimentError;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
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
    /// A directory a loader reads (`auto` detects the layout); the last `holdout` fraction is held out,
    /// or, with `val_path`, another directory of the same layout is the held-out set.
    Directory {
        /// Root directory.
        path: PathBuf,
        /// Layout (`auto`, `kitti2015`, `synth`, …).
        layout: String,
        /// Fraction of the samples kept for validation.
        holdout: f32,
        /// A separate held-out set (e.g. a `stereodnn synth` folder rendered with another seed).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        val_path: Option<PathBuf>,
    },
}

/// Steps between checkpoints of long arms when none is asked for.
pub const AUTO_CHECKPOINT_STEPS: u64 = 250;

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
    /// Seed of the weight initialisation and of the data order (the same for every arm); with
    /// `seeds` > 1, the first of `seed, seed + 1, …`.
    pub seed: u64,
    /// Runs of every arm, one per seed (`seed, seed + 1, …`); tables give mean ± spread when > 1.
    pub seeds: usize,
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
    /// Levels of the photometric term's image pyramid (`loss.photo_scales`; 1, the paper's term).
    pub photo_scales: usize,
    /// Weights the arms of a network start from (`[model] init_weights`: a stereo preset's
    /// safetensors, or the mono network's `mono.bpk`) instead of a random initialisation: at most
    /// one per network; the others start from random weights. The concat networks do not leave a
    /// random start at D = 64 within a few thousand steps (docs/EXPERIMENTS.md), so every arm of
    /// a network shares one short curriculum's end.
    pub starts: Vec<(ArmModel, PathBuf)>,
    /// Keep each arm's final weights and checkpoint (otherwise only its log and curves stay).
    pub keep_weights: bool,
    /// Show progress bars.
    pub progress: bool,
    /// Only run the arms whose name contains one of these (empty: all).
    pub only: Vec<String>,
    /// Steps between the checkpoints a killed run resumes from (0: only the last step's; `None`:
    /// [`ExperimentConfig::checkpoint_interval`] decides). Does not change results: training
    /// resumes bit-exactly.
    pub checkpoint_every: Option<u64>,
    /// Real pairs with truth each arm's final weights are also scored on (raw network output).
    pub real_pairs: Vec<RealPair>,
    /// `scripts/real_validation.py --json` output: OpenCV SGBM's per-pair D1 for the reference row.
    pub sgbm_json: Option<PathBuf>,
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
            seeds: 1,
            max_disp: 16,
            crop_width: 64,
            crop_height: 32,
            batch_size: 1,
            lr: 1e-3,
            supervision: "lidar".into(),
            stereo_preset: Preset::Baseline,
            mono_channels: 16,
            photo_scales: 1,
            starts: Vec::new(),
            keep_weights: false,
            progress: false,
            only: Vec::new(),
            checkpoint_every: None,
            real_pairs: Vec::new(),
            sgbm_json: None,
        }
    }

    /// Steps between checkpoints: `checkpoint_every` when given, else every
    /// [`AUTO_CHECKPOINT_STEPS`] for arms longer than twice that, and only the last step otherwise
    /// (a short arm loses minutes when killed; its config then stays that of the committed runs).
    pub fn checkpoint_interval(&self) -> u64 {
        match self.checkpoint_every {
            Some(n) => n,
            None if self.steps > 2 * AUTO_CHECKPOINT_STEPS => AUTO_CHECKPOINT_STEPS,
            None => 0,
        }
    }

    /// The seeds every arm is run with: `seed, seed + 1, …` (`seeds` of them).
    pub fn seed_list(&self) -> Vec<u64> {
        (0..self.seeds as u64).map(|k| self.seed.wrapping_add(k)).collect()
    }

    /// The run directory of `arm` with `seed`, relative to `out`: `runs/<slug>` for a one-seed
    /// experiment (the layout of the committed runs), `runs/<slug>/seed-<S>` otherwise.
    pub fn run_dir(&self, arm: &Arm, seed: u64) -> String {
        if self.seeds <= 1 {
            format!("runs/{}", arm.slug())
        } else {
            format!("runs/{}/seed-{seed}", arm.slug())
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

impl std::str::FromStr for ArmModel {
    type Err = String;

    /// `mono` or a preset's name.
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "mono" {
            Ok(ArmModel::Mono)
        } else {
            s.parse::<Preset>().map(ArmModel::Stereo).map_err(|e| format!("{e} (or mono)"))
        }
    }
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

/// The training config of one arm run with `seed`: everything but the preset, the loss and the seed
/// is shared by all arms.
pub fn run_config(
    cfg: &ExperimentConfig,
    arm: &Arm,
    seed: u64,
    out: &Path,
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
        DataChoice::Directory { path, layout, holdout, val_path } => {
            let mut t = format!(
                "[data.train]\nkind = {}\npath = {}\nholdout = {holdout}\n",
                q(layout),
                q(&path.display().to_string())
            );
            if let Some(v) = val_path {
                t += &format!("\n[data.val]\nkind = {}\npath = {}\n", q(layout), q(&v.display().to_string()));
            }
            t
        }
    };
    let start = cfg.starts.iter().find(|(m, _)| *m == arm.model).map(|(_, path)| path);
    let init =
        start.map_or(String::new(), |path| format!("init_weights = {}\n", q(&path.display().to_string())));
    let text = format!(
        "[model]\npreset = {}\nmax_disp = {}\n{init}\n[data]\nval_max_samples = {}\n\n{data}\n\
         [batch]\nsize = {}\ncrop_width = {}\ncrop_height = {}\n\n\
         [loss]\npreset = {}\nsupervision = {}\nphoto_scales = {}\n\n\
         [optim]\nlr = {:e}\nschedule = \"cosine\"\nmin_factor = 0.05\n\n\
         [run]\nsteps = {}\nseed = {}\ndevice = \"cpu\"\nworkers = 1\nval_every = 0\ncheckpoint_every = {}\n\
         keep_checkpoints = 1\nprogress = {}\nout = {}\n",
        q(&preset),
        cfg.max_disp,
        cfg.val_count.max(1),
        cfg.batch_size,
        cfg.crop_width,
        cfg.crop_height,
        q(arm.loss.name()),
        q(&cfg.supervision),
        cfg.photo_scales,
        cfg.lr,
        cfg.steps,
        seed,
        cfg.checkpoint_interval(),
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
        let a = run_config(&cfg, &arms(cfg.kind, cfg.stereo_preset)[1], cfg.seed, out).unwrap();
        let b = run_config(&cfg, &arms(cfg.kind, cfg.stereo_preset)[9], cfg.seed, out).unwrap();
        assert_eq!(a.model.preset, "no-bottleneck");
        assert_eq!(b.model.preset, "baseline");
        assert_eq!(a.loss.preset.as_deref(), Some("lidar"));
        assert_eq!(b.loss.preset.as_deref(), Some("lidar+photo"));
        assert_eq!((a.run.steps, a.run.seed, a.optim.lr), (b.run.steps, b.run.seed, b.optim.lr));
        assert_eq!(a.data, b.data);
        assert_eq!(a.run.out, out);
        let mut bad = cfg.clone();
        bad.max_disp = 15;
        assert!(run_config(&bad, &arms(cfg.kind, cfg.stereo_preset)[1], cfg.seed, out).is_err());
        // Another seed changes the run's seed only; short arms checkpoint at their end only.
        let c = run_config(&cfg, &arms(cfg.kind, cfg.stereo_preset)[9], 43, out).unwrap();
        assert_eq!((c.run.seed, b.run.seed), (43, 42));
        assert_eq!((b.run.checkpoint_every, c.data.clone()), (0, b.data.clone()));
        let mut long = cfg.clone();
        long.steps = 2000;
        assert_eq!(
            run_config(&long, &arms(cfg.kind, cfg.stereo_preset)[9], 42, out).unwrap().run.checkpoint_every,
            250
        );
    }

    #[test]
    fn a_start_applies_to_its_networks_arms_only() {
        let mut cfg = ExperimentConfig::new(ExperimentKind::Supervision, "/tmp/x".into());
        cfg.starts = vec![
            ("baseline".parse().unwrap(), "runs/start/baseline.safetensors".into()),
            ("mono".parse().unwrap(), "runs/start/mono.bpk".into()),
        ];
        let all = arms(cfg.kind, cfg.stereo_preset);
        let out = Path::new("/tmp/x/r");
        for arm in &all {
            let rc = run_config(&cfg, arm, 42, out).unwrap();
            let expected = match arm.model {
                ArmModel::Stereo(Preset::Baseline) => Some(PathBuf::from("runs/start/baseline.safetensors")),
                ArmModel::Mono => Some(PathBuf::from("runs/start/mono.bpk")),
                ArmModel::Stereo(_) => None,
            };
            assert_eq!(rc.model.init_weights, expected, "{}", arm.name());
        }
        assert!(all.iter().any(|a| matches!(a.model, ArmModel::Stereo(p) if p != Preset::Baseline)));
        assert!("monocular".parse::<ArmModel>().is_err());
    }

    #[test]
    fn seeds_and_run_directories() {
        let mut cfg = ExperimentConfig::new(ExperimentKind::Architecture, "/tmp/x".into());
        let arm = arms(cfg.kind, cfg.stereo_preset)[3];
        assert_eq!(cfg.seed_list(), [42]);
        assert_eq!(cfg.run_dir(&arm, 42), "runs/tiny_lidar-photo");
        cfg.seeds = 3;
        assert_eq!(cfg.seed_list(), [42, 43, 44]);
        assert_eq!(cfg.run_dir(&arm, 43), "runs/tiny_lidar-photo/seed-43");
    }

    #[test]
    fn a_separate_held_out_folder_becomes_the_validation_source() {
        let mut cfg = ExperimentConfig::new(ExperimentKind::Architecture, "/tmp/x".into());
        cfg.data = DataChoice::Directory {
            path: "data/train".into(),
            layout: "synth".into(),
            holdout: 0.0,
            val_path: Some("data/val".into()),
        };
        let rc = run_config(&cfg, &arms(cfg.kind, cfg.stereo_preset)[0], 42, Path::new("/tmp/x/r")).unwrap();
        let val = rc.data.val.unwrap();
        assert_eq!((val.kind.as_str(), val.path.as_deref()), ("synth", Some(Path::new("data/val"))));
        assert_eq!(rc.data.train.path.as_deref(), Some(Path::new("data/train")));
    }
}
