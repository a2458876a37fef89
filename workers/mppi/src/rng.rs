//! The noise stream. Counter-based: the pair of standard normals for (key, iteration, sample k, step t)
//! is a pure function of those numbers.
//!
//! - `iteration_key(key, it)` absorbs `seed`, `frame_id` and `goal_index << 32 | it` into 64 bits with
//!   SplitMix64's bijective finaliser (`h = mix64(h ^ word)` per word, from a fixed constant).
//! - Sample k's stream is SplitMix64 started at `key_it + k·H·γ` (γ = the golden-ratio Weyl increment);
//!   step t takes `z = mix64(key_it + (k·H + t + 1)·γ)`, i.e. the SplitMix64 output for counter k·H + t.
//! - Box–Muller on `z`: `u1 = (2·(z >> 41) + 1) / 2^24` (23 bits, never 0 or 1); with `b = z & 0xFFFFFF`,
//!   `a = (b & 0x3FFFFF)·(π/2)/2^22 − π/4`, `c = ±cos a` (minus where bit 23 of `b` is set),
//!   `(e_0, e_1) = (c, sin a)`, swapped where bit 22 is set (a uniform angle on the circle);
//!   `(ε_v, ε_ω) = √(−2 ln u1) · (e_0, e_1)`.
//!   |ε| ≤ 5.77; see `math` for the polynomial error bounds.

use crate::NoiseKey;
use crate::math;
use crate::simd::{GAMMA, LANES, Portable, mix64};

const KEY_INIT: u64 = 0x6A09_E667_F3BC_C908;

/// The 64-bit key of one MPPI iteration of one plan.
pub fn iteration_key(key: NoiseKey, iteration: u32) -> u64 {
    let mut h = KEY_INIT;
    for w in [
        key.seed,
        key.frame_id,
        ((key.goal_index as u64) << 32) | iteration as u64,
    ] {
        h = mix64(h ^ w);
    }
    h
}

/// The planner's standard-normal pair `(ε_v, ε_ω)` (before scaling by the noise std) for `sample` at
/// `step` of a horizon of `horizon` steps under iteration key `key` — exactly the values the rollout
/// kernel draws, for reproduction and statistics outside the planner.
pub fn standard_normal_pair(key: u64, horizon: usize, sample: u64, step: u64) -> (f32, f32) {
    let state = key.wrapping_add(
        sample
            .wrapping_mul(horizon as u64)
            .wrapping_add(step)
            .wrapping_add(1)
            .wrapping_mul(GAMMA),
    );
    let z = mix64(state);
    let mut b23 = [0i32; LANES];
    let mut b24 = [0i32; LANES];
    b23[0] = (z >> 41) as i32;
    b24[0] = (z & 0xFF_FFFF) as i32;
    let (a, b) = math::gaussian(Portable, b23, b24);
    (a[0], b[0])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaussian_statistics() {
        let key = iteration_key(
            NoiseKey {
                seed: 7,
                frame_id: 3,
                goal_index: 1,
            },
            2,
        );
        let n = 400_000u64;
        let (mut s1, mut s2, mut s3, mut s4) = ([0.0f64; 2], [0.0f64; 2], [0.0f64; 2], [0.0f64; 2]);
        let mut tail2 = [0u64; 2];
        let mut tail3 = [0u64; 2];
        let mut cross = 0.0f64;
        let mut cross2 = 0.0f64;
        let mut lag = 0.0f64;
        let mut prev = 0.0f64;
        for i in 0..n {
            let (a, b) = standard_normal_pair(key, 100, i / 100, i % 100);
            for (c, z) in [a as f64, b as f64].into_iter().enumerate() {
                s1[c] += z;
                s2[c] += z * z;
                s3[c] += z * z * z;
                s4[c] += z * z * z * z;
                if z.abs() > 2.0 {
                    tail2[c] += 1;
                }
                if z.abs() > 3.0 {
                    tail3[c] += 1;
                }
            }
            cross += a as f64 * b as f64;
            cross2 += (a as f64).powi(2) * (b as f64).powi(2);
            lag += a as f64 * prev;
            prev = a as f64;
        }
        let nf = n as f64;
        for c in 0..2 {
            let mean = s1[c] / nf;
            let var = s2[c] / nf - mean * mean;
            let skew = s3[c] / nf;
            let kurt = s4[c] / nf;
            // standard errors: mean 1/√n = 0.0016, var √(2/n) = 0.0022, kurtosis √(96/n) = 0.015
            assert!(mean.abs() < 0.008, "mean {mean}");
            assert!((var - 1.0).abs() < 0.011, "var {var}");
            assert!(skew.abs() < 0.02, "skew {skew}");
            assert!((kurt - 3.0).abs() < 0.08, "kurtosis {kurt}");
            // P(|Z| > 2) = 0.04550, P(|Z| > 3) = 0.00270
            let p2 = tail2[c] as f64 / nf;
            let p3 = tail3[c] as f64 / nf;
            assert!((p2 - 0.0455).abs() < 0.0017, "P(|z|>2) = {p2}");
            assert!((p3 - 0.0027).abs() < 0.0004, "P(|z|>3) = {p3}");
        }
        assert!((cross / nf).abs() < 0.008, "correlation {}", cross / nf);
        // independence of the pair beyond correlation: E[a²b²] = 1 (SE 0.0045)
        assert!(
            (cross2 / nf - 1.0).abs() < 0.02,
            "E[a²b²] = {}",
            cross2 / nf
        );
        // consecutive steps uncorrelated
        assert!((lag / nf).abs() < 0.008, "lag-1 correlation {}", lag / nf);
    }

    /// Φ(x) via erfc (W. J. Cody's rational approximations are overkill here: Abramowitz–Stegun 7.1.26,
    /// |error| ≤ 1.5e-7, far below the KS tolerance).
    fn normal_cdf(x: f64) -> f64 {
        let z = x.abs() / std::f64::consts::SQRT_2;
        let t = 1.0 / (1.0 + 0.327_591_1 * z);
        let poly = t
            * (0.254_829_592
                + t * (-0.284_496_736
                    + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
        let erfc = poly * (-z * z).exp();
        if x >= 0.0 {
            1.0 - 0.5 * erfc
        } else {
            0.5 * erfc
        }
    }

    #[test]
    fn gaussian_kolmogorov_smirnov() {
        let key = iteration_key(
            NoiseKey {
                seed: 42,
                frame_id: 1,
                goal_index: 0,
            },
            0,
        );
        let n = 200_000usize;
        for comp in 0..2 {
            let mut z: Vec<f64> = (0..n as u64)
                .map(|i| {
                    let (a, b) = standard_normal_pair(key, 100, i / 100, i % 100);
                    if comp == 0 { a as f64 } else { b as f64 }
                })
                .collect();
            z.sort_by(f64::total_cmp);
            let mut d = 0.0f64;
            for (i, &x) in z.iter().enumerate() {
                let f = normal_cdf(x);
                d = d
                    .max((f - i as f64 / n as f64).abs())
                    .max(((i + 1) as f64 / n as f64 - f).abs());
            }
            // 1% critical value 1.63/√n = 0.00364
            assert!(d < 0.00364, "component {comp}: KS distance {d}");
        }
    }

    #[test]
    fn keys_differ_per_component() {
        let base = NoiseKey {
            seed: 1,
            frame_id: 2,
            goal_index: 3,
        };
        let k0 = iteration_key(base, 0);
        assert_ne!(k0, iteration_key(base, 1));
        assert_ne!(k0, iteration_key(NoiseKey { seed: 2, ..base }, 0));
        assert_ne!(
            k0,
            iteration_key(
                NoiseKey {
                    frame_id: 3,
                    ..base
                },
                0
            )
        );
        assert_ne!(
            k0,
            iteration_key(
                NoiseKey {
                    goal_index: 4,
                    ..base
                },
                0
            )
        );
    }
}
