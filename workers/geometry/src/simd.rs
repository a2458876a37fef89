//! Runtime CPU dispatch of the vectorisable kernels (RANSAC scoring, plane moments, visibility phase A).
//!
//! Each kernel is written once, in safe portable Rust with explicit 8-lane (or per-point, lane-free)
//! arithmetic, and compiled twice: for the baseline target and, on x86-64, for AVX2 (8 f32 lanes per
//! instruction instead of 4). FMA is deliberately *not* enabled, and Rust never contracts `a * b + c`,
//! so both builds execute the same IEEE operations in the same order and return identical bits: the
//! dispatch changes speed only, never results (a test checks this), so frames stay reproducible across
//! machines.
#![allow(unsafe_code)]

use crate::bev::{Kernel, PhaseA};
use crate::edt::Envelope;
use crate::plane::Moments;
use crate::{ClassGrid, EdtScratch, Esdf, UnknownPolicy};

/// Whether this CPU executes AVX2 (detected once, then cached by std).
#[cfg(target_arch = "x86_64")]
#[inline]
fn avx2() -> bool {
    std::arch::is_x86_feature_detected!("avx2")
}

/// Defines `$name`, which runs `$portable` compiled for AVX2 (as `$avx2`) where the CPU has AVX2 and as
/// the baseline build elsewhere.
macro_rules! dispatched {
    ($(#[$doc:meta])* $name:ident, $avx2:ident, $portable:path, ($($arg:ident: $ty:ty),*) -> $ret:ty) => {
        $(#[$doc])*
        #[inline]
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
    /// [`crate::edt::signed_esdf_prepare`], dispatched.
    esdf_prepare, esdf_prepare_avx2, crate::edt::signed_esdf_prepare,
    (classes: &ClassGrid, policy: UnknownPolicy, scratch: &mut EdtScratch, out: &mut Esdf) -> bool
);

dispatched!(
    /// [`crate::edt::signed_esdf_rows`], dispatched.
    esdf_rows, esdf_rows_avx2, crate::edt::signed_esdf_rows,
    (cls: &[u8], gp: &[u16], gn: &[u16], out: &mut [f32], ny: usize, res: f64, diag: f32,
     d_pos: &mut Vec<u32>, d_neg: &mut Vec<u32>, stack: &mut Envelope) -> ()
);

dispatched!(
    /// [`crate::edt::signed_esdf_kernel`], dispatched.
    signed_esdf, signed_esdf_avx2, crate::edt::signed_esdf_kernel,
    (classes: &ClassGrid, policy: UnknownPolicy, scratch: &mut EdtScratch, out: &mut Esdf) -> ()
);

#[cfg(test)]
mod tests {
    use crate::rng::Stream;
    use crate::{EdtScratch, Esdf, UnknownPolicy};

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
            for (nx, ny) in [(200, 200), (37, 61), (1, 9)] {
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
                    let mut es = EdtScratch::default();
                    // SAFETY: AVX2 was detected above.
                    unsafe { super::signed_esdf_avx2(&classes, policy, &mut es, &mut fast) };
                    crate::edt::signed_esdf_kernel(&classes, policy, &mut es, &mut slow);
                    let bits = |g: &Esdf| g.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(&fast), bits(&slow));
                }
            }
            return;
        }
        eprintln!("skipped: this CPU has no AVX2, only the portable kernels run");
    }
}
