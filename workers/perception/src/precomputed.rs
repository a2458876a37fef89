//! `precomputed:DIR`: frames whose geometry and detections were computed offline by the models of the
//! paper (MoGe-2 point maps, Florence-2 `<OD>` detections), read from a folder.
//!
//! # Folder layout
//!
//! Every frame is a group of files sharing a stem `S` (any name; frames are ordered by sorting the stems
//! byte-wise, and frame id `k` is the `k`-th stem):
//!
//! ```text
//! DIR/
//!   meta.json              optional: {"name", "description", "models": [...], "frame_rate": 30.0,
//!                          "rgb": "video:clip.mp4@10"}
//!   intrinsics.json        optional: intrinsics for every frame without its own file (format below)
//!   S.points.npy           required: MoGe-2 `points`, H×W×3 float32 (float64 accepted), metres, OpenCV
//!                          camera frame (x right, y down, z forward), C order
//!   S.mask.npy             optional: MoGe-2 `mask`, H×W bool or uint8 (non-zero = valid); without it
//!                          every finite point is valid
//!   S.png | S.jpg | S.jpeg the RGB image the models saw, H×W: required unless meta.json names a video
//!   S.od.json              optional: Florence-2 `<OD>` output, `{"bboxes": [[x1, y1, x2, y2], …],
//!                          "labels": […]}` (or wrapped in `{"<OD>": …}`), boxes in pixels
//!   S.intrinsics.json      optional: this frame's intrinsics
//! ```
//!
//! An intrinsics file is either MoGe-2's normalised 3×3 matrix, bare or as `{"intrinsics": [[…]]}`:
//! `[[fx/W, 0, cx/W], [0, fy/H, cy/H], [0, 0, 1]]` in normalised image coordinates where the image spans
//! [0, 1] and pixel `u`'s centre is at `(u + 0.5) / W` (so the principal point of a centred camera is
//! 0.5, 0.5), or pixel intrinsics `{"fx", "fy", "cx", "cy"}` with pixel centres at integer coordinates (the
//! crate's convention). The normalised form is converted with `fx = K00·W`, `cx = K02·W − 0.5` (and the
//! same with H for y). When a frame has no intrinsics at all, they are fitted to its point map by least
//! squares (`u = fx·x/z + cx`, `v = fy·y/z + cy` over the valid points), as MoGe-2 itself recovers focal
//! lengths from its points.
//!
//! A point is valid where the mask is non-zero and all three coordinates are finite; invalid points are
//! stored as NaN with mask 0, the invariant of [`Frame`]. Timestamps are `k / frame_rate` (30 Hz unless
//! `meta.json` says otherwise). Unknown keys in `meta.json` are an error.
//!
//! # RGB from a video
//!
//! When the models ran on a video, `meta.json` may name it instead of one image per frame:
//! `"rgb": "video:clip.mp4@10"` (a `video:PATH[@FPS]` source spec; a relative path is relative to `DIR`).
//! Frame id `k` (the `k`-th stem) then takes its RGB *and its timestamp* from frame `k` of that video
//! source, sampled exactly as `video:` samples it; so the models must have been run on the frames that
//! source gives (the same rate). The folder then holds no `S.png` / `S.jpg` (an error if it does, so two
//! images never compete), `frame_rate` must be absent (the video's pts are the timestamps), and the video
//! must have at least as many frames as there are stems.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::{Detection, Frame, FrameSource, Intrinsics, PerceptionError, SourceInfo};

/// Frame rate used for timestamps when `meta.json` gives none (Hz).
pub const DEFAULT_PRECOMPUTED_FRAME_RATE: f64 = 30.0;

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct Meta {
    name: Option<String>,
    description: Option<String>,
    models: Option<Vec<String>>,
    frame_rate: Option<f64>,
    rgb: Option<String>,
}

#[derive(Clone, Debug)]
struct FrameFiles {
    stem: String,
    points: PathBuf,
    mask: Option<PathBuf>,
    /// None when the RGB comes from the folder's video.
    image: Option<PathBuf>,
    detections: Option<PathBuf>,
    intrinsics: Option<PathBuf>,
}

/// A folder of precomputed model outputs (see the module docs for the layout).
#[derive(Clone, Debug)]
pub struct PrecomputedSource {
    dir: PathBuf,
    name: String,
    description: Option<String>,
    models: Vec<String>,
    period_ns: f64,
    default_intrinsics: Option<PathBuf>,
    frames: Vec<FrameFiles>,
    /// The video named by `meta.json`'s `rgb`, with its spec as written.
    video: Option<(String, std::sync::Arc<dyn FrameSource>)>,
}

impl PrecomputedSource {
    /// Lists the folder's frames; reads nothing else yet (frames are read by [`FrameSource::frame`]).
    pub fn open(dir: impl AsRef<Path>) -> Result<Self, PerceptionError> {
        let dir = dir.as_ref().to_path_buf();
        let err = |reason: String| PerceptionError::Manifest { path: dir.clone(), reason };
        let entries = std::fs::read_dir(&dir).map_err(|source| PerceptionError::Io { frame: None, path: dir.clone(), source })?;
        let mut names: Vec<String> = Vec::new();
        for e in entries {
            let e = e.map_err(|source| PerceptionError::Io { frame: None, path: dir.clone(), source })?;
            if let Some(n) = e.file_name().to_str() {
                names.push(n.to_string());
            }
        }
        names.sort();
        let has = |n: &str| names.binary_search_by(|x| x.as_str().cmp(n)).is_ok();
        let meta: Meta = if has("meta.json") {
            let p = dir.join("meta.json");
            let text = std::fs::read_to_string(&p).map_err(|source| PerceptionError::Io { frame: None, path: p.clone(), source })?;
            serde_json::from_str(&text).map_err(|e| PerceptionError::Manifest { path: p, reason: e.to_string() })?
        } else {
            Meta::default()
        };
        let mut frames = Vec::new();
        for n in &names {
            let Some(stem) = n.strip_suffix(".points.npy") else { continue };
            let image = ["png", "jpg", "jpeg", "PNG", "JPG", "JPEG"].iter().map(|ext| format!("{stem}.{ext}")).find(|f| has(f));
            let image = match (image, &meta.rgb) {
                (Some(f), None) => Some(dir.join(f)),
                (None, Some(_)) => None,
                (None, None) => return Err(err(format!("frame {stem:?} has {n} but no {stem}.png / {stem}.jpg image"))),
                (Some(f), Some(v)) => {
                    return Err(err(format!(
                        "meta.json takes the RGB from {v:?}, but frame {stem:?} also has its own image {f}: keep one"
                    )));
                }
            };
            let opt = |suffix: &str| {
                let f = format!("{stem}{suffix}");
                has(&f).then(|| dir.join(f))
            };
            frames.push(FrameFiles {
                stem: stem.to_string(),
                points: dir.join(n),
                mask: opt(".mask.npy"),
                image,
                detections: opt(".od.json"),
                intrinsics: opt(".intrinsics.json"),
            });
        }
        if frames.is_empty() {
            return Err(err("no frames: expected files named <stem>.points.npy".into()));
        }
        let video = match &meta.rgb {
            None => None,
            Some(spec) => {
                if meta.frame_rate.is_some() {
                    return Err(err(format!(
                        "meta.json: frame_rate and rgb {spec:?} are exclusive (the video's timestamps are used)"
                    )));
                }
                let rest = spec.trim().strip_prefix("video:").ok_or_else(|| {
                    err(format!("meta.json: rgb {spec:?} must be a video:PATH[@FPS] spec"))
                })?;
                let resolved = if Path::new(rest).is_absolute() { rest.to_string() } else { dir.join(rest).display().to_string() };
                let source = crate::open_video(&resolved)?;
                let n = source.len().unwrap_or(u64::MAX);
                if n < frames.len() as u64 {
                    return Err(err(format!(
                        "meta.json: {spec:?} has {n} frames, fewer than the folder's {} point maps",
                        frames.len()
                    )));
                }
                Some((spec.clone(), std::sync::Arc::from(source)))
            }
        };
        let rate = meta.frame_rate.unwrap_or(DEFAULT_PRECOMPUTED_FRAME_RATE);
        if !(rate.is_finite() && rate > 0.0) {
            return Err(err(format!("meta.json: frame_rate {rate} must be > 0")));
        }
        let name = meta
            .name
            .unwrap_or_else(|| dir.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default());
        Ok(Self {
            default_intrinsics: has("intrinsics.json").then(|| dir.join("intrinsics.json")),
            dir,
            name,
            description: meta.description,
            models: meta.models.unwrap_or_default(),
            period_ns: 1e9 / rate,
            frames,
            video,
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The stem of frame `id`'s files.
    pub fn stem(&self, id: u64) -> Option<&str> {
        usize::try_from(id).ok().and_then(|i| self.frames.get(i)).map(|f| f.stem.as_str())
    }
}

impl FrameSource for PrecomputedSource {
    fn describe(&self) -> SourceInfo {
        let mut description =
            format!("precomputed folder {:?} ({}): {} frames", self.dir.display().to_string(), self.name, self.frames.len());
        if let Some(d) = &self.description {
            description.push_str(": ");
            description.push_str(d);
        }
        if let Some((spec, _)) = &self.video {
            description.push_str(&format!("; RGB and timestamps from {spec}"));
        }
        SourceInfo {
            spec: format!("precomputed:{}", self.dir.display()),
            kind: "precomputed".into(),
            description,
            models: self.models.clone(),
        }
    }

    fn len(&self) -> Option<u64> {
        Some(self.frames.len() as u64)
    }

    fn frame(&self, id: u64) -> Result<Frame, PerceptionError> {
        let files = crate::frame_entry(&self.frames, id)?;
        let decode_err = |path: &Path, reason: String| PerceptionError::Decode { frame: id, path: path.to_path_buf(), reason };

        let bytes = read(id, &files.points)?;
        let pts = Npy::parse(&bytes).map_err(|r| decode_err(&files.points, r))?;
        let (h, w) = match pts.shape.as_slice() {
            [h, w, 3] => (*h, *w),
            s => return Err(decode_err(&files.points, format!("points have shape {s:?}, expected (H, W, 3)"))),
        };
        let (width, height) = (u32::try_from(w), u32::try_from(h));
        let (Ok(width), Ok(height)) = (width, height) else {
            return Err(decode_err(&files.points, format!("{w}×{h} is too large")));
        };
        let mut points = pts.to_points().map_err(|r| decode_err(&files.points, r))?;

        let mut mask = match &files.mask {
            Some(p) => {
                let bytes = read(id, p)?;
                let m = Npy::parse(&bytes).map_err(|r| decode_err(p, r))?;
                if m.shape != [h, w] {
                    return Err(decode_err(p, format!("mask has shape {:?}, expected ({h}, {w})", m.shape)));
                }
                m.to_mask().map_err(|r| decode_err(p, r))?
            }
            None => vec![1u8; w * h],
        };
        for (p, m) in points.iter_mut().zip(mask.iter_mut()) {
            let valid = *m != 0 && p.iter().all(|c| c.is_finite());
            *m = u8::from(valid);
            if !valid {
                *p = [f32::NAN; 3];
            }
        }

        let (rgb, timestamp_ns) = match (&files.image, &self.video) {
            (Some(path), _) => {
                let image_bytes = read(id, path)?;
                let image = image::load_from_memory(&image_bytes).map_err(|e| decode_err(path, e.to_string()))?;
                if (image.width(), image.height()) != (width, height) {
                    return Err(PerceptionError::SizeMismatch {
                        frame: id,
                        what: "image",
                        path: path.clone(),
                        expected_width: width,
                        expected_height: height,
                        actual_width: image.width(),
                        actual_height: image.height(),
                    });
                }
                (image.into_rgb8().into_raw(), (id as f64 * self.period_ns).round() as u64)
            }
            (None, Some((spec, video))) => {
                let img = video.image(id)?;
                if (img.width, img.height) != (width, height) {
                    return Err(PerceptionError::SizeMismatch {
                        frame: id,
                        what: "video picture",
                        path: PathBuf::from(spec),
                        expected_width: width,
                        expected_height: height,
                        actual_width: img.width,
                        actual_height: img.height,
                    });
                }
                (img.rgb, img.timestamp_ns)
            }
            (None, None) => return Err(decode_err(&files.points, "no image".into())),
        };

        let detections: Vec<Detection> = match &files.detections {
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .map_err(|source| PerceptionError::Io { frame: Some(id), path: p.clone(), source })?;
                crate::rgbd::parse_detections(&text)
                    .map_err(|reason| PerceptionError::Detections { frame: id, path: p.clone(), reason })?
            }
            None => Vec::new(),
        };

        let intrinsics = match files.intrinsics.as_ref().or(self.default_intrinsics.as_ref()) {
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .map_err(|source| PerceptionError::Io { frame: Some(id), path: p.clone(), source })?;
                parse_intrinsics(&text, width, height).map_err(|r| decode_err(p, r))?
            }
            None => fit_intrinsics(&points, &mask, width, height)
                .ok_or_else(|| decode_err(&files.points, "no intrinsics file and too few valid points to fit them".into()))?,
        };
        intrinsics.validate().map_err(|r| decode_err(&files.points, format!("intrinsics: {r}")))?;

        Ok(Frame {
            id,
            timestamp_ns,
            width,
            height,
            rgb,
            points,
            mask,
            intrinsics,
            detections,
            truth: None,
        })
    }
}

fn read(id: u64, path: &Path) -> Result<Vec<u8>, PerceptionError> {
    std::fs::read(path).map_err(|source| PerceptionError::Io { frame: Some(id), path: path.to_path_buf(), source })
}

/// Parses an intrinsics file (normalised MoGe-2 3×3, bare or under "intrinsics", or pixel fx/fy/cx/cy).
fn parse_intrinsics(text: &str, width: u32, height: u32) -> Result<Intrinsics, String> {
    let v: serde_json::Value = serde_json::from_str(text).map_err(|e| e.to_string())?;
    let (w, h) = (width as f64, height as f64);
    let num = |v: &serde_json::Value, what: &str| v.as_f64().ok_or_else(|| format!("{what} is not a number"));
    if let Some(obj) = v.as_object()
        && obj.contains_key("fx")
    {
        let get = |k: &str| obj.get(k).ok_or_else(|| format!("missing {k:?}")).and_then(|x| num(x, k));
        return Ok(Intrinsics { fx: get("fx")?, fy: get("fy")?, cx: get("cx")?, cy: get("cy")?, width, height });
    }
    let m = v.get("intrinsics").unwrap_or(&v);
    let rows = m.as_array().filter(|r| r.len() == 3).ok_or("expected a 3×3 matrix or {\"fx\", \"fy\", \"cx\", \"cy\"}")?;
    let mut k = [[0.0f64; 3]; 3];
    for (i, row) in rows.iter().enumerate() {
        let row = row.as_array().filter(|r| r.len() == 3).ok_or("expected a 3×3 matrix")?;
        for (j, x) in row.iter().enumerate() {
            k[i][j] = num(x, "matrix entry")?;
        }
    }
    if k[0][1] != 0.0 || k[1][0] != 0.0 || k[2] != [0.0, 0.0, 1.0] {
        return Err(format!("not a pinhole matrix without skew: {k:?}"));
    }
    Ok(Intrinsics { fx: k[0][0] * w, fy: k[1][1] * h, cx: k[0][2] * w - 0.5, cy: k[1][2] * h - 0.5, width, height })
}

/// Least-squares pinhole fit `u = fx·x/z + cx`, `v = fy·y/z + cy` over the valid points (pixel `(u, v)` at
/// index `v · width + u`); `None` with fewer than 16 valid points or a degenerate spread.
pub fn fit_intrinsics(points: &[[f32; 3]], mask: &[u8], width: u32, height: u32) -> Option<Intrinsics> {
    let w = width as usize;
    // Sums for the two independent 1-D regressions.
    let (mut n, mut sa, mut su, mut saa, mut sau) = (0.0f64, 0.0, 0.0, 0.0, 0.0);
    let (mut sb, mut sv, mut sbb, mut sbv) = (0.0f64, 0.0, 0.0, 0.0);
    for (i, (p, &m)) in points.iter().zip(mask).enumerate() {
        if m == 0 || p[2] <= 0.0 {
            continue;
        }
        let (a, b) = (p[0] as f64 / p[2] as f64, p[1] as f64 / p[2] as f64);
        let (u, v) = ((i % w) as f64, (i / w) as f64);
        n += 1.0;
        sa += a;
        su += u;
        saa += a * a;
        sau += a * u;
        sb += b;
        sv += v;
        sbb += b * b;
        sbv += b * v;
    }
    if n < 16.0 {
        return None;
    }
    let (da, db) = (n * saa - sa * sa, n * sbb - sb * sb);
    if !(da > 0.0 && db > 0.0) {
        return None;
    }
    let fx = (n * sau - sa * su) / da;
    let fy = (n * sbv - sb * sv) / db;
    let cx = (su - fx * sa) / n;
    let cy = (sv - fy * sb) / n;
    Some(Intrinsics { fx, fy, cx, cy, width, height })
}

/// A parsed `.npy` array (format versions 1–3, little-endian or byte-order-free dtypes, C order).
struct Npy<'a> {
    dtype: String,
    shape: Vec<usize>,
    data: &'a [u8],
}

impl<'a> Npy<'a> {
    fn parse(bytes: &'a [u8]) -> Result<Self, String> {
        if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
            return Err("not a .npy file (bad magic)".into());
        }
        let (header_len, start) = match bytes[6] {
            1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
            2 | 3 if bytes.len() >= 12 => (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12),
            v => return Err(format!("unsupported .npy version {v}")),
        };
        let header = bytes
            .get(start..start + header_len)
            .and_then(|h| std::str::from_utf8(h).ok())
            .ok_or("truncated or non-UTF-8 .npy header")?;
        let field = |key: &str| -> Result<&str, String> {
            let at = header.find(&format!("'{key}'")).ok_or_else(|| format!("header lacks {key:?}"))?;
            let rest = header[at + key.len() + 2..].trim_start();
            rest.strip_prefix(':').map(str::trim_start).ok_or_else(|| format!("malformed {key:?}"))
        };
        let descr = field("descr")?;
        let dtype = descr
            .strip_prefix('\'')
            .and_then(|d| d.split('\'').next())
            .ok_or("malformed descr")?
            .to_string();
        if field("fortran_order")?.starts_with("True") {
            return Err("Fortran-order arrays are not supported; save with np.ascontiguousarray".into());
        }
        let shape_text = field("shape")?;
        let inner = shape_text.strip_prefix('(').and_then(|s| s.split(')').next()).ok_or("malformed shape")?;
        let shape = inner
            .split(',')
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .map(|s| s.parse::<usize>().map_err(|e| format!("shape entry {s:?}: {e}")))
            .collect::<Result<Vec<_>, _>>()?;
        let item = match dtype.as_str() {
            "<f4" => 4,
            "<f8" => 8,
            "|b1" | "|u1" | "<u1" | "|i1" => 1,
            d => return Err(format!("unsupported dtype {d:?} (expected <f4, <f8, |b1 or |u1)")),
        };
        let count = shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d)).ok_or("shape overflows")?;
        let data_start = start + header_len;
        let need = count.checked_mul(item).ok_or("shape overflows")?;
        let data = bytes
            .get(data_start..data_start + need)
            .ok_or_else(|| format!("holds {} data bytes, shape {shape:?} needs {need}", bytes.len().saturating_sub(data_start)))?;
        Ok(Self { dtype, shape, data })
    }

    fn to_points(&self) -> Result<Vec<[f32; 3]>, String> {
        match self.dtype.as_str() {
            "<f4" => Ok(self
                .data
                .chunks_exact(12)
                .map(|c| {
                    let f = |k: usize| f32::from_le_bytes([c[k], c[k + 1], c[k + 2], c[k + 3]]);
                    [f(0), f(4), f(8)]
                })
                .collect()),
            "<f8" => Ok(self
                .data
                .chunks_exact(24)
                .map(|c| {
                    let f = |k: usize| {
                        let mut b = [0u8; 8];
                        b.copy_from_slice(&c[k..k + 8]);
                        f64::from_le_bytes(b) as f32
                    };
                    [f(0), f(8), f(16)]
                })
                .collect()),
            d => Err(format!("points must be float32 or float64, found {d:?}")),
        }
    }

    fn to_mask(&self) -> Result<Vec<u8>, String> {
        match self.dtype.as_str() {
            "|b1" | "|u1" | "<u1" | "|i1" => Ok(self.data.iter().map(|&b| u8::from(b != 0)).collect()),
            d => Err(format!("mask must be bool or uint8, found {d:?}")),
        }
    }
}

/// Writes a C-order `.npy` (version 1.0) of `shape` with dtype `descr` (`<f4`, `|b1`, `|u1`) from raw
/// little-endian `data`; for exporting precomputed folders and for tests.
pub fn write_npy(path: &Path, descr: &str, shape: &[usize], data: &[u8]) -> std::io::Result<()> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_text = if dims.len() == 1 { format!("({},)", dims[0]) } else { format!("({})", dims.join(", ")) };
    let mut header = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_text}, }}");
    // Magic (6) + version (2) + length (2) + header + '\n' is a multiple of 64.
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + data.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(data);
    std::fs::write(path, out)
}

/// Writes `frame` into `dir` in this source's layout under `stem` (points, mask as bool, PNG image,
/// Florence-2 detections, normalised intrinsics): what an offline MoGe-2 + Florence-2 run would leave.
pub fn write_frame(dir: &Path, stem: &str, frame: &Frame) -> Result<(), PerceptionError> {
    let io = |path: PathBuf| move |source| PerceptionError::Io { frame: Some(frame.id), path, source };
    let (w, h) = (frame.width as usize, frame.height as usize);
    let p = dir.join(format!("{stem}.points.npy"));
    let mut pts = Vec::with_capacity(w * h * 12);
    for q in &frame.points {
        for c in q {
            pts.extend_from_slice(&c.to_le_bytes());
        }
    }
    write_npy(&p, "<f4", &[h, w, 3], &pts).map_err(io(p.clone()))?;
    let p = dir.join(format!("{stem}.mask.npy"));
    let mask: Vec<u8> = frame.mask.iter().map(|&m| u8::from(m != 0)).collect();
    write_npy(&p, "|b1", &[h, w], &mask).map_err(io(p.clone()))?;
    let p = dir.join(format!("{stem}.png"));
    image::save_buffer(&p, &frame.rgb, frame.width, frame.height, image::ExtendedColorType::Rgb8)
        .map_err(|e| PerceptionError::Decode { frame: frame.id, path: p.clone(), reason: e.to_string() })?;
    let p = dir.join(format!("{stem}.od.json"));
    let bboxes: Vec<[f32; 4]> = frame.detections.iter().map(|d| d.bbox).collect();
    let labels: Vec<&str> = frame.detections.iter().map(|d| d.label.as_str()).collect();
    let od = serde_json::json!({ "<OD>": { "bboxes": bboxes, "labels": labels } });
    std::fs::write(&p, od.to_string()).map_err(io(p.clone()))?;
    let p = dir.join(format!("{stem}.intrinsics.json"));
    let k = &frame.intrinsics;
    let (wf, hf) = (frame.width as f64, frame.height as f64);
    let m = serde_json::json!([[k.fx / wf, 0.0, (k.cx + 0.5) / wf], [0.0, k.fy / hf, (k.cy + 0.5) / hf], [0.0, 0.0, 1.0]]);
    std::fs::write(&p, serde_json::json!({ "intrinsics": m }).to_string()).map_err(io(p.clone()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{SyntheticParams, SyntheticSource};

    fn tempdir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("vega-precomputed-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn bits(p: &[[f32; 3]]) -> Vec<u32> {
        p.iter().flat_map(|q| q.map(f32::to_bits)).collect()
    }

    #[test]
    fn a_folder_written_from_the_synthetic_source_reads_back_the_same_frames() {
        let params = SyntheticParams { width: 96, height: 72, ..SyntheticParams::default() };
        let synth = SyntheticSource::new(7, params).unwrap();
        let dir = tempdir("roundtrip");
        let originals: Vec<Frame> = (0..3).map(|id| synth.frame(id).unwrap()).collect();
        for (k, f) in originals.iter().enumerate() {
            write_frame(&dir, &format!("frame_{k:04}"), f).unwrap();
        }
        // Frame 2 carries no intrinsics file of its own: the folder-wide file applies.
        std::fs::rename(dir.join("frame_0002.intrinsics.json"), dir.join("intrinsics.json")).unwrap();
        std::fs::write(dir.join("meta.json"), r#"{"name": "moge", "models": ["MoGe-2 ViT-L", "Florence-2-large"], "frame_rate": 10}"#).unwrap();

        let src = PrecomputedSource::open(&dir).unwrap();
        assert_eq!(src.len(), Some(3));
        assert_eq!(src.describe().kind, "precomputed");
        assert_eq!(src.describe().models, vec!["MoGe-2 ViT-L", "Florence-2-large"]);
        for (k, want) in originals.iter().enumerate() {
            let got = src.frame(k as u64).unwrap();
            assert_eq!((got.width, got.height), (want.width, want.height));
            assert_eq!(bits(&got.points), bits(&want.points), "frame {k}: points bit-identical");
            assert_eq!(got.mask, want.mask, "frame {k}: mask");
            assert_eq!(got.rgb, want.rgb, "frame {k}: PNG is lossless");
            assert_eq!(got.detections, want.detections, "frame {k}: detections");
            let (a, b) = (got.intrinsics, want.intrinsics);
            for (x, y) in [(a.fx, b.fx), (a.fy, b.fy), (a.cx, b.cx), (a.cy, b.cy)] {
                assert!((x - y).abs() < 1e-9, "frame {k}: intrinsics {a:?} vs {b:?}");
            }
            assert_eq!(got.timestamp_ns, k as u64 * 100_000_000);
        }
        assert!(matches!(src.frame(3), Err(PerceptionError::FrameOutOfRange { id: 3, len: 3 })));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn missing_intrinsics_are_fitted_and_masks_may_be_uint8_or_absent() {
        let params = SyntheticParams { width: 80, height: 60, ..SyntheticParams::default() };
        let want = SyntheticSource::new(3, params).unwrap().frame(0).unwrap();
        let dir = tempdir("fit");
        write_frame(&dir, "a", &want).unwrap();
        std::fs::remove_file(dir.join("a.intrinsics.json")).unwrap();
        write_npy(&dir.join("a.mask.npy"), "|u1", &[60, 80], &want.mask).unwrap();
        let got = PrecomputedSource::open(&dir).unwrap().frame(0).unwrap();
        assert_eq!(got.mask, want.mask);
        let (a, b) = (got.intrinsics, want.intrinsics);
        assert!((a.fx - b.fx).abs() < 1e-2 * b.fx && (a.cx - b.cx).abs() < 0.05, "{a:?} vs {b:?}");
        // Without a mask every finite point is valid: the synthetic invalid points are NaN.
        std::fs::remove_file(dir.join("a.mask.npy")).unwrap();
        let got = PrecomputedSource::open(&dir).unwrap().frame(0).unwrap();
        assert_eq!(got.mask, want.mask);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn bad_folders_and_files_are_typed_errors() {
        let dir = tempdir("bad");
        assert!(matches!(PrecomputedSource::open(&dir), Err(PerceptionError::Manifest { .. })));
        write_npy(&dir.join("x.points.npy"), "<f4", &[2, 2, 3], &[0u8; 48]).unwrap();
        assert!(matches!(PrecomputedSource::open(&dir), Err(PerceptionError::Manifest { .. })), "no image");
        image::save_buffer(dir.join("x.png"), &[0u8; 12], 2, 2, image::ExtendedColorType::Rgb8).unwrap();
        let src = PrecomputedSource::open(&dir).unwrap();
        // All-zero points: no intrinsics can be fitted.
        assert!(matches!(src.frame(0), Err(PerceptionError::Decode { .. })));
        std::fs::write(dir.join("x.points.npy"), b"\x93NUMPY\x01\x00garbage").unwrap();
        assert!(matches!(src.frame(0), Err(PerceptionError::Decode { .. })));
        write_npy(&dir.join("x.points.npy"), "<i4", &[2, 2, 3], &[0u8; 48]).unwrap();
        assert!(matches!(src.frame(0), Err(PerceptionError::Decode { .. })));
        write_npy(&dir.join("x.points.npy"), "<f4", &[2, 2, 3], &[0u8; 40]).unwrap();
        assert!(matches!(src.frame(0), Err(PerceptionError::Decode { .. })), "truncated data");
        std::fs::write(dir.join("meta.json"), r#"{"nmae": "typo"}"#).unwrap();
        assert!(matches!(PrecomputedSource::open(&dir), Err(PerceptionError::Manifest { .. })));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn intrinsics_files_in_both_forms() {
        let k = parse_intrinsics(r#"[[0.8, 0, 0.5], [0, 1.0, 0.5], [0, 0, 1]]"#, 640, 480).unwrap();
        assert_eq!((k.fx, k.fy, k.cx, k.cy), (512.0, 480.0, 319.5, 239.5));
        let k = parse_intrinsics(r#"{"fx": 500, "fy": 501, "cx": 320, "cy": 240}"#, 640, 480).unwrap();
        assert_eq!((k.fx, k.fy, k.cx, k.cy), (500.0, 501.0, 320.0, 240.0));
        assert!(parse_intrinsics(r#"[[1, 0.1, 0.5], [0, 1, 0.5], [0, 0, 1]]"#, 4, 4).is_err());
        assert!(parse_intrinsics(r#"{"fx": 1}"#, 4, 4).is_err());
    }
}
