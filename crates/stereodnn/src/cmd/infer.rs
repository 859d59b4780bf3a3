//! `stereodnn infer`: disparity, depth, point cloud and top-down view of rectified pairs, or of
//! raw pairs rectified first with `--stereo-calib`.

use crate::pair::{
    check_mem_limit, check_out_dir, check_scale, encode_rectification_json, encode_rgb_png, human_bytes,
    infer_images, infer_pair, load_predictor, load_stereo_calib, memory_budget, read_rectified_pair,
    write_outputs, write_outputs_with,
};
use crate::predict::{EngineArgs, ReadoutArgs, RefineArgs, Refinement};
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use std::time::Instant;
use stereodnn_core::StereoCalibration;

/// Arguments of `stereodnn infer`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Left image, or a folder of left images (pairs are matched by file name).
    #[arg(long)]
    pub left: PathBuf,
    /// Right image, or a folder of right images.
    #[arg(long)]
    pub right: PathBuf,
    /// Bundled model name or a weights file (.safetensors); default: the embedded default model.
    #[arg(long)]
    pub model: Option<String>,
    /// Maximum disparity in pixels at network resolution (even; with --scale S it reaches
    /// max-disp / S input pixels); default: picked from the network's input width, and said.
    #[arg(long)]
    pub max_disp: Option<usize>,
    /// Output folder (created if missing).
    #[arg(long, default_value = "stereodnn-out")]
    pub out: PathBuf,
    /// Calibration of a rectified rig: KITTI calib_cam_to_cam.txt (raw or 2015 per-frame), Middlebury
    /// calib.txt, or JSON (our rectification.json, or stereodemo's fx/baseline_meters/cx0/cy).
    #[arg(long, conflicts_with_all = ["focal_px", "baseline_m"])]
    pub calib: Option<PathBuf>,
    /// Unrectified pairs: the stereo calibration of the camera, one OpenCV FileStorage file (YAML
    /// or JSON: K1 D1 K2 D2 R T, image size; T in metres) or two ROS camera_info files (left,
    /// right). The pairs are rectified (OpenCV's stereoRectify, alpha 0) before the network; the
    /// outputs are in the rectified left frame, with rectification.json and left_rectified.png.
    #[arg(long, num_args = 1..=2, value_name = "FILE", conflicts_with_all = ["calib", "focal_px", "baseline_m"])]
    pub stereo_calib: Option<Vec<PathBuf>>,
    /// Focal length in pixels at the input resolution (with --baseline-m).
    #[arg(long, requires = "baseline_m")]
    pub focal_px: Option<f64>,
    /// Baseline in metres (with --focal-px).
    #[arg(long, requires = "focal_px")]
    pub baseline_m: Option<f64>,
    /// Principal point difference cx_right − cx_left in pixels (Middlebury's doffs).
    #[arg(long, default_value_t = 0.0)]
    pub doffs_px: f64,
    /// Resize the images by this factor before the network, in (0, 4] (outputs stay at input
    /// resolution; time grows about as S³).
    #[arg(long, default_value_t = 1.0)]
    pub scale: f64,
    #[command(flatten)]
    pub engine: EngineArgs,
    #[command(flatten)]
    pub readout: ReadoutArgs,
    #[command(flatten)]
    pub refine: RefineArgs,
    /// Colour map of disparity_color.png.
    #[arg(long, value_enum, default_value_t = ColormapArg::Kitti)]
    pub colormap: ColormapArg,
    /// Memory limit in GiB: the network keeps as much of its full-size 3D level's skip as fits
    /// (faster; the rest is recomputed in slabs, the output the same; default budget 1 GB, or the
    /// available memory if less), and requests that do not fit even recomputing all of it are
    /// refused (default: over the available memory).
    #[arg(long)]
    pub mem_limit_gib: Option<f64>,
}

/// Colour maps on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ColormapArg {
    /// KITTI's devkit colour map.
    Kitti,
    /// The paper's KRYGCBMW map.
    Paper,
}

impl From<ColormapArg> for stereodnn_viz::Colormap {
    fn from(c: ColormapArg) -> Self {
        match c {
            ColormapArg::Kitti => stereodnn_viz::Colormap::Kitti,
            ColormapArg::Paper => stereodnn_viz::Colormap::Paper,
        }
    }
}

/// One pair to process and where its outputs go.
struct Job {
    name: String,
    left: PathBuf,
    right: PathBuf,
    out_dir: PathBuf,
}

fn list_images(dir: &Path) -> Result<Vec<(String, PathBuf)>> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).with_context(|| format!("reading folder {}", dir.display()))? {
        let path = entry.with_context(|| format!("reading folder {}", dir.display()))?.path();
        let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
        if matches!(ext.as_deref(), Some("png" | "jpg" | "jpeg")) {
            let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            out.push((name, path));
        }
    }
    out.sort();
    Ok(out)
}

fn jobs(args: &Args) -> Result<Vec<Job>> {
    match (args.left.is_dir(), args.right.is_dir()) {
        (false, false) => Ok(vec![Job {
            name: "pair".into(),
            left: args.left.clone(),
            right: args.right.clone(),
            out_dir: args.out.clone(),
        }]),
        (true, true) => {
            let lefts = list_images(&args.left)?;
            let rights: std::collections::HashMap<String, PathBuf> =
                list_images(&args.right)?.into_iter().collect();
            let mut jobs = Vec::new();
            for (name, left) in lefts {
                if let Some(right) = rights.get(&name) {
                    let stem = Path::new(&name)
                        .file_stem()
                        .map(|s| s.to_string_lossy().into_owned())
                        .unwrap_or(name.clone());
                    jobs.push(Job { out_dir: args.out.join(&stem), name, left, right: right.clone() });
                }
            }
            if jobs.is_empty() {
                bail!(
                    "no pairs: no image in {} has a file of the same name in {}",
                    args.left.display(),
                    args.right.display()
                );
            }
            Ok(jobs)
        }
        _ => bail!("--left and --right must both be files or both be folders"),
    }
}

fn calibration(args: &Args, width: usize, height: usize) -> Result<Option<StereoCalibration>> {
    if let Some(path) = &args.calib {
        return Ok(Some(stereodnn_io::calib::read_stereo_calibration(path)?));
    }
    match (args.focal_px, args.baseline_m) {
        (Some(f), Some(b)) => {
            // Only the point cloud uses the principal point; without a file, the image centre.
            let (cx, cy) = (width as f64 / 2.0, height as f64 / 2.0);
            Ok(Some(StereoCalibration::new(f, cx, cy, b, args.doffs_px)?))
        }
        _ => Ok(None),
    }
}

fn image_dimensions(path: &Path) -> Result<(usize, usize)> {
    let reader = image::ImageReader::open(path)
        .and_then(|r| r.with_guessed_format())
        .with_context(|| format!("opening {}", path.display()))?;
    let (w, h) =
        reader.into_dimensions().with_context(|| format!("{}: not a readable image", path.display()))?;
    Ok((w as usize, h as usize))
}

/// One raw pair: read, checked against the calibration's size, rectified, through the network.
fn rectified_job(
    predictor: &mut crate::predict::Predictor,
    rig: &stereodnn_calib::CalibratedRig,
    rectifier: &stereodnn_calib::StereoRectifier,
    job: &Job,
    args: &Args,
) -> Result<crate::pair::PairResult> {
    let (left, right) = read_rectified_pair(rig, rectifier, &job.left, &job.right)?;
    let what = format!("{} (rectified)", job.left.display());
    infer_images(predictor, left, right, &what, args.scale, args.mem_limit_gib)
}

/// Runs the subcommand.
pub fn run(args: Args) -> Result<()> {
    check_scale(args.scale)?;
    check_mem_limit(args.mem_limit_gib)?;
    check_out_dir(&args.out)?;
    let jobs = jobs(&args)?;
    // The calibration is read (and refused) before the images and the network.
    let stereo_rig = args.stereo_calib.as_deref().map(load_stereo_calib).transpose()?;
    // The first pair's size picks the max disparity (and the default principal point) for all.
    let (w0, h0) = image_dimensions(&jobs[0].left)?;
    let (calib, rectify) = match &stereo_rig {
        Some(rig) => {
            rig.check_image_size(&jobs[0].left.display().to_string(), w0, h0)?;
            (Some(rig.stereo_calibration()?), Some((rig, rig.rectifier()?, encode_rectification_json(rig)?)))
        }
        None => (calibration(&args, w0, h0)?, None),
    };
    let (net_width, _) = stereodnn_data::augment::scaled_size(w0, h0, args.scale);
    let refine = args.refine.refine()?;
    let engine = args.engine.choice()?;
    let mut predictor =
        load_predictor(args.model.as_deref(), &engine, args.readout.readout()?, args.max_disp, net_width)?
            .with_refine(refine)?
            .with_right_context(args.refine.right_context_px())
            .with_memory_budget(memory_budget(args.mem_limit_gib));
    eprintln!(
        "stereodnn: model {}: {} preset, D = {} px; engine {}{}, refinement {}",
        predictor.label(),
        predictor.preset(),
        predictor.max_disp(),
        engine.label(),
        predictor.readout().map(|r| format!(", {r}")).unwrap_or_default(),
        Refinement::label(refine)
    );

    // The network's reach in output pixels, so a scaled run keeps the colours of a plain one.
    let colour_max_px = predictor.max_disp() as f32 / args.scale as f32;
    let bar = (jobs.len() > 1).then(|| stereodnn_io::progress::bar(jobs.len() as u64, "infer", true));
    let t_all = Instant::now();
    let mut network_ms = Vec::with_capacity(jobs.len());
    // What the runtime's memory plan was, once per distinct plan (pairs of one size share one).
    let mut plans: Vec<String> = Vec::new();
    for job in &jobs {
        let result = match &rectify {
            Some((rig, rectifier, json)) => {
                rectified_job(&mut predictor, rig, rectifier, job, &args).map(|r| (r, Some(json)))
            }
            None => infer_pair(&mut predictor, &job.left, &job.right, args.scale, args.mem_limit_gib)
                .map(|r| (r, None)),
        };
        // Name the pair only in folder mode: a single pair's errors already name its files.
        let (result, json) =
            if jobs.len() > 1 { result.with_context(|| format!("pair {}", job.name))? } else { result? };
        match json {
            Some(json) => {
                let extra = vec![
                    ("rectification.json", json.clone()),
                    ("left_rectified.png", encode_rgb_png(&result.left, "left_rectified.png")?),
                ];
                write_outputs_with(
                    &job.out_dir,
                    &result,
                    colour_max_px,
                    args.colormap.into(),
                    calib.as_ref(),
                    extra,
                )?
            }
            None => {
                write_outputs(&job.out_dir, &result, colour_max_px, args.colormap.into(), calib.as_ref())?
            }
        };
        network_ms.push(result.network_ms);
        if let Some(plan) = predictor.memory_plan() {
            let said = format!("{plan}, peak about {}", human_bytes(plan.peak_bytes));
            if !plans.contains(&said) {
                plans.push(said);
            }
        }
        if let Some(b) = &bar {
            b.inc(1);
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let total_s = t_all.elapsed().as_secs_f64();
    network_ms.sort_by(f64::total_cmp);
    let median = network_ms[network_ms.len() / 2];
    eprintln!(
        "stereodnn: {} pair(s) in {:.2} s ({:.2} pairs/s; network median {:.0} ms{}{}) → {}",
        jobs.len(),
        total_s,
        jobs.len() as f64 / total_s,
        median,
        if refine.is_some() { " with the refinement" } else { "" },
        plans.iter().map(|p| format!("; {p}")).collect::<String>(),
        args.out.display()
    );
    Ok(())
}
