//! Geometric and photometric augmentation, and the paper's preprocessing.
//!
//! Every function takes a [`StereoSample`] and returns a new one with all its parts (images,
//! dense truth, LIDAR, masks, calibration) transformed together. Disparity values follow the
//! horizontal scale factor of a resize; crops leave them unchanged.

use crate::{DataError, StereoSample};
use rand::Rng;
use stereodnn_core::{DisparityMap, ImageRgb, StereoCalibration};

/// The paper's input size (Smolyanskiy et al. 2018, Sec. 5): every image is resized to 1024×320.
pub const PAPER_WIDTH: usize = 1024;
/// See [`PAPER_WIDTH`].
pub const PAPER_HEIGHT: usize = 320;
/// For the LIDAR-only experiments the paper also crops away the top 37.8 % of the image
/// (rows without LIDAR returns).
pub const PAPER_LIDAR_CROP_TOP: f32 = 0.378;

/// Per-output-sample weights of a separable triangle (bilinear, anti-aliased) filter.
struct FilterTaps {
    /// For output index `i`: first source index and the normalized weights.
    taps: Vec<(usize, Vec<f32>)>,
}

impl FilterTaps {
    fn new(src: usize, dst: usize) -> Self {
        let scale = src as f32 / dst as f32;
        // Downscaling widens the triangle so that every source pixel contributes (no aliasing).
        let support = scale.max(1.0);
        let taps = (0..dst)
            .map(|i| {
                let centre = (i as f32 + 0.5) * scale - 0.5;
                let lo = (centre - support).floor().max(0.0) as usize;
                let hi = ((centre + support).ceil() as usize).min(src - 1);
                let mut w: Vec<f32> =
                    (lo..=hi).map(|j| (1.0 - (j as f32 - centre).abs() / support).max(0.0)).collect();
                let sum: f32 = w.iter().sum();
                if sum > 0.0 {
                    w.iter_mut().for_each(|v| *v /= sum);
                } else {
                    // Centre outside the source (cannot happen for dst ≥ 1): nearest edge.
                    w.iter_mut().for_each(|v| *v = 0.0);
                    w[0] = 1.0;
                }
                (lo, w)
            })
            .collect();
        Self { taps }
    }
}

/// The size of a `width × height` image scaled by `scale`: each side rounded, at least 1 px.
pub fn scaled_size(width: usize, height: usize, scale: f64) -> (usize, usize) {
    let side = |n: usize| ((n as f64 * scale).round() as usize).max(1);
    (side(width), side(height))
}

/// Resizes an image by `scale` ([`scaled_size`], [`resize_image`]); 1 returns a copy.
pub fn scale_image(img: &ImageRgb, scale: f64) -> Result<ImageRgb, DataError> {
    let (w, h) = scaled_size(img.width(), img.height(), scale);
    resize_image(img, w, h)
}

/// Resizes an image to `width × height` with an anti-aliased bilinear (triangle) filter.
pub fn resize_image(img: &ImageRgb, width: usize, height: usize) -> Result<ImageRgb, DataError> {
    if width == 0 || height == 0 {
        return Err(DataError::config("resize size", format!("{width}×{height} is empty")));
    }
    let (sw, sh) = (img.width(), img.height());
    if (sw, sh) == (width, height) {
        return Ok(img.clone());
    }
    let fx = FilterTaps::new(sw, width);
    let fy = FilterTaps::new(sh, height);
    let mut out = vec![0.0f32; 3 * width * height];
    let mut tmp = vec![0.0f32; width * sh];
    for c in 0..3 {
        let plane = img.plane(c);
        for y in 0..sh {
            let row = &plane[y * sw..(y + 1) * sw];
            for (x, (lo, w)) in fx.taps.iter().enumerate() {
                tmp[y * width + x] = w.iter().zip(&row[*lo..]).map(|(a, b)| a * b).sum();
            }
        }
        let dst = &mut out[c * width * height..(c + 1) * width * height];
        for (y, (lo, w)) in fy.taps.iter().enumerate() {
            for x in 0..width {
                let mut acc = 0.0;
                for (k, wk) in w.iter().enumerate() {
                    acc += wk * tmp[(lo + k) * width + x];
                }
                dst[y * width + x] = acc.clamp(0.0, 1.0);
            }
        }
    }
    ImageRgb::from_planar(width, height, out).map_err(|e| DataError::core("resized image", e))
}

/// How a disparity map is resampled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DisparityResample {
    /// Dense or semi-dense truth: the source pixel nearest to each output pixel's centre
    /// (never blends across depth edges).
    Nearest,
    /// Sparse measurements (LIDAR): every valid source pixel lands in the output pixel that
    /// contains it; the largest disparity (nearest point) wins, as when projecting a scan.
    Splat,
}

/// Resizes a disparity map to `width × height`; values are multiplied by `width / src_width`.
pub fn resize_disparity(
    map: &DisparityMap,
    width: usize,
    height: usize,
    mode: DisparityResample,
) -> Result<DisparityMap, DataError> {
    if width == 0 || height == 0 {
        return Err(DataError::config("resize size", format!("{width}×{height} is empty")));
    }
    let (sw, sh) = (map.width(), map.height());
    if (sw, sh) == (width, height) {
        return Ok(map.clone());
    }
    let factor = width as f32 / sw as f32;
    let mut values = vec![0.0f32; width * height];
    let mut valid = vec![false; width * height];
    let upsampling = width >= sw && height >= sh;
    if mode == DisparityResample::Nearest || upsampling {
        let xs = nearest_indices(sw, width);
        let ys = nearest_indices(sh, height);
        for (y, sy) in ys.iter().enumerate() {
            for (x, sx) in xs.iter().enumerate() {
                if let Some(d) = map.get(*sx, *sy) {
                    values[y * width + x] = d * factor;
                    valid[y * width + x] = true;
                }
            }
        }
    } else {
        let (kx, ky) = (width as f32 / sw as f32, height as f32 / sh as f32);
        for sy in 0..sh {
            let y = (((sy as f32 + 0.5) * ky) as usize).min(height - 1);
            for sx in 0..sw {
                if let Some(d) = map.get(sx, sy) {
                    let x = (((sx as f32 + 0.5) * kx) as usize).min(width - 1);
                    let i = y * width + x;
                    let d = d * factor;
                    if !valid[i] || d > values[i] {
                        values[i] = d;
                        valid[i] = true;
                    }
                }
            }
        }
    }
    DisparityMap::new(width, height, values, valid).map_err(|e| DataError::core("resized disparity", e))
}

fn nearest_indices(src: usize, dst: usize) -> Vec<usize> {
    let scale = src as f32 / dst as f32;
    (0..dst).map(|i| (((i as f32 + 0.5) * scale) as usize).min(src - 1)).collect()
}

fn resize_mask<T: Copy>(mask: &[T], sw: usize, sh: usize, width: usize, height: usize) -> Vec<T> {
    let xs = nearest_indices(sw, width);
    let ys = nearest_indices(sh, height);
    let mut out = Vec::with_capacity(width * height);
    for sy in &ys {
        for sx in &xs {
            out.push(mask[sy * sw + sx]);
        }
    }
    out
}

/// Resizes a whole sample (anisotropically if the aspect changes). Disparities are scaled by
/// the horizontal factor; the calibration's focal length and principal point follow.
pub fn resize_sample(s: &StereoSample, width: usize, height: usize) -> Result<StereoSample, DataError> {
    s.validate()?;
    let (sw, sh) = (s.width(), s.height());
    if (sw, sh) == (width, height) {
        return Ok(s.clone());
    }
    let dense = |m: &Option<DisparityMap>| {
        m.as_ref().map(|m| resize_disparity(m, width, height, DisparityResample::Nearest)).transpose()
    };
    let sparse = |m: &Option<DisparityMap>| {
        m.as_ref().map(|m| resize_disparity(m, width, height, DisparityResample::Splat)).transpose()
    };
    let (kx, ky) = (width as f64 / sw as f64, height as f64 / sh as f64);
    Ok(StereoSample {
        name: s.name.clone(),
        left: resize_image(&s.left, width, height)?,
        right: resize_image(&s.right, width, height)?,
        disp_left: dense(&s.disp_left)?,
        disp_right: dense(&s.disp_right)?,
        lidar_left: sparse(&s.lidar_left)?,
        lidar_right: sparse(&s.lidar_right)?,
        noc_mask: s.noc_mask.as_ref().map(|m| resize_mask(m, sw, sh, width, height)),
        obj_map: s.obj_map.as_ref().map(|m| resize_mask(m, sw, sh, width, height)),
        calib: s.calib.map(|c| StereoCalibration {
            focal_px: c.focal_px * kx,
            cx_px: (c.cx_px + 0.5) * kx - 0.5,
            cy_px: (c.cy_px + 0.5) * ky - 0.5,
            baseline_m: c.baseline_m,
            doffs_px: c.doffs_px * kx,
        }),
    })
}

fn crop_image(img: &ImageRgb, x0: usize, y0: usize, w: usize, h: usize) -> Result<ImageRgb, DataError> {
    let (sw, sh) = (img.width(), img.height());
    let mut out = Vec::with_capacity(3 * w * h);
    for c in 0..3 {
        let plane = img.plane(c);
        for y in y0..y0 + h {
            out.extend_from_slice(&plane[y * sw + x0..y * sw + x0 + w]);
        }
    }
    let _ = sh;
    ImageRgb::from_planar(w, h, out).map_err(|e| DataError::core("cropped image", e))
}

fn crop_vec<T: Copy>(v: &[T], sw: usize, x0: usize, y0: usize, w: usize, h: usize) -> Vec<T> {
    let mut out = Vec::with_capacity(w * h);
    for y in y0..y0 + h {
        out.extend_from_slice(&v[y * sw + x0..y * sw + x0 + w]);
    }
    out
}

fn crop_disparity(
    m: &DisparityMap,
    x0: usize,
    y0: usize,
    w: usize,
    h: usize,
) -> Result<DisparityMap, DataError> {
    let sw = m.width();
    DisparityMap::new(w, h, crop_vec(m.values_px(), sw, x0, y0, w, h), crop_vec(m.valid(), sw, x0, y0, w, h))
        .map_err(|e| DataError::core("cropped disparity", e))
}

/// Crops the window `[x0, x0 + width) × [y0, y0 + height)` out of every part of a sample.
pub fn crop_sample(
    s: &StereoSample,
    x0: usize,
    y0: usize,
    width: usize,
    height: usize,
) -> Result<StereoSample, DataError> {
    s.validate()?;
    let (sw, sh) = (s.width(), s.height());
    if width == 0 || height == 0 || x0 + width > sw || y0 + height > sh {
        return Err(DataError::config(
            "crop window",
            format!("{width}×{height} at ({x0}, {y0}) does not fit in {sw}×{sh} (sample {})", s.name),
        ));
    }
    let map =
        |m: &Option<DisparityMap>| m.as_ref().map(|m| crop_disparity(m, x0, y0, width, height)).transpose();
    Ok(StereoSample {
        name: s.name.clone(),
        left: crop_image(&s.left, x0, y0, width, height)?,
        right: crop_image(&s.right, x0, y0, width, height)?,
        disp_left: map(&s.disp_left)?,
        disp_right: map(&s.disp_right)?,
        lidar_left: map(&s.lidar_left)?,
        lidar_right: map(&s.lidar_right)?,
        noc_mask: s.noc_mask.as_ref().map(|m| crop_vec(m, sw, x0, y0, width, height)),
        obj_map: s.obj_map.as_ref().map(|m| crop_vec(m, sw, x0, y0, width, height)),
        calib: s.calib.map(|c| StereoCalibration {
            cx_px: c.cx_px - x0 as f64,
            cy_px: c.cy_px - y0 as f64,
            ..c
        }),
    })
}

/// The paper's preprocessing: resize to 1024×320 and, for LIDAR-only runs, crop away the top
/// 37.8 % of the rows (leaving 1024×199).
pub fn paper_preprocess(s: &StereoSample, lidar_only: bool) -> Result<StereoSample, DataError> {
    let r = resize_sample(s, PAPER_WIDTH, PAPER_HEIGHT)?;
    if lidar_only {
        crop_top(&r, PAPER_LIDAR_CROP_TOP)
    } else {
        Ok(r)
    }
}

/// Crops away the top `fraction` of the rows (rounded to the nearest row).
pub fn crop_top(s: &StereoSample, fraction: f32) -> Result<StereoSample, DataError> {
    if !(0.0..1.0).contains(&fraction) {
        return Err(DataError::config("crop-top fraction", format!("{fraction} is not in [0, 1)")));
    }
    let top = (s.height() as f32 * fraction).round() as usize;
    crop_sample(s, 0, top, s.width(), s.height() - top)
}

/// Photometric jitter, drawn independently for each camera.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PhotometricConfig {
    /// Multiplicative brightness, uniform in this range.
    pub gain: (f32, f32),
    /// Gamma exponent, uniform in this range.
    pub gamma: (f32, f32),
    /// Per-channel colour factor, uniform in this range.
    pub colour: (f32, f32),
}

impl Default for PhotometricConfig {
    /// Gain 0.8–1.2, gamma 0.8–1.2, colour 0.9–1.1 per channel (the ranges used by
    /// MonoDepth-style self-supervised training).
    fn default() -> Self {
        Self { gain: (0.8, 1.2), gamma: (0.8, 1.2), colour: (0.9, 1.1) }
    }
}

impl PhotometricConfig {
    pub(crate) fn validate(&self) -> Result<(), DataError> {
        for (name, (lo, hi)) in [("gain", self.gain), ("gamma", self.gamma), ("colour", self.colour)] {
            if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo <= hi) {
                return Err(DataError::config("photometric range", format!("{name} range ({lo}, {hi})")));
            }
        }
        Ok(())
    }
}

/// Draws `(gain, gamma, colour)` from `cfg` and applies `clamp((v^gamma) · gain · colour_c)`.
pub fn photometric_jitter<R: Rng>(img: &mut ImageRgb, cfg: &PhotometricConfig, rng: &mut R) {
    let gain = uniform(rng, cfg.gain);
    let gamma = uniform(rng, cfg.gamma);
    let colour = [uniform(rng, cfg.colour), uniform(rng, cfg.colour), uniform(rng, cfg.colour)];
    let n = img.width() * img.height();
    for (c, plane) in img.data_mut().chunks_mut(n).enumerate() {
        let k = gain * colour[c];
        for v in plane {
            *v = (v.max(0.0).powf(gamma) * k).clamp(0.0, 1.0);
        }
    }
}

pub(crate) fn uniform<R: Rng>(rng: &mut R, (lo, hi): (f32, f32)) -> f32 {
    if hi > lo {
        rng.gen_range(lo..hi)
    } else {
        lo
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn ramp(w: usize, h: usize) -> ImageRgb {
        let mut data = vec![0.0; 3 * w * h];
        for c in 0..3 {
            for y in 0..h {
                for x in 0..w {
                    data[(c * h + y) * w + x] = (x + y) as f32 / (w + h) as f32;
                }
            }
        }
        ImageRgb::from_planar(w, h, data).unwrap()
    }

    #[test]
    fn resize_of_constant_is_constant_and_halving_averages() {
        let img = ImageRgb::filled(9, 5, [0.25, 0.5, 0.75]).unwrap();
        let r = resize_image(&img, 4, 3).unwrap();
        for c in 0..3 {
            assert!(r.plane(c).iter().all(|v| (v - [0.25, 0.5, 0.75][c]).abs() < 1e-6));
        }
        // Halving a 2-periodic stripe pattern gives its mean (anti-aliased), not one phase.
        let mut data = vec![0.0; 3 * 8 * 2];
        for (i, v) in data.iter_mut().enumerate() {
            *v = (i % 2) as f32;
        }
        let stripes = ImageRgb::from_planar(8, 2, data).unwrap();
        let half = resize_image(&stripes, 4, 1).unwrap();
        assert!(half.plane(0)[1..3].iter().all(|v| (v - 0.5).abs() < 0.05), "{:?}", half.plane(0));
    }

    #[test]
    fn resize_disparity_scales_values_and_splat_keeps_sparse_points() {
        let mut m = DisparityMap::invalid(8, 4).unwrap();
        m.set(5, 1, Some(10.0));
        m.set(4, 1, Some(12.0));
        let half = resize_disparity(&m, 4, 2, DisparityResample::Splat).unwrap();
        assert_eq!(half.valid_count(), 1);
        assert_eq!(half.get(2, 0), Some(6.0)); // nearest point wins, value halved
        let dense = DisparityMap::from_dense(4, 2, vec![2.0; 8]).unwrap();
        let double = resize_disparity(&dense, 8, 4, DisparityResample::Nearest).unwrap();
        assert_eq!(double.valid_count(), 32);
        assert!(double.values_px().iter().all(|v| *v == 4.0));
    }

    #[test]
    fn crop_moves_principal_point_and_keeps_values() {
        let img = ramp(6, 4);
        let mut s = StereoSample::from_images("r", img.clone(), img);
        s.disp_left = Some(DisparityMap::from_dense(6, 4, (0..24).map(|v| v as f32).collect()).unwrap());
        s.calib = Some(StereoCalibration::new(100.0, 3.0, 2.0, 0.5, 0.0).unwrap());
        let c = crop_sample(&s, 2, 1, 3, 2).unwrap();
        assert_eq!((c.width(), c.height()), (3, 2));
        assert_eq!(c.disp_left.as_ref().unwrap().get(0, 0), Some(8.0));
        assert_eq!(c.left.get(0, 0, 0), s.left.get(0, 2, 1));
        assert_eq!(c.calib.unwrap().cx_px, 1.0);
        assert!(crop_sample(&s, 4, 0, 3, 2).is_err());
    }

    #[test]
    fn paper_preprocess_sizes() {
        let img = ramp(62, 19);
        let s = StereoSample::from_images("p", img.clone(), img);
        let r = paper_preprocess(&s, false).unwrap();
        assert_eq!((r.width(), r.height()), (1024, 320));
        let r = paper_preprocess(&s, true).unwrap();
        assert_eq!((r.width(), r.height()), (1024, 199));
    }

    #[test]
    fn photometric_jitter_stays_in_range_and_changes_image() {
        let mut img = ramp(5, 5);
        let orig = img.clone();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        photometric_jitter(&mut img, &PhotometricConfig::default(), &mut rng);
        assert!(img.data().iter().all(|v| (0.0..=1.0).contains(v)));
        assert_ne!(img, orig);
    }
}
