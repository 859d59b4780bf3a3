//! `stereodnn infer`: disparity, depth, point cloud and top-down view of rectified pairs.

use crate::predict::{
    auto_max_disp, refine_label, EngineKind, ModelSource, Predictor, ReadoutArgs, RefineArgs,
};
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use std::time::Instant;
use stereodnn_core::{DisparityMap, ImageRgb, Readout, StereoCalibration};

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
    /// Calibration file: KITTI calib_cam_to_cam.txt (raw or 2015 per-frame) or Middlebury calib.txt.
    #[arg(long, conflicts_with_all = ["focal_px", "baseline_m"])]
    pub calib: Option<PathBuf>,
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
    /// Which implementation runs the network.
    #[arg(long, value_enum, default_value_t = EngineKind::Runtime)]
    pub engine: EngineKind,
    #[command(flatten)]
    pub readout: ReadoutArgs,
    #[command(flatten)]
    pub refine: RefineArgs,
    /// Colour map of disparity_color.png.
    #[arg(long, value_enum, default_value_t = ColormapArg::Kitti)]
    pub colormap: ColormapArg,
    /// Refuse requests whose estimated memory exceeds this many GiB (default: available memory).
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

/// What one inference produced, for summaries and the demo.
pub struct PairResult {
    /// Left disparity at input resolution, px.
    pub disparity: DisparityMap,
    /// The left image (for colours).
    pub left: ImageRgb,
    /// Network time in milliseconds, with the refinement when there is one (excluding I/O).
    pub network_ms: f64,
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

/// Memory the system can give us now (`MemAvailable`), in bytes.
pub fn available_memory_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// Bytes as a short human number (MiB below 1 GiB, GiB above).
fn human_bytes(b: u64) -> String {
    let mib = b as f64 / (1u64 << 20) as f64;
    if mib < 1024.0 {
        format!("{mib:.1} MiB")
    } else {
        format!("{:.2} GiB", mib / 1024.0)
    }
}

/// Checks `--mem-limit-gib`.
pub fn check_mem_limit(limit_gib: Option<f64>) -> Result<()> {
    if let Some(g) = limit_gib {
        if !(g.is_finite() && g > 0.0) {
            bail!("--mem-limit-gib {g}: must be a positive number of GiB");
        }
    }
    Ok(())
}

/// Refuses a request whose estimated peak memory exceeds the limit, naming a way out.
pub fn check_memory(
    predictor: &Predictor,
    height: usize,
    width: usize,
    limit_gib: Option<f64>,
) -> Result<()> {
    let need =
        stereodnn_runtime::estimate_peak_bytes(predictor.preset(), predictor.max_disp(), height, width)?;
    let (limit, what) = match limit_gib {
        Some(g) => ((g * (1u64 << 30) as f64) as u64, "--mem-limit-gib"),
        None => match available_memory_bytes() {
            Some(b) => (b, "available memory"),
            None => return Ok(()),
        },
    };
    if need > limit {
        bail!(
            "{width}×{height} px (at network resolution) at max disparity {} needs about {} \
             (cost volume and activations), more than the {} limit ({what}): use --scale 0.5 or a \
             smaller --max-disp",
            predictor.max_disp(),
            human_bytes(need),
            human_bytes(limit),
        );
    }
    Ok(())
}

/// Refuses a `--scale` outside (0, 4] (NaN included).
pub fn check_scale(scale: f64) -> Result<()> {
    if !(scale > 0.0 && scale <= 4.0) {
        bail!("--scale {scale}: must be in (0, 4]");
    }
    Ok(())
}

/// Checks a max disparity against the image width (at network resolution).
pub fn check_max_disp(max_disp: usize, width: usize) -> Result<()> {
    stereodnn_core::MaxDisparity::new(max_disp, "--max-disp")?;
    if max_disp > width {
        bail!("--max-disp {max_disp}: larger than the image width ({width} px at network resolution)");
    }
    Ok(())
}

/// Runs the network on one pair at `scale` and returns the disparity at input resolution.
pub fn infer_pair(
    predictor: &mut Predictor,
    left_path: &Path,
    right_path: &Path,
    scale: f64,
    mem_limit_gib: Option<f64>,
) -> Result<PairResult> {
    let pair = stereodnn_io::read_stereo_pair(left_path, right_path)?;
    let (left, right) = pair.into_parts();
    let scaled = |img: &ImageRgb| stereodnn_data::augment::scale_image(img, scale);
    let (small_l, small_r) = (scaled(&left)?, scaled(&right)?);
    check_max_disp(predictor.max_disp(), small_l.width())
        .with_context(|| format!("{}: {}×{} px", left_path.display(), left.width(), left.height()))?;
    check_memory(predictor, small_l.height(), small_l.width(), mem_limit_gib)?;
    let t0 = Instant::now();
    let disp_small = predictor.predict(&small_l, &small_r)?;
    let network_ms = t0.elapsed().as_secs_f64() * 1e3;
    // The same resampling as `eval --scale`, so `infer --scale S` followed by `score` reproduces it.
    let disparity = stereodnn_eval::to_resolution(&disp_small, left.width(), left.height())?;
    Ok(PairResult { disparity, left, network_ms })
}

/// Checks early that `dir` can be an output folder: its nearest existing ancestor must be a folder
/// (so a bad `--out` fails before the network runs, not after).
pub fn check_out_dir(dir: &Path) -> Result<()> {
    let mut p = Some(dir);
    while let Some(q) = p {
        let q = if q.as_os_str().is_empty() { Path::new(".") } else { q };
        match std::fs::metadata(q) {
            Ok(m) if m.is_dir() => return Ok(()),
            Ok(_) => bail!("output folder {}: {} is a file, not a folder", dir.display(), q.display()),
            Err(_) => p = q.parent(),
        }
    }
    Ok(())
}

/// Writes the standard outputs of one pair into `dir`. Every output is encoded first and each file
/// is written atomically, so a failure leaves no half-written file (and none at all unless the
/// failure is in the writing itself). `colour_max_px` is the disparity, in pixels of the output,
/// that the colour map's end stands for.
pub fn write_outputs(
    dir: &Path,
    result: &PairResult,
    colour_max_px: f32,
    colormap: stereodnn_viz::Colormap,
    calib: Option<&StereoCalibration>,
) -> Result<Vec<PathBuf>> {
    let d = &result.disparity;
    let (w, h) = (d.width(), d.height());
    let encode_png = |rgb: &[u8], w: usize, h: usize, what: &str| -> Result<Vec<u8>> {
        let mut bytes = Vec::new();
        let enc = image::codecs::png::PngEncoder::new(&mut bytes);
        image::ImageEncoder::write_image(enc, rgb, w as u32, h as u32, image::ExtendedColorType::Rgb8)
            .with_context(|| format!("encoding {what}"))?;
        Ok(bytes)
    };
    let encode_u16 = |values: &[u16], what: &str| -> Result<Vec<u8>> {
        let buf =
            image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(w as u32, h as u32, values.to_vec())
                .with_context(|| format!("encoding {what}: buffer does not match {w}×{h}"))?;
        let mut bytes = std::io::Cursor::new(Vec::new());
        image::DynamicImage::ImageLuma16(buf)
            .write_to(&mut bytes, image::ImageFormat::Png)
            .with_context(|| format!("encoding {what}"))?;
        Ok(bytes.into_inner())
    };
    let mut files: Vec<(&str, Vec<u8>)> = vec![
        ("disparity.png", encode_u16(&stereodnn_io::kitti_png::encode_kitti_values(d), "disparity.png")?),
        ("disparity.pfm", stereodnn_io::pfm::encode_pfm(d, stereodnn_io::pfm::Endian::Little)),
        (
            "disparity_color.png",
            encode_png(&stereodnn_viz::colorize(d, colormap, colour_max_px), w, h, "disparity_color.png")?,
        ),
    ];
    if let Some(calib) = calib {
        let depth = stereodnn_viz::depth_from_disparity(d, calib);
        files.push(("depth.png", encode_u16(&stereodnn_viz::encode_depth_values(&depth), "depth.png")?));
        let cloud = stereodnn_viz::point_cloud_from_disparity(d, calib, Some(&result.left), None)?;
        files.push(("cloud.ply", stereodnn_viz::encode_ply(&cloud)?));
        let view = stereodnn_viz::render_topdown(&cloud, None, &stereodnn_viz::TopDownConfig::default());
        files.push(("topdown.png", encode_png(&view.rgb, view.width, view.height, "topdown.png")?));
    }
    std::fs::create_dir_all(dir).with_context(|| format!("creating output folder {}", dir.display()))?;
    let mut written: Vec<PathBuf> = Vec::new();
    for (name, bytes) in files {
        let p = dir.join(name);
        if let Err(e) = stereodnn_io::atomic::write_atomic(&p, &bytes) {
            // Leave no half set: take back what this call wrote.
            for q in &written {
                let _ = std::fs::remove_file(q);
            }
            return Err(e.into());
        }
        written.push(p);
    }
    Ok(written)
}

/// Resolves the model and the max disparity for an image `width` wide, saying what was picked.
pub fn load_predictor(
    model: Option<&str>,
    engine: EngineKind,
    readout: Readout,
    max_disp: Option<usize>,
    width_at_network: usize,
) -> Result<Predictor> {
    let source = ModelSource::resolve(model)?;
    let probe = Predictor::load(&source, engine, max_disp, readout)?;
    if max_disp.is_some() || !probe.max_disp_is_free() {
        return Ok(probe);
    }
    let auto = auto_max_disp(width_at_network).min(width_at_network / 2 * 2).max(2);
    if auto == probe.max_disp() {
        eprintln!("stereodnn: max disparity {auto} px (picked for a width of {width_at_network} px)");
        return Ok(probe);
    }
    eprintln!(
        "stereodnn: max disparity {auto} px (picked for a width of {width_at_network} px; the model was trained at {}); \
         set --max-disp to change it",
        probe.trained_max_disp()
    );
    drop(probe);
    Predictor::load(&source, engine, Some(auto), readout)
}

/// Runs the subcommand.
pub fn run(args: Args) -> Result<()> {
    check_scale(args.scale)?;
    check_mem_limit(args.mem_limit_gib)?;
    check_out_dir(&args.out)?;
    let jobs = jobs(&args)?;
    // The first pair's size picks the max disparity (and the default principal point) for all.
    let (w0, h0) = image_dimensions(&jobs[0].left)?;
    let calib = calibration(&args, w0, h0)?;
    let (net_width, _) = stereodnn_data::augment::scaled_size(w0, h0, args.scale);
    let refine = args.refine.refine()?;
    let mut predictor = load_predictor(
        args.model.as_deref(),
        args.engine,
        args.readout.readout()?,
        args.max_disp,
        net_width,
    )?
    .with_refine(refine)?;
    eprintln!(
        "stereodnn: model {} ({}), engine {:?}{}, refinement {}",
        predictor.label(),
        predictor.preset(),
        args.engine,
        predictor.readout().map(|r| format!(", {r}")).unwrap_or_default(),
        refine_label(refine)
    );

    // The network's reach in output pixels, so a scaled run keeps the colours of a plain one.
    let colour_max_px = predictor.max_disp() as f32 / args.scale as f32;
    let bar = (jobs.len() > 1).then(|| crate::progress::bar(jobs.len() as u64, "infer"));
    let t_all = Instant::now();
    let mut network_ms = Vec::with_capacity(jobs.len());
    for job in &jobs {
        let result = infer_pair(&mut predictor, &job.left, &job.right, args.scale, args.mem_limit_gib);
        // Name the pair only in folder mode: a single pair's errors already name its files.
        let result =
            if jobs.len() > 1 { result.with_context(|| format!("pair {}", job.name))? } else { result? };
        write_outputs(&job.out_dir, &result, colour_max_px, args.colormap.into(), calib.as_ref())?;
        network_ms.push(result.network_ms);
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
        "stereodnn: {} pair(s) in {:.2} s ({:.2} pairs/s; network median {:.0} ms{}) → {}",
        jobs.len(),
        total_s,
        jobs.len() as f64 / total_s,
        median,
        if refine.is_some() { " with the refinement" } else { "" },
        args.out.display()
    );
    Ok(())
}
