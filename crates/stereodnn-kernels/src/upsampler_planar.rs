//! The upsampler (the transposed 3D convolution `ci → 1`, 3×3×3, stride 2, padding 1, output
//! padding 1) and its input gradient on planar batches `[n][c][d][h][w]`, for the training step.
//!
//! [`crate::ncdhw::deconv2x`] copies its input channels-last and blocks the output channels into
//! vectors: with one output channel that wastes all lanes but one, and the training step fell back
//! to Burn's generic kernel for this layer, the largest of the network (its output is the full-size
//! cost volume). Here both directions stay planar and vectorise along a row instead:
//!
//! - forward, per output plane `oz`: for each of its input planes `z = (oz + 1 − kd) / 2` and
//!   each input row, the products `Σ_ci w[ci][kd][ky][kx] · x[ci][z][y][·]` of the three `kx`
//!   taps along the row, interleaved into the output row `2y + ky − 1` (column `2x + kx − 1`);
//! - input gradient, per input plane `z`: `gx[ci][z][y][x] = Σ_taps w[ci][tap] · g[2z + kd −
//!   1][2y + ky − 1][2x + kx − 1]`, each gradient row split once into its even and odd columns.
//!
//! Each output element sums its terms in a fixed loop order, whatever the thread count, so the
//! results are reproducible. Work: `27 · ci` multiply-adds per input position in each direction.

use rayon::prelude::*;

use crate::conv::SyncPtr;
use crate::ncdhw::Dims5;
use crate::simd::{Isa, Level};
use crate::KernelError;

/// Checks `x` against `xd` (`c` channels) and the weight against `[ci][1][3][3][3]`.
fn check(what: &str, len: usize, xd: Dims5, weight: &[f32], ci: usize) -> Result<(), KernelError> {
    let [_, _, d, h, w] = xd;
    if len != xd.iter().product::<usize>() || weight.len() != ci * 27 || d * h * w == 0 {
        return Err(KernelError::Shape {
            what: what.to_string(),
            expected: format!("weight [{ci},1,3,3,3], a non-empty input of {xd:?}"),
            got: format!("{len} input values, weight {} values", weight.len()),
        });
    }
    Ok(())
}

/// The weight `[ci][1][3][3][3]` regrouped as `[kd][ci]` of the nine `(ky, kx)` taps, so that
/// a channel's taps of one input plane are one array.
fn per_plane_taps(weight: &[f32], ci: usize) -> Vec<[f32; 9]> {
    let mut out = vec![[0.0; 9]; 3 * ci];
    for kd in 0..3 {
        for c in 0..ci {
            out[kd * ci + c].copy_from_slice(&weight[c * 27 + kd * 9..][..9]);
        }
    }
    out
}

/// `out[t][x] = Σ_c taps[c][t] · rows[c][x]` for the `T` taps at once, `x < w` (`out` is `T`
/// rows of `w`): each input value is loaded once for all taps, the sums held in registers a
/// block of columns at a time, channels in order.
#[inline(always)]
fn tap_products<const T: usize, const B: usize>(
    rows: impl Fn(usize) -> usize,
    x: &[f32],
    taps: &[[f32; T]],
    w: usize,
    out: &mut [f32],
) {
    let mut x0 = 0;
    while x0 < w {
        let width = B.min(w - x0);
        let mut acc = [[0.0f32; B]; T];
        for (c, wc) in taps.iter().enumerate() {
            let row = &x[rows(c) + x0..][..width];
            // A whole block is read in place; only the row's last, partial block is copied.
            let mut tail = [0.0f32; B];
            let v: &[f32; B] = match row.try_into() {
                Ok(v) => v,
                Err(_) => {
                    tail[..width].copy_from_slice(row);
                    &tail
                }
            };
            for t in 0..T {
                for l in 0..B {
                    acc[t][l] += wc[t] * v[l];
                }
            }
        }
        for t in 0..T {
            out[t * w + x0..][..width].copy_from_slice(&acc[t][..width]);
        }
        x0 += width;
    }
}

/// One output plane `oz` of [`forward`] for one batch item `x` (`[ci][d][h][w]`), added into
/// `y_plane` (`2h × 2w`, holding the bias); `q` is scratch of `9 · w`.
#[inline(always)]
fn forward_plane<const B: usize>(
    x: &[f32],
    [ci, d, h, w]: [usize; 4],
    taps: &[[f32; 9]],
    oz: usize,
    y_plane: &mut [f32],
    q: &mut [f32],
) {
    let (oh, ow) = (2 * h, 2 * w);
    for kd in 0..3 {
        // Output plane oz = 2z + kd − 1 reads input plane z where that is whole and inside.
        let z2 = oz + 1;
        if z2 < kd || !(z2 - kd).is_multiple_of(2) || (z2 - kd) / 2 >= d {
            continue;
        }
        let z = (z2 - kd) / 2;
        let nine = &taps[kd * ci..(kd + 1) * ci];
        for y in 0..h {
            // q[ky · 3 + kx][x]: the row's products for the plane's nine taps.
            tap_products::<9, B>(|c| ((c * d + z) * h + y) * w, x, nine, w, q);
            for ky in 0..3 {
                let oy = 2 * y + ky;
                if oy == 0 || oy > oh {
                    continue;
                }
                let out_row = &mut y_plane[(oy - 1) * ow..oy * ow];
                let [p0, p1, p2] = [0, 1, 2].map(|kx| &q[(ky * 3 + kx) * w..][..w]);
                // Column 2x + kx − 1: even columns take kx = 1 of x, odd columns 2x + 1 take
                // kx = 2 of x and kx = 0 of x + 1.
                for xx in 0..w {
                    out_row[2 * xx] += p1[xx];
                    let odd = if xx + 1 < w { p2[xx] + p0[xx + 1] } else { p2[xx] };
                    out_row[2 * xx + 1] += odd;
                }
            }
        }
    }
}

/// `$avx512` and `$avx2`: `$generic` compiled for AVX-512F (register blocks of 16 columns) and
/// for AVX2 (8), the one feature each is compiled for.
macro_rules! isa_forms {
    ($generic:ident => $avx512:ident, $avx2:ident ($($arg:ident: $ty:ty),*)) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx512f")]
        fn $avx512($($arg: $ty),*) {
            $generic::<16>($($arg),*)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2")]
        fn $avx2($($arg: $ty),*) {
            $generic::<8>($($arg),*)
        }
    };
}

isa_forms!(forward_plane => forward_plane_avx512, forward_plane_avx2 (
    x: &[f32], dims: [usize; 4], taps: &[[f32; 9]], oz: usize, y_plane: &mut [f32], q: &mut [f32]
));

isa_forms!(grad_row => grad_row_avx512, grad_row_avx2 (
    g: &[f32], dims: [usize; 4], weight: &[f32], zy: (usize, usize), gathered: &mut [f32], rows: &mut [f32]
));

/// `y = bias + deconv(x)`: `x` `[n][ci][d][h][w]`, weight `[ci][1][3][3][3]` (PyTorch's layout of
/// a transposed convolution), output `[n][1][2d][2h][2w]`, with `isa`'s vectors (register blocks
/// of 16 columns with AVX-512, 8 with AVX2, 4 portable).
pub fn forward(
    isa: Isa,
    x: &[f32],
    xd: Dims5,
    weight: &[f32],
    bias: f32,
) -> Result<(Vec<f32>, Dims5), KernelError> {
    let [n, ci, d, h, w] = xd;
    check("upsampler_planar::forward", x.len(), xd, weight, ci)?;
    let taps = per_plane_taps(weight, ci);
    let (od, oh, ow) = (2 * d, 2 * h, 2 * w);
    let item = ci * d * h * w;
    let mut out = vec![bias; n * od * oh * ow];
    out.par_chunks_mut(oh * ow).enumerate().for_each_init(
        || vec![0.0f32; 9 * w],
        |q, (plane, y_plane)| {
            let (b, oz) = (plane / od, plane % od);
            let (x, dims) = (&x[b * item..(b + 1) * item], [ci, d, h, w]);
            match isa.level() {
                // SAFETY: an `Isa` of this level proves the CPU has AVX-512F, the one feature the
                // function is compiled for.
                #[cfg(target_arch = "x86_64")]
                Level::Avx512 => unsafe { forward_plane_avx512(x, dims, &taps, oz, y_plane, q) },
                // SAFETY: as above, for AVX2.
                #[cfg(target_arch = "x86_64")]
                Level::Avx2 => unsafe { forward_plane_avx2(x, dims, &taps, oz, y_plane, q) },
                _ => forward_plane::<4>(x, dims, &taps, oz, y_plane, q),
            }
        },
    );
    Ok((out, [n, 1, od, oh, ow]))
}

/// Row `y` of input plane `z` of [`input_grad`] for one batch item (`g`: its `[2d][2h][2w]`
/// output gradient), every channel into `rows` (`ci × w`); `gathered` is scratch of `27 · w`.
#[inline(always)]
fn grad_row<const B: usize>(
    g: &[f32],
    [ci, d, h, w]: [usize; 4],
    weight: &[f32],
    (z, y): (usize, usize),
    gathered: &mut [f32],
    rows: &mut [f32],
) {
    let (od, oh, ow) = (2 * d, 2 * h, 2 * w);
    // gathered[tap][x] = g[2z + kd − 1][2y + ky − 1][2x + kx − 1], 0 outside.
    for kd in 0..3 {
        for ky in 0..3 {
            let (gz, gy) = (2 * z + kd, 2 * y + ky);
            let g0 = (kd * 3 + ky) * 3 * w;
            let (g1, g2) = (g0 + w, g0 + 2 * w);
            if gz == 0 || gz > od || gy == 0 || gy > oh {
                gathered[g0..g0 + 3 * w].fill(0.0);
                continue;
            }
            let row = &g[((gz - 1) * oh + gy - 1) * ow..][..ow];
            gathered[g0] = 0.0;
            for xx in 0..w {
                gathered[g1 + xx] = row[2 * xx];
                gathered[g2 + xx] = row[2 * xx + 1];
                if xx + 1 < w {
                    gathered[g0 + xx + 1] = row[2 * xx + 1];
                }
            }
        }
    }
    // rows[c][x] = Σ_tap weight[c][tap] · gathered[tap][x], taps in order.
    for c in 0..ci {
        let wc = &weight[c * 27..][..27];
        let acc = &mut rows[c * w..][..w];
        let mut x0 = 0;
        while x0 < w {
            let width = B.min(w - x0);
            let mut sum = [0.0f32; B];
            for (t, &wv) in wc.iter().enumerate() {
                let row = &gathered[t * w + x0..][..width];
                let mut tail = [0.0f32; B];
                let src: &[f32; B] = match row.try_into() {
                    Ok(v) => v,
                    Err(_) => {
                        tail[..width].copy_from_slice(row);
                        &tail
                    }
                };
                for l in 0..B {
                    sum[l] += wv * src[l];
                }
            }
            acc[x0..x0 + width].copy_from_slice(&sum[..width]);
            x0 += width;
        }
    }
}

/// The gradient of [`forward`] with respect to its input: `g` `[n][1][2d][2h][2w]` (the output's
/// gradient), weight `[ci][1][3][3][3]`; returns `[n][ci][d][h][w]` for `xd = [n, ci, d, h, w]`.
pub fn input_grad(isa: Isa, g: &[f32], xd: Dims5, weight: &[f32]) -> Result<Vec<f32>, KernelError> {
    let [n, ci, d, h, w] = xd;
    let gd = [n, 1, 2 * d, 2 * h, 2 * w];
    check("upsampler_planar::input_grad", g.len(), gd, weight, ci)?;
    let g_item = 8 * d * h * w;
    let mut out = vec![0.0f32; n * ci * d * h * w];
    let dst = SyncPtr(out.as_mut_ptr());
    (0..n * d).into_par_iter().for_each_init(
        || (vec![0.0f32; 27 * w], vec![0.0f32; ci * w]),
        |(gathered, rows), index| {
            let (b, z) = (index / d, index % d);
            let (g, dims) = (&g[b * g_item..(b + 1) * g_item], [ci, d, h, w]);
            for y in 0..h {
                match isa.level() {
                    // SAFETY: an `Isa` of this level proves the CPU has AVX-512F, the one feature
                    // the function is compiled for.
                    #[cfg(target_arch = "x86_64")]
                    Level::Avx512 => unsafe { grad_row_avx512(g, dims, weight, (z, y), gathered, rows) },
                    // SAFETY: as above, for AVX2.
                    #[cfg(target_arch = "x86_64")]
                    Level::Avx2 => unsafe { grad_row_avx2(g, dims, weight, (z, y), gathered, rows) },
                    _ => grad_row::<4>(g, dims, weight, (z, y), gathered, rows),
                }
                for c in 0..ci {
                    let at = (((b * ci + c) * d + z) * h + y) * w;
                    // SAFETY: `at..at + w` is row y of plane z of channel c of item b, inside
                    // `out` (n·ci·d·h·w floats); task (b, z) is the only one that writes plane z
                    // of item b, and `out` outlives the loop.
                    unsafe { std::ptr::copy_nonoverlapping(rows[c * w..].as_ptr(), dst.get().add(at), w) };
                }
            }
        },
    );
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::{self, splitmix_values};

    /// The input gradient by its definition, f64 sums: `gx[c][i] = Σ_k w[c][k] · g[2i + k − 1]`.
    fn naive_input_grad(g: &[f32], [n, ci, d, h, w]: Dims5, weight: &[f32]) -> Vec<f32> {
        let (od, oh, ow) = (2 * d, 2 * h, 2 * w);
        let mut out = vec![0.0f32; n * ci * d * h * w];
        for b in 0..n {
            for c in 0..ci {
                for z in 0..d {
                    for y in 0..h {
                        for x in 0..w {
                            let mut acc = 0.0f64;
                            for kd in 0..3 {
                                for ky in 0..3 {
                                    for kx in 0..3 {
                                        let (gz, gy, gx) = (2 * z + kd, 2 * y + ky, 2 * x + kx);
                                        if gz == 0 || gz > od || gy == 0 || gy > oh || gx == 0 || gx > ow {
                                            continue;
                                        }
                                        let gv = g[((b * od + gz - 1) * oh + gy - 1) * ow + gx - 1] as f64;
                                        acc += weight[c * 27 + (kd * 3 + ky) * 3 + kx] as f64 * gv;
                                    }
                                }
                            }
                            out[(((b * ci + c) * d + z) * h + y) * w + x] = acc as f32;
                        }
                    }
                }
            }
        }
        out
    }

    fn close(got: &[f32], want: &[f32], what: &str) {
        assert_eq!(got.len(), want.len(), "{what}: length");
        let scale = want.iter().fold(1e-3f32, |m, v| m.max(v.abs()));
        for (i, (g, e)) in got.iter().zip(want).enumerate() {
            assert!((g - e).abs() <= 1e-5 * scale, "{what}: element {i}: {g} against {e}");
        }
    }

    /// Shapes with one-wide axes, odd sizes, a batch of two and channel counts off the vector width.
    const SHAPES: [Dims5; 5] =
        [[1, 1, 1, 1, 1], [1, 3, 2, 3, 5], [2, 16, 3, 4, 7], [1, 5, 1, 6, 1], [1, 9, 4, 1, 17]];

    /// Every shape in every form this CPU runs.
    fn shapes_and_forms() -> impl Iterator<Item = (usize, Dims5, Isa)> {
        SHAPES
            .iter()
            .enumerate()
            .flat_map(|(s, &xd)| Isa::available().into_iter().map(move |isa| (s, xd, isa)))
    }

    #[test]
    fn forward_equals_the_reference_deconvolution() {
        for (s, xd, isa) in shapes_and_forms() {
            let [n, ci, d, h, w] = xd;
            let x = splitmix_values(xd.iter().product(), 10 + s as u64);
            let weight = splitmix_values(ci * 27, 20 + s as u64);
            let bias = 0.25 - s as f32 * 0.1;
            let (got, od) = forward(isa, &x, xd, &weight, bias).unwrap();
            assert_eq!(od, [n, 1, 2 * d, 2 * h, 2 * w]);
            let item = ci * d * h * w;
            let want: Vec<f32> = (0..n)
                .flat_map(|b| reference::deconv3d(&x[b * item..][..item], (ci, d, h, w), &weight, 1, &[bias]))
                .collect();
            close(&got, &want, &format!("forward {isa:?} {xd:?}"));
        }
    }

    #[test]
    fn input_grad_equals_its_definition_and_is_the_adjoint() {
        for (s, xd, isa) in shapes_and_forms() {
            let [n, ci, d, h, w] = xd;
            let g = splitmix_values(n * 8 * d * h * w, 30 + s as u64);
            let weight = splitmix_values(ci * 27, 40 + s as u64);
            let got = input_grad(isa, &g, xd, &weight).unwrap();
            close(&got, &naive_input_grad(&g, xd, &weight), &format!("input grad {isa:?} {xd:?}"));
            // ⟨deconv(x), g⟩ = ⟨x, deconvᵀ(g)⟩ (no bias).
            let x = splitmix_values(xd.iter().product(), 50 + s as u64);
            let (y, _) = forward(isa, &x, xd, &weight, 0.0).unwrap();
            let lhs: f64 = y.iter().zip(&g).map(|(a, b)| *a as f64 * *b as f64).sum();
            let rhs: f64 = x.iter().zip(&got).map(|(a, b)| *a as f64 * *b as f64).sum();
            assert!((lhs - rhs).abs() <= 1e-4 * lhs.abs().max(1.0), "{isa:?} {xd:?}: {lhs} against {rhs}");
        }
    }

    #[test]
    fn wrong_sizes_are_errors() {
        let (weight, isa) = (vec![0.0; 2 * 27], Isa::detect());
        assert!(forward(isa, &[0.0; 7], [1, 2, 1, 1, 4], &weight, 0.0).is_err());
        assert!(forward(isa, &[0.0; 8], [1, 2, 1, 1, 4], &weight[..27], 0.0).is_err());
        assert!(input_grad(isa, &[0.0; 63], [1, 2, 1, 1, 4], &weight).is_err());
        assert!(forward(isa, &[], [1, 2, 0, 1, 4], &weight, 0.0).is_err());
    }
}
