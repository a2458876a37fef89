//! Float64 reference pieces, exactly as the reference's `common.py`: the evaluator
//! (`evaluate_traj_np`), the P-controller nominal (`nominal_controls`), the bilinear lookup
//! (`esdf_lookup_np`) and the integrators for the returned poses and the 100 Hz path.

use crate::{EsdfView, MppiParams};
use std::f64::consts::PI;

/// Float64 evaluation of one control sequence (the reference's `evaluate_traj_np`).
#[derive(Clone, Debug, PartialEq)]
pub struct Evaluation {
    /// J(u), float64.
    pub cost: f64,
    /// `closest_dist <= goal_tolerance` (covers the final point).
    pub reached: bool,
    /// `‖p_H − g‖`.
    pub final_dist: f64,
    /// `min_t ‖p_t − g‖`, t = 1..H.
    pub closest_dist: f64,
    /// `min_t c_t` (out of domain counts as `-robot_radius`).
    pub min_clearance: f64,
    /// No t with `c_t < 0` or out of domain.
    pub collision_free: bool,
    /// Number of such t.
    pub collision_steps: u32,
}

/// Python's `(a + π) % 2π − π` (floored modulo), i.e. wrap to `[-π, π)`.
pub fn wrap_angle(a: f64) -> f64 {
    (a + PI).rem_euclid(2.0 * PI) - PI
}

/// The decimal value an `f32` prints as (`0.05f32` → `0.05`), so that grid parameters given in f32
/// evaluate in float64 exactly as the reference's Python floats do.
pub(crate) fn f32_decimal(x: f32) -> f64 {
    let s = format!("{x}");
    s.parse::<f64>().unwrap_or(x as f64)
}

/// Grid geometry in f64, from an `EsdfView`.
pub(crate) struct Grid64<'a> {
    data: &'a [f32],
    nx: usize,
    ny: usize,
    x0: f64,
    y0: f64,
    res: f64,
}

impl<'a> Grid64<'a> {
    pub(crate) fn new(esdf: &EsdfView<'a>) -> Self {
        Grid64 {
            data: esdf.data,
            nx: esdf.nx,
            ny: esdf.ny,
            x0: f32_decimal(esdf.origin_x),
            y0: f32_decimal(esdf.origin_y),
            res: f32_decimal(esdf.resolution),
        }
    }

    /// The reference's `esdf_lookup_np` in float64: `(value, valid)`. A view whose data does not hold a
    /// needed cell (an unvalidated view) reads as invalid rather than panicking.
    pub(crate) fn lookup(&self, x: f64, y: f64) -> (f64, bool) {
        let (n0, n1) = (self.nx, self.ny);
        if n0 < 2 || n1 < 2 {
            return (0.0, false);
        }
        let fx = (x - self.x0) / self.res - 0.5;
        let fy = (y - self.y0) / self.res - 0.5;
        let valid = fx >= -0.5 && fx <= n0 as f64 - 0.5 && fy >= -0.5 && fy <= n1 as f64 - 0.5;
        if !valid {
            return (0.0, false);
        }
        let fx = fx.max(0.0).min((n0 - 1) as f64);
        let fy = fy.max(0.0).min((n1 - 1) as f64);
        let i0 = (fx.floor() as usize).min(n0 - 2);
        let j0 = (fy.floor() as usize).min(n1 - 2);
        let tx = fx - i0 as f64;
        let ty = fy - j0 as f64;
        let base = i0 * n1 + j0;
        let get = |i: usize| self.data.get(i).map(|&v| v as f64);
        let (Some(v00), Some(v01), Some(v10), Some(v11)) =
            (get(base), get(base + 1), get(base + n1), get(base + n1 + 1))
        else {
            return (0.0, false);
        };
        let val = v00 * (1.0 - tx) * (1.0 - ty)
            + v01 * (1.0 - tx) * ty
            + v10 * tx * (1.0 - ty)
            + v11 * tx * ty;
        (val, true)
    }
}

/// NumPy's pairwise summation of a contiguous float64 array (`np.add.reduce`), so that means match the
/// reference to the last bit: 8 interleaved accumulators up to 128 elements, recursive halving above.
pub(crate) fn np_sum(a: &[f64]) -> f64 {
    let n = a.len();
    if n < 8 {
        let mut res = -0.0;
        for &x in a {
            res += x;
        }
        res
    } else if n <= 128 {
        let mut r = [0.0f64; 8];
        r.copy_from_slice(&a[..8]);
        let mut i = 8;
        while i < n - n % 8 {
            for k in 0..8 {
                r[k] += a[i + k];
            }
            i += 8;
        }
        let mut res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        while i < n {
            res += a[i];
            i += 1;
        }
        res
    } else {
        let mut n2 = n / 2;
        n2 -= n2 % 8;
        np_sum(&a[..n2]) + np_sum(&a[n2..])
    }
}

fn np_mean(a: &[f64]) -> f64 {
    if a.is_empty() {
        0.0
    } else {
        np_sum(a) / a.len() as f64
    }
}

/// Positions p_1..p_H (float64) of the unicycle under `controls` from (0, 0, 0).
fn positions(controls: &[[f32; 2]], dt: f64) -> Vec<[f64; 2]> {
    let (mut x, mut y, mut th) = (0.0f64, 0.0f64, 0.0f64);
    controls
        .iter()
        .map(|u| {
            let (v, w) = (u[0] as f64, u[1] as f64);
            x += v * th.cos() * dt;
            y += v * th.sin() * dt;
            th = wrap_angle(th + w * dt);
            [x, y]
        })
        .collect()
}

/// Float64 evaluation of `controls` (already clipped), the reference's `evaluate_traj_np` term by term.
/// `H = controls.len()`; an empty sequence evaluates to cost 0, not reached, no collision.
pub fn evaluate(
    esdf: &EsdfView<'_>,
    controls: &[[f32; 2]],
    goal: [f32; 2],
    params: &MppiParams,
) -> Evaluation {
    let grid = Grid64::new(esdf);
    let p = positions(controls, params.dt);
    let g = [f32_decimal(goal[0]), f32_decimal(goal[1])];
    let n = p.len();
    if n == 0 {
        return Evaluation {
            cost: 0.0,
            reached: false,
            final_dist: f64::NAN,
            closest_dist: f64::NAN,
            min_clearance: f64::NAN,
            collision_free: true,
            collision_steps: 0,
        };
    }
    let mut d = Vec::with_capacity(n);
    let mut pen2 = Vec::with_capacity(n);
    let mut min_c = f64::INFINITY;
    let mut coll = 0u32;
    for q in &p {
        let (val, valid) = grid.lookup(q[0], q[1]);
        let c = val - params.robot_radius;
        let dx = q[0] - g[0];
        let dy = q[1] - g[1];
        d.push((dx * dx + dy * dy).sqrt());
        let pen = (params.safety_margin - c).max(0.0);
        pen2.push(pen * pen);
        min_c = min_c.min(c);
        if c < 0.0 || !valid {
            coll += 1;
        }
    }
    let u2: Vec<f64> = controls
        .iter()
        .map(|u| {
            let (v, w) = (u[0] as f64, u[1] as f64);
            v * v + w * w
        })
        .collect();
    let du2: Vec<f64> = controls
        .windows(2)
        .map(|w2| {
            let dv = w2[1][0] as f64 - w2[0][0] as f64;
            let dw = w2[1][1] as f64 - w2[0][1] as f64;
            dv * dv + dw * dw
        })
        .collect();
    let d_last = d[n - 1];
    let d_min = d.iter().copied().fold(f64::INFINITY, f64::min);
    let cost = params.w_terminal * d_last.powi(2)
        + params.w_min_dist * d_min.powi(2)
        + params.w_mean_dist * np_mean(&d)
        + params.w_clearance * np_mean(&pen2)
        + params.w_collision * coll as f64
        + params.w_control * np_mean(&u2)
        + params.w_smooth * np_mean(&du2);
    Evaluation {
        cost,
        reached: d_min <= params.goal_tolerance,
        final_dist: d_last,
        closest_dist: d_min,
        min_clearance: min_c,
        collision_free: coll == 0,
        collision_steps: coll,
    }
}

/// The reference's `nominal_controls`: a closed-loop P-controller from (0, 0, 0) toward `goal`,
/// `e = wrap(atan2(gy − y, gx − x) − θ)`, `v = clip(‖g − p‖, v_min, v_max)`, `ω = clip(k e, ω_min, ω_max)`,
/// applied for H steps with the same dynamics, in float64, then cast to f32.
pub fn nominal_controls(goal: [f32; 2], params: &MppiParams) -> Vec<[f32; 2]> {
    let (gx, gy) = (f32_decimal(goal[0]), f32_decimal(goal[1]));
    let (mut x, mut y, mut th) = (0.0f64, 0.0f64, 0.0f64);
    let dt = params.dt;
    (0..params.horizon_steps)
        .map(|_| {
            let e = wrap_angle((gy - y).atan2(gx - x) - th);
            let d = (gx - x).hypot(gy - y);
            let v = d.max(params.v_min).min(params.v_max);
            let w = (params.nominal_heading_gain * e)
                .max(params.w_min)
                .min(params.w_max);
            x += v * th.cos() * dt;
            y += v * th.sin() * dt;
            th = wrap_angle(th + w * dt);
            [v as f32, w as f32]
        })
        .collect()
}

/// Poses `(x, y, θ)` at every `dt` under `controls`, start `(0, 0, 0)` first (`len + 1` poses), float64
/// dynamics cast to f32.
pub fn integrate_poses(controls: &[[f32; 2]], dt: f64) -> Vec<[f32; 3]> {
    let (mut x, mut y, mut th) = (0.0f64, 0.0f64, 0.0f64);
    let mut out = Vec::with_capacity(controls.len() + 1);
    out.push([0.0, 0.0, 0.0]);
    for u in controls {
        let (v, w) = (u[0] as f64, u[1] as f64);
        x += v * th.cos() * dt;
        y += v * th.sin() * dt;
        th = wrap_angle(th + w * dt);
        out.push([x as f32, y as f32, th as f32]);
    }
    out
}

/// The supervision path: each control held constant over its `dt`, integrated with `substeps`
/// unicycle steps of `dt / substeps` (5 × 0.01 s for the paper), start first: `len · substeps + 1`
/// points `(x, y)`, float64 dynamics cast to f32. `substeps == 0` is treated as 1.
pub fn integrate_100hz(controls: &[[f32; 2]], dt: f64, substeps: usize) -> Vec<[f32; 2]> {
    let substeps = substeps.max(1);
    let h = dt / substeps as f64;
    let (mut x, mut y, mut th) = (0.0f64, 0.0f64, 0.0f64);
    let mut out = Vec::with_capacity(controls.len() * substeps + 1);
    out.push([0.0, 0.0]);
    for u in controls {
        let (v, w) = (u[0] as f64, u[1] as f64);
        for _ in 0..substeps {
            x += v * th.cos() * h;
            y += v * th.sin() * h;
            th = wrap_angle(th + w * h);
            out.push([x as f32, y as f32]);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_matches_python_modulo() {
        assert_eq!(wrap_angle(0.0), 0.0);
        assert!((wrap_angle(PI) + PI).abs() < 1e-15);
        assert!((wrap_angle(-PI) + PI).abs() < 1e-15);
        assert!((wrap_angle(3.0 * PI + 0.1) - (-PI + 0.1)).abs() < 1e-12);
        assert!((wrap_angle(-0.1) + 0.1).abs() < 1e-15);
    }

    #[test]
    fn pairwise_sum_structure() {
        let a: Vec<f64> = (0..100).map(|i| 1.0 + i as f64 * 1e-3).collect();
        let exact: f64 = a.iter().sum();
        assert!((np_sum(&a) - exact).abs() < 1e-12);
        let b: Vec<f64> = (0..1000).map(|i| (i as f64).sin()).collect();
        let exact_b: f64 = b.iter().sum();
        assert!((np_sum(&b) - exact_b).abs() < 1e-10);
        assert_eq!(np_sum(&[1.0, 2.0, 3.0]), 6.0);
    }

    #[test]
    fn decimal_view_of_f32() {
        assert_eq!(f32_decimal(0.05), 0.05);
        assert_eq!(f32_decimal(-5.0), -5.0);
    }
}
