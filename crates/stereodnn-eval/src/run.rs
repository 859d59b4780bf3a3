//! Running one predictor over a dataset and counting the metrics of every image.

use crate::outputs::ImageSink;
use crate::result::{ImageResult, ModelReport, Protocol};
use crate::split;
use crate::EvalError;
use std::collections::{HashMap, HashSet};
use std::fmt::Display;
use std::time::Instant;
use stereodnn_core::{DisparityMap, ImageRgb};
use stereodnn_data::StereoDataset;
use stereodnn_metrics::{
    evaluate_image, match_resolution, photometric_counts, EvalConfig, EvalMasks, Evaluator, PhotometricCounts,
};

/// Settings of one evaluation run.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// The benchmark's conventions.
    pub protocol: Protocol,
    /// Run the predictor on the pair resized by this factor (1 = full size, 0.5 = half; each side
    /// rounded, [`stereodnn_data::augment::scaled_size`]); the prediction is brought back to the
    /// ground truth's size with [`to_resolution`].
    pub scale: f64,
    /// KITTI: evaluate what the benchmark's 16-bit PNG would hold ([`quantize_kitti_png`]).
    pub quantize_kitti: bool,
    /// Middlebury: clip valid predictions to `[0, this]` px at ground-truth resolution, for images
    /// without an entry in [`EvalOptions::max_disp_by_image`].
    pub max_disp_px: Option<f32>,
    /// Middlebury: per-image clip (the scene's `ndisp`), by sample name.
    pub max_disp_by_image: HashMap<String, f32>,
    /// Only these dataset indices, in this order (default: all).
    pub indices: Option<Vec<usize>>,
    /// Only samples with these names ([`split::name_matches`]); every name must be found.
    pub names: Option<Vec<String>>,
    /// Stop after this many evaluated samples.
    pub limit: Option<usize>,
    /// Draw a progress bar on stderr (hidden anyway when stderr is not a terminal).
    pub progress: bool,
}

impl EvalOptions {
    /// Defaults for `protocol`: full size, KITTI quantisation on for KITTI, no clip, all images.
    pub fn new(protocol: Protocol) -> Self {
        Self {
            protocol,
            scale: 1.0,
            quantize_kitti: protocol == Protocol::Kitti,
            max_disp_px: None,
            max_disp_by_image: HashMap::new(),
            indices: None,
            names: None,
            limit: None,
            progress: false,
        }
    }
}

/// What the benchmark's 16-bit PNG makes of a prediction: `I = max(round(d · 256), 1)` (clamped
/// to 65535) for valid pixels, read back as `I / 256`; non-finite values become invalid.
pub fn quantize_kitti_png(disp: &DisparityMap) -> DisparityMap {
    let codes = stereodnn_io::kitti_png::encode_kitti_values(disp);
    let values: Vec<f32> = codes.iter().map(|c| f32::from(*c) / 256.0).collect();
    let valid: Vec<bool> = codes.iter().map(|c| *c > 0).collect();
    // Same size as `disp`, so this cannot fail.
    DisparityMap::new(disp.width(), disp.height(), values, valid).unwrap_or_else(|_| disp.clone())
}

/// Brings a prediction to `width × height` as Middlebury's evaldisp does: each pixel takes the
/// nearest source pixel (`src(x · w / W, y · h / H)`) and values are multiplied by `W / w`.
/// Exact factors 1, 2 and 4 go through `stereodnn_metrics::match_resolution`.
pub fn to_resolution(est: &DisparityMap, width: usize, height: usize) -> Result<DisparityMap, EvalError> {
    let (w, h) = (est.width(), est.height());
    if (w, h) == (width, height) {
        return Ok(est.clone());
    }
    if w == 0 || h == 0 || width == 0 || height == 0 {
        return Err(EvalError::Config(format!("cannot resize a {w}×{h} prediction to {width}×{height}")));
    }
    if let Ok((up, _)) = match_resolution(est, width, height) {
        return Ok(up);
    }
    let factor = width as f32 / w as f32;
    let n = width * height;
    let (mut values, mut valid) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for y in 0..height {
        let sy = (y * h / height).min(h - 1);
        for x in 0..width {
            let i = sy * w + (x * w / width).min(w - 1);
            values.push(est.values_px()[i] * factor);
            valid.push(est.valid()[i]);
        }
    }
    DisparityMap::new(width, height, values, valid).map_err(|e| EvalError::Config(e.to_string()))
}

fn progress_bar(len: usize, model: &str, show: bool) -> indicatif::ProgressBar {
    stereodnn_io::progress::bar(len as u64, &format!("eval {model}"), show)
}

/// Runs `predict` over `dataset` and counts every image with a ground truth.
///
/// `predict` gets the (resized) left and right images and returns the left disparity at that
/// size, in pixels of that size. Every `sink` sees each sample with its prediction at the
/// sample's resolution (after quantisation, i.e. exactly what was scored).
pub fn evaluate<F, E>(
    dataset: &dyn StereoDataset,
    model: &str,
    mut predict: F,
    options: &EvalOptions,
    sinks: &mut [&mut dyn ImageSink],
) -> Result<ModelReport, EvalError>
where
    F: FnMut(&ImageRgb, &ImageRgb) -> Result<DisparityMap, E>,
    E: Display,
{
    if !(options.scale.is_finite() && options.scale > 0.0) {
        return Err(EvalError::Config(format!("scale factor must be > 0, got {}", options.scale)));
    }
    if let Some(m) = options.max_disp_px {
        if !(m.is_finite() && m > 0.0) {
            return Err(EvalError::Config(format!("max disparity must be > 0 px, got {m}")));
        }
    }
    let indices: Vec<usize> = match &options.indices {
        Some(ix) => {
            if let Some(bad) = ix.iter().find(|&&i| i >= dataset.len()) {
                return Err(EvalError::Config(format!(
                    "{}: index {bad} is past the end ({} samples)",
                    dataset.name(),
                    dataset.len()
                )));
            }
            ix.clone()
        }
        None => (0..dataset.len()).collect(),
    };
    let wanted: Option<HashSet<&str>> =
        options.names.as_ref().map(|n| n.iter().map(String::as_str).collect());
    let mut found: HashSet<String> = HashSet::new();
    let expected = match (options.limit, &options.names) {
        (Some(l), Some(n)) => l.min(n.len()),
        (Some(l), None) => l.min(indices.len()),
        (None, Some(n)) => n.len(),
        (None, None) => indices.len(),
    };
    let bar = progress_bar(expected, model, options.progress);
    let mut evaluator = Evaluator::new(EvalConfig::default());
    let mut images = Vec::new();
    let mut total_ms = 0.0;
    let mut totals_photometric = PhotometricCounts::default();
    let mut stopped_early = false;
    for &index in &indices {
        if options.limit.is_some_and(|l| images.len() >= l) {
            stopped_early = true;
            break;
        }
        let sample = dataset.get(index)?;
        if let Some(w) = &wanted {
            match w.iter().find(|n| split::name_matches(&sample.name, n)) {
                Some(n) => {
                    found.insert(n.to_string());
                }
                None => continue,
            }
        }
        bar.set_message(sample.name.clone());
        let (width, height) = (sample.width(), sample.height());
        let left = stereodnn_data::augment::scale_image(&sample.left, options.scale)?;
        let right = stereodnn_data::augment::scale_image(&sample.right, options.scale)?;
        let t0 = Instant::now();
        let pred = predict(&left, &right)
            .map_err(|e| EvalError::Predict { image: sample.name.clone(), message: format!("{e:#}") })?;
        let time_ms = t0.elapsed().as_secs_f64() * 1e3;
        total_ms += time_ms;
        if (pred.width(), pred.height()) != (left.width(), left.height()) {
            return Err(EvalError::Predict {
                image: sample.name.clone(),
                message: format!(
                    "the predictor returned {}×{} for a {}×{} input",
                    pred.width(),
                    pred.height(),
                    left.width(),
                    left.height()
                ),
            });
        }
        let mut pred = to_resolution(&pred, width, height)?;
        if options.quantize_kitti {
            pred = quantize_kitti_png(&pred);
        }
        let max_disp_px = match options.protocol {
            Protocol::Middlebury => {
                options.max_disp_by_image.get(&sample.name).copied().or(options.max_disp_px)
            }
            _ => None,
        };
        let counts = match &sample.disp_left {
            Some(gt) => {
                let masks = EvalMasks { noc: sample.noc_mask.as_deref(), obj_map: sample.obj_map.as_deref() };
                let c = evaluate_image(&sample.name, &pred, gt, &masks, &EvalConfig { max_disp_px })
                    .map_err(|source| EvalError::Metrics { image: sample.name.clone(), source })?;
                evaluator.add_counts(c.clone());
                Some(c)
            }
            None => None,
        };
        let photometric = photometric_counts(&sample.left, &sample.right, &pred)
            .map_err(|source| EvalError::Metrics { image: sample.name.clone(), source })?;
        totals_photometric.add(&photometric);
        let result = ImageResult {
            index,
            name: sample.name.clone(),
            width,
            height,
            time_ms,
            max_disp_px,
            summary: counts.as_ref().map(Evaluator::image_summary),
            counts,
            photometric,
        };
        for sink in sinks.iter_mut() {
            sink.image(&sample, &pred, &result)?;
        }
        images.push(result);
        bar.inc(1);
    }
    bar.finish_and_clear();
    if let Some(names) = &options.names {
        if !stopped_early {
            let missing: Vec<&str> =
                names.iter().map(String::as_str).filter(|n| !found.contains(*n)).take(5).collect();
            if !missing.is_empty() {
                return Err(EvalError::Config(format!(
                    "{}: the split names images the dataset does not have: {}",
                    dataset.name(),
                    missing.join(", ")
                )));
            }
        }
    }
    if images.is_empty() {
        return Err(EvalError::Config(format!("{}: no image to evaluate", dataset.name())));
    }
    let (totals_all, totals_noc) = evaluator.totals();
    Ok(ModelReport {
        model: model.to_string(),
        dataset: dataset.name().to_string(),
        protocol: options.protocol,
        scale: options.scale,
        quantized_kitti: options.quantize_kitti,
        images_run: images.len(),
        images_scored: evaluator.images().len(),
        mean_time_ms: total_ms / images.len() as f64,
        summary: evaluator.summary(),
        totals_all,
        totals_noc,
        photometric: totals_photometric.mean(),
        totals_photometric,
        images,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use stereodnn_data::{InMemoryDataset, StereoSample};

    fn sample(name: &str, w: usize, h: usize, disp_px: f32, with_gt: bool) -> StereoSample {
        let img = ImageRgb::filled(w, h, [0.5; 3]).unwrap();
        let mut s = StereoSample::from_images(name, img.clone(), img);
        if with_gt {
            s.disp_left = Some(DisparityMap::from_dense(w, h, vec![disp_px; w * h]).unwrap());
            s.noc_mask = Some((0..w * h).map(|i| i % w != 0).collect());
            s.obj_map = Some((0..w * h).map(|i| u8::from(i < w)).collect());
        }
        s
    }

    fn dataset() -> InMemoryDataset {
        InMemoryDataset::new(
            "mem",
            vec![sample("a", 8, 4, 10.0, true), sample("b", 4, 2, 20.0, true), sample("c", 4, 2, 5.0, false)],
        )
        .unwrap()
    }

    /// Predicts 14 px everywhere except the first column (10 px).
    fn constant(l: &ImageRgb, _r: &ImageRgb) -> Result<DisparityMap, String> {
        let (w, h) = (l.width(), l.height());
        Ok(DisparityMap::from_dense(w, h, (0..w * h).map(|i| if i % w == 0 { 10.0 } else { 14.0 }).collect())
            .unwrap())
    }

    #[test]
    fn totals_are_sums_of_the_images() {
        let ds = dataset();
        let r = evaluate(&ds, "m", constant, &EvalOptions::new(Protocol::Dense), &mut []).unwrap();
        assert_eq!((r.images_run, r.images_scored), (3, 2));
        // Image a (gt 10): 28 of 32 pixels are 4 px off (40 %: outliers). Image b (gt 20): 6 of 8
        // pixels are 6 px off (30 %: outliers), the first column is 10 px off.
        let a = r.images[0].counts.as_ref().unwrap();
        assert_eq!((a.all.kitti.outliers_all, a.all.kitti.pixels_all), (28, 32));
        assert_eq!(a.all.kitti.outliers_fg, 7); // first row is foreground, minus column 0
        let noc = a.noc.as_ref().unwrap();
        assert_eq!((noc.kitti.outliers_all, noc.kitti.pixels_all), (28, 28));
        assert_eq!(r.totals_all.kitti.outliers_all, 28 + 8);
        assert_eq!(r.totals_all.kitti.pixels_all, 40);
        assert_eq!(r.summary.all.d1_all_pct, Some(90.0)); // 36 / 40, not the mean of 87.5 % and 100 %
        let epe = (28.0 * 4.0 + 6.0 * 6.0 + 2.0 * 10.0) / 40.0;
        assert!((r.summary.all.epe_px.unwrap() - epe).abs() < 1e-12);
        assert!(r.images[2].summary.is_none());
        // Worst first: b (EPE 7) before a (EPE 3.5), c (no truth) last.
        let order: Vec<&str> = r.worst_first().iter().map(|&i| r.images[i].name.as_str()).collect();
        assert_eq!(order, ["b", "a", "c"]);
    }

    #[test]
    fn split_limit_and_indices() {
        let ds = dataset();
        let mut o = EvalOptions::new(Protocol::Dense);
        o.names = Some(vec!["b".into()]);
        let r = evaluate(&ds, "m", constant, &o, &mut []).unwrap();
        assert_eq!(r.images.iter().map(|i| i.name.as_str()).collect::<Vec<_>>(), ["b"]);
        o.names = Some(vec!["b".into(), "zz".into()]);
        let err = evaluate(&ds, "m", constant, &o, &mut []).unwrap_err().to_string();
        assert!(err.contains("zz"), "{err}");
        let mut o = EvalOptions::new(Protocol::Dense);
        o.limit = Some(1);
        assert_eq!(evaluate(&ds, "m", constant, &o, &mut []).unwrap().images_run, 1);
        o.limit = None;
        o.indices = Some(vec![2, 0]);
        let r = evaluate(&ds, "m", constant, &o, &mut []).unwrap();
        assert_eq!(r.images.iter().map(|i| i.index).collect::<Vec<_>>(), [2, 0]);
        o.indices = Some(vec![3]);
        assert!(evaluate(&ds, "m", constant, &o, &mut []).is_err());
    }

    #[test]
    fn predictor_errors_and_wrong_sizes_name_the_image() {
        let ds = dataset();
        let o = EvalOptions::new(Protocol::Dense);
        let fail = |_: &ImageRgb, _: &ImageRgb| -> Result<DisparityMap, String> { Err("boom".into()) };
        let err = evaluate(&ds, "m", fail, &o, &mut []).unwrap_err().to_string();
        assert_eq!(err, "predicting a: boom");
        let small = |_: &ImageRgb, _: &ImageRgb| DisparityMap::from_dense(2, 2, vec![1.0; 4]);
        let err = evaluate(&ds, "m", small, &o, &mut []).unwrap_err().to_string();
        assert!(err.contains("2×2 for a 8×4 input"), "{err}");
    }

    #[test]
    fn downscaled_prediction_is_scored_at_gt_resolution() {
        let ds = InMemoryDataset::new("mem", vec![sample("a", 8, 4, 10.0, true)]).unwrap();
        let mut o = EvalOptions::new(Protocol::Middlebury);
        o.scale = 0.5;
        o.max_disp_px = Some(9.0);
        let half = |l: &ImageRgb, _: &ImageRgb| {
            assert_eq!((l.width(), l.height()), (4, 2));
            DisparityMap::from_dense(l.width(), l.height(), vec![5.0; l.width() * l.height()])
        };
        let r = evaluate(&ds, "m", half, &o, &mut []).unwrap();
        // 5 px at half size = 10 px, clipped to 9: every pixel is 1 px off (not > 1).
        let m = r.totals_all.middlebury;
        assert_eq!((m.evaluated, m.bad), (32, [32, 0, 0, 0]));
        assert!((m.sum_abs_err_px - 32.0).abs() < 1e-9);
        assert_eq!(r.images[0].max_disp_px, Some(9.0));
        o.max_disp_by_image.insert("a".into(), 20.0);
        let r = evaluate(&ds, "m", half, &o, &mut []).unwrap();
        assert_eq!(r.totals_all.middlebury.bad, [0, 0, 0, 0]);
    }

    #[test]
    fn fractional_scales_resize_the_input_and_scale_the_values_back() {
        let ds = InMemoryDataset::new("mem", vec![sample("a", 8, 4, 10.0, true)]).unwrap();
        let mut o = EvalOptions::new(Protocol::Dense);
        o.scale = 1.5;
        // 8×4 at 1.5 is 12×6; 15 px there is 10 px at the truth's size.
        let big = |l: &ImageRgb, _: &ImageRgb| {
            assert_eq!((l.width(), l.height()), (12, 6));
            DisparityMap::from_dense(l.width(), l.height(), vec![15.0; l.width() * l.height()])
        };
        let r = evaluate(&ds, "m", big, &o, &mut []).unwrap();
        assert!(r.summary.all.epe_px.unwrap() < 1e-6, "{:?}", r.summary.all);
        assert_eq!(r.scale, 1.5);
        for bad in [0.0, -1.0, f64::NAN] {
            o.scale = bad;
            assert!(evaluate(&ds, "m", big, &o, &mut []).is_err());
        }
    }

    #[test]
    fn kitti_quantisation_and_resizing() {
        let d = DisparityMap::new(4, 1, vec![1.0 / 1024.0, 10.3, -2.0, 7.0], vec![true, true, true, false])
            .unwrap();
        let q = quantize_kitti_png(&d);
        assert_eq!(q.values_px()[..3], [1.0 / 256.0, 2637.0 / 256.0, 1.0 / 256.0]);
        assert_eq!(q.valid(), &[true, true, true, false]);
        let src = DisparityMap::from_dense(2, 1, vec![1.0, 2.0]).unwrap();
        // Exact factor 2 (match_resolution) and a non-integer one (3 / 2).
        assert_eq!(to_resolution(&src, 4, 2).unwrap().values_px(), &[2.0, 2.0, 4.0, 4.0, 2.0, 2.0, 4.0, 4.0]);
        assert_eq!(to_resolution(&src, 3, 1).unwrap().values_px(), &[1.5, 1.5, 3.0]);
        assert!(to_resolution(&src, 0, 1).is_err());
    }
}
