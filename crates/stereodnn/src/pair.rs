//! One pair through the network and out to disk, shared by `infer`, `demo` and `eval`: the checks
//! made before the network runs (scale, memory, output folder), the predictor with its max
//! disparity picked for the image, and the standard output files.

use crate::predict::{max_disp_for_width, EngineChoice, ModelSource, Predictor};
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use std::time::Instant;
use stereodnn_core::{DisparityMap, ImageRgb, Readout, StereoCalibration};

/// What one inference produced, for summaries and the demo.
pub struct PairResult {
    /// Left disparity at input resolution, px.
    pub disparity: DisparityMap,
    /// The left image (for colours).
    pub left: ImageRgb,
    /// Network time in milliseconds, with the refinement when there is one (excluding I/O).
    pub network_ms: f64,
}

/// Bytes as a short human number (MiB below 1 GiB, GiB above).
pub fn human_bytes(b: u64) -> String {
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

/// The memory budget the runtime plans for under `--mem-limit-gib` (`limit_gib`): the limit, or
/// without one [`stereodnn_runtime::DEFAULT_MEMORY_BUDGET_BYTES`] (1 GB), less if less memory is
/// available. Within it the full-size 3D level's skip is kept whole (computed once); over it, it
/// is recomputed in slabs.
pub fn memory_budget(limit_gib: Option<f64>) -> u64 {
    match limit_gib {
        Some(g) => (g * (1u64 << 30) as f64) as u64,
        None => {
            let available = stereodnn_core::process::available_memory_bytes().unwrap_or(u64::MAX);
            stereodnn_runtime::DEFAULT_MEMORY_BUDGET_BYTES.min(available)
        }
    }
}

/// Refuses a request whose estimated peak memory, in the plan the predictor's memory budget
/// picks, exceeds the limit, naming a way out.
pub fn check_memory(
    predictor: &Predictor,
    height: usize,
    width: usize,
    limit_gib: Option<f64>,
) -> Result<()> {
    let plan = stereodnn_runtime::plan_memory(
        predictor.preset(),
        predictor.max_disp(),
        height,
        width,
        predictor.memory_budget(),
    )?;
    let need = plan.peak_bytes;
    let (limit, what) = match limit_gib {
        Some(g) => ((g * (1u64 << 30) as f64) as u64, "--mem-limit-gib"),
        None => match stereodnn_core::process::available_memory_bytes() {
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
    infer_images(predictor, left, right, &left_path.display().to_string(), scale, mem_limit_gib)
}

/// [`infer_pair`] on images already in memory (e.g. rectified); `what` names the pair in errors.
pub fn infer_images(
    predictor: &mut Predictor,
    left: ImageRgb,
    right: ImageRgb,
    what: &str,
    scale: f64,
    mem_limit_gib: Option<f64>,
) -> Result<PairResult> {
    let scaled = |img: &ImageRgb| stereodnn_data::augment::scale_image(img, scale);
    let (small_l, small_r) = (scaled(&left)?, scaled(&right)?);
    check_max_disp(predictor.max_disp(), small_l.width())
        .with_context(|| format!("{what}: {}×{} px", left.width(), left.height()))?;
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
    write_outputs_with(dir, result, colour_max_px, colormap, calib, Vec::new())
}

/// [`write_outputs`] plus `extra` files (name, bytes), written in the same all-or-nothing set.
pub fn write_outputs_with(
    dir: &Path,
    result: &PairResult,
    colour_max_px: f32,
    colormap: stereodnn_viz::Colormap,
    calib: Option<&StereoCalibration>,
    extra: Vec<(&str, Vec<u8>)>,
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
    files.extend(extra);
    write_all_or_nothing(dir, files)
}

/// Writes each (name, bytes) into `dir` (created) atomically; on a failure removes what this call
/// wrote, so no partial set is left.
pub fn write_all_or_nothing(dir: &Path, files: Vec<(&str, Vec<u8>)>) -> Result<Vec<PathBuf>> {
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
    engine: &EngineChoice,
    readout: Readout,
    max_disp: Option<usize>,
    width_at_network: usize,
) -> Result<Predictor> {
    let source = ModelSource::resolve(model)?;
    let probe = crate::predict::load(&source, engine, max_disp, readout)?;
    if max_disp.is_some() || !probe.max_disp_is_free() {
        return Ok(probe);
    }
    let auto = max_disp_for_width(width_at_network);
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
    crate::predict::load(&source, engine, Some(auto), readout)
}

/// Reads `--stereo-calib` (one OpenCV file, or two ROS `camera_info` files: left, right) and
/// says what it gives.
pub fn load_stereo_calib(paths: &[PathBuf]) -> Result<stereodnn_calib::CalibratedRig> {
    let rig = stereodnn_calib::CalibratedRig::read(paths)?;
    // Depth needs a horizontal rig with the right camera on the right: refuse others up front.
    let calib = rig.stereo_calibration()?;
    let size = rig.size();
    eprintln!(
        "stereodnn: rectifying {}×{} px pairs: focal length {:.2} px, baseline {:.4} m ({})",
        size.width_px, size.height_px, calib.focal_px, calib.baseline_m, rig.method
    );
    Ok(rig)
}

/// Reads a raw pair, checks both images against the calibration's size and rectifies them.
pub fn read_rectified_pair(
    rig: &stereodnn_calib::CalibratedRig,
    rectifier: &stereodnn_calib::StereoRectifier,
    left_path: &Path,
    right_path: &Path,
) -> Result<(ImageRgb, ImageRgb)> {
    let left = stereodnn_io::read_image(left_path)?;
    let right = stereodnn_io::read_image(right_path)?;
    for (path, img) in [(left_path, &left), (right_path, &right)] {
        rig.check_image_size(&path.display().to_string(), img.width(), img.height())?;
    }
    Ok(rectifier.rectify(&left, &right))
}

/// An RGB image as PNG bytes.
pub fn encode_rgb_png(img: &ImageRgb, what: &str) -> Result<Vec<u8>> {
    let mut bytes = Vec::new();
    let enc = image::codecs::png::PngEncoder::new(&mut bytes);
    let (w, h) = (img.width() as u32, img.height() as u32);
    image::ImageEncoder::write_image(enc, &img.to_interleaved_u8(), w, h, image::ExtendedColorType::Rgb8)
        .with_context(|| format!("encoding {what}"))?;
    Ok(bytes)
}

/// `rectification.json`: the rectified rig (focal length, baseline, size, principal point) and
/// R1, R2, P1, P2, Q.
pub fn encode_rectification_json(rig: &stereodnn_calib::CalibratedRig) -> Result<Vec<u8>> {
    let mut bytes = serde_json::to_vec_pretty(&rig.summary()).context("encoding rectification.json")?;
    bytes.push(b'\n');
    Ok(bytes)
}
