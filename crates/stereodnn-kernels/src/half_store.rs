//! Activations stored at half precision (IEEE binary16) between the passes that write and read
//! them: half the memory of f32 for a relative rounding of at most 2⁻¹¹ (4.9 · 10⁻⁴).
//!
//! Every form rounds the same way (to nearest, ties to even, after clamping to ±65504, the
//! largest finite half, so a large activation never becomes infinite), so packing is
//! deterministic across instruction sets: the AVX-512 and AVX2 forms use the F16C conversions
//! (which [`Isa`]'s detection requires), the portable one the `half` crate's.
//!
//! The runtime keeps the full-size 3D level's skip connection this way (`stereodnn-runtime`'s
//! engine docs): at 32 channels it is the largest buffer of an inference.

use crate::simd::Level;
use crate::Isa;

/// The largest finite binary16 value.
pub const HALF_MAX: f32 = 65504.0;

/// `dst[i]` = `src[i]` rounded to binary16 (bits), after clamping to ±[`HALF_MAX`]; NaN stays NaN.
///
/// Panics if the lengths differ.
pub fn pack(isa: Isa, src: &[f32], dst: &mut [u16]) {
    assert_eq!(src.len(), dst.len(), "half_store::pack: {} floats into {} halves", src.len(), dst.len());
    match isa.level() {
        // SAFETY: an `Isa` of these levels is only handed out on CPUs with AVX-512F / AVX2 and F16C.
        #[cfg(target_arch = "x86_64")]
        Level::Avx512 => unsafe { x86::pack_avx512(src, dst) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        Level::Avx2 => unsafe { x86::pack_avx2(src, dst) },
        _ => pack_portable(src, dst),
    }
}

/// `dst[i]` = the binary16 `src[i]` as f32 (exact).
///
/// Panics if the lengths differ.
pub fn unpack(isa: Isa, src: &[u16], dst: &mut [f32]) {
    assert_eq!(src.len(), dst.len(), "half_store::unpack: {} halves into {} floats", src.len(), dst.len());
    match isa.level() {
        // SAFETY: as in `pack`.
        #[cfg(target_arch = "x86_64")]
        Level::Avx512 => unsafe { x86::unpack_avx512(src, dst) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as in `pack`.
        Level::Avx2 => unsafe { x86::unpack_avx2(src, dst) },
        _ => unpack_portable(src, dst),
    }
}

/// Each value replaced by what [`pack`] then [`unpack`] give back: for a buffer that is read
/// where, in other plans, a packed copy is read, so that every plan computes the same bits.
pub fn round_trip(isa: Isa, values: &mut [f32]) {
    let mut bits = [0u16; 256];
    for chunk in values.chunks_mut(bits.len()) {
        let bits = &mut bits[..chunk.len()];
        pack(isa, chunk, bits);
        unpack(isa, bits, chunk);
    }
}

fn pack_portable(src: &[f32], dst: &mut [u16]) {
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = half::f16::from_f32(s.clamp(-HALF_MAX, HALF_MAX)).to_bits();
    }
}

fn unpack_portable(src: &[u16], dst: &mut [f32]) {
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = half::f16::from_bits(s).to_f32();
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    /// Round to nearest even (F16C's immediate has the rounding bits only).
    const ROUND: i32 = _MM_FROUND_TO_NEAREST_INT;
    /// The same, exceptions suppressed (AVX-512's form takes the flag).
    const ROUND_SAE: i32 = _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC;

    #[target_feature(enable = "avx512f,f16c")]
    pub(super) fn pack_avx512(src: &[f32], dst: &mut [u16]) {
        let (lo, hi) = (_mm512_set1_ps(-super::HALF_MAX), _mm512_set1_ps(super::HALF_MAX));
        let mut s = src.chunks_exact(16);
        let mut d = dst.chunks_exact_mut(16);
        for (s, d) in (&mut s).zip(&mut d) {
            // SAFETY: both chunks hold 16 elements; unaligned loads and stores.
            unsafe {
                let v = _mm512_loadu_ps(s.as_ptr());
                // min/max return their second operand for a NaN first one: NaN passes through.
                let v = _mm512_max_ps(lo, _mm512_min_ps(hi, v));
                let h = _mm512_cvtps_ph::<ROUND_SAE>(v);
                _mm256_storeu_si256(d.as_mut_ptr().cast(), h);
            }
        }
        pack_avx2(s.remainder(), d.into_remainder());
    }

    #[target_feature(enable = "avx2,f16c")]
    pub(super) fn pack_avx2(src: &[f32], dst: &mut [u16]) {
        let (lo, hi) = (_mm256_set1_ps(-super::HALF_MAX), _mm256_set1_ps(super::HALF_MAX));
        let mut s = src.chunks_exact(8);
        let mut d = dst.chunks_exact_mut(8);
        for (s, d) in (&mut s).zip(&mut d) {
            // SAFETY: both chunks hold 8 elements; unaligned loads and stores.
            unsafe {
                let v = _mm256_loadu_ps(s.as_ptr());
                let v = _mm256_max_ps(lo, _mm256_min_ps(hi, v));
                let h = _mm256_cvtps_ph::<ROUND>(v);
                _mm_storeu_si128(d.as_mut_ptr().cast(), h);
            }
        }
        super::pack_portable(s.remainder(), d.into_remainder());
    }

    #[target_feature(enable = "avx512f,f16c")]
    pub(super) fn unpack_avx512(src: &[u16], dst: &mut [f32]) {
        let mut s = src.chunks_exact(16);
        let mut d = dst.chunks_exact_mut(16);
        for (s, d) in (&mut s).zip(&mut d) {
            // SAFETY: both chunks hold 16 elements; unaligned loads and stores.
            unsafe {
                let h = _mm256_loadu_si256(s.as_ptr().cast());
                _mm512_storeu_ps(d.as_mut_ptr(), _mm512_cvtph_ps(h));
            }
        }
        unpack_avx2(s.remainder(), d.into_remainder());
    }

    #[target_feature(enable = "avx2,f16c")]
    pub(super) fn unpack_avx2(src: &[u16], dst: &mut [f32]) {
        let mut s = src.chunks_exact(8);
        let mut d = dst.chunks_exact_mut(8);
        for (s, d) in (&mut s).zip(&mut d) {
            // SAFETY: both chunks hold 8 elements; unaligned loads and stores.
            unsafe {
                let h = _mm_loadu_si128(s.as_ptr().cast());
                _mm256_storeu_ps(d.as_mut_ptr(), _mm256_cvtph_ps(h));
            }
        }
        super::unpack_portable(s.remainder(), d.into_remainder());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The binary16 nearest to `x` (ties to even), found by search over every finite half: the
    /// definition, independent of any conversion routine.
    fn nearest_half(x: f32) -> u16 {
        let x = x.clamp(-HALF_MAX, HALF_MAX) as f64;
        let mut best = (f64::INFINITY, 0u16);
        for bits in 0..=u16::MAX {
            let v = half::f16::from_bits(bits);
            // A zero of the other sign is never the nearest.
            if !v.is_finite() || (v.to_f64() == 0.0 && v.is_sign_negative() != x.is_sign_negative()) {
                continue;
            }
            let err = (v.to_f64() - x).abs();
            // Ties: the even significand (last bit 0).
            if err < best.0 || (err == best.0 && bits & 1 == 0) {
                best = (err, bits);
            }
        }
        best.1
    }

    fn samples() -> Vec<f32> {
        let mut v = vec![
            0.0,
            -0.0,
            1.0,
            -1.0,
            HALF_MAX,
            -HALF_MAX,
            65519.0, // rounds down to HALF_MAX
            65520.0, // would round to infinity unclamped
            1e9,
            -1e9,
            f32::INFINITY,
            f32::NEG_INFINITY,
            6.1e-5,               // near the smallest normal half
            2f32.powi(-24),       // the smallest subnormal half
            2f32.powi(-25),       // half of it: a tie, to even (zero)
            3.0 * 2f32.powi(-25), // a tie between the two smallest: to even (2⁻²³)
            1e-12,
            1.0 + 1.0 / 2048.0, // a tie between 1 and 1 + 2⁻¹⁰: to even (1)
            1.0 + 3.0 / 2048.0, // a tie: to even (1 + 2⁻⁹)
        ];
        let mut state = 0x2545_f491_u32;
        for _ in 0..2000 {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            let e = (state % 40) as i32 - 28;
            let m = (state >> 8) as f32 / (1u32 << 24) as f32;
            let sign = if state & 1 == 0 { 1.0 } else { -1.0 };
            v.push(sign * (1.0 + m) * 2f32.powi(e));
        }
        v
    }

    #[test]
    fn every_form_rounds_to_the_nearest_half_with_ties_to_even() {
        let xs = samples();
        // The exhaustive search is slow: check it on a spread of the samples.
        let expected: Vec<u16> = xs.iter().step_by(7).map(|&x| nearest_half(x)).collect();
        for isa in Isa::available() {
            // Odd lengths and offsets reach every vector form's remainder.
            for skip in [0, 1, 5] {
                let xs = &xs[skip..];
                let mut bits = vec![0u16; xs.len()];
                pack(isa, xs, &mut bits);
                for (i, &b) in bits.iter().enumerate() {
                    if (i + skip) % 7 == 0 {
                        let e = expected[(i + skip) / 7];
                        assert_eq!(b, e, "{isa:?}: {} → {b:#06x}, nearest {e:#06x}", xs[i]);
                    }
                }
                let mut back = vec![0f32; xs.len()];
                unpack(isa, &bits, &mut back);
                for (&x, &y) in xs.iter().zip(&back) {
                    let x = x.clamp(-HALF_MAX, HALF_MAX);
                    assert!(y.is_finite(), "{isa:?}: {x} came back as {y}");
                    // Relative 2⁻¹¹ for normal halves, absolute 2⁻²⁵ below them.
                    assert!((y - x).abs() <= (x.abs() / 2048.0).max(2f32.powi(-25)), "{isa:?}: {x} → {y}");
                }
            }
        }
    }

    #[test]
    fn every_form_packs_the_same_bits_and_keeps_nan() {
        let mut xs = samples();
        xs.push(f32::NAN);
        let mut want = vec![0u16; xs.len()];
        pack_portable(&xs, &mut want);
        assert!(half::f16::from_bits(*want.last().unwrap()).is_nan());
        for isa in Isa::available() {
            let mut bits = vec![0u16; xs.len()];
            pack(isa, &xs, &mut bits);
            let n = xs.len() - 1;
            assert_eq!(bits[..n], want[..n], "{isa:?}");
            assert!(half::f16::from_bits(bits[n]).is_nan(), "{isa:?}: NaN lost");
            let mut a = vec![0f32; n];
            let mut b = vec![0f32; n];
            unpack(isa, &bits[..n], &mut a);
            unpack_portable(&want[..n], &mut b);
            assert_eq!(
                a.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                b.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
            );
        }
    }

    #[test]
    fn round_trip_is_pack_then_unpack() {
        let xs = samples();
        for isa in Isa::available() {
            let mut bits = vec![0u16; xs.len()];
            let mut want = vec![0f32; xs.len()];
            pack(isa, &xs, &mut bits);
            unpack(isa, &bits, &mut want);
            let mut got = xs.clone();
            round_trip(isa, &mut got);
            assert_eq!(got, want, "{isa:?}");
            // Rounding again changes nothing.
            round_trip(isa, &mut got);
            assert_eq!(got, want, "{isa:?}: not idempotent");
        }
    }
}
