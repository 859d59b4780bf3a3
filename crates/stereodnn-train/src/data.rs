//! From the config's data sources to datasets, and from batches to tensors.

use crate::config::{BatchSection, DataSource, RunConfig, Target};
use crate::loss::Supervision;
use crate::TrainError;
use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;
use stereodnn_data::synth::{SynthConfig, SynthDataset};
use stereodnn_data::{
    BatchConfig, InMemoryDataset, MixedDataset, Preprocess, RescaledDataset, StereoDataset, StereoSample,
    TrainBatch,
};

/// Synthetic sources with at most this many pixels in all are rendered once and kept in memory.
const CACHE_PIXELS: usize = 64 << 20;

/// A contiguous range of another dataset (training part or held-out part of one source).
pub struct Subset {
    name: String,
    inner: Arc<dyn StereoDataset>,
    start: usize,
    len: usize,
}

impl Subset {
    /// Samples `start .. start + len` of `inner`.
    pub fn new(inner: Arc<dyn StereoDataset>, start: usize, len: usize, label: &str) -> Self {
        let name = format!("{}[{label} {start}..{}]", inner.name(), start + len);
        Self { name, inner, start, len }
    }
}

impl StereoDataset for Subset {
    fn name(&self) -> &str {
        &self.name
    }
    fn len(&self) -> usize {
        self.len
    }
    fn get(&self, i: usize) -> Result<StereoSample, stereodnn_data::DataError> {
        if i >= self.len {
            return Err(stereodnn_data::DataError::OutOfRange {
                dataset: self.name.clone(),
                index: i,
                len: self.len,
            });
        }
        self.inner.get(self.start + i)
    }
}

fn data_err(e: impl std::fmt::Display) -> TrainError {
    TrainError::Data(e.to_string())
}

/// Opens one source (without holdout), resized by its `scale` when it has one.
pub fn open_source(key: &str, s: &DataSource, max_disp: usize) -> Result<Arc<dyn StereoDataset>, TrainError> {
    let ds = open_unscaled(key, s, max_disp)?;
    match s.scale {
        Some(f) if f != 1.0 => Ok(Arc::new(
            RescaledDataset::new(ds, f)
                .map_err(|e| TrainError::Config { key: format!("{key}.scale"), reason: e.to_string() })?,
        )),
        _ => Ok(ds),
    }
}

fn open_unscaled(key: &str, s: &DataSource, max_disp: usize) -> Result<Arc<dyn StereoDataset>, TrainError> {
    match s.kind.as_str() {
        "synthetic" => {
            let count = s.count.unwrap_or(0);
            let mut cfg = SynthConfig {
                width: s.width.unwrap_or(SynthConfig::default().width),
                height: s.height.unwrap_or(SynthConfig::default().height),
                // Keep the truth inside what the network can output (D − 1 is its largest disparity).
                max_disp: (max_disp as f32 - 1.0).max(1.0),
                ..SynthConfig::default()
            };
            if s.clean {
                cfg = cfg.clean();
            }
            let ds = SynthDataset::new(cfg.clone(), s.seed.unwrap_or(0), count)
                .map_err(|e| TrainError::Config { key: key.into(), reason: e.to_string() })?;
            let small = count * cfg.width * cfg.height <= CACHE_PIXELS;
            if s.cache.unwrap_or(small) {
                let samples: Vec<StereoSample> =
                    (0..count).map(|i| ds.get(i)).collect::<Result<_, _>>().map_err(data_err)?;
                let name = ds.name().to_string();
                Ok(Arc::new(InMemoryDataset::new(name, samples).map_err(data_err)?))
            } else {
                Ok(Arc::new(ds))
            }
        }
        kind => {
            let root = s.path.as_deref().ok_or_else(|| TrainError::Config {
                key: format!("{key}.path"),
                reason: format!("a {kind} source needs a path"),
            })?;
            let ds: Arc<dyn StereoDataset> = match (&s.split, kind) {
                (Some(list), "kitti-raw") => {
                    let list = if list.is_absolute() { list.clone() } else { root.join(list) };
                    Arc::new(
                        stereodnn_data::loaders::KittiRaw::from_split_file(root, &list).map_err(data_err)?,
                    )
                }
                _ => stereodnn_data::loaders::open_dataset(kind, root).map_err(data_err)?,
            };
            if s.cache.unwrap_or(false) {
                let samples: Vec<StereoSample> =
                    (0..ds.len()).map(|i| ds.get(i)).collect::<Result<_, _>>().map_err(data_err)?;
                Ok(Arc::new(InMemoryDataset::new(ds.name().to_string(), samples).map_err(data_err)?))
            } else {
                Ok(ds)
            }
        }
    }
}

/// A shared dataset.
pub type SharedDataset = Arc<dyn StereoDataset>;

/// The training set and the held-out validation set of a run.
pub fn open_datasets(cfg: &RunConfig) -> Result<(SharedDataset, SharedDataset), TrainError> {
    let d = cfg.model.max_disp;
    let train_all = open_source("data.train", &cfg.data.train, d)?;
    let n = train_all.len();
    let held = ((n as f64) * f64::from(cfg.data.train.holdout)).round() as usize;
    let held = if cfg.data.train.holdout > 0.0 { held.max(1) } else { 0 };
    if held >= n {
        return Err(TrainError::Config {
            key: "data.train.holdout".into(),
            reason: format!("holds out {held} of {n} samples: nothing left to train on"),
        });
    }
    let train: Arc<dyn StereoDataset> = if held > 0 {
        Arc::new(Subset::new(train_all.clone(), 0, n - held, "train"))
    } else {
        train_all.clone()
    };
    let train: Arc<dyn StereoDataset> = if cfg.data.mix.is_empty() {
        train
    } else {
        let mut parts = vec![(train, 1)];
        for (k, m) in cfg.data.mix.iter().enumerate() {
            parts.push((open_source(&format!("data.mix[{k}]"), m, d)?, m.repeat.unwrap_or(1)));
        }
        Arc::new(
            MixedDataset::new(parts)
                .map_err(|e| TrainError::Config { key: "data.mix".into(), reason: e.to_string() })?,
        )
    };
    let val: Arc<dyn StereoDataset> = match &cfg.data.val {
        Some(v) => open_source("data.val", v, d)?,
        None => Arc::new(Subset::new(train_all, n - held, held, "holdout")),
    };
    let nv = val.len().min(cfg.data.val_max_samples);
    let val: Arc<dyn StereoDataset> =
        if nv < val.len() { Arc::new(Subset::new(val, 0, nv, "val")) } else { val };
    Ok((train, val))
}

/// The data crate's batch settings for `[batch]`.
pub fn batch_config(b: &BatchSection) -> BatchConfig {
    BatchConfig {
        batch_size: b.size,
        crop_width: b.crop_width,
        crop_height: b.crop_height,
        scale_range: (b.scale_min, b.scale_max),
        photometric: b.photometric,
        preprocess: if b.paper_preprocess {
            Preprocess::Paper { lidar_only: false }
        } else {
            Preprocess::None
        },
        ..BatchConfig::default()
    }
}

/// A batch as tensors on the training device.
pub struct BatchTensors {
    /// `[B, 3, H, W]`.
    pub left: Tensor<4>,
    /// `[B, 3, H, W]`.
    pub right: Tensor<4>,
    /// Target of the left view (None when the batch has no target pixel).
    pub target_left: Option<Supervision>,
    /// Target of the right view.
    pub target_right: Option<Supervision>,
}

fn t4(v: &[f32], shape: [usize; 4], device: &Device) -> Tensor<4> {
    Tensor::from_data(TensorData::new(v.to_vec(), shape), device)
}

/// Uploads a batch with the targets `target` asks for: LIDAR, or the dense truth with its occluded
/// pixels weighted in the mask.
pub fn batch_tensors(b: &TrainBatch, target: Target, device: &Device) -> BatchTensors {
    let (n, h, w) = (b.batch_size, b.height, b.width);
    let upload = |v: &[f32], m: &[f32]| {
        m.iter().any(|x| *x > 0.0).then(|| Supervision {
            disparity_px: t4(v, [n, 1, h, w], device),
            mask: t4(m, [n, 1, h, w], device),
        })
    };
    let (tl, tr) = match target {
        Target::Lidar => {
            (upload(&b.lidar_left, &b.lidar_left_mask), upload(&b.lidar_right, &b.lidar_right_mask))
        }
        Target::Dense(weights) => {
            let (wl, wr) = b.dense_weights(weights);
            (upload(&b.disp_left, &wl), upload(&b.disp_right, &wr))
        }
    };
    BatchTensors {
        left: t4(&b.left, [n, 3, h, w], device),
        right: t4(&b.right, [n, 3, h, w], device),
        target_left: tl,
        target_right: tr,
    }
}

/// The D a step runs at under `model.max_disp_from_truth = [lo, hi]`: the batch's largest target
/// disparity (the target `target` trains: LIDAR points or the dense truth, either view) times a
/// factor drawn from `lo..hi`, above it by at least one plane (the readout reaches D − 1), rounded
/// up to a multiple of 16 and clamped to `16..=most`; `most` when any sample of the batch has no
/// target pixel (its disparities, unknown, may need all of it). The draw is a function of
/// `(seed, step)`, so a resumed run repeats it.
pub fn step_max_disp(
    b: &TrainBatch,
    target: Target,
    [lo, hi]: [f32; 2],
    most: usize,
    seed: u64,
    step: u64,
) -> usize {
    const MULTIPLE_PX: usize = 16;
    let (views, masks) = match target {
        Target::Lidar => ([&b.lidar_left, &b.lidar_right], [&b.lidar_left_mask, &b.lidar_right_mask]),
        Target::Dense(_) => ([&b.disp_left, &b.disp_right], [&b.disp_left_mask, &b.disp_right_mask]),
    };
    let per_sample = b.height * b.width;
    let mut largest_px = 0.0f32;
    for i in 0..b.batch_size {
        let sample = i * per_sample..(i + 1) * per_sample;
        let mut any = false;
        for (v, m) in views.iter().zip(masks) {
            for (&d, _) in v[sample.clone()].iter().zip(&m[sample.clone()]).filter(|(_, &w)| w > 0.0) {
                if d.is_finite() {
                    any = true;
                    largest_px = largest_px.max(d);
                }
            }
        }
        if !any {
            return most;
        }
    }
    const TAG_STEP_MAX_DISP: u64 = 0x4D41_5844; // "MAXD"
    let mut rng = ChaCha8Rng::seed_from_u64(stereodnn_data::derive_seed(seed, &[TAG_STEP_MAX_DISP, step]));
    let factor = lo + (hi - lo) * rng.gen::<f32>();
    // Clamped before the cast, so a corrupt huge value cannot overflow the rounding.
    let wanted_px = (largest_px * factor).min(most as f32).floor() as usize + 1;
    (wanted_px.div_ceil(MULTIPLE_PX) * MULTIPLE_PX).max(MULTIPLE_PX).min(most)
}

#[cfg(test)]
mod tests {
    use super::*;
    use stereodnn_data::{BatchLoader, OcclusionWeights};

    /// A 1×1×4×2 batch whose left truth is `left` (0 = none) and whose right view has none.
    fn batch_with_truth(left: [f32; 8]) -> TrainBatch {
        let n = left.len();
        let mask: Vec<f32> = left.iter().map(|&d| if d > 0.0 { 1.0 } else { 0.0 }).collect();
        TrainBatch {
            batch_size: 1,
            height: 2,
            width: 4,
            left: vec![0.5; 3 * n],
            right: vec![0.5; 3 * n],
            lidar_left: vec![0.0; n],
            lidar_left_mask: vec![0.0; n],
            lidar_right: vec![0.0; n],
            lidar_right_mask: vec![0.0; n],
            disp_left: left.to_vec(),
            disp_left_mask: mask,
            disp_right: vec![0.0; n],
            disp_right_mask: vec![0.0; n],
            names: vec!["test".into()],
            step: 0,
        }
    }

    #[test]
    fn a_steps_max_disparity_follows_its_largest_target_within_the_range() {
        let dense = Target::Dense(OcclusionWeights::NONE);
        // Largest truth 40 px (the 90 px value has no mask bit: it is not truth).
        let mut b = batch_with_truth([10.0, 40.0, 0.0, 5.0, 0.0, 0.0, 0.0, 0.0]);
        b.disp_left[2] = 90.0;
        let ds: Vec<usize> =
            (0..200).map(|step| step_max_disp(&b, dense, [1.1, 2.0], 192, 7, step)).collect();
        // 40 × 1.1 = 44 → 48; 40 × 2 = 80: every D a multiple of 16 in 48..=80, and each of them drawn.
        assert!(ds.iter().all(|d| d % 16 == 0 && (48..=80).contains(d)), "{ds:?}");
        for d in [48, 64, 80] {
            assert!(ds.contains(&d), "{d} never drawn: {ds:?}");
        }
        // The same (seed, step) gives the same D; the run's D caps it; a batch without a target
        // pixel runs at the run's D.
        assert_eq!(step_max_disp(&b, dense, [1.1, 2.0], 192, 7, 5), ds[5]);
        assert_eq!(step_max_disp(&b, dense, [3.0, 3.0], 96, 7, 0), 96);
        assert_eq!(step_max_disp(&batch_with_truth([0.0; 8]), dense, [1.1, 2.0], 192, 7, 0), 192);
        // A factor of 1 still leaves the largest truth below D (48 px truth → 64, not 48); a
        // huge value is capped by the run's D.
        let mut e = batch_with_truth([48.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(step_max_disp(&e, dense, [1.0, 1.0], 192, 7, 0), 64);
        e.disp_left[0] = 1e30;
        assert_eq!(step_max_disp(&e, dense, [1.0, 1.0], 192, 7, 0), 192);
        // Two samples, the second without truth: the batch runs at the run's D.
        let mut two = batch_with_truth([10.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        two.batch_size = 2;
        for v in [&mut two.disp_left, &mut two.disp_left_mask, &mut two.disp_right, &mut two.disp_right_mask]
        {
            let n = v.len();
            v.extend(std::iter::repeat_n(0.0, n));
        }
        for v in
            [&mut two.lidar_left, &mut two.lidar_left_mask, &mut two.lidar_right, &mut two.lidar_right_mask]
        {
            let n = v.len();
            v.extend(std::iter::repeat_n(0.0, n));
        }
        assert_eq!(step_max_disp(&two, dense, [1.0, 1.0], 192, 7, 0), 192);
        two.disp_right[8 + 3] = 20.0;
        two.disp_right_mask[8 + 3] = 1.0;
        assert_eq!(step_max_disp(&two, dense, [1.0, 1.0], 192, 7, 0), 32);
        // LIDAR supervision reads the LIDAR points, not the dense truth.
        let mut l = batch_with_truth([0.0; 8]);
        l.lidar_right[3] = 20.0;
        l.lidar_right_mask[3] = 1.0;
        assert_eq!(step_max_disp(&l, Target::Lidar, [1.0, 1.0], 192, 7, 0), 32);
        assert_eq!(step_max_disp(&b, Target::Lidar, [1.0, 1.0], 192, 7, 0), 192);
    }

    /// Mean absolute difference between `a(x)` and `b(x + sign · d(x))` over pixels with a target
    /// whose match lies inside the image (nearest pixel, all channels).
    fn warp_error(a: &[f32], b: &[f32], d: &[f32], mask: &[f32], (w, h): (usize, usize), sign: f32) -> f32 {
        let (mut sum, mut n) = (0.0f64, 0usize);
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                let xs = (x as f32 + sign * d[i]).round();
                if mask[i] == 0.0 || xs < 0.0 || xs >= w as f32 {
                    continue;
                }
                for c in 0..3 {
                    let plane = c * w * h;
                    sum += f64::from((a[plane + i] - b[plane + y * w + xs as usize]).abs());
                }
                n += 3;
            }
        }
        (sum / n.max(1) as f64) as f32
    }

    /// The targets the trainer feeds line up with its images: the left image at `x` is the right
    /// image at `x − d_left`, the right image at `x` the left one at `x + d_right`, after random
    /// scale and crop. A target taken from another sample, flipped or off by a few pixels fails.
    #[test]
    fn batch_targets_line_up_with_the_images() {
        let source = DataSource {
            kind: "synthetic".into(),
            count: Some(6),
            width: Some(128),
            height: Some(64),
            seed: Some(4),
            clean: true,
            path: None,
            split: None,
            holdout: 0.0,
            cache: None,
            scale: None,
            repeat: None,
        };
        let train = open_source("data.train", &source, 32).unwrap();
        let batch = BatchSection {
            size: 2,
            crop_width: 64,
            crop_height: 32,
            scale_min: 0.7,
            scale_max: 1.3,
            photometric: false,
            ..BatchSection::default()
        };
        let loader = BatchLoader::new(train, batch_config(&batch), 1, 0).unwrap();
        for step in 0..3 {
            let b = loader.batch(step).unwrap();
            let (w, h) = (b.width, b.height);
            let (n3, n1) = (3 * w * h, w * h);
            for k in 0..b.batch_size {
                let (l, r) = (&b.left[k * n3..(k + 1) * n3], &b.right[k * n3..(k + 1) * n3]);
                let (dl, ml) = (&b.disp_left[k * n1..(k + 1) * n1], &b.disp_left_mask[k * n1..(k + 1) * n1]);
                let (dr, mr) =
                    (&b.disp_right[k * n1..(k + 1) * n1], &b.disp_right_mask[k * n1..(k + 1) * n1]);
                // Error as a function of a constant offset added to the target: lowest at 0.
                let curve = |a: &[f32], b: &[f32], d: &[f32], m: &[f32], sign: f32| -> Vec<f32> {
                    (-4..=4)
                        .map(|o| {
                            let moved: Vec<f32> = d.iter().map(|v| v + o as f32).collect();
                            warp_error(a, b, &moved, m, (w, h), sign)
                        })
                        .collect()
                };
                for (view, e) in [("left", curve(l, r, dl, ml, -1.0)), ("right", curve(r, l, dr, mr, 1.0))] {
                    let best = e.iter().enumerate().min_by(|x, y| x.1.total_cmp(y.1)).map(|(i, _)| i);
                    assert_eq!(best, Some(4), "step {step}/{k} {view}: error by offset −4..4 {e:?}");
                    assert!(e[4] < 0.1, "step {step}/{k} {view}: aligned error {}", e[4]);
                }
            }
        }
    }

    /// The dense target's mask carries the occluded weight; LIDAR and the plain dense target do not.
    #[test]
    fn the_dense_target_weighs_occluded_pixels_when_asked() {
        let cfg = SynthConfig { width: 96, height: 48, max_disp: 24.0, ..SynthConfig::default() };
        let sample = stereodnn_data::synth::generate(&cfg, 8, 0).unwrap();
        let b = TrainBatch::from_samples(&[sample]).unwrap();
        let device = Device::flex();
        let mask_sum = |t: Target| -> f32 {
            let bt = batch_tensors(&b, t, &device);
            let (l, r) = (bt.target_left.unwrap(), bt.target_right.unwrap());
            (l.mask.sum() + r.mask.sum()).into_scalar::<f32>()
        };
        let plain = mask_sum(Target::Dense(OcclusionWeights::NONE));
        assert_eq!(plain, 2.0 * 96.0 * 48.0);
        let weights = OcclusionWeights { hidden: 4.0, out_of_view: 2.0 };
        let (wl, wr) = b.dense_weights(weights);
        let want: f32 = wl.iter().chain(&wr).sum();
        assert!(want > plain + 100.0, "too few occluded pixels in the fixture: {want} vs {plain}");
        assert_eq!(mask_sum(Target::Dense(weights)), want);
        assert!(mask_sum(Target::Lidar) < plain / 5.0, "LIDAR is sparse");
    }
}
