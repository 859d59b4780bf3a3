//! `stereodnn experiment supervision|architecture|mono-vs-stereo`: the paper's experiments (Tables 2 and 3,
//! Fig. 3). Every arm is trained with the same budget and seed (once per seed with `--seeds`) and scored
//! (D1-all, EPE) on the same held-out set, and on real pairs when given; writes `results.json`,
//! `table.md`, `chart.png` (and `topdown.png`) into `--out`. Ctrl-C or SIGTERM stops after the current
//! step with a checkpoint; the same command continues the run.

use anyhow::{bail, Context, Result};
use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use stereodnn_experiments::{
    run_experiment_until, ArmModel, DataChoice, ExperimentConfig, ExperimentKind, RealPair,
};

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
    /// Fraction of a --data directory held out for scoring (default 0.1; 0 with --val-data).
    #[arg(long)]
    pub holdout: Option<f32>,
    /// A separate held-out set: a dataset directory of the --layout of --data (e.g. a `stereodnn
    /// synth` folder rendered with another seed).
    #[arg(long, value_name = "DIR")]
    pub val_data: Option<PathBuf>,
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
    /// Runs per arm, with seeds SEED, SEED+1, …; the tables give mean ± sample standard deviation.
    #[arg(long, default_value_t = 1)]
    pub seeds: usize,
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
    /// Levels of the photometric term's image pyramid (1 to 6; 1: the paper's single-scale term,
    /// which does not leave a random start in a few thousand steps at D = 64).
    #[arg(long, default_value_t = 1)]
    pub photo_scales: usize,
    /// Start every arm of a network (a preset, or `mono`) from these weights instead of a random
    /// initialisation (repeatable, one per network; the others start from random weights): a
    /// preset's safetensors, the mono network's mono.bpk. E.g. the end of a short D = 16
    /// curriculum (scripts/experiments_budget.sh).
    #[arg(long, value_name = "NETWORK=FILE")]
    pub start: Vec<String>,
    /// Only the arms whose name (`model/loss`) contains one of these (repeatable).
    #[arg(long)]
    pub only: Vec<String>,
    /// Also score each arm's final weights on these real pairs: folders with left.png, right.png,
    /// a truth (disp.png, gt_disp.png or disp0.pfm) and a `max_disp` file (px).
    #[arg(long, value_name = "DIR", num_args = 1..)]
    pub real_pairs: Vec<PathBuf>,
    /// Also score on the project's six real validation pairs (those of scripts/real_validation.py):
    /// fixtures/aloe at D = 64 and the five scenes of ../shared/data/middlebury-small, relative to
    /// the current directory (run from the repository root).
    #[arg(long)]
    pub real_validation: bool,
    /// OpenCV SGBM's scores on the real pairs for the reference row: the JSON written by
    /// `scripts/real_validation.py --json F` (without it the row is left out).
    #[arg(long, value_name = "FILE")]
    pub sgbm_json: Option<PathBuf>,
    /// Steps between checkpoints a killed run continues from (default: 250 for arms of more than
    /// 500 steps, else only the last step).
    #[arg(long, value_name = "N")]
    pub checkpoint_every: Option<u64>,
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
        if args.val_data.is_some() || args.holdout.is_some() {
            bail!("--val-data and --holdout are for a --data directory; synthetic pairs hold out their own");
        }
        let (width, height) = size(&args.synth_size, "synth-size")?;
        DataChoice::Synthetic { train_count: args.train_count, width, height, train_seed: 1, val_seed: 1001 }
    } else {
        let path = PathBuf::from(&args.data);
        if !path.is_dir() {
            bail!("--data {}: not a directory (nor `synthetic`)", path.display());
        }
        if let Some(v) = &args.val_data {
            if !v.is_dir() {
                bail!("--val-data {}: not a directory", v.display());
            }
        }
        let holdout = args.holdout.unwrap_or(if args.val_data.is_some() { 0.0 } else { 0.1 });
        DataChoice::Directory { path, layout: args.layout.clone(), holdout, val_path: args.val_data.clone() }
    };
    if args.seeds == 0 {
        bail!("--seeds must be at least 1");
    }
    let mut real_pairs = Vec::new();
    if args.real_validation {
        // Relative to the current directory, as given: the stored options then name no checkout.
        real_pairs.extend(RealPair::standard_set(std::path::Path::new("")).context(
            "--real-validation reads fixtures/aloe and ../shared/data/middlebury-small: run from the repository root",
        )?);
    }
    for dir in &args.real_pairs {
        real_pairs
            .push(RealPair::from_dir(dir, None).with_context(|| format!("--real-pairs {}", dir.display()))?);
    }
    if args.sgbm_json.is_some() && real_pairs.is_empty() {
        bail!(
            "--sgbm-json is the reference row of the real pairs: give --real-validation or --real-pairs too"
        );
    }
    cfg.steps = args.steps;
    cfg.val_count = args.val;
    cfg.seed = args.seed;
    cfg.seeds = args.seeds;
    cfg.real_pairs = real_pairs;
    cfg.sgbm_json = args.sgbm_json.clone();
    cfg.checkpoint_every = args.checkpoint_every;
    cfg.max_disp = args.max_disp;
    cfg.crop_width = crop_width;
    cfg.crop_height = crop_height;
    cfg.batch_size = args.batch;
    cfg.lr = args.lr;
    cfg.supervision = args.supervision.clone();
    cfg.stereo_preset = args.preset.parse().map_err(|e| anyhow::anyhow!("--preset: {e}"))?;
    cfg.mono_channels = args.mono_channels;
    cfg.photo_scales = args.photo_scales;
    for s in &args.start {
        let (model, file) =
            s.split_once('=').ok_or_else(|| anyhow::anyhow!("--start {s}: expected NETWORK=FILE"))?;
        let model: ArmModel = model.parse().map_err(|e| anyhow::anyhow!("--start {s}: {e}"))?;
        if cfg.starts.iter().any(|(m, _)| *m == model) {
            bail!("--start: {} given twice", model.name());
        }
        let file = PathBuf::from(file);
        if !file.is_file() {
            bail!("--start {s}: {} is not a file", file.display());
        }
        cfg.starts.push((model, file));
    }
    cfg.only = args.only.clone();
    cfg.keep_weights = args.keep_weights;
    cfg.progress = !args.quiet && std::io::stderr().is_terminal();
    // Ctrl-C / SIGTERM: the arm in training finishes its step and writes a checkpoint; a second one
    // exits at once.
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register_conditional_shutdown(sig, 130, stop.clone())
            .context("installing the Ctrl-C handler")?;
        signal_hook::flag::register(sig, stop.clone()).context("installing the Ctrl-C handler")?;
    }
    eprintln!(
        "experiment {kind}: {} steps per arm, {} seed{}, output {}",
        cfg.steps,
        cfg.seeds,
        if cfg.seeds == 1 { "" } else { "s" },
        cfg.out.display()
    );
    let res = run_experiment_until(&cfg, &stop, &mut |line| eprintln!("{line}"))?;
    eprintln!(
        "wrote {}/{{results.json, table.md, chart.png{}}} ({} arm × seed runs, {:.0} s this session)",
        cfg.out.display(),
        if res.topdown.is_some() { ", topdown.png" } else { "" },
        res.arms.len(),
        res.total_s
    );
    Ok(())
}
