//! Edge-aware refinement of a disparity map: a weighted median guided by the left image.
//!
//! The network's errors sit at object edges: its 3D convolutions and upsampler blur a depth jump
//! over a few pixels, and which side of the jump a pixel lands on is decided by the cost, not by
//! the image. A weighted median whose weights fall with the colour difference to the centre pixel
//! moves each pixel to the disparity of the neighbours that look like it, so depth edges snap to
//! colour edges, while a median (unlike a mean) never invents a value between two surfaces. This
//! is the weighted-median post-filter of classical stereo pipelines (e.g. Ma et al., *Constant Time
//! Weighted Median Filtering for Stereo Matching and Beyond*, ICCV 2013), here with colour weights
//! only and a square window.
//!
//! Beyond the image the window sees the border pixels repeated (edge replication, as the
//! runtime pads its inputs), so a pixel near the border keeps more of its own column's vote.
//!
//! Cost: `(2r + 1)²` taps per pixel and a weighted quickselect over them; rows run on the rayon
//! pool.

use rayon::prelude::*;
use stereodnn_core::{DisparityMap, ImageRgb};

use crate::estimate::Vote;
use crate::RefineError;

/// A weighted median of the disparity over a `(2r + 1)²` window, each neighbour weighted by
/// `exp(−‖c_q − c_p‖² / 2σ²)` of its colour `c_q` against the centre's `c_p` (RGB, 8-bit levels).
/// With confidences ([`WeightedMedian::apply_votes`]), a tap's weight is also multiplied by its
/// map's confidence there, raised to `confidence_exponent`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WeightedMedian {
    radius_px: usize,
    sigma_color_levels: f32,
    confidence_exponent: f32,
}

impl WeightedMedian {
    /// Window half-width the commands use: fixed on the synthetic validation set among radii up to 5,
    /// the largest whose cost stays a tenth of the small network's.
    pub const DEFAULT_RADIUS_PX: usize = 5;
    /// Colour scale the commands use, in 8-bit levels (fixed with the radius).
    pub const DEFAULT_SIGMA_COLOR_LEVELS: f32 = 15.0;
    /// Exponent of the confidence in a vote's weight: of 0, 4, 8 and 16 on the synthetic sets,
    /// 8 and 16 gain a little more D1 but lose more EPE; 0 is colour only.
    pub const DEFAULT_CONFIDENCE_EXPONENT: f32 = 4.0;
    /// The filter the commands pool two estimates with unless told otherwise.
    pub const DEFAULT: Self = Self {
        radius_px: Self::DEFAULT_RADIUS_PX,
        sigma_color_levels: Self::DEFAULT_SIGMA_COLOR_LEVELS,
        confidence_exponent: Self::DEFAULT_CONFIDENCE_EXPONENT,
    };
    /// The filter the commands run over one estimate unless told otherwise: colour weights only
    /// (the confidences decide between two estimates; over one they change little).
    pub const DEFAULT_UNWEIGHTED: Self = Self { confidence_exponent: 0.0, ..Self::DEFAULT };

    /// A filter of half-width `radius_px` (≥ 1) and colour scale `sigma_color_levels` (> 0, in
    /// 8-bit levels), with colour weights only ([`WeightedMedian::with_confidence_exponent`] adds
    /// the confidences; [`WeightedMedian::DEFAULT`] has them).
    pub fn new(radius_px: usize, sigma_color_levels: f32) -> Result<Self, RefineError> {
        // A radius beyond this would gather > 10⁴ taps per pixel: a typo, not a filter.
        const MAX_RADIUS_PX: usize = 50;
        if radius_px == 0 || radius_px > MAX_RADIUS_PX {
            return Err(RefineError::BadSetting(format!(
                "weighted median radius {radius_px} px: must be 1 to {MAX_RADIUS_PX}"
            )));
        }
        if !(sigma_color_levels.is_finite() && sigma_color_levels > 0.0) {
            return Err(RefineError::BadSetting(format!(
                "weighted median colour sigma {sigma_color_levels}: must be a positive number of 8-bit levels"
            )));
        }
        Ok(Self { radius_px, sigma_color_levels, confidence_exponent: 0.0 })
    }

    /// The same filter with confidence exponent `exponent` (0 to 64; 0 ignores confidences).
    pub fn with_confidence_exponent(self, exponent: f32) -> Result<Self, RefineError> {
        const MAX_EXPONENT: f32 = 64.0;
        if !(exponent.is_finite() && (0.0..=MAX_EXPONENT).contains(&exponent)) {
            return Err(RefineError::BadSetting(format!(
                "weighted median confidence exponent {exponent}: must be 0 to {MAX_EXPONENT}"
            )));
        }
        Ok(Self { confidence_exponent: exponent, ..self })
    }

    /// Exponent of the confidence in a vote's weight.
    pub fn confidence_exponent(&self) -> f32 {
        self.confidence_exponent
    }

    /// Window half-width in pixels.
    pub fn radius_px(&self) -> usize {
        self.radius_px
    }

    /// Colour scale in 8-bit levels.
    pub fn sigma_color_levels(&self) -> f32 {
        self.sigma_color_levels
    }

    /// The filtered map. Invalid pixels stay invalid and cast no vote; `guide` is the
    /// image `disparity` belongs to (the left image for a left disparity), at the same size.
    pub fn apply(&self, disparity: &DisparityMap, guide: &ImageRgb) -> Result<DisparityMap, RefineError> {
        self.apply_pooled(&[disparity], guide)
    }

    /// One map from several estimates of the same view's disparity: each window holds the votes of
    /// every map, a tap's colour weight the same in each. Where the estimates disagree, the side
    /// that the neighbours of the centre's colour (and the other estimate) support wins, rather than
    /// a mean of the two that lies on neither surface. A pixel is valid where any map is; `maps` is
    /// not empty and every map and `guide` have one size.
    pub fn apply_pooled(
        &self,
        maps: &[&DisparityMap],
        guide: &ImageRgb,
    ) -> Result<DisparityMap, RefineError> {
        let votes: Vec<Vote> = maps.iter().map(|&disparity| Vote { disparity, confidence: None }).collect();
        self.apply_votes(&votes, guide)
    }

    /// [`WeightedMedian::apply_pooled`] with each map's votes also weighted by its confidence
    /// raised to the filter's exponent: where the network was unsure (occlusions, plain regions,
    /// the side of an edge it blurred) the surer neighbours and the other estimate outvote it.
    pub fn apply_votes(&self, votes: &[Vote], guide: &ImageRgb) -> Result<DisparityMap, RefineError> {
        let Some(first) = votes.first() else {
            return Err(RefineError::BadSetting("weighted median: no disparity map to filter".into()));
        };
        let (w, h) = (first.disparity.width(), first.disparity.height());
        for (i, m) in votes.iter().map(|v| v.disparity).enumerate() {
            if (m.width(), m.height()) != (w, h) {
                return Err(RefineError::BadSize(format!(
                    "weighted median: disparity map {i} is {}×{} but map 0 is {w}×{h}",
                    m.width(),
                    m.height()
                )));
            }
        }
        if (guide.width(), guide.height()) != (w, h) {
            return Err(RefineError::BadSize(format!(
                "weighted median: disparity is {w}×{h} but its guide image is {}×{}",
                guide.width(),
                guide.height()
            )));
        }
        for (i, v) in votes.iter().enumerate() {
            if let Some(c) = v.confidence.filter(|c| c.len() != w * h) {
                return Err(RefineError::BadSize(format!(
                    "weighted median: confidence {i} has {} values for a {w}×{h} map",
                    c.len()
                )));
            }
        }
        // Each map's confidence factor, once per pixel rather than per tap; exactly 1 without one,
        // so that colour-only filtering is unchanged to the bit.
        let factors: Vec<Option<Vec<f32>>> = votes
            .iter()
            .map(|v| {
                v.confidence
                    .filter(|_| self.confidence_exponent > 0.0)
                    .map(|c| c.iter().map(|&q| q.clamp(0.0, 1.0).powf(self.confidence_exponent)).collect())
            })
            .collect();
        // Guide samples are in [0, 1]: the scale goes into the same unit.
        let sigma = self.sigma_color_levels / 255.0;
        let neg_inv_two_sigma_sq = -1.0 / (2.0 * sigma * sigma);
        let planes = [guide.plane(0), guide.plane(1), guide.plane(2)];
        let sources: Vec<Source> = votes
            .iter()
            .zip(&factors)
            .map(|(v, f)| Source {
                values: v.disparity.values_px(),
                valid: v.disparity.valid(),
                factor: f.as_deref(),
            })
            .collect();
        let valid: Vec<bool> = (0..w * h).map(|p| sources.iter().any(|s| s.valid[p])).collect();
        let r = self.radius_px;
        let mut out = vec![0.0f32; w * h];
        out.par_chunks_mut(w).enumerate().for_each_init(
            || Vec::with_capacity((2 * r + 1) * (2 * r + 1) * sources.len()),
            |taps: &mut Vec<(f32, f32)>, (y, row)| {
                let clamp = |v: usize, len: usize| v.saturating_sub(r).min(len - 1);
                for (x, slot) in row.iter_mut().enumerate() {
                    let p = y * w + x;
                    if !valid[p] {
                        continue;
                    }
                    let centre = [planes[0][p], planes[1][p], planes[2][p]];
                    taps.clear();
                    for wy in y..=y + 2 * r {
                        let qy = clamp(wy, h);
                        for wx in x..=x + 2 * r {
                            let q = qy * w + clamp(wx, w);
                            if !valid[q] {
                                continue;
                            }
                            let dist_sq: f32 = (0..3).map(|c| (planes[c][q] - centre[c]).powi(2)).sum();
                            let weight = (dist_sq * neg_inv_two_sigma_sq).exp();
                            for s in &sources {
                                if s.valid[q] {
                                    taps.push((s.values[q], s.factor.map_or(weight, |f| weight * f[q])));
                                }
                            }
                        }
                    }
                    *slot = weighted_median(taps);
                }
            },
        );
        DisparityMap::new(w, h, out, valid).map_err(|e| RefineError::BadSize(e.to_string()))
    }
}

/// One map's votes: its values, where it has them, and its confidence factors (if any).
struct Source<'a> {
    values: &'a [f32],
    valid: &'a [bool],
    factor: Option<&'a [f32]>,
}

impl std::fmt::Display for WeightedMedian {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "weighted median (radius {} px, colour sigma {} levels",
            self.radius_px, self.sigma_color_levels
        )?;
        if self.confidence_exponent > 0.0 {
            write!(f, ", votes × confidence^{}", self.confidence_exponent)?;
        }
        write!(f, ")")
    }
}

/// The smallest tap value whose cumulative weight, in value order, reaches half the total, by a
/// weighted quickselect: expected linear time where a sort of the window is `n log n` (and smooth
/// maps put the whole window in a few px, so value bins would not split it). `taps` is not empty
/// (the centre is always a tap) and is reordered.
fn weighted_median(taps: &mut [(f32, f32)]) -> f32 {
    let half = taps.iter().map(|t| t.1).sum::<f32>() / 2.0;
    let (mut lo, mut hi) = (0, taps.len());
    // Weight of the taps known to lie below `taps[lo..hi]` in value.
    let mut below = 0.0;
    while hi - lo > 8 {
        let part = &mut taps[lo..hi];
        let pivot = median_of_three(part[0].0, part[part.len() / 2].0, part[part.len() - 1].0);
        // Three-way partition: [< pivot][== pivot][> pivot].
        let (mut lt, mut i, mut gt) = (0, 0, part.len());
        while i < gt {
            if part[i].0 < pivot {
                part.swap(lt, i);
                lt += 1;
                i += 1;
            } else if part[i].0 > pivot {
                gt -= 1;
                part.swap(i, gt);
            } else {
                i += 1;
            }
        }
        let less: f32 = part[..lt].iter().map(|t| t.1).sum();
        let equal: f32 = part[lt..gt].iter().map(|t| t.1).sum();
        if below + less >= half {
            hi = lo + lt;
        } else if below + less + equal >= half {
            return pivot;
        } else {
            below += less + equal;
            lo += gt;
        }
    }
    let rest = &mut taps[lo..hi];
    rest.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
    let mut cumulative = below;
    for &(value, weight) in rest.iter() {
        cumulative += weight;
        if cumulative >= half {
            return value;
        }
    }
    // Rounding can leave the running sum a hair below half the total: the largest value left.
    if let Some(&(value, _)) = rest.last() {
        return value;
    }
    taps.iter().map(|t| t.0).fold(f32::NEG_INFINITY, f32::max)
}

fn median_of_three(a: f32, b: f32, c: f32) -> f32 {
    a.max(b).min(a.min(b).max(c))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimate::Estimate;
    use crate::testutil::{grey, map};

    /// The filter written as its definition: every window pixel with its weight, sorted, walked.
    /// Outside the image, the nearest border pixel stands in.
    /// Several maps pool their votes: each window pixel of each map is a tap.
    fn naive(maps: &[&DisparityMap], guide: &ImageRgb, r: usize, sigma_levels: f32) -> Vec<Option<f32>> {
        naive_votes(maps, &vec![None; maps.len()], 0.0, guide, r, sigma_levels)
    }

    /// [`naive`] with map `k`'s taps also weighted by `confidences[k]^exponent` at the tap.
    fn naive_votes(
        maps: &[&DisparityMap],
        confidences: &[Option<Vec<f32>>],
        exponent: f64,
        guide: &ImageRgb,
        r: usize,
        sigma_levels: f32,
    ) -> Vec<Option<f32>> {
        let (w, h) = (maps[0].width(), maps[0].height());
        let s = sigma_levels / 255.0;
        let mut out = vec![None; w * h];
        for y in 0..h {
            for x in 0..w {
                if maps.iter().all(|d| d.get(x, y).is_none()) {
                    continue;
                }
                let mut taps = Vec::new();
                let (ri, wi, hi) = (r as isize, w as isize, h as isize);
                for (d, conf) in maps.iter().zip(confidences) {
                    for wy in y as isize - ri..=y as isize + ri {
                        for wx in x as isize - ri..=x as isize + ri {
                            let (qx, qy) = (wx.clamp(0, wi - 1) as usize, wy.clamp(0, hi - 1) as usize);
                            if let Some(v) = d.get(qx, qy) {
                                let dist: f64 = (0..3)
                                    .map(|c| {
                                        (guide.get(c, qx, qy) as f64 - guide.get(c, x, y) as f64).powi(2)
                                    })
                                    .sum();
                                let trust =
                                    conf.as_ref().map_or(1.0, |c| (c[qy * w + qx] as f64).powf(exponent));
                                taps.push((v as f64, trust * (-dist / (2.0 * (s as f64).powi(2))).exp()));
                            }
                        }
                    }
                }
                taps.sort_by(|a, b| a.0.total_cmp(&b.0));
                let total: f64 = taps.iter().map(|t| t.1).sum();
                let mut acc = 0.0;
                let pick = taps.iter().find(|t| {
                    acc += t.1;
                    acc >= total / 2.0
                });
                out[y * w + x] = pick.or(taps.last()).map(|t| t.0 as f32);
            }
        }
        out
    }

    /// A random image and `n` random maps of 23×17, map `k` with holes at `i % 7 == 3 + k`.
    fn random_case(n: usize) -> (ImageRgb, Vec<DisparityMap>) {
        let (w, h) = (23, 17);
        let mut state = 12345u32;
        let mut next = move || {
            state = state.wrapping_mul(1_103_515_245).wrapping_add(12345);
            (state >> 8) as f32 / (1u32 << 24) as f32
        };
        let mut img = ImageRgb::filled(w, h, [0.0; 3]).unwrap();
        for v in img.data_mut() {
            *v = next();
        }
        let maps = (0..n)
            .map(|k| {
                let values: Vec<f32> = (0..w * h).map(|_| 40.0 * next()).collect();
                let valid: Vec<bool> = (0..w * h).map(|i| i % 7 != 3 + k).collect();
                DisparityMap::new(w, h, values, valid).unwrap()
            })
            .collect();
        (img, maps)
    }

    #[test]
    fn matches_the_definition_on_a_random_map_with_holes() {
        let (img, maps) = random_case(1);
        let filter = WeightedMedian::new(3, 40.0).unwrap();
        let got = filter.apply(&maps[0], &img).unwrap();
        let want = naive(&[&maps[0]], &img, 3, 40.0);
        for y in 0..img.height() {
            for x in 0..img.width() {
                assert_eq!(got.get(x, y), want[y * img.width() + x], "pixel ({x}, {y})");
            }
        }
    }

    #[test]
    fn confidence_votes_match_the_definition() {
        let (img, maps) = random_case(2);
        let refs: Vec<&DisparityMap> = maps.iter().collect();
        let n = img.width() * img.height();
        // Map 0 unsure on the left half, map 1 on the right: each side's winner changes.
        let conf: Vec<Vec<f32>> = (0..2)
            .map(|k| {
                (0..n)
                    .map(|i| if ((i % img.width()) < img.width() / 2) == (k == 0) { 0.2 } else { 0.9 })
                    .collect()
            })
            .collect();
        let filter = WeightedMedian::new(3, 40.0).unwrap().with_confidence_exponent(4.0).unwrap();
        let votes: Vec<Vote> =
            refs.iter().zip(&conf).map(|(&disparity, c)| Vote { disparity, confidence: Some(c) }).collect();
        let got = filter.apply_votes(&votes, &img).unwrap();
        let want = naive_votes(&refs, &[Some(conf[0].clone()), Some(conf[1].clone())], 4.0, &img, 3, 40.0);
        let mut mismatched = 0;
        for y in 0..img.height() {
            for x in 0..img.width() {
                // f32 weights against f64 ones: a tie within rounding may pick the neighbouring tap.
                mismatched += usize::from(got.get(x, y) != want[y * img.width() + x]);
            }
        }
        assert!(mismatched <= n / 100, "{mismatched} of {n} pixels differ from the definition");
        assert_ne!(got, filter.apply_pooled(&refs, &img).unwrap(), "the confidences changed nothing");
        // Without confidences, or at exponent 0, the votes are the colour-only filter, bit for bit.
        let none: Vec<Vote> = refs.iter().map(|&disparity| Vote { disparity, confidence: None }).collect();
        assert_eq!(filter.apply_votes(&none, &img).unwrap(), filter.apply_pooled(&refs, &img).unwrap());
        let flat = filter.with_confidence_exponent(0.0).unwrap();
        assert_eq!(flat.apply_votes(&votes, &img).unwrap(), flat.apply_pooled(&refs, &img).unwrap());
        assert!(
            filter.with_confidence_exponent(-1.0).is_err()
                && filter.with_confidence_exponent(f32::NAN).is_err()
        );
        let short = [Vote { disparity: refs[0], confidence: Some(&conf[0][1..]) }];
        assert!(filter.apply_votes(&short, &img).is_err());
    }

    #[test]
    fn pooled_maps_match_the_definition() {
        let (img, maps) = random_case(2);
        let refs: Vec<&DisparityMap> = maps.iter().collect();
        let filter = WeightedMedian::new(3, 40.0).unwrap();
        let got = filter.apply_pooled(&refs, &img).unwrap();
        let want = naive(&refs, &img, 3, 40.0);
        for y in 0..img.height() {
            for x in 0..img.width() {
                assert_eq!(got.get(x, y), want[y * img.width() + x], "pixel ({x}, {y})");
            }
        }
        // The holes differ, so every pixel has a vote, and pooling is not the first map's filter.
        assert_eq!(got.valid_count(), img.width() * img.height());
        assert_ne!(got, filter.apply(&maps[0], &img).unwrap());
    }

    #[test]
    fn pooling_sides_with_the_estimate_that_the_neighbours_support() {
        // Two estimates of a depth edge at the colour edge x = 10: one fattens the near side to
        // x = 12, the other erodes it to x = 8. Pooled, each pixel's like-coloured neighbours
        // outvote the wrong estimate.
        let (w, h) = (24, 9);
        let img = grey(w, h, |x, _| if x < 10 { 0.2 } else { 0.8 });
        let fat = map(w, h, |x, _| if x < 12 { 30.0 } else { 10.0 });
        let thin = map(w, h, |x, _| if x < 8 { 30.0 } else { 10.0 });
        let out = WeightedMedian::DEFAULT.apply_pooled(&[&fat, &thin], &img).unwrap();
        for y in 0..h {
            for x in 0..w {
                let want = if x < 10 { 30.0 } else { 10.0 };
                assert_eq!(out.get(x, y), Some(want), "pixel ({x}, {y})");
            }
        }
    }

    #[test]
    fn quickselect_equals_a_sorted_walk_with_ties() {
        // Integer weights keep every partial sum exact, so the two must agree bit for bit.
        let mut state = 99u32;
        let mut next = move |n: u32| {
            state = state.wrapping_mul(1_103_515_245).wrapping_add(12345);
            (state >> 16) % n
        };
        for case in 0..2000 {
            let len = 1 + next(130) as usize;
            let levels = 1 + next(if case % 2 == 0 { 4 } else { 1000 });
            let mut taps: Vec<(f32, f32)> =
                (0..len).map(|_| (next(levels) as f32 * 0.5, 1.0 + next(5) as f32)).collect();
            let mut sorted = taps.clone();
            sorted.sort_by(|a, b| a.0.total_cmp(&b.0));
            let half = sorted.iter().map(|t| t.1).sum::<f32>() / 2.0;
            let mut acc = 0.0;
            let want = sorted.iter().find(|t| {
                acc += t.1;
                acc >= half
            });
            assert_eq!(weighted_median(&mut taps), want.unwrap().0, "case {case}: {sorted:?}");
        }
    }

    #[test]
    fn a_blurred_depth_edge_snaps_to_the_colour_edge() {
        // Image edge at x = 10; the disparity's edge sits 2 px off, at x = 12.
        let (w, h) = (24, 9);
        let img = grey(w, h, |x, _| if x < 10 { 0.2 } else { 0.8 });
        let d = map(w, h, |x, _| if x < 12 { 30.0 } else { 10.0 });
        let out = WeightedMedian::DEFAULT.apply(&d, &img).unwrap();
        for y in 0..h {
            for x in 0..w {
                let want = if x < 10 { 30.0 } else { 10.0 };
                assert_eq!(out.get(x, y), Some(want), "pixel ({x}, {y})");
            }
        }
    }

    #[test]
    fn an_isolated_outlier_is_removed_and_flat_maps_are_kept() {
        let (w, h) = (15, 15);
        let img = grey(w, h, |_, _| 0.5);
        let d = map(w, h, |x, y| if (x, y) == (7, 7) { 60.0 } else { 12.5 });
        let out = WeightedMedian::new(2, 15.0).unwrap().apply(&d, &img).unwrap();
        assert!(out.values_px().iter().all(|&v| v == 12.5));
    }

    #[test]
    fn invalid_pixels_stay_invalid_and_do_not_vote() {
        let (w, h) = (9, 9);
        let img = grey(w, h, |_, _| 0.5);
        // Most of the window is invalid with a large value underneath: it must not count.
        let valid: Vec<bool> = (0..w * h).map(|i| i % w < 3).collect();
        let values: Vec<f32> = (0..w * h).map(|i| if i % w < 3 { 5.0 } else { 50.0 }).collect();
        let d = DisparityMap::new(w, h, values, valid).unwrap();
        let out = WeightedMedian::new(4, 15.0).unwrap().apply(&d, &img).unwrap();
        for y in 0..h {
            for x in 0..w {
                assert_eq!(out.get(x, y), if x < 3 { Some(5.0) } else { None });
            }
        }
    }

    #[test]
    fn refuses_bad_settings_and_a_guide_of_another_size() {
        assert!(WeightedMedian::new(0, 15.0).is_err());
        assert!(WeightedMedian::new(51, 15.0).is_err());
        assert!(WeightedMedian::new(3, 0.0).is_err());
        assert!(WeightedMedian::new(3, f32::NAN).is_err());
        let err = WeightedMedian::DEFAULT.apply(&map(8, 6, |_, _| 1.0), &grey(8, 5, |_, _| 0.0)).unwrap_err();
        assert!(err.to_string().contains("8×6") && err.to_string().contains("8×5"), "{err}");
        let (a, b) = (map(8, 6, |_, _| 1.0), map(7, 6, |_, _| 1.0));
        let err = WeightedMedian::DEFAULT.apply_pooled(&[&a, &b], &grey(8, 6, |_, _| 0.0)).unwrap_err();
        assert!(err.to_string().contains("map 1 is 7×6"), "{err}");
        assert!(WeightedMedian::DEFAULT.apply_pooled(&[], &grey(8, 6, |_, _| 0.0)).is_err());
    }

    #[test]
    fn a_mirrored_estimate_reverses_each_row_of_the_map_and_its_confidence() {
        let (w, h) = (5, 3);
        let confidence: Vec<f32> = (0..w * h).map(|i| i as f32 / 100.0).collect();
        let e = Estimate { disparity: map(w, h, |x, y| (10 * y + x) as f32), confidence: Some(confidence) };
        let m = e.clone().mirrored();
        let c = m.confidence.as_deref().unwrap();
        for y in 0..h {
            for x in 0..w {
                assert_eq!(m.disparity.get(x, y), e.disparity.get(w - 1 - x, y));
                assert_eq!(c[y * w + x], ((y * w + w - 1 - x) as f32) / 100.0);
            }
        }
        assert_eq!(m.mirrored(), e);
        let plain = Estimate { disparity: map(w, h, |x, _| x as f32), confidence: None };
        assert_eq!(plain.clone().mirrored().vote().confidence, None);
        assert_eq!(plain.clone().mirrored().mirrored(), plain);
    }
}
