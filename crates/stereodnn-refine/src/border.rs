//! The left border's out-of-view strip: pixels of the left image whose match lies left of the
//! right image's first column.
//!
//! A left pixel at column `x` with disparity `d > x` has no match in the right image: nothing in
//! the pair tells its depth, and the network's estimate there is a guess (on a close surface at
//! the left border the strip is as wide as the disparity: up to 100 px on the Middlebury pairs,
//! where it held most of the errors). Classical pipelines mark these pixels invalid and fill them
//! from the nearest matched pixel on the same row (SGBM's border, then the KITTI devkit's
//! background interpolation); this filter does the same for a dense estimate: per row, the strip
//! ends at the first run of `run_px` consecutive valid pixels that are in view (`x − d ≥ 0`), and
//! every pixel left of it takes that first in-view pixel's disparity. Requiring a run, not one
//! pixel, keeps a stray small estimate inside the strip from ending it early.
//!
//! Cost: one pass over the map.

use stereodnn_core::DisparityMap;

use crate::RefineError;

/// Fill of the left border's out-of-view strip from the first matched pixels to its right (see
/// the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OutOfViewFill {
    run_px: usize,
}

impl OutOfViewFill {
    /// In-view pixels in a row that end the strip: of 1, 4, 8 and 16 on the six real validation
    /// pairs (scripts/real_validation.py), 16 gave the lowest mean D1 and the lowest worst-pair
    /// ratio to SGBM, 8 within 0.01 points of the mean.
    pub const DEFAULT_RUN_PX: usize = 16;
    /// The fill the commands use unless told otherwise.
    pub const DEFAULT: Self = Self { run_px: Self::DEFAULT_RUN_PX };

    /// A fill whose strip ends at a run of `run_px` (1 to 256) in-view pixels.
    pub fn new(run_px: usize) -> Result<Self, RefineError> {
        if !(1..=256).contains(&run_px) {
            return Err(RefineError::BadSetting(format!(
                "out-of-view fill run {run_px} px: must be 1 to 256"
            )));
        }
        Ok(Self { run_px })
    }

    /// In-view pixels that end the strip.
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
        for y in 0..h {
            let row = y * w..(y + 1) * w;
            let (vals, ok) = (&mut values[row.clone()], &mut valid[row]);
            let mut run = 0;
            let mut start = None;
            for x in 0..w {
                let in_view = ok[x] && x as f32 - vals[x] >= 0.0;
                run = if in_view { run + 1 } else { 0 };
                if run == self.run_px {
                    start = Some(x + 1 - self.run_px);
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
