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
//! Cost: `(2r + 1)²` taps per pixel, each a colour weight (vectorised, no `exp` call) and a step
//! of the walk that finds the median in the window's taps, which are kept in value order as the
//! window slides along a row (a column of `2r + 1` taps per map leaves and one enters, merged in
//! one pass); rows run on the rayon pool. About 0.7 µs per pixel and core at the default radius
//! with one map, 1.2 µs with two (AVX2; the colour weights take a third longer on SSE2 alone). The
//! result is the definition's to float rounding: a value differs only where the weight below it
//! is within rounding of half the total (a tie).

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
        self.apply_votes_with(votes, guide, colour_weights_for_this_cpu())
    }

    /// [`WeightedMedian::apply_votes`] with the window's colour weights computed by
    /// `colour_weights` (the tests pick each form).
    fn apply_votes_with(
        &self,
        votes: &[Vote],
        guide: &ImageRgb,
        colour_weights: ColourWeights,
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
        let k = 2 * r + 1;
        // A tap's slot in a row's strip is a `u32` (see `Entry`).
        if (w + 2 * r).checked_mul(k * sources.len()).is_none_or(|slots| slots > u32::MAX as usize) {
            return Err(RefineError::BadSize(format!(
                "weighted median: {w} px wide with {} maps is beyond the filter's row buffer",
                sources.len()
            )));
        }
        let inputs = Inputs {
            sources: &sources,
            planes,
            valid: &valid,
            w,
            h,
            r,
            neg_inv_two_sigma_sq,
            colour_weights,
        };
        let mut out = vec![0.0f32; w * h];
        out.par_chunks_mut(w).enumerate().for_each_init(
            || RowScratch::new(&inputs),
            |scratch, (y, row)| scratch.filter_row(&inputs, y, row),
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
    colour_weights: ColourWeights,
}

/// One tap of a window, ordered by value: the disparity's bits mapped to an unsigned key of the
/// same order in the high half, and in the low half `id`, the tap's slot
/// `(X · (2r + 1) + dy) · maps + map` in the row's strip (`X` the column in the image padded by `r`
/// on each side, `dy` the row in the window). Integer keys make the merge's choice a `min` or a
/// `max`, with no branch, and 0 and `u64::MAX` sentinels before and past the end of a run.
type Entry = u64;

/// `value` with tap slot `id`. Every entry lies strictly between the sentinels: its key is neither
/// 0 nor `u32::MAX` (a NaN, which no valid disparity should be, is made the positive quiet NaN,
/// above +∞).
fn entry(value: f32, id: u32) -> Entry {
    let bits = if value.is_nan() { f32::NAN.to_bits() } else { value.to_bits() };
    // Negative floats order in reverse of their bits: flip them all; set the sign of the others.
    let key = if bits >> 31 == 1 { !bits } else { bits | 1 << 31 };
    u64::from(key) << 32 | u64::from(id)
}

/// The disparity of entry `e`, bit for bit.
fn entry_value(e: Entry) -> f32 {
    let key = (e >> 32) as u32;
    f32::from_bits(if key >> 31 == 1 { key & !(1 << 31) } else { !key })
}

/// The tap slot of entry `e`.
fn entry_id(e: Entry) -> u32 {
    e as u32
}

/// A rayon task's buffers for filtering one row: the window's rows of the guide and of the
/// confidence factors gathered column-major into a strip, so that each pixel's `(2r + 1)²` taps are
/// one contiguous run (whose weights the compiler vectorises), and the window's valid taps kept in
/// value order as the window slides along the row.
struct RowScratch {
    /// Guide channels over the strip, slot `X · (2r + 1) + dy`.
    colour: [Vec<f32>; 3],
    /// Each map's vote factor over the strip, slot `(X · (2r + 1) + dy) · maps + map`: its
    /// confidence factor (1 without one), 0 where the map is invalid.
    factor: Vec<f32>,
    /// The colour weight of each window tap, then its weight per map (the factor's layout).
    colour_weight: Vec<f32>,
    weight: Vec<f32>,
    /// The window's valid taps in value order, the buffer the next window's are merged into, the
    /// taps of the column that enters (sorted, between sentinels) and the merge's scratch.
    sorted: Vec<Entry>,
    merged: Vec<Entry>,
    incoming: Vec<Entry>,
    kept: Vec<Entry>,
}

impl RowScratch {
    fn new(inputs: &Inputs) -> Self {
        let (k, maps) = (2 * inputs.r + 1, inputs.sources.len());
        let slots = (inputs.w + k - 1) * k;
        Self {
            colour: std::array::from_fn(|_| vec![0.0; slots]),
            factor: vec![0.0; slots * maps],
            colour_weight: vec![0.0; k * k],
            weight: vec![0.0; k * k * maps],
            sorted: Vec::with_capacity(k * k * maps),
            merged: Vec::with_capacity(k * k * maps),
            incoming: Vec::with_capacity(k * maps + 2),
            kept: Vec::with_capacity(k * k * maps + 2),
        }
    }

    /// Filters row `y` into `row` (pixels invalid in every map are left as they are).
    ///
    /// Cost per pixel: `(2r + 1)²` colour weights (vectorised) and their products with the
    /// factors, a sort of the entering column's `2r + 1` taps per map and a merge of them into the
    /// window's sorted taps (linear in the window, as is the walk of the sorted taps up to the
    /// median); and the strip, `(2r + 1)` slots per pixel, once per row.
    fn filter_row(&mut self, inputs: &Inputs, y: usize, row: &mut [f32]) {
        let &Inputs { sources, planes, valid, w, h, r, neg_inv_two_sigma_sq, .. } = inputs;
        let k = 2 * r + 1;
        let (n, maps) = (k * k, sources.len());
        // Padded column or window row to image index: edge replication.
        let clamp = |v: usize, len: usize| v.saturating_sub(r).min(len - 1);
        let tap = |column: usize, dy: usize| clamp(y + dy, h) * w + clamp(column, w);
        for column in 0..w + 2 * r {
            for dy in 0..k {
                let (slot, q) = (column * k + dy, tap(column, dy));
                for (c, plane) in planes.iter().enumerate() {
                    self.colour[c][slot] = plane[q];
                }
                for (m, s) in sources.iter().enumerate() {
                    self.factor[slot * maps + m] =
                        if s.valid[q] { s.factor.map_or(1.0, |f| f[q]) } else { 0.0 };
                }
            }
        }
        // The valid taps of padded column `column`, unsorted, onto `incoming`.
        let gather = |incoming: &mut Vec<Entry>, column: usize| {
            for dy in 0..k {
                let q = tap(column, dy);
                for (m, s) in sources.iter().enumerate() {
                    if s.valid[q] {
                        incoming.push(entry(s.values[q], ((column * k + dy) * maps + m) as u32));
                    }
                }
            }
        };
        self.sorted.clear();
        for column in 0..k - 1 {
            gather(&mut self.sorted, column);
        }
        self.sorted.sort_unstable();
        for (x, slot) in row.iter_mut().enumerate() {
            // The window of `x` spans padded columns `x ..= x + 2r`: column `x − 1` leaves, column
            // `x + 2r` enters.
            self.incoming.clear();
            self.incoming.push(0);
            gather(&mut self.incoming, x + 2 * r);
            self.incoming[1..].sort_unstable();
            self.incoming.push(Entry::MAX);
            let first_id = (x * k * maps) as u32;
            merge_sliding(&self.sorted, &self.incoming, first_id, &mut self.kept, &mut self.merged);
            std::mem::swap(&mut self.sorted, &mut self.merged);
            if !valid[y * w + x] {
                continue;
            }
            let window = x * k..x * k + n;
            let centre = [planes[0][y * w + x], planes[1][y * w + x], planes[2][y * w + x]];
            (inputs.colour_weights)(
                [&self.colour[0][window.clone()], &self.colour[1][window.clone()], &self.colour[2][window]],
                centre,
                neg_inv_two_sigma_sq,
                &mut self.colour_weight,
            );
            let factor = &self.factor[x * k * maps..(x * k + n) * maps];
            match maps {
                1 => times_factors::<1>(&self.colour_weight, factor, &mut self.weight),
                2 => times_factors::<2>(&self.colour_weight, factor, &mut self.weight),
                _ => {
                    let per_tap = self.weight.chunks_exact_mut(maps).zip(factor.chunks_exact(maps));
                    for ((wts, fs), &cw) in per_tap.zip(&self.colour_weight) {
                        for (wt, &f) in wts.iter_mut().zip(fs) {
                            *wt = cw * f;
                        }
                    }
                }
            }
            *slot = walk_to_median(&self.sorted, &self.weight, first_id);
        }
    }
}

/// `weight[tap · M + map] = colour_weight[tap] · factor[tap · M + map]` for `M` maps: with `M`
/// known the compiler unrolls the maps and vectorises (the generic loop it does not).
fn times_factors<const M: usize>(colour_weight: &[f32], factor: &[f32], weight: &mut [f32]) {
    let (weight, factor) = (weight.as_chunks_mut::<M>().0, factor.as_chunks::<M>().0);
    for ((wts, fs), &cw) in weight.iter_mut().zip(factor).zip(colour_weight) {
        for (wt, &f) in wts.iter_mut().zip(fs) {
            *wt = cw * f;
        }
    }
}

/// A window's colour weights: `(colour[channel][tap], centre, −1 / 2σ², out)`.
type ColourWeights = fn([&[f32]; 3], [f32; 3], f32, &mut [f32]);

/// [`colour_weights`] in the widest form the CPU runs, chosen once per filtering. The forms give
/// the same bits: the same operations in the same order, only more lanes at a time (Rust never
/// fuses a multiply and an add on its own).
fn colour_weights_for_this_cpu() -> ColourWeights {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, the one feature `colour_weights_avx2` is compiled for.
        return |colour, centre, scale, out| unsafe { colour_weights_avx2(colour, centre, scale, out) };
    }
    colour_weights
}

/// [`colour_weights`] compiled for AVX2: 8 taps a step rather than 4 (the colour weights are the
/// largest part of the filter's time with one map).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn colour_weights_avx2(colour: [&[f32]; 3], centre: [f32; 3], neg_inv_two_sigma_sq: f32, out: &mut [f32]) {
    colour_weights(colour, centre, neg_inv_two_sigma_sq, out)
}

/// `exp(−‖c − centre‖² / 2σ²)` of each tap's colour `c` (`colour[channel][tap]`) into `out`, the
/// squared distance summed in the order of the definition and the exponential by
/// [`exp_nonpositive`]: vectorised, 4 taps a step with SSE2 (every x86-64).
#[inline(always)]
fn colour_weights(colour: [&[f32]; 3], centre: [f32; 3], neg_inv_two_sigma_sq: f32, out: &mut [f32]) {
    let [cr, cg, cb] = colour;
    for (i, cw) in out.iter_mut().enumerate() {
        let (dr, dg, db) = (cr[i] - centre[0], cg[i] - centre[1], cb[i] - centre[2]);
        let dist_sq = dr * dr + dg * dg + db * db;
        *cw = exp_nonpositive(dist_sq * neg_inv_two_sigma_sq);
    }
}

/// `merged` = the taps of `sorted` with an id from `first_id` on, and `incoming`, in order (both
/// inputs are sorted, `incoming` is bracketed by the sentinels 0 and `u64::MAX`). Linear, and without
/// branches on the values: which taps leave and where the entering ones fall are as good as random,
/// and a mispredicted branch per tap would cost more than the move. Its two halves are merged
/// from both ends at once, the smallest taps upwards and the largest downwards: each step waits on
/// the load its choice indexes, and two independent chains hide half of that wait. `kept` is
/// scratch.
fn merge_sliding(
    sorted: &[Entry],
    incoming: &[Entry],
    first_id: u32,
    kept: &mut Vec<Entry>,
    merged: &mut Vec<Entry>,
) {
    // `kept[1..=n]` the taps that stay, bracketed like `incoming`.
    kept.clear();
    kept.resize(sorted.len() + 2, 0);
    let mut n = 0;
    for &e in sorted {
        kept[n + 1] = e;
        n += usize::from(entry_id(e) >= first_id);
    }
    kept[n + 1] = Entry::MAX;
    let m = incoming.len() - 2;
    let total = n + m;
    merged.clear();
    merged.resize(total, Entry::MAX);
    let (low, high) = merged.split_at_mut(total.div_ceil(2));
    // Front chain at `kept[i]`, `incoming[j]`; back chain at `kept[bi]`, `incoming[bj]`. Keys are
    // unique (they hold the id), and past its end each run shows a sentinel that loses to every
    // tap, so neither chain takes one, nor a tap the other takes.
    let (mut i, mut j, mut bi, mut bj) = (1, 1, n, m);
    let mut back = high.iter_mut().rev();
    for out in low.iter_mut() {
        let (a, b) = (kept[i], incoming[j]);
        let take_kept = a < b;
        *out = a.min(b);
        i += usize::from(take_kept);
        j += usize::from(!take_kept);
        if let Some(out) = back.next() {
            let (a, b) = (kept[bi], incoming[bj]);
            let take_kept = a > b;
            *out = a.max(b);
            bi -= usize::from(take_kept);
            bj -= usize::from(!take_kept);
        }
    }
}

/// `e^x` for `x ≤ 0`, within 2 ulp of [`f32::exp`] where that is a normal number, and 0 where it is
/// not (`x` < −87.5; such a weight is 10⁻³⁸ of the centre's). Unlike the libm call it is inlined,
/// so the loop of a window's colour weights vectorises, and it has no slow path for underflow.
/// Cost: about 15 vector operations per 4 or 8 taps.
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
                + f * (1.0 / 6.0 + f * (1.0 / 24.0 + f * (1.0 / 120.0 + f * (1.0 / 720.0 + f / 5040.0))))));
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

/// The smallest value of `sorted` (the window's valid taps in value order) whose cumulative
/// weight reaches half the total, tap `e` weighing `weight[e.id − first_id]`. The total is summed
/// over `weight`, which is 0 at the invalid taps. `sorted` is not empty (the centre is a tap).
fn walk_to_median(sorted: &[Entry], weight: &[f32], first_id: u32) -> f32 {
    // Eight running sums rather than one: the adds vectorise instead of waiting on each other.
    let mut lanes = [0.0f32; 8];
    let mut chunks = weight.chunks_exact(8);
    for chunk in &mut chunks {
        for (lane, &wt) in lanes.iter_mut().zip(chunk) {
            *lane += wt;
        }
    }
    let total = lanes.iter().sum::<f32>() + chunks.remainder().iter().sum::<f32>();
    let half = total / 2.0;
    let tap_weight = |e: Entry| weight[(entry_id(e) - first_id) as usize];
    // Four taps a step: their sum does not wait on the running one, which then gains one add per
    // four taps; the step that reaches half is walked tap by tap.
    let mut cumulative = 0.0;
    let mut blocks = sorted.chunks_exact(4);
    for block in &mut blocks {
        let sum =
            (tap_weight(block[0]) + tap_weight(block[1])) + (tap_weight(block[2]) + tap_weight(block[3]));
        if cumulative + sum >= half {
            for &e in block {
                cumulative += tap_weight(e);
                if cumulative >= half {
                    return entry_value(e);
                }
            }
            // Rounding: summed one by one the block fell short; the next block goes on from here.
        } else {
            cumulative += sum;
        }
    }
    for &e in blocks.remainder() {
        cumulative += tap_weight(e);
        if cumulative >= half {
            return entry_value(e);
        }
    }
    // Rounding can leave the running sum a hair below half the total: the largest value.
    sorted.last().map_or(f32::NAN, |&e| entry_value(e))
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
    fn the_walk_equals_a_sorted_walk_with_ties() {
        // Integer weights keep every partial sum exact, so the two must agree bit for bit. The
        // weights sit at `id − first_id`, with zeros between them as at invalid taps.
        let mut rng = Lcg(99);
        for case in 0..2000 {
            let len = 1 + rng.below(250) as usize;
            let levels = 1 + rng.below(if case % 2 == 0 { 4 } else { 1000 });
            let first_id = rng.below(1000);
            let taps: Vec<(f32, f32)> =
                (0..len).map(|_| (rng.below(levels) as f32 * 0.5 - 3.0, rng.below(6) as f32)).collect();
            let mut weight = vec![0.0; 2 * len];
            let mut sorted: Vec<Entry> = taps
                .iter()
                .enumerate()
                .map(|(i, &(value, wt))| {
                    weight[2 * i] = wt;
                    entry(value, first_id + 2 * i as u32)
                })
                .collect();
            sorted.sort_unstable();
            let mut by_value = taps.clone();
            by_value.sort_by(|a, b| a.0.total_cmp(&b.0));
            let half = by_value.iter().map(|t| t.1).sum::<f32>() / 2.0;
            let mut acc = 0.0;
            let want = by_value.iter().find(|t| {
                acc += t.1;
                acc >= half
            });
            assert_eq!(
                walk_to_median(&sorted, &weight, first_id),
                want.unwrap().0,
                "case {case}: {by_value:?}"
            );
        }
    }

    #[test]
    fn entries_order_as_their_values() {
        let values = [f32::NEG_INFINITY, -3.5, -1e-30, -0.0, 0.0, 1e-30, 2.0, 7.25, f32::INFINITY, f32::NAN];
        let entries: Vec<Entry> = values.iter().map(|&v| entry(v, 7)).collect();
        assert!(entries.windows(2).all(|p| 0 < p[0] && p[0] < p[1] && p[1] < Entry::MAX));
        for (&v, &e) in values.iter().zip(&entries) {
            assert!(entry_value(e).to_bits() == v.to_bits() || v.is_nan() && entry_value(e).is_nan());
            assert_eq!(entry_id(e), 7);
        }
        // Every NaN is the one quiet NaN, so no key reaches a sentinel's.
        assert_eq!(entry(f32::from_bits(0xFFFF_FFFF), 3), entry(f32::NAN, 3));
    }

    #[test]
    fn the_sliding_merge_equals_a_filter_and_a_sort() {
        let mut rng = Lcg(7);
        let (mut kept, mut merged) = (Vec::new(), Vec::new());
        for case in 0..3000 {
            let levels = 1 + rng.below(if case % 3 == 0 { 3 } else { 500 });
            let len = rng.below(260) as usize;
            let mut ids: Vec<u32> = (0..len as u32 + 40).collect();
            // Unique ids, as the slots are.
            for i in (1..ids.len()).rev() {
                ids.swap(i, rng.below(i as u32 + 1) as usize);
            }
            let mut sorted: Vec<Entry> =
                ids[..len].iter().map(|&id| entry(rng.below(levels) as f32 - 20.0, id)).collect();
            sorted.sort_unstable();
            let m = rng.below(25) as usize;
            let mut incoming: Vec<Entry> = ids[len..]
                .iter()
                .take(m)
                .map(|&id| entry(rng.below(levels) as f32 - 20.0, 1000 + id))
                .collect();
            incoming.sort_unstable();
            let first_id = rng.below(len as u32 + 1);
            let mut want: Vec<Entry> = sorted
                .iter()
                .copied()
                .filter(|&e| entry_id(e) >= first_id)
                .chain(incoming.iter().copied())
                .collect();
            want.sort_unstable();
            let bracketed: Vec<Entry> =
                std::iter::once(0).chain(incoming.iter().copied()).chain([Entry::MAX]).collect();
            merge_sliding(&sorted, &bracketed, first_id, &mut kept, &mut merged);
            assert_eq!(merged, want, "case {case}");
        }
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
    fn the_colour_weight_forms_agree_to_the_bit() {
        let mut rng = Lcg(5);
        let detected = colour_weights_for_this_cpu();
        for case in 0..500 {
            let n = 1 + rng.below(130) as usize;
            let colour: [Vec<f32>; 3] = std::array::from_fn(|_| (0..n).map(|_| rng.unit()).collect());
            let centre = [rng.unit(), rng.unit(), rng.unit()];
            let sigma = (1.0 + 80.0 * rng.unit()) / 255.0;
            let scale = -1.0 / (2.0 * sigma * sigma);
            let slices = [&colour[0][..], &colour[1][..], &colour[2][..]];
            let (mut portable, mut widest) = (vec![0.0; n], vec![0.0; n]);
            colour_weights(slices, centre, scale, &mut portable);
            detected(slices, centre, scale, &mut widest);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&portable), bits(&widest), "case {case}");
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") {
                let mut avx2 = vec![0.0; n];
                // SAFETY: the CPU has AVX2.
                unsafe { colour_weights_avx2(slices, centre, scale, &mut avx2) };
                assert_eq!(bits(&portable), bits(&avx2), "case {case}");
            }
        }
        // And the whole filter, pooled maps with confidences, either way.
        let (img, maps) = random_case(2);
        let conf: Vec<f32> = (0..img.width() * img.height()).map(|i| (i % 10) as f32 / 10.0).collect();
        let votes = [
            Vote { disparity: &maps[0], confidence: Some(&conf) },
            Vote { disparity: &maps[1], confidence: None },
        ];
        let filter = WeightedMedian::DEFAULT;
        assert_eq!(
            filter.apply_votes_with(&votes, &img, colour_weights).unwrap(),
            filter.apply_votes_with(&votes, &img, detected).unwrap()
        );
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
            let r = 1 + rng.below(4) as usize;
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
