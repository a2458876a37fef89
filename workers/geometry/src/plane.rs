//! Ground plane: RANSAC over floor-shaped hypotheses, then least-squares refinement on the full map.
//!
//! Each 3-point hypothesis is oriented toward the camera (offset > 0) and scored on a seeded subsample of
//! the valid points: `inliers` within the threshold and `below`, the points clearly on the far side. A
//! hypothesis is *floor-like* when its normal is within `max_tilt_deg` of the camera's up axis (−y), the
//! camera height lies in range, it holds enough points and few points lie below it. The last condition is
//! what makes the lowest plane win: a table top or a step with the real floor visible around it has that
//! floor below it. Among floor-like hypotheses the most inliers win; the winner is refined by
//! least squares (smallest eigenvector of the inliers' covariance) over the full map, `refine_iterations`
//! times. The refined plane must still be floor-like, and its inliers must concentrate near it
//! ([`crate::FLOOR_MIN_CORE_FRACTION`]): a tilted plane slicing through people and walls near the
//! bottom of the image can out-vote a small, far floor that RANSAC never sampled, and is recognised by
//! residuals that fill the threshold band evenly.

use crate::rng::Stream;
use crate::{GeometryParams, GeometryReject, GeometryScratch, GroundPlane, PointMap, RansacParams};
use nalgebra::{Matrix3, SymmetricEigen};

/// Valid points as structure-of-arrays, and the scoring subsample.
#[derive(Debug, Default)]
pub(crate) struct PlaneScratch {
    xs: Vec<f32>,
    ys: Vec<f32>,
    zs: Vec<f32>,
    sx: Vec<f32>,
    sy: Vec<f32>,
    sz: Vec<f32>,
    pub(crate) n_valid: usize,
}

const TAG_SUBSAMPLE: u64 = 1;
const TAG_HYPOTHESES: u64 = 2;
/// Least-squares passes on the subsample before the full-map refinement.
const SUBSAMPLE_REFINE_PASSES: usize = 4;

/// Fits the floor plane of `pm` (camera frame). Same inputs and `seed` ⇒ the same plane.
pub fn fit_ground_plane(
    pm: &PointMap,
    params: &RansacParams,
    seed: u64,
    scratch: &mut GeometryScratch,
) -> Result<GroundPlane, GeometryReject> {
    GeometryParams {
        ransac: *params,
        ..GeometryParams::default()
    }
    .validate()?;
    fit_ground_plane_with(pm, params, seed, &mut scratch.plane)
}

#[derive(Clone, Copy, Debug)]
struct Hypothesis {
    n: [f64; 3],
    d: f64,
    inliers: usize,
    below: usize,
}

impl Hypothesis {
    fn tilt_deg(&self) -> f64 {
        (-self.n[1]).clamp(-1.0, 1.0).acos().to_degrees()
    }
}

fn geometry_ok(n: &[f64; 3], d: f64, p: &RansacParams) -> bool {
    -n[1] >= p.max_tilt_deg.to_radians().cos()
        && d >= p.min_camera_height
        && d <= p.max_camera_height
}

pub(crate) fn fit_ground_plane_with(
    pm: &PointMap,
    params: &RansacParams,
    seed: u64,
    s: &mut PlaneScratch,
) -> Result<GroundPlane, GeometryReject> {
    gather_valid(pm, s);
    let n_valid = s.n_valid;
    let min_valid = params.min_valid_points.max(3);
    if n_valid < min_valid {
        return Err(GeometryReject::TooFewValidPoints { n_valid, min_valid });
    }
    draw_subsample(params.subsample, seed, s);
    let m = s.sx.len();
    let needed = ((params.min_inlier_fraction * m as f64).ceil() as usize).max(3);
    let max_below = (params.max_below_fraction * m as f64).floor() as usize;

    let mut rng = Stream::new(seed, TAG_HYPOTHESES);
    // Local triples: within a window of the row-major valid-point order, i.e. a band of nearby image rows.
    let window = (n_valid / 12).max(32).min(n_valid);
    let mut best_any: Option<Hypothesis> = None;
    let mut best_ok: Option<Hypothesis> = None;
    for it in 0..params.iterations {
        let (i, j, k) = if it % 2 == 0 {
            (rng.below(n_valid), rng.below(n_valid), rng.below(n_valid))
        } else {
            let i = rng.below(n_valid);
            let lo = i.saturating_sub(window / 2).min(n_valid - window);
            (i, lo + rng.below(window), lo + rng.below(window))
        };
        let Some((n, d)) = plane_through(s.point(i), s.point(j), s.point(k)) else {
            continue;
        };
        let ok_geometry = geometry_ok(&n, d, params);
        if !ok_geometry && best_ok.is_some() {
            continue; // cannot win and the diagnosis is no longer needed
        }
        // Once a floor-like best exists, only a floor-like hypothesis with more inliers can matter
        // (the best of any kind is only reported when no floor-like one exists): scoring stops as soon
        // as the remaining points cannot lift it above the best. Counts are exact either way.
        let cap = if ok_geometry {
            best_ok.map(|b| b.inliers)
        } else {
            None
        };
        let Some((inliers, below)) = score_bounded(
            (&s.sx, &s.sy, &s.sz),
            &n,
            d,
            params.inlier_threshold,
            params.below_margin,
            cap,
        ) else {
            continue;
        };
        let h = Hypothesis {
            n,
            d,
            inliers,
            below,
        };
        if best_any.is_none_or(|b| inliers > b.inliers) {
            best_any = Some(h);
        }
        if ok_geometry
            && inliers >= needed
            && below <= max_below
            && best_ok.is_none_or(|b| inliers > b.inliers)
        {
            best_ok = Some(h);
        }
    }

    let Some(best) = best_ok else {
        return Err(match best_any {
            Some(b) if b.inliers >= needed => not_floor(&b, params, m, max_below),
            b => GeometryReject::NoPlane {
                best_inliers: b.map_or(0, |b| b.inliers),
                n_scored: m,
                needed,
            },
        });
    };

    // Refinement: least squares over the inliers. First a few cheap passes on the subsample polish the
    // 3-point hypothesis, then `refine_iterations` passes over the full map. After each pass the band
    // shrinks to 3× the RMS residual of the new fit (within [thr/4, thr]), so points of objects standing on
    // the floor (a wall's foot, box bottoms) within the RANSAC threshold stop tilting the fit.
    let (mut n, mut d) = (best.n, best.d);
    let thr = params.inlier_threshold;
    let mut band = thr;
    let sample = (&s.sx[..], &s.sy[..], &s.sz[..]);
    let full = s.valid();
    let passes = std::iter::repeat_n(sample, SUBSAMPLE_REFINE_PASSES)
        .chain(std::iter::repeat_n(full, params.refine_iterations));
    for (xs, ys, zs) in passes {
        let mom = crate::simd::moments(xs, ys, zs, &n, d, band);
        match mom.refit(&n) {
            Some((n2, d2, lambda_min)) => {
                (n, d) = (n2, d2);
                band = (3.0 * lambda_min.max(0.0).sqrt()).clamp(thr / 4.0, thr);
            }
            None => break,
        }
    }
    let (xs, ys, zs) = s.valid();
    let fin = crate::simd::inlier_residuals(xs, ys, zs, &n, d, thr);
    let tilt_deg = (-n[1]).clamp(-1.0, 1.0).acos().to_degrees();
    let inlier_ratio = fin.count as f64 / n_valid as f64;
    if !geometry_ok(&n, d, params) {
        return Err(GeometryReject::NotFloorLike {
            why: "the refined plane left the floor's tilt or camera-height range",
            tilt_deg,
            camera_height: d,
            inlier_ratio,
        });
    }
    let needed_full = params.min_inliers.max(3);
    if fin.count < needed_full {
        return Err(GeometryReject::NoPlane {
            best_inliers: fin.count,
            n_scored: n_valid,
            needed: needed_full,
        });
    }
    // A real surface concentrates its inliers near the plane; a plane cutting through structure (a
    // tilted slice through people and walls) has residuals spread evenly over the band, half of them
    // in its outer half.
    let core_fraction = fin.core as f64 / fin.count as f64;
    if core_fraction < crate::FLOOR_MIN_CORE_FRACTION {
        return Err(GeometryReject::NotFloorLike {
            why: "its inliers spread evenly over the threshold band (a plane cutting through \
                  structure, not a surface)",
            tilt_deg,
            camera_height: d,
            inlier_ratio,
        });
    }
    Ok(GroundPlane {
        normal: n,
        offset: d,
        n_inliers: fin.count,
        inlier_ratio,
        rms_residual: (fin.sum_r2 / fin.count as f64).sqrt(),
    })
}

fn not_floor(b: &Hypothesis, p: &RansacParams, m: usize, max_below: usize) -> GeometryReject {
    let why = if -b.n[1] < p.max_tilt_deg.to_radians().cos() {
        if b.n[1] > 0.0 && b.tilt_deg() > 180.0 - p.max_tilt_deg {
            "it lies above the camera (a ceiling)"
        } else {
            "its normal is too far from the camera's up axis (a wall?)"
        }
    } else if b.d < p.min_camera_height || b.d > p.max_camera_height {
        "the camera height above it is out of range"
    } else if b.below > max_below {
        "too many points lie below it (a table top?)"
    } else {
        "no floor-like plane has enough support"
    };
    GeometryReject::NotFloorLike {
        why,
        tilt_deg: b.tilt_deg(),
        camera_height: b.d,
        inlier_ratio: b.inliers as f64 / m as f64,
    }
}

impl PlaneScratch {
    #[inline]
    fn point(&self, i: usize) -> [f64; 3] {
        [self.xs[i] as f64, self.ys[i] as f64, self.zs[i] as f64]
    }

    /// The valid points of the last gathered map, as (x, y, z) slices.
    #[inline]
    pub(crate) fn valid(&self) -> (&[f32], &[f32], &[f32]) {
        let n = self
            .n_valid
            .min(self.xs.len())
            .min(self.ys.len())
            .min(self.zs.len());
        (&self.xs[..n], &self.ys[..n], &self.zs[..n])
    }
}

/// Compacts the valid points into the SoA arrays, branch-free (each point is written, the cursor only
/// advances past valid ones). The arrays keep `len + 1` slots between calls (only the first `n_valid`
/// are meaningful), so a frame of an already-seen size writes them without clearing them first.
pub(crate) fn gather_valid(pm: &PointMap, s: &mut PlaneScratch) {
    let pts = pm.points();
    let n = pts.len();
    for v in [&mut s.xs, &mut s.ys, &mut s.zs] {
        if v.len() != n + 1 {
            v.clear();
            v.resize(n + 1, 0.0);
        }
    }
    // slices of exactly n + 1 and a cursor clamped to n: the compiler drops the bounds checks
    let (xs, ys, zs) = (&mut s.xs[..n + 1], &mut s.ys[..n + 1], &mut s.zs[..n + 1]);
    // sixteen points per step where the CPU has AVX-512 (the same floats in the same order)
    if let Some(k) = crate::simd::gather_avx512(pts, pm.mask(), xs, ys, zs, 0) {
        s.n_valid = k;
        return;
    }
    let mut k = 0usize;
    let mut ok = [0u8; GATHER_CHUNK];
    for (c, chunk) in pts.chunks(GATHER_CHUNK).enumerate() {
        // validity of a chunk in one vectorisable pass, then the scalar compaction
        let m = chunk.len().min(GATHER_CHUNK);
        let mask = pm
            .mask()
            .map(|mk| &mk[c * GATHER_CHUNK..c * GATHER_CHUNK + m]);
        crate::simd::validity(chunk, mask, &mut ok[..m]);
        for (p, &v) in chunk.iter().zip(&ok[..m]) {
            let c = k.min(n);
            xs[c] = p[0];
            ys[c] = p[1];
            zs[c] = p[2];
            k = c + v as usize;
        }
    }
    s.n_valid = k;
}

/// Points per validity pass of [`gather_valid`].
const GATHER_CHUNK: usize = 512;

/// `ok[i]` = 1 where point `i` is valid (all coordinates finite, mask non-zero if there is a mask),
/// else 0. Branch-free so it vectorises.
#[inline(always)]
pub(crate) fn validity(pts: &[[f32; 3]], mask: Option<&[u8]>, ok: &mut [u8]) {
    match mask {
        Some(mask) => {
            for ((o, p), &m) in ok.iter_mut().zip(pts).zip(mask) {
                *o = ((m != 0) & all_finite(p)) as u8;
            }
        }
        None => {
            for (o, p) in ok.iter_mut().zip(pts) {
                *o = all_finite(p) as u8;
            }
        }
    }
}

/// Whether all three coordinates are finite: `x − x` is 0 for finite `x` and NaN otherwise.
#[inline(always)]
#[allow(clippy::eq_op)] // x − x is the point: NaN for non-finite x
pub(crate) fn all_finite(p: &[f32; 3]) -> bool {
    (p[0] - p[0]) + (p[1] - p[1]) + (p[2] - p[2]) == 0.0
}

fn draw_subsample(size: usize, seed: u64, s: &mut PlaneScratch) {
    s.sx.clear();
    s.sy.clear();
    s.sz.clear();
    let n = s.n_valid;
    if n <= size {
        s.sx.extend_from_slice(&s.xs[..n]);
        s.sy.extend_from_slice(&s.ys[..n]);
        s.sz.extend_from_slice(&s.zs[..n]);
        return;
    }
    let mut rng = Stream::new(seed, TAG_SUBSAMPLE);
    for _ in 0..size {
        let i = rng.below(n);
        s.sx.push(s.xs[i]);
        s.sy.push(s.ys[i]);
        s.sz.push(s.zs[i]);
    }
}

/// The plane through three points with its normal toward the origin (offset ≥ 0), or `None` when the
/// points are (nearly) collinear.
fn plane_through(a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> Option<([f64; 3], f64)> {
    let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
    let n = [
        u[1] * v[2] - u[2] * v[1],
        u[2] * v[0] - u[0] * v[2],
        u[0] * v[1] - u[1] * v[0],
    ];
    let norm = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
    let lu = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
    let lv = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    // sin of the angle at `a` ≥ 0.01 and a non-vanishing triangle
    if !(norm > 1e-12 && norm >= 1e-2 * lu * lv) {
        return None;
    }
    let mut n = [n[0] / norm, n[1] / norm, n[2] / norm];
    let mut d = -(n[0] * a[0] + n[1] * a[1] + n[2] * a[2]);
    if d < 0.0 {
        n = [-n[0], -n[1], -n[2]];
        d = -d;
    }
    d.is_finite().then_some((n, d))
}

/// [`score`] in blocks of 256 points; `None` as soon as even all the remaining points would not give
/// more than `cap` inliers.
pub(crate) fn score_bounded(
    (xs, ys, zs): (&[f32], &[f32], &[f32]),
    n: &[f64; 3],
    d: f64,
    thr: f64,
    margin: f64,
    cap: Option<usize>,
) -> Option<(usize, usize)> {
    const BLOCK: usize = 256;
    let Some(cap) = cap else {
        return Some(crate::simd::score(xs, ys, zs, n, d, thr, margin));
    };
    let len = xs.len().min(ys.len()).min(zs.len());
    let (mut inl, mut below, mut left) = (0usize, 0usize, len);
    for ((bx, by), bz) in xs[..len]
        .chunks(BLOCK)
        .zip(ys[..len].chunks(BLOCK))
        .zip(zs[..len].chunks(BLOCK))
    {
        let (i, b) = crate::simd::score(bx, by, bz, n, d, thr, margin);
        inl += i;
        below += b;
        left -= bx.len();
        if inl + left <= cap {
            return None;
        }
    }
    Some((inl, below))
}

/// (inliers, clearly-below) counts of plane `(n, d)` over the subsample; branch-free in 8 lanes so it
/// vectorises.
#[inline(always)]
pub(crate) fn score(
    xs: &[f32],
    ys: &[f32],
    zs: &[f32],
    n: &[f64; 3],
    d: f64,
    thr: f64,
    margin: f64,
) -> (usize, usize) {
    let (nx, ny, nz, d) = (n[0] as f32, n[1] as f32, n[2] as f32, d as f32);
    let (thr, margin) = (thr as f32, -(margin as f32));
    let mut inl = [0u32; 8];
    let mut below = [0u32; 8];
    let len = xs.len().min(ys.len()).min(zs.len());
    let ((cx, tx), (cy, ty), (cz, tz)) = (
        xs[..len].as_chunks::<8>(),
        ys[..len].as_chunks::<8>(),
        zs[..len].as_chunks::<8>(),
    );
    for ((x, y), z) in cx.iter().zip(cy).zip(cz) {
        for l in 0..8 {
            let r = nx * x[l] + ny * y[l] + nz * z[l] + d;
            inl[l] += (r.abs() < thr) as u32;
            below[l] += (r < margin) as u32;
        }
    }
    let (mut ti, mut tb) = (
        inl.iter().map(|&v| v as usize).sum::<usize>(),
        below.iter().map(|&v| v as usize).sum::<usize>(),
    );
    for ((&x, &y), &z) in tx.iter().zip(ty).zip(tz) {
        let r = nx * x + ny * y + nz * z + d;
        ti += (r.abs() < thr) as usize;
        tb += (r < margin) as usize;
    }
    (ti, tb)
}

/// First and second moments of the inliers of a plane, relative to a reference point near them.
#[derive(Debug, Default)]
pub(crate) struct Moments {
    count: usize,
    reference: [f64; 3],
    /// Σ q, with q = p − reference
    s1: [f64; 3],
    /// Σ q qᵀ (xx, xy, xz, yy, yz, zz)
    s2: [f64; 6],
    /// Σ r² (residuals to the plane the moments were gathered for)
    sum_r2: f64,
    /// Inliers within half the threshold (only counted by `block_sums::<false>`).
    core: usize,
}

impl Moments {
    /// The least-squares plane of the inliers, its normal on the side of `prev`, or `None` when
    /// degenerate.
    fn refit(&self, prev: &[f64; 3]) -> Option<([f64; 3], f64, f64)> {
        if self.count < 3 {
            return None;
        }
        let k = self.count as f64;
        let m = [self.s1[0] / k, self.s1[1] / k, self.s1[2] / k];
        let c = |a: usize, i: usize, j: usize| self.s2[a] / k - m[i] * m[j];
        let cov = Matrix3::new(
            c(0, 0, 0),
            c(1, 0, 1),
            c(2, 0, 2),
            c(1, 0, 1),
            c(3, 1, 1),
            c(4, 1, 2),
            c(2, 0, 2),
            c(4, 1, 2),
            c(5, 2, 2),
        );
        if !cov.iter().all(|v| v.is_finite()) {
            return None;
        }
        let eig = SymmetricEigen::try_new(cov, 1e-14, 10_000)?;
        let mut imin = 0;
        for i in 1..3 {
            if eig.eigenvalues[i] < eig.eigenvalues[imin] {
                imin = i;
            }
        }
        let v = eig.eigenvectors.column(imin);
        let norm = v.norm();
        if !(norm > 0.0 && norm.is_finite()) {
            return None;
        }
        let mut n = [v[0] / norm, v[1] / norm, v[2] / norm];
        if n[0] * prev[0] + n[1] * prev[1] + n[2] * prev[2] < 0.0 {
            n = [-n[0], -n[1], -n[2]];
        }
        let centroid = [
            self.reference[0] + m[0],
            self.reference[1] + m[1],
            self.reference[2] + m[2],
        ];
        let d = -(n[0] * centroid[0] + n[1] * centroid[1] + n[2] * centroid[2]);
        d.is_finite().then_some((n, d, eig.eigenvalues[imin]))
    }
}

/// Moments of all points within `thr` of plane `(n, d)`, relative to the camera's foot on the plane (so
/// values stay small). Each sum is accumulated in 8 f32 lanes (point `i` of a block goes to lane `i mod
/// 8`, so the loop vectorises) and flushed into f64 every block of 512 points. `FULL = false` gives only
/// the inlier counts and Σ r² (the same lanes, so the same bits) and leaves `s1` and `s2` zero.
#[inline(always)]
pub(crate) fn block_sums<const FULL: bool>(
    xs: &[f32],
    ys: &[f32],
    zs: &[f32],
    n: &[f64; 3],
    d: f64,
    thr: f64,
) -> Moments {
    const B: usize = 512;
    const L: usize = 8;
    let reference = [-d * n[0], -d * n[1], -d * n[2]];
    let (nx, ny, nz) = (n[0] as f32, n[1] as f32, n[2] as f32);
    let (rx, ry, rz) = (
        reference[0] as f32,
        reference[1] as f32,
        reference[2] as f32,
    );
    let thr = thr as f32;
    let mut out = Moments {
        reference,
        ..Moments::default()
    };
    let len = xs.len().min(ys.len()).min(zs.len());
    let (xs, ys, zs) = (&xs[..len], &ys[..len], &zs[..len]);
    let flush = |a: &[f32; L]| a.iter().map(|&v| v as f64).sum::<f64>();
    let plane = [nx, ny, nz, rx, ry, rz, thr];
    for ((bx, by), bz) in xs.chunks(B).zip(ys.chunks(B)).zip(zs.chunks(B)) {
        let mut acc = Lanes::default();
        let ((cx, tx), (cy, ty), (cz, tz)) = (
            bx.as_chunks::<L>(),
            by.as_chunks::<L>(),
            bz.as_chunks::<L>(),
        );
        for ((x, y), z) in cx.iter().zip(cy).zip(cz) {
            acc.add::<FULL>(&plane, x, y, z, L);
        }
        if !tx.is_empty() {
            // the short tail, zero-padded; the padding lanes are masked out
            let pad = |t: &[f32]| {
                let mut a = [0f32; L];
                let m = t.len().min(L);
                a[..m].copy_from_slice(&t[..m]);
                a
            };
            acc.add::<FULL>(&plane, &pad(tx), &pad(ty), &pad(tz), tx.len());
        }
        let Lanes {
            cnt,
            core,
            r2,
            s1x,
            s1y,
            s1z,
            xx,
            xy,
            xz,
            yy,
            yz,
            zz,
        } = acc;
        out.count += cnt.iter().map(|&c| c as usize).sum::<usize>();
        out.core += core.iter().map(|&c| c as usize).sum::<usize>();
        out.sum_r2 += flush(&r2);
        if FULL {
            out.s1[0] += flush(&s1x);
            out.s1[1] += flush(&s1y);
            out.s1[2] += flush(&s1z);
            out.s2[0] += flush(&xx);
            out.s2[1] += flush(&xy);
            out.s2[2] += flush(&xz);
            out.s2[3] += flush(&yy);
            out.s2[4] += flush(&yz);
            out.s2[5] += flush(&zz);
        }
    }
    out
}

/// The per-lane sums of one block of [`block_sums`].
#[derive(Default)]
struct Lanes {
    cnt: [u32; 8],
    core: [u32; 8],
    r2: [f32; 8],
    s1x: [f32; 8],
    s1y: [f32; 8],
    s1z: [f32; 8],
    xx: [f32; 8],
    xy: [f32; 8],
    xz: [f32; 8],
    yy: [f32; 8],
    yz: [f32; 8],
    zz: [f32; 8],
}

impl Lanes {
    /// Adds 8 points (the first `m` of them; `plane` = normal, reference point, threshold) lane-wise.
    #[inline(always)]
    fn add<const FULL: bool>(
        &mut self,
        plane: &[f32; 7],
        cx: &[f32; 8],
        cy: &[f32; 8],
        cz: &[f32; 8],
        m: usize,
    ) {
        let [nx, ny, nz, rx, ry, rz, thr] = *plane;
        for l in 0..8 {
            let (x, y, z) = (cx[l] - rx, cy[l] - ry, cz[l] - rz);
            let r = nx * x + ny * y + nz * z;
            let inl = (r.abs() < thr) & (l < m);
            let (wx, wy, wz, wr) = if inl {
                (x, y, z, r)
            } else {
                (0.0, 0.0, 0.0, 0.0)
            };
            self.cnt[l] += inl as u32;
            if !FULL {
                self.core[l] += ((r.abs() < 0.5 * thr) & (l < m)) as u32;
            }
            self.r2[l] += wr * r;
            if FULL {
                self.s1x[l] += wx;
                self.s1y[l] += wy;
                self.s1z[l] += wz;
                self.xx[l] += wx * x;
                self.xy[l] += wx * y;
                self.xz[l] += wx * z;
                self.yy[l] += wy * y;
                self.yz[l] += wy * z;
                self.zz[l] += wz * z;
            }
        }
    }
}
