//! The 3×3×3, stride-1, padding-1 convolution by Winograd's minimal filtering (Lavin & Gray,
//! *Fast Algorithms for Convolutional Neural Networks*, CVPR 2016), F(2, 3) along depth and
//! F(4, 3) along height and width: each 2×4×4 block of outputs comes from its 4×6×6 block of
//! inputs with 144 multiplications per channel pair where the direct kernel spends 32 · 27 = 864,
//! a 6× saving (F(2, 3) on all three axes would save 3.4×). Layers from 32 channels on volumes
//! whose planes come in fours take F(4, 3) along depth too: 216 multiplications per 4×4×4 outputs,
//! 3.4 per output instead of 4.5, for about five times the rounding error (see `Depth`). A 2D
//! 3×3 convolution (kernel `[1, 3, 3]`) is the same with no transform along depth: 36
//! multiplications per 4×4 outputs instead of 144.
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
//! - transforms the tiles' inputs (`Bᵀ` along the three axes) into `V[ξ][tile][ci]` for the 144
//!   transform points ξ, one tile and one vector of channels at a time: the tile's 144 vectors go
//!   from the input through registers and an L1 buffer to `V`, and the input rows of the tiles
//!   ahead are prefetched,
//! - runs 144 small GEMMs `M[ξ] = V[ξ] · U[ξ]` on the same register-blocked micro-kernel as the
//!   direct convolutions ([`crate::simd`]),
//! - transforms `M` back (`Aᵀ` along the three axes) the same way, adds the bias, runs the
//!   epilogue (ELU / residual) in registers and writes the interior outputs.
//!
//! The transforms are written on the `Simd` vector types and compiled inside `#[target_feature]`
//! functions (`simd_block!`): left to a closure, the compiler builds them for the baseline SSE2.
//!
//! A block is a run of tiles along w of one tile row `(2·td, 4·th)`, sized so that its `V` and `M`
//! stay in L2 while each `U[ξ]` is reused over the whole run. F(4, 3)'s points ±2 scale some terms
//! by up to 8 per axis: the result differs from the direct convolution by a few times its own
//! rounding (about 1e-5 of the output's scale; checked against the naive f64 reference below).

use std::sync::OnceLock;

use rayon::prelude::*;

use crate::conv::{check_residual, ConvSpec, Epilogue, SyncPtr};
use crate::simd::{self, Isa, Level, Portable, RowJob, Scalar, Simd, MAX_MR};
use crate::volume::{round_up, Geom, Volume};
use crate::KernelError;

/// Transform points along depth of F(2, 3) (`m + r − 1` for m = 2, r = 3) and its outputs per
/// tile; F(4, 3) along depth has [`TY`] and [`MY`].
const TZ: usize = 4;
const MZ: usize = 2;
/// Transform points along height and width (F(4, 3)) and outputs per tile along each.
const TY: usize = 6;
const MY: usize = 4;
/// Most transform points of a tile (F(4, 3) on all three axes).
const POINTS: usize = TY * TY * TY;
/// Bytes of one block's `V` and `M` that [`Winograd3d::forward`] aims for: at 32 channels and more
/// that is a block of one micro-kernel tile's rows, whose `V` and `M` stay in L2 while the `U[ξ]`
/// stream past. On an AMD EPYC with 1 MB of L2 per core, small 513×161×48's level-0 32 → 32
/// convolution took 31 ms with 256 KB (64 KB to 256 KB alike) against 36–41 ms with 2 MB (AVX2:
/// 41 against 57 ms), whose blocks spill `V` and `M` to L3.
const BLOCK_BYTES: usize = 256 << 10;

/// Tiles ahead whose inputs the input transform prefetches.
const PREFETCH_TILES: usize = 2;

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

/// The transform along depth: F(4, 3) where a volume's planes come in fours (and the layer is
/// wide), F(2, 3) otherwise (both sum each output plane from tiles aligned to the volume's plane
/// 0, so a slab of whole tiles sums as the whole volume does), none for a 2D layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Depth {
    Plane,
    F2,
    F4,
}

impl Depth {
    /// The transform for a 3D layer of `ci` input channels on `planes` planes: F(4, 3) from 32
    /// channels (at 16 its larger transforms cost what its smaller GEMMs save: 16 → 16 on
    /// 24×84×260 took 22–24 ms against 19–22 by F(2, 3)).
    fn for_layer(ci: usize, planes: usize) -> Depth {
        if ci >= 32 && planes.is_multiple_of(MY) {
            Depth::F4
        } else {
            Depth::F2
        }
    }

    /// Transform points of a tile along depth.
    fn points(self) -> usize {
        match self {
            Depth::Plane => 1,
            Depth::F2 => TZ,
            Depth::F4 => TY,
        }
    }

    /// Output planes of a tile.
    fn outputs(self) -> usize {
        match self {
            Depth::Plane => 1,
            Depth::F2 => MZ,
            Depth::F4 => MY,
        }
    }

    /// `G` along depth (for a 2D layer, the identity on the kernel's middle plane).
    fn g(self) -> &'static [[f64; 3]] {
        const ONE: [[f64; 3]; 1] = [[0.0, 1.0, 0.0]];
        match self {
            Depth::Plane => &ONE,
            Depth::F2 => &G2,
            Depth::F4 => &G4,
        }
    }
}

/// A 3×3×3 convolution (stride 1, zero padding 1) by F(2, 3) or F(4, 3) along depth and F(4, 3)
/// along height and width, or a 2D 3×3 one by F(4, 3) × F(4, 3), with the contract of [`crate::conv::Conv::forward`] (same weights, same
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
    /// The layer's weights `[co][ci][taps]`, from which the transformed ones are made.
    weight: Vec<f32>,
    /// Transformed weights, for each point ξ a packed `[block][ci][nr]` matrix `U[ξ]`: by F(2, 3)
    /// along depth (or none, for a 2D layer) and by F(4, 3), each made on its first use (a network
    /// of one disparity range uses one of them per layer).
    u_f2: OnceLock<Vec<f32>>,
    u_f4: OnceLock<Vec<f32>>,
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
            weight: weight.to_vec(),
            u_f2: OnceLock::new(),
            u_f4: OnceLock::new(),
            bias: bias_pad,
            zero_bias: vec![0.0; co_pad],
        })
    }

    /// Most bytes of one rayon worker's transient buffers in [`Winograd3d::forward`]: each block
    /// keeps its `V` and `M` within `BLOCK_BYTES`; the rest is the micro-kernel's read-ahead rows,
    /// a tile's buffer and alignment.
    pub const SCRATCH_BYTES_PER_THREAD: usize = BLOCK_BYTES + (1 << 20);

    /// The weights transformed for `depth` (made on the first call), for each point ξ a packed
    /// `[block][ci][nr]` matrix `U[ξ]`.
    fn transformed(&self, depth: Depth) -> &[f32] {
        let cell = if depth == Depth::F4 { &self.u_f4 } else { &self.u_f2 };
        cell.get_or_init(|| {
            let (ci, co, nr, kd) = (self.ci, self.co, self.nr, self.kd);
            let taps = kd * 9;
            let per_point = self.co_pad * ci;
            let points = depth.points() * TY * TY;
            let mut u = vec![0.0f32; points * per_point];
            let mut g = [0.0f64; 27];
            // A 2D kernel is the middle plane of a 3D one (the other two zero).
            let first = if kd == 3 { 0 } else { 9 };
            for o in 0..co {
                for i in 0..ci {
                    for (t, x) in g[first..first + taps].iter_mut().enumerate() {
                        *x = self.weight[(o * ci + i) * taps + t] as f64;
                    }
                    for (xi, &value) in transform_taps(&g, depth).iter().take(points).enumerate() {
                        let (b, j) = (o / nr, o % nr);
                        u[xi * per_point + (b * ci + i) * nr + j] = value as f32;
                    }
                }
            }
            u
        })
    }

    /// The transform along depth for an input of `planes` planes.
    fn depth(&self, planes: usize) -> Depth {
        if self.kd == 3 {
            Depth::for_layer(self.ci, planes)
        } else {
            Depth::Plane
        }
    }

    /// Channel stride the output volume must have.
    pub fn out_cs(&self) -> usize {
        self.co_pad
    }

    /// Bytes of the weights once the layer has run: the layer's own and the larger of its
    /// transformed sets (a network uses one per layer; both are made only on use).
    pub fn weight_bytes(&self) -> usize {
        // The widest transform the layer may use: that of a volume whose planes come in fours.
        let transformed = self.depth(MY).points() * TY * TY * self.co_pad * self.ci;
        (self.weight.len() + transformed + 2 * self.bias.len()) * 4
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
        // Transform points and outputs of a tile along depth, and the weights for them.
        let depth = self.depth(input.d);
        let (tz_n, mz) = (depth.points(), depth.outputs());
        let points = tz_n * TY * TY;
        let u = self.transformed(depth);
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
        let out_len = out.data.len();
        // `od` output planes of the tile grid, written from plane `first` of `out` on.
        let (od, oh, ow) = (input.d, out.h, out.w);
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
                let (v, m, tile) = s.fit(nt_max * points, cs_in, self.co_pad);
                let (row, chunk) = (task / chunks, task % chunks);
                let (tz, ty) = (row / th, row % th);
                let t0 = chunk * nt_max;
                let nt = nt_max.min(tw - t0);
                // The block's inputs: z ∈ mz·tz−1 … mz·tz+mz (none around a 2D layer's plane),
                // y ∈ 4ty−1 … 4ty+4, x ∈ 4t0−1 … 4(t0+nt); positions past the padding (sizes not
                // a multiple of the tile) are zeros.
                let src = TileInput {
                    data,
                    geom: in_geom,
                    lim,
                    corner: (
                        (mz * tz) as isize - (self.kd / 2) as isize,
                        (MY * ty) as isize - 1,
                        (MY * t0) as isize - 1,
                    ),
                    tz_n,
                };
                let (v_step, m_step) = (nt * cs_in, nt * self.co_pad);
                // Bᵀ along the three axes, one tile and one vector of channels at a time in a
                // buffer that stays in L1, into V[ξ][tile][ci].
                input_block(isa, &src, nt, self.ci, v, v_step, tile);
                let per_point = u.len() / points;
                let taps = [0isize];
                for xi in 0..points {
                    let job = RowJob {
                        a: v[xi * v_step..].as_ptr(),
                        a_rs: cs_in,
                        taps: &taps,
                        k: self.ci,
                        w: u[xi * per_point..].as_ptr(),
                        bias: self.zero_bias.as_ptr(),
                        blocks: self.co_pad / self.nr,
                        c: m[xi * m_step..].as_mut_ptr(),
                        c_rs: self.co_pad,
                        n: nt,
                        kw3: false,
                    };
                    // SAFETY: rows of `a` up to `round_up(nt, mr)` lie in `v` (it holds
                    // `points · nt_max` rows of `cs_in ≥ ci` floats plus `MAX_MR` rows of slack),
                    // the packed `U[ξ]` holds `blocks · ci · nr` floats, the bias `co_pad`; the
                    // kernel writes rows `< nt` of `co_pad` floats of `M[ξ]`, inside `m`.
                    unsafe { simd::run_row(isa, self.nr, &job) };
                }
                let dst = TileOutput {
                    out: out_ptr,
                    out_len,
                    geom: out_geom,
                    grid: (od, oh, ow),
                    first,
                    corner: (mz * tz, MY * ty, MY * t0),
                    tz_n,
                    mz,
                    bias: &self.bias,
                    pre_elu: ep.pre_elu,
                    residual: ep.residual.map(|r| &r.data[..]),
                };
                // Aᵀ along the three axes plus the bias and the epilogue, tile by tile, into the
                // output.
                output_block(isa, &dst, nt, m, m_step, tile);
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
/// blocks: the input transform writes what the GEMMs read, the GEMMs what the output transform
/// reads, and rows the micro-kernel reads past a block's last tile only feed outputs it discards).
#[derive(Default)]
struct Scratch {
    /// `V[ξ][tile][cs_in]`, plus the micro-kernel's read-ahead rows.
    v: Vec<f32>,
    /// `M[ξ][tile][co_pad]`.
    m: Vec<f32>,
    /// One tile's transform of one channel group (`POINTS` × 16 floats), in L1: on the stack it
    /// would be zeroed per tile.
    tile: Vec<f32>,
}

impl Scratch {
    /// `v`, `m` and `tile` grown (never shrunk) to what a block of `rows` tile points (tiles ×
    /// points) needs, each starting on a cache line: vector loads and stores there then never
    /// straddle two lines.
    fn fit(&mut self, rows: usize, cs_in: usize, co_pad: usize) -> (&mut [f32], &mut [f32], &mut [f32]) {
        fn aligned(buf: &mut Vec<f32>, len: usize) -> &mut [f32] {
            const LINE_FLOATS: usize = 16;
            if buf.len() < len + LINE_FLOATS {
                buf.resize(len + LINE_FLOATS, 0.0);
            }
            let skip = buf.as_ptr().align_offset(64).min(LINE_FLOATS);
            &mut buf[skip..skip + len]
        }
        (
            aligned(&mut self.v, (rows + MAX_MR) * cs_in),
            aligned(&mut self.m, rows * co_pad),
            aligned(&mut self.tile, POINTS * 16),
        )
    }
}

/// `fn $name(isa, $recv, args…)` running `$recv.$method::<S, H>(args…)` compiled with the target
/// features of `isa`, `S` its vector and `H` the half-width one for a last group of 8 channels.
/// Named `#[target_feature]` functions, not a closure given to a dispatcher: a closure's body is
/// compiled on its own with the build's baseline (SSE2) wherever LLVM declines to inline it, as it
/// does for one this large.
macro_rules! simd_block {
    ($(#[$meta:meta])* fn $name:ident($recv:ident: $rty:ty $(, $arg:ident: $ty:ty)*) => $method:ident) => {
        $(#[$meta])*
        fn $name(isa: Isa, $recv: $rty $(, $arg: $ty)*) {
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f,avx2,fma")]
            fn avx512($recv: $rty $(, $arg: $ty)*) {
                // SAFETY: AVX-512F, AVX2 and FMA are enabled in this function.
                unsafe { $recv.$method::<simd::x86::Avx512, simd::x86::Avx2>($($arg),*) }
            }
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2,fma")]
            fn avx2($recv: $rty $(, $arg: $ty)*) {
                // SAFETY: AVX2 and FMA are enabled in this function.
                unsafe { $recv.$method::<simd::x86::Avx2, simd::x86::Avx2>($($arg),*) }
            }
            match isa.level() {
                // SAFETY: `isa` is a detected token: this CPU has AVX-512F, AVX2 and FMA.
                #[cfg(target_arch = "x86_64")]
                Level::Avx512 => unsafe { avx512($recv $(, $arg)*) },
                // SAFETY: `isa` is a detected token: this CPU has AVX2 and FMA.
                #[cfg(target_arch = "x86_64")]
                Level::Avx2 => unsafe { avx2($recv $(, $arg)*) },
                // SAFETY: the portable vector and the scalar lane need no instruction set.
                _ => unsafe { $recv.$method::<Portable, Portable>($($arg),*) },
            }
        }
    };
}

simd_block! {
    /// [`TileInput::block`] for `isa`.
    fn input_block(src: &TileInput<'_>, nt: usize, ci: usize, v: &mut [f32], v_step: usize, tile: &mut [f32]) => block
}

simd_block! {
    /// [`TileOutput::block`] for `isa`.
    fn output_block(dst: &TileOutput<'_>, nt: usize, m: &[f32], m_step: usize, tile: &mut [f32]) => block
}

/// Calls `$recv.$method::<S>(args…)` (`S` one of `$s`, `$h`, [`Scalar`]) over the channel groups
/// `c0 … n` of a tile (`$c0` names the group's first channel in `args`): groups of `$s::LANES`
/// while they stay inside the channel stride `cs` (the channels past `n` up to `cs` are padding
/// a transform may read and write), then of `$h::LANES`, then single channels.
macro_rules! lane_groups {
    ($n:expr, $cs:expr, $s:ident, $h:ident, $c0:ident => $recv:ident.$method:ident($($arg:expr),*)) => {{
        let (n, cs) = ($n, $cs);
        let mut $c0 = 0;
        while $c0 < n {
            if $c0 + $s::LANES <= cs {
                $recv.$method::<$s>($($arg),*);
                $c0 += $s::LANES;
            } else if $c0 + $h::LANES <= cs {
                $recv.$method::<$h>($($arg),*);
                $c0 += $h::LANES;
            } else {
                $recv.$method::<Scalar>($($arg),*);
                $c0 += 1;
            }
        }
    }};
}

/// Where one block's tiles read their inputs.
struct TileInput<'a> {
    data: &'a [f32],
    geom: Geom,
    /// One past the last position of data or padding along d, h and w.
    lim: (isize, isize, isize),
    /// The input position `(z, y, x)` of the block's first tile's first point.
    corner: (isize, isize, isize),
    /// Transform points along depth: [`TY`] (F(4, 3)), [`TZ`] (F(2, 3)), or 1 for a 2D layer.
    tz_n: usize,
}

impl TileInput<'_> {
    /// [`TileInput::transform`] of the block's `nt` tiles, channels `0 … ci`.
    ///
    /// # Safety
    /// The caller runs with the instructions of `S` and `H` enabled.
    #[inline(always)]
    unsafe fn block<S: Simd, H: Simd>(
        &self,
        nt: usize,
        ci: usize,
        v: &mut [f32],
        v_step: usize,
        tile: &mut [f32],
    ) {
        for t in 0..nt {
            // Offsets of the tile's input rows (z, y) at its first column, None past the padding.
            let x0 = self.corner.2 + (MY * t) as isize;
            let nx = (self.lim.2 - x0).clamp(0, TY as isize) as usize;
            let rows: [Option<usize>; TY * TY] = std::array::from_fn(|zy| {
                let (iz, iy) = (self.corner.0 + (zy / TY) as isize, self.corner.1 + (zy % TY) as isize);
                (zy / TY < self.tz_n && iz < self.lim.0 && iy < self.lim.1)
                    .then(|| self.geom.offset(iz, iy, x0))
            });
            // The rows' columns that tile t + PREFETCH_TILES adds (its last four) are asked for
            // now: 24 or 36 rows read in turn defeat the hardware prefetcher, and the loads would
            // otherwise wait on memory.
            let cs = self.geom.cs;
            let ahead = (MY * PREFETCH_TILES + 2) * cs;
            for off in rows.iter().flatten() {
                let start = (off + ahead).min(self.data.len());
                let end = (start + MY * cs).min(self.data.len());
                for o in (start..end).step_by(16) {
                    simd::prefetch(self.data[o..].as_ptr());
                }
            }
            // SAFETY: the caller's contract, passed on.
            unsafe { lane_groups!(ci, cs, S, H, c0 => self.transform((&rows, nx), c0, v, v_step, t, tile)) };
        }
    }

    /// `Bᵀ` along z, y and x of one tile's inputs, channels `c0 … c0 + S::LANES`, into
    /// `v[ξ · v_step + t · cs + c0 …]`: `rows` are the offsets of its input rows (z, y) at its
    /// first column (None: zeros), `nx` its columns inside the padding.
    ///
    /// # Safety
    /// The caller runs with the instructions of `S` enabled.
    #[inline(always)]
    unsafe fn transform<S: Simd>(
        &self,
        (rows, nx): (&[Option<usize>; TY * TY], usize),
        c0: usize,
        v: &mut [f32],
        v_step: usize,
        t: usize,
        tile: &mut [f32],
    ) {
        let cs = self.geom.cs;
        let l = S::LANES;
        // SAFETY: only `S`'s instructions (enabled by the caller) on slices checked for `l` floats.
        unsafe {
            let zero = S::zero();
            // After Bᵀ along z and y: [ξz][ξy][x], `l` floats each.
            let b = &mut tile[..POINTS * l];
            for x in 0..TY {
                // One column: [z][y], zeros past the padding. Every element is assigned in the
                // loop, so the compiler drops the array's zeroing (else a memset per column).
                let mut col = [zero; TY * TY];
                for (zy, r) in rows.iter().enumerate() {
                    col[zy] = match r {
                        Some(off) if x < nx => {
                            let o = off + x * cs + c0;
                            S::load(self.data[o..o + l].as_ptr())
                        }
                        _ => zero,
                    };
                }
                for y in 0..TY {
                    if self.tz_n == TZ {
                        let z = bt2::<S>(std::array::from_fn(|k| col[k * TY + y]));
                        for (k, zk) in z.into_iter().enumerate() {
                            col[k * TY + y] = zk;
                        }
                    } else if self.tz_n == TY {
                        let z = bt4::<S>(std::array::from_fn(|k| col[k * TY + y]));
                        for (k, zk) in z.into_iter().enumerate() {
                            col[k * TY + y] = zk;
                        }
                    }
                }
                for z in 0..self.tz_n {
                    let y = bt4::<S>(std::array::from_fn(|k| col[z * TY + k]));
                    for (k, yk) in y.into_iter().enumerate() {
                        let o = ((z * TY + k) * TY + x) * l;
                        S::store(b[o..o + l].as_mut_ptr(), yk);
                    }
                }
            }
            let o0 = t * cs + c0;
            for zy in 0..self.tz_n * TY {
                let w = bt4::<S>(std::array::from_fn(|k| S::load(b[(zy * TY + k) * l..][..l].as_ptr())));
                for (k, wk) in w.into_iter().enumerate() {
                    let o = (zy * TY + k) * v_step + o0;
                    S::store(v[o..o + l].as_mut_ptr(), wk);
                }
            }
        }
    }
}

/// Where one block's tiles write their outputs.
struct TileOutput<'a> {
    out: SyncPtr,
    /// Floats behind `out`.
    out_len: usize,
    geom: Geom,
    /// Output planes of the tile grid, height and width.
    grid: (usize, usize, usize),
    /// The output plane of the grid's plane 0.
    first: usize,
    /// The grid position `(z, y, x)` of the block's first tile's first output.
    corner: (usize, usize, usize),
    /// Transform points along depth ([`TY`], [`TZ`] or 1) and outputs per tile along depth ([`MY`],
    /// [`MZ`] or 1).
    tz_n: usize,
    mz: usize,
    bias: &'a [f32],
    /// The epilogue ([`Epilogue`]): ELU of `conv + bias`, then ELU after adding the residual (a
    /// volume of the output's layout), applied while the values are in registers.
    pre_elu: bool,
    residual: Option<&'a [f32]>,
}

impl TileOutput<'_> {
    /// [`TileOutput::transform`] of the block's `nt` tiles, every channel of the stride (the
    /// padding channels come out zero: their weights and bias are).
    ///
    /// # Safety
    /// The caller runs with the instructions of `S` and `H` enabled.
    #[inline(always)]
    unsafe fn block<S: Simd, H: Simd>(&self, nt: usize, m: &[f32], m_step: usize, tile: &mut [f32]) {
        let cs = self.geom.cs;
        for t in 0..nt {
            // SAFETY: the caller's contract, passed on.
            unsafe { lane_groups!(cs, cs, S, H, c0 => self.transform(t, c0, m, m_step, tile)) };
        }
    }

    /// `Aᵀ` along x, y and z of tile `t`'s `M[ξ]`, channels `c0 … c0 + S::LANES` of
    /// `m[ξ · m_step + t · cs + c0 …]`, plus the bias, into the output positions inside the grid.
    ///
    /// # Safety
    /// The caller runs with the instructions of `S` enabled.
    #[inline(always)]
    unsafe fn transform<S: Simd>(&self, t: usize, c0: usize, m: &[f32], m_step: usize, tile: &mut [f32]) {
        let cs = self.geom.cs;
        let l = S::LANES;
        let (od, oh, ow) = self.grid;
        let x0 = self.corner.2 + MY * t;
        let nx = MY.min(ow.saturating_sub(x0));
        // SAFETY: only `S`'s instructions (enabled by the caller) on slices checked for `l`
        // floats, and stores into the output checked against its length.
        unsafe {
            let zero = S::zero();
            // After Aᵀ along x: [ξz][ξy][x], `l` floats each.
            let b = &mut tile[..TY * TY * MY * l];
            let o0 = t * cs + c0;
            for zy in 0..self.tz_n * TY {
                let w = at4::<S>(std::array::from_fn(|k| {
                    let o = (zy * TY + k) * m_step + o0;
                    S::load(m[o..o + l].as_ptr())
                }));
                for (k, wk) in w.into_iter().enumerate() {
                    let o = (zy * MY + k) * l;
                    S::store(b[o..o + l].as_mut_ptr(), wk);
                }
            }
            let bias = S::load(self.bias[c0..c0 + l].as_ptr());
            for x in 0..nx {
                // Aᵀ along y: [ξz][y].
                let mut r = [zero; TY * MY];
                for z in 0..TY {
                    // The planes past `tz_n` are never read; assigning them too lets the
                    // compiler drop the array's zeroing.
                    let y = if z < self.tz_n {
                        at4::<S>(std::array::from_fn(|k| {
                            S::load(b[((z * TY + k) * MY + x) * l..][..l].as_ptr())
                        }))
                    } else {
                        [zero; MY]
                    };
                    r[z * MY..z * MY + MY].copy_from_slice(&y);
                }
                for y in 0..MY {
                    // Aᵀ along z: the tile's output planes at (y, x).
                    let zs: [S::V; MY] = if self.tz_n == TY {
                        at4::<S>(std::array::from_fn(|k| r[k * MY + y]))
                    } else if self.tz_n == TZ {
                        let [a, b] = at2::<S>(std::array::from_fn(|k| r[k * MY + y]));
                        [a, b, zero, zero]
                    } else {
                        [r[y], zero, zero, zero]
                    };
                    let gy = self.corner.1 + y;
                    for (zo, value) in zs.into_iter().enumerate().take(self.mz) {
                        let gz = self.corner.0 + zo;
                        if gz >= od || gy >= oh {
                            continue;
                        }
                        let off =
                            self.geom.offset((self.first + gz) as isize, gy as isize, (x0 + x) as isize) + c0;
                        assert!(off + l <= self.out_len, "tile output inside the volume");
                        let mut value = S::add(value, bias);
                        if self.pre_elu {
                            value = simd::elu_v::<S>(value);
                        }
                        if let Some(res) = self.residual {
                            value = simd::elu_v::<S>(S::add(value, S::load(res[off..off + l].as_ptr())));
                        }
                        // `off … off + l` lies in the output (checked above), at an interior
                        // position of this task's tiles only (tasks split the tile grid, and
                        // lane groups split the channels).
                        S::store(self.out.get().add(off), value);
                    }
                }
            }
        }
    }
}

/// F(2, 3)'s `Bᵀ` of four inputs.
///
/// # Safety
/// The caller runs with the instructions of `S` enabled (as for every function below).
#[inline(always)]
unsafe fn bt2<S: Simd>([x0, x1, x2, x3]: [S::V; TZ]) -> [S::V; TZ] {
    // SAFETY: the caller's contract.
    unsafe { [S::sub(x0, x2), S::add(x1, x2), S::sub(x2, x1), S::sub(x1, x3)] }
}

/// F(4, 3)'s `Bᵀ` of six inputs.
#[inline(always)]
unsafe fn bt4<S: Simd>([x0, x1, x2, x3, x4, x5]: [S::V; TY]) -> [S::V; TY] {
    // SAFETY: the caller's contract.
    unsafe {
        let k = S::splat;
        [
            S::add(S::sub(S::mul(x0, k(4.0)), S::mul(x2, k(5.0))), x4),
            S::add(S::add(S::mul(S::add(x1, x2), k(-4.0)), x3), x4),
            S::add(S::sub(S::mul(S::sub(x1, x2), k(4.0)), x3), x4),
            S::add(S::sub(S::mul(S::sub(x3, x1), k(2.0)), x2), x4),
            S::add(S::sub(S::mul(S::sub(x1, x3), k(2.0)), x2), x4),
            S::add(S::sub(S::mul(x1, k(4.0)), S::mul(x3, k(5.0))), x5),
        ]
    }
}

/// F(2, 3)'s `Aᵀ`: four transform points to two outputs.
#[inline(always)]
unsafe fn at2<S: Simd>([x0, x1, x2, x3]: [S::V; TZ]) -> [S::V; MZ] {
    // SAFETY: the caller's contract.
    unsafe { [S::add(S::add(x0, x1), x2), S::sub(S::sub(x1, x2), x3)] }
}

/// F(4, 3)'s `Aᵀ`: six transform points to four outputs.
#[inline(always)]
unsafe fn at4<S: Simd>([x0, x1, x2, x3, x4, x5]: [S::V; TY]) -> [S::V; MY] {
    // SAFETY: the caller's contract.
    unsafe {
        let k = S::splat;
        let (p12, d12, p34, d34) = (S::add(x1, x2), S::sub(x1, x2), S::add(x3, x4), S::sub(x3, x4));
        [
            S::add(S::add(x0, p12), p34),
            S::add(d12, S::mul(d34, k(2.0))),
            S::add(p12, S::mul(p34, k(4.0))),
            S::add(S::add(d12, S::mul(d34, k(8.0))), x5),
        ]
    }
}

/// `U = G g Gᵀ` along the axes of one channel pair's taps `g[kd][kh][kw]` (`depth`'s transform
/// along d, F(4, 3) along h and w): `[ξd][ξh][ξw]`, the first `depth.points() · 36` values. For
/// [`Depth::Plane`] the taps are `g`'s middle plane and depth has the single point ξd = 0.
fn transform_taps(g: &[f64; 27], depth: Depth) -> [f64; POINTS] {
    let mut out = [0.0; POINTS];
    for (a, ga) in depth.g().iter().enumerate() {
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
            // F(4, 3) along depth too (planes in fours) scales terms by up to 8 on a third axis:
            // measured at most 3.4e-5 of the scale.
            let bound = if d % 4 == 0 { 1e-4 } else { 1e-5 };
            assert!(
                err < bound * scale,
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
            // Planes in fours: F(4, 3) along depth.
            case(isa, (32, 32), (8, 6, 11), 7);
            case(isa, (64, 16), (12, 5, 9), 8);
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
        let d = [1.5f32, -0.5, 2.0, 0.25, -1.75, 0.6];
        let want = |i: usize| (0..3).map(|k| d[i + k] as f64 * g[k]).sum::<f64>();
        let gg = |r: &[f64; 3]| (r[0] * g[0] + r[1] * g[1] + r[2] * g[2]) as f32;
        // SAFETY: the scalar lane needs no instruction set.
        let (y2, y4) = unsafe {
            let v = bt2::<Scalar>([d[0], d[1], d[2], d[3]]);
            let v4 = bt4::<Scalar>(d);
            (
                at2::<Scalar>(std::array::from_fn(|k| v[k] * gg(&G2[k]))),
                at4::<Scalar>(std::array::from_fn(|k| v4[k] * gg(&G4[k]))),
            )
        };
        for (i, yi) in y2.iter().enumerate() {
            assert!((*yi as f64 - want(i)).abs() < 1e-6, "F(2, 3) output {i}: {y2:?}");
        }
        for (i, yi) in y4.iter().enumerate() {
            assert!((*yi as f64 - want(i)).abs() < 1e-5, "F(4, 3) output {i}: {y4:?}");
        }
    }
}
