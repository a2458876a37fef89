//! Free-space goals: seeded samples of observed free cells with room for the robot, spread out.

use vega_geometry::{CellClass, ClassGrid, Esdf};

use crate::rng::{goal_hash, uniform_index};
use crate::{FreeSpaceInfo, FreeSpaceParams, maps_consistent};

/// Samples up to `requested` free-space waypoints (cell centres) given the goals already placed.
///
/// Candidates are the cells that are observed free, have ESDF ≥ `min_clearance` (cell value and bilinear
/// lookup at the centre), and whose centre is
/// within `[min_distance, max_distance]` of the robot. Try `k` (0, 1, …) draws candidate
/// `uniform_index(goal_hash(seed, frame_id, k), n)`. Each goal is the draw farthest from every goal so far
/// among `tries_per_goal` consecutive draws (Mitchell's best-candidate sampling, which spreads goals far
/// better than plain rejection); it is kept when that distance is at least the current spacing. When even
/// the best draw is too close, the free space is full at that spacing: the spacing halves, never below
/// `min_spacing_floor`, and sampling stops once the floor is full. At most `2 · tries_per_goal · requested`
/// draws are made.
#[allow(clippy::too_many_arguments)]
pub fn sample_free_space_goals(
    classes: &ClassGrid,
    esdf: &Esdf,
    existing: &[[f32; 2]],
    requested: usize,
    params: &FreeSpaceParams,
    seed: u64,
    frame_id: u64,
) -> (Vec<[f32; 2]>, FreeSpaceInfo) {
    let mut candidates = Vec::new();
    sample_into(classes, esdf, existing, requested, params, seed, frame_id, &mut candidates)
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn sample_into(
    classes: &ClassGrid,
    esdf: &Esdf,
    existing: &[[f32; 2]],
    requested: usize,
    params: &FreeSpaceParams,
    seed: u64,
    frame_id: u64,
    candidates: &mut Vec<u32>,
) -> (Vec<[f32; 2]>, FreeSpaceInfo) {
    let mut info = FreeSpaceInfo { requested, ..FreeSpaceInfo::default() };
    let mut placed: Vec<[f32; 2]> = Vec::with_capacity(requested);
    if requested == 0 || !maps_consistent(classes, esdf) {
        return (placed, info);
    }
    let spec = classes.spec;
    let (dmin, dmax) = (params.min_distance as f64, params.max_distance as f64);
    candidates.clear();
    for ix in 0..spec.nx {
        for iy in 0..spec.ny {
            let i = spec.index(ix, iy);
            if classes.data[i] != CellClass::Free as u8 || !(esdf.data[i] >= params.min_clearance) {
                continue;
            }
            let c = spec.cell_centre(ix, iy);
            let d = (c[0] as f64).hypot(c[1] as f64);
            // The reference lookup at the (f32) centre, not only the cell value, so that the planner's and
            // the metrics' bilinear ESDF also see the clearance.
            let clear = esdf.bilinear(c[0] as f64, c[1] as f64).is_some_and(|e| e >= params.min_clearance as f64);
            if d >= dmin && d <= dmax && clear {
                candidates.push(i as u32);
            }
        }
    }
    info.candidates = candidates.len();
    if candidates.is_empty() {
        return (placed, info);
    }
    let mut spacing = if params.min_spacing.is_finite() { params.min_spacing.max(0.0) as f64 } else { 0.0 };
    let floor = if params.min_spacing_floor.is_finite() { (params.min_spacing_floor as f64).clamp(0.0, spacing) } else { spacing };
    let per_goal = params.tries_per_goal.max(1);
    let max_draws = per_goal.saturating_mul(requested).saturating_mul(2);
    let mut k = 0u64;
    while placed.len() < requested {
        // Mitchell's best candidate: of `per_goal` draws keep the one farthest from every goal so far.
        let mut best: Option<(f64, [f32; 2])> = None;
        for _ in 0..per_goal {
            let i = candidates[uniform_index(goal_hash(seed, frame_id, k), candidates.len())] as usize;
            k += 1;
            let q = spec.cell_centre(i / spec.ny, i % spec.ny);
            let d = existing
                .iter()
                .chain(placed.iter())
                .map(|p| ((q[0] - p[0]) as f64).hypot((q[1] - p[1]) as f64))
                .fold(f64::INFINITY, f64::min);
            if best.is_none_or(|(bd, _)| d > bd) {
                best = Some((d, q));
            }
        }
        info.tries = k as usize;
        match best {
            Some((d, q)) if d >= spacing && d > 1e-6 => placed.push(q),
            // Even the farthest of the draws is too close: the free space is full at this spacing. Halve
            // it (not below the floor) and go on, or stop when it is already at the floor.
            _ if spacing > floor => spacing = (spacing * 0.5).max(floor),
            _ => break,
        }
        if k as usize >= max_draws {
            break;
        }
    }
    info.placed = placed.len();
    (placed, info)
}
