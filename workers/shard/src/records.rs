//! The plain records a shard stores and gives back: what the worker hands to [`crate::ShardWriter`] and what
//! [`crate::ShardReader`] reconstructs, field for field.

use vega_geometry::{CellCounts, ClassGrid, Esdf, GroundPlane, Leveling};

use crate::ShardError;

/// Everything of one accepted frame.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameRecord {
    pub frame_id: u64,
    /// The source's own timestamp (nanoseconds); the MCAP log time is `frame_id × 100 ms`.
    pub timestamp_ns: u64,
    /// Image size in pixels.
    pub width: u32,
    pub height: u32,
    /// Pinhole intrinsics `[fx, fy, cx, cy]` in pixels.
    pub intrinsics: [f64; 4],
    /// The RGB image as a JPEG file (see [`encode_jpeg`]).
    pub rgb_jpeg: Vec<u8>,
    /// Detections (label, box `[x1, y1, x2, y2]` in pixels) in model order.
    pub detections: Vec<(String, [f32; 4])>,
    pub plane: GroundPlane,
    pub leveling: Leveling,
    /// Valid points of the point map.
    pub n_valid: usize,
    pub counts: CellCounts,
    pub classes: ClassGrid,
    pub esdf: Esdf,
    /// Goals in ascending index order (object goals first, then free-space samples; an index is missing
    /// where the goal stage dropped a detection, see `dropped`).
    pub goals: Vec<GoalRecord>,
    /// One trajectory per goal, same order and length as `goals`.
    pub trajectories: Vec<TrajectoryRecord>,
    /// Detections that did not become goals.
    pub dropped: Vec<DroppedGoalRecord>,
}

impl FrameRecord {
    /// Decodes [`Self::rgb_jpeg`] to H×W×3 row-major RGB8, checking that its size is `width × height`.
    pub fn decode_rgb(&self) -> Result<Vec<u8>, ShardError> {
        decode_jpeg(&self.rgb_jpeg, self.width, self.height)
            .map_err(|why| ShardError::Image { frame_id: self.frame_id, why })
    }

    /// [`Self::decode_rgb`] into `out` (resized to H×W×3; its allocation is reused, so a reader that
    /// decodes frame after frame into one buffer allocates, and faults in, its pages once).
    pub fn decode_rgb_into(&self, out: &mut Vec<u8>) -> Result<(), ShardError> {
        decode_jpeg_into(&self.rgb_jpeg, self.width, self.height, out)
            .map_err(|why| ShardError::Image { frame_id: self.frame_id, why })
    }

    /// The goal with index `goal_index` and its trajectory.
    pub fn goal(&self, goal_index: u32) -> Option<(&GoalRecord, &TrajectoryRecord)> {
        let i = self.goals.iter().position(|g| g.index == goal_index)?;
        Some((&self.goals[i], self.trajectories.get(i)?))
    }
}

/// What a goal points at.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum GoalKindRecord {
    Object,
    FreeSpace,
}

/// How a goal is given to a policy.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ModalityRecord {
    Text,
    Box,
    Waypoint,
}

impl ModalityRecord {
    pub const ALL: [ModalityRecord; 3] = [ModalityRecord::Text, ModalityRecord::Box, ModalityRecord::Waypoint];

    /// The name used in prediction files and reports: `"text"`, `"box"`, `"wp"`.
    pub fn as_str(self) -> &'static str {
        match self {
            ModalityRecord::Text => "text",
            ModalityRecord::Box => "box",
            ModalityRecord::Waypoint => "wp",
        }
    }

    /// Parses `"text"`, `"box"`, `"wp"` (also `"waypoint"`).
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "text" => Some(ModalityRecord::Text),
            "box" => Some(ModalityRecord::Box),
            "wp" | "waypoint" => Some(ModalityRecord::Waypoint),
            _ => None,
        }
    }
}

impl std::fmt::Display for ModalityRecord {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One goal of a frame.
#[derive(Clone, Debug, PartialEq)]
pub struct GoalRecord {
    pub index: u32,
    pub kind: GoalKindRecord,
    /// Detection label (object goals).
    pub label: Option<String>,
    /// Detection box `[x1, y1, x2, y2]` in pixels (object goals).
    pub bbox: Option<[f32; 4]>,
    /// Goal waypoint in the robot frame (metres).
    pub waypoint: [f32; 2],
}

impl GoalRecord {
    /// The modalities this goal is offered in: an object goal in text (if it has a label), box (if it has
    /// one) and waypoint; a free-space goal in waypoint only.
    pub fn modalities(&self) -> Vec<ModalityRecord> {
        match self.kind {
            GoalKindRecord::Object => {
                let mut m = Vec::with_capacity(3);
                if self.label.is_some() {
                    m.push(ModalityRecord::Text);
                }
                if self.bbox.is_some() {
                    m.push(ModalityRecord::Box);
                }
                m.push(ModalityRecord::Waypoint);
                m
            }
            GoalKindRecord::FreeSpace => vec![ModalityRecord::Waypoint],
        }
    }
}

/// The MPPI reference trajectory of one goal.
#[derive(Clone, Debug, PartialEq)]
pub struct TrajectoryRecord {
    pub goal_index: u32,
    /// Control period of `controls` / `poses` (seconds; the paper's 0.05).
    pub dt: f32,
    /// Period of `path_100hz` (seconds; 0.01).
    pub path_dt: f32,
    /// H controls `(v, ω)`.
    pub controls: Vec<[f32; 2]>,
    /// H + 1 poses `(x, y, θ)`, start first.
    pub poses: Vec<[f32; 3]>,
    /// The supervision path `(x, y)` at `path_dt`, start first (501 points for 5 s).
    pub path_100hz: Vec<[f32; 2]>,
    pub cost: f64,
    pub reached: bool,
    pub collision_free: bool,
    pub min_clearance: f32,
    pub final_dist: f32,
    pub closest_dist: f32,
}

impl TrajectoryRecord {
    /// The paper's control period (s).
    pub const PAPER_DT: f32 = 0.05;
    /// The paper's supervision period (s, 100 Hz).
    pub const PAPER_PATH_DT: f32 = 0.01;
}

/// A detection that did not become a goal.
#[derive(Clone, Debug, PartialEq)]
pub struct DroppedGoalRecord {
    pub label: String,
    pub bbox: [f32; 4],
    /// Stable snake_case reason code (`DropReason::code()`).
    pub code: String,
    /// Human sentence (`DropReason`'s Display).
    pub message: String,
}

/// A frame that produced no training data.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RejectRecord {
    pub frame_id: u64,
    pub timestamp_ns: u64,
    /// Pipeline stage (`"source"`, `"geometry"`, `"goals"`, ...).
    pub stage: String,
    /// Stable snake_case code.
    pub code: String,
    pub message: String,
}

/// What a shard is: its place in the job and how it was made. Stored as the MCAP metadata record `vega.job`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ShardMeta {
    pub shard_index: u32,
    /// First frame id of the shard (inclusive).
    pub frame_start: u64,
    /// End of the shard's frame range (exclusive).
    pub frame_end: u64,
    /// The job spec, as TOML.
    pub job_spec_toml: String,
    pub seed: u64,
    /// The frame source spec (e.g. `synthetic:7`).
    pub source: String,
    pub software_version: String,
    /// Model names and versions used by perception.
    pub models: Vec<String>,
}

/// Encodes H×W×3 row-major RGB8 as a baseline JPEG (pure Rust, deterministic: same pixels, same bytes).
/// `quality` is clamped to 1..=100.
pub fn encode_jpeg(rgb: &[u8], width: u32, height: u32, quality: u8) -> Result<Vec<u8>, ShardError> {
    let expected = (width as usize).checked_mul(height as usize).and_then(|n| n.checked_mul(3));
    if expected != Some(rgb.len()) || width == 0 || height == 0 || width > 65535 || height > 65535 {
        return Err(ShardError::InvalidRecord {
            frame_id: None,
            why: format!("RGB buffer of {} bytes does not hold a {width}×{height}×3 image (JPEG needs 1..=65535 px)", rgb.len()),
        });
    }
    let mut out = Vec::with_capacity(rgb.len() / 8);
    let mut enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, quality.clamp(1, 100));
    enc.encode(rgb, width, height, image::ExtendedColorType::Rgb8)
        .map_err(|e| ShardError::InvalidRecord { frame_id: None, why: format!("JPEG encoding failed: {e}") })?;
    Ok(out)
}

/// Decodes a JPEG to RGB8 and checks its size.
pub(crate) fn decode_jpeg(jpeg: &[u8], width: u32, height: u32) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    decode_jpeg_into(jpeg, width, height, &mut out)?;
    Ok(out)
}

/// [`decode_jpeg`] into `out`: an RGB JPEG (what the writer stores) is decoded in place, any other
/// colour type (a grayscale JPEG from elsewhere) through `image`'s conversion to RGB8.
pub(crate) fn decode_jpeg_into(jpeg: &[u8], width: u32, height: u32, out: &mut Vec<u8>) -> Result<(), String> {
    use image::ImageDecoder as _;
    let dec = image::codecs::jpeg::JpegDecoder::new(std::io::Cursor::new(jpeg)).map_err(|e| e.to_string())?;
    let (w, h) = dec.dimensions();
    if (w, h) != (width, height) {
        return Err(format!("JPEG is {w}×{h}, the frame says {width}×{height}"));
    }
    if dec.color_type() == image::ColorType::Rgb8 {
        let n = usize::try_from(dec.total_bytes()).map_err(|_| format!("a {w}×{h} image does not fit in memory"))?;
        out.resize(n, 0);
        dec.read_image(out).map_err(|e| e.to_string())
    } else {
        *out = image::DynamicImage::from_decoder(dec).map_err(|e| e.to_string())?.into_rgb8().into_raw();
        Ok(())
    }
}
