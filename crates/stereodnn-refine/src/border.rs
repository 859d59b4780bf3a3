//! The left border's out-of-view strip: pixels of the left image whose match lies left of the
//! right image's first column.
//!
//! A left pixel at column `x` with disparity `d > x` has no match in the right image: nothing in
//! the pair tells its depth, and the network's estimate there is a guess (on a close surface at
//! the left border the strip is as wide as the disparity: up to 100 px on the Middlebury pairs,
//! where it held most of the errors). Classical pipelines mark these pixels invalid and fill them
//! from the nearest matched pixel on the same row (SGBM's border, then the KITTI devkit's
//! background interpolation); this filter does the same for a dense estimate: per row, the strip
//! ends at the first run of `run_px` consecutive valid pixels that are in view (`x − d ≥ 0`) and
//! mostly seen in the right view (at most half of them hidden, below), and every pixel left of
//! the run's first seen pixel takes that pixel's disparity. Requiring a run, not one pixel, keeps
//! a stray small estimate inside the strip from ending it early.
//!
//! A pixel is hidden when a nearer surface of the same row of the map lands on its right-image
//! column (the uniqueness constraint of occlusion reasoning: where two left pixels land on one
//! right pixel, only the nearer is seen there). Without this test a guess that is too small inside
//! the strip looks matched: on a close surface at the left border the network may read the strip's
//! continuation at the background's disparity, which puts it in view, and the strip would end at
//! once on that guess. Such a guess lands on right-image columns that the close surface's own
//! pixels, further right, claim with a larger disparity: hidden, so the strip runs on to the close
//! surface. A run that is only partly hidden still ends the strip: background that is truly seen
//! for a few columns before a nearer object occludes the rest of it is matched there, and a
//! stricter test would carry the strip past it onto the object.
//!
//! Cost: two passes over each row (the right view's nearest disparity per column, then the scan).

use stereodnn_core::DisparityMap;

use crate::RefineError;

/// Fill of the left border's out-of-view strip from the first matched pixels to its right (see
/// the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OutOfViewFill {
    run_px: usize,
}

impl OutOfViewFill {
    /// In-view pixels in a run that ends the strip: of 1, 4, 8 and 16 on the six real validation
    /// pairs (scripts/real_validation.py), 16 gave the lowest mean D1 and the lowest worst-pair
    /// ratio to SGBM, 8 within 0.01 points of the mean.
    pub const DEFAULT_RUN_PX: usize = 16;
    /// The fill the commands use unless told otherwise.
    pub const DEFAULT: Self = Self { run_px: Self::DEFAULT_RUN_PX };
    /// How much nearer (px) a surface landing on the same right-image column must be to hide a
    /// pixel: one column's rounding, so that a slanted surface does not hide its own neighbours.
    pub const HIDDEN_MARGIN_PX: f32 = 1.0;

    /// A fill whose strip ends at a run of `run_px` (1 to 256) in-view, mostly seen pixels.
    pub fn new(run_px: usize) -> Result<Self, RefineError> {
        if !(1..=256).contains(&run_px) {
            return Err(RefineError::BadSetting(format!(
                "out-of-view fill run {run_px} px: must be 1 to 256"
            )));
        }
        Ok(Self { run_px })
    }

    /// In-view pixels in a run that ends the strip.
    pub fn run_px(&self) -> usize {
        self.run_px
    }

    /// The map with each row's out-of-view strip filled; rows without such a run (none of their
    /// pixels is matched, or the run starts at column 0) are unchanged. Filled pixels become
    /// valid; everything right of the strip is untouched.
    pub fn apply(&self, disparity: &DisparityMap) -> Result<DisparityMap, RefineError> {
        let (w, h) = (disparity.width(), disparity.height());
        let mut values = disparity.values_px().to_vec();
        let mut valid = disparity.valid().to_vec();
        // Per right-image column of the row: the largest disparity of a valid left pixel that
        // lands there (rounded to the nearest column).
        let mut nearest_px = vec![f32::NEG_INFINITY; w];
        // Per column of the row: whether that pixel is hidden by a nearer one landing on its column.
        let mut hidden = vec![false; w];
        let landing = |x: usize, d: f32| {
            let xr = (x as f32 - d).round();
            (xr >= 0.0 && xr < w as f32).then_some(xr as usize)
        };
        for y in 0..h {
            let row = y * w..(y + 1) * w;
            let (vals, ok) = (&mut values[row.clone()], &mut valid[row]);
            nearest_px.fill(f32::NEG_INFINITY);
            for x in (0..w).filter(|&x| ok[x] && vals[x].is_finite()) {
                if let Some(xr) = landing(x, vals[x]) {
                    nearest_px[xr] = nearest_px[xr].max(vals[x]);
                }
            }
            for (x, h) in hidden.iter_mut().enumerate() {
                *h = landing(x, vals[x]).is_none_or(|xr| vals[x] + Self::HIDDEN_MARGIN_PX < nearest_px[xr]);
            }
            // `run`: consecutive in-view pixels up to x; `hidden_in_window`: how many of the last
            // `run_px` of them are hidden.
            let (mut run, mut hidden_in_window) = (0, 0);
            let mut start = None;
            for x in 0..w {
                if !(ok[x] && x as f32 - vals[x] >= 0.0) {
                    (run, hidden_in_window) = (0, 0);
                    continue;
                }
                run += 1;
                hidden_in_window += usize::from(hidden[x]);
                if run > self.run_px {
                    hidden_in_window -= usize::from(hidden[x - self.run_px]);
                }
                if run >= self.run_px && hidden_in_window <= self.run_px / 2 {
                    start = (x + 1 - self.run_px..=x).find(|&i| !hidden[i]);
                    break;
                }
            }
            if let Some(s) = start.filter(|&s| s > 0) {
                let fill = vals[s];
                vals[..s].fill(fill);
                ok[..s].fill(true);
            }
        }
        DisparityMap::new(w, h, values, valid).map_err(|e| RefineError::BadSize(e.to_string()))
    }
}

impl std::fmt::Display for OutOfViewFill {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "the left border's out-of-view strip filled from the first {} matched px", self.run_px)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::map;

    #[test]
    fn a_guess_inside_the_strip_takes_the_first_matched_disparity() {
        // A surface at 20 px: columns 0 … 19 have no match; the network guessed 35 and 3 there.
        let d = map(40, 2, |x, y| {
            if x < 20 {
                if x % 7 == 0 {
                    3.0
                } else {
                    35.0
                }
            } else {
                20.0 - 0.5 * y as f32
            }
        });
        let out = OutOfViewFill::new(4).unwrap().apply(&d).unwrap();
        for y in 0..2 {
            for x in 0..20 {
                assert_eq!(out.get(x, y), d.get(20, y), "({x}, {y})");
            }
            for x in 20..40 {
                assert_eq!(out.get(x, y), d.get(x, y));
            }
        }
    }

    #[test]
    fn a_too_small_guess_in_the_strip_is_hidden_by_the_close_surface_and_filled() {
        // A close surface at 20 px over the whole row: columns 0 … 19 have no match. The network
        // read columns 5 … 11 at 5 px (in view, a run of 7) and the rest of the strip right. The
        // 5-px pixels land on right columns 0 … 6, which the surface's own pixels 20 … 26 claim at
        // 20 px: hidden, so the strip runs on to column 20.
        let d = map(60, 2, |x, _| if (5..12).contains(&x) { 5.0 } else { 20.0 });
        let out = OutOfViewFill::new(4).unwrap().apply(&d).unwrap();
        for y in 0..2 {
            for x in 0..60 {
                assert_eq!(out.get(x, y), Some(20.0), "({x}, {y})");
            }
        }
    }

    #[test]
    fn an_occlusion_right_of_the_strip_leaves_the_strip_where_it_is() {
        // Background at 10 px, a nearer object at 30 px from column 40; the strip (columns 0 … 9)
        // holds a guess of 25 px. The background's columns 20 … 39 are hidden by the object (they
        // land on right columns 10 … 29, which it claims), but columns 10 … 19 are seen and end the
        // strip there, as without the occlusion test. With the default run of 16 the background is
        // seen on fewer columns than the run (10), yet the run 10 … 25 is mostly seen: carrying the
        // strip on to the object would put 30 px on the background.
        let d = map(100, 1, |x, _| {
            if x < 10 {
                25.0
            } else if x < 40 {
                10.0
            } else {
                30.0
            }
        });
        for fill in [OutOfViewFill::new(4).unwrap(), OutOfViewFill::DEFAULT] {
            let out = fill.apply(&d).unwrap();
            for x in 0..100 {
                let want = if x < 40 { 10.0 } else { 30.0 };
                assert_eq!(out.get(x, 0), Some(want), "run {} px, x = {x}", fill.run_px());
            }
        }
    }

    #[test]
    fn rows_already_in_view_and_rows_without_a_run_are_unchanged() {
        let near = map(30, 1, |x, _| if x < 3 { 0.5 * x as f32 } else { 2.0 });
        assert_eq!(OutOfViewFill::DEFAULT.apply(&near).unwrap(), near);
        // Every pixel out of view (a surface closer than the row is wide): nothing to fill from.
        let all_out = map(10, 1, |_, _| 50.0);
        assert_eq!(OutOfViewFill::new(2).unwrap().apply(&all_out).unwrap(), all_out);
    }

    #[test]
    fn a_stray_small_estimate_does_not_end_the_strip_and_holes_are_filled() {
        let mut values: Vec<f32> = (0..32).map(|x| if x < 12 { 40.0 } else { 12.0 }).collect();
        values[5] = 1.0; // in view, but alone
        let mut valid = vec![true; 32];
        valid[8] = false;
        let d = DisparityMap::new(32, 1, values, valid).unwrap();
        let out = OutOfViewFill::new(3).unwrap().apply(&d).unwrap();
        for x in 0..12 {
            assert_eq!(out.get(x, 0), Some(12.0), "x = {x}");
        }
        assert!(OutOfViewFill::new(0).is_err() && OutOfViewFill::new(257).is_err());
    }
}
