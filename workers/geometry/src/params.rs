//! Parameters of every stage, with their defaults as named constants in one place.
//!
//! The paper gives no numbers for the geometry stage; the defaults below are chosen for a ground robot
//! seeing a monocular (MoGe-2-like) or RGB-D point map of 640×480, and each says why.

use crate::{GeometryReject, GridSpec};

/// RANSAC hypotheses (3-point planes). Half are drawn from anywhere in the map, half from a window of
/// nearby pixels, so a floor covering 15 % of the view is still hit with probability ≫ 0.999.
pub const DEFAULT_RANSAC_ITERATIONS: usize = 400;
/// Points each hypothesis is scored on (a seeded subsample of the valid points).
pub const DEFAULT_RANSAC_SUBSAMPLE: usize = 2048;
/// Point-to-plane distance of an inlier (m): Kinect-class depth noise at 4–5 m and MoGe-2 noise at a few
/// metres are 2–4 cm.
pub const DEFAULT_INLIER_THRESHOLD_M: f64 = 0.04;
/// Least-squares refinements over all inliers of the full map.
pub const DEFAULT_REFINE_ITERATIONS: usize = 2;
/// Largest angle between a floor normal and the camera's up axis (−y in OpenCV), i.e. the largest
/// combined pitch/roll of a hand-held or robot-mounted camera that still looks ahead.
pub const DEFAULT_MAX_TILT_DEG: f64 = 35.0;
/// Camera height range of a floor (m): below 0.1 m the camera lies on the floor; above 3 m it is no
/// longer an egocentric view.
pub const DEFAULT_MIN_CAMERA_HEIGHT_M: f64 = 0.1;
pub const DEFAULT_MAX_CAMERA_HEIGHT_M: f64 = 3.0;
/// A floor must hold at least this fraction of the (scored) valid points…
pub const DEFAULT_MIN_INLIER_FRACTION: f64 = 0.05;
/// …and at least this many points of the full map.
pub const DEFAULT_MIN_INLIERS: usize = 200;
/// A point farther than this below a plane (on the side away from the camera) is "clearly below" it (m).
pub const DEFAULT_BELOW_MARGIN_M: f64 = 0.12;
/// A plane with more than this fraction of the scored points clearly below it is not the floor (it is a
/// table top or a step above the real floor). 2 % uniform outliers put ≈ 1 % below any plane.
pub const DEFAULT_MAX_BELOW_FRACTION: f64 = 0.04;
/// Smallest fraction of the refined floor's inliers that lie within half the inlier threshold. Depth
/// noise concentrates a surface's residuals near the plane (≥ 0.72 for Gaussian noise up to half the
/// threshold), while a plane slicing through structure — a tilted plane cutting people and walls near
/// the bottom of the image, which can out-vote a small far floor — fills the band evenly (0.5).
pub const FLOOR_MIN_CORE_FRACTION: f64 = 0.6;
/// Fewer valid points than this and no plane is attempted.
pub const DEFAULT_MIN_VALID_POINTS: usize = 500;

/// Smallest angle between the optical axis and the floor normal that still defines a heading (deg).
pub const DEFAULT_MIN_AXIS_TO_NORMAL_DEG: f64 = 5.0;

/// Obstacle height band above the floor (m). 0.10 m lies above plane-fit and depth noise (the inlier
/// threshold is 0.04 m) and below a curb or a doorstep a small robot cannot cross; 1.60 m covers a ground
/// robot with a mast and the heads of people, and leaves table tops and counters in the band.
pub const DEFAULT_Z_MIN_M: f32 = 0.10;
pub const DEFAULT_Z_MAX_M: f32 = 1.60;
/// Obstacle points a cell needs to be occupied. 2 drops isolated flying pixels at depth edges; a real
/// obstacle 10 cm tall puts ≥ 10 points in a 5 cm cell even at 10 m with a 640 px, 60° camera.
pub const DEFAULT_MIN_POINTS_PER_CELL: u32 = 2;

/// Radius (m) of the disc around the robot origin that is free because the camera carrier stands there.
pub const DEFAULT_FOOTPRINT_RADIUS_M: f32 = 0.3;

/// RANSAC ground-plane parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RansacParams {
    pub iterations: usize,
    pub subsample: usize,
    pub inlier_threshold: f64,
    pub refine_iterations: usize,
    pub max_tilt_deg: f64,
    pub min_camera_height: f64,
    pub max_camera_height: f64,
    pub min_inlier_fraction: f64,
    pub min_inliers: usize,
    pub below_margin: f64,
    pub max_below_fraction: f64,
    pub min_valid_points: usize,
}

impl Default for RansacParams {
    fn default() -> Self {
        Self {
            iterations: DEFAULT_RANSAC_ITERATIONS,
            subsample: DEFAULT_RANSAC_SUBSAMPLE,
            inlier_threshold: DEFAULT_INLIER_THRESHOLD_M,
            refine_iterations: DEFAULT_REFINE_ITERATIONS,
            max_tilt_deg: DEFAULT_MAX_TILT_DEG,
            min_camera_height: DEFAULT_MIN_CAMERA_HEIGHT_M,
            max_camera_height: DEFAULT_MAX_CAMERA_HEIGHT_M,
            min_inlier_fraction: DEFAULT_MIN_INLIER_FRACTION,
            min_inliers: DEFAULT_MIN_INLIERS,
            below_margin: DEFAULT_BELOW_MARGIN_M,
            max_below_fraction: DEFAULT_MAX_BELOW_FRACTION,
            min_valid_points: DEFAULT_MIN_VALID_POINTS,
        }
    }
}

/// Levelling parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LevelParams {
    /// Smallest angle (deg) between the optical axis and the floor normal (either sign).
    pub min_axis_to_normal_deg: f64,
}

impl Default for LevelParams {
    fn default() -> Self {
        Self {
            min_axis_to_normal_deg: DEFAULT_MIN_AXIS_TO_NORMAL_DEG,
        }
    }
}

/// BEV rasterisation: obstacle points are `z_min ≤ z ≤ z_max` (robot frame, above the floor) inside `grid`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BevParams {
    pub grid: GridSpec,
    pub z_min: f32,
    pub z_max: f32,
    /// Obstacle points a cell needs to be occupied (≥ 1).
    pub min_points_per_cell: u32,
}

impl Default for BevParams {
    fn default() -> Self {
        Self {
            grid: GridSpec::default(),
            z_min: DEFAULT_Z_MIN_M,
            z_max: DEFAULT_Z_MAX_M,
            min_points_per_cell: DEFAULT_MIN_POINTS_PER_CELL,
        }
    }
}

/// What the floor hidden below the camera's lowest ray is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum BlindSpot {
    /// Per bearing inside the field of view, the cells from the robot up to the nearest range at which a
    /// ray of that bearing starts observing are free. The camera carrier just walked through there, and
    /// the planner's start must be free.
    #[default]
    AssumeFree,
    /// Those cells stay unknown (only the footprint disc is free).
    Unknown,
}

/// How rays turn cells free.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VisibilityParams {
    pub blind_spot: BlindSpot,
    /// Which part of a ray frees the cells below it: the part at or below this height above the floor
    /// (m). `None` = `BevParams::z_min` (default): a cell is observed free where a ray passes over it low
    /// enough that any obstacle of height ≥ z_min standing there would have blocked it, or ends on the
    /// floor in it; the occlusion shadow behind an obstacle stays unknown even when rays pass above the
    /// obstacle. `Some(z_max)` gives the permissive rule (any ray crossing the obstacle band frees the
    /// column), which erases the shadows of obstacles lower than the camera.
    pub free_below: Option<f32>,
    /// Radius (m) of the always-free disc around the robot origin (0 disables it).
    pub footprint_radius: f32,
}

impl Default for VisibilityParams {
    fn default() -> Self {
        Self {
            blind_spot: BlindSpot::AssumeFree,
            free_below: None,
            footprint_radius: DEFAULT_FOOTPRINT_RADIUS_M,
        }
    }
}

/// How unknown cells enter the positive side of the ESDF.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum UnknownPolicy {
    /// The paper: in free cells, distance to the nearest *observed occupied* cell; unknown cells only get
    /// the negative side.
    #[default]
    Paper,
    /// nvblox `kOccupied`: in free cells, distance to the nearest occupied *or unknown* cell.
    UnknownIsObstacle,
}

/// ESDF parameters.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct EsdfParams {
    pub unknown_policy: UnknownPolicy,
}

/// All geometry parameters.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct GeometryParams {
    pub ransac: RansacParams,
    pub level: LevelParams,
    pub bev: BevParams,
    pub visibility: VisibilityParams,
    pub esdf: EsdfParams,
}

impl GeometryParams {
    /// Checks every range; `process_frame` calls it first.
    pub fn validate(&self) -> Result<(), GeometryReject> {
        let bad = |what| Err(GeometryReject::InvalidParams { what });
        let r = &self.ransac;
        if r.iterations == 0 || r.subsample < 3 {
            return bad("ransac.iterations must be ≥ 1 and ransac.subsample ≥ 3");
        }
        if !(r.inlier_threshold.is_finite() && r.inlier_threshold > 0.0) {
            return bad("ransac.inlier_threshold must be finite and > 0");
        }
        if !(r.max_tilt_deg.is_finite() && r.max_tilt_deg > 0.0 && r.max_tilt_deg < 90.0) {
            return bad("ransac.max_tilt_deg must be in (0, 90)");
        }
        if !(r.min_camera_height.is_finite()
            && r.max_camera_height.is_finite()
            && r.min_camera_height >= 0.0
            && r.min_camera_height < r.max_camera_height)
        {
            return bad("ransac camera height range must be finite with 0 ≤ min < max");
        }
        if !(r.min_inlier_fraction.is_finite() && (0.0..=1.0).contains(&r.min_inlier_fraction)) {
            return bad("ransac.min_inlier_fraction must be in [0, 1]");
        }
        if !(r.below_margin.is_finite() && r.below_margin >= 0.0) {
            return bad("ransac.below_margin must be finite and ≥ 0");
        }
        if !(r.max_below_fraction.is_finite() && (0.0..=1.0).contains(&r.max_below_fraction)) {
            return bad("ransac.max_below_fraction must be in [0, 1]");
        }
        if !(self.level.min_axis_to_normal_deg.is_finite()
            && (0.0..90.0).contains(&self.level.min_axis_to_normal_deg))
        {
            return bad("level.min_axis_to_normal_deg must be in [0, 90)");
        }
        let b = &self.bev;
        let g = &b.grid;
        if g.nx == 0 || g.ny == 0 || g.nx.checked_mul(g.ny).is_none_or(|n| n > (1 << 28)) {
            return bad("bev.grid must have 1 ≤ nx·ny ≤ 2^28 cells");
        }
        if g.nx > crate::MAX_SIDE || g.ny > crate::MAX_SIDE {
            return bad("bev.grid must have nx, ny ≤ 32767");
        }
        if !(g.resolution.is_finite()
            && g.resolution > 0.0
            && g.origin_x.is_finite()
            && g.origin_y.is_finite())
        {
            return bad("bev.grid resolution must be finite and > 0, origin finite");
        }
        if !(b.z_min.is_finite() && b.z_max.is_finite() && b.z_min < b.z_max) {
            return bad("bev.z_min < bev.z_max, both finite");
        }
        if b.min_points_per_cell == 0 {
            return bad("bev.min_points_per_cell must be ≥ 1");
        }
        if let Some(f) = self.visibility.free_below
            && !(f.is_finite() && f >= 0.0)
        {
            return bad("visibility.free_below must be finite and ≥ 0");
        }
        let fr = self.visibility.footprint_radius;
        if !(fr.is_finite() && fr >= 0.0) {
            return bad("visibility.footprint_radius must be finite and ≥ 0");
        }
        Ok(())
    }
}
