//! The soft-argmax readout: disparity as the expectation over the upsampled cost, and the
//! probability mass of the readout's window (the network's confidence), in one pass.

use rayon::prelude::*;
use stereodnn_core::Readout;

use crate::simd::{self, Isa, Level, Simd};

/// Disparity from the upsampled cost `[planes][height][width]` (its shape given as that triple) by
/// `readout` into `out`: the expectation `Σ d · e^{−cost[d]} / Σ e^{−cost[d]}` over all planes
/// ([`Readout::Full`]), or over the planes within the radius of the first plane of least cost
/// ([`Readout::Peak`]). Max-subtracted, so stable for any cost.
///
/// Into `mass`, the probability mass that the softmax of `−cost` puts inside that window: the
/// network's confidence in the disparity read there (1 when one surface explains the cost, about ½
/// when two do; 1 everywhere with [`Readout::Full`]). It shares the pass because it needs the same
/// least-cost plane and exponentials, plus one sum over every plane.
pub fn soft_argmax(
    isa: Isa,
    readout: Readout,
    cost: &[f32],
    (planes, height, width): (usize, usize, usize),
    out: &mut [f32],
    mass: &mut [f32],
) {
    let hw = height * width;
    assert!(cost.len() >= planes * hw && out.len() >= hw && mass.len() >= hw, "soft_argmax: sizes");
    // Full is the window that holds every plane, so both readouts share one kernel.
    let radius = readout.window_radius_px(planes);
    let rows = CostRows { cost, planes, radius, hw };
    out[..hw].par_chunks_mut(width).zip(mass[..hw].par_chunks_mut(width)).enumerate().for_each(
        |(y, (row, mass_row))| match isa.level() {
            // SAFETY: `isa` is a detected token: this CPU has AVX-512F and FMA.
            #[cfg(target_arch = "x86_64")]
            Level::Avx512 => unsafe { soft_argmax_row_avx512(&rows, y * width, row, mass_row) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `isa` is a detected token: this CPU has AVX2 and FMA.
            Level::Avx2 => unsafe { soft_argmax_row_avx2(&rows, y * width, row, mass_row) },
            // SAFETY: the portable vector needs no instruction set.
            _ => unsafe { soft_argmax_row::<simd::Portable>(&rows, y * width, row, mass_row) },
        },
    );
}

/// The upsampled cost `[planes][H·W]` and the readout's window radius (≥ planes: every plane).
struct CostRows<'a> {
    cost: &'a [f32],
    planes: usize,
    radius: usize,
    hw: usize,
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
unsafe fn soft_argmax_row_avx512(rows: &CostRows, start: usize, row: &mut [f32], mass: &mut [f32]) {
    // SAFETY: AVX-512F and FMA are enabled in this function; the caller upholds the rest.
    unsafe { soft_argmax_row::<simd::x86::Avx512>(rows, start, row, mass) }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn soft_argmax_row_avx2(rows: &CostRows, start: usize, row: &mut [f32], mass: &mut [f32]) {
    // SAFETY: AVX2 and FMA are enabled in this function; the caller upholds the rest.
    unsafe { soft_argmax_row::<simd::x86::Avx2>(rows, start, row, mass) }
}

/// One row of [`soft_argmax`]: pixels `start .. start + row.len()` of every plane.
#[inline(always)]
unsafe fn soft_argmax_row<S: Simd>(rows: &CostRows, start: usize, row: &mut [f32], mass: &mut [f32]) {
    // SAFETY: the caller enables `S` and passes a row of the cost's pixels: every read
    // `c + d·hw + x` (`d < planes`, `x < row.len()`, `start + row.len() ≤ hw`) is inside `cost`,
    // which `soft_argmax` checked holds `planes · hw` floats; the stores go to 16-float arrays.
    unsafe {
        let CostRows { cost, planes, radius, hw } = *rows;
        let n = row.len();
        let body = n - n % S::LANES;
        let c = cost.as_ptr().add(start);
        // Plane d is in the window of peak k when r + ½ − |d − k| > 0 (all integers, so no rounding).
        let reach = radius as f32 + 0.5;
        let mut x = 0;
        while x < body {
            let mut m = S::load(c.add(x));
            let mut k = S::zero();
            for d in 1..planes {
                let v = S::load(c.add(d * hw + x));
                // Strictly less: the first plane of least cost wins a tie.
                k = S::select_pos(S::add(m, S::mul(v, S::splat(-1.0))), S::splat(d as f32), k);
                m = S::min(m, v);
            }
            let (mut s, mut t, mut all) = (S::zero(), S::zero(), S::zero());
            for d in 0..planes {
                let dv = S::splat(d as f32);
                let off = S::add(dv, S::mul(k, S::splat(-1.0)));
                let dist = S::max(off, S::mul(off, S::splat(-1.0)));
                let inside = S::add(S::splat(reach), S::mul(dist, S::splat(-1.0)));
                // exp(−cost + min) ≤ 1
                let e = simd::exp_v::<S>(S::fmadd(S::load(c.add(d * hw + x)), S::splat(-1.0), m));
                all = S::add(all, e);
                let e = S::select_pos(inside, e, S::zero());
                s = S::add(s, e);
                t = S::fmadd(e, dv, t);
            }
            let mut sv = [0.0f32; 16];
            let mut tv = [0.0f32; 16];
            let mut av = [0.0f32; 16];
            S::store(sv.as_mut_ptr(), s);
            S::store(tv.as_mut_ptr(), t);
            S::store(av.as_mut_ptr(), all);
            for i in 0..S::LANES {
                row[x + i] = tv[i] / sv[i];
                mass[x + i] = sv[i] / av[i];
            }
            x += S::LANES;
        }
        for (x, (out, mass)) in row.iter_mut().zip(mass.iter_mut()).enumerate().skip(body) {
            let at = |d: usize| *c.add(d * hw + x);
            let mut k = 0;
            for d in 1..planes {
                if at(d) < at(k) {
                    k = d;
                }
            }
            let m = at(k);
            let (mut s, mut t, mut all) = (0.0f32, 0.0f32, 0.0f32);
            for d in 0..planes {
                let e = simd::exp_neg(m - at(d));
                all += e;
                if d.abs_diff(k) <= radius {
                    s += e;
                    t += d as f32 * e;
                }
            }
            *out = t / s;
            *mass = s / all;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference;
    use crate::testutil::{max_abs_diff, rand_vec};

    /// A random cost volume of `len` values in `scale` times `rand_vec`'s range.
    fn scaled_cost(len: usize, seed: u64, scale: f32) -> Vec<f32> {
        rand_vec(len, seed).into_iter().map(|v| v * scale).collect()
    }

    #[test]
    fn soft_argmax_mass_matches_its_definition() {
        // 21 pixels a row: a SIMD body and a scalar tail for every ISA.
        let (d, h, w) = (9, 3, 21);
        let mut cost = scaled_cost(d * h * w, 52, 6.0);
        cost[7] = 1e4; // huge costs must not overflow
        let mut disparity = vec![0.0; h * w];
        let mut mass = vec![0.0; h * w];
        for isa in Isa::available() {
            for radius_px in [0, 1, 3, 20] {
                soft_argmax(isa, Readout::Peak { radius_px }, &cost, (d, h, w), &mut disparity, &mut mass);
                for (p, &got) in mass.iter().enumerate() {
                    let at = |i: usize| cost[i * h * w + p] as f64;
                    let k = (0..d).fold(0, |k, i| if at(i) < at(k) { i } else { k });
                    let e = |i: usize| (at(k) - at(i)).exp();
                    let inside: f64 = (0..d).filter(|i| i.abs_diff(k) <= radius_px).map(e).sum();
                    let want = inside / (0..d).map(e).sum::<f64>();
                    assert!(
                        (got as f64 - want).abs() < 1e-4,
                        "{isa:?} radius {radius_px}, pixel {p}: {got} vs {want}"
                    );
                }
            }
            soft_argmax(isa, Readout::Full, &cost, (d, h, w), &mut disparity, &mut mass);
            assert!(mass.iter().all(|&m| (m - 1.0).abs() < 1e-6), "{isa:?}");
        }
    }

    #[test]
    fn soft_argmax_matches_reference_and_is_stable() {
        let (d, h, w) = (9, 3, 21);
        let mut cost = scaled_cost(d * h * w, 51, 30.0);
        cost[5] = 1e4; // huge costs must not overflow
        cost[h * w + 5] = -1e4;
        for isa in Isa::available() {
            let mut out = vec![0.0; h * w];
            let mut mass = vec![0.0; h * w];
            soft_argmax(isa, Readout::Full, &cost, (d, h, w), &mut out, &mut mass);
            let want = reference::soft_argmax(&cost, d, h, w);
            assert!(max_abs_diff(&out, &want) < 1e-4, "{isa:?}");
            assert!((out[5] - 1.0).abs() < 1e-4);
            for radius_px in [0, 1, 3, 8, 20] {
                soft_argmax(isa, Readout::Peak { radius_px }, &cost, (d, h, w), &mut out, &mut mass);
                let want = reference::soft_argmax_peak(&cost, d, h, w, radius_px);
                assert!(max_abs_diff(&out, &want) < 1e-4, "{isa:?} radius {radius_px}");
            }
        }
    }

    #[test]
    fn the_peak_readout_keeps_one_mode_where_the_full_one_averages_two() {
        // Every pixel of two rows (one full SIMD body and a scalar tail): a sharp mode at plane 10
        // (60 %) and one at plane 40 (40 %), as at an object's edge, plus a tie between two planes.
        let (d, h, w) = (48, 2, 19);
        let mut cost = vec![20.0f32; d * h * w];
        for p in 0..h * w {
            cost[10 * h * w + p] = -(0.6f32).ln();
            cost[40 * h * w + p] = -(0.4f32).ln();
        }
        let tie = 7;
        cost[10 * h * w + tie] = 0.0;
        cost[40 * h * w + tie] = 0.0;
        for isa in Isa::available() {
            let mut full = vec![0.0; h * w];
            let mut peak = vec![0.0; h * w];
            let mut mass = vec![0.0; h * w];
            soft_argmax(isa, Readout::Full, &cost, (d, h, w), &mut full, &mut mass);
            soft_argmax(isa, Readout::Peak { radius_px: 6 }, &cost, (d, h, w), &mut peak, &mut mass);
            for p in (0..h * w).filter(|&p| p != tie) {
                assert!((full[p] - 22.0).abs() < 0.01, "{isa:?}: full {} at {p}", full[p]);
                assert!((peak[p] - 10.0).abs() < 0.01, "{isa:?}: peak {} at {p}", peak[p]);
            }
            assert!(
                (peak[tie] - 10.0).abs() < 0.01,
                "{isa:?}: a tie goes to the first plane, got {}",
                peak[tie]
            );
        }
    }
}
