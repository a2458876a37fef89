//! Scene geometry kernels of vega: from one organised camera-frame point map to the paper's levelled BEV
//! occupancy, visibility classes and visibility-aware signed ESDF (§ "Geometry Recovery and
//! Visibility-Aware ESDF Construction").
//!
//! Pipeline (`process_frame`): RANSAC ground plane (hypotheses scored on a seeded subsample, floor-shaped
//! constraints, least-squares refinement on the full map) → levelling (camera → robot frame) → one fused
//! pass over the points that rasterises obstacle points and ray-casts visibility → exact signed EDT.
//!
//! Key design decisions:
//! - **Everything is O(pixels + cells).** Visibility does not march 307 k rays through the grid: each ray
//!   adds one interval to a difference array on a polar (bearing × range) grid, one prefix sum per bearing
//!   turns the intervals into coverage, and every Cartesian cell reads its polar bin through a cached
//!   lookup table. The ESDF is the exact Felzenszwalb–Huttenlocher lower-envelope EDT (two 1-D passes, integer
//!   arithmetic), run once per side; on grids of 64 rows or more its four quarters of the rows run under
//!   `rayon::join` (the crate's only threads), bit-identical to one thread.
//! - **One gather, vector kernels.** The plane fit compacts the valid points into structure-of-arrays
//!   scratch once; RANSAC scoring, the least-squares moments and the visibility pass all stream over
//!   those arrays in branch-free 8-lane loops, dispatched at run time to an AVX2 build where the CPU has
//!   it (the gather and the ESDF also to AVX-512; `simd.rs`, the crate's only `unsafe`). Every build runs
//!   the same IEEE operations in the same order (no FMA), so results are bit-identical on every x86-64
//!   machine.
//! - **Pure and deterministic.** No IO, no threads of its own (the ESDF's `rayon::join` aside), no global
//!   RNG: RANSAC draws from a counter-based
//!   splitmix64 stream keyed by the caller's `seed`; the caller owns a [`GeometryScratch`] so the per-point
//!   loops never allocate. A degenerate scene is a typed [`GeometryReject`], never a panic.

pub mod bench;
mod bev;
mod edt;
mod level;
mod params;
mod plane;
mod rng;
mod simd;
mod types;

pub use bev::{BevOccupancy, VIS_PARALLEL_MIN_POINTS, Visibility, bev_occupancy, visibility};
pub use edt::{
    EdtScratch, MAX_SIDE, NO_FEATURE, PARALLEL_MIN_ROWS, edt, edt_squared, edt_squared_1d,
    signed_esdf, signed_esdf_into,
};
pub use level::level;
pub use params::*;
pub use plane::fit_ground_plane;
pub use types::*;

use std::time::Instant;

/// Errors of the geometry crate's constructors (bad shapes); rejected frames are `GeometryReject`.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum GeometryError {
    #[error("{what} has {actual} elements, expected {expected}")]
    ShapeMismatch {
        what: &'static str,
        expected: usize,
        actual: usize,
    },
    #[error("grid of {nx}×{ny} cells has a side over {max_side}")]
    GridTooLarge {
        nx: usize,
        ny: usize,
        max_side: usize,
    },
}

/// Why a frame yields no geometry. Each reason has a stable snake_case [`code`](GeometryReject::code).
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum GeometryReject {
    /// The point map has too few usable (finite, unmasked) points to fit a plane.
    #[error("only {n_valid} valid points in the point map, at least {min_valid} are needed")]
    TooFewValidPoints { n_valid: usize, min_valid: usize },
    /// No plane hypothesis, floor-like or not, gathered enough inliers.
    #[error(
        "no plane with enough support: the best hypothesis had {best_inliers} of {n_scored} scored points \
         within the inlier threshold, {needed} were needed"
    )]
    NoPlane {
        best_inliers: usize,
        n_scored: usize,
        needed: usize,
    },
    /// The best-supported plane is not a floor (a wall filling the view, a plane above the camera, a table
    /// top with much of the scene below it) and no floor-like plane has enough support.
    #[error(
        "the dominant plane is not a floor ({why}): tilt {tilt_deg:.1}° from the camera's up axis, camera \
         height {camera_height:.2} m, {inlier_ratio:.3} of the scored points on it"
    )]
    NotFloorLike {
        why: &'static str,
        tilt_deg: f64,
        camera_height: f64,
        inlier_ratio: f64,
    },
    /// The optical axis is (nearly) parallel to the floor normal: no heading can be defined.
    #[error(
        "the camera looks straight down or up: optical axis {axis_to_normal_deg:.2}° from the floor normal, \
         at least {min_deg:.2}° is needed to define a heading"
    )]
    LookingStraightDown {
        axis_to_normal_deg: f64,
        min_deg: f64,
    },
    /// A parameter is out of its valid range.
    #[error("invalid geometry parameter: {what}")]
    InvalidParams { what: &'static str },
}

impl GeometryReject {
    /// A stable snake_case name of the reason (for shard metadata and counters).
    pub fn code(&self) -> &'static str {
        match self {
            Self::TooFewValidPoints { .. } => "too_few_valid_points",
            Self::NoPlane { .. } => "no_plane",
            Self::NotFloorLike { .. } => "plane_not_floor",
            Self::LookingStraightDown { .. } => "looking_straight_down",
            Self::InvalidParams { .. } => "invalid_params",
        }
    }
}

/// Wall-clock time spent in each stage (microseconds). Diagnostics only: never part of a deterministic
/// output.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StageTimings {
    pub plane_us: u64,
    pub level_bev_vis_us: u64,
    pub esdf_us: u64,
}

/// Everything the geometry stage derives from one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameGeometry {
    pub plane: GroundPlane,
    pub leveling: Leveling,
    /// Free / occupied / unknown per BEV cell (`CellClass as u8`).
    pub classes: ClassGrid,
    /// Signed ESDF (metres) on the same grid.
    pub esdf: Esdf,
    pub counts: CellCounts,
    /// Valid points of the point map.
    pub n_valid: usize,
    /// Points inside the obstacle height band and the BEV domain (𝒫_obs).
    pub n_obstacle_points: usize,
    pub timings: StageTimings,
}

/// Caller-owned working memory of all stages; reuse one per thread across frames so that no stage
/// allocates after the first frame of a given size.
#[derive(Debug, Default)]
pub struct GeometryScratch {
    pub(crate) plane: plane::PlaneScratch,
    pub(crate) vis: bev::VisScratch,
    pub(crate) edt: EdtScratch,
}

impl GeometryScratch {
    pub fn new() -> Self {
        Self::default()
    }
}

/// Runs the whole geometry stage on one point map: ground plane → levelling → BEV occupancy + visibility →
/// signed ESDF. `seed` keys the RANSAC sampling (same inputs and seed ⇒ identical outputs).
pub fn process_frame(
    pm: &PointMap,
    params: &GeometryParams,
    seed: u64,
    scratch: &mut GeometryScratch,
) -> Result<FrameGeometry, GeometryReject> {
    params.validate()?;
    let t0 = Instant::now();
    let plane = plane::fit_ground_plane_with(pm, &params.ransac, seed, &mut scratch.plane)?;
    let t1 = Instant::now();
    let leveling = level(&plane, &params.level)?;
    // the plane fit left the valid points of `pm` in its scratch: visibility reads them from there
    let vis = bev::visibility_with(
        scratch.plane.valid(),
        &leveling,
        &params.bev,
        &params.visibility,
        &mut scratch.vis,
    );
    let t2 = Instant::now();
    let mut esdf = Grid {
        spec: params.bev.grid,
        data: Vec::new(),
    };
    signed_esdf_into(
        &vis.classes,
        params.esdf.unknown_policy,
        &mut scratch.edt,
        &mut esdf,
    );
    let t3 = Instant::now();
    let us = |a: Instant, b: Instant| b.duration_since(a).as_micros() as u64;
    Ok(FrameGeometry {
        n_valid: scratch.plane.n_valid,
        plane,
        leveling,
        counts: vis.counts,
        n_obstacle_points: vis.n_obstacle_points,
        classes: vis.classes,
        esdf,
        timings: StageTimings {
            plane_us: us(t0, t1),
            level_bev_vis_us: us(t1, t2),
            esdf_us: us(t2, t3),
        },
    })
}
