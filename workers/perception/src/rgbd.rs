//! RGB-D folders: colour + 16-bit depth images described by a TOML manifest (format in the crate docs).
//!
//! Opening a source reads and checks the manifest and lists the frames; images are read and decoded only
//! when a frame is asked for, so a source over thousands of frames opens instantly and any frame can be
//! produced alone.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::{Detection, Frame, FrameSource, Intrinsics, PerceptionError, SourceInfo};

/// Default depth divisor (raw units per metre): millimetres.
pub const DEFAULT_DEPTH_DIVISOR: f64 = 1000.0;
/// Default valid depth range (metres).
pub const DEFAULT_MIN_DEPTH: f64 = 0.1;
/// Default upper end of the valid depth range (metres).
pub const DEFAULT_MAX_DEPTH: f64 = 20.0;
/// Default frame rate for frames without timestamps (Hz).
pub const DEFAULT_FRAME_RATE: f64 = 30.0;

/// How 16-bit depth values map to metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DepthEncoding {
    /// `metres = raw / divisor` (TUM: 5000, millimetres: 1000).
    Scale { divisor: f64 },
    /// SUN3D's bit-rotated millimetres: `mm = ((raw >> 3) | (raw << 13)) & 0xFFFF`, `metres = mm / divisor`.
    Sun3d { divisor: f64 },
}

impl DepthEncoding {
    /// Metres for a raw value (0 stays 0 = invalid).
    #[inline]
    pub fn metres(&self, raw: u16) -> f64 {
        match *self {
            DepthEncoding::Scale { divisor } => raw as f64 / divisor,
            DepthEncoding::Sun3d { divisor } => raw.rotate_right(3) as f64 / divisor,
        }
    }

    fn describe(&self) -> String {
        match self {
            DepthEncoding::Scale { divisor } => format!("depth = raw / {divisor}"),
            DepthEncoding::Sun3d { divisor } => {
                format!("depth = sun3d bit-rotated raw / {divisor}")
            }
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ManifestToml {
    name: Option<String>,
    description: Option<String>,
    models: Option<Vec<String>>,
    frame_rate: Option<f64>,
    intrinsics: IntrinsicsToml,
    depth: Option<DepthToml>,
    frames: Option<Vec<FrameToml>>,
    color_dir: Option<String>,
    depth_dir: Option<String>,
    detections_dir: Option<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct IntrinsicsToml {
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    width: u32,
    height: u32,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct DepthToml {
    encoding: Option<String>,
    divisor: Option<f64>,
    min: Option<f64>,
    max: Option<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FrameToml {
    color: String,
    depth: String,
    timestamp: Option<f64>,
    detections: Option<String>,
}

/// One frame's files.
#[derive(Clone, Debug, PartialEq)]
struct FrameFiles {
    color: PathBuf,
    depth: PathBuf,
    detections: Option<PathBuf>,
    timestamp_ns: u64,
}

/// A source over an RGB-D folder described by a manifest.
#[derive(Clone, Debug)]
pub struct RgbdSource {
    manifest: PathBuf,
    name: String,
    description: Option<String>,
    models: Vec<String>,
    intrinsics: Intrinsics,
    encoding: DepthEncoding,
    min_depth: f64,
    max_depth: f64,
    frames: Vec<FrameFiles>,
}

impl RgbdSource {
    /// Reads and checks a manifest and lists its frames (no image is read yet).
    pub fn open(manifest: impl AsRef<Path>) -> Result<Self, PerceptionError> {
        let path = manifest.as_ref().to_path_buf();
        let err = |reason: String| PerceptionError::Manifest {
            path: path.clone(),
            reason,
        };
        let text = std::fs::read_to_string(&path).map_err(|source| PerceptionError::Io {
            frame: None,
            path: path.clone(),
            source,
        })?;
        let m: ManifestToml =
            toml::from_str(&text).map_err(|e| err(e.to_string().trim_end().to_string()))?;
        let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        let resolve = |p: &str| {
            if Path::new(p).is_absolute() {
                PathBuf::from(p)
            } else {
                base.join(p)
            }
        };

        let i = &m.intrinsics;
        let intrinsics = Intrinsics {
            fx: i.fx,
            fy: i.fy,
            cx: i.cx,
            cy: i.cy,
            width: i.width,
            height: i.height,
        };
        intrinsics
            .validate()
            .map_err(|r| err(format!("[intrinsics]: {r}")))?;

        let depth = m.depth.unwrap_or(DepthToml {
            encoding: None,
            divisor: None,
            min: None,
            max: None,
        });
        let divisor = depth.divisor.unwrap_or(DEFAULT_DEPTH_DIVISOR);
        if !(divisor.is_finite() && divisor > 0.0) {
            return Err(err(format!(
                "[depth] divisor {divisor} must be finite and > 0"
            )));
        }
        let encoding = match depth.encoding.as_deref().unwrap_or("scale") {
            "scale" => DepthEncoding::Scale { divisor },
            "sun3d" => DepthEncoding::Sun3d { divisor },
            other => {
                return Err(err(format!(
                    "[depth] encoding {other:?} is not one of \"scale\", \"sun3d\""
                )));
            }
        };
        let min_depth = depth.min.unwrap_or(DEFAULT_MIN_DEPTH);
        let max_depth = depth.max.unwrap_or(DEFAULT_MAX_DEPTH);
        if !(min_depth.is_finite()
            && max_depth.is_finite()
            && 0.0 <= min_depth
            && min_depth < max_depth)
        {
            return Err(err(format!(
                "[depth] min {min_depth} and max {max_depth} must satisfy 0 <= min < max"
            )));
        }
        let frame_rate = m.frame_rate.unwrap_or(DEFAULT_FRAME_RATE);
        if !(frame_rate.is_finite() && frame_rate > 0.0) {
            return Err(err(format!(
                "frame_rate {frame_rate} must be finite and > 0"
            )));
        }
        let period_ns = 1e9 / frame_rate;
        let index_time = |k: usize| (k as f64 * period_ns).round() as u64;

        let frames = match (&m.frames, &m.color_dir, &m.depth_dir) {
            (Some(list), None, None) => {
                if m.detections_dir.is_some() {
                    return Err(err(
                        "detections_dir pairs with color_dir/depth_dir; with [[frames]] give each \
                                    frame its own `detections`"
                            .into(),
                    ));
                }
                if list.is_empty() {
                    return Err(err("[[frames]] is empty".into()));
                }
                let n_stamped = list.iter().filter(|f| f.timestamp.is_some()).count();
                if n_stamped != 0 && n_stamped != list.len() {
                    return Err(err(format!(
                        "{n_stamped} of {} frames have a timestamp: give every frame one or none",
                        list.len()
                    )));
                }
                let mut frames = Vec::with_capacity(list.len());
                for (k, f) in list.iter().enumerate() {
                    let timestamp_ns = match f.timestamp {
                        Some(t) if (0.0..1.8e10).contains(&t) => (t * 1e9).round() as u64,
                        Some(t) => {
                            return Err(err(format!(
                                "frame {k}: timestamp {t} is not a time in seconds >= 0"
                            )));
                        }
                        None => index_time(k),
                    };
                    frames.push(FrameFiles {
                        color: resolve(&f.color),
                        depth: resolve(&f.depth),
                        detections: f.detections.as_deref().map(resolve),
                        timestamp_ns,
                    });
                }
                frames
            }
            (None, Some(color_dir), Some(depth_dir)) => {
                let colors = list_images(&resolve(color_dir)).map_err(&err)?;
                let depths = list_images(&resolve(depth_dir)).map_err(&err)?;
                if colors.len() != depths.len() {
                    return Err(err(format!(
                        "color_dir {color_dir:?} holds {} images but depth_dir {depth_dir:?} holds {}",
                        colors.len(),
                        depths.len()
                    )));
                }
                if colors.is_empty() {
                    return Err(err(format!(
                        "color_dir {color_dir:?} holds no .png/.jpg/.jpeg images"
                    )));
                }
                let det_dir = m.detections_dir.as_deref().map(resolve);
                colors
                    .into_iter()
                    .zip(depths)
                    .enumerate()
                    .map(|(k, (color, depth))| {
                        let detections = det_dir.as_ref().map(|d| {
                            let stem = color.file_stem().unwrap_or_default();
                            d.join(stem).with_extension("json")
                        });
                        FrameFiles {
                            color,
                            depth,
                            detections,
                            timestamp_ns: index_time(k),
                        }
                    })
                    .collect()
            }
            (None, None, None) => {
                return Err(err(
                    "no frames: give [[frames]] entries or color_dir and depth_dir".into(),
                ));
            }
            (Some(_), _, _) => {
                return Err(err(
                    "give either [[frames]] or color_dir/depth_dir, not both".into(),
                ));
            }
            (None, Some(_), None) => return Err(err("color_dir needs depth_dir".into())),
            (None, None, Some(_)) => return Err(err("depth_dir needs color_dir".into())),
        };

        let name = m.name.clone().unwrap_or_else(|| {
            path.file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default()
        });
        Ok(Self {
            manifest: path,
            name,
            description: m.description,
            models: m.models.unwrap_or_default(),
            intrinsics,
            encoding,
            min_depth,
            max_depth,
            frames,
        })
    }

    pub fn intrinsics(&self) -> Intrinsics {
        self.intrinsics
    }

    pub fn encoding(&self) -> DepthEncoding {
        self.encoding
    }

    /// The valid depth range `[min, max]` in metres.
    pub fn depth_range(&self) -> [f64; 2] {
        [self.min_depth, self.max_depth]
    }

    /// The manifest path this source was opened from.
    pub fn manifest_path(&self) -> &Path {
        &self.manifest
    }

    fn check_size(
        &self,
        id: u64,
        what: &'static str,
        path: &Path,
        w: u32,
        h: u32,
    ) -> Result<(), PerceptionError> {
        let k = &self.intrinsics;
        if (w, h) != (k.width, k.height) {
            return Err(PerceptionError::SizeMismatch {
                frame: id,
                what,
                path: path.to_path_buf(),
                expected_width: k.width,
                expected_height: k.height,
                actual_width: w,
                actual_height: h,
            });
        }
        Ok(())
    }
}

/// The images of a folder, sorted by file name.
fn list_images(dir: &Path) -> Result<Vec<PathBuf>, String> {
    let entries =
        std::fs::read_dir(dir).map_err(|e| format!("cannot list {}: {e}", dir.display()))?;
    let mut files = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| format!("cannot list {}: {e}", dir.display()))?;
        let path = entry.path();
        let is_image = path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg"));
        if is_image && path.is_file() {
            files.push(path);
        }
    }
    files.sort();
    Ok(files)
}

fn read_bytes(id: u64, path: &Path) -> Result<Vec<u8>, PerceptionError> {
    std::fs::read(path).map_err(|source| PerceptionError::Io {
        frame: Some(id),
        path: path.to_path_buf(),
        source,
    })
}

fn decode(id: u64, path: &Path, bytes: &[u8]) -> Result<image::DynamicImage, PerceptionError> {
    let decode_err = |reason: String| PerceptionError::Decode {
        frame: id,
        path: path.to_path_buf(),
        reason,
    };
    let reader = image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| decode_err(e.to_string()))?;
    if reader.format().is_none() {
        return Err(decode_err("not a PNG or JPEG file".into()));
    }
    reader.decode().map_err(|e| decode_err(e.to_string()))
}

#[derive(Deserialize)]
struct OdJson {
    bboxes: Vec<Vec<f64>>,
    labels: Vec<String>,
}

/// Parses Florence-2 `<OD>` JSON, bare (`{"bboxes", "labels"}`) or wrapped (`{"<OD>": {...}}`).
pub(crate) fn parse_detections(text: &str) -> Result<Vec<Detection>, String> {
    let value: serde_json::Value = serde_json::from_str(text).map_err(|e| e.to_string())?;
    let inner = match value.get("<OD>") {
        Some(inner) => inner.clone(),
        None => value,
    };
    let od: OdJson = serde_json::from_value(inner).map_err(|e| {
        format!("expected {{\"bboxes\": [[x1, y1, x2, y2], ...], \"labels\": [...]}}: {e}")
    })?;
    if od.bboxes.len() != od.labels.len() {
        return Err(format!(
            "{} boxes but {} labels",
            od.bboxes.len(),
            od.labels.len()
        ));
    }
    od.bboxes
        .iter()
        .zip(od.labels)
        .enumerate()
        .map(|(k, (b, label))| {
            if b.len() != 4 {
                return Err(format!(
                    "box {k} has {} numbers, expected 4 (x1, y1, x2, y2)",
                    b.len()
                ));
            }
            let bbox = [b[0] as f32, b[1] as f32, b[2] as f32, b[3] as f32];
            if bbox.iter().any(|x| !x.is_finite()) {
                return Err(format!("box {k} is not finite in f32: {b:?}"));
            }
            Ok(Detection { label, bbox })
        })
        .collect()
}

impl FrameSource for RgbdSource {
    fn describe(&self) -> SourceInfo {
        let k = &self.intrinsics;
        let mut description = format!(
            "RGB-D folder {:?} ({}): {} frames, {}x{} px, fx {} fy {} cx {} cy {}, {}, valid {}-{} m",
            self.name,
            self.manifest.display(),
            self.frames.len(),
            k.width,
            k.height,
            k.fx,
            k.fy,
            k.cx,
            k.cy,
            self.encoding.describe(),
            self.min_depth,
            self.max_depth
        );
        if let Some(d) = &self.description {
            description = format!("{d}; {description}");
        }
        SourceInfo {
            spec: format!("rgbd:{}", self.manifest.display()),
            kind: "rgbd".into(),
            description,
            models: self.models.clone(),
        }
    }

    fn len(&self) -> Option<u64> {
        Some(self.frames.len() as u64)
    }

    fn frame(&self, id: u64) -> Result<Frame, PerceptionError> {
        let files = crate::frame_entry(&self.frames, id)?;
        let k = self.intrinsics;

        let depth_bytes = read_bytes(id, &files.depth)?;
        let depth_image = decode(id, &files.depth, &depth_bytes)?;
        let depth = match depth_image {
            image::DynamicImage::ImageLuma16(d) => d,
            other => {
                return Err(PerceptionError::Decode {
                    frame: id,
                    path: files.depth.clone(),
                    reason: format!(
                        "depth must be a single-channel 16-bit image, found {:?}",
                        other.color()
                    ),
                });
            }
        };
        self.check_size(
            id,
            "depth image",
            &files.depth,
            depth.width(),
            depth.height(),
        )?;

        let color_bytes = read_bytes(id, &files.color)?;
        let color = decode(id, &files.color, &color_bytes)?;
        self.check_size(
            id,
            "colour image",
            &files.color,
            color.width(),
            color.height(),
        )?;
        let rgb = color.into_rgb8().into_raw();

        let detections = match &files.detections {
            Some(path) => {
                let text = std::fs::read_to_string(path).map_err(|source| PerceptionError::Io {
                    frame: Some(id),
                    path: path.clone(),
                    source,
                })?;
                parse_detections(&text).map_err(|reason| PerceptionError::Detections {
                    frame: id,
                    path: path.clone(),
                    reason,
                })?
            }
            None => Vec::new(),
        };

        let (w, h) = (k.width as usize, k.height as usize);
        let raw = depth.as_raw();
        let mut points = vec![[f32::NAN; 3]; w * h];
        let mut mask = vec![0u8; w * h];
        let (fx, fy, cx, cy) = (k.fx, k.fy, k.cx, k.cy);
        for v in 0..h {
            let yv = (v as f64 - cy) / fy;
            for u in 0..w {
                let i = v * w + u;
                let r = raw[i];
                if r == 0 {
                    continue;
                }
                let z = self.encoding.metres(r);
                if !(z >= self.min_depth && z <= self.max_depth) {
                    continue;
                }
                let xu = (u as f64 - cx) / fx;
                points[i] = [(xu * z) as f32, (yv * z) as f32, z as f32];
                mask[i] = 1;
            }
        }

        Ok(Frame {
            id,
            timestamp_ns: files.timestamp_ns,
            width: k.width,
            height: k.height,
            rgb,
            points,
            mask,
            intrinsics: k,
            detections,
            truth: None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sun3d_rotation_matches_the_formula() {
        for raw in [0u16, 1, 8, 0x1234, 0xFFFF, 40000] {
            let mm = (((raw as u32) >> 3) | ((raw as u32) << 13)) & 0xFFFF;
            assert_eq!(
                DepthEncoding::Sun3d { divisor: 1000.0 }.metres(raw),
                mm as f64 / 1000.0
            );
        }
        assert_eq!(DepthEncoding::Scale { divisor: 5000.0 }.metres(10000), 2.0);
    }

    #[test]
    fn florence_detections_parse_bare_and_wrapped() {
        let bare = r#"{"bboxes": [[1, 2, 30.5, 40]], "labels": ["chair"]}"#;
        let wrapped = r#"{"<OD>": {"bboxes": [[1, 2, 30.5, 40]], "labels": ["chair"]}}"#;
        let want = vec![Detection {
            label: "chair".into(),
            bbox: [1.0, 2.0, 30.5, 40.0],
        }];
        assert_eq!(parse_detections(bare).unwrap(), want);
        assert_eq!(parse_detections(wrapped).unwrap(), want);
        assert!(
            parse_detections(r#"{"bboxes": [[1, 2, 3]], "labels": ["x"]}"#)
                .unwrap_err()
                .contains("4")
        );
        assert!(
            parse_detections(r#"{"bboxes": [], "labels": ["x"]}"#)
                .unwrap_err()
                .contains("labels")
        );
        assert!(parse_detections("not json").is_err());
    }
}
