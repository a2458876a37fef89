//! Runtime CPU dispatch of the vectorisable kernels (RANSAC scoring, plane moments, visibility phase A,
//! the signed ESDF).
//!
//! Each kernel is written once, in safe portable Rust with explicit 8-lane (or per-point, lane-free)
//! arithmetic, and compiled twice: for the baseline target and, on x86-64, for AVX2 (8 f32 lanes per
//! instruction instead of 4); the ESDF also a third time for AVX-512. The one hand-written kernel is the
//! AVX-512 compaction of the valid points ([`gather_avx512`]: permutes and compressing stores, which
//! copy floats and compute nothing). FMA is deliberately *not* enabled, and Rust never contracts `a * b + c`,
//! so both builds execute the same IEEE operations in the same order and return identical bits: the
//! dispatch changes speed only, never results (a test checks this), so frames stay reproducible across
//! machines.
#![allow(unsafe_code)]

use crate::bev::{Kernel, PhaseA};
use crate::edt::{EsdfPart, Part};
use crate::plane::Moments;

/// Whether this CPU executes AVX2 (detected once, then cached by std).
#[cfg(target_arch = "x86_64")]
#[inline]
fn avx2() -> bool {
    std::arch::is_x86_feature_detected!("avx2")
}

/// Whether this CPU executes the AVX-512 subset the AVX-512 builds use (detected once, then cached by
/// std).
#[cfg(target_arch = "x86_64")]
#[inline]
fn avx512() -> bool {
    std::arch::is_x86_feature_detected!("avx512f")
        && std::arch::is_x86_feature_detected!("avx512bw")
        && std::arch::is_x86_feature_detected!("avx512vl")
        && std::arch::is_x86_feature_detected!("avx512dq")
}

/// Defines `$name`, which runs `$portable` compiled for AVX2 (as `$avx2`) where the CPU has AVX2 and as
/// the baseline build elsewhere; with two more names, compiled for AVX-512 (as `$avx512`) first where
/// the CPU has that, else dispatched as before (as `$tier2`).
macro_rules! dispatched {
    // with an AVX-512 build tried first, then the AVX2 dispatch `$tier2`
    ($(#[$doc:meta])* $name:ident, $tier2:ident, $avx2:ident, $avx512:ident, $portable:path,
     ($($arg:ident: $ty:ty),*) -> $ret:ty) => {
        $(#[$doc])*
        #[inline]
        pub(crate) fn $name($($arg: $ty),*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            if avx512() {
                // SAFETY: the AVX-512 build only requires the features `avx512()` just detected.
                return unsafe { $avx512($($arg),*) };
            }
            $tier2($($arg),*)
        }

        dispatched!(
            /// The AVX2-or-baseline tier.
            $tier2, $avx2, $portable, ($($arg: $ty),*) -> $ret
        );

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,avx512f,avx512bw,avx512vl,avx512dq")]
        fn $avx512($($arg: $ty),*) -> $ret {
            $portable($($arg),*)
        }
    };
    ($(#[$doc:meta])* $name:ident, $avx2:ident, $portable:path, ($($arg:ident: $ty:ty),*) -> $ret:ty) => {
        $(#[$doc])*
        #[inline]
        #[allow(clippy::too_many_arguments)]
        pub(crate) fn $name($($arg: $ty),*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            if avx2() {
                // SAFETY: the AVX2 build only requires AVX2, which `avx2()` just detected on this CPU.
                return unsafe { $avx2($($arg),*) };
            }
            $portable($($arg),*)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2")]
        #[allow(clippy::too_many_arguments)]
        fn $avx2($($arg: $ty),*) -> $ret {
            $portable($($arg),*)
        }
    };
}

dispatched!(
    /// [`crate::plane::score`], dispatched.
    score, score_avx2, crate::plane::score,
    (xs: &[f32], ys: &[f32], zs: &[f32], n: &[f64; 3], d: f64, thr: f64, margin: f64) -> (usize, usize)
);

dispatched!(
    /// [`crate::plane::block_sums`] with every moment, dispatched.
    moments, moments_avx2, crate::plane::block_sums::<true>,
    (xs: &[f32], ys: &[f32], zs: &[f32], n: &[f64; 3], d: f64, thr: f64) -> Moments
);

dispatched!(
    /// [`crate::plane::block_sums`] with the counts and Σ r² only, dispatched.
    inlier_residuals, inlier_residuals_avx2, crate::plane::block_sums::<false>,
    (xs: &[f32], ys: &[f32], zs: &[f32], n: &[f64; 3], d: f64, thr: f64) -> Moments
);

dispatched!(
    /// [`crate::plane::validity`], dispatched.
    validity, validity_avx2, crate::plane::validity,
    (pts: &[[f32; 3]], mask: Option<&[u8]>, ok: &mut [u8]) -> ()
);

dispatched!(
    /// [`crate::bev::phase_a`], dispatched.
    vis_phase_a, phase_a_avx2, crate::bev::phase_a,
    (k: &Kernel, xs: &[f32], ys: &[f32], zs: &[f32], out: &mut PhaseA) -> u32
);

dispatched!(
    /// [`crate::edt::esdf_part`] (both passes and the metres of one thread's rows), dispatched: AVX-512,
    /// else AVX2, else the baseline build. The AVX-512 build has twice the lanes of AVX2 in the pass-1
    /// sweeps, the site masks and the conversion to metres; integer and correctly rounded IEEE
    /// operations only, so its bits equal the other builds'.
    esdf_part, esdf_part_tier2, esdf_part_avx2, esdf_part_avx512, crate::edt::esdf_part,
    (p: Part, part: &mut EsdfPart, out: &mut [f32]) -> ()
);

/// [`crate::plane::gather_valid`]'s compaction with AVX-512 where the CPU has it: the valid points of
/// `pts` (all coordinates finite, mask byte non-zero if there is a mask) appended in order to
/// `xs`/`ys`/`zs` from index `k`, sixteen points per step (a deinterleave by two-source permutes, the
/// validity as a lane mask, compressing stores). Returns the new count, or `None` where AVX-512 is
/// missing or the arguments do not fit (the caller then runs the portable loop). The copied floats and
/// their order are those of the portable loop, so the outputs are identical.
#[cfg(target_arch = "x86_64")]
pub(crate) fn gather_avx512(
    pts: &[[f32; 3]],
    mask: Option<&[u8]>,
    xs: &mut [f32],
    ys: &mut [f32],
    zs: &mut [f32],
    k: usize,
) -> Option<usize> {
    let n = pts.len();
    let room = k.checked_add(n)?;
    if !avx512() || xs.len() < room || ys.len() < room || zs.len() < room {
        return None;
    }
    if mask.is_some_and(|m| m.len() < n) {
        return None;
    }
    // SAFETY: the features were detected just above; the lengths were checked (see the function).
    Some(unsafe { gather_avx512_body(pts, mask, xs, ys, zs, k) })
}

#[cfg(not(target_arch = "x86_64"))]
pub(crate) fn gather_avx512(
    _: &[[f32; 3]],
    _: Option<&[u8]>,
    _: &mut [f32],
    _: &mut [f32],
    _: &mut [f32],
    _: usize,
) -> Option<usize> {
    None
}

/// The body of [`gather_avx512`]. Requires `xs`, `ys`, `zs` to hold `k + pts.len()` floats and `mask`
/// (if any) `pts.len()` bytes: at most one float per point is stored after index `k`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
fn gather_avx512_body(
    pts: &[[f32; 3]],
    mask: Option<&[u8]>,
    xs: &mut [f32],
    ys: &mut [f32],
    zs: &mut [f32],
    mut k: usize,
) -> usize {
    use std::arch::x86_64::*;
    let n = pts.len();
    let blocks = n / 16;
    // lane i of x / y / z is float 3i / 3i + 1 / 3i + 2 of the block: first from the pair (a, b)
    // (indices 0..32), then the remaining lanes from c (16 + index within c)
    let ix_ab = _mm512_setr_epi32(0, 3, 6, 9, 12, 15, 18, 21, 24, 27, 30, 0, 0, 0, 0, 0);
    let ix_c = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 17, 20, 23, 26, 29);
    let iy_ab = _mm512_setr_epi32(1, 4, 7, 10, 13, 16, 19, 22, 25, 28, 31, 0, 0, 0, 0, 0);
    let iy_c = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 18, 21, 24, 27, 30);
    let iz_ab = _mm512_setr_epi32(2, 5, 8, 11, 14, 17, 20, 23, 26, 29, 0, 0, 0, 0, 0, 0);
    let iz_c = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 16, 19, 22, 25, 28, 31);
    let zero = _mm512_setzero_ps();
    let base = pts.as_ptr() as *const f32;
    for b in 0..blocks {
        // SAFETY: block b covers floats 48b..48b + 48 of the 3n floats of `pts`, and mask bytes
        // 16b..16b + 16 of at least n; each store writes popcount(m) ≤ 16 floats from index k, and k
        // stays at most (the initial k) + (the points before this block), so k + 16 ≤ the checked room.
        unsafe {
            let p = base.add(48 * b);
            let (a, bb, c) = (
                _mm512_loadu_ps(p),
                _mm512_loadu_ps(p.add(16)),
                _mm512_loadu_ps(p.add(32)),
            );
            let x = _mm512_permutex2var_ps(_mm512_permutex2var_ps(a, ix_ab, bb), ix_c, c);
            let y = _mm512_permutex2var_ps(_mm512_permutex2var_ps(a, iy_ab, bb), iy_c, c);
            let z = _mm512_permutex2var_ps(_mm512_permutex2var_ps(a, iz_ab, bb), iz_c, c);
            // (x − x) + (y − y) + (z − z) == 0 exactly when all three are finite, as `all_finite`
            let s = _mm512_add_ps(
                _mm512_add_ps(_mm512_sub_ps(x, x), _mm512_sub_ps(y, y)),
                _mm512_sub_ps(z, z),
            );
            let mut m = _mm512_cmp_ps_mask::<_CMP_EQ_OQ>(s, zero);
            if let Some(mk) = mask {
                let v = _mm_loadu_si128(mk.as_ptr().add(16 * b) as *const __m128i);
                m &= _mm_cmpneq_epi8_mask(v, _mm_setzero_si128());
            }
            _mm512_mask_compressstoreu_ps(xs.as_mut_ptr().add(k) as _, m, x);
            _mm512_mask_compressstoreu_ps(ys.as_mut_ptr().add(k) as _, m, y);
            _mm512_mask_compressstoreu_ps(zs.as_mut_ptr().add(k) as _, m, z);
            k += m.count_ones() as usize;
        }
    }
    for (i, p) in pts.iter().enumerate().skip(16 * blocks) {
        if crate::plane::all_finite(p) && mask.is_none_or(|mk| mk[i] != 0) {
            xs[k] = p[0];
            ys[k] = p[1];
            zs[k] = p[2];
            k += 1;
        }
    }
    k
}

#[cfg(test)]
mod tests {
    use crate::edt::{EsdfPart, Part};
    use crate::rng::Stream;
    use crate::{Esdf, UnknownPolicy};

    /// Points of a noisy tilted floor, a few walls' worth of scattered points, and awkward values.
    fn cloud(n: usize, seed: u64) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let mut r = Stream::new(seed, 7);
        let (mut xs, mut ys, mut zs) = (Vec::new(), Vec::new(), Vec::new());
        for i in 0..n {
            let (u, v, w) = (r.unit_f64(), r.unit_f64(), r.unit_f64());
            let (x, z) = (-4.0 + 8.0 * u, 0.5 + 9.5 * v);
            let y = if i % 3 == 0 {
                -2.0 + 4.0 * w // clutter
            } else {
                1.2 + 0.1 * z + 0.03 * (w - 0.5) // floor below the camera
            };
            xs.push(x as f32);
            ys.push(y as f32);
            zs.push(z as f32);
        }
        for (k, v) in [0.0f32, -0.0, 1e-7, 1e6, -1e6].into_iter().enumerate() {
            xs[k] = v;
        }
        (xs, ys, zs)
    }

    /// The AVX-512 compaction of the valid points returns exactly the portable selection, in order.
    #[test]
    fn gather_avx512_equals_the_portable_selection() {
        #[cfg(target_arch = "x86_64")]
        if super::avx512() {
            let vals = [
                0.5f32,
                -1.5,
                f32::INFINITY,
                f32::NEG_INFINITY,
                f32::NAN,
                f32::MAX,
                -0.0,
            ];
            let mut r = Stream::new(9, 9);
            for n in [0usize, 1, 15, 16, 17, 31, 32, 33, 1000, 4099] {
                let pts: Vec<[f32; 3]> = (0..n)
                    .map(|_| {
                        let mut p = [0f32; 3];
                        for v in p.iter_mut() {
                            *v = if r.below(4) == 0 {
                                vals[r.below(vals.len())]
                            } else {
                                r.unit_f64() as f32
                            };
                        }
                        p
                    })
                    .collect();
                let mask: Vec<u8> = (0..n).map(|_| [0u8, 1, 7, 255][r.below(4)]).collect();
                for m in [None, Some(&mask[..])] {
                    let keep: Vec<[f32; 3]> = pts
                        .iter()
                        .enumerate()
                        .filter(|&(i, p)| {
                            crate::plane::all_finite(p) && m.is_none_or(|m| m[i] != 0)
                        })
                        .map(|(_, p)| *p)
                        .collect();
                    for k0 in [0usize, 3] {
                        let (mut xs, mut ys, mut zs) =
                            (vec![7f32; k0 + n], vec![7f32; k0 + n], vec![7f32; k0 + n]);
                        let k = super::gather_avx512(&pts, m, &mut xs, &mut ys, &mut zs, k0)
                            .expect("avx512");
                        assert_eq!(k, k0 + keep.len(), "n = {n}");
                        for (j, p) in keep.iter().enumerate() {
                            let got = [xs[k0 + j], ys[k0 + j], zs[k0 + j]];
                            assert_eq!(
                                got.map(f32::to_bits),
                                p.map(f32::to_bits),
                                "n = {n}, point {j}"
                            );
                        }
                        assert!(xs[..k0].iter().all(|&v| v == 7.0));
                    }
                    // too little room: declined, not written out of bounds
                    if n > 0 {
                        let (mut xs, mut ys, mut zs) =
                            (vec![0f32; n - 1], vec![0f32; n], vec![0f32; n]);
                        assert!(
                            super::gather_avx512(&pts, m, &mut xs, &mut ys, &mut zs, 0).is_none()
                        );
                    }
                }
            }
            return;
        }
        eprintln!("skipped: this CPU has no AVX-512");
    }

    /// The AVX2 builds return the same bits as the portable ones.
    #[test]
    fn dispatched_kernels_equal_the_portable_ones() {
        #[cfg(target_arch = "x86_64")]
        if super::avx2() {
            for (seed, n) in [(1u64, 2048usize), (2, 1029), (3, 7), (4, 300_001)] {
                let (xs, ys, zs) = cloud(n, seed);
                for (pn, d) in [
                    ([0.0f64, -0.995, 0.0998], 1.2),
                    ([0.3, -0.9, 0.316], 0.8),
                    ([1.0, 0.0, 0.0], 3.0),
                ] {
                    let l = (pn[0] * pn[0] + pn[1] * pn[1] + pn[2] * pn[2]).sqrt();
                    let pn = [pn[0] / l, pn[1] / l, pn[2] / l];
                    for (thr, margin) in [(0.04, 0.12), (0.5, 0.0)] {
                        // SAFETY: AVX2 was detected above.
                        let fast = unsafe { super::score_avx2(&xs, &ys, &zs, &pn, d, thr, margin) };
                        let slow = crate::plane::score(&xs, &ys, &zs, &pn, d, thr, margin);
                        assert_eq!(fast, slow);
                        // SAFETY: AVX2 was detected above.
                        let fast = unsafe { super::moments_avx2(&xs, &ys, &zs, &pn, d, thr) };
                        let slow = crate::plane::block_sums::<true>(&xs, &ys, &zs, &pn, d, thr);
                        assert_eq!(format!("{fast:?}"), format!("{slow:?}"));
                        // SAFETY: AVX2 was detected above.
                        let fast =
                            unsafe { super::inlier_residuals_avx2(&xs, &ys, &zs, &pn, d, thr) };
                        let slow = crate::plane::block_sums::<false>(&xs, &ys, &zs, &pn, d, thr);
                        assert_eq!(format!("{fast:?}"), format!("{slow:?}"));
                    }
                }
            }
            // validity: every combination of finite / ±∞ / NaN coordinates and zero / non-zero mask
            let vals = [
                0.0f32,
                -1.5,
                f32::INFINITY,
                f32::NEG_INFINITY,
                f32::NAN,
                f32::MAX,
            ];
            let mut pts = Vec::new();
            for a in vals {
                for b in vals {
                    for c in vals {
                        pts.push([a, b, c]);
                    }
                }
            }
            let mask: Vec<u8> = (0..pts.len()).map(|i| (i % 3) as u8).collect();
            for m in [None, Some(&mask[..])] {
                let (mut fast, mut slow) = (vec![9u8; pts.len()], vec![7u8; pts.len()]);
                // SAFETY: AVX2 was detected above.
                unsafe { super::validity_avx2(&pts, m, &mut fast) };
                crate::plane::validity(&pts, m, &mut slow);
                assert_eq!(fast, slow);
                let expect: Vec<u8> = pts
                    .iter()
                    .enumerate()
                    .map(|(i, p)| {
                        (p.iter().all(|v| v.is_finite()) && m.is_none_or(|m| m[i] != 0)) as u8
                    })
                    .collect();
                assert_eq!(slow, expect);
            }
            // signed ESDF of random class grids, both policies
            let mut r = Stream::new(5, 5);
            for (nx, ny) in [(200, 200), (37, 61), (1, 9), (9, 66), (5, 130)] {
                let spec = crate::GridSpec {
                    nx,
                    ny,
                    ..crate::GridSpec::default()
                };
                let data = (0..spec.len()).map(|_| r.below(3) as u8).collect();
                let classes = crate::Grid { spec, data };
                for policy in [UnknownPolicy::Paper, UnknownPolicy::UnknownIsObstacle] {
                    let (mut fast, mut slow) = (
                        crate::Grid::filled(spec, 0f32),
                        crate::Grid::filled(spec, 0f32),
                    );
                    let uio = policy == UnknownPolicy::UnknownIsObstacle;
                    let res = spec.resolution as f64;
                    let diag = ((nx as f64 * res).hypot(ny as f64 * res)) as f32;
                    let part = |r0, r1| Part {
                        cls: &classes.data,
                        ny,
                        r0,
                        r1,
                        uio,
                        res,
                        diag,
                    };
                    let bits = |g: &Esdf| g.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                    // the whole grid, and every split into two parts (carry rows on both sides)
                    for r in [0, 1, nx / 2, nx - 1, nx] {
                        let mut ps = [EsdfPart::default(), EsdfPart::default()];
                        let (s0, s1) = slow.data.split_at_mut(r * ny);
                        crate::edt::esdf_part(part(0, r), &mut ps[0], s0);
                        crate::edt::esdf_part(part(r, nx), &mut ps[1], s1);
                        fast.data.fill(f32::NAN);
                        let (f0, f1) = fast.data.split_at_mut(r * ny);
                        // SAFETY: AVX2 was detected above.
                        unsafe {
                            super::esdf_part_avx2(part(0, r), &mut ps[0], f0);
                            super::esdf_part_avx2(part(r, nx), &mut ps[1], f1);
                        }
                        assert_eq!(bits(&fast), bits(&slow));
                        if super::avx512() {
                            fast.data.fill(f32::NAN);
                            let (w0, w1) = fast.data.split_at_mut(r * ny);
                            // SAFETY: the AVX-512 subset was detected just above.
                            unsafe {
                                super::esdf_part_avx512(part(0, r), &mut ps[0], w0);
                                super::esdf_part_avx512(part(r, nx), &mut ps[1], w1);
                            }
                            assert_eq!(bits(&fast), bits(&slow));
                        }
                        let whole = crate::signed_esdf(&classes, policy);
                        assert_eq!(bits(&whole), bits(&slow), "{nx}x{ny} split at {r}");
                    }
                }
            }
            return;
        }
        eprintln!("skipped: this CPU has no AVX2, only the portable kernels run");
    }
}
