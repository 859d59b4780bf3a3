//! Cost volumes at half resolution (paper layer 11), left and right view.
//!
//! Conventions (redtail's released runtime, docs/WEIGHTS.md): plane j of the left-view concat
//! volume is `[f_L(y, x), f_R(y, x − j)]`, the left half copied for every j and never zeroed, the
//! right half 0 where x < j. The right-view volume mirrors it: `[f_R(y, x), f_L(y, x + j)]`, 0 where
//! x + j ≥ w. Correlation: `sum_c` of the product of the two halves (1 channel).

use burn::prelude::*;
use burn::tensor::ops::PadMode;

use crate::config::CostVolumeKind;
use crate::features::FeaturePair;

pub use stereodnn_core::View;

/// A cost volume `[B, C, P, h, w]` (conv3d layout, depth = disparity plane).
#[derive(Clone, Debug)]
pub struct CostVolume {
    /// The volume, `[B, C, P, h, w]`; C = 2F (concat) or 1 (correlation).
    pub tensor: Tensor<5>,
    /// How it was built.
    pub kind: CostVolumeKind,
    /// Its reference view.
    pub view: View,
}

/// `out(x) = f(x − shift)` along the last axis, 0 where `x < shift`.
///
/// # Shapes
/// - f: `[B, C, h, w]` → `[B, C, h, w]`
pub fn shift_right(f: Tensor<4>, shift: usize) -> Tensor<4> {
    let w = f.dims()[3];
    if shift == 0 {
        f
    } else if shift >= w {
        f.zeros_like()
    } else {
        f.narrow(3, 0, w - shift).pad([(shift, 0)], PadMode::Constant(0.0))
    }
}

/// `out(x) = f(x + shift)` along the last axis, 0 where `x + shift ≥ w`.
///
/// # Shapes
/// - f: `[B, C, h, w]` → `[B, C, h, w]`
pub fn shift_left(f: Tensor<4>, shift: usize) -> Tensor<4> {
    let w = f.dims()[3];
    if shift == 0 {
        f
    } else if shift >= w {
        f.zeros_like()
    } else {
        f.narrow(3, shift, w - shift).pad([(0, shift)], PadMode::Constant(0.0))
    }
}

/// The other view's features moved to the reference view for plane `j`.
fn slide(other: Tensor<4>, view: View, j: usize) -> Tensor<4> {
    match view {
        View::Left => shift_right(other, j),
        View::Right => shift_left(other, j),
    }
}

impl CostVolume {
    /// Builds the volume of `planes` disparity planes for `view`.
    ///
    /// # Shapes
    /// - features: `[B, F, h, w]` each → tensor `[B, 2F or 1, planes, h, w]`
    pub fn build(features: &FeaturePair, kind: CostVolumeKind, view: View, planes: usize) -> Self {
        let (main, other) = match view {
            View::Left => (features.left.clone(), features.right.clone()),
            View::Right => (features.right.clone(), features.left.clone()),
        };
        let [b, f, h, w] = main.dims();
        let tensor = match kind {
            CostVolumeKind::Concat => {
                let own = main.unsqueeze_dim::<5>(2).expand([b, f, planes, h, w]); // [B, F, P, h, w]
                let slid: Vec<Tensor<5>> = (0..planes)
                    .map(|j| slide(other.clone(), view, j).unsqueeze_dim(2)) // [B, F, 1, h, w]
                    .collect();
                Tensor::cat(vec![own, Tensor::cat(slid, 2)], 1) // [B, 2F, P, h, w]
            }
            CostVolumeKind::Correlation => {
                let planes: Vec<Tensor<5>> = (0..planes)
                    .map(|j| (main.clone() * slide(other.clone(), view, j)).sum_dim(1).unsqueeze_dim(2))
                    .collect(); // [B, 1, 1, h, w] each
                Tensor::cat(planes, 2) // [B, 1, P, h, w]
            }
        };
        Self { tensor, kind, view }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use burn::tensor::{Distribution, TensorData};

    pub(crate) fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().try_into_vec_as::<f32>().unwrap()
    }

    /// Naive reference: element (c, j, y, x) of the volume from loops over plain vectors.
    fn naive(l: &[f32], r: &[f32], dims: [usize; 4], kind: CostVolumeKind, view: View, p: usize) -> Vec<f32> {
        let [b, f, h, w] = dims;
        let at = |v: &[f32], bi: usize, c: usize, y: usize, x: usize| v[((bi * f + c) * h + y) * w + x];
        let (main, other) = if view == View::Left { (l, r) } else { (r, l) };
        let other_x = |x: usize, j: usize| -> Option<usize> {
            match view {
                View::Left => x.checked_sub(j),
                View::Right => (x + j < w).then_some(x + j),
            }
        };
        let mut out = Vec::new();
        for bi in 0..b {
            match kind {
                CostVolumeKind::Concat => {
                    for c in 0..2 * f {
                        for j in 0..p {
                            for y in 0..h {
                                for x in 0..w {
                                    out.push(if c < f {
                                        at(main, bi, c, y, x)
                                    } else {
                                        other_x(x, j).map_or(0.0, |xo| at(other, bi, c - f, y, xo))
                                    });
                                }
                            }
                        }
                    }
                }
                CostVolumeKind::Correlation => {
                    for j in 0..p {
                        for y in 0..h {
                            for x in 0..w {
                                out.push(other_x(x, j).map_or(0.0, |xo| {
                                    (0..f).map(|c| at(main, bi, c, y, x) * at(other, bi, c, y, xo)).sum()
                                }));
                            }
                        }
                    }
                }
            }
        }
        out
    }

    #[test]
    fn volumes_match_naive_reference_both_views() {
        let device = Device::flex();
        let dims = [2, 3, 2, 5];
        let l = Tensor::<4>::random(dims, Distribution::Normal(0.0, 1.0), &device);
        let r = Tensor::<4>::random(dims, Distribution::Normal(0.0, 1.0), &device);
        let (lv, rv) = (to_vec(l.clone()), to_vec(r.clone()));
        let pair = FeaturePair { left: l, right: r };
        // 7 planes > w = 5: planes beyond the width are all-zero on the slid side.
        for kind in [CostVolumeKind::Concat, CostVolumeKind::Correlation] {
            for view in [View::Left, View::Right] {
                let vol = CostVolume::build(&pair, kind, view, 7);
                let c = if kind == CostVolumeKind::Concat { 6 } else { 1 };
                assert_eq!(vol.tensor.dims(), [2, c, 7, 2, 5]);
                let got = to_vec(vol.tensor);
                let want = naive(&lv, &rv, dims, kind, view, 7);
                let err = got.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
                assert!(err < 1e-5, "{kind:?} {view:?}: max error {err}");
            }
        }
    }

    #[test]
    fn shifts_fill_zeros() {
        let device = Device::flex();
        let f = Tensor::<4>::from_data(TensorData::new(vec![1.0f32, 2.0, 3.0, 4.0], [1, 1, 1, 4]), &device);
        assert_eq!(to_vec(shift_right(f.clone(), 1)), vec![0.0, 1.0, 2.0, 3.0]);
        assert_eq!(to_vec(shift_left(f.clone(), 2)), vec![3.0, 4.0, 0.0, 0.0]);
        assert_eq!(to_vec(shift_right(f, 9)), vec![0.0; 4]);
    }
}
