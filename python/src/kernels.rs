//! The geometry and planning kernels for Python: the paper's signed ESDF of a class grid, one MPPI plan,
//! the straight-line baseline.

use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray2, PyReadonlyArray2};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use vega_geometry::{CellClass, Grid, GridSpec, UnknownPolicy};
use vega_mppi::{EsdfView, MppiParams, NoiseKey, Planner};
use vega_shard::StraightParams;

use crate::errors::value_err;

fn grid_spec(nx: usize, ny: usize, resolution: f32, origin: (f32, f32)) -> PyResult<GridSpec> {
    if nx == 0 || ny == 0 {
        return Err(value_err(format!("the grid is {nx}×{ny}, it needs at least one cell")));
    }
    if !(resolution.is_finite() && resolution > 0.0) {
        return Err(value_err(format!("resolution must be finite and > 0, got {resolution}")));
    }
    if !(origin.0.is_finite() && origin.1.is_finite()) {
        return Err(value_err(format!("origin must be finite, got {origin:?}")));
    }
    Ok(GridSpec { nx, ny, resolution, origin_x: origin.0, origin_y: origin.1 })
}

/// The paper's visibility-aware signed ESDF (metres, on cell centres) of an x-major class grid
/// (`classes[ix, iy]`: 0 free, 1 occupied, 2 unknown). `policy`: `"paper"` (free cells measure to observed
/// occupied cells) or `"unknown_is_obstacle"` (to occupied or unknown cells, nvblox `kOccupied`).
#[pyfunction]
#[pyo3(signature = (classes, resolution, origin = (0.0, -5.0), policy = "paper"))]
pub fn esdf<'py>(
    py: Python<'py>,
    classes: PyReadonlyArray2<'py, u8>,
    resolution: f32,
    origin: (f32, f32),
    policy: &str,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let policy = match policy {
        "paper" => UnknownPolicy::Paper,
        "unknown_is_obstacle" => UnknownPolicy::UnknownIsObstacle,
        other => return Err(value_err(format!("policy must be \"paper\" or \"unknown_is_obstacle\", got {other:?}"))),
    };
    let a = classes.as_array();
    let (nx, ny) = a.dim();
    let spec = grid_spec(nx, ny, resolution, origin)?;
    // Logical (ix, iy) order, whatever the array's strides: x-major like vega's grids.
    let data: Vec<u8> = a.iter().copied().collect();
    if let Some(i) = data.iter().position(|&c| CellClass::from_u8(c).is_none()) {
        return Err(value_err(format!(
            "classes[{}, {}] = {}: classes must be 0 (free), 1 (occupied) or 2 (unknown)",
            i / ny,
            i % ny,
            data[i]
        )));
    }
    let grid = Grid { spec, data };
    let out = py.detach(|| vega_geometry::signed_esdf(&grid, policy));
    let arr = Array2::from_shape_vec((nx, ny), out.data).map_err(|e| value_err(e.to_string()))?;
    Ok(arr.into_pyarray(py))
}

/// Applies `setter(params, name, value)` for each MPPI field name; one list so the dict reader and the
/// defaults agree.
macro_rules! mppi_fields {
    ($m:ident) => {
        $m!(f64: dt, v_min, v_max, w_min, w_max, noise_std_v, noise_std_w, lambda, robot_radius, safety_margin,
            w_terminal, w_min_dist, w_mean_dist, w_clearance, w_collision, w_control, w_smooth, goal_tolerance,
            nominal_heading_gain;
            usize: horizon_steps, samples, iterations, supervision_substeps)
    };
}

fn mppi_params(overrides: Option<&Bound<'_, PyDict>>) -> PyResult<MppiParams> {
    let mut p = MppiParams::default();
    let Some(d) = overrides else { return Ok(p) };
    for (k, v) in d.iter() {
        let name: String = k.extract()?;
        macro_rules! set {
            (f64: $($f:ident),*; usize: $($u:ident),*) => {
                match name.as_str() {
                    $(stringify!($f) => p.$f = v.extract::<f64>().map_err(|_| value_err(format!("MPPI parameter {name} must be a number")))?,)*
                    $(stringify!($u) => p.$u = v.extract::<usize>().map_err(|_| value_err(format!("MPPI parameter {name} must be a non-negative integer")))?,)*
                    _ => return Err(value_err(format!("unknown MPPI parameter {name:?} (see vega_bench.mppi_defaults())"))),
                }
            };
        }
        mppi_fields!(set);
    }
    p.validate().map_err(|e| value_err(e.to_string()))?;
    Ok(p)
}

/// The paper's MPPI parameters (Appendix tables), the defaults of `plan`.
#[pyfunction]
pub fn mppi_defaults(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    let p = MppiParams::default();
    let d = PyDict::new(py);
    macro_rules! put {
        (f64: $($f:ident),*; usize: $($u:ident),*) => {
            $(d.set_item(stringify!($f), p.$f)?;)*
            $(d.set_item(stringify!($u), p.$u)?;)*
        };
    }
    mppi_fields!(put);
    Ok(d)
}

/// One MPPI plan from the robot's start `(0, 0, 0)` toward `goal` over an x-major ESDF (`esdf[ix, iy]`,
/// float32 metres). The noise stream is keyed by `(seed, frame_id, goal_index)` exactly as in the pipeline,
/// so the same key gives the same plan bit for bit. `params` overrides MPPI parameters by name.
/// Returns a dict: path (N, 2), poses (H + 1, 3), controls (H, 2) float32, cost, reached, collision_free,
/// min_clearance, final_dist, closest_dist, dt, path_dt.
#[pyfunction]
#[pyo3(signature = (esdf, goal, resolution = 0.05, origin = (0.0, -5.0), seed = 0, frame_id = 0, goal_index = 0, params = None))]
#[allow(clippy::too_many_arguments)]
pub fn plan<'py>(
    py: Python<'py>,
    esdf: PyReadonlyArray2<'py, f32>,
    goal: (f32, f32),
    resolution: f32,
    origin: (f32, f32),
    seed: u64,
    frame_id: u64,
    goal_index: u32,
    params: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyDict>> {
    let params = mppi_params(params)?;
    let a = esdf.as_array();
    let (nx, ny) = a.dim();
    grid_spec(nx, ny, resolution, origin)?;
    // A private copy: the GIL is released while planning, so the caller's array must not be borrowed.
    let data: Vec<f32> = a.iter().copied().collect();
    let (dt, substeps) = (params.dt, params.supervision_substeps);
    let view = EsdfView { data: &data, nx, ny, resolution, origin_x: origin.0, origin_y: origin.1 };
    let key = NoiseKey { seed, frame_id, goal_index };
    let plan = py
        .detach(|| Planner::new(params).plan(&view, [goal.0, goal.1], key))
        .map_err(|e| value_err(e.to_string()))?;
    let d = PyDict::new(py);
    let arr = |v: Vec<f32>, k: usize| -> PyResult<Bound<'py, PyAny>> {
        let n = v.len() / k;
        Ok(Array2::from_shape_vec((n, k), v).map_err(|e| value_err(e.to_string()))?.into_pyarray(py).into_any())
    };
    d.set_item("path", arr(plan.path_100hz.into_flattened(), 2)?)?;
    d.set_item("poses", arr(plan.poses.into_flattened(), 3)?)?;
    d.set_item("controls", arr(plan.controls.into_flattened(), 2)?)?;
    d.set_item("cost", plan.cost)?;
    d.set_item("reached", plan.reached)?;
    d.set_item("collision_free", plan.collision_free)?;
    d.set_item("min_clearance", plan.min_clearance as f64)?;
    d.set_item("final_dist", plan.final_dist as f64)?;
    d.set_item("closest_dist", plan.closest_dist as f64)?;
    d.set_item("dt", dt)?;
    d.set_item("path_dt", dt / substeps as f64)?;
    Ok(d)
}

/// The straight-line baseline's path for one goal: constant `speed` from `(0, 0)` toward `goal`, stopping
/// on it, sampled every `dt` for `horizon` seconds (`round(horizon / dt) + 1` points, float64).
#[pyfunction]
#[pyo3(signature = (goal, speed = StraightParams::SPEED, dt = StraightParams::DT, horizon = StraightParams::HORIZON))]
pub fn straight_line(py: Python<'_>, goal: (f64, f64), speed: f64, dt: f64, horizon: f64) -> PyResult<Bound<'_, PyArray2<f64>>> {
    let pts = vega_shard::straight_line([goal.0, goal.1], &StraightParams { speed, dt, horizon })
        .map_err(|e| value_err(e.to_string()))?;
    let n = pts.len();
    Ok(Array2::from_shape_vec((n, 2), pts.into_flattened()).map_err(|e| value_err(e.to_string()))?.into_pyarray(py))
}
