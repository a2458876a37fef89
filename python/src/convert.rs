//! Shard records → plain Python objects (dicts, tuples, NumPy arrays). The arrays take over the records'
//! `Vec`s: no element is copied on the way to Python.

use numpy::IntoPyArray;
use numpy::ndarray::{Array2, Array3};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyList};
use vega_shard::{FrameRecord, GoalKindRecord, GoalRecord, TrajectoryRecord};

use crate::errors::value_err;

/// How the image of a frame is handed over.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ImageMode {
    /// Decoded RGB, H×W×3 uint8 (optionally resized).
    Rgb,
    /// The stored JPEG bytes, undecoded.
    Jpeg,
    /// No image.
    Skip,
}

impl ImageMode {
    pub fn parse(s: &str) -> PyResult<Self> {
        match s {
            "rgb" => Ok(ImageMode::Rgb),
            "jpeg" => Ok(ImageMode::Jpeg),
            "none" => Ok(ImageMode::Skip),
            other => Err(value_err(format!("image must be \"rgb\", \"jpeg\" or \"none\", got {other:?}"))),
        }
    }
}

/// A frame after the GIL-free work: the record and, when asked for, its decoded (resized) pixels.
pub struct DecodedFrame {
    pub record: FrameRecord,
    /// `(pixels, height, width)`, H×W×3 row-major (or 3×H×W when `chw`).
    pub rgb: Option<(Vec<u8>, usize, usize)>,
    pub chw: bool,
}

/// A flat `Vec` as an `(n, k)` array (the `Vec` becomes the array's buffer).
fn array2<'py, T: numpy::Element>(py: Python<'py>, data: Vec<T>, n: usize, k: usize) -> PyResult<Bound<'py, PyAny>> {
    let a = Array2::from_shape_vec((n, k), data).map_err(|e| value_err(format!("array shape ({n}, {k}): {e}")))?;
    Ok(a.into_pyarray(py).into_any())
}

/// The f64 closest to the shortest decimal form of `v` (0.05f32 → 0.05, not 0.05000000074505806): for
/// periods and grid parameters, which people multiply by counts; it rounds back to the same f32.
/// Coordinates (waypoints, boxes, paths) are widened exactly instead.
fn shortest_f64(v: f32) -> f64 {
    v.to_string().parse().unwrap_or(v as f64)
}

fn goal_kind(kind: GoalKindRecord) -> &'static str {
    match kind {
        GoalKindRecord::Object => "object",
        GoalKindRecord::FreeSpace => "free_space",
    }
}

fn goal_dict<'py>(py: Python<'py>, g: GoalRecord) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let modalities: Vec<&str> = g.modalities().iter().map(|m| m.as_str()).collect();
    d.set_item("index", g.index)?;
    d.set_item("kind", goal_kind(g.kind))?;
    d.set_item("label", g.label)?;
    d.set_item("box", g.bbox.map(|b| (b[0] as f64, b[1] as f64, b[2] as f64, b[3] as f64)))?;
    d.set_item("waypoint", (g.waypoint[0] as f64, g.waypoint[1] as f64))?;
    d.set_item("modalities", modalities)?;
    Ok(d)
}

pub fn trajectory_dict<'py>(py: Python<'py>, t: TrajectoryRecord) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let (h, n_poses, n_path) = (t.controls.len(), t.poses.len(), t.path_100hz.len());
    d.set_item("goal_index", t.goal_index)?;
    d.set_item("dt", shortest_f64(t.dt))?;
    d.set_item("path_dt", shortest_f64(t.path_dt))?;
    d.set_item("path", array2(py, t.path_100hz.into_flattened(), n_path, 2)?)?;
    d.set_item("poses", array2(py, t.poses.into_flattened(), n_poses, 3)?)?;
    d.set_item("controls", array2(py, t.controls.into_flattened(), h, 2)?)?;
    d.set_item("cost", t.cost)?;
    d.set_item("reached", t.reached)?;
    d.set_item("collision_free", t.collision_free)?;
    d.set_item("min_clearance", t.min_clearance as f64)?;
    d.set_item("final_dist", t.final_dist as f64)?;
    d.set_item("closest_dist", t.closest_dist as f64)?;
    Ok(d)
}

fn bbox_tuple(b: [f32; 4]) -> (f64, f64, f64, f64) {
    (b[0] as f64, b[1] as f64, b[2] as f64, b[3] as f64)
}

/// The frame as a dict (keys documented in `vega_bench.Frame`). `grids == false` leaves out the ESDF and
/// class arrays (`None`).
pub fn frame_dict<'py>(py: Python<'py>, frame: DecodedFrame, image: ImageMode, grids: bool) -> PyResult<Bound<'py, PyDict>> {
    let DecodedFrame { record: r, rgb, chw } = frame;
    let d = PyDict::new(py);
    d.set_item("frame_id", r.frame_id)?;
    d.set_item("timestamp_ns", r.timestamp_ns)?;
    d.set_item("width", r.width)?;
    d.set_item("height", r.height)?;
    d.set_item("intrinsics", (r.intrinsics[0], r.intrinsics[1], r.intrinsics[2], r.intrinsics[3]))?;
    match (image, rgb) {
        (ImageMode::Rgb, Some((px, h, w))) => {
            let shape = if chw { (3, h, w) } else { (h, w, 3) };
            let a = Array3::from_shape_vec(shape, px).map_err(|e| value_err(format!("image shape: {e}")))?;
            d.set_item("rgb", a.into_pyarray(py))?;
        }
        _ => d.set_item("rgb", py.None())?,
    }
    match image {
        ImageMode::Jpeg => d.set_item("jpeg", PyBytes::new(py, &r.rgb_jpeg))?,
        _ => d.set_item("jpeg", py.None())?,
    }
    let spec = r.esdf.spec;
    if grids {
        d.set_item("esdf", array2(py, r.esdf.data, spec.nx, spec.ny)?)?;
        let cs = r.classes.spec;
        d.set_item("classes", array2(py, r.classes.data, cs.nx, cs.ny)?)?;
    } else {
        d.set_item("esdf", py.None())?;
        d.set_item("classes", py.None())?;
    }
    d.set_item("origin", (shortest_f64(spec.origin_x), shortest_f64(spec.origin_y)))?;
    d.set_item("resolution", shortest_f64(spec.resolution))?;
    d.set_item("shape", (spec.nx, spec.ny))?;

    let p = r.plane;
    let plane = PyDict::new(py);
    plane.set_item("normal", (p.normal[0], p.normal[1], p.normal[2]))?;
    plane.set_item("offset", p.offset)?;
    plane.set_item("n_inliers", p.n_inliers)?;
    plane.set_item("inlier_ratio", p.inlier_ratio)?;
    plane.set_item("rms_residual", p.rms_residual)?;
    d.set_item("plane", plane)?;

    let l = r.leveling;
    let lev = PyDict::new(py);
    lev.set_item("rotation", array2(py, l.rotation.concat(), 3, 3)?)?;
    lev.set_item("translation", (l.translation[0], l.translation[1], l.translation[2]))?;
    lev.set_item("camera_height", l.camera_height)?;
    lev.set_item("pitch", l.pitch)?;
    lev.set_item("roll", l.roll)?;
    d.set_item("leveling", lev)?;

    d.set_item("n_valid", r.n_valid)?;
    let counts = PyDict::new(py);
    counts.set_item("free", r.counts.free)?;
    counts.set_item("occupied", r.counts.occupied)?;
    counts.set_item("unknown", r.counts.unknown)?;
    d.set_item("counts", counts)?;

    let dets = PyList::empty(py);
    for (label, b) in r.detections {
        dets.append((label, bbox_tuple(b)))?;
    }
    d.set_item("detections", dets)?;

    let goals = PyList::empty(py);
    for g in r.goals {
        goals.append(goal_dict(py, g)?)?;
    }
    d.set_item("goals", goals)?;
    let trajs = PyList::empty(py);
    for t in r.trajectories {
        trajs.append(trajectory_dict(py, t)?)?;
    }
    d.set_item("trajectories", trajs)?;

    let dropped = PyList::empty(py);
    for x in r.dropped {
        let dd = PyDict::new(py);
        dd.set_item("label", x.label)?;
        dd.set_item("box", bbox_tuple(x.bbox))?;
        dd.set_item("code", x.code)?;
        dd.set_item("message", x.message)?;
        dropped.append(dd)?;
    }
    d.set_item("dropped", dropped)?;
    Ok(d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shortest_f64_is_the_decimal_and_rounds_back_to_the_same_f32() {
        assert_eq!(shortest_f64(0.05), 0.05);
        assert_eq!(shortest_f64(0.01), 0.01);
        assert_eq!(shortest_f64(-5.0), -5.0);
        for v in [0.05f32, 0.1, 1.0 / 3.0, 1e-7, 123456.79, f32::MAX, f32::MIN_POSITIVE] {
            assert_eq!(shortest_f64(v) as f32, v);
        }
    }
}
