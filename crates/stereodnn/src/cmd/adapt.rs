//! `stereodnn adapt`: fine-tunes a trained network on one camera's own rectified pairs with the
//! paper's self-supervised loss, no truth needed (`stereodnn_train::adapt`), and writes a weights
//! file `infer --model` loads. `--check` only scores a model on the pairs; `--test-time` adapts on
//! the one pair it is given, then infers it (the online adaptation of MADNet, Tonioni et al. 2019).

use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use stereodnn_data::StereoSample;
use stereodnn_predict::{max_disp_for_width, ModelSource, Predictor};
use stereodnn_train::adapt::{self, AdaptData, AdaptOptions, AdaptSettings, BaseModel};

/// Time budget when neither `--steps` nor `--minutes` is given, minutes.
const DEFAULT_MINUTES: f64 = 10.0;
/// Pairs held back at most by default: each costs two network runs per validation.
const MAX_DEFAULT_HOLDOUT: usize = 4;
/// Steps of `--test-time` unless told otherwise (see docs/TRAINING.md for the budget's row).
const TEST_TIME_STEPS: u64 = 20;
/// The adapted weights inside the `--test-time` output folder.
const TEST_TIME_WEIGHTS: &str = "adapted.safetensors";

/// Arguments of `stereodnn adapt`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Left image, or a folder of left images (a sequence from one camera; pairs are matched by
    /// file name).
    #[arg(long, required_unless_present = "pairs", requires = "right")]
    pub left: Option<PathBuf>,
    /// Right image, or a folder of right images.
    #[arg(long, required_unless_present = "pairs", requires = "left")]
    pub right: Option<PathBuf>,
    /// A folder of pairs instead of --left/--right: NAME_left.png with NAME_right.png, or left/
    /// and right/ folders.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["left", "right"])]
    pub pairs: Option<PathBuf>,
    /// The model to start from: a bundled name or a weights file [default: the embedded default].
    #[arg(long, value_name = "NAME|FILE")]
    pub model: Option<String>,
    /// Steps to run (instead of a time budget).
    #[arg(long, conflicts_with = "minutes")]
    pub steps: Option<u64>,
    /// Time budget in minutes, validation included [default: 10 without --steps].
    #[arg(long)]
    pub minutes: Option<f64>,
    /// Sparse depth for the paper's LIDAR term: a folder of files named after the left images
    /// (NAME.png as KITTI 16-bit, NAME.pfm or NAME.npy); disparity in px, or depth in metres with
    /// --calib.
    #[arg(long, value_name = "DIR")]
    pub lidar: Option<PathBuf>,
    /// The rectified rig (KITTI, Middlebury or JSON calibration) that turns --lidar depth into
    /// disparity.
    #[arg(long, requires = "lidar")]
    pub calib: Option<PathBuf>,
    /// The weights file to write (safetensors). While the run lasts, its work folder (W.adapt
    /// beside W.safetensors) holds the state for --resume.
    #[arg(long, value_name = "W.safetensors", required_unless_present = "check")]
    pub out: Option<PathBuf>,
    /// Largest disparity, px (even) [default: as infer: a fifth of the width rounded up to 16].
    #[arg(long)]
    pub max_disp: Option<usize>,
    /// Crop size, WxH px [default: 384x192, or the frame where it is smaller].
    #[arg(long, value_name = "WxH")]
    pub crop: Option<String>,
    /// Adam's learning rate [default: 5e-5].
    #[arg(long)]
    pub lr: Option<f64>,
    /// Pairs held back for validation, the last ones by name [default: a fifth, 1 to 4; with one
    /// pair none: it is validated whole]. 0 validates on the training pairs, whole.
    #[arg(long)]
    pub holdout: Option<usize>,
    /// Validate every N steps [default: so that validation takes about a fifth of the time].
    #[arg(long, value_name = "N")]
    pub val_every: Option<u64>,
    /// Seed of the crops and the photometric jitter.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Continue the interrupted run of --out (the budget may be raised; the rest is the run's).
    #[arg(long)]
    pub resume: bool,
    /// Only score the model on the pairs (photometric error and left-right inconsistent share of
    /// its own output, no truth needed); nothing is trained or written.
    #[arg(long, conflicts_with_all = ["out", "resume", "steps", "minutes", "holdout", "lidar"])]
    pub check: bool,
    /// Adapt on the one pair given (a small fixed budget: --steps, default 20), then infer it as
    /// `infer` does: --out is then the output folder, which also gets the weights as
    /// adapted.safetensors.
    #[arg(long, conflicts_with_all = ["pairs", "check", "resume", "lidar", "holdout"])]
    pub test_time: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// One pair's files.
struct PairFiles {
    name: String,
    left: PathBuf,
    right: PathBuf,
}

fn pair_files(args: &Args) -> Result<(Vec<PairFiles>, String)> {
    let from = |ds: stereodnn_data::loaders::PairFolder| {
        ds.pairs()
            .iter()
            .map(|(name, left, right)| PairFiles {
                name: name.clone(),
                left: left.clone(),
                right: right.clone(),
            })
            .collect()
    };
    if let Some(dir) = &args.pairs {
        let ds = stereodnn_data::loaders::PairFolder::open(dir)?;
        return Ok((from(ds), dir.display().to_string()));
    }
    let (Some(left), Some(right)) = (&args.left, &args.right) else {
        bail!("give --left and --right, or --pairs DIR");
    };
    let source = format!("{} | {}", left.display(), right.display());
    match (left.is_dir(), right.is_dir()) {
        (false, false) => {
            let name = left.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or("pair".into());
            Ok((vec![PairFiles { name, left: left.clone(), right: right.clone() }], source))
        }
        (true, true) => Ok((from(stereodnn_data::loaders::PairFolder::from_folders(left, right)?), source)),
        _ => bail!("--left and --right must both be files or both be folders"),
    }
}

/// Reads every pair; all must have one size (one camera).
fn read_pairs(files: &[PairFiles]) -> Result<Vec<StereoSample>> {
    let mut out: Vec<StereoSample> = Vec::with_capacity(files.len());
    for f in files {
        let (left, right) = stereodnn_io::read_stereo_pair(&f.left, &f.right)?.into_parts();
        let sample = StereoSample::from_images(f.name.clone(), left, right);
        if let Some(first) = out.first() {
            if (sample.width(), sample.height()) != (first.width(), first.height()) {
                bail!(
                    "{} is {}×{} but {} is {}×{}: the pairs must come from one camera",
                    f.left.display(),
                    sample.width(),
                    sample.height(),
                    files[0].left.display(),
                    first.width(),
                    first.height()
                );
            }
        }
        out.push(sample);
    }
    Ok(out)
}

/// Attaches the sparse depth of `dir` to the pairs named after its files; at least one must have some.
fn attach_lidar(samples: &mut [StereoSample], dir: &Path, calib: Option<&Path>) -> Result<()> {
    if !dir.is_dir() {
        bail!("--lidar {}: not a folder", dir.display());
    }
    let calib = calib.map(stereodnn_io::calib::read_stereo_calibration).transpose()?;
    let mut found = 0;
    for s in samples.iter_mut() {
        let Some(path) =
            ["png", "pfm", "npy"].iter().map(|e| dir.join(format!("{}.{e}", s.name))).find(|p| p.is_file())
        else {
            continue;
        };
        let map = stereodnn_io::read_disparity(&path, Default::default())?;
        if (map.width(), map.height()) != (s.width(), s.height()) {
            bail!(
                "{} is {}×{} but its pair is {}×{}",
                path.display(),
                map.width(),
                map.height(),
                s.width(),
                s.height()
            );
        }
        let map = match &calib {
            None => map,
            Some(c) => {
                let (w, h) = (map.width(), map.height());
                let mut values = vec![0.0f32; w * h];
                let mut valid = vec![false; w * h];
                for (i, (z, ok)) in map.values_px().iter().zip(map.valid()).enumerate() {
                    if *ok && *z > 0.0 {
                        values[i] = c.disparity_px(f64::from(*z)) as f32;
                        valid[i] = values[i].is_finite() && values[i] > 0.0;
                    }
                }
                stereodnn_core::DisparityMap::new(w, h, values, valid)?
            }
        };
        s.lidar_left = Some(map);
        found += 1;
    }
    if found == 0 {
        bail!(
            "--lidar {}: no file is named after a left image (NAME.png, NAME.pfm or NAME.npy)",
            dir.display()
        );
    }
    Ok(())
}

fn parse_crop(text: &str) -> Result<(usize, usize)> {
    let parsed = text
        .split_once(['x', 'X', '×'])
        .and_then(|(w, h)| Some((w.trim().parse::<usize>().ok()?, h.trim().parse::<usize>().ok()?)));
    match parsed {
        Some((w, h)) if w >= 8 && h >= 8 => Ok((w, h)),
        _ => bail!("--crop {text:?}: expected WxH in pixels, each at least 8, e.g. 384x192"),
    }
}

/// The model as bytes, vetted by the runtime's reader (which checks names, shapes and values
/// without allocating what a bogus header claims, as the Burn reader would).
fn base_model(spec: Option<&str>) -> Result<BaseModel> {
    let source = ModelSource::resolve(spec)?;
    Predictor::validate(&source)?;
    Ok(BaseModel { name: source.name(), bytes: source.bytes().to_vec() })
}

/// Refuses an output that cannot be a file: an existing folder, or a path through a file.
fn check_out(out: &Path) -> Result<()> {
    if out.is_dir() {
        bail!("--out {}: is a folder, not a weights file", out.display());
    }
    if let Some(parent) = out.ancestors().skip(1).find(|p| p.exists()) {
        if !parent.is_dir() && !parent.as_os_str().is_empty() {
            bail!("--out {}: {} is a file, not a folder", out.display(), parent.display());
        }
    }
    Ok(())
}

/// Runs the subcommand.
pub fn run(args: Args) -> Result<()> {
    if let Some(m) = args.minutes {
        if !(m.is_finite() && m > 0.0) {
            bail!("--minutes {m}: must be a positive number of minutes");
        }
    }
    if args.steps == Some(0) {
        bail!("--steps 0: must be at least 1");
    }
    let crop = args.crop.as_deref().map(parse_crop).transpose()?;
    let (files, source) = pair_files(&args)?;
    let base = base_model(args.model.as_deref())?;
    let mut samples = read_pairs(&files)?;
    let (width, height) = (samples[0].width(), samples[0].height());
    let max_disp = args.max_disp.unwrap_or_else(|| max_disp_for_width(width));
    if max_disp < 2 || !max_disp.is_multiple_of(2) {
        bail!("--max-disp {max_disp}: must be an even number of pixels ≥ 2");
    }

    if args.check {
        let c = adapt::self_check(&base.bytes, &samples, Some(max_disp))?;
        eprintln!("stereodnn: model {} at D = {max_disp} px on {} pair(s) of {source}", base.name, c.frames);
        let lr = c.lr_inconsistent_pct.map(|v| format!("{v:.2} %")).unwrap_or("n/a (single-tower)".into());
        println!(
            "photometric {:.4} ({} px), LR-inconsistent {lr} ({} px)",
            c.photometric, c.photometric_pixels, c.lr_checked
        );
        return Ok(());
    }
    let Some(out) = args.out.clone() else { bail!("give --out W.safetensors") };
    let out_dir = args.test_time.then(|| out.clone());
    let out = match &out_dir {
        Some(dir) => {
            if samples.len() != 1 || args.left.as_ref().is_some_and(|l| l.is_dir()) {
                bail!("--test-time adapts on the pair it infers: give --left and --right image files");
            }
            crate::pair::check_out_dir(dir)?;
            dir.join(TEST_TIME_WEIGHTS)
        }
        None => out,
    };
    check_out(&out)?;
    if let Some(dir) = &args.lidar {
        attach_lidar(&mut samples, dir, args.calib.as_deref())?;
    }

    // Held back: the last pairs by name (in a sequence, the frames least like the trained ones).
    let n = samples.len();
    let held = match args.holdout {
        Some(k) => k,
        None if n == 1 => 0,
        None => ((n as f64 / 5.0).round() as usize).clamp(1, MAX_DEFAULT_HOLDOUT),
    };
    if held >= n {
        bail!("--holdout {held}: holds back all {n} pairs, none is left to adapt on");
    }
    let data = if held == 0 {
        AdaptData { val: samples.clone(), train: samples, held_back: false, source }
    } else {
        let val = samples.split_off(n - held);
        AdaptData { train: samples, val, held_back: true, source }
    };

    let budget_s = args.minutes.unwrap_or(DEFAULT_MINUTES) * 60.0;
    let mut settings = AdaptSettings::defaults(width, height, max_disp, budget_s);
    let steps = args.steps.or((args.test_time && args.minutes.is_none()).then_some(TEST_TIME_STEPS));
    if let Some(steps) = steps {
        settings.steps = Some(steps);
        settings.budget_s = None;
    }
    if let Some((w, h)) = crop {
        (settings.crop_width, settings.crop_height) = (w, h);
    }
    if let Some(lr) = args.lr {
        settings.lr = lr;
    }
    settings.val_every = args.val_every;
    settings.seed = args.seed;
    settings.validate()?;
    if settings.crop_width > width || settings.crop_height > height {
        // A crop larger than the frame would be upsampled, and the disparities with it.
        bail!(
            "--crop {}x{}: larger than the {width}×{height} frames",
            settings.crop_width,
            settings.crop_height
        );
    }

    let budget = match settings.steps {
        Some(s) => format!("{s} steps"),
        None => format!("{:.1} min", budget_s / 60.0),
    };
    let validation = if data.held_back {
        let names: Vec<&str> = data.val.iter().map(|s| s.name.as_str()).collect();
        format!("{} held back for validation ({})", data.val.len(), names.join(", "))
    } else {
        "validated on the whole frames".to_string()
    };
    eprintln!(
        "stereodnn: adapting {} at D = {max_disp} px on {} pair(s) of {width}×{height}, {validation}; \
         {}×{} crops, learning rate {:.1e}, {budget}{}",
        base.name,
        data.train.len(),
        settings.crop_width,
        settings.crop_height,
        settings.lr,
        if args.lidar.is_some() { ", with LIDAR" } else { "" }
    );

    // Ctrl-C / SIGTERM: finish the current step, keep the best so far, exit. A second one exits at once.
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register_conditional_shutdown(sig, 130, stop.clone())
            .context("installing the Ctrl-C handler")?;
        signal_hook::flag::register(sig, stop.clone()).context("installing the Ctrl-C handler")?;
    }
    let opts = AdaptOptions { out: out.clone(), resume: args.resume, stop, progress: !args.quiet };
    if let Some(dir) = &out_dir {
        std::fs::create_dir_all(dir).with_context(|| format!("creating output folder {}", dir.display()))?;
    }
    let summary = adapt::adapt(&base, &data, &settings, &opts)?;

    let (b, k) = (summary.base, summary.best.check);
    let lr = match (b.lr_inconsistent_pct, k.lr_inconsistent_pct) {
        (Some(x), Some(y)) => format!(", LR-inconsistent {x:.2} → {y:.2} %"),
        _ => String::new(),
    };
    let what = if data.held_back { "held-back pairs" } else { "whole frames" };
    eprintln!(
        "stereodnn: {what}: photometric {:.4} → {:.4}{lr} (kept: step {} of {}{})",
        b.photometric,
        k.photometric,
        summary.best.step,
        summary.end_step,
        match summary.rollbacks {
            0 => String::new(),
            r => format!(", {r} roll-back(s)"),
        }
    );
    if let Some(why) = &summary.stopped_early {
        eprintln!("stereodnn: stopped early: {why}");
    }
    eprintln!(
        "stereodnn: {} steps, {:.2} s per step, {:.1} min in all; wrote {}",
        summary.end_step - summary.start_step,
        summary.mean_step_s,
        summary.elapsed_s / 60.0,
        out.display()
    );
    if summary.interrupted {
        eprintln!(
            "stereodnn: stopped at step {}: {} holds the best so far; continue with the same command and --resume",
            summary.end_step,
            out.display()
        );
    } else if let Some(dir) = &out_dir {
        infer_adapted(&args, &out, dir, width)?;
    }
    Ok(())
}

/// `--test-time`'s second half: the pair through the adapted weights with `infer`'s defaults.
fn infer_adapted(args: &Args, weights: &Path, dir: &Path, width: usize) -> Result<()> {
    let (Some(left), Some(right)) = (&args.left, &args.right) else { bail!("give --left and --right") };
    let spec = weights.to_string_lossy();
    let mut predictor = crate::pair::load_predictor(
        Some(&spec),
        &crate::predict::EngineChoice::Runtime,
        stereodnn_core::Readout::DEFAULT,
        args.max_disp,
        width,
    )?
    .with_refine(Some(stereodnn_predict::Refinement::DEFAULT))?;
    let result = crate::pair::infer_pair(&mut predictor, left, right, 1.0, None)?;
    let colour_max_px = predictor.max_disp() as f32;
    crate::pair::write_outputs(dir, &result, colour_max_px, stereodnn_viz::Colormap::Kitti, None)?;
    eprintln!(
        "stereodnn: inferred with the adapted weights in {:.2} s → {}",
        result.network_ms / 1e3,
        dir.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crops_parse_and_bad_ones_are_refused() {
        assert_eq!(parse_crop("384x192").unwrap(), (384, 192));
        assert_eq!(parse_crop("96×64").unwrap(), (96, 64));
        for bad in ["384", "x192", "4x4", "ax b", ""] {
            assert!(parse_crop(bad).is_err(), "{bad}");
        }
    }
}
