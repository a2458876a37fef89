//! The synthetic source: procedurally generated indoor scenes, ray-cast exactly, with ground truth.
//!
//! Frame `id` of seed `s` is a pure function of `(s, id, params)`: its scene is drawn from the
//! counter-based stream keyed by `(s, id)`, and the per-pixel depth noise from one keyed by
//! `(s, id, pixel)`. See [`SyntheticParams`] for the defaults and `scene.rs` for the scene model.

mod render;
mod scene;

use crate::{Frame, FrameSource, Intrinsics, PerceptionError, SourceInfo};
use scene::Scene;
use vega_geometry::{GroundPlane, Leveling};

/// Default image width (pixels).
pub const DEFAULT_WIDTH: u32 = 640;
/// Default image height (pixels).
pub const DEFAULT_HEIGHT: u32 = 480;
/// Default horizontal field of view (degrees): fx = fy = 0.8·W, a typical phone / action-camera lens.
pub const DEFAULT_HFOV_DEG: f64 = 64.010_766_416_166_99; // 2·atan(1 / 1.6) in degrees
/// Range beyond which nothing is seen (metres): such pixels are invalid, as sky is for a depth model.
pub const DEFAULT_MAX_RANGE: f32 = 20.0;
/// Default relative depth noise: z' = z·(1 + σ·ε) with σ = 0.005 (5 mm at 1 m, 2.5 cm at 5 m) and ε a
/// zero-mean unit-variance near-Gaussian sample bounded at ±3.46 (Irwin–Hall, four uniforms).
pub const DEFAULT_DEPTH_NOISE_STD: f32 = 0.005;
/// Default fraction of valid pixels replaced by an outlier (a depth uniform in [0.25, 1.25]·z along the
/// pixel's ray, like a flying pixel).
pub const DEFAULT_OUTLIER_FRACTION: f32 = 0.0;
/// Objects with fewer visible (first-hit) pixels get no detection.
pub const DEFAULT_MIN_VISIBLE_PIXELS: u32 = 200;
/// Frame period: 10 Hz.
pub const FRAME_PERIOD_NS: u64 = 100_000_000;

/// Parameters of the synthetic source. `Default` gives 640×480 frames with a 64° HFOV camera 0.3–1.8 m
/// above the floor, pitched 0–25° down and rolled ±5°, 0.5 % relative depth noise and no outliers.
/// Deserialises from a TOML/JSON table where every key is optional (missing keys take the default,
/// unknown keys are an error).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SyntheticParams {
    pub width: u32,
    pub height: u32,
    /// Horizontal field of view (degrees); fx = fy = (W/2) / tan(hfov/2), principal point at the centre.
    pub hfov_deg: f64,
    /// Camera height above the floor is uniform in this range (metres).
    pub camera_height_range: [f64; 2],
    /// Pitch (positive = looking down) is uniform in this range (degrees).
    pub pitch_range_deg: [f64; 2],
    /// Roll is uniform in ±this (degrees).
    pub roll_max_deg: f64,
    /// Pixels whose first hit is farther than this range (metres), or that hit nothing, are invalid.
    pub max_range: f32,
    /// Relative depth noise σ (z' = z·(1 + σ·ε), ε zero-mean, unit variance, |ε| ≤ 3.46); 0 gives exact
    /// points.
    pub depth_noise_std: f32,
    /// Fraction of valid pixels whose depth is replaced by an outlier (see [`DEFAULT_OUTLIER_FRACTION`]).
    pub outlier_fraction: f32,
    /// Objects with fewer visible pixels get no detection.
    pub min_visible_pixels: u32,
}

impl Default for SyntheticParams {
    fn default() -> Self {
        Self {
            width: DEFAULT_WIDTH,
            height: DEFAULT_HEIGHT,
            hfov_deg: DEFAULT_HFOV_DEG,
            camera_height_range: [0.3, 1.8],
            pitch_range_deg: [0.0, 25.0],
            roll_max_deg: 5.0,
            max_range: DEFAULT_MAX_RANGE,
            depth_noise_std: DEFAULT_DEPTH_NOISE_STD,
            outlier_fraction: DEFAULT_OUTLIER_FRACTION,
            min_visible_pixels: DEFAULT_MIN_VISIBLE_PIXELS,
        }
    }
}

impl SyntheticParams {
    /// Checks every field's domain.
    pub fn validate(&self) -> Result<(), PerceptionError> {
        let bad = |reason: String| Err(PerceptionError::InvalidParams { reason });
        if self.width == 0 || self.height == 0 || self.width > 16_384 || self.height > 16_384 {
            return bad(format!(
                "image size {}x{} must be within 1..=16384 per side",
                self.width, self.height
            ));
        }
        if self.width as u64 * self.height as u64 > 40_000_000 {
            return bad(format!(
                "image size {}x{} exceeds 40 megapixels",
                self.width, self.height
            ));
        }
        if !(self.hfov_deg.is_finite() && self.hfov_deg > 1.0 && self.hfov_deg < 170.0) {
            return bad(format!("hfov_deg {} must be in (1, 170)", self.hfov_deg));
        }
        let [h0, h1] = self.camera_height_range;
        if !(h0.is_finite() && h1.is_finite() && 0.05 <= h0 && h0 <= h1 && h1 <= 10.0) {
            return bad(format!(
                "camera_height_range {h0}..{h1} must be ordered within [0.05, 10] m"
            ));
        }
        let [p0, p1] = self.pitch_range_deg;
        if !(p0.is_finite() && p1.is_finite() && -60.0 <= p0 && p0 <= p1 && p1 <= 60.0) {
            return bad(format!(
                "pitch_range_deg {p0}..{p1} must be ordered within [-60, 60]"
            ));
        }
        if !(self.roll_max_deg.is_finite() && (0.0..=45.0).contains(&self.roll_max_deg)) {
            return bad(format!(
                "roll_max_deg {} must be in [0, 45]",
                self.roll_max_deg
            ));
        }
        if !(self.max_range.is_finite() && self.max_range > 0.5) {
            return bad(format!(
                "max_range {} must be finite and > 0.5 m",
                self.max_range
            ));
        }
        if !(self.depth_noise_std.is_finite() && (0.0..=0.5).contains(&self.depth_noise_std)) {
            return bad(format!(
                "depth_noise_std {} must be in [0, 0.5]",
                self.depth_noise_std
            ));
        }
        if !(self.outlier_fraction.is_finite() && (0.0..=1.0).contains(&self.outlier_fraction)) {
            return bad(format!(
                "outlier_fraction {} must be in [0, 1]",
                self.outlier_fraction
            ));
        }
        Ok(())
    }

    /// The pinhole intrinsics these parameters give (principal point at the image centre).
    pub fn intrinsics(&self) -> Intrinsics {
        let f = (self.width as f64 / 2.0) / (self.hfov_deg.to_radians() / 2.0).tan();
        Intrinsics {
            fx: f,
            fy: f,
            cx: (self.width as f64 - 1.0) / 2.0,
            cy: (self.height as f64 - 1.0) / 2.0,
            width: self.width,
            height: self.height,
        }
    }
}

/// The kind of scene a frame shows.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Archetype {
    /// Scattered furniture, bins, pillars and people, sometimes a far wall.
    OpenClutter,
    /// Two parallel walls with furniture along them and people inside, sometimes an end wall.
    Corridor,
    /// A wall across the view with a door gap (and lintel), objects in front and behind.
    Doorway,
    /// Several people, the odd pillar or bin.
    Crowd,
    /// Two walls meeting in a corner ahead, furniture against them, a table with chairs.
    RoomCorner,
}

impl Archetype {
    pub const ALL: [Archetype; 5] = [
        Archetype::OpenClutter,
        Archetype::Corridor,
        Archetype::Doorway,
        Archetype::Crowd,
        Archetype::RoomCorner,
    ];

    /// Stable snake_case name.
    pub fn name(self) -> &'static str {
        match self {
            Archetype::OpenClutter => "open_clutter",
            Archetype::Corridor => "corridor",
            Archetype::Doorway => "doorway",
            Archetype::Crowd => "crowd",
            Archetype::RoomCorner => "room_corner",
        }
    }
}

/// What an object is; its label is what a detector would say.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ObjectKind {
    Box,
    Cabinet,
    /// Seat, four legs and a backrest.
    Chair,
    /// Top and four legs.
    Table,
    TrashBin,
    Pillar,
    /// A capsule of radius 0.2–0.28 m, 1.5–1.95 m tall.
    Person,
    /// Structure, never detected.
    Wall,
}

impl ObjectKind {
    /// The detection label.
    pub fn label(self) -> &'static str {
        match self {
            ObjectKind::Box => "box",
            ObjectKind::Cabinet => "cabinet",
            ObjectKind::Chair => "chair",
            ObjectKind::Table => "table",
            ObjectKind::TrashBin => "trash bin",
            ObjectKind::Pillar => "pillar",
            ObjectKind::Person => "person",
            ObjectKind::Wall => "wall",
        }
    }

    /// Whether a detector reports it (everything but walls).
    pub fn is_detectable(self) -> bool {
        self != ObjectKind::Wall
    }
}

/// Ground truth of one object or wall piece, in the robot frame.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectTruth {
    pub kind: ObjectKind,
    pub label: String,
    /// Footprint centre `[x, y]` (metres).
    pub centre: [f32; 2],
    /// Footprint length (along `yaw`), width, and height `z_range[1] − z_range[0]` (metres). Round
    /// objects (bins, pillars, people) have length = width = diameter.
    pub size: [f32; 3],
    /// Heading of the footprint's length axis (radians, 0 = robot x).
    pub yaw: f32,
    /// Whether the footprint is a disc (diameter `size[0]`) rather than a rectangle.
    pub round: bool,
    /// Bottom and top heights above the floor (a door lintel starts above the floor).
    pub z_range: [f32; 2],
    /// The footprint point nearest to the robot (origin) and its distance.
    pub nearest_point: [f32; 2],
    pub nearest_distance: f32,
    /// Pixels where this object is the first surface hit.
    pub visible_pixels: u32,
    /// Index of its detection in `Frame::detections`, if it has one.
    pub detection: Option<usize>,
}

/// The ground truth of a synthetic frame.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneTruth {
    pub archetype: Archetype,
    /// The floor plane in the camera frame, `floor_normal · p + floor_offset = 0`, with the unit normal
    /// pointing from the floor toward the camera (the `vega_geometry::GroundPlane` convention), so
    /// `floor_offset` is the camera height.
    pub floor_normal: [f64; 3],
    pub floor_offset: f64,
    /// Camera height above the floor (metres).
    pub camera_height: f64,
    /// Pitch (radians, positive = looking down).
    pub pitch: f64,
    /// Roll about the optical axis (radians): positive turns the camera's x (right) axis toward its y
    /// (down) axis, i.e. the right side of the camera dips. `camera_to_robot = R0 · Rx(−pitch) · Rz(roll)`
    /// with `R0` the level camera (x → −y, y → −z, z → x of the robot frame).
    pub roll: f64,
    /// Row-major rotation with `p_robot = camera_to_robot · p_cam + [0, 0, camera_height]`.
    pub camera_to_robot: [[f64; 3]; 3],
    /// Detectable objects, in generation order.
    pub objects: Vec<ObjectTruth>,
    /// Wall pieces (label "wall"; a doorway's lintel is a piece with `z_range[0] > 0`).
    pub walls: Vec<ObjectTruth>,
}

impl SceneTruth {
    /// The true levelling transform, in the geometry crate's type.
    pub fn leveling(&self) -> Leveling {
        Leveling {
            rotation: self.camera_to_robot,
            translation: [0.0, 0.0, self.camera_height],
            camera_height: self.camera_height,
            pitch: self.pitch,
            roll: self.roll,
        }
    }

    /// The true floor plane, in the geometry crate's type (inlier statistics zero: they are a fit's).
    pub fn ground_plane(&self) -> GroundPlane {
        GroundPlane {
            normal: self.floor_normal,
            offset: self.floor_offset,
            n_inliers: 0,
            inlier_ratio: 0.0,
            rms_residual: 0.0,
        }
    }
}

/// The synthetic frame source: unbounded, any frame id.
#[derive(Clone, Debug)]
pub struct SyntheticSource {
    seed: u64,
    params: SyntheticParams,
}

impl SyntheticSource {
    pub fn new(seed: u64, params: SyntheticParams) -> Result<Self, PerceptionError> {
        params.validate()?;
        Ok(Self { seed, params })
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    pub fn params(&self) -> &SyntheticParams {
        &self.params
    }

    /// The archetype of frame `id` (cheap: generates the scene, casts no rays).
    pub fn archetype(&self, id: u64) -> Archetype {
        Scene::generate(self.seed, id, &self.params).archetype
    }
}

impl FrameSource for SyntheticSource {
    fn describe(&self) -> SourceInfo {
        let p = &self.params;
        let k = p.intrinsics();
        let default_size = p.width == DEFAULT_WIDTH && p.height == DEFAULT_HEIGHT;
        SourceInfo {
            spec: if default_size {
                format!("synthetic:{}", self.seed)
            } else {
                format!("synthetic:{}:{}x{}", self.seed, p.width, p.height)
            },
            kind: "synthetic".into(),
            description: format!(
                "synthetic indoor scenes (seed {}), {}x{} px, fx = fy = {:.1} px ({:.1} deg HFOV), camera \
                 {:.2}-{:.2} m high, pitch {:.0}-{:.0} deg, roll +-{:.0} deg, depth noise {:.2} %, outliers {:.2} %, \
                 10 Hz, unbounded",
                self.seed,
                p.width,
                p.height,
                k.fx,
                p.hfov_deg,
                p.camera_height_range[0],
                p.camera_height_range[1],
                p.pitch_range_deg[0],
                p.pitch_range_deg[1],
                p.roll_max_deg,
                p.depth_noise_std * 100.0,
                p.outlier_fraction * 100.0,
            )
            .split_whitespace()
            .collect::<Vec<_>>()
            .join(" "),
            models: vec!["geometry: exact ray cast (vega synthetic)".into(), "detections: ground truth".into()],
        }
    }

    fn len(&self) -> Option<u64> {
        None
    }

    fn frame(&self, id: u64) -> Result<Frame, PerceptionError> {
        let scene = Scene::generate(self.seed, id, &self.params);
        Ok(render::render(&scene, &self.params, self.seed, id))
    }
}
