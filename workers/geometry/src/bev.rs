//! BEV occupancy and visibility, in one pass over the points.
//!
//! **Occupancy.** A valid point moved into the robot frame is an obstacle point when
//! `z_min ≤ z ≤ z_max` and its (x, y) lies in the grid (𝒫_obs of the paper); a cell with at least
//! `min_points_per_cell` obstacle points is occupied.
//!
//! **Visibility.** The ray from the camera `(0, 0, h)` to a point frees the cells it passes over while it
//! is at or below the *free height* (default `z_min`, see [`VisibilityParams::free_below`]) and above the
//! floor: if a grounded obstacle of height ≥ z_min stood there, the ray would have hit it. Along the
//! horizontal range `s ∈ [0, ρ]` the ray's height is `h + (z − h)·s/ρ`, so that part is one interval
//! `[s_enter, s_end]`: it ends at the point for a floor point (`z < z_min`, end included), just before the
//! point for an obstacle point (end excluded), where the ray leaves the band for a point above it, or
//! where it crosses the floor for a point below the floor.
//!
//! Instead of marching every ray through the grid, each interval is added to a difference array on a
//! polar grid around the robot (bearing bins of `res / r_max` rad, so a bin is at most one cell wide at
//! the far corner of the grid; range bins of `res / 2`); one prefix sum per bearing gives coverage, and
//! each Cartesian cell reads the polar bin of its centre through a lookup table cached per grid. Cost:
//! O(pixels + polar bins in the field of view + cells). The per-point work is split in two: phase A
//! computes, branch-free over a chunk of points (so it vectorises; `simd.rs` dispatches it), each point's
//! obstacle cell, difference-array updates and bearing bin as indices, with "none" pointing at one dummy
//! slot past the end of each array; phase B scatters them without a branch. Every output is an integer
//! count or a minimum, so the order of the points does not matter: `process_frame` passes the valid
//! points the plane fit already gathered.
//!
//! **Blind spot.** Per bearing reached by at least one ray, `near` is the smallest range at which a ray
//! of that bearing starts observing (its `s_enter`, or its end point if it frees nothing). With
//! [`BlindSpot::AssumeFree`] the cells of that bearing closer than `near` (the floor hidden under the
//! lowest ray) are free; with [`BlindSpot::Unknown`] they stay unknown. Cells within
//! `footprint_radius` of the origin are free in both modes. Occupied overrides everything.

use crate::{
    BevParams, BlindSpot, CellClass, CellCounts, ClassGrid, GeometryParams, GeometryReject,
    GeometryScratch, Grid, GridSpec, Leveling, PointMap, VisibilityParams,
};

/// Obstacle-point counts per cell.
#[derive(Clone, Debug, PartialEq)]
pub struct BevOccupancy {
    /// Obstacle points per cell.
    pub hits: Grid<u32>,
    /// |𝒫_obs|: obstacle points inside the grid.
    pub n_obstacle_points: usize,
}

impl BevOccupancy {
    /// Whether cell `(ix, iy)` holds at least `min_points` obstacle points.
    pub fn is_occupied(&self, ix: usize, iy: usize, min_points: u32) -> bool {
        self.hits.at(ix, iy) >= min_points.max(1)
    }
}

/// Visibility classes of a frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Visibility {
    pub classes: ClassGrid,
    pub counts: CellCounts,
    pub n_obstacle_points: usize,
}

/// Rasterises the obstacle points of `pm` (camera frame) into `params.grid`.
pub fn bev_occupancy(pm: &PointMap, leveling: &Leveling, params: &BevParams) -> BevOccupancy {
    let spec = params.grid;
    let mut hits = Grid::filled(spec, 0u32);
    let mut n_obstacle_points = 0;
    if spec.is_empty() {
        return BevOccupancy {
            hits,
            n_obstacle_points,
        };
    }
    let tf = Transform::new(leveling);
    let (zmin, zmax) = (params.z_min, params.z_max);
    for i in 0..pm.len() {
        let Some(p) = pm.get(i) else { continue };
        let [x, y, z] = tf.apply(p);
        if z >= zmin
            && z <= zmax
            && let Some((ix, iy)) = spec.cell_of(x, y)
        {
            hits.data[spec.index(ix, iy)] += 1;
            n_obstacle_points += 1;
        }
    }
    BevOccupancy {
        hits,
        n_obstacle_points,
    }
}

/// Free / occupied / unknown classes of the BEV grid of `pm` seen from the camera of `leveling`.
pub fn visibility(
    pm: &PointMap,
    leveling: &Leveling,
    bev: &BevParams,
    params: &VisibilityParams,
    scratch: &mut GeometryScratch,
) -> Result<Visibility, GeometryReject> {
    GeometryParams {
        bev: *bev,
        visibility: *params,
        ..GeometryParams::default()
    }
    .validate()?;
    if !(leveling.camera_height.is_finite()
        && leveling.rotation.iter().flatten().all(|v| v.is_finite()))
    {
        return Err(GeometryReject::InvalidParams {
            what: "leveling must be finite",
        });
    }
    crate::plane::gather_valid(pm, &mut scratch.plane);
    Ok(visibility_with(
        scratch.plane.valid(),
        leveling,
        bev,
        params,
        &mut scratch.vis,
    ))
}

/// Largest number of polar bins (64 MiB of counters); beyond it the bearing bins are coarsened.
const MAX_POLAR_BINS: usize = 1 << 24;
/// Largest number of range bins per bearing.
const MAX_RANGE_BINS: usize = 1 << 16;

/// The polar grid and the cell → polar-bin table of one `GridSpec`.
#[derive(Debug, Default)]
struct PolarLut {
    spec: Option<GridSpec>,
    beta0: f32,
    inv_dbeta: f32,
    n_b: usize,
    inv_dr: f32,
    n_r: usize,
    /// Per cell: bearing bin, range bin, centre range.
    cell_b: Vec<u32>,
    cell_r: Vec<u32>,
    cell_rho: Vec<f32>,
}

impl PolarLut {
    fn build(&mut self, spec: GridSpec) {
        if self.spec == Some(spec) {
            return;
        }
        let res = spec.resolution as f64;
        let (x0, y0) = (spec.origin_x as f64, spec.origin_y as f64);
        let (x1, y1) = (x0 + spec.nx as f64 * res, y0 + spec.ny as f64 * res);
        let r_max = [(x0, y0), (x0, y1), (x1, y0), (x1, y1)]
            .iter()
            .map(|&(x, y)| x.hypot(y))
            .fold(res, f64::max);
        let (mut bmin, mut bmax) = (f64::INFINITY, f64::NEG_INFINITY);
        for ix in 0..spec.nx {
            for iy in 0..spec.ny {
                let (cx, cy) = (x0 + (ix as f64 + 0.5) * res, y0 + (iy as f64 + 0.5) * res);
                let b = cy.atan2(cx);
                bmin = bmin.min(b);
                bmax = bmax.max(b);
            }
        }
        // range bins of res/2, coarsened for grids far from the robot so there are at most 2^16 of them
        let dr = (res / 2.0).max(r_max / MAX_RANGE_BINS as f64);
        let n_r = (r_max / dr).ceil() as usize + 2;
        let mut dbeta = res / r_max;
        let mut n_b = ((bmax - bmin) / dbeta).floor() as usize + 1;
        if n_b * (n_r + 1) > MAX_POLAR_BINS {
            n_b = (MAX_POLAR_BINS / (n_r + 1)).max(1);
            dbeta = ((bmax - bmin) / n_b as f64).max(1e-9) * 1.000_001;
        }
        self.beta0 = bmin as f32;
        self.inv_dbeta = (1.0 / dbeta) as f32;
        self.n_b = n_b;
        self.inv_dr = (1.0 / dr) as f32;
        self.n_r = n_r;
        self.cell_b.clear();
        self.cell_r.clear();
        self.cell_rho.clear();
        for ix in 0..spec.nx {
            for iy in 0..spec.ny {
                let (cx, cy) = (x0 + (ix as f64 + 0.5) * res, y0 + (iy as f64 + 0.5) * res);
                let rho = cx.hypot(cy);
                let b = (((cy.atan2(cx) - bmin) / dbeta).floor() as usize).min(n_b - 1);
                let r = ((rho / dr).floor() as usize).min(n_r - 1);
                self.cell_b.push(b as u32);
                self.cell_r.push(r as u32);
                self.cell_rho.push(rho as f32);
            }
        }
        self.spec = Some(spec);
    }
}

/// Working memory of [`visibility`].
#[derive(Debug, Default)]
pub(crate) struct VisScratch {
    lut: PolarLut,
    /// `n_b × (n_r + 1)` difference array / coverage counts; all zero between calls.
    diff: Vec<i32>,
    /// Per bearing: the nearest range at which a ray starts observing; +∞ between calls.
    near: Vec<f32>,
    hits: Vec<u32>,
    /// The second half's accumulators when the points are split over two threads (same invariants).
    diff2: Vec<i32>,
    near2: Vec<f32>,
    hits2: Vec<u32>,
}

/// Frames with at least this many valid points accumulate visibility on two threads (`rayon::join` over
/// the two halves of the points, each into its own arrays, then summed / minimised: integer counts and
/// minima, so the result is bit-identical to one thread) when the current rayon pool has two or more.
pub const VIS_PARALLEL_MIN_POINTS: usize = 32 * 1024;

/// The scatter targets of [`accumulate`]: the index of each array's last slot is its dummy.
struct Accum<'a> {
    diff: &'a mut [i32],
    near: &'a mut [f32],
    hits: &'a mut [u32],
}

/// Phase A (vectorised, per chunk) and phase B (the scatter) of `(xs, ys, zs)` into `acc`; returns the
/// number of obstacle points.
fn accumulate(k: &Kernel, (xs, ys, zs): (&[f32], &[f32], &[f32]), acc: Accum<'_>) -> usize {
    let Accum { diff, near, hits } = acc;
    let (dummy_diff, dummy_b, dummy_hit) = (diff.len() - 1, near.len() - 1, hits.len() - 1);
    let mut out = PhaseA::default();
    let mut n_obstacle_points = 0usize;
    for ((cx, cy), cz) in xs.chunks(CHUNK).zip(ys.chunks(CHUNK)).zip(zs.chunks(CHUNK)) {
        let len = cx.len().min(CHUNK);
        n_obstacle_points += crate::simd::vis_phase_a(k, cx, cy, cz, &mut out) as usize;
        // phase B: scatter (every index is in range or the dummy slot)
        for i in 0..len {
            let h = (out.hit[i] as usize).min(dummy_hit);
            hits[h] += 1;
            let (a0, a1) = (
                (out.d0[i] as usize).min(dummy_diff),
                (out.d1[i] as usize).min(dummy_diff),
            );
            diff[a0] += 1;
            diff[a1] -= 1;
            let b = (out.bin[i] as usize).min(dummy_b);
            near[b] = near[b].min(out.near[i]);
        }
    }
    n_obstacle_points
}

/// The camera → robot transform in f32.
#[derive(Clone, Copy)]
struct Transform {
    r: [[f32; 3]; 3],
    h: f32,
}

impl Transform {
    fn new(l: &Leveling) -> Self {
        let mut r = [[0f32; 3]; 3];
        for (ri, li) in r.iter_mut().zip(&l.rotation) {
            for (a, b) in ri.iter_mut().zip(li) {
                *a = *b as f32;
            }
        }
        Self {
            r,
            h: l.translation[2] as f32,
        }
    }

    #[inline(always)]
    fn apply(&self, p: [f32; 3]) -> [f32; 3] {
        let r = &self.r;
        [
            r[0][0] * p[0] + r[0][1] * p[1] + r[0][2] * p[2],
            r[1][0] * p[0] + r[1][1] * p[1] + r[1][2] * p[2],
            r[2][0] * p[0] + r[2][1] * p[1] + r[2][2] * p[2] + self.h,
        ]
    }
}

/// ⌊f⌋ for 0 ≤ f < 2²², with float and integer-lane operations only (vectorises, unlike `as`); any
/// other input gives an unspecified value (callers select it away).
#[inline(always)]
fn floor_u32(f: f32) -> u32 {
    const MAGIC: f32 = 8_388_608.0; // 2^23: adding it rounds to the nearest integer
    let t = f + MAGIC;
    let rounded = t - MAGIC;
    (t.to_bits() & 0x007F_FFFF).wrapping_sub((rounded > f) as u32)
}

/// atan2 with |error| < 2e-5 rad (a degree-11 odd minimax polynomial on [0, 1] plus octant folding);
/// bearing bins are ≥ 200× wider.
#[inline(always)]
pub(crate) fn fast_atan2(y: f32, x: f32) -> f32 {
    let (ax, ay) = (x.abs(), y.abs());
    let mx = ax.max(ay);
    let mn = ax.min(ay);
    let a = if mx > 0.0 { mn / mx } else { 0.0 };
    let s = a * a;
    let mut r = a
        * (0.999_977_26
            + s * (-0.332_623_47
                + s * (0.193_543_46
                    + s * (-0.116_432_87 + s * (0.052_653_32 + s * -0.011_721_2)))));
    if ay > ax {
        r = std::f32::consts::FRAC_PI_2 - r;
    }
    if x < 0.0 {
        r = std::f32::consts::PI - r;
    }
    if y < 0.0 { -r } else { r }
}

/// Visibility of the valid points `(xs, ys, zs)` (camera frame; every point finite, as
/// [`crate::plane::gather_valid`] leaves them). The order of the points does not matter: every output is
/// an integer count or a minimum.
pub(crate) fn visibility_with(
    (xs, ys, zs): (&[f32], &[f32], &[f32]),
    leveling: &Leveling,
    bev: &BevParams,
    params: &VisibilityParams,
    s: &mut VisScratch,
) -> Visibility {
    let spec = bev.grid;
    s.lut.build(spec);
    let (n_b, n_r) = (s.lut.n_b, s.lut.n_r);
    let row = n_r + 1;
    // one slot past each array takes the updates of points that have none (branch-free scatter)
    let (dummy_diff, dummy_b, dummy_hit) = (n_b * row, n_b, spec.len());
    if s.diff.len() != dummy_diff + 1 {
        s.diff.clear();
        s.diff.resize(dummy_diff + 1, 0);
        s.near.clear();
        s.near.resize(dummy_b + 1, f32::INFINITY);
    }
    s.hits.clear();
    s.hits.resize(dummy_hit + 1, 0);
    let n = xs.len().min(ys.len()).min(zs.len());
    let parallel = n >= VIS_PARALLEL_MIN_POINTS && rayon::current_num_threads() >= 2;
    if parallel && s.diff2.len() != dummy_diff + 1 {
        s.diff2.clear();
        s.diff2.resize(dummy_diff + 1, 0);
        s.near2.clear();
        s.near2.resize(dummy_b + 1, f32::INFINITY);
    }
    if parallel && s.hits2.len() != dummy_hit + 1 {
        s.hits2.clear();
        s.hits2.resize(dummy_hit + 1, 0);
    }

    let k = Kernel::new(leveling, bev, params, &s.lut);
    let (xs, ys, zs) = (&xs[..n], &ys[..n], &zs[..n]);
    let diff = &mut s.diff[..dummy_diff + 1];
    let near = &mut s.near[..dummy_b + 1];
    let hits = &mut s.hits[..dummy_hit + 1];
    let n_obstacle_points = if parallel {
        // halves on chunk boundaries, so each half's chunks are the one-thread run's chunks
        let mid = (n / 2).div_ceil(CHUNK) * CHUNK;
        let (diff2, near2, hits2) = (&mut s.diff2[..], &mut s.near2[..], &mut s.hits2[..]);
        let (n0, n1) = rayon::join(
            || accumulate(&k, (&xs[..mid], &ys[..mid], &zs[..mid]), Accum { diff: &mut *diff, near: &mut *near, hits: &mut *hits }),
            || accumulate(&k, (&xs[mid..], &ys[mid..], &zs[mid..]), Accum { diff: &mut *diff2, near: &mut *near2, hits: &mut *hits2 }),
        );
        // merge, restoring the second half's all-zero / all-infinite invariants as it goes
        for (a, b) in diff.iter_mut().zip(diff2.iter_mut()) {
            *a += std::mem::take(b);
        }
        for (a, b) in near.iter_mut().zip(near2.iter_mut()) {
            *a = a.min(std::mem::replace(b, f32::INFINITY));
        }
        for (a, b) in hits.iter_mut().zip(hits2.iter_mut()) {
            *a += std::mem::take(b);
        }
        n0 + n1
    } else {
        accumulate(&k, (xs, ys, zs), Accum { diff: &mut *diff, near: &mut *near, hits: &mut *hits })
    };
    // the bearings reached are those whose `near` became finite (every ray in the fan sets it)
    let b_lo = near[..dummy_b]
        .iter()
        .position(|v| v.is_finite())
        .unwrap_or(usize::MAX);
    let b_hi = near[..dummy_b]
        .iter()
        .rposition(|v| v.is_finite())
        .unwrap_or(0);

    // coverage counts per bearing in the window of bearings hit
    if b_lo <= b_hi {
        for b in b_lo..=b_hi {
            let r = &mut diff[b * row..(b + 1) * row];
            let mut c = 0i32;
            for v in r.iter_mut() {
                c += *v;
                *v = c;
            }
        }
    }

    let mut classes = Grid {
        spec,
        data: vec![CellClass::Unknown as u8; spec.len()],
    };
    let mut counts = CellCounts::default();
    let assume_free = params.blind_spot == BlindSpot::AssumeFree;
    let foot = params.footprint_radius;
    let minpts = bev.min_points_per_cell.max(1);
    for (c, cell) in classes.data.iter_mut().enumerate() {
        let class = if hits[c] >= minpts {
            CellClass::Occupied
        } else {
            let b = s.lut.cell_b[c] as usize;
            let rho = s.lut.cell_rho[c];
            let seen = b >= b_lo
                && b <= b_hi
                && (diff[b * row + s.lut.cell_r[c] as usize] > 0 || (assume_free && rho < near[b]));
            if seen || rho <= foot {
                CellClass::Free
            } else {
                CellClass::Unknown
            }
        };
        match class {
            CellClass::Free => counts.free += 1,
            CellClass::Occupied => counts.occupied += 1,
            CellClass::Unknown => counts.unknown += 1,
        }
        *cell = class as u8;
    }

    // restore the all-zero / all-infinite invariants (the dummy slots too)
    if b_lo <= b_hi {
        diff[b_lo * row..(b_hi + 1) * row].fill(0);
        near[b_lo..=b_hi].fill(f32::INFINITY);
    }
    diff[dummy_diff] = 0;
    near[dummy_b] = f32::INFINITY;
    Visibility {
        classes,
        counts,
        n_obstacle_points,
    }
}

/// Points per phase-A chunk.
pub(crate) const CHUNK: usize = 256;

/// Per-point outputs of phase A: the obstacle cell, the two difference-array updates, the bearing bin
/// and its `near` candidate; the index past the end of an array (the dummy slot) means "none".
pub(crate) struct PhaseA {
    pub(crate) hit: [u32; CHUNK],
    pub(crate) d0: [u32; CHUNK],
    pub(crate) d1: [u32; CHUNK],
    pub(crate) bin: [u32; CHUNK],
    pub(crate) near: [f32; CHUNK],
}

impl Default for PhaseA {
    fn default() -> Self {
        Self {
            hit: [0; CHUNK],
            d0: [0; CHUNK],
            d1: [0; CHUNK],
            bin: [0; CHUNK],
            near: [0.0; CHUNK],
        }
    }
}

/// The constants of phase A.
#[derive(Clone, Copy)]
pub(crate) struct Kernel {
    tf: Transform,
    x0: f32,
    y0: f32,
    inv_res: f32,
    nx_f: f32,
    ny_f: f32,
    ny: u32,
    zmin: f32,
    zmax: f32,
    top: f32,
    beta0: f32,
    inv_dbeta: f32,
    n_b_f: f32,
    n_b_last: u32,
    inv_dr: f32,
    r_cap: f32,
    n_r_last_f: f32,
    row: u32,
    dummy_hit: u32,
    dummy_diff: u32,
    dummy_b: u32,
}

impl Kernel {
    fn new(
        leveling: &Leveling,
        bev: &BevParams,
        params: &VisibilityParams,
        lut: &PolarLut,
    ) -> Self {
        let spec = bev.grid;
        let (n_b, n_r) = (lut.n_b, lut.n_r);
        Self {
            tf: Transform::new(leveling),
            x0: spec.origin_x,
            y0: spec.origin_y,
            inv_res: 1.0 / spec.resolution,
            nx_f: spec.nx as f32,
            ny_f: spec.ny as f32,
            ny: spec.ny as u32,
            zmin: bev.z_min,
            zmax: bev.z_max,
            top: params.free_below.unwrap_or(bev.z_min).max(0.0),
            beta0: lut.beta0,
            inv_dbeta: lut.inv_dbeta,
            n_b_f: n_b as f32,
            n_b_last: (n_b - 1) as u32,
            inv_dr: lut.inv_dr,
            r_cap: n_r as f32 + 1.0,
            n_r_last_f: (n_r - 1) as f32,
            row: (n_r + 1) as u32,
            dummy_hit: spec.len() as u32,
            dummy_diff: (n_b * (n_r + 1)) as u32,
            dummy_b: n_b as u32,
        }
    }
}

/// Phase A over one chunk of at most [`CHUNK`] points, branch-free per point so it vectorises: fills
/// `out[..len]` and returns the number of obstacle points. Each quantity is computed the same way in every lane, so the result does
/// not depend on the vector width it is compiled for.
#[inline(always)]
pub(crate) fn phase_a(k: &Kernel, xs: &[f32], ys: &[f32], zs: &[f32], out: &mut PhaseA) -> u32 {
    let len = xs.len().min(ys.len()).min(zs.len()).min(CHUNK);
    let (xs, ys, zs) = (&xs[..len], &ys[..len], &zs[..len]);
    let Kernel {
        tf,
        x0,
        y0,
        inv_res,
        nx_f,
        ny_f,
        ny,
        zmin,
        zmax,
        top,
        beta0,
        inv_dbeta,
        n_b_f,
        n_b_last,
        inv_dr,
        r_cap,
        n_r_last_f,
        row,
        dummy_hit,
        dummy_diff,
        dummy_b,
    } = *k;
    let h = tf.h;
    let h_le_top = h <= top;
    let (hit, d0, d1, bin, near) = (
        &mut out.hit[..len],
        &mut out.d0[..len],
        &mut out.d1[..len],
        &mut out.bin[..len],
        &mut out.near[..len],
    );
    let mut n_obs = 0u32;
    for i in 0..len {
        let [x, y, z] = tf.apply([xs[i], ys[i], zs[i]]);
        // occupancy
        let fx = (x - x0) * inv_res;
        let fy = (y - y0) * inv_res;
        let in_grid = (fx >= 0.0) & (fy >= 0.0) & (fx < nx_f) & (fy < ny_f);
        let obstacle = in_grid & (z >= zmin) & (z <= zmax);
        let cell = floor_u32(fx).wrapping_mul(ny).wrapping_add(floor_u32(fy));
        hit[i] = if obstacle { cell } else { dummy_hit };
        n_obs += obstacle as u32;
        // visibility
        let rho = (x * x + y * y).sqrt();
        let bf = (fast_atan2(y, x) - beta0) * inv_dbeta;
        let in_fan = (rho > 1e-6) & (bf >= 0.0) & (bf < n_b_f);
        let b = floor_u32(bf).min(n_b_last);
        let frees = (z < top) | h_le_top;
        // the ray's height is h + (z − h)·s/ρ: one reciprocal gives where it crosses `top` and the floor
        let inv = rho / (h - z);
        let s_enter = if h_le_top { 0.0 } else { (h - top) * inv };
        let s_end = if z > top {
            (h - top) * inv // leaves the band on its way up (h ≤ top here)
        } else if z < 0.0 {
            h * inv // crosses the floor before the point
        } else {
            rho // ends on the floor (end bin seen) or on an obstacle (end bin excluded)
        };
        // bins as floats: r1 excludes the end bin of an obstacle point (⌊x⌋ − 1 = ⌊x − 1⌋)
        let r0f = (s_enter * inv_dr).max(0.0).min(r_cap);
        let excl = if (z >= zmin) & (z <= top) { 1.0 } else { 0.0 };
        let r1f = ((s_end * inv_dr).max(0.0).min(r_cap) - excl).min(n_r_last_f);
        let (r0, r1) = (floor_u32(r0f), floor_u32(r1f));
        let has = in_fan & frees & (r1f >= 0.0) & (r0f <= n_r_last_f) & (r0 <= r1);
        let base = b.wrapping_mul(row);
        d0[i] = if has {
            base.wrapping_add(r0)
        } else {
            dummy_diff
        };
        d1[i] = if has {
            base.wrapping_add(r1).wrapping_add(1)
        } else {
            dummy_diff
        };
        bin[i] = if in_fan { b } else { dummy_b };
        near[i] = if frees { s_enter } else { rho };
    }
    n_obs
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::LevelParams;
    use crate::bench::Scene;

    /// The dispatched phase A (AVX2 where the CPU has it) gives the same bits as the portable one, on
    /// a rendered scene's points and on awkward ones (at the camera, above it, far, on bin edges).
    #[test]
    fn dispatched_phase_a_equals_the_portable_one() {
        let scene = Scene::random_indoor(2);
        let (pts, _) = scene.render(160, 120, 2);
        let leveling = crate::level(&scene.ground_plane(), &LevelParams::default()).unwrap();
        let mut pts: Vec<[f32; 3]> = pts
            .into_iter()
            .filter(|p| p.iter().all(|v| v.is_finite()))
            .collect();
        pts.extend([
            [0.0, 0.0, 0.0],
            [0.0, -3.0, 0.5],
            [1e6, 1e6, 1e6],
            [0.0, 0.0, 1e-7],
            [-2.5, 0.1, 0.0],
        ]);
        for (bev, vis) in [
            (BevParams::default(), VisibilityParams::default()),
            (
                BevParams {
                    z_min: 2.0,
                    z_max: 3.0,
                    ..BevParams::default()
                },
                VisibilityParams {
                    free_below: Some(1.6),
                    ..VisibilityParams::default()
                },
            ),
        ] {
            let mut lut = PolarLut::default();
            lut.build(bev.grid);
            let k = Kernel::new(&leveling, &bev, &vis, &lut);
            for chunk in pts.chunks(CHUNK) {
                let xs: Vec<f32> = chunk.iter().map(|p| p[0]).collect();
                let ys: Vec<f32> = chunk.iter().map(|p| p[1]).collect();
                let zs: Vec<f32> = chunk.iter().map(|p| p[2]).collect();
                let (mut a, mut b) = (PhaseA::default(), PhaseA::default());
                let na = crate::simd::vis_phase_a(&k, &xs, &ys, &zs, &mut a);
                let nb = phase_a(&k, &xs, &ys, &zs, &mut b);
                let m = chunk.len();
                assert_eq!(na, nb);
                assert_eq!(a.hit[..m], b.hit[..m]);
                assert_eq!(a.d0[..m], b.d0[..m]);
                assert_eq!(a.d1[..m], b.d1[..m]);
                assert_eq!(a.bin[..m], b.bin[..m]);
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&a.near[..m]), bits(&b.near[..m]));
            }
        }
    }
}
