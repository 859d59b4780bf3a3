//! Camera and sensor effects applied after rendering, so that synthetic pairs look like what
//! real cameras deliver (OAK-D grey indoor pairs, KITTI street frames, Middlebury).
//!
//! The renderer's radiance is taken as display-encoded with a gamma of [`DISPLAY_GAMMA`]; the
//! sensor path decodes it to linear light and applies, in physical order:
//! 1. optics on linear radiance: the right camera's vertical misrectification (bilinear),
//!    defocus (Gaussian), motion blur (a linear kernel shared by both views, as if the rig
//!    moved) and vignetting (the cos⁴ law);
//! 2. the sensor: a grey (mono) sensor sums the channels with Rec. 601 weights; white-balance
//!    gains; shot noise (Poisson in photo-electrons) plus read noise (Gaussian);
//! 3. the tone curve: re-encoding with a per-camera exponent around the display gamma;
//! 4. the generator's own camera response (gain, bias and, without shot noise, its Gaussian
//!    noise; in display units as before), then 8-bit quantization;
//! 5. JPEG re-encoding (8-bit in, 8-bit out).
//!
//! Every effect has its own switch (0 = off) and draws its per-pair values from its own random
//! stream derived from the pair seed, so switching one on never changes another's draws. With
//! every switch off ([`SensorConfig::default`]) the generator never enters this path and the
//! pairs are byte for byte those of earlier versions.

use crate::batch::derive_seed;
use crate::DataError;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use stereodnn_core::ImageRgb;

/// Exponent of the display encoding the renderer's radiance is taken to carry (sRGB-like): the
/// textures and photographs are display values, the optics and the sensor work on light.
pub const DISPLAY_GAMMA: f32 = 2.2;
/// Relative spread of the two cameras' vignetting and defocus around the pair's draw: two
/// units of one camera model with one lens design differ by a few per cent.
pub const CAMERA_MISMATCH: f32 = 0.1;
/// ITU-R BT.601 luma weights (R, G, B), as `ImageRgb::luma`.
const LUMA_601: [f32; 3] = [0.299, 0.587, 0.114];
/// Below this mean count, photo-electrons are drawn exactly (Knuth's method); above, from the
/// normal approximation, whose skew error is below 1 / √30 ≈ 0.18 σ there.
const POISSON_EXACT_BELOW_E: f32 = 30.0;
/// Largest JPEG side (the format stores sizes in 16 bits).
const JPEG_MAX_SIDE_PX: usize = 65_535;

/// Camera and sensor effects of the synthetic generator (see the module documentation for the
/// order). Each effect is off at 0 (its switch); the other fields are its parameters, used only
/// while the switch is on, and default to the values of [`SensorConfig::realistic`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SensorConfig {
    /// Probability that a pair is grey, in `[0, 1]`: both views from a mono sensor (the channels
    /// summed with Rec. 601 weights on linear light; three equal channels), as the OAK-D's.
    pub grey_probability: f32,
    /// Per-camera tone-curve exponent, log-uniform in `[1 / (1 + j), 1 + j]` times the display
    /// gamma (dimensionless, `[0, 1]`; 0 = off): an exponent 1.25 turns mid-grey 0.5 into
    /// 0.5^1.25 = 0.42.
    pub gamma_jitter: f32,
    /// White balance: the pair's red and blue gains are `1 ± j` (uniform; a colour cast both
    /// views share), dimensionless, `[0, 0.5]`; 0 = off (switch of the white balance).
    pub white_balance_jitter: f32,
    /// White balance: each camera's three gains differ from the pair's by `1 ± m` (uniform;
    /// two auto white balances never agree exactly), dimensionless, `[0, 0.5]`; only with
    /// `white_balance_jitter > 0`.
    pub white_balance_mismatch: f32,
    /// Vignetting: the largest fraction of light lost at the image corners, `[0, 0.95]`; per
    /// pair uniform in `[0, max]`, per camera ± [`CAMERA_MISMATCH`] of that; the fall-off is the
    /// cos⁴ law `(1 + k r²)⁻²` in the distance `r` from the centre (1 at the corners); 0 = off.
    pub vignetting_max: f32,
    /// Shot noise: photo-electrons at full scale (white), per pair log-uniform in `[lo, hi]`
    /// (the camera's gain: the fewer, the noisier; variance of a linear signal `s` in `[0, 1]`
    /// is `s / full_well_e`), e⁻, `1 ≤ lo ≤ hi ≤ 10⁶`; `[0, 0]` = off. When on, it replaces the
    /// generator's Gaussian noise (`noise_sigma_max`).
    pub full_well_e: [f32; 2],
    /// Read noise: standard deviation in electrons, added to the shot noise, e⁻, `[0, 1000]`;
    /// only with `full_well_e` on.
    pub read_noise_e: f32,
    /// Defocus: the largest Gaussian blur σ, px, `[0, 8]`; per pair uniform in `[0, max]`, per
    /// camera ± [`CAMERA_MISMATCH`] of that; 0 = off.
    pub defocus_sigma_max_px: f32,
    /// Motion blur: the longest linear blur, px, `[0, 32]`; per pair uniform in `[0, max]` at a
    /// uniform angle, the same kernel for both views (the rig moved); 0 = off.
    pub motion_blur_max_px: f32,
    /// Probability that a pair is re-encoded as JPEG, `[0, 1]`; 0 = off.
    pub jpeg_probability: f32,
    /// JPEG quality, per pair uniform in `[lo, hi]` (both views alike: one encoder), `1 ≤ lo ≤
    /// hi ≤ 100`; only with `jpeg_probability > 0`.
    pub jpeg_quality: [u8; 2],
    /// Vertical misrectification: the right view is shifted down by a sub-pixel amount uniform
    /// in `[−max, max]` px (bilinear), `[0, 4]`; the truth is unchanged (disparity stays
    /// horizontal); 0 = off.
    pub vertical_misalign_max_px: f32,
}

impl Default for SensorConfig {
    /// Every effect off ([`SensorConfig::off`]); the parameters behind the switches are those of
    /// [`SensorConfig::realistic`], so that switching one effect on gets sensible settings.
    fn default() -> Self {
        let on = Self::realistic();
        Self {
            grey_probability: 0.0,
            gamma_jitter: 0.0,
            white_balance_jitter: 0.0,
            vignetting_max: 0.0,
            full_well_e: [0.0, 0.0],
            defocus_sigma_max_px: 0.0,
            motion_blur_max_px: 0.0,
            jpeg_probability: 0.0,
            vertical_misalign_max_px: 0.0,
            ..on
        }
    }
}

impl SensorConfig {
    /// Every effect off: the generator's pairs are those of earlier versions, byte for byte.
    pub fn off() -> Self {
        Self::default()
    }

    /// Every effect on at moderate settings, each drawn per pair from none (or nearly) up to
    /// what real cameras of the kind show:
    /// - grey in 30 % of the pairs: indoor robots' depth cameras (OAK-D) have mono global-shutter
    ///   sensors;
    /// - tone-curve exponents 0.8–1.25 × the display gamma: cameras' curves (sRGB, Rec. 709, auto
    ///   exposure's contrast) differ by about that much, and the two views' auto exposures too;
    /// - colour casts of ±10 % in red and blue, and ±3 % between the views: auto white balance
    ///   under mixed indoor and outdoor light;
    /// - vignetting up to 30 % of the light at the corners: wide lenses after the usual lens
    ///   shading correction (KITTI's frames lose about that much);
    /// - 1000–10000 e⁻ at full scale and 3 e⁻ read noise: a small-pixel CMOS sensor from high gain
    ///   (dim indoor scenes: σ ≈ 4 grey levels at mid-grey) to base gain (daylight: ≈ 1.4);
    /// - defocus up to σ = 1 px: fixed-focus lenses at close range (Middlebury, OAK-D near
    ///   objects), sharp at a distance;
    /// - motion blur up to 3 px: a moving car or a hand-held rig with millisecond exposures;
    /// - JPEG in half the pairs at quality 70–95: streamed (MJPEG) and web images;
    /// - vertical misrectification up to 0.3 px: what good factory calibrations leave (KITTI's
    ///   residuals are about 0.1–0.3 px).
    pub fn realistic() -> Self {
        Self {
            grey_probability: 0.3,
            gamma_jitter: 0.25,
            white_balance_jitter: 0.1,
            white_balance_mismatch: 0.03,
            vignetting_max: 0.3,
            full_well_e: [1000.0, 10000.0],
            read_noise_e: 3.0,
            defocus_sigma_max_px: 1.0,
            motion_blur_max_px: 3.0,
            jpeg_probability: 0.5,
            jpeg_quality: [70, 95],
            vertical_misalign_max_px: 0.3,
        }
    }

    /// Whether every effect is switched off (the generator then skips this path entirely).
    pub fn is_off(&self) -> bool {
        self.grey_probability == 0.0
            && self.gamma_jitter == 0.0
            && self.white_balance_jitter == 0.0
            && self.vignetting_max == 0.0
            && !self.shot_noise_on()
            && self.defocus_sigma_max_px == 0.0
            && self.motion_blur_max_px == 0.0
            && self.jpeg_probability == 0.0
            && self.vertical_misalign_max_px == 0.0
    }

    /// Whether this is the default (manifests leave a default sensor out, as earlier versions
    /// wrote them).
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }

    fn shot_noise_on(&self) -> bool {
        self.full_well_e != [0.0, 0.0]
    }

    /// Checks every setting against its range, for images of `width × height` px.
    pub fn validate(&self, width: usize, height: usize) -> Result<(), DataError> {
        let ranges = [
            ("grey probability", self.grey_probability, 1.0),
            ("gamma jitter", self.gamma_jitter, 1.0),
            ("white balance jitter", self.white_balance_jitter, 0.5),
            ("white balance mismatch", self.white_balance_mismatch, 0.5),
            ("vignetting", self.vignetting_max, 0.95),
            ("read noise (e⁻)", self.read_noise_e, 1000.0),
            ("defocus sigma (px)", self.defocus_sigma_max_px, 8.0),
            ("motion blur (px)", self.motion_blur_max_px, 32.0),
            ("JPEG probability", self.jpeg_probability, 1.0),
            ("vertical misalignment (px)", self.vertical_misalign_max_px, 4.0),
        ];
        for (name, v, max) in ranges {
            if !(0.0..=max).contains(&v) {
                return Err(DataError::config("sensor", format!("{name} {v} is not in [0, {max}]")));
            }
        }
        let [lo, hi] = self.full_well_e;
        if self.shot_noise_on() && !(1.0 <= lo && lo <= hi && hi <= 1e6) {
            return Err(DataError::config(
                "sensor",
                format!(
                    "full well {lo}..{hi} e⁻ must be ordered in [1, 1000000] (or 0..0 for no shot noise)"
                ),
            ));
        }
        let [qlo, qhi] = self.jpeg_quality;
        if !(1 <= qlo && qlo <= qhi && qhi <= 100) {
            return Err(DataError::config(
                "sensor",
                format!("JPEG quality {qlo}..{qhi} must be ordered in [1, 100]"),
            ));
        }
        if self.jpeg_probability > 0.0 && width.max(height) > JPEG_MAX_SIDE_PX {
            return Err(DataError::config(
                "sensor",
                format!("JPEG cannot hold {width}×{height} (sides up to {JPEG_MAX_SIDE_PX} px)"),
            ));
        }
        Ok(())
    }
}

/// The random streams, one per effect (and one per camera for pixel noise).
#[derive(Clone, Copy)]
#[repr(u64)]
enum Stream {
    Grey = 1,
    Gamma,
    WhiteBalance,
    Vignetting,
    ShotNoise,
    Defocus,
    Motion,
    Jpeg,
    Vertical,
    PixelNoiseLeft,
    PixelNoiseRight,
}

const TAG_SENSOR: u64 = 0x5345_4E53; // "SENS"

fn stream(pair_seed: u64, s: Stream) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(derive_seed(pair_seed, &[TAG_SENSOR, s as u64]))
}

/// Uniform in `[lo, hi)`, or `lo` for an empty range (`gen_range` refuses those).
fn uniform(rng: &mut ChaCha8Rng, lo: f32, hi: f32) -> f32 {
    if hi > lo {
        rng.gen_range(lo..hi)
    } else {
        lo
    }
}

/// A standard normal draw (Box–Muller).
fn normal(rng: &mut ChaCha8Rng) -> f32 {
    let u1: f32 = rng.gen_range(f32::EPSILON..1.0);
    let u2: f32 = rng.gen_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f32::consts::PI * u2).cos()
}

/// One camera's drawn settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct CameraDraw {
    /// Tone-curve exponent relative to the display gamma (1 = none).
    pub gamma: f32,
    /// White-balance gains on linear light, R, G, B.
    pub white_balance: [f32; 3],
    /// Fraction of light lost at the corners.
    pub vignetting: f32,
    /// Defocus σ, px.
    pub defocus_sigma_px: f32,
}

/// A linear motion-blur kernel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct MotionBlur {
    /// Length, px.
    pub length_px: f32,
    /// Direction in the image, rad (0 = along x, π/2 = along y, which points down).
    pub angle_rad: f32,
}

/// A pair's drawn settings.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct PairDraw {
    pub grey: bool,
    /// Left, right.
    pub cameras: [CameraDraw; 2],
    pub motion: Option<MotionBlur>,
    /// Photo-electrons at full scale, when shot noise is on.
    pub full_well_e: Option<f32>,
    /// Read noise, e⁻ (a property of the sensor, not drawn).
    pub read_noise_e: f32,
    pub jpeg_quality: Option<u8>,
    /// Downward shift of the right view, px.
    pub vertical_shift_px: f32,
}

impl PairDraw {
    /// The settings of the pair with generator seed `pair_seed`.
    pub fn draw(cfg: &SensorConfig, pair_seed: u64) -> Self {
        let grey =
            cfg.grey_probability > 0.0 && stream(pair_seed, Stream::Grey).gen::<f32>() < cfg.grey_probability;
        let mut rng = stream(pair_seed, Stream::Gamma);
        let log_j = (1.0 + cfg.gamma_jitter).ln();
        let gammas = [(); 2].map(|_| uniform(&mut rng, -log_j, log_j).exp());
        let mut rng = stream(pair_seed, Stream::WhiteBalance);
        let wb = if cfg.white_balance_jitter > 0.0 {
            let (j, m) = (cfg.white_balance_jitter, cfg.white_balance_mismatch);
            let cast = [1.0 + uniform(&mut rng, -j, j), 1.0, 1.0 + uniform(&mut rng, -j, j)];
            [(); 2].map(|_| cast.map(|g| g * (1.0 + uniform(&mut rng, -m, m))))
        } else {
            [[1.0; 3]; 2]
        };
        // A pair's value and each camera's ± CAMERA_MISMATCH around it.
        let per_camera = |s: Stream, max: f32| {
            let mut rng = stream(pair_seed, s);
            let base = uniform(&mut rng, 0.0, max);
            [(); 2].map(|_| base * (1.0 + uniform(&mut rng, -CAMERA_MISMATCH, CAMERA_MISMATCH)))
        };
        let vignetting = per_camera(Stream::Vignetting, cfg.vignetting_max).map(|a| a.min(0.95));
        let defocus = per_camera(Stream::Defocus, cfg.defocus_sigma_max_px);
        let mut rng = stream(pair_seed, Stream::Motion);
        let motion = (cfg.motion_blur_max_px > 0.0).then(|| MotionBlur {
            length_px: uniform(&mut rng, 0.0, cfg.motion_blur_max_px),
            angle_rad: uniform(&mut rng, 0.0, std::f32::consts::PI),
        });
        let mut rng = stream(pair_seed, Stream::ShotNoise);
        let [lo, hi] = cfg.full_well_e;
        let full_well_e =
            cfg.shot_noise_on().then(|| uniform(&mut rng, lo.ln(), hi.ln()).exp().clamp(lo, hi));
        let mut rng = stream(pair_seed, Stream::Jpeg);
        let jpeg_quality = (cfg.jpeg_probability > 0.0 && rng.gen::<f32>() < cfg.jpeg_probability)
            .then(|| rng.gen_range(cfg.jpeg_quality[0]..=cfg.jpeg_quality[1]));
        let v = cfg.vertical_misalign_max_px;
        let vertical_shift_px = uniform(&mut stream(pair_seed, Stream::Vertical), -v, v);
        let camera = |k: usize| CameraDraw {
            gamma: gammas[k],
            white_balance: wb[k],
            vignetting: vignetting[k],
            defocus_sigma_px: defocus[k],
        };
        Self {
            grey,
            cameras: [camera(0), camera(1)],
            motion,
            full_well_e,
            read_noise_e: cfg.read_noise_e,
            jpeg_quality,
            vertical_shift_px,
        }
    }
}

/// The generator's own per-camera response (`gain_c · v + bias` in display units) and the σ of
/// its Gaussian noise, drawn as for pairs without the sensor path.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Response {
    pub gain: [f32; 3],
    pub bias: f32,
    pub noise_sigma: f32,
}

/// Both views of pair `pair_seed` through the sensor path, from their radiance `[3, H, W]`.
pub(crate) fn camera_pair(
    cfg: &SensorConfig,
    pair_seed: u64,
    radiance: [&[f32]; 2],
    w: usize,
    h: usize,
    response: [Response; 2],
) -> Result<[ImageRgb; 2], DataError> {
    let draw = PairDraw::draw(cfg, pair_seed);
    let mut noise = [Stream::PixelNoiseLeft, Stream::PixelNoiseRight].map(|s| stream(pair_seed, s));
    let left = camera(&draw, 0, radiance[0], w, h, response[0], &mut noise[0])?;
    let right = camera(&draw, 1, radiance[1], w, h, response[1], &mut noise[1])?;
    Ok([left, right])
}

/// View `k` (0 left, 1 right): optics, sensor, tone curve, response and quantization, JPEG.
fn camera(
    draw: &PairDraw,
    k: usize,
    radiance: &[f32],
    w: usize,
    h: usize,
    response: Response,
    noise_rng: &mut ChaCha8Rng,
) -> Result<ImageRgb, DataError> {
    let n = w * h;
    let cam = &draw.cameras[k];
    let decode = |v: f32| v.max(0.0).powf(DISPLAY_GAMMA);
    // A mono sensor integrates one weighted sum of the channels; optics are linear and the
    // same for every channel, so summing first gives the same image at a third of the work.
    let mut planes: Vec<Vec<f32>> = if draw.grey {
        let mut grey = vec![0.0f32; n];
        for (c, wc) in LUMA_601.iter().enumerate() {
            for (g, v) in grey.iter_mut().zip(&radiance[c * n..(c + 1) * n]) {
                *g += wc * decode(*v);
            }
        }
        vec![grey]
    } else {
        (0..3).map(|c| radiance[c * n..(c + 1) * n].iter().map(|v| decode(*v)).collect()).collect()
    };
    let (white_balance, gain) = if draw.grey {
        // One gain per pixel: the mean of the colour gains (exposure mismatch without a cast).
        let mean = |g: [f32; 3]| [(g[0] + g[1] + g[2]) / 3.0; 3];
        (mean(cam.white_balance), mean(response.gain))
    } else {
        (cam.white_balance, response.gain)
    };
    for (c, plane) in planes.iter_mut().enumerate() {
        if k == 1 && draw.vertical_shift_px != 0.0 {
            *plane = shift_vertical(plane, w, h, draw.vertical_shift_px);
        }
        if cam.defocus_sigma_px > 0.0 {
            *plane = gaussian_blur(plane, w, h, cam.defocus_sigma_px);
        }
        if let Some(m) = draw.motion {
            *plane = motion_blur(plane, w, h, m);
        }
        if cam.vignetting > 0.0 {
            vignette(plane, w, h, cam.vignetting);
        }
        for v in plane.iter_mut() {
            let mut s = *v * white_balance[c];
            if let Some(fw) = draw.full_well_e {
                s = shot_and_read_noise(s, fw, draw.read_noise_e, noise_rng);
            }
            let mut out = s.max(0.0).powf(cam.gamma / DISPLAY_GAMMA) * gain[c] + response.bias;
            if draw.full_well_e.is_none() && response.noise_sigma > 0.0 {
                out += response.noise_sigma * normal(noise_rng);
            }
            *v = out;
        }
    }
    let mut bytes = vec![0u8; 3 * n];
    for i in 0..n {
        for c in 0..3 {
            let v = planes[c.min(planes.len() - 1)][i];
            bytes[3 * i + c] = (v.clamp(0.0, 1.0) * 255.0).round() as u8;
        }
    }
    if let Some(q) = draw.jpeg_quality {
        bytes = jpeg_round_trip(&bytes, w, h, q, draw.grey)?;
    }
    ImageRgb::from_interleaved_u8(w, h, &bytes).map_err(|e| DataError::core("synthetic image", e))
}

/// A signal `s` (linear, full scale 1) as read by a sensor with `full_well_e` photo-electrons at
/// full scale and `read_noise_e` of read noise: Poisson shot noise (variance `s / full_well_e`)
/// plus Gaussian read noise (σ = `read_noise_e / full_well_e`).
pub(crate) fn shot_and_read_noise(s: f32, full_well_e: f32, read_noise_e: f32, rng: &mut ChaCha8Rng) -> f32 {
    let mean_e = s.max(0.0) * full_well_e;
    let electrons = if mean_e < POISSON_EXACT_BELOW_E {
        // Knuth: count uniform draws until their product falls below e^−λ.
        let floor = (-mean_e).exp();
        let (mut count, mut product) = (0u32, rng.gen::<f32>());
        while product > floor {
            count += 1;
            product *= rng.gen::<f32>();
        }
        count as f32
    } else {
        mean_e + mean_e.sqrt() * normal(rng)
    };
    (electrons + read_noise_e * normal(rng)) / full_well_e
}

/// `plane` shifted down by `dy_px` (`out(x, y) = in(x, y − dy)`, bilinear, edge rows repeated).
pub(crate) fn shift_vertical(plane: &[f32], w: usize, h: usize, dy_px: f32) -> Vec<f32> {
    let mut out = vec![0.0f32; w * h];
    for y in 0..h {
        let src = y as f32 - dy_px;
        let y0 = src.floor();
        let t = src - y0;
        let row = |r: f32| (r.max(0.0) as usize).min(h - 1) * w;
        let (a, b) = (row(y0), row(y0 + 1.0));
        for x in 0..w {
            out[y * w + x] = (1.0 - t) * plane[a + x] + t * plane[b + x];
        }
    }
    out
}

/// Separable Gaussian blur of standard deviation `sigma_px` (kernel to 3σ, normalized so that
/// flat regions keep their value; edge pixels repeated).
pub(crate) fn gaussian_blur(plane: &[f32], w: usize, h: usize, sigma_px: f32) -> Vec<f32> {
    let radius = (3.0 * sigma_px).ceil() as isize;
    let mut kernel: Vec<f32> =
        (-radius..=radius).map(|i| (-(i * i) as f32 / (2.0 * sigma_px * sigma_px)).exp()).collect();
    let total: f32 = kernel.iter().sum();
    kernel.iter_mut().for_each(|k| *k /= total);
    let clamp = |i: isize, n: usize| i.clamp(0, n as isize - 1) as usize;
    let mut rows = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut acc = 0.0;
            for (j, k) in kernel.iter().enumerate() {
                acc += k * plane[y * w + clamp(x as isize + j as isize - radius, w)];
            }
            rows[y * w + x] = acc;
        }
    }
    let mut out = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut acc = 0.0;
            for (j, k) in kernel.iter().enumerate() {
                acc += k * rows[clamp(y as isize + j as isize - radius, h) * w + x];
            }
            out[y * w + x] = acc;
        }
    }
    out
}

/// `plane` at `(x, y)`, bilinear, edge pixels repeated.
fn bilinear(plane: &[f32], w: usize, h: usize, x: f32, y: f32) -> f32 {
    let x = x.clamp(0.0, (w - 1) as f32);
    let y = y.clamp(0.0, (h - 1) as f32);
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (tx, ty) = (x - x0 as f32, y - y0 as f32);
    let top = (1.0 - tx) * plane[y0 * w + x0] + tx * plane[y0 * w + x1];
    let bottom = (1.0 - tx) * plane[y1 * w + x0] + tx * plane[y1 * w + x1];
    (1.0 - ty) * top + ty * bottom
}

/// Linear motion blur: the mean of the image along a segment of `m.length_px` centred on each
/// pixel, sampled at least once per pixel of its length (bilinear).
pub(crate) fn motion_blur(plane: &[f32], w: usize, h: usize, m: MotionBlur) -> Vec<f32> {
    let samples = m.length_px.ceil() as usize + 1;
    if samples < 2 || m.length_px < 1e-3 {
        return plane.to_vec();
    }
    let (dx, dy) = (m.angle_rad.cos() * m.length_px, m.angle_rad.sin() * m.length_px);
    let offsets: Vec<(f32, f32)> = (0..samples)
        .map(|i| {
            let t = i as f32 / (samples - 1) as f32 - 0.5;
            (t * dx, t * dy)
        })
        .collect();
    let inv = 1.0 / samples as f32;
    let mut out = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let acc: f32 =
                offsets.iter().map(|(ox, oy)| bilinear(plane, w, h, x as f32 + ox, y as f32 + oy)).sum();
            out[y * w + x] = acc * inv;
        }
    }
    out
}

/// The cos⁴ fall-off `(1 + k r²)⁻²`, `r` the distance from the image centre over that of the
/// corners, with `k` such that the corners keep `1 − loss` of their light.
pub(crate) fn vignette(plane: &mut [f32], w: usize, h: usize, loss: f32) {
    let k = (1.0 - loss).powf(-0.5) - 1.0;
    let (cx, cy) = ((w as f32 - 1.0) / 2.0, (h as f32 - 1.0) / 2.0);
    let corner2 = (cx * cx + cy * cy).max(f32::MIN_POSITIVE);
    for y in 0..h {
        for x in 0..w {
            let r2 = ((x as f32 - cx).powi(2) + (y as f32 - cy).powi(2)) / corner2;
            plane[y * w + x] /= (1.0 + k * r2).powi(2);
        }
    }
}

/// Interleaved 8-bit RGB through a JPEG encoder at `quality` and back; grey pairs are encoded as
/// grey JPEG (as mono cameras stream them), so their channels stay equal.
pub(crate) fn jpeg_round_trip(
    rgb: &[u8],
    w: usize,
    h: usize,
    quality: u8,
    grey: bool,
) -> Result<Vec<u8>, DataError> {
    let fail = |e: image::ImageError| {
        DataError::config("sensor", format!("JPEG of {w}×{h} at quality {quality}: {e}"))
    };
    let mut encoded = Vec::new();
    let encoder = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut encoded, quality);
    let (w32, h32) = (w as u32, h as u32);
    if grey {
        let luma: Vec<u8> = rgb.chunks_exact(3).map(|p| p[0]).collect();
        image::ImageEncoder::write_image(encoder, &luma, w32, h32, image::ExtendedColorType::L8)
            .map_err(fail)?;
    } else {
        image::ImageEncoder::write_image(encoder, rgb, w32, h32, image::ExtendedColorType::Rgb8)
            .map_err(fail)?;
    }
    let decoded = image::load_from_memory_with_format(&encoded, image::ImageFormat::Jpeg).map_err(fail)?;
    Ok(decoded.to_rgb8().into_raw())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::{generate, pair_seed, SynthConfig};
    use crate::StereoDataset;

    fn small() -> SynthConfig {
        SynthConfig { width: 128, height: 64, max_disp: 32.0, ..SynthConfig::default() }
    }

    fn with(sensor: SensorConfig) -> SynthConfig {
        SynthConfig { sensor, ..small() }
    }

    /// A camera that changes nothing: every draw at its identity.
    fn plain() -> PairDraw {
        PairDraw::draw(&SensorConfig::off(), 0)
    }

    const NO_RESPONSE: Response = Response { gain: [1.0; 3], bias: 0.0, noise_sigma: 0.0 };

    /// A flat `w × h` radiance of display value `v` through view `k` of `draw`, as 8-bit values.
    fn flat_through(draw: &PairDraw, k: usize, v: f32, w: usize, h: usize) -> Vec<u8> {
        let radiance = vec![v; 3 * w * h];
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        camera(draw, k, &radiance, w, h, NO_RESPONSE, &mut rng).unwrap().to_interleaved_u8()
    }

    fn fnv(hash: &mut u64, bytes: &[u8]) {
        for b in bytes {
            *hash = (*hash ^ u64::from(*b)).wrapping_mul(0x0100_0000_01b3);
        }
    }

    /// PSNR of `b` against `a` (8-bit), dB.
    fn psnr_db(a: &ImageRgb, b: &ImageRgb) -> f64 {
        let (a, b) = (a.to_interleaved_u8(), b.to_interleaved_u8());
        let mse = a.iter().zip(&b).map(|(x, y)| (f64::from(*x) - f64::from(*y)).powi(2)).sum::<f64>()
            / a.len() as f64;
        10.0 * (255.0f64 * 255.0 / mse.max(1e-12)).log10()
    }

    #[test]
    fn default_sensor_keeps_the_stream_byte_for_byte() {
        // FNV-1a of three pairs' images and left disparities, recorded before the sensor path
        // existed (commit a547620): a default sensor must not change a bit of them.
        const BEFORE: u64 = 0xcbd5_5b4f_e86f_f461;
        for sensor in [SensorConfig::default(), SensorConfig::off()] {
            let cfg = SynthConfig { width: 96, height: 48, max_disp: 24.0, sensor, ..SynthConfig::default() };
            let mut hash = 0xcbf2_9ce4_8422_2325u64;
            for i in 0..3 {
                let s = generate(&cfg, 17, i).unwrap();
                fnv(&mut hash, &s.left.to_interleaved_u8());
                fnv(&mut hash, &s.right.to_interleaved_u8());
                for v in s.disp_left.unwrap().values_px() {
                    fnv(&mut hash, &v.to_le_bytes());
                }
            }
            assert_eq!(hash, BEFORE, "the default stream of pairs changed: {hash:#018x}");
        }
        assert!(SensorConfig::default().is_off() && !SensorConfig::realistic().is_off());
        // Parameters behind an off switch change nothing either.
        let parked = SensorConfig { jpeg_quality: [10, 20], read_noise_e: 50.0, ..SensorConfig::off() };
        assert!(parked.is_off());
        assert_eq!(generate(&with(parked), 3, 1).unwrap(), generate(&small(), 3, 1).unwrap());
    }

    #[test]
    fn same_seed_same_bytes_and_truth_untouched() {
        let cfg = with(SensorConfig::realistic());
        let a = generate(&cfg, 5, 2).unwrap();
        assert_eq!(a, generate(&cfg, 5, 2).unwrap());
        assert_ne!(a.left, generate(&cfg, 5, 3).unwrap().left);
        let off = generate(&small(), 5, 2).unwrap();
        assert_ne!(a.left, off.left);
        assert_eq!(
            (&a.disp_left, &a.disp_right, &a.lidar_left, &a.lidar_right, &a.noc_mask, &a.obj_map, &a.calib),
            (
                &off.disp_left,
                &off.disp_right,
                &off.lidar_left,
                &off.lidar_right,
                &off.noc_mask,
                &off.obj_map,
                &off.calib
            )
        );
    }

    #[test]
    fn each_switch_changes_the_images_alone() {
        let on = SensorConfig::realistic();
        let off = SensorConfig::off();
        let switches = [
            ("grey", SensorConfig { grey_probability: 1.0, ..off.clone() }),
            ("gamma", SensorConfig { gamma_jitter: on.gamma_jitter, ..off.clone() }),
            ("white balance", SensorConfig { white_balance_jitter: on.white_balance_jitter, ..off.clone() }),
            ("vignetting", SensorConfig { vignetting_max: on.vignetting_max, ..off.clone() }),
            ("shot noise", SensorConfig { full_well_e: on.full_well_e, ..off.clone() }),
            ("defocus", SensorConfig { defocus_sigma_max_px: on.defocus_sigma_max_px, ..off.clone() }),
            ("motion blur", SensorConfig { motion_blur_max_px: on.motion_blur_max_px, ..off.clone() }),
            ("JPEG", SensorConfig { jpeg_probability: 1.0, ..off.clone() }),
            (
                "vertical",
                SensorConfig { vertical_misalign_max_px: on.vertical_misalign_max_px, ..off.clone() },
            ),
        ];
        let plain = generate(&small(), 8, 0).unwrap();
        for (name, sensor) in switches {
            assert!(!sensor.is_off(), "{name}");
            let s = generate(&with(sensor), 8, 0).unwrap();
            let changed = s.left != plain.left || s.right != plain.right;
            assert!(changed, "{name} changed nothing");
            eprintln!(
                "{name}: PSNR of the right view against no sensor {:.1} dB",
                psnr_db(&plain.right, &s.right)
            );
        }
    }

    #[test]
    fn grey_pairs_have_three_equal_channels() {
        for sensor in [
            SensorConfig { grey_probability: 1.0, ..SensorConfig::off() },
            SensorConfig { grey_probability: 1.0, ..SensorConfig::realistic() },
        ] {
            let s = generate(&with(sensor), 4, 1).unwrap();
            for img in [&s.left, &s.right] {
                assert_eq!(img.plane(0), img.plane(1));
                assert_eq!(img.plane(0), img.plane(2));
            }
        }
        // Colour pairs stay colour, and the fraction follows the probability.
        let colour = generate(&small(), 4, 1).unwrap();
        assert_ne!(colour.left.plane(0), colour.left.plane(2));
        let cfg = SensorConfig { grey_probability: 0.3, ..SensorConfig::off() };
        let grey = (0..1000).filter(|i| PairDraw::draw(&cfg, pair_seed(1, *i)).grey).count();
        assert!((250..350).contains(&grey), "{grey} grey pairs of 1000 at p = 0.3");
        // Rec. 601 weights on linear light: pure red of display value 1 reads 0.299^(1/2.2).
        let mut draw = plain();
        draw.grey = true;
        let mut red = vec![0.0f32; 3 * 16];
        red[..16].fill(1.0);
        let img = camera(&draw, 0, &red, 4, 4, NO_RESPONSE, &mut ChaCha8Rng::seed_from_u64(0)).unwrap();
        let want = (0.299f32.powf(1.0 / DISPLAY_GAMMA) * 255.0).round() / 255.0;
        assert_eq!(img.get(1, 2, 3), want);
    }

    #[test]
    fn gamma_above_one_darkens_mid_grey_by_its_power() {
        let mut draw = plain();
        assert_eq!(flat_through(&draw, 0, 0.6, 8, 8)[0], 153, "identity camera: 0.6 stays 153/255");
        draw.cameras[0].gamma = 1.25;
        // 0.5^1.25 = 0.4204 → 107.2 grey levels.
        assert!(flat_through(&draw, 0, 0.5, 8, 8).iter().all(|v| *v == 107));
        draw.cameras[0].gamma = 0.8;
        // 0.5^0.8 = 0.5743 → 146.4.
        assert!(flat_through(&draw, 0, 0.5, 8, 8).iter().all(|v| *v == 146));
        // Drawn exponents span [1 / 1.25, 1.25], per camera.
        let cfg = SensorConfig { gamma_jitter: 0.25, ..SensorConfig::off() };
        let gammas: Vec<[f32; 2]> =
            (0..400).map(|i| PairDraw::draw(&cfg, pair_seed(2, i)).cameras.map(|c| c.gamma)).collect();
        let all = gammas.iter().flatten();
        let (lo, hi) = all.clone().fold((f32::MAX, 0.0f32), |(a, b), g| (a.min(*g), b.max(*g)));
        assert!((0.8 - 1e-6..0.82).contains(&lo) && (1.22..=1.25 + 1e-6).contains(&hi), "{lo}..{hi}");
        assert!(gammas.iter().all(|[l, r]| l != r), "each camera draws its own exponent");
    }

    #[test]
    fn white_balance_casts_both_views_and_mismatches_them_slightly() {
        let cfg =
            SensorConfig { white_balance_jitter: 0.1, white_balance_mismatch: 0.03, ..SensorConfig::off() };
        for i in 0..200 {
            let [l, r] = PairDraw::draw(&cfg, pair_seed(3, i)).cameras.map(|c| c.white_balance);
            assert_ne!(l, r);
            for c in 0..3 {
                let cast_bound = if c == 1 { 1.0 } else { 1.1 };
                assert!(l[c] <= cast_bound * 1.03 + 1e-6 && l[c] >= (2.0 - cast_bound) * 0.97 - 1e-6);
                // The views share the cast: their ratio is within the two mismatches.
                assert!((l[c] / r[c] - 1.0).abs() <= 1.03 / 0.97 - 1.0 + 1e-6, "{l:?} {r:?}");
            }
        }
        // A gain on linear light scales the display value by gain^(1/2.2).
        let mut draw = plain();
        draw.cameras[0].white_balance = [1.2, 1.0, 0.8];
        let out = flat_through(&draw, 0, 0.6, 4, 4);
        let want = |g: f32| ((0.6f32.powf(2.2) * g).powf(1.0 / 2.2) * 255.0).round() as u8;
        assert_eq!(&out[..3], &[want(1.2), 153, want(0.8)]);
    }

    #[test]
    fn vignetting_darkens_the_corners_by_the_configured_factor() {
        let (w, h) = (64, 48);
        let mut plane = vec![1.0f32; w * h];
        vignette(&mut plane, w, h, 0.3);
        for corner in [0, w - 1, (h - 1) * w, h * w - 1] {
            assert!((plane[corner] - 0.7).abs() < 1e-5, "corner {}", plane[corner]);
        }
        // The centre four pixels lose almost nothing, and light falls off monotonically.
        assert!(plane[(h / 2) * w + w / 2] > 0.999);
        let row = &plane[(h / 2) * w..(h / 2 + 1) * w];
        assert!(row[w / 2..].windows(2).all(|p| p[1] <= p[0]));
        // Through the camera, in linear light: corners / centre = 0.7 within 8-bit rounding.
        let mut draw = plain();
        draw.cameras[1].vignetting = 0.3;
        let out = flat_through(&draw, 1, 0.8, w, h);
        let linear = |i: usize| (f32::from(out[3 * i]) / 255.0).powf(DISPLAY_GAMMA);
        let ratio = linear(h * w - 1) / linear((h / 2) * w + w / 2);
        assert!((ratio - 0.7).abs() < 0.01, "corner / centre {ratio}");
        eprintln!("vignetting 0.3: corner / centre in linear light {ratio:.4}");
        // Per camera: ± CAMERA_MISMATCH around the pair's draw.
        let cfg = SensorConfig { vignetting_max: 0.3, ..SensorConfig::off() };
        for i in 0..100 {
            let [l, r] = PairDraw::draw(&cfg, pair_seed(4, i)).cameras.map(|c| c.vignetting);
            assert!(l != r && (l / r).max(r / l) <= 1.1 / 0.9 + 1e-5 && l.max(r) <= 0.33, "{l} {r}");
        }
    }

    #[test]
    fn shot_noise_variance_grows_with_signal_as_configured() {
        let (full_well_e, read_noise_e) = (1000.0f32, 3.0f32);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        // 0.01 × 1000 = 10 e⁻ is drawn exactly (Poisson), the others by the normal approximation.
        for s in [0.01f32, 0.05, 0.2, 0.5, 0.9] {
            let n = 40_000;
            let draws: Vec<f64> = (0..n)
                .map(|_| f64::from(shot_and_read_noise(s, full_well_e, read_noise_e, &mut rng)))
                .collect();
            let mean = draws.iter().sum::<f64>() / n as f64;
            let var = draws.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
            let want = f64::from(s / full_well_e) + f64::from(read_noise_e / full_well_e).powi(2);
            assert!((mean / f64::from(s) - 1.0).abs() < 0.01, "s {s}: mean {mean}");
            assert!((var / want - 1.0).abs() < 0.05, "s {s}: variance {var:.3e}, want {want:.3e}");
            eprintln!("s {s}: variance {var:.3e} (s / full well + read² = {want:.3e})");
        }
        // On flat patches through the camera: the brighter patch is noisier in linear light.
        let mut draw = plain();
        draw.full_well_e = Some(full_well_e);
        draw.read_noise_e = read_noise_e;
        let linear_var = |v: f32| {
            let out = flat_through(&draw, 0, v, 64, 64);
            let lin: Vec<f64> = out.iter().map(|b| f64::from(f32::from(*b) / 255.0).powf(2.2)).collect();
            let m = lin.iter().sum::<f64>() / lin.len() as f64;
            (m, lin.iter().map(|x| (x - m).powi(2)).sum::<f64>() / lin.len() as f64)
        };
        let ((m_dark, v_dark), (m_bright, v_bright)) = (linear_var(0.4), linear_var(0.8));
        let slope = (v_bright - v_dark) / (m_bright - m_dark);
        assert!((slope * f64::from(full_well_e) - 1.0).abs() < 0.2, "variance / signal slope {slope:.3e}");
    }

    #[test]
    fn defocus_cuts_high_frequencies_and_keeps_the_mean() {
        let (w, h) = (64, 64);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let plane: Vec<f32> = (0..w * h).map(|_| rng.gen_range(0.0..1.0)).collect();
        let high = |p: &[f32]| -> f64 {
            let dx = p.windows(2).map(|d| f64::from(d[1] - d[0]).powi(2)).sum::<f64>();
            let dy = p.iter().zip(&p[w..]).map(|(a, b)| f64::from(b - a).powi(2)).sum::<f64>();
            dx + dy
        };
        let mean = |p: &[f32]| p.iter().map(|v| f64::from(*v)).sum::<f64>() / p.len() as f64;
        let mut last = high(&plane);
        for sigma in [0.5, 1.0, 2.0] {
            let b = gaussian_blur(&plane, w, h, sigma);
            let e = high(&b);
            assert!(e < 0.7 * last, "σ {sigma}: neighbour-difference energy {e} after {last}");
            assert!(
                (mean(&b) - mean(&plane)).abs() < 2e-3,
                "σ {sigma}: mean {} vs {}",
                mean(&b),
                mean(&plane)
            );
            eprintln!("defocus σ {sigma}: high-frequency energy × {:.3}", e / high(&plane));
            last = e;
        }
        let flat = gaussian_blur(&vec![0.25; w * h], w, h, 1.7);
        assert!(flat.iter().all(|v| (v - 0.25).abs() < 1e-6));
    }

    /// Second moments of an impulse response: (along `angle`, across it), px².
    fn moments(p: &[f32], w: usize, cx: f32, cy: f32, angle: f32) -> (f32, f32) {
        let (c, s) = (angle.cos(), angle.sin());
        let total: f32 = p.iter().sum();
        let (mut along, mut across) = (0.0, 0.0);
        for (i, v) in p.iter().enumerate() {
            let (x, y) = ((i % w) as f32 - cx, (i / w) as f32 - cy);
            along += v * (x * c + y * s).powi(2);
            across += v * (-x * s + y * c).powi(2);
        }
        (along / total, across / total)
    }

    #[test]
    fn motion_blur_blurs_along_its_angle_and_not_across() {
        let (w, h) = (41, 41);
        let mut impulse = vec![0.0f32; w * h];
        impulse[20 * w + 20] = 1.0;
        let length_px = 8.0;
        // Along x: every other row stays dark; along y likewise for columns.
        let bx = motion_blur(&impulse, w, h, MotionBlur { length_px, angle_rad: 0.0 });
        assert!(bx.iter().enumerate().all(|(i, v)| i / w == 20 || *v == 0.0));
        assert!((bx.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        let by =
            motion_blur(&impulse, w, h, MotionBlur { length_px, angle_rad: std::f32::consts::FRAC_PI_2 });
        assert!(by.iter().enumerate().all(|(i, v)| i % w == 20 || v.abs() < 1e-6));
        // At 30°: the spread along is the segment's (L² / 12 · (m + 1) / (m − 1) for m samples),
        // across it only what bilinear sampling adds.
        let angle = 30f32.to_radians();
        let b = motion_blur(&impulse, w, h, MotionBlur { length_px, angle_rad: angle });
        let (along, across) = moments(&b, w, 20.0, 20.0, angle);
        let segment = length_px * length_px / 12.0 * 10.0 / 8.0;
        assert!(
            (along - segment).abs() < 0.6 && across < 0.35,
            "along {along:.2} px², across {across:.2} px²"
        );
        eprintln!("motion blur 8 px at 30°: variance along {along:.2} px², across {across:.2} px²");
        // One kernel for the rig: drawn once per pair, the same for both views.
        let cfg = SensorConfig { motion_blur_max_px: 3.0, ..SensorConfig::off() };
        let m = PairDraw::draw(&cfg, pair_seed(1, 1)).motion.unwrap();
        assert!(m.length_px > 0.0 && m.length_px <= 3.0);
        let pair = generate(&with(cfg), 1, 1).unwrap();
        let plain = generate(&small(), 1, 1).unwrap();
        // Both views lose gradient energy along the drawn direction more than across it.
        for (blurred, sharp) in [(&pair.left, &plain.left), (&pair.right, &plain.right)] {
            let energy = |img: &ImageRgb, a: f32| {
                let (c, s) = (a.cos(), a.sin());
                let g = img.luma();
                let mut e = 0.0f64;
                for y in 1..63 {
                    for x in 1..127 {
                        let gx = (g[y * 128 + x + 1] - g[y * 128 + x - 1]) / 2.0;
                        let gy = (g[(y + 1) * 128 + x] - g[(y - 1) * 128 + x]) / 2.0;
                        e += f64::from(gx * c + gy * s).powi(2);
                    }
                }
                e
            };
            let across_angle = m.angle_rad + std::f32::consts::FRAC_PI_2;
            let kept_along = energy(blurred, m.angle_rad) / energy(sharp, m.angle_rad);
            let kept_across = energy(blurred, across_angle) / energy(sharp, across_angle);
            assert!(kept_along < kept_across, "along {kept_along:.3}, across {kept_across:.3}");
        }
    }

    #[test]
    fn jpeg_changes_the_image_and_keeps_psnr_above_a_bound() {
        let plain = generate(&small(), 6, 0).unwrap();
        let mut last = 0.0;
        for q in [60u8, 80, 95] {
            let sensor = SensorConfig { jpeg_probability: 1.0, jpeg_quality: [q, q], ..SensorConfig::off() };
            let s = generate(&with(sensor), 6, 0).unwrap();
            assert_ne!(s.left, plain.left);
            let psnr = psnr_db(&plain.left, &s.left);
            eprintln!("JPEG quality {q}: PSNR {psnr:.1} dB");
            assert!(psnr > 28.0 && psnr > last, "quality {q}: PSNR {psnr:.1} dB after {last:.1}");
            last = psnr;
        }
        let cfg = SensorConfig { jpeg_probability: 0.5, ..SensorConfig::off() };
        let coded =
            (0..400).filter(|i| PairDraw::draw(&cfg, pair_seed(6, *i)).jpeg_quality.is_some()).count();
        assert!((160..240).contains(&coded), "{coded} of 400 at p = 0.5");
    }

    #[test]
    fn vertical_shift_moves_a_horizontal_edge_by_the_sub_pixel_amount() {
        let (w, h) = (8, 40);
        let edge: Vec<f32> = (0..w * h).map(|i| if i / w < 20 { 0.2 } else { 0.8 }).collect();
        // Edge position from the area above it: rows × (high − value) / (high − low).
        let position = |p: &[f32]| p.iter().take(w * h).step_by(w).map(|v| (0.8 - v) / 0.6).sum::<f32>();
        for dy in [0.3f32, -0.45, 0.1] {
            let shifted = shift_vertical(&edge, w, h, dy);
            let moved = position(&shifted) - position(&edge);
            assert!((moved - dy).abs() < 1e-4, "shift {dy}: edge moved {moved}");
        }
        // In whole pairs: the right view moves by the drawn amount, the left one and the truth stay.
        let sensor = SensorConfig { vertical_misalign_max_px: 0.5, ..SensorConfig::off() };
        let cfg = SynthConfig { sensor: sensor.clone(), ..small() }.clean();
        let mut checked = 0;
        for i in 0..6 {
            let dy = PairDraw::draw(&sensor, pair_seed(2, i)).vertical_shift_px;
            if dy.abs() < 0.15 {
                continue;
            }
            let (s, plain) = (generate(&cfg, 2, i).unwrap(), generate(&small().clean(), 2, i).unwrap());
            let (i0, i1) = (plain.right.luma(), s.right.luma());
            let (mut num, mut den) = (0.0f64, 0.0f64);
            for y in 1..63 {
                for x in 0..128 {
                    let g = f64::from(i0[(y + 1) * 128 + x] - i0[(y - 1) * 128 + x]) / 2.0;
                    num += f64::from(i1[y * 128 + x] - i0[y * 128 + x]) * g;
                    den += g * g;
                }
            }
            // I1(y) = I0(y − dy) ≈ I0 − dy · ∂I0/∂y.
            let estimate = -num / den;
            assert!((estimate - f64::from(dy)).abs() < 0.06, "pair {i}: drawn {dy}, measured {estimate:.3}");
            eprintln!("pair {i}: vertical shift drawn {dy:.3} px, measured {estimate:.3} px");
            let differ = s.left.data().iter().zip(plain.left.data()).filter(|(a, b)| a != b).count();
            assert!(differ * 1000 < s.left.data().len(), "left view: {differ} values changed");
            assert_eq!(s.disp_left, plain.disp_left);
            checked += 1;
        }
        assert!(checked >= 2);
    }

    #[test]
    fn defocus_is_per_camera_and_slightly_different() {
        let cfg = SensorConfig { defocus_sigma_max_px: 1.0, ..SensorConfig::off() };
        for i in 0..100 {
            let d = PairDraw::draw(&cfg, pair_seed(5, i));
            let [l, r] = d.cameras.map(|c| c.defocus_sigma_px);
            assert!(l != r && (l / r).max(r / l) <= 1.1 / 0.9 + 1e-5 && l.max(r) <= 1.1, "{l} {r}");
            // Other effects stay at their identity.
            assert!(d.motion.is_none() && d.full_well_e.is_none() && d.cameras[0].gamma == 1.0);
        }
    }

    #[test]
    fn realistic_pairs_survive_png() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = SynthConfig {
            width: 48,
            height: 24,
            max_disp: 12.0,
            sensor: SensorConfig::realistic(),
            ..Default::default()
        };
        crate::synth::write_dataset(dir.path(), &cfg, 9, 3, &|| {}).unwrap();
        let ds = crate::loaders::SynthFolder::open(dir.path()).unwrap();
        for i in 0..3 {
            let (read, made) = (ds.get(i).unwrap(), generate(&cfg, 9, i as u64).unwrap());
            assert_eq!((read.left, read.right), (made.left, made.right), "pair {i}");
        }
        let manifest = std::fs::read_to_string(dir.path().join("synth.json")).unwrap();
        let back: crate::synth::SynthManifest = serde_json::from_str(&manifest).unwrap();
        assert_eq!(back.config, cfg);
    }

    #[test]
    fn configs_load_without_a_sensor_and_bad_values_are_refused() {
        let plain = serde_json::to_string(&small()).unwrap();
        assert!(!plain.contains("sensor"), "a default sensor is left out of the JSON");
        let back: SynthConfig = serde_json::from_str(&plain).unwrap();
        assert_eq!(back, small());
        let partial: SensorConfig = serde_json::from_str(r#"{"jpeg_probability": 0.5}"#).unwrap();
        assert_eq!(partial, SensorConfig { jpeg_probability: 0.5, ..SensorConfig::off() });
        SensorConfig::realistic().validate(512, 256).unwrap();
        let off = SensorConfig::off();
        let bad = [
            SensorConfig { grey_probability: 1.5, ..off.clone() },
            SensorConfig { gamma_jitter: -0.1, ..off.clone() },
            SensorConfig { vignetting_max: f32::NAN, ..off.clone() },
            SensorConfig { full_well_e: [100.0, 10.0], ..off.clone() },
            SensorConfig { full_well_e: [0.0, 10.0], ..off.clone() },
            SensorConfig { defocus_sigma_max_px: 9.0, ..off.clone() },
            SensorConfig { motion_blur_max_px: f32::INFINITY, ..off.clone() },
            SensorConfig { jpeg_quality: [0, 90], ..off.clone() },
            SensorConfig { jpeg_quality: [95, 90], ..off.clone() },
            SensorConfig { vertical_misalign_max_px: 5.0, ..off.clone() },
        ];
        for s in bad {
            let err = with(s.clone()).validate().expect_err(&format!("{s:?}"));
            assert!(err.to_string().starts_with("invalid sensor: "), "{err}");
        }
        let wide = SensorConfig { jpeg_probability: 1.0, ..off };
        assert!(wide.validate(70_000, 8).is_err() && wide.validate(512, 256).is_ok());
    }
}
