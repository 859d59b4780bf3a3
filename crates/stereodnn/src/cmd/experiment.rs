//! `stereodnn experiment supervision|architecture|mono-vs-stereo`: the paper's experiments (Tables 2 and 3,
//! Fig. 3). Every arm is trained with the same budget and seed and scored (D1-all, EPE) on the same
//! held-out set; writes `results.json`, `table.md`, `chart.png` (and `topdown.png`) into `--out`.

use anyhow::{bail, Result};
use std::io::IsTerminal;
use std::path::PathBuf;
use stereodnn_experiments::{run_experiment, DataChoice, ExperimentConfig, ExperimentKind};

/// Which experiment.
#[derive(clap::ValueEnum, Clone, Copy, Debug)]
pub enum Which {
    /// Table 2: lidar / photo / lidar+photo for no-bottleneck, correlation, baseline, plus mono (photo).
    Supervision,
    /// Table 3: the seven presets at lidar+photo.
    Architecture,
    /// Mono baseline versus a stereo preset (photo, lidar+photo) and a Fig. 3-like top-down picture.
    MonoVsStereo,
}

/// Arguments of `stereodnn experiment`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The experiment.
    #[arg(value_enum)]
    pub which: Which,
    /// `synthetic` (pairs rendered on the fly) or a dataset directory (layout detected, see --layout).
    #[arg(long, default_value = "synthetic")]
    pub data: String,
    /// Layout of a --data directory (auto, kitti2015, kitti2012, synth, middlebury, sceneflow, folder, …).
    #[arg(long, default_value = "auto")]
    pub layout: String,
    /// Fraction of a --data directory held out for scoring.
    #[arg(long, default_value_t = 0.1)]
    pub holdout: f32,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Training steps of every arm.
    #[arg(long, default_value_t = 300)]
    pub steps: u64,
    /// Held-out pairs scored (synthetic: pairs rendered with another seed; directories: at most this many).
    #[arg(long, default_value_t = 8)]
    pub val: usize,
    /// Seed of the initialisation and of the data order (the same for every arm).
    #[arg(long, default_value_t = 42)]
    pub seed: u64,
    /// Maximum disparity D, px (even).
    #[arg(long, default_value_t = 16)]
    pub max_disp: usize,
    /// Training crop, WIDTHxHEIGHT.
    #[arg(long, default_value = "64x32")]
    pub crop: String,
    /// Synthetic pairs: size WIDTHxHEIGHT.
    #[arg(long, default_value = "96x48")]
    pub synth_size: String,
    /// Synthetic pairs: number of training pairs.
    #[arg(long, default_value_t = 256)]
    pub train_count: usize,
    /// Samples per step.
    #[arg(long, default_value_t = 1)]
    pub batch: usize,
    /// Adam learning rate (cosine decay to 5 %).
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    /// Target of the LIDAR term: `lidar` (sparse, the paper's setting) or `dense` truth.
    #[arg(long, default_value = "lidar")]
    pub supervision: String,
    /// Stereo preset of mono-vs-stereo.
    #[arg(long, default_value = "baseline")]
    pub preset: String,
    /// Channels of the first stage of the mono network.
    #[arg(long, default_value_t = 16)]
    pub mono_channels: usize,
    /// Only the arms whose name (`model/loss`) contains one of these (repeatable).
    #[arg(long)]
    pub only: Vec<String>,
    /// Keep each arm's final checkpoint and best weights under OUT/runs/.
    #[arg(long)]
    pub keep_weights: bool,
    /// No progress bars.
    #[arg(long)]
    pub quiet: bool,
}

fn size(text: &str, what: &str) -> Result<(usize, usize)> {
    let parsed =
        text.split_once(['x', 'X']).and_then(|(w, h)| Some((w.trim().parse().ok()?, h.trim().parse().ok()?)));
    match parsed {
        Some((w, h)) if w > 0 && h > 0 => Ok((w, h)),
        _ => bail!("--{what} {text:?}: expected WIDTHxHEIGHT, e.g. 64x32"),
    }
}

/// Runs the subcommand.
pub fn run(args: Args) -> Result<()> {
    let kind = match args.which {
        Which::Supervision => ExperimentKind::Supervision,
        Which::Architecture => ExperimentKind::Architecture,
        Which::MonoVsStereo => ExperimentKind::MonoVsStereo,
    };
    let (crop_width, crop_height) = size(&args.crop, "crop")?;
    let mut cfg = ExperimentConfig::new(kind, args.out.clone());
    cfg.data = if args.data == "synthetic" {
        let (width, height) = size(&args.synth_size, "synth-size")?;
        DataChoice::Synthetic { train_count: args.train_count, width, height, train_seed: 1, val_seed: 1001 }
    } else {
        let path = PathBuf::from(&args.data);
        if !path.is_dir() {
            bail!("--data {}: not a directory (nor `synthetic`)", path.display());
        }
        DataChoice::Directory { path, layout: args.layout.clone(), holdout: args.holdout }
    };
    cfg.steps = args.steps;
    cfg.val_count = args.val;
    cfg.seed = args.seed;
    cfg.max_disp = args.max_disp;
    cfg.crop_width = crop_width;
    cfg.crop_height = crop_height;
    cfg.batch_size = args.batch;
    cfg.lr = args.lr;
    cfg.supervision = args.supervision.clone();
    cfg.stereo_preset = args.preset.parse().map_err(|e| anyhow::anyhow!("--preset: {e}"))?;
    cfg.mono_channels = args.mono_channels;
    cfg.only = args.only.clone();
    cfg.keep_weights = args.keep_weights;
    cfg.progress = !args.quiet && std::io::stderr().is_terminal();
    eprintln!("experiment {kind}: {} steps per arm, output {}", cfg.steps, cfg.out.display());
    let res = run_experiment(&cfg, &mut |line| eprintln!("{line}"))?;
    eprintln!(
        "wrote {}/{{results.json, table.md, chart.png{}}} ({} arms, {:.0} s)",
        cfg.out.display(),
        if res.topdown.is_some() { ", topdown.png" } else { "" },
        res.arms.len(),
        res.total_s
    );
    Ok(())
}
