//! The rollout kernel: one block of `BLOCK_SAMPLES` samples, 16 at a time, from noise to cost to the
//! block's softmin partial sums. Written once, generic over the backend (see `simd`).
//!
//! Per 16-sample vector, five short passes over the horizon (see `rollout` for why not one): the
//! counter-based RNG bits (SplitMix64 of the sample's Weyl state); Box–Muller; the clipped controls
//! (stored) and the control terms; the unicycle (the heading carried as (cos θ, sin θ), rotated each step
//! by a polynomial sincos of ω·Δt; positions stored); then the goal-distance terms and the bilinear ESDF
//! lookup, from per-cell coefficients of the edge-padded grid (AVX-512: one 128-bit load of each lane's
//! four coefficients and a 4×4 transpose; AVX2: 4 f32 gathers) and three fused multiply-adds. The clipped controls are kept
//! in the caller-owned scratch (`BLOCK_SAMPLES × H × 2` f32, L2-resident) for the block's weighted sums,
//! which are accumulated per lane in sample order (f32, 8 fused terms), then over the 16 lanes in a fixed
//! tree in f64: the same order in every backend and for every thread count.

use crate::math;
use crate::simd::{GAMMA, GatherGrid, LANES, Simd};

/// Samples per block. Fixed (independent of the thread count) because it fixes the reduction order.
pub(crate) const BLOCK_SAMPLES: usize = 128;
/// 16-lane vectors per block.
pub(crate) const VECS_PER_BLOCK: usize = BLOCK_SAMPLES / LANES;

/// Everything a block needs, in f32 for the hot loop.
pub(crate) struct Ctx<'a> {
    /// The ESDF padded with a one-cell border (`planner::pad_grid`), row stride `stride = ny + 2`.
    pub grid: GatherGrid<'a>,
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
    /// `max(|ω_min|, |ω_max|)·Δt ≤ 0.25` (the paper's bounds give 0.125): the short Taylor sincos.
    pub tiny_turn: bool,
    /// Per-iteration RNG key (see `rng::iteration_key`).
    pub key: u64,
}

/// Per-worker scratch: the block's clipped controls (vector-major, `[vec * H + t]`), costs and weights.
pub(crate) struct BlockScratch {
    ctrl_v: Vec<[f32; LANES]>,
    ctrl_w: Vec<[f32; LANES]>,
    /// One vector's positions over the horizon (phase B's two passes).
    pos_x: Vec<[f32; LANES]>,
    pos_y: Vec<[f32; LANES]>,
    cost: [[f32; LANES]; VECS_PER_BLOCK],
    weight: [[f32; LANES]; VECS_PER_BLOCK],
}

impl BlockScratch {
    pub(crate) fn new(horizon: usize) -> Self {
        BlockScratch {
            ctrl_v: vec![[0.0; LANES]; VECS_PER_BLOCK * horizon],
            ctrl_w: vec![[0.0; LANES]; VECS_PER_BLOCK * horizon],
            pos_x: vec![[0.0; LANES]; horizon],
            pos_y: vec![[0.0; LANES]; horizon],
            cost: [[0.0; LANES]; VECS_PER_BLOCK],
            weight: [[0.0; LANES]; VECS_PER_BLOCK],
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
    for j in 0..VECS_PER_BLOCK {
        let range = j * h..(j + 1) * h;
        let mut cost = rollout(
            s,
            ctx,
            first + j * LANES,
            &mut sc.ctrl_v[range.clone()],
            &mut sc.ctrl_w[range],
            &mut sc.pos_x,
            &mut sc.pos_y,
        );
        let s0 = first + j * LANES;
        for (i, c) in cost.iter_mut().enumerate() {
            if s0 + i >= ctx.samples {
                *c = f32::INFINITY;
            }
        }
        sc.cost[j] = cost;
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
    // w·u are accumulated in f32 (fused), then widened and summed over the lanes (fixed tree) and blocks in f64.
    let mb = s.splat(best);
    let il = s.splat(ctx.inv_lambda);
    let mut wsum = s.splat(0.0);
    for j in 0..VECS_PER_BLOCK {
        let w = math::exp(s, s.mul(s.sub(mb, s.load(&sc.cost[j])), il));
        s.store(w, &mut sc.weight[j]);
        wsum = s.add(wsum, w);
    }
    out.sum_w = s.hsum(s.widen(wsum));

    for t in 0..h {
        let mut av = s.splat(0.0);
        let mut aw = s.splat(0.0);
        for j in 0..VECS_PER_BLOCK {
            let w = s.load(&sc.weight[j]);
            av = s.fma(w, s.load(&sc.ctrl_v[j * h + t]), av);
            aw = s.fma(w, s.load(&sc.ctrl_w[j * h + t]), aw);
        }
        out.sum_v[t] = s.hsum(s.widen(av));
        out.sum_om[t] = s.hsum(s.widen(aw));
    }
}

/// Roll out the 16 samples `s0 .. s0 + 16` (controls stored to `cv`/`cw`, positions to `px`/`py`) and
/// return their costs.
///
/// Each phase is split into passes over the horizon whose steps are independent (or carry only a short
/// chain): a single pass per phase has a per-step dependency chain of 100–150 cycles (RNG → log → sqrt →
/// clip; position → cell index → gather → interpolation), longer than the out-of-order window can
/// overlap, so the core would wait on latency instead of issuing. Splitting the passes (through
/// L1-resident scratch) changes no operation and no accumulation order, so the bits are the same.
#[inline(always)]
fn rollout<S: Simd>(
    s: S,
    ctx: &Ctx<'_>,
    s0: usize,
    cv: &mut [[f32; LANES]],
    cw: &mut [[f32; LANES]],
    px: &mut [[f32; LANES]],
    py: &mut [[f32; LANES]],
) -> [f32; LANES] {
    let (sum_u2, sum_du2) = phase_a(s, ctx, s0, cv, cw);
    // The heading enters only through (cos θ, sin θ), carried by rotation; the per-step turn ω·Δt is at
    // most π/4 with the paper's bounds (0.125 rad), where the polynomial needs no range reduction.
    if ctx.tiny_turn {
        dynamics::<S, TURN_TINY>(s, ctx, cv, cw, px, py);
    } else if ctx.small_turn {
        dynamics::<S, TURN_SMALL>(s, ctx, cv, cw, px, py);
    } else {
        dynamics::<S, TURN_ANY>(s, ctx, cv, cw, px, py);
    }
    let o = if ctx.small_grid {
        clearance::<S, true>(s, ctx, px, py)
    } else {
        clearance::<S, false>(s, ctx, px, py)
    };
    let mut j = s.mul(s.splat(ctx.c_term), o.d2);
    j = s.fma(s.splat(ctx.c_min), o.min_d2, j);
    j = s.fma(s.splat(ctx.c_run), o.sum_d, j);
    j = s.fma(s.splat(ctx.c_clear), o.sum_pen, j);
    j = s.fma(s.splat(ctx.c_coll), o.n_coll, j);
    j = s.fma(s.splat(ctx.c_ctrl), sum_u2, j);
    j = s.fma(s.splat(ctx.c_smooth), sum_du2, j);
    let mut out = [0.0f32; LANES];
    s.store(j, &mut out);
    out
}

/// Phase A for samples `s0 .. s0 + 16`: noise, clipped controls (stored) and the control terms
/// `(Σ‖u_t‖², Σ‖u_{t+1} − u_t‖²)`. Pass 1 draws the RNG bits of every step (parked in `cv`/`cw` as
/// raw bits), pass 2 turns them into standard normals (in place), pass 3 into clipped controls.
#[inline(always)]
fn phase_a<S: Simd>(
    s: S,
    ctx: &Ctx<'_>,
    s0: usize,
    cv: &mut [[f32; LANES]],
    cw: &mut [[f32; LANES]],
) -> (S::F, S::F) {
    let h = ctx.horizon;
    let (cv, cw) = (&mut cv[..h], &mut cw[..h]);
    let (nom_v, nom_w) = (&ctx.nominal_v[..h], &ctx.nominal_w[..h]);
    // Sample k's Weyl state starts at key + k·H·γ; step t uses state + (t + 1)·γ, i.e. counter k·H + t.
    let mut st = [0u64; LANES];
    for (i, v) in st.iter_mut().enumerate() {
        *v = ctx
            .key
            .wrapping_add(((s0 + i) as u64).wrapping_mul(h as u64).wrapping_mul(GAMMA));
    }
    let mut rng = s.rng_load(&st);
    for (bv, bw) in cv.iter_mut().zip(cw.iter_mut()) {
        let (b23, b24) = s.rng_next(&mut rng);
        s.store(s.bits_f(b23), bv);
        s.store(s.bits_f(b24), bw);
    }

    let zero = s.splat(0.0);
    let std_v = s.splat(ctx.std_v);
    let std_w = s.splat(ctx.std_w);
    let (v_min, v_max) = (s.splat(ctx.v_min), s.splat(ctx.v_max));
    let (w_min, w_max) = (s.splat(ctx.w_min), s.splat(ctx.w_max));
    let mut sum_u2 = zero;
    let mut sum_du2 = zero;
    let mut pv = zero;
    let mut pw = zero;
    for (zv, zw) in cv.iter_mut().zip(cw.iter_mut()) {
        let (nv, nw) = math::gaussian(s, s.to_bits(s.load(zv)), s.to_bits(s.load(zw)));
        s.store(nv, zv);
        s.store(nw, zw);
    }
    for t in 0..h {
        let (nv, nw) = (s.load(&cv[t]), s.load(&cw[t]));
        let v = s.min(s.max(s.fma(std_v, nv, s.splat(nom_v[t])), v_min), v_max);
        let w = s.min(s.max(s.fma(std_w, nw, s.splat(nom_w[t])), w_min), w_max);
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

/// Which sincos the dynamics use for the per-step turn ω·Δt: `|ω·Δt| ≤ 0.25`, `≤ π/4`, any.
const TURN_TINY: u8 = 0;
const TURN_SMALL: u8 = 1;
const TURN_ANY: u8 = 2;

/// Phase B, pass 1: the unicycle, positions stored to `px`/`py` (only the heading rotation and the
/// position sums are carried from step to step, a short chain).
#[inline(always)]
fn dynamics<S: Simd, const TURN: u8>(
    s: S,
    ctx: &Ctx<'_>,
    cv: &[[f32; LANES]],
    cw: &[[f32; LANES]],
    px: &mut [[f32; LANES]],
    py: &mut [[f32; LANES]],
) {
    let h = ctx.horizon;
    let (cv, cw, px, py) = (&cv[..h], &cw[..h], &mut px[..h], &mut py[..h]);
    let zero = s.splat(0.0);
    let dt = s.splat(ctx.dt);
    let neg_dt = s.splat(-ctx.dt);
    let mut x = zero;
    let mut y = zero;
    // (cos θ, sin θ) of the heading before the step; θ_0 = 0.
    let mut cth = s.splat(1.0);
    let mut sth = zero;
    for t in 0..h {
        let v = s.load(&cv[t]);
        let w = s.load(&cw[t]);
        // unicycle step: position with the heading before the step, then the heading turned by
        // ω·Δt as a rotation of (cos θ, sin θ) (the wrap of θ to [−π, π) leaves both unchanged).
        let vdt = s.mul(v, dt);
        x = s.fma(vdt, cth, x);
        y = s.fma(vdt, sth, y);
        s.store(x, &mut px[t]);
        s.store(y, &mut py[t]);
        let turn = s.mul(w, neg_dt);
        let (nsa, ca) = match TURN {
            TURN_TINY => math::sincos_tiny(s, turn),
            TURN_SMALL => math::sincos_poly(s, turn),
            _ => math::sincos(s, turn),
        };
        // sin(−a) = −sin a: c' = c·cos a − s·sin a, s' = s·cos a + c·sin a (the latter as
        // s·cos a − c·sin(−a), one fused negative multiply-add)
        let c_new = s.fma(cth, ca, s.mul(sth, nsa));
        sth = s.fnma(cth, nsa, s.mul(sth, ca));
        cth = c_new;
    }
}

/// State terms of one vector of rollouts.
struct Terms<F> {
    /// Squared distance to the goal after the last step.
    d2: F,
    sum_d: F,
    min_d2: F,
    sum_pen: F,
    n_coll: F,
}

/// Phase B, pass 2, over the stored positions: the goal-distance terms and the ESDF terms
/// `(Σ max(m_safe − c_t, 0)², #collisions)`. (The goal distance's square root sits here rather than in
/// the dynamics pass, where the divider would bound the step rate; here it overlaps the gathers.)
#[inline(always)]
fn clearance<S: Simd, const SMALL_GRID: bool>(
    s: S,
    ctx: &Ctx<'_>,
    px: &[[f32; LANES]],
    py: &[[f32; LANES]],
) -> Terms<S::F> {
    let h = ctx.horizon;
    let (px, py) = (&px[..h], &py[..h]);
    let zero = s.splat(0.0);
    let one = s.splat(1.0);
    // index coordinate fx = (x − x0)/res + 1/2, as one fused multiply-add
    let off_x = s.splat(0.5 - ctx.x0 * ctx.inv_res);
    let off_y = s.splat(0.5 - ctx.y0 * ctx.inv_res);
    let inv_res = s.splat(ctx.inv_res);
    let half = s.splat(0.5);
    let (nx_hi, ny_hi) = (s.splat(ctx.nx as f32 + 0.5), s.splat(ctx.ny as f32 + 0.5));
    let stride_i = s.isplat(ctx.stride);
    let stride_f = s.splat(ctx.stride as f32);
    let radius = s.splat(ctx.radius);
    let radius_pos = ctx.radius > 0.0;
    let margin_r = s.splat(ctx.margin + ctx.radius);
    let (gx, gy) = (s.splat(ctx.gx), s.splat(ctx.gy));
    let mut o = Terms {
        d2: zero,
        sum_d: zero,
        min_d2: s.splat(f32::INFINITY),
        sum_pen: zero,
        n_coll: zero,
    };
    for (x, y) in px.iter().zip(py) {
        let (x, y) = (s.load(x), s.load(y));
        let dx = s.sub(x, gx);
        let dy = s.sub(y, gy);
        o.d2 = s.fma(dx, dx, s.mul(dy, dy));
        o.sum_d = s.add(o.sum_d, s.sqrt(o.d2));
        o.min_d2 = s.min(o.min_d2, o.d2);

        // bilinear ESDF lookup on cell centres, closed domain, outside → 0 and invalid. Index
        // coordinates in the padded grid (cell centre i of the ESDF at i + 1): the domain is
        // [0.5, n + 0.5], where the border makes the reference's clamping implicit. Outside it the
        // index is clamped by `corners` and the value discarded.
        let fx = s.fma(x, inv_res, off_x);
        let fy = s.fma(y, inv_res, off_y);
        let valid = s.le_and(
            s.ge_and(s.le_and(s.ge(fx, half), fx, nx_hi), fy, half),
            fy,
            ny_hi,
        );
        let i0 = s.floor(fx);
        let j0 = s.floor(fy);
        let tx = s.sub(fx, i0);
        let ty = s.sub(fy, j0);
        let base = if SMALL_GRID {
            s.cvt_i(s.fma(i0, stride_f, j0))
        } else {
            s.iadd(s.imul(s.cvt_i(i0), stride_i), s.cvt_i(j0))
        };
        let (c0, cy, cx, cxy) = s.corners(&ctx.grid, base);
        let a0 = s.fma(cy, ty, c0);
        let e = s.fma(cxy, ty, cx);
        let val = s.select(valid, s.fma(e, tx, a0), zero);
        // penalty max(m_safe − c, 0) with c = val − r; collision c < 0, i.e. val < r
        let pen = s.max(s.sub(margin_r, val), zero);
        o.sum_pen = s.fma(pen, pen, o.sum_pen);
        // outside the domain val = 0, so with r > 0 the clearance test alone counts it
        let coll = if radius_pos {
            s.lt(val, radius)
        } else {
            s.or_m(s.lt(val, radius), s.not_m(valid))
        };
        o.n_coll = s.add_where(coll, o.n_coll, one);
    }
    o
}
