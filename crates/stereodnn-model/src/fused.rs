//! The first 3D conv over a concat volume, computed without the volume.
//!
//! For the left view, plane j of the volume is `[f_L(x), f_R(x − j)]` (right half 0 where x < j).
//! A 3×3×3 conv (padding 1) splits by kernel depth offset kd ∈ {0, 1, 2} and by input half:
//!
//! ```text
//! out_d = b + Σ_kd [ 0 ≤ j < P ] · ( conv2d(f_L, W_L[kd]) + conv2d(S_j f_R, W_R[kd]) ),  j = d + kd − 1
//! ```
//!
//! where `S_j` is the shift by j pixels with zero fill. The left term does not depend on j: one
//! conv2d per kd. The right term is `conv2d(f_R, W_R[kd])` shifted by j, except at two borders,
//! handled exactly: the column x = j − 1 sees `f_R(0)` through the kernel's right tap (so the
//! conv is evaluated on u = x − j ∈ [−1, w)), and the last column x = w − 1 must not see
//! `f_R(w − j)` (the volume's zero padding at x = w), which is subtracted with a 3×1 conv of the
//! kernel's right tap. The cost is 3 + 3 + 1 conv2d of F channels instead of a conv3d of 2F
//! channels over P planes; everything is ordinary differentiable Burn ops.
//!
//! The right-view volume `[f_R(x), f_L(x + j)]` is the left-view volume of the x-mirrored features,
//! so the right view runs the same code on flipped features with a flipped kernel.

use crate::train_ops::conv2d;
use burn::nn::conv::Conv3d;
use burn::prelude::*;
use burn::tensor::ops::{ConvOptions, PadMode};

use crate::cost_volume::View;
use crate::features::FeaturePair;

/// `conv3d(CostVolume::build(features, Concat, view, planes), conv)` before the activation, without
/// building the volume. `conv` must be a 3×3×3 conv, stride 1, padding 1, taking 2F channels.
///
/// # Shapes
/// - features: `[B, F, h, w]` each → `[B, O, planes, h, w]`
pub fn fused_concat_conv3d(features: &FeaturePair, view: View, conv: &Conv3d, planes: usize) -> Tensor<5> {
    let weight = conv.weight.val(); // [O, 2F, 3, 3, 3]
    let bias = conv.bias.as_ref().map(|b| b.val());
    match view {
        View::Left => fused_left(features.left.clone(), features.right.clone(), weight, bias, planes),
        View::Right => {
            let main = features.right.clone().flip([3]);
            let other = features.left.clone().flip([3]);
            fused_left(main, other, weight.flip([4]), bias, planes).flip([4])
        }
    }
}

fn conv_valid(x: Tensor<4>, w: Tensor<4>) -> Tensor<4> {
    conv2d(x, w, None, ConvOptions::new([1, 1], [0, 0], [1, 1], 1))
}

/// Left-view fused conv: `main` is the reference view (copied half), `other` is slid right.
fn fused_left(
    main: Tensor<4>,
    other: Tensor<4>,
    weight: Tensor<5>,
    bias: Option<Tensor<1>>,
    planes: usize,
) -> Tensor<5> {
    let [o, c2, _, _, _] = weight.dims();
    let f = c2 / 2;
    let [_, _, _, w] = main.dims();
    let main_p = main.pad([(1, 1), (1, 1)], PadMode::Constant(0.0)); // [B, F, h+2, w+2]
                                                                     // u = x − j ∈ [−1, w): one extra column on the left.
    let other_p = other.clone().pad([(1, 1), (2, 1)], PadMode::Constant(0.0)); // [B, F, h+2, w+3]
    let other_v = other.pad([(1, 1), (0, 0)], PadMode::Constant(0.0)); // [B, F, h+2, w]

    // All three kernel depths in one conv2d per term: [O, 2F, kd, 3, 3] → [kd·O, 2F, 3, 3], so
    // output channel kd·O + o is depth offset kd (one big conv is cheaper than three, mostly in
    // the backward).
    let wk = weight.permute([2, 0, 1, 3, 4]).reshape([3 * o, c2, 3, 3]);
    let wl = wk.clone().narrow(1, 0, f);
    let wr = wk.narrow(1, f, f);
    let split =
        |t: Tensor<4>| -> Vec<Tensor<4>> { (0..3).map(|kd| t.clone().narrow(1, kd * o, o)).collect() };
    let own = split(conv_valid(main_p, wl)); // conv2d(main, W_L[kd]): [B, O, h, w] each
    let slid = split(conv_valid(other_p, wr.clone())); // conv2d(other, W_R[kd]) at u + 1: [B, O, h, w+1]
    let edge = split(conv_valid(other_v, wr.narrow(3, 2, 1))); // right tap only, at u: [B, O, h, w]

    // Right-half contribution of kernel depth kd to a plane at shift j.
    let right_part = |kd: usize, j: usize| -> Option<Tensor<4>> {
        if j > w {
            return None; // the slid half is all zero (u = x − j < −1 everywhere)
        }
        let start = usize::from(j == 0); // index of u = max(−1, −j) + 1 ... clipped to u ≥ −1
        let raw = slid[kd].clone().narrow(3, start, w + 1 - j - start); // u ∈ [max(−1,−j), w − j)
        let raw = if j > 1 { raw.pad([(j - 1, 0)], PadMode::Constant(0.0)) } else { raw }; // [B, O, h, w]
        if j == 0 {
            return Some(raw);
        }
        // Remove the tap that saw f(w − j) through the volume's zero padding at x = w.
        let fix = edge[kd].clone().narrow(3, w - j, 1).pad([(w - 1, 0)], PadMode::Constant(0.0));
        Some(raw - fix)
    };

    let out: Vec<Tensor<5>> = (0..planes)
        .map(|d| {
            let mut acc: Option<Tensor<4>> = None;
            for (kd, own_kd) in own.iter().enumerate() {
                let Some(j) = (d + kd).checked_sub(1).filter(|&j| j < planes) else {
                    continue; // plane outside [0, P): the volume's zero padding along d
                };
                let mut term = own_kd.clone();
                if let Some(r) = right_part(kd, j) {
                    term = term + r;
                }
                acc = Some(match acc {
                    Some(a) => a + term,
                    None => term,
                });
            }
            // planes ≥ 1, so at least kd = 1 contributed.
            acc.unwrap_or_else(|| own[1].zeros_like()).unsqueeze_dim(2) // [B, O, 1, h, w]
        })
        .collect();
    let out = Tensor::cat(out, 2); // [B, O, P, h, w]
    match bias {
        Some(b) => out + b.reshape([1, o, 1, 1, 1]),
        None => out,
    }
}

/// The per-plane formulation of [`fused_concat_conv3d`] (the first version: ~15 small ops per
/// plane); kept for timing comparisons.
#[doc(hidden)]
pub fn fused_concat_conv3d_per_plane(
    features: &FeaturePair,
    view: View,
    conv: &Conv3d,
    planes: usize,
) -> Tensor<5> {
    let weight = conv.weight.val();
    let bias = conv.bias.as_ref().map(|b| b.val());
    match view {
        View::Left => {
            fused_left_per_plane(features.left.clone(), features.right.clone(), weight, bias, planes)
        }
        View::Right => {
            let main = features.right.clone().flip([3]);
            let other = features.left.clone().flip([3]);
            fused_left_per_plane(main, other, weight.flip([4]), bias, planes).flip([4])
        }
    }
}

/// Left-view fused conv: `main` is the reference view (copied half), `other` is slid right.
fn fused_left_per_plane(
    main: Tensor<4>,
    other: Tensor<4>,
    weight: Tensor<5>,
    bias: Option<Tensor<1>>,
    planes: usize,
) -> Tensor<5> {
    let [o, c2, _, _, _] = weight.dims();
    let f = c2 / 2;
    let [_, _, _, w] = main.dims();
    let main_p = main.pad([(1, 1), (1, 1)], PadMode::Constant(0.0)); // [B, F, h+2, w+2]
                                                                     // u = x − j ∈ [−1, w): one extra column on the left.
    let other_p = other.clone().pad([(1, 1), (2, 1)], PadMode::Constant(0.0)); // [B, F, h+2, w+3]
    let other_v = other.pad([(1, 1), (0, 0)], PadMode::Constant(0.0)); // [B, F, h+2, w]

    let mut own = Vec::with_capacity(3); // conv2d(main, W_L[kd]): [B, O, h, w]
    let mut slid = Vec::with_capacity(3); // conv2d(other, W_R[kd]) at u + 1: [B, O, h, w+1]
    let mut edge = Vec::with_capacity(3); // right tap only, at u: [B, O, h, w]
    for kd in 0..3 {
        let wk = weight.clone().narrow(2, kd, 1).reshape([o, c2, 3, 3]);
        let wl = wk.clone().narrow(1, 0, f);
        let wr = wk.narrow(1, f, f);
        own.push(conv_valid(main_p.clone(), wl));
        slid.push(conv_valid(other_p.clone(), wr.clone()));
        edge.push(conv_valid(other_v.clone(), wr.narrow(3, 2, 1)));
    }

    // Right-half contribution of kernel depth kd to a plane at shift j.
    let right_part = |kd: usize, j: usize| -> Option<Tensor<4>> {
        if j > w {
            return None; // the slid half is all zero (u = x − j < −1 everywhere)
        }
        let start = usize::from(j == 0); // index of u = max(−1, −j) + 1 ... clipped to u ≥ −1
        let raw = slid[kd].clone().narrow(3, start, w + 1 - j - start); // u ∈ [max(−1,−j), w − j)
        let raw = if j > 1 { raw.pad([(j - 1, 0)], PadMode::Constant(0.0)) } else { raw }; // [B, O, h, w]
        if j == 0 {
            return Some(raw);
        }
        // Remove the tap that saw f(w − j) through the volume's zero padding at x = w.
        let fix = edge[kd].clone().narrow(3, w - j, 1).pad([(w - 1, 0)], PadMode::Constant(0.0));
        Some(raw - fix)
    };

    let out: Vec<Tensor<5>> = (0..planes)
        .map(|d| {
            let mut acc: Option<Tensor<4>> = None;
            for (kd, own_kd) in own.iter().enumerate() {
                let Some(j) = (d + kd).checked_sub(1).filter(|&j| j < planes) else {
                    continue; // plane outside [0, P): the volume's zero padding along d
                };
                let mut term = own_kd.clone();
                if let Some(r) = right_part(kd, j) {
                    term = term + r;
                }
                acc = Some(match acc {
                    Some(a) => a + term,
                    None => term,
                });
            }
            // planes ≥ 1, so at least kd = 1 contributed.
            acc.unwrap_or_else(|| own[1].zeros_like()).unsqueeze_dim(2) // [B, O, 1, h, w]
        })
        .collect();
    let out = Tensor::cat(out, 2); // [B, O, P, h, w]
    match bias {
        Some(b) => out + b.reshape([1, o, 1, 1, 1]),
        None => out,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::CostVolumeKind;
    use crate::cost_volume::CostVolume;
    use crate::layers::{conv3d, Gain};
    use burn::module::Param;
    use burn::tensor::Distribution;

    fn max_abs_diff<const D: usize>(a: Tensor<D>, b: Tensor<D>) -> f32 {
        (a - b).abs().max().into_scalar::<f32>()
    }

    fn max_abs<const D: usize>(a: Tensor<D>) -> f32 {
        a.abs().max().into_scalar::<f32>()
    }

    /// Fused and naive (volume + conv3d) agree, forward and all gradients, for both views, with
    /// more planes than columns, one plane, and odd widths.
    #[test]
    fn fused_equals_naive_forward_and_gradients() {
        let device = Device::flex().autodiff();
        device.seed(7);
        let (b, f, o) = (2, 3, 4);
        for &(h, w, planes) in &[
            (3usize, 5usize, 3usize),
            (2, 7, 1),
            (4, 5, 8),
            (3, 1, 2),
            (1, 6, 6),
            (2, 4, 2),
            (3, 6, 5),
            (2, 3, 4),
        ] {
            for view in [View::Left, View::Right] {
                let mut conv = conv3d(2 * f, o, 1, Gain::HE, &device);
                conv.weight = Param::from_tensor(Tensor::random(
                    [o, 2 * f, 3, 3, 3],
                    Distribution::Normal(0.0, 1.0),
                    &device,
                ));
                let left =
                    Tensor::<4>::random([b, f, h, w], Distribution::Normal(0.0, 1.0), &device).require_grad();
                let right =
                    Tensor::<4>::random([b, f, h, w], Distribution::Normal(0.0, 1.0), &device).require_grad();
                let probe =
                    Tensor::<5>::random([b, o, planes, h, w], Distribution::Normal(0.0, 1.0), &device);
                let pair = FeaturePair { left: left.clone(), right: right.clone() };

                let naive =
                    conv.forward(CostVolume::build(&pair, CostVolumeKind::Concat, view, planes).tensor);
                let fused = fused_concat_conv3d(&pair, view, &conv, planes);
                assert_eq!(fused.dims(), [b, o, planes, h, w]);
                let per_plane = fused_concat_conv3d_per_plane(&pair, view, &conv, planes);
                let err = max_abs_diff(per_plane, fused.clone());
                assert!(err <= 1e-5 * max_abs(naive.clone()).max(1.0), "per-plane vs merged: {err}");
                let scale = max_abs(naive.clone());
                let err = max_abs_diff(naive.clone(), fused.clone());
                assert!(err <= 1e-5 * scale.max(1.0), "{view:?} h{h} w{w} P{planes}: forward error {err}");

                let g_naive = (naive * probe.clone()).sum().backward();
                let g_fused = (fused * probe).sum().backward();
                let pairs = [
                    ("left", left.grad(&g_naive), left.grad(&g_fused)),
                    ("right", right.grad(&g_naive), right.grad(&g_fused)),
                ];
                for (name, gn, gf) in pairs {
                    let (gn, gf) = (gn.unwrap(), gf.unwrap());
                    let err = max_abs_diff(gn.clone(), gf);
                    let scale = max_abs(gn);
                    assert!(
                        err <= 1e-5 * scale.max(1.0),
                        "{view:?} h{h} w{w} P{planes}: grad {name} error {err}"
                    );
                }
                let weight = conv.weight.val();
                let (gn, gf) = (weight.grad(&g_naive).unwrap(), weight.grad(&g_fused).unwrap());
                let err = max_abs_diff(gn.clone(), gf);
                let scale = max_abs(gn);
                assert!(
                    err <= 1e-5 * scale.max(1.0),
                    "{view:?} h{h} w{w} P{planes}: weight grad error {err}"
                );
                let bias = conv.bias.as_ref().unwrap().val();
                let (gn, gf) = (bias.grad(&g_naive).unwrap(), bias.grad(&g_fused).unwrap());
                let err = max_abs_diff(gn.clone(), gf);
                assert!(err <= 1e-5 * max_abs(gn).max(1.0), "bias grad error {err}");
            }
        }
    }
}
