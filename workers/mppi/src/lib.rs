//! `vega-mppi`: the VEGA paper's MPPI planner (Appendix "Model Predictive Path Integral
//! Implementation"), exact to the paper and the reference `common.py`, fast and deterministic.
//!
//! Key design decision: **bit-identical results whatever the thread count or instruction set**, without
//! giving up SIMD. Noise comes from a counter-based generator (SplitMix64 over a per-sample Weyl state,
//! keyed by `(seed, frame_id, goal_index, iteration)` and indexed by `(sample, step)`), so no sample's
//! noise depends on who computes it; the rollout kernel is written once against a 16-lane vector trait
//! (`simd`) whose portable, AVX2 and AVX-512 backends perform the same IEEE operations (FMA everywhere,
//! own polynomial sin/cos/log/exp); and the softmin update reduces over fixed 128-sample blocks whose
//! partial sums (relative to the block minimum; per lane in f32, over lanes and blocks in f64) are merged
//! in block order. The K×H sampled controls are never stored as a whole: each block's sums are formed
//! right after its rollouts, from one block's worth of controls in the worker's own scratch; blocks are
//! one rayon task each (so the load balances to the last block) and merged in block order afterwards.
//!
//! Algorithm per goal (see `MPPI_SPEC` in the reference): nominal from a P-controller; `iterations`
//! times: K noisy clipped control sequences around the nominal (all K noisy), unicycle rollouts
//! (states p_1..p_H after each control, heading wrapped to [−π, π)), cost J of the paper, nominal ←
//! softmin-weighted mean of the sampled controls (no shift); the lowest-cost sample over all iterations
//! is returned, re-evaluated in float64 (`evaluate`, the reference's `evaluate_traj_np`).
//!
//! Threads: `Planner::plan` runs its blocks on the current rayon pool (`ThreadPool::install` to
//! choose one); nothing else spawns threads. Backends: `Planner::with_backend(params, Backend::Portable)`
//! forces the plain-Rust path (same bits, slower); `Backend::Auto` picks AVX-512F/DQ, else AVX2 + FMA.
//!
//! Benchmark protocol (what `vega bench mppi` does): one `Planner`, the 8 reference goals, quality with
//! `NoiseKey { seed: goal index, frame_id: 0, goal_index }`, timing over repeated plans with other seeds,
//! median per goal; `MppiParams::rollout_steps()` gives the 4.1 M rollout-steps per plan.

mod eval;
mod kernel;
mod math;
mod params;
mod planner;
mod rng;
mod simd;

pub use eval::{
    Evaluation, evaluate, integrate_100hz, integrate_poses, nominal_controls, wrap_angle,
};
pub use params::*;
pub use planner::{Backend, Planner};
pub use rng::{iteration_key, standard_normal_pair};

/// Errors of this crate: only invalid inputs; an unreachable goal is a result (`reached == false`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MppiError {
    #[error("invalid MPPI parameter `{what}`: {detail}")]
    InvalidParams { what: &'static str, detail: String },
    #[error("invalid ESDF view: {0}")]
    InvalidEsdf(String),
    #[error("goal ({0}, {1}) is not finite")]
    NonFiniteGoal(f32, f32),
}

/// A borrowed ESDF grid, x-index-major (`data[ix * ny + iy]`), cell centres at
/// `origin + (i + 0.5) * resolution` (the layout of `vega_geometry::Grid<f32>`; this crate does not depend
/// on geometry).
#[derive(Clone, Copy, Debug)]
pub struct EsdfView<'a> {
    pub data: &'a [f32],
    pub nx: usize,
    pub ny: usize,
    pub resolution: f32,
    pub origin_x: f32,
    pub origin_y: f32,
}

impl<'a> EsdfView<'a> {
    /// Check the view: `data.len() == nx * ny`, `nx, ny >= 2`, at most 2^31 − 1 cells with a one-cell
    /// border (`(nx + 2)·(ny + 2)`), finite positive resolution, finite origin, finite values.
    pub fn validate(&self) -> Result<(), MppiError> {
        let bad = |s: String| Err(MppiError::InvalidEsdf(s));
        if self.nx < 2 || self.ny < 2 {
            return bad(format!(
                "grid is {}×{}, needs at least 2×2 cells",
                self.nx, self.ny
            ));
        }
        let Some(cells) = self.nx.checked_mul(self.ny) else {
            return bad(format!("grid {}×{} overflows", self.nx, self.ny));
        };
        if cells != self.data.len() {
            return bad(format!(
                "data holds {} values, grid {}×{} needs {cells}",
                self.data.len(),
                self.nx,
                self.ny
            ));
        }
        if self.nx > (1 << 24)
            || self.ny > (1 << 24)
            || (self.nx as u64 + 2) * (self.ny as u64 + 2) > i32::MAX as u64 / 4
        {
            // the kernel addresses each padded cell's four f32 coefficients with one i32 index
            return bad(format!("grid {}×{} is too large (at most 2^29 padded cells)", self.nx, self.ny));
        }
        let r = self.resolution;
        if !(r.is_finite() && r > 1e-6 && r < 1e6) {
            return bad(format!("resolution {r} must be finite and in (1e-6, 1e6)"));
        }
        if !(self.origin_x.is_finite() && self.origin_y.is_finite())
            || self.origin_x.abs() > 1e9
            || self.origin_y.abs() > 1e9
        {
            return bad(format!(
                "origin ({}, {}) must be finite",
                self.origin_x, self.origin_y
            ));
        }
        if let Some(i) = self.data.iter().position(|v| !v.is_finite()) {
            return bad(format!("value {} at index {i} is not finite", self.data[i]));
        }
        Ok(())
    }
}

/// Which noise stream a plan draws from. Same key ⇒ same plan, bit for bit.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub struct NoiseKey {
    pub seed: u64,
    pub frame_id: u64,
    pub goal_index: u32,
}

/// A planned trajectory. `cost`, `reached`, `collision_free`, `min_clearance` and the distances are the
/// float64 re-evaluation (`evaluate`) of `controls`.
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    /// H controls `(v, ω)`, the lowest-cost sample over all iterations (clipped).
    pub controls: Vec<[f32; 2]>,
    /// H + 1 poses `(x, y, θ)` at every Δt, start `(0, 0, 0)` first.
    pub poses: Vec<[f32; 3]>,
    /// The 100 Hz supervision path: H · 5 + 1 points, start first (controls held over each Δt).
    pub path_100hz: Vec<[f32; 2]>,
    pub cost: f64,
    pub reached: bool,
    pub collision_free: bool,
    pub min_clearance: f32,
    pub final_dist: f32,
    pub closest_dist: f32,
    /// The chosen sample's cost as the f32 sampler computed it (agrees with `cost` to ~1e-5 relative).
    pub sampled_cost: f32,
    /// The iteration (0-based) in which the chosen sample was drawn, and its sample index.
    pub best_iteration: u32,
    pub best_sample: u32,
}
