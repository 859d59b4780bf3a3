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
//! Cost: `(2r + 1)²` taps per pixel, each a colour weight (vectorised, no `exp` call), then the
//! median selected by vector passes over the window's taps, which lie contiguous in a row's
//! strip: one pass sums the weight up to a key and finds the nearest keys on either side, and the
//! search starts from the left neighbour's median, which is the median here or a few taps away
//! in value order (about 1 to 3 passes on the product's maps, more on noisy ones); rows run on
//! the rayon pool, each task's rows in order, so that the strip is a ring of window rows and a
//! row writes one new row of it rather than `2r + 1`. About 0.16 µs per pixel and core at
//! radius 5 with one map and its confidence, 0.23 µs with two (AVX-512; AVX2 about 1.4×
//! that), before the ring (which saves 18 % on `bench_refine`'s map). The result is the definition's
//! to float rounding: a value differs only where the weight below it is within rounding of half
//! the total (a tie).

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
    /// Window half-width the commands use. On the six real validation pairs (docs/RESULTS.md) radii
    /// 2 to 5 give mean D1 within 0.1 points of each other (3.41, 3.37, 3.36, 3.35 %); 2 makes the
    /// worst pair worse, so by the rule time decides, and 3 has 49 taps where 5 has 121.
    pub const DEFAULT_RADIUS_PX: usize = 3;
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
        self.apply_votes_with(votes, guide, row_filter_for_this_cpu())
    }

    /// [`WeightedMedian::apply_votes`] with each row filtered by `row_filter` (the tests pick
    /// each form).
    fn apply_votes_with(
        &self,
        votes: &[Vote],
        guide: &ImageRgb,
        row_filter: RowFilter,
    ) -> Result<DisparityMap, RefineError> {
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
        // so that colour-only filtering is unchanged to the bit. A NaN confidence casts no vote.
        let factors: Vec<Option<Vec<f32>>> =
            votes
                .iter()
                .map(|v| {
                    v.confidence.filter(|_| self.confidence_exponent > 0.0).map(|c| {
                        c.iter()
                            .map(|&q| {
                                if q.is_nan() {
                                    0.0
                                } else {
                                    q.clamp(0.0, 1.0).powf(self.confidence_exponent)
                                }
                            })
                            .collect()
                    })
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
        let inputs = Inputs { sources: &sources, planes, valid: &valid, w, h, r, neg_inv_two_sigma_sq };
        let mut out = vec![0.0f32; w * h];
        out.par_chunks_mut(w).enumerate().for_each_init(
            || RowScratch::new(&inputs),
            |scratch, (y, row)| row_filter(scratch, &inputs, y, row),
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

/// What every row of one filtering reads.
struct Inputs<'a> {
    sources: &'a [Source<'a>],
    planes: [&'a [f32]; 3],
    /// Where any map is valid: the pixels filtered.
    valid: &'a [bool],
    w: usize,
    h: usize,
    r: usize,
    /// `−1 / 2σ²`, σ in the guide's unit.
    neg_inv_two_sigma_sq: f32,
}

/// Lanes of the passes over a window's taps. Every form sums in this many running sums, in the
/// same order, whatever the width of the CPU's vectors: the forms give the same bits.
const LANES: usize = 16;

/// A disparity as an `i32` of the same order (that of [`f32::total_cmp`]): negative floats order
/// in reverse of their bits, so their 31 low bits are flipped. Integer keys make each comparison
/// of a pass one vector compare. A NaN, which no valid disparity should be, is made the positive
/// quiet NaN, so no key is [`NO_TAP_ABOVE`] or [`NO_TAP_BELOW`].
fn key(value: f32) -> i32 {
    let bits = if value.is_nan() { f32::NAN.to_bits() } else { value.to_bits() } as i32;
    bits ^ ((bits >> 31) as u32 >> 1) as i32
}

/// The disparity of `key`, bit for bit (the map is its own inverse).
fn key_value(key: i32) -> f32 {
    f32::from_bits((key ^ ((key >> 31) as u32 >> 1) as i32) as u32)
}

/// Above every key: an invalid tap's, and "no tap above" in a pass.
const NO_TAP_ABOVE: i32 = i32::MAX;
/// Below every key: "no tap below" in a pass.
const NO_TAP_BELOW: i32 = i32::MIN;

/// A rayon task's buffers for filtering one row: the window's rows of the guide, of each map's
/// keys and of its confidence factors gathered column-major into a strip, so that each pixel's
/// `(2r + 1)²` taps are one contiguous run per map, which the passes read as whole vectors.
struct RowScratch {
    /// Slots per strip: `(w + 2r) · (2r + 1)`, then up to a vector of padding, so that a window
    /// read as whole vectors stays inside.
    slots: usize,
    /// Guide channels over the strip, slot `X · (2r + 1) + (y + dy) mod (2r + 1)` (`X` the
    /// column in the image padded by `r` on each side, `dy` the row in the window of row `y`).
    colour: [Vec<f32>; 3],
    /// Each map's keys over the strip (map `m` at `m · slots`), [`NO_TAP_ABOVE`] where it is
    /// invalid.
    keys: Vec<i32>,
    /// Each map's vote factor over the strip (the keys' layout): its confidence factor (1 without
    /// one), 0 where the map is invalid.
    factor: Vec<f32>,
    /// The colour weight of each window tap, then its weight per map (map `m` at `m · padded`):
    /// the window padded to whole vectors, the padding weighing 0.
    colour_weight: Vec<f32>,
    weight: Vec<f32>,
    /// The image row whose window the strip holds (rayon hands a task's rows over in order, so
    /// the next row usually needs one new window row).
    filled_row: Option<usize>,
}

/// `(2r + 1)²` rounded up to whole vectors of [`LANES`].
fn padded_window(r: usize) -> usize {
    (2 * r + 1).pow(2).div_ceil(LANES) * LANES
}

impl RowScratch {
    fn new(inputs: &Inputs) -> Self {
        let (k, maps) = (2 * inputs.r + 1, inputs.sources.len());
        let padded = padded_window(inputs.r);
        let slots = (inputs.w + k - 1) * k + (padded - k * k);
        Self {
            slots,
            colour: std::array::from_fn(|_| vec![0.0; slots]),
            keys: vec![NO_TAP_ABOVE; slots * maps],
            factor: vec![0.0; slots * maps],
            colour_weight: vec![0.0; padded],
            weight: vec![0.0; padded * maps],
            filled_row: None,
        }
    }
}

/// Filters row `y` into `row` (pixels invalid in every map are left as they are).
type RowFilter = fn(&mut RowScratch, &Inputs, usize, &mut [f32]);

/// [`filter_row`] in the widest form the CPU runs, chosen once per filtering.
fn row_filter_for_this_cpu() -> RowFilter {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F, the one feature `filter_row_avx512` is compiled for.
            return |scratch, inputs, y, row| unsafe { filter_row_avx512(scratch, inputs, y, row) };
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, the one feature `filter_row_avx2` is compiled for.
            return |scratch, inputs, y, row| unsafe { filter_row_avx2(scratch, inputs, y, row) };
        }
    }
    filter_row
}

/// [`filter_row`] compiled for AVX2: 8 lanes a vector rather than SSE2's 4.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn filter_row_avx2(scratch: &mut RowScratch, inputs: &Inputs, y: usize, row: &mut [f32]) {
    filter_row(scratch, inputs, y, row)
}

/// [`filter_row`] compiled for AVX-512: 16 lanes, one vector per step of a pass.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn filter_row_avx512(scratch: &mut RowScratch, inputs: &Inputs, y: usize, row: &mut [f32]) {
    filter_row(scratch, inputs, y, row)
}

/// Filters row `y` into `row` (pixels invalid in every map are left as they are).
///
/// Cost per pixel: `(2r + 1)²` colour weights and their products with each map's factors, then
/// the selection of the median by passes over the window's taps ([`select_median`]), starting
/// from the left neighbour's median, which is usually the median here too or next to it in value
/// order; and the strip, `(2r + 1)` slots per pixel and map, once per row. The forms differ only
/// in the width of the vectors the compiler uses (Rust never fuses a multiply and an add on its
/// own), so they give the same bits.
#[inline(always)]
fn filter_row(scratch: &mut RowScratch, inputs: &Inputs, y: usize, row: &mut [f32]) {
    let &Inputs { sources, planes, valid, w, h, r, neg_inv_two_sigma_sq } = inputs;
    let k = 2 * r + 1;
    let (n, padded, slots) = (k * k, padded_window(r), scratch.slots);
    // Padded column or window row to image index: edge replication.
    let clamp = |v: usize, len: usize| v.saturating_sub(r).min(len - 1);
    // Row by row of the window, so that the image is read along its rows: each row padded by
    // its border pixels (edge replication) and written down the slots of its ring position
    // `(y + dy) mod k`. The strip is a ring of the window's rows: after row `y − 1` the rows
    // `dy < 2r` are already there (each at its position), and only the new bottom row is
    // written, in the slots the old top row leaves. A window's taps are the same set whatever
    // the ring's turn; only the order of the sums over them changes, within float rounding.
    let columns = || std::iter::repeat_n(0, r).chain(0..w).chain(std::iter::repeat_n(w - 1, r));
    let continues = y > 0 && scratch.filled_row == Some(y - 1);
    for dy in if continues { k - 1..k } else { 0..k } {
        let line = clamp(y + dy, h) * w..(clamp(y + dy, h) + 1) * w;
        let ring = (y + dy) % k;
        for (c, plane) in planes.iter().enumerate() {
            let src = &plane[line.clone()];
            for (dst, x) in scratch.colour[c][ring..].iter_mut().step_by(k).zip(columns()) {
                *dst = src[x];
            }
        }
        for (m, s) in sources.iter().enumerate() {
            let (values, valid) = (&s.values[line.clone()], &s.valid[line.clone()]);
            let factor = s.factor.map(|f| &f[line.clone()]);
            let keys = scratch.keys[m * slots + ring..].iter_mut().step_by(k);
            let factors = scratch.factor[m * slots + ring..].iter_mut().step_by(k);
            for ((key_slot, factor_slot), x) in keys.zip(factors).zip(columns()) {
                (*key_slot, *factor_slot) = if valid[x] {
                    (key(values[x]), factor.map_or(1.0, |f| f[x]))
                } else {
                    (NO_TAP_ABOVE, 0.0)
                };
            }
        }
    }
    scratch.filled_row = Some(y);
    let mut pivot = None;
    for (x, out) in row.iter_mut().enumerate() {
        let p = y * w + x;
        if !valid[p] {
            continue;
        }
        // The window of `x` spans padded columns `x ..= x + 2r`, slots `x · k ..`.
        let window = x * k..x * k + padded;
        let centre = [planes[0][p], planes[1][p], planes[2][p]];
        let colour = &scratch.colour;
        colour_weights(
            [&colour[0][window.clone()], &colour[1][window.clone()], &colour[2][window.clone()]],
            centre,
            neg_inv_two_sigma_sq,
            &mut scratch.colour_weight,
        );
        // The padding belongs to the next columns: it must not vote.
        scratch.colour_weight[n..].fill(0.0);
        for (m, weight) in scratch.weight.chunks_exact_mut(padded).enumerate() {
            let factor = &scratch.factor[m * slots..][window.clone()];
            for ((wt, &cw), &f) in weight.iter_mut().zip(&scratch.colour_weight).zip(factor) {
                *wt = cw * f;
            }
        }
        let taps = Taps { keys: &scratch.keys, start: x * k, stride: slots, len: n, weight: &scratch.weight };
        // The first median of the row starts from the centre's own value.
        let start =
            pivot.unwrap_or_else(|| sources.iter().find(|s| s.valid[p]).map_or(0, |s| key(s.values[p])));
        let median = select_median(&taps, start);
        *out = key_value(median);
        pivot = Some(median);
    }
}

/// `exp(−‖c − centre‖² / 2σ²)` of each tap's colour `c` (`colour[channel][tap]`) into `out`, the
/// squared distance summed in the order of the definition and the exponential by
/// [`exp_nonpositive`]: vectorised, 4 taps a step with SSE2 (every x86-64), 8 with AVX2, 16 with
/// AVX-512.
#[inline(always)]
fn colour_weights(colour: [&[f32]; 3], centre: [f32; 3], neg_inv_two_sigma_sq: f32, out: &mut [f32]) {
    let [cr, cg, cb] = colour.map(|c| c.as_chunks::<LANES>().0);
    for (((cw, r), g), b) in out.as_chunks_mut::<LANES>().0.iter_mut().zip(cr).zip(cg).zip(cb) {
        for l in 0..LANES {
            let (dr, dg, db) = (r[l] - centre[0], g[l] - centre[1], b[l] - centre[2]);
            let dist_sq = dr * dr + dg * dg + db * db;
            cw[l] = exp_nonpositive(dist_sq * neg_inv_two_sigma_sq);
        }
    }
}

/// `e^x` for `x ≤ 0`, within 2 ulp of [`f32::exp`] where that is a normal number, and 0 where it is
/// not (`x` < −87.5; such a weight is 10⁻³⁸ of the centre's). Unlike the libm call it is inlined,
/// so the loop of a window's colour weights vectorises, and it has no slow path for underflow.
/// Cost: about 15 vector operations per 4, 8 or 16 taps.
#[inline(always)]
fn exp_nonpositive(x: f32) -> f32 {
    // e^x = 2^n · e^f with n = round(x / ln 2) and f = x − n ln 2 in [−ln 2 / 2, ln 2 / 2]; ln 2 in
    // two parts (Cody–Waite) so that n ln 2 is exact in its high part.
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    // Adding and removing 1.5 · 2²³ rounds to the nearest integer (|x / ln 2| < 2²²) with plain
    // adds, which vectorise on every x86-64 (`round` needs SSE4.1).
    const ROUND: f32 = 12_582_912.0;
    let shifted = x * std::f32::consts::LOG2_E + ROUND;
    let n = shifted - ROUND;
    let f = (x - n * LN2_HI) - n * LN2_LO;
    // Taylor series to f⁷: the first term left out is below 6·10⁻⁹, a tenth of an ulp.
    let p = 1.0
        + f * (1.0
            + f * (1.0 / 2.0
                + f * (1.0 / 6.0
                    + f * (1.0 / 24.0 + f * (1.0 / 120.0 + f * (1.0 / 720.0 + f * (1.0 / 5040.0)))))));
    // 2^n from its exponent bits: n ≥ −126 for x ≥ −87.5, a normal number. The integer n is in the
    // low bits of `shifted` (whose exponent is that of 2²³): read there rather than by a float to
    // integer conversion, whose saturation the compiler does not vectorise. Below −87.5 the bits
    // are garbage and the result is replaced by 0.
    let n_int = shifted.to_bits().wrapping_sub(ROUND.to_bits());
    let scale = f32::from_bits(n_int.wrapping_add(127) << 23);
    if x >= -87.5 {
        p * scale
    } else {
        0.0
    }
}

/// A window's taps: map `m`'s keys at `keys[m · stride + start ..]`, its weights at
/// `weight[m · padded ..]`, `padded` the window's `len` taps rounded up to whole vectors (the
/// keys there are anything, the weights 0).
struct Taps<'a> {
    keys: &'a [i32],
    start: usize,
    stride: usize,
    len: usize,
    weight: &'a [f32],
}

impl Taps<'_> {
    /// Map `m`'s keys and weights, vector by vector.
    #[inline(always)]
    fn map(&self, m: usize) -> (&[[i32; LANES]], &[[f32; LANES]]) {
        let padded = self.len.div_ceil(LANES) * LANES;
        let keys = &self.keys[m * self.stride + self.start..][..padded];
        let weight = &self.weight[m * padded..][..padded];
        (keys.as_chunks::<LANES>().0, weight.as_chunks::<LANES>().0)
    }

    fn maps(&self) -> usize {
        self.weight.len() / (self.len.div_ceil(LANES) * LANES)
    }
}

/// The sum of `lanes`, halving: a fixed order, so a pass's sum is the same in every form.
#[inline(always)]
fn sum_lanes(mut lanes: [f32; LANES]) -> f32 {
    let mut width = LANES / 2;
    while width > 0 {
        for i in 0..width {
            lanes[i] += lanes[i + width];
        }
        width /= 2;
    }
    lanes[0]
}

/// One pass over the taps against key `c`: the weight below `c` and the weight up to it, and
/// the nearest keys above and below `c` of taps that weigh (> 0). Lane `l` of each sum adds
/// tap `l` of every vector, map by map, in the same order whatever `c`: so each sum grows with
/// `c` (rounding is monotone, the weights are ≥ 0), a tap of weight 0 changes none, and the
/// weight up to the largest key is the total to the bit. The search's steps agree with each
/// other.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Pass {
    below: f32,
    through: f32,
    next_above: i32,
    next_below: i32,
}

#[inline(always)]
fn pass(taps: &Taps, c: i32) -> Pass {
    let (mut below, mut through) = ([0.0f32; LANES], [0.0f32; LANES]);
    let (mut next_above, mut next_below) = ([NO_TAP_ABOVE; LANES], [NO_TAP_BELOW; LANES]);
    for m in 0..taps.maps() {
        let (keys, weights) = taps.map(m);
        for (keys, weights) in keys.iter().zip(weights) {
            for l in 0..LANES {
                let (key, wt) = (keys[l], weights[l]);
                below[l] += if key < c { wt } else { 0.0 };
                through[l] += if key <= c { wt } else { 0.0 };
                next_above[l] = next_above[l].min(if key > c && wt > 0.0 { key } else { NO_TAP_ABOVE });
                next_below[l] = next_below[l].max(if key < c && wt > 0.0 { key } else { NO_TAP_BELOW });
            }
        }
    }
    Pass {
        below: sum_lanes(below),
        through: sum_lanes(through),
        next_above: next_above.into_iter().min().unwrap_or(NO_TAP_ABOVE),
        next_below: next_below.into_iter().max().unwrap_or(NO_TAP_BELOW),
    }
}

/// The key of the window's weighted median: the smallest key whose weight up to it reaches half
/// the total, found by passes over the taps from key `start`, each one tap of positive weight
/// further in value order; or, where the total is 0 (every confidence 0), the smallest valid
/// key, as the definition's walk gives. The window has a valid tap.
///
/// Only taps of positive weight can be the median (a tap of weight 0 reaches half only where
/// the one before it does), so each step moves to the next of them in the direction of the
/// median: upwards until the weight up to a key reaches half (the weight below it is the weight
/// up to the one before), downwards until the weight below a key falls short of half.
#[inline(always)]
fn select_median(taps: &Taps, start: i32) -> i32 {
    let half = pass(taps, NO_TAP_ABOVE).through / 2.0;
    // Also where a weight is NaN (a NaN confidence factor is made 0, so none should be).
    if half.is_nan() || half <= 0.0 {
        return smallest_valid_key(taps);
    }
    let mut at = pass(taps, start);
    let mut c = start;
    if at.through < half {
        while at.through < half && at.next_above != NO_TAP_ABOVE {
            c = at.next_above;
            at = pass(taps, c);
        }
    } else {
        while at.below >= half && at.next_below != NO_TAP_BELOW {
            c = at.next_below;
            at = pass(taps, c);
        }
    }
    c
}

/// The smallest valid key of the window (the median where every tap weighs 0).
fn smallest_valid_key(taps: &Taps) -> i32 {
    (0..taps.maps())
        .flat_map(|m| &taps.keys[m * taps.stride + taps.start..][..taps.len])
        .copied()
        .min()
        .unwrap_or(NO_TAP_ABOVE)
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
        let mut out = vec![None; w * h];
        for y in 0..h {
            for x in 0..w {
                if maps.iter().all(|d| d.get(x, y).is_none()) {
                    continue;
                }
                let mut taps = naive_taps(maps, confidences, exponent, guide, r, sigma_levels, x, y);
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

    /// The taps of pixel `(x, y)` in [`naive_votes`]: value and weight, in f64.
    #[allow(clippy::too_many_arguments)]
    fn naive_taps(
        maps: &[&DisparityMap],
        confidences: &[Option<Vec<f32>>],
        exponent: f64,
        guide: &ImageRgb,
        r: usize,
        sigma_levels: f32,
        x: usize,
        y: usize,
    ) -> Vec<(f64, f64)> {
        let (w, h) = (maps[0].width(), maps[0].height());
        let s = sigma_levels / 255.0;
        let mut taps = Vec::new();
        let (ri, wi, hi) = (r as isize, w as isize, h as isize);
        for (d, conf) in maps.iter().zip(confidences) {
            for wy in y as isize - ri..=y as isize + ri {
                for wx in x as isize - ri..=x as isize + ri {
                    let (qx, qy) = (wx.clamp(0, wi - 1) as usize, wy.clamp(0, hi - 1) as usize);
                    if let Some(v) = d.get(qx, qy) {
                        let dist: f64 = (0..3)
                            .map(|c| (guide.get(c, qx, qy) as f64 - guide.get(c, x, y) as f64).powi(2))
                            .sum();
                        let trust = conf.as_ref().map_or(1.0, |c| (c[qy * w + qx] as f64).powf(exponent));
                        taps.push((v as f64, trust * (-dist / (2.0 * (s as f64).powi(2))).exp()));
                    }
                }
            }
        }
        taps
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

    /// A small generator for the randomised tests.
    struct Lcg(u32);

    impl Lcg {
        fn below(&mut self, n: u32) -> u32 {
            self.0 = self.0.wrapping_mul(1_103_515_245).wrapping_add(12345);
            (self.0 >> 16) % n
        }

        fn unit(&mut self) -> f32 {
            self.below(1 << 15) as f32 / (1 << 15) as f32
        }
    }

    #[test]
    fn the_selection_equals_a_sorted_walk_with_ties() {
        // Integer weights keep every partial sum exact, so the two must agree bit for bit. One to
        // three maps, zeros among the weights (and some windows of zeros alone: the smallest valid
        // key), invalid taps, junk keys in the padding, and starts at a tap, between taps and
        // beyond them all.
        let mut rng = Lcg(99);
        for case in 0..4000 {
            let maps = 1 + rng.below(3) as usize;
            let len = 1 + rng.below(130) as usize;
            let padded = len.div_ceil(LANES) * LANES;
            let levels = 1 + rng.below(if case % 2 == 0 { 4 } else { 1000 });
            let all_zero = case % 17 == 0;
            let (start, stride) = (rng.below(40) as usize, padded + 40 + rng.below(9) as usize);
            let mut keys = vec![NO_TAP_ABOVE; maps * stride];
            let mut weight = vec![0.0f32; maps * padded];
            let mut taps = Vec::new();
            for m in 0..maps {
                for i in 0..padded {
                    let value = rng.below(levels) as f32 * 0.5 - 3.0;
                    let slot = m * stride + start + i;
                    if i >= len {
                        keys[slot] = if rng.below(2) == 0 { key(value) } else { NO_TAP_ABOVE };
                    } else if rng.below(8) != 0 || (m, i) == (0, 0) {
                        let wt = if all_zero { 0.0 } else { rng.below(6) as f32 };
                        keys[slot] = key(value);
                        weight[m * padded + i] = wt;
                        taps.push((value, wt));
                    }
                }
            }
            taps.sort_by(|a, b| a.0.total_cmp(&b.0));
            let half = taps.iter().map(|t| t.1).sum::<f32>() / 2.0;
            let mut acc = 0.0;
            let want = taps.iter().find(|t| {
                acc += t.1;
                acc >= half
            });
            let window = Taps { keys: &keys, start, stride, len, weight: &weight };
            let from = match rng.below(3) {
                0 => key(taps[rng.below(taps.len() as u32) as usize].0),
                1 => key(rng.below(2 * levels) as f32 * 0.25 - 4.0),
                _ => key([f32::NEG_INFINITY, f32::INFINITY][rng.below(2) as usize]),
            };
            let got = key_value(select_median(&window, from));
            assert_eq!(got, want.unwrap().0, "case {case}, from {}: {taps:?}", key_value(from));
        }
    }

    #[test]
    fn keys_order_as_their_values() {
        let values = [f32::NEG_INFINITY, -3.5, -1e-30, -0.0, 0.0, 1e-30, 2.0, 7.25, f32::INFINITY, f32::NAN];
        let keys: Vec<i32> = values.iter().map(|&v| key(v)).collect();
        assert!(keys.windows(2).all(|p| NO_TAP_BELOW < p[0] && p[0] < p[1] && p[1] < NO_TAP_ABOVE));
        for (&v, &k) in values.iter().zip(&keys) {
            assert!(key_value(k).to_bits() == v.to_bits() || v.is_nan() && key_value(k).is_nan());
        }
        // Every NaN is the one quiet NaN, so no key reaches a sentinel's.
        assert_eq!(key(f32::from_bits(0xFFFF_FFFF)), key(f32::NAN));
        assert_eq!(key(f32::from_bits(0x7FFF_FFFF)), key(f32::NAN));
    }

    #[test]
    fn the_exponential_is_within_two_ulp_of_the_library_one() {
        let ulps = |a: f32, b: f32| (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs();
        let mut worst = 0;
        for i in 0..=2_000_000 {
            let x = -87.3 * i as f32 / 2_000_000.0;
            worst = worst.max(ulps(exp_nonpositive(x), x.exp()));
        }
        for x in [0.0, -0.0, -1e-30, -1e-7, -0.5, -std::f32::consts::LN_2, -10.0, -87.33] {
            worst = worst.max(ulps(exp_nonpositive(x), x.exp()));
        }
        assert!(worst <= 2, "{worst} ulp");
        assert_eq!(exp_nonpositive(0.0), 1.0);
        // Below the normal range: within a few of the smallest normal's ulps, then 0.
        for x in [-87.34, -87.4, -87.49] {
            assert!((exp_nonpositive(x) - x.exp()).abs() <= 4.0 * f32::from_bits(1), "{x}");
        }
        for x in [-87.6, -100.0, -1e30, f32::NEG_INFINITY] {
            assert_eq!(exp_nonpositive(x), 0.0, "{x}");
        }
    }

    #[test]
    fn the_row_filter_forms_agree_to_the_bit() {
        // Radii 1 to 7, one and two maps, with and without confidences, holes, a guide on the
        // 8-bit grid: the detected form (and AVX2 where it is not the one detected) against the
        // portable one.
        let mut rng = Lcg(5);
        let detected = row_filter_for_this_cpu();
        for case in 0..40 {
            let (w, h) = (1 + rng.below(40) as usize, 1 + rng.below(12) as usize);
            let mut img = ImageRgb::filled(w, h, [0.0; 3]).unwrap();
            for v in img.data_mut() {
                *v = (rng.unit() * 255.0).round() / 255.0;
            }
            let maps: Vec<DisparityMap> = (0..1 + case % 2)
                .map(|_| {
                    let values: Vec<f32> = (0..w * h).map(|_| rng.below(50) as f32 * 0.37).collect();
                    let valid: Vec<bool> = (0..w * h).map(|_| rng.below(6) != 0).collect();
                    DisparityMap::new(w, h, values, valid).unwrap()
                })
                .collect();
            let conf: Vec<f32> = (0..w * h).map(|_| rng.unit()).collect();
            let votes: Vec<Vote> = maps
                .iter()
                .enumerate()
                .map(|(m, disparity)| Vote {
                    disparity,
                    confidence: (m == 0 && case % 3 != 0).then_some(&conf[..]),
                })
                .collect();
            let filter = WeightedMedian::new(1 + case % 7, 5.0 + 50.0 * rng.unit()).unwrap();
            let filter = filter.with_confidence_exponent(4.0).unwrap();
            let portable = filter.apply_votes_with(&votes, &img, filter_row).unwrap();
            let bits = |m: &DisparityMap| m.values_px().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&portable), bits(&filter.apply_votes_with(&votes, &img, detected).unwrap()));
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU has AVX2.
                let avx2: RowFilter = |s, i, y, row| unsafe { filter_row_avx2(s, i, y, row) };
                assert_eq!(bits(&portable), bits(&filter.apply_votes_with(&votes, &img, avx2).unwrap()));
            }
        }
    }

    #[test]
    fn random_cases_match_the_definition_to_rounding() {
        // Sizes down to one pixel and narrower than the window, holes (whole rows of them too),
        // one to three pooled maps with and without confidences (zeros among them), guides on
        // the 8-bit grid and off it. Where the filter's value differs from the definition's, it
        // must still be a weighted median of the definition's weights to within 10⁻⁵ of their
        // total (and of the weights that underflow f32): the weight below it at most half the total, the weight up to it at least half.
        let mut rng = Lcg(2024);
        let (mut pixels, mut differing) = (0, 0);
        for case in 0..300 {
            let (w, h) = (1 + rng.below(14) as usize, 1 + rng.below(11) as usize);
            let r = 1 + rng.below(7) as usize;
            let sigma = 5.0 + 55.0 * rng.unit();
            let on_grid = case % 2 == 0;
            let mut img = ImageRgb::filled(w, h, [0.0; 3]).unwrap();
            for v in img.data_mut() {
                let u = rng.unit();
                *v = if on_grid { (u * 255.0).round() / 255.0 } else { u };
            }
            let n_maps = 1 + rng.below(3) as usize;
            let hole_rate = rng.below(4);
            let empty_row = rng.below(h as u32 + 2) as usize;
            let levels = 1 + rng.below(if case % 3 == 0 { 4 } else { 100 });
            let maps: Vec<DisparityMap> = (0..n_maps)
                .map(|_| {
                    let values: Vec<f32> = (0..w * h).map(|_| rng.below(levels) as f32 * 0.37).collect();
                    let valid: Vec<bool> =
                        (0..w * h).map(|i| i / w != empty_row && rng.below(8) >= hole_rate).collect();
                    DisparityMap::new(w, h, values, valid).unwrap()
                })
                .collect();
            let confidences: Vec<Option<Vec<f32>>> = (0..n_maps)
                .map(|_| {
                    (rng.below(3) != 0).then(|| {
                        (0..w * h).map(|_| if rng.below(10) == 0 { 0.0 } else { rng.unit() }).collect()
                    })
                })
                .collect();
            let exponent = [0.0, 1.0, 4.0][rng.below(3) as usize];
            let filter = WeightedMedian::new(r, sigma).unwrap().with_confidence_exponent(exponent).unwrap();
            let votes: Vec<Vote> = maps
                .iter()
                .zip(&confidences)
                .map(|(disparity, c)| Vote { disparity, confidence: c.as_deref() })
                .collect();
            let got = filter.apply_votes(&votes, &img).unwrap();
            let refs: Vec<&DisparityMap> = maps.iter().collect();
            let want = naive_votes(&refs, &confidences, exponent as f64, &img, r, sigma);
            for y in 0..h {
                for x in 0..w {
                    let (g, t) = (got.get(x, y), want[y * w + x]);
                    assert_eq!(g.is_some(), t.is_some(), "case {case}, pixel ({x}, {y})");
                    pixels += usize::from(g.is_some());
                    if g == t {
                        continue;
                    }
                    differing += 1;
                    let v = g.unwrap() as f64;
                    let taps = naive_taps(&refs, &confidences, exponent as f64, &img, r, sigma, x, y);
                    let total: f64 = taps.iter().map(|t| t.1).sum();
                    let below: f64 = taps.iter().filter(|t| t.0 < v).map(|t| t.1).sum();
                    let through: f64 = taps.iter().filter(|t| t.0 <= v).map(|t| t.1).sum();
                    // Rounding, and f32 underflow: a tap below its normal range may count as 0.
                    let slack = 1e-5 * total + 1e-37 * taps.len() as f64;
                    assert!(
                        taps.iter().any(|t| t.0 == v) && below <= total / 2.0 + slack && through >= total / 2.0 - slack,
                        "case {case}, pixel ({x}, {y}): {g:?} against {t:?}, weight below {below}, up to it {through}, total {total}"
                    );
                }
            }
        }
        // Differences are ties, which rounding decides: frequent here only because the tiny maps
        // replicate their borders into windows of two exactly equal halves (0.5 % of pixels).
        assert!(differing * 100 <= pixels, "{differing} of {pixels} pixels differ from the definition");
    }

    #[test]
    fn zero_confidences_give_the_smallest_valid_value_of_the_window() {
        // Every vote weighs 0: half the total is 0, which the smallest value already reaches. With
        // one map at 0 and the other not, the other's votes decide alone.
        let (img, maps) = random_case(2);
        let refs: Vec<&DisparityMap> = maps.iter().collect();
        let (n, filter) = (img.width() * img.height(), WeightedMedian::DEFAULT);
        let (zero, some) = (vec![0.0f32; n], vec![0.7f32; n]);
        for (c0, c1) in [(&zero, &zero), (&zero, &some)] {
            let votes = [
                Vote { disparity: refs[0], confidence: Some(c0) },
                Vote { disparity: refs[1], confidence: Some(c1) },
            ];
            let got = filter.apply_votes(&votes, &img).unwrap();
            let conf = [Some(c0.clone()), Some(c1.clone())];
            let want = naive_votes(&refs, &conf, 4.0, &img, filter.radius_px(), filter.sigma_color_levels());
            for y in 0..img.height() {
                for x in 0..img.width() {
                    assert_eq!(got.get(x, y), want[y * img.width() + x], "pixel ({x}, {y})");
                }
            }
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
