//! Naive, obviously-correct reference implementations (planar `[c][d][h][w]` layouts, f64 sums).
//!
//! They define what the fast kernels must compute and are used by the tests and the criterion benches.
//! Conventions follow PyTorch/ONNX: convolution weights `[co][ci][k..]`, transposed-convolution weights
//! `[ci][co][k..]`, `out[o] += in[i] · w[k]` with `o = s·i − p + k`.

use stereodnn_core::View;

use crate::simd::elu;

/// A square 2D window: kernel size, stride and zero padding, alike on both axes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Window {
    /// Kernel size.
    pub k: usize,
    /// Stride.
    pub stride: usize,
    /// Zero padding.
    pub pad: usize,
}

/// 2D convolution: `x` is `[ci][h][w]`, `wt` `[co][ci][k][k]`. Returns `[co][ho][wo]`.
pub fn conv2d(
    x: &[f32],
    (ci, h, w): (usize, usize, usize),
    wt: &[f32],
    co: usize,
    bias: &[f32],
    Window { k, stride, pad }: Window,
) -> Vec<f32> {
    let ho = (h + 2 * pad - k) / stride + 1;
    let wo = (w + 2 * pad - k) / stride + 1;
    let mut out = vec![0.0; co * ho * wo];
    for o in 0..co {
        for y in 0..ho {
            for xx in 0..wo {
                let mut s = bias[o] as f64;
                for i in 0..ci {
                    for ky in 0..k {
                        for kx in 0..k {
                            let iy = (y * stride + ky) as isize - pad as isize;
                            let ix = (xx * stride + kx) as isize - pad as isize;
                            if iy < 0 || ix < 0 || iy >= h as isize || ix >= w as isize {
                                continue;
                            }
                            let v = x[(i * h + iy as usize) * w + ix as usize] as f64;
                            s += v * wt[((o * ci + i) * k + ky) * k + kx] as f64;
                        }
                    }
                }
                out[(o * ho + y) * wo + xx] = s as f32;
            }
        }
    }
    out
}

/// 3D convolution 3×3×3: `x` `[ci][d][h][w]`, `wt` `[co][ci][3][3][3]`, zero padding `pad`, same stride on
/// every axis. Returns `[co][od][oh][ow]`.
pub fn conv3d(
    x: &[f32],
    (ci, d, h, w): (usize, usize, usize, usize),
    wt: &[f32],
    co: usize,
    bias: &[f32],
    stride: usize,
    pad: usize,
) -> Vec<f32> {
    let o = |n: usize| (n + 2 * pad - 3) / stride + 1;
    let (od, oh, ow) = (o(d), o(h), o(w));
    let mut out = vec![0.0; co * od * oh * ow];
    for c in 0..co {
        for z in 0..od {
            for y in 0..oh {
                for xx in 0..ow {
                    let mut s = bias[c] as f64;
                    for i in 0..ci {
                        for kd in 0..3 {
                            let iz = (z * stride + kd) as isize - pad as isize;
                            if iz < 0 || iz >= d as isize {
                                continue;
                            }
                            for ky in 0..3 {
                                let iy = (y * stride + ky) as isize - pad as isize;
                                if iy < 0 || iy >= h as isize {
                                    continue;
                                }
                                for kx in 0..3 {
                                    let ix = (xx * stride + kx) as isize - pad as isize;
                                    if ix < 0 || ix >= w as isize {
                                        continue;
                                    }
                                    let v = x[((i * d + iz as usize) * h + iy as usize) * w + ix as usize];
                                    s += v as f64 * wt[(c * ci + i) * 27 + kd * 9 + ky * 3 + kx] as f64;
                                }
                            }
                        }
                    }
                    out[((c * od + z) * oh + y) * ow + xx] = s as f32;
                }
            }
        }
    }
    out
}

/// Transposed 3D convolution 3×3×3, stride 2, padding 1, output padding 1: `x` `[ci][d][h][w]`,
/// `wt` `[ci][co][3][3][3]`. Returns `[co][2d][2h][2w]`.
pub fn deconv3d(
    x: &[f32],
    (ci, d, h, w): (usize, usize, usize, usize),
    wt: &[f32],
    co: usize,
    bias: &[f32],
) -> Vec<f32> {
    let (od, oh, ow) = (2 * d, 2 * h, 2 * w);
    let mut acc = vec![0.0f64; co * od * oh * ow];
    for c in 0..co {
        for v in acc[c * od * oh * ow..(c + 1) * od * oh * ow].iter_mut() {
            *v = bias[c] as f64;
        }
    }
    for i in 0..ci {
        for z in 0..d {
            for y in 0..h {
                for xx in 0..w {
                    let v = x[((i * d + z) * h + y) * w + xx] as f64;
                    for c in 0..co {
                        for kd in 0..3 {
                            let oz = (2 * z + kd) as isize - 1;
                            if oz < 0 || oz >= od as isize {
                                continue;
                            }
                            for ky in 0..3 {
                                let oy = (2 * y + ky) as isize - 1;
                                if oy < 0 || oy >= oh as isize {
                                    continue;
                                }
                                for kx in 0..3 {
                                    let ox = (2 * xx + kx) as isize - 1;
                                    if ox < 0 || ox >= ow as isize {
                                        continue;
                                    }
                                    let wv = wt[(i * co + c) * 27 + kd * 9 + ky * 3 + kx] as f64;
                                    acc[((c * od + oz as usize) * oh + oy as usize) * ow + ox as usize] +=
                                        v * wv;
                                }
                            }
                        }
                    }
                }
            }
        }
    }
    acc.into_iter().map(|v| v as f32).collect()
}

/// In place: ELU if `pre_elu`, then `ELU(v + res)` if `res` is given.
pub fn epilogue(v: &mut [f32], pre_elu: bool, res: Option<&[f32]>) {
    for (i, x) in v.iter_mut().enumerate() {
        let mut y = *x as f64;
        if pre_elu {
            y = if y > 0.0 { y } else { y.exp_m1() };
        }
        if let Some(r) = res {
            y += r[i] as f64;
            y = if y > 0.0 { y } else { y.exp_m1() };
        }
        *x = y as f32;
    }
}

/// ELU of one value (f32, the same formula the kernels use).
pub fn elu_f32(x: f32) -> f32 {
    elu(x)
}

/// The reference view's and the other view's maps of `(fl, fr)` for `view`.
fn roles<'a>(view: View, fl: &'a [f32], fr: &'a [f32]) -> (&'a [f32], &'a [f32]) {
    match view {
        View::Left => (fl, fr),
        View::Right => (fr, fl),
    }
}

/// Column of the other view that pixel `x` of the reference view meets at disparity `d`: `x − d` for
/// the left view, `x + d` for the right view (`None` outside `[0, w)`).
fn matched_column(view: View, x: usize, d: usize, w: usize) -> Option<usize> {
    match view {
        View::Left => x.checked_sub(d),
        View::Right => Some(x + d).filter(|&u| u < w),
    }
}

/// Concatenation cost volume of `view`: `fl`, `fr` `[c][h][w]`; returns `[2c][planes][h][w]` with
/// plane `d` holding `[f_L(x), f_R(x − d)]` for the left view, `[f_R(x), f_L(x + d)]` for the right
/// view, the second half zero where the match falls outside.
pub fn concat_volume(
    fl: &[f32],
    fr: &[f32],
    (c, h, w): (usize, usize, usize),
    planes: usize,
    view: View,
) -> Vec<f32> {
    let (reference, other) = roles(view, fl, fr);
    let mut v = vec![0.0; 2 * c * planes * h * w];
    for ch in 0..c {
        for d in 0..planes {
            for y in 0..h {
                for x in 0..w {
                    v[((ch * planes + d) * h + y) * w + x] = reference[(ch * h + y) * w + x];
                    if let Some(u) = matched_column(view, x, d, w) {
                        v[(((c + ch) * planes + d) * h + y) * w + x] = other[(ch * h + y) * w + u];
                    }
                }
            }
        }
    }
    v
}

/// Correlation volume `[1][planes][h][w]` of the left view, `Σ_c f_L(c, y, x) · f_R(c, y, x − d)`, or
/// the right view, `Σ_c f_R(c, y, x) · f_L(c, y, x + d)`; 0 where the match falls outside.
pub fn correlation_volume(
    fl: &[f32],
    fr: &[f32],
    (c, h, w): (usize, usize, usize),
    planes: usize,
    view: View,
) -> Vec<f32> {
    let (reference, other) = roles(view, fl, fr);
    let mut v = vec![0.0; planes * h * w];
    for d in 0..planes {
        for y in 0..h {
            for x in 0..w {
                let Some(u) = matched_column(view, x, d, w) else { continue };
                let mut s = 0.0f64;
                for ch in 0..c {
                    s += reference[(ch * h + y) * w + x] as f64 * other[(ch * h + y) * w + u] as f64;
                }
                v[(d * h + y) * w + x] = s as f32;
            }
        }
    }
    v
}

/// Soft argmax over `cost` `[planes][h][w]`: `Σ_d d · softmax(−cost)_d` per pixel, returns `[h][w]`.
pub fn soft_argmax(cost: &[f32], planes: usize, h: usize, w: usize) -> Vec<f32> {
    let mut out = vec![0.0; h * w];
    for p in 0..h * w {
        let m = (0..planes).map(|d| -cost[d * h * w + p] as f64).fold(f64::NEG_INFINITY, f64::max);
        let (mut s, mut t) = (0.0, 0.0);
        for d in 0..planes {
            let e = (-cost[d * h * w + p] as f64 - m).exp();
            s += e;
            t += d as f64 * e;
        }
        out[p] = (t / s) as f32;
    }
    out
}

/// `Σ_{|d − k| ≤ r} d · e^{−cost[d]} / Σ_{|d − k| ≤ r} e^{−cost[d]}` with `k` the first plane of least
/// cost (the soft argmax around the peak), in f64.
pub fn soft_argmax_peak(cost: &[f32], planes: usize, h: usize, w: usize, radius: usize) -> Vec<f32> {
    let mut out = vec![0.0; h * w];
    for (p, o) in out.iter_mut().enumerate() {
        let at = |d: usize| cost[d * h * w + p] as f64;
        let mut k = 0;
        for d in 1..planes {
            if at(d) < at(k) {
                k = d;
            }
        }
        let (mut s, mut t) = (0.0, 0.0);
        for d in k.saturating_sub(radius)..=(k + radius).min(planes - 1) {
            let e = (at(k) - at(d)).exp();
            s += e;
            t += d as f64 * e;
        }
        *o = (t / s) as f32;
    }
    out
}

/// Deterministic pseudo-random values in `[-1, 1)` (SplitMix64): inputs of the kernel tests, the
/// benches and the runtime's random-weights networks.
pub fn splitmix_values(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15).wrapping_add(1);
    (0..n)
        .map(|_| {
            s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = s;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            ((z >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

/// Deterministic values in `[-1, 1]` in steps of 0.001 (xorshift): inputs of the gradient tests.
pub fn xorshift_values(len: usize, seed: u64) -> Vec<f32> {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..len)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s % 2001) as f32 / 1000.0 - 1.0
        })
        .collect()
}
