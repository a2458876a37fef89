//! The `python:MODULE:FUNCTION@SOURCE` frame source: a user's Python function (a model such as MoGe-2 or
//! Florence-2, or anything else) turns the RGB of another source's frames into point maps and detections.
//!
//! For each frame the host takes the image of frame `id` from `SOURCE` (any `vega-perception` spec:
//! `video:clip.mp4@5`, `rgbd:…`, `precomputed:…`, `synthetic`), calls `FUNCTION(rgb)` with `rgb` a
//! C-contiguous `numpy.uint8` array of shape `(H, W, 3)`, and makes a [`Frame`] of what it returns: a dict
//! with the keys (all optional, no others)
//!
//! | key | value |
//! |---|---|
//! | `"points"` | `(H, W, 3)` float32 (float64 accepted) camera-frame points in metres, OpenCV axes (x right, y down, z forward) |
//! | `"mask"` | `(H, W)` bool or uint8, non-zero = valid; without it, every finite point is valid |
//! | `"detections"` | `[{"label": str, "bbox": [x1, y1, x2, y2]}, …]`, or Florence-2's `{"bboxes": [[…], …], "labels": […]}` (bare or under `"<OD>"`), pixels |
//! | `"intrinsics"` | pixels, pixel centres at integer coordinates: `{"fx", "fy", "cx", "cy"}` or a 3×3 matrix |
//!
//! What the function leaves out comes from `SOURCE` (its points, mask, detections or intrinsics); a frame
//! with no points from either (a video and a function that returns none) is an error naming the frame.
//! Intrinsics known to neither are fitted to the points by least squares, as MoGe-2 recovers its focal
//! length. Numpy arrays and anything with `.tolist()` are accepted where lists are. Shapes, dtypes and
//! keys are checked; every error names the frame and the key, and a Python exception becomes an error of
//! that frame carrying the traceback.
//!
//! The key design decision: the interpreter is initialised explicitly once ([`initialize`]; no pyo3
//! `auto-initialize`, whose features would unify into the `vega_bench` extension module's build), and calls
//! into the function are serialised by a lock taken *before* attaching to the interpreter, so at most one
//! frame is inside Python at a time even when the function releases the GIL (torch does) — a model is
//! rarely safe to run from several threads — while decoding the inner source's frames and assembling the
//! outputs run in parallel on the rayon threads that ask for frames. The lock is never waited for while
//! attached, so it cannot deadlock with the GIL.
//!
//! `sys.path` gets the current directory (as `python -c` does), the site-packages of `$VIRTUAL_ENV` when
//! set, and `$PYTHONPATH` as usual; `sys.argv` is `["vega"]` (some libraries read it).

use std::path::Path;
use std::sync::{Mutex, OnceLock};

use numpy::{PyArrayDyn, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyString};
use vega_perception::{Detection, Frame, FrameSource, ImageFrame, Intrinsics, PerceptionError, SourceInfo};

/// The keys a model function may return.
pub const OUTPUT_KEYS: [&str; 4] = ["points", "mask", "detections", "intrinsics"];

/// Errors while opening a `python:` source (per-frame errors are [`PerceptionError::Model`]).
#[derive(Debug, thiserror::Error)]
pub enum PyHostError {
    #[error("bad source spec {spec:?}: {reason}")]
    BadSpec { spec: String, reason: String },
    #[error("python: cannot import module {module:?}: {reason}")]
    Import { module: String, reason: String },
    #[error("python: {module}:{function}: {reason}")]
    Function { module: String, function: String, reason: String },
    #[error("python: {0}")]
    Interpreter(String),
    #[error(transparent)]
    Source(#[from] PerceptionError),
}

/// A parsed `python:MODULE:FUNCTION@SOURCE` spec.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PythonSpec {
    /// Dotted module name, e.g. `vega_bench.adapters.moge`.
    pub module: String,
    /// Attribute path in the module, e.g. `infer` or `Model.infer`.
    pub function: String,
    /// The spec of the source that gives the RGB.
    pub inner: String,
}

impl PythonSpec {
    /// Parses `python:MODULE:FUNCTION@SOURCE`. Module and function names hold no `:` or `@`, so the first
    /// `@` ends the function and everything after it is the inner spec, `@`s included
    /// (`python:m:f@video:clip.mp4@5`).
    pub fn parse(spec: &str) -> Result<Self, PyHostError> {
        let spec = spec.trim();
        let bad = |reason: &str| PyHostError::BadSpec { spec: spec.to_string(), reason: reason.to_string() };
        let rest = spec.strip_prefix("python:").ok_or_else(|| bad("expected python:MODULE:FUNCTION@SOURCE"))?;
        let (target, inner) = rest
            .split_once('@')
            .ok_or_else(|| bad("expected python:MODULE:FUNCTION@SOURCE, e.g. python:vega_bench.adapters.moge:infer@video:clip.mp4@5"))?;
        let (module, function) = target.split_once(':').ok_or_else(|| bad("expected MODULE:FUNCTION before the @"))?;
        let dotted_ident = |s: &str| {
            !s.is_empty()
                && s.split('.').all(|p| {
                    let mut c = p.chars();
                    c.next().is_some_and(|f| f.is_alphabetic() || f == '_') && c.all(|x| x.is_alphanumeric() || x == '_')
                })
        };
        if !dotted_ident(module) {
            return Err(bad(&format!("module {module:?} is not a dotted Python name")));
        }
        if !dotted_ident(function) {
            return Err(bad(&format!("function {function:?} is not a (dotted) Python name")));
        }
        let inner = inner.trim();
        if inner.is_empty() {
            return Err(bad("no source after the @"));
        }
        if inner.starts_with("python:") {
            return Err(bad("python: sources do not nest; call both models from one function (see vega_bench.adapters.combined)"));
        }
        Ok(Self { module: module.to_string(), function: function.to_string(), inner: inner.to_string() })
    }
}

/// Initialises the embedded interpreter once (later calls return the first outcome): `sys.argv`, the
/// current directory and `$VIRTUAL_ENV`'s site-packages on `sys.path`, numpy importable.
pub fn initialize() -> Result<(), PyHostError> {
    static INIT: OnceLock<Result<(), String>> = OnceLock::new();
    INIT.get_or_init(|| {
        Python::initialize();
        Python::attach(|py| -> PyResult<()> {
            let sys = py.import("sys")?;
            if sys.getattr("argv").is_err() || sys.getattr("argv")?.len()? == 0 {
                sys.setattr("argv", PyList::new(py, ["vega"])?)?;
            }
            let path = sys.getattr("path")?;
            if let Ok(cwd) = std::env::current_dir() {
                path.call_method1("insert", (0, cwd.display().to_string()))?;
            }
            if let Some(venv) = std::env::var_os("VIRTUAL_ENV") {
                let version = py.version_info();
                let site = Path::new(&venv).join(format!("lib/python{}.{}/site-packages", version.major, version.minor));
                py.import("site")?.call_method1("addsitedir", (site.display().to_string(),))?;
            }
            py.import("numpy").map(|_| ())
        })
        .map_err(|e| Python::attach(|py| format_exception(py, &e)))
    })
    .clone()
    .map_err(|e| PyHostError::Interpreter(format!("initialising the embedded interpreter failed (is numpy installed?): {e}")))
}

/// Prepends `dir` to `sys.path` (for modules outside the current directory and `$PYTHONPATH`).
pub fn add_sys_path(dir: &Path) -> Result<(), PyHostError> {
    initialize()?;
    Python::attach(|py| -> PyResult<()> {
        let path = py.import("sys")?.getattr("path")?;
        let dir = dir.display().to_string();
        if !path.contains(&dir)? {
            path.call_method1("insert", (0, dir))?;
        }
        Ok(())
    })
    .map_err(|e| PyHostError::Interpreter(Python::attach(|py| format_exception(py, &e))))
}

/// A Python function applied to another source's frames (see the crate docs).
pub struct PythonSource {
    spec: PythonSpec,
    inner: Box<dyn FrameSource>,
    function: Py<PyAny>,
    models: Vec<String>,
    /// Serialises calls into the function (taken before attaching to the interpreter, never while attached).
    call: Mutex<()>,
}

impl PythonSource {
    /// Opens `python:MODULE:FUNCTION@SOURCE`, opening `SOURCE` with [`vega_perception::open_source`].
    pub fn open(spec: &str) -> Result<Self, PyHostError> {
        let parsed = PythonSpec::parse(spec)?;
        let inner = vega_perception::open_source(&parsed.inner)?;
        Self::with_inner(parsed, inner)
    }

    /// Imports the module and looks the function up, over an already opened inner source.
    pub fn with_inner(spec: PythonSpec, inner: Box<dyn FrameSource>) -> Result<Self, PyHostError> {
        initialize()?;
        let (function, models) = Python::attach(|py| -> Result<(Py<PyAny>, Vec<String>), PyHostError> {
            let module = py.import(spec.module.as_str()).map_err(|e| PyHostError::Import {
                module: spec.module.clone(),
                reason: format_exception(py, &e),
            })?;
            let fn_err = |reason: String| PyHostError::Function {
                module: spec.module.clone(),
                function: spec.function.clone(),
                reason,
            };
            let mut obj = module.clone().into_any();
            for part in spec.function.split('.') {
                obj = obj.getattr(part).map_err(|e| fn_err(format!("no attribute {part:?}: {}", format_exception(py, &e))))?;
            }
            if !obj.is_callable() {
                return Err(fn_err(format!("is a {}, not callable", type_name(&obj))));
            }
            let models = match module.getattr("MODELS") {
                Ok(m) => {
                    let m = if m.is_callable() { m.call0().map_err(|e| fn_err(format!("MODELS(): {}", format_exception(py, &e))))? } else { m };
                    m.extract::<Vec<String>>().map_err(|_| fn_err("the module's MODELS must be a list of strings (or a function returning one)".into()))?
                }
                Err(_) => vec![format!("python:{}:{}", spec.module, spec.function)],
            };
            Ok((obj.unbind(), models))
        })?;
        Ok(Self { spec, inner, function, models, call: Mutex::new(()) })
    }

    /// The inner (RGB) source.
    pub fn inner(&self) -> &dyn FrameSource {
        self.inner.as_ref()
    }

    fn spec_string(&self) -> String {
        format!("python:{}:{}@{}", self.spec.module, self.spec.function, self.spec.inner)
    }

    fn model_err(&self, frame: u64, reason: String) -> PerceptionError {
        PerceptionError::Model { frame, spec: format!("python:{}:{}", self.spec.module, self.spec.function), reason }
    }

    /// Calls the function on one image and parses its output (serialised; see the crate docs).
    fn call(&self, image: &ImageFrame) -> Result<ModelOutput, PerceptionError> {
        let id = image.id;
        let (w, h) = (image.width as usize, image.height as usize);
        let _serial = self.call.lock().unwrap_or_else(|p| p.into_inner());
        Python::attach(|py| {
            let rgb = numpy::ndarray::Array3::from_shape_vec((h, w, 3), image.rgb.clone())
                .map_err(|e| self.model_err(id, format!("image buffer: {e}")))?;
            let rgb = numpy::IntoPyArray::into_pyarray(rgb, py);
            let out = self
                .function
                .bind(py)
                .call1((rgb,))
                .map_err(|e| self.model_err(id, format!("the function raised:\n{}", format_exception(py, &e))))?;
            parse_output(&out, w, h).map_err(|reason| self.model_err(id, reason))
        })
    }
}

/// What a model function returned, checked and copied out of Python.
#[derive(Debug, Default)]
struct ModelOutput {
    points: Option<Vec<[f32; 3]>>,
    mask: Option<Vec<u8>>,
    detections: Option<Vec<Detection>>,
    intrinsics: Option<[f64; 4]>,
}

impl FrameSource for PythonSource {
    fn describe(&self) -> SourceInfo {
        let inner = self.inner.describe();
        let mut models = self.models.clone();
        models.extend(inner.models);
        SourceInfo {
            spec: self.spec_string(),
            kind: "python".into(),
            description: format!("Python {}:{} on {}", self.spec.module, self.spec.function, inner.description),
            models,
        }
    }

    fn len(&self) -> Option<u64> {
        self.inner.len()
    }

    fn frame(&self, id: u64) -> Result<Frame, PerceptionError> {
        // The inner source's work (decoding, depth) runs outside the interpreter, in parallel.
        let base = if self.inner.has_geometry() { Some(self.inner.frame(id)?) } else { None };
        let image = match &base {
            Some(f) => ImageFrame {
                id: f.id,
                timestamp_ns: f.timestamp_ns,
                width: f.width,
                height: f.height,
                rgb: f.rgb.clone(),
                intrinsics: Some(f.intrinsics),
            },
            None => self.inner.image(id)?,
        };
        let out = self.call(&image)?;
        merge(image, base, out).map_err(|reason| self.model_err(id, reason))
    }

    fn image(&self, id: u64) -> Result<ImageFrame, PerceptionError> {
        self.inner.image(id)
    }
}

/// Combines the function's output with the inner source's frame (see the crate docs for precedence).
fn merge(image: ImageFrame, base: Option<Frame>, out: ModelOutput) -> Result<Frame, String> {
    let (width, height) = (image.width, image.height);
    let n = width as usize * height as usize;
    let from_model = out.points.is_some();
    let (mut points, base_mask, base_det, truth) = match base {
        Some(f) => (Some(f.points), Some(f.mask), Some(f.detections), f.truth),
        None => (None, None, None, None),
    };
    if let Some(p) = out.points {
        points = Some(p);
    }
    let mut points = points.ok_or("the function returned no \"points\" and the source gives RGB only (no depth)")?;
    let mut mask = match (out.mask, from_model) {
        (Some(m), _) => m,
        (None, true) => vec![1; n],
        (None, false) => base_mask.unwrap_or_else(|| vec![1; n]),
    };
    if points.len() != n || mask.len() != n {
        return Err(format!("{} points and {} mask values for a {width}x{height} image", points.len(), mask.len()));
    }
    for (p, m) in points.iter_mut().zip(mask.iter_mut()) {
        let valid = *m != 0 && p.iter().all(|c| c.is_finite());
        *m = u8::from(valid);
        if !valid {
            *p = [f32::NAN; 3];
        }
    }
    let intrinsics = match (out.intrinsics, image.intrinsics) {
        (Some([fx, fy, cx, cy]), _) => Intrinsics { fx, fy, cx, cy, width, height },
        (None, Some(k)) if !from_model => k,
        (None, known) => match vega_perception::fit_intrinsics(&points, &mask, width, height) {
            Some(k) => k,
            None => known.ok_or("no \"intrinsics\" returned or known, and too few valid points to fit them")?,
        },
    };
    intrinsics.validate().map_err(|r| format!("\"intrinsics\": {r}"))?;
    let detections = out.detections.or(base_det).unwrap_or_default();
    Ok(Frame {
        id: image.id,
        timestamp_ns: image.timestamp_ns,
        width,
        height,
        rgb: image.rgb,
        points,
        mask,
        intrinsics,
        detections,
        truth,
    })
}

fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type().name().map(|n| n.to_string()).unwrap_or_else(|_| "?".into())
}

/// The exception with its traceback, as Python prints it.
fn format_exception(py: Python<'_>, err: &PyErr) -> String {
    let formatted = (|| -> PyResult<String> {
        let tb = py.import("traceback")?;
        let lines = tb.call_method1("format_exception", (err.get_type(py), err.value(py), err.traceback(py)))?;
        Ok(PyString::new(py, "").call_method1("join", (lines,))?.extract::<String>()?)
    })();
    formatted.map(|s| s.trim_end().to_string()).unwrap_or_else(|_| err.to_string())
}

/// `obj.tolist()` when it has one (numpy arrays, tensors), else `obj`.
fn listed<'py>(obj: &Bound<'py, PyAny>) -> Bound<'py, PyAny> {
    match obj.getattr("tolist").and_then(|f| f.call0()) {
        Ok(l) => l,
        Err(_) => obj.clone(),
    }
}

fn parse_output(out: &Bound<'_, PyAny>, w: usize, h: usize) -> Result<ModelOutput, String> {
    let dict = out
        .cast::<PyDict>()
        .map_err(|_| format!("the function returned a {}, expected a dict with keys {OUTPUT_KEYS:?}", type_name(out)))?;
    let mut res = ModelOutput::default();
    for (k, v) in dict.iter() {
        let key: String = k.extract().map_err(|_| format!("the returned dict has a non-string key {k}"))?;
        if v.is_none() {
            continue;
        }
        match key.as_str() {
            "points" => res.points = Some(parse_points(&v, w, h).map_err(|e| format!("\"points\": {e}"))?),
            "mask" => res.mask = Some(parse_mask(&v, w, h).map_err(|e| format!("\"mask\": {e}"))?),
            "detections" => res.detections = Some(parse_detections(&v).map_err(|e| format!("\"detections\": {e}"))?),
            "intrinsics" => res.intrinsics = Some(parse_intrinsics(&v).map_err(|e| format!("\"intrinsics\": {e}"))?),
            other => return Err(format!("unknown key {other:?} in the returned dict (expected {OUTPUT_KEYS:?})")),
        }
    }
    Ok(res)
}

fn describe_array(obj: &Bound<'_, PyAny>) -> String {
    match obj.cast::<PyUntypedArray>() {
        Ok(a) => format!("a {} array of shape {:?}", a.dtype(), a.shape()),
        Err(_) => format!("a {} (expected a numpy array; convert tensors with .cpu().numpy())", type_name(obj)),
    }
}

fn parse_points(obj: &Bound<'_, PyAny>, w: usize, h: usize) -> Result<Vec<[f32; 3]>, String> {
    let want = [h, w, 3];
    let check = |shape: &[usize]| {
        if shape == want { Ok(()) } else { Err(format!("shape {shape:?}, expected {want:?} (H, W, 3) to match the image")) }
    };
    if let Ok(a) = obj.cast::<PyArrayDyn<f32>>() {
        check(a.shape())?;
        let v = a.readonly();
        let view = v.as_array();
        let flat: Vec<f32> = view.iter().copied().collect();
        return Ok(flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect());
    }
    if let Ok(a) = obj.cast::<PyArrayDyn<f64>>() {
        check(a.shape())?;
        let v = a.readonly();
        let view = v.as_array();
        let flat: Vec<f32> = view.iter().map(|&x| x as f32).collect();
        return Ok(flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect());
    }
    Err(format!("{}, expected float32 (H, W, 3) = {want:?}", describe_array(obj)))
}

fn parse_mask(obj: &Bound<'_, PyAny>, w: usize, h: usize) -> Result<Vec<u8>, String> {
    let want = [h, w];
    let check = |shape: &[usize]| {
        if shape == want { Ok(()) } else { Err(format!("shape {shape:?}, expected {want:?} (H, W) to match the image")) }
    };
    if let Ok(a) = obj.cast::<PyArrayDyn<bool>>() {
        check(a.shape())?;
        return Ok(a.readonly().as_array().iter().map(|&b| u8::from(b)).collect());
    }
    if let Ok(a) = obj.cast::<PyArrayDyn<u8>>() {
        check(a.shape())?;
        return Ok(a.readonly().as_array().iter().map(|&b| u8::from(b != 0)).collect());
    }
    Err(format!("{}, expected bool or uint8 (H, W) = {want:?}", describe_array(obj)))
}

fn parse_box(obj: &Bound<'_, PyAny>) -> Result<[f32; 4], String> {
    let v: Vec<f64> = listed(obj).extract().map_err(|_| format!("box {obj} is not 4 numbers"))?;
    let b: [f64; 4] = v.try_into().map_err(|v: Vec<f64>| format!("box has {} numbers, expected 4 (x1, y1, x2, y2)", v.len()))?;
    if !b.iter().all(|x| x.is_finite()) {
        return Err(format!("box {b:?} is not finite"));
    }
    Ok(b.map(|x| x as f32))
}

fn parse_detections(obj: &Bound<'_, PyAny>) -> Result<Vec<Detection>, String> {
    if let Ok(d) = obj.cast::<PyDict>() {
        // Florence-2 <OD>: {"bboxes": [...], "labels": [...]}, possibly under "<OD>".
        if let Some(inner) = d.get_item("<OD>").map_err(|e| e.to_string())? {
            return parse_detections(&inner);
        }
        let boxes = d.get_item("bboxes").map_err(|e| e.to_string())?.ok_or("a dict of detections needs \"bboxes\" and \"labels\"")?;
        let labels = d.get_item("labels").map_err(|e| e.to_string())?.ok_or("a dict of detections needs \"bboxes\" and \"labels\"")?;
        let boxes = listed(&boxes);
        let labels: Vec<String> = listed(&labels).extract().map_err(|_| "\"labels\" must be a list of strings".to_string())?;
        let boxes: Vec<Bound<'_, PyAny>> = boxes.extract().map_err(|_| "\"bboxes\" must be a list of [x1, y1, x2, y2]".to_string())?;
        if boxes.len() != labels.len() {
            return Err(format!("{} bboxes but {} labels", boxes.len(), labels.len()));
        }
        return boxes
            .iter()
            .zip(labels)
            .enumerate()
            .map(|(i, (b, label))| Ok(Detection { label, bbox: parse_box(b).map_err(|e| format!("detection {i}: {e}"))? }))
            .collect();
    }
    let items: Vec<Bound<'_, PyAny>> = listed(obj)
        .extract()
        .map_err(|_| format!("a {}: expected a list of {{\"label\", \"bbox\"}} or {{\"bboxes\", \"labels\"}}", type_name(obj)))?;
    items
        .iter()
        .enumerate()
        .map(|(i, item)| {
            let d = item.cast::<PyDict>().map_err(|_| format!("detection {i} is a {}, expected a dict", type_name(item)))?;
            let label = d
                .get_item("label")
                .map_err(|e| e.to_string())?
                .ok_or_else(|| format!("detection {i} has no \"label\""))?
                .extract::<String>()
                .map_err(|_| format!("detection {i}: \"label\" is not a string"))?;
            let bbox = d.get_item("bbox").map_err(|e| e.to_string())?.ok_or_else(|| format!("detection {i} has no \"bbox\""))?;
            Ok(Detection { label, bbox: parse_box(&bbox).map_err(|e| format!("detection {i}: {e}"))? })
        })
        .collect()
}

fn parse_intrinsics(obj: &Bound<'_, PyAny>) -> Result<[f64; 4], String> {
    if let Ok(d) = obj.cast::<PyDict>() {
        let get = |k: &str| -> Result<f64, String> {
            d.get_item(k)
                .map_err(|e| e.to_string())?
                .ok_or_else(|| format!("missing {k:?} (expected fx, fy, cx, cy in pixels)"))?
                .extract::<f64>()
                .map_err(|_| format!("{k:?} is not a number"))
        };
        return Ok([get("fx")?, get("fy")?, get("cx")?, get("cy")?]);
    }
    let m: Vec<Vec<f64>> = listed(obj).extract().map_err(|_| {
        format!("a {}: expected {{\"fx\", \"fy\", \"cx\", \"cy\"}} or a 3×3 pixel matrix", type_name(obj))
    })?;
    if m.len() != 3 || m.iter().any(|r| r.len() != 3) {
        return Err("expected a 3×3 matrix".into());
    }
    if m[0][1] != 0.0 || m[1][0] != 0.0 || m[2] != [0.0, 0.0, 1.0] {
        return Err(format!("not a pinhole matrix without skew: {m:?}"));
    }
    if m[0][0] < 4.0 && m[1][1] < 4.0 && m[0][2] <= 1.0 && m[1][2] <= 1.0 {
        return Err(format!(
            "{m:?} looks normalised (MoGe-2's convention): convert to pixels, fx = K[0][0]·W, cx = K[0][2]·W − 0.5"
        ));
    }
    Ok([m[0][0], m[1][1], m[0][2], m[1][2]])
}
