//! The 3×3×3, stride-1, padding-1 convolution by Winograd's minimal filtering (Lavin & Gray,
//! *Fast Algorithms for Convolutional Neural Networks*, CVPR 2016), F(2, 3) along depth and
//! F(4, 3) along height and width: each 2×4×4 block of outputs comes from its 4×6×6 block of
//! inputs with 144 multiplications per channel pair where the direct kernel spends 32 · 27 = 864,
//! a 6× saving (F(2, 3) on all three axes would save 3.4×). A 2D 3×3 convolution (kernel
//! `[1, 3, 3]`) is the same with no transform along depth: 36 multiplications per 4×4 outputs
//! instead of 144.
//!
//! Per axis, with inputs `d0 … d(m+1)` and taps `g0 … g2` (a correlation, like every layer here),
//! the `m` outputs `y_i = d_i g0 + d(i+1) g1 + d(i+2) g2` are `Aᵀ[(G g) ⊙ (Bᵀ d)]`. F(2, 3):
//! ```text
//!      ⎡1  0 −1  0⎤       ⎡ 1    0    0 ⎤
//! Bᵀ = ⎢0  1  1  0⎥   G = ⎢ ½    ½    ½ ⎥   Aᵀ = ⎡1 1  1  0⎤
//!      ⎢0 −1  1  0⎥       ⎢ ½   −½    ½ ⎥        ⎣0 1 −1 −1⎦
//!      ⎣0  1  0 −1⎦       ⎣ 0    0    1 ⎦
//! ```
//! F(4, 3), points 0, ±1, ±2, ∞:
//! ```text
//!      ⎡4  0 −5  0  1  0⎤       ⎡ 1/4    0     0  ⎤
//!      ⎢0 −4 −4  1  1  0⎥       ⎢−1/6  −1/6  −1/6 ⎥        ⎡1 1  1 1  1 0⎤
//! Bᵀ = ⎢0  4 −4 −1  1  0⎥   G = ⎢−1/6   1/6  −1/6 ⎥   Aᵀ = ⎢0 1 −1 2 −2 0⎥
//!      ⎢0 −2 −1  2  1  0⎥       ⎢1/24  1/12   1/6 ⎥        ⎢0 1  1 4  4 0⎥
//!      ⎢0  2 −1 −2  1  0⎥       ⎢1/24 −1/12   1/6 ⎥        ⎣0 1 −1 8 −8 1⎦
//!      ⎣0  4  0 −5  0  1⎦       ⎣  0     0     1  ⎦
//! ```
//! In 3D the 1D transforms are applied along d, h and w in turn. The weights are transformed once
//! ([`Winograd3d::new`], in f64); per block of output tiles the forward pass
//! - transforms the tiles' inputs (`Bᵀ` along the three axes, the first two over whole rows) into
//!   `V[ξ][tile][ci]` for the 144 transform points ξ,
//! - runs 144 small GEMMs `M[ξ] = V[ξ] · U[ξ]` on the same register-blocked micro-kernel as the
//!   direct convolutions ([`crate::simd`]),
//! - transforms `M` back (`Aᵀ` along the three axes), adds the bias, writes the interior outputs
//!   and runs the epilogue (ELU / residual) on the rows it wrote while they are in cache.
//!
//! A block is a run of tiles along w of one tile row `(2·td, 4·th)`, sized so that its `V` and `M`
//! stay in L2 while each `U[ξ]` is reused over the whole run. F(4, 3)'s points ±2 scale some terms
//! by up to 8 per axis: the result differs from the direct convolution by a few times its own
//! rounding (about 1e-5 of the output's scale; checked against the naive f64 reference below).

use rayon::prelude::*;

use crate::conv::{check_residual, row_epilogue, ConvSpec, Epilogue, SyncPtr};
use crate::simd::{self, with_isa, Isa, RowJob, MAX_MR};
use crate::volume::{round_up, Volume};
use crate::KernelError;

/// Transform points along depth (`m + r − 1` for F(m = 2, r = 3)) and outputs per tile.
const TZ: usize = 4;
const MZ: usize = 2;
/// Transform points along height and width (F(4, 3)) and outputs per tile along each.
const TY: usize = 6;
const MY: usize = 4;
/// Transform points of a 3D tile.
const POINTS: usize = TZ * TY * TY;
/// Bytes of one block's `V` and `M` that [`Winograd3d::forward`] aims for (of 512 KB, 1 MB and
/// 2 MB on AVX2, 2 MB was the fastest at 32 and 64 channels: longer runs reuse each `U[ξ]` more).
const BLOCK_BYTES: usize = 2 << 20;

/// `G` of F(2, 3) and of F(4, 3): the taps' transforms.
const G2: [[f64; 3]; TZ] = [[1.0, 0.0, 0.0], [0.5, 0.5, 0.5], [0.5, -0.5, 0.5], [0.0, 0.0, 1.0]];
const G4: [[f64; 3]; TY] = [
    [0.25, 0.0, 0.0],
    [-1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0],
    [-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
    [1.0 / 24.0, 1.0 / 12.0, 1.0 / 6.0],
    [1.0 / 24.0, -1.0 / 12.0, 1.0 / 6.0],
    [0.0, 0.0, 1.0],
];

/// A 3×3×3 convolution (stride 1, zero padding 1) by F(2, 3) × F(4, 3) × F(4, 3), or a 2D 3×3 one
/// by F(4, 3) × F(4, 3), with the contract of [`crate::conv::Conv::forward`] (same weights, same
/// output layout, border left zero).
#[derive(Clone, Debug)]
pub struct Winograd3d {
    name: String,
    isa: Isa,
    ci: usize,
    co: usize,
    /// Kernel depth: 3 (F(2, 3) along depth) or 1 (a 2D convolution: no transform along depth).
    kd: usize,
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
    /// The layer of `spec` if it is a 3×3×3 convolution of stride 1 and padding 1 on every axis, or
    /// a 2D 3×3 one (kernel `[1, 3, 3]`, stride 1, padding 1 in the plane, none along depth; F(4, 3)
    /// along height and width only), else `None`.
    ///
    /// Panics if the weight or bias length disagrees with the shape (as [`crate::conv::Conv::new`]).
    pub fn new(isa: Isa, spec: ConvSpec) -> Option<Self> {
        let ConvSpec { name, weight, bias, co, ci, kernel, stride_d, stride_hw, pad_d, pad_hw } = spec;
        let kd = match (kernel, stride_d, stride_hw, pad_d, pad_hw) {
            ([3, 3, 3], 1, 1, 1, 1) => 3,
            ([1, 3, 3], 1, 1, 0, 1) => 1,
            _ => return None,
        };
        let taps = kd * 9;
        assert_eq!(weight.len(), co * ci * taps, "{name}: weight length");
        assert_eq!(bias.len(), co, "{name}: bias length");
        let nr = isa.tile_for(co).1;
        let co_pad = round_up(co, nr);
        let blocks = co_pad / nr;
        let per_point = blocks * ci * nr;
        let points = points(kd);
        let mut u = vec![0.0f32; points * per_point];
        let mut g = [0.0f64; 27];
        for o in 0..co {
            for i in 0..ci {
                // A 2D kernel is the middle plane of a 3D one (the other two zero).
                let first = if kd == 3 { 0 } else { 9 };
                for (t, x) in g[first..first + taps].iter_mut().enumerate() {
                    *x = weight[(o * ci + i) * taps + t] as f64;
                }
                for (xi, &value) in transform_taps(&g, kd).iter().take(points).enumerate() {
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
            kd,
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

    /// Bytes of the transformed weights.
    pub fn weight_bytes(&self) -> usize {
        (self.u.len() + 2 * self.bias.len()) * 4
    }

    fn shape_error(&self, input: &Volume, out: &Volume) -> KernelError {
        KernelError::Shape {
            what: format!("{}: input/output", self.name),
            expected: format!(
                "input c={} (padding ≥ 1), output of the same grid, c={} cs={}",
                self.ci, self.co, self.co_pad
            ),
            got: format!("input {:?}, output {:?} cs={}", input.dims(), out.dims(), out.cs),
        }
    }

    /// `out = epilogue(conv(input) + bias)`, the grid of `out` that of `input` (stride 1,
    /// padding 1): `input` has `ci` channels and zero padding ≥ 1, `out` has `co` channels and
    /// channel stride [`Winograd3d::out_cs`]; its border stays untouched (zero).
    pub fn forward(&self, input: &Volume, out: &mut Volume, ep: Epilogue) -> Result<(), KernelError> {
        if out.d != input.d {
            return Err(self.shape_error(input, out));
        }
        self.forward_into(input, out, 0, ep)
    }

    /// [`Winograd3d::forward`] of `input`'s planes into `out`'s planes `first .. first + input.d`
    /// (the other planes untouched), `out` having `input`'s height and width: a slab's outputs
    /// (`volume` module docs) written into the whole output.
    pub(crate) fn forward_into(
        &self,
        input: &Volume,
        out: &mut Volume,
        first: usize,
        ep: Epilogue,
    ) -> Result<(), KernelError> {
        if input.c != self.ci
            || out.c != self.co
            || out.cs != self.co_pad
            || (out.h, out.w) != (input.h, input.w)
            || first + input.d > out.d
            || input.pad_d < self.kd / 2
            || input.pad_hw < 1
            || out.d == 0
            || out.h == 0
            || out.w == 0
        {
            return Err(self.shape_error(input, out));
        }
        check_residual(out, &ep, &self.name)?;
        // Transform points and outputs of a tile along depth.
        let (tz_n, mz) = if self.kd == 3 { (TZ, MZ) } else { (1, 1) };
        let points = points(self.kd);
        let (td, th, tw) = (input.d.div_ceil(mz), out.h.div_ceil(MY), out.w.div_ceil(MY));
        let cs_in = input.cs;
        let mr = self.isa.mr_for(self.nr);
        // Tiles per block: V and M of the block within BLOCK_BYTES, a whole number of
        // micro-kernel tiles where the row allows, then the row split evenly.
        let per_tile_bytes = points * (cs_in + self.co_pad) * 4;
        let cap = (BLOCK_BYTES / per_tile_bytes / mr * mr).max(mr);
        let chunks = tw.div_ceil(cap);
        let nt_max = tw.div_ceil(chunks);
        let tasks = td * th * chunks;
        let in_geom = input.geom();
        let out_geom = out.geom();
        let out_ptr = SyncPtr(out.data.as_mut_ptr());
        // `od` output planes of the tile grid, written from plane `first` of `out` on.
        let (od, oh, ow, ocs) = (input.d, out.h, out.w, out.cs);
        let lim = (
            (input.d + input.pad_d) as isize,
            (input.h + input.pad_hw) as isize,
            (input.w + input.pad_hw) as isize,
        );
        let ep = &ep;
        let isa = self.isa;
        let data = &input.data;
        (0..tasks).into_par_iter().for_each(|task| {
            SCRATCH.with_borrow_mut(|s| {
                s.fit(nt_max, cs_in, self.co_pad);
                let (row, chunk) = (task / chunks, task % chunks);
                let (tz, ty) = (row / th, row % th);
                let t0 = chunk * nt_max;
                let nt = nt_max.min(tw - t0);
                // The block's inputs: z ∈ 2tz−1 … 2tz+2, y ∈ 4ty−1 … 4ty+4, x ∈ 4t0−1 …
                // 4(t0+nt); positions past the padding (sizes not a multiple of the tile) are zeros.
                let z0 = (mz * tz) as isize - (self.kd / 2) as isize;
                let (y0, x0) = ((MY * ty) as isize - 1, (MY * t0) as isize - 1);
                let nx = MY * nt + 2;
                let inside = ((lim.2 - x0).clamp(0, nx as isize)) as usize;
                let line = nx * cs_in;
                with_isa(isa, || {
                    // Bᵀ (F(2, 3)) along z, straight from the input rows: Z[ξz][yy][x].
                    for yy in 0..TY {
                        let iy = y0 + yy as isize;
                        let row_at = |k: usize| -> &[f32] {
                            let iz = z0 + k as isize;
                            if iz >= lim.0 || iy >= lim.1 {
                                &s.zeros[..inside * cs_in]
                            } else {
                                let start = in_geom.offset(iz, iy, x0);
                                &data[start..start + inside * cs_in]
                            }
                        };
                        if self.kd == 3 {
                            let rows: [&[f32]; TZ] = std::array::from_fn(row_at);
                            let mut outs = split_mut::<TZ>(&mut s.z, TY * line, yy * line, line);
                            bt2(rows, &mut outs, inside * cs_in);
                        } else {
                            // One plane: the depth transform is the identity.
                            let dst = &mut s.z[yy * line..(yy + 1) * line];
                            dst[..inside * cs_in].copy_from_slice(row_at(0));
                            dst[inside * cs_in..].fill(0.0);
                        }
                    }
                    // Bᵀ (F(4, 3)) along y: Y[ξz][ξy][x].
                    for xz in 0..tz_n {
                        let rows = split_ref::<TY>(&s.z, line, xz * TY * line, line);
                        let mut outs = split_mut::<TY>(&mut s.y, line, xz * TY * line, line);
                        bt4(rows, &mut outs, line);
                    }
                    // Bᵀ (F(4, 3)) along x, tile by tile, into V[ξ][tile][ci].
                    for zy in 0..tz_n * TY {
                        let l = &s.y[zy * line..(zy + 1) * line];
                        for t in 0..nt {
                            let rows = split_ref::<TY>(l, cs_in, MY * t * cs_in, cs_in);
                            let mut outs =
                                split_mut::<TY>(&mut s.v, nt * cs_in, (zy * TY * nt + t) * cs_in, cs_in);
                            bt4(rows, &mut outs, cs_in);
                        }
                    }
                });
                let per_point = self.u.len() / points;
                let taps = [0isize];
                for xi in 0..points {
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
                let oline = MY * nt * cp;
                let (ox0, ox1) = (MY * t0, (MY * (t0 + nt)).min(ow));
                with_isa(isa, || {
                    // Aᵀ (F(4, 3)) along x, tile by tile: R1[ξz][ξy][x].
                    for zy in 0..tz_n * TY {
                        for t in 0..nt {
                            let rows = split_ref::<TY>(&s.m, nt * cp, (zy * TY * nt + t) * cp, cp);
                            let outs = split_mut::<MY>(&mut s.r1, cp, zy * oline + MY * t * cp, cp);
                            at4(rows, outs, cp);
                        }
                    }
                    // Aᵀ (F(4, 3)) along y: R2[ξz][y][x].
                    for xz in 0..tz_n {
                        let rows = split_ref::<TY>(&s.r1, oline, xz * TY * oline, oline);
                        let outs = split_mut::<MY>(&mut s.r2, oline, xz * MY * oline, oline);
                        at4(rows, outs, oline);
                    }
                    // Aᵀ (F(2, 3)) along z plus the bias, into the output rows (z, y) of this
                    // tile row.
                    let n = (ox1 - ox0) * cp;
                    for yo in 0..MY {
                        if self.kd == 3 {
                            let rows = split_ref::<TZ>(&s.r2, MY * oline, yo * oline, oline);
                            let outs = split_mut::<MZ>(&mut s.r1, oline, 0, oline);
                            at2(rows, outs, n);
                        } else {
                            // One plane: the depth transform is the identity.
                            s.r1[..n].copy_from_slice(&s.r2[yo * oline..yo * oline + n]);
                        }
                        for zo in 0..mz {
                            let (z, y) = (mz * tz + zo, MY * ty + yo);
                            if z >= od || y >= oh {
                                continue;
                            }
                            let r = &s.r1[zo * oline..zo * oline + n];
                            let off = out_geom.offset((first + z) as isize, y as isize, ox0 as isize);
                            // SAFETY: positions ox0 … ox1 of output row (z, y) are interior and
                            // belong to this task's tiles only (tasks split the tile grid).
                            let dst = unsafe { std::slice::from_raw_parts_mut(out_ptr.get().add(off), n) };
                            for (o, (m, b)) in dst.iter_mut().zip(r.iter().zip(self.bias.iter().cycle())) {
                                *o = m + b;
                            }
                        }
                    }
                });
                // The epilogue over the (up to) 2 × 4 output row segments this task wrote.
                for z in mz * tz..(mz * tz + mz).min(od) {
                    for y in MY * ty..(MY * ty + MY).min(oh) {
                        let off = out_geom.offset((first + z) as isize, y as isize, ox0 as isize);
                        row_epilogue(isa, out_ptr, (ox1 - ox0) * ocs, ep, off);
                    }
                }
            })
        });
        Ok(())
    }
}

thread_local! {
    /// Each worker's buffers, kept between calls: a layer's blocks would otherwise allocate and
    /// zero a few MB per rayon split, which costs as much as a small layer's arithmetic.
    static SCRATCH: std::cell::RefCell<Scratch> = std::cell::RefCell::new(Scratch::default());
}

/// One rayon worker's buffers for a block of up to `nt_max` tiles (contents are stale between
/// blocks: every pass writes what the next one reads, and rows the micro-kernel reads past a
/// block's last tile only feed outputs it discards).
#[derive(Default)]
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
    /// A row of zeros standing in for input rows past the padding (never written).
    zeros: Vec<f32>,
}

impl Scratch {
    /// Grow the buffers (never shrink them) to what a block of `nt_max` tiles needs.
    fn fit(&mut self, nt_max: usize, cs_in: usize, co_pad: usize) {
        let line = (MY * nt_max + 2) * cs_in;
        let oline = MY * nt_max * co_pad;
        let grow = |v: &mut Vec<f32>, len: usize| {
            if v.len() < len {
                v.resize(len, 0.0);
            }
        };
        grow(&mut self.z, TZ * TY * line);
        grow(&mut self.y, TZ * TY * line);
        grow(&mut self.v, (POINTS * nt_max + MAX_MR) * cs_in);
        grow(&mut self.m, POINTS * nt_max * co_pad);
        grow(&mut self.r1, TZ * TY * oline);
        grow(&mut self.r2, TZ * MY * oline);
        grow(&mut self.zeros, line);
    }
}

/// `N` disjoint `len`-float windows of `buf` at `base + j·step`, `j = 0 … N−1` (`step ≥ len`).
fn split_mut<const N: usize>(buf: &mut [f32], step: usize, base: usize, len: usize) -> [&mut [f32]; N] {
    debug_assert!(step >= len);
    let mut rest = &mut buf[base..];
    std::array::from_fn(|j| {
        let taken = std::mem::take(&mut rest);
        let (head, tail) = taken.split_at_mut(if j + 1 < N { step } else { len });
        rest = tail;
        &mut head[..len]
    })
}

/// The read-only [`split_mut`].
fn split_ref<const N: usize>(buf: &[f32], step: usize, base: usize, len: usize) -> [&[f32]; N] {
    std::array::from_fn(|j| &buf[base + j * step..base + j * step + len])
}

/// F(2, 3)'s `Bᵀ` elementwise over four input lines into four output lines; outputs past the
/// inputs' `n` floats (inputs past the padding) are zeros.
#[inline(always)]
fn bt2(d: [&[f32]; TZ], out: &mut [&mut [f32]; TZ], n: usize) {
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

/// F(4, 3)'s `Bᵀ` elementwise over six lines of `n` floats into six.
#[inline(always)]
fn bt4(d: [&[f32]; TY], out: &mut [&mut [f32]; TY], n: usize) {
    let [d0, d1, d2, d3, d4, d5] = d.map(|l| &l[..n]);
    let [o0, o1, o2, o3, o4, o5] = out;
    let (o0, o1, o2, o3, o4, o5) =
        (&mut o0[..n], &mut o1[..n], &mut o2[..n], &mut o3[..n], &mut o4[..n], &mut o5[..n]);
    for i in 0..n {
        let (x0, x1, x2, x3, x4, x5) = (d0[i], d1[i], d2[i], d3[i], d4[i], d5[i]);
        o0[i] = 4.0 * x0 - 5.0 * x2 + x4;
        o1[i] = -4.0 * (x1 + x2) + x3 + x4;
        o2[i] = 4.0 * (x1 - x2) - x3 + x4;
        o3[i] = 2.0 * (x3 - x1) - x2 + x4;
        o4[i] = 2.0 * (x1 - x3) - x2 + x4;
        o5[i] = 4.0 * x1 - 5.0 * x3 + x5;
    }
}

/// F(2, 3)'s `Aᵀ` elementwise over four lines into two, the first `n` floats.
#[inline(always)]
fn at2(m: [&[f32]; TZ], out: [&mut [f32]; MZ], n: usize) {
    let [m0, m1, m2, m3] = m.map(|l| &l[..n]);
    let [a, b] = out;
    let (a, b) = (&mut a[..n], &mut b[..n]);
    for i in 0..n {
        let (x0, x1, x2, x3) = (m0[i], m1[i], m2[i], m3[i]);
        a[i] = x0 + x1 + x2;
        b[i] = x1 - x2 - x3;
    }
}

/// F(4, 3)'s `Aᵀ` elementwise over six lines into four, the first `n` floats.
#[inline(always)]
fn at4(m: [&[f32]; TY], out: [&mut [f32]; MY], n: usize) {
    let [m0, m1, m2, m3, m4, m5] = m.map(|l| &l[..n]);
    let [a, b, c, e] = out;
    let (a, b, c, e) = (&mut a[..n], &mut b[..n], &mut c[..n], &mut e[..n]);
    for i in 0..n {
        let (x0, x1, x2, x3, x4, x5) = (m0[i], m1[i], m2[i], m3[i], m4[i], m5[i]);
        let (p12, d12, p34, d34) = (x1 + x2, x1 - x2, x3 + x4, x3 - x4);
        a[i] = x0 + p12 + p34;
        b[i] = d12 + 2.0 * d34;
        c[i] = p12 + 4.0 * p34;
        e[i] = d12 + 8.0 * d34 + x5;
    }
}

/// Transform points of a tile for kernel depth `kd` (3: F(2, 3) × F(4, 3) × F(4, 3); 1: the plane's
/// F(4, 3) × F(4, 3)).
fn points(kd: usize) -> usize {
    if kd == 3 {
        POINTS
    } else {
        TY * TY
    }
}

/// `U = G g Gᵀ` along the axes of one channel pair's taps `g[kd][kh][kw]` (F(2, 3) along d for
/// `kd = 3`, F(4, 3) along h and w): `[ξd][ξh][ξw]`, the first [`points`]`(kd)` values. For
/// `kd = 1` the taps are `g`'s middle plane and depth has the single point ξd = 0.
fn transform_taps(g: &[f64; 27], kd: usize) -> [f64; POINTS] {
    let mut out = [0.0; POINTS];
    // Depth: F(2, 3)'s G, or the identity on the middle plane.
    const ONE: [[f64; 3]; 1] = [[0.0, 1.0, 0.0]];
    let gz: &[[f64; 3]] = if kd == 3 { &G2 } else { &ONE };
    for (a, ga) in gz.iter().enumerate() {
        for (b, gb) in G4.iter().enumerate() {
            for (c, gc) in G4.iter().enumerate() {
                let mut s = 0.0;
                for kd in 0..3 {
                    for kh in 0..3 {
                        for kw in 0..3 {
                            s += ga[kd] * gb[kh] * gc[kw] * g[(kd * 3 + kh) * 3 + kw];
                        }
                    }
                }
                out[(a * TY + b) * TY + c] = s;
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
    use crate::testutil::{conv3_spec, max_abs_diff, rand_vec};

    fn case(isa: Isa, (ci, co): (usize, usize), (d, h, w): (usize, usize, usize), seed: u64) {
        let x = rand_vec(ci * d * h * w, seed);
        let wt = rand_vec(co * ci * 27, seed + 1);
        let b = rand_vec(co, seed + 2);
        let res = rand_vec(co * d * h * w, seed + 3);
        let spec = conv3_spec(&wt, &b, (ci, co), 1);
        let layer = Winograd3d::new(isa, spec).expect("a 3×3×3 stride-1 layer");
        let direct = Conv::new_direct(isa, spec);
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
            // F(4, 3)'s points ±2 scale terms by up to 8 per axis before they cancel: the error
            // grows with the output's scale (√(27·ci)·⅓ for these inputs) as a sum's rounding does,
            // a few times the direct kernel's (measured: at most 6.3e-6 of the scale).
            let scale = (27.0 * ci as f32).sqrt();
            assert!(
                err < 1e-5 * scale,
                "{isa:?} winograd {ci}->{co} {d}x{h}x{w} pre={pre} res={with_res}: {err}"
            );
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
    fn the_2d_form_matches_the_reference() {
        for isa in Isa::available() {
            for &(ci, co, h, w) in &[(16, 16, 5, 9), (32, 32, 13, 21), (20, 40, 4, 30), (32, 8, 1, 1)] {
                let x = rand_vec(ci * h * w, 21);
                let wt = rand_vec(co * ci * 9, 22);
                let b = rand_vec(co, 23);
                let spec = ConvSpec {
                    name: "t",
                    weight: &wt,
                    bias: &b,
                    co,
                    ci,
                    kernel: [1, 3, 3],
                    stride_d: 1,
                    stride_hw: 1,
                    pad_d: 0,
                    pad_hw: 1,
                };
                let layer = Winograd3d::new(isa, spec).expect("a 3×3 stride-1 2D layer");
                let input = Volume::from_planar(&x, (1, h, w, ci), round_up(ci, 16), 0, 1);
                let mut out =
                    Volume::from_planar(&vec![0.0; co * h * w], (1, h, w, co), layer.out_cs(), 0, 1);
                layer.forward(&input, &mut out, Epilogue::ELU).unwrap();
                let window = reference::Window { k: 3, stride: 1, pad: 1 };
                let mut want = reference::conv2d(&x, (ci, h, w), &wt, co, &b, window);
                reference::epilogue(&mut want, true, None);
                let err = max_abs_diff(&out.to_planar(), &want);
                let scale = (9.0 * ci as f32).sqrt();
                assert!(err < 1e-5 * scale, "{isa:?} 2D winograd {ci}->{co} {h}x{w}: {err}");
                assert!(out.border_is_zero(), "border written");
            }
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
        let spec = conv3_spec(&wt, &b, (ci, co), 1);
        let direct = Conv::new_direct(isa, spec);
        let layer = Winograd3d::new(isa, spec).unwrap();
        let input = Volume::from_planar(&x, (d, h, w, ci), ci, 1, 1);
        let (mut a, mut b2) = (direct.alloc_out(&input, 1, 1), direct.alloc_out(&input, 1, 1));
        direct.forward(&input, &mut a, Epilogue::ELU).unwrap();
        layer.forward(&input, &mut b2, Epilogue::ELU).unwrap();
        let err = max_abs_diff(&a.to_planar(), &b2.to_planar());
        // The bound of `case` (the scale of a sum of 27 · 128 products): about 4.8e-6 of it here.
        let scale = (27.0 * ci as f32).sqrt();
        assert!(err < 1e-5 * scale, "winograd against direct: {err}");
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
    fn the_1d_transforms_reproduce_a_correlation() {
        // Aᵀ[(G g) ⊙ (Bᵀ d)] = (Σ_k d(i+k) g_k)_i, for F(2, 3) and F(4, 3).
        let g = [0.3, -1.2, 0.7];
        let d: Vec<[f32; 1]> = [1.5f32, -0.5, 2.0, 0.25, -1.75, 0.6].iter().map(|&x| [x]).collect();
        let want = |i: usize| (0..3).map(|k| d[i + k][0] as f64 * g[k]).sum::<f64>();
        let gg = |rows: &[[f64; 3]]| -> Vec<f32> {
            rows.iter().map(|r| (r[0] * g[0] + r[1] * g[1] + r[2] * g[2]) as f32).collect()
        };
        // F(2, 3)
        let mut v = [[0.0f32]; TZ];
        let [a, b, c, e] = &mut v;
        bt2(std::array::from_fn(|k| &d[k][..]), &mut [a, b, c, e], 1);
        let m: Vec<[f32; 1]> = v.iter().zip(gg(&G2)).map(|(x, y)| [x[0] * y]).collect();
        let mut y = [[0.0f32]; MZ];
        let [y0, y1] = &mut y;
        at2(std::array::from_fn(|k| &m[k][..]), [y0, y1], 1);
        for (i, yi) in y.iter().enumerate() {
            assert!((yi[0] as f64 - want(i)).abs() < 1e-6, "F(2, 3) output {i}: {y:?}");
        }
        // F(4, 3)
        let mut v = [[0.0f32]; TY];
        let [a, b, c, e, f, h] = &mut v;
        bt4(std::array::from_fn(|k| &d[k][..]), &mut [a, b, c, e, f, h], 1);
        let m: Vec<[f32; 1]> = v.iter().zip(gg(&G4)).map(|(x, y)| [x[0] * y]).collect();
        let mut y = [[0.0f32]; MY];
        let [y0, y1, y2, y3] = &mut y;
        at4(std::array::from_fn(|k| &m[k][..]), [y0, y1, y2, y3], 1);
        for (i, yi) in y.iter().enumerate() {
            assert!((yi[0] as f64 - want(i)).abs() < 1e-5, "F(4, 3) output {i}: {y:?}");
        }
    }
}
