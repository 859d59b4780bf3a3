//! 2D/3D convolutions and stride-2 transposed 3D convolutions on [`Volume`]s, with fused bias, ELU and
//! residual add-then-ELU.
//!
//! Every layer is an implicit GEMM over the micro-kernel of [`crate::simd`]: output rows `(d, y)` are
//! spread over the rayon pool, each row runs all `MR`-position tiles of every `NR`-channel block (the
//! block's packed weights, at most a few hundred KB, stay in L2 while the row sweeps x), then the row's
//! epilogue (ELU / residual) runs while the row is still in cache.
//!
//! The transposed convolution (stride 2, padding 1, output padding 1: exactly 2× per axis) is split by
//! output parity: along an axis, even outputs `2j` take tap 1 of input `j`; odd outputs `2j + 1` take
//! tap 2 of input `j` and tap 0 of input `j + 1`. Each of the 8 parity classes is an ordinary small
//! convolution (1–8 taps) over the padded input, so no zero-stuffed input and no wasted multiplies.

use rayon::prelude::*;

use crate::half_store;
use crate::simd::{self, Isa, RowJob};
use crate::volume::{round_up, Volume, VolumeShape};
use crate::winograd::Winograd3d;
use crate::KernelError;

/// Weights packed for the micro-kernel: `[block][tap][ci][nr]`, output channels padded to `nr`.
#[derive(Clone, Debug)]
pub(crate) struct Packed {
    pub isa: Isa,
    pub nr: usize,
    pub co_pad: usize,
    pub data: Vec<f32>,
    pub bias: Vec<f32>,
}

impl Packed {
    /// `weight(tap, ci, co)` gives the multiplier of input channel `ci` at tap `tap` for output `co`;
    /// blocks of `nr` output channels (a multiple of the vector width; usually `isa.tile_for(co).1`).
    pub fn new(
        isa: Isa,
        nr: usize,
        ntaps: usize,
        k: usize,
        co: usize,
        bias: &[f32],
        weight: impl Fn(usize, usize, usize) -> f32,
    ) -> Self {
        let co_pad = round_up(co, nr);
        let blocks = co_pad / nr;
        let mut data = vec![0.0; blocks * ntaps * k * nr];
        for b in 0..blocks {
            for t in 0..ntaps {
                for ci in 0..k {
                    let base = ((b * ntaps + t) * k + ci) * nr;
                    for j in 0..nr {
                        let o = b * nr + j;
                        if o < co {
                            data[base + j] = weight(t, ci, o);
                        }
                    }
                }
            }
        }
        let mut bias_pad = vec![0.0; co_pad];
        bias_pad[..co].copy_from_slice(bias);
        Packed { isa, nr, co_pad, data, bias: bias_pad }
    }

    fn blocks(&self) -> usize {
        self.co_pad / self.nr
    }

    fn bytes(&self) -> usize {
        (self.data.len() + self.bias.len()) * 4
    }
}

/// Raw pointer that may cross to rayon workers, for tasks that each write a disjoint part of one
/// output (dereferencing it stays `unsafe`, with that disjointness as its justification).
#[derive(Clone, Copy)]
pub struct SyncPtr(pub *mut f32);
// SAFETY: the pointer is only data here; every dereference is an `unsafe` block of its own whose
// SAFETY note says why the tasks' accesses are disjoint.
unsafe impl Send for SyncPtr {}
// SAFETY: as for `Send`: sharing the address is harmless, the accesses are justified where made.
unsafe impl Sync for SyncPtr {}

impl SyncPtr {
    /// The pointer (a method, so closures capture the whole `SyncPtr`, not its `!Sync` field).
    #[inline]
    pub fn get(self) -> *mut f32 {
        self.0
    }
}

/// What happens after bias: `out = ELU(out)` if `pre_elu`; then `out = ELU(out + residual)` if given.
#[derive(Clone, Copy, Debug, Default)]
pub struct Epilogue<'a> {
    /// Apply ELU to `conv + bias`.
    pub pre_elu: bool,
    /// Add this volume (same layout as the output) and apply ELU.
    pub residual: Option<&'a Volume>,
}

impl<'a> Epilogue<'a> {
    /// Bias only.
    pub const NONE: Epilogue<'static> = Epilogue { pre_elu: false, residual: None };
    /// `ELU(conv + bias)`.
    pub const ELU: Epilogue<'static> = Epilogue { pre_elu: true, residual: None };
}

pub(crate) fn check_residual(out: &Volume, ep: &Epilogue, layer: &str) -> Result<(), KernelError> {
    if let Some(r) = ep.residual {
        if r.dims() != out.dims() || r.cs != out.cs || r.pad_d != out.pad_d || r.pad_hw != out.pad_hw {
            return Err(KernelError::Shape {
                what: format!("{layer}: residual"),
                expected: format!("{:?}", out.dims()),
                got: format!("{:?}", r.dims()),
            });
        }
    }
    Ok(())
}

/// Apply the epilogue to the output row at `row_off` (its `len = w · cs` interior floats are contiguous).
pub(crate) fn row_epilogue(isa: Isa, out: SyncPtr, len: usize, ep: &Epilogue, row_off: usize) {
    if !ep.pre_elu && ep.residual.is_none() {
        return;
    }
    // SAFETY: the row `[row_off, row_off + len)` belongs to this task only.
    let o = unsafe { std::slice::from_raw_parts_mut(out.get().add(row_off), len) };
    let r = ep.residual.map(|r| &r.data[row_off..row_off + len]);
    simd::epilogue(isa, o, r, ep.pre_elu);
}

/// Most taps of one [`Conv`] (a 3×3×3 kernel).
pub(crate) const MAX_TAPS: usize = 27;

/// A 2D or 3D convolution (`kd = 1` for 2D), same stride and padding on the spatial axes.
#[derive(Clone, Debug)]
pub struct Conv {
    pub(crate) name: String,
    pub(crate) kd: usize,
    pub(crate) kh: usize,
    pub(crate) kw: usize,
    pub(crate) stride_d: usize,
    pub(crate) stride_hw: usize,
    pub(crate) pad_d: usize,
    pub(crate) pad_hw: usize,
    pub(crate) ci: usize,
    pub(crate) co: usize,
    pub(crate) packed: Packed,
    /// The same layer by Winograd's F(2×2×2, 3×3×3), which [`Conv::forward`] runs where it is
    /// faster than the direct kernel.
    winograd: Option<Box<Winograd3d>>,
}

/// What a [`Conv`] computes: its weights in PyTorch layout and its geometry.
#[derive(Clone, Copy, Debug)]
pub struct ConvSpec<'a> {
    /// Layer name, for error messages.
    pub name: &'a str,
    /// Weight `[co][ci][kd][kh][kw]` (2D: `kd = 1`).
    pub weight: &'a [f32],
    /// Bias `[co]`.
    pub bias: &'a [f32],
    /// Output channels.
    pub co: usize,
    /// Input channels.
    pub ci: usize,
    /// Kernel extent `[kd, kh, kw]`; at most 27 taps.
    pub kernel: [usize; 3],
    /// Stride along depth.
    pub stride_d: usize,
    /// Stride along height and width.
    pub stride_hw: usize,
    /// Zero padding along depth.
    pub pad_d: usize,
    /// Zero padding along height and width.
    pub pad_hw: usize,
}

impl Conv {
    /// The layer of `spec`, its weights packed for `isa`, run by the fastest kernel for its shape:
    /// 3×3×3 stride-1 layers of at least [`Conv::WINOGRAD_MIN_CHANNELS`] input and output
    /// channels by [`Winograd3d`] (equal within 1e-5 of the output's scale), 2D 3×3 ones too where
    /// [`Conv::winograd_2d_pays`], the rest by the direct kernel.
    ///
    /// Panics if the weight or bias length disagrees with the shape, or the kernel has more than
    /// 27 taps (the callers build specs from shapes they have checked).
    pub fn new(isa: Isa, spec: ConvSpec) -> Self {
        let mut conv = Self::new_direct(isa, spec);
        let wide = spec.ci >= Self::WINOGRAD_MIN_CHANNELS && spec.co >= Self::WINOGRAD_MIN_CHANNELS;
        if wide && (spec.kernel[0] == 3 || Self::winograd_2d_pays(isa)) {
            // Both kernels must write the one output layout the callers allocate.
            conv.winograd = Winograd3d::new(isa, spec).filter(|w| w.out_cs() == conv.out_cs()).map(Box::new);
        }
        conv
    }

    /// Below this many input or output channels the direct kernel is faster than Winograd's
    /// (`cargo bench -p stereodnn-kernels -- conv3d`, AVX2: Winograd takes 0.85× the direct time
    /// at 16 → 16, 0.45× at 32 → 32, 0.3× at 64 → 64): its transforms cost per channel, its
    /// savings per channel pair.
    pub const WINOGRAD_MIN_CHANNELS: usize = 16;

    /// Whether a 2D 3×3 layer is faster by Winograd (F(4, 3) × F(4, 3)) than by the direct kernel
    /// on `isa`: not where the direct kernel has the input-reusing tile (`simd::tile_kw3`, AVX-512),
    /// which does the feature towers' 32 → 32 convolutions on 84×260 in 1.2 ms against 1.35–1.7 ms
    /// by Winograd; on AVX2 Winograd's 1.9 ms beat the direct 2.3 ms (an AMD EPYC, the tiny
    /// tower's layers in `stereodnn bench`). A 3D layer does 3× the taps per transform and
    /// Winograd wins on both.
    pub fn winograd_2d_pays(isa: Isa) -> bool {
        !isa.prefers_kw3_blocks()
    }

    /// The layer of `spec` by the direct kernel only (for comparisons; [`Conv::new`] picks).
    ///
    /// Panics as [`Conv::new`].
    pub fn new_direct(isa: Isa, spec: ConvSpec) -> Self {
        let ConvSpec { name, weight, bias, co, ci, kernel: [kd, kh, kw], stride_d, stride_hw, pad_d, pad_hw } =
            spec;
        assert_eq!(weight.len(), co * ci * kd * kh * kw, "{name}: weight length");
        assert_eq!(bias.len(), co, "{name}: bias length");
        let ntaps = kd * kh * kw;
        assert!(ntaps <= MAX_TAPS, "{name}: {ntaps} taps, at most {MAX_TAPS}");
        // Stride-1 3-wide kernels on AVX-512 use one-register blocks at any width: the
        // input-reusing tile (`simd::tile_kw3`) beats the two-register tile (~190 vs ~120 GFLOP/s).
        let nr = if isa.prefers_kw3_blocks() && kw == 3 && stride_hw == 1 {
            isa.lanes()
        } else {
            isa.tile_for(co).1
        };
        let packed = Packed::new(isa, nr, ntaps, ci, co, bias, |t, i, o| weight[(o * ci + i) * ntaps + t]);
        Conv {
            name: name.to_string(),
            kd,
            kh,
            kw,
            stride_d,
            stride_hw,
            pad_d,
            pad_hw,
            ci,
            co,
            packed,
            winograd: None,
        }
    }

    /// Which kernel [`Conv::forward`] runs: `"winograd"` or `"direct"`.
    pub fn algorithm(&self) -> &'static str {
        if self.winograd.is_some() {
            "winograd"
        } else {
            "direct"
        }
    }

    /// Output grid `(d, h, w)` for an input grid.
    pub fn out_dims(&self, d: usize, h: usize, w: usize) -> (usize, usize, usize) {
        let o = |n: usize, k: usize, s: usize, p: usize| (n + 2 * p - k) / s + 1;
        (
            o(d, self.kd, self.stride_d, self.pad_d),
            o(h, self.kh, self.stride_hw, self.pad_hw),
            o(w, self.kw, self.stride_hw, self.pad_hw),
        )
    }

    /// Channel stride the output volume must have.
    pub fn out_cs(&self) -> usize {
        self.packed.co_pad
    }

    /// Output channels.
    pub fn co(&self) -> usize {
        self.co
    }

    /// Multiply-accumulates for an input grid.
    pub fn macs(&self, d: usize, h: usize, w: usize) -> u64 {
        let (a, b, c) = self.out_dims(d, h, w);
        (a * b * c) as u64 * (self.ci * self.co * self.kd * self.kh * self.kw) as u64
    }

    /// Bytes of the packed weights (both kernels' where both are kept).
    pub fn weight_bytes(&self) -> usize {
        self.packed.bytes() + self.winograd.as_ref().map_or(0, |w| w.weight_bytes())
    }

    /// A zero output volume for `input` with padding `(pad_d, pad_hw)`.
    pub fn alloc_out(&self, input: &Volume, pad_d: usize, pad_hw: usize) -> Volume {
        let (d, h, w) = self.out_dims(input.d, input.h, input.w);
        Volume::zeros(VolumeShape { d, h, w, c: self.co, cs: self.out_cs(), pad_d, pad_hw })
    }

    /// `out = epilogue(conv(input) + bias)`. `out` must have the grid of [`Conv::out_dims`], `co`
    /// channels and channel stride [`Conv::out_cs`]; its border stays untouched (zero).
    pub fn forward(&self, input: &Volume, out: &mut Volume, ep: Epilogue) -> Result<(), KernelError> {
        let want = self.out_dims(input.d, input.h, input.w);
        if input.c != self.ci
            || (out.d, out.h, out.w) != want
            || input.pad_hw < self.pad_hw
            || input.pad_d < self.pad_d
        {
            return Err(KernelError::Shape {
                what: format!("{}: input/output", self.name),
                expected: format!(
                    "input c={} (pad ≥ {}), output {:?}x{}",
                    self.ci, self.pad_hw, want, self.co
                ),
                got: format!("input {:?}, output {:?}", input.dims(), out.dims()),
            });
        }
        if let Some(w) = &self.winograd {
            return w.forward(input, out, ep);
        }
        let origin = (-(self.pad_d as isize), -(self.pad_hw as isize), -(self.pad_hw as isize));
        self.forward_window(input, out, ep, origin)
    }

    /// Output planes `planes` of this layer over a large volume, from a slab of it (`volume`
    /// module docs): `input` holds the large volume's planes `in_first .. in_first + input.d`, its
    /// depth padding their neighbours, and every plane the outputs read must lie in it; the planes
    /// are written into `out`, the whole output volume (its grid in the plane that of
    /// [`Conv::out_dims`]), and only they. Bit-identical to those planes of [`Conv::forward`] over
    /// the large volume.
    ///
    /// Layers [`Conv::forward`] runs by Winograd's kernel, whose tiles pair planes `2t, 2t + 1`,
    /// take only a slab starting at an even plane and compute exactly its planes
    /// (`planes == in_first .. in_first + input.d`); direct layers (each output plane its own
    /// sum) any run of planes.
    pub fn forward_planes(
        &self,
        input: &Volume,
        in_first: isize,
        out: &mut Volume,
        planes: std::ops::Range<usize>,
        ep: Epilogue,
    ) -> Result<(), KernelError> {
        let o = |n: usize, k: usize| (n + 2 * self.pad_hw).checked_sub(k).map(|v| v / self.stride_hw + 1);
        let (oh, ow) = (o(input.h, self.kh).unwrap_or(0), o(input.w, self.kw).unwrap_or(0));
        let slab_planes =
            in_first >= 0 && in_first % 2 == 0 && planes == (in_first as usize..in_first as usize + input.d);
        if (self.winograd.is_some() && !slab_planes)
            || (out.h, out.w) != (oh, ow)
            || planes.is_empty()
            || planes.end > out.d
        {
            return Err(KernelError::Shape {
                what: format!("{}: output planes", self.name),
                expected: format!(
                    "planes within the output's (Winograd: the slab's, from an even plane), grid {oh}x{ow}"
                ),
                got: format!(
                    "{}, planes {planes:?} of output {:?} from a slab of {} at {in_first}",
                    self.algorithm(),
                    out.dims(),
                    input.d
                ),
            });
        }
        if let Some(w) = &self.winograd {
            return w.forward_into(input, out, planes.start, ep);
        }
        let first_read = (planes.start * self.stride_d) as isize - self.pad_d as isize - in_first;
        let origin = (first_read, -(self.pad_hw as isize), -(self.pad_hw as isize));
        self.forward_window_planes(input, out, ep, origin, planes)
    }

    /// The general form: output `(od, oy, ox)` at tap `(a, b, c)` reads input
    /// `origin + (od·sd + a, oy·s + b, ox·s + c)`; the output grid is `out`'s. Reads outside the
    /// input's grid must fall into its zero padding.
    pub(crate) fn forward_window(
        &self,
        input: &Volume,
        out: &mut Volume,
        ep: Epilogue,
        origin: (isize, isize, isize),
    ) -> Result<(), KernelError> {
        self.forward_window_planes(input, out, ep, origin, 0..out.d)
    }

    /// [`Conv::forward_window`] for output planes `planes` of `out` only, output plane `od`
    /// reading input plane `origin.0 + (od − planes.start)·sd + a` at tap `a`.
    fn forward_window_planes(
        &self,
        input: &Volume,
        out: &mut Volume,
        ep: Epilogue,
        origin: (isize, isize, isize),
        planes: std::ops::Range<usize>,
    ) -> Result<(), KernelError> {
        let fits = |o: isize, n_out: usize, s: usize, k: usize, n_in: usize, pad: usize| {
            o >= -(pad as isize) && o + (((n_out - 1) * s + k - 1) as isize) < (n_in + pad) as isize
        };
        if input.c != self.ci
            || out.c != self.co
            || out.cs != self.out_cs()
            || out.d == 0
            || out.h == 0
            || out.w == 0
            || planes.is_empty()
            || planes.end > out.d
            || !fits(origin.0, planes.len(), self.stride_d, self.kd, input.d, input.pad_d)
            || !fits(origin.1, out.h, self.stride_hw, self.kh, input.h, input.pad_hw)
            || !fits(origin.2, out.w, self.stride_hw, self.kw, input.w, input.pad_hw)
        {
            return Err(KernelError::Shape {
                what: format!("{}: input/output", self.name),
                expected: format!(
                    "input c={}, output c={} cs={} inside the padded input",
                    self.ci,
                    self.co,
                    self.out_cs()
                ),
                got: format!(
                    "input {:?}, output {:?} cs={}, origin {origin:?}",
                    input.dims(),
                    out.dims(),
                    out.cs
                ),
            });
        }
        check_residual(out, &ep, &self.name)?;
        let (ps, rs, cs) = (input.plane_stride() as isize, input.row_stride() as isize, input.cs as isize);
        // A stack array: a stream of frames allocates nothing.
        let mut tap_buf = [0isize; MAX_TAPS];
        let mut nt = 0;
        for a in 0..self.kd as isize {
            for b in 0..self.kh as isize {
                for c in 0..self.kw as isize {
                    tap_buf[nt] = a * ps + b * rs + c * cs;
                    nt += 1;
                }
            }
        }
        let taps = &tap_buf[..nt];
        let a_rs = self.stride_hw * input.cs;
        // Taps in x-triples at unit input stride: the input-reusing tile applies.
        let kw3 = self.kw == 3 && self.stride_hw == 1;
        let ig = input.geom();
        let (sd, shw) = (self.stride_d as isize, self.stride_hw as isize);
        // `od` counts from the first output plane of the run.
        let base = move |od: usize, oy: usize| {
            ig.offset(origin.0 + od as isize * sd, origin.1 + oy as isize * shw, origin.2)
        };
        // Soundness: the furthest read of the last row must stay inside the input allocation.
        let mr = self.packed.isa.mr_for(self.packed.nr);
        let last = base(planes.len() - 1, out.h - 1)
            + (round_up(out.w, mr) - 1) * a_rs
            + *taps.last().unwrap_or(&0) as usize
            + self.ci;
        assert!(last <= input.data.len(), "{}: tile reads past the input", self.name);
        let (oh, ow, ocs) = (out.h, out.w, out.cs);
        let rows = planes.len() * oh;
        let row_len = ow * ocs;
        let og = out.geom();
        let out_ptr = SyncPtr(out.data.as_mut_ptr());
        let in_ptr = input.data.as_ptr() as usize;
        let p = &self.packed;
        (0..rows).into_par_iter().for_each(|r| {
            let (od, oy) = (r / oh, r % oh);
            let out_off = og.offset((planes.start + od) as isize, oy as isize, 0);
            let job = RowJob {
                a: (in_ptr as *const f32).wrapping_add(base(od, oy)),
                a_rs,
                taps,
                k: self.ci,
                w: p.data.as_ptr(),
                bias: p.bias.as_ptr(),
                blocks: p.blocks(),
                c: out_ptr.get().wrapping_add(out_off),
                c_rs: ocs,
                n: ow,
                kw3,
            };
            // SAFETY: reads checked above (slack covers the tile overrun), writes go to row r only.
            unsafe { simd::run_row(p.isa, p.nr, &job) };
            row_epilogue(p.isa, out_ptr, row_len, &ep, out_off);
        });
        Ok(())
    }
}

/// One tap of a transposed-convolution parity class: `(kd, ky, kx, input offset (d, y, x))`.
type ClassTap = (usize, usize, usize, (isize, isize, isize));

/// Per-axis taps of a stride-2 transposed convolution (padding 1, output padding 1) for output parity
/// `p`: `(kernel index, input offset)` pairs.
fn parity_taps(p: usize) -> &'static [(usize, isize)] {
    if p == 0 {
        &[(1, 0)]
    } else {
        &[(2, 0), (0, 1)]
    }
}

/// Transposed 3D convolution, 3×3×3, stride 2, padding 1, output padding 1 (output exactly 2× input).
#[derive(Clone, Debug)]
pub struct Deconv3d {
    pub(crate) name: String,
    pub(crate) ci: usize,
    pub(crate) co: usize,
    /// One packed weight set per parity class `(pd·2 + py)·2 + px`.
    pub(crate) classes: Vec<Packed>,
}

impl Deconv3d {
    /// From a PyTorch-layout weight `[ci][co][3][3][3]` and bias `[co]`.
    pub fn new(isa: Isa, name: &str, (ci, co): (usize, usize), weight: &[f32], bias: &[f32]) -> Self {
        assert_eq!(weight.len(), ci * co * 27, "{name}: weight length");
        assert_eq!(bias.len(), co, "{name}: bias length");
        let mut classes = Vec::with_capacity(8);
        for class in 0..8 {
            let (ks, n) = Self::class_taps(class);
            let packed = Packed::new(isa, isa.tile_for(co).1, n, ci, co, bias, |t, i, o| {
                let (kd, ky, kx, _) = ks[t];
                weight[(i * co + o) * 27 + kd * 9 + ky * 3 + kx]
            });
            classes.push(packed);
        }
        Deconv3d { name: name.to_string(), ci, co, classes }
    }

    /// Taps `(kd, ky, kx, (od, oy, ox))` of a parity class (the first `n` of the array).
    fn class_taps(class: usize) -> ([ClassTap; 8], usize) {
        let (pd, py, px) = (class >> 2, (class >> 1) & 1, class & 1);
        let mut v = [(0, 0, 0, (0, 0, 0)); 8];
        let mut n = 0;
        for &(kd, od) in parity_taps(pd) {
            for &(ky, oy) in parity_taps(py) {
                for &(kx, ox) in parity_taps(px) {
                    v[n] = (kd, ky, kx, (od, oy, ox));
                    n += 1;
                }
            }
        }
        (v, n)
    }

    /// Channel stride the output must have.
    pub fn out_cs(&self) -> usize {
        self.classes[0].co_pad
    }

    /// Output channels.
    pub fn co(&self) -> usize {
        self.co
    }

    /// Multiply-accumulates for an input grid (as a dense transposed convolution: 27 per input).
    pub fn macs(&self, d: usize, h: usize, w: usize) -> u64 {
        (d * h * w) as u64 * (self.ci * self.co * 27) as u64
    }

    /// Bytes of the packed weights.
    pub fn weight_bytes(&self) -> usize {
        self.classes.iter().map(Packed::bytes).sum()
    }

    /// A zero output volume (2× grid) with padding 1.
    pub fn alloc_out(&self, input: &Volume) -> Volume {
        Volume::zeros(VolumeShape {
            d: 2 * input.d,
            h: 2 * input.h,
            w: 2 * input.w,
            c: self.co,
            cs: self.out_cs(),
            pad_d: 1,
            pad_hw: 1,
        })
    }

    /// `out = epilogue(deconv(input) + bias)`; `out` has grid `2d × 2h × 2w`.
    pub fn forward(&self, input: &Volume, out: &mut Volume, ep: Epilogue) -> Result<(), KernelError> {
        if (out.d, out.h, out.w) != (2 * input.d, 2 * input.h, 2 * input.w) {
            return Err(self.shape_error(input, out));
        }
        check_residual(out, &ep, &self.name)?;
        self.run(input, out, 0, Target::Output(ep))
    }

    /// The decoder step over a slab (`volume` module docs) of its skip connection, in place:
    /// `inout` holds the skip's planes `first .. first + inout.d` (of the output grid, `2d × 2h ×
    /// 2w`), and they become `ELU(ELU(deconv(input) + bias) + skip)`, bit for bit what
    /// [`Deconv3d::forward`] writes there with `Epilogue { pre_elu: true, residual: skip }`. Each
    /// row is computed aside and then combined with its skip row, so no second volume is needed.
    pub fn forward_planes_skip(
        &self,
        input: &Volume,
        inout: &mut Volume,
        first: usize,
    ) -> Result<(), KernelError> {
        self.run_slab(input, inout, first, Target::SkipInPlace)
    }

    /// [`Deconv3d::forward_planes_skip`] with the skip held at half precision
    /// ([`crate::half_store`]): `skip` holds `inout`'s stored planes `0 .. inout.d` in its
    /// layout (what `inout.planes(0, inout.d)` would hold, borders included). Each row is unpacked
    /// into `inout` just before its deconv row is added, while both are in cache, so the result is
    /// bit for bit that of unpacking the whole slab first and then calling `forward_planes_skip`,
    /// without a pass over the slab for the unpacking. `inout`'s borders are not written (the
    /// caller keeps them zero).
    pub fn forward_planes_skip_half(
        &self,
        input: &Volume,
        inout: &mut Volume,
        first: usize,
        skip: &[u16],
    ) -> Result<(), KernelError> {
        if skip.len() != inout.plane_stride() * inout.d {
            return Err(KernelError::Shape {
                what: format!("{}: half-precision skip", self.name),
                expected: format!(
                    "{} halves ({} planes of {})",
                    inout.plane_stride() * inout.d,
                    inout.d,
                    inout.plane_stride()
                ),
                got: format!("{} halves", skip.len()),
            });
        }
        self.run_slab(input, inout, first, Target::SkipHalfInPlace(skip))
    }

    /// [`Deconv3d::run`] over a slab of output planes `first .. first + inout.d`, its grid checked.
    fn run_slab(
        &self,
        input: &Volume,
        inout: &mut Volume,
        first: usize,
        target: Target,
    ) -> Result<(), KernelError> {
        if (inout.h, inout.w) != (2 * input.h, 2 * input.w) || first + inout.d > 2 * input.d {
            return Err(self.shape_error(input, inout));
        }
        self.run(input, inout, first, target)
    }

    fn shape_error(&self, input: &Volume, out: &Volume) -> KernelError {
        KernelError::Shape {
            what: format!("{}: input/output", self.name),
            expected: format!("input c={}, output 2x grid with c={}", self.ci, self.co),
            got: format!("input {:?}, output {:?}", input.dims(), out.dims()),
        }
    }

    /// Output planes `first .. first + out.d` of the output grid into `out`'s planes `0 .. out.d`.
    fn run(&self, input: &Volume, out: &mut Volume, first: usize, target: Target) -> Result<(), KernelError> {
        if input.c != self.ci
            || out.c != self.co
            || out.cs != self.out_cs()
            || input.pad_hw < 1
            || input.pad_d < 1
        {
            return Err(self.shape_error(input, out));
        }
        let (ps, rs, cs) = (input.plane_stride() as isize, input.row_stride() as isize, input.cs as isize);
        let mut taps = [([0isize; 8], 0usize); 8];
        for (c, t) in taps.iter_mut().enumerate() {
            let (ks, n) = Self::class_taps(c);
            for (dst, &(_, _, _, (a, b, x))) in t.0.iter_mut().zip(&ks[..n]) {
                *dst = a * ps + b * rs + x * cs;
            }
            t.1 = n;
        }
        let isa = self.classes[0].isa;
        let mr = isa.tile_for(self.co).0;
        let max_tap = ps + rs + cs;
        let last = input.offset(input.d as isize - 1, input.h as isize - 1, 0)
            + (round_up(input.w, mr) - 1) * input.cs
            + max_tap as usize
            + self.ci;
        assert!(last <= input.data.len(), "{}: tile reads past the input", self.name);
        let (oh, ocs) = (out.h, out.cs);
        // Where stored plane 0 starts: a half-precision skip's first element.
        let half_base = out.pad_d * out.plane_stride();
        let rows = out.d * oh;
        let row_len = out.w * ocs;
        let og = out.geom();
        let out_off = |od: usize, oy: usize, ox: usize| og.offset(od as isize, oy as isize, ox as isize);
        let out_ptr = SyncPtr(out.data.as_mut_ptr());
        let in_ptr = input.data.as_ptr() as usize;
        (0..rows).into_par_iter().for_each(|r| {
            // `od` is the output plane of the whole grid, `r / oh` its place in `out`.
            let (local, oy) = (r / oh, r % oh);
            let od = first + local;
            let a =
                (in_ptr as *const f32).wrapping_add(input.offset((od / 2) as isize, (oy / 2) as isize, 0));
            let row = |c: *mut f32| {
                for px in 0..2 {
                    let class = ((od & 1) * 2 + (oy & 1)) * 2 + px;
                    let p = &self.classes[class];
                    let job = RowJob {
                        a,
                        a_rs: input.cs,
                        taps: &taps[class].0[..taps[class].1],
                        k: self.ci,
                        w: p.data.as_ptr(),
                        bias: p.bias.as_ptr(),
                        blocks: p.blocks(),
                        c: c.wrapping_add(px * ocs),
                        c_rs: 2 * ocs,
                        n: input.w,
                        kw3: false,
                    };
                    // SAFETY: reads checked above; `c` is a row of `2 · input.w` positions of `ocs`
                    // floats that this task alone writes (output row r, or its own row buffer).
                    unsafe { simd::run_row(isa, p.nr, &job) };
                }
            };
            match target {
                Target::Output(ep) => {
                    row(out_ptr.get().wrapping_add(out_off(local, oy, 0)));
                    row_epilogue(isa, out_ptr, row_len, &ep, out_off(local, oy, 0));
                }
                Target::SkipInPlace | Target::SkipHalfInPlace(_) => DECONV_ROW.with_borrow_mut(|buf| {
                    if buf.len() < row_len {
                        buf.resize(row_len, 0.0);
                    }
                    let buf = &mut buf[..row_len];
                    let at = out_off(local, oy, 0);
                    // SAFETY: output row r belongs to this task only.
                    let skip = unsafe { std::slice::from_raw_parts_mut(out_ptr.get().add(at), row_len) };
                    if let Target::SkipHalfInPlace(halves) = target {
                        let h0 = at - half_base;
                        half_store::unpack(isa, &halves[h0..h0 + row_len], skip);
                    }
                    row(buf.as_mut_ptr());
                    simd::epilogue(isa, buf, Some(skip), true);
                    skip.copy_from_slice(buf);
                }),
            }
        });
        Ok(())
    }
}

/// Where [`Deconv3d::run`] puts a row: into the output, then its epilogue; or aside, then
/// combined with the skip row it replaces.
#[derive(Clone, Copy)]
enum Target<'a> {
    Output(Epilogue<'a>),
    SkipInPlace,
    /// The skip's halves, from the output's stored plane 0 on.
    SkipHalfInPlace(&'a [u16]),
}

thread_local! {
    /// Each worker's row buffer for [`Deconv3d::forward_planes_skip`], kept between calls.
    static DECONV_ROW: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// The upsampler: transposed 3D convolution `ci → 1` (stride 2, padding 1, output padding 1) written
/// straight into a strided single-channel target, cropped to `(d, h, w)` outputs.
///
/// With one output channel, vectors run along x: each input row is copied channel-major once
/// (`t[c][x]`), and each output row is the sum over its parity class's taps, `out[2j] = Σ w·t[j]`,
/// `out[2j + 1] = Σ (w·t[j] + w'·t[j + 1])` (`simd::upsample_row`).
#[derive(Clone, Debug)]
pub struct Upsampler {
    pub(crate) name: String,
    pub(crate) isa: Isa,
    pub(crate) ci: usize,
    pub(crate) bias: f32,
    /// `[kd][ky][kx][ci]`.
    pub(crate) taps: Vec<f32>,
}

/// Where the upsampler writes output `(d, y, x)`: `base + d·sd + y·sy + x·sx`.
#[derive(Clone, Copy, Debug)]
pub struct Strided {
    /// Offset of output (0, 0, 0).
    pub base: usize,
    /// Stride between output planes.
    pub sd: usize,
    /// Stride between output rows.
    pub sy: usize,
    /// Stride between output columns.
    pub sx: usize,
}

impl Upsampler {
    /// From a PyTorch-layout weight `[ci][1][3][3][3]` and bias `[1]`.
    pub fn new(isa: Isa, name: &str, ci: usize, weight: &[f32], bias: &[f32]) -> Self {
        assert_eq!(weight.len(), ci * 27, "{name}: weight length");
        assert_eq!(bias.len(), 1, "{name}: bias length");
        let taps = (0..27 * ci).map(|i| weight[(i % ci) * 27 + i / ci]).collect();
        Upsampler { name: name.to_string(), isa, ci, bias: bias[0], taps }
    }

    /// Multiply-accumulates (dense transposed convolution) for an input grid.
    pub fn macs(&self, d: usize, h: usize, w: usize) -> u64 {
        (d * h * w * self.ci * 27) as u64
    }

    /// Bytes of the weights.
    pub fn weight_bytes(&self) -> usize {
        self.taps.len() * 4
    }

    /// Scratch for an input grid `d × h × w`: room for four channel-major rows per input plane
    /// (tasks take two rows of each of their planes and of the next).
    pub fn alloc_scratch(&self, d: usize, h: usize, w: usize) -> Volume {
        Volume::zeros(self.scratch_shape(d, h, w))
    }

    /// Floats of [`Upsampler::alloc_scratch`]'s volume.
    pub fn scratch_len(&self, d: usize, h: usize, w: usize) -> usize {
        self.scratch_shape(d, h, w).stored_len()
    }

    /// Shape of [`Upsampler::alloc_scratch`]'s volume: `4·d` rows of `ci` channel rows of
    /// `round_up(w + 1, 16)` floats (a flat buffer; the shape only sizes it).
    pub fn scratch_shape(&self, d: usize, _h: usize, w: usize) -> VolumeShape {
        VolumeShape { d: 1, h: 4 * d * self.ci, w: row_stride(w), c: 1, cs: 1, pad_d: 0, pad_hw: 0 }
    }

    /// Compute outputs `(od, oy, ox)` for `od < crop.0, oy < crop.1, ox < crop.2` (each ≤ 2× input)
    /// into `target` at `dst`: [`Upsampler::forward_planes`] over every plane of `input`.
    pub fn forward(
        &self,
        input: &Volume,
        scratch: &mut Volume,
        crop: (usize, usize, usize),
        target: &mut [f32],
        dst: Strided,
    ) -> Result<(), KernelError> {
        let planes = UpsamplerPlanes { first: 0, total: input.d, jd: 0..crop.0.div_ceil(2) };
        self.forward_planes(input, &planes, scratch, crop, target, dst)
    }

    /// The outputs of the input planes `planes.jd` only (output planes `2jd`, `2jd + 1`, those
    /// below `crop.0`; none at all is no error), of an input volume of `planes.total` planes of which `input` is a slab
    /// (`volume` module docs) starting at plane `planes.first`: plane `jd` reads input planes `jd`
    /// and `jd + 1`, which must lie in the slab or its depth padding unless they are past the
    /// volume's end (zeros). Crop, target and `dst` are those of the whole volume's
    /// [`Upsampler::forward`], whose outputs these are, bit for bit.
    ///
    /// One task per group of up to four input planes `jd` and band of rows sweeps the rows `jy`,
    /// keeping the channel-major copies of its planes and the next at rows `jy`, `jy + 1` (in L2)
    /// and emitting the output rows `2jy`, `2jy + 1` of planes `2jd`, `2jd + 1`. A band starts by
    /// copying its first two rows itself; there are as many bands as the scratch allows and as
    /// make a few tasks per thread.
    pub fn forward_planes(
        &self,
        input: &Volume,
        planes: &UpsamplerPlanes,
        scratch: &mut Volume,
        crop: (usize, usize, usize),
        target: &mut [f32],
        dst: Strided,
    ) -> Result<(), KernelError> {
        let (cd, ch, cw) = crop;
        let UpsamplerPlanes { first, total, .. } = *planes;
        // The planes that have outputs inside the crop.
        let jds = planes.jd.start..planes.jd.end.min(cd.div_ceil(2));
        let n_jd = jds.len();
        if n_jd == 0 {
            return Ok(()); // no output plane of these inside the crop
        }
        // The slab's planes that are read (the last one only if inside the volume).
        let (lo, hi) =
            (jds.start as isize - first as isize, jds.end.min(total.max(1) - 1) as isize - first as isize);
        let (ih, iw, ci) = (input.h, input.w, self.ci);
        let rs = row_stride(iw);
        let slot_floats = ci * rs;
        if input.c != ci
            || cd == 0
            || ch == 0
            || cw == 0
            || cd > 2 * total
            || ch > 2 * ih
            || cw > 2 * iw
            || lo < -(input.pad_d as isize)
            || hi >= (input.d + input.pad_d) as isize
            || scratch.w != rs
            || scratch.data.len() < 4 * n_jd * slot_floats
        {
            return Err(KernelError::Shape {
                what: format!("{}: input/crop", self.name),
                expected: format!(
                    "input c={ci}, crop within 2x input, planes {:?} read from the slab at {first}, \
                     scratch of {} rows of {rs}",
                    planes.jd,
                    4 * n_jd * ci
                ),
                got: format!("input {:?}, crop {:?}, scratch {:?}", input.dims(), crop, scratch.dims()),
            });
        }
        let od_end = (2 * jds.end).min(cd);
        // The outputs' extents and strides: the last index must not wrap, and no two outputs may
        // share an address (tasks write their rows in parallel): sorted by stride, each axis that
        // has more than one output steps past the whole extent of the finer ones.
        let axes = [(od_end, dst.sd), (ch, dst.sy), (cw, dst.sx)];
        let max_index = axes.iter().try_fold(dst.base, |acc, &(n, stride)| {
            (n - 1).checked_mul(stride).and_then(|span| acc.checked_add(span))
        });
        let mut by_stride = axes;
        by_stride.sort_by_key(|a| a.1);
        let mut finer_span = Some(1usize);
        let distinct = by_stride.iter().filter(|a| a.0 > 1).all(|&(n, stride)| {
            let fits = finer_span.is_some_and(|span| stride >= span);
            finer_span = stride.checked_mul(n);
            fits
        });
        if max_index.is_none_or(|m| m >= target.len()) || !distinct {
            return Err(KernelError::Shape {
                what: format!("{}: target", self.name),
                expected: format!(
                    "strides {:?} that give each output its own index below {}",
                    (dst.sd, dst.sy, dst.sx),
                    target.len()
                ),
                got: format!("outputs {:?} from {}", (od_end, ch, cw), dst.base),
            });
        }
        let last = input.offset(hi, ih as isize - 1, 0) + iw * input.cs;
        assert!(last <= input.data.len(), "{}: reads past the input", self.name);
        // Tasks: groups of up to four planes `jd` × bands of row pairs `jy`. A task keeps the
        // channel-major rows `jy`, `jy + 1` of its planes and the next one (each input row is
        // copied by its group, by the group before at that one's last plane, and at a band's
        // first row by the band before too).
        let pairs = ch.div_ceil(2);
        let slots = scratch.data.len() / slot_floats;
        let wanted = 4 * rayon::current_num_threads();
        // The largest group (fewest copies) that still makes `wanted` tasks, or one plane a task
        // (as many tasks as the scratch allows, at least one per plane: 4·n_jd slots, checked).
        let split = |group: usize| {
            let groups = n_jd.div_ceil(group);
            (group, groups, (slots / (2 * (group + 1)) / groups).min(pairs))
        };
        let (group, groups, max_bands) = (2..=n_jd.min(4))
            .rev()
            .map(split)
            .find(|&(_, g, b)| g * b >= wanted.min(n_jd * pairs))
            .unwrap_or(split(1));
        debug_assert!(max_bands >= 1);
        let task_slots = 2 * (group + 1);
        let bands = wanted.div_ceil(groups).clamp(1, max_bands);
        let per_band = pairs.div_ceil(bands);
        let target_ptr = SyncPtr(target.as_mut_ptr());
        let s_ptr = SyncPtr(scratch.data.as_mut_ptr());
        let in_ptr = input.data.as_ptr() as usize;
        let (isa, bias, cs, taps) = (self.isa, self.bias, input.cs, self.taps.as_ptr() as usize);
        (0..groups * bands).into_par_iter().for_each(|task| {
            let (g, band) = (task / bands, task % bands);
            let jd0 = jds.start + g * group;
            let jd1 = (jd0 + group).min(jds.end);
            let (jy0, jy1) = (band * per_band, ((band + 1) * per_band).min(pairs));
            if jy0 >= jy1 {
                return;
            }
            // Slot (plane jd0 + q, parity of jy) → this task's channel-major row.
            let slot = |q: usize, jy: usize| (task * task_slots + 2 * q + (jy & 1)) * slot_floats;
            let copy = |q: usize, jy: usize| {
                // SAFETY: the slot (`slot_floats` from `slot(q, jy)`, q ≤ group, inside the scratch:
                // `max_bands` above) belongs to this task.
                let t = unsafe { std::slice::from_raw_parts_mut(s_ptr.get().add(slot(q, jy)), slot_floats) };
                let pd = jd0 + q;
                if pd >= total || jy >= ih {
                    t.fill(0.0);
                    return;
                }
                let plane = pd as isize - first as isize;
                let src = (in_ptr as *const f32).wrapping_add(input.offset(plane, jy as isize, 0));
                // SAFETY: positions x < iw of row jy of a plane inside the slab (checked above,
                // `last`), channels c < ci ≤ cs, into this task's slot of ci rows of rs ≥ iw.
                unsafe { simd::transpose_rows(isa, src, cs, ci, iw, t.as_mut_ptr(), rs) };
                for tc in t.chunks_exact_mut(rs) {
                    tc[iw..].fill(0.0);
                }
            };
            let n_planes = jd1 - jd0 + 1;
            for q in 0..n_planes {
                copy(q, jy0);
                copy(q, jy0 + 1);
            }
            for jy in jy0..jy1 {
                if jy > jy0 {
                    for q in 0..n_planes {
                        copy(q, jy + 1);
                    }
                }
                for jd in jd0..jd1 {
                    for pd in 0..2 {
                        let od = 2 * jd + pd;
                        if od >= cd {
                            continue;
                        }
                        for py in 0..2 {
                            let oy = 2 * jy + py;
                            if oy >= ch {
                                continue;
                            }
                            let mut srcs = [(std::ptr::null::<f32>(), std::ptr::null::<f32>()); 4];
                            let mut n = 0;
                            for &(kd, offd) in parity_taps(pd) {
                                for &(ky, offy) in parity_taps(py) {
                                    let q = jd - jd0 + offd as usize;
                                    let t =
                                        s_ptr.get().wrapping_add(slot(q, jy + offy as usize)) as *const f32;
                                    let w = (taps as *const f32).wrapping_add((kd * 3 + ky) * 3 * ci);
                                    srcs[n] = (t, w);
                                    n += 1;
                                }
                            }
                            let row = target_ptr.get().wrapping_add(dst.base + od * dst.sd + oy * dst.sy);
                            let job =
                                simd::UpsampleRow { srcs: &srcs[..n], ci, rs, cw, bias, row, sx: dst.sx };
                            // SAFETY: output rows (od, oy) belong to this task (od ∈ {2jd, 2jd+1} of
                            // its planes, oy in its band); indices were checked against `max_index`;
                            // each source is one of this task's slots (`ci` rows of `rs > cw / 2`
                            // floats), each `w` three taps.
                            unsafe { simd::upsample_row(isa, &job) };
                        }
                    }
                }
            }
        });
        Ok(())
    }
}

/// Floats per channel row of the upsampler's scratch for inputs `w` wide: room for `t[w] = 0`
/// (read by the last odd output) and whole vectors.
fn row_stride(w: usize) -> usize {
    round_up(w + 1, 16)
}

/// Which planes an [`Upsampler::forward_planes`] call reads and computes.
#[derive(Clone, Debug)]
pub struct UpsamplerPlanes {
    /// The input volume's plane that is the slab's interior plane 0.
    pub first: usize,
    /// Planes of the whole input volume.
    pub total: usize,
    /// The input planes whose outputs are computed (of the whole volume).
    pub jd: std::ops::Range<usize>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference;
    use crate::testutil::{conv3_spec, max_abs_diff, rand_vec};

    fn conv3d_case(
        isa: Isa,
        (ci, co): (usize, usize),
        (d, h, w): (usize, usize, usize),
        stride: usize,
        seed: u64,
    ) {
        let x = rand_vec(ci * d * h * w, seed);
        let wt = rand_vec(co * ci * 27, seed + 1);
        let b = rand_vec(co, seed + 2);
        let res_dims = ((d - 1) / stride + 1, (h - 1) / stride + 1, (w - 1) / stride + 1);
        let res = rand_vec(co * res_dims.0 * res_dims.1 * res_dims.2, seed + 3);
        let spec = conv3_spec(&wt, &b, (ci, co), stride);
        let input = Volume::from_planar(&x, (d, h, w, ci), round_up(ci, 16), 1, 1);
        let direct = Conv::new_direct(isa, spec);
        let (od, oh, ow) = direct.out_dims(d, h, w);
        assert_eq!((od, oh, ow), res_dims);
        let resv = Volume::from_planar(&res, (od, oh, ow, co), direct.out_cs(), 1, 1);
        let cases = [(true, false), (false, false), (true, true), (false, true)];
        for (conv, (pre, with_res)) in
            [direct, Conv::new(isa, spec)].iter().flat_map(|c| cases.iter().map(move |&case| (c, case)))
        {
            let mut out = conv.alloc_out(&input, 1, 1);
            let ep = Epilogue { pre_elu: pre, residual: if with_res { Some(&resv) } else { None } };
            conv.forward(&input, &mut out, ep).unwrap();
            let mut want = reference::conv3d(&x, (ci, d, h, w), &wt, co, &b, stride, 1);
            reference::epilogue(&mut want, pre, if with_res { Some(&res) } else { None });
            let err = max_abs_diff(&out.to_planar(), &want);
            // Winograd's bound grows with the output's scale (see the winograd module's tests).
            // F(4, 3) along depth where the planes come in fours: a bound ten times as wide.
            let wino = if d % 4 == 0 { 1e-4 } else { 1e-5 };
            let tol = if conv.algorithm() == "winograd" { wino * (27.0 * ci as f32).sqrt() } else { 1e-4 };
            assert!(
                err < tol,
                "{isa:?} conv3d ({}) {ci}->{co} {d}x{h}x{w} s{stride} pre={pre} res={with_res}: {err}",
                conv.algorithm()
            );
            assert!(out.border_is_zero(), "border written");
        }
    }

    #[test]
    fn conv3d_matches_reference() {
        for isa in Isa::available() {
            conv3d_case(isa, (5, 16), (3, 4, 7), 1, 1);
            conv3d_case(isa, (16, 32), (4, 5, 29), 1, 2);
            conv3d_case(isa, (32, 64), (5, 3, 13), 1, 3);
            conv3d_case(isa, (16, 32), (5, 7, 9), 2, 4);
            conv3d_case(isa, (32, 16), (4, 6, 27), 2, 5);
            conv3d_case(isa, (1, 32), (3, 3, 30), 1, 6);
        }
    }

    #[test]
    fn new_runs_winograd_on_wide_3x3x3_stride_1_layers_only() {
        for isa in Isa::available() {
            new_picks_for(isa);
        }
    }

    fn new_picks_for(isa: Isa) {
        let pick = |ci: usize, co: usize, k: [usize; 3], s: usize| {
            let (wt, b) = (vec![0.5; co * ci * k.iter().product::<usize>()], vec![0.0; co]);
            let spec = ConvSpec {
                name: "t",
                weight: &wt,
                bias: &b,
                co,
                ci,
                kernel: k,
                stride_d: s,
                stride_hw: s,
                pad_d: k[0] / 2,
                pad_hw: 1,
            };
            Conv::new(isa, spec).algorithm()
        };
        assert_eq!(pick(32, 32, [3, 3, 3], 1), "winograd");
        assert_eq!(pick(64, 128, [3, 3, 3], 1), "winograd");
        assert_eq!(pick(16, 16, [3, 3, 3], 1), "winograd");
        assert_eq!(pick(8, 32, [3, 3, 3], 1), "direct");
        assert_eq!(pick(32, 32, [3, 3, 3], 2), "direct");
        let two_d = if Conv::winograd_2d_pays(isa) { "winograd" } else { "direct" };
        assert_eq!(pick(32, 32, [1, 3, 3], 1), two_d, "{isa:?}");
        assert_eq!(pick(32, 32, [1, 5, 5], 1), "direct");
    }

    #[test]
    fn conv2d_matches_reference() {
        for isa in Isa::available() {
            for &(ci, co, k, s, p, h, w) in &[
                (3, 32, 5, 2, 2, 11, 17),
                (32, 32, 3, 1, 1, 6, 31),
                (20, 5, 3, 1, 1, 5, 9),
                (3, 16, 5, 2, 2, 8, 8),
            ] {
                let x = rand_vec(ci * h * w, 7);
                let wt = rand_vec(co * ci * k * k, 8);
                let b = rand_vec(co, 9);
                let conv = Conv::new(
                    isa,
                    ConvSpec {
                        name: "t",
                        weight: &wt,
                        bias: &b,
                        co,
                        ci,
                        kernel: [1, k, k],
                        stride_d: 1,
                        stride_hw: s,
                        pad_d: 0,
                        pad_hw: p,
                    },
                );
                let input = Volume::from_planar(&x, (1, h, w, ci), ci, 0, p);
                let mut out = conv.alloc_out(&input, 0, 1);
                conv.forward(&input, &mut out, Epilogue::ELU).unwrap();
                let window = reference::Window { k, stride: s, pad: p };
                let mut want = reference::conv2d(&x, (ci, h, w), &wt, co, &b, window);
                reference::epilogue(&mut want, true, None);
                let err = max_abs_diff(&out.to_planar(), &want);
                assert!(err < 1e-4, "{isa:?} conv2d {ci}->{co} k{k} s{s} {h}x{w}: {err}");
                assert!(out.border_is_zero());
            }
        }
    }

    #[test]
    fn deconv3d_matches_reference() {
        for isa in Isa::available() {
            for &(ci, co, d, h, w) in
                &[(16, 32, 2, 3, 5), (32, 16, 3, 2, 13), (64, 32, 2, 2, 7), (7, 3, 1, 2, 3)]
            {
                let x = rand_vec(ci * d * h * w, 11);
                let wt = rand_vec(ci * co * 27, 12);
                let b = rand_vec(co, 13);
                let res = rand_vec(co * 8 * d * h * w, 14);
                let dc = Deconv3d::new(isa, "t", (ci, co), &wt, &b);
                let input = Volume::from_planar(&x, (d, h, w, ci), round_up(ci, 16), 1, 1);
                let resv = Volume::from_planar(&res, (2 * d, 2 * h, 2 * w, co), dc.out_cs(), 1, 1);
                let mut out = dc.alloc_out(&input);
                dc.forward(&input, &mut out, Epilogue { pre_elu: true, residual: Some(&resv) }).unwrap();
                let mut want = reference::deconv3d(&x, (ci, d, h, w), &wt, co, &b);
                reference::epilogue(&mut want, true, Some(&res));
                let err = max_abs_diff(&out.to_planar(), &want);
                assert!(err < 1e-4, "{isa:?} deconv3d {ci}->{co} {d}x{h}x{w}: {err}");
                assert!(out.border_is_zero());
            }
        }
    }

    #[test]
    fn upsampler_matches_reference_with_crop() {
        for isa in Isa::available() {
            // Rows up to the whole width and one short of it, some longer than a vector.
            for &(ci, d, h, w, crop) in &[
                (16, 3, 4, 5, (5, 7, 9)),
                (32, 6, 3, 7, (12, 6, 14)),
                (8, 5, 2, 3, (9, 3, 5)),
                (16, 2, 3, 37, (4, 6, 74)),
                (32, 3, 2, 40, (5, 3, 79)),
                // Wide enough for the blocks of four vectors, with a vector and a scalar tail.
                (8, 2, 2, 150, (3, 4, 299)),
                (16, 2, 3, 144, (4, 6, 288)),
                // Channels in no whole block of eight (the scalar copy).
                (5, 2, 2, 21, (4, 4, 41)),
            ] {
                let x = rand_vec(ci * d * h * w, 21);
                let wt = rand_vec(ci * 27, 22);
                let b = [0.3f32];
                let up = Upsampler::new(isa, "t", ci, &wt, &b);
                let input = Volume::from_planar(&x, (d, h, w, ci), round_up(ci, 16), 1, 1);
                let mut scratch = up.alloc_scratch(d, h, w);
                let (cd, ch, cw) = crop;
                let full = reference::deconv3d(&x, (ci, d, h, w), &wt, 1, &b);
                // A dense target, and one with the outputs three floats apart (channels-last).
                for sx in [1, 3] {
                    let mut target = vec![f32::NAN; cd * ch * cw * sx];
                    let dst = Strided { base: 0, sd: ch * cw * sx, sy: cw * sx, sx };
                    up.forward(&input, &mut scratch, crop, &mut target, dst).unwrap();
                    let mut err = 0.0f32;
                    for z in 0..cd {
                        for y in 0..ch {
                            for xx in 0..cw {
                                let want = full[(z * 2 * h + y) * 2 * w + xx];
                                err = err.max((target[((z * ch + y) * cw + xx) * sx] - want).abs());
                            }
                        }
                    }
                    assert!(err < 1e-4, "{isa:?} upsampler ci={ci} {d}x{h}x{w} sx={sx}: {err}");
                }
            }
        }
    }

    /// A random volume `(d, h, w, c)` with padding 1, channel stride `cs`.
    fn rand_volume((d, h, w, c): (usize, usize, usize, usize), cs: usize, seed: u64) -> Volume {
        Volume::from_planar(&rand_vec(c * d * h * w, seed), (d, h, w, c), cs, 1, 1)
    }

    #[test]
    fn slabs_give_the_whole_volumes_planes_bit_for_bit() {
        use crate::testutil::{plane_bits, slab_of};
        for isa in Isa::available() {
            // Both kernels, both depth transforms; an even and an odd number of planes (a short
            // last slab).
            for (ci, co, planes) in [(16, 32, 8), (32, 32, 8), (32, 32, 7), (5, 16, 6)] {
                let (h, w) = (5, 11);
                let (wt, b) = (rand_vec(co * ci * 27, 71), rand_vec(co, 72));
                let conv = Conv::new(isa, conv3_spec(&wt, &b, (ci, co), 1));
                let x = rand_volume((planes, h, w, ci), round_up(ci, 16), 73);
                let mut full = conv.alloc_out(&x, 1, 1);
                conv.forward(&x, &mut full, Epilogue::ELU).unwrap();
                // Slabs start where the whole volume's Winograd depth tiles do: planes in fours
                // where the volume's come in fours, in pairs otherwise.
                let slabs: &[usize] = if planes % 4 == 0 { &[4, 8] } else { &[2] };
                for &k in slabs {
                    for p0 in (0..planes).step_by(k) {
                        let n = k.min(planes - p0);
                        let slab = slab_of(&x, p0 as isize, n);
                        let mut out = conv.alloc_out(&slab, 1, 1);
                        conv.forward(&slab, &mut out, Epilogue::ELU).unwrap();
                        let (a, g) = (0..n as isize, p0 as isize..(p0 + n) as isize);
                        assert_eq!(
                            plane_bits(&out, a),
                            plane_bits(&full, g),
                            "{isa:?} {} {ci}->{co} P{planes} slab {p0}+{n}",
                            conv.algorithm()
                        );
                    }
                }
            }
            // A stride-2 layer's output planes from slabs of its input, into the whole output.
            let (ci, co, planes, h, w) = (16, 32, 8, 6, 9);
            let (wt, b) = (rand_vec(co * ci * 27, 74), rand_vec(co, 75));
            let conv = Conv::new(isa, conv3_spec(&wt, &b, (ci, co), 2));
            let x = rand_volume((planes, h, w, ci), round_up(ci, 16), 76);
            let mut full = conv.alloc_out(&x, 1, 1);
            conv.forward(&x, &mut full, Epilogue::ELU).unwrap();
            let mut out = conv.alloc_out(&x, 1, 1);
            for p0 in (0..planes).step_by(4) {
                let slab = slab_of(&x, p0 as isize, 4);
                conv.forward_planes(&slab, p0 as isize, &mut out, p0 / 2..p0 / 2 + 2, Epilogue::ELU).unwrap();
            }
            assert_eq!(out.data(), full.data(), "{isa:?} stride-2 planes");
            // Stride-1 layers (both kernels) from slabs into the whole output: what the engine
            // keeps of level 0's skip.
            for (ci, co) in [(16, 32), (5, 16)] {
                let (wt, b) = (rand_vec(co * ci * 27, 77), rand_vec(co, 78));
                let conv = Conv::new(isa, conv3_spec(&wt, &b, (ci, co), 1));
                let x = rand_volume((planes, h, w, ci), round_up(ci, 16), 79);
                let mut full = conv.alloc_out(&x, 1, 1);
                conv.forward(&x, &mut full, Epilogue::ELU).unwrap();
                let mut out = conv.alloc_out(&x, 1, 1);
                for p0 in (0..planes).step_by(4) {
                    let slab = slab_of(&x, p0 as isize, 4);
                    conv.forward_planes(&slab, p0 as isize, &mut out, p0..p0 + 4, Epilogue::ELU).unwrap();
                }
                assert_eq!(out.data(), full.data(), "{isa:?} {} {ci}->{co} into the whole", conv.algorithm());
                if conv.algorithm() == "winograd" {
                    // Winograd computes a slab's planes only, from an even plane.
                    let slab = slab_of(&x, 1, 2);
                    assert!(conv.forward_planes(&slab, 1, &mut out, 1..3, Epilogue::ELU).is_err());
                    let slab = slab_of(&x, 2, 2);
                    assert!(conv.forward_planes(&slab, 2, &mut out, 2..3, Epilogue::ELU).is_err());
                    assert!(conv.forward_planes(&slab, 2, &mut out, 7..9, Epilogue::ELU).is_err());
                }
            }
        }
    }

    #[test]
    fn the_in_place_decoder_step_equals_deconv_with_skip() {
        use crate::testutil::{plane_bits, slab_of};
        for isa in Isa::available() {
            for &(ci, co, d, h, w) in &[(32, 16, 3, 2, 7), (64, 32, 2, 3, 5)] {
                let dc = Deconv3d::new(isa, "t", (ci, co), &rand_vec(ci * co * 27, 81), &rand_vec(co, 82));
                let input = rand_volume((d, h, w, ci), round_up(ci, 16), 83);
                let skip = rand_volume((2 * d, 2 * h, 2 * w, co), dc.out_cs(), 84);
                let mut full = dc.alloc_out(&input);
                dc.forward(&input, &mut full, Epilogue { pre_elu: true, residual: Some(&skip) }).unwrap();
                for (p0, n) in [(0, 2 * d), (1, 3), (2 * d - 2, 2)] {
                    let mut slab = slab_of(&skip, p0 as isize, n);
                    dc.forward_planes_skip(&input, &mut slab, p0).unwrap();
                    let (a, g) = (0..n as isize, p0 as isize..(p0 + n) as isize);
                    assert_eq!(plane_bits(&slab, a), plane_bits(&full, g), "{isa:?} {ci}->{co} {p0}+{n}");
                    // The skip held at half precision: unpacked row by row inside the step, the
                    // same bits as unpacked whole first, and nothing of the slab's old values read.
                    let mut unpacked = slab_of(&skip, p0 as isize, n);
                    let mut halves = vec![0u16; unpacked.plane_stride() * n];
                    half_store::pack(isa, unpacked.planes(0, n), &mut halves);
                    half_store::unpack(isa, &halves, unpacked.planes_mut(0, n));
                    dc.forward_planes_skip(&input, &mut unpacked, p0).unwrap();
                    let mut fused = slab_of(&skip, p0 as isize, n);
                    for z in 0..n as isize {
                        fused.zero_plane(z);
                    }
                    dc.forward_planes_skip_half(&input, &mut fused, p0, &halves).unwrap();
                    assert_eq!(fused.data(), unpacked.data(), "{isa:?} {ci}->{co} {p0}+{n} half skip");
                    assert!(dc.forward_planes_skip_half(&input, &mut fused, p0, &halves[1..]).is_err());
                }
                let mut slab = slab_of(&skip, 0, 2);
                assert!(dc.forward_planes_skip(&input, &mut slab, 2 * d - 1).is_err());
            }
        }
    }

    #[test]
    fn upsampler_refuses_targets_whose_strides_wrap_or_alias() {
        for isa in Isa::available() {
            let up = Upsampler::new(isa, "t", 16, &rand_vec(16 * 27, 5), &[0.0]);
            let input = rand_volume((5, 1, 2, 16), 16, 6);
            let mut scratch = up.alloc_scratch(5, 1, 2);
            let mut target = vec![0.0f32; 64];
            // 3·sx wraps to 2 below the target's length; every output at one index; rows that
            // overlap their neighbours; planes that land on rows.
            let sx_wrap = usize::MAX / 3 + 1;
            for (crop, dst) in [
                ((1, 1, 4), Strided { base: 0, sd: 0, sy: 0, sx: sx_wrap }),
                ((10, 1, 1), Strided { base: 0, sd: 0, sy: 0, sx: 0 }),
                ((2, 2, 4), Strided { base: 0, sd: 8, sy: 3, sx: 1 }),
                ((2, 2, 4), Strided { base: 0, sd: 4, sy: 4, sx: 1 }),
            ] {
                let err = up.forward(&input, &mut scratch, crop, &mut target, dst);
                assert!(err.is_err(), "{isa:?} {crop:?} {dst:?}");
            }
            // The same crop with strides that keep the outputs apart is accepted.
            let ok = Strided { base: 0, sd: 8, sy: 4, sx: 1 };
            up.forward(&input, &mut scratch, (2, 2, 4), &mut target, ok).unwrap();
        }
    }

    #[test]
    fn upsampler_plane_windows_equal_the_whole_pass() {
        use crate::testutil::slab_of;
        for isa in Isa::available() {
            // Crops of every plane and of fewer; the windows of the engine's level-0 decoder (the
            // planes below each slab's last, the last slab to the end) and, with few planes a
            // call, bands of rows.
            // One wide enough for the vector loops (bit for bit there too).
            for &(ci, d, h, w, crop) in
                &[(32, 8, 5, 6, (16, 10, 12)), (16, 6, 4, 5, (11, 7, 9)), (16, 6, 3, 70, (12, 5, 139))]
            {
                let up = Upsampler::new(isa, "t", ci, &rand_vec(ci * 27, 91), &[0.2]);
                let input = rand_volume((d, h, w, ci), round_up(ci, 16), 92);
                let (cd, ch, cw) = crop;
                let dst = Strided { base: 3, sd: ch * cw, sy: cw, sx: 1 };
                let mut scratch = up.alloc_scratch(d, h, w);
                let mut want = vec![f32::NAN; 3 + cd * ch * cw];
                up.forward(&input, &mut scratch, crop, &mut want, dst).unwrap();
                for k in [2, 4] {
                    let mut got = vec![f32::NAN; want.len()];
                    for p0 in (0..d).step_by(k) {
                        let n = k.min(d - p0);
                        let slab = slab_of(&input, p0 as isize, n);
                        let end = if p0 + n == d { d } else { p0 + n - 1 };
                        let planes = UpsamplerPlanes { first: p0, total: d, jd: p0.saturating_sub(1)..end };
                        up.forward_planes(&slab, &planes, &mut scratch, crop, &mut got, dst).unwrap();
                    }
                    let same = got.iter().zip(&want).all(|(a, b)| a.to_bits() == b.to_bits());
                    assert!(same, "{isa:?} ci={ci} {d}x{h}x{w} slabs of {k}");
                }
                // A plane the slab does not hold is refused.
                let slab = slab_of(&input, 2, 2);
                let planes = UpsamplerPlanes { first: 2, total: d, jd: 0..3 };
                assert!(up.forward_planes(&slab, &planes, &mut scratch, crop, &mut want, dst).is_err());
            }
        }
    }

    #[test]
    fn shape_errors_are_reported() {
        let isa = Isa::detect();
        let conv = Conv::new(
            isa,
            ConvSpec {
                name: "x",
                weight: &[0.0; 16 * 4 * 27],
                bias: &[0.0; 16],
                co: 16,
                ci: 4,
                kernel: [3, 3, 3],
                stride_d: 1,
                stride_hw: 1,
                pad_d: 1,
                pad_hw: 1,
            },
        );
        let input = Volume::zeros(VolumeShape { d: 2, h: 3, w: 4, c: 5, cs: 16, pad_d: 1, pad_hw: 1 });
        let mut out = Volume::zeros(VolumeShape { d: 2, h: 3, w: 4, c: 16, cs: 16, pad_d: 1, pad_hw: 1 });
        assert!(matches!(conv.forward(&input, &mut out, Epilogue::NONE), Err(KernelError::Shape { .. })));
    }
}
