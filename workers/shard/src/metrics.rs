//! VEGA-Bench metrics (paper, Appendix "Evaluation Metrics"): goal progress, collision and obstacle
//! clearance of a trajectory against its goal and the frame's ESDF, and their dataset-level means, overall
//! and per goal modality.
//!
//! For a trajectory `Y = {p_t}, t = 0..T`, goal `g` and ESDF `φ` (the reference bilinear lookup,
//! [`vega_geometry::Grid::bilinear`], in f64):
//! - progress `P = (‖p_0 − g‖ − ‖p_T − g‖) / max(‖p_0 − g‖, ε)`, `ε = 1e-6`;
//! - collision `Coll = 1[∃t: p_t ∉ Ω_ESDF ∨ φ(p_t) < 0]`, with `Ω_ESDF` the closed grid domain;
//! - clearance `Clr = min_t φ(p_t)`; a point outside the domain counts as `φ = 0` (the convention of the
//!   reference `esdf_lookup_np`), which only matters for trajectories that collide anyway;
//! - reached `min_t ‖p_t − g‖ ≤ 0.5 m` (the planner's goal tolerance).
//!
//! Dataset-level values are means of the per-trajectory values; clearance is averaged over non-colliding
//! trajectories only. Sums are plain f64 additions in input order, then one division, so a Python
//! re-implementation that loops `s += x` over the same order (not `math.fsum`, not `numpy.mean`, whose
//! pairwise summation differs) prints the same digits.
//!
//! Depends only on `vega_geometry` and `std`.

use std::collections::BTreeMap;
use std::fmt;

use vega_geometry::Esdf;

/// The paper's ε in the progress denominator.
pub const PROGRESS_EPS: f64 = 1e-6;
/// A trajectory reaches its goal when some point is within this distance (metres).
pub const GOAL_TOLERANCE: f64 = 0.5;
/// The modality strings of the paper, in the order tables list them.
pub const MODALITIES: [&str; 3] = ["text", "box", "wp"];

/// Options of the metrics; `Default` is the paper's definition.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MetricsParams {
    pub progress_eps: f64,
    pub goal_tolerance: f64,
    /// A point collides when `φ(p) < collision_margin`; the paper's point-robot test is 0. (Set the robot
    /// radius, 0.5, to score a disc robot.)
    pub collision_margin: f64,
}

impl Default for MetricsParams {
    fn default() -> Self {
        Self { progress_eps: PROGRESS_EPS, goal_tolerance: GOAL_TOLERANCE, collision_margin: 0.0 }
    }
}

/// Why a trajectory cannot be scored.
#[derive(Clone, Debug, PartialEq)]
pub enum MetricsError {
    /// The trajectory has no points.
    EmptyTrajectory,
    /// Point `index` has a non-finite coordinate.
    NonFinitePoint { index: usize },
    /// The goal has a non-finite coordinate.
    NonFiniteGoal,
    /// The ESDF's buffer does not match its spec (or the grid is smaller than 2×2 / has a bad resolution).
    InvalidEsdf { expected: usize, actual: usize },
}

impl MetricsError {
    /// Stable snake_case code.
    pub fn code(&self) -> &'static str {
        match self {
            MetricsError::EmptyTrajectory => "empty_trajectory",
            MetricsError::NonFinitePoint { .. } => "non_finite_point",
            MetricsError::NonFiniteGoal => "non_finite_goal",
            MetricsError::InvalidEsdf { .. } => "invalid_esdf",
        }
    }
}

impl fmt::Display for MetricsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            MetricsError::EmptyTrajectory => write!(f, "the trajectory has no points"),
            MetricsError::NonFinitePoint { index } => write!(f, "trajectory point {index} is not finite"),
            MetricsError::NonFiniteGoal => write!(f, "the goal is not finite"),
            MetricsError::InvalidEsdf { expected, actual } => write!(
                f,
                "the ESDF holds {actual} values but its grid needs {expected} (at least 2×2 cells, positive resolution)"
            ),
        }
    }
}

impl std::error::Error for MetricsError {}

/// The metrics of one trajectory.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrajectoryScore {
    /// Goal progress `P(Y, g)` (1 = ends on the goal, 0 = no closer, negative = moved away).
    pub progress: f64,
    /// Some point lies outside the ESDF domain or has `φ < 0`.
    pub collision: bool,
    /// `min_t φ(p_t)` in metres (meaningful for non-colliding trajectories).
    pub clearance: f64,
    /// `min_t ‖p_t − g‖ ≤ 0.5`.
    pub reached: bool,
    pub n_points: usize,
    /// `min_t ‖p_t − g‖` (metres).
    pub closest_goal_dist: f64,
    /// `‖p_T − g‖` (metres).
    pub final_goal_dist: f64,
}

/// Scores `points` (robot frame, metres) against `goal` with the paper's definitions.
pub fn score_trajectory(esdf: &Esdf, goal: [f64; 2], points: &[[f64; 2]]) -> Result<TrajectoryScore, MetricsError> {
    score_trajectory_with(esdf, goal, points, &MetricsParams::default())
}

/// [`score_trajectory`] with explicit options.
pub fn score_trajectory_with(
    esdf: &Esdf,
    goal: [f64; 2],
    points: &[[f64; 2]],
    params: &MetricsParams,
) -> Result<TrajectoryScore, MetricsError> {
    let spec = esdf.spec;
    if esdf.data.len() != spec.len()
        || spec.nx < 2
        || spec.ny < 2
        || !(spec.resolution.is_finite() && spec.resolution > 0.0)
    {
        return Err(MetricsError::InvalidEsdf { expected: spec.len(), actual: esdf.data.len() });
    }
    if !(goal[0].is_finite() && goal[1].is_finite()) {
        return Err(MetricsError::NonFiniteGoal);
    }
    if points.is_empty() {
        return Err(MetricsError::EmptyTrajectory);
    }
    if let Some(index) = points.iter().position(|p| !(p[0].is_finite() && p[1].is_finite())) {
        return Err(MetricsError::NonFinitePoint { index });
    }
    let dist = |p: &[f64; 2]| (p[0] - goal[0]).hypot(p[1] - goal[1]);
    let mut collision = false;
    let mut clearance = f64::INFINITY;
    let mut closest = f64::INFINITY;
    for p in points {
        let phi = match esdf.bilinear(p[0], p[1]) {
            Some(v) => v,
            None => {
                collision = true;
                0.0
            }
        };
        if phi < params.collision_margin {
            collision = true;
        }
        clearance = clearance.min(phi);
        closest = closest.min(dist(p));
    }
    let d0 = dist(&points[0]);
    let d_t = dist(&points[points.len() - 1]);
    Ok(TrajectoryScore {
        progress: (d0 - d_t) / d0.max(params.progress_eps),
        collision,
        clearance,
        reached: closest <= params.goal_tolerance,
        n_points: points.len(),
        closest_goal_dist: closest,
        final_goal_dist: d_t,
    })
}

/// [`score_trajectory`] for `f32` points (the planner's 100 Hz paths), widened to f64 first.
pub fn score_trajectory_f32(esdf: &Esdf, goal: [f32; 2], points: &[[f32; 2]]) -> Result<TrajectoryScore, MetricsError> {
    let widened: Vec<[f64; 2]> = points.iter().map(|p| [p[0] as f64, p[1] as f64]).collect();
    score_trajectory(esdf, [goal[0] as f64, goal[1] as f64], &widened)
}

/// Dataset-level metrics of a set of trajectories.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MetricsRow {
    /// Trajectories scored (0 for an empty set: then every mean and rate is 0.0 and clearance `None`).
    pub n: usize,
    pub progress_mean: f64,
    pub collision_rate: f64,
    /// Mean clearance over the non-colliding trajectories; `None` when every trajectory collides.
    pub clearance_mean_noncolliding: Option<f64>,
    pub reached_rate: f64,
    /// How many trajectories entered the clearance mean.
    pub n_noncolliding: usize,
}

/// Running sums of one row, added to in input order.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct RowSums {
    n: usize,
    progress_sum: f64,
    n_collision: usize,
    clearance_sum: f64,
    n_noncolliding: usize,
    n_reached: usize,
}

impl RowSums {
    fn add(&mut self, s: &TrajectoryScore) {
        self.n += 1;
        self.progress_sum += s.progress;
        if s.collision {
            self.n_collision += 1;
        } else {
            self.clearance_sum += s.clearance;
            self.n_noncolliding += 1;
        }
        if s.reached {
            self.n_reached += 1;
        }
    }

    fn row(&self) -> MetricsRow {
        if self.n == 0 {
            return MetricsRow {
                n: 0,
                progress_mean: 0.0,
                collision_rate: 0.0,
                clearance_mean_noncolliding: None,
                reached_rate: 0.0,
                n_noncolliding: 0,
            };
        }
        let n = self.n as f64;
        MetricsRow {
            n: self.n,
            progress_mean: self.progress_sum / n,
            collision_rate: self.n_collision as f64 / n,
            clearance_mean_noncolliding: (self.n_noncolliding > 0)
                .then(|| self.clearance_sum / self.n_noncolliding as f64),
            reached_rate: self.n_reached as f64 / n,
            n_noncolliding: self.n_noncolliding,
        }
    }
}

/// Accumulates trajectory scores overall and per modality (`"text"`, `"box"`, `"wp"`, or any other
/// string a caller uses); rows come out in a deterministic (sorted) order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MetricsAccumulator {
    overall: RowSums,
    by_modality: BTreeMap<String, RowSums>,
}

impl MetricsAccumulator {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one scored trajectory under `modality`.
    pub fn add(&mut self, modality: &str, score: &TrajectoryScore) {
        self.overall.add(score);
        match self.by_modality.get_mut(modality) {
            Some(sums) => sums.add(score),
            None => {
                let mut sums = RowSums::default();
                sums.add(score);
                self.by_modality.insert(modality.to_string(), sums);
            }
        }
    }

    /// Number of trajectories added.
    pub fn len(&self) -> usize {
        self.overall.n
    }

    pub fn is_empty(&self) -> bool {
        self.overall.n == 0
    }

    /// The row over every trajectory.
    pub fn overall(&self) -> MetricsRow {
        self.overall.row()
    }

    /// The row of one modality, if any trajectory was added under it.
    pub fn modality(&self, modality: &str) -> Option<MetricsRow> {
        self.by_modality.get(modality).map(RowSums::row)
    }

    /// One row per modality seen, sorted by modality string.
    pub fn per_modality(&self) -> BTreeMap<String, MetricsRow> {
        self.by_modality.iter().map(|(k, v)| (k.clone(), v.row())).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vega_geometry::{Grid, GridSpec};

    /// 4×4 cells of 1 m over [0, 4]², values from `f(cell centre x, y)`.
    fn grid(f: impl Fn(f64, f64) -> f64) -> Esdf {
        let spec = GridSpec { nx: 4, ny: 4, resolution: 1.0, origin_x: 0.0, origin_y: 0.0 };
        let mut g = Grid::filled(spec, 0.0f32);
        for ix in 0..4 {
            for iy in 0..4 {
                g.data[spec.index(ix, iy)] = f(ix as f64 + 0.5, iy as f64 + 0.5) as f32;
            }
        }
        g
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn free_straight_trajectory() {
        let esdf = grid(|_, _| 2.0);
        let s = score_trajectory(&esdf, [3.5, 0.5], &[[0.5, 0.5], [1.5, 0.5], [3.0, 0.5]]).unwrap();
        // d0 = 3, dT = 0.5: progress 2.5 / 3.
        assert!(close(s.progress, 2.5 / 3.0), "{}", s.progress);
        assert!(!s.collision);
        assert!(close(s.clearance, 2.0));
        assert!(s.reached); // closest distance 0.5 ≤ 0.5
        assert_eq!(s.n_points, 3);
        assert!(close(s.closest_goal_dist, 0.5) && close(s.final_goal_dist, 0.5));
    }

    #[test]
    fn clearance_is_the_bilinear_minimum_and_negative_collides() {
        // φ = x − 1 at centres; bilinear reproduces it exactly for x ∈ [0.5, 3.5] and clamps below 0.5.
        let esdf = grid(|x, _| x - 1.0);
        let s = score_trajectory(&esdf, [3.0, 3.0], &[[2.0, 1.0], [3.0, 2.0], [2.25, 2.5]]).unwrap();
        assert!(!s.collision);
        assert!(close(s.clearance, 1.0), "{}", s.clearance);
        // d0 = √5, dT = √0.8125.
        assert!(close(s.progress, (5f64.sqrt() - 0.8125f64.sqrt()) / 5f64.sqrt()));
        assert!(!s.reached); // closest is (3, 2): 1.0 from the goal

        let s = score_trajectory(&esdf, [3.0, 3.0], &[[2.0, 1.0], [0.8, 1.0], [3.0, 3.2]]).unwrap();
        assert!(s.collision);
        assert!(close(s.clearance, -0.2), "{}", s.clearance);
        assert!(s.reached);

        let s = score_trajectory(&esdf, [3.0, 3.0], &[[2.0, 1.0], [1.2, 1.0]]).unwrap();
        assert!(!s.collision);
        assert!(close(s.clearance, 0.2), "{}", s.clearance);
        let s = score_trajectory(&esdf, [3.0, 3.0], &[[2.0, 1.0], [0.7, 1.0]]).unwrap();
        assert!(s.collision && close(s.clearance, -0.3), "{}", s.clearance);
        // Left of the first cell centre the lookup clamps to it: φ(0.2, 1) = φ(0.5, 1) = −0.5.
        let s = score_trajectory(&esdf, [3.0, 3.0], &[[2.0, 1.0], [0.2, 1.0]]).unwrap();
        assert!(s.collision && close(s.clearance, -0.5), "{}", s.clearance);
        // A disc robot of radius 0.5 collides where φ < 0.5.
        let p = MetricsParams { collision_margin: 0.5, ..MetricsParams::default() };
        let s = score_trajectory_with(&esdf, [3.0, 3.0], &[[2.0, 1.0], [1.4, 1.0]], &p).unwrap();
        assert!(s.collision);
    }

    #[test]
    fn leaving_the_domain_collides_and_the_closed_edge_does_not() {
        let esdf = grid(|_, _| 1.0);
        // The closed domain includes its edges (the start (0, 0) of the reference map is valid).
        let s = score_trajectory(&esdf, [2.0, 2.0], &[[0.0, 0.0], [4.0, 4.0]]).unwrap();
        assert!(!s.collision);
        assert!(close(s.clearance, 1.0));
        let s = score_trajectory(&esdf, [2.0, 2.0], &[[0.0, 0.0], [4.0 + 1e-9, 2.0]]).unwrap();
        assert!(s.collision);
        assert!(close(s.clearance, 0.0)); // outside counts as φ = 0
        let s = score_trajectory(&esdf, [2.0, 2.0], &[[-0.1, 1.0]]).unwrap();
        assert!(s.collision);
    }

    #[test]
    fn progress_edge_cases() {
        let esdf = grid(|_, _| 1.0);
        // Start on the goal: the ε denominator; staying there is 0, leaving is hugely negative.
        let s = score_trajectory(&esdf, [1.0, 1.0], &[[1.0, 1.0], [1.0, 1.0]]).unwrap();
        assert_eq!(s.progress, 0.0);
        assert!(s.reached);
        let s = score_trajectory(&esdf, [1.0, 1.0], &[[1.0, 1.0], [1.0, 1.5]]).unwrap();
        assert!(close(s.progress, -0.5 / 1e-6));
        // Moving away from the goal.
        let s = score_trajectory(&esdf, [1.0, 1.0], &[[2.0, 1.0], [3.0, 1.0]]).unwrap();
        assert!(close(s.progress, -1.0));
        // A single point: no progress.
        let s = score_trajectory(&esdf, [1.0, 1.0], &[[3.0, 1.0]]).unwrap();
        assert_eq!(s.progress, 0.0);
        assert_eq!(s.n_points, 1);
    }

    #[test]
    fn bad_input_is_an_error_not_a_panic() {
        let esdf = grid(|_, _| 1.0);
        assert_eq!(score_trajectory(&esdf, [1.0, 1.0], &[]), Err(MetricsError::EmptyTrajectory));
        assert_eq!(
            score_trajectory(&esdf, [1.0, 1.0], &[[0.0, 0.0], [f64::NAN, 1.0]]),
            Err(MetricsError::NonFinitePoint { index: 1 })
        );
        assert_eq!(
            score_trajectory(&esdf, [1.0, 1.0], &[[f64::INFINITY, 0.0]]),
            Err(MetricsError::NonFinitePoint { index: 0 })
        );
        assert_eq!(score_trajectory(&esdf, [f64::NAN, 1.0], &[[0.0, 0.0]]), Err(MetricsError::NonFiniteGoal));
        let mut broken = esdf.clone();
        broken.data.pop();
        let e = score_trajectory(&broken, [1.0, 1.0], &[[0.0, 0.0]]).unwrap_err();
        assert_eq!(e, MetricsError::InvalidEsdf { expected: 16, actual: 15 });
        assert_eq!(e.code(), "invalid_esdf");
        assert!(e.to_string().contains("15"));
        assert_eq!(
            score_trajectory_f32(&esdf, [1.0, 1.0], &[[0.0, f32::NAN]]),
            Err(MetricsError::NonFinitePoint { index: 0 })
        );
    }

    fn score(progress: f64, collision: bool, clearance: f64, reached: bool) -> TrajectoryScore {
        TrajectoryScore {
            progress,
            collision,
            clearance,
            reached,
            n_points: 2,
            closest_goal_dist: 0.0,
            final_goal_dist: 0.0,
        }
    }

    #[test]
    fn accumulator_means_per_modality() {
        let mut acc = MetricsAccumulator::new();
        assert!(acc.is_empty());
        assert_eq!(acc.overall().n, 0);
        assert_eq!(acc.overall().clearance_mean_noncolliding, None);
        acc.add("wp", &score(1.0, false, 0.8, true));
        acc.add("text", &score(0.5, true, -0.2, false));
        acc.add("wp", &score(0.0, true, -1.0, false));
        acc.add("box", &score(0.25, false, 1.2, true));
        acc.add("wp", &score(-0.5, false, 0.4, false));

        let all = acc.overall();
        assert_eq!(all.n, 5);
        assert!(close(all.progress_mean, (1.0 + 0.5 + 0.0 + 0.25 - 0.5) / 5.0));
        assert!(close(all.collision_rate, 2.0 / 5.0));
        assert!(close(all.clearance_mean_noncolliding.unwrap(), (0.8 + 1.2 + 0.4) / 3.0));
        assert_eq!(all.n_noncolliding, 3);
        assert!(close(all.reached_rate, 2.0 / 5.0));

        let rows = acc.per_modality();
        assert_eq!(rows.keys().map(String::as_str).collect::<Vec<_>>(), ["box", "text", "wp"]);
        let wp = rows["wp"];
        assert_eq!(wp.n, 3);
        assert!(close(wp.progress_mean, 0.5 / 3.0));
        assert!(close(wp.collision_rate, 1.0 / 3.0));
        assert!(close(wp.clearance_mean_noncolliding.unwrap(), 0.6));
        assert!(close(wp.reached_rate, 1.0 / 3.0));
        let text = acc.modality("text").unwrap();
        assert_eq!(text.clearance_mean_noncolliding, None); // its only trajectory collides
        assert!(close(text.collision_rate, 1.0));
        assert!(acc.modality("image").is_none());
    }

    #[test]
    fn sums_follow_input_order() {
        // Plain left-to-right f64 addition, as a Python `for x in xs: s += x` loop: 0.1 + 0.2 + 0.3 is
        // 0.6000000000000001, so the mean is 0.20000000000000004 (an exactly rounded sum would give
        // 0.19999999999999998).
        let mut acc = MetricsAccumulator::new();
        for p in [0.1, 0.2, 0.3] {
            acc.add("wp", &score(p, false, p, true));
        }
        assert_eq!(acc.overall().progress_mean, 0.20000000000000004);
        assert_eq!(acc.overall().clearance_mean_noncolliding, Some(0.20000000000000004));
        let mut reversed = MetricsAccumulator::new();
        for p in [0.3, 0.2, 0.1] {
            reversed.add("wp", &score(p, false, p, true));
        }
        assert_eq!(reversed.overall().progress_mean, (0.3 + 0.2 + 0.1) / 3.0);
    }

    #[test]
    fn scores_feed_the_accumulator() {
        let esdf = grid(|x, _| x - 1.0);
        let mut acc = MetricsAccumulator::new();
        for (m, pts) in [
            ("text", vec![[2.0, 1.0], [3.0, 2.0]]),
            ("box", vec![[2.0, 1.0], [0.8, 1.0]]),
            ("wp", vec![[2.0, 1.0], [3.0, 3.0]]),
        ] {
            acc.add(m, &score_trajectory(&esdf, [3.0, 3.0], &pts).unwrap());
        }
        let all = acc.overall();
        assert_eq!(all.n, 3);
        assert!(close(all.collision_rate, 1.0 / 3.0));
        // Non-colliding: text (min φ at (2, 1) = 1.0) and wp (1.0): mean 1.0.
        assert!(close(all.clearance_mean_noncolliding.unwrap(), 1.0));
        assert!(close(all.reached_rate, 1.0 / 3.0));
    }
}
