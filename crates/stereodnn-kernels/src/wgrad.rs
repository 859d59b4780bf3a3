//! Weight gradients of 2D/3D convolutions and transposed convolutions as blocked GEMMs.
//!
//! Burn's flex backend has no weight-gradient kernel of its own: its generic fallback runs a
//! convolution whose "kernel" is the whole output gradient, parallel over input channels only,
//! which was ~60 % of every 3D convolution's cost in a training step (docs/PERF_TRAINING.md).
//!
//! Both gradients have the same form. With the coarse grid `p` (a convolution's output, a
//! transposed convolution's input) and the fine grid `s·p + k − pad` (the other side):
//!
//! ```text
//! grad[a][b][k] = Σ_n Σ_p coarse[n][a][p] · fine[n][b][s·p + k − pad]     (0 outside the fine grid)
//! ```
//!
//! A convolution's weight `[c_out][c_in][k]` takes `coarse` = output gradient, `fine` = input; a
//! transposed convolution's weight `[c_in][c_out][k]` takes `coarse` = input, `fine` = output
//! gradient. The coarse positions are cut into runs that are contiguous in memory (one depth plane
//! of one batch item at a time), so the left GEMM operand is read in place; the right operand is a
//! small im2col patch `[run][b · taps]` gathered per run. The runs are cut into a fixed number of
//! groups spread over the rayon pool, each accumulating into its own `[a][b · taps]` matrix.

use rayon::prelude::*;

/// Patch size a worker gathers per run (floats): small enough to stay in L2 during the GEMM.
const PATCH_FLOATS: usize = 64 * 1024;
/// Shortest run worth a GEMM call.
const MIN_RUN: usize = 32;
/// Work groups (independent of the thread count, for reproducible sums).
const GROUPS: usize = 16;

pub use crate::ncdhw::{ConvGeometry, Dims5};
use crate::simd::Isa;

/// `grad[a][b][kd][kh][kw]` of the module docs, `a = coarse channels`, `b = fine channels`.
///
/// Panics if a slice's length disagrees with its dims or the batch sizes differ (internal
/// callers pass tensors whose shapes Burn has already checked).
pub fn weight_grad(coarse: &[f32], cd: Dims5, fine: &[f32], fd: Dims5, geo: ConvGeometry) -> Vec<f32> {
    let [n, a, dc, hc, wc] = cd;
    let [nf, b, ..] = fd;
    assert_eq!(n, nf, "weight_grad: batch sizes differ");
    assert_eq!(coarse.len(), cd.iter().product::<usize>(), "weight_grad: coarse length");
    assert_eq!(fine.len(), fd.iter().product::<usize>(), "weight_grad: fine length");
    // Channel counts that fill the vector kernels' registers (16/32 with AVX-512, the 3D stacks and the
    // feature tower) take its register-blocked kernel: about twice as fast as im2col + GEMM here.
    if let Some(grad) = crate::ncdhw::weight_grad(Isa::detect(), coarse, cd, fine, fd, geo) {
        return grad;
    }
    let taps = geo.kernel.iter().product::<usize>();
    let cols = b * taps;
    let plane = hc * wc;
    if a == 0 || cols == 0 || n * dc * plane == 0 {
        return vec![0.0; a * cols];
    }
    let run = (PATCH_FLOATS / cols).max(MIN_RUN).min(plane);
    let runs_per_plane = plane.div_ceil(run);
    let items = n * dc * runs_per_plane;
    let ctx = Ctx { coarse, cd, fine, fd, geo, cols, run };
    // A fixed partition of the runs, each group summed in order and the groups added in order:
    // the result does not depend on scheduling, so training runs (and their resumes) are
    // reproducible.
    let groups = GROUPS.min(items);
    let partials: Vec<Vec<f32>> = (0..groups)
        .into_par_iter()
        .map(|g| {
            let mut acc = vec![0.0f32; a * cols];
            let mut patch = vec![0.0f32; cols * run];
            for item in g * items / groups..(g + 1) * items / groups {
                let plane_idx = item / runs_per_plane;
                let start = (item % runs_per_plane) * run;
                let len = run.min(plane - start);
                ctx.accumulate(plane_idx / dc, plane_idx % dc, start, len, &mut acc, &mut patch);
            }
            acc
        })
        .collect();
    let mut total = vec![0.0f32; a * cols];
    for part in &partials {
        total.iter_mut().zip(part).for_each(|(t, p)| *t += p);
    }
    total
}

struct Ctx<'a> {
    coarse: &'a [f32],
    cd: Dims5,
    fine: &'a [f32],
    fd: Dims5,
    geo: ConvGeometry,
    cols: usize,
    run: usize,
}

impl Ctx<'_> {
    /// Adds the contribution of coarse positions `start..start + len` of plane `(n, d)` to `acc`.
    fn accumulate(&self, n: usize, d: usize, start: usize, len: usize, acc: &mut [f32], patch: &mut [f32]) {
        let [_, a, dc, hc, wc] = self.cd;
        let [_, b, df, hf, wf] = self.fd;
        let [k0, k1, k2] = self.geo.kernel;
        let [s0, s1, s2] = self.geo.stride;
        let [p0, p1, p2] = self.geo.pad;
        debug_assert!(start + len <= hc * wc && len <= self.run);
        let patch = &mut patch[..self.cols * len];
        for bi in 0..b {
            for kd in 0..k0 {
                let fz = (s0 * d + kd) as isize - p0 as isize;
                for kh in 0..k1 {
                    for kw in 0..k2 {
                        let col = ((bi * k0 + kd) * k1 + kh) * k2 + kw;
                        let dst = &mut patch[col * len..(col + 1) * len];
                        if fz < 0 || fz >= df as isize {
                            dst.fill(0.0);
                            continue;
                        }
                        let base = ((n * b + bi) * df + fz as usize) * hf * wf;
                        let src = &self.fine[base..base + hf * wf];
                        gather_run(dst, src, (hf, wf), start, wc, (s1, kh, p1), (s2, kw, p2));
                    }
                }
            }
        }
        let lhs_off = ((n * a) * dc + d) * hc * wc + start;
        // SAFETY: the lhs spans rows a' < a at stride dc·hc·wc, columns start..start+len of one
        // plane (inside `coarse`, whose length was checked against cd); the rhs is `patch`
        // ([len][cols], column stride len); dst is acc ([a][cols], row-major). No aliasing.
        unsafe {
            gemm::gemm(
                a,
                self.cols,
                len,
                acc.as_mut_ptr(),
                1,
                self.cols as isize,
                true,
                self.coarse.as_ptr().add(lhs_off),
                1,
                (dc * hc * wc) as isize,
                patch.as_ptr(),
                len as isize,
                1,
                1.0,
                1.0,
                false,
                false,
                false,
                gemm::Parallelism::None,
            );
        }
    }
}

/// Writes `dst[q] = src[s1·y + kh − p1][s2·x + kw − p2]` (0 outside `src`'s `hf × wf`) for the
/// coarse positions `start + q = y·wc + x`.
fn gather_run(
    dst: &mut [f32],
    src: &[f32],
    (hf, wf): (usize, usize),
    start: usize,
    wc: usize,
    (s1, kh, p1): (usize, usize, usize),
    (s2, kw, p2): (usize, usize, usize),
) {
    // Coarse x whose fine x lies inside [0, wf): x ≥ x_lo and x < x_hi.
    let x_lo = p2.saturating_sub(kw).div_ceil(s2);
    let x_hi = if wf + p2 > kw { (wf + p2 - kw - 1) / s2 + 1 } else { 0 };
    let mut q = 0;
    let mut pos = start;
    while q < dst.len() {
        let (y, x0) = (pos / wc, pos % wc);
        let n = (wc - x0).min(dst.len() - q);
        let out = &mut dst[q..q + n];
        let fy = (s1 * y + kh) as isize - p1 as isize;
        if fy < 0 || fy >= hf as isize {
            out.fill(0.0);
        } else {
            let row = &src[fy as usize * wf..(fy as usize + 1) * wf];
            let lo = x_lo.clamp(x0, x0 + n);
            let hi = x_hi.clamp(x0, x0 + n).max(lo);
            out[..lo - x0].fill(0.0);
            out[hi - x0..].fill(0.0);
            if hi > lo {
                let first = s2 * lo + kw - p2;
                let inside = &mut out[lo - x0..hi - x0];
                if s2 == 1 {
                    inside.copy_from_slice(&row[first..first + (hi - lo)]);
                } else {
                    for (i, o) in inside.iter_mut().enumerate() {
                        *o = row[first + s2 * i];
                    }
                }
            }
        }
        q += n;
        pos += n;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::xorshift_values as values;

    /// The definition, summed in f64.
    fn naive(coarse: &[f32], cd: Dims5, fine: &[f32], fd: Dims5, geo: ConvGeometry) -> Vec<f32> {
        let [n, a, dc, hc, wc] = cd;
        let [_, b, df, hf, wf] = fd;
        let [k0, k1, k2] = geo.kernel;
        let mut out = vec![0.0f64; a * b * k0 * k1 * k2];
        for ni in 0..n {
            for ai in 0..a {
                for z in 0..dc {
                    for y in 0..hc {
                        for x in 0..wc {
                            let c = coarse[(((ni * a + ai) * dc + z) * hc + y) * wc + x] as f64;
                            for bi in 0..b {
                                for kd in 0..k0 {
                                    for kh in 0..k1 {
                                        for kw in 0..k2 {
                                            let fz = (geo.stride[0] * z + kd) as isize - geo.pad[0] as isize;
                                            let fy = (geo.stride[1] * y + kh) as isize - geo.pad[1] as isize;
                                            let fx = (geo.stride[2] * x + kw) as isize - geo.pad[2] as isize;
                                            if fz < 0
                                                || fy < 0
                                                || fx < 0
                                                || fz >= df as isize
                                                || fy >= hf as isize
                                                || fx >= wf as isize
                                            {
                                                continue;
                                            }
                                            let f = fine[(((ni * b + bi) * df + fz as usize) * hf
                                                + fy as usize)
                                                * wf
                                                + fx as usize]
                                                as f64;
                                            out[(((ai * b + bi) * k0 + kd) * k1 + kh) * k2 + kw] += c * f;
                                        }
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
        out.into_iter().map(|v| v as f32).collect()
    }

    fn check(cd: Dims5, fd: Dims5, geo: ConvGeometry) {
        let coarse = values(cd.iter().product(), 1);
        let fine = values(fd.iter().product(), 2);
        let got = weight_grad(&coarse, cd, &fine, fd, geo);
        let want = naive(&coarse, cd, &fine, fd, geo);
        assert_eq!(got.len(), want.len());
        let worst = got.iter().zip(&want).map(|(g, w)| (g - w).abs()).fold(0.0f32, f32::max);
        assert!(worst < 1e-3, "{cd:?} {fd:?} {geo:?}: max abs error {worst}");
    }

    const K3: ConvGeometry = ConvGeometry { kernel: [3; 3], stride: [1; 3], pad: [1; 3] };

    #[test]
    fn conv3d_stride_one_matches_naive() {
        // Output gradient [2, 3, 4, 5, 7] against input [2, 2, 4, 5, 7], including every border.
        check([2, 3, 4, 5, 7], [2, 2, 4, 5, 7], K3);
    }

    #[test]
    fn conv3d_stride_two_matches_naive() {
        let geo = ConvGeometry { stride: [2; 3], ..K3 };
        // Even and odd fine extents: 8 → 4 and 7 → 4 outputs.
        check([1, 2, 3, 4, 4], [1, 3, 6, 8, 7], geo);
    }

    #[test]
    fn transposed_conv_matches_naive() {
        // Stride 2, padding 1, output padding 1: coarse = input, fine = 2× output gradient.
        let geo = ConvGeometry { stride: [2; 3], ..K3 };
        check([1, 3, 2, 3, 5], [1, 2, 4, 6, 10], geo);
    }

    #[test]
    fn conv2d_as_depth_one_matches_naive() {
        let geo = ConvGeometry { kernel: [1, 5, 5], stride: [1, 2, 2], pad: [0, 2, 2] };
        check([1, 4, 1, 6, 9], [1, 3, 1, 12, 17], geo);
    }

    #[test]
    fn network_channel_counts_take_the_vector_kernel_and_match_naive() {
        // 16 and 32 channels (the 3D stacks, the feature tower): the vector kernel serves them
        // where the CPU has AVX-512 or AVX2 (the portable build too, for 16 on the fine side).
        let isa = Isa::detect();
        let (cd, fd) = ([2, 16, 2, 3, 5], [2, 16, 2, 3, 5]);
        let (c, f) = (values(cd.iter().product(), 3), values(fd.iter().product(), 4));
        assert!(crate::ncdhw::weight_grad(isa, &c, cd, &f, fd, K3).is_some());
        check(cd, fd, K3);
        check([1, 32, 2, 3, 4], [1, 16, 4, 6, 7], ConvGeometry { stride: [2; 3], ..K3 });
    }

    #[test]
    fn long_planes_are_cut_into_runs() {
        // cols = 2 · 27 = 54 → runs of 1213 positions; a 40 × 70 plane spans three runs, with the
        // cuts in the middle of rows.
        check([1, 2, 2, 40, 70], [1, 2, 2, 40, 70], K3);
    }
}
