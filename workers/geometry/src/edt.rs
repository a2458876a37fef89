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

/// One parabola of the lower envelope: apex `v` and `h = f(v) + v²`. Where a parabola starts to be the
/// lowest is the intersection with the one below it on the stack, `(h − h_below) / (2 (v − v_below))`.
#[derive(Clone, Copy, Debug, Default)]
struct Site {
    v: i64,
    h: i64,
}

/// Working memory of the transforms.
#[derive(Debug, Default)]
pub struct EdtScratch {
    g: Vec<u16>,
    d_pos: Vec<u32>,
    d_neg: Vec<u32>,
    sites: Vec<Site>,
}

/// A sampled value of a 1-D transform input: its squared distance, or `None` for +∞.
trait Sample: Copy {
    fn value(self) -> Option<i64>;
    /// An output squared distance (≥ 0) as u32.
    fn finish(d2: i64) -> u32;
}

impl Sample for u32 {
    #[inline(always)]
    fn value(self) -> Option<i64> {
        (self != NO_FEATURE).then_some(self as i64)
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
    lower_envelope(&f[..n], &mut out[..n], &mut scratch.sites);
}

/// The lower envelope of the parabolas `(q − p)² + f[p]` over the sites `p` with finite `f[p]`
/// (Felzenszwalb–Huttenlocher), evaluated at every `q`.
///
/// Intersection abscissae are exact fractions `num / den` of integers (`den > 0`) compared by
/// cross-multiplication in i64 (|num| < 2^34, den < 2^16), so every comparison is exact and no division
/// is needed; they are recomputed from the two parabolas involved rather than stored. Only the minimum
/// value matters at each `q`, so ties may go either way. The top two parabolas live in registers.
#[inline]
fn lower_envelope<T: Sample>(f: &[T], out: &mut [u32], stack: &mut Vec<Site>) {
    let n = f.len().min(out.len());
    let (f, out) = (&f[..n], &mut out[..n]);
    let Some(first) = f.iter().position(|s| s.value().is_some()) else {
        out.fill(NO_FEATURE);
        return;
    };
    if stack.len() < n {
        stack.resize(n, Site::default());
    }
    let st = &mut stack[..n];
    let q0 = first as i64;
    // st[..=k] is the envelope; (tv, th) = st[k] and, when k > 0, (bv, bh) = st[k − 1]
    let (mut tv, mut th) = (q0, f[first].value().unwrap_or(0) + q0 * q0);
    let (mut bv, mut bh) = (0i64, 0i64);
    st[0] = Site { v: tv, h: th };
    let mut k = 0usize;
    for (q, s) in f.iter().enumerate().skip(first + 1) {
        let Some(fq) = s.value() else { continue };
        // A site at least as high as both (finite) neighbours is beaten by the left one at every
        // q < its own position and by the right one at every q > it (for q ≤ p − 1,
        // (q − p)² + f_p − (q − p + 1)² − f_{p−1} = 2(p − q) − 1 + f_p − f_{p−1} > 0), so it only
        // matters at q = p, which the evaluation covers with min(·, f[q]).
        if let (Some(a), Some(b)) = (f[q - 1].value(), f.get(q + 1).and_then(|s| s.value()))
            && fq >= a
            && fq >= b
        {
            continue;
        }
        let qi = q as i64;
        let hq = fq + qi * qi;
        // pop the top while the new parabola meets it at or before where the top starts:
        // (hq − th) / 2(q − tv) ≤ (th − bh) / 2(tv − bv); the first parabola is never popped
        while k > 0 && (hq - th) * (tv - bv) <= (th - bh) * (qi - tv) {
            k -= 1;
            (tv, th) = (bv, bh);
            if k > 0 {
                let b = st[k - 1];
                (bv, bh) = (b.v, b.h);
            }
        }
        k += 1;
        if let Some(slot) = st.get_mut(k) {
            *slot = Site { v: qi, h: hq };
        }
        (bv, bh) = (tv, th);
        (tv, th) = (qi, hq);
    }
    // Evaluation, one forward sweep: parabola j covers q up to where parabola j + 1 starts, zn / zd
    // (1 / 0 = +∞ past the last).
    let boundary = |a: Site, b: Site| (b.h - a.h, 2 * (b.v - a.v));
    let mut j = 0usize;
    let mut cur = st[0];
    let (mut zn, mut zd) = if k > 0 { boundary(cur, st[1]) } else { (1, 0) };
    let mut fp = cur.h - cur.v * cur.v;
    for (q, (o, s)) in out.iter_mut().zip(f).enumerate() {
        let qi = q as i64;
        while zn < qi * zd {
            j += 1;
            cur = st[j.min(n - 1)];
            fp = cur.h - cur.v * cur.v;
            (zn, zd) = if j < k {
                boundary(cur, st[(j + 1).min(n - 1)])
            } else {
                (1, 0)
            };
        }
        let d = qi - cur.v;
        let own = s.value().unwrap_or(i64::MAX);
        *o = T::finish((d * d + fp).min(own));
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
    row_pass(nx, ny, &g, out, &mut scratch.sites);
    scratch.g = g;
}

/// Pass 1 from a class grid: `g` = 0 on the cells whose class satisfies `feature`, FAR elsewhere, then
/// the column sweeps. Branch-free over contiguous rows of u16, so it vectorises.
fn column_pass_classes(
    nx: usize,
    ny: usize,
    cls: &[u8],
    feature: impl Fn(u8) -> bool,
    g: &mut Vec<u16>,
) {
    g.clear();
    g.extend(cls.iter().map(|&c| if feature(c) { 0 } else { FAR }));
    column_pass(nx, ny, g);
}

/// Pass 1 along x for all y at once: in place, `g` (0 on features, FAR elsewhere) becomes the distance
/// in cells to the nearest feature of the same y, FAR when there is none. A forward and a backward
/// sweep over contiguous rows with saturating u16 adds.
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
fn row_pass(nx: usize, ny: usize, g: &[u16], out: &mut Vec<u32>, sites: &mut Vec<Site>) {
    let len = nx * ny;
    out.clear();
    out.resize(len, NO_FEATURE);
    if len == 0 {
        return;
    }
    for (grow, orow) in g[..len].chunks_exact(ny).zip(out.chunks_exact_mut(ny)) {
        lower_envelope(grow, orow, sites);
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

/// [`signed_esdf`] into caller-owned memory. A class grid whose `data` length differs from its spec gives
/// an ESDF of all `−diagonal` (nothing is known free), and so does a grid with a side over [`MAX_SIDE`].
pub fn signed_esdf_into(
    classes: &ClassGrid,
    policy: UnknownPolicy,
    scratch: &mut EdtScratch,
    out: &mut Esdf,
) {
    let spec = classes.spec;
    out.spec = spec;
    out.data.clear();
    let diag = diagonal(&spec);
    if classes.data.len() != spec.len() || spec.nx > MAX_SIDE || spec.ny > MAX_SIDE {
        out.data.resize(spec.len(), -diag);
        return;
    }
    let (nx, ny) = (spec.nx, spec.ny);
    let cls = &classes.data[..];
    let free = CellClass::Free as u8;
    let occ = CellClass::Occupied as u8;
    let mut g = std::mem::take(&mut scratch.g);
    let mut d_pos = std::mem::take(&mut scratch.d_pos);
    let mut d_neg = std::mem::take(&mut scratch.d_neg);
    match policy {
        UnknownPolicy::Paper => column_pass_classes(nx, ny, cls, |c| c == occ, &mut g),
        UnknownPolicy::UnknownIsObstacle => column_pass_classes(nx, ny, cls, |c| c != free, &mut g),
    }
    row_pass(nx, ny, &g, &mut d_pos, &mut scratch.sites);
    column_pass_classes(nx, ny, cls, |c| c == free, &mut g);
    row_pass(nx, ny, &g, &mut d_neg, &mut scratch.sites);
    let res = spec.resolution as f64;
    out.data.extend(
        cls.iter()
            .zip(d_pos.iter().zip(&d_neg))
            .map(|(&c, (&dp, &dn))| {
                let is_free = c == free;
                let d = if is_free { dp } else { dn };
                let mag = if d == NO_FEATURE {
                    diag
                } else {
                    ((d as f64).sqrt() * res) as f32
                };
                if is_free { mag } else { -mag }
            }),
    );
    scratch.g = g;
    scratch.d_pos = d_pos;
    scratch.d_neg = d_neg;
}
