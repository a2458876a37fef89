//! The paper's MPPI parameters (Appendix "Model Predictive Path Integral Implementation", Tables
//! `tab:mppi_params` and `tab:mppi_cost_weights`, and the reference's `MPPI_SPEC`), in one place.

use crate::MppiError;

/// Optimisation timestep Δt, seconds.
pub const DT: f64 = 0.05;
/// Horizon steps H (5.0 s / 0.05 s).
pub const HORIZON_STEPS: usize = 100;
/// Linear velocity bounds, m/s.
pub const V_MIN: f64 = 0.0;
pub const V_MAX: f64 = 2.0;
/// Angular velocity bounds, rad/s.
pub const W_MIN: f64 = -2.5;
pub const W_MAX: f64 = 2.5;
/// Rollouts per iteration K.
pub const NUM_SAMPLES: usize = 8192;
/// Noise standard deviations (linear m/s, angular rad/s).
pub const NOISE_STD_V: f64 = 0.45;
pub const NOISE_STD_W: f64 = 0.9;
/// MPPI iterations.
pub const ITERATIONS: usize = 5;
/// Softmin temperature λ.
pub const LAMBDA: f64 = 1.0;
/// Robot radius, m (clearance c_t = ESDF(p_t) − r).
pub const ROBOT_RADIUS: f64 = 0.5;
/// Safety margin m_safe, m.
pub const SAFETY_MARGIN: f64 = 0.35;
/// Cost weights.
pub const W_TERMINAL: f64 = 25.0;
pub const W_MIN_DIST: f64 = 5.0;
pub const W_MEAN_DIST: f64 = 4.0;
pub const W_CLEARANCE: f64 = 8.0;
pub const W_COLLISION: f64 = 5000.0;
pub const W_CONTROL: f64 = 0.02;
pub const W_SMOOTH: f64 = 0.1;
/// Goal reached when the closest point (which covers the final one) is within this distance, m.
pub const GOAL_TOLERANCE: f64 = 0.5;
/// Recorded supervision timestep 0.01 s = Δt / 5.
pub const SUPERVISION_SUBSTEPS: usize = 5;
/// Heading gain of the P-controller that initialises the nominal sequence (`w = clip(2.0 e)`).
pub const NOMINAL_HEADING_GAIN: f64 = 2.0;

/// Largest horizon and sample count accepted (keeps counters, indices and scratch sane).
pub const MAX_HORIZON_STEPS: usize = 1 << 16;
pub const MAX_NUM_SAMPLES: usize = 1 << 24;

/// MPPI parameters. `Default` is the paper's configuration.
#[derive(Clone, Debug, PartialEq)]
pub struct MppiParams {
    pub dt: f64,
    pub horizon_steps: usize,
    pub v_min: f64,
    pub v_max: f64,
    pub w_min: f64,
    pub w_max: f64,
    pub samples: usize,
    pub noise_std_v: f64,
    pub noise_std_w: f64,
    pub iterations: usize,
    pub lambda: f64,
    pub robot_radius: f64,
    pub safety_margin: f64,
    pub w_terminal: f64,
    pub w_min_dist: f64,
    pub w_mean_dist: f64,
    pub w_clearance: f64,
    pub w_collision: f64,
    pub w_control: f64,
    pub w_smooth: f64,
    pub goal_tolerance: f64,
    pub supervision_substeps: usize,
    pub nominal_heading_gain: f64,
}

impl Default for MppiParams {
    fn default() -> Self {
        MppiParams {
            dt: DT,
            horizon_steps: HORIZON_STEPS,
            v_min: V_MIN,
            v_max: V_MAX,
            w_min: W_MIN,
            w_max: W_MAX,
            samples: NUM_SAMPLES,
            noise_std_v: NOISE_STD_V,
            noise_std_w: NOISE_STD_W,
            iterations: ITERATIONS,
            lambda: LAMBDA,
            robot_radius: ROBOT_RADIUS,
            safety_margin: SAFETY_MARGIN,
            w_terminal: W_TERMINAL,
            w_min_dist: W_MIN_DIST,
            w_mean_dist: W_MEAN_DIST,
            w_clearance: W_CLEARANCE,
            w_collision: W_COLLISION,
            w_control: W_CONTROL,
            w_smooth: W_SMOOTH,
            goal_tolerance: GOAL_TOLERANCE,
            supervision_substeps: SUPERVISION_SUBSTEPS,
            nominal_heading_gain: NOMINAL_HEADING_GAIN,
        }
    }
}

impl MppiParams {
    /// Rollout steps per plan: iterations × samples × horizon.
    pub fn rollout_steps(&self) -> u64 {
        self.iterations as u64 * self.samples as u64 * self.horizon_steps as u64
    }

    /// Check every field; the planner calls this before any work.
    pub fn validate(&self) -> Result<(), MppiError> {
        let bad =
            |what: &'static str, detail: String| Err(MppiError::InvalidParams { what, detail });
        let finite = [
            ("dt", self.dt),
            ("v_min", self.v_min),
            ("v_max", self.v_max),
            ("w_min", self.w_min),
            ("w_max", self.w_max),
            ("noise_std_v", self.noise_std_v),
            ("noise_std_w", self.noise_std_w),
            ("lambda", self.lambda),
            ("robot_radius", self.robot_radius),
            ("safety_margin", self.safety_margin),
            ("w_terminal", self.w_terminal),
            ("w_min_dist", self.w_min_dist),
            ("w_mean_dist", self.w_mean_dist),
            ("w_clearance", self.w_clearance),
            ("w_collision", self.w_collision),
            ("w_control", self.w_control),
            ("w_smooth", self.w_smooth),
            ("goal_tolerance", self.goal_tolerance),
            ("nominal_heading_gain", self.nominal_heading_gain),
        ];
        for (name, v) in finite {
            if !v.is_finite() || v.abs() > 1e12 {
                return bad(name, format!("{v} is not a finite value of sane magnitude"));
            }
        }
        if self.dt <= 0.0 {
            return bad("dt", format!("{} must be > 0", self.dt));
        }
        if !(2..=MAX_HORIZON_STEPS).contains(&self.horizon_steps) {
            return bad(
                "horizon_steps",
                format!("{} must be in 2..={MAX_HORIZON_STEPS}", self.horizon_steps),
            );
        }
        if !(1..=MAX_NUM_SAMPLES).contains(&self.samples) {
            return bad(
                "samples",
                format!("{} must be in 1..={MAX_NUM_SAMPLES}", self.samples),
            );
        }
        if !(1..=10_000).contains(&self.iterations) {
            return bad(
                "iterations",
                format!("{} must be in 1..=10000", self.iterations),
            );
        }
        if self.v_min > self.v_max {
            return bad(
                "v_min",
                format!("v_min {} > v_max {}", self.v_min, self.v_max),
            );
        }
        if self.w_min > self.w_max {
            return bad(
                "w_min",
                format!("w_min {} > w_max {}", self.w_min, self.w_max),
            );
        }
        if self.noise_std_v < 0.0 || self.noise_std_w < 0.0 {
            return bad(
                "noise_std",
                "noise standard deviations must be >= 0".to_string(),
            );
        }
        if self.lambda <= 0.0 {
            return bad("lambda", format!("{} must be > 0", self.lambda));
        }
        if !(1..=1000).contains(&self.supervision_substeps) {
            return bad(
                "supervision_substeps",
                format!("{} must be in 1..=1000", self.supervision_substeps),
            );
        }
        // f32 hot path: the heading must stay within one turn per step so one wrap suffices.
        let max_turn = self.w_min.abs().max(self.w_max.abs()) * self.dt;
        if max_turn >= std::f64::consts::PI {
            return bad("w_max", format!("|ω|·dt = {max_turn} must be < π"));
        }
        Ok(())
    }
}
