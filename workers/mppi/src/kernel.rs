//! The rollout kernel: one block of `BLOCK_SAMPLES` samples, 16 at a time, from noise to cost to the
//! block's softmin partial sums. Written once, generic over the backend (see `simd`).
//!
//! Per 16-sample vector, in two passes over the horizon: phase A draws the counter-based noise
//! (SplitMix64 of the sample's Weyl state) → Box–Muller → clip, stores the controls and sums the control
//! terms (no loop-carried chain, so steps overlap); phase B runs the unicycle (the heading carried as
//! (cos θ, sin θ), rotated each step by the polynomial sincos of ω·Δt), the bilinear ESDF lookup on the
//! edge-padded grid (AVX-512: 4 gathers of 8 packed (v, v_next) pairs per 16 lanes; elsewhere 4
//! gathers of the f32 grid) and the goal and clearance terms. The clipped controls are kept in the caller-owned scratch (`BLOCK_SAMPLES × H × 2` f32,
//! L2-resident) for the block's weighted sums, which are accumulated per lane in sample order (f32, 8
//! fused terms), then over the 16 lanes in lane order in f64: the same order in every backend and for
//! every thread count.

use crate::math;
use crate::simd::{GAMMA, LANES, Simd};

/// Samples per block. Fixed (independent of the thread count) because it fixes the reduction order.
pub(crate) const BLOCK_SAMPLES: usize = 128;
/// 16-lane vectors per block.
pub(crate) const VECS_PER_BLOCK: usize = BLOCK_SAMPLES / LANES;

/// Everything a block needs, in f32 for the hot loop.
pub(crate) struct Ctx<'a> {
    /// The ESDF padded with a one-cell border (`planner::pad_grid`), row stride `stride = ny + 2`.
    pub esdf: &'a [f32],
    /// `(esdf[b], esdf[b + 1])` per padded cell (`simd::pair_grid`).
    pub pairs: &'a [u64],
    pub nx: i32,
    pub ny: i32,
    pub stride: i32,
    /// The padded grid has at most 2^24 cells: cell indices are exact in f32.
    pub small_grid: bool,
    pub x0: f32,
    pub y0: f32,
    pub inv_res: f32,
    pub gx: f32,
    pub gy: f32,
    pub nominal_v: &'a [f32],
    pub nominal_w: &'a [f32],
    pub horizon: usize,
    pub samples: usize,
    pub dt: f32,
    pub v_min: f32,
    pub v_max: f32,
    pub w_min: f32,
    pub w_max: f32,
    pub std_v: f32,
    pub std_w: f32,
    pub radius: f32,
    pub margin: f32,
    pub c_term: f32,
    pub c_min: f32,
    pub c_run: f32,
    pub c_clear: f32,
    pub c_coll: f32,
    pub c_ctrl: f32,
    pub c_smooth: f32,
    pub inv_lambda: f32,
    /// `max(|ω_min|, |ω_max|)·Δt ≤ 0.78 < π/4`: the per-step turn needs no range reduction.
    pub small_turn: bool,
    /// Per-iteration RNG key (see `rng::iteration_key`).
    pub key: u64,
}

/// Per-worker scratch: the block's clipped controls (vector-major, `[vec * H + t]`), costs and weights.
pub(crate) struct BlockScratch {
    ctrl_v: Vec<[f32; LANES]>,
    ctrl_w: Vec<[f32; LANES]>,
    cost: [[f32; LANES]; VECS_PER_BLOCK],
    weight: [[f32; LANES]; VECS_PER_BLOCK],
    lanes: [f64; LANES],
}

impl BlockScratch {
    pub(crate) fn new(horizon: usize) -> Self {
        BlockScratch {
            ctrl_v: vec![[0.0; LANES]; VECS_PER_BLOCK * horizon],
            ctrl_w: vec![[0.0; LANES]; VECS_PER_BLOCK * horizon],
            cost: [[0.0; LANES]; VECS_PER_BLOCK],
            weight: [[0.0; LANES]; VECS_PER_BLOCK],
            lanes: [0.0; LANES],
        }
    }
    pub(crate) fn horizon(&self) -> usize {
        self.ctrl_v.len() / VECS_PER_BLOCK
    }
}

/// One block's contribution: its lowest cost and that sample, and the softmin sums relative to it:
/// `sum_w = Σ exp(-(J - min_cost)/λ)`, `sum_v[t] = Σ exp(..)·v_t`, `sum_w_ctrl[t] = Σ exp(..)·ω_t`.
pub(crate) struct BlockResult {
    pub min_cost: f32,
    pub best_sample: usize,
    pub sum_w: f64,
    pub sum_v: Vec<f64>,
    pub sum_om: Vec<f64>,
    pub best_v: Vec<f32>,
    pub best_om: Vec<f32>,
}

impl BlockResult {
    pub(crate) fn new(horizon: usize) -> Self {
        BlockResult {
            min_cost: f32::INFINITY,
            best_sample: usize::MAX,
            sum_w: 0.0,
            sum_v: vec![0.0; horizon],
            sum_om: vec![0.0; horizon],
            best_v: vec![0.0; horizon],
            best_om: vec![0.0; horizon],
        }
    }
}

/// Sum of the 16 lanes, lane 0 first.
#[inline(always)]
fn lane_sum(a: &[f64; LANES]) -> f64 {
    let mut s = 0.0;
    for &x in a {
        s += x;
    }
    s
}

/// Roll out block `block` and fill `out`. Requires `sc.horizon() == ctx.horizon` and result vectors of
/// length `ctx.horizon` (the planner sizes them before the first iteration).
#[inline(always)]
pub(crate) fn run_block<S: Simd>(
    s: S,
    ctx: &Ctx<'_>,
    block: usize,
    sc: &mut BlockScratch,
    out: &mut BlockResult,
) {
    let h = ctx.horizon;
    let first = block * BLOCK_SAMPLES;
    for jp in (0..VECS_PER_BLOCK).step_by(PAIR) {
        let range = jp * h..(jp + PAIR) * h;
        let costs = rollout(
            s,
            ctx,
            first + jp * LANES,
            &mut sc.ctrl_v[range.clone()],
            &mut sc.ctrl_w[range],
        );
        for (k, mut cost) in costs.into_iter().enumerate() {
            let s0 = first + (jp + k) * LANES;
            for (i, c) in cost.iter_mut().enumerate() {
                if s0 + i >= ctx.samples {
                    *c = f32::INFINITY;
                }
            }
            sc.cost[jp + k] = cost;
        }
    }

    // The block's best sample: the first lowest cost in sample order.
    let mut best = f32::INFINITY;
    let mut best_idx = usize::MAX;
    for j in 0..VECS_PER_BLOCK {
        for i in 0..LANES {
            if sc.cost[j][i] < best {
                best = sc.cost[j][i];
                best_idx = j * LANES + i;
            }
        }
    }
    out.min_cost = best;
    if best_idx == usize::MAX {
        out.best_sample = usize::MAX;
        out.sum_w = 0.0;
        out.sum_v.fill(0.0);
        out.sum_om.fill(0.0);
        return;
    }
    out.best_sample = first + best_idx;
    let (bj, bi) = (best_idx / LANES, best_idx % LANES);
    for t in 0..h {
        out.best_v[t] = sc.ctrl_v[bj * h + t][bi];
        out.best_om[t] = sc.ctrl_w[bj * h + t][bi];
    }

    // Weights relative to the block minimum (f32 polynomial exp). Per lane, the block's 8 products
    // w·u are accumulated in f32 (fused), then widened and summed over the lanes and blocks in f64.
    let mb = s.splat(best);
    let il = s.splat(ctx.inv_lambda);
    let mut wsum = s.splat(0.0);
    for j in 0..VECS_PER_BLOCK {
        let w = math::exp(s, s.mul(s.sub(mb, s.load(&sc.cost[j])), il));
        s.store(w, &mut sc.weight[j]);
        wsum = s.add(wsum, w);
    }
    s.dstore(s.widen(wsum), &mut sc.lanes);
    out.sum_w = lane_sum(&sc.lanes);

    for t in 0..h {
        let mut av = s.splat(0.0);
        let mut aw = s.splat(0.0);
        for j in 0..VECS_PER_BLOCK {
            let w = s.load(&sc.weight[j]);
            av = s.fma(w, s.load(&sc.ctrl_v[j * h + t]), av);
            aw = s.fma(w, s.load(&sc.ctrl_w[j * h + t]), aw);
        }
        s.dstore(s.widen(av), &mut sc.lanes);
        out.sum_v[t] = lane_sum(&sc.lanes);
        s.dstore(s.widen(aw), &mut sc.lanes);
        out.sum_om[t] = lane_sum(&sc.lanes);
    }
}

/// Vectors rolled out together in phase B. 2 (interleaved for instruction-level parallelism) measured
/// ~5% slower than 1 on AVX-512 (register spills): the loop is throughput-bound, not latency-bound.
const PAIR: usize = 1;

/// Roll out the `PAIR` vectors of samples `s0 .. s0 + 16·PAIR` (controls at `cv/cw[k·h ..]`) and return
/// their costs.
#[inline(always)]
fn rollout<S: Simd>(
    s: S,
    ctx: &Ctx<'_>,
    s0: usize,
    cv: &mut [[f32; LANES]],
    cw: &mut [[f32; LANES]],
) -> [[f32; LANES]; PAIR] {
    let h = ctx.horizon;
    let zero = s.splat(0.0);
    let mut sum_u2 = [zero; PAIR];
    let mut sum_du2 = [zero; PAIR];
    for k in 0..PAIR {
        let r = k * h..(k + 1) * h;
        (sum_u2[k], sum_du2[k]) = phase_a(s, ctx, s0 + k * LANES, &mut cv[r.clone()], &mut cw[r]);
    }
    // The heading enters only through (cos θ, sin θ), carried by rotation; the per-step turn ω·Δt is at
    // most π/4 with the paper's bounds (0.125 rad), where the polynomial needs no range reduction.
    let terms = if ctx.small_turn {
        phase_b::<S, true>(s, ctx, cv, cw)
    } else {
        phase_b::<S, false>(s, ctx, cv, cw)
    };
    let mut out = [[0.0f32; LANES]; PAIR];
    for k in 0..PAIR {
        let t = &terms[k];
        let mut j = s.mul(s.splat(ctx.c_term), t.d2);
        j = s.fma(s.splat(ctx.c_min), t.min_d2, j);
        j = s.fma(s.splat(ctx.c_run), t.sum_d, j);
        j = s.fma(s.splat(ctx.c_clear), t.sum_pen, j);
        j = s.fma(s.splat(ctx.c_coll), t.n_coll, j);
        j = s.fma(s.splat(ctx.c_ctrl), sum_u2[k], j);
        j = s.fma(s.splat(ctx.c_smooth), sum_du2[k], j);
        s.store(j, &mut out[k]);
    }
    out
}

/// Phase A for samples `s0 .. s0 + 16`: noise, clipped controls (stored) and the control terms
/// `(Σ‖u_t‖², Σ‖u_{t+1} − u_t‖²)`. No loop-carried dependency except the RNG states and the previous
/// control, so the out-of-order core overlaps many steps.
#[inline(always)]
fn phase_a<S: Simd>(
    s: S,
    ctx: &Ctx<'_>,
    s0: usize,
    cv: &mut [[f32; LANES]],
    cw: &mut [[f32; LANES]],
) -> (S::F, S::F) {
    let h = ctx.horizon;
    // Sample k's Weyl state starts at key + k·H·γ; step t uses state + (t + 1)·γ, i.e. counter k·H + t.
    let mut st = [0u64; LANES];
    for (i, v) in st.iter_mut().enumerate() {
        *v = ctx
            .key
            .wrapping_add(((s0 + i) as u64).wrapping_mul(h as u64).wrapping_mul(GAMMA));
    }
    let mut rng = s.rng_load(&st);
    let zero = s.splat(0.0);
    let std_v = s.splat(ctx.std_v);
    let std_w = s.splat(ctx.std_w);
    let (v_min, v_max) = (s.splat(ctx.v_min), s.splat(ctx.v_max));
    let (w_min, w_max) = (s.splat(ctx.w_min), s.splat(ctx.w_max));
    let mut sum_u2 = zero;
    let mut sum_du2 = zero;
    let mut pv = zero;
    let mut pw = zero;
    for t in 0..h {
        let (b23, b24) = s.rng_next(&mut rng);
        let (nv, nw) = math::gaussian(s, b23, b24);
        let v = s.min(
            s.max(s.fma(std_v, nv, s.splat(ctx.nominal_v[t])), v_min),
            v_max,
        );
        let w = s.min(
            s.max(s.fma(std_w, nw, s.splat(ctx.nominal_w[t])), w_min),
            w_max,
        );
        s.store(v, &mut cv[t]);
        s.store(w, &mut cw[t]);
        sum_u2 = s.add(sum_u2, s.fma(v, v, s.mul(w, w)));
        if t > 0 {
            let dv = s.sub(v, pv);
            let dw = s.sub(w, pw);
            sum_du2 = s.add(sum_du2, s.fma(dv, dv, s.mul(dw, dw)));
        }
        pv = v;
        pw = w;
    }
    (sum_u2, sum_du2)
}

/// Per-vector state terms of phase B.
struct Terms<F> {
    d2: F,
    sum_d: F,
    min_d2: F,
    sum_pen: F,
    n_coll: F,
}

/// Phase B for `PAIR` vectors at once: dynamics, goal distance and ESDF terms.
#[inline(always)]
fn phase_b<S: Simd, const SMALL_TURN: bool>(
    s: S,
    ctx: &Ctx<'_>,
    cv: &[[f32; LANES]],
    cw: &[[f32; LANES]],
) -> [Terms<S::F>; PAIR] {
    let h = ctx.horizon;
    let zero = s.splat(0.0);
    let one = s.splat(1.0);
    let dt = s.splat(ctx.dt);
    let neg_dt = s.splat(-ctx.dt);
    let (gx, gy) = (s.splat(ctx.gx), s.splat(ctx.gy));
    let (x0, y0) = (s.splat(ctx.x0), s.splat(ctx.y0));
    let inv_res = s.splat(ctx.inv_res);
    let half = s.splat(0.5);
    let (nx_hi, ny_hi) = (s.splat(ctx.nx as f32 + 0.5), s.splat(ctx.ny as f32 + 0.5));
    let stride_i = s.isplat(ctx.stride);
    let stride_f = s.splat(ctx.stride as f32);
    let radius = s.splat(ctx.radius);
    let radius_pos = ctx.radius > 0.0;
    let margin = s.splat(ctx.margin);

    let mut x = [zero; PAIR];
    let mut y = [zero; PAIR];
    // (cos θ, sin θ) of the heading before the step; θ_0 = 0.
    let mut cth = [one; PAIR];
    let mut sth = [zero; PAIR];
    let mut out: [Terms<S::F>; PAIR] = std::array::from_fn(|_| Terms {
        d2: zero,
        sum_d: zero,
        min_d2: s.splat(f32::INFINITY),
        sum_pen: zero,
        n_coll: zero,
    });
    for t in 0..h {
        for k in 0..PAIR {
            let v = s.load(&cv[k * h + t]);
            let w = s.load(&cw[k * h + t]);
            // unicycle step: position with the heading before the step, then the heading turned by
            // ω·Δt as a rotation of (cos θ, sin θ) (the wrap of θ to [−π, π) leaves both unchanged).
            let vdt = s.mul(v, dt);
            x[k] = s.fma(vdt, cth[k], x[k]);
            y[k] = s.fma(vdt, sth[k], y[k]);
            let turn = s.mul(w, neg_dt);
            let (nsa, ca) = if SMALL_TURN {
                math::sincos_poly(s, turn)
            } else {
                math::sincos(s, turn)
            };
            // sin(−a) = −sin a: c' = c·cos a − s·sin a, s' = s·cos a + c·sin a
            let sa = s.sub(zero, nsa);
            let c_new = s.fma(cth[k], ca, s.mul(sth[k], nsa));
            sth[k] = s.fma(cth[k], sa, s.mul(sth[k], ca));
            cth[k] = c_new;

            // goal distance terms
            let o = &mut out[k];
            let dx = s.sub(x[k], gx);
            let dy = s.sub(y[k], gy);
            o.d2 = s.fma(dx, dx, s.mul(dy, dy));
            o.sum_d = s.add(o.sum_d, s.sqrt(o.d2));
            o.min_d2 = s.min(o.min_d2, o.d2);

            // bilinear ESDF lookup on cell centres, closed domain, outside → 0 and invalid. Index
            // coordinates in the padded grid (cell centre i of the ESDF at i + 1): the domain is
            // [0.5, n + 0.5], where the border makes the reference's clamping implicit. Outside it the
            // index is clamped by `corners` and the value discarded.
            let fx = s.fma(s.sub(x[k], x0), inv_res, half);
            let fy = s.fma(s.sub(y[k], y0), inv_res, half);
            let valid = s.and_m(
                s.and_m(s.ge(fx, half), s.le(fx, nx_hi)),
                s.and_m(s.ge(fy, half), s.le(fy, ny_hi)),
            );
            let i0 = s.floor(fx);
            let j0 = s.floor(fy);
            let tx = s.sub(fx, i0);
            let ty = s.sub(fy, j0);
            let base = if ctx.small_grid {
                s.cvt_i(s.fma(i0, stride_f, j0))
            } else {
                s.iadd(s.imul(s.cvt_i(i0), stride_i), s.cvt_i(j0))
            };
            let (v00, v01, v10, v11) = s.corners(ctx.esdf, ctx.pairs, base, ctx.stride);
            let a0 = s.fma(s.sub(v01, v00), ty, v00);
            let a1 = s.fma(s.sub(v11, v10), ty, v10);
            let val = s.select(valid, s.fma(s.sub(a1, a0), tx, a0), zero);
            let c = s.sub(val, radius);
            let pen = s.max(s.sub(margin, c), zero);
            o.sum_pen = s.fma(pen, pen, o.sum_pen);
            // outside the domain c = −r, so with r > 0 the clearance test alone counts it
            let coll = if radius_pos {
                s.lt(c, zero)
            } else {
                s.or_m(s.lt(c, zero), s.not_m(valid))
            };
            o.n_coll = s.add(o.n_coll, s.select(coll, one, zero));
        }
    }
    out
}
