//! Frame sources for vega: everything upstream of the geometry kernels.
//!
//! A source turns a frame id into a [`Frame`]: an organised point map in the OpenCV camera frame (x right,
//! y down, z forward, metres) with a validity mask, the RGB image, the camera intrinsics, object
//! detections (label + pixel box) and, for synthetic scenes, the ground truth. Sources are random-access by
//! frame id ([`FrameSource::frame`]) because a shard of a job is a frame range that any worker may compute,
//! in any order, any number of times: a frame is a pure function of (source spec, frame id).
//!
//! Two sources ship here, both opened from one spec string by [`open_source`]:
//!
//! * **`synthetic[:SEED[:WIDTHxHEIGHT]]`** ([`SyntheticSource`]): procedurally generated indoor scenes
//!   (open clutter, corridor, doorway, crowd, room corner) with boxes, cabinets, chairs, tables, pillars,
//!   trash bins, people and walls over a checkered floor, seen by a pinhole camera at a random height,
//!   pitch and roll, ray-cast exactly (parry3d shapes, screen-space culling, rows in parallel with rayon).
//!   Each frame carries its [`SceneTruth`] (floor plane, camera pose, objects) and ground-truth detections
//!   of the visible objects. The key design decision: the scene of frame `id` is drawn from a
//!   counter-based generator keyed by `(seed, id)`, never from sequential state, so frames are independent
//!   and byte-identical however they are scheduled.
//! * **`rgbd:PATH/TO/MANIFEST.toml`** ([`RgbdSource`]): folders of colour + 16-bit depth images described
//!   by a small TOML manifest (format below), with optional per-frame detections in Florence-2 `<OD>` JSON.
//!
//! # RGB-D manifest format
//!
//! Paths are relative to the manifest's folder (absolute paths are used as they are). Unknown keys are an
//! error, so a typo never silently falls back to a default.
//!
//! ```toml
//! name = "tum_office"                 # optional, shown in `describe()`
//! description = "TUM fr1 office desk"  # optional
//! models = ["Kinect v1 depth"]        # optional: what produced depth / detections (recorded in shards)
//! frame_rate = 30.0                   # optional (Hz, default 30): timestamps when frames carry none
//! # Either pair two folders by sorted file name (.png/.jpg/.jpeg; the counts must match) ...
//! # color_dir = "color"
//! # depth_dir = "depth"
//! # detections_dir = "det"            # optional: <colour file stem>.json for every frame
//! # (top-level keys must come before the first [table], as TOML requires)
//!
//! [intrinsics]                        # pinhole, pixel centres at integer coordinates (OpenCV)
//! fx = 525.0
//! fy = 525.0
//! cx = 319.5
//! cy = 239.5
//! width = 640
//! height = 480
//!
//! [depth]
//! encoding = "scale"   # "scale": metres = raw / divisor; "sun3d": raw is bit-rotated millimetres,
//!                      #   mm = ((raw >> 3) | (raw << 13)) & 0xFFFF, metres = mm / divisor
//! divisor = 5000.0     # raw units per metre: TUM 5000, millimetres 1000 (default 1000)
//! min = 0.1            # valid depth range in metres (defaults 0.1 and 20.0); raw 0 is always invalid
//! max = 20.0
//!
//! # ... or list the frames explicitly (not both):
//! [[frames]]
//! color = "rgb/0001.png"
//! depth = "depth/0001.png"
//! timestamp = 1305031102.175304       # optional, seconds (all frames or none)
//! detections = "det/0001.json"        # optional, Florence-2 <OD> JSON
//! ```
//!
//! A detections file is Florence-2's `<OD>` output, bare or wrapped:
//! `{"bboxes": [[x1, y1, x2, y2], ...], "labels": ["chair", ...]}` or `{"<OD>": {"bboxes": ..., "labels": ...}}`,
//! boxes in pixels of the colour image.
//!
//! Depth images must be single-channel 16-bit PNGs; colour may be any 8- or 16-bit PNG or a JPEG of the
//! same size. A depth of 0, or outside `[min, max]`, gives an invalid point (mask 0, NaN coordinates).

mod error;
mod precomputed;
mod rgbd;
mod rng;
mod synthetic;
#[cfg(feature = "video")]
pub mod video;

pub use error::PerceptionError;

/// Entry `id` of a file-backed source's frame list, or `FrameOutOfRange`.
pub(crate) fn frame_entry<T>(frames: &[T], id: u64) -> Result<&T, PerceptionError> {
    usize::try_from(id)
        .ok()
        .and_then(|i| frames.get(i))
        .ok_or(PerceptionError::FrameOutOfRange { id, len: frames.len() as u64 })
}
pub use precomputed::{
    DEFAULT_PRECOMPUTED_FRAME_RATE, PrecomputedSource, fit_intrinsics, write_frame as write_precomputed_frame,
    write_npy,
};
#[cfg(feature = "video")]
pub use video::{FrameRate, VideoCodec, VideoSource, VideoWriteOptions, write_video};
pub use rgbd::{
    DEFAULT_DEPTH_DIVISOR, DEFAULT_FRAME_RATE, DEFAULT_MAX_DEPTH, DEFAULT_MIN_DEPTH, DepthEncoding,
    RgbdSource,
};
pub use synthetic::{
    Archetype, DEFAULT_DEPTH_NOISE_STD, DEFAULT_HEIGHT, DEFAULT_HFOV_DEG, DEFAULT_MAX_RANGE,
    DEFAULT_MIN_VISIBLE_PIXELS, DEFAULT_OUTLIER_FRACTION, DEFAULT_WIDTH, FRAME_PERIOD_NS,
    ObjectKind, ObjectTruth, SceneTruth, SyntheticParams, SyntheticSource,
};

use vega_geometry::PointMap;

/// Pinhole intrinsics in pixels. Pixel `(u, v)` (column, row) has its centre at integer coordinates, so the
/// ray of pixel `(u, v)` is `((u − cx) / fx, (v − cy) / fy, 1)` in the camera frame (OpenCV).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
}

impl Intrinsics {
    /// Checks that the focal lengths are finite and positive, the principal point finite and the image
    /// non-empty.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.fx.is_finite() && self.fx > 0.0 && self.fy.is_finite() && self.fy > 0.0) {
            return Err(format!(
                "focal lengths must be finite and > 0 (fx {}, fy {})",
                self.fx, self.fy
            ));
        }
        if !(self.cx.is_finite() && self.cy.is_finite()) {
            return Err(format!(
                "principal point must be finite (cx {}, cy {})",
                self.cx, self.cy
            ));
        }
        if self.width == 0 || self.height == 0 {
            return Err(format!(
                "image size must be non-zero ({}x{})",
                self.width, self.height
            ));
        }
        Ok(())
    }

    /// Horizontal field of view in radians.
    pub fn hfov(&self) -> f64 {
        2.0 * (self.width as f64 / (2.0 * self.fx)).atan()
    }

    /// The camera-frame point at pixel `(u, v)` with depth `z` (the z coordinate, not the range).
    #[inline]
    pub fn unproject(&self, u: f64, v: f64, z: f64) -> [f64; 3] {
        [(u - self.cx) / self.fx * z, (v - self.cy) / self.fy * z, z]
    }

    /// The pixel `(u, v)` of a camera-frame point, or `None` when it is not in front of the camera.
    #[inline]
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 2]> {
        (p[2] > 0.0).then(|| {
            [
                self.fx * p[0] / p[2] + self.cx,
                self.fy * p[1] / p[2] + self.cy,
            ]
        })
    }
}

/// One detected object: a text label and a pixel box `[x1, y1, x2, y2]` (pixel `(u, v)` covers
/// `[u, u + 1) × [v, v + 1)`, so a box holding only pixel column 3 is `x1 = 3, x2 = 4`).
#[derive(Clone, Debug, PartialEq)]
pub struct Detection {
    pub label: String,
    pub bbox: [f32; 4],
}

/// One frame: point map, mask, RGB, intrinsics, detections and (synthetic sources only) ground truth.
///
/// `points`, `mask` and `rgb` are row-major: pixel `(u, v)` is at index `v * width + u` (`rgb` holds three
/// bytes per pixel). An invalid pixel has mask 0 and NaN coordinates.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    pub id: u64,
    pub timestamp_ns: u64,
    pub width: u32,
    pub height: u32,
    /// H×W×3 RGB, row-major.
    pub rgb: Vec<u8>,
    /// Camera-frame points (metres), H×W row-major.
    pub points: Vec<[f32; 3]>,
    /// 1 where the point is valid, 0 elsewhere.
    pub mask: Vec<u8>,
    pub intrinsics: Intrinsics,
    pub detections: Vec<Detection>,
    pub truth: Option<SceneTruth>,
}

impl Frame {
    /// The point map view the geometry kernels take, or the reason the buffers disagree with the size.
    pub fn try_point_map(&self) -> Result<PointMap<'_>, PerceptionError> {
        let pixels = self.width as usize * self.height as usize;
        if self.rgb.len() != pixels * 3 {
            return Err(PerceptionError::InvalidParams {
                reason: format!(
                    "frame {}: rgb holds {} bytes, expected {} for {}x{}",
                    self.id,
                    self.rgb.len(),
                    pixels * 3,
                    self.width,
                    self.height
                ),
            });
        }
        PointMap::new(
            self.width as usize,
            self.height as usize,
            &self.points,
            Some(&self.mask),
        )
        .map_err(|e| PerceptionError::InvalidParams {
            reason: format!("frame {}: {e}", self.id),
        })
    }

    /// The point map view the geometry kernels take. Frames made by this crate are always consistent; if
    /// the public fields were edited into disagreeing lengths, this returns an empty 0×0 map (which every
    /// consumer rejects as having no valid points) instead of panicking; [`Frame::try_point_map`] says why.
    pub fn point_map(&self) -> PointMap<'_> {
        match PointMap::new(
            self.width as usize,
            self.height as usize,
            &self.points,
            Some(&self.mask),
        ) {
            Ok(pm) => pm,
            Err(_) => empty_point_map(),
        }
    }

    /// Number of valid points.
    pub fn n_valid(&self) -> usize {
        self.mask.iter().filter(|&&m| m != 0).count()
    }
}

fn empty_point_map() -> PointMap<'static> {
    match PointMap::new(0, 0, &[], None) {
        Ok(pm) => pm,
        // A 0×0 map over an empty slice always has matching lengths.
        Err(_) => unreachable!("an empty point map is always consistent"),
    }
}

/// The colour image of one frame, without geometry: what an RGB-only source (a video) gives, and what a
/// model source (`python:`) feeds its model.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageFrame {
    pub id: u64,
    pub timestamp_ns: u64,
    pub width: u32,
    pub height: u32,
    /// H×W×3 RGB, row-major.
    pub rgb: Vec<u8>,
    /// The camera's intrinsics when the source knows them (a video does not).
    pub intrinsics: Option<Intrinsics>,
}

/// What a source is, for logs, `describe` output and shard metadata.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SourceInfo {
    /// The spec string it was opened from (normalised, e.g. `synthetic:0`).
    pub spec: String,
    /// `synthetic` or `rgbd`.
    pub kind: String,
    /// One human sentence: size, intrinsics, frame count, depth encoding.
    pub description: String,
    /// What produced the geometry and the detections (model names, sensors, "ground truth").
    pub models: Vec<String>,
}

/// A random-access source of frames.
pub trait FrameSource: Send + Sync {
    fn describe(&self) -> SourceInfo;
    /// Number of frames, `None` for an unbounded source (synthetic).
    fn len(&self) -> Option<u64>;
    /// Whether the source is bounded and holds no frame.
    fn is_empty(&self) -> bool {
        self.len() == Some(0)
    }
    /// Frame `id`; a pure function of the source and the id. An RGB-only source returns
    /// [`PerceptionError::NoGeometry`].
    fn frame(&self, id: u64) -> Result<Frame, PerceptionError>;
    /// Whether [`FrameSource::frame`] gives point maps (false for RGB-only sources such as `video:`).
    fn has_geometry(&self) -> bool {
        true
    }
    /// The colour image of frame `id` alone (for RGB-only sources, and for models that compute the rest).
    fn image(&self, id: u64) -> Result<ImageFrame, PerceptionError> {
        self.frame(id).map(|f| ImageFrame {
            id: f.id,
            timestamp_ns: f.timestamp_ns,
            width: f.width,
            height: f.height,
            rgb: f.rgb,
            intrinsics: Some(f.intrinsics),
        })
    }
}

/// A source shows as its spec.
impl std::fmt::Debug for dyn FrameSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.describe().spec)
    }
}

/// Opens a source from its spec: `synthetic`, `synthetic:SEED`, `synthetic:SEED:WIDTHxHEIGHT` (seed in
/// decimal or `0x` hex; the seed defaults to 0) or `rgbd:PATH/TO/MANIFEST.toml`. Synthetic sources use
/// [`SyntheticParams::default`]; see [`open_source_with`].
pub fn open_source(spec: &str) -> Result<Box<dyn FrameSource>, PerceptionError> {
    open_source_with(spec, &SyntheticParams::default())
}

/// [`open_source`] with the parameters a synthetic spec uses (a `WIDTHxHEIGHT` in the spec overrides
/// theirs); rgbd specs ignore them.
pub fn open_source_with(
    spec: &str,
    synthetic: &SyntheticParams,
) -> Result<Box<dyn FrameSource>, PerceptionError> {
    let spec = spec.trim();
    let (kind, rest) = match spec.split_once(':') {
        Some((k, r)) => (k, Some(r)),
        None => (spec, None),
    };
    let bad = |reason: String| PerceptionError::BadSpec {
        spec: spec.to_string(),
        reason,
    };
    match kind {
        "synthetic" => {
            let mut params = synthetic.clone();
            let mut seed = 0u64;
            if let Some(rest) = rest {
                let mut parts = rest.split(':');
                let seed_text = parts.next().unwrap_or("");
                seed = parse_u64(seed_text).ok_or_else(|| {
                    bad(format!(
                        "seed {seed_text:?} is not an unsigned integer (decimal or 0x hex)"
                    ))
                })?;
                if let Some(size) = parts.next() {
                    let (w, h) = size
                        .split_once(['x', 'X'])
                        .and_then(|(w, h)| Some((w.parse::<u32>().ok()?, h.parse::<u32>().ok()?)))
                        .ok_or_else(|| {
                            bad(format!("size {size:?} is not WIDTHxHEIGHT, e.g. 640x480"))
                        })?;
                    params.width = w;
                    params.height = h;
                }
                if let Some(extra) = parts.next() {
                    return Err(bad(format!("unexpected trailing part {extra:?}")));
                }
            }
            let source = SyntheticSource::new(seed, params).map_err(|e| bad(e.to_string()))?;
            Ok(Box::new(source))
        }
        "precomputed" => {
            let path = rest.filter(|p| !p.is_empty()).ok_or_else(|| bad("expected precomputed:DIR".into()))?;
            Ok(Box::new(PrecomputedSource::open(path)?))
        }
        "video" => {
            let rest = rest.filter(|p| !p.is_empty()).ok_or_else(|| bad("expected video:PATH[@FPS]".into()))?;
            open_video(rest).map_err(|e| match e {
                PerceptionError::BadSpec { reason, .. } => bad(reason),
                e => e,
            })
        }
        "python" => Err(bad(
            "python: sources are hosted by the vega-pyhost crate; open them through vega_worker::pipeline::open_source \
             (the `vega` CLI does), or build vega with its `python-source` feature"
                .into(),
        )),
        "rgbd" => {
            let path = rest
                .filter(|p| !p.is_empty())
                .ok_or_else(|| bad("expected rgbd:PATH/TO/MANIFEST.toml".into()))?;
            Ok(Box::new(RgbdSource::open(path)?))
        }
        other => Err(bad(format!(
            "unknown source kind {other:?}; known kinds: synthetic[:SEED[:WxH]], rgbd:MANIFEST.toml, precomputed:DIR, \
             video:PATH[@FPS], python:MODULE:FUNCTION@SOURCE"
        ))),
    }
}

/// Opens `PATH[@FPS]` as a [`VideoSource`] (or says the `video` feature is off).
pub(crate) fn open_video(rest: &str) -> Result<Box<dyn FrameSource>, PerceptionError> {
    #[cfg(feature = "video")]
    {
        let (path, rate) = video::split_video_spec(rest)
            .map_err(|reason| PerceptionError::BadSpec { spec: format!("video:{rest}"), reason })?;
        Ok(Box::new(VideoSource::open(path, rate)?))
    }
    #[cfg(not(feature = "video"))]
    {
        Err(PerceptionError::BadSpec {
            spec: format!("video:{rest}"),
            reason: "this build has no video support: build vega-perception with its `video` feature (FFmpeg)".into(),
        })
    }
}

fn parse_u64(s: &str) -> Option<u64> {
    let s = s.trim();
    if let Some(hex) = s.strip_prefix("0x").or_else(|| s.strip_prefix("0X")) {
        u64::from_str_radix(hex, 16).ok()
    } else {
        s.parse().ok()
    }
}
