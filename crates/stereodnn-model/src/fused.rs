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
//! channels over P planes.
//!
//! The assembly of the P output planes from those three partial maps is one pass of its own
//! ([`assemble_forward`], with [`assemble_backward`] as its gradient) when training on flex; as
//! ordinary Burn ops (narrow, pad, add and cat per plane) it cost as much as the rest of the
//! layer and allocated a full-size gradient per narrow. Other devices use the Burn ops.
//!
//! The right-view volume `[f_R(x), f_L(x + j)]` is the left-view volume of the x-mirrored features,
//! so the right view runs the same code on flipped features with a flipped kernel and mirrors the
//! result.

use rayon::prelude::*;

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
    fused_concat_conv3d_with(features, view, conv, planes, true)
}

/// [`fused_concat_conv3d`] with the plane assembly as Burn ops even where the kernel applies
/// (`kernel = false`): the reference of tests and timings.
#[doc(hidden)]
pub fn fused_concat_conv3d_with(
    features: &FeaturePair,
    view: View,
    conv: &Conv3d,
    planes: usize,
    kernel: bool,
) -> Tensor<5> {
    let weight = conv.weight.val(); // [O, 2F, 3, 3, 3]
    let bias = conv.bias.as_ref().map(|b| b.val());
    let (partials, mirror) = match view {
        View::Left => (Partials::new(features.left.clone(), features.right.clone(), weight), false),
        View::Right => {
            let main = features.right.clone().flip([3]);
            let other = features.left.clone().flip([3]);
            (Partials::new(main, other, weight.flip([4])), true)
        }
    };
    let assembly = Assembly { planes, mirror };
    let fast =
        if kernel { crate::train_ops::assemble_planes(&partials, bias.clone(), assembly) } else { None };
    fast.unwrap_or_else(|| partials.assemble_with_burn_ops(bias, assembly))
}

fn conv_valid(x: Tensor<4>, w: Tensor<4>) -> Tensor<4> {
    conv2d(x, w, None, ConvOptions::new([1, 1], [0, 0], [1, 1], 1))
}

/// How the P output planes are laid out: the number of planes, and whether the result is
/// mirrored in x (the right view).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Assembly {
    /// Output planes P.
    pub planes: usize,
    /// Write column x at w − 1 − x.
    pub mirror: bool,
}

/// The three 2D convolutions of the left-view formulation, kernel depth kd of output channel o at
/// index `[.., o, kd, ..]`, so that one channel's partials are contiguous.
pub(crate) struct Partials {
    /// `conv2d(main, W_L[kd])`: `[B, O, 3, h, w]`.
    pub own: Tensor<5>,
    /// `conv2d(other, W_R[kd])` at u + 1 for u = x − j ∈ [−1, w): `[B, O, 3, h, w + 1]`.
    pub slid: Tensor<5>,
    /// The right tap of `W_R[kd]` alone, at u: `[B, O, 3, h, w]`.
    pub edge: Tensor<5>,
}

impl Partials {
    /// `main` is the reference view (the copied half), `other` the one slid right.
    fn new(main: Tensor<4>, other: Tensor<4>, weight: Tensor<5>) -> Self {
        let [o, c2, _, _, _] = weight.dims();
        let f = c2 / 2;
        let [b, _, h, w] = main.dims();
        let main_p = main.pad([(1, 1), (1, 1)], PadMode::Constant(0.0)); // [B, F, h+2, w+2]
        let other_p = other.clone().pad([(1, 1), (2, 1)], PadMode::Constant(0.0)); // [B, F, h+2, w+3]
        let other_v = other.pad([(1, 1), (0, 0)], PadMode::Constant(0.0)); // [B, F, h+2, w]
                                                                           // All three kernel depths in one conv2d per term: [O, 2F, kd, 3, 3] → [O·3, 2F, 3, 3]
                                                                           // (one big conv is cheaper than three, mostly in the backward).
        let wk = weight.permute([0, 2, 1, 3, 4]).reshape([3 * o, c2, 3, 3]);
        let wl = wk.clone().narrow(1, 0, f);
        let wr = wk.narrow(1, f, f);
        Self {
            own: conv_valid(main_p, wl).reshape([b, o, 3, h, w]),
            slid: conv_valid(other_p, wr.clone()).reshape([b, o, 3, h, w + 1]),
            edge: conv_valid(other_v, wr.narrow(3, 2, 1)).reshape([b, o, 3, h, w]),
        }
    }

    /// [`assemble_forward`] as ordinary Burn ops (any device, differentiable).
    fn assemble_with_burn_ops(self, bias: Option<Tensor<1>>, assembly: Assembly) -> Tensor<5> {
        let [b, o, _, h, w] = self.own.dims();
        let planes = assembly.planes;
        let depth = |t: &Tensor<5>, kd: usize| -> Tensor<4> {
            let width = t.dims()[4];
            t.clone().narrow(2, kd, 1).reshape([b, o, h, width])
        };
        let own: Vec<_> = (0..3).map(|kd| depth(&self.own, kd)).collect();
        let slid: Vec<_> = (0..3).map(|kd| depth(&self.slid, kd)).collect();
        let edge: Vec<_> = (0..3).map(|kd| depth(&self.edge, kd)).collect();

        // Right-half contribution of kernel depth kd to a plane at shift j.
        let right_part = |kd: usize, j: usize| -> Option<Tensor<4>> {
            if j > w {
                return None; // the slid half is all zero (u = x − j < −1 everywhere)
            }
            let start = usize::from(j == 0); // u ≥ −1: skip u = −1 only when j = 0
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
                    let Some(j) = shift(d, kd, planes) else {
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
        let out = match bias {
            Some(bias) => out + bias.reshape([1, o, 1, 1, 1]),
            None => out,
        };
        if assembly.mirror {
            out.flip([4])
        } else {
            out
        }
    }
}

/// The shift j of kernel depth kd at output plane d, where it lies inside the volume.
fn shift(d: usize, kd: usize, planes: usize) -> Option<usize> {
    (d + kd).checked_sub(1).filter(|&j| j < planes)
}

/// Where the slid map enters a plane at shift j: output columns `x ≥ x0` read `slid[x − j + 1]`,
/// starting at slid index `s0`; `None` when the whole right half is zero (j > w).
fn slid_window(j: usize, w: usize) -> Option<(usize, usize)> {
    (j <= w).then(|| {
        let x0 = j.saturating_sub(1);
        (x0, x0 + 1 - j)
    })
}

/// The P output planes from the partial maps ([`Partials`] as slices) and the bias `[O]`.
///
/// # Shapes
/// - `[b, o, h, w]`: own, edge `[b, o, 3, h, w]`, slid `[b, o, 3, h, w + 1]` → `[b, o, P, h, w]`
pub fn assemble_forward(
    own: &[f32],
    slid: &[f32],
    edge: &[f32],
    bias: &[f32],
    [b, o, h, w]: [usize; 4],
    assembly: Assembly,
) -> Vec<f32> {
    let p = assembly.planes;
    let (plane, wide) = (h * w, h * (w + 1));
    let mut out = vec![0.0f32; b * o * p * plane];
    if out.is_empty() {
        return out;
    }
    // One task per (item, channel): its partials (3 planes each) are read once, row by row, while
    // the P output rows of that row index are written.
    out.par_chunks_mut(p * plane).enumerate().for_each(|(bo, block)| {
        let own = &own[bo * 3 * plane..][..3 * plane];
        let slid = &slid[bo * 3 * wide..][..3 * wide];
        let edge = &edge[bo * 3 * plane..][..3 * plane];
        let mut row = vec![0.0f32; w];
        for y in 0..h {
            for d in 0..p {
                row.fill(bias[bo % o]);
                for kd in 0..3 {
                    let Some(j) = shift(d, kd, p) else { continue };
                    for (r, &v) in row.iter_mut().zip(&own[(kd * h + y) * w..][..w]) {
                        *r += v;
                    }
                    let Some((x0, s0)) = slid_window(j, w) else { continue };
                    let slid_row = &slid[(kd * h + y) * (w + 1)..][..w + 1];
                    for (r, &v) in row[x0..].iter_mut().zip(&slid_row[s0..]) {
                        *r += v;
                    }
                    if j >= 1 {
                        row[w - 1] -= edge[(kd * h + y) * w + w - j];
                    }
                }
                let dst = &mut block[(d * h + y) * w..][..w];
                if assembly.mirror {
                    dst.iter_mut().zip(row.iter().rev()).for_each(|(o, &r)| *o = r);
                } else {
                    dst.copy_from_slice(&row);
                }
            }
        }
    });
    out
}

/// Gradients of [`assemble_forward`] with respect to own, slid, edge and bias, from the output
/// gradient `[b, o, P, h, w]` (the assembly is linear, so the inputs are not needed).
pub fn assemble_backward(
    grad: &[f32],
    [b, o, h, w]: [usize; 4],
    assembly: Assembly,
) -> (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>) {
    let p = assembly.planes;
    let (plane, wide) = (h * w, h * (w + 1));
    let mut g_own = vec![0.0f32; b * o * 3 * plane];
    let mut g_slid = vec![0.0f32; b * o * 3 * wide];
    let mut g_edge = vec![0.0f32; b * o * 3 * plane];
    let mut bias_parts = vec![0.0f64; b * o];
    if plane == 0 || p == 0 {
        return (g_own, g_slid, g_edge, vec![0.0; o]);
    }
    g_own
        .par_chunks_mut(3 * plane)
        .zip(g_slid.par_chunks_mut(3 * wide))
        .zip(g_edge.par_chunks_mut(3 * plane))
        .zip(bias_parts.par_iter_mut())
        .enumerate()
        .for_each(|(bo, (((g_own, g_slid), g_edge), bias_part))| {
            let block = &grad[bo * p * plane..][..p * plane];
            let mut row = vec![0.0f32; w];
            let mut sum = 0.0f64;
            for y in 0..h {
                for d in 0..p {
                    let src = &block[(d * h + y) * w..][..w];
                    if assembly.mirror {
                        row.iter_mut().zip(src.iter().rev()).for_each(|(r, &g)| *r = g);
                    } else {
                        row.copy_from_slice(src);
                    }
                    sum += crate::train_ops::sum(&row);
                    for kd in 0..3 {
                        let Some(j) = shift(d, kd, p) else { continue };
                        for (a, &g) in g_own[(kd * h + y) * w..][..w].iter_mut().zip(&row) {
                            *a += g;
                        }
                        let Some((x0, s0)) = slid_window(j, w) else { continue };
                        let slid_row = &mut g_slid[(kd * h + y) * (w + 1)..][..w + 1];
                        for (a, &g) in slid_row[s0..].iter_mut().zip(&row[x0..]) {
                            *a += g;
                        }
                        if j >= 1 {
                            g_edge[(kd * h + y) * w + w - j] -= row[w - 1];
                        }
                    }
                }
            }
            *bias_part = sum;
        });
    let g_bias = (0..o).map(|c| (0..b).map(|i| bias_parts[i * o + c]).sum::<f64>() as f32).collect();
    (g_own, g_slid, g_edge, g_bias)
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

    /// Flex training takes the one-pass assembly; plain flex (inference) keeps Burn's ops.
    #[test]
    fn kernel_assembly_serves_flex_training_only() {
        for (device, served) in [(Device::flex().autodiff(), true), (Device::flex(), false)] {
            let features = |seed: u64| {
                device.seed(seed);
                Tensor::<4>::random([1, 2, 3, 4], Distribution::Normal(0.0, 1.0), &device)
            };
            let weight = Tensor::<5>::random([2, 4, 3, 3, 3], Distribution::Normal(0.0, 1.0), &device);
            let partials = Partials::new(features(1), features(2), weight);
            let out =
                crate::train_ops::assemble_planes(&partials, None, Assembly { planes: 3, mirror: false });
            assert_eq!(out.is_some(), served);
        }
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
                let burn_ops = fused_concat_conv3d_with(&pair, view, &conv, planes, false);
                let err = max_abs_diff(burn_ops.clone(), fused.clone());
                assert!(err <= 1e-5 * max_abs(naive.clone()).max(1.0), "Burn-ops vs kernel assembly: {err}");
                let scale = max_abs(naive.clone());
                let err = max_abs_diff(naive.clone(), fused.clone());
                assert!(err <= 1e-5 * scale.max(1.0), "{view:?} h{h} w{w} P{planes}: forward error {err}");

                let g_naive = (naive * probe.clone()).sum().backward();
                let g_fused = (fused * probe.clone()).sum().backward();
                let g_burn_ops = (burn_ops * probe).sum().backward();
                let pairs = [
                    ("left", left.grad(&g_naive), left.grad(&g_fused)),
                    ("right", right.grad(&g_naive), right.grad(&g_fused)),
                    ("left (Burn ops)", left.grad(&g_naive), left.grad(&g_burn_ops)),
                    ("right (Burn ops)", right.grad(&g_naive), right.grad(&g_burn_ops)),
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
