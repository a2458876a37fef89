//! Multimodal goal anchoring (paper §"Multimodal Goal Anchoring"): detections (label + image box) become
//! ground waypoints in the robot frame, and auxiliary waypoint goals are sampled in observed free space.
//!
//! Key design decision: an object goal's waypoint is **not** the centroid of the points in its box but a
//! reachable ground point *in front of the object's near side*: the box's points are moved to the robot
//! frame, floor and far background are removed (the nearest sizeable depth cluster is kept), and the
//! waypoint lies on the object's median bearing at its 10th-percentile range minus a standoff (robot radius
//! plus a margin). A centroid lands inside the obstacle, where the ESDF is negative and no collision-free
//! trajectory can end; the near-side point is the place a robot "going to the chair" actually stops. The
//! object's robust centre is kept as well ([`ObjectAnchor::centre`]). Every waypoint is checked against the
//! BEV maps (inside the domain, observed free cell with room for the robot, or snapped to the nearest such
//! cell within a small radius); a detection that fails is returned as a [`DroppedGoal`] with a typed
//! [`DropReason`], never silently lost.
//!
//! Free-space goals are drawn with a counter-based hash RNG keyed by `(seed, frame_id, try)`, so a frame's
//! goals are a pure function of its inputs (no global RNG state, no dependence on thread or shard layout).
//!
//! The crate is pure: no IO, no serde, no threads.

// `!(a >= b)` is used on purpose: it is true for NaN, so a NaN parameter or coordinate rejects.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

mod free_space;
mod object;
mod rng;

use vega_geometry::{CellClass, ClassGrid, Esdf, Leveling, PointMap};

pub use free_space::sample_free_space_goals;
pub use rng::{goal_hash, uniform_index};

// ---------------------------------------------------------------------------------------------------------
// Defaults in one place. The paper gives no numbers for goal anchoring; these are the documented choices of
// this implementation, tied to the planner's numbers (robot radius 0.5 m, goal tolerance 0.5 m).
// ---------------------------------------------------------------------------------------------------------

/// Robot radius of the planner (`common.py`: `robot_radius`), metres.
pub const ROBOT_RADIUS: f32 = 0.5;
/// Goals per frame in total (object goals first, free-space goals fill up to this number).
pub const DEFAULT_TOTAL_GOALS: usize = 20;
/// At most this many object goals per frame (detections beyond it are dropped as `goal_limit`).
pub const DEFAULT_MAX_OBJECT_GOALS: usize = 12;
/// Fraction of the box width/height removed on each side before gathering points (drops the background
/// that a loose box always holds at its edges).
pub const DEFAULT_BOX_SHRINK: f32 = 0.1;
/// At most this many pixels of one box are examined (a regular stride thins larger boxes).
pub const DEFAULT_MAX_BOX_SAMPLES: usize = 16_384;
/// Robot-frame points below this height are floor, above `DEFAULT_Z_MAX` ceiling/sky (metres).
pub const DEFAULT_Z_FLOOR: f32 = 0.10;
pub const DEFAULT_Z_MAX: f32 = 2.5;
/// Fewest object points (after floor removal) for a near-side waypoint.
pub const DEFAULT_MIN_OBJECT_POINTS: usize = 20;
/// A jump in horizontal range larger than this separates two depth clusters (metres).
pub const DEFAULT_CLUSTER_GAP: f32 = 0.30;
/// The kept cluster is the nearest one holding at least this fraction of the object points.
pub const DEFAULT_MIN_CLUSTER_FRACTION: f32 = 0.2;
/// Points further than this behind the cluster's nearest point are not the object (metres).
pub const DEFAULT_MAX_DEPTH_EXTENT: f32 = 3.0;
/// Range percentile that defines the object's near side.
pub const DEFAULT_NEAR_PERCENTILE: f32 = 0.10;
/// Margin added to the robot radius for the standoff in front of the near side (metres).
pub const DEFAULT_STANDOFF_MARGIN: f32 = 0.25;
/// Object waypoints closer to the robot than this are dropped (`too_close`), metres.
pub const DEFAULT_OBJECT_MIN_DISTANCE: f32 = 1.0;
/// A waypoint whose cell is not free with the required clearance moves to the nearest cell that is, at
/// most this far (metres); otherwise the goal is dropped (`not_reachable`). A cell with clearance 0.5 m is
/// at least 0.5 m from any non-free cell, so the radius must exceed the required clearance to ever rescue a
/// goal that fell on an unobserved or occupied cell: 1.0 m = clearance + the planner's goal tolerance.
pub const DEFAULT_SNAP_RADIUS: f32 = 1.0;
/// Two object goals with the same label and waypoints closer than this (the planner's goal tolerance) or
/// boxes with IoU at least `DEFAULT_DUPLICATE_IOU` are one goal.
pub const DEFAULT_DUPLICATE_DISTANCE: f32 = 0.5;
pub const DEFAULT_DUPLICATE_IOU: f32 = 0.5;
/// Free-space goals: at least this far from the robot, at most this far (metres).
pub const DEFAULT_FREE_MIN_DISTANCE: f32 = 1.5;
pub const DEFAULT_FREE_MAX_DISTANCE: f32 = 8.0;
/// Free-space goals need this much ESDF clearance (robot radius 0.5 m plus 0.1 m), metres.
pub const DEFAULT_FREE_MIN_CLEARANCE: f32 = 0.6;
/// Free-space goals keep at least this distance from every earlier goal of the frame (metres).
pub const DEFAULT_FREE_MIN_SPACING: f32 = 1.0;
/// When the free space is full at the spacing, it halves down to this floor (the planner's goal tolerance,
/// so two goals are never "reached" by the same point). A camera wedge of 1.5–8 m at 60° field of view
/// holds only about 15 goals at 1 m spacing once the 0.6 m clearance is taken off its edges.
pub const DEFAULT_FREE_MIN_SPACING_FLOOR: f32 = 0.5;
/// Candidate draws per free-space goal (best-candidate sampling; the total is bounded by this × count).
pub const DEFAULT_FREE_TRIES_PER_GOAL: usize = 32;

/// How many free-space goals a frame gets.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FreeSpaceCount {
    /// Fill up to this many goals in total (object goals included); none if the objects already reach it.
    FillTo(usize),
    /// Exactly this many (as many as fit), whatever the number of object goals.
    Fixed(usize),
}

impl FreeSpaceCount {
    /// The number requested when `n_object_goals` object goals were anchored.
    pub fn requested(&self, n_object_goals: usize) -> usize {
        match *self {
            FreeSpaceCount::FillTo(total) => total.saturating_sub(n_object_goals),
            FreeSpaceCount::Fixed(n) => n,
        }
    }
}

/// Parameters of object-goal anchoring.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectGoalParams {
    pub max_goals: usize,
    /// Fraction of width/height trimmed from each side of the box, in `[0, 0.45]`.
    pub box_shrink: f32,
    pub max_box_samples: usize,
    pub z_floor: f32,
    pub z_max: f32,
    pub min_object_points: usize,
    pub cluster_gap: f32,
    pub min_cluster_fraction: f32,
    pub max_depth_extent: f32,
    pub near_percentile: f32,
    /// Robot radius used for the standoff (metres).
    pub robot_radius: f32,
    /// Standoff = `robot_radius + standoff_margin`.
    pub standoff_margin: f32,
    pub min_distance: f32,
    /// ESDF a waypoint's cell must reach (default: the robot radius, so the robot fits there).
    pub min_clearance: f32,
    pub snap_radius: f32,
    /// A box whose points are (almost) all floor — a rug, a crosswalk — is anchored at the median of its
    /// floor points instead of being dropped.
    pub flat_object_fallback: bool,
    pub duplicate_distance: f32,
    pub duplicate_iou: f32,
}

impl Default for ObjectGoalParams {
    fn default() -> Self {
        Self {
            max_goals: DEFAULT_MAX_OBJECT_GOALS,
            box_shrink: DEFAULT_BOX_SHRINK,
            max_box_samples: DEFAULT_MAX_BOX_SAMPLES,
            z_floor: DEFAULT_Z_FLOOR,
            z_max: DEFAULT_Z_MAX,
            min_object_points: DEFAULT_MIN_OBJECT_POINTS,
            cluster_gap: DEFAULT_CLUSTER_GAP,
            min_cluster_fraction: DEFAULT_MIN_CLUSTER_FRACTION,
            max_depth_extent: DEFAULT_MAX_DEPTH_EXTENT,
            near_percentile: DEFAULT_NEAR_PERCENTILE,
            robot_radius: ROBOT_RADIUS,
            standoff_margin: DEFAULT_STANDOFF_MARGIN,
            min_distance: DEFAULT_OBJECT_MIN_DISTANCE,
            min_clearance: ROBOT_RADIUS,
            snap_radius: DEFAULT_SNAP_RADIUS,
            flat_object_fallback: true,
            duplicate_distance: DEFAULT_DUPLICATE_DISTANCE,
            duplicate_iou: DEFAULT_DUPLICATE_IOU,
        }
    }
}

impl ObjectGoalParams {
    /// Distance kept between the object's near side and its waypoint.
    pub fn standoff(&self) -> f32 {
        self.robot_radius + self.standoff_margin
    }
}

/// Parameters of free-space goal sampling.
#[derive(Clone, Debug, PartialEq)]
pub struct FreeSpaceParams {
    pub count: FreeSpaceCount,
    pub min_distance: f32,
    pub max_distance: f32,
    pub min_clearance: f32,
    pub min_spacing: f32,
    pub min_spacing_floor: f32,
    pub tries_per_goal: usize,
}

impl Default for FreeSpaceParams {
    fn default() -> Self {
        Self {
            count: FreeSpaceCount::FillTo(DEFAULT_TOTAL_GOALS),
            min_distance: DEFAULT_FREE_MIN_DISTANCE,
            max_distance: DEFAULT_FREE_MAX_DISTANCE,
            min_clearance: DEFAULT_FREE_MIN_CLEARANCE,
            min_spacing: DEFAULT_FREE_MIN_SPACING,
            min_spacing_floor: DEFAULT_FREE_MIN_SPACING_FLOOR,
            tries_per_goal: DEFAULT_FREE_TRIES_PER_GOAL,
        }
    }
}

/// All goal parameters. `Default`: up to 12 object goals, free-space goals up to 20 goals in total.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GoalParams {
    pub object: ObjectGoalParams,
    pub free_space: FreeSpaceParams,
}

/// What a goal is anchored to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum GoalKind {
    /// A detected object: text label, image box and ground waypoint.
    Object,
    /// A sampled point of observed free space: waypoint only.
    FreeSpace,
}

impl GoalKind {
    /// The modalities under which this goal yields a training tuple.
    pub fn modalities(&self) -> &'static [Modality] {
        match self {
            GoalKind::Object => &[Modality::Text, Modality::Box, Modality::Waypoint],
            GoalKind::FreeSpace => &[Modality::Waypoint],
        }
    }

    /// Stable name: `"object"` or `"free_space"`.
    pub fn as_str(&self) -> &'static str {
        match self {
            GoalKind::Object => "object",
            GoalKind::FreeSpace => "free_space",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "object" => Some(GoalKind::Object),
            "free_space" => Some(GoalKind::FreeSpace),
            _ => None,
        }
    }
}

/// Goal modality m_j ∈ {text, box, wp} of a training tuple.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Modality {
    Text,
    Box,
    Waypoint,
}

impl Modality {
    pub const ALL: [Modality; 3] = [Modality::Text, Modality::Box, Modality::Waypoint];

    /// The paper's names: `"text"`, `"box"`, `"wp"`.
    pub fn as_str(&self) -> &'static str {
        match self {
            Modality::Text => "text",
            Modality::Box => "box",
            Modality::Waypoint => "wp",
        }
    }

    /// Parses `"text"`, `"box"` or `"wp"` (also accepts `"waypoint"`).
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "text" => Some(Modality::Text),
            "box" => Some(Modality::Box),
            "wp" | "waypoint" => Some(Modality::Waypoint),
            _ => None,
        }
    }
}

impl std::fmt::Display for Modality {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Modality {
    type Err = GoalsError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Modality::parse(s).ok_or_else(|| GoalsError::UnknownModality(s.to_string()))
    }
}

/// The crate's errors (anchoring itself never fails: a goal that cannot be anchored is a `DroppedGoal`).
#[derive(Debug, thiserror::Error, Clone, PartialEq, Eq)]
pub enum GoalsError {
    #[error("unknown goal modality {0:?} (expected \"text\", \"box\" or \"wp\")")]
    UnknownModality(String),
}

/// One goal of a frame. Indices run 0..n: object goals first (detection order), then free-space goals.
#[derive(Clone, Debug, PartialEq)]
pub struct Goal {
    pub index: u32,
    pub kind: GoalKind,
    /// The detection's text label (object goals).
    pub label: Option<String>,
    /// The detection's image box `[x1, y1, x2, y2]` in pixels (object goals).
    pub bbox: Option<[f32; 4]>,
    /// Ground waypoint `(x, y)` in the robot frame (metres).
    pub waypoint: [f32; 2],
}

/// How an object goal's waypoint was obtained.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AnchorMethod {
    /// In front of the near side of the object's nearest depth cluster (the default path).
    NearSide,
    /// Median of the box's floor points (flat objects: rugs, crosswalks).
    Floor,
}

/// What anchoring measured for one object goal (diagnostics and figures; parallel to the object goals).
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectAnchor {
    /// Index of the goal in `GoalSet::goals`.
    pub goal_index: u32,
    pub method: AnchorMethod,
    /// Robust centre of the object: coordinate-wise median of its kept points (robot frame, metres).
    pub centre: [f32; 2],
    /// The near-side point: on the median bearing at the near-percentile range (the floor median for
    /// `AnchorMethod::Floor`).
    pub near_point: [f32; 2],
    /// Median bearing of the object points (radians, 0 = straight ahead, positive = left).
    pub bearing: f32,
    /// Near-percentile horizontal range (metres).
    pub near_range: f32,
    /// Valid points examined in the (shrunk, strided) box.
    pub n_box_points: usize,
    /// Points of the kept cluster.
    pub n_object_points: usize,
    /// Distance the waypoint moved to reach a free cell with clearance (0 when it did not move).
    pub snap_distance: f32,
}

/// A detection that did not become a goal.
#[derive(Clone, Debug, PartialEq)]
pub struct DroppedGoal {
    pub label: String,
    pub bbox: [f32; 4],
    pub reason: DropReason,
}

/// Why a detection did not become a goal. `code()` is stable snake_case; `Display` is a sentence.
#[derive(Clone, Debug, PartialEq)]
pub enum DropReason {
    /// The box is empty, not finite, or does not overlap the image.
    InvalidBox,
    /// No valid point-map pixel inside the (shrunk) box.
    NoValidPoints,
    /// Too few points above the floor (and no usable floor fallback).
    TooFewPoints { n: usize, min: usize },
    /// The waypoint lies outside the BEV domain.
    OutsideDomain { x: f32, y: f32 },
    /// The waypoint is closer to the robot than the minimum goal distance.
    TooClose { distance: f32, min: f32 },
    /// The waypoint's cell is not observed free space with the required clearance and no such cell lies
    /// within the snap radius.
    NotReachable { x: f32, y: f32, class: Option<CellClass>, snap_radius: f32 },
    /// Same label as an earlier goal and at (almost) the same place or box.
    Duplicate { of: u32 },
    /// The per-frame object goal limit was reached.
    GoalLimit { max: usize },
    /// The class grid and the ESDF do not share one valid grid spec.
    InvalidMaps,
}

impl DropReason {
    pub fn code(&self) -> &'static str {
        match self {
            DropReason::InvalidBox => "invalid_box",
            DropReason::NoValidPoints => "no_valid_points",
            DropReason::TooFewPoints { .. } => "too_few_points",
            DropReason::OutsideDomain { .. } => "outside_domain",
            DropReason::TooClose { .. } => "too_close",
            DropReason::NotReachable { .. } => "not_reachable",
            DropReason::Duplicate { .. } => "duplicate",
            DropReason::GoalLimit { .. } => "goal_limit",
            DropReason::InvalidMaps => "invalid_maps",
        }
    }
}

impl std::fmt::Display for DropReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DropReason::InvalidBox => write!(f, "the box is empty, not finite or outside the image"),
            DropReason::NoValidPoints => write!(f, "no valid points in the box"),
            DropReason::TooFewPoints { n, min } => {
                write!(f, "too few object points above the floor in the box ({n} < {min})")
            }
            DropReason::OutsideDomain { x, y } => {
                write!(f, "waypoint ({x:.2}, {y:.2}) m lies outside the BEV domain")
            }
            DropReason::TooClose { distance, min } => {
                write!(f, "waypoint is {distance:.2} m from the robot, less than the minimum {min:.2} m")
            }
            DropReason::NotReachable { x, y, class, snap_radius } => {
                let what = match class {
                    Some(CellClass::Free) => "free but too close to an obstacle",
                    Some(CellClass::Occupied) => "occupied",
                    Some(CellClass::Unknown) => "unobserved",
                    None => "of an invalid class",
                };
                write!(
                    f,
                    "waypoint ({x:.2}, {y:.2}) m is not reachable: its cell is {what} and no free cell with room \
                     for the robot lies within {snap_radius:.2} m"
                )
            }
            DropReason::Duplicate { of } => write!(f, "duplicate of goal {of}"),
            DropReason::GoalLimit { max } => write!(f, "the frame already has the maximum {max} object goals"),
            DropReason::InvalidMaps => write!(f, "the class grid and the ESDF do not share one valid grid"),
        }
    }
}

/// Outcome of free-space sampling.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FreeSpaceInfo {
    pub requested: usize,
    pub placed: usize,
    /// Cells that satisfied class, clearance and distance.
    pub candidates: usize,
    /// Sampling tries spent.
    pub tries: usize,
}

/// The goals of one frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GoalSet {
    /// Object goals (detection order), then free-space goals; `goals[i].index == i`.
    pub goals: Vec<Goal>,
    pub dropped: Vec<DroppedGoal>,
    /// One entry per object goal, in the same order.
    pub anchors: Vec<ObjectAnchor>,
    pub free_space: FreeSpaceInfo,
}

impl GoalSet {
    pub fn n_object_goals(&self) -> usize {
        self.goals.iter().filter(|g| g.kind == GoalKind::Object).count()
    }
}

/// Reusable buffers of [`anchor_goals_with`] (no allocation per detection once warm).
#[derive(Clone, Debug, Default)]
pub struct GoalScratch {
    pub(crate) points: Vec<object::ObjPoint>,
    pub(crate) floor: Vec<[f32; 2]>,
    pub(crate) values: Vec<f32>,
    pub(crate) candidates: Vec<u32>,
}

/// Whether the class grid and the ESDF share one spec with consistent buffers (≥ 2×2 cells).
pub fn maps_consistent(classes: &ClassGrid, esdf: &Esdf) -> bool {
    let s = classes.spec;
    s == esdf.spec
        && s.nx >= 2
        && s.ny >= 2
        && s.resolution.is_finite()
        && s.resolution > 0.0
        && classes.data.len() == s.len()
        && esdf.data.len() == s.len()
}

/// Anchors the frame's goals: object goals from `detections` (label, box `[x1, y1, x2, y2]` in pixels of
/// the point map), in detection order, then free-space goals. See the crate docs for the method.
#[allow(clippy::too_many_arguments)]
pub fn anchor_goals(
    pm: &PointMap,
    leveling: &Leveling,
    classes: &ClassGrid,
    esdf: &Esdf,
    detections: &[(String, [f32; 4])],
    params: &GoalParams,
    seed: u64,
    frame_id: u64,
) -> GoalSet {
    let mut scratch = GoalScratch::default();
    anchor_goals_with(pm, leveling, classes, esdf, detections, params, seed, frame_id, &mut scratch)
}

/// [`anchor_goals`] with caller-owned scratch.
#[allow(clippy::too_many_arguments)]
pub fn anchor_goals_with(
    pm: &PointMap,
    leveling: &Leveling,
    classes: &ClassGrid,
    esdf: &Esdf,
    detections: &[(String, [f32; 4])],
    params: &GoalParams,
    seed: u64,
    frame_id: u64,
    scratch: &mut GoalScratch,
) -> GoalSet {
    let mut set = GoalSet::default();
    if !maps_consistent(classes, esdf) {
        set.dropped = detections
            .iter()
            .map(|(label, bbox)| DroppedGoal { label: label.clone(), bbox: *bbox, reason: DropReason::InvalidMaps })
            .collect();
        return set;
    }
    for (label, bbox) in detections {
        match object::anchor_object(pm, leveling, classes, esdf, label, *bbox, &set, &params.object, scratch) {
            Ok((waypoint, mut anchor)) => {
                let index = set.goals.len() as u32;
                anchor.goal_index = index;
                set.goals.push(Goal {
                    index,
                    kind: GoalKind::Object,
                    label: Some(label.clone()),
                    bbox: Some(*bbox),
                    waypoint,
                });
                set.anchors.push(anchor);
            }
            Err(reason) => set.dropped.push(DroppedGoal { label: label.clone(), bbox: *bbox, reason }),
        }
    }
    let requested = params.free_space.count.requested(set.goals.len());
    let existing: Vec<[f32; 2]> = set.goals.iter().map(|g| g.waypoint).collect();
    let (free, info) = free_space::sample_into(
        classes,
        esdf,
        &existing,
        requested,
        &params.free_space,
        seed,
        frame_id,
        &mut scratch.candidates,
    );
    set.free_space = info;
    for waypoint in free {
        let index = set.goals.len() as u32;
        set.goals.push(Goal { index, kind: GoalKind::FreeSpace, label: None, bbox: None, waypoint });
    }
    set
}

/// Class of the cell holding `(x, y)`, `None` outside the grid or for an invalid class byte.
pub(crate) fn class_at(classes: &ClassGrid, x: f32, y: f32) -> Option<(usize, usize, Option<CellClass>)> {
    let (ix, iy) = classes.spec.cell_of(x, y)?;
    Some((ix, iy, CellClass::from_u8(classes.data[classes.spec.index(ix, iy)])))
}
