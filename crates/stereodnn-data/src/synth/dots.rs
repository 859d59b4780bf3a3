//! Random-dot stereo pairs in the KITTI 2015 layout, for the first stages of the tiny model's
//! curriculum (`configs/curriculum/`). Random dots carry no monocular cue, so a network can only
//! lower its error on them by matching. The construction and defaults are those of
//! `scripts/random_dots.py`, which this replaces (the random stream differs).
//!
//! The left view is the right one at `x − d` over a background and a few fronto-parallel
//! rectangles; no occlusion is modelled, so every left pixel has its match and `noc = occ`.

use super::pair_seed;
use super::writer::{write_sample, FOLDERS};
use crate::{DataError, StereoSample};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::ops::{Range, RangeInclusive};
use std::path::Path;
use stereodnn_core::{DisparityMap, ImageRgb};
use stereodnn_io::atomic;

/// Settings of the random-dot generator; the defaults are those of `scripts/random_dots.py`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RandomDotsConfig {
    /// Image width, px.
    pub width: usize,
    /// Image height, px.
    pub height: usize,
    /// Blurred dots, a slanted background, sub-pixel disparities and bilinear sampling. Otherwise
    /// one uniform random colour per pixel and whole-pixel disparities, so that every left pixel
    /// is an exact copy of a right one.
    pub soft: bool,
    /// Disparity of the background, px.
    pub background_disparity_px: Range<f32>,
    /// Soft only: the background disparity changes linearly across the width by up to ± this, px.
    pub background_slant_px: f32,
    /// Number of rectangles.
    pub rectangle_count: RangeInclusive<usize>,
    /// Rectangle width, px.
    pub rectangle_width_px: Range<usize>,
    /// Rectangle height, px.
    pub rectangle_height_px: Range<usize>,
    /// Top-left corners stay this far from the right and bottom edges (x, y), px, so that part
    /// of every rectangle is in view.
    pub rectangle_inset_px: (usize, usize),
    /// Disparity of each rectangle, px.
    pub rectangle_disparity_px: Range<f32>,
    /// Soft only: σ of the Gaussian blur of the dots, px.
    pub blur_sigma_px: f32,
}

impl Default for RandomDotsConfig {
    /// 96×48, sharp; background 1–6 px, 1–3 rectangles of 8–40 × 6–30 px at 4–15 px.
    fn default() -> Self {
        Self {
            width: 96,
            height: 48,
            soft: false,
            background_disparity_px: 1.0..6.0,
            background_slant_px: 1.0,
            rectangle_count: 1..=3,
            rectangle_width_px: 8..40,
            rectangle_height_px: 6..30,
            rectangle_inset_px: (10, 8),
            rectangle_disparity_px: 4.0..15.0,
            blur_sigma_px: 0.8,
        }
    }
}

impl RandomDotsConfig {
    /// No disparity exceeds this, px (whole-pixel rounding may reach it).
    pub fn disparity_bound_px(&self) -> f32 {
        self.rectangle_disparity_px.end.max(self.background_disparity_px.end + self.background_slant_px)
    }

    /// Checks that the settings describe pairs that can be rendered and stored.
    pub fn validate(&self) -> Result<(), DataError> {
        let (w, h) = (self.width, self.height);
        let (inset_x, inset_y) = self.rectangle_inset_px;
        if w <= inset_x || h <= inset_y || w * h > 1 << 26 {
            return Err(DataError::config(
                "random-dot size",
                format!(
                    "{w}×{h} must be larger than the rectangle inset {inset_x}×{inset_y} and 2^26 px at most"
                ),
            ));
        }
        for (name, r) in [
            ("background disparity", &self.background_disparity_px),
            ("rectangle disparity", &self.rectangle_disparity_px),
        ] {
            if !(r.start.is_finite() && r.end.is_finite() && r.start >= 0.0 && r.start < r.end) {
                return Err(DataError::config(
                    "random dots",
                    format!("{name} {r:?} px is not a range in [0, ∞)"),
                ));
            }
        }
        // KITTI 16-bit PNGs store up to 65535 / 256 px.
        if self.disparity_bound_px() > 255.0 {
            return Err(DataError::config(
                "random dots",
                format!("disparities up to {} px do not fit a KITTI PNG (255 px)", self.disparity_bound_px()),
            ));
        }
        if self.rectangle_count.is_empty()
            || self.rectangle_width_px.is_empty()
            || self.rectangle_height_px.is_empty()
        {
            return Err(DataError::config(
                "random dots",
                "rectangle count and size ranges must not be empty",
            ));
        }
        if !(0.0..=self.background_disparity_px.start).contains(&self.background_slant_px) {
            return Err(DataError::config(
                "random dots",
                format!("slant {} px must be in [0, lowest background disparity]", self.background_slant_px),
            ));
        }
        if !(0.0..=8.0).contains(&self.blur_sigma_px) {
            return Err(DataError::config(
                "random dots",
                format!("blur σ {} px is not in [0, 8]", self.blur_sigma_px),
            ));
        }
        Ok(())
    }
}

/// Separable Gaussian blur of one plane, edges replicated.
fn blur(plane: &mut [f32], w: usize, h: usize, sigma_px: f32) {
    let r = (3.0 * sigma_px).ceil() as isize;
    let mut kernel: Vec<f32> =
        (-r..=r).map(|o| (-((o * o) as f32) / (2.0 * sigma_px * sigma_px)).exp()).collect();
    let sum: f32 = kernel.iter().sum();
    kernel.iter_mut().for_each(|k| *k /= sum);
    let tap = |i: usize, o: isize, n: usize| (i as isize + o).clamp(0, n as isize - 1) as usize;
    let filter = |src: &[f32], along_x: bool| -> Vec<f32> {
        (0..w * h)
            .map(|p| {
                let (x, y) = (p % w, p / w);
                (-r..=r)
                    .zip(&kernel)
                    .map(|(o, k)| {
                        k * if along_x { src[y * w + tap(x, o, w)] } else { src[tap(y, o, h) * w + x] }
                    })
                    .sum()
            })
            .collect()
    };
    let rows = filter(plane, true);
    plane.copy_from_slice(&filter(&rows, false));
}

/// Renders pair `index` of the random-dot set made with `seed`: both images, the dense left
/// disparity with `left(x, y) = right(x − d, y)` and an all-true noc mask. Its name is `NNNNNN_10`.
pub fn render_random_dots(cfg: &RandomDotsConfig, seed: u64, index: u64) -> Result<StereoSample, DataError> {
    cfg.validate()?;
    let (w, h) = (cfg.width, cfg.height);
    let mut rng = ChaCha8Rng::seed_from_u64(pair_seed(seed, index));
    // The right view is columns pad.. of a wider texture, so that x − d is on the texture for
    // every left pixel; one more column holds the second bilinear tap.
    let pad_px = cfg.disparity_bound_px().ceil() as usize + 1;
    let wide = w + pad_px + 1;
    let mut texture: Vec<f32> = (0..3 * wide * h).map(|_| rng.gen_range(0.0..255.0)).collect();
    if cfg.soft && cfg.blur_sigma_px > 0.0 {
        texture.chunks_mut(wide * h).for_each(|plane| blur(plane, wide, h, cfg.blur_sigma_px));
    }
    let background_px = rng.gen_range(cfg.background_disparity_px.clone());
    let slant = cfg.background_slant_px;
    let slant_px = if cfg.soft && slant > 0.0 { rng.gen_range(-slant..slant) } else { 0.0 };
    let mut disparity_px: Vec<f32> =
        (0..w * h).map(|i| background_px + slant_px * (i % w) as f32 / (w - 1).max(1) as f32).collect();
    for _ in 0..rng.gen_range(cfg.rectangle_count.clone()) {
        let x0 = rng.gen_range(0..w - cfg.rectangle_inset_px.0);
        let y0 = rng.gen_range(0..h - cfg.rectangle_inset_px.1);
        let x1 = (x0 + rng.gen_range(cfg.rectangle_width_px.clone())).min(w);
        let y1 = (y0 + rng.gen_range(cfg.rectangle_height_px.clone())).min(h);
        let d = rng.gen_range(cfg.rectangle_disparity_px.clone());
        (y0..y1).for_each(|y| disparity_px[y * w + x0..y * w + x1].fill(d));
    }
    if !cfg.soft {
        disparity_px.iter_mut().for_each(|d| *d = d.round());
    }
    // Truncated like the script's `astype(uint8)`, so that the grey levels match its sets.
    let level = |v: f32| v.clamp(0.0, 255.0).floor() / 255.0;
    let (mut left, mut right) = (vec![0.0; 3 * w * h], vec![0.0; 3 * w * h]);
    for (c, plane) in texture.chunks(wide * h).enumerate() {
        for (p, d) in disparity_px.iter().enumerate() {
            let row = &plane[(p / w) * wide..(p / w + 1) * wide];
            let xs = (p % w + pad_px) as f32 - d;
            let x0 = xs.floor() as usize;
            let t = xs - x0 as f32;
            // t = 0 at whole-pixel disparities: an exact copy.
            left[c * w * h + p] = level(row[x0] * (1.0 - t) + row[x0 + 1] * t);
            right[c * w * h + p] = level(row[p % w + pad_px]);
        }
    }
    let image = |data| ImageRgb::from_planar(w, h, data).map_err(|e| DataError::core("random-dot image", e));
    let mut s = StereoSample::from_images(format!("{index:06}_10"), image(left)?, image(right)?);
    s.disp_left = Some(
        DisparityMap::from_dense(w, h, disparity_px)
            .map_err(|e| DataError::core("random-dot disparity", e))?,
    );
    s.noc_mask = Some(vec![true; w * h]);
    Ok(s)
}

/// `random_dots.json`: how a random-dot set was made (enough to make it again).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RandomDotsManifest {
    /// Always [`RANDOM_DOTS_FORMAT`].
    pub format: String,
    /// Format version (1).
    pub version: u32,
    /// Generator seed.
    pub seed: u64,
    /// Number of pairs.
    pub count: usize,
    /// Generator settings.
    pub config: RandomDotsConfig,
    /// Smallest disparity over all pairs, px.
    pub min_disparity_px: f32,
    /// Largest disparity over all pairs, px.
    pub max_disparity_px: f32,
}

/// File name of the manifest written at the dataset root. Not `synth.json`: with this one the
/// folder stays a plain KITTI 2015 set for `open_dataset("auto", …)`, as the script's were.
pub const RANDOM_DOTS_MANIFEST_FILE: &str = "random_dots.json";
/// Value of [`RandomDotsManifest::format`].
pub const RANDOM_DOTS_FORMAT: &str = "stereodnn-random-dots";

/// Renders `count` pairs in parallel (rayon) into `out/training/{image_2,image_3,disp_occ_0,
/// disp_noc_0}/NNNNNN_10.png`; `progress` is called once per finished pair. The manifest is
/// written last, so a folder with one is complete.
pub fn write_random_dots(
    out: &Path,
    cfg: &RandomDotsConfig,
    seed: u64,
    count: usize,
    progress: impl Fn() + Sync,
) -> Result<RandomDotsManifest, DataError> {
    cfg.validate()?;
    let training = out.join("training");
    // The four folders of the script, no more: the set is a plain KITTI 2015 one.
    FOLDERS[..4]
        .iter()
        .map(|f| training.join(f))
        .try_for_each(|dir| std::fs::create_dir_all(&dir).map_err(|e| DataError::file(&dir, e)))?;
    let (min_disparity_px, max_disparity_px) = (0..count)
        .into_par_iter()
        .map(|i| -> Result<(f32, f32), DataError> {
            let s = render_random_dots(cfg, seed, i as u64)?;
            write_sample(&training, &s, i)?;
            progress();
            let values = s.disp_left.iter().flat_map(|d| d.values_px());
            Ok(values.fold((f32::INFINITY, 0.0f32), |(lo, hi), d| (lo.min(*d), hi.max(*d))))
        })
        .try_reduce(|| (f32::INFINITY, 0.0), |a, b| Ok((a.0.min(b.0), a.1.max(b.1))))?;
    let manifest = RandomDotsManifest {
        format: RANDOM_DOTS_FORMAT.to_string(),
        version: 1,
        seed,
        count,
        config: cfg.clone(),
        min_disparity_px: if min_disparity_px.is_finite() { min_disparity_px } else { 0.0 },
        max_disparity_px,
    };
    let path = out.join(RANDOM_DOTS_MANIFEST_FILE);
    let json =
        serde_json::to_string_pretty(&manifest).map_err(|e| DataError::format(&path, e.to_string()))?;
    atomic::write_atomic(&path, json.as_bytes())?;
    Ok(manifest)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::loaders::{detect_kind, open_dataset};

    fn tiny(soft: bool) -> RandomDotsConfig {
        RandomDotsConfig { width: 48, height: 24, soft, ..RandomDotsConfig::default() }
    }

    #[test]
    fn same_seed_gives_the_same_pair() {
        for soft in [false, true] {
            let cfg = tiny(soft);
            let a = render_random_dots(&cfg, 3, 5).unwrap();
            assert_eq!(a, render_random_dots(&cfg, 3, 5).unwrap());
            assert_ne!(a.left, render_random_dots(&cfg, 3, 6).unwrap().left);
            assert_ne!(a.left, render_random_dots(&cfg, 4, 5).unwrap().left);
            assert_eq!(a.name, "000005_10");
            a.validate().unwrap();
        }
    }

    #[test]
    fn sharp_left_is_the_right_shifted_by_the_truth() {
        let (w, h) = (48, 24);
        for index in 0..4 {
            let s = render_random_dots(&tiny(false), 1, index).unwrap();
            let d = s.disp_left.as_ref().unwrap();
            let (mut same, mut off_by_one, mut inside) = (0, 0, 0);
            for y in 0..h {
                for x in 0..w {
                    let d_px = d.get(x, y).unwrap();
                    let xr = x as f32 - d_px;
                    if xr < 0.0 {
                        continue;
                    }
                    inside += 1;
                    let (xr, px) = (xr as usize, |img: &ImageRgb, x| [0, 1, 2].map(|c| img.get(c, x, y)));
                    same += usize::from(px(&s.left, x) == px(&s.right, xr));
                    off_by_one += usize::from(xr > 0 && px(&s.left, x) == px(&s.right, xr - 1));
                }
            }
            assert!(inside > w * h / 2, "{inside} px inside");
            assert_eq!(same, inside, "pair {index}");
            // A disparity off by one pixel must not match (the check can fail).
            assert!(off_by_one < inside / 20, "{off_by_one} of {inside}");
        }
    }

    #[test]
    fn disparities_stay_in_their_ranges() {
        let (mut max_sharp, mut fractional) = (0.0f32, 0);
        for index in 0..8 {
            for soft in [false, true] {
                let cfg = tiny(soft);
                let s = render_random_dots(&cfg, 2, index).unwrap();
                let values = s.disp_left.as_ref().unwrap().values_px();
                assert!(values.iter().all(|d| (0.0..=cfg.disparity_bound_px()).contains(d)));
                if soft {
                    fractional += values.iter().filter(|d| d.fract() != 0.0).count();
                } else {
                    assert!(values.iter().all(|d| d.fract() == 0.0 && (1.0..=15.0).contains(d)));
                    max_sharp = values.iter().fold(max_sharp, |m, d| m.max(*d));
                }
            }
        }
        // Rectangles (4–15 px) stand in front of the background (1–6 px).
        assert!(max_sharp > 6.0, "largest sharp disparity {max_sharp}");
        assert!(fractional > 8 * 48 * 24 / 2, "{fractional} sub-pixel disparities");
    }

    #[test]
    fn written_pairs_load_as_kitti2015_for_any_thread_count() {
        let cfg = tiny(true);
        let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let write = |dir: &Path, threads| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| write_random_dots(dir, &cfg, 7, 3, || {})).unwrap()
        };
        let manifest = write(a.path(), 1);
        write(b.path(), 3);
        assert!(manifest.min_disparity_px >= 0.0 && manifest.max_disparity_px <= cfg.disparity_bound_px());
        for folder in &FOLDERS[..4] {
            let file = format!("training/{folder}/000002_10.png");
            assert_eq!(
                std::fs::read(a.path().join(&file)).unwrap(),
                std::fs::read(b.path().join(&file)).unwrap()
            );
        }
        assert_eq!(detect_kind(a.path()).unwrap(), "kitti2015");
        let ds = open_dataset("kitti2015", a.path()).unwrap();
        assert_eq!(ds.len(), 3);
        let (read, made) = (ds.get(2).unwrap(), render_random_dots(&cfg, 7, 2).unwrap());
        assert_eq!((&read.left, &read.right, &read.name), (&made.left, &made.right, &made.name));
        assert_eq!(read.noc_mask, made.noc_mask);
        let (dr, dm) = (read.disp_left.unwrap(), made.disp_left.unwrap());
        assert!(dr.values_px().iter().zip(dm.values_px()).all(|(r, m)| (r - m).abs() <= 1.0 / 512.0 + 1e-6));
        let text = std::fs::read_to_string(a.path().join(RANDOM_DOTS_MANIFEST_FILE)).unwrap();
        assert_eq!(serde_json::from_str::<RandomDotsManifest>(&text).unwrap(), manifest);
    }

    #[test]
    fn validate_rejects_settings_that_cannot_work() {
        let bad = [
            RandomDotsConfig { width: 10, ..tiny(false) },
            RandomDotsConfig { rectangle_disparity_px: 4.0..300.0, ..tiny(false) },
            RandomDotsConfig { background_disparity_px: 6.0..1.0, ..tiny(false) },
            RandomDotsConfig { background_slant_px: 2.0, ..tiny(true) },
            RandomDotsConfig { rectangle_width_px: 8..8, ..tiny(false) },
            RandomDotsConfig { blur_sigma_px: f32::NAN, ..tiny(true) },
        ];
        for cfg in bad {
            let err = cfg.validate().unwrap_err();
            assert!(matches!(err, DataError::Config { .. }), "{cfg:?}: {err}");
        }
        tiny(true).validate().unwrap();
    }
}
