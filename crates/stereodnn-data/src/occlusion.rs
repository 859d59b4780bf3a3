//! Occluded pixels from dense disparity truth alone.
//!
//! A loss that weights occluded pixels needs to know them after augmentation (scaling, crops) and
//! for both views, but datasets give at most the left view's mask (KITTI `disp_noc_0`), and it
//! would have to be resampled with every crop. Dense truth determines occlusion by itself: a left
//! pixel is hidden from the right camera when a pixel to its right lands on the same right-image
//! spot with a larger disparity (it is nearer), or when its match falls off the image. The two
//! kinds differ for a network: beside an object the hidden background continues the visible one
//! next to it, whereas in the border strip there is no match anywhere to continue.

/// Weights of occluded pixels in a loss over dense truth, visible pixels weighing 1.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OcclusionWeights {
    /// Pixels a nearer surface hides from the other view.
    pub hidden: f32,
    /// Pixels whose match lies outside the other image.
    pub out_of_view: f32,
}

impl OcclusionWeights {
    /// Every pixel weighs 1.
    pub const NONE: Self = Self { hidden: 1.0, out_of_view: 1.0 };
}

use stereodnn_core::View;

/// Neighbours whose disparities differ by more than this lie on different surfaces: the right
/// view shows no surface between them.
const SAME_SURFACE_PX: f32 = 1.0;

/// A pixel is hidden when the nearest surface at its match has a disparity larger than its own by
/// more than this (slanted surfaces change by up to half this between a match and the pixel centre
/// it is compared at).
const HIDDEN_BY_PX: f32 = 0.5;

/// What the other camera sees of a pixel's surface point.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Visibility {
    /// The pixel has no truth: nothing is known.
    Unknown,
    /// The point is seen: its match exists.
    Visible,
    /// A nearer surface hides the point (beside a foreground object).
    Hidden,
    /// The match lies outside the other image (the left view's left border strip, the right
    /// view's right one).
    OutOfView,
}

impl Visibility {
    /// Hidden or out of view: the pixel has no match.
    pub fn is_occluded(self) -> bool {
        matches!(self, Visibility::Hidden | Visibility::OutOfView)
    }
}

/// The visibility of each pixel of `disp_px` in the other view (row-major rows of `width`; any
/// number of rows, so a stacked `[B, 1, H, W]` batch works too). Pixels where `has_truth` is 0 are
/// [`Visibility::Unknown`] and hide nothing; so is a tail that is not a whole row.
///
/// Per row, the surfaces of this view are drawn into the other view's row as a depth buffer that
/// keeps the largest disparity at each pixel centre: each pixel, and the segment to its neighbour
/// where both lie on one surface, so that a surface stretched in the other view leaves no gaps.
/// A pixel is hidden when the buffer at its match holds a nearer surface than itself.
pub fn visibility(disp_px: &[f32], has_truth: &[f32], width: usize, view: View) -> Vec<Visibility> {
    let n = disp_px.len().min(has_truth.len());
    let mut out = vec![Visibility::Unknown; disp_px.len()];
    if width == 0 {
        return out;
    }
    let sign = match view {
        View::Left => -1.0,
        View::Right => 1.0,
    };
    let last = (width - 1) as f32;
    let mut nearest_px = vec![f32::NEG_INFINITY; width];
    for row in (0..n / width).map(|r| r * width..(r + 1) * width) {
        let (d, m, o) = (&disp_px[row.clone()], &has_truth[row.clone()], &mut out[row]);
        let at = |x: usize| x as f32 + sign * d[x];
        nearest_px.fill(f32::NEG_INFINITY);
        let mut draw = |u0: f32, d0: f32, u1: f32, d1: f32| {
            let (lo, hi) = (u0.min(u1).ceil().max(0.0), u0.max(u1).floor().min(last));
            let mut j = lo;
            while j <= hi {
                let t = if u1 != u0 { (j - u0) / (u1 - u0) } else { 0.0 };
                let slot = &mut nearest_px[j as usize];
                *slot = slot.max(d0 + t * (d1 - d0));
                j += 1.0;
            }
        };
        for x in 0..width {
            if m[x] <= 0.0 {
                continue;
            }
            let u = at(x);
            draw(u.round(), d[x], u.round(), d[x]);
            if x + 1 < width && m[x + 1] > 0.0 && (d[x + 1] - d[x]).abs() <= SAME_SURFACE_PX {
                draw(u, d[x], at(x + 1), d[x + 1]);
            }
        }
        for x in 0..width {
            if m[x] <= 0.0 {
                continue;
            }
            let u = at(x);
            o[x] = if !(-0.5..=last + 0.5).contains(&u) {
                Visibility::OutOfView
            } else if nearest_px[(u.round().max(0.0) as usize).min(width - 1)] > d[x] + HIDDEN_BY_PX {
                Visibility::Hidden
            } else {
                Visibility::Visible
            };
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::{generate, SynthConfig};

    fn occluded_pixels(disp_px: &[f32], has_truth: &[f32], width: usize, view: View) -> Vec<bool> {
        visibility(disp_px, has_truth, width, view).into_iter().map(Visibility::is_occluded).collect()
    }

    /// A fronto-parallel step: background 10 px, foreground 30 px from x = 50. The background from
    /// x = 30 to 49 lands on right pixels 20–39, which the foreground covers; the first 10 pixels
    /// (the left border strip) have no match at all.
    #[test]
    fn a_step_hides_the_disparity_difference_and_the_border() {
        let width = 80;
        let d: Vec<f32> = (0..width).map(|x| if x < 50 { 10.0 } else { 30.0 }).collect();
        let occ = occluded_pixels(&d, &vec![1.0; width], width, View::Left);
        let marked: Vec<usize> = (0..width).filter(|x| occ[*x]).collect();
        let want: Vec<usize> = (0..10).chain(30..50).collect();
        assert_eq!(marked, want);
        // The mirror image seen from the right camera: the foreground (0–19 in the right view at
        // 30 px) hides the background right pixels whose matches the foreground covers in the left.
        let dr: Vec<f32> = (0..width).map(|x| if x < 20 { 30.0 } else { 10.0 }).collect();
        let occ_r = occluded_pixels(&dr, &vec![1.0; width], width, View::Right);
        let marked_r: Vec<usize> = (0..width).filter(|x| occ_r[*x]).collect();
        let want_r: Vec<usize> = (20..40).chain(70..80).collect();
        assert_eq!(marked_r, want_r);
        let kinds = visibility(&d, &vec![1.0; width], width, View::Left);
        assert!(kinds[..10].iter().all(|k| *k == Visibility::OutOfView), "{:?}", &kinds[..10]);
        assert!(kinds[30..50].iter().all(|k| *k == Visibility::Hidden), "{:?}", &kinds[30..50]);
        assert_eq!(visibility(&dr, &vec![1.0; width], width, View::Right)[75], Visibility::OutOfView);
    }

    #[test]
    fn pixels_without_truth_neither_count_nor_hide() {
        let d = [5.0, 5.0, 9.0, 9.0];
        let none = occluded_pixels(&d, &[1.0, 1.0, 0.0, 0.0], 4, View::Left);
        assert_eq!(none, [true, true, false, false]); // only the border: x − 5 < −½
        assert_eq!(visibility(&d, &[1.0, 1.0, 0.0, 0.0], 4, View::Left)[2], Visibility::Unknown);
        let rows = occluded_pixels(&[0.0; 8], &[1.0; 8], 4, View::Left);
        assert!(rows.iter().all(|o| !o), "zero disparity hides nothing: {rows:?}");
    }

    /// Against the generator's own mask, which ray-traces every left pixel into the right camera:
    /// the two must agree on nearly every pixel, for slanted and curved surfaces too. A rule off
    /// by a pixel at each edge, or one that ignores the border, disagrees on several per cent.
    #[test]
    fn agrees_with_the_ray_traced_mask_of_synthetic_scenes() {
        let cfg = SynthConfig { width: 192, height: 96, max_disp: 48.0, ..SynthConfig::default() };
        let (mut disagree, mut occluded, mut total) = (0usize, 0usize, 0usize);
        for i in 0..6 {
            let s = generate(&cfg, 21, i).unwrap();
            let d = s.disp_left.as_ref().unwrap();
            let truth: Vec<f32> = d.valid().iter().map(|v| f32::from(u8::from(*v))).collect();
            let occ = occluded_pixels(d.values_px(), &truth, s.width(), View::Left);
            let noc = s.noc_mask.as_ref().unwrap();
            disagree += occ.iter().zip(noc).filter(|(o, v)| **o == **v).count();
            occluded += noc.iter().filter(|v| !**v).count();
            total += noc.len();
        }
        let frac = disagree as f64 / total as f64;
        assert!(occluded as f64 > 0.03 * total as f64, "too few occluded pixels to test: {occluded}");
        assert!(frac < 0.01, "disagree on {:.2} % of pixels ({occluded} occluded)", 100.0 * frac);
    }

    /// The right view is the left view of the mirrored pair: mirroring the rows of a right
    /// disparity map and marking it as a left one gives the right view's marks, mirrored. With the
    /// left view checked against ray tracing above, this checks the right view.
    #[test]
    fn the_right_view_is_the_mirrored_left_view() {
        let cfg = SynthConfig { width: 192, height: 96, max_disp: 48.0, ..SynthConfig::default() };
        let s = generate(&cfg, 22, 0).unwrap();
        let dr = s.disp_right.as_ref().unwrap().values_px();
        let w = s.width();
        let mirror = |v: &[f32]| -> Vec<f32> { v.chunks(w).flat_map(|r| r.iter().rev().copied()).collect() };
        let ones = vec![1.0; dr.len()];
        let right = visibility(dr, &ones, w, View::Right);
        let as_left = visibility(&mirror(dr), &ones, w, View::Left);
        let back: Vec<Visibility> = as_left.chunks(w).flat_map(|r| r.iter().rev().copied()).collect();
        assert_eq!(right, back);
        let count = right.iter().filter(|o| o.is_occluded()).count();
        assert!(count > dr.len() / 50, "right view: only {count} occluded pixels");
    }
}
