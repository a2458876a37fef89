//! The 16-lane vector abstraction the rollout kernel is written against, and its three backends:
//! `Portable` (plain Rust, one lane at a time), `Avx2` (two 8-lane halves, AVX2 + FMA) and `Avx512`
//! (AVX-512F/DQ). All of this crate's `unsafe` lives in this module.
//!
//! Bit-identity between backends is a design rule, not an accident: every operation here is an IEEE
//! operation with one correctly rounded result (add, sub, mul, fused multiply-add, sqrt, floor, round to
//! nearest even, integer ops, loads), `min`/`max` have the x86 semantics (`if a < b { a } else { b }`) in
//! every backend, and the lane count is 16 everywhere, so any per-lane accumulation happens in the same
//! order whatever the backend. The portable backend uses `f32::mul_add`, which is the same single-rounding
//! fused multiply-add as `vfmadd`.
#![allow(unsafe_code)]

/// Lanes per vector in every backend.
pub const LANES: usize = 16;

/// Weyl increment of the SplitMix64 counter stream.
pub(crate) const GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;
const MIX_C1: u64 = 0xBF58_476D_1CE4_E5B9;
const MIX_C2: u64 = 0x94D0_49BB_1331_11EB;

/// SplitMix64's finaliser: a bijective 64-bit mixer with full avalanche.
#[inline(always)]
pub(crate) fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(MIX_C1);
    z = (z ^ (z >> 27)).wrapping_mul(MIX_C2);
    z ^ (z >> 31)
}

/// The operations the kernel needs, on 16 lanes. `self` is a zero-sized token: holding one proves that the
/// CPU supports the backend's instructions (tokens are only made by `detect`).
pub(crate) trait Simd: Copy + Send + Sync + 'static {
    /// 16 × f32.
    type F: Copy;
    /// 16 × i32.
    type I: Copy;
    /// 16-lane mask.
    type M: Copy;
    /// 16 × u64 RNG states.
    type U: Copy;
    /// 16 × f64.
    type D: Copy;

    fn splat(self, x: f32) -> Self::F;
    fn load(self, a: &[f32; LANES]) -> Self::F;
    fn store(self, v: Self::F, a: &mut [f32; LANES]);
    fn add(self, a: Self::F, b: Self::F) -> Self::F;
    fn sub(self, a: Self::F, b: Self::F) -> Self::F;
    fn mul(self, a: Self::F, b: Self::F) -> Self::F;
    /// `a * b + c` with one rounding.
    fn fma(self, a: Self::F, b: Self::F, c: Self::F) -> Self::F;
    /// `-(a * b) + c` with one rounding (x86 `vfnmadd`; equals `fma(-a, b, c)` bit for bit).
    fn fnma(self, a: Self::F, b: Self::F, c: Self::F) -> Self::F;
    /// `m ? a + b : a` per lane.
    fn add_where(self, m: Self::M, a: Self::F, b: Self::F) -> Self::F;
    /// `if a < b { a } else { b }` per lane (x86 `minps`).
    fn min(self, a: Self::F, b: Self::F) -> Self::F;
    /// `if a > b { a } else { b }` per lane (x86 `maxps`).
    fn max(self, a: Self::F, b: Self::F) -> Self::F;
    fn sqrt(self, a: Self::F) -> Self::F;
    fn floor(self, a: Self::F) -> Self::F;
    /// Round to nearest, ties to even.
    fn round(self, a: Self::F) -> Self::F;
    fn lt(self, a: Self::F, b: Self::F) -> Self::M;
    fn le(self, a: Self::F, b: Self::F) -> Self::M;
    fn ge(self, a: Self::F, b: Self::F) -> Self::M;
    /// `m & (a <= b)` (AVX-512: one masked compare).
    fn le_and(self, m: Self::M, a: Self::F, b: Self::F) -> Self::M;
    /// `m & (a >= b)` (AVX-512: one masked compare).
    fn ge_and(self, m: Self::M, a: Self::F, b: Self::F) -> Self::M;
    fn and_m(self, a: Self::M, b: Self::M) -> Self::M;
    fn or_m(self, a: Self::M, b: Self::M) -> Self::M;
    fn not_m(self, a: Self::M) -> Self::M;
    /// `m ? a : b` per lane.
    fn select(self, m: Self::M, a: Self::F, b: Self::F) -> Self::F;
    fn to_bits(self, a: Self::F) -> Self::I;
    fn bits_f(self, a: Self::I) -> Self::F;
    /// Truncating conversion. Out of the i32 range backends differ (portable saturates, x86 gives
    /// `i32::MIN`): the kernel only converts such values in lanes whose index `corners` clamps and whose
    /// value it then discards.
    fn cvt_i(self, a: Self::F) -> Self::I;
    fn cvt_f(self, a: Self::I) -> Self::F;
    fn isplat(self, x: i32) -> Self::I;
    fn iadd(self, a: Self::I, b: Self::I) -> Self::I;
    fn isub(self, a: Self::I, b: Self::I) -> Self::I;
    fn iand(self, a: Self::I, b: Self::I) -> Self::I;
    fn ixor(self, a: Self::I, b: Self::I) -> Self::I;
    fn imul(self, a: Self::I, b: Self::I) -> Self::I;
    fn isrl<const N: u32>(self, a: Self::I) -> Self::I;
    fn isll<const N: u32>(self, a: Self::I) -> Self::I;
    /// Lanes where `a != 0`.
    fn inonzero(self, a: Self::I) -> Self::M;
    /// The bilinear coefficients `(c0, c_y, c_x, c_xy)` of cell `base` of `g` (see `bilinear_grid`).
    /// `base` is clamped into `[0, cells - 1]` first, so every load is in bounds whatever the input.
    fn corners(self, g: &GatherGrid<'_>, base: Self::I) -> (Self::F, Self::F, Self::F, Self::F);
    fn rng_load(self, s: &[u64; LANES]) -> Self::U;
    /// Advance each lane's Weyl state by `GAMMA`, mix it with `mix64` and return
    /// `(z >> 41, z & 0xFF_FFFF)` (23 and 24 random bits) as i32 lanes.
    fn rng_next(self, s: &mut Self::U) -> (Self::I, Self::I);
    fn widen(self, a: Self::F) -> Self::D;
    /// Sum of the 16 f64 lanes as a fixed tree: `a_i = v_i + v_{i+8}`, `b_i = a_i + a_{i+4}`,
    /// `c_i = b_i + b_{i+2}`, result `c_0 + c_1` (4 dependent adds instead of 15; the same order in every
    /// backend).
    fn hsum(self, v: Self::D) -> f64;
}

/// Per-cell bilinear coefficients of a row-major grid with row stride `stride` (the edge-padded ESDF):
/// for the cell at `b` with corners `v00 = d[b]`, `v01 = d[b + 1]`, `v10 = d[b + stride]`,
/// `v11 = d[b + stride + 1]`, `c[b] = (v00, v01 − v00, v10 − v00, (v11 − v10) − (v01 − v00))`, so that
/// the interpolant is `(c0 + c_y·t_y) + (c_x + c_xy·t_y)·t_x`: three fused multiply-adds, all four
/// coefficients in one 16-byte record (AVX-512 loads each lane's record with one 128-bit load; AVX2
/// gathers the four f32). Corners beyond the grid (the last row and column, never interpolated) count
/// as 0.
pub(crate) fn bilinear_grid(d: &[f32], stride: usize, c: &mut Vec<[f32; 4]>) {
    c.clear();
    let at = |i: usize| d.get(i).copied().unwrap_or(0.0);
    c.extend(d.iter().enumerate().map(|(b, &v00)| {
        let (v01, v10, v11) = (at(b + 1), at(b + stride), at(b + stride + 1));
        [v00, v01 - v00, v10 - v00, (v11 - v10) - (v01 - v00)]
    }));
}

/// A grid prepared for `Simd::corners` (`bilinear_grid`), checked once (not per gather): `c` non-empty
/// with at most `i32::MAX / 4` cells (so every f32 index `4·b + k` of the flattened records fits an i32).
#[derive(Clone, Copy, Debug)]
pub(crate) struct GatherGrid<'a> {
    c: &'a [[f32; 4]],
    hi: i32,
}

impl<'a> GatherGrid<'a> {
    /// `None` when the slice is empty or too long.
    pub(crate) fn new(c: &'a [[f32; 4]]) -> Option<Self> {
        if c.is_empty() || c.len() > i32::MAX as usize / 4 {
            return None;
        }
        Some(GatherGrid {
            c,
            hi: (c.len() - 1) as i32,
        })
    }
}

// ----------------------------------------------------------------------------------------------------
// Portable backend
// ----------------------------------------------------------------------------------------------------

/// Plain-Rust backend: available everywhere, the definition the SIMD backends must match bit for bit.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Portable;

macro_rules! lanes {
    (|$i:ident| $e:expr) => {{
        let mut out = [Default::default(); LANES];
        let mut $i = 0;
        while $i < LANES {
            out[$i] = $e;
            $i += 1;
        }
        out
    }};
}

impl Simd for Portable {
    type F = [f32; LANES];
    type I = [i32; LANES];
    type M = [bool; LANES];
    type U = [u64; LANES];
    type D = [f64; LANES];

    #[inline(always)]
    fn splat(self, x: f32) -> Self::F {
        [x; LANES]
    }
    #[inline(always)]
    fn load(self, a: &[f32; LANES]) -> Self::F {
        *a
    }
    #[inline(always)]
    fn store(self, v: Self::F, a: &mut [f32; LANES]) {
        *a = v;
    }
    #[inline(always)]
    fn add(self, a: Self::F, b: Self::F) -> Self::F {
        lanes!(|i| a[i] + b[i])
    }
    #[inline(always)]
    fn sub(self, a: Self::F, b: Self::F) -> Self::F {
        lanes!(|i| a[i] - b[i])
    }
    #[inline(always)]
    fn mul(self, a: Self::F, b: Self::F) -> Self::F {
        lanes!(|i| a[i] * b[i])
    }
    #[inline(always)]
    fn fma(self, a: Self::F, b: Self::F, c: Self::F) -> Self::F {
        lanes!(|i| a[i].mul_add(b[i], c[i]))
    }
    #[inline(always)]
    fn fnma(self, a: Self::F, b: Self::F, c: Self::F) -> Self::F {
        lanes!(|i| (-a[i]).mul_add(b[i], c[i]))
    }
    #[inline(always)]
    fn add_where(self, m: Self::M, a: Self::F, b: Self::F) -> Self::F {
        lanes!(|i| if m[i] { a[i] + b[i] } else { a[i] })
    }
    #[inline(always)]
    fn min(self, a: Self::F, b: Self::F) -> Self::F {
        lanes!(|i| if a[i] < b[i] { a[i] } else { b[i] })
    }
    #[inline(always)]
    fn max(self, a: Self::F, b: Self::F) -> Self::F {
        lanes!(|i| if a[i] > b[i] { a[i] } else { b[i] })
    }
    #[inline(always)]
    fn sqrt(self, a: Self::F) -> Self::F {
        lanes!(|i| a[i].sqrt())
    }
    #[inline(always)]
    fn floor(self, a: Self::F) -> Self::F {
        lanes!(|i| a[i].floor())
    }
    #[inline(always)]
    fn round(self, a: Self::F) -> Self::F {
        lanes!(|i| a[i].round_ties_even())
    }
    #[inline(always)]
    fn lt(self, a: Self::F, b: Self::F) -> Self::M {
        lanes!(|i| a[i] < b[i])
    }
    #[inline(always)]
    fn le(self, a: Self::F, b: Self::F) -> Self::M {
        lanes!(|i| a[i] <= b[i])
    }
    #[inline(always)]
    fn ge(self, a: Self::F, b: Self::F) -> Self::M {
        lanes!(|i| a[i] >= b[i])
    }
    #[inline(always)]
    fn le_and(self, m: Self::M, a: Self::F, b: Self::F) -> Self::M {
        lanes!(|i| m[i] & (a[i] <= b[i]))
    }
    #[inline(always)]
    fn ge_and(self, m: Self::M, a: Self::F, b: Self::F) -> Self::M {
        lanes!(|i| m[i] & (a[i] >= b[i]))
    }
    #[inline(always)]
    fn and_m(self, a: Self::M, b: Self::M) -> Self::M {
        lanes!(|i| a[i] & b[i])
    }
    #[inline(always)]
    fn or_m(self, a: Self::M, b: Self::M) -> Self::M {
        lanes!(|i| a[i] | b[i])
    }
    #[inline(always)]
    fn not_m(self, a: Self::M) -> Self::M {
        lanes!(|i| !a[i])
    }
    #[inline(always)]
    fn select(self, m: Self::M, a: Self::F, b: Self::F) -> Self::F {
        lanes!(|i| if m[i] { a[i] } else { b[i] })
    }
    #[inline(always)]
    fn to_bits(self, a: Self::F) -> Self::I {
        lanes!(|i| a[i].to_bits() as i32)
    }
    #[inline(always)]
    fn bits_f(self, a: Self::I) -> Self::F {
        lanes!(|i| f32::from_bits(a[i] as u32))
    }
    #[inline(always)]
    fn cvt_i(self, a: Self::F) -> Self::I {
        // `as` saturates where cvttps would give i32::MIN; callers never pass such values.
        lanes!(|i| a[i] as i32)
    }
    #[inline(always)]
    fn cvt_f(self, a: Self::I) -> Self::F {
        lanes!(|i| a[i] as f32)
    }
    #[inline(always)]
    fn isplat(self, x: i32) -> Self::I {
        [x; LANES]
    }
    #[inline(always)]
    fn iadd(self, a: Self::I, b: Self::I) -> Self::I {
        lanes!(|i| a[i].wrapping_add(b[i]))
    }
    #[inline(always)]
    fn isub(self, a: Self::I, b: Self::I) -> Self::I {
        lanes!(|i| a[i].wrapping_sub(b[i]))
    }
    #[inline(always)]
    fn iand(self, a: Self::I, b: Self::I) -> Self::I {
        lanes!(|i| a[i] & b[i])
    }
    #[inline(always)]
    fn ixor(self, a: Self::I, b: Self::I) -> Self::I {
        lanes!(|i| a[i] ^ b[i])
    }
    #[inline(always)]
    fn imul(self, a: Self::I, b: Self::I) -> Self::I {
        lanes!(|i| a[i].wrapping_mul(b[i]))
    }
    #[inline(always)]
    fn isrl<const N: u32>(self, a: Self::I) -> Self::I {
        lanes!(|i| ((a[i] as u32) >> N) as i32)
    }
    #[inline(always)]
    fn isll<const N: u32>(self, a: Self::I) -> Self::I {
        lanes!(|i| ((a[i] as u32) << N) as i32)
    }
    #[inline(always)]
    fn inonzero(self, a: Self::I) -> Self::M {
        lanes!(|i| a[i] != 0)
    }
    #[inline(always)]
    fn corners(self, g: &GatherGrid<'_>, base: Self::I) -> (Self::F, Self::F, Self::F, Self::F) {
        let b: [usize; LANES] = lanes!(|i| base[i].clamp(0, g.hi) as usize);
        (
            lanes!(|i| g.c[b[i]][0]),
            lanes!(|i| g.c[b[i]][1]),
            lanes!(|i| g.c[b[i]][2]),
            lanes!(|i| g.c[b[i]][3]),
        )
    }
    #[inline(always)]
    fn rng_load(self, s: &[u64; LANES]) -> Self::U {
        *s
    }
    #[inline(always)]
    fn rng_next(self, s: &mut Self::U) -> (Self::I, Self::I) {
        let mut hi = [0i32; LANES];
        let mut lo = [0i32; LANES];
        for i in 0..LANES {
            s[i] = s[i].wrapping_add(GAMMA);
            let z = mix64(s[i]);
            hi[i] = (z >> 41) as i32;
            lo[i] = (z & 0xFF_FFFF) as i32;
        }
        (hi, lo)
    }
    #[inline(always)]
    fn widen(self, a: Self::F) -> Self::D {
        lanes!(|i| a[i] as f64)
    }
    #[inline(always)]
    fn hsum(self, v: Self::D) -> f64 {
        let a: [f64; 8] = std::array::from_fn(|i| v[i] + v[i + 8]);
        let b: [f64; 4] = std::array::from_fn(|i| a[i] + a[i + 4]);
        let c: [f64; 2] = std::array::from_fn(|i| b[i] + b[i + 2]);
        c[0] + c[1]
    }
}

// ----------------------------------------------------------------------------------------------------
// x86-64 backends
// ----------------------------------------------------------------------------------------------------

#[cfg(target_arch = "x86_64")]
pub(crate) use x86::{Avx2, Avx512};

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{GAMMA, GatherGrid, LANES, MIX_C1, MIX_C2, Simd};
    use core::arch::x86_64::*;

    /// AVX2 + FMA backend (two 8-lane halves). Only `detect` makes one.
    #[derive(Clone, Copy, Debug)]
    pub(crate) struct Avx2(());

    impl Avx2 {
        pub(crate) fn detect() -> Option<Self> {
            (is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma"))
                .then_some(Avx2(()))
        }
    }

    /// AVX-512F/DQ backend (one 16-lane register). Only `detect` makes one.
    #[derive(Clone, Copy, Debug)]
    pub(crate) struct Avx512(());

    impl Avx512 {
        pub(crate) fn detect() -> Option<Self> {
            (is_x86_feature_detected!("avx512f")
                && is_x86_feature_detected!("avx512dq")
                && is_x86_feature_detected!("avx2")
                && is_x86_feature_detected!("fma"))
            .then_some(Avx512(()))
        }
    }

    // Every `unsafe` block in the two impls below calls a `core::arch` intrinsic. SAFETY (for all of
    // them): the intrinsics need the CPU features that the token's `detect` checked at run time, and a
    // token exists only if that check passed; pointer-taking intrinsics are commented where they occur.

    macro_rules! two {
        ($a:expr, |$x:ident| $e:expr) => {{
            let [$x, y] = $a;
            let first = {
                let $x = $x;
                $e
            };
            let second = {
                let $x = y;
                $e
            };
            [first, second]
        }};
        ($a:expr, $b:expr, |$x:ident, $y:ident| $e:expr) => {{
            let a = $a;
            let b = $b;
            let first = {
                let ($x, $y) = (a[0], b[0]);
                $e
            };
            let second = {
                let ($x, $y) = (a[1], b[1]);
                $e
            };
            [first, second]
        }};
    }

    #[inline(always)]
    fn mul64_avx2(a: __m256i, b: __m256i, b_hi: __m256i) -> __m256i {
        // SAFETY: see the note above the impls; only reached through an `Avx2` token.
        unsafe {
            let lo_lo = _mm256_mul_epu32(a, b);
            let a_hi = _mm256_srli_epi64::<32>(a);
            let cross = _mm256_add_epi64(_mm256_mul_epu32(a_hi, b), _mm256_mul_epu32(a, b_hi));
            _mm256_add_epi64(lo_lo, _mm256_slli_epi64::<32>(cross))
        }
    }

    impl Simd for Avx2 {
        type F = [__m256; 2];
        type I = [__m256i; 2];
        type M = [__m256; 2];
        type U = [__m256i; 4];
        type D = [__m256d; 4];

        #[inline(always)]
        fn splat(self, x: f32) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { [_mm256_set1_ps(x), _mm256_set1_ps(x)] }
        }
        #[inline(always)]
        fn load(self, a: &[f32; LANES]) -> Self::F {
            // SAFETY: `a` holds 16 f32, the two unaligned loads read lanes 0..8 and 8..16.
            unsafe {
                [
                    _mm256_loadu_ps(a.as_ptr()),
                    _mm256_loadu_ps(a.as_ptr().add(8)),
                ]
            }
        }
        #[inline(always)]
        fn store(self, v: Self::F, a: &mut [f32; LANES]) {
            // SAFETY: `a` holds 16 f32, the two unaligned stores write lanes 0..8 and 8..16.
            unsafe {
                _mm256_storeu_ps(a.as_mut_ptr(), v[0]);
                _mm256_storeu_ps(a.as_mut_ptr().add(8), v[1]);
            }
        }
        #[inline(always)]
        fn add(self, a: Self::F, b: Self::F) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            two!(a, b, |x, y| unsafe { _mm256_add_ps(x, y) })
        }
        #[inline(always)]
        fn sub(self, a: Self::F, b: Self::F) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            two!(a, b, |x, y| unsafe { _mm256_sub_ps(x, y) })
        }
        #[inline(always)]
        fn mul(self, a: Self::F, b: Self::F) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            two!(a, b, |x, y| unsafe { _mm256_mul_ps(x, y) })
        }
        #[inline(always)]
        fn fma(self, a: Self::F, b: Self::F, c: Self::F) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe {
                [
                    _mm256_fmadd_ps(a[0], b[0], c[0]),
                    _mm256_fmadd_ps(a[1], b[1], c[1]),
                ]
            }
        }
        #[inline(always)]
        fn fnma(self, a: Self::F, b: Self::F, c: Self::F) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe {
                [
                    _mm256_fnmadd_ps(a[0], b[0], c[0]),
                    _mm256_fnmadd_ps(a[1], b[1], c[1]),
                ]
            }
        }
        #[inline(always)]
        fn add_where(self, m: Self::M, a: Self::F, b: Self::F) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            // The mask lanes are all-ones or all-zeros, so `b & m` is `b` or +0 and `a + 0 = a`
            // for the accumulators this is used on (never −0).
            unsafe {
                [
                    _mm256_add_ps(a[0], _mm256_and_ps(b[0], m[0])),
                    _mm256_add_ps(a[1], _mm256_and_ps(b[1], m[1])),
                ]
            }
        }
        #[inline(always)]
        fn min(self, a: Self::F, b: Self::F) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            two!(a, b, |x, y| unsafe { _mm256_min_ps(x, y) })
        }
        #[inline(always)]
        fn max(self, a: Self::F, b: Self::F) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            two!(a, b, |x, y| unsafe { _mm256_max_ps(x, y) })
        }
        #[inline(always)]
        fn sqrt(self, a: Self::F) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            two!(a, |x| unsafe { _mm256_sqrt_ps(x) })
        }
        #[inline(always)]
        fn floor(self, a: Self::F) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            two!(a, |x| unsafe {
                _mm256_round_ps::<{ _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC }>(x)
            })
        }
        #[inline(always)]
        fn round(self, a: Self::F) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            two!(a, |x| unsafe {
                _mm256_round_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(x)
            })
        }
        #[inline(always)]
        fn lt(self, a: Self::F, b: Self::F) -> Self::M {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            two!(a, b, |x, y| unsafe { _mm256_cmp_ps::<_CMP_LT_OQ>(x, y) })
        }
        #[inline(always)]
        fn le(self, a: Self::F, b: Self::F) -> Self::M {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            two!(a, b, |x, y| unsafe { _mm256_cmp_ps::<_CMP_LE_OQ>(x, y) })
        }
        #[inline(always)]
        fn ge(self, a: Self::F, b: Self::F) -> Self::M {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            two!(a, b, |x, y| unsafe { _mm256_cmp_ps::<_CMP_GE_OQ>(x, y) })
        }
        #[inline(always)]
        fn le_and(self, m: Self::M, a: Self::F, b: Self::F) -> Self::M {
            self.and_m(m, self.le(a, b))
        }
        #[inline(always)]
        fn ge_and(self, m: Self::M, a: Self::F, b: Self::F) -> Self::M {
            self.and_m(m, self.ge(a, b))
        }
        #[inline(always)]
        fn and_m(self, a: Self::M, b: Self::M) -> Self::M {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            two!(a, b, |x, y| unsafe { _mm256_and_ps(x, y) })
        }
        #[inline(always)]
        fn or_m(self, a: Self::M, b: Self::M) -> Self::M {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            two!(a, b, |x, y| unsafe { _mm256_or_ps(x, y) })
        }
        #[inline(always)]
        fn not_m(self, a: Self::M) -> Self::M {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            two!(a, |x| unsafe {
                _mm256_xor_ps(x, _mm256_castsi256_ps(_mm256_set1_epi32(-1)))
            })
        }
        #[inline(always)]
        fn select(self, m: Self::M, a: Self::F, b: Self::F) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe {
                [
                    _mm256_blendv_ps(b[0], a[0], m[0]),
                    _mm256_blendv_ps(b[1], a[1], m[1]),
                ]
            }
        }
        #[inline(always)]
        fn to_bits(self, a: Self::F) -> Self::I {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            two!(a, |x| unsafe { _mm256_castps_si256(x) })
        }
        #[inline(always)]
        fn bits_f(self, a: Self::I) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            two!(a, |x| unsafe { _mm256_castsi256_ps(x) })
        }
        #[inline(always)]
        fn cvt_i(self, a: Self::F) -> Self::I {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            two!(a, |x| unsafe { _mm256_cvttps_epi32(x) })
        }
        #[inline(always)]
        fn cvt_f(self, a: Self::I) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            two!(a, |x| unsafe { _mm256_cvtepi32_ps(x) })
        }
        #[inline(always)]
        fn isplat(self, x: i32) -> Self::I {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { [_mm256_set1_epi32(x), _mm256_set1_epi32(x)] }
        }
        #[inline(always)]
        fn iadd(self, a: Self::I, b: Self::I) -> Self::I {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            two!(a, b, |x, y| unsafe { _mm256_add_epi32(x, y) })
        }
        #[inline(always)]
        fn isub(self, a: Self::I, b: Self::I) -> Self::I {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            two!(a, b, |x, y| unsafe { _mm256_sub_epi32(x, y) })
        }
        #[inline(always)]
        fn iand(self, a: Self::I, b: Self::I) -> Self::I {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            two!(a, b, |x, y| unsafe { _mm256_and_si256(x, y) })
        }
        #[inline(always)]
        fn ixor(self, a: Self::I, b: Self::I) -> Self::I {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            two!(a, b, |x, y| unsafe { _mm256_xor_si256(x, y) })
        }
        #[inline(always)]
        fn imul(self, a: Self::I, b: Self::I) -> Self::I {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            two!(a, b, |x, y| unsafe { _mm256_mullo_epi32(x, y) })
        }
        #[inline(always)]
        fn isrl<const N: u32>(self, a: Self::I) -> Self::I {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            two!(a, |x| unsafe {
                _mm256_srl_epi32(x, _mm_cvtsi32_si128(N as i32))
            })
        }
        #[inline(always)]
        fn isll<const N: u32>(self, a: Self::I) -> Self::I {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            two!(a, |x| unsafe {
                _mm256_sll_epi32(x, _mm_cvtsi32_si128(N as i32))
            })
        }
        #[inline(always)]
        fn inonzero(self, a: Self::I) -> Self::M {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            two!(a, |x| unsafe {
                let eq = _mm256_cmpeq_epi32(x, _mm256_setzero_si256());
                _mm256_castsi256_ps(_mm256_xor_si256(eq, _mm256_set1_epi32(-1)))
            })
        }
        #[inline(always)]
        fn corners(
            self,
            g: &GatherGrid<'_>,
            base: Self::I,
        ) -> (Self::F, Self::F, Self::F, Self::F) {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe {
                let lo_v = _mm256_setzero_si256();
                let hi_v = _mm256_set1_epi32(g.hi);
                // f32 index of each cell's record: 4·b (b ≤ hi, and `GatherGrid::new` bounds the cells by
                // i32::MAX / 4, so 4·b + 3 fits the 32-bit index)
                let b4 = two!(base, |x| {
                    let b = _mm256_min_epi32(_mm256_max_epi32(x, lo_v), hi_v);
                    _mm256_slli_epi32::<2>(b)
                });
                let cp = g.c.as_ptr() as *const f32;
                // SAFETY: b is clamped to [0, cells - 1], so elements 4b .. 4b + 3 of the flattened
                // records (4·cells f32) are in bounds.
                (
                    two!(b4, |x| _mm256_i32gather_ps::<4>(cp, x)),
                    two!(b4, |x| _mm256_i32gather_ps::<4>(cp.add(1), x)),
                    two!(b4, |x| _mm256_i32gather_ps::<4>(cp.add(2), x)),
                    two!(b4, |x| _mm256_i32gather_ps::<4>(cp.add(3), x)),
                )
            }
        }
        #[inline(always)]
        fn rng_load(self, s: &[u64; LANES]) -> Self::U {
            // SAFETY: `s` holds 16 u64; each unaligned load reads 4 of them.
            unsafe {
                let p = s.as_ptr() as *const __m256i;
                [
                    _mm256_loadu_si256(p),
                    _mm256_loadu_si256(p.add(1)),
                    _mm256_loadu_si256(p.add(2)),
                    _mm256_loadu_si256(p.add(3)),
                ]
            }
        }
        #[inline(always)]
        fn rng_next(self, s: &mut Self::U) -> (Self::I, Self::I) {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe {
                let g = _mm256_set1_epi64x(GAMMA as i64);
                let c1 = _mm256_set1_epi64x(MIX_C1 as i64);
                let c1h = _mm256_srli_epi64::<32>(c1);
                let c2 = _mm256_set1_epi64x(MIX_C2 as i64);
                let c2h = _mm256_srli_epi64::<32>(c2);
                let perm = _mm256_setr_epi32(0, 2, 4, 6, 1, 3, 5, 7);
                let mut p = [_mm256_setzero_si256(); 4];
                for k in 0..4 {
                    s[k] = _mm256_add_epi64(s[k], g);
                    let mut z = s[k];
                    z = mul64_avx2(_mm256_xor_si256(z, _mm256_srli_epi64::<30>(z)), c1, c1h);
                    z = mul64_avx2(_mm256_xor_si256(z, _mm256_srli_epi64::<27>(z)), c2, c2h);
                    z = _mm256_xor_si256(z, _mm256_srli_epi64::<31>(z));
                    // low 128 bits: the low dwords of the 4 lanes; high 128 bits: their high dwords.
                    p[k] = _mm256_permutevar8x32_epi32(z, perm);
                }
                let lo0 = _mm256_permute2x128_si256::<0x20>(p[0], p[1]);
                let hi0 = _mm256_permute2x128_si256::<0x31>(p[0], p[1]);
                let lo1 = _mm256_permute2x128_si256::<0x20>(p[2], p[3]);
                let hi1 = _mm256_permute2x128_si256::<0x31>(p[2], p[3]);
                let mask = _mm256_set1_epi32(0xFF_FFFF);
                (
                    [_mm256_srli_epi32::<9>(hi0), _mm256_srli_epi32::<9>(hi1)],
                    [_mm256_and_si256(lo0, mask), _mm256_and_si256(lo1, mask)],
                )
            }
        }
        #[inline(always)]
        fn widen(self, a: Self::F) -> Self::D {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe {
                [
                    _mm256_cvtps_pd(_mm256_castps256_ps128(a[0])),
                    _mm256_cvtps_pd(_mm256_extractf128_ps::<1>(a[0])),
                    _mm256_cvtps_pd(_mm256_castps256_ps128(a[1])),
                    _mm256_cvtps_pd(_mm256_extractf128_ps::<1>(a[1])),
                ]
            }
        }
        #[inline(always)]
        fn hsum(self, v: Self::D) -> f64 {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe {
                // v[0] = lanes 0..4, v[1] = 4..8, v[2] = 8..12, v[3] = 12..16
                let a0 = _mm256_add_pd(v[0], v[2]); // a_0..a_3
                let a1 = _mm256_add_pd(v[1], v[3]); // a_4..a_7
                let b = _mm256_add_pd(a0, a1); // b_0..b_3
                let c = _mm_add_pd(_mm256_castpd256_pd128(b), _mm256_extractf128_pd::<1>(b));
                _mm_cvtsd_f64(_mm_add_sd(c, _mm_unpackhi_pd(c, c)))
            }
        }
    }

    impl Simd for Avx512 {
        type F = __m512;
        type I = __m512i;
        type M = __mmask16;
        type U = [__m512i; 2];
        type D = [__m512d; 2];

        #[inline(always)]
        fn splat(self, x: f32) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_set1_ps(x) }
        }
        #[inline(always)]
        fn load(self, a: &[f32; LANES]) -> Self::F {
            // SAFETY: `a` holds exactly 16 f32; the load is unaligned.
            unsafe { _mm512_loadu_ps(a.as_ptr()) }
        }
        #[inline(always)]
        fn store(self, v: Self::F, a: &mut [f32; LANES]) {
            // SAFETY: `a` holds exactly 16 f32; the store is unaligned.
            unsafe { _mm512_storeu_ps(a.as_mut_ptr(), v) }
        }
        #[inline(always)]
        fn add(self, a: Self::F, b: Self::F) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_add_ps(a, b) }
        }
        #[inline(always)]
        fn sub(self, a: Self::F, b: Self::F) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_sub_ps(a, b) }
        }
        #[inline(always)]
        fn mul(self, a: Self::F, b: Self::F) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_mul_ps(a, b) }
        }
        #[inline(always)]
        fn fma(self, a: Self::F, b: Self::F, c: Self::F) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_fmadd_ps(a, b, c) }
        }
        #[inline(always)]
        fn fnma(self, a: Self::F, b: Self::F, c: Self::F) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_fnmadd_ps(a, b, c) }
        }
        #[inline(always)]
        fn add_where(self, m: Self::M, a: Self::F, b: Self::F) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_mask_add_ps(a, m, a, b) }
        }
        #[inline(always)]
        fn min(self, a: Self::F, b: Self::F) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_min_ps(a, b) }
        }
        #[inline(always)]
        fn max(self, a: Self::F, b: Self::F) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_max_ps(a, b) }
        }
        #[inline(always)]
        fn sqrt(self, a: Self::F) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_sqrt_ps(a) }
        }
        #[inline(always)]
        fn floor(self, a: Self::F) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC }>(a) }
        }
        #[inline(always)]
        fn round(self, a: Self::F) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(a) }
        }
        #[inline(always)]
        fn lt(self, a: Self::F, b: Self::F) -> Self::M {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_cmp_ps_mask::<_CMP_LT_OQ>(a, b) }
        }
        #[inline(always)]
        fn le(self, a: Self::F, b: Self::F) -> Self::M {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_cmp_ps_mask::<_CMP_LE_OQ>(a, b) }
        }
        #[inline(always)]
        fn ge(self, a: Self::F, b: Self::F) -> Self::M {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_cmp_ps_mask::<_CMP_GE_OQ>(a, b) }
        }
        #[inline(always)]
        fn le_and(self, m: Self::M, a: Self::F, b: Self::F) -> Self::M {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_mask_cmp_ps_mask::<_CMP_LE_OQ>(m, a, b) }
        }
        #[inline(always)]
        fn ge_and(self, m: Self::M, a: Self::F, b: Self::F) -> Self::M {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_mask_cmp_ps_mask::<_CMP_GE_OQ>(m, a, b) }
        }
        #[inline(always)]
        fn and_m(self, a: Self::M, b: Self::M) -> Self::M {
            a & b
        }
        #[inline(always)]
        fn or_m(self, a: Self::M, b: Self::M) -> Self::M {
            a | b
        }
        #[inline(always)]
        fn not_m(self, a: Self::M) -> Self::M {
            !a
        }
        #[inline(always)]
        fn select(self, m: Self::M, a: Self::F, b: Self::F) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_mask_blend_ps(m, b, a) }
        }
        #[inline(always)]
        fn to_bits(self, a: Self::F) -> Self::I {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_castps_si512(a) }
        }
        #[inline(always)]
        fn bits_f(self, a: Self::I) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_castsi512_ps(a) }
        }
        #[inline(always)]
        fn cvt_i(self, a: Self::F) -> Self::I {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_cvttps_epi32(a) }
        }
        #[inline(always)]
        fn cvt_f(self, a: Self::I) -> Self::F {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_cvtepi32_ps(a) }
        }
        #[inline(always)]
        fn isplat(self, x: i32) -> Self::I {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_set1_epi32(x) }
        }
        #[inline(always)]
        fn iadd(self, a: Self::I, b: Self::I) -> Self::I {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_add_epi32(a, b) }
        }
        #[inline(always)]
        fn isub(self, a: Self::I, b: Self::I) -> Self::I {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_sub_epi32(a, b) }
        }
        #[inline(always)]
        fn iand(self, a: Self::I, b: Self::I) -> Self::I {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_and_si512(a, b) }
        }
        #[inline(always)]
        fn ixor(self, a: Self::I, b: Self::I) -> Self::I {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_xor_si512(a, b) }
        }
        #[inline(always)]
        fn imul(self, a: Self::I, b: Self::I) -> Self::I {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_mullo_epi32(a, b) }
        }
        #[inline(always)]
        fn isrl<const N: u32>(self, a: Self::I) -> Self::I {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_srl_epi32(a, _mm_cvtsi32_si128(N as i32)) }
        }
        #[inline(always)]
        fn isll<const N: u32>(self, a: Self::I) -> Self::I {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_sll_epi32(a, _mm_cvtsi32_si128(N as i32)) }
        }
        #[inline(always)]
        fn inonzero(self, a: Self::I) -> Self::M {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe { _mm512_test_epi32_mask(a, a) }
        }
        #[inline(always)]
        fn corners(
            self,
            g: &GatherGrid<'_>,
            base: Self::I,
        ) -> (Self::F, Self::F, Self::F, Self::F) {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe {
                let b = _mm512_min_epi32(
                    _mm512_max_epi32(base, _mm512_setzero_si512()),
                    _mm512_set1_epi32(g.hi),
                );
                // Each lane's 16-byte record by one 128-bit load (on AMD cores sixteen loads and a 4×4
                // transpose per 128-bit block issue faster than 8-lane gathers): vector `r_k` holds the
                // records of lanes k, k + 4, k + 8, k + 12 in its blocks 0..3, so the in-block transpose
                // leaves c0, c_y, c_x, c_xy of lanes 0..15 in order.
                let mut idx = [0i32; LANES];
                _mm512_storeu_si512(idx.as_mut_ptr() as *mut _, b);
                let cp = g.c.as_ptr() as *const f32;
                // SAFETY: every idx is clamped to [0, cells - 1]; record idx spans f32 4·idx .. 4·idx + 3.
                let ld = |i: usize| _mm_loadu_ps(cp.add(4 * idx[i] as usize));
                let row = |k: usize| {
                    let z = _mm512_castps128_ps512(ld(k));
                    let z = _mm512_insertf32x4::<1>(z, ld(k + 4));
                    let z = _mm512_insertf32x4::<2>(z, ld(k + 8));
                    _mm512_insertf32x4::<3>(z, ld(k + 12))
                };
                let (r0, r1, r2, r3) = (row(0), row(1), row(2), row(3));
                let t0 = _mm512_unpacklo_ps(r0, r1);
                let t1 = _mm512_unpackhi_ps(r0, r1);
                let t2 = _mm512_unpacklo_ps(r2, r3);
                let t3 = _mm512_unpackhi_ps(r2, r3);
                let pd = _mm512_castps_pd;
                let ps = _mm512_castpd_ps;
                (
                    ps(_mm512_unpacklo_pd(pd(t0), pd(t2))),
                    ps(_mm512_unpackhi_pd(pd(t0), pd(t2))),
                    ps(_mm512_unpacklo_pd(pd(t1), pd(t3))),
                    ps(_mm512_unpackhi_pd(pd(t1), pd(t3))),
                )
            }
        }
        #[inline(always)]
        fn rng_load(self, s: &[u64; LANES]) -> Self::U {
            // SAFETY: `s` holds 16 u64; each unaligned load reads 8 of them.
            unsafe {
                [
                    _mm512_loadu_si512(s.as_ptr() as *const _),
                    _mm512_loadu_si512(s.as_ptr().add(8) as *const _),
                ]
            }
        }
        #[inline(always)]
        fn rng_next(self, s: &mut Self::U) -> (Self::I, Self::I) {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe {
                let g = _mm512_set1_epi64(GAMMA as i64);
                let c1 = _mm512_set1_epi64(MIX_C1 as i64);
                let c2 = _mm512_set1_epi64(MIX_C2 as i64);
                let mut z = [_mm512_setzero_si512(); 2];
                for k in 0..2 {
                    s[k] = _mm512_add_epi64(s[k], g);
                    let mut v = s[k];
                    v = _mm512_mullo_epi64(_mm512_xor_si512(v, _mm512_srli_epi64::<30>(v)), c1);
                    v = _mm512_mullo_epi64(_mm512_xor_si512(v, _mm512_srli_epi64::<27>(v)), c2);
                    z[k] = _mm512_xor_si512(v, _mm512_srli_epi64::<31>(v));
                }
                let even =
                    _mm512_setr_epi32(0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30);
                let odd =
                    _mm512_setr_epi32(1, 3, 5, 7, 9, 11, 13, 15, 17, 19, 21, 23, 25, 27, 29, 31);
                let lo = _mm512_permutex2var_epi32(z[0], even, z[1]);
                let hi = _mm512_permutex2var_epi32(z[0], odd, z[1]);
                (
                    _mm512_srli_epi32::<9>(hi),
                    _mm512_and_si512(lo, _mm512_set1_epi32(0xFF_FFFF)),
                )
            }
        }
        #[inline(always)]
        fn widen(self, a: Self::F) -> Self::D {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe {
                [
                    _mm512_cvtps_pd(_mm512_castps512_ps256(a)),
                    _mm512_cvtps_pd(_mm512_extractf32x8_ps::<1>(a)),
                ]
            }
        }
        #[inline(always)]
        fn hsum(self, v: Self::D) -> f64 {
            // SAFETY: the token proves the required CPU features (see the note above the impls).
            unsafe {
                let a = _mm512_add_pd(v[0], v[1]); // a_0..a_7
                let b = _mm256_add_pd(_mm512_castpd512_pd256(a), _mm512_extractf64x4_pd::<1>(a)); // b_0..b_3
                let c = _mm_add_pd(_mm256_castpd256_pd128(b), _mm256_extractf128_pd::<1>(b));
                _mm_cvtsd_f64(_mm_add_sd(c, _mm_unpackhi_pd(c, c)))
            }
        }
    }

    use crate::kernel::{BlockResult, BlockScratch, Ctx, run_block};

    // The kernel is generic and `#[inline(always)]`: instantiated inside these functions, which are
    // compiled for the backend's features, its trait calls and the intrinsics inline into vector code.
    #[target_feature(enable = "avx2,fma")]
    fn run_block_avx2(
        tok: Avx2,
        ctx: &Ctx<'_>,
        block: usize,
        sc: &mut BlockScratch,
        out: &mut BlockResult,
    ) {
        run_block(tok, ctx, block, sc, out)
    }

    #[target_feature(enable = "avx512f,avx512dq,avx2,fma")]
    fn run_block_avx512(
        tok: Avx512,
        ctx: &Ctx<'_>,
        block: usize,
        sc: &mut BlockScratch,
        out: &mut BlockResult,
    ) {
        run_block(tok, ctx, block, sc, out)
    }

    impl Avx2 {
        #[inline]
        pub(crate) fn run_block(
            self,
            ctx: &Ctx<'_>,
            block: usize,
            sc: &mut BlockScratch,
            out: &mut BlockResult,
        ) {
            // SAFETY: `self` exists only if AVX2 and FMA were detected at run time.
            unsafe { run_block_avx2(self, ctx, block, sc, out) }
        }
    }

    impl Avx512 {
        #[inline]
        pub(crate) fn run_block(
            self,
            ctx: &Ctx<'_>,
            block: usize,
            sc: &mut BlockScratch,
            out: &mut BlockResult,
        ) {
            // SAFETY: `self` exists only if AVX-512F/DQ, AVX2 and FMA were detected at run time.
            unsafe { run_block_avx512(self, ctx, block, sc, out) }
        }
    }
}
