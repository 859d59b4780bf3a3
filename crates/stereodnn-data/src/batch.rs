//! Deterministic training batches and a prefetching iterator over them.
//!
//! A batch is a pure function of `(seed, step)`: the `B` samples of step `s` are the entries
//! `s·B … s·B + B − 1` of an endless sequence made of one permutation of the dataset per epoch
//! (the permutation of epoch `e` is seeded by `(seed, e)`), and the augmentation of the `b`-th
//! sample is drawn from a generator seeded by `(seed, s, b)`. A resumed run therefore sees
//! exactly the batches it would have seen, and worker threads may compute steps in any order.

use crate::augment::{self, PhotometricConfig};
use crate::occlusion::OcclusionWeights;
use crate::{DataError, StereoDataset, StereoSample};
use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::sync::mpsc::{Receiver, SyncSender};
use std::sync::{Arc, Mutex};
use stereodnn_core::DisparityMap;

/// Resizing applied to every sample before augmentation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Preprocess {
    /// Use samples at their own size.
    None,
    /// Resize every sample to `width × height` (disparity scaled).
    Resize {
        /// Width in pixels.
        width: usize,
        /// Height in pixels.
        height: usize,
    },
    /// The paper's preprocessing ([`augment::paper_preprocess`]): 1024×320, and for LIDAR-only
    /// runs the top 37.8 % of the rows cropped away.
    Paper {
        /// Crop the top rows (the paper does this for its LIDAR-only experiments).
        lidar_only: bool,
    },
}

/// How training batches are made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BatchConfig {
    /// Samples per batch (`B`).
    pub batch_size: usize,
    /// Width of every sample in the batch, px (random crop).
    pub crop_width: usize,
    /// Height of every sample in the batch, px.
    pub crop_height: usize,
    /// Random scale factor range applied before cropping (disparities scaled with it); the
    /// factor is raised where needed so that the crop fits in the scaled image.
    pub scale_range: (f32, f32),
    /// Apply photometric jitter, drawn independently per camera.
    pub photometric: bool,
    /// Ranges of the photometric jitter.
    pub photometric_config: PhotometricConfig,
    /// Resizing before augmentation.
    pub preprocess: Preprocess,
    /// Batches each worker thread may compute ahead of the consumer.
    pub prefetch: usize,
}

impl Default for BatchConfig {
    /// The paper's setting: batch size 1, 1024×320 inputs, no scaling, photometric jitter on.
    fn default() -> Self {
        Self {
            batch_size: 1,
            crop_width: augment::PAPER_WIDTH,
            crop_height: augment::PAPER_HEIGHT,
            scale_range: (1.0, 1.0),
            photometric: true,
            photometric_config: PhotometricConfig::default(),
            preprocess: Preprocess::Paper { lidar_only: false },
            prefetch: 2,
        }
    }
}

impl BatchConfig {
    /// Checks sizes and ranges.
    pub fn validate(&self) -> Result<(), DataError> {
        if self.batch_size == 0 {
            return Err(DataError::config("batch size", "must be at least 1"));
        }
        if self.crop_width == 0 || self.crop_height == 0 {
            return Err(DataError::config(
                "crop size",
                format!("{}×{} is empty", self.crop_width, self.crop_height),
            ));
        }
        let (lo, hi) = self.scale_range;
        if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo <= hi) {
            return Err(DataError::config("scale range", format!("({lo}, {hi}) must satisfy 0 < lo ≤ hi")));
        }
        if let Preprocess::Resize { width, height } = self.preprocess {
            if width == 0 || height == 0 {
                return Err(DataError::config("preprocess size", format!("{width}×{height} is empty")));
            }
        }
        self.photometric_config.validate()
    }
}

/// One training batch, planar `f32` buffers ready to become tensors.
///
/// Images are `[B, 3, H, W]` RGB in `[0, 1]`; disparity buffers are `[B, 1, H, W]` in pixels
/// with a mask of the same shape (1 where the value exists, 0 elsewhere, and the value 0 there).
#[derive(Debug, Clone, PartialEq)]
pub struct TrainBatch {
    /// `B`.
    pub batch_size: usize,
    /// `H`, px.
    pub height: usize,
    /// `W`, px.
    pub width: usize,
    /// Left images, `[B, 3, H, W]`.
    pub left: Vec<f32>,
    /// Right images, `[B, 3, H, W]`.
    pub right: Vec<f32>,
    /// Sparse LIDAR disparity of the left view, `[B, 1, H, W]`, px.
    pub lidar_left: Vec<f32>,
    /// 1 where `lidar_left` holds a measurement.
    pub lidar_left_mask: Vec<f32>,
    /// Sparse LIDAR disparity of the right view, `[B, 1, H, W]`, px.
    pub lidar_right: Vec<f32>,
    /// 1 where `lidar_right` holds a measurement.
    pub lidar_right_mask: Vec<f32>,
    /// Dense (or semi-dense) truth of the left view, `[B, 1, H, W]`, px.
    pub disp_left: Vec<f32>,
    /// 1 where `disp_left` holds truth.
    pub disp_left_mask: Vec<f32>,
    /// Dense truth of the right view, `[B, 1, H, W]`, px.
    pub disp_right: Vec<f32>,
    /// 1 where `disp_right` holds truth.
    pub disp_right_mask: Vec<f32>,
    /// Names of the samples, in batch order.
    pub names: Vec<String>,
    /// The step this batch belongs to (0 for batches built with [`TrainBatch::from_samples`]).
    pub step: u64,
}

impl TrainBatch {
    /// Stacks samples of one size into a batch (no augmentation); used for validation.
    pub fn from_samples(samples: &[StereoSample]) -> Result<Self, DataError> {
        let first = samples.first().ok_or_else(|| DataError::config("batch", "cannot stack zero samples"))?;
        let (w, h) = (first.width(), first.height());
        let (n3, n1) = (3 * w * h, w * h);
        let b = samples.len();
        let mut batch = Self {
            batch_size: b,
            height: h,
            width: w,
            left: Vec::with_capacity(b * n3),
            right: Vec::with_capacity(b * n3),
            lidar_left: Vec::with_capacity(b * n1),
            lidar_left_mask: Vec::with_capacity(b * n1),
            lidar_right: Vec::with_capacity(b * n1),
            lidar_right_mask: Vec::with_capacity(b * n1),
            disp_left: Vec::with_capacity(b * n1),
            disp_left_mask: Vec::with_capacity(b * n1),
            disp_right: Vec::with_capacity(b * n1),
            disp_right_mask: Vec::with_capacity(b * n1),
            names: Vec::with_capacity(b),
            step: 0,
        };
        for s in samples {
            s.validate()?;
            if (s.width(), s.height()) != (w, h) {
                return Err(DataError::Sample {
                    name: s.name.clone(),
                    message: format!("is {}×{}, the batch is {w}×{h}", s.width(), s.height()),
                });
            }
            batch.left.extend_from_slice(s.left.data());
            batch.right.extend_from_slice(s.right.data());
            push_map(&mut batch.lidar_left, &mut batch.lidar_left_mask, s.lidar_left.as_ref(), n1);
            push_map(&mut batch.lidar_right, &mut batch.lidar_right_mask, s.lidar_right.as_ref(), n1);
            push_map(&mut batch.disp_left, &mut batch.disp_left_mask, s.disp_left.as_ref(), n1);
            push_map(&mut batch.disp_right, &mut batch.disp_right_mask, s.disp_right.as_ref(), n1);
            batch.names.push(s.name.clone());
        }
        Ok(batch)
    }
}

impl TrainBatch {
    /// The dense-truth masks of both views with the weights of `weights` in place of 1 at occluded
    /// pixels ([`crate::occlusion::visibility`], found from the truth after augmentation), for a
    /// loss that averages with these as weights. Occluded pixels are a tenth of the truth but a
    /// third or more of the errors of a trained network, and the plain mean
    /// lets the visible pixels drown their gradient.
    /// With [`OcclusionWeights::NONE`] these are the masks themselves, and no visibility is found.
    pub fn dense_weights(&self, weights: OcclusionWeights) -> (Vec<f32>, Vec<f32>) {
        use crate::occlusion::{visibility, Visibility};
        use stereodnn_core::View;
        if weights == OcclusionWeights::NONE {
            return (self.disp_left_mask.clone(), self.disp_right_mask.clone());
        }
        let weigh = |disp: &[f32], mask: &[f32], view| {
            let seen = visibility(disp, mask, self.width, view);
            let factor = |v| match v {
                Visibility::Hidden => weights.hidden,
                Visibility::OutOfView => weights.out_of_view,
                Visibility::Visible | Visibility::Unknown => 1.0,
            };
            mask.iter().zip(seen).map(|(m, v)| m * factor(v)).collect()
        };
        (
            weigh(&self.disp_left, &self.disp_left_mask, View::Left),
            weigh(&self.disp_right, &self.disp_right_mask, View::Right),
        )
    }
}

fn push_map(values: &mut Vec<f32>, mask: &mut Vec<f32>, map: Option<&DisparityMap>, n: usize) {
    match map {
        Some(m) => {
            values.extend_from_slice(m.values_px());
            mask.extend(m.valid().iter().map(|v| if *v { 1.0 } else { 0.0 }));
        }
        None => {
            values.extend(std::iter::repeat_n(0.0, n));
            mask.extend(std::iter::repeat_n(0.0, n));
        }
    }
}

/// SplitMix64 finalizer: a well-mixed 64-bit hash used to derive independent seeds.
pub(crate) fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A seed derived from a base seed and a tuple of indices (order matters): what every random
/// choice of a run draws from, so that two choices never share a stream.
pub fn derive_seed(seed: u64, parts: &[u64]) -> u64 {
    parts.iter().fold(mix64(seed), |acc, p| mix64(acc ^ mix64(*p)))
}

const TAG_PERMUTATION: u64 = 0x5045_524D; // "PERM"
const TAG_AUGMENT: u64 = 0x4155_4720; // "AUG "

/// A permutation of `0..n` seeded by `(seed, epoch)`: Fisher–Yates on ChaCha8 output, written
/// out here so that it cannot change with a `rand` release.
pub fn epoch_permutation(n: usize, seed: u64, epoch: u64) -> Vec<usize> {
    let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(seed, &[TAG_PERMUTATION, epoch]));
    let mut p: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        // Multiply-shift maps a 64-bit draw to 0..=i without modulo bias worth speaking of.
        let j = ((u128::from(rng.next_u64()) * (i as u128 + 1)) >> 64) as usize;
        p.swap(i, j);
    }
    p
}

struct Inner {
    dataset: Arc<dyn StereoDataset>,
    config: BatchConfig,
    seed: u64,
    workers: usize,
    /// The permutation of the last epoch asked for (consecutive steps share it).
    permutation: Mutex<Option<(u64, Arc<Vec<usize>>)>>,
}

/// Makes training batches from a dataset: [`BatchLoader::batch`] computes one step
/// deterministically, [`BatchLoader::iter_from`] prefetches steps on worker threads.
#[derive(Clone)]
pub struct BatchLoader {
    inner: Arc<Inner>,
}

impl std::fmt::Debug for BatchLoader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BatchLoader")
            .field("dataset", &self.inner.dataset.name())
            .field("len", &self.inner.dataset.len())
            .field("config", &self.inner.config)
            .field("seed", &self.inner.seed)
            .field("workers", &self.inner.workers)
            .finish()
    }
}

impl BatchLoader {
    /// A loader over `dataset`; `workers` threads prefetch in [`BatchLoader::iter_from`]
    /// (0 computes each batch in the consumer's thread).
    pub fn new(
        dataset: Arc<dyn StereoDataset>,
        config: BatchConfig,
        seed: u64,
        workers: usize,
    ) -> Result<Self, DataError> {
        config.validate()?;
        if dataset.is_empty() {
            return Err(DataError::config("dataset", format!("{} has no samples", dataset.name())));
        }
        Ok(Self { inner: Arc::new(Inner { dataset, config, seed, workers, permutation: Mutex::new(None) }) })
    }

    /// The configuration.
    pub fn config(&self) -> &BatchConfig {
        &self.inner.config
    }

    /// The dataset.
    pub fn dataset(&self) -> &Arc<dyn StereoDataset> {
        &self.inner.dataset
    }

    /// Steps that make one pass over the dataset (rounded up).
    pub fn steps_per_epoch(&self) -> u64 {
        self.inner.dataset.len().div_ceil(self.inner.config.batch_size) as u64
    }

    fn permutation(&self, epoch: u64) -> Arc<Vec<usize>> {
        let mut slot = self.inner.permutation.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((e, p)) = slot.as_ref() {
            if *e == epoch {
                return p.clone();
            }
        }
        let p = Arc::new(epoch_permutation(self.inner.dataset.len(), self.inner.seed, epoch));
        *slot = Some((epoch, p.clone()));
        p
    }

    /// Dataset indices of the samples of `step`, in batch order.
    pub fn sample_indices(&self, step: u64) -> Vec<usize> {
        let n = self.inner.dataset.len() as u64;
        let b = self.inner.config.batch_size as u64;
        (0..b)
            .map(|k| {
                let g = step * b + k;
                let perm = self.permutation(g / n);
                perm[(g % n) as usize]
            })
            .collect()
    }

    /// The augmented sample at position `slot` of `step` (before stacking).
    pub fn augmented_sample(&self, step: u64, slot: usize) -> Result<StereoSample, DataError> {
        let index = self.sample_indices(step)[slot];
        let sample = self.inner.dataset.get(index)?;
        let mut rng =
            ChaCha8Rng::seed_from_u64(derive_seed(self.inner.seed, &[TAG_AUGMENT, step, slot as u64]));
        augment_sample(&sample, &self.inner.config, &mut rng)
    }

    /// The batch of `step`: a pure function of `(seed, step)` and the configuration.
    pub fn batch(&self, step: u64) -> Result<TrainBatch, DataError> {
        let samples: Vec<StereoSample> = (0..self.inner.config.batch_size)
            .map(|slot| self.augmented_sample(step, slot))
            .collect::<Result<_, _>>()?;
        let mut b = TrainBatch::from_samples(&samples)?;
        b.step = step;
        Ok(b)
    }

    /// An endless iterator over the batches of `step, step + 1, …`, computed ahead by the
    /// worker threads (worker `w` computes the steps `≡ w` modulo the worker count, each at most
    /// `prefetch` batches ahead). Dropping the iterator stops the workers.
    pub fn iter_from(&self, step: u64) -> BatchIter {
        let workers = self.inner.workers;
        let mut receivers = Vec::with_capacity(workers);
        let mut handles = Vec::with_capacity(workers);
        for w in 0..workers {
            let (tx, rx): (SyncSender<Result<TrainBatch, DataError>>, Receiver<_>) =
                std::sync::mpsc::sync_channel(self.inner.config.prefetch.max(1));
            let loader = self.clone();
            let first = step + w as u64;
            let stride = workers as u64;
            let spawned = std::thread::Builder::new().name(format!("stereodnn-data-{w}")).spawn(move || {
                let mut s = first;
                loop {
                    if tx.send(loader.batch(s)).is_err() {
                        return; // the iterator was dropped
                    }
                    s += stride;
                }
            });
            match spawned {
                Ok(h) => {
                    receivers.push(rx);
                    handles.push(h);
                }
                Err(e) => {
                    // Keep going with fewer workers (or synchronously); report nothing lost.
                    let _ = e;
                    break;
                }
            }
        }
        BatchIter { loader: self.clone(), next_step: step, first_step: step, receivers, handles }
    }
}

/// Augments one sample: preprocess, random scale and crop, photometric jitter per camera.
pub fn augment_sample(
    sample: &StereoSample,
    cfg: &BatchConfig,
    rng: &mut ChaCha8Rng,
) -> Result<StereoSample, DataError> {
    let s = match cfg.preprocess {
        Preprocess::None => sample.clone(),
        Preprocess::Resize { width, height } => augment::resize_sample(sample, width, height)?,
        Preprocess::Paper { lidar_only } => augment::paper_preprocess(sample, lidar_only)?,
    };
    let (w, h) = (s.width() as f32, s.height() as f32);
    let (cw, ch) = (cfg.crop_width, cfg.crop_height);
    // Scale first drawn, then raised so that the crop fits in the scaled image.
    let min_scale = (cw as f32 / w).max(ch as f32 / h);
    let scale = augment::uniform(rng, cfg.scale_range).max(min_scale);
    // Crop a window of crop/scale source pixels, then resize it to the crop size.
    let win_w = ((cw as f32 / scale).round() as usize).clamp(1, s.width());
    let win_h = ((ch as f32 / scale).round() as usize).clamp(1, s.height());
    let x0 = pick(rng, s.width() - win_w);
    let y0 = pick(rng, s.height() - win_h);
    let cropped = augment::crop_sample(&s, x0, y0, win_w, win_h)?;
    let mut out = augment::resize_sample(&cropped, cw, ch)?;
    if cfg.photometric {
        augment::photometric_jitter(&mut out.left, &cfg.photometric_config, rng);
        augment::photometric_jitter(&mut out.right, &cfg.photometric_config, rng);
    }
    Ok(out)
}

/// A uniform integer in `0..=max`.
fn pick(rng: &mut ChaCha8Rng, max: usize) -> usize {
    ((u128::from(rng.next_u64()) * (max as u128 + 1)) >> 64) as usize
}

/// Batches of consecutive steps, prefetched by worker threads (see [`BatchLoader::iter_from`]).
pub struct BatchIter {
    loader: BatchLoader,
    next_step: u64,
    first_step: u64,
    receivers: Vec<Receiver<Result<TrainBatch, DataError>>>,
    handles: Vec<std::thread::JoinHandle<()>>,
}

impl BatchIter {
    /// The step of the batch the next call to `next` returns.
    pub fn next_step(&self) -> u64 {
        self.next_step
    }
}

impl Iterator for BatchIter {
    type Item = Result<TrainBatch, DataError>;

    fn next(&mut self) -> Option<Self::Item> {
        let step = self.next_step;
        self.next_step += 1;
        if self.receivers.is_empty() {
            return Some(self.loader.batch(step));
        }
        let w = ((step - self.first_step) % self.receivers.len() as u64) as usize;
        Some(match self.receivers[w].recv() {
            Ok(b) => b,
            Err(_) => Err(DataError::Worker(format!("worker {w} stopped before step {step}"))),
        })
    }
}

impl Drop for BatchIter {
    fn drop(&mut self) {
        // Dropping the receivers makes every blocked `send` fail, so each worker returns after
        // at most the batch it is computing.
        self.receivers.clear();
        for h in self.handles.drain(..) {
            let _ = h.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::InMemoryDataset;
    use stereodnn_core::ImageRgb;

    fn dataset(n: usize) -> Arc<dyn StereoDataset> {
        let samples = (0..n)
            .map(|i| {
                let (w, h) = (24, 12);
                let mut data = vec![0.0; 3 * w * h];
                for (k, v) in data.iter_mut().enumerate() {
                    *v = ((k * 7 + i * 13) % 97) as f32 / 97.0;
                }
                let img = ImageRgb::from_planar(w, h, data).unwrap();
                let mut s = StereoSample::from_images(format!("s{i}"), img.clone(), img);
                let mut lidar = DisparityMap::invalid(w, h).unwrap();
                lidar.set(3, 4, Some(5.0 + i as f32));
                s.lidar_left = Some(lidar);
                s.disp_left = Some(DisparityMap::from_dense(w, h, vec![2.0 + i as f32; w * h]).unwrap());
                s
            })
            .collect();
        Arc::new(InMemoryDataset::new("mem", samples).unwrap())
    }

    fn config() -> BatchConfig {
        BatchConfig {
            batch_size: 2,
            crop_width: 16,
            crop_height: 8,
            scale_range: (0.8, 1.5),
            preprocess: Preprocess::None,
            ..BatchConfig::default()
        }
    }

    #[test]
    fn every_epoch_visits_every_sample_once() {
        let loader = BatchLoader::new(dataset(5), BatchConfig { batch_size: 1, ..config() }, 7, 0).unwrap();
        for epoch in 0..3u64 {
            let mut seen: Vec<usize> = (0..5).flat_map(|s| loader.sample_indices(epoch * 5 + s)).collect();
            seen.sort();
            assert_eq!(seen, vec![0, 1, 2, 3, 4]);
        }
        assert_ne!(epoch_permutation(50, 7, 0), epoch_permutation(50, 7, 1));
        assert_ne!(epoch_permutation(50, 7, 0), epoch_permutation(50, 8, 0));
    }

    #[test]
    fn batch_is_a_pure_function_of_seed_and_step() {
        let a = BatchLoader::new(dataset(5), config(), 11, 0).unwrap();
        let b = BatchLoader::new(dataset(5), config(), 11, 0).unwrap();
        // Order of calls does not matter.
        let b7 = b.batch(7).unwrap();
        let _ = b.batch(2).unwrap();
        assert_eq!(a.batch(7).unwrap(), b7);
        assert_ne!(a.batch(6).unwrap().left, b7.left);
        let c = BatchLoader::new(dataset(5), config(), 12, 0).unwrap();
        assert_ne!(c.batch(7).unwrap().left, b7.left);
        assert_eq!(b7.left.len(), 2 * 3 * 16 * 8);
        assert_eq!(b7.disp_right_mask.iter().sum::<f32>(), 0.0);
        assert!(b7.disp_left_mask.iter().all(|m| *m == 1.0));
        assert_eq!(b7.step, 7);
    }

    #[test]
    fn disparity_follows_the_scale() {
        let cfg = BatchConfig { photometric: false, batch_size: 1, ..config() };
        let loader = BatchLoader::new(dataset(3), cfg, 1, 0).unwrap();
        for step in 0..6 {
            let idx = loader.sample_indices(step)[0];
            let s = loader.augmented_sample(step, 0).unwrap();
            let d = s.disp_left.unwrap();
            // The window was crop/scale wide; the value scales by crop width / window width.
            let v = d.get(0, 0).unwrap();
            let k = v / (2.0 + idx as f32);
            assert!((0.8 * 16.0 / 24.0 - 1e-3..=1.5 + 0.1).contains(&k), "scale {k}");
        }
    }

    #[test]
    fn prefetching_iterator_matches_batch() {
        let loader = BatchLoader::new(dataset(4), config(), 3, 2).unwrap();
        let got: Vec<TrainBatch> = loader.iter_from(5).take(5).collect::<Result<_, _>>().unwrap();
        for (k, b) in got.iter().enumerate() {
            assert_eq!(b.step, 5 + k as u64);
            assert_eq!(*b, loader.batch(5 + k as u64).unwrap());
        }
    }

    #[test]
    fn refuses_bad_configs() {
        assert!(BatchLoader::new(dataset(1), BatchConfig { batch_size: 0, ..config() }, 0, 0).is_err());
        assert!(
            BatchLoader::new(dataset(1), BatchConfig { scale_range: (2.0, 1.0), ..config() }, 0, 0).is_err()
        );
        let empty: Arc<dyn StereoDataset> = Arc::new(InMemoryDataset::new("e", vec![]).unwrap());
        let err = BatchLoader::new(empty, config(), 0, 0).unwrap_err().to_string();
        assert!(err.contains("no samples"), "{err}");
    }

    /// The weight lands on exactly the occluded pixels of each view and nowhere else: the left
    /// view's heavy pixels match the ray-traced noc mask nearly everywhere, and pixels without
    /// truth stay 0.
    #[test]
    fn dense_weights_weigh_the_occluded_pixels_of_each_view() {
        let cfg = crate::synth::SynthConfig { width: 128, height: 64, max_disp: 32.0, ..Default::default() };
        let mut samples: Vec<StereoSample> =
            (0..2).map(|i| crate::synth::generate(&cfg, 3, i).unwrap()).collect();
        let hole = samples[1].disp_left.as_ref().unwrap().masked(&vec![false; 128 * 64]).unwrap();
        samples[1].disp_left = Some(hole);
        let b = TrainBatch::from_samples(&samples).unwrap();
        let (wl, wr) = b.dense_weights(OcclusionWeights { hidden: 3.0, out_of_view: 3.0 });
        let n = 128 * 64;
        let noc = samples[0].noc_mask.as_ref().unwrap();
        let heavy_l: Vec<bool> = wl[..n].iter().map(|v| *v == 3.0).collect();
        let agree = heavy_l.iter().zip(noc).filter(|(h, v)| **h != **v).count();
        assert!(agree as f64 > 0.99 * n as f64, "left weights match the noc mask on {agree} of {n}");
        assert!(heavy_l.iter().any(|h| *h), "no occluded pixel weighed");
        assert!(wl[n..].iter().all(|v| *v == 0.0), "a sample without left truth gets weights");
        for w in [&wl, &wr] {
            assert!(w.iter().all(|v| [0.0, 1.0, 3.0].contains(v)));
        }
        let heavy_r = wr.iter().filter(|v| **v == 3.0).count();
        assert!(heavy_r > n / 50, "right view: {heavy_r} occluded pixels of {}", 2 * n);
        assert_eq!(
            b.dense_weights(OcclusionWeights::NONE),
            (b.disp_left_mask.clone(), b.disp_right_mask.clone())
        );
        // The border strip alone: fewer heavy pixels, all of them within the largest disparity of
        // the left edge (left view) or the right edge (right view).
        let (bl, br) = b.dense_weights(OcclusionWeights { hidden: 1.0, out_of_view: 3.0 });
        let border_l = bl[..n].iter().filter(|v| **v == 3.0).count();
        assert!(border_l > 0 && border_l < heavy_l.iter().filter(|h| **h).count());
        for (i, v) in bl[..n].iter().chain(&br[..n]).enumerate() {
            let (x, left) = ((i % n) % 128, i < n);
            if *v == 3.0 {
                assert!(if left { x < 32 } else { x >= 128 - 32 }, "border weight at x = {x}");
            }
        }
    }
}
