//! Polynomial elementary functions on 16 lanes, written once against [`Simd`] so that every backend
//! evaluates the very same sequence of IEEE operations (and so gets the same bits).
//!
//! Error bounds (measured by the tests in this module against `f64` references over dense grids):
//! - [`sincos_tiny`] on `[-0.25, 0.25]` (the per-step turn): sin relative error ≤ 2.5e-7, cos absolute
//!   error ≤ 1.2e-7 (Taylor degrees 5 and 6; truncation ≤ 1.2e-8, the rest is f32 rounding).
//! - [`sincos`] on `[-π, π]`: absolute error ≤ 2.5e-7 (Cody–Waite reduction by π/2 in three FMA steps,
//!   Cephes minimax polynomials on `[-π/4, π/4]`).
//! - [`ln`] on `(0, 1]` normal numbers: absolute error ≤ 1.5e-7 + 2e-7·|ln x| (Cephes `logf` reduction,
//!   degree-6 polynomial fitted for this crate).
//! - [`exp`] on `[-87, 0]`: relative error ≤ 3e-7; inputs below −87 (near the smallest normal `f32`)
//!   return exactly 0, so no denormal ever reaches the accumulators.
//! - [`gaussian`]: Box–Muller on a 23-bit `u1 ∈ [2^-24, 1 - 2^-24]` and a 24-bit angle (22 offset bits
//!   on a quarter circle, a reflection bit and a swap bit, no range reduction); |z| ≤ 5.77 (the truncated tail has probability 8e-9), and
//!   per-value error ≤ 3e-6 against the exact transform of the same bits.

// The polynomial constants are quoted as published (Cephes); they round to the intended f32.
#![allow(clippy::excessive_precision)]

use crate::simd::Simd;

const TWO_OVER_PI: f32 = std::f32::consts::FRAC_2_PI;
// π/2 split in three parts (Cephes DP1..DP3 doubled): PIO2_1 and PIO2_2 have few significant bits, so
// q·PIO2_1 and q·PIO2_2 are exact for |q| ≤ 2^8.
const PIO2_1: f32 = 1.570_312_5;
const PIO2_2: f32 = 4.837_512_969_970_703e-4;
const PIO2_3: f32 = 7.549_789_954_891_882e-8;

/// `(sin x, cos x)` for `|x| ≤ π/4 (+ a few ulp)`.
#[inline(always)]
pub(crate) fn sincos_poly<S: Simd>(s: S, x: S::F) -> (S::F, S::F) {
    let z = s.mul(x, x);
    // sin: x + x^3 * P(z)
    let mut ps = s.splat(-1.951_529_589_1e-4);
    ps = s.fma(ps, z, s.splat(8.332_160_873_6e-3));
    ps = s.fma(ps, z, s.splat(-1.666_665_461_1e-1));
    let sin = s.fma(s.mul(ps, z), x, x);
    // cos: 1 - z/2 + z^2 * Q(z)
    let mut pc = s.splat(2.443_315_711_809_948e-5);
    pc = s.fma(pc, z, s.splat(-1.388_731_625_493_765e-3));
    pc = s.fma(pc, z, s.splat(4.166_664_568_298_827e-2));
    let cos = s.fma(s.mul(pc, z), z, s.fma(z, s.splat(-0.5), s.splat(1.0)));
    (sin, cos)
}

/// `(sin x, cos x)` for `|x| ≤ 0.25` (the per-step turn with the paper's bounds, |ω·Δt| ≤ 0.125):
/// Taylor polynomials of degree 5 and 6, truncation error ≤ 0.25⁷/7! = 1.2e-8 (sin) and
/// 0.25⁸/8! = 3.8e-10 (cos); three fused multiply-adds each instead of `sincos_poly`'s four and five.
#[inline(always)]
pub(crate) fn sincos_tiny<S: Simd>(s: S, x: S::F) -> (S::F, S::F) {
    let z = s.mul(x, x);
    // sin: x + x·z·(−1/6 + z/120)
    let ps = s.fma(z, s.splat(1.0 / 120.0), s.splat(-1.0 / 6.0));
    let sin = s.fma(s.mul(ps, z), x, x);
    // cos: 1 + z·(−1/2 + z·(1/24 − z/720))
    let mut pc = s.fma(z, s.splat(-1.0 / 720.0), s.splat(1.0 / 24.0));
    pc = s.fma(pc, z, s.splat(-0.5));
    let cos = s.fma(pc, z, s.splat(1.0));
    (sin, cos)
}

/// Flip the sign bit where `m`.
#[inline(always)]
fn neg_where<S: Simd>(s: S, m: S::M, a: S::F) -> S::F {
    s.select(m, s.bits_f(s.ixor(s.to_bits(a), s.isplat(i32::MIN))), a)
}

/// Rotate the octant results by `q · π/2` (`q` taken mod 4).
#[inline(always)]
fn quadrant<S: Simd>(s: S, qi: S::I, sin: S::F, cos: S::F) -> (S::F, S::F) {
    let swap = s.inonzero(s.iand(qi, s.isplat(1)));
    let neg_sin = s.inonzero(s.iand(qi, s.isplat(2)));
    let neg_cos = s.inonzero(s.iand(s.iadd(qi, s.isplat(1)), s.isplat(2)));
    let so = s.select(swap, cos, sin);
    let co = s.select(swap, sin, cos);
    (neg_where(s, neg_sin, so), neg_where(s, neg_cos, co))
}

/// `(sin θ, cos θ)` for `θ ∈ [-π, π]` (accurate up to |θ| ≈ 400; the planner only passes wrapped angles).
#[inline(always)]
pub(crate) fn sincos<S: Simd>(s: S, theta: S::F) -> (S::F, S::F) {
    let q = s.round(s.mul(theta, s.splat(TWO_OVER_PI)));
    let mut r = s.fma(q, s.splat(-PIO2_1), theta);
    r = s.fma(q, s.splat(-PIO2_2), r);
    r = s.fma(q, s.splat(-PIO2_3), r);
    let (sn, cs) = sincos_poly(s, r);
    quadrant(s, s.cvt_i(q), sn, cs)
}

/// Natural logarithm for positive normal `x` (the planner calls [`ln_scaled`] directly; this is the
/// form the error-bound test checks).
#[cfg(test)]
#[inline(always)]
pub(crate) fn ln<S: Simd>(s: S, x: S::F) -> S::F {
    ln_scaled(s, x, 0.0)
}

/// Bits of √½: the reduction maps the mantissa into `[√½, √2)`.
const SQRT_HALF_BITS: i32 = 0x3F35_04F3;

/// `ln(x · 2^-shift)` for positive normal `x` and an integral `shift` with `|k − shift| < 2^24`
/// (`k` the reduced exponent of `x`): the shift is exact in the exponent term.
///
/// Reduction (as musl `logf`): `x = 2^k · m` with `m ∈ [√½, √2)`, read off the bits of
/// `x − bits(√½)`; `ln x = k·ln 2 + ln(1 + f)`, `f = m − 1`.
#[inline(always)]
pub(crate) fn ln_scaled<S: Simd>(s: S, x: S::F, shift: f32) -> S::F {
    // t = bits(x) − bits(√½) + 2^30 ≥ 0 as u32 for every positive normal x, so the logical shift
    // gives k + 128.
    let t = s.isub(s.to_bits(x), s.isplat(SQRT_HALF_BITS - (1 << 30)));
    let kb = s.isrl::<23>(t);
    let m = s.bits_f(s.iadd(s.iand(t, s.isplat(0x007F_FFFF)), s.isplat(SQRT_HALF_BITS)));
    let ef = s.sub(s.cvt_f(kb), s.splat(128.0 + shift));
    let f = s.sub(m, s.splat(1.0));
    let z = s.mul(f, f);
    // (ln(1 + f) − f + f²/2) / f³ on [√½ − 1, √2 − 1]: degree-6 weighted minimax fit, |error in ln|
    // ≤ 7e-9 before rounding (fitted for this crate; Cephes `logf` uses degree 8 for the same range).
    let mut p = s.splat(0.086_719_137_106_599_9);
    p = s.fma(p, f, s.splat(-0.143_789_930_691_674_95));
    p = s.fma(p, f, s.splat(0.149_780_747_679_818_22));
    p = s.fma(p, f, s.splat(-0.165_644_276_381_995_72));
    p = s.fma(p, f, s.splat(0.199_548_684_381_416_93));
    p = s.fma(p, f, s.splat(-0.250_016_987_502_052));
    p = s.fma(p, f, s.splat(0.333_341_660_957_717));
    let mut y = s.mul(s.mul(p, f), z);
    y = s.fma(ef, s.splat(-2.121_944_4e-4), y);
    y = s.fma(z, s.splat(-0.5), y);
    let r = s.add(f, y);
    s.fma(ef, s.splat(0.693_359_375), r)
}

/// `e^x` for `x ≤ 88`; exactly 0 for `x < -87` (and for `-inf`).
#[inline(always)]
pub(crate) fn exp<S: Simd>(s: S, x: S::F) -> S::F {
    let x = s.min(s.max(x, s.splat(-88.0)), s.splat(88.0));
    let n = s.round(s.mul(x, s.splat(std::f32::consts::LOG2_E)));
    let mut r = s.fma(n, s.splat(-0.693_359_375), x);
    r = s.fma(n, s.splat(2.121_944_4e-4), r);
    let mut p = s.splat(1.987_569_150_0e-4);
    p = s.fma(p, r, s.splat(1.398_199_950_7e-3));
    p = s.fma(p, r, s.splat(8.333_451_907_3e-3));
    p = s.fma(p, r, s.splat(4.166_579_589_4e-2));
    p = s.fma(p, r, s.splat(1.666_666_545_9e-1));
    p = s.fma(p, r, s.splat(5.000_000_120_1e-1));
    let r2 = s.mul(r, r);
    let y = s.add(s.fma(p, r2, r), s.splat(1.0));
    // 2^n from the exponent bits (n ∈ [-127, 127]); below -87 the result is flushed to exactly 0.
    let ni = s.cvt_i(n);
    let biased = s.iadd(ni, s.isplat(127));
    let scale = s.bits_f(s.isll::<23>(biased));
    let tiny = s.lt(x, s.splat(-87.0));
    s.select(tiny, s.splat(0.0), s.mul(y, scale))
}

/// π/2 / 2^22: the angle step of the 22 offset bits.
const ANGLE_STEP: f32 = std::f32::consts::FRAC_PI_2 / 4_194_304.0;

/// Two independent standard normals from the RNG's 23 + 24 random bits (Box–Muller).
#[inline(always)]
pub(crate) fn gaussian<S: Simd>(s: S, bits23: S::I, bits24: S::I) -> (S::F, S::F) {
    // u1 = (2m + 1) / 2^24 ∈ [2^-24, 1 - 2^-24]: ln u1 = ln(2m + 1) − 24 ln 2, the odd integer
    // converted exactly and the 2^-24 folded into the exponent term.
    let odd = s.fma(s.cvt_f(bits23), s.splat(2.0), s.splat(1.0));
    let r = s.sqrt(s.mul(ln_scaled(s, odd, 24.0), s.splat(-2.0)));
    // angle: the low 22 bits give a ∈ [-π/4, π/4) (so (cos a, sin a) covers the right quarter of the
    // circle); bit 23 negates the cosine (right → left quarter), bit 22 swaps the pair (→ top and
    // bottom quarters). Each of the four maps is a reflection, so the angle is uniform on the circle and
    // (r·c, r·s) is an exact Box–Muller pair.
    let frac = s.cvt_f(s.iand(bits24, s.isplat(0x3F_FFFF)));
    let a = s.fma(
        frac,
        s.splat(ANGLE_STEP),
        s.splat(-std::f32::consts::FRAC_PI_4),
    );
    let (sn, cs) = sincos_poly(s, a);
    let sign = s.iand(s.isll::<8>(bits24), s.isplat(i32::MIN));
    let cs = s.bits_f(s.ixor(s.to_bits(cs), sign));
    let swap = s.inonzero(s.iand(bits24, s.isplat(1 << 22)));
    let (c0, c1) = (s.select(swap, sn, cs), s.select(swap, cs, sn));
    (s.mul(r, c0), s.mul(r, c1))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::simd::{LANES, Portable};

    fn map1(f: impl Fn(Portable, [f32; LANES]) -> [f32; LANES], xs: &[f32]) -> Vec<f32> {
        let mut out = Vec::with_capacity(xs.len());
        for c in xs.chunks(LANES) {
            let mut a = [0.5f32; LANES];
            a[..c.len()].copy_from_slice(c);
            out.extend_from_slice(&f(Portable, a)[..c.len()]);
        }
        out
    }

    fn grid(lo: f64, hi: f64, n: usize) -> Vec<f32> {
        (0..=n)
            .map(|i| (lo + (hi - lo) * i as f64 / n as f64) as f32)
            .collect()
    }

    #[test]
    fn sincos_error_bound() {
        let xs = grid(-std::f64::consts::PI, std::f64::consts::PI, 400_000);
        let sn = map1(|s, a| sincos(s, a).0, &xs);
        let cs = map1(|s, a| sincos(s, a).1, &xs);
        let mut worst = 0.0f64;
        for i in 0..xs.len() {
            let x = xs[i] as f64;
            worst = worst
                .max((sn[i] as f64 - x.sin()).abs())
                .max((cs[i] as f64 - x.cos()).abs());
        }
        assert!(worst <= 2.5e-7, "sincos abs error {worst}");
        // the quadrants are right at the edges too
        let edge = map1(
            |s, a| sincos(s, a).1,
            &[
                -std::f32::consts::PI,
                std::f32::consts::PI,
                0.0,
                1.5707964,
                -1.5707964,
            ],
        );
        assert!((edge[0] + 1.0).abs() < 1e-6 && (edge[1] + 1.0).abs() < 1e-6 && edge[2] == 1.0);
    }

    #[test]
    fn sincos_tiny_error_bound() {
        let xs = grid(-0.25, 0.25, 200_000);
        let sn = map1(|s, a| sincos_tiny(s, a).0, &xs);
        let cs = map1(|s, a| sincos_tiny(s, a).1, &xs);
        let (mut ws, mut wc) = (0.0f64, 0.0f64);
        for i in 0..xs.len() {
            let x = xs[i] as f64;
            // relative to the value for sin (so tiny turns stay accurate), absolute for cos ≈ 1
            ws = ws.max((sn[i] as f64 - x.sin()).abs() / x.sin().abs().max(1e-30));
            wc = wc.max((cs[i] as f64 - x.cos()).abs());
        }
        assert!(ws <= 2.5e-7, "sin rel error {ws}");
        assert!(wc <= 1.2e-7, "cos abs error {wc}");
        // odd and even exactly: the dynamics rely on sin(−a) = −sin a bit for bit
        let neg: Vec<f32> = xs.iter().map(|x| -x).collect();
        assert_eq!(
            map1(|s, a| sincos_tiny(s, a).0, &neg),
            sn.iter().map(|x| -x).collect::<Vec<_>>()
        );
        assert_eq!(map1(|s, a| sincos_tiny(s, a).1, &neg), cs);
    }

    #[test]
    fn ln_error_bound() {
        let mut xs: Vec<f32> = (1..=400_000).map(|i| i as f32 / 400_000.0).collect();
        xs.extend((0..=24).map(|k| (2.0f64.powi(-k)) as f32));
        xs.push(1.0 / 16_777_216.0);
        let ys = map1(ln, &xs);
        for i in 0..xs.len() {
            let exact = (xs[i] as f64).ln();
            let err = (ys[i] as f64 - exact).abs();
            assert!(
                err <= 1.5e-7 + 2e-7 * exact.abs(),
                "ln({}) err {err}",
                xs[i]
            );
        }
    }

    #[test]
    fn exp_error_bound_and_flush() {
        let xs = grid(-87.0, 0.0, 400_000);
        let ys = map1(exp, &xs);
        for i in 0..xs.len() {
            let exact = (xs[i] as f64).exp();
            let rel = ((ys[i] as f64 - exact) / exact).abs();
            assert!(rel <= 3e-7, "exp({}) rel err {rel}", xs[i]);
        }
        let z = map1(exp, &[-87.5, -100.0, f32::NEG_INFINITY, 0.0]);
        assert_eq!(z, vec![0.0, 0.0, 0.0, 1.0]);
    }

    #[test]
    fn gaussian_matches_exact_box_muller() {
        let mut worst = 0.0f64;
        let mut max_abs = 0.0f32;
        let mut state = 12345u64;
        for _ in 0..20_000 {
            let mut b23 = [0i32; LANES];
            let mut b24 = [0i32; LANES];
            for i in 0..LANES {
                state = state.wrapping_add(crate::simd::GAMMA);
                let z = crate::simd::mix64(state);
                b23[i] = (z >> 41) as i32;
                b24[i] = (z & 0xFF_FFFF) as i32;
            }
            let (z0, z1) = gaussian(Portable, b23, b24);
            for i in 0..LANES {
                let u1 = (2.0 * b23[i] as f64 + 1.0) / 16_777_216.0;
                let off = (b24[i] & 0x3F_FFFF) as f64 / 4_194_304.0 * std::f64::consts::FRAC_PI_2;
                let r = (-2.0 * u1.ln()).sqrt();
                let a = off - std::f64::consts::FRAC_PI_4;
                let c = if b24[i] & (1 << 23) != 0 {
                    -a.cos()
                } else {
                    a.cos()
                };
                let (e0, e1) = if b24[i] & (1 << 22) != 0 {
                    (a.sin(), c)
                } else {
                    (c, a.sin())
                };
                worst = worst
                    .max((z0[i] as f64 - r * e0).abs())
                    .max((z1[i] as f64 - r * e1).abs());
                max_abs = max_abs.max(z0[i].abs()).max(z1[i].abs());
            }
        }
        assert!(worst <= 3e-6, "gaussian error {worst}");
        assert!(max_abs <= 5.78);
        // the extreme inputs
        let (z0, _) = gaussian(Portable, [0; LANES], [1 << 21; LANES]);
        assert!((z0[0] as f64 - (48.0f64 * std::f64::consts::LN_2).sqrt()).abs() < 1e-5);
    }
}
