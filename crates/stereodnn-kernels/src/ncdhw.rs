//! The runtime's convolution kernels on planar batches `[n][c][d][h][w]` (the layout of training
//! frameworks), for the training step's custom ops in `stereodnn-model`.
//!
//! Each call packs the weights, copies every batch item into a padded channels-last [`Volume`], runs
//! [`Conv`] / [`Deconv3d`] and copies the result back. The copies are O(elements) against the
//! O(elements · c_in · taps) of the convolution, and the kernels are several times faster than the
//! im2col + GEMM of Burn's flex backend (docs/PERF_TRAINING.md), so the round trip pays.

use rayon::prelude::*;

use crate::conv::{Conv, ConvSpec, Deconv3d, Epilogue, SyncPtr, MAX_TAPS};
use crate::simd::Isa;
use crate::volume::{Volume, VolumeShape};
use crate::KernelError;

/// `[n, c, d, h, w]` of a planar batch (2D maps: `d = 1`).
pub type Dims5 = [usize; 5];

/// The geometry of one weight gradient: kernel size, stride and padding per axis (d, h, w).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvGeometry {
    /// Kernel extent per axis.
    pub kernel: [usize; 3],
    /// Stride per axis (coarse → fine).
    pub stride: [usize; 3],
    /// Zero padding per axis.
    pub pad: [usize; 3],
}

fn shape_error(what: &str, expected: String, got: String) -> KernelError {
    KernelError::Shape { what: what.to_string(), expected, got }
}

/// Copies batch item `planar` (`[c][d][h][w]`) into a volume with the given zero padding and
/// channel stride `c`.
///
/// One output row `(z, y)` at a time, so the strided writes of all channels land in one row of
/// a few KB (in L1) and the reads stay contiguous. Every stored float (border and slack zeros
/// included) is written once, into uninitialised memory: zeroing the whole volume first was one
/// more pass over it.
fn to_volume(planar: &[f32], [_, c, d, h, w]: Dims5, pad_d: usize, pad_hw: usize) -> Volume {
    let len = VolumeShape { d, h, w, c, cs: c, pad_d, pad_hw }.stored_len();
    let (row, plane) = ((w + 2 * pad_hw) * c, (h + 2 * pad_hw) * (w + 2 * pad_hw) * c);
    let planes = d + 2 * pad_d;
    let mut data: Vec<f32> = Vec::with_capacity(len);
    let (grid, slack) = data.spare_capacity_mut()[..len].split_at_mut(planes * plane);
    slack.iter_mut().for_each(|v| {
        v.write(0.0);
    });
    grid.par_chunks_mut(plane).enumerate().for_each(|(zp, dst)| {
        let zero = |part: &mut [std::mem::MaybeUninit<f32>]| part.iter_mut().for_each(|v| _ = v.write(0.0));
        let Some(z) = zp.checked_sub(pad_d).filter(|&z| z < d) else {
            return zero(dst);
        };
        for (yp, dst_row) in dst.chunks_mut(row).enumerate() {
            let Some(y) = yp.checked_sub(pad_hw).filter(|&y| y < h) else {
                zero(dst_row);
                continue;
            };
            let (left, rest) = dst_row.split_at_mut(pad_hw * c);
            let (inner, right) = rest.split_at_mut(w * c);
            zero(left);
            zero(right);
            for ci in 0..c {
                let src = &planar[((ci * d + z) * h + y) * w..][..w];
                for (x, &s) in src.iter().enumerate() {
                    inner[x * c + ci].write(s);
                }
            }
        }
    });
    // SAFETY: the slack and every plane (border planes zeroed whole; in interior planes, border
    // rows zeroed whole, interior rows as left border + all w·c interior floats + right border)
    // were written above: all `len` floats.
    unsafe { data.set_len(len) };
    Volume { d, h, w, c, cs: c, pad_d, pad_hw, data }
}

/// Appends the interior of `v` (its first `v.c` channels) as planar `[c][d][h][w]` to `out`.
///
/// Parallel over planes z; each volume row is read from cache once per channel while the writes
/// go to `c` contiguous output rows. The new floats are written straight into `out`'s spare
/// capacity: zero-filling them first was one more pass over the largest tensors of a training step.
fn append_planar(v: &Volume, out: &mut Vec<f32>) {
    let (d, h, w, c) = v.dims();
    let n = c * d * h * w;
    out.reserve(n);
    let start = out.len();
    let g = v.geom();
    // SAFETY: `start + n ≤ capacity` after the reserve, so the offset stays inside the allocation.
    let dst = SyncPtr(unsafe { out.as_mut_ptr().add(start) });
    (0..d).into_par_iter().for_each(|z| {
        for y in 0..h {
            let row = &v.data[g.offset(z as isize, y as isize, 0)..][..w * g.cs];
            for ci in 0..c {
                let base = ((ci * d + z) * h + y) * w;
                for x in 0..w {
                    // SAFETY: output row (ci, z, y) is written by the task of plane z only, inside
                    // the `n` reserved floats; `write` does not read the uninitialised target.
                    unsafe { dst.get().add(base + x).write(row[x * g.cs + ci]) };
                }
            }
        }
    });
    // SAFETY: the loops above wrote every one of the n floats: all (ci, z, y, x) with ci < c,
    // z < d, y < h, x < w, which is exactly [start, start + n).
    unsafe { out.set_len(start + n) };
}

std::thread_local! {
    /// The last output volume's memory, for the next call on this thread: zeroing a fresh
    /// activation-sized output that the kernel then overwrites cost a full pass per call.
    static SPARE_OUTPUT: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// An output volume for a kernel that overwrites its whole interior, in recycled memory.
fn output_volume(shape: VolumeShape) -> Volume {
    Volume::overwritten(shape, SPARE_OUTPUT.with(|s| s.take()))
}

/// Keeps `v`'s memory for the next [`output_volume`] on this thread.
fn recycle(v: Volume) {
    SPARE_OUTPUT.with(|s| {
        if v.data.capacity() > s.borrow().capacity() {
            s.replace(v.data);
        }
    });
}

/// Runs `layer` on every item of the batch `x` (copied into volumes with padding `pad`) and
/// collects the outputs as one planar batch of `len` floats.
fn per_item(
    x: &[f32],
    xd: Dims5,
    (pad_d, pad_hw): (usize, usize),
    len: usize,
    layer: impl Fn(&Volume) -> Result<Volume, KernelError>,
) -> Result<Vec<f32>, KernelError> {
    let item = xd[1] * xd[2] * xd[3] * xd[4];
    let mut out = Vec::with_capacity(len);
    for b in 0..xd[0] {
        let input = to_volume(&x[b * item..(b + 1) * item], xd, pad_d, pad_hw);
        let y = layer(&input)?;
        append_planar(&y, &mut out);
        recycle(y);
    }
    Ok(out)
}

/// One convolution of [`conv`]: its weights, geometry and whether ELU follows.
#[derive(Clone, Copy, Debug)]
pub struct BatchConv<'a> {
    /// Weight `[co][ci][kd][kh][kw]` (2D: `kd = 1`).
    pub weight: &'a [f32],
    /// `[co, ci, kd, kh, kw]` of the weight.
    pub weight_dims: Dims5,
    /// Bias `[co]`; `None` adds nothing.
    pub bias: Option<&'a [f32]>,
    /// Stride along depth.
    pub stride_d: usize,
    /// Stride along height and width.
    pub stride_hw: usize,
    /// Zero padding along depth.
    pub pad_d: usize,
    /// Zero padding along height and width.
    pub pad_hw: usize,
    /// Apply ELU (α = 1) to each output tile while it is in registers.
    pub elu: bool,
}

/// The convolution `layer` on every item of the batch `x`, plus its bias if given, then ELU if
/// `layer.elu`.
///
/// Returns the planar output and its dims.
pub fn conv(isa: Isa, x: &[f32], xd: Dims5, layer: &BatchConv) -> Result<(Vec<f32>, Dims5), KernelError> {
    let BatchConv { weight, weight_dims, bias, stride_d, stride_hw, pad_d, pad_hw, elu } = *layer;
    let [co, ci, kd, kh, kw] = weight_dims;
    let [n, c, d, h, w] = xd;
    let fits = |len: usize, k: usize, p: usize| len + 2 * p >= k;
    if c != ci
        || x.len() != xd.iter().product::<usize>()
        || weight.len() != co * ci * kd * kh * kw
        || bias.is_some_and(|b| b.len() != co)
        || stride_d == 0
        || stride_hw == 0
        || kd * kh * kw > MAX_TAPS
        || !fits(d, kd, pad_d)
        || !fits(h, kh, pad_hw)
        || !fits(w, kw, pad_hw)
    {
        return Err(shape_error(
            "ncdhw::conv",
            format!(
                "weight [{co},{ci},{kd},{kh},{kw}] (at most {MAX_TAPS} taps) with input channels {ci}, \
                 kernel inside the padded input"
            ),
            format!("input {xd:?} ({} values), weight {} values", x.len(), weight.len()),
        ));
    }
    let bias = bias.map_or_else(|| std::borrow::Cow::Owned(vec![0.0; co]), std::borrow::Cow::Borrowed);
    let layer = Conv::new(
        isa,
        ConvSpec {
            name: "ncdhw conv",
            weight,
            bias: &bias,
            co,
            ci,
            kernel: [kd, kh, kw],
            stride_d,
            stride_hw,
            pad_d,
            pad_hw,
        },
    );
    let (od, oh, ow) = layer.out_dims(d, h, w);
    let out = per_item(x, xd, (pad_d, pad_hw), n * co * od * oh * ow, |input| {
        let (d, h, w) = layer.out_dims(input.d, input.h, input.w);
        let mut y = output_volume(VolumeShape { d, h, w, c: co, cs: layer.out_cs(), pad_d: 0, pad_hw: 0 });
        layer.forward(input, &mut y, if elu { Epilogue::ELU } else { Epilogue::NONE })?;
        Ok(y)
    })?;
    Ok((out, [n, co, od, oh, ow]))
}

/// Transposed convolution 3×3×3, stride 2, padding 1, output padding 1 (output exactly 2× per
/// axis), weight `[ci][co][3][3][3]`, plus `bias` if given, on every item of the batch `x`; with
/// `elu`, ELU of that.
pub fn deconv2x(
    isa: Isa,
    x: &[f32],
    xd: Dims5,
    weight: &[f32],
    co: usize,
    bias: Option<&[f32]>,
    elu: bool,
) -> Result<(Vec<f32>, Dims5), KernelError> {
    let [n, ci, d, h, w] = xd;
    if x.len() != xd.iter().product::<usize>()
        || weight.len() != ci * co * 27
        || bias.is_some_and(|b| b.len() != co)
        || d * h * w == 0
    {
        return Err(shape_error(
            "ncdhw::deconv2x",
            format!("weight [{ci},{co},3,3,3], non-empty input with {ci} channels"),
            format!("input {xd:?} ({} values), weight {} values", x.len(), weight.len()),
        ));
    }
    let bias = bias.map_or_else(|| std::borrow::Cow::Owned(vec![0.0; co]), std::borrow::Cow::Borrowed);
    let layer = Deconv3d::new(isa, "ncdhw deconv", (ci, co), weight, &bias);
    let out = per_item(x, xd, (1, 1), n * co * 8 * d * h * w, |input| {
        let (d, h, w) = (2 * input.d, 2 * input.h, 2 * input.w);
        let mut y = output_volume(VolumeShape { d, h, w, c: co, cs: layer.out_cs(), pad_d: 1, pad_hw: 1 });
        layer.forward(input, &mut y, if elu { Epilogue::ELU } else { Epilogue::NONE })?;
        Ok(y)
    })?;
    Ok((out, [n, co, 2 * d, 2 * h, 2 * w]))
}

/// Work groups of [`weight_grad`] (independent of the thread count, for reproducible sums).
const WGRAD_GROUPS: usize = 16;

/// A weight gradient with the runtime's vector kernels: `grad[a][b][kd][kh][kw] = Σ_n Σ_p
/// coarse[n][a][p] · fine[n][b][s·p + k − pad]` over the coarse grid p (a convolution's output
/// gradient against its input, or a transposed convolution's input against its output gradient),
/// 0 outside the fine grid. `None` where the kernel does not apply (channel counts that do not
/// fill its vectors, unequal h/w stride or padding, a fine grid that does not cover the taps).
///
/// Both sides are copied channels-last (the fine side zero-padded), so each tap of each coarse row
/// is one pass of the vector kernel `simd::wgrad_rows` over contiguous positions, with the `[a][b]`
/// accumulators in registers: no im2col patch and no GEMM packing. Rows are cut into a fixed number
/// of groups summed in a fixed order, so the result does not depend on scheduling.
pub fn weight_grad(
    isa: Isa,
    coarse: &[f32],
    cd: Dims5,
    fine: &[f32],
    fd: Dims5,
    geometry: ConvGeometry,
) -> Option<Vec<f32>> {
    let ConvGeometry { kernel, stride, pad } = geometry;
    let [n, a, dc, hc, wc] = cd;
    let [nf, b, df, hf, wf] = fd;
    // Every tap of every coarse position must land inside the padded fine grid.
    let covers = |pc: usize, pf: usize, k: usize, s: usize, p: usize| {
        pc > 0 && k > 0 && s > 0 && p < k && s * (pc - 1) + k <= pf + 2 * p
    };
    let ok = n == nf
        && coarse.len() == cd.iter().product::<usize>()
        && fine.len() == fd.iter().product::<usize>()
        && stride[1] == stride[2]
        && pad[1] == pad[2]
        && crate::simd::wgrad_supported(isa, a, b)
        && covers(dc, df, kernel[0], stride[0], pad[0])
        && covers(hc, hf, kernel[1], stride[1], pad[1])
        && covers(wc, wf, kernel[2], stride[2], pad[2]);
    if !ok {
        return None;
    }
    let taps = kernel.iter().product::<usize>();
    let block = a * b;
    let rows = dc * hc;
    let groups = WGRAD_GROUPS.min(rows);
    let mut total = vec![0.0f32; taps * block];
    for item in 0..n {
        let cv = to_volume(&coarse[item * a * dc * hc * wc..][..a * dc * hc * wc], [1, a, dc, hc, wc], 0, 0);
        let fv = to_volume(
            &fine[item * b * df * hf * wf..][..b * df * hf * wf],
            [1, b, df, hf, wf],
            pad[0],
            pad[1],
        );
        let (cg, fg) = (cv.geom(), fv.geom());
        let partials: Vec<Vec<f32>> = (0..groups)
            .into_par_iter()
            .map(|g| {
                let mut acc = vec![0.0f32; taps * block];
                for row in g * rows / groups..(g + 1) * rows / groups {
                    let (z, y) = (row / hc, row % hc);
                    let c = &cv.data[cg.offset(z as isize, y as isize, 0)..][..wc * a];
                    let mut t = 0;
                    for kd in 0..kernel[0] {
                        for kh in 0..kernel[1] {
                            for kw in 0..kernel[2] {
                                let at = |s: usize, p: usize, k: usize, i: usize| {
                                    (s * p + k) as isize - i as isize
                                };
                                let start = fg.offset(
                                    at(stride[0], z, kd, pad[0]),
                                    at(stride[1], y, kh, pad[1]),
                                    at(stride[2], 0, kw, pad[2]),
                                );
                                let f_step = stride[2] * b;
                                let f = &fv.data[start..][..(wc - 1) * f_step + b];
                                // SAFETY: supported shapes (checked above); `c` holds wc positions of
                                // a channels, `f` the (wc − 1)·f_step + b floats the row reads, and
                                // `acc[t]` a·b floats; `isa` comes from the caller's detection.
                                unsafe {
                                    crate::simd::wgrad_rows(
                                        isa,
                                        &mut acc[t * block..][..block],
                                        (a, b),
                                        (c.as_ptr(), a),
                                        (f.as_ptr(), f_step),
                                        wc,
                                    )
                                };
                                t += 1;
                            }
                        }
                    }
                }
                acc
            })
            .collect();
        for part in &partials {
            total.iter_mut().zip(part).for_each(|(t, p)| *t += p);
        }
    }
    // [tap][a][b] → [a][b][tap].
    let mut out = vec![0.0f32; taps * block];
    for t in 0..taps {
        for (i, &v) in total[t * block..][..block].iter().enumerate() {
            out[i * taps + t] = v;
        }
    }
    Some(out)
}

/// `ELU(src)` (α = 1) into a new vector, with the runtime's vectorized exponential, spread over
/// the rayon pool: each chunk is copied and transformed while it is in cache (a serial copy first
/// took longer than the ELU itself).
pub fn elu(isa: Isa, src: &[f32]) -> Vec<f32> {
    const CHUNK: usize = 1 << 14;
    let mut out = vec![0.0f32; src.len()];
    out.par_chunks_mut(CHUNK).zip(src.par_chunks(CHUNK)).for_each(|(dst, src)| {
        dst.copy_from_slice(src);
        crate::simd::epilogue(isa, dst, None, true);
    });
    out
}

/// [`elu`] in place: the same values, into the buffer that held the input.
pub fn elu_in_place(isa: Isa, values: &mut [f32]) {
    const CHUNK: usize = 1 << 14;
    values.par_chunks_mut(CHUNK).for_each(|chunk| crate::simd::epilogue(isa, chunk, None, true));
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::splitmix_values;

    fn values(len: usize, seed: u64) -> Vec<f32> {
        splitmix_values(len, seed)
    }

    /// Direct definition of a (transposed) convolution on one axis-generic grid, f64 sums.
    fn naive(
        x: &[f32],
        [n, ci, d, h, w]: Dims5,
        weight: &[f32],
        co: usize,
        ConvGeometry { kernel: k, stride, pad }: ConvGeometry,
        out_dims: [usize; 3],
        transposed: bool,
    ) -> Vec<f32> {
        let [od, oh, ow] = out_dims;
        let mut out = vec![0.0f64; n * co * od * oh * ow];
        for b in 0..n {
            for i in 0..ci {
                for z in 0..d {
                    for y in 0..h {
                        for xx in 0..w {
                            let v = x[(((b * ci + i) * d + z) * h + y) * w + xx] as f64;
                            for o in 0..co {
                                for a in 0..k[0] {
                                    for bb in 0..k[1] {
                                        for c in 0..k[2] {
                                            let wv = if transposed {
                                                weight[(((i * co + o) * k[0] + a) * k[1] + bb) * k[2] + c]
                                            } else {
                                                weight[(((o * ci + i) * k[0] + a) * k[1] + bb) * k[2] + c]
                                            } as f64;
                                            let pos = [z, y, xx];
                                            let tap = [a, bb, c];
                                            let mut q = [0usize; 3];
                                            let mut ok = true;
                                            for ax in 0..3 {
                                                if transposed {
                                                    let t = (stride[ax] * pos[ax] + tap[ax]) as isize
                                                        - pad[ax] as isize;
                                                    ok &= t >= 0 && (t as usize) < out_dims[ax];
                                                    q[ax] = t.max(0) as usize;
                                                } else {
                                                    // Input pos contributes to output q with s·q + tap − pad = pos.
                                                    let t = pos[ax] as isize + pad[ax] as isize
                                                        - tap[ax] as isize;
                                                    ok &= t >= 0 && t % stride[ax] as isize == 0;
                                                    let qq = t.max(0) as usize / stride[ax];
                                                    ok &= qq < out_dims[ax];
                                                    q[ax] = qq;
                                                }
                                            }
                                            if ok {
                                                out[(((b * co + o) * od + q[0]) * oh + q[1]) * ow + q[2]] +=
                                                    v * wv;
                                            }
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

    fn max_err(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
    }

    #[test]
    fn conv3d_batches_match_naive() {
        let isa = Isa::detect();
        for (stride, pad) in [(1, 1), (2, 1), (1, 2)] {
            let xd = [2, 3, 4, 6, 7];
            let x = values(xd.iter().product(), 1);
            let w = values(5 * 3 * 27, 2);
            let (got, od) = conv(
                isa,
                &x,
                xd,
                &BatchConv {
                    weight: &w,
                    weight_dims: [5, 3, 3, 3, 3],
                    bias: None,
                    stride_d: stride,
                    stride_hw: stride,
                    pad_d: pad,
                    pad_hw: pad,
                    elu: false,
                },
            )
            .unwrap();
            let o = |n: usize| (n + 2 * pad - 3) / stride + 1;
            assert_eq!(od, [2, 5, o(4), o(6), o(7)]);
            let want = naive(
                &x,
                xd,
                &w,
                5,
                ConvGeometry { kernel: [3; 3], stride: [stride; 3], pad: [pad; 3] },
                [od[2], od[3], od[4]],
                false,
            );
            assert!(max_err(&got, &want) < 1e-4, "stride {stride} pad {pad}");
            let (got, _) = conv(
                isa,
                &x,
                xd,
                &BatchConv {
                    weight: &w,
                    weight_dims: [5, 3, 3, 3, 3],
                    bias: None,
                    stride_d: stride,
                    stride_hw: stride,
                    pad_d: pad,
                    pad_hw: pad,
                    elu: true,
                },
            )
            .unwrap();
            let want = elu_ref(&want);
            assert!(max_err(&got, &want) < 1e-4, "with ELU: stride {stride} pad {pad}");
        }
    }

    #[test]
    fn conv2d_as_depth_one_matches_naive() {
        let isa = Isa::detect();
        let xd = [1, 3, 1, 9, 11];
        let x = values(xd.iter().product(), 3);
        let w = values(4 * 3 * 25, 4);
        let b = values(4, 5);
        let (got, od) = conv(
            isa,
            &x,
            xd,
            &BatchConv {
                weight: &w,
                weight_dims: [4, 3, 1, 5, 5],
                bias: Some(&b),
                stride_d: 1,
                stride_hw: 2,
                pad_d: 0,
                pad_hw: 2,
                elu: false,
            },
        )
        .unwrap();
        assert_eq!(od, [1, 4, 1, 5, 6]);
        let mut want = naive(
            &x,
            xd,
            &w,
            4,
            ConvGeometry { kernel: [1, 5, 5], stride: [1, 2, 2], pad: [0, 2, 2] },
            [1, 5, 6],
            false,
        );
        for (i, v) in want.iter_mut().enumerate() {
            *v += b[i / 30];
        }
        assert!(max_err(&got, &want) < 1e-4);
    }

    #[test]
    fn deconv_matches_naive() {
        let isa = Isa::detect();
        let xd = [2, 4, 2, 3, 5];
        let x = values(xd.iter().product(), 6);
        let w = values(4 * 3 * 27, 7);
        let (got, od) = deconv2x(isa, &x, xd, &w, 3, None, false).unwrap();
        assert_eq!(od, [2, 3, 4, 6, 10]);
        let want = naive(
            &x,
            xd,
            &w,
            3,
            ConvGeometry { kernel: [3; 3], stride: [2; 3], pad: [1; 3] },
            [4, 6, 10],
            true,
        );
        assert!(max_err(&got, &want) < 1e-4);
        let (got, _) = deconv2x(isa, &x, xd, &w, 3, None, true).unwrap();
        let want = elu_ref(&want);
        assert!(max_err(&got, &want) < 1e-4, "with ELU");
    }

    #[test]
    fn elu_matches_the_definition() {
        // Not a multiple of the chunk or of a vector: every tail path runs.
        let v: Vec<f32> = (0..40_003).map(|i| (i as f32 - 20_000.0) / 1000.0).collect();
        let want = elu_ref(&v);
        let got = elu(Isa::detect(), &v);
        assert_eq!(got.len(), v.len());
        assert!(max_err(&got, &want) < 1e-6);
        let mut in_place = v.clone();
        elu_in_place(Isa::detect(), &mut in_place);
        assert!(in_place.iter().zip(&got).all(|(a, b)| a.to_bits() == b.to_bits()), "in place, to the bit");
    }

    /// The volume is written into uninitialised memory: border, slack and interior must all be
    /// set. A freed buffer of the same size full of NaN comes first, so that the allocator most
    /// likely hands its memory back and anything left unwritten shows.
    #[test]
    fn to_volume_writes_every_float() {
        for (xd, pad_d, pad_hw) in [([1, 3, 4, 5, 6], 1, 1), ([1, 2, 1, 7, 3], 0, 2), ([1, 5, 2, 2, 2], 2, 0)]
        {
            let [_, c, d, h, w] = xd;
            let x = values(xd.iter().product(), 9);
            let len = VolumeShape { d, h, w, c, cs: c, pad_d, pad_hw }.stored_len();
            drop(std::hint::black_box(vec![f32::NAN; len]));
            let v = to_volume(&x, xd, pad_d, pad_hw);
            assert_eq!(v.data.len(), len);
            assert!(v.data.iter().all(|f| f.is_finite()), "unwritten floats for {xd:?}");
            let g = v.geom();
            let mut interior = 0.0f64;
            for ci in 0..c {
                for z in 0..d {
                    for y in 0..h {
                        for xi in 0..w {
                            let got = v.data[g.offset(z as isize, y as isize, xi as isize) + ci];
                            assert_eq!(got, x[((ci * d + z) * h + y) * w + xi]);
                            interior += f64::from(got.abs());
                        }
                    }
                }
            }
            let total: f64 = v.data.iter().map(|f| f64::from(f.abs())).sum();
            assert!((total - interior).abs() < 1e-9, "non-zero border or slack for {xd:?}");
        }
    }

    /// Outputs go into recycled memory: a spare buffer full of NaN must not show through
    /// (the kernels overwrite every interior float; nothing reads the rest).
    #[test]
    fn recycled_outputs_are_overwritten() {
        let isa = Isa::detect();
        let xd = [2, 8, 4, 6, 10];
        let x = values(xd.iter().product(), 11);
        let w = values(8 * 8 * 27, 12);
        let spec = BatchConv {
            weight: &w,
            weight_dims: [8, 8, 3, 3, 3],
            bias: None,
            stride_d: 1,
            stride_hw: 1,
            pad_d: 1,
            pad_hw: 1,
            elu: false,
        };
        let (want_conv, _) = conv(isa, &x, xd, &spec).unwrap();
        let (want_deconv, _) = deconv2x(isa, &x, xd, &w, 8, None, false).unwrap();
        for _ in 0..2 {
            SPARE_OUTPUT.with(|s| s.replace(vec![f32::NAN; 1 << 16]));
            let (got, _) = conv(isa, &x, xd, &spec).unwrap();
            assert_eq!(got, want_conv);
            SPARE_OUTPUT.with(|s| s.replace(vec![f32::NAN; 1 << 16]));
            let (got, _) = deconv2x(isa, &x, xd, &w, 8, None, false).unwrap();
            assert_eq!(got, want_deconv);
        }
    }

    /// ELU (α = 1) by its definition, in f64.
    fn elu_ref(v: &[f32]) -> Vec<f32> {
        v.iter().map(|&x| if x > 0.0 { x } else { f64::from(x).exp_m1() as f32 }).collect()
    }

    /// `Σ_n Σ_p coarse[n][a][p] · fine[n][b][s·p + k − pad]` in f64, `[a][b][kd][kh][kw]`.
    fn naive_weight_grad(
        coarse: &[f32],
        [n, a, dc, hc, wc]: Dims5,
        fine: &[f32],
        [_, b, df, hf, wf]: Dims5,
        k: [usize; 3],
        s: [usize; 3],
        p: [usize; 3],
    ) -> Vec<f32> {
        let taps = k[0] * k[1] * k[2];
        let mut out = vec![0.0f64; a * b * taps];
        for (i, ai, bi) in (0..n).flat_map(|i| (0..a).flat_map(move |ai| (0..b).map(move |bi| (i, ai, bi)))) {
            for (z, y, x) in (0..dc).flat_map(|z| (0..hc).flat_map(move |y| (0..wc).map(move |x| (z, y, x))))
            {
                let cv = f64::from(coarse[(((i * a + ai) * dc + z) * hc + y) * wc + x]);
                for t in 0..taps {
                    let (kd, kh, kw) = (t / (k[1] * k[2]), t / k[2] % k[1], t % k[2]);
                    let at = |sp: usize, kk: usize, pp: usize, len: usize| {
                        (sp + kk).checked_sub(pp).filter(|&q| q < len)
                    };
                    let (Some(fz), Some(fy), Some(fx)) =
                        (at(s[0] * z, kd, p[0], df), at(s[1] * y, kh, p[1], hf), at(s[2] * x, kw, p[2], wf))
                    else {
                        continue;
                    };
                    let fvv = f64::from(fine[(((i * b + bi) * df + fz) * hf + fy) * wf + fx]);
                    out[(ai * b + bi) * taps + t] += cv * fvv;
                }
            }
        }
        out.into_iter().map(|v| v as f32).collect()
    }

    #[test]
    fn weight_grad_matches_naive() {
        // (coarse dims, fine dims, kernel, stride, pad): conv3d stride 1 and 2, the 2× transposed
        // conv (coarse = its input), a 5×5 stride-2 conv2d, and channel counts the kernel lacks.
        let cases = [
            ([2, 16, 3, 4, 5], [2, 16, 3, 4, 5], [3, 3, 3], [1; 3], [1; 3]),
            ([1, 32, 2, 3, 4], [1, 16, 4, 6, 8], [3, 3, 3], [2; 3], [1; 3]),
            ([2, 16, 2, 3, 4], [2, 16, 4, 6, 8], [3, 3, 3], [2; 3], [1; 3]),
            ([1, 16, 1, 5, 6], [1, 32, 1, 9, 11], [1, 5, 5], [1, 2, 2], [0, 2, 2]),
            ([1, 16, 2, 3, 4], [1, 3, 2, 3, 4], [3, 3, 3], [1; 3], [1; 3]),
            ([1, 8, 2, 3, 4], [1, 64, 2, 3, 4], [3, 3, 3], [1; 3], [1; 3]),
            ([1, 4, 2, 3, 4], [1, 128, 2, 3, 4], [3, 3, 3], [1; 3], [1; 3]),
            ([1, 16, 2, 3, 4], [1, 48, 2, 3, 4], [3, 3, 3], [1; 3], [1; 3]),
        ];
        for isa in [Isa::detect(), Isa::portable()] {
            for (i, &(cd, fd, k, st, pd)) in cases.iter().enumerate() {
                let coarse = values(cd.iter().product(), 20 + i as u64);
                let fine = values(fd.iter().product(), 40 + i as u64);
                let got =
                    weight_grad(isa, &coarse, cd, &fine, fd, ConvGeometry { kernel: k, stride: st, pad: pd });
                if !crate::simd::wgrad_supported(isa, cd[1], fd[1]) {
                    assert!(got.is_none(), "case {i} on {isa:?} is not covered");
                    continue;
                }
                let got = got.unwrap_or_else(|| panic!("case {i} on {isa:?} is covered"));
                let want = naive_weight_grad(&coarse, cd, &fine, fd, k, st, pd);
                assert!(max_err(&got, &want) < 1e-3, "case {i} on {isa:?}: {}", max_err(&got, &want));
            }
        }
    }

    #[test]
    fn mismatched_shapes_are_errors() {
        let isa = Isa::detect();
        let x = values(2 * 3 * 4 * 4 * 4, 1);
        assert!(conv(
            isa,
            &x,
            [2, 3, 4, 4, 4],
            &BatchConv {
                weight: &[0.0; 10],
                weight_dims: [5, 3, 3, 3, 3],
                bias: None,
                stride_d: 1,
                stride_hw: 1,
                pad_d: 1,
                pad_hw: 1,
                elu: false
            }
        )
        .is_err());
        assert!(deconv2x(isa, &x, [2, 3, 4, 4, 4], &[0.0; 10], 3, None, false).is_err());
    }
}
