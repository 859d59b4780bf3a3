//! Procedural and photographic textures, defined in surface coordinates (metres) and
//! band-limited to the footprint of a pixel so that they do not alias.
//!
//! Every texture takes the world size of one pixel at the hit point (`footprint_m`) and fades
//! out detail finer than about [`CUTOFF_LO`]–[`CUTOFF_HI`] cycles per pixel; the supersampling
//! of the renderer then only has to anti-alias silhouettes.

use super::geometry::{v3, V3};
use std::sync::OnceLock;

/// Detail starts to fade at this frequency, cycles per pixel.
pub(crate) const CUTOFF_LO: f32 = 0.15;
/// Detail is gone at this frequency, cycles per pixel.
pub(crate) const CUTOFF_HI: f32 = 0.3;

/// `x.floor()` without a libm call (the renderer calls it millions of times per pair).
#[inline]
pub(crate) fn fast_floor(x: f32) -> f32 {
    let i = x as i32 as f32;
    if x < i {
        i - 1.0
    } else {
        i
    }
}

#[inline]
fn smoothstep(e0: f32, e1: f32, x: f32) -> f32 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Weight in `[0, 1]` of detail at `freq` cycles per metre seen with `footprint_m` per pixel.
#[inline]
pub(crate) fn band_weight(freq: f32, footprint_m: f32) -> f32 {
    1.0 - smoothstep(CUTOFF_LO, CUTOFF_HI, freq * footprint_m)
}

#[inline]
fn hash2(ix: i32, iy: i32, seed: u32) -> f32 {
    let mut h = (ix as u32).wrapping_mul(0x8DA6_B343)
        ^ (iy as u32).wrapping_mul(0xD816_3841)
        ^ seed.wrapping_mul(0xCB1A_B31F);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2C1B_3C6D);
    h ^= h >> 12;
    h = h.wrapping_mul(0x297A_2D39);
    h ^= h >> 15;
    (h >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// Value noise in `[0, 1]`, C²-smooth interpolation of a hashed lattice.
#[inline]
pub(crate) fn value_noise(x: f32, y: f32, seed: u32) -> f32 {
    let (fx, fy) = (fast_floor(x), fast_floor(y));
    let (ix, iy) = (fx as i32, fy as i32);
    let (tx, ty) = (x - fx, y - fy);
    let fade = |t: f32| t * t * t * (t * (t * 6.0 - 15.0) + 10.0);
    let (ux, uy) = (fade(tx), fade(ty));
    let a = hash2(ix, iy, seed);
    let b = hash2(ix + 1, iy, seed);
    let c = hash2(ix, iy + 1, seed);
    let d = hash2(ix + 1, iy + 1, seed);
    let top = a + (b - a) * ux;
    let bot = c + (d - c) * ux;
    top + (bot - top) * uy
}

/// Band-limited fractal value noise in `[0, 1]`: octaves above the pixel's band are replaced by
/// their mean.
pub(crate) fn fbm(x: f32, y: f32, freq: f32, octaves: u32, seed: u32, footprint_m: f32) -> f32 {
    let (mut amp, mut f, mut sum, mut norm) = (1.0f32, freq, 0.0f32, 0.0f32);
    for k in 0..octaves {
        // Lattice noise of frequency f carries energy up to about 2f.
        let w = band_weight(2.0 * f, footprint_m);
        let n = if w > 0.0 { value_noise(x * f, y * f, seed.wrapping_add(k * 7919)) } else { 0.5 };
        sum += amp * (w * n + (1.0 - w) * 0.5);
        norm += amp;
        amp *= 0.5;
        f *= 2.0;
    }
    sum / norm
}

/// Integral of the square wave that is 1 on `[0, duty)` of each period 1.
#[inline]
fn square_integral(x: f32, duty: f32) -> f32 {
    let fl = fast_floor(x);
    fl * duty + (x - fl).min(duty)
}

/// The square wave of period 1 and `duty`, box-filtered over `width` periods.
#[inline]
pub(crate) fn filtered_square(x: f32, duty: f32, width: f32) -> f32 {
    if width < 1e-4 {
        return if x - fast_floor(x) < duty { 1.0 } else { 0.0 };
    }
    (square_integral(x + 0.5 * width, duty) - square_integral(x - 0.5 * width, duty)) / width
}

/// A grey photograph with its mip pyramid (level 0 = full size, each level half the last).
pub(crate) struct Photo {
    levels: Vec<(usize, usize, Vec<f32>)>,
}

impl Photo {
    fn from_jpeg(bytes: &[u8]) -> Option<Self> {
        let img = image::load_from_memory_with_format(bytes, image::ImageFormat::Jpeg).ok()?.to_luma8();
        let (w, h) = (img.width() as usize, img.height() as usize);
        let base: Vec<f32> = img.as_raw().iter().map(|v| f32::from(*v) / 255.0).collect();
        let mut levels = vec![(w, h, base)];
        while let Some((lw, lh, data)) = levels.last() {
            if *lw < 2 || *lh < 2 {
                break;
            }
            let (nw, nh) = (lw / 2, lh / 2);
            let mut next = vec![0.0; nw * nh];
            for y in 0..nh {
                for x in 0..nw {
                    let i = 2 * y * lw + 2 * x;
                    next[y * nw + x] = 0.25 * (data[i] + data[i + 1] + data[i + lw] + data[i + lw + 1]);
                }
            }
            levels.push((nw, nh, next));
        }
        Some(Self { levels })
    }

    /// Size of level 0 in texels.
    pub fn size(&self) -> usize {
        self.levels[0].0.min(self.levels[0].1)
    }

    /// Bilinear sample of one level with mirrored-repeat addressing (no seams).
    fn bilinear(&self, level: usize, x: f32, y: f32) -> f32 {
        let (w, h, data) = &self.levels[level];
        let mirror = |i: i64, n: usize| -> usize {
            let n = n as i64;
            let p = i.rem_euclid(2 * n);
            (if p < n { p } else { 2 * n - 1 - p }) as usize
        };
        let (fx, fy) = (x - 0.5, y - 0.5);
        let (x0, y0) = (fast_floor(fx), fast_floor(fy));
        let (tx, ty) = (fx - x0, fy - y0);
        let (x0, y0) = (x0 as i64, y0 as i64);
        let (xa, xb, ya, yb) = (mirror(x0, *w), mirror(x0 + 1, *w), mirror(y0, *h), mirror(y0 + 1, *h));
        let top = data[ya * w + xa] * (1.0 - tx) + data[ya * w + xb] * tx;
        let bot = data[yb * w + xa] * (1.0 - tx) + data[yb * w + xb] * tx;
        top * (1.0 - ty) + bot * ty
    }

    /// Trilinear sample at texel coordinates `(x, y)` of level 0, `texels_per_pixel` wide.
    pub fn sample(&self, x: f32, y: f32, texels_per_pixel: f32) -> f32 {
        // One texel per pixel at the Nyquist limit would alias; bias toward the blurrier level.
        let lod = (texels_per_pixel.max(1e-6).log2() + 1.0).max(0.0);
        let top = (self.levels.len() - 1) as f32;
        let lod = lod.min(top);
        let l0 = lod.floor() as usize;
        let t = lod - l0 as f32;
        let s0 = 1.0 / (1u32 << l0) as f32;
        let a = self.bilinear(l0, x * s0, y * s0);
        if t <= 0.0 || l0 + 1 >= self.levels.len() {
            return a;
        }
        let b = self.bilinear(l0 + 1, x * s0 * 0.5, y * s0 * 0.5);
        a * (1.0 - t) + b * t
    }
}

const PHOTO_BYTES: [&[u8]; 6] = [
    include_bytes!("../../assets/photo_0_floorboards.jpg"),
    include_bytes!("../../assets/photo_1_playmat.jpg"),
    include_bytes!("../../assets/photo_2_bookshelf.jpg"),
    include_bytes!("../../assets/photo_3_plant.jpg"),
    include_bytes!("../../assets/photo_4_parquet.jpg"),
    include_bytes!("../../assets/photo_5_window.jpg"),
];

/// The bundled photographs, decoded once.
pub(crate) fn photos() -> &'static [Photo] {
    static PHOTOS: OnceLock<Vec<Photo>> = OnceLock::new();
    PHOTOS.get_or_init(|| PHOTO_BYTES.iter().filter_map(|b| Photo::from_jpeg(b)).collect())
}

/// What a surface looks like.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Pattern {
    /// Fractal noise mapped onto a three-colour gradient.
    Noise { octaves: u32 },
    /// Stripes of `duty`, softened over `soft` periods.
    Stripes { duty: f32, soft: f32 },
    /// A checkerboard, softened over `soft` periods.
    Checker { soft: f32 },
    /// Thresholded noise: blobs of colour 1 on colour 0, with fine noise on top.
    Blobs { threshold: f32 },
    /// A photograph, `texels_per_m`, tinted between colours 0 and 1, with noise added.
    Photo { index: usize, texels_per_m: f32 },
    /// Asphalt with dashed lane markings (road scenes; coordinates `(x, z)` on the ground).
    Road,
    /// A street's asphalt in ground coordinates `(s, q)` (across from the road's centre, along;
    /// no rotation or offset): solid edge lines 0.3 m inside both curbs, dashed lines (3 m of
    /// every 9 m) between the `lanes` lanes, the middle one solid when `solid_centre`. Lengths
    /// are street metres: `freq` is 1 per street metre (1/m unless the street was scaled).
    Lanes { half_width_m: f32, lanes: u32, solid_centre: bool },
    /// A façade in wall coordinates `(s, q)` (along, down) plus `offset`: wall of colour 0 with a
    /// grid of windows (colour 1, each window's brightness varied) of `window_m` inside
    /// `period_m`; street metres as for [`Pattern::Lanes`].
    Facade { period_m: (f32, f32), window_m: (f32, f32) },
}

/// Coverage of `[lo, hi]` by a pixel `width` wide centred at `x` (a box-filtered band).
#[inline]
fn band(x: f32, lo: f32, hi: f32, width: f32) -> f32 {
    let w = width.max(1e-4);
    ((x + 0.5 * w).min(hi) - (x - 0.5 * w).max(lo)).max(0.0) / w
}

/// A texture: a pattern, a palette and a placement in surface coordinates.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Material {
    pub pattern: Pattern,
    pub palette: [V3; 3],
    /// Base frequency, cycles per metre.
    pub freq: f32,
    /// Rotation of the texture coordinates (cos, sin).
    pub rot: (f32, f32),
    /// Offset of the texture coordinates, metres.
    pub offset: (f32, f32),
    /// Noise seed.
    pub seed: u32,
}

#[inline]
fn lerp3(a: V3, b: V3, t: f32) -> V3 {
    a + (b - a) * t
}

#[inline]
fn gradient(p: &[V3; 3], t: f32) -> V3 {
    let t = t.clamp(0.0, 1.0);
    if t < 0.5 {
        lerp3(p[0], p[1], t * 2.0)
    } else {
        lerp3(p[1], p[2], t * 2.0 - 1.0)
    }
}

impl Material {
    /// The same look on its surface scaled by `k` about the camera (surface coordinates in
    /// metres grow by `k`).
    pub fn scaled(&self, k: f32) -> Material {
        let mut m = self.clone();
        m.freq /= k;
        m.offset = (m.offset.0 * k, m.offset.1 * k);
        if let Pattern::Photo { index, texels_per_m } = m.pattern {
            m.pattern = Pattern::Photo { index, texels_per_m: texels_per_m / k };
        }
        m
    }

    /// The same look with its texture `factor` times finer (factor > 1) or coarser, for the
    /// texture-scale switch. Metric patterns (road and lane markings, façades) keep their
    /// sizes: a lane line or a window has one width in the world.
    pub fn with_texture_scale(&self, factor: f32) -> Material {
        let mut m = self.clone();
        match m.pattern {
            Pattern::Road | Pattern::Lanes { .. } | Pattern::Facade { .. } => return m,
            Pattern::Photo { index, texels_per_m } => {
                m.pattern = Pattern::Photo { index, texels_per_m: texels_per_m * factor };
            }
            Pattern::Noise { .. }
            | Pattern::Stripes { .. }
            | Pattern::Checker { .. }
            | Pattern::Blobs { .. } => {}
        }
        m.freq *= factor;
        m
    }

    /// Albedo (linear RGB in `[0, 1]`) at surface coordinates `(s, q)` metres, for a pixel of
    /// `footprint_m` metres on the surface; `face` decorrelates the faces of a box.
    pub fn albedo(&self, s: f32, q: f32, face: u8, footprint_m: f32) -> V3 {
        let (c, sn) = self.rot;
        let x = c * s - sn * q + self.offset.0 + f32::from(face) * 3.7;
        let y = sn * s + c * q + self.offset.1;
        let seed = self.seed.wrapping_add(u32::from(face) * 101);
        let fp = footprint_m;
        match self.pattern {
            Pattern::Noise { octaves } => {
                gradient(&self.palette, fbm(x, y, self.freq, octaves, seed, fp) * 1.6 - 0.3)
            }
            Pattern::Stripes { duty, soft } => {
                let w = (self.freq * fp * 2.5).max(soft);
                let v = filtered_square(x * self.freq, duty, w);
                let grain = fbm(x, y, self.freq * 4.0, 3, seed, fp) - 0.5;
                lerp3(self.palette[0], self.palette[1], v) + v3(grain, grain, grain) * 0.15
            }
            Pattern::Checker { soft } => {
                let w = (self.freq * fp * 2.5).max(soft);
                let a = 2.0 * filtered_square(x * self.freq, 0.5, w) - 1.0;
                let b = 2.0 * filtered_square(y * self.freq, 0.5, w) - 1.0;
                let v = 0.5 + 0.5 * a * b;
                let grain = fbm(x, y, self.freq * 3.0, 3, seed, fp) - 0.5;
                lerp3(self.palette[0], self.palette[1], v) + v3(grain, grain, grain) * 0.2
            }
            Pattern::Blobs { threshold } => {
                let n = fbm(x, y, self.freq, 3, seed, fp);
                // The edge softness grows with the footprint so that blob edges stay band-limited.
                let e = 0.05 + (self.freq * fp * 4.0).min(0.5);
                let v = smoothstep(threshold - e, threshold + e, n);
                let fine = fbm(x, y, self.freq * 6.0, 3, seed ^ 0x55, fp);
                lerp3(self.palette[0], self.palette[1], v) * (0.75 + 0.5 * fine) + self.palette[2] * 0.1
            }
            Pattern::Photo { index, texels_per_m } => {
                let ph = &photos()[index % photos().len().max(1)];
                let g = ph.sample(x * texels_per_m, y * texels_per_m, texels_per_m * fp);
                let n = fbm(x, y, self.freq, 3, seed, fp) - 0.5;
                lerp3(self.palette[0], self.palette[1], g) + self.palette[2] * (0.3 * n)
            }
            Pattern::Road => {
                // Asphalt: grey fractal noise; lanes 3.5 m wide; dashes 3 m of every 9 m.
                let asphalt = 0.25 + 0.2 * fbm(s, q, 2.0, 6, seed, fp);
                let across = filtered_square((s + 1.75 + 0.06) / 3.5, 0.12 / 3.5, (fp / 3.5).max(0.004));
                let along = filtered_square(q / 9.0, 1.0 / 3.0, (fp / 9.0).max(0.002));
                let paint = (across * along).clamp(0.0, 1.0) * 0.55;
                let tint = self.palette[0] * 0.15;
                v3(asphalt, asphalt, asphalt) + v3(paint, paint, paint) + tint
            }
            Pattern::Lanes { half_width_m, lanes, solid_centre } => {
                let (s, q, fp) = (s * self.freq, q * self.freq, fp * self.freq);
                let asphalt = 0.2 + 0.16 * fbm(s, q, 1.5, 6, seed, fp);
                let line_m = 0.15;
                let edge = half_width_m - 0.3;
                let mut paint = band(s, edge - line_m, edge, fp) + band(s, -edge, -edge + line_m, fp);
                let lane_m = 2.0 * half_width_m / lanes.max(1) as f32;
                let dashes = filtered_square(q / 9.0, 1.0 / 3.0, (fp / 9.0).max(0.002));
                for k in 1..lanes {
                    let c = -half_width_m + k as f32 * lane_m;
                    let solid = solid_centre && 2 * k == lanes;
                    paint +=
                        band(s, c - 0.5 * line_m, c + 0.5 * line_m, fp) * if solid { 1.0 } else { dashes };
                }
                let paint = paint.clamp(0.0, 1.0) * (0.8 - asphalt);
                v3(asphalt, asphalt, asphalt) + v3(paint, paint, paint) + self.palette[0] * 0.1
            }
            Pattern::Facade { period_m, window_m } => {
                let (ps, pq) = period_m;
                let (ws, wq) = window_m;
                let (x, y) = ((s + self.offset.0) * self.freq, (q + self.offset.1) * self.freq);
                let fp = fp * self.freq;
                let win =
                    filtered_square(x / ps, ws / ps, fp / ps) * filtered_square(y / pq, wq / pq, fp / pq);
                // Lights, blinds and reflections differ from window to window.
                let lit = 0.5 + hash2(fast_floor(x / ps) as i32, fast_floor(y / pq) as i32, seed);
                let grain = fbm(x, y, 1.0, 4, seed, fp) - 0.5;
                let wall = self.palette[0] + v3(grain, grain, grain) * 0.12;
                lerp3(wall, self.palette[1] * lit, win)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn filtered_square_is_the_box_average() {
        // Naive reference: average many point samples over the box.
        for &(x, duty, w) in &[(0.3f32, 0.5f32, 0.2f32), (0.95, 0.3, 0.5), (2.1, 0.5, 3.0)] {
            let n = 20_000;
            let naive: f32 = (0..n)
                .map(|i| {
                    let xi = x - 0.5 * w + w * (i as f32 + 0.5) / n as f32;
                    if xi - xi.floor() < duty {
                        1.0
                    } else {
                        0.0
                    }
                })
                .sum::<f32>()
                / n as f32;
            assert!((filtered_square(x, duty, w) - naive).abs() < 1e-3, "{x} {duty} {w}");
        }
        // Very wide filters give the mean.
        assert!((filtered_square(0.1, 0.25, 40.0) - 0.25).abs() < 0.01);
    }

    #[test]
    fn band_limited_noise_goes_flat_when_far() {
        let near: Vec<f32> = (0..50).map(|i| fbm(i as f32 * 0.37, 1.0, 1.0, 6, 9, 0.01)).collect();
        let far: Vec<f32> = (0..50).map(|i| fbm(i as f32 * 0.37, 1.0, 1.0, 6, 9, 100.0)).collect();
        let spread = |v: &[f32]| {
            v.iter().cloned().fold(f32::MIN, f32::max) - v.iter().cloned().fold(f32::MAX, f32::min)
        };
        assert!(spread(&near) > 0.2);
        assert!(spread(&far) < 1e-6);
        assert!(far.iter().all(|v| (v - 0.5).abs() < 1e-6));
    }

    #[test]
    fn photos_decode_and_mip_levels_average() {
        let p = photos();
        assert_eq!(p.len(), 6);
        for ph in p {
            assert!(ph.size() >= 128);
            let fine = ph.sample(40.3, 51.7, 0.5);
            assert!((0.0..=1.0).contains(&fine));
            // The coarsest level is the mean of the image, whatever the position.
            let a = ph.sample(3.0, 4.0, 1e6);
            let b = ph.sample(100.0, 20.0, 1e6);
            assert!((a - b).abs() < 1e-5);
        }
    }
}
