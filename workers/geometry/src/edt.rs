//! Exact Euclidean distance transforms (Felzenszwalb & Huttenlocher, "Distance Transforms of Sampled
//! Functions", 2012) and the paper's signed ESDF.
//!
//! Distances are between cell centres. Pass 1 runs along x for all y at once (a forward and a backward
//! sweep over contiguous rows, so it vectorises) and gives the 1-D distance to the nearest feature of
//! each column; pass 2 is the lower envelope of parabolas along y (contiguous in the x-major layout).
//! Everything is integer squared cell distances (parabola intersections kept as exact fractions and compared by
//! cross-multiplication), so the result is exact: identical to a brute-force minimum, and to scipy's
//! `distance_transform_edt` up to the final float rounding.
//!
//! Pass 2 does as little per cell as it can: only samples strictly below a neighbour can be the nearest
//! anywhere but at their own cell, so they are picked by vectorised 64-cell masks and only they enter the
//! envelope build; the envelope is then evaluated range by range (each parabola's first cell from one
//! exact division, whole vectors of cells per step), and the own-cell minimum, the choice of side and
//! the conversion to metres are branch-free vector loops. The signed ESDF computes both passes per
//! quarter of the rows, each starting pass 1 from carry rows swept over the other rows' classes, so the
//! quarters are independent: one tree of `rayon::join`s runs the whole transform in parallel.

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
    stack: Envelope,
    /// One per part of the signed ESDF (the first only, on one thread; see [`PARALLEL_MIN_ROWS`]).
    parts: [EsdfPart; 4],
}

/// The parabola stack of a lower envelope: apexes `v`, `h = f(v) + v²`, and where each parabola starts
/// to lie below the one under it in the stack, as the fraction `dh / 2 dv` (`dv = v − v_below`,
/// `dh = h − h_below`).
#[derive(Debug, Default)]
pub(crate) struct Envelope {
    v: Vec<i64>,
    h: Vec<i64>,
    dv: Vec<i64>,
    dh: Vec<i64>,
}

/// Working memory of the signed ESDF for one x-range of rows (one thread's share).
#[derive(Debug, Default)]
pub(crate) struct EsdfPart {
    /// Pass 1 of both sides for the part's rows, with one carry row before (the rows before the part)
    /// and one after (the rows after it): `(rows + 2) · ny`.
    g_pos: Vec<u16>,
    g_neg: Vec<u16>,
    /// One row of pass 2 of each side, padded by [`LANES`] for the whole-vector fills.
    d_pos: Vec<u32>,
    d_neg: Vec<u32>,
    stack: Envelope,
}

/// Cells written per step when a parabola's range of the envelope is filled (one AVX2 vector of i32).
const LANES: usize = 8;

/// A sampled value of a 1-D transform input: its squared distance, or +∞ (`INF`, the type's maximum).
trait Sample: Copy + Ord {
    /// +∞, the largest value of the type.
    const INF: Self;
    /// The smallest value of the type (a grid edge: every sample is at least as high).
    const MIN: Self;
    /// The squared distance of a finite sample (any value for `INF`, never used).
    fn value(self) -> i64;
    /// The output at the sample's own position: `value()`, +∞ as `NO_FEATURE`.
    fn own(self) -> u32;
    /// `out[q] = (q − v)² + f(v) = q (q − 2v) + h` for `q` in `lo..=hi` (`hi < out.len()`); may also
    /// write cells after `hi` (the next parabola's range overwrites them).
    fn fill(out: &mut [u32], lo: usize, hi: usize, v: i64, h: i64);
}

impl Sample for u32 {
    const INF: Self = NO_FEATURE;
    const MIN: Self = 0;
    #[inline(always)]
    fn value(self) -> i64 {
        self as i64
    }
    #[inline(always)]
    fn own(self) -> u32 {
        self
    }
    /// Values that would exceed `u32::MAX − 1` saturate there.
    #[inline(always)]
    fn fill(out: &mut [u32], lo: usize, hi: usize, v: i64, h: i64) {
        for (q, o) in out[lo..=hi].iter_mut().enumerate() {
            let q = (lo + q) as i64;
            *o = (q * (q - 2 * v) + h).min(NO_FEATURE as i64 - 1) as u32;
        }
    }
}

/// Pass-1 distances (cells) are squared on the fly.
impl Sample for u16 {
    const INF: Self = FAR;
    const MIN: Self = 0;
    #[inline(always)]
    fn value(self) -> i64 {
        self as i64 * self as i64
    }
    #[inline(always)]
    fn own(self) -> u32 {
        if self == FAR {
            NO_FEATURE
        } else {
            self as u32 * self as u32
        }
    }
    /// Exact in i32: sides ≤ 32767 give `h ≤ 2 · 32766² < 2³¹`, `|q (q − 2v)| < 2³¹` and a result
    /// `(q − v)² + g² < 2³¹`. Whole vectors of `LANES` cells while they fit in `out`.
    #[inline(always)]
    fn fill(out: &mut [u32], lo: usize, hi: usize, v: i64, h: i64) {
        let (v2, h) = (2 * v as i32, h as i32);
        let mut q = lo;
        while q <= hi {
            if let Some(chunk) = out.get_mut(q..q + LANES) {
                let base = q as i32;
                for (l, o) in chunk.iter_mut().enumerate() {
                    let x = base + l as i32;
                    *o = x.wrapping_mul(x - v2).wrapping_add(h) as u32;
                }
                q += LANES;
            } else {
                let x = q as i32;
                out[q] = x.wrapping_mul(x - v2).wrapping_add(h) as u32;
                q += 1;
            }
        }
    }
}

/// Whether a sample enters the envelope build: finite and strictly below a neighbour (see
/// [`lower_envelope`]).
#[inline(always)]
fn is_site<T: Sample>(a: T, left: T, right: T) -> bool {
    (a != T::INF) & ((a < left) | (a < right))
}

/// [`is_site`] of the 64 samples `w[1..65]` (`w[0]`, `w[65]`: their outer neighbours) as bits.
#[inline(always)]
fn mask64<T: Sample>(w: &[T; 66]) -> u64 {
    let mut keep = [0u8; 64];
    for (l, k) in keep.iter_mut().enumerate() {
        *k = is_site(w[l + 1], w[l], w[l + 2]) as u8;
    }
    // eight 0/1 bytes to eight bits: the product gathers byte i's bit into bit 56 + i (no carries)
    let mut bits = 0u64;
    for (i, b) in keep.chunks_exact(8).enumerate() {
        let x = u64::from_le_bytes(b.try_into().unwrap_or([0; 8]));
        bits |= (x.wrapping_mul(0x0102_0408_1020_4080) >> 56) << (8 * i);
    }
    bits
}

/// The build of a lower envelope: `v/h[..len]` (apexes and `h = f(v) + v²`); entry j > 0 starts to lie
/// below entry j − 1 at `dh[j] / 2 dv[j]`. The top is also in registers (`top` = v, h, dv, dh), so the
/// test of a site that pops nothing loads nothing.
struct Builder<'a> {
    v: &'a mut [i64],
    h: &'a mut [i64],
    dv: &'a mut [i64],
    dh: &'a mut [i64],
    len: usize,
    top: (i64, i64, i64, i64),
}

impl Builder<'_> {
    /// Adds the parabola of site `q` (`hq = f(q) + q²`; sites in increasing order, at most the arrays'
    /// length of them).
    #[inline(always)]
    fn add(&mut self, q: i64, hq: i64) {
        let (mut tv, mut th, mut tdv, mut tdh) = self.top;
        let mut len = self.len;
        if len > 0 {
            // pop the top while the new parabola is below it where the top starts:
            // (hq − th) / 2(q − tv) ≤ tdh / 2 tdv. The first parabola keeps (tdv, tdh) = (0, −1), for
            // which the test is 0 ≤ −(q − tv) < 0: it is never popped.
            while (hq - th) * tdv <= tdh * (q - tv) {
                len -= 1;
                let j = len - 1;
                (tv, th, tdv, tdh) = (self.v[j], self.h[j], self.dv[j], self.dh[j]);
            }
            (tdv, tdh) = (q - tv, hq - th);
        }
        self.v[len] = q;
        self.h[len] = hq;
        self.dv[len] = tdv;
        self.dh[len] = tdh;
        self.len = len + 1;
        self.top = (q, hq, tdv, tdh);
    }

    /// [`Self::add`] for site `q` of `f`.
    #[inline(always)]
    fn site<T: Sample>(&mut self, f: &[T], q: usize) {
        self.add(q as i64, f[q].value() + (q * q) as i64);
    }
}

/// 1-D squared distance transform of sampled function `f` (`NO_FEATURE` = +∞):
/// `out[q] = min_p (q − p)² + f[p]`, exact. `out` must have `f.len()` elements; all-∞ input gives all-∞.
/// Values that would exceed `u32::MAX − 1` saturate there.
pub fn edt_squared_1d(f: &[u32], out: &mut [u32], scratch: &mut EdtScratch) {
    let n = f.len().min(out.len());
    lower_envelope::<u32, true>(&f[..n], &mut out[..n], &mut scratch.stack);
}

/// The lower envelope of the parabolas `(q − p)² + f[p]` over the sites `p` with finite `f[p]`
/// (Felzenszwalb–Huttenlocher), evaluated at every `q < f.len()` into `out` (at least as long as `f`;
/// cells after `f.len()` may be overwritten). With `OWN` every `out[q]` is then lowered to `f[q]`; without,
/// the caller must take that minimum itself.
///
/// A site at least as high as both neighbours (a grid edge counts as a lower neighbour) is beaten by the
/// left one at every q < its own position and by the right one at every q > it (for q ≤ p − 1,
/// (q − p)² + f_p − (q − p + 1)² − f_{p−1} = 2(p − q) − 1 + f_p − f_{p−1} > 0), so it only matters at
/// q = p, which `min(·, f[q])` covers: the sites strictly below a neighbour are gathered first
/// (branch-free), and only they enter the build.
///
/// Where parabola `b` starts to lie below parabola `a` (apex `a.v < b.v`) is the exact fraction
/// `(b.h − a.h) / 2(b.v − a.v)`; the build compares such fractions by cross-multiplication in i64
/// (|num| < 2^34, den < 2^16), so every comparison is exact. The evaluation then fills each parabola's
/// range of cells, from the floor of its end: that quotient is computed in f64, which is exact here (a
/// non-integer quotient lies at least 1/den ≥ 2^-16 from every integer, far more than the rounding error
/// of a quotient below 2^34), so each range starts exactly where the integer comparison would put it.
/// Only the minimum value matters at each `q`, so ties may go either way.
#[inline(always)]
fn lower_envelope<T: Sample, const OWN: bool>(f: &[T], out: &mut [u32], stack: &mut Envelope) {
    let n = f.len();
    if n == 0 || out.len() < n {
        return;
    }
    if stack.v.len() < n {
        for a in [&mut stack.v, &mut stack.h, &mut stack.dv, &mut stack.dh] {
            a.resize(n, 0);
        }
    }
    let mut env = Builder {
        v: &mut stack.v[..n],
        h: &mut stack.h[..n],
        dv: &mut stack.dv[..n],
        dh: &mut stack.dh[..n],
        len: 0,
        top: (0, 0, 0, -1),
    };
    // the candidate sites in order: the edges one by one, the interior as a bit mask per 64 cells
    // (vectorised compares; the last one overlaps the previous), then the set bits of each mask
    let at = |q: usize| if q < n { f[q] } else { T::MIN };
    if is_site(f[0], T::MIN, at(1)) {
        env.site(f, 0);
    }
    let mut base = 1usize;
    while base + 1 < n {
        let (start, skip) = if base + 65 > n && n >= 66 {
            (n - 65, base - (n - 65))
        } else {
            (base, 0)
        };
        let mut bits = match f
            .get(start - 1..start + 65)
            .and_then(|w| <&[T; 66]>::try_from(w).ok())
        {
            Some(w) => mask64(w) >> skip,
            None => {
                // a row shorter than 66 cells
                let mut bits = 0u64;
                for (l, q) in (base..n - 1).enumerate() {
                    let site = is_site(f[q], f[q - 1], f[q + 1]);
                    bits |= (site as u64) << l;
                }
                bits
            }
        };
        while bits != 0 {
            env.site(f, base + bits.trailing_zeros() as usize);
            bits &= bits - 1;
        }
        // past the window, or (a short row, done one by one) at the last cell
        base = (start + 64).min(n - 1);
    }
    if n > 1 && is_site(f[n - 1], f[n - 2], T::MIN) {
        env.site(f, n - 1);
    }
    let Builder {
        v: sv,
        h: sh,
        dv: sdv,
        dh: sdh,
        len,
        ..
    } = env;
    if len == 0 {
        out[..n].fill(NO_FEATURE);
    } else {
        let k = len - 1;
        // evaluation: parabola j covers the q ≤ (h_{j+1} − h_j) / 2(v_{j+1} − v_j) after the previous
        let mut lo = 0usize;
        for j in 0..k {
            let (dh, dv) = (sdh[j + 1], 2 * sdv[j + 1]);
            if dh < 0 {
                continue; // ends before q = 0
            }
            // floor of a non-negative quotient below 2^34 (exact, see above)
            let end = (dh as f64 / dv as f64) as i64 as usize;
            if end >= lo {
                let hi = end.min(n - 1);
                T::fill(out, lo, hi, sv[j], sh[j]);
                lo = hi + 1;
                if lo == n {
                    break;
                }
            }
        }
        if lo < n {
            T::fill(out, lo, n - 1, sv[k], sh[k]);
        }
    }
    if OWN {
        for (o, s) in out[..n].iter_mut().zip(f) {
            *o = (*o).min(s.own());
        }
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
        lower_envelope::<u16, true>(grow, orow, stack);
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

/// Grids with at least this many x-rows compute the signed ESDF in parallel (a tree of `rayon::join`s over
/// four quarters of the rows) when the current rayon pool has more than one thread. Each quarter runs both
/// passes for its own rows (pass 1 starts from carry rows swept over the other rows' classes), and every
/// row is computed by the same integer code whichever quarter it falls in, so the result is bit-identical
/// to the one-thread path.
pub const PARALLEL_MIN_ROWS: usize = 64;

/// [`signed_esdf`] into caller-owned memory. A class grid whose `data` length differs from its spec gives
/// an ESDF of all `−diagonal` (nothing is known free), and so does a grid with a side over [`MAX_SIDE`].
/// Runs in parallel for grids of at least [`PARALLEL_MIN_ROWS`] rows (see there).
pub fn signed_esdf_into(
    classes: &ClassGrid,
    policy: UnknownPolicy,
    scratch: &mut EdtScratch,
    out: &mut Esdf,
) {
    let spec = classes.spec;
    out.spec = spec;
    let diag = diagonal(&spec);
    if classes.data.len() != spec.len() || spec.nx > MAX_SIDE || spec.ny > MAX_SIDE {
        out.data.clear();
        out.data.resize(spec.len(), -diag);
        return;
    }
    let (nx, ny) = (spec.nx, spec.ny);
    let len = nx * ny;
    // every cell is written below: reuse the output's memory as it is when the size matches
    out.data.resize(len, 0.0);
    if len == 0 {
        return;
    }
    let cls = &classes.data[..len];
    let uio = policy == UnknownPolicy::UnknownIsObstacle;
    let res = spec.resolution as f64;
    let [p0, p1, p2, p3] = &mut scratch.parts;
    let part = |r0, r1| Part {
        cls,
        ny,
        r0,
        r1,
        uio,
        res,
        diag,
    };
    if nx < PARALLEL_MIN_ROWS || rayon::current_num_threads() < 2 {
        return crate::simd::esdf_part(part(0, nx), p0, &mut out.data);
    }
    // quarters under a tree of joins: a worker that wakes late takes the second half, and the calling
    // thread takes back whatever quarter of it is still waiting
    let q = [0, nx / 4, nx / 2, nx / 2 + (nx - nx / 2) / 2, nx];
    let (lo, hi) = out.data.split_at_mut(q[2] * ny);
    let (o0, o1) = lo.split_at_mut(q[1] * ny);
    let (o2, o3) = hi.split_at_mut((q[3] - q[2]) * ny);
    let run = |(r0, r1): (usize, usize), p: &mut EsdfPart, o: &mut [f32]| {
        crate::simd::esdf_part(part(r0, r1), p, o)
    };
    rayon::join(
        || rayon::join(|| run((q[0], q[1]), p0, o0), || run((q[1], q[2]), p1, o1)),
        || rayon::join(|| run((q[2], q[3]), p2, o2), || run((q[3], q[4]), p3, o3)),
    );
}

/// `0` where class `c` is a feature of the positive side (an obstacle, per the policy), else `FAR`.
#[inline(always)]
fn feature_pos<const UIO: bool>(c: u8) -> u16 {
    let hit = if UIO {
        c != CellClass::Free as u8
    } else {
        c == CellClass::Occupied as u8
    };
    if hit { 0 } else { FAR }
}

/// `0` where class `c` is a feature of the negative side (free), else `FAR`.
#[inline(always)]
fn feature_neg(c: u8) -> u16 {
    if c == CellClass::Free as u8 { 0 } else { FAR }
}

/// One step of pass 1 for a row of both sides: `cur = min(features of crow, prev + 1)`.
#[inline(always)]
fn sweep_step<const UIO: bool>(
    crow: &[u8],
    pp: &[u16],
    pn: &[u16],
    cp: &mut [u16],
    cn: &mut [u16],
) {
    for ((((&c, &a), &b), p), n) in crow
        .iter()
        .zip(pp)
        .zip(pn)
        .zip(cp.iter_mut())
        .zip(cn.iter_mut())
    {
        *p = feature_pos::<UIO>(c).min(a.saturating_add(1));
        *n = feature_neg(c).min(b.saturating_add(1));
    }
}

/// [`sweep_step`] in place, for the carry rows.
#[inline(always)]
fn carry_step<const UIO: bool>(crow: &[u8], cp: &mut [u16], cn: &mut [u16]) {
    for ((&c, p), n) in crow.iter().zip(cp.iter_mut()).zip(cn.iter_mut()) {
        *p = feature_pos::<UIO>(c).min(p.saturating_add(1));
        *n = feature_neg(c).min(n.saturating_add(1));
    }
}

/// One thread's share of the signed ESDF: rows `r0..r1` of the x-major class grid `cls` (`ny` cells a
/// row), the policy (`uio`: unknown is an obstacle), the resolution and the domain diagonal.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Part<'a> {
    pub(crate) cls: &'a [u8],
    pub(crate) ny: usize,
    pub(crate) r0: usize,
    pub(crate) r1: usize,
    pub(crate) uio: bool,
    pub(crate) res: f64,
    pub(crate) diag: f32,
}

/// The signed ESDF (metres) of the rows of `p` into `out` (those rows): pass 1 along x for the part's
/// rows (a forward and a backward sweep over contiguous rows of both sides, vectorised over y, started
/// from carry rows swept over the classes outside the part), then per row pass 2 of each side that has
/// a query cell in it, and the signed metres.
#[inline(always)]
pub(crate) fn esdf_part(p: Part, part: &mut EsdfPart, out: &mut [f32]) {
    if p.uio {
        esdf_part_policy::<true>(p, part, out)
    } else {
        esdf_part_policy::<false>(p, part, out)
    }
}

#[inline(always)]
fn esdf_part_policy<const UIO: bool>(p: Part, part: &mut EsdfPart, out: &mut [f32]) {
    let Part {
        cls,
        ny,
        r0,
        r1,
        res,
        diag,
        ..
    } = p;
    let nx = cls.len().checked_div(ny).unwrap_or(0);
    let r1 = r1.min(nx);
    if r0 >= r1 || out.len() < (r1 - r0) * ny {
        return;
    }
    let rows = r1 - r0;
    let cells = (rows + 2) * ny;
    let EsdfPart {
        g_pos,
        g_neg,
        d_pos,
        d_neg,
        stack,
    } = part;
    g_pos.resize(cells, FAR);
    g_neg.resize(cells, FAR);
    d_pos.resize(ny + LANES, NO_FEATURE);
    d_neg.resize(ny + LANES, NO_FEATURE);
    let (gp, gn) = (&mut g_pos[..cells], &mut g_neg[..cells]);
    // carry rows: row 0 is the distance from row r0 − 1 to the nearest feature in rows < r0, row
    // rows + 1 the distance from row r1 to the nearest feature in rows ≥ r1 (FAR where there is none)
    let last = (rows + 1) * ny;
    for row in [0, last] {
        gp[row..row + ny].fill(FAR);
        gn[row..row + ny].fill(FAR);
    }
    for crow in cls[..r0 * ny].chunks_exact(ny) {
        carry_step::<UIO>(crow, &mut gp[..ny], &mut gn[..ny]);
    }
    for crow in cls[r1 * ny..nx * ny].chunks_exact(ny).rev() {
        carry_step::<UIO>(crow, &mut gp[last..], &mut gn[last..]);
    }
    // forward sweep over the part's rows (row i + 1 of g is grid row r0 + i)
    for (i, crow) in cls[r0 * ny..r1 * ny].chunks_exact(ny).enumerate() {
        let (a, b) = gp.split_at_mut((i + 1) * ny);
        let (an, bn) = gn.split_at_mut((i + 1) * ny);
        sweep_step::<UIO>(
            crow,
            &a[i * ny..],
            &an[i * ny..],
            &mut b[..ny],
            &mut bn[..ny],
        );
    }
    // backward sweep
    for i in (1..=rows).rev() {
        let (a, b) = gp.split_at_mut((i + 1) * ny);
        let (an, bn) = gn.split_at_mut((i + 1) * ny);
        for (c, &nx_) in a[i * ny..].iter_mut().zip(&b[..ny]) {
            *c = (*c).min(nx_.saturating_add(1));
        }
        for (c, &nx_) in an[i * ny..].iter_mut().zip(&bn[..ny]) {
            *c = (*c).min(nx_.saturating_add(1));
        }
    }
    // pass 2 row by row into the two row buffers, then the signed metres of the row
    let free = CellClass::Free as u8;
    for (i, (crow, orow)) in cls[r0 * ny..r1 * ny]
        .chunks_exact(ny)
        .zip(out.chunks_exact_mut(ny))
        .enumerate()
    {
        let grow_p = &gp[(i + 1) * ny..(i + 2) * ny];
        let grow_n = &gn[(i + 1) * ny..(i + 2) * ny];
        let n_free = crow.iter().map(|&c| (c == free) as usize).sum::<usize>();
        // a side with no query cell in this row needs no envelope (its buffer is then never selected)
        if n_free > 0 {
            lower_envelope::<u16, false>(grow_p, d_pos, stack);
        }
        if n_free < ny {
            lower_envelope::<u16, false>(grow_n, d_neg, stack);
        }
        // the squared distance of each cell to the other side, into d_pos (selects as bit masks, so
        // that the loop vectorises)
        let (dp, dn) = (&mut d_pos[..ny], &d_neg[..ny]);
        for ((((e, &en), &c), &sp), &sn) in dp.iter_mut().zip(dn).zip(crow).zip(grow_p).zip(grow_n)
        {
            let m32 = ((c == free) as u32).wrapping_neg();
            let m16 = m32 as u16;
            let s = (sp & m16) | (sn & !m16);
            let own = (s as u32 * s as u32) | ((s == FAR) as u32).wrapping_neg();
            *e = ((*e & m32) | (en & !m32)).min(own);
        }
        for ((o, &c), &d) in orow.iter_mut().zip(crow).zip(d_pos.iter()) {
            let mag = if d == NO_FEATURE {
                diag
            } else {
                ((d as f64).sqrt() * res) as f32
            };
            *o = if c == free { mag } else { -mag };
        }
    }
}
