//! The first 3D convolution over the cost volume, without the 4D volume.
//!
//! Concat volume (left view): plane `j` is `[f_L(x), f_R(x − j)]`, the right half zero where `x < j`.
//! A 3×3×3 convolution (padding 1) of it splits by kernel depth `kd` and by input half:
//!
//! ```text
//! out_d(y, x) = b + Σ_kd [0 ≤ j < P] · ( L_kd(y, x) + R_kd,j(y, x) ),     j = d + kd − 1
//! L_kd = conv2d(f_L, W_L[kd])                      (independent of j)
//! R_kd,j(y, x) = conv2d(f_R, W_R[kd]) at u = x − j  for j − 1 ≤ x < w − 1
//!              = the same without the kernel's right column (kx = 2)   at x = w − 1
//!              = 0                                                     for x < j − 1
//! ```
//!
//! The two border cases are what makes it exact: at `x = j − 1` the kernel's right column still sees
//! `f_R(0)` (so `R` is evaluated on `u ∈ [−1, w)`), and at `x = w − 1` it would see `f_R(w − j)` where
//! the volume has its zero padding (so the last column uses `R01`, the kx ∈ {0, 1} part only).
//! Cost: 3 × (9 + 6 + 3) taps of 2D convolution over F channels instead of 27 taps over 2F channels
//! for each of the P planes; the planes are then sums of shifted rows (memory bound).
//!
//! The correlation volume is built directly (one channel, `Σ_c f_L f_R(x − j)`).

use rayon::prelude::*;

use crate::conv::{Conv, ConvSpec, Epilogue, SyncPtr};
use crate::simd::{self, Isa};
use crate::volume::{Volume, VolumeShape};
use crate::KernelError;

/// Fused first layer `conv3d(concat volume) + bias → ELU`, left view.
#[derive(Clone, Debug)]
pub struct FusedConcatConv {
    pub(crate) name: String,
    pub(crate) f: usize,
    pub(crate) co: usize,
    /// `conv2d(f_L, W_L[kd])`, 3×3.
    left: Vec<Conv>,
    /// `W_R[kd]` columns kx ∈ {0, 1}.
    right01: Vec<Conv>,
    /// `W_R[kd]` column kx = 2.
    right2: Vec<Conv>,
    bias: Vec<f32>,
    isa: Isa,
}

/// Reusable 2D maps of the fused first layer for one feature size.
#[derive(Clone, Debug)]
pub struct FusedScratch {
    /// Σ of valid `L_kd` + bias, for the plane kinds {0,1,2}, {1,2}, {0,1}, {1}.
    lsum: Vec<Volume>,
    /// One `L_kd` (reused for each kd while summing).
    l: Volume,
    /// `R_kd` on `u ∈ [−1, w)` (index `u + 1`).
    r: Vec<Volume>,
    /// `R01_kd` on `u ∈ [−1, w)`.
    r01: Vec<Volume>,
}

impl FusedScratch {
    fn volumes(&self) -> impl Iterator<Item = &Volume> {
        self.lsum.iter().chain(std::iter::once(&self.l)).chain(&self.r).chain(&self.r01)
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        self.volumes().map(Volume::bytes).sum()
    }
}

impl FusedConcatConv {
    /// From the first conv's weight `[co][2f][3][3][3]` and bias `[co]`.
    pub fn new(isa: Isa, name: &str, f: usize, co: usize, weight: &[f32], bias: &[f32]) -> Self {
        assert_eq!(weight.len(), co * 2 * f * 27, "{name}: weight length");
        let c2 = 2 * f;
        let sub = |kd: usize, ch0: usize, kx: std::ops::Range<usize>| -> Vec<f32> {
            let kw = kx.len();
            let mut v = vec![0.0; co * f * 3 * kw];
            for o in 0..co {
                for i in 0..f {
                    for ky in 0..3 {
                        for (n, x) in kx.clone().enumerate() {
                            v[((o * f + i) * 3 + ky) * kw + n] =
                                weight[(o * c2 + ch0 + i) * 27 + kd * 9 + ky * 3 + x];
                        }
                    }
                }
            }
            v
        };
        let zero = vec![0.0; co];
        let mk = |kd: usize, ch0: usize, kx: std::ops::Range<usize>, tag: &str| {
            let kw = kx.len();
            // Run through `forward_window` only, which is the direct kernel: no Winograd weights.
            Conv::new_direct(
                isa,
                ConvSpec {
                    name: &format!("{name}.{tag}{kd}"),
                    weight: &sub(kd, ch0, kx),
                    bias: &zero,
                    co,
                    ci: f,
                    kernel: [1, 3, kw],
                    stride_d: 1,
                    stride_hw: 1,
                    pad_d: 0,
                    pad_hw: 1,
                },
            )
        };
        FusedConcatConv {
            name: name.to_string(),
            f,
            co,
            left: (0..3).map(|kd| mk(kd, 0, 0..3, "left")).collect(),
            right01: (0..3).map(|kd| mk(kd, f, 0..2, "right01_")).collect(),
            right2: (0..3).map(|kd| mk(kd, f, 2..3, "right2_")).collect(),
            bias: bias.to_vec(),
            isa,
        }
    }

    /// Channel stride of the output volume.
    pub fn out_cs(&self) -> usize {
        self.left[0].out_cs()
    }

    /// Output channels.
    pub fn co(&self) -> usize {
        self.co
    }

    /// Multiply-accumulates actually done for features `h × w` (the 2D convolutions).
    pub fn macs_fused(&self, h: usize, w: usize) -> u64 {
        (h * w) as u64 * (self.f * self.co) as u64 * 3 * 18
    }

    /// Multiply-accumulates of the unfused layer (volume of `planes` planes + conv3d).
    pub fn macs_unfused(&self, planes: usize, h: usize, w: usize) -> u64 {
        (planes * h * w) as u64 * (2 * self.f * self.co * 27) as u64
    }

    /// Bytes of the packed weights and the bias.
    pub fn weight_bytes(&self) -> usize {
        self.left.iter().chain(&self.right01).chain(&self.right2).map(Conv::weight_bytes).sum::<usize>()
            + self.bias.len() * 4
    }

    /// Scratch maps for features of `h × w`.
    pub fn alloc_scratch(&self, h: usize, w: usize) -> FusedScratch {
        let map = |w: usize| Volume::zeros(self.map_shape(h, w));
        FusedScratch {
            lsum: (0..4).map(|_| map(w)).collect(),
            l: map(w),
            r: (0..3).map(|_| map(w + 1)).collect(),
            r01: (0..3).map(|_| map(w + 1)).collect(),
        }
    }

    /// Floats of [`FusedConcatConv::alloc_scratch`]'s maps.
    pub fn scratch_len(&self, h: usize, w: usize) -> usize {
        5 * self.map_shape(h, w).stored_len() + 6 * self.map_shape(h, w + 1).stored_len()
    }

    /// One 2D map of the scratch, `h × w`.
    fn map_shape(&self, h: usize, w: usize) -> VolumeShape {
        VolumeShape { d: 1, h, w, c: self.co, cs: self.out_cs(), pad_d: 0, pad_hw: 0 }
    }

    /// `out = ELU(conv3d(concat volume of planes out.d) + bias)`. `fl`, `fr`: 2D feature maps
    /// (`d = 1`, `f` channels, padding ≥ 2); `out`: `P × h × w × co`, channel stride [`Self::out_cs`].
    /// The same as [`FusedConcatConv::prepare`] then [`FusedConcatConv::write_planes`] of all `P`
    /// planes.
    pub fn forward(
        &self,
        fl: &Volume,
        fr: &Volume,
        scratch: &mut FusedScratch,
        out: &mut Volume,
    ) -> Result<(), KernelError> {
        self.prepare(fl, fr, scratch)?;
        self.write_planes(scratch, out.d, 0, out)
    }

    /// The 2D maps every output plane is summed from (the `L` sums and the `R` maps), into
    /// `scratch`: once per pair of feature maps, for any number of [`FusedConcatConv::write_planes`]
    /// calls. `fl`, `fr`: 2D feature maps (`d = 1`, `f` channels, padding ≥ 2).
    pub fn prepare(&self, fl: &Volume, fr: &Volume, scratch: &mut FusedScratch) -> Result<(), KernelError> {
        let (h, w) = (fl.h, fl.w);
        if fl.dims() != fr.dims()
            || fl.d != 1
            || fl.c != self.f
            || fr.pad_hw < 2
            || fl.pad_hw < 1
            || scratch.l.dims() != (1, h, w, self.co)
        {
            return Err(KernelError::Shape {
                what: format!("{}: features", self.name),
                expected: format!("two [1, h, w, {}] maps (pad ≥ 2) of the scratch's size", self.f),
                got: format!("{:?} / {:?}, scratch {:?}", fl.dims(), fr.dims(), scratch.l.dims()),
            });
        }
        let isa = self.isa;
        // L sums for the four plane kinds (valid kd sets).
        let kinds: [&[usize]; 4] = [&[0, 1, 2], &[1, 2], &[0, 1], &[1]];
        for dst in scratch.lsum.iter_mut() {
            fill_bias(dst, &self.bias);
        }
        for kd in 0..3 {
            self.left[kd].forward_window(fl, &mut scratch.l, Epilogue::NONE, (0, -1, -1))?;
            for (k, set) in kinds.iter().enumerate() {
                if set.contains(&kd) {
                    simd::add_into(isa, &mut scratch.lsum[k].data, &scratch.l.data);
                }
            }
        }
        for kd in 0..3 {
            // Output index x' = u + 1: taps kx ∈ {0,1} read u + kx − 1 = x' + kx − 2; tap kx = 2 reads x'.
            self.right01[kd].forward_window(fr, &mut scratch.r01[kd], Epilogue::NONE, (0, -1, -2))?;
            self.right2[kd].forward_window(fr, &mut scratch.r[kd], Epilogue::NONE, (0, -1, 0))?;
            simd::add_into(isa, &mut scratch.r[kd].data, &scratch.r01[kd].data);
        }
        Ok(())
    }

    /// Planes `first .. first + out.d` of the layer's output over a volume of `planes` planes
    /// (`first` may be negative and the run may pass the end: planes outside `0 .. planes` are
    /// written as zeros, as the zero padding of the whole output), into `out`'s interior, from the
    /// maps of the last [`FusedConcatConv::prepare`]. Each plane is exactly the one
    /// [`FusedConcatConv::forward`] writes (the same sums in the same order), so a slab's planes
    /// and halo (`volume` module docs) can be written with `out` widened by `Volume::set_pad_d(0)`.
    pub fn write_planes(
        &self,
        scratch: &FusedScratch,
        planes: usize,
        first: isize,
        out: &mut Volume,
    ) -> Result<(), KernelError> {
        let (h, w) = (scratch.l.h, scratch.l.w);
        if (out.h, out.w, out.c, out.cs) != (h, w, self.co, self.out_cs()) || out.d == 0 || planes == 0 {
            return Err(KernelError::Shape {
                what: format!("{}: output", self.name),
                expected: format!("[P, {h}, {w}, {}] of channel stride {}", self.co, self.out_cs()),
                got: format!("{:?} of channel stride {}", out.dims(), out.cs),
            });
        }
        let isa = self.isa;
        let n = out.d;
        let cs = out.cs;
        let og = out.geom();
        let out_ptr = SyncPtr(out.data.as_mut_ptr());
        let s = scratch;
        // y-major so the R rows of one y stay in cache across all planes.
        (0..h * n).into_par_iter().for_each(|r| {
            let (y, local) = (r / n, r % n);
            // SAFETY: row (local, y) of `out` is written by this task only.
            let row = unsafe {
                std::slice::from_raw_parts_mut(
                    out_ptr.get().add(og.offset(local as isize, y as isize, 0)),
                    w * cs,
                )
            };
            let Some(d) = usize::try_from(first + local as isize).ok().filter(|&d| d < planes) else {
                row.fill(0.0);
                return;
            };
            let kind = match (d == 0, d + 1 == planes) {
                (false, false) => 0,
                (true, false) => 1,
                (false, true) => 2,
                (true, true) => 3,
            };
            let lrow = &s.lsum[kind].data[s.lsum[kind].offset(0, y as isize, 0)..][..w * cs];
            row.copy_from_slice(lrow);
            for kd in 0..3 {
                let Some(j) = (d + kd).checked_sub(1).filter(|&j| j < planes) else { continue };
                let (rv, r01) = (&s.r[kd], &s.r01[kd]);
                let rbase = rv.offset(0, y as isize, 0);
                // Interior columns x ∈ [max(0, j − 1), w − 1): R at index x − j + 1.
                let x0 = j.saturating_sub(1);
                if x0 + 1 < w {
                    let src = &rv.data[rbase + (x0 + 1 - j) * cs..][..(w - 1 - x0) * cs];
                    simd::add_into(isa, &mut row[x0 * cs..(w - 1) * cs], src);
                }
                // Last column: R01 at index w − j (if x = w − 1 ≥ j − 1).
                if j <= w {
                    let src = &r01.data[r01.offset(0, y as isize, (w - j) as isize)..][..cs];
                    simd::add_into(isa, &mut row[(w - 1) * cs..w * cs], src);
                }
            }
            simd::epilogue(isa, row, None, true);
        });
        Ok(())
    }
}

fn fill_bias(v: &mut Volume, bias: &[f32]) {
    let (h, w, cs) = (v.h, v.w, v.cs);
    for y in 0..h {
        let o = v.offset(0, y as isize, 0);
        for x in 0..w {
            v.data[o + x * cs..o + x * cs + bias.len()].copy_from_slice(bias);
        }
    }
}

/// Build the left-view correlation volume into `out` (`P × h × w`, one channel): plane `j` is
/// `Σ_c f_L(c, y, x) · f_R(c, y, x − j)`, 0 where `x < j`. Every interior value is written, the
/// zeros too: the right view mirrors the volume in place, so what the last frame left is not zero.
pub fn correlation_volume(fl: &Volume, fr: &Volume, out: &mut Volume) -> Result<(), KernelError> {
    correlation_planes(fl, fr, out.d, 0, out)
}

/// Planes `first .. first + out.d` of the correlation volume of `planes` planes
/// ([`correlation_volume`]) into `out`'s interior; planes outside `0 .. planes` are written as
/// zeros (the volume's zero padding), so a slab and its halo can be written in one call.
pub fn correlation_planes(
    fl: &Volume,
    fr: &Volume,
    planes: usize,
    first: isize,
    out: &mut Volume,
) -> Result<(), KernelError> {
    let (h, w, c) = (fl.h, fl.w, fl.c);
    if fl.dims() != fr.dims() || fl.d != 1 || (out.h, out.w, out.c) != (h, w, 1) || out.d == 0 {
        return Err(KernelError::Shape {
            what: "correlation volume".into(),
            expected: "two equal [1, h, w, c] maps, output [P, h, w, 1]".into(),
            got: format!("{:?} / {:?} -> {:?}", fl.dims(), fr.dims(), out.dims()),
        });
    }
    let n = out.d;
    let og = out.geom();
    let ocs = out.cs;
    let out_ptr = SyncPtr(out.data.as_mut_ptr());
    (0..h * n).into_par_iter().for_each(|r| {
        let (y, local) = (r / n, r % n);
        let lrow = fl.offset(0, y as isize, 0);
        let rrow = fr.offset(0, y as isize, 0);
        let base = og.offset(local as isize, y as isize, 0);
        // Outside the volume every value is a zero of its padding (`j = w` zeroes the whole row).
        let j = usize::try_from(first + local as isize).ok().filter(|&j| j < planes).unwrap_or(w);
        for x in 0..j.min(w) {
            // SAFETY: row (local, y) of `out` is written by this task only.
            unsafe { *out_ptr.get().add(base + x * ocs) = 0.0 };
        }
        for x in j..w {
            let a = &fl.data[lrow + x * fl.cs..][..c];
            let b = &fr.data[rrow + (x - j) * fr.cs..][..c];
            let mut s = 0.0f32;
            for (p, q) in a.iter().zip(b) {
                s += p * q;
            }
            // SAFETY: row (local, y) of `out` is written by this task only.
            unsafe { *out_ptr.get().add(base + x * ocs) = s };
        }
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference;
    use crate::testutil::{max_abs_diff, rand_vec};
    use crate::volume::round_up;

    #[test]
    fn fused_first_layer_equals_volume_plus_conv3d() {
        for isa in Isa::available() {
            // Odd sizes, more planes than columns, one plane, one column.
            for &(f, co, h, w, planes) in &[
                (4, 16, 3, 7, 5),
                (8, 32, 5, 9, 12),
                (3, 16, 2, 3, 1),
                (5, 16, 4, 1, 3),
                (32, 32, 3, 17, 6),
                (6, 20, 3, 5, 2),
            ] {
                let fl = rand_vec(f * h * w, 31);
                let fr = rand_vec(f * h * w, 32);
                let wt = rand_vec(co * 2 * f * 27, 33);
                let b = rand_vec(co, 34);
                let layer = FusedConcatConv::new(isa, "first", f, co, &wt, &b);
                let vl = Volume::from_planar(&fl, (1, h, w, f), round_up(f, 16), 0, 2);
                let vr = Volume::from_planar(&fr, (1, h, w, f), round_up(f, 16), 0, 2);
                let mut scratch = layer.alloc_scratch(h, w);
                let mut out = Volume::zeros(VolumeShape {
                    d: planes,
                    h,
                    w,
                    c: co,
                    cs: layer.out_cs(),
                    pad_d: 1,
                    pad_hw: 1,
                });
                layer.forward(&vl, &vr, &mut scratch, &mut out).unwrap();
                // Twice: the scratch must not carry state.
                layer.forward(&vl, &vr, &mut scratch, &mut out).unwrap();
                let vol = reference::concat_volume(&fl, &fr, (f, h, w), planes, stereodnn_core::View::Left);
                let mut want = reference::conv3d(&vol, (2 * f, planes, h, w), &wt, co, &b, 1, 1);
                reference::epilogue(&mut want, true, None);
                let err = max_abs_diff(&out.to_planar(), &want);
                assert!(err < 2e-4, "{isa:?} f{f} co{co} {h}x{w} P{planes}: {err}");
                assert!(out.border_is_zero());
            }
        }
    }

    #[test]
    fn plane_windows_are_the_whole_layers_planes_bit_for_bit() {
        use crate::testutil::plane_bits;
        for isa in Isa::available() {
            let (f, co, h, w, planes) = (8, 32, 5, 9, 7);
            let fl = rand_vec(f * h * w, 35);
            let fr = rand_vec(f * h * w, 36);
            let layer =
                FusedConcatConv::new(isa, "first", f, co, &rand_vec(co * 2 * f * 27, 37), &rand_vec(co, 38));
            let vl = Volume::from_planar(&fl, (1, h, w, f), round_up(f, 16), 0, 2);
            let vr = Volume::from_planar(&fr, (1, h, w, f), round_up(f, 16), 0, 2);
            let mut scratch = layer.alloc_scratch(h, w);
            let shape = |d, pad_d| VolumeShape { d, h, w, c: co, cs: layer.out_cs(), pad_d, pad_hw: 1 };
            let mut full = Volume::zeros(shape(planes, 1));
            layer.forward(&vl, &vr, &mut scratch, &mut full).unwrap();
            let mut corr_full =
                Volume::zeros(VolumeShape { d: planes, h, w, c: 1, cs: 1, pad_d: 1, pad_hw: 1 });
            correlation_volume(&vl, &vr, &mut corr_full).unwrap();
            // Runs with a halo before the start, past the end, inside, and the whole volume and more.
            for (first, n) in [(-1, 3), (5, 4), (2, 3), (-1, planes + 2), (0, 1)] {
                // Stale values must be overwritten, the zeros of the padding included.
                let mut out = Volume::zeros(shape(n, 0));
                out.data_mut().iter_mut().for_each(|v| *v = 7.0);
                layer.write_planes(&scratch, planes, first, &mut out).unwrap();
                let mut corr = Volume::zeros(VolumeShape { d: n, h, w, c: 1, cs: 1, pad_d: 0, pad_hw: 1 });
                corr.data_mut().iter_mut().for_each(|v| *v = 7.0);
                correlation_planes(&vl, &vr, planes, first, &mut corr).unwrap();
                for l in 0..n as isize {
                    let g = first + l;
                    let (want, want_corr) = if (0..planes as isize).contains(&g) {
                        (plane_bits(&full, g..g + 1), plane_bits(&corr_full, g..g + 1))
                    } else {
                        (vec![0; h * w * co], vec![0; h * w])
                    };
                    assert_eq!(plane_bits(&out, l..l + 1), want, "{isa:?} run ({first}, {n}), plane {g}");
                    assert_eq!(plane_bits(&corr, l..l + 1), want_corr, "{isa:?} correlation plane {g}");
                }
            }
        }
    }

    #[test]
    fn correlation_matches_reference() {
        let (c, h, w, planes) = (7, 3, 11, 13);
        let fl = rand_vec(c * h * w, 41);
        let fr = rand_vec(c * h * w, 42);
        let vl = Volume::from_planar(&fl, (1, h, w, c), 16, 0, 2);
        let vr = Volume::from_planar(&fr, (1, h, w, c), 16, 0, 2);
        let mut out = Volume::zeros(VolumeShape { d: planes, h, w, c: 1, cs: 1, pad_d: 1, pad_hw: 1 });
        correlation_volume(&vl, &vr, &mut out).unwrap();
        let want = reference::correlation_volume(&fl, &fr, (c, h, w), planes, stereodnn_core::View::Left);
        assert!(max_abs_diff(&out.to_planar(), &want) < 1e-5);
        assert!(out.border_is_zero());
    }
}
