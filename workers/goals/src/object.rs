//! Object goals: a detection box → the ground waypoint in front of the object's near side.

use vega_geometry::{CellClass, ClassGrid, Esdf, Leveling, PointMap};

use crate::{AnchorMethod, DropReason, GoalKind, GoalScratch, GoalSet, ObjectAnchor, ObjectGoalParams, class_at};

/// One robot-frame point of a box: horizontal range, bearing and position.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct ObjPoint {
    pub range: f32,
    pub bearing: f32,
    pub x: f32,
    pub y: f32,
}

/// Pixel rectangle `[u0, u1] × [v0, v1]` (inclusive) examined for a box, and the stride.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct PixelWindow {
    pub u0: usize,
    pub u1: usize,
    pub v0: usize,
    pub v1: usize,
    pub stride: usize,
}

/// The pixels whose centres lie in the box shrunk by `shrink` of its size on each side, clipped to the
/// image. A box too small to hold a pixel centre after shrinking uses the pixel under its centre.
pub(crate) fn pixel_window(
    bbox: [f32; 4],
    width: usize,
    height: usize,
    shrink: f32,
    max_samples: usize,
) -> Option<PixelWindow> {
    if width == 0 || height == 0 || bbox.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let (w, h) = (width as f64, height as f64);
    let x1 = (bbox[0] as f64).max(0.0);
    let y1 = (bbox[1] as f64).max(0.0);
    let x2 = (bbox[2] as f64).min(w);
    let y2 = (bbox[3] as f64).min(h);
    if !(x2 > x1 && y2 > y1) {
        return None;
    }
    let s = if shrink.is_finite() { (shrink as f64).clamp(0.0, 0.45) } else { 0.0 };
    let (sx, sy) = (s * (x2 - x1), s * (y2 - y1));
    let axis = |lo: f64, hi: f64, n: usize| -> (usize, usize) {
        let a = (lo - 0.5).ceil().max(0.0);
        let b = (hi - 0.5).floor().min(n as f64 - 1.0);
        if a <= b {
            (a as usize, b as usize)
        } else {
            let c = ((lo + hi) * 0.5).floor().clamp(0.0, n as f64 - 1.0) as usize;
            (c, c)
        }
    };
    let (u0, u1) = axis(x1 + sx, x2 - sx, width);
    let (v0, v1) = axis(y1 + sy, y2 - sy, height);
    let n = (u1 - u0 + 1) * (v1 - v0 + 1);
    let max_samples = max_samples.max(1);
    let mut stride = 1usize;
    while n.div_ceil(stride * stride) > max_samples {
        stride += 1;
    }
    Some(PixelWindow { u0, u1, v0, v1, stride })
}

/// Linear-interpolated percentile `p ∈ [0, 1]` of an ascending slice (numpy's default); `None` if empty.
pub(crate) fn percentile_sorted(sorted: &[f32], p: f32) -> Option<f32> {
    if sorted.is_empty() {
        return None;
    }
    let p = if p.is_finite() { p.clamp(0.0, 1.0) as f64 } else { 0.5 };
    let pos = p * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    let t = pos - lo as f64;
    Some((sorted[lo] as f64 * (1.0 - t) + sorted[hi] as f64 * t) as f32)
}

/// Median of `values` (sorted in place).
pub(crate) fn median_in_place(values: &mut [f32]) -> Option<f32> {
    values.sort_unstable_by(f32::total_cmp);
    percentile_sorted(values, 0.5)
}

/// The index range of the kept depth cluster in `points` sorted by range: clusters are split at range
/// gaps larger than `gap`; the first holding at least `min_size` points wins (the largest if none does,
/// the first of equals), cut at `max_extent` behind its nearest point.
pub(crate) fn near_cluster(points: &[ObjPoint], gap: f32, min_size: usize, max_extent: f32) -> (usize, usize) {
    let n = points.len();
    if n == 0 {
        return (0, 0);
    }
    let gap = if gap.is_finite() && gap > 0.0 { gap } else { f32::INFINITY };
    let mut best: Option<(usize, usize)> = None;
    let mut start = 0usize;
    let mut chosen = None;
    for i in 1..=n {
        if i == n || points[i].range - points[i - 1].range > gap {
            let size = i - start;
            if size >= min_size {
                chosen = Some((start, i));
                break;
            }
            if best.is_none_or(|(a, b)| size > b - a) {
                best = Some((start, i));
            }
            start = i;
        }
    }
    let (a, mut b) = chosen.or(best).unwrap_or((0, n));
    if max_extent.is_finite() && max_extent > 0.0 {
        let limit = points[a].range + max_extent;
        while b > a + 1 && points[b - 1].range > limit {
            b -= 1;
        }
    }
    (a, b)
}

/// Intersection over union of two boxes `[x1, y1, x2, y2]`.
pub(crate) fn iou(a: [f32; 4], b: [f32; 4]) -> f32 {
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = iw * ih;
    let area = |r: [f32; 4]| (r[2] - r[0]).max(0.0) * (r[3] - r[1]).max(0.0);
    let union = area(a) + area(b) - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

fn same_label(a: &str, b: &str) -> bool {
    a.trim().eq_ignore_ascii_case(b.trim())
}

/// Whether a waypoint cell is observed free with at least `min_clearance` of ESDF.
fn acceptable(classes: &ClassGrid, esdf: &Esdf, ix: usize, iy: usize, min_clearance: f32) -> bool {
    let i = classes.spec.index(ix, iy);
    classes.data[i] == CellClass::Free as u8 && esdf.data[i] >= min_clearance
}

/// Moves `wp` to the nearest acceptable cell centre within `snap_radius` (itself if its cell is
/// acceptable). Returns the waypoint and the distance moved, or the drop reason.
pub(crate) fn snap_to_free(
    classes: &ClassGrid,
    esdf: &Esdf,
    wp: [f32; 2],
    min_clearance: f32,
    snap_radius: f32,
) -> Result<([f32; 2], f32), DropReason> {
    let spec = classes.spec;
    let Some((ix, iy, class)) = class_at(classes, wp[0], wp[1]) else {
        return Err(DropReason::OutsideDomain { x: wp[0], y: wp[1] });
    };
    if acceptable(classes, esdf, ix, iy, min_clearance) {
        return Ok((wp, 0.0));
    }
    let radius = if snap_radius.is_finite() { snap_radius.max(0.0) } else { 0.0 };
    let reach = (radius / spec.resolution).ceil() as usize + 1;
    let mut best: Option<(f32, [f32; 2])> = None;
    for jx in ix.saturating_sub(reach)..=ix.saturating_add(reach).min(spec.nx - 1) {
        for jy in iy.saturating_sub(reach)..=iy.saturating_add(reach).min(spec.ny - 1) {
            if !acceptable(classes, esdf, jx, jy, min_clearance) {
                continue;
            }
            let c = spec.cell_centre(jx, jy);
            let d = ((c[0] - wp[0]) as f64).hypot((c[1] - wp[1]) as f64) as f32;
            if d <= radius && best.is_none_or(|(bd, _)| d < bd) {
                best = Some((d, c));
            }
        }
    }
    match best {
        Some((d, c)) => Ok((c, d)),
        None => Err(DropReason::NotReachable { x: wp[0], y: wp[1], class, snap_radius: radius }),
    }
}

/// Anchors one detection; on success the waypoint and the anchor record (its `goal_index` is set by the
/// caller).
#[allow(clippy::too_many_arguments)]
pub(crate) fn anchor_object(
    pm: &PointMap,
    leveling: &Leveling,
    classes: &ClassGrid,
    esdf: &Esdf,
    label: &str,
    bbox: [f32; 4],
    set: &GoalSet,
    p: &ObjectGoalParams,
    scratch: &mut GoalScratch,
) -> Result<([f32; 2], ObjectAnchor), DropReason> {
    let n_objects = set.goals.iter().filter(|g| g.kind == GoalKind::Object).count();
    if n_objects >= p.max_goals {
        return Err(DropReason::GoalLimit { max: p.max_goals });
    }
    let win = pixel_window(bbox, pm.width(), pm.height(), p.box_shrink, p.max_box_samples)
        .ok_or(DropReason::InvalidBox)?;

    // Gather the box's valid points in the robot frame: object points and floor points.
    let points = &mut scratch.points;
    let floor = &mut scratch.floor;
    points.clear();
    floor.clear();
    let mut n_valid = 0usize;
    for v in (win.v0..=win.v1).step_by(win.stride) {
        for u in (win.u0..=win.u1).step_by(win.stride) {
            let Some(pc) = pm.get(v * pm.width() + u) else { continue };
            let q = leveling.to_robot(pc);
            if !(q[0].is_finite() && q[1].is_finite() && q[2].is_finite()) {
                continue;
            }
            n_valid += 1;
            if q[2] < p.z_floor {
                floor.push([q[0], q[1]]);
                continue;
            }
            if q[2] > p.z_max {
                continue;
            }
            let range = ((q[0] as f64).hypot(q[1] as f64)) as f32;
            if !(range > 1e-3) {
                continue;
            }
            let bearing = (q[1] as f64).atan2(q[0] as f64) as f32;
            points.push(ObjPoint { range, bearing, x: q[0], y: q[1] });
        }
    }
    if n_valid == 0 {
        return Err(DropReason::NoValidPoints);
    }
    let min_points = p.min_object_points.max(1);

    let (near_point, waypoint, centre, bearing, near_range, n_object_points, method) = if points.len() >= min_points {
        points.sort_unstable_by(|a, b| {
            a.range.total_cmp(&b.range).then(a.bearing.total_cmp(&b.bearing)).then(a.x.total_cmp(&b.x))
        });
        let frac = if p.min_cluster_fraction.is_finite() { p.min_cluster_fraction.clamp(0.0, 1.0) } else { 0.0 };
        let min_size = min_points.max((frac as f64 * points.len() as f64).ceil() as usize);
        let (a, b) = near_cluster(points, p.cluster_gap, min_size, p.max_depth_extent);
        let cluster = &points[a..b];
        let values = &mut scratch.values;
        values.clear();
        values.extend(cluster.iter().map(|q| q.range));
        let near_range = percentile_sorted(values, p.near_percentile).unwrap_or(cluster[0].range);
        values.clear();
        values.extend(cluster.iter().map(|q| q.bearing));
        let bearing = median_in_place(values).unwrap_or(0.0);
        values.clear();
        values.extend(cluster.iter().map(|q| q.x));
        let cx = median_in_place(values).unwrap_or(0.0);
        values.clear();
        values.extend(cluster.iter().map(|q| q.y));
        let cy = median_in_place(values).unwrap_or(0.0);
        let (s, c) = (bearing as f64).sin_cos();
        let near = [(near_range as f64 * c) as f32, (near_range as f64 * s) as f32];
        let standoff = p.standoff() as f64;
        let goal_range = near_range as f64 - standoff;
        let wp = [(goal_range * c) as f32, (goal_range * s) as f32];
        if !(goal_range >= p.min_distance as f64) {
            return Err(DropReason::TooClose { distance: goal_range as f32, min: p.min_distance });
        }
        (near, wp, [cx, cy], bearing, near_range, cluster.len(), AnchorMethod::NearSide)
    } else if p.flat_object_fallback && floor.len() >= min_points {
        let values = &mut scratch.values;
        values.clear();
        values.extend(floor.iter().map(|q| q[0]));
        let mx = median_in_place(values).unwrap_or(0.0);
        values.clear();
        values.extend(floor.iter().map(|q| q[1]));
        let my = median_in_place(values).unwrap_or(0.0);
        let m = [mx, my];
        let bearing = (my as f64).atan2(mx as f64) as f32;
        let range = (mx as f64).hypot(my as f64) as f32;
        (m, m, m, bearing, range, floor.len(), AnchorMethod::Floor)
    } else {
        return Err(DropReason::TooFewPoints { n: points.len(), min: min_points });
    };

    if classes.spec.cell_of(waypoint[0], waypoint[1]).is_none() {
        return Err(DropReason::OutsideDomain { x: waypoint[0], y: waypoint[1] });
    }
    let (waypoint, snap_distance) = snap_to_free(classes, esdf, waypoint, p.min_clearance, p.snap_radius)?;
    let distance = (waypoint[0] as f64).hypot(waypoint[1] as f64) as f32;
    if !(distance >= p.min_distance) {
        return Err(DropReason::TooClose { distance, min: p.min_distance });
    }
    for g in set.goals.iter().filter(|g| g.kind == GoalKind::Object) {
        let (Some(other_label), Some(other_box)) = (g.label.as_deref(), g.bbox) else { continue };
        if !same_label(label, other_label) {
            continue;
        }
        let d = ((g.waypoint[0] - waypoint[0]) as f64).hypot((g.waypoint[1] - waypoint[1]) as f64);
        if d < p.duplicate_distance as f64 || iou(bbox, other_box) >= p.duplicate_iou {
            return Err(DropReason::Duplicate { of: g.index });
        }
    }
    Ok((
        waypoint,
        ObjectAnchor {
            goal_index: 0,
            method,
            centre,
            near_point,
            bearing,
            near_range,
            n_box_points: n_valid,
            n_object_points,
            snap_distance,
        },
    ))
}
