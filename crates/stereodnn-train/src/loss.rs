//! The paper's semi-supervised loss (Smolyanskiy et al. 2018, Eq. 1–5):
//!
//! `L = λ1 E_image + λ2 E_lidar + λ3 E_lr + λ4 E_ds`, each term summed over the left and the right view
//! (the single-tower network has no right disparity: every right-view term is dropped).
//!
//! Conventions (documented here once, relied on by the trainer and the tests):
//! - Disparities are positive, a left pixel `x` matches the right pixel `x − d` (the network contract's
//!   cost volume pairs `f_L(x)` with `f_R(x − d)`). The paper defines `w_lr(I,d)(x,y) = I(x − d, y)` and
//!   `w_rl(I,d)(x,y) = I(x + d, y)`; [`warp_lr`] and [`warp_rl`] implement exactly these. The paper's
//!   pairing `Ĩ^l = w_rl(I_r, d_l)`, read literally with these definitions, samples the right image at
//!   `x + d`, which contradicts its own matching convention and MonoDepth's code it follows; we apply the
//!   warps the way the geometry requires: `Ĩ^l = w_lr(I_r, d_l)`, `Ĩ^r = w_rl(I_l, d_r)`,
//!   `d̃^l = w_lr(d_r, d_l)`, `d̃^r = w_rl(d_l, d_r)`. A test checks that a pair shifted by a known
//!   disparity has zero photometric error at that disparity.
//! - Bilinear interpolation along `x` only (rows are rectified), differentiable in the disparity and in
//!   the sampled tensor. Out of the image the sample coordinate is clamped to `[0, W − 1]` (border
//!   padding): this is what MonoDepth's `bilinear_sampler_1d_h` (edge padding), which the paper's loss
//!   follows, does. Clamped pixels give a zero gradient with respect to the disparity.
//! - SSIM on 3×3 windows (average pooling, stride 1, no padding, as MonoDepth), `c1 = 1e-4`,
//!   `c2 = 1e-3`; `E_image = α · mean((1 − SSIM)/2) + (1 − α) · mean|I − Ĩ|`, α = 0.85 (the SSIM mean is
//!   over the `(H−2)×(W−2)` valid windows, the L1 mean over all pixels and channels).
//! - The network outputs disparity in pixels; the paper's network works in disparity / D ∈ [0, 1] ("the
//!   LIDAR values were scaled to be between 0 and 1"). `E_lidar`, `E_lr` and `E_ds` are therefore computed
//!   on disparities divided by the max disparity D, so the paper's λ values keep their meaning; the warps
//!   use pixels.
//! - `E_lidar`: L1 averaged over the pixels that have LIDAR (mask 1), 0 when a batch has none.
//! - `E_ds = mean |∂x d| e^{−|∂x I|} + mean |∂y d| e^{−|∂y I|}`, forward differences, `|∂I|` the mean over
//!   the colour channels of the absolute image gradient.

use burn::tensor::module::avg_pool2d;
use burn::tensor::ops::AvgPoolOptions;
use burn::tensor::{Int, Tensor};
use serde::{Deserialize, Serialize};

// One definition of the image term's constants, shared with the evaluation's photometric error.
/// SSIM constant `c1` (paper, Eq. 5).
pub const SSIM_C1: f32 = stereodnn_metrics::photometric::SSIM_C1 as f32;
/// SSIM constant `c2` (paper, Eq. 5).
pub const SSIM_C2: f32 = stereodnn_metrics::photometric::SSIM_C2 as f32;
/// Weight of the SSIM part of the photometric term (paper: α = 0.85).
pub const PHOTO_ALPHA: f32 = stereodnn_metrics::photometric::PHOTO_ALPHA as f32;

/// The weights λ1..λ4 of Eq. 1.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LossWeights {
    /// λ1: photometric consistency `E_image`.
    pub image: f32,
    /// λ2: sparse LIDAR `E_lidar`.
    pub lidar: f32,
    /// λ3: left-right consistency `E_lr`.
    pub lr: f32,
    /// λ4: edge-aware smoothness `E_ds`.
    pub smooth: f32,
}

/// The λ presets of the paper (Sec. 4) and of the issue.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LossPreset {
    /// Supervised only: λ2 = 1, all else 0.
    Lidar,
    /// Unsupervised only: λ1 = λ3 = 1, λ4 = 0.1.
    Photo,
    /// Semi-supervised: λ1 = 0.01, λ2 = 1, λ3 = 0.1, λ4 = 0.1.
    LidarPhoto,
    /// The KITTI submission run: λ1 = 0.01, λ2 = 1, λ3 = λ4 = 0.1.
    KittiSubmission,
}

impl LossPreset {
    /// All presets, in the order of the paper.
    pub const ALL: [LossPreset; 4] =
        [LossPreset::Lidar, LossPreset::Photo, LossPreset::LidarPhoto, LossPreset::KittiSubmission];

    /// The preset's name as written in configs (`lidar`, `photo`, `lidar+photo`, `kitti-submission`).
    pub fn name(self) -> &'static str {
        match self {
            LossPreset::Lidar => "lidar",
            LossPreset::Photo => "photo",
            LossPreset::LidarPhoto => "lidar+photo",
            LossPreset::KittiSubmission => "kitti-submission",
        }
    }

    /// The weights of this preset.
    pub fn weights(self) -> LossWeights {
        match self {
            LossPreset::Lidar => LossWeights { image: 0.0, lidar: 1.0, lr: 0.0, smooth: 0.0 },
            LossPreset::Photo => LossWeights { image: 1.0, lidar: 0.0, lr: 1.0, smooth: 0.1 },
            LossPreset::LidarPhoto | LossPreset::KittiSubmission => {
                LossWeights { image: 0.01, lidar: 1.0, lr: 0.1, smooth: 0.1 }
            }
        }
    }
}

impl std::fmt::Display for LossPreset {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for LossPreset {
    type Err = crate::TrainError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        LossPreset::ALL.into_iter().find(|p| p.name() == s).ok_or_else(|| crate::TrainError::Config {
            key: "loss.preset".into(),
            reason: format!(
                "unknown loss preset {s:?}; expected one of {}",
                LossPreset::ALL.map(|p| p.name()).join(", ")
            ),
        })
    }
}

/// The supervision of one view: a target disparity in pixels and a mask (0 where there is no
/// target; 1 where there is, or the pixel's weight when the loss weighs occluded pixels).
#[derive(Clone, Debug)]
pub struct Supervision {
    /// Target disparity in pixels, `[B, 1, H, W]`.
    pub disparity_px: Tensor<4>,
    /// The weight of each pixel's target, 0 without one, `[B, 1, H, W]`.
    pub mask: Tensor<4>,
}

/// Everything the loss looks at for one batch.
#[derive(Clone, Debug)]
pub struct LossInputs {
    /// Left image, RGB in [0, 1], `[B, 3, H, W]`.
    pub left: Tensor<4>,
    /// Right image, RGB in [0, 1], `[B, 3, H, W]`.
    pub right: Tensor<4>,
    /// Predicted left disparity in pixels, `[B, 1, H, W]`.
    pub disp_left_px: Tensor<4>,
    /// Predicted right disparity in pixels, `[B, 1, H, W]`; `None` for the single-tower network.
    pub disp_right_px: Option<Tensor<4>>,
    /// Sparse target of the left view (LIDAR), if any.
    pub target_left: Option<Supervision>,
    /// Sparse target of the right view (LIDAR), if any.
    pub target_right: Option<Supervision>,
    /// Maximum disparity D in pixels: disparities are divided by it in `E_lidar`, `E_lr` and `E_ds`.
    pub max_disp_px: f32,
    /// Scales of `E_image` ([`photometric_pyramid`]): 1 is the paper's term on the images alone.
    pub photo_scales: usize,
}

/// The four terms and the weighted total, each a one-element tensor.
///
/// Terms whose λ is 0 are still computed (for the log) but on detached inputs, so they add nothing to
/// the backward pass; terms that cannot be computed (no LIDAR, single tower for `E_lr`) are `None`.
#[derive(Clone, Debug)]
pub struct LossTerms {
    /// `E_image = E^l_image + E^r_image`.
    pub image: Tensor<1>,
    /// `E_lidar` (left + right), `None` without any target.
    pub lidar: Option<Tensor<1>>,
    /// `E_lr`, `None` for the single tower.
    pub lr: Option<Tensor<1>>,
    /// `E_ds = E^l_ds + E^r_ds`.
    pub smooth: Tensor<1>,
    /// `λ1 E_image + λ2 E_lidar + λ3 E_lr + λ4 E_ds`.
    pub total: Tensor<1>,
}

/// The values of [`LossTerms`] on the host, for logging.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LossValues {
    /// `E_image`.
    pub image: f32,
    /// `E_lidar`, if computed.
    pub lidar: Option<f32>,
    /// `E_lr`, if computed.
    pub lr: Option<f32>,
    /// `E_ds`.
    pub smooth: f32,
    /// The weighted total.
    pub total: f32,
}

impl LossTerms {
    /// Reads the terms back to the host (a synchronisation point).
    pub fn values(&self) -> LossValues {
        let v = |t: &Tensor<1>| t.clone().inner().into_scalar::<f32>();
        LossValues {
            image: v(&self.image),
            lidar: self.lidar.as_ref().map(v),
            lr: self.lr.as_ref().map(v),
            smooth: v(&self.smooth),
            total: v(&self.total),
        }
    }
}

/// Horizontal bilinear sampling `out(x, y) = t(x + sign · d(x, y), y)`, border padding.
///
/// # Shapes
/// - `t`: `[B, C, H, W]`, `disp_px`: `[B, 1, H, W]` → `[B, C, H, W]`
fn sample_horizontal(t: Tensor<4>, disp_px: Tensor<4>, sign: f32) -> Tensor<4> {
    let [_, c, _, w] = t.dims();
    let device = disp_px.device();
    let xs = Tensor::<1, Int>::arange(0..w as i64, &device).float().reshape([1, 1, 1, w]); // [1,1,1,W]
    let x_src = (disp_px.mul_scalar(sign) + xs).clamp(0.0, (w - 1) as f32); // [B,1,H,W]
    let x0 = x_src.clone().detach().floor(); // [B,1,H,W], constant
    let frac = x_src - x0.clone(); // [B,1,H,W], carries the gradient in d
    let i0 = x0.int(); // [B,1,H,W]
    let i1 = i0.clone().add_scalar(1).clamp_max(w as i64 - 1); // [B,1,H,W]
    let (i0, i1) = if c > 1 { (i0.repeat_dim(1, c), i1.repeat_dim(1, c)) } else { (i0, i1) }; // [B,C,H,W]
    let v0 = t.clone().gather(3, i0); // [B,C,H,W]
    let v1 = t.gather(3, i1); // [B,C,H,W]
    v0.clone() + (v1 - v0) * frac
}

/// The paper's `w_lr(I, d)(x, y) = I(x − d(x, y), y)`: bilinear in x, border padding.
///
/// Reconstructs the left view from the right one with the left disparity: `Ĩ^l = w_lr(I_r, d_l)`.
///
/// # Shapes
/// - `image`: `[B, C, H, W]`, `disp_px`: `[B, 1, H, W]` → `[B, C, H, W]`
pub fn warp_lr(image: Tensor<4>, disp_px: Tensor<4>) -> Tensor<4> {
    sample_horizontal(image, disp_px, -1.0)
}

/// The paper's `w_rl(I, d)(x, y) = I(x + d(x, y), y)`: bilinear in x, border padding.
///
/// Reconstructs the right view from the left one with the right disparity: `Ĩ^r = w_rl(I_l, d_r)`.
///
/// # Shapes
/// - `image`: `[B, C, H, W]`, `disp_px`: `[B, 1, H, W]` → `[B, C, H, W]`
pub fn warp_rl(image: Tensor<4>, disp_px: Tensor<4>) -> Tensor<4> {
    sample_horizontal(image, disp_px, 1.0)
}

/// SSIM (Eq. 5) on 3×3 windows, per window and channel.
///
/// # Shapes
/// - `x`, `y`: `[B, C, H, W]` (H, W ≥ 3) → `[B, C, H − 2, W − 2]`
pub fn ssim(x: Tensor<4>, y: Tensor<4>) -> Tensor<4> {
    let pool = |t: Tensor<4>| avg_pool2d(t, AvgPoolOptions::new([3, 3]).with_stride([1, 1]));
    let mu_x = pool(x.clone()); // [B,C,H-2,W-2]
    let mu_y = pool(y.clone());
    let mu_x2 = mu_x.clone().square();
    let mu_y2 = mu_y.clone().square();
    let mu_xy = mu_x * mu_y;
    let sigma_x = pool(x.clone().square()) - mu_x2.clone();
    let sigma_y = pool(y.clone().square()) - mu_y2.clone();
    let sigma_xy = pool(x * y) - mu_xy.clone();
    let num = (mu_xy.mul_scalar(2.0).add_scalar(SSIM_C1)) * (sigma_xy.mul_scalar(2.0).add_scalar(SSIM_C2));
    let den = (mu_x2 + mu_y2).add_scalar(SSIM_C1) * (sigma_x + sigma_y).add_scalar(SSIM_C2);
    num / den
}

/// One view's photometric term `α · mean((1 − SSIM(I, Ĩ))/2) + (1 − α) · mean|I − Ĩ|`.
///
/// # Shapes
/// - `image`, `reconstructed`: `[B, 3, H, W]` → `[1]`
pub fn photometric(image: Tensor<4>, reconstructed: Tensor<4>) -> Tensor<1> {
    let ssim_term = ssim(image.clone(), reconstructed.clone()).neg().add_scalar(1.0).mul_scalar(0.5).mean();
    let l1 = (image - reconstructed).abs().mean();
    ssim_term.mul_scalar(PHOTO_ALPHA) + l1.mul_scalar(1.0 - PHOTO_ALPHA)
}

/// One view's photometric term over an image pyramid, the mean of [`photometric`] over `scales`
/// levels: level 0 the images themselves, level s both images and the disparity box-downsampled
/// 2^s× (the disparity also divided by 2^s, so it stays in that level's pixels). Levels whose
/// shorter side would fall below 3 px (SSIM's window) are left out. (Weighing level s by 2^s, so
/// that a change of d moves every level alike, trained worse: tiny, photo only, 64×32, 300 steps,
/// D1 25 % against 12 % with three levels.)
///
/// Why: the reconstruction's gradient in d is the local image gradient, so an estimate several
/// pixels from the truth gets no pull toward it from fine texture or from flat surfaces; the
/// coarse levels move a disparity 2^s px per level pixel (the multi-scale form of MonoDepth,
/// Godard et al. 2017, whose terms the paper says its own are similar to).
///
/// # Shapes
/// - `image`, `other`: `[B, 3, H, W]`, `disp_px`: `[B, 1, H, W]` → `[1]`;
///   `warp(other, disp)` reconstructs `image` ([`warp_lr`] or [`warp_rl`]).
pub fn photometric_pyramid(
    image: Tensor<4>,
    other: Tensor<4>,
    disp_px: Tensor<4>,
    scales: usize,
    warp: fn(Tensor<4>, Tensor<4>) -> Tensor<4>,
) -> Tensor<1> {
    let half = |t: Tensor<4>| avg_pool2d(t, AvgPoolOptions::new([2, 2]).with_stride([2, 2]));
    let (mut image, mut other, mut disp) = (image, other, disp_px);
    let mut sum = photometric(image.clone(), warp(other.clone(), disp.clone()));
    let mut used = 1;
    for _ in 1..scales.max(1) {
        let [_, _, h, w] = image.dims();
        if h.min(w) / 2 < 3 {
            break;
        }
        image = half(image);
        other = half(other);
        disp = half(disp).mul_scalar(0.5);
        sum = sum + photometric(image.clone(), warp(other.clone(), disp.clone()));
        used += 1;
    }
    sum.div_scalar(used as f32)
}

/// One view's LIDAR term: mean of `|d − d̄| / D` over the pixels with a target, weighted by the
/// mask; 0 without any.
///
/// # Shapes
/// - `pred_px`, `target.disparity_px`, `target.mask`: `[B, 1, H, W]` → `[1]`
pub fn lidar_l1(pred_px: Tensor<4>, target: &Supervision, max_disp_px: f32) -> Tensor<1> {
    let mask = target.mask.clone();
    let count = mask.clone().sum().clamp_min(1.0); // [1]
    let err = (pred_px - target.disparity_px.clone()).abs().mul_scalar(1.0 / max_disp_px) * mask; // [B,1,H,W]
    err.sum() / count
}

/// One view's left-right consistency term `mean |d − d̃| / D`, `d̃` the other view's disparity warped.
///
/// # Shapes
/// - `disp_px`, `other_warped_px`: `[B, 1, H, W]` → `[1]`
pub fn lr_consistency(disp_px: Tensor<4>, other_warped_px: Tensor<4>, max_disp_px: f32) -> Tensor<1> {
    (disp_px - other_warped_px).abs().mean().mul_scalar(1.0 / max_disp_px)
}

/// One view's edge-aware smoothness `mean |∂x d| e^{−|∂x I|} + mean |∂y d| e^{−|∂y I|}`, d in units of D.
///
/// # Shapes
/// - `disp_px`: `[B, 1, H, W]`, `image`: `[B, C, H, W]` → `[1]`
pub fn smoothness(disp_px: Tensor<4>, image: Tensor<4>, max_disp_px: f32) -> Tensor<1> {
    let [_, _, h, w] = disp_px.dims();
    let d = disp_px.mul_scalar(1.0 / max_disp_px);
    let image = image.detach();
    let dx = |t: Tensor<4>| t.clone().slice_dim(3, 1..w) - t.slice_dim(3, 0..w - 1); // [.,.,H,W-1]
    let dy = |t: Tensor<4>| t.clone().slice_dim(2, 1..h) - t.slice_dim(2, 0..h - 1); // [.,.,H-1,W]
    let wx = dx(image.clone()).abs().mean_dim(1).neg().exp(); // [B,1,H,W-1]
    let wy = dy(image).abs().mean_dim(1).neg().exp(); // [B,1,H-1,W]
    (dx(d.clone()).abs() * wx).mean() + (dy(d).abs() * wy).mean()
}

/// Evaluates Eq. 1–5 on one batch.
///
/// A term with λ = 0 is evaluated on detached predictions (logged, no gradient). The images are
/// constants. Needs `H, W ≥ 3` (SSIM windows).
pub fn semi_supervised_loss(inputs: &LossInputs, weights: &LossWeights) -> LossTerms {
    let d_max = inputs.max_disp_px;
    let pick = |t: &Tensor<4>, lambda: f32| if lambda == 0.0 { t.clone().detach() } else { t.clone() };
    let left = inputs.left.clone().detach();
    let right = inputs.right.clone().detach();

    // Photometric consistency.
    let scales = inputs.photo_scales;
    let dl = pick(&inputs.disp_left_px, weights.image);
    let mut image = photometric_pyramid(left.clone(), right.clone(), dl, scales, warp_lr);
    if let Some(dr) = &inputs.disp_right_px {
        let dr = pick(dr, weights.image);
        image = image + photometric_pyramid(right.clone(), left.clone(), dr, scales, warp_rl);
    }

    // LIDAR.
    let mut lidar: Option<Tensor<1>> = None;
    if let Some(target) = &inputs.target_left {
        lidar = Some(lidar_l1(pick(&inputs.disp_left_px, weights.lidar), target, d_max));
    }
    if let (Some(target), Some(dr)) = (&inputs.target_right, &inputs.disp_right_px) {
        let term = lidar_l1(pick(dr, weights.lidar), target, d_max);
        lidar = Some(match lidar {
            Some(l) => l + term,
            None => term,
        });
    }

    // Left-right consistency.
    let lr = inputs.disp_right_px.as_ref().map(|dr| {
        let dl = pick(&inputs.disp_left_px, weights.lr);
        let dr = pick(dr, weights.lr);
        lr_consistency(dl.clone(), warp_lr(dr.clone(), dl.clone()), d_max)
            + lr_consistency(dr.clone(), warp_rl(dl, dr), d_max)
    });

    // Smoothness.
    let mut smooth = smoothness(pick(&inputs.disp_left_px, weights.smooth), left.clone(), d_max);
    if let Some(dr) = &inputs.disp_right_px {
        smooth = smooth + smoothness(pick(dr, weights.smooth), right, d_max);
    }

    let mut total = image.clone().mul_scalar(weights.image) + smooth.clone().mul_scalar(weights.smooth);
    if let Some(l) = &lidar {
        total = total + l.clone().mul_scalar(weights.lidar);
    }
    if let Some(l) = &lr {
        total = total + l.clone().mul_scalar(weights.lr);
    }
    LossTerms { image, lidar, lr, smooth, total }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, TensorData};

    /// A small deterministic pseudo-random sequence in [0, 1) (no RNG dependency in tests).
    fn values(n: usize, seed: u64) -> Vec<f32> {
        let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (0..n)
            .map(|_| {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((s >> 40) as f32) / ((1u64 << 24) as f32)
            })
            .collect()
    }

    fn tensor(v: &[f32], shape: [usize; 4], device: &Device) -> Tensor<4> {
        Tensor::from_data(TensorData::new(v.to_vec(), shape), device)
    }

    fn host(t: Tensor<4>) -> Vec<f32> {
        t.inner().into_data().try_to_vec::<f32>().unwrap()
    }

    /// Disparities whose fractional part stays in [0.2, 0.8] so that ±1e-2 never crosses a pixel.
    fn disparities(n: usize, seed: u64, max: f32) -> Vec<f32> {
        values(n, seed).into_iter().map(|u| (u * max).floor() + 0.2 + 0.6 * ((u * 97.0).fract())).collect()
    }

    /// Analytic gradient of `f` at `x0` (autodiff on flex) against central differences (plain flex).
    fn check_gradient(
        f: impl Fn(Tensor<4>) -> Tensor<1>,
        x0: &[f32],
        shape: [usize; 4],
        eps: f32,
        rtol: f32,
    ) {
        let plain = Device::flex();
        let ad = Device::flex().autodiff();
        let x = tensor(x0, shape, &ad).require_grad();
        let grads = f(x.clone()).backward();
        let analytic = host(x.grad(&grads).expect("gradient of the input"));
        let eval = |v: &[f32]| f(tensor(v, shape, &plain)).into_scalar::<f32>() as f64;
        let mut numeric = Vec::with_capacity(x0.len());
        for i in 0..x0.len() {
            let mut p = x0.to_vec();
            p[i] += eps;
            let mut m = x0.to_vec();
            m[i] -= eps;
            numeric.push(((eval(&p) - eval(&m)) / (2.0 * eps as f64)) as f32);
        }
        let scale = numeric.iter().fold(0f32, |a, v| a.max(v.abs()));
        assert!(scale > 0.0, "the gradient is identically zero: the test would not see anything");
        for (i, (a, n)) in analytic.iter().zip(&numeric).enumerate() {
            assert!(
                (a - n).abs() <= rtol * scale + 1e-6,
                "element {i}: analytic {a} vs finite differences {n} (scale {scale})"
            );
        }
    }

    /// Naive reference of `I(x + sign·d, y)`: clamp to the border, lerp in f64.
    fn naive_warp(img: &[f32], disp: &[f32], [b, c, h, w]: [usize; 4], sign: f64) -> Vec<f32> {
        let mut out = vec![0f32; img.len()];
        for bi in 0..b {
            for ci in 0..c {
                for y in 0..h {
                    for x in 0..w {
                        let d = disp[(bi * h + y) * w + x] as f64;
                        let xs = (x as f64 + sign * d).clamp(0.0, (w - 1) as f64);
                        let x0 = xs.floor() as usize;
                        let x1 = (x0 + 1).min(w - 1);
                        let t = xs - x0 as f64;
                        let row = ((bi * c + ci) * h + y) * w;
                        out[row + x] = ((1.0 - t) * img[row + x0] as f64 + t * img[row + x1] as f64) as f32;
                    }
                }
            }
        }
        out
    }

    #[test]
    fn warps_match_a_naive_bilinear_reference_including_the_borders() {
        let device = Device::flex();
        let shape = [2, 3, 4, 9];
        let img = values(2 * 3 * 4 * 9, 1);
        // Disparities from -3 to 12 px: some samples fall out of the image on both sides.
        let disp: Vec<f32> = values(2 * 4 * 9, 2).into_iter().map(|u| u * 15.0 - 3.0).collect();
        for (sign, warp) in [(-1.0, warp_lr as fn(_, _) -> _), (1.0, warp_rl as fn(_, _) -> _)] {
            let got = host(warp(tensor(&img, shape, &device), tensor(&disp, [2, 1, 4, 9], &device)));
            let want = naive_warp(&img, &disp, shape, sign);
            for (i, (g, w)) in got.iter().zip(&want).enumerate() {
                assert!((g - w).abs() < 1e-5, "sign {sign}, element {i}: {g} vs {w}");
            }
        }
    }

    #[test]
    fn warp_lr_reconstructs_a_left_view_shifted_by_a_known_disparity() {
        // left(x) = right(x - 3): a left pixel x matches the right pixel x - d with d = 3.
        let device = Device::flex();
        let (h, w, d) = (2usize, 12usize, 3usize);
        let right = values(3 * h * w, 5);
        let mut left = vec![0f32; right.len()];
        for c in 0..3 {
            for y in 0..h {
                for x in d..w {
                    left[(c * h + y) * w + x] = right[(c * h + y) * w + x - d];
                }
            }
        }
        let warped = host(warp_lr(
            tensor(&right, [1, 3, h, w], &device),
            Tensor::full([1, 1, h, w], d as f32, &device),
        ));
        for c in 0..3 {
            for y in 0..h {
                for x in d..w {
                    let i = (c * h + y) * w + x;
                    assert!((warped[i] - left[i]).abs() < 1e-6, "pixel {x},{y}");
                }
            }
        }
    }

    #[test]
    fn ssim_of_an_image_with_itself_is_one_and_less_for_another() {
        let device = Device::flex();
        let a = tensor(&values(3 * 6 * 7, 3), [1, 3, 6, 7], &device);
        let b = tensor(&values(3 * 6 * 7, 4), [1, 3, 6, 7], &device);
        let same = host(ssim(a.clone(), a.clone()));
        assert_eq!(same.len(), 3 * 4 * 5);
        assert!(same.iter().all(|v| (v - 1.0).abs() < 1e-6), "{same:?}");
        let other = host(ssim(a, b));
        assert!(other.iter().all(|v| *v < 0.999));
    }

    #[test]
    fn photometric_gradient_matches_finite_differences() {
        let device = Device::flex();
        let shape = [1, 3, 5, 10];
        let left = tensor(&values(150, 11), shape, &device);
        let right = tensor(&values(150, 12), shape, &device);
        let d0 = disparities(50, 13, 6.0);
        check_gradient(
            |d| {
                let dev = d.device();
                let (l, r) = (left.clone().to_device(&dev), right.clone().to_device(&dev));
                photometric(l, warp_lr(r, d))
            },
            &d0,
            [1, 1, 5, 10],
            1e-2,
            2e-2,
        );
    }

    #[test]
    fn a_pyramid_of_one_level_is_the_photometric_term() {
        let device = Device::flex();
        let shape = [1, 3, 8, 12];
        let left = tensor(&values(288, 21), shape, &device);
        let right = tensor(&values(288, 22), shape, &device);
        let d = tensor(&disparities(96, 23, 4.0), [1, 1, 8, 12], &device);
        let one = photometric(left.clone(), warp_lr(right.clone(), d.clone())).into_scalar::<f32>();
        let pyramid = photometric_pyramid(left, right, d, 1, warp_lr).into_scalar::<f32>();
        assert_eq!(one, pyramid);
    }

    /// A pair whose right view is the left shifted by `shift` px (`I_l(x) = I_r(x − shift)`):
    /// blocks 16 px wide whose edges ramp over 8 px, under per-pixel noise (texture that tells
    /// nothing about a shift of more than a pixel at full size, and averages out when halved).
    fn shifted_pair(shift: usize, [h, w]: [usize; 2], device: &Device) -> (Tensor<4>, Tensor<4>) {
        let wide = w + shift;
        let levels = values(3 * h * wide.div_ceil(16), 31);
        let noise = values(3 * h * wide, 32);
        let block = |c: usize, y: usize, x: usize| levels[(c * h + y / 4) * wide.div_ceil(16) + x / 16];
        let at = |c: usize, y: usize, x: usize| {
            // Linear ramp from the previous block's level over the first 8 px of each block.
            let t = ((x % 16) as f32 / 8.0).min(1.0);
            let prev = if x >= 16 { block(c, y, x - 16) } else { block(c, y, x) };
            let low = prev + (block(c, y, x) - prev) * t;
            0.5 * low + 0.5 * noise[(c * h + y) * wide + x]
        };
        // left(x) = f(x), right(x) = f(x + shift): then left(x) = right(x − shift).
        let view = |offset: usize| -> Vec<f32> {
            (0..3 * h * w).map(|i| at(i / (h * w), (i / w) % h, i % w + offset)).collect()
        };
        (tensor(&view(0), [1, 3, h, w], device), tensor(&view(shift), [1, 3, h, w], device))
    }

    /// The gradient of the pyramid term with `scales` levels, summed over a constant map `d`: the
    /// direction in which a constant change of d lowers it is `−sign`.
    fn pull(left: &Tensor<4>, right: &Tensor<4>, d: f32, scales: usize) -> f32 {
        let [_, _, h, w] = left.dims();
        let d = Tensor::<4>::full([1, 1, h, w], d, &left.device()).require_grad();
        let grads = photometric_pyramid(left.clone(), right.clone(), d.clone(), scales, warp_lr).backward();
        host(d.grad(&grads).unwrap()).iter().sum()
    }

    #[test]
    fn coarse_levels_pull_a_far_estimate_toward_the_truth() {
        let (h, w, shift) = (32, 96, 8);
        let ad = Device::flex().autodiff();
        let (left, right) = shifted_pair(shift, [h, w], &ad);
        let at = |d: f32| {
            let d = Tensor::<4>::full([1, 1, h, w], d, &ad);
            photometric_pyramid(left.clone(), right.clone(), d, 1, warp_lr).into_scalar::<f32>()
        };
        assert!(at(shift as f32) < 0.5 * at(shift as f32 - 3.0), "the pair is not shifted by {shift} px");
        // From 2.5 to 6.5 px below and above the truth, the four-level term's gradient (summed
        // over the map: the direction of a constant change) points toward it; the full-size term
        // alone points away from it somewhere in that range (here at ±2.5 px).
        let mut single_wrong = 0;
        for off in [2.5f32, 3.5, 4.5, 5.5, 6.5] {
            for (start, toward) in [(shift as f32 - off, 1.0f32), (shift as f32 + off, -1.0)] {
                let pyramid = pull(&left, &right, start, 4);
                assert!(pyramid * toward < 0.0, "from d = {start}: four levels pull away ({pyramid})");
                single_wrong += usize::from(pull(&left, &right, start, 1) * toward > 0.0);
            }
        }
        assert!(single_wrong > 0, "the full-size term alone finds the truth here: the test shows nothing");
    }

    #[test]
    fn ssim_gradient_matches_finite_differences_in_the_image() {
        let device = Device::flex();
        let shape = [1, 2, 5, 6];
        let a = tensor(&values(60, 21), shape, &device);
        let b0 = values(60, 22);
        check_gradient(|b| ssim(a.clone().to_device(&b.device()), b).mean(), &b0, shape, 1e-3, 2e-2);
    }

    /// A mask with weights gives the weighted mean: errors 1, 2, 4 px weighing 3, 1, 0 → 5/4 px.
    #[test]
    fn the_target_mask_weighs_pixels() {
        let device = Device::flex();
        let shape = [1, 1, 1, 3];
        let sup = Supervision {
            disparity_px: tensor(&[10.0, 10.0, 10.0], shape, &device),
            mask: tensor(&[3.0, 1.0, 0.0], shape, &device),
        };
        let v: f32 = lidar_l1(tensor(&[11.0, 8.0, 14.0], shape, &device), &sup, 8.0).inner().into_scalar();
        assert!((v - 1.25 / 8.0).abs() < 1e-6, "{v}");
    }

    #[test]
    fn lidar_gradient_matches_finite_differences_and_ignores_pixels_without_lidar() {
        let device = Device::flex();
        let shape = [1, 1, 4, 5];
        let mask: Vec<f32> = values(20, 31).into_iter().map(|u| if u < 0.4 { 1.0 } else { 0.0 }).collect();
        let target: Vec<f32> = values(20, 32).into_iter().map(|u| u * 20.0).collect();
        let d0: Vec<f32> = values(20, 33).into_iter().map(|u| u * 20.0 + 0.05).collect();
        let sup = |dev: &Device| Supervision {
            disparity_px: tensor(&target, shape, dev),
            mask: tensor(&mask, shape, dev),
        };
        check_gradient(|d| lidar_l1(d.clone(), &sup(&d.device()), 32.0), &d0, shape, 1e-3, 2e-2);
        // The value is the masked mean of |d - target| / D.
        let (sum, n) = (0..20)
            .filter(|&i| mask[i] > 0.5)
            .fold((0f64, 0usize), |(s, n), i| (s + ((d0[i] - target[i]).abs() / 32.0) as f64, n + 1));
        let got = lidar_l1(tensor(&d0, shape, &device), &sup(&device), 32.0).into_scalar::<f32>();
        assert!((got as f64 - sum / n as f64).abs() < 1e-6);
    }

    #[test]
    fn lr_consistency_gradient_matches_finite_differences() {
        let device = Device::flex();
        let shape = [1, 1, 3, 12];
        let other = tensor(&disparities(36, 41, 5.0), shape, &device);
        let d0 = disparities(36, 42, 5.0);
        check_gradient(
            |d| {
                let o = other.clone().to_device(&d.device());
                lr_consistency(d.clone(), warp_lr(o, d), 8.0)
            },
            &d0,
            shape,
            1e-2,
            2e-2,
        );
    }

    #[test]
    fn smoothness_gradient_matches_finite_differences() {
        let device = Device::flex();
        let image = tensor(&values(3 * 4 * 6, 51), [1, 3, 4, 6], &device);
        let d0: Vec<f32> = values(24, 52).into_iter().map(|u| u * 10.0).collect();
        check_gradient(
            |d| smoothness(d.clone(), image.clone().to_device(&d.device()), 16.0),
            &d0,
            [1, 1, 4, 6],
            1e-3,
            2e-2,
        );
    }

    #[test]
    fn total_loss_gradient_matches_finite_differences_in_both_disparities() {
        let device = Device::flex();
        let (h, w) = (5usize, 12usize);
        let img = |s| tensor(&values(3 * h * w, s), [1, 3, h, w], &device);
        let (left, right) = (img(61), img(62));
        let dl0 = disparities(h * w, 63, 5.0);
        let dr0 = disparities(h * w, 64, 5.0);
        let mask: Vec<f32> = values(h * w, 65).into_iter().map(|u| if u < 0.3 { 1.0 } else { 0.0 }).collect();
        let target = disparities(h * w, 66, 5.0);
        let weights = LossPreset::LidarPhoto.weights();
        let inputs = |dl: Tensor<4>, dr: Tensor<4>| {
            let dev = dl.device();
            let sup = Supervision {
                disparity_px: tensor(&target, [1, 1, h, w], &dev),
                mask: tensor(&mask, [1, 1, h, w], &dev),
            };
            LossInputs {
                left: left.clone().to_device(&dev),
                right: right.clone().to_device(&dev),
                disp_left_px: dl,
                disp_right_px: Some(dr),
                target_left: Some(sup.clone()),
                target_right: Some(sup),
                max_disp_px: 8.0,
                photo_scales: 1,
            }
        };
        let shape = [1, 1, h, w];
        check_gradient(
            |dl| {
                let dr = tensor(&dr0, shape, &dl.device());
                semi_supervised_loss(&inputs(dl, dr), &weights).total
            },
            &dl0,
            shape,
            1e-2,
            2e-2,
        );
        check_gradient(
            |dr| {
                let dl = tensor(&dl0, shape, &dr.device());
                semi_supervised_loss(&inputs(dl, dr), &weights).total
            },
            &dr0,
            shape,
            1e-2,
            2e-2,
        );
    }

    #[test]
    fn single_tower_drops_every_right_view_term() {
        let device = Device::flex();
        let (h, w) = (4usize, 8usize);
        let left = tensor(&values(3 * h * w, 71), [1, 3, h, w], &device);
        let right = tensor(&values(3 * h * w, 72), [1, 3, h, w], &device);
        let dl = tensor(&disparities(h * w, 73, 3.0), [1, 1, h, w], &device);
        let inputs = LossInputs {
            left: left.clone(),
            right: right.clone(),
            disp_left_px: dl.clone(),
            disp_right_px: None,
            target_left: None,
            target_right: None,
            max_disp_px: 8.0,
            photo_scales: 1,
        };
        let terms = semi_supervised_loss(&inputs, &LossPreset::Photo.weights()).values();
        assert!(terms.lr.is_none() && terms.lidar.is_none());
        let want_image = photometric(left.clone(), warp_lr(right, dl.clone())).into_scalar::<f32>();
        let want_smooth = smoothness(dl, left, 8.0).into_scalar::<f32>();
        assert!((terms.image - want_image).abs() < 1e-6);
        assert!((terms.smooth - want_smooth).abs() < 1e-6);
        assert!((terms.total - (want_image + 0.1 * want_smooth)).abs() < 1e-6);
    }

    #[test]
    fn presets_parse_and_have_the_papers_weights() {
        for p in LossPreset::ALL {
            assert_eq!(p.name().parse::<LossPreset>().unwrap(), p);
        }
        assert!("photometric".parse::<LossPreset>().is_err());
        let w = LossPreset::LidarPhoto.weights();
        assert_eq!((w.image, w.lidar, w.lr, w.smooth), (0.01, 1.0, 0.1, 0.1));
        let w = LossPreset::Photo.weights();
        assert_eq!((w.image, w.lidar, w.lr, w.smooth), (1.0, 0.0, 1.0, 0.1));
    }
}
