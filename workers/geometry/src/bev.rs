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
//! O(pixels + polar bins in the field of view + cells).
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
    Ok(visibility_with(pm, leveling, bev, params, &mut scratch.vis))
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

/// ⌊f⌋ for 0 ≤ f < 2²², with float and integer-lane operations only (vectorises, unlike `as`).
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

pub(crate) fn visibility_with(
    pm: &PointMap,
    leveling: &Leveling,
    bev: &BevParams,
    params: &VisibilityParams,
    s: &mut VisScratch,
) -> Visibility {
    let spec = bev.grid;
    s.lut.build(spec);
    let (n_b, n_r) = (s.lut.n_b, s.lut.n_r);
    let row = n_r + 1;
    if s.diff.len() != n_b * row {
        s.diff.clear();
        s.diff.resize(n_b * row, 0);
        s.near.clear();
        s.near.resize(n_b, f32::INFINITY);
    }
    s.hits.clear();
    s.hits.resize(spec.len(), 0);

    let tf = Transform::new(leveling);
    let h = tf.h;
    let (zmin, zmax) = (bev.z_min, bev.z_max);
    let top = params.free_below.unwrap_or(zmin).max(0.0);
    let (x0, y0, inv_res) = (spec.origin_x, spec.origin_y, 1.0 / spec.resolution);
    let (nx, ny) = (spec.nx, spec.ny);
    let (beta0, inv_dbeta, inv_dr) = (s.lut.beta0, s.lut.inv_dbeta, s.lut.inv_dr);
    let (mut b_lo, mut b_hi) = (usize::MAX, 0usize);
    let mut n_obstacle_points = 0usize;
    let pts = pm.points();
    let mask = pm.mask();
    let diff = &mut s.diff[..];
    let near = &mut s.near[..];
    let hits = &mut s.hits[..];

    // Phase A computes, branch-free over a chunk (so it vectorises), each point's obstacle cell, bearing
    // bin, free interval and `near` candidate; phase B scatters them.
    const CHUNK: usize = 256;
    let mut px = [0f32; CHUNK];
    let mut py = [0f32; CHUNK];
    let mut pz = [0f32; CHUNK];
    let mut okf = [0f32; CHUNK];
    // phase A outputs, all f32 so the loop vectorises (negative = none)
    let mut ofx = [0f32; CHUNK];
    let mut ofy = [0f32; CHUNK];
    let mut fbin = [0f32; CHUNK];
    let mut fr0 = [0f32; CHUNK];
    let mut fr1 = [0f32; CHUNK];
    let mut fnear = [0f32; CHUNK];
    let (nx_f, ny_f, n_b_f) = (nx as f32, ny as f32, n_b as f32);
    let n_r_last_f = (n_r - 1) as f32;
    let r_cap = n_r as f32 + 1.0;
    let h_le_top = h <= top;
    let mut start = 0;
    while start < pts.len() {
        let end = (start + CHUNK).min(pts.len());
        let len = end - start;
        // deinterleave; invalid points become (0, 0, 0) and are masked out below
        for (k, p) in pts[start..end].iter().enumerate() {
            let finite = crate::plane::all_finite(p);
            okf[k] = if finite { 1.0 } else { 0.0 };
            px[k] = if finite { p[0] } else { 0.0 };
            py[k] = if finite { p[1] } else { 0.0 };
            pz[k] = if finite { p[2] } else { 0.0 };
        }
        if let Some(m) = mask {
            for (o, &mv) in okf[..len].iter_mut().zip(&m[start..end]) {
                if mv == 0 {
                    *o = 0.0;
                }
            }
        }
        for k in 0..CHUNK {
            let [x, y, z] = tf.apply([px[k], py[k], pz[k]]);
            let valid = okf[k] > 0.5;
            // occupancy
            let fx = (x - x0) * inv_res;
            let fy = (y - y0) * inv_res;
            let in_grid = (fx >= 0.0) & (fy >= 0.0) & (fx < nx_f) & (fy < ny_f);
            let obstacle = valid & in_grid & (z >= zmin) & (z <= zmax);
            ofx[k] = if obstacle { fx } else { -1.0 };
            ofy[k] = fy;
            // visibility
            let rho = (x * x + y * y).sqrt();
            let bf = (fast_atan2(y, x) - beta0) * inv_dbeta;
            let in_fan = valid & (rho > 1e-6) & (bf >= 0.0) & (bf < n_b_f);
            fbin[k] = if in_fan { bf } else { -1.0 };
            let frees = (z < top) | h_le_top;
            let s_enter = if h_le_top {
                0.0
            } else {
                rho * (h - top) / (h - z)
            };
            let s_end = if z > top {
                rho * (top - h) / (z - h) // leaves the band on its way up (h ≤ top here)
            } else if z < 0.0 {
                rho * h / (h - z) // crosses the floor before the point
            } else {
                rho // ends on the floor (end bin seen) or on an obstacle (end bin excluded)
            };
            // bins as floats: r1 excludes the end bin of an obstacle point (⌊x⌋ − 1 = ⌊x − 1⌋)
            let r0f = (s_enter * inv_dr).clamp(0.0, r_cap);
            let excl = if (z >= zmin) & (z <= top) { 1.0 } else { 0.0 };
            let r1f = ((s_end * inv_dr).clamp(0.0, r_cap) - excl).min(n_r_last_f);
            let has = frees & (r1f >= 0.0) & (r0f <= n_r_last_f);
            fr0[k] = if has { r0f } else { -1.0 };
            fr1[k] = r1f;
            fnear[k] = if frees { s_enter } else { rho };
        }
        for k in 0..len {
            if ofx[k] >= 0.0 {
                hits[floor_u32(ofx[k]) as usize * ny + floor_u32(ofy[k]) as usize] += 1;
                n_obstacle_points += 1;
            }
            if fbin[k] < 0.0 {
                continue;
            }
            let b = (floor_u32(fbin[k]) as usize).min(n_b - 1);
            b_lo = b_lo.min(b);
            b_hi = b_hi.max(b);
            if fr0[k] >= 0.0 {
                let (r0, r1) = (floor_u32(fr0[k]) as usize, floor_u32(fr1[k]) as usize);
                if r0 <= r1 {
                    let base = b * row;
                    diff[base + r0] += 1;
                    diff[base + r1 + 1] -= 1;
                }
            }
            if fnear[k] < near[b] {
                near[b] = fnear[k];
            }
        }
        start = end;
    }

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
    for (c, out) in classes.data.iter_mut().enumerate() {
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
        *out = class as u8;
    }

    // restore the all-zero / all-infinite invariants
    if b_lo <= b_hi {
        diff[b_lo * row..(b_hi + 1) * row].fill(0);
        near[b_lo..=b_hi].fill(f32::INFINITY);
    }
    Visibility {
        classes,
        counts,
        n_obstacle_points,
    }
}
