//! The 3×3×3, stride-1, padding-1 convolution by Winograd's minimal filtering F(2×2×2, 3×3×3)
//! (Lavin & Gray, *Fast Algorithms for Convolutional Neural Networks*, CVPR 2016, extended to three
//! axes): each 2×2×2 block of outputs is computed from its 4×4×4 block of inputs with 64
//! multiplications per channel pair where the direct kernel spends 8 · 27 = 216, a 3.4× saving.
//!
//! Per axis, with input `d0..d3` and taps `g0..g2` (a correlation, like every layer here),
//! `y0 = d0 g0 + d1 g1 + d2 g2` and `y1 = d1 g0 + d2 g1 + d3 g2` are
//! `Aᵀ[(G g) ⊙ (Bᵀ d)]` with
//! ```text
//!      ⎡1  0 −1  0⎤       ⎡ 1    0    0 ⎤
//! Bᵀ = ⎢0  1  1  0⎥   G = ⎢ ½    ½    ½ ⎥   Aᵀ = ⎡1 1  1  0⎤
//!      ⎢0 −1  1  0⎥       ⎢ ½   −½    ½ ⎥        ⎣0 1 −1 −1⎦
//!      ⎣0  1  0 −1⎦       ⎣ 0    0    1 ⎦
//! ```
//! and in 3D the three 1D transforms are applied along d, h and w in turn. The weights are
//! transformed once ([`Winograd3d::new`], in f64); per block of output tiles the forward pass
//! - transforms each tile's inputs (`Bᵀ` along the three axes: additions only) into
//!   `V[ξ][tile][ci]` for the 64 transform points ξ,
//! - runs 64 small GEMMs `M[ξ] = V[ξ] · U[ξ]` on the same register-blocked micro-kernel as the
//!   direct convolutions ([`crate::simd`]),
//! - transforms `M` back (`Aᵀ` along the three axes), adds the bias, writes the interior outputs
//!   and runs the epilogue (ELU / residual) on the rows it wrote while they are in cache.
//!
//! A block is a run of tiles along w of one tile row `(2·td, 2·th)`, sized so that its `V` and `M`
//! stay within a couple of MB (the L2/L3 working set) while each `U[ξ]` is reused over the whole run.
//! The points 0, ±1 of F(2, 3) add no rounding beyond a few ulps per axis: the result equals the
//! direct convolution to float rounding (checked against the naive reference below).

use rayon::prelude::*;

use crate::conv::{check_residual, row_epilogue, ConvSpec, Epilogue, SyncPtr};
use crate::simd::{self, with_isa, Isa, RowJob, MAX_MR};
use crate::volume::{round_up, Volume};
use crate::KernelError;

/// Transform points per axis (`m + r − 1` for F(m = 2, r = 3)).
const T: usize = 4;
/// Transform points of a 3D tile.
const POINTS: usize = T * T * T;
/// Bytes of one block's `V` and `M` that [`Winograd3d::forward`] aims for: within L2 with the
/// passes' row buffers (of 256 KB, 512 KB, 1 MB and 2 MB, 512 KB was the fastest on AVX2 at 32
/// channels, level with 256 KB; 64 channels did not mind).
const BLOCK_BYTES: usize = 512 << 10;

/// `G` of F(2, 3): the taps' transform.
const G: [[f64; 3]; T] = [[1.0, 0.0, 0.0], [0.5, 0.5, 0.5], [0.5, -0.5, 0.5], [0.0, 0.0, 1.0]];

/// A 3×3×3 convolution, stride 1, zero padding 1, by F(2×2×2, 3×3×3), with the contract of
/// [`crate::conv::Conv::forward`] (same weights, same output layout, border left zero).
#[derive(Clone, Debug)]
pub struct Winograd3d {
    name: String,
    isa: Isa,
    ci: usize,
    co: usize,
    /// Output channel block of the micro-kernel (its packing width).
    nr: usize,
    co_pad: usize,
    /// Transformed weights, for each point ξ a packed `[block][ci][nr]` matrix `U[ξ]`.
    u: Vec<f32>,
    /// Bias padded to `co_pad`, added after the inverse transform.
    bias: Vec<f32>,
    /// Zeros for the GEMMs (the micro-kernel starts its accumulators from a bias).
    zero_bias: Vec<f32>,
}

impl Winograd3d {
    /// The layer of `spec` if it is a 3×3×3 convolution of stride 1 and padding 1 on every axis
    /// (the only shape this algorithm computes), else `None`.
    ///
    /// Panics if the weight or bias length disagrees with the shape (as [`crate::conv::Conv::new`]).
    pub fn new(isa: Isa, spec: ConvSpec) -> Option<Self> {
        let ConvSpec { name, weight, bias, co, ci, kernel, stride_d, stride_hw, pad_d, pad_hw } = spec;
        if kernel != [3, 3, 3] || (stride_d, stride_hw, pad_d, pad_hw) != (1, 1, 1, 1) {
            return None;
        }
        assert_eq!(weight.len(), co * ci * 27, "{name}: weight length");
        assert_eq!(bias.len(), co, "{name}: bias length");
        let nr = isa.tile_for(co).1;
        let co_pad = round_up(co, nr);
        let blocks = co_pad / nr;
        let per_point = blocks * ci * nr;
        let mut u = vec![0.0f32; POINTS * per_point];
        let mut g = [0.0f64; 27];
        for o in 0..co {
            for i in 0..ci {
                for (t, x) in g.iter_mut().enumerate() {
                    *x = weight[(o * ci + i) * 27 + t] as f64;
                }
                for (xi, &value) in transform_taps(&g).iter().enumerate() {
                    let (b, j) = (o / nr, o % nr);
                    u[xi * per_point + (b * ci + i) * nr + j] = value as f32;
                }
            }
        }
        let mut bias_pad = vec![0.0; co_pad];
        bias_pad[..co].copy_from_slice(bias);
        Some(Winograd3d {
            name: name.to_string(),
            isa,
            ci,
            co,
            nr,
            co_pad,
            u,
            bias: bias_pad,
            zero_bias: vec![0.0; co_pad],
        })
    }

    /// Most bytes of one rayon worker's transient buffers in [`Winograd3d::forward`]: each block
    /// keeps its `V` and `M` within `BLOCK_BYTES`, and the passes' row buffers are no larger.
    pub const SCRATCH_BYTES_PER_THREAD: usize = 3 * BLOCK_BYTES + (1 << 20);

    /// Channel stride the output volume must have.
    pub fn out_cs(&self) -> usize {
        self.co_pad
    }

    /// Output channels.
    pub fn co(&self) -> usize {
        self.co
    }

    /// Bytes of the transformed weights.
    pub fn weight_bytes(&self) -> usize {
        (self.u.len() + 2 * self.bias.len()) * 4
    }

    /// Multiplications of the transformed GEMMs for a `d × h × w` grid (the direct kernel's
    /// [`crate::conv::Conv::macs`] counts 27 per output and channel pair; this counts 8, plus the
    /// tiles' overhang at odd sizes).
    pub fn gemm_macs(&self, d: usize, h: usize, w: usize) -> u64 {
        (d.div_ceil(2) * h.div_ceil(2) * w.div_ceil(2) * POINTS) as u64 * (self.ci * self.co) as u64
    }

    /// `out = epilogue(conv(input) + bias)`, the grid of `out` that of `input` (stride 1,
    /// padding 1): `input` has `ci` channels and zero padding ≥ 1, `out` has `co` channels and
    /// channel stride [`Winograd3d::out_cs`]; its border stays untouched (zero).
    pub fn forward(&self, input: &Volume, out: &mut Volume, ep: Epilogue) -> Result<(), KernelError> {
        if input.c != self.ci
            || out.c != self.co
            || out.cs != self.co_pad
            || (out.d, out.h, out.w) != (input.d, input.h, input.w)
            || input.pad_d < 1
            || input.pad_hw < 1
            || out.d == 0
            || out.h == 0
            || out.w == 0
        {
            return Err(KernelError::Shape {
                what: format!("{}: input/output", self.name),
                expected: format!(
                    "input c={} (padding ≥ 1), output of the same grid, c={} cs={}",
                    self.ci, self.co, self.co_pad
                ),
                got: format!("input {:?}, output {:?} cs={}", input.dims(), out.dims(), out.cs),
            });
        }
        check_residual(out, &ep, &self.name)?;
        let (td, th, tw) = (out.d.div_ceil(2), out.h.div_ceil(2), out.w.div_ceil(2));
        let cs_in = input.cs;
        let mr = self.isa.mr_for(self.nr);
        // Tiles per block: V and M of the block within BLOCK_BYTES, a whole number of
        // micro-kernel tiles where the row allows, then the row split evenly.
        let per_tile_bytes = POINTS * (cs_in + self.co_pad) * 4;
        let cap = (BLOCK_BYTES / per_tile_bytes / mr * mr).max(mr);
        let chunks = tw.div_ceil(cap);
        let nt_max = tw.div_ceil(chunks);
        let tasks = td * th * chunks;
        let in_geom = input.geom();
        let out_geom = out.geom();
        let out_ptr = SyncPtr(out.data.as_mut_ptr());
        let (od, oh, ow, ocs) = (out.d, out.h, out.w, out.cs);
        let lim = (
            (input.d + input.pad_d) as isize,
            (input.h + input.pad_hw) as isize,
            (input.w + input.pad_hw) as isize,
        );
        let ep = &ep;
        let isa = self.isa;
        let data = &input.data;
        (0..tasks).into_par_iter().for_each_init(
            || Scratch::new(nt_max, cs_in, self.co_pad, mr),
            |s, task| {
                let (row, chunk) = (task / chunks, task % chunks);
                let (tz, ty) = (row / th, row % th);
                let t0 = chunk * nt_max;
                let nt = nt_max.min(tw - t0);
                // The block's inputs: z ∈ 2tz−1 … 2tz+2, y likewise, x ∈ 2t0−1 … 2(t0+nt);
                // positions past the padding (odd sizes) read as zeros.
                let (z0, y0, x0) = (2 * tz as isize - 1, 2 * ty as isize - 1, 2 * t0 as isize - 1);
                let nx = 2 * nt + 2;
                let inside = ((lim.2 - x0).clamp(0, nx as isize)) as usize;
                let line = nx * cs_in;
                with_isa(isa, || {
                    // Bᵀ along z, straight from the input rows: Z[ξz][yy][x].
                    for yy in 0..T {
                        let iy = y0 + yy as isize;
                        let rows: [&[f32]; T] = std::array::from_fn(|k| {
                            let iz = z0 + k as isize;
                            if iz >= lim.0 || iy >= lim.1 {
                                &s.zeros[..inside * cs_in]
                            } else {
                                let start = in_geom.offset(iz, iy, x0);
                                &data[start..start + inside * cs_in]
                            }
                        });
                        let mut outs = split4(&mut s.z, T * line, yy * line, line);
                        bt_lines(rows, &mut outs, inside * cs_in);
                    }
                    // Bᵀ along y: Y[ξz][ξy][x].
                    for xz in 0..T {
                        let rows = split4_ref(&s.z, line, xz * T * line, line);
                        let mut outs = split4(&mut s.y, line, xz * T * line, line);
                        bt_lines(rows, &mut outs, line);
                    }
                    // Bᵀ along x, tile by tile, into V[ξ][tile][ci].
                    for zy in 0..T * T {
                        let l = &s.y[zy * line..(zy + 1) * line];
                        for t in 0..nt {
                            let d = &l[2 * t * cs_in..(2 * t + 4) * cs_in];
                            let rows: [&[f32]; T] = std::array::from_fn(|k| &d[k * cs_in..(k + 1) * cs_in]);
                            let mut outs = split4(&mut s.v, nt * cs_in, (zy * T * nt + t) * cs_in, cs_in);
                            bt_lines(rows, &mut outs, cs_in);
                        }
                    }
                });
                let per_point = self.u.len() / POINTS;
                let taps = [0isize];
                for xi in 0..POINTS {
                    let job = RowJob {
                        a: s.v[xi * nt * cs_in..].as_ptr(),
                        a_rs: cs_in,
                        taps: &taps,
                        k: self.ci,
                        w: self.u[xi * per_point..].as_ptr(),
                        bias: self.zero_bias.as_ptr(),
                        blocks: self.co_pad / self.nr,
                        c: s.m[xi * nt * self.co_pad..].as_mut_ptr(),
                        c_rs: self.co_pad,
                        n: nt,
                        kw3: false,
                    };
                    // SAFETY: rows of `a` up to `round_up(nt, mr)` lie in `v` (it holds
                    // `POINTS · nt_max` rows of `cs_in ≥ ci` floats plus `MAX_MR` rows of slack),
                    // the packed `U[ξ]` holds `blocks · ci · nr` floats, the bias `co_pad`; the
                    // kernel writes rows `< nt` of `co_pad` floats of `M[ξ]`, inside `m`.
                    unsafe { simd::run_row(isa, self.nr, &job) };
                }
                let cp = self.co_pad;
                let oline = 2 * nt * cp;
                let (ox0, ox1) = (2 * t0, (2 * (t0 + nt)).min(ow));
                with_isa(isa, || {
                    // Aᵀ along x, tile by tile: R1[ξz][ξy][x].
                    for zy in 0..T * T {
                        for t in 0..nt {
                            let rows = split4_ref(&s.m, nt * cp, (zy * T * nt + t) * cp, cp);
                            let dst = &mut s.r1[zy * oline + 2 * t * cp..zy * oline + (2 * t + 2) * cp];
                            let (a, b) = dst.split_at_mut(cp);
                            at_lines(rows, [a, b], cp);
                        }
                    }
                    // Aᵀ along y: R2[ξz][y][x].
                    for xz in 0..T {
                        let rows = split4_ref(&s.r1, oline, xz * T * oline, oline);
                        let dst = &mut s.r2[xz * 2 * oline..(xz + 1) * 2 * oline];
                        let (a, b) = dst.split_at_mut(oline);
                        at_lines(rows, [a, b], oline);
                    }
                    // Aᵀ along z plus the bias, into the output rows (z, y) of this tile row.
                    let n = (ox1 - ox0) * cp;
                    for yo in 0..2 {
                        let rows = split4_ref(&s.r2, 2 * oline, yo * oline, oline);
                        let (a, b) = s.r1[..2 * oline].split_at_mut(oline);
                        at_lines(rows, [a, b], n);
                        for (zo, r) in [a, b].into_iter().enumerate() {
                            let (z, y) = (2 * tz + zo, 2 * ty + yo);
                            if z >= od || y >= oh {
                                continue;
                            }
                            let off = out_geom.offset(z as isize, y as isize, ox0 as isize);
                            // SAFETY: positions ox0 … ox1 of output row (z, y) are interior and
                            // belong to this task's tiles only (tasks split the tile grid).
                            let dst = unsafe { std::slice::from_raw_parts_mut(out_ptr.get().add(off), n) };
                            for (o, (m, b)) in dst.iter_mut().zip(r.iter().zip(self.bias.iter().cycle())) {
                                *o = m + b;
                            }
                        }
                    }
                });
                // The epilogue over the (up to) 2 × 2 output row segments this task wrote.
                for z in 2 * tz..(2 * tz + 2).min(od) {
                    for y in 2 * ty..(2 * ty + 2).min(oh) {
                        let off = out_geom.offset(z as isize, y as isize, ox0 as isize);
                        row_epilogue(isa, out_ptr, (ox1 - ox0) * ocs, ep, off);
                    }
                }
            },
        );
        Ok(())
    }
}

/// One rayon worker's buffers for a block of `nt_max` tiles.
struct Scratch {
    /// Inputs after `Bᵀ` along z: `[ξz][y][x][cs_in]`.
    z: Vec<f32>,
    /// After `Bᵀ` along y too: `[ξz][ξy][x][cs_in]`.
    y: Vec<f32>,
    /// `V[ξ][tile][cs_in]`, plus the micro-kernel's read-ahead rows.
    v: Vec<f32>,
    /// `M[ξ][tile][co_pad]`.
    m: Vec<f32>,
    /// After `Aᵀ` along x: `[ξz][ξy][x][co_pad]` (then the last pass's two output rows).
    r1: Vec<f32>,
    /// After `Aᵀ` along y: `[ξz][y][x][co_pad]`.
    r2: Vec<f32>,
    /// A row of zeros standing in for input rows past the padding.
    zeros: Vec<f32>,
}

impl Scratch {
    fn new(nt_max: usize, cs_in: usize, co_pad: usize, mr: usize) -> Self {
        debug_assert!(mr <= MAX_MR);
        let line = (2 * nt_max + 2) * cs_in;
        let oline = 2 * nt_max * co_pad;
        Scratch {
            z: vec![0.0; T * T * line],
            y: vec![0.0; T * T * line],
            v: vec![0.0; (POINTS * nt_max + MAX_MR) * cs_in],
            m: vec![0.0; POINTS * nt_max * co_pad],
            r1: vec![0.0; T * T * oline],
            r2: vec![0.0; T * 2 * oline],
            zeros: vec![0.0; line],
        }
    }
}

/// Four disjoint `len`-float windows of `buf` at `base + j·step`, `j = 0 … 3` (`step ≥ len`).
fn split4(buf: &mut [f32], step: usize, base: usize, len: usize) -> [&mut [f32]; T] {
    debug_assert!(step >= len);
    let (_, rest) = buf.split_at_mut(base);
    let (a, rest) = rest.split_at_mut(step);
    let (b, rest) = rest.split_at_mut(step);
    let (c, d) = rest.split_at_mut(step);
    [&mut a[..len], &mut b[..len], &mut c[..len], &mut d[..len]]
}

/// The read-only [`split4`].
fn split4_ref(buf: &[f32], step: usize, base: usize, len: usize) -> [&[f32]; T] {
    std::array::from_fn(|j| &buf[base + j * step..base + j * step + len])
}

/// `Bᵀ` elementwise over four input lines into four output lines: `(d0 − d2, d1 + d2, d2 − d1,
/// d1 − d3)`; outputs past the inputs' `n` floats (inputs past the padding) are zeros.
#[inline(always)]
fn bt_lines(d: [&[f32]; T], out: &mut [&mut [f32]; T], n: usize) {
    let (d0, d1, d2, d3) = (&d[0][..n], &d[1][..n], &d[2][..n], &d[3][..n]);
    let [o0, o1, o2, o3] = out;
    // Every slice exactly `n` long: the loop runs without bounds checks, vectorized.
    let ((o0, t0), (o1, t1), (o2, t2), (o3, t3)) =
        (o0.split_at_mut(n), o1.split_at_mut(n), o2.split_at_mut(n), o3.split_at_mut(n));
    for i in 0..n {
        let (x0, x1, x2, x3) = (d0[i], d1[i], d2[i], d3[i]);
        o0[i] = x0 - x2;
        o1[i] = x1 + x2;
        o2[i] = x2 - x1;
        o3[i] = x1 - x3;
    }
    for t in [t0, t1, t2, t3] {
        t.fill(0.0);
    }
}

/// `Aᵀ` elementwise over four lines into two: `(m0 + m1 + m2, m1 − m2 − m3)`, the first `n` floats.
#[inline(always)]
fn at_lines(m: [&[f32]; T], out: [&mut [f32]; 2], n: usize) {
    let (m0, m1, m2, m3) = (&m[0][..n], &m[1][..n], &m[2][..n], &m[3][..n]);
    let [a, b] = out;
    let (a, b) = (&mut a[..n], &mut b[..n]);
    for i in 0..n {
        let (x0, x1, x2, x3) = (m0[i], m1[i], m2[i], m3[i]);
        a[i] = x0 + x1 + x2;
        b[i] = x1 - x2 - x3;
    }
}

/// `U = G g Gᵀ` along the three axes of one channel pair's 3×3×3 taps `g[kd][kh][kw]`: 64 values
/// `[ξd][ξh][ξw]`.
fn transform_taps(g: &[f64; 27]) -> [f64; POINTS] {
    let mut out = [0.0; POINTS];
    for (a, ga) in G.iter().enumerate() {
        for (b, gb) in G.iter().enumerate() {
            for (c, gc) in G.iter().enumerate() {
                let mut s = 0.0;
                for kd in 0..3 {
                    for kh in 0..3 {
                        for kw in 0..3 {
                            s += ga[kd] * gb[kh] * gc[kw] * g[(kd * 3 + kh) * 3 + kw];
                        }
                    }
                }
                out[(a * T + b) * T + c] = s;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::conv::Conv;
    use crate::reference;
    use crate::testutil::{max_abs_diff, rand_vec};

    fn case(isa: Isa, (ci, co): (usize, usize), (d, h, w): (usize, usize, usize), seed: u64) {
        let x = rand_vec(ci * d * h * w, seed);
        let wt = rand_vec(co * ci * 27, seed + 1);
        let b = rand_vec(co, seed + 2);
        let res = rand_vec(co * d * h * w, seed + 3);
        let spec = ConvSpec {
            name: "t",
            weight: &wt,
            bias: &b,
            co,
            ci,
            kernel: [3, 3, 3],
            stride_d: 1,
            stride_hw: 1,
            pad_d: 1,
            pad_hw: 1,
        };
        let layer = Winograd3d::new(isa, spec).expect("a 3×3×3 stride-1 layer");
        let direct = Conv::new(isa, spec);
        assert_eq!(layer.out_cs(), direct.out_cs());
        let input = Volume::from_planar(&x, (d, h, w, ci), round_up(ci, 16), 1, 1);
        let resv = Volume::from_planar(&res, (d, h, w, co), layer.out_cs(), 1, 1);
        for (pre, with_res) in [(true, false), (false, false), (true, true), (false, true)] {
            let mut out = direct.alloc_out(&input, 1, 1);
            let ep = Epilogue { pre_elu: pre, residual: if with_res { Some(&resv) } else { None } };
            layer.forward(&input, &mut out, ep).unwrap();
            let mut want = reference::conv3d(&x, (ci, d, h, w), &wt, co, &b, 1, 1);
            reference::epilogue(&mut want, pre, if with_res { Some(&res) } else { None });
            let err = max_abs_diff(&out.to_planar(), &want);
            // Sums of 27·ci products of values in [−1, 1]: the direct kernel's bound.
            assert!(err < 1e-4, "{isa:?} winograd {ci}->{co} {d}x{h}x{w} pre={pre} res={with_res}: {err}");
            assert!(out.border_is_zero(), "border written");
        }
    }

    #[test]
    fn matches_the_reference_on_odd_and_even_grids() {
        for isa in Isa::available() {
            // Odd and even sizes on every axis (partial tiles), channel counts below, at and above
            // one register, rows longer than one block.
            case(isa, (5, 16), (3, 4, 7), 1);
            case(isa, (16, 32), (4, 5, 29), 2);
            case(isa, (32, 64), (5, 3, 13), 3);
            case(isa, (32, 8), (2, 2, 2), 4);
            case(isa, (1, 3), (1, 1, 1), 5);
            case(isa, (64, 32), (3, 6, 11), 6);
        }
    }

    #[test]
    fn long_rows_split_into_blocks_match_the_direct_kernel() {
        // 128 + 128 channels make a block of a few tiles: a row of 90 tiles spans many blocks.
        let isa = Isa::detect();
        let (ci, co, d, h, w) = (128, 128, 2, 3, 181);
        let x = rand_vec(ci * d * h * w, 11);
        let wt = rand_vec(co * ci * 27, 12);
        let b = rand_vec(co, 13);
        let spec = ConvSpec {
            name: "t",
            weight: &wt,
            bias: &b,
            co,
            ci,
            kernel: [3, 3, 3],
            stride_d: 1,
            stride_hw: 1,
            pad_d: 1,
            pad_hw: 1,
        };
        let direct = Conv::new(isa, spec);
        let layer = Winograd3d::new(isa, spec).unwrap();
        let input = Volume::from_planar(&x, (d, h, w, ci), ci, 1, 1);
        let (mut a, mut b2) = (direct.alloc_out(&input, 1, 1), direct.alloc_out(&input, 1, 1));
        direct.forward(&input, &mut a, Epilogue::ELU).unwrap();
        layer.forward(&input, &mut b2, Epilogue::ELU).unwrap();
        let err = max_abs_diff(&a.to_planar(), &b2.to_planar());
        assert!(err < 2e-4, "winograd against direct: {err}");
        assert!(b2.border_is_zero());
    }

    #[test]
    fn only_3x3x3_stride_1_padding_1_layers_and_checked_shapes() {
        let isa = Isa::portable();
        let (wt, b) = (rand_vec(4 * 2 * 27, 1), rand_vec(4, 2));
        let spec = ConvSpec {
            name: "t",
            weight: &wt,
            bias: &b,
            co: 4,
            ci: 2,
            kernel: [3, 3, 3],
            stride_d: 2,
            stride_hw: 2,
            pad_d: 1,
            pad_hw: 1,
        };
        assert!(Winograd3d::new(isa, spec).is_none());
        let layer = Winograd3d::new(isa, ConvSpec { stride_d: 1, stride_hw: 1, ..spec }).unwrap();
        let input = Volume::from_planar(&rand_vec(2 * 8, 3), (2, 2, 2, 2), 8, 1, 1);
        let mut wrong = Volume::from_planar(&rand_vec(4 * 2, 3), (1, 1, 2, 4), layer.out_cs(), 1, 1);
        assert!(layer.forward(&input, &mut wrong, Epilogue::NONE).is_err());
        let unpadded = Volume::from_planar(&rand_vec(2 * 8, 3), (2, 2, 2, 2), 8, 0, 0);
        let mut out = Volume::from_planar(&[0.0; 32], (2, 2, 2, 4), layer.out_cs(), 1, 1);
        assert!(layer.forward(&unpadded, &mut out, Epilogue::NONE).is_err());
    }

    #[test]
    fn the_tap_transform_reproduces_a_1d_correlation() {
        // F(2, 3) along one axis: Aᵀ[(G g) ⊙ (Bᵀ d)] = (d0 g0 + d1 g1 + d2 g2, d1 g0 + d2 g1 + d3 g2).
        let (g, d) = ([0.3, -1.2, 0.7], [[1.5f32], [-0.5], [2.0], [0.25]]);
        let gg: Vec<f32> = G.iter().map(|r| (r[0] * g[0] + r[1] * g[1] + r[2] * g[2]) as f32).collect();
        let mut v = [[0.0f32]; 4];
        let [a, b, c, e] = &mut v;
        bt_lines([&d[0], &d[1], &d[2], &d[3]], &mut [a, b, c, e], 1);
        let m: Vec<[f32; 1]> = v.iter().zip(&gg).map(|(x, y)| [x[0] * y]).collect();
        let (mut y0, mut y1) = ([0.0f32], [0.0f32]);
        at_lines([&m[0], &m[1], &m[2], &m[3]], [&mut y0, &mut y1], 1);
        let dv = |i: usize| d[i][0] as f64;
        let want0 = dv(0) * g[0] + dv(1) * g[1] + dv(2) * g[2];
        let want1 = dv(1) * g[0] + dv(2) * g[1] + dv(3) * g[2];
        assert!((y0[0] as f64 - want0).abs() < 1e-6 && (y1[0] as f64 - want1).abs() < 1e-6);
    }
}
