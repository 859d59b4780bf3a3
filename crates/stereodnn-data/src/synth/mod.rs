//! Synthetic stereo pairs with dense truth of both views, occlusion masks, object maps and
//! simulated LIDAR, in the spirit of FlyingThings3D.
//!
//! A scene is a background (a slanted plane filling the view, or a road-like ground with a far
//! backdrop) and many objects at random depths: slanted planar shapes (rectangles, discs,
//! triangles, stars), boxes, thin poles, fences and drums, textured with band-limited
//! procedural noise, stripes, checkers, blobs and crops of real photographs. Both views are
//! ray-cast (`supersample²` rays per pixel, box filter); the nearest surface wins, so the right
//! view has correct occlusion. The left disparity is `f·B/z` of the surface through each pixel
//! centre, the right one likewise; `noc` marks left pixels whose surface point is visible from
//! the right camera; the LIDAR follows the 64-beam pattern of a Velodyne HDL-64E seen from each
//! camera centre.
//!
//! Switches beside the default scenes (issue 37), each off by default so that the default
//! stream of pairs stays the same to the bit: scene kinds ([`SceneKinds`]: indoor rooms,
//! KITTI-like streets, close-ups), shading ([`Shading`]: cast soft shadows, specular highlights
//! that differ between the views), a spread of texture scales
//! ([`SynthConfig::texture_scale_octaves`]) and a camera model after rendering
//! ([`SensorConfig`]).
//!
//! Everything is a pure function of `(config, seed, index)`: pair `i` draws from a generator
//! seeded by `(seed, i)`, so pairs can be made in any order and in parallel.

mod dots;
mod geometry;
mod kinds;
mod render;
mod scene;
mod sensor;
mod shading;
mod texture;

pub use kinds::SceneKinds;
pub use shading::Shading;

use crate::batch::derive_seed;
use crate::{DataError, StereoDataset, StereoSample};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use stereodnn_core::{DisparityMap, ImageRgb, StereoCalibration};

/// The simulated LIDAR.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LidarConfig {
    /// Number of beams, spread evenly between the two elevations.
    pub beams: usize,
    /// Elevation of the top beam, degrees (up positive).
    pub elevation_top_deg: f32,
    /// Elevation of the bottom beam, degrees.
    pub elevation_bottom_deg: f32,
    /// Wanted fraction of pixels with a point (before collisions); sets the azimuth step.
    pub density: f32,
    /// Standard deviation of the range noise, m.
    pub range_sigma_m: f32,
    /// Probability that a return is lost.
    pub dropout: f32,
}

impl Default for LidarConfig {
    /// 64 beams from +2° to −24.8° (HDL-64E, as in KITTI), 6 % density, σ = 2 cm, 10 % dropout.
    fn default() -> Self {
        Self {
            beams: 64,
            elevation_top_deg: 2.0,
            elevation_bottom_deg: -24.8,
            density: 0.06,
            range_sigma_m: 0.02,
            dropout: 0.1,
        }
    }
}

impl LidarConfig {
    /// Beam elevations in radians, top first.
    pub fn elevations_rad(&self) -> impl Iterator<Item = f32> + '_ {
        let n = self.beams.max(1);
        (0..n).map(move |k| {
            let t = if n == 1 { 0.0 } else { k as f32 / (n - 1) as f32 };
            (self.elevation_top_deg + t * (self.elevation_bottom_deg - self.elevation_top_deg)).to_radians()
        })
    }
}

/// Settings of the synthetic generator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SynthConfig {
    /// Image width, px.
    pub width: usize,
    /// Image height, px.
    pub height: usize,
    /// Disparities stay below this, px (both views).
    pub max_disp: f32,
    /// Rays per pixel along each axis (2 → 4 rays per pixel).
    pub supersample: usize,
    /// Fewest objects in a scene.
    pub min_objects: usize,
    /// Most objects in a scene.
    pub max_objects: usize,
    /// Probability of a road-like scene (ground and backdrop) instead of a slanted background.
    pub road_probability: f32,
    /// Probability of a near, indoor-like scene instead (drawn first): a slanted background at 12–45 %
    /// of `max_disp` and objects in front of it up to 90 %, as in close-range scenes such as
    /// Middlebury's. 0 keeps the scene stream of earlier versions byte for byte.
    #[serde(default)]
    pub near_probability: f32,
    /// Probability that an object is a blade instead (drawn per object): a long, thin leaf or
    /// strip, 4–18 px wide and 15–60 % of the width long, at any angle in the image and slanted
    /// in depth, with the random materials of the other objects (Middlebury Aloe's leaves,
    /// branches, cables: structures our other objects rarely give). 0 keeps the scene stream of
    /// earlier versions byte for byte.
    #[serde(default)]
    pub blade_probability: f32,
    /// Probability that a surface gets a photograph instead of a procedural texture.
    pub photo_probability: f32,
    /// Focal length as a fraction of the width (KITTI: 721.5 / 1242 = 0.581).
    pub focal_ratio: f32,
    /// Principal point row as a fraction of the height (KITTI: about 0.46).
    pub principal_row_ratio: f32,
    /// Stereo baseline, m (KITTI: 0.54).
    pub baseline_m: f32,
    /// Each camera's gain is `1 ± gain_jitter` (a small mismatch between the views).
    pub gain_jitter: f32,
    /// Each camera's bias is `± bias_jitter` (in `[0, 1]` units).
    pub bias_jitter: f32,
    /// Sensor noise: σ uniform in `[0, noise_sigma_max]` per pair (in `[0, 1]` units).
    pub noise_sigma_max: f32,
    /// The simulated LIDAR.
    pub lidar: LidarConfig,
    // Scene kinds, shading and texture scales (tracker issue 37): their defaults keep the
    // earlier stream of pairs and the earlier manifests byte for byte.
    /// Indoor rooms, streets and close-ups beside the scenes above, drawn per pair.
    #[serde(default, skip_serializing_if = "SceneKinds::is_default")]
    pub kinds: SceneKinds,
    /// Cast shadows and specular highlights.
    #[serde(default, skip_serializing_if = "Shading::is_default")]
    pub shading: Shading,
    /// Spread of texture scales, octaves: each surface's procedural or photographic texture is
    /// made `2^u` times finer, `u` uniform in `[−o, o]` per surface, so that one object size
    /// meets textures from nearly plain to finer than a pixel (where they fade to their mean).
    /// Metric patterns (lane markings, façades) keep their sizes. 0 (the default) is off; at
    /// most [`MAX_TEXTURE_SCALE_OCTAVES`].
    #[serde(default, skip_serializing_if = "is_zero")]
    pub texture_scale_octaves: f32,
    /// Camera and sensor effects after rendering (all off by default: pairs as earlier versions).
    #[serde(default, skip_serializing_if = "SensorConfig::is_default")]
    pub sensor: SensorConfig,
}

impl Default for SynthConfig {
    /// 512×256, disparities below 96 px, 2×2 supersampling, 12–40 objects, KITTI-like rig.
    fn default() -> Self {
        Self {
            width: 512,
            height: 256,
            max_disp: 96.0,
            supersample: 2,
            min_objects: 12,
            max_objects: 40,
            road_probability: 0.5,
            near_probability: 0.0,
            blade_probability: 0.0,
            photo_probability: 0.3,
            focal_ratio: 721.5 / 1242.0,
            principal_row_ratio: 0.46,
            baseline_m: 0.54,
            gain_jitter: 0.05,
            bias_jitter: 0.02,
            noise_sigma_max: 0.01,
            lidar: LidarConfig::default(),
            kinds: SceneKinds::default(),
            shading: Shading::default(),
            texture_scale_octaves: 0.0,
            sensor: SensorConfig::default(),
        }
    }
}

impl SynthConfig {
    /// The same generator without camera mismatch or noise (photometrically ideal pairs).
    pub fn clean(mut self) -> Self {
        self.gain_jitter = 0.0;
        self.bias_jitter = 0.0;
        self.noise_sigma_max = 0.0;
        self
    }

    /// Checks that the settings describe a scene that can be rendered.
    pub fn validate(&self) -> Result<(), DataError> {
        if self.width < 8 || self.height < 8 {
            return Err(DataError::config(
                "synth size",
                format!("{}×{} is below 8×8", self.width, self.height),
            ));
        }
        if self.width * self.height > 1 << 26 {
            return Err(DataError::config(
                "synth size",
                format!("{}×{} is too large", self.width, self.height),
            ));
        }
        if !(self.max_disp.is_finite() && self.max_disp >= 4.0) {
            return Err(DataError::config(
                "max disparity",
                format!("{} px must be at least 4", self.max_disp),
            ));
        }
        if self.supersample == 0 || self.supersample > 8 {
            return Err(DataError::config("supersample", format!("{} must be in 1..=8", self.supersample)));
        }
        if self.min_objects > self.max_objects || self.max_objects > 250 {
            return Err(DataError::config(
                "object count",
                format!("{}..={} must be ordered and at most 250", self.min_objects, self.max_objects),
            ));
        }
        let fractions = [
            ("road probability", self.road_probability),
            ("near probability", self.near_probability),
            ("blade probability", self.blade_probability),
            ("photo probability", self.photo_probability),
            ("LIDAR dropout", self.lidar.dropout),
        ];
        for (name, v) in fractions {
            if !(0.0..=1.0).contains(&v) {
                return Err(DataError::Config {
                    setting: "synth",
                    message: format!("{name} {v} is not in [0, 1]"),
                });
            }
        }
        let positive = [
            ("focal ratio", self.focal_ratio),
            ("baseline", self.baseline_m),
            ("principal row ratio", self.principal_row_ratio),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(DataError::Config {
                    setting: "synth",
                    message: format!("{name} {v} must be > 0"),
                });
            }
        }
        let non_negative = [
            ("gain jitter", self.gain_jitter),
            ("bias jitter", self.bias_jitter),
            ("noise", self.noise_sigma_max),
            ("LIDAR range sigma", self.lidar.range_sigma_m),
        ];
        for (name, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return Err(DataError::Config {
                    setting: "synth",
                    message: format!("{name} {v} must be ≥ 0"),
                });
            }
        }
        self.kinds.validate()?;
        if !(0.0..=MAX_TEXTURE_SCALE_OCTAVES).contains(&self.texture_scale_octaves) {
            return Err(DataError::config(
                "texture scales",
                format!("{} octaves is not in [0, {MAX_TEXTURE_SCALE_OCTAVES}]", self.texture_scale_octaves),
            ));
        }
        if !(self.lidar.density > 0.0 && self.lidar.density < 1.0) || self.lidar.beams == 0 {
            return Err(DataError::config(
                "LIDAR",
                format!("density {} must be in (0, 1) with at least one beam", self.lidar.density),
            ));
        }
        self.sensor.validate(self.width, self.height)
    }

    /// The rig's calibration (the right camera is `baseline_m` to the right, `doffs = 0`).
    pub fn calibration(&self) -> StereoCalibration {
        let cam = scene::Camera::from_config(self);
        // The shortest decimal that round-trips the f32 (0.54, not 0.5400000214576721).
        let wide = |v: f32| v.to_string().parse::<f64>().unwrap_or(f64::from(v));
        StereoCalibration {
            focal_px: wide(cam.focal_px),
            cx_px: wide(cam.cx_px),
            cy_px: wide(cam.cy_px),
            baseline_m: wide(cam.baseline_m),
            doffs_px: 0.0,
        }
    }
}

const TAG_PAIR: u64 = 0x5359_4E54; // "SYNT"
/// Seeds the draws of the shading switches (glossiness, light size), apart from the scene's.
const TAG_LOOK: u64 = 0x4C4F_4F4B; // "LOOK"
/// Seeds the draws of the texture scales, apart from the scene's and the shading's.
const TAG_TEXTURE_SCALE: u64 = 0x5458_5343; // "TXSC"

/// Largest [`SynthConfig::texture_scale_octaves`]: ±6 octaves already span plain surfaces to
/// sub-pixel grain on any object the scenes hold.
pub const MAX_TEXTURE_SCALE_OCTAVES: f32 = 6.0;

fn is_zero(v: &f32) -> bool {
    *v == 0.0
}

/// The generator seed of pair `index` of a dataset made with `seed`.
pub fn pair_seed(seed: u64, index: u64) -> u64 {
    derive_seed(seed, &[TAG_PAIR, index])
}

/// Per-camera response: `gain_c · radiance + bias`, then noise, clamp and 8-bit quantization
/// (so that a pair in memory equals the same pair read back from PNG).
fn camera_image(
    radiance: &[f32],
    w: usize,
    h: usize,
    gain: [f32; 3],
    bias: f32,
    sigma: f32,
    rng: &mut ChaCha8Rng,
) -> Result<ImageRgb, DataError> {
    let n = w * h;
    let mut data = vec![0.0f32; 3 * n];
    for c in 0..3 {
        for i in 0..n {
            let mut v = radiance[c * n + i] * gain[c] + bias;
            if sigma > 0.0 {
                let u1: f32 = rng.gen_range(f32::EPSILON..1.0);
                let u2: f32 = rng.gen_range(0.0..1.0);
                v += sigma * (-2.0 * u1.ln()).sqrt() * (2.0 * std::f32::consts::PI * u2).cos();
            }
            data[c * n + i] = (v.clamp(0.0, 1.0) * 255.0).round() / 255.0;
        }
    }
    ImageRgb::from_planar(w, h, data).map_err(|e| DataError::core("synthetic image", e))
}

fn camera_response(rng: &mut ChaCha8Rng, cfg: &SynthConfig) -> ([f32; 3], f32) {
    let gj = cfg.gain_jitter;
    let g = if gj > 0.0 { 1.0 + rng.gen_range(-gj..gj) } else { 1.0 };
    let c = |rng: &mut ChaCha8Rng| if gj > 0.0 { 1.0 + rng.gen_range(-gj..gj) / 3.0 } else { 1.0 };
    let gain = [g * c(rng), g * c(rng), g * c(rng)];
    let bias = if cfg.bias_jitter > 0.0 { rng.gen_range(-cfg.bias_jitter..cfg.bias_jitter) } else { 0.0 };
    (gain, bias)
}

/// The scene of pair `index` with the texture scales and shading of `cfg`, and the light that
/// renders it. `rng` is the pair's generator (left where the scene's draws end: the camera
/// responses follow); every switch draws from a generator of its own, so that turning one on
/// leaves the geometry and the other switches' draws as they were.
fn dressed_scene(
    cfg: &SynthConfig,
    cam: &scene::Camera,
    seed: u64,
    index: u64,
    rng: &mut ChaCha8Rng,
) -> (scene::Scene, shading::LightModel) {
    let mut sc = scene::build_scene(cfg, cam, rng);
    if cfg.texture_scale_octaves > 0.0 {
        let mut scale_rng = ChaCha8Rng::seed_from_u64(pair_seed(seed, index) ^ TAG_TEXTURE_SCALE);
        let o = cfg.texture_scale_octaves;
        for object in &mut sc.objects {
            let octaves: f32 = scale_rng.gen_range(-o..=o);
            object.material = object.material.with_texture_scale(octaves.exp2());
        }
    }
    let mut look_rng = ChaCha8Rng::seed_from_u64(pair_seed(seed, index) ^ TAG_LOOK);
    shading::dress(&mut sc, &cfg.shading, &mut look_rng);
    let light = shading::LightModel::new(&sc, cfg.shading);
    (sc, light)
}

/// Renders pair `index` of the dataset made with `seed`.
///
/// The sample has both images, dense disparity of both views (every pixel valid), the noc mask,
/// the object map (0 = background, 1.. = objects, capped at 255), LIDAR of both views and the
/// calibration. Its name is the KITTI-style `NNNNNN_10`.
pub fn generate(cfg: &SynthConfig, seed: u64, index: u64) -> Result<StereoSample, DataError> {
    cfg.validate()?;
    let cam = scene::Camera::from_config(cfg);
    let mut rng = ChaCha8Rng::seed_from_u64(pair_seed(seed, index));
    let (sc, light) = dressed_scene(cfg, &cam, seed, index, &mut rng);
    let left_view = render::View::new(&sc, &cam, 0.0);
    let right_view = render::View::new(&sc, &cam, cam.baseline_m);
    let left = render::render_view(&sc, &cam, &left_view, cfg.supersample, &light);
    let right = render::render_view(&sc, &cam, &right_view, cfg.supersample, &light);
    let noc = render::visible_in_other(&sc, &cam, &left.depth_m, 0.0, &right_view);
    let (w, h) = (cfg.width, cfg.height);
    let fb = cam.fb();
    let to_disp = |depth: &[f32]| {
        let values: Vec<f32> = depth.iter().map(|z| if z.is_finite() { fb / z } else { f32::NAN }).collect();
        DisparityMap::from_dense(w, h, values).map_err(|e| DataError::core("synthetic disparity", e))
    };
    let disp_left = to_disp(&left.depth_m)?;
    let disp_right = to_disp(&right.depth_m)?;
    let obj_map: Vec<u8> =
        left.object.iter().map(|o| if *o == u16::MAX { 0 } else { sc.objects[*o as usize].label }).collect();
    let mut lidar_rng = ChaCha8Rng::seed_from_u64(pair_seed(seed, index) ^ 0x4C49_4441_5221);
    let (ll, lv) = render::lidar_scan(&sc, &cam, &left_view, &cfg.lidar, &mut lidar_rng);
    let (rl, rv) = render::lidar_scan(&sc, &cam, &right_view, &cfg.lidar, &mut lidar_rng);
    let lidar_left = DisparityMap::new(w, h, ll, lv).map_err(|e| DataError::core("synthetic LIDAR", e))?;
    let lidar_right = DisparityMap::new(w, h, rl, rv).map_err(|e| DataError::core("synthetic LIDAR", e))?;
    let (gain_l, bias_l) = camera_response(&mut rng, cfg);
    let (gain_r, bias_r) = camera_response(&mut rng, cfg);
    let sigma = if cfg.noise_sigma_max > 0.0 { rng.gen_range(0.0..cfg.noise_sigma_max) } else { 0.0 };
    let (left_img, right_img) = if cfg.sensor.is_off() {
        let mut noise_rng = ChaCha8Rng::seed_from_u64(pair_seed(seed, index) ^ 0x004E_4F49_5345);
        let left_img = camera_image(&left.radiance, w, h, gain_l, bias_l, sigma, &mut noise_rng)?;
        let right_img = camera_image(&right.radiance, w, h, gain_r, bias_r, sigma, &mut noise_rng)?;
        (left_img, right_img)
    } else {
        let response = |gain, bias| sensor::Response { gain, bias, noise_sigma: sigma };
        let radiance = [left.radiance.as_slice(), right.radiance.as_slice()];
        let responses = [response(gain_l, bias_l), response(gain_r, bias_r)];
        let [l, r] = sensor::camera_pair(&cfg.sensor, pair_seed(seed, index), radiance, w, h, responses)?;
        (l, r)
    };
    Ok(StereoSample {
        name: format!("{index:06}_10"),
        left: left_img,
        right: right_img,
        disp_left: Some(disp_left),
        disp_right: Some(disp_right),
        lidar_left: Some(lidar_left),
        lidar_right: Some(lidar_right),
        noc_mask: Some(noc),
        obj_map: Some(obj_map),
        calib: Some(cfg.calibration()),
    })
}

/// Synthetic pairs rendered on demand: sample `i` is [`generate`]`(config, seed, i)`.
#[derive(Debug, Clone)]
pub struct SynthDataset {
    name: String,
    config: SynthConfig,
    seed: u64,
    count: usize,
}

impl SynthDataset {
    /// `count` pairs of the generator seeded with `seed`.
    pub fn new(config: SynthConfig, seed: u64, count: usize) -> Result<Self, DataError> {
        config.validate()?;
        Ok(Self { name: format!("synth(seed={seed})"), config, seed, count })
    }

    /// The generator's settings.
    pub fn config(&self) -> &SynthConfig {
        &self.config
    }
}

impl StereoDataset for SynthDataset {
    fn name(&self) -> &str {
        &self.name
    }
    fn len(&self) -> usize {
        self.count
    }
    fn get(&self, i: usize) -> Result<StereoSample, DataError> {
        if i >= self.count {
            return Err(crate::sample::out_of_range(&self.name, i, self.count));
        }
        generate(&self.config, self.seed, i as u64)
    }
}

pub mod writer;
pub use dots::{
    render_random_dots, write_random_dots, RandomDotsConfig, RandomDotsManifest, RANDOM_DOTS_FORMAT,
    RANDOM_DOTS_MANIFEST_FILE,
};
pub use sensor::{SensorConfig, CAMERA_MISMATCH, DISPLAY_GAMMA};
pub use writer::{write_dataset, SynthManifest};

#[cfg(test)]
mod tests;
