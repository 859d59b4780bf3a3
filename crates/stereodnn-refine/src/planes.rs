//! Plane fits over plain colour segments: the disparity of a surface with no texture, from the
//! network's own estimate of it.
//!
//! Matching along a row has no cue inside a plain surface (the aperture problem), so the network
//! guesses there from what its receptive field reaches, and a large plain wall or road comes out
//! in blobs a few pixels off. A plane in the scene is a plane in disparity (`d = a·x + b·y + c`
//! for a rectified pair), so where the image shows one plain colour region and most of the
//! network's estimate over it already lies on one plane, that plane is the better estimate of the
//! whole region. This is the segment-and-fit step of classical segment-based stereo (Tao, Sawhney
//! & Kumar, *A Global Matching Framework for Stereo Computation*, ICCV 2001; Klaus, Sormann &
//! Karner, ICPR 2006), here over the network's map instead of a matching cost.
//!
//! Segments are the 4-connected regions whose neighbouring pixels differ by at most
//! `max_step_levels` in every channel: on an 8-bit image with texture or sensor noise such regions
//! stay small, so a textured photograph is left alone, and only truly plain surfaces are fitted.
//! The fit is a least-squares plane reweighted against outliers (Huber weights, a few
//! iterations), and it replaces the segment only when at least `min_inlier_fraction` of the
//! network's estimate lies within `inlier_px` of it: a curved or two-surface segment is kept as
//! it was.
//!
//! Cost: one union-find pass over the pixels and a few passes over each large segment.

use stereodnn_core::{DisparityMap, ImageRgb};

use crate::RefineError;

/// Plane fits over the plain colour segments of the guide image (see the module's text).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SegmentPlanes {
    max_step_levels: f32,
    min_area_px: usize,
    inlier_px: f32,
    min_inlier_fraction: f32,
}

/// Reweighting rounds of the robust fit: the weights settle within a few on the synthetic sets.
const ROUNDS: usize = 10;

impl SegmentPlanes {
    /// The fit the commands use: fixed on the synthetic validation set.
    /// A step of 2 levels joins the smooth shading of a plain surface but not an 8-bit photo's
    /// noise; 500 px (about 0.7 % of a 384×192 frame) is enough pixels for three parameters.
    pub const DEFAULT: Self =
        Self { max_step_levels: 2.0, min_area_px: 500, inlier_px: 1.0, min_inlier_fraction: 0.5 };

    /// Fits over segments whose neighbours differ by at most `max_step_levels` (8-bit levels, ≥ 0)
    /// per channel and that hold at least `min_area_px` (≥ 3) valid pixels, accepted where a
    /// fraction `min_inlier_fraction` (0 to 1) of the segment's estimate lies within `inlier_px`
    /// (> 0) of the plane.
    pub fn new(
        max_step_levels: f32,
        min_area_px: usize,
        inlier_px: f32,
        min_inlier_fraction: f32,
    ) -> Result<Self, RefineError> {
        let bad = |what: String| Err(RefineError::BadSetting(format!("segment planes: {what}")));
        if !(max_step_levels.is_finite() && max_step_levels >= 0.0) {
            return bad(format!("colour step {max_step_levels}: must be ≥ 0 levels"));
        }
        if min_area_px < 3 {
            return bad(format!("minimum area {min_area_px} px: a plane needs at least 3"));
        }
        if !(inlier_px.is_finite() && inlier_px > 0.0) {
            return bad(format!("inlier distance {inlier_px} px: must be positive"));
        }
        if !(0.0..=1.0).contains(&min_inlier_fraction) {
            return bad(format!("inlier fraction {min_inlier_fraction}: must be 0 to 1"));
        }
        Ok(Self { max_step_levels, min_area_px, inlier_px, min_inlier_fraction })
    }

    /// `disparity` with each accepted segment's pixels set to its plane. Invalid pixels stay
    /// invalid and belong to no segment; `guide` is the image the map belongs to, at its size.
    pub fn apply(&self, disparity: &DisparityMap, guide: &ImageRgb) -> Result<DisparityMap, RefineError> {
        let (w, h) = (disparity.width(), disparity.height());
        if (guide.width(), guide.height()) != (w, h) {
            return Err(RefineError::BadSize(format!(
                "segment planes: disparity is {w}×{h} but its guide image is {}×{}",
                guide.width(),
                guide.height()
            )));
        }
        let valid = disparity.valid();
        let mut values = disparity.values_px().to_vec();
        for segment in self.segments(guide, valid) {
            if let Some(plane) = self.fit(&segment, &values, w) {
                for &p in &segment {
                    values[p] = plane.at(p % w, p / w);
                }
            }
        }
        DisparityMap::new(w, h, values, valid.to_vec()).map_err(|e| RefineError::BadSize(e.to_string()))
    }

    /// The pixel indices of every segment of at least `min_area_px` valid pixels.
    fn segments(&self, guide: &ImageRgb, valid: &[bool]) -> Vec<Vec<usize>> {
        let (w, h) = (guide.width(), guide.height());
        let planes = [guide.plane(0), guide.plane(1), guide.plane(2)];
        // Guide samples are in [0, 1]; the small slack keeps an 8-bit step of exactly
        // `max_step_levels` inside despite the division by 255.
        let step = (self.max_step_levels + 1e-3) / 255.0;
        let alike =
            |p: usize, q: usize| valid[p] && valid[q] && planes.iter().all(|c| (c[p] - c[q]).abs() <= step);
        let mut sets = DisjointSets::new(w * h);
        for y in 0..h {
            for x in 0..w {
                let p = y * w + x;
                if x + 1 < w && alike(p, p + 1) {
                    sets.join(p, p + 1);
                }
                if y + 1 < h && alike(p, p + w) {
                    sets.join(p, p + w);
                }
            }
        }
        // Only valid pixels join, so a set's size counts its valid pixels; the segments come in
        // the order of their first pixel.
        let mut slot = vec![usize::MAX; w * h];
        let mut segments: Vec<Vec<usize>> = Vec::new();
        for p in (0..w * h).filter(|&p| valid[p]) {
            let root = sets.root(p);
            if (sets.size[root] as usize) < self.min_area_px {
                continue;
            }
            if slot[root] == usize::MAX {
                slot[root] = segments.len();
                segments.push(Vec::with_capacity(sets.size[root] as usize));
            }
            segments[slot[root]].push(p);
        }
        segments
    }

    /// The robust plane through the estimate over `segment`, if enough of the estimate lies on it.
    fn fit(&self, segment: &[usize], values: &[f32], w: usize) -> Option<Plane> {
        // Coordinates about the segment's centre keep the normal equations well conditioned.
        let n = segment.len() as f64;
        let (cx, cy) =
            segment.iter().fold((0.0, 0.0), |(sx, sy), &p| (sx + (p % w) as f64, sy + (p / w) as f64));
        let (cx, cy) = (cx / n, cy / n);
        let point = |p: usize| ((p % w) as f64 - cx, (p / w) as f64 - cy, values[p] as f64);
        // How far the estimate at `p` lies from the centred plane `[a, b, c]`.
        let residual = |p: usize, [a, b, c]: [f64; 3]| {
            let (u, v, d) = point(p);
            (d - (a * u + b * v + c)).abs()
        };
        // The inlier distance is also the Huber scale: residuals within it count fully.
        let huber = self.inlier_px as f64;
        let mut plane: Option<[f64; 3]> = None;
        for _ in 0..ROUNDS {
            // Weighted normal equations of d ≈ a·u + b·v + c.
            let mut m = [[0.0f64; 3]; 3];
            let mut rhs = [0.0f64; 3];
            for &p in segment {
                let (u, v, d) = point(p);
                let weight = plane.map_or(1.0, |plane| {
                    let r = residual(p, plane);
                    if r <= huber {
                        1.0
                    } else {
                        huber / r
                    }
                });
                let basis = [u, v, 1.0];
                for i in 0..3 {
                    for j in 0..3 {
                        m[i][j] += weight * basis[i] * basis[j];
                    }
                    rhs[i] += weight * basis[i] * d;
                }
            }
            plane = Some(solve3(m, rhs)?);
        }
        let plane = plane?;
        let inliers = segment.iter().filter(|&&p| residual(p, plane) <= huber).count();
        let [a, b, c] = plane;
        (inliers as f64 >= self.min_inlier_fraction as f64 * n).then_some(Plane {
            a,
            b,
            c: c - a * cx - b * cy,
        })
    }
}

impl std::fmt::Display for SegmentPlanes {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "planes fitted over plain segments (colour step ≤ {} levels, ≥ {} px, {} % within {} px)",
            self.max_step_levels,
            self.min_area_px,
            self.min_inlier_fraction * 100.0,
            self.inlier_px
        )
    }
}

/// `d = a·x + b·y + c` in image pixels.
#[derive(Debug, Clone, Copy)]
struct Plane {
    a: f64,
    b: f64,
    c: f64,
}

impl Plane {
    fn at(&self, x: usize, y: usize) -> f32 {
        (self.a * x as f64 + self.b * y as f64 + self.c) as f32
    }
}

/// The solution of the 3×3 system `m · s = rhs` by Cramer's rule; `None` when `m` is singular
/// (a segment on one row or column has no slope across it).
fn solve3(m: [[f64; 3]; 3], rhs: [f64; 3]) -> Option<[f64; 3]> {
    let det = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(&m);
    let scale: f64 = m.iter().flatten().map(|v| v.abs()).fold(0.0, f64::max);
    if !d.is_finite() || d.abs() <= 1e-12 * scale.powi(3) {
        return None;
    }
    let mut out = [0.0; 3];
    for (k, slot) in out.iter_mut().enumerate() {
        let mut mk = m;
        for (row, &r) in mk.iter_mut().zip(&rhs) {
            row[k] = r;
        }
        *slot = det(&mk) / d;
    }
    Some(out)
}

/// Union-find with path halving and union by size.
struct DisjointSets {
    parent: Vec<usize>,
    size: Vec<u32>,
}

impl DisjointSets {
    fn new(n: usize) -> Self {
        Self { parent: (0..n).collect(), size: vec![1; n] }
    }

    fn root(&mut self, mut p: usize) -> usize {
        while self.parent[p] != p {
            self.parent[p] = self.parent[self.parent[p]];
            p = self.parent[p];
        }
        p
    }

    fn join(&mut self, p: usize, q: usize) {
        let (mut a, mut b) = (self.root(p), self.root(q));
        if a == b {
            return;
        }
        if self.size[a] < self.size[b] {
            std::mem::swap(&mut a, &mut b);
        }
        self.parent[b] = a;
        self.size[a] += self.size[b];
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{grey, map};

    /// A grey guide with level `level(x, y)` in 8-bit levels.
    fn guide(w: usize, h: usize, level: impl Fn(usize, usize) -> u8) -> ImageRgb {
        grey(w, h, |x, y| level(x, y) as f32 / 255.0)
    }

    /// A deterministic hash in [0, 1) per pixel, for noise and textures.
    fn hash(x: usize, y: usize) -> f32 {
        let mut s = (x as u32).wrapping_mul(73_856_093) ^ (y as u32).wrapping_mul(19_349_663);
        s ^= s >> 13;
        s = s.wrapping_mul(0x5bd1_e995);
        s ^= s >> 15;
        (s & 0xffff) as f32 / 65536.0
    }

    fn plane(x: usize, y: usize) -> f32 {
        10.0 + 0.05 * x as f32 - 0.03 * y as f32
    }

    #[test]
    fn a_plain_plane_with_blobs_off_it_is_restored() {
        let (w, h) = (64, 40);
        // Two plain regions (left: level 100 with a 1-level ramp, right: level 180); the network
        // is off by 4 px in a blob of each, and slightly noisy elsewhere.
        let img = guide(w, h, |x, _| if x < 32 { 100 + (x / 16) as u8 } else { 180 });
        let other = |_: usize, y: usize| 30.0 - 0.1 * y as f32;
        let truth = |x: usize, y: usize| if x < 32 { plane(x, y) } else { other(x, y) };
        let blob = |x: usize, y: usize| (x % 32).abs_diff(10) < 5 && y.abs_diff(20) < 6;
        let noisy =
            map(w, h, |x, y| truth(x, y) + 0.2 * (hash(x, y) - 0.5) + if blob(x, y) { 4.0 } else { 0.0 });
        let fitted = SegmentPlanes::new(2.0, 100, 1.0, 0.5).unwrap().apply(&noisy, &img).unwrap();
        for y in 0..h {
            for x in 0..w {
                let got = fitted.get(x, y).unwrap();
                // Huber weights leave each outlier a pull of 1 px: the blob biases the plane a little.
                assert!((got - truth(x, y)).abs() < 0.2, "({x}, {y}): {got} against {}", truth(x, y));
            }
        }
    }

    #[test]
    fn textured_curved_and_small_segments_are_kept() {
        let (w, h) = (48, 32);
        let noisy = map(w, h, |x, y| plane(x, y) + 2.0 * hash(x, y));
        // A texture (neighbours 3+ levels apart): no segment is large.
        let textured = guide(w, h, |x, y| if (x + y) % 2 == 0 { 90 } else { 96 });
        let fit = SegmentPlanes::DEFAULT;
        assert_eq!(fit.apply(&noisy, &textured).unwrap(), noisy);
        // One plain segment, but a curved surface: most of it is off any plane by over 1 px.
        let plain = guide(w, h, |_, _| 120);
        let curved = map(w, h, |x, _| 0.02 * (x as f32 - 24.0).powi(2));
        let fit = SegmentPlanes::new(2.0, 100, 1.0, 0.5).unwrap();
        assert_eq!(fit.apply(&curved, &plain).unwrap(), curved);
        // The same plain image below the area: kept.
        let fit = SegmentPlanes::new(2.0, w * h + 1, 1.0, 0.5).unwrap();
        assert_eq!(fit.apply(&noisy, &plain).unwrap(), noisy);
        // ... and at the area: fitted (the noise is flattened).
        let fit = SegmentPlanes::new(2.0, w * h, 1.0, 0.5).unwrap();
        assert_ne!(fit.apply(&noisy, &plain).unwrap(), noisy);
    }

    #[test]
    fn the_fit_equals_least_squares_without_outliers() {
        // With every residual within the Huber threshold, every weight is 1: ordinary least
        // squares, checked against the closed form of the normal equations solved by elimination.
        let (w, h) = (20, 15);
        let values = map(w, h, |x, y| plane(x, y) + 0.3 * (hash(x, y) - 0.5));
        let img = guide(w, h, |_, _| 50);
        let got = SegmentPlanes::new(2.0, 3, 1.0, 0.0).unwrap().apply(&values, &img).unwrap();
        let mut m = [[0.0f64; 4]; 3];
        for y in 0..h {
            for x in 0..w {
                let b = [x as f64, y as f64, 1.0];
                let d = values.get(x, y).unwrap() as f64;
                for i in 0..3 {
                    for j in 0..3 {
                        m[i][j] += b[i] * b[j];
                    }
                    m[i][3] += b[i] * d;
                }
            }
        }
        for i in 0..3 {
            for k in i + 1..3 {
                let (f, pivot) = (m[k][i] / m[i][i], m[i]);
                for (v, p) in m[k].iter_mut().zip(pivot) {
                    *v -= f * p;
                }
            }
        }
        let mut s = [0.0f64; 3];
        for i in (0..3).rev() {
            s[i] = (m[i][3] - (i + 1..3).map(|j| m[i][j] * s[j]).sum::<f64>()) / m[i][i];
        }
        for y in 0..h {
            for x in 0..w {
                let want = s[0] * x as f64 + s[1] * y as f64 + s[2];
                assert!((got.get(x, y).unwrap() as f64 - want).abs() < 1e-4, "({x}, {y})");
            }
        }
    }

    #[test]
    fn invalid_pixels_stay_invalid_and_split_nothing_they_do_not_touch() {
        let (w, h) = (30, 20);
        let img = guide(w, h, |_, _| 70);
        let values: Vec<f32> = (0..w * h).map(|i| plane(i % w, i / w) + 3.0 * hash(i % w, i / w)).collect();
        let valid: Vec<bool> = (0..w * h).map(|i| i % 11 != 0).collect();
        let noisy = DisparityMap::new(w, h, values, valid.clone()).unwrap();
        let got = SegmentPlanes::new(2.0, 100, 2.0, 0.3).unwrap().apply(&noisy, &img).unwrap();
        assert_eq!(got.valid(), &valid[..]);
        assert_ne!(got, noisy, "the plain valid pixels were fitted");
    }

    #[test]
    fn refuses_bad_settings_and_a_guide_of_another_size() {
        assert!(SegmentPlanes::new(-1.0, 500, 1.0, 0.5).is_err());
        assert!(SegmentPlanes::new(2.0, 2, 1.0, 0.5).is_err());
        assert!(SegmentPlanes::new(2.0, 500, 0.0, 0.5).is_err());
        assert!(SegmentPlanes::new(2.0, 500, 1.0, 1.5).is_err());
        let err = SegmentPlanes::DEFAULT.apply(&map(4, 3, |_, _| 1.0), &guide(5, 3, |_, _| 0)).unwrap_err();
        assert!(err.to_string().contains("4×3") && err.to_string().contains("5×3"), "{err}");
    }
}
