//! Writes synthetic pairs to disk in the KITTI 2015 layout, plus our own folders.

use super::{generate, SynthConfig};
use crate::{DataError, StereoSample};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::Mutex;
use stereodnn_core::{DisparityMap, StereoCalibration};
use stereodnn_io::{atomic, kitti_png};

/// File name of the manifest written at the dataset root.
pub const MANIFEST_FILE: &str = "synth.json";
/// Value of [`SynthManifest::format`].
pub const MANIFEST_FORMAT: &str = "stereodnn-synth";

/// Folders under `training/`, in the order the README lists them.
pub const FOLDERS: [&str; 9] = [
    "image_2",
    "image_3",
    "disp_occ_0",
    "disp_noc_0",
    "obj_map",
    "disp_occ_right",
    "lidar_left",
    "lidar_right",
    "calib_cam_to_cam",
];

/// Summary statistics over the written pairs.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SynthStats {
    /// Smallest left disparity over all pairs, px.
    pub min_disparity_px: f32,
    /// Largest disparity over both views of all pairs, px.
    pub max_disparity_px: f32,
    /// Mean fraction of left pixels with a LIDAR point.
    pub lidar_density_left: f32,
    /// Mean fraction of right pixels with a LIDAR point.
    pub lidar_density_right: f32,
    /// Mean fraction of left pixels visible in the right view.
    pub noc_fraction: f32,
    /// Mean fraction of left pixels on objects (obj_map > 0).
    pub object_fraction: f32,
}

/// `synth.json`: how a synthetic dataset was made (enough to make it again).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SynthManifest {
    /// Always [`MANIFEST_FORMAT`].
    pub format: String,
    /// Format version (1).
    pub version: u32,
    /// Generator seed.
    pub seed: u64,
    /// Number of pairs.
    pub count: usize,
    /// Generator settings.
    pub config: SynthConfig,
    /// Calibration of every pair.
    pub calibration: StereoCalibration,
    /// Statistics of the written pairs.
    pub stats: SynthStats,
}

/// Formats like C's `%e` (`7.215000e+02`), as in KITTI's calibration files.
fn c_exp(v: f64) -> String {
    let s = format!("{v:.6e}");
    match s.split_once('e') {
        Some((m, e)) => {
            let (sign, digits) = match e.strip_prefix('-') {
                Some(d) => ('-', d),
                None => ('+', e),
            };
            format!("{m}e{sign}{digits:0>2}")
        }
        None => s,
    }
}

fn row(values: &[f64]) -> String {
    values.iter().map(|v| c_exp(*v)).collect::<Vec<_>>().join(" ")
}

/// A calibration file in the layout of KITTI's `calib_cam_to_cam` (cameras 00–03; 02 is our
/// left camera, 03 the right one; positions as in KITTI: camera 2 six centimetres left of
/// camera 0, camera 3 `baseline_m` right of camera 2).
pub fn kitti_cam_to_cam_text(width: usize, height: usize, c: &StereoCalibration) -> String {
    let (f, cx, cy, b) = (c.focal_px, c.cx_px, c.cy_px, c.baseline_m);
    let positions = [0.0, b, -0.06, b - 0.06];
    let mut out = String::from("calib_time: 01-Jan-2026 00:00:00\ncorner_dist: 9.950000e-02\n");
    for (i, x) in positions.iter().enumerate() {
        out += &format!("S_0{i}: {}\n", row(&[width as f64, height as f64]));
        out += &format!("K_0{i}: {}\n", row(&[f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0]));
        out += &format!("D_0{i}: {}\n", row(&[0.0; 5]));
        out += &format!("R_0{i}: {}\n", row(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]));
        out += &format!("T_0{i}: {}\n", row(&[-x, 0.0, 0.0]));
        out += &format!("S_rect_0{i}: {}\n", row(&[width as f64, height as f64]));
        out += &format!("R_rect_0{i}: {}\n", row(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]));
        out += &format!("P_rect_0{i}: {}\n", row(&[f, 0.0, cx, -f * x, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0]));
    }
    out
}

fn write_grey8(path: &Path, width: usize, height: usize, values: &[u8]) -> Result<(), DataError> {
    let mut bytes = Vec::new();
    let enc = image::codecs::png::PngEncoder::new(&mut bytes);
    image::ImageEncoder::write_image(enc, values, width as u32, height as u32, image::ExtendedColorType::L8)
        .map_err(|e| DataError::format(path, e.to_string()))?;
    Ok(atomic::write_atomic(path, &bytes)?)
}

fn ensure_dir(path: &Path) -> Result<(), DataError> {
    std::fs::create_dir_all(path).map_err(|e| DataError::file(path, e))
}

fn density(m: &Option<DisparityMap>) -> f32 {
    m.as_ref().map_or(0.0, |m| m.valid_count() as f32 / (m.width() * m.height()) as f32)
}

/// Writes one sample into the `training/` folder of a dataset (the folders must exist).
pub fn write_sample(training: &Path, s: &StereoSample, index: usize) -> Result<(), DataError> {
    let name = format!("{index:06}_10.png");
    let (w, h) = (s.width(), s.height());
    stereodnn_io::write_rgb_png(&training.join("image_2").join(&name), w, h, &s.left.to_interleaved_u8())?;
    stereodnn_io::write_rgb_png(&training.join("image_3").join(&name), w, h, &s.right.to_interleaved_u8())?;
    let maps = [
        ("disp_occ_0", s.disp_left.clone()),
        ("disp_noc_0", s.disp_left_noc()),
        ("disp_occ_right", s.disp_right.clone()),
        ("lidar_left", s.lidar_left.clone()),
        ("lidar_right", s.lidar_right.clone()),
    ];
    for (folder, map) in maps {
        if let Some(m) = map {
            kitti_png::write_kitti_disparity(&training.join(folder).join(&name), &m)?;
        }
    }
    if let Some(obj) = &s.obj_map {
        write_grey8(&training.join("obj_map").join(&name), w, h, obj)?;
    }
    if let Some(c) = &s.calib {
        let path = training.join("calib_cam_to_cam").join(format!("{index:06}.txt"));
        atomic::write_atomic(&path, kitti_cam_to_cam_text(w, h, c).as_bytes())?;
    }
    Ok(())
}

/// The README written at the root of every synthetic dataset.
pub fn readme_text(m: &SynthManifest) -> String {
    let c = &m.config;
    format!(
        "# Synthetic stereo dataset (stereodnn synth)\n\n\
{count} pairs of {w}×{h} px made by `stereodnn synth --seed {seed} --count {count} --width {w} --height {h} \
--max-disp {md}`; the generator settings are in `synth.json` (same seed and settings give the same files).\n\n\
The layout is KITTI 2015's (`training/`), so KITTI readers work unchanged, plus three folders of our own.\n\
All disparity PNGs are KITTI-style 16-bit grey: `d = I / 256` px, `I = 0` means no value.\n\
Convention: `left(x, y) ≈ right(x − d_left(x, y), y)` and `right(x, y) ≈ left(x + d_right(x, y), y)`.\n\n\
| folder | content |\n|---|---|\n\
| `training/image_2/NNNNNN_10.png` | left image, 8-bit RGB |\n\
| `training/image_3/NNNNNN_10.png` | right image, 8-bit RGB |\n\
| `training/disp_occ_0/NNNNNN_10.png` | left disparity, dense (every pixel, occluded ones included) |\n\
| `training/disp_noc_0/NNNNNN_10.png` | left disparity where the surface point is visible in the right view (non-occluded) |\n\
| `training/obj_map/NNNNNN_10.png` | 8-bit object map of the left view: 0 = background (ground, backdrop, background plane), 1–255 = objects |\n\
| `training/disp_occ_right/NNNNNN_10.png` | **ours**: right-view disparity, dense (KITTI's `disp_occ_1` is the next frame in time, not the right view) |\n\
| `training/lidar_left/NNNNNN_10.png` | **ours**: simulated LIDAR as sparse left disparity |\n\
| `training/lidar_right/NNNNNN_10.png` | **ours**: simulated LIDAR as sparse right disparity |\n\
| `training/calib_cam_to_cam/NNNNNN.txt` | calibration in KITTI's `calib_cam_to_cam` format (cameras 02 = left, 03 = right; rectified, `P_rect_02`, `P_rect_03`) |\n\
| `synth.json` | generator settings, seed, calibration (`focal_px`, `cx_px`, `cy_px`, `baseline_m`) and statistics |\n\n\
Rig: f = {f:.3} px, cx = {cx:.2} px, cy = {cy:.2} px, baseline = {b} m; depth = f · B / d.\n\n\
Scenes: a slanted background plane or a road-like ground with a far backdrop, and {omin}–{omax} objects \
(slanted planar shapes, boxes, thin poles, fences, drums) at random depths, with procedural and photographic \
textures, random lighting, a small gain/bias mismatch between the cameras (±{gj} gain, ±{bj} bias) and \
Gaussian noise σ ≤ {ns}. Both views are ray-cast with {ss}×{ss} samples per pixel; disparities are f·B/z of the \
surface through each pixel centre.\n\n\
LIDAR: {beams} beams from {et}° to {eb}° elevation, sensor at each camera's centre, range noise σ = {rs} m, \
{dr}% dropout, nearest point per pixel. Measured density: {dl:.2}% (left), {drr:.2}% (right).\n\n\
Statistics: disparity {dmin:.2}–{dmax:.2} px; {noc:.1}% of left pixels non-occluded; {obj:.1}% on objects.\n",
        count = m.count,
        w = c.width,
        h = c.height,
        seed = m.seed,
        md = c.max_disp,
        f = m.calibration.focal_px,
        cx = m.calibration.cx_px,
        cy = m.calibration.cy_px,
        b = m.calibration.baseline_m,
        omin = c.min_objects,
        omax = c.max_objects,
        gj = c.gain_jitter,
        bj = c.bias_jitter,
        ns = c.noise_sigma_max,
        ss = c.supersample,
        beams = c.lidar.beams,
        et = c.lidar.elevation_top_deg,
        eb = c.lidar.elevation_bottom_deg,
        rs = c.lidar.range_sigma_m,
        dr = c.lidar.dropout * 100.0,
        dl = m.stats.lidar_density_left * 100.0,
        drr = m.stats.lidar_density_right * 100.0,
        dmin = m.stats.min_disparity_px,
        dmax = m.stats.max_disparity_px,
        noc = m.stats.noc_fraction * 100.0,
        obj = m.stats.object_fraction * 100.0,
    )
}

/// Renders `count` pairs in parallel (rayon) and writes them under `out`; `progress` is called
/// once per finished pair. `synth.json` and `README.md` are written last, so a folder with a
/// manifest is complete.
pub fn write_dataset(
    out: &Path,
    config: &SynthConfig,
    seed: u64,
    count: usize,
    progress: &(dyn Fn() + Sync),
) -> Result<SynthManifest, DataError> {
    config.validate()?;
    let training = out.join("training");
    for f in FOLDERS {
        ensure_dir(&training.join(f))?;
    }
    let acc = Mutex::new((f32::INFINITY, 0.0f32, 0.0f64, 0.0f64, 0.0f64, 0.0f64));
    (0..count).into_par_iter().try_for_each(|i| -> Result<(), DataError> {
        let s = generate(config, seed, i as u64)?;
        write_sample(&training, &s, i)?;
        let n = (s.width() * s.height()) as f64;
        let dl = s.disp_left.as_ref();
        let min = dl.map_or(f32::INFINITY, |d| {
            d.values_px()
                .iter()
                .zip(d.valid())
                .filter(|(_, v)| **v)
                .map(|(x, _)| *x)
                .fold(f32::INFINITY, f32::min)
        });
        let max =
            [dl, s.disp_right.as_ref()].iter().flatten().filter_map(|d| d.max_valid()).fold(0.0, f32::max);
        let noc = s.noc_mask.as_ref().map_or(0.0, |m| m.iter().filter(|v| **v).count() as f64 / n);
        let obj = s.obj_map.as_ref().map_or(0.0, |m| m.iter().filter(|v| **v > 0).count() as f64 / n);
        {
            let mut a = acc.lock().unwrap_or_else(|e| e.into_inner());
            a.0 = a.0.min(min);
            a.1 = a.1.max(max);
            a.2 += f64::from(density(&s.lidar_left));
            a.3 += f64::from(density(&s.lidar_right));
            a.4 += noc;
            a.5 += obj;
        }
        progress();
        Ok(())
    })?;
    let a = acc.into_inner().unwrap_or_else(|e| e.into_inner());
    let k = count.max(1) as f64;
    let stats = SynthStats {
        min_disparity_px: if a.0.is_finite() { a.0 } else { 0.0 },
        max_disparity_px: a.1,
        lidar_density_left: (a.2 / k) as f32,
        lidar_density_right: (a.3 / k) as f32,
        noc_fraction: (a.4 / k) as f32,
        object_fraction: (a.5 / k) as f32,
    };
    let manifest = SynthManifest {
        format: MANIFEST_FORMAT.to_string(),
        version: 1,
        seed,
        count,
        config: config.clone(),
        calibration: config.calibration(),
        stats,
    };
    let json = serde_json::to_string_pretty(&manifest)
        .map_err(|e| DataError::format(&out.join(MANIFEST_FILE), e.to_string()))?;
    atomic::write_atomic(&out.join("README.md"), readme_text(&manifest).as_bytes())?;
    atomic::write_atomic(&out.join(MANIFEST_FILE), json.as_bytes())?;
    Ok(manifest)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn c_style_exponents() {
        assert_eq!(c_exp(721.5377), "7.215377e+02");
        assert_eq!(c_exp(-0.0622), "-6.220000e-02");
        assert_eq!(c_exp(0.0), "0.000000e+00");
    }

    #[test]
    fn cam_to_cam_baseline_is_recoverable() {
        let c = StereoCalibration::new(300.0, 255.5, 117.0, 0.54, 0.0).unwrap();
        let text = kitti_cam_to_cam_text(512, 256, &c);
        let get = |key: &str| -> Vec<f64> {
            let line = text.lines().find(|l| l.starts_with(&format!("{key}:"))).unwrap();
            line.split_whitespace().skip(1).map(|v| v.parse().unwrap()).collect()
        };
        let (p2, p3) = (get("P_rect_02"), get("P_rect_03"));
        assert_eq!(p2.len(), 12);
        let b = (p2[3] - p3[3]) / p2[0];
        assert!((b - 0.54).abs() < 1e-6, "{b}");
        assert_eq!(get("S_rect_02"), vec![512.0, 256.0]);
    }
}
