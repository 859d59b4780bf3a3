//! Instruction-set selection and the one register-blocked micro-kernel every convolution uses.
//!
//! The micro-kernel computes an `MR × NR` output tile (`MR` consecutive output positions along x,
//! `NR = NV · LANES` consecutive output channels) as an implicit GEMM: for every kernel tap it reads `k`
//! input channels of `MR` input positions (channels-last, so each position's channels are contiguous) and
//! the matching packed weights `[tap][ci][NR]`, accumulating in registers. Input rows are never copied
//! (no im2col): a tap is just a pointer offset into the padded input volume.
//!
//! The instruction set is chosen once at run time ([`Isa::detect`]): AVX-512 (`MR = 12, NR = 32` or
//! `MR = 24, NR = 16`), AVX2 + FMA (`MR = 6, NR = 16` or `MR = 12, NR = 8`) or a portable fallback that
//! the compiler vectorizes for the baseline target.

use std::sync::OnceLock;

/// The instruction set the kernels run with: a token that only detection hands out, so holding one
/// proves the CPU runs its instructions. Every kernel taking an `Isa` may then use them without
/// further checks (the `unsafe` dispatch relies on it).
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct Isa(Level);

/// The levels, lowest first. Crate-private, and [`Isa`]'s field is private to this module: no
/// `Isa` is built from a level anywhere else.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub(crate) enum Level {
    /// Plain Rust, vectorized by the compiler for the build target.
    Portable,
    /// AVX2 with FMA (8 f32 lanes, 16 registers).
    Avx2,
    /// AVX-512F with FMA (16 f32 lanes, 32 registers).
    Avx512,
}

impl std::fmt::Debug for Isa {
    // The level's name alone (`Avx512`, `Avx2`, `Portable`): the benches' JSON reports it so.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        std::fmt::Debug::fmt(&self.0, f)
    }
}

impl Isa {
    /// The best instruction set of this CPU, detected once. `STEREODNN_ISA=portable|avx2|avx512`
    /// lowers the choice (for tests and comparisons); a request above what the CPU has is ignored.
    pub fn detect() -> Isa {
        static ISA: OnceLock<Isa> = OnceLock::new();
        *ISA.get_or_init(|| {
            let best = detect_cpu();
            match std::env::var("STEREODNN_ISA").ok().as_deref() {
                Some("portable") => Isa::portable(),
                Some("avx2") => Isa::avx2().unwrap_or(best),
                _ => best,
            }
        })
    }

    /// The portable kernels: plain Rust, runnable everywhere.
    pub fn portable() -> Isa {
        Isa(Level::Portable)
    }

    /// AVX2 with FMA (and F16C, which every such CPU has: [`crate::half_store`]), if this CPU
    /// has them.
    pub fn avx2() -> Option<Isa> {
        #[cfg(target_arch = "x86_64")]
        if is_x86_feature_detected!("avx2")
            && is_x86_feature_detected!("fma")
            && is_x86_feature_detected!("f16c")
        {
            return Some(Isa(Level::Avx2));
        }
        None
    }

    /// AVX-512F with FMA (and F16C and AVX2, which some of its kernels use), if this CPU has them.
    pub fn avx512() -> Option<Isa> {
        #[cfg(target_arch = "x86_64")]
        if is_x86_feature_detected!("avx512f")
            && is_x86_feature_detected!("avx2")
            && is_x86_feature_detected!("fma")
            && is_x86_feature_detected!("f16c")
        {
            return Some(Isa(Level::Avx512));
        }
        None
    }

    /// Every instruction set this CPU can run, lowest first (for tests).
    pub fn available() -> Vec<Isa> {
        [Some(Isa::portable()), Isa::avx2(), Isa::avx512()].into_iter().flatten().collect()
    }

    /// The level, for the crate's dispatch.
    pub(crate) fn level(self) -> Level {
        self.0
    }

    /// f32 lanes of one vector register.
    pub fn lanes(self) -> usize {
        match self.0 {
            Level::Avx512 => 16,
            Level::Avx2 | Level::Portable => 8,
        }
    }

    /// Tile shape `(MR, NR)` for an output channel count `co` (NR divides the padded channel count).
    pub(crate) fn tile_for(self, co: usize) -> (usize, usize) {
        let l = self.lanes();
        // Narrow layers (≤ one register of channels) get the tall tile; the rest two registers.
        if co <= l {
            (if self.0 == Level::Portable { 8 } else { 2 * self.mr_wide() }, l)
        } else {
            (self.mr_wide(), 2 * l)
        }
    }

    /// Tile height the row kernel uses for blocks of `nr` channels.
    pub(crate) fn mr_for(self, nr: usize) -> usize {
        if nr <= self.lanes() {
            self.tile_for(nr).0
        } else {
            self.mr_wide()
        }
    }

    fn mr_wide(self) -> usize {
        match self.0 {
            Level::Avx512 => 12,
            Level::Avx2 => 6,
            Level::Portable => 4,
        }
    }

    /// Whether the kernels for `self` use one-register blocks on stride-1, 3-wide convolutions
    /// (the AVX-512 input-reusing tile, see [`tile_kw3`]).
    pub(crate) fn prefers_kw3_blocks(self) -> bool {
        self.0 == Level::Avx512
    }
}

/// The best of [`Isa::avx512`], [`Isa::avx2`] and [`Isa::portable`].
fn detect_cpu() -> Isa {
    Isa::avx512().or_else(Isa::avx2).unwrap_or_else(Isa::portable)
}

/// Vector operations the generic micro-kernel is written against. All functions are `#[inline(always)]`
/// so that they compile with the target features of the (feature-enabled) function they are inlined into.
///
/// Every method is `unsafe`: the caller must run with the implementing type's instructions enabled
/// (inside a `#[target_feature]` function reached through an [`Isa`] of that level), and `load` /
/// `store` need `p` valid for `LANES` floats.
pub(crate) trait Simd {
    type V: Copy;
    const LANES: usize;
    unsafe fn zero() -> Self::V;
    unsafe fn splat(x: f32) -> Self::V;
    unsafe fn load(p: *const f32) -> Self::V;
    unsafe fn store(p: *mut f32, v: Self::V);
    /// `a · b + c`.
    unsafe fn fmadd(a: Self::V, b: Self::V, c: Self::V) -> Self::V;
    unsafe fn add(a: Self::V, b: Self::V) -> Self::V;
    /// `a − b`.
    unsafe fn sub(a: Self::V, b: Self::V) -> Self::V;
    unsafe fn mul(a: Self::V, b: Self::V) -> Self::V;
    unsafe fn min(a: Self::V, b: Self::V) -> Self::V;
    unsafe fn max(a: Self::V, b: Self::V) -> Self::V;
    unsafe fn floor(a: Self::V) -> Self::V;
    /// `2^n` for integral `n` in `[-126, 127]`.
    unsafe fn pow2i(n: Self::V) -> Self::V;
    /// Lane-wise `if c > 0 { a } else { b }`.
    unsafe fn select_pos(c: Self::V, a: Self::V, b: Self::V) -> Self::V;
    /// Writes `2 · LANES` floats from `p`: `even[0], odd[0], even[1], odd[1], …`.
    unsafe fn store_interleaved(p: *mut f32, even: Self::V, odd: Self::V);
}

/// Vector `exp(x)` for `x ≤ 0` (inputs below −87 give ≈ 1e-38 instead of 0), the same arithmetic as
/// the scalar [`exp_neg`].
#[inline(always)]
pub(crate) unsafe fn exp_v<S: Simd>(x: S::V) -> S::V {
    // SAFETY: only `S`'s arithmetic, whose instructions this function's caller has enabled.
    unsafe {
        let xn = S::max(S::min(x, S::zero()), S::splat(-87.0));
        let n = S::floor(S::fmadd(xn, S::splat(std::f32::consts::LOG2_E), S::splat(0.5)));
        let r = S::fmadd(n, S::splat(-0.693_359_4), xn);
        let r = S::fmadd(n, S::splat(2.121_944_4e-4), r);
        let mut p = S::splat(1.987_569_1e-4);
        p = S::fmadd(p, r, S::splat(1.398_199_9e-3));
        p = S::fmadd(p, r, S::splat(8.333_452e-3));
        p = S::fmadd(p, r, S::splat(4.166_579_6e-2));
        p = S::fmadd(p, r, S::splat(0.166_666_66));
        p = S::fmadd(p, r, S::splat(0.5));
        let e = S::add(S::fmadd(S::mul(p, r), r, r), S::splat(1.0));
        S::mul(e, S::pow2i(n))
    }
}

/// Vector ELU (α = 1), the same arithmetic as the scalar [`elu`].
#[inline(always)]
pub(crate) unsafe fn elu_v<S: Simd>(x: S::V) -> S::V {
    // SAFETY: only `S`'s arithmetic, whose instructions this function's caller has enabled.
    unsafe {
        let em1 = S::add(exp_v::<S>(x), S::splat(-1.0));
        S::select_pos(x, x, em1)
    }
}

/// Portable 8-lane vector (an array the compiler vectorizes).
#[derive(Clone, Copy)]
pub(crate) struct Portable;

#[derive(Clone, Copy)]
pub(crate) struct F8([f32; 8]);

impl Simd for Portable {
    type V = F8;
    const LANES: usize = 8;
    #[inline(always)]
    unsafe fn zero() -> F8 {
        F8([0.0; 8])
    }
    #[inline(always)]
    unsafe fn splat(x: f32) -> F8 {
        F8([x; 8])
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> F8 {
        // SAFETY: the trait's contract: `p` is valid for reading 8 floats (unaligned reads are allowed).
        unsafe { F8(std::ptr::read_unaligned(p as *const [f32; 8])) }
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: F8) {
        // SAFETY: the trait's contract: `p` is valid for writing 8 floats (unaligned writes are allowed).
        unsafe { std::ptr::write_unaligned(p as *mut [f32; 8], v.0) }
    }
    #[inline(always)]
    unsafe fn fmadd(a: F8, b: F8, c: F8) -> F8 {
        // SAFETY: the scalar lane needs no instruction set.
        unsafe { F8(std::array::from_fn(|i| Scalar::fmadd(a.0[i], b.0[i], c.0[i]))) }
    }
    #[inline(always)]
    unsafe fn add(a: F8, b: F8) -> F8 {
        // SAFETY: the scalar lane needs no instruction set.
        unsafe { lanes2(a, b, |x, y| Scalar::add(x, y)) }
    }
    #[inline(always)]
    unsafe fn sub(a: F8, b: F8) -> F8 {
        // SAFETY: the scalar lane needs no instruction set.
        unsafe { lanes2(a, b, |x, y| Scalar::sub(x, y)) }
    }
    #[inline(always)]
    unsafe fn mul(a: F8, b: F8) -> F8 {
        // SAFETY: the scalar lane needs no instruction set.
        unsafe { lanes2(a, b, |x, y| Scalar::mul(x, y)) }
    }
    #[inline(always)]
    unsafe fn min(a: F8, b: F8) -> F8 {
        // SAFETY: the scalar lane needs no instruction set.
        unsafe { lanes2(a, b, |x, y| Scalar::min(x, y)) }
    }
    #[inline(always)]
    unsafe fn max(a: F8, b: F8) -> F8 {
        // SAFETY: the scalar lane needs no instruction set.
        unsafe { lanes2(a, b, |x, y| Scalar::max(x, y)) }
    }
    #[inline(always)]
    unsafe fn floor(a: F8) -> F8 {
        // SAFETY: the scalar lane needs no instruction set.
        unsafe { F8(a.0.map(|x| Scalar::floor(x))) }
    }
    #[inline(always)]
    unsafe fn pow2i(n: F8) -> F8 {
        // SAFETY: the scalar lane needs no instruction set.
        unsafe { F8(n.0.map(|x| Scalar::pow2i(x))) }
    }
    #[inline(always)]
    unsafe fn select_pos(c: F8, a: F8, b: F8) -> F8 {
        // SAFETY: the scalar lane needs no instruction set.
        unsafe { F8(std::array::from_fn(|i| Scalar::select_pos(c.0[i], a.0[i], b.0[i]))) }
    }
    #[inline(always)]
    unsafe fn store_interleaved(p: *mut f32, even: F8, odd: F8) {
        // SAFETY: the trait's contract: `p` is valid for writing 16 floats.
        unsafe {
            for i in 0..8 {
                Scalar::store_interleaved(p.add(2 * i), even.0[i], odd.0[i]);
            }
        }
    }
}

/// `f` lane by lane: the portable vector is eight [`Scalar`] lanes, so each operation is written
/// once, in `Scalar`.
#[inline(always)]
fn lanes2(a: F8, b: F8, f: impl Fn(f32, f32) -> f32) -> F8 {
    F8(std::array::from_fn(|i| f(a.0[i], b.0[i])))
}

/// One lane: the scalar form of the vector code, for channel counts off the vector width.
#[derive(Clone, Copy)]
pub(crate) struct Scalar;

impl Simd for Scalar {
    type V = f32;
    const LANES: usize = 1;
    #[inline(always)]
    unsafe fn zero() -> f32 {
        0.0
    }
    #[inline(always)]
    unsafe fn splat(x: f32) -> f32 {
        x
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> f32 {
        // SAFETY: the trait's contract: `p` is valid for reading one float.
        unsafe { p.read_unaligned() }
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: f32) {
        // SAFETY: the trait's contract: `p` is valid for writing one float.
        unsafe { p.write_unaligned(v) }
    }
    #[inline(always)]
    unsafe fn fmadd(a: f32, b: f32, c: f32) -> f32 {
        c + a * b
    }
    #[inline(always)]
    unsafe fn add(a: f32, b: f32) -> f32 {
        a + b
    }
    #[inline(always)]
    unsafe fn sub(a: f32, b: f32) -> f32 {
        a - b
    }
    #[inline(always)]
    unsafe fn mul(a: f32, b: f32) -> f32 {
        a * b
    }
    #[inline(always)]
    unsafe fn min(a: f32, b: f32) -> f32 {
        a.min(b)
    }
    #[inline(always)]
    unsafe fn max(a: f32, b: f32) -> f32 {
        a.max(b)
    }
    #[inline(always)]
    unsafe fn floor(a: f32) -> f32 {
        a.floor()
    }
    #[inline(always)]
    unsafe fn pow2i(n: f32) -> f32 {
        f32::from_bits((((n as i32) + 127) as u32) << 23)
    }
    #[inline(always)]
    unsafe fn select_pos(c: f32, a: f32, b: f32) -> f32 {
        if c > 0.0 {
            a
        } else {
            b
        }
    }
    #[inline(always)]
    unsafe fn store_interleaved(p: *mut f32, even: f32, odd: f32) {
        // SAFETY: the trait's contract: `p` is valid for writing two floats.
        unsafe {
            p.write_unaligned(even);
            p.add(1).write_unaligned(odd);
        }
    }
}

#[cfg(target_arch = "x86_64")]
pub(crate) mod x86 {
    use super::Simd;
    use std::arch::x86_64::*;

    #[derive(Clone, Copy)]
    pub(crate) struct Avx512;

    impl Simd for Avx512 {
        type V = __m512;
        const LANES: usize = 16;
        #[inline(always)]
        unsafe fn zero() -> __m512 {
            // SAFETY: the trait's contract: the caller runs with AVX-512F enabled.
            unsafe { _mm512_setzero_ps() }
        }
        #[inline(always)]
        unsafe fn splat(x: f32) -> __m512 {
            // SAFETY: the trait's contract: the caller runs with AVX-512F enabled.
            unsafe { _mm512_set1_ps(x) }
        }
        #[inline(always)]
        unsafe fn load(p: *const f32) -> __m512 {
            // SAFETY: the trait's contract: the caller runs with AVX-512F enabled and `p` is valid for reading a vector.
            unsafe { _mm512_loadu_ps(p) }
        }
        #[inline(always)]
        unsafe fn store(p: *mut f32, v: __m512) {
            // SAFETY: the trait's contract: the caller runs with AVX-512F enabled and `p` is valid for writing a vector.
            unsafe { _mm512_storeu_ps(p, v) }
        }
        #[inline(always)]
        unsafe fn fmadd(a: __m512, b: __m512, c: __m512) -> __m512 {
            // SAFETY: the trait's contract: the caller runs with AVX-512F enabled.
            unsafe { _mm512_fmadd_ps(a, b, c) }
        }
        #[inline(always)]
        unsafe fn add(a: __m512, b: __m512) -> __m512 {
            // SAFETY: the trait's contract: the caller runs with AVX-512F enabled.
            unsafe { _mm512_add_ps(a, b) }
        }
        #[inline(always)]
        unsafe fn sub(a: __m512, b: __m512) -> __m512 {
            // SAFETY: the trait's contract: the caller runs with AVX-512F enabled.
            unsafe { _mm512_sub_ps(a, b) }
        }
        #[inline(always)]
        unsafe fn mul(a: __m512, b: __m512) -> __m512 {
            // SAFETY: the trait's contract: the caller runs with AVX-512F enabled.
            unsafe { _mm512_mul_ps(a, b) }
        }
        #[inline(always)]
        unsafe fn min(a: __m512, b: __m512) -> __m512 {
            // SAFETY: the trait's contract: the caller runs with AVX-512F enabled.
            unsafe { _mm512_min_ps(a, b) }
        }
        #[inline(always)]
        unsafe fn max(a: __m512, b: __m512) -> __m512 {
            // SAFETY: the trait's contract: the caller runs with AVX-512F enabled.
            unsafe { _mm512_max_ps(a, b) }
        }
        #[inline(always)]
        unsafe fn floor(a: __m512) -> __m512 {
            // SAFETY: the trait's contract: the caller runs with AVX-512F enabled.
            unsafe { _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC }>(a) }
        }
        #[inline(always)]
        unsafe fn pow2i(n: __m512) -> __m512 {
            // SAFETY: the trait's contract: the caller runs with AVX-512F enabled.
            unsafe {
                let i = _mm512_add_epi32(_mm512_cvtps_epi32(n), _mm512_set1_epi32(127));
                _mm512_castsi512_ps(_mm512_slli_epi32::<23>(i))
            }
        }
        #[inline(always)]
        unsafe fn select_pos(c: __m512, a: __m512, b: __m512) -> __m512 {
            // SAFETY: the trait's contract: the caller runs with AVX-512F enabled.
            unsafe {
                let m = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(c, _mm512_setzero_ps());
                _mm512_mask_blend_ps(m, b, a)
            }
        }
        #[inline(always)]
        unsafe fn store_interleaved(p: *mut f32, even: __m512, odd: __m512) {
            // SAFETY: the trait's contract: the caller runs with AVX-512F enabled and `p` is valid
            // for writing two vectors.
            unsafe {
                let lo = _mm512_setr_epi32(0, 16, 1, 17, 2, 18, 3, 19, 4, 20, 5, 21, 6, 22, 7, 23);
                let hi = _mm512_setr_epi32(8, 24, 9, 25, 10, 26, 11, 27, 12, 28, 13, 29, 14, 30, 15, 31);
                _mm512_storeu_ps(p, _mm512_permutex2var_ps(even, lo, odd));
                _mm512_storeu_ps(p.add(16), _mm512_permutex2var_ps(even, hi, odd));
            }
        }
    }

    #[derive(Clone, Copy)]
    pub(crate) struct Avx2;

    impl Simd for Avx2 {
        type V = __m256;
        const LANES: usize = 8;
        #[inline(always)]
        unsafe fn zero() -> __m256 {
            // SAFETY: the trait's contract: the caller runs with AVX2 and FMA enabled.
            unsafe { _mm256_setzero_ps() }
        }
        #[inline(always)]
        unsafe fn splat(x: f32) -> __m256 {
            // SAFETY: the trait's contract: the caller runs with AVX2 and FMA enabled.
            unsafe { _mm256_set1_ps(x) }
        }
        #[inline(always)]
        unsafe fn load(p: *const f32) -> __m256 {
            // SAFETY: the trait's contract: the caller runs with AVX2 and FMA enabled and `p` is valid for reading a vector.
            unsafe { _mm256_loadu_ps(p) }
        }
        #[inline(always)]
        unsafe fn store(p: *mut f32, v: __m256) {
            // SAFETY: the trait's contract: the caller runs with AVX2 and FMA enabled and `p` is valid for writing a vector.
            unsafe { _mm256_storeu_ps(p, v) }
        }
        #[inline(always)]
        unsafe fn fmadd(a: __m256, b: __m256, c: __m256) -> __m256 {
            // SAFETY: the trait's contract: the caller runs with AVX2 and FMA enabled.
            unsafe { _mm256_fmadd_ps(a, b, c) }
        }
        #[inline(always)]
        unsafe fn add(a: __m256, b: __m256) -> __m256 {
            // SAFETY: the trait's contract: the caller runs with AVX2 and FMA enabled.
            unsafe { _mm256_add_ps(a, b) }
        }
        #[inline(always)]
        unsafe fn sub(a: __m256, b: __m256) -> __m256 {
            // SAFETY: the trait's contract: the caller runs with AVX2 and FMA enabled.
            unsafe { _mm256_sub_ps(a, b) }
        }
        #[inline(always)]
        unsafe fn mul(a: __m256, b: __m256) -> __m256 {
            // SAFETY: the trait's contract: the caller runs with AVX2 and FMA enabled.
            unsafe { _mm256_mul_ps(a, b) }
        }
        #[inline(always)]
        unsafe fn min(a: __m256, b: __m256) -> __m256 {
            // SAFETY: the trait's contract: the caller runs with AVX2 and FMA enabled.
            unsafe { _mm256_min_ps(a, b) }
        }
        #[inline(always)]
        unsafe fn max(a: __m256, b: __m256) -> __m256 {
            // SAFETY: the trait's contract: the caller runs with AVX2 and FMA enabled.
            unsafe { _mm256_max_ps(a, b) }
        }
        #[inline(always)]
        unsafe fn floor(a: __m256) -> __m256 {
            // SAFETY: the trait's contract: the caller runs with AVX2 and FMA enabled.
            unsafe { _mm256_floor_ps(a) }
        }
        #[inline(always)]
        unsafe fn pow2i(n: __m256) -> __m256 {
            // SAFETY: the trait's contract: the caller runs with AVX2 and FMA enabled.
            unsafe {
                let i = _mm256_add_epi32(_mm256_cvtps_epi32(n), _mm256_set1_epi32(127));
                _mm256_castsi256_ps(_mm256_slli_epi32::<23>(i))
            }
        }
        #[inline(always)]
        unsafe fn select_pos(c: __m256, a: __m256, b: __m256) -> __m256 {
            // SAFETY: the trait's contract: the caller runs with AVX2 and FMA enabled.
            unsafe {
                let m = _mm256_cmp_ps::<_CMP_GT_OQ>(c, _mm256_setzero_ps());
                _mm256_blendv_ps(b, a, m)
            }
        }
        #[inline(always)]
        unsafe fn store_interleaved(p: *mut f32, even: __m256, odd: __m256) {
            // SAFETY: the trait's contract: the caller runs with AVX2 enabled and `p` is valid for
            // writing two vectors.
            unsafe {
                // Pairs within each 128-bit half: [e0 o0 e1 o1 | e4 o4 e5 o5], [e2 o2 e3 o3 | e6 o6 e7 o7].
                let lo = _mm256_unpacklo_ps(even, odd);
                let hi = _mm256_unpackhi_ps(even, odd);
                _mm256_storeu_ps(p, _mm256_permute2f128_ps::<0x20>(lo, hi));
                _mm256_storeu_ps(p.add(8), _mm256_permute2f128_ps::<0x31>(lo, hi));
            }
        }
    }
}

/// One row of tiles: `n` output positions, all channel blocks of a packed layer.
///
/// Safety contract (checked by the callers in `conv.rs`): for every position `i < n + MR` (tiles may read
/// up to `MR − 1` positions past `n`; buffers carry slack for that) and every tap, `a + i·a_rs + tap + ci`
/// is inside the input allocation; `c + i·c_rs + NR·blocks` is inside the output for `i < n`.
#[derive(Clone, Copy)]
pub(crate) struct RowJob<'a> {
    pub a: *const f32,
    pub a_rs: usize,
    pub taps: &'a [isize],
    pub k: usize,
    /// Packed weights `[block][tap][ci][nr]`.
    pub w: *const f32,
    /// Bias padded to `nr · blocks`.
    pub bias: *const f32,
    pub blocks: usize,
    pub c: *mut f32,
    pub c_rs: usize,
    pub n: usize,
    /// The taps come in triples `(t, t + cs, t + 2·cs)` (kernel width 3, stride 1 along x, with
    /// `a_rs = cs`): a single-register tile then reuses each loaded input for three outputs.
    pub kw3: bool,
}

/// One output tile's operands: input rows from `a` (row stride `a_rs`, the `taps` offsets, `k`
/// channels each), packed weights `w` and bias `bias` of one channel block, output at `c` (row
/// stride `c_rs`). The pointers obey [`RowJob`]'s contract for the tile's rows.
#[derive(Clone, Copy)]
struct Tile<'a> {
    a: *const f32,
    a_rs: usize,
    taps: &'a [isize],
    k: usize,
    w: *const f32,
    bias: *const f32,
    c: *mut f32,
    c_rs: usize,
}

/// Accumulate one `MR × NV·LANES` tile and store it (bias included) at `c` with row stride `c_rs`.
#[inline(always)]
unsafe fn tile<S: Simd, const MR: usize, const NV: usize, const RS: usize>(t: Tile) {
    // SAFETY: `RowJob`'s contract, passed on by `row_generic`: every input row, tap, weight,
    // bias and output address formed below lies inside its allocation; the caller enables `S`.
    unsafe {
        let Tile { a, a_rs, taps, k, w, bias, c, c_rs } = t;
        let nr = NV * S::LANES;
        // A compile-time row stride lets every row be a constant displacement off one base register.
        let a_rs = if RS == 0 { a_rs } else { RS };
        let mut acc = [[S::zero(); NV]; MR];
        for v in 0..NV {
            let b = S::load(bias.add(v * S::LANES));
            for row in acc.iter_mut() {
                row[v] = b;
            }
        }
        let mut wp = w;
        for &off in taps {
            let at = a.offset(off);
            let rows: [*const f32; MR] = std::array::from_fn(|r| at.add(r * a_rs));
            for ci in 0..k {
                let mut wv = [S::zero(); NV];
                for (v, x) in wv.iter_mut().enumerate() {
                    *x = S::load(wp.add(v * S::LANES));
                }
                wp = wp.add(nr);
                for r in 0..MR {
                    let s = S::splat(*rows[r].add(ci));
                    for v in 0..NV {
                        acc[r][v] = S::fmadd(s, wv[v], acc[r][v]);
                    }
                }
            }
        }
        for (r, row) in acc.iter().enumerate() {
            for (v, x) in row.iter().enumerate() {
                S::store(c.add(r * c_rs + v * S::LANES), *x);
            }
        }
    }
}

/// [`tile`] for one register of output channels when the taps come in x-triples (see
/// [`RowJob::kw3`]): input position `p` of a triple feeds output `p` through its first tap, `p − 1`
/// through the second and `p − 2` through the third, so `MR + 2` broadcasts serve `3·MR` FMAs
/// instead of `3·MR` broadcasts (the broadcasts, not the FMAs, bound the plain tile at `NV = 1`).
#[inline(always)]
unsafe fn tile_kw3<S: Simd, const MR: usize, const RS: usize>(t: Tile) {
    // SAFETY: as in `tile`; the taps come in x-triples, so the window's rows `r + 2 < MR + 2`
    // are the input positions a plain tile of the same taps reads.
    unsafe {
        let Tile { a, a_rs, taps, k, w, bias, c, c_rs } = t;
        let nr = S::LANES;
        let a_rs = if RS == 0 { a_rs } else { RS };
        let b = S::load(bias);
        let mut acc = [b; MR];
        for (g, triple) in taps.chunks_exact(3).enumerate() {
            let at = a.offset(triple[0]);
            let wg = w.add(3 * g * k * nr);
            for ci in 0..k {
                let w0 = S::load(wg.add(ci * nr));
                let w1 = S::load(wg.add((k + ci) * nr));
                let w2 = S::load(wg.add((2 * k + ci) * nr));
                // A sliding window over the inputs: output r takes inputs r, r + 1, r + 2.
                let mut s0 = S::splat(*at.add(ci));
                let mut s1 = S::splat(*at.add(a_rs + ci));
                for (r, acc) in acc.iter_mut().enumerate() {
                    let s2 = S::splat(*at.add((r + 2) * a_rs + ci));
                    *acc = S::fmadd(s0, w0, *acc);
                    *acc = S::fmadd(s1, w1, *acc);
                    *acc = S::fmadd(s2, w2, *acc);
                    s0 = s1;
                    s1 = s2;
                }
            }
        }
        for (r, x) in acc.iter().enumerate() {
            S::store(c.add(r * c_rs), *x);
        }
    }
}

#[inline(always)]
unsafe fn row_generic<S: Simd, const MR: usize, const NV: usize, const RS: usize>(job: &RowJob) {
    // SAFETY: the caller enables `S` and upholds `job`'s contract: full tiles read and write
    // positions below `n + MR` on the input side and below `n` on the output side; a partial tile
    // writes `tmp` (`MR · nr ≤ 24 · 32` floats) and only its `m` valid rows are copied out.
    unsafe {
        let nr = NV * S::LANES;
        let per_block = job.taps.len() * job.k * nr;
        // Uninitialised: a zeroed 3 KB array costs a memset per call, and the Winograd GEMMs make
        // one call per transform point and block. A tile writes all its `MR · nr` floats before
        // any is read.
        let mut tmp = std::mem::MaybeUninit::<[f32; 24 * 32]>::uninit();
        let tmp = tmp.as_mut_ptr() as *mut f32;
        debug_assert!(MR * nr <= 24 * 32);
        for b in 0..job.blocks {
            let w = job.w.add(b * per_block);
            let bias = job.bias.add(b * nr);
            let mut x0 = 0;
            while x0 < job.n {
                let m = (job.n - x0).min(MR);
                let a = job.a.add(x0 * job.a_rs);
                let c = job.c.add(x0 * job.c_rs + b * nr);
                // AVX-512 only: with 16 registers (AVX2) the window and the accumulators would spill.
                let kw3 = NV == 1 && S::LANES == 16 && job.kw3;
                let t = Tile { a, a_rs: job.a_rs, taps: job.taps, k: job.k, w, bias, c, c_rs: job.c_rs };
                if m == MR {
                    if kw3 {
                        tile_kw3::<S, MR, RS>(t);
                    } else {
                        tile::<S, MR, NV, RS>(t);
                    }
                } else {
                    // A partial tile goes through a full-size buffer, then its `m` rows are copied.
                    let t = Tile { c: tmp, c_rs: nr, ..t };
                    if kw3 {
                        tile_kw3::<S, MR, RS>(t);
                    } else {
                        tile::<S, MR, NV, RS>(t);
                    }
                    for r in 0..m {
                        std::ptr::copy_nonoverlapping(tmp.add(r * nr), c.add(r * job.c_rs), nr);
                    }
                }
                x0 += MR;
            }
        }
    }
}

/// Instantiate the row loop for the common input row strides (channels-last: `cs` or `2·cs`).
macro_rules! with_rs {
    ($S:ty, $MR:literal, $NV:literal, $job:expr) => {
        match $job.a_rs {
            16 => row_generic::<$S, $MR, $NV, 16>($job),
            32 => row_generic::<$S, $MR, $NV, 32>($job),
            64 => row_generic::<$S, $MR, $NV, 64>($job),
            128 => row_generic::<$S, $MR, $NV, 128>($job),
            256 => row_generic::<$S, $MR, $NV, 256>($job),
            _ => row_generic::<$S, $MR, $NV, 0>($job),
        }
    };
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
unsafe fn row_avx512(job: &RowJob, nr: usize) {
    // SAFETY: AVX-512F and FMA are enabled in this function; the caller upholds `job`'s contract.
    unsafe {
        if nr == 16 {
            with_rs!(x86::Avx512, 24, 1, job)
        } else {
            with_rs!(x86::Avx512, 12, 2, job)
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn row_avx2(job: &RowJob, nr: usize) {
    // SAFETY: AVX2 and FMA are enabled in this function; the caller upholds `job`'s contract.
    unsafe {
        if nr == 8 {
            with_rs!(x86::Avx2, 12, 1, job)
        } else {
            with_rs!(x86::Avx2, 6, 2, job)
        }
    }
}

unsafe fn row_portable(job: &RowJob, nr: usize) {
    // SAFETY: the portable vector needs no instruction set; the caller upholds `job`'s contract.
    unsafe {
        if nr == 8 {
            row_generic::<Portable, 8, 1, 0>(job)
        } else {
            row_generic::<Portable, 4, 2, 0>(job)
        }
    }
}

/// Run one row of tiles with the tile shape `(mr, nr)` that `isa.tile_for` chose when packing.
///
/// # Safety
/// See [`RowJob`]; `nr` must be the packing width and `isa` must be runnable on this CPU.
pub(crate) unsafe fn run_row(isa: Isa, nr: usize, job: &RowJob) {
    // SAFETY: `isa` is a detected token, so the CPU runs the chosen level's instructions; the
    // caller upholds `job`'s contract for the packing width `nr`.
    unsafe {
        match isa.0 {
            #[cfg(target_arch = "x86_64")]
            Level::Avx512 => row_avx512(job, nr),
            #[cfg(target_arch = "x86_64")]
            Level::Avx2 => row_avx2(job, nr),
            _ => row_portable(job, nr),
        }
    }
}

/// Largest tile height of any instruction set: buffers keep this many positions of slack.
pub(crate) const MAX_MR: usize = 24;

/// `exp(x)` for `x ≤ 0` written so the compiler vectorizes it (Cephes-style range reduction and a
/// degree-6 polynomial; relative error below 2e-7 on `[-87, 0]`, exactly 0 below).
#[inline(always)]
pub(crate) fn exp_neg(x: f32) -> f32 {
    let xc = x.max(-87.0);
    let n = (xc * std::f32::consts::LOG2_E + 0.5).floor();
    let r = xc - n * 0.693_359_4 + n * 2.121_944_4e-4;
    let mut p = 1.987_569_1e-4f32;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 0.166_666_66;
    p = p * r + 0.5;
    let e = p * r * r + r + 1.0;
    let bits = (((n as i32) + 127) as u32) << 23;
    let v = e * f32::from_bits(bits);
    if x < -87.0 {
        0.0
    } else {
        v
    }
}

/// ELU with α = 1.
#[inline(always)]
pub(crate) fn elu(x: f32) -> f32 {
    if x > 0.0 {
        x
    } else {
        exp_neg(x) - 1.0
    }
}

#[inline(always)]
unsafe fn epilogue_generic<S: Simd>(out: &mut [f32], res: Option<&[f32]>, pre_elu: bool) {
    // SAFETY: the caller enables `S`; every vector access is at `i < body ≤ out.len()`, `LANES`
    // floats inside `out`, and `res` (checked by `epilogue`) is at least as long as `out`.
    unsafe {
        if !pre_elu && res.is_none() {
            return;
        }
        let n = out.len();
        let body = n - n % S::LANES;
        let o = out.as_mut_ptr();
        let mut i = 0;
        while i < body {
            let mut v = S::load(o.add(i));
            if pre_elu {
                v = elu_v::<S>(v);
            }
            if let Some(r) = res {
                v = elu_v::<S>(S::add(v, S::load(r.as_ptr().add(i))));
            }
            S::store(o.add(i), v);
            i += S::LANES;
        }
        for j in body..n {
            let mut v = out[j];
            if pre_elu {
                v = elu(v);
            }
            if let Some(r) = res {
                v = elu(v + r[j]);
            }
            out[j] = v;
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
unsafe fn epilogue_avx512(out: &mut [f32], res: Option<&[f32]>, pre_elu: bool) {
    // SAFETY: AVX-512F and FMA are enabled in this function.
    unsafe { epilogue_generic::<x86::Avx512>(out, res, pre_elu) }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn epilogue_avx2(out: &mut [f32], res: Option<&[f32]>, pre_elu: bool) {
    // SAFETY: AVX2 and FMA are enabled in this function.
    unsafe { epilogue_generic::<x86::Avx2>(out, res, pre_elu) }
}

/// Vectors per column chunk of [`wgrad_rows`] for `nv` vectors of accumulators per row: 4, 2 or
/// 1, whichever divides `nv` (a chunk of `v` vectors takes `16 / v` rows at a time).
fn wgrad_chunk(nv: usize) -> usize {
    if nv.is_multiple_of(4) {
        4
    } else if nv.is_multiple_of(2) {
        2
    } else {
        1
    }
}

/// Whether [`wgrad_rows`] covers `rows × width` accumulators: `width` whole vectors of `isa`,
/// `rows` a multiple of the row block (16 / vectors per chunk).
pub(crate) fn wgrad_supported(isa: Isa, rows: usize, width: usize) -> bool {
    let lanes = isa.lanes();
    let nv = width / lanes;
    width.is_multiple_of(lanes) && nv > 0 && rows > 0 && rows.is_multiple_of(16 / wgrad_chunk(nv))
}

/// One row block of [`wgrad_rows`]: `R` accumulator rows of `NV` vectors stay in registers over
/// all `n` positions (16 FMAs per position against `NV` loads and `R` broadcasts).
#[inline(always)]
unsafe fn wgrad_block<S: Simd, const R: usize, const NV: usize>(
    acc: *mut f32,
    width: usize,
    (c, c_step): (*const f32, usize),
    (f, f_step): (*const f32, usize),
    n: usize,
) {
    // SAFETY: the caller's contract (from `wgrad_rows`): `acc` holds `R` rows of `width` floats
    // here, `c` and `f` hold every position `p < n` read; the caller enables `S`.
    unsafe {
        let mut sums = [[S::zero(); NV]; R];
        for p in 0..n {
            let fp = f.add(p * f_step);
            let mut fv = [S::zero(); NV];
            for (v, x) in fv.iter_mut().enumerate() {
                *x = S::load(fp.add(v * S::LANES));
            }
            let cp = c.add(p * c_step);
            for (r, row) in sums.iter_mut().enumerate() {
                let cr = S::splat(*cp.add(r));
                for (s, &x) in row.iter_mut().zip(&fv) {
                    *s = S::fmadd(cr, x, *s);
                }
            }
        }
        for (r, row) in sums.iter().enumerate() {
            for (v, &s) in row.iter().enumerate() {
                let dst = acc.add(r * width + v * S::LANES);
                S::store(dst, S::add(S::load(dst), s));
            }
        }
    }
}

#[inline(always)]
unsafe fn wgrad_rows_generic<S: Simd>(
    acc: *mut f32,
    (rows, width): (usize, usize),
    (c, c_step): (*const f32, usize),
    f: (*const f32, usize),
    n: usize,
) {
    // SAFETY: `wgrad_rows`'s contract: the row blocks and column chunks below tile the
    // `rows × width` accumulators exactly (`wgrad_supported`), so every block stays inside `acc`,
    // `c` and `f`; the caller enables `S`.
    unsafe {
        // 16 accumulator registers per block: R rows × NV vectors, over column chunks of NV vectors.
        let (f, f_step) = f;
        let chunk = wgrad_chunk(width / S::LANES);
        for col in (0..width).step_by(chunk * S::LANES) {
            let fc = (f.add(col), f_step);
            for r0 in (0..rows).step_by(16 / chunk) {
                let (a, cr) = (acc.add(r0 * width + col), (c.add(r0), c_step));
                match chunk {
                    4 => wgrad_block::<S, 4, 4>(a, width, cr, fc, n),
                    2 => wgrad_block::<S, 8, 2>(a, width, cr, fc, n),
                    _ => wgrad_block::<S, 16, 1>(a, width, cr, fc, n),
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
unsafe fn wgrad_rows_avx512(
    acc: *mut f32,
    shape: (usize, usize),
    c: (*const f32, usize),
    f: (*const f32, usize),
    n: usize,
) {
    // SAFETY: AVX-512F and FMA are enabled in this function; the caller upholds the rest.
    unsafe { wgrad_rows_generic::<x86::Avx512>(acc, shape, c, f, n) }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn wgrad_rows_avx2(
    acc: *mut f32,
    shape: (usize, usize),
    c: (*const f32, usize),
    f: (*const f32, usize),
    n: usize,
) {
    // SAFETY: AVX2 and FMA are enabled in this function; the caller upholds the rest.
    unsafe { wgrad_rows_generic::<x86::Avx2>(acc, shape, c, f, n) }
}

/// `acc[r][j] += Σ_{p < n} c[p·c_step + r] · f[p·f_step + j]` for `r < rows`, `j < width`
/// (`acc` row-major `[rows][width]`): one row of positions of a weight gradient, with the coarse
/// side's channels `c` and the fine side's channels `f` both channels-last.
///
/// # Safety
/// [`wgrad_supported`]`(isa, rows, width)`; `acc` valid for `rows · width` floats; `c` for
/// `(n − 1)·c_step + rows` and `f` for `(n − 1)·f_step + width` floats; `isa` detected on this CPU.
pub(crate) unsafe fn wgrad_rows(
    isa: Isa,
    acc: &mut [f32],
    (rows, width): (usize, usize),
    c: (*const f32, usize),
    f: (*const f32, usize),
    n: usize,
) {
    // SAFETY: `isa` is a detected token, so the CPU runs the chosen level's instructions; the
    // caller upholds the buffer contract above.
    unsafe {
        debug_assert!(wgrad_supported(isa, rows, width) && acc.len() >= rows * width);
        let acc = acc.as_mut_ptr();
        match isa.0 {
            #[cfg(target_arch = "x86_64")]
            Level::Avx512 => wgrad_rows_avx512(acc, (rows, width), c, f, n),
            #[cfg(target_arch = "x86_64")]
            Level::Avx2 => wgrad_rows_avx2(acc, (rows, width), c, f, n),
            _ => wgrad_rows_generic::<Portable>(acc, (rows, width), c, f, n),
        }
    }
}

/// In place: `out = ELU(out)` if `pre_elu`, then `out = ELU(out + res)` if `res` is given.
///
/// Panics if `res` is shorter than `out`.
pub(crate) fn epilogue(isa: Isa, out: &mut [f32], res: Option<&[f32]>, pre_elu: bool) {
    // The vector loop reads `res` at every position of `out`.
    assert!(res.is_none_or(|r| r.len() >= out.len()), "epilogue: residual shorter than the output");
    match isa.0 {
        // SAFETY: `isa` is a detected token: this CPU has AVX-512F and FMA.
        #[cfg(target_arch = "x86_64")]
        Level::Avx512 => unsafe { epilogue_avx512(out, res, pre_elu) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `isa` is a detected token: this CPU has AVX2 and FMA.
        Level::Avx2 => unsafe { epilogue_avx2(out, res, pre_elu) },
        // SAFETY: the portable vector needs no instruction set.
        _ => unsafe { epilogue_generic::<Portable>(out, res, pre_elu) },
    }
}

#[inline(always)]
unsafe fn add_generic<S: Simd>(dst: &mut [f32], src: &[f32]) {
    // SAFETY: the caller enables `S`; every vector access is at `i < body ≤ n`, `LANES` floats
    // inside both `dst` and `src` (`n` is the shorter length).
    unsafe {
        let n = dst.len().min(src.len());
        let body = n - n % S::LANES;
        let (d, s) = (dst.as_mut_ptr(), src.as_ptr());
        let mut i = 0;
        while i < body {
            S::store(d.add(i), S::add(S::load(d.add(i)), S::load(s.add(i))));
            i += S::LANES;
        }
        for j in body..n {
            dst[j] += src[j];
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
unsafe fn add_avx512(dst: &mut [f32], src: &[f32]) {
    // SAFETY: AVX-512F and FMA are enabled in this function.
    unsafe { add_generic::<x86::Avx512>(dst, src) }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn add_avx2(dst: &mut [f32], src: &[f32]) {
    // SAFETY: AVX2 and FMA are enabled in this function.
    unsafe { add_generic::<x86::Avx2>(dst, src) }
}

/// `dst += src` over the common length.
pub(crate) fn add_into(isa: Isa, dst: &mut [f32], src: &[f32]) {
    match isa.0 {
        // SAFETY: `isa` is a detected token: this CPU has AVX-512F and FMA.
        #[cfg(target_arch = "x86_64")]
        Level::Avx512 => unsafe { add_avx512(dst, src) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `isa` is a detected token: this CPU has AVX2 and FMA.
        Level::Avx2 => unsafe { add_avx2(dst, src) },
        // SAFETY: the portable vector needs no instruction set.
        _ => unsafe { add_generic::<Portable>(dst, src) },
    }
}

/// One output row of the upsampler (transposed 3×3×3 convolution `ci → 1`, stride 2) from input
/// rows stored channel-major: for each source `(t, w)` (an input row `t[c·rs + jx]`, `jx ≤ cw / 2`,
/// and the taps `w[kx·ci + c]` of its `(kd, ky)`),
/// `out[2jx] = bias + Σ w[1·ci + c]·t[c][jx]` and
/// `out[2jx + 1] = bias + Σ (w[2·ci + c]·t[c][jx] + w[c]·t[c][jx + 1])`, for `cw` outputs at
/// `row + ox·sx`.
///
/// Vectors run along x, so every lane does useful work with one output channel (the GEMM with the
/// 27 taps as channels, then a gather, spent more time gathering than multiplying).
pub(crate) struct UpsampleRow<'a> {
    pub srcs: &'a [(*const f32, *const f32)],
    pub ci: usize,
    pub rs: usize,
    pub cw: usize,
    pub bias: f32,
    pub row: *mut f32,
    pub sx: usize,
}

/// Outputs `2jx … 2(jx + LANES) − 1` of a row at `row + ox·sx` from their even and odd halves.
///
/// # Safety
/// `S` enabled; those outputs writable.
#[inline(always)]
unsafe fn put_pairs<S: Simd>(row: *mut f32, sx: usize, jx: usize, even: S::V, odd: S::V) {
    // SAFETY: the caller's contract.
    unsafe {
        if sx == 1 {
            S::store_interleaved(row.add(2 * jx), even, odd);
        } else {
            let mut buf = [0.0f32; 32];
            S::store(buf.as_mut_ptr(), even);
            S::store(buf.as_mut_ptr().add(16), odd);
            for i in 0..S::LANES {
                *row.add(2 * (jx + i) * sx) = buf[i];
                *row.add((2 * (jx + i) + 1) * sx) = buf[16 + i];
            }
        }
    }
}

/// The output pairs `jx … jx + B·LANES − 1` of an [`UpsampleRow`] (`B` vectors of even and of odd
/// outputs, each weight broadcast once for all of them).
///
/// # Safety
/// `S` enabled; `jx + B·LANES ≤ cw / 2` and the contract of [`upsample_row`].
#[inline(always)]
unsafe fn upsample_vectors<S: Simd, const B: usize>(job: &UpsampleRow, jx: usize) {
    let UpsampleRow { srcs, ci, rs, bias, row, sx, .. } = *job;
    let l = S::LANES;
    // SAFETY: the caller's contract: reads `t[c·rs + j]` for `j ≤ jx + B·l ≤ cw / 2`.
    unsafe {
        let mut e = [S::splat(bias); B];
        let mut o = [S::splat(bias); B];
        for &(t, w) in srcs {
            for c in 0..ci {
                let (w0, w1, w2) =
                    (S::splat(*w.add(c)), S::splat(*w.add(ci + c)), S::splat(*w.add(2 * ci + c)));
                let tr = t.add(c * rs + jx);
                for b in 0..B {
                    let a = S::load(tr.add(b * l));
                    let next = S::load(tr.add(b * l + 1));
                    e[b] = S::fmadd(w1, a, e[b]);
                    o[b] = S::fmadd(w0, next, S::fmadd(w2, a, o[b]));
                }
            }
        }
        for b in 0..B {
            put_pairs::<S>(row, sx, jx + b * l, e[b], o[b]);
        }
    }
}

#[inline(always)]
unsafe fn upsample_row_generic<S: Simd>(job: &UpsampleRow) {
    let (half, l) = (job.cw / 2, S::LANES);
    // SAFETY: the caller's contract ([`upsample_row`]): reads `t[c·rs + j]` for `j ≤ half` and
    // `w[k·ci + c]`, writes `row + ox·sx` for `ox < cw`.
    unsafe {
        let mut jx = 0;
        while jx + 4 * l <= half {
            upsample_vectors::<S, 4>(job, jx);
            jx += 4 * l;
        }
        while jx + l <= half {
            upsample_vectors::<S, 1>(job, jx);
            jx += l;
        }
        let UpsampleRow { srcs, ci, rs, cw, bias, row, sx } = *job;
        for jx in jx..cw.div_ceil(2) {
            let (mut e, mut o) = (bias, bias);
            for &(t, w) in srcs {
                for c in 0..ci {
                    let a = *t.add(c * rs + jx);
                    e += *w.add(ci + c) * a;
                    if 2 * jx + 1 < cw {
                        o += *w.add(2 * ci + c) * a + *w.add(c) * *t.add(c * rs + jx + 1);
                    }
                }
            }
            *row.add(2 * jx * sx) = e;
            if 2 * jx + 1 < cw {
                *row.add((2 * jx + 1) * sx) = o;
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
unsafe fn upsample_row_avx512(job: &UpsampleRow) {
    // SAFETY: AVX-512F and FMA are enabled in this function; the rest is the caller's contract.
    unsafe { upsample_row_generic::<x86::Avx512>(job) }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn upsample_row_avx2(job: &UpsampleRow) {
    // SAFETY: AVX2 and FMA are enabled in this function; the rest is the caller's contract.
    unsafe { upsample_row_generic::<x86::Avx2>(job) }
}

/// [`UpsampleRow`] with the kernels of `isa`.
///
/// # Safety
/// Every source row `t` is readable for `c·rs + j`, `c < ci`, `j ≤ cw / 2` (and `rs > cw / 2`);
/// every `w` for `3·ci` floats; `row + ox·sx` for `ox < cw` is writable by this caller alone.
pub(crate) unsafe fn upsample_row(isa: Isa, job: &UpsampleRow) {
    debug_assert!(job.rs > job.cw / 2);
    match isa.0 {
        // SAFETY: `isa` is a detected token: this CPU has AVX-512F and FMA; the rest is the caller's.
        #[cfg(target_arch = "x86_64")]
        Level::Avx512 => unsafe { upsample_row_avx512(job) },
        // SAFETY: `isa` is a detected token: this CPU has AVX2 and FMA; the rest is the caller's.
        #[cfg(target_arch = "x86_64")]
        Level::Avx2 => unsafe { upsample_row_avx2(job) },
        // SAFETY: the portable vector needs no instruction set; the rest is the caller's.
        _ => unsafe { upsample_row_generic::<Portable>(job) },
    }
}

/// `dst[c·rs + x] = src[x·cs + c]` for `x < n`, `c < ci`: channels-last positions to channel-major
/// rows (the upsampler's input rows).
///
/// # Safety
/// `src` readable for `(n − 1)·cs + ci` floats, `dst` writable for `(ci − 1)·rs + n`, not overlapping.
pub(crate) unsafe fn transpose_rows(
    isa: Isa,
    src: *const f32,
    cs: usize,
    ci: usize,
    n: usize,
    dst: *mut f32,
    rs: usize,
) {
    // SAFETY: the caller's contract, passed on.
    unsafe {
        #[cfg(target_arch = "x86_64")]
        if isa.0 >= Level::Avx2 && ci.is_multiple_of(8) {
            transpose_rows_avx2(src, cs, ci, n, dst, rs);
            return;
        }
        let _ = isa;
        transpose_scalar(src, cs, (0, ci), (0, n), dst, rs);
    }
}

/// The scalar [`transpose_rows`] of channels `c.0..c.1` and positions `x.0..x.1`.
///
/// # Safety
/// As [`transpose_rows`] for those channels and positions.
#[inline(always)]
unsafe fn transpose_scalar(
    src: *const f32,
    cs: usize,
    c: (usize, usize),
    x: (usize, usize),
    dst: *mut f32,
    rs: usize,
) {
    // SAFETY: the caller's contract.
    unsafe {
        for xi in x.0..x.1 {
            for ch in c.0..c.1 {
                *dst.add(ch * rs + xi) = *src.add(xi * cs + ch);
            }
        }
    }
}

/// [`transpose_rows`] in 8 × 8 blocks (`ci` a multiple of 8), the positions past the last whole
/// block one by one.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn transpose_rows_avx2(src: *const f32, cs: usize, ci: usize, n: usize, dst: *mut f32, rs: usize) {
    use std::arch::x86_64::*;
    // SAFETY: AVX2 is enabled here; every load is 8 channels of a position x < n (c + 8 ≤ ci),
    // every store 8 positions x0..x0 + 8 ≤ n of a channel row: the caller's contract.
    unsafe {
        let body = n - n % 8;
        for x0 in (0..body).step_by(8) {
            for c0 in (0..ci).step_by(8) {
                let r = |i: usize| _mm256_loadu_ps(src.add((x0 + i) * cs + c0));
                let (t0, t1) = (_mm256_unpacklo_ps(r(0), r(1)), _mm256_unpackhi_ps(r(0), r(1)));
                let (t2, t3) = (_mm256_unpacklo_ps(r(2), r(3)), _mm256_unpackhi_ps(r(2), r(3)));
                let (t4, t5) = (_mm256_unpacklo_ps(r(4), r(5)), _mm256_unpackhi_ps(r(4), r(5)));
                let (t6, t7) = (_mm256_unpacklo_ps(r(6), r(7)), _mm256_unpackhi_ps(r(6), r(7)));
                let u0 = _mm256_shuffle_ps::<0x44>(t0, t2);
                let u1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
                let u2 = _mm256_shuffle_ps::<0x44>(t1, t3);
                let u3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
                let u4 = _mm256_shuffle_ps::<0x44>(t4, t6);
                let u5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
                let u6 = _mm256_shuffle_ps::<0x44>(t5, t7);
                let u7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
                let d = |j: usize| dst.add((c0 + j) * rs + x0);
                _mm256_storeu_ps(d(0), _mm256_permute2f128_ps::<0x20>(u0, u4));
                _mm256_storeu_ps(d(1), _mm256_permute2f128_ps::<0x20>(u1, u5));
                _mm256_storeu_ps(d(2), _mm256_permute2f128_ps::<0x20>(u2, u6));
                _mm256_storeu_ps(d(3), _mm256_permute2f128_ps::<0x20>(u3, u7));
                _mm256_storeu_ps(d(4), _mm256_permute2f128_ps::<0x31>(u0, u4));
                _mm256_storeu_ps(d(5), _mm256_permute2f128_ps::<0x31>(u1, u5));
                _mm256_storeu_ps(d(6), _mm256_permute2f128_ps::<0x31>(u2, u6));
                _mm256_storeu_ps(d(7), _mm256_permute2f128_ps::<0x31>(u3, u7));
            }
        }
        transpose_scalar(src, cs, (0, ci), (body, n), dst, rs);
    }
}

/// Asks the cache for the line holding `p` (a hint: never faults, whatever the address; a no-op
/// off x86-64).
#[inline(always)]
pub(crate) fn prefetch(p: *const f32) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch reads nothing and cannot fault, at any address; SSE is part of x86-64.
    unsafe {
        std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(p as *const i8)
    };
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detection_hands_out_only_what_the_cpu_runs() {
        let all = Isa::available();
        assert_eq!(all[0], Isa::portable());
        assert!(all.contains(&Isa::detect()));
        #[cfg(target_arch = "x86_64")]
        {
            let fma = is_x86_feature_detected!("fma");
            assert_eq!(Isa::avx2().is_some(), fma && is_x86_feature_detected!("avx2"));
            assert_eq!(Isa::avx512().is_some(), fma && is_x86_feature_detected!("avx512f"));
        }
        // The benches report the level by this name.
        assert_eq!(format!("{:?}", Isa::portable()), "Portable");
        assert_eq!(Isa::avx2().map(|i| format!("{i:?}")), Isa::avx2().map(|_| "Avx2".to_string()));
    }

    #[test]
    fn exp_neg_matches_std() {
        let mut worst = 0.0f64;
        let mut x = -90.0f32;
        while x <= 0.0 {
            let got = exp_neg(x) as f64;
            let want = (x as f64).exp();
            let rel = if want > 1e-30 { ((got - want) / want).abs() } else { got.abs() };
            worst = worst.max(rel);
            x += 0.0137;
        }
        assert!(worst < 5e-7, "worst relative error {worst}");
        assert_eq!(exp_neg(0.0), 1.0);
        assert_eq!(exp_neg(-1000.0), 0.0);
    }

    #[test]
    fn elu_values() {
        assert_eq!(elu(2.5), 2.5);
        assert!((elu(-1.0) - ((-1.0f32).exp() - 1.0)).abs() < 1e-7);
        let mut v = vec![-1.0, 0.5, -3.0, 2.0];
        let r = vec![1.0, -1.0, 0.0, 0.5];
        for isa in Isa::available() {
            let mut o = v.clone();
            epilogue(isa, &mut o, Some(&r), true);
            for i in 0..4 {
                let want = elu(elu(v[i]) + r[i]);
                assert!((o[i] - want).abs() < 1e-6);
            }
        }
        epilogue(Isa::portable(), &mut v, None, true);
        assert!((v[0] - elu(-1.0)).abs() < 1e-7);
    }
}
