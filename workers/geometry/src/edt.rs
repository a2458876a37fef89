//! Exact Euclidean distance transforms (Felzenszwalb & Huttenlocher, "Distance Transforms of Sampled
//! Functions", 2012) and the paper's signed ESDF.
//!
//! Distances are between cell centres. Pass 1 runs along x for all y at once (a forward and a backward
//! sweep over contiguous rows, so it vectorises) and gives the 1-D distance to the nearest feature of
//! each column; pass 2 is the lower envelope of parabolas along y (contiguous in the x-major layout).
//! Everything is integer squared cell distances (parabola intersections kept as exact fractions and compared by
//! cross-multiplication), so the result is exact: identical to a brute-force minimum, and to scipy's
//! `distance_transform_edt` up to the final float rounding.

use crate::{CellClass, ClassGrid, Esdf, GeometryError, Grid, GridSpec, UnknownPolicy};

/// Largest grid side of the transforms (every squared distance then fits a u32).
pub const MAX_SIDE: usize = 32767;

/// "No feature" in squared-distance outputs.
pub const NO_FEATURE: u32 = u32::MAX;

/// Sentinel of pass 1 (cells to the nearest feature along x): no feature in the column. Real distances
/// are at most `MAX_SIDE − 1`, so the saturating `+ 1` of the sweeps keeps the sentinel fixed.
const FAR: u16 = u16::MAX;

/// Working memory of the transforms.
#[derive(Debug, Default)]
pub struct EdtScratch {
    g: Vec<u16>,
    g_neg: Vec<u16>,
    d_pos: Vec<u32>,
    d_neg: Vec<u32>,
    stack: Envelope,
    /// Row buffers of the second half when pass 2 of the signed ESDF runs on two threads.
    d_pos2: Vec<u32>,
    d_neg2: Vec<u32>,
    stack2: Envelope,
}

/// The parabola stack of a lower envelope: apexes `v` and `h = f(v) + v²` (one slot more than the line,
/// for the evaluation's sentinel).
#[derive(Debug, Default)]
pub(crate) struct Envelope {
    v: Vec<i64>,
    h: Vec<i64>,
}

/// A sampled value of a 1-D transform input: its squared distance, or `None` for +∞.
trait Sample: Copy {
    fn value(self) -> Option<i64>;
    /// The output at the sample's own position: `finish(value())`, +∞ as `NO_FEATURE`.
    fn own(self) -> u32;
    /// Whether this sample is finite and at least `other` (a +∞ `other` is above every finite sample).
    fn not_below(self, other: Self) -> bool;
    /// An output squared distance (≥ 0) as u32.
    fn finish(d2: i64) -> u32;
}

impl Sample for u32 {
    #[inline(always)]
    fn value(self) -> Option<i64> {
        (self != NO_FEATURE).then_some(self as i64)
    }
    #[inline(always)]
    fn own(self) -> u32 {
        self
    }
    #[inline(always)]
    fn not_below(self, other: Self) -> bool {
        self != NO_FEATURE && self >= other
    }
    #[inline(always)]
    fn finish(d2: i64) -> u32 {
        d2.min(NO_FEATURE as i64 - 1) as u32
    }
}

/// Pass-1 distances (cells) are squared on the fly.
impl Sample for u16 {
    #[inline(always)]
    fn value(self) -> Option<i64> {
        (self != FAR).then_some(self as i64 * self as i64)
    }
    #[inline(always)]
    fn own(self) -> u32 {
        if self == FAR {
            NO_FEATURE
        } else {
            self as u32 * self as u32
        }
    }
    #[inline(always)]
    fn not_below(self, other: Self) -> bool {
        self != FAR && self >= other
    }
    /// Both terms are below 2^30 (sides ≤ 32767).
    #[inline(always)]
    fn finish(d2: i64) -> u32 {
        d2 as u32
    }
}

/// 1-D squared distance transform of sampled function `f` (`NO_FEATURE` = +∞):
/// `out[q] = min_p (q − p)² + f[p]`, exact. `out` must have `f.len()` elements; all-∞ input gives all-∞.
/// Values that would exceed `u32::MAX − 1` saturate there.
pub fn edt_squared_1d(f: &[u32], out: &mut [u32], scratch: &mut EdtScratch) {
    let n = f.len().min(out.len());
    lower_envelope(&f[..n], &mut out[..n], &mut scratch.stack);
}

/// The lower envelope of the parabolas `(q − p)² + f[p]` over the sites `p` with finite `f[p]`
/// (Felzenszwalb–Huttenlocher), evaluated at every `q`.
///
/// Where parabola `b` starts to lie below parabola `a` (apex `a.v < b.v`) is the exact fraction
/// `(b.h − a.h) / 2(b.v − a.v)`; fractions are compared by cross-multiplication in i64 (|num| < 2^34,
/// den < 2^16), so every comparison is exact and no division is needed. Only the minimum value matters at
/// each `q`, so ties may go either way. The top two parabolas of the build live in registers; the
/// evaluation walks the stack with one multiply-compare per cell.
#[inline]
fn lower_envelope<T: Sample>(f: &[T], out: &mut [u32], stack: &mut Envelope) {
    let n = f.len().min(out.len());
    let (f, out) = (&f[..n], &mut out[..n]);
    let Some(first) = f.iter().position(|s| s.value().is_some()) else {
        out.fill(NO_FEATURE);
        return;
    };
    if stack.v.len() < n + 1 {
        stack.v.resize(n + 1, 0);
        stack.h.resize(n + 1, 0);
    }
    let (sv, sh) = (&mut stack.v[..n + 1], &mut stack.h[..n + 1]);
    sv[0] = first as i64;
    sh[0] = f[first].value().unwrap_or(0) + sv[0] * sv[0];
    // sv/sh[..=k] is the envelope
    let mut k = 0usize;
    for q in first + 1..n {
        let Some(fq) = f[q].value() else { continue };
        // A site at least as high as both neighbours is beaten by the left one at every q < its own
        // position and by the right one at every q > it (for q ≤ p − 1, (q − p)² + f_p − (q − p + 1)²
        // − f_{p−1} = 2(p − q) − 1 + f_p − f_{p−1} > 0), so it only matters at q = p, which the
        // evaluation covers with min(·, f[q]). (+∞ neighbours compare as larger than any finite site.)
        if q + 1 < n && f[q].not_below(f[q - 1]) && f[q].not_below(f[q + 1]) {
            continue;
        }
        let qi = q as i64;
        let hq = fq + qi * qi;
        // pop the top while the new parabola is below it where the top starts:
        // (hq − th) / 2(q − tv) ≤ (th − bh) / 2(tv − bv); the first parabola is never popped
        while k > 0 {
            let (tv, th, bv, bh) = (sv[k], sh[k], sv[k - 1], sh[k - 1]);
            if (hq - th) * (tv - bv) > (th - bh) * (qi - tv) {
                break;
            }
            k -= 1;
        }
        k += 1;
        sv[k] = qi;
        sh[k] = hq;
    }
    // sentinel: a parabola that never starts (0 · q > 1 is never true)
    sv[k + 1] = sv[k];
    sh[k + 1] = sh[k] + 1;
    // Evaluation: parabola j covers the q with 2q(v_{j+1} − v_j) ≤ h_{j+1} − h_j.
    let mut j = 0usize;
    let (mut cv, mut ch) = (sv[0], sh[0]);
    let (mut dv, mut dh) = (2 * (sv[1] - cv), sh[1] - ch);
    for (q, o) in out.iter_mut().enumerate() {
        let qi = q as i64;
        while qi * dv > dh {
            j += 1;
            (cv, ch) = (sv[j], sh[j]);
            (dv, dh) = (2 * (sv[j + 1] - cv), sh[j + 1] - ch);
        }
        // (q − v)² + f(v) = q (q − 2v) + h
        *o = T::finish(qi * (qi - 2 * cv) + ch);
    }
    // the skipped sites, each at its own position (a separate pass, so it vectorises)
    for (o, s) in out.iter_mut().zip(f) {
        *o = (*o).min(s.own());
    }
}

/// Squared distance (in cells², between centres) from each cell of an `nx × ny` x-major grid to the
/// nearest cell with `is_feature(index)`, `NO_FEATURE` when there is none. Requires nx, ny ≤ 32767 (then
/// every squared distance fits a u32); larger grids give an empty `out`.
pub fn edt_squared(
    nx: usize,
    ny: usize,
    is_feature: impl Fn(usize) -> bool,
    out: &mut Vec<u32>,
    scratch: &mut EdtScratch,
) {
    out.clear();
    if nx > MAX_SIDE || ny > MAX_SIDE {
        return;
    }
    let mut g = std::mem::take(&mut scratch.g);
    g.clear();
    g.extend((0..nx * ny).map(|i| if is_feature(i) { 0 } else { FAR }));
    column_pass(nx, ny, &mut g);
    row_pass(nx, ny, &g, out, &mut scratch.stack);
    scratch.g = g;
}

/// Pass 1 along x for all y at once: in place, `g` (0 on features, FAR elsewhere) becomes the distance
/// in cells to the nearest feature of the same y, FAR when there is none. A forward and a backward
/// sweep over contiguous rows with saturating u16 adds.
#[inline]
fn column_pass(nx: usize, ny: usize, g: &mut [u16]) {
    if ny == 0 || g.len() < nx * ny {
        return;
    }
    for ix in 1..nx {
        let (a, b) = g.split_at_mut(ix * ny);
        let prev = &a[(ix - 1) * ny..];
        for (c, &p) in b[..ny].iter_mut().zip(prev) {
            *c = (*c).min(p.saturating_add(1));
        }
    }
    for ix in (0..nx.saturating_sub(1)).rev() {
        let (a, b) = g.split_at_mut((ix + 1) * ny);
        let cur = &mut a[ix * ny..];
        for (c, &nx_) in cur.iter_mut().zip(&b[..ny]) {
            *c = (*c).min(nx_.saturating_add(1));
        }
    }
}

/// Pass 2: the lower envelope along y, row by row, into `out` (resized to `nx · ny`).
fn row_pass(nx: usize, ny: usize, g: &[u16], out: &mut Vec<u32>, stack: &mut Envelope) {
    let len = nx * ny;
    out.clear();
    out.resize(len, NO_FEATURE);
    if len == 0 {
        return;
    }
    for (grow, orow) in g[..len].chunks_exact(ny).zip(out.chunks_exact_mut(ny)) {
        lower_envelope(grow, orow, stack);
    }
}

/// Distance (metres, between cell centres) from every `true` cell of `mask` to the nearest `false` cell,
/// 0 on `false` cells: scipy's `distance_transform_edt(mask) * res`. With no `false` cell at all, every
/// cell gets the domain diagonal `hypot(nx, ny) · res`.
pub fn edt(mask: &[bool], spec: &GridSpec) -> Result<Vec<f32>, GeometryError> {
    if mask.len() != spec.len() {
        return Err(GeometryError::ShapeMismatch {
            what: "mask",
            expected: spec.len(),
            actual: mask.len(),
        });
    }
    if spec.nx > MAX_SIDE || spec.ny > MAX_SIDE {
        return Err(GeometryError::GridTooLarge {
            nx: spec.nx,
            ny: spec.ny,
            max_side: MAX_SIDE,
        });
    }
    let mut scratch = EdtScratch::default();
    let mut d2 = Vec::new();
    edt_squared(spec.nx, spec.ny, |i| !mask[i], &mut d2, &mut scratch);
    let res = spec.resolution as f64;
    let diag = diagonal(spec);
    Ok(d2
        .iter()
        .map(|&d| {
            if d == NO_FEATURE {
                diag
            } else {
                ((d as f64).sqrt() * res) as f32
            }
        })
        .collect())
}

/// The domain diagonal `hypot(nx·res, ny·res)`: the ESDF magnitude when the other set is empty.
fn diagonal(spec: &GridSpec) -> f32 {
    let res = spec.resolution as f64;
    ((spec.nx as f64 * res).hypot(spec.ny as f64 * res)) as f32
}

/// The paper's signed ESDF of a class grid (metres, on cell centres):
/// free cells get `+` the distance to the nearest observed occupied cell (`UnknownPolicy::Paper`) or to
/// the nearest occupied-or-unknown cell (`UnknownPolicy::UnknownIsObstacle`, nvblox `kOccupied`);
/// occupied and unknown cells get `−` the distance to the nearest free cell. When the set measured to is
/// empty (no obstacle at all / no free cell), the magnitude is the domain diagonal.
pub fn signed_esdf(classes: &ClassGrid, policy: UnknownPolicy) -> Esdf {
    let mut out = Grid {
        spec: classes.spec,
        data: Vec::new(),
    };
    signed_esdf_into(classes, policy, &mut EdtScratch::default(), &mut out);
    out
}

/// Grids with at least this many x-rows run pass 2 of the signed ESDF on two threads (`rayon::join` over
/// the two halves of the rows) when the current rayon pool has more than one thread. Every row is computed
/// by the same code whichever half it falls in, so the result is bit-identical to the one-thread path.
pub const PARALLEL_MIN_ROWS: usize = 64;

/// [`signed_esdf`] into caller-owned memory. A class grid whose `data` length differs from its spec gives
/// an ESDF of all `−diagonal` (nothing is known free), and so does a grid with a side over [`MAX_SIDE`].
/// Pass 2 runs on two threads for grids of at least [`PARALLEL_MIN_ROWS`] rows (see there).
pub fn signed_esdf_into(
    classes: &ClassGrid,
    policy: UnknownPolicy,
    scratch: &mut EdtScratch,
    out: &mut Esdf,
) {
    let spec = classes.spec;
    if spec.nx < PARALLEL_MIN_ROWS || rayon::current_num_threads() < 2 {
        return crate::simd::signed_esdf(classes, policy, scratch, out);
    }
    if !crate::simd::esdf_prepare(classes, policy, scratch, out) {
        return;
    }
    let (nx, ny) = (spec.nx, spec.ny);
    let len = nx * ny;
    let half = (nx / 2) * ny;
    let (res, diag) = (spec.resolution as f64, diagonal(&spec));
    let EdtScratch { g, g_neg, d_pos, d_neg, stack, d_pos2, d_neg2, stack2 } = scratch;
    let (c0, c1) = classes.data[..len].split_at(half);
    let (p0, p1) = g[..len].split_at(half);
    let (n0, n1) = g_neg[..len].split_at(half);
    let (o0, o1) = out.data[..len].split_at_mut(half);
    rayon::join(
        || crate::simd::esdf_rows(c0, p0, n0, o0, ny, res, diag, d_pos, d_neg, stack),
        || crate::simd::esdf_rows(c1, p1, n1, o1, ny, res, diag, d_pos2, d_neg2, stack2),
    );
}

/// The one-thread body of [`signed_esdf_into`] (dispatched by `simd.rs`: its vector passes, the pass-1
/// sweeps and the conversion to metres, run twice as wide with AVX2).
#[inline(always)]
pub(crate) fn signed_esdf_kernel(
    classes: &ClassGrid,
    policy: UnknownPolicy,
    scratch: &mut EdtScratch,
    out: &mut Esdf,
) {
    if !signed_esdf_prepare(classes, policy, scratch, out) {
        return;
    }
    let spec = classes.spec;
    let len = spec.len();
    let (res, diag) = (spec.resolution as f64, diagonal(&spec));
    let EdtScratch { g, g_neg, d_pos, d_neg, stack, .. } = scratch;
    signed_esdf_rows(&classes.data[..len], &g[..len], &g_neg[..len], &mut out.data[..len], spec.ny, res, diag, d_pos, d_neg, stack);
}

/// Sizes `out` and runs pass 1 of both sides into the scratch; `false` when `out` is already final
/// (an inconsistent or oversized grid: all `−diagonal`; an empty grid).
#[inline(always)]
pub(crate) fn signed_esdf_prepare(
    classes: &ClassGrid,
    policy: UnknownPolicy,
    scratch: &mut EdtScratch,
    out: &mut Esdf,
) -> bool {
    let spec = classes.spec;
    out.spec = spec;
    let diag = diagonal(&spec);
    if classes.data.len() != spec.len() || spec.nx > MAX_SIDE || spec.ny > MAX_SIDE {
        out.data.clear();
        out.data.resize(spec.len(), -diag);
        return false;
    }
    let (nx, ny) = (spec.nx, spec.ny);
    let len = nx * ny;
    // every cell is written below: reuse the output's memory as it is when the size matches
    out.data.resize(len, 0.0);
    if len == 0 {
        return false;
    }
    let cls = &classes.data[..len];
    let free = CellClass::Free as u8;
    let occ = CellClass::Occupied as u8;
    // pass 1 of both sides: features of the positive side (per policy) and of the negative side (free)
    let (g_pos, g_neg) = (&mut scratch.g, &mut scratch.g_neg);
    g_pos.clear();
    g_neg.clear();
    match policy {
        UnknownPolicy::Paper => g_pos.extend(cls.iter().map(|&c| if c == occ { 0 } else { FAR })),
        UnknownPolicy::UnknownIsObstacle => {
            g_pos.extend(cls.iter().map(|&c| if c != free { 0 } else { FAR }))
        }
    }
    g_neg.extend(cls.iter().map(|&c| if c == free { 0 } else { FAR }));
    column_pass(nx, ny, g_pos);
    column_pass(nx, ny, g_neg);
    true
}

/// Pass 2 and the signed metres of whole rows (`cls`, `gp`, `gn`, `out`: the same rows, `ny` cells each).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn signed_esdf_rows(
    cls: &[u8],
    gp_rows: &[u16],
    gn_rows: &[u16],
    out: &mut [f32],
    ny: usize,
    res: f64,
    diag: f32,
    d_pos: &mut Vec<u32>,
    d_neg: &mut Vec<u32>,
    stack: &mut Envelope,
) {
    if ny == 0 {
        return;
    }
    let free = CellClass::Free as u8;
    // pass 2 row by row into two row buffers, then the signed metres of the row
    d_pos.clear();
    d_pos.resize(ny, NO_FEATURE);
    d_neg.clear();
    d_neg.resize(ny, NO_FEATURE);
    for (((crow, orow), gp), gn) in cls
        .chunks_exact(ny)
        .zip(out.chunks_exact_mut(ny))
        .zip(gp_rows.chunks_exact(ny))
        .zip(gn_rows.chunks_exact(ny))
    {
        let n_free = crow.iter().map(|&c| (c == free) as usize).sum::<usize>();
        // a side with no query cell in this row needs no envelope
        if n_free > 0 {
            lower_envelope(gp, d_pos, stack);
        }
        if n_free < ny {
            lower_envelope(gn, d_neg, stack);
        }
        for ((o, &c), (&dp, &dn)) in orow
            .iter_mut()
            .zip(crow)
            .zip(d_pos.iter().zip(d_neg.iter()))
        {
            let is_free = c == free;
            let d = if is_free { dp } else { dn };
            let mag = if d == NO_FEATURE {
                diag
            } else {
                ((d as f64).sqrt() * res) as f32
            };
            *o = if is_free { mag } else { -mag };
        }
    }
}
