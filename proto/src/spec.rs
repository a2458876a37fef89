//! The job spec: what `vega generate --config`, `vega submit` and the coordinator read.
//!
//! A job spec is a TOML document (see [`DEFAULT_JOB_TOML`], the documented default, parsed by a test). Every
//! algorithm parameter the pipeline uses is in it, with the VEGA paper's values as defaults, so the spec
//! written into each shard's metadata says exactly how the shard was made. Unknown fields are errors that
//! name the field. The kernel crates have their own `Params` structs (they know nothing of serde); the
//! worker converts, and a test there checks that the defaults agree.

use serde::{Deserialize, Serialize};

/// The documented default job spec (every field, with comments). `JobSpec::default()` equals its parse.
pub const DEFAULT_JOB_TOML: &str = include_str!("../default_job.toml");

#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum SpecError {
    /// The TOML did not parse or has an unknown / mistyped field (the message names it).
    #[error("invalid job spec: {0}")]
    Parse(String),
    /// A field holds a value outside its range.
    #[error("invalid job spec: field `{field}`: {reason}")]
    Invalid { field: String, reason: String },
}

fn invalid(field: &str, reason: impl Into<String>) -> SpecError {
    SpecError::Invalid { field: field.to_string(), reason: reason.into() }
}

/// One shard of a job: a half-open frame range `[frame_start, frame_end)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct ShardPlan {
    pub index: u32,
    pub frame_start: u64,
    pub frame_end: u64,
}

impl ShardPlan {
    pub fn n_frames(&self) -> u64 {
        self.frame_end - self.frame_start
    }

    /// `shard-NNNNN.mcap`, the file name of this shard everywhere (worker, coordinator store, pulls).
    pub fn file_name(&self) -> String {
        format!("shard-{:05}.mcap", self.index)
    }
}

/// A generation job. See [`DEFAULT_JOB_TOML`] for the meaning of each field.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct JobSpec {
    pub source: String,
    pub frame_start: u64,
    pub frame_end: u64,
    pub seed: u64,
    pub frames_per_shard: u32,
    pub priority: i32,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub output: Option<String>,
    pub jpeg_quality: u8,
    pub geometry: GeometrySpec,
    pub goals: GoalsSpec,
    pub mppi: MppiSpec,
}

impl Default for JobSpec {
    fn default() -> Self {
        Self {
            source: "synthetic".into(),
            frame_start: 0,
            frame_end: 200,
            seed: 0,
            frames_per_shard: 50,
            priority: 0,
            output: None,
            jpeg_quality: 90,
            geometry: GeometrySpec::default(),
            goals: GoalsSpec::default(),
            mppi: MppiSpec::default(),
        }
    }
}

/// `[geometry]`: ground plane, levelling, BEV, visibility and ESDF parameters (`vega_geometry::GeometryParams`;
/// the paper gives no numbers for this stage, the defaults are documented in `default_job.toml`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GeometrySpec {
    pub ransac: RansacSpec,
    pub level: LevelSpec,
    pub bev: BevSpec,
    pub visibility: VisibilitySpec,
    pub esdf: EsdfSpec,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RansacSpec {
    pub iterations: u32,
    pub subsample: u32,
    pub inlier_threshold: f64,
    pub refine_iterations: u32,
    pub max_tilt_deg: f64,
    pub min_camera_height: f64,
    pub max_camera_height: f64,
    pub min_inlier_fraction: f64,
    pub min_inliers: u32,
    pub below_margin: f64,
    pub max_below_fraction: f64,
    pub min_valid_points: u32,
}

impl Default for RansacSpec {
    fn default() -> Self {
        Self {
            iterations: 400,
            subsample: 2048,
            inlier_threshold: 0.04,
            refine_iterations: 2,
            max_tilt_deg: 35.0,
            min_camera_height: 0.1,
            max_camera_height: 3.0,
            min_inlier_fraction: 0.05,
            min_inliers: 200,
            below_margin: 0.12,
            max_below_fraction: 0.04,
            min_valid_points: 500,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LevelSpec {
    pub min_axis_to_normal_deg: f64,
}

impl Default for LevelSpec {
    fn default() -> Self {
        Self { min_axis_to_normal_deg: 5.0 }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BevSpec {
    pub nx: u32,
    pub ny: u32,
    pub resolution: f32,
    pub origin_x: f32,
    pub origin_y: f32,
    pub z_min: f32,
    pub z_max: f32,
    pub min_points_per_cell: u32,
}

impl Default for BevSpec {
    fn default() -> Self {
        Self {
            nx: 200,
            ny: 200,
            resolution: 0.05,
            origin_x: 0.0,
            origin_y: -5.0,
            z_min: 0.10,
            z_max: 1.60,
            min_points_per_cell: 2,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VisibilitySpec {
    /// `"assume_free"` or `"unknown"`.
    pub blind_spot: String,
    /// Height (m) below which a ray frees the cells it passes over; absent = `bev.z_min`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub free_below: Option<f32>,
    pub footprint_radius: f32,
}

impl Default for VisibilitySpec {
    fn default() -> Self {
        Self { blind_spot: "assume_free".into(), free_below: None, footprint_radius: 0.3 }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EsdfSpec {
    /// `"paper"` or `"unknown_is_obstacle"`.
    pub unknown_policy: String,
}

impl Default for EsdfSpec {
    fn default() -> Self {
        Self { unknown_policy: "paper".into() }
    }
}

/// `[goals]`: object-goal anchoring and free-space goal sampling (`vega_goals::GoalParams`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GoalsSpec {
    pub object: ObjectGoalsSpec,
    pub free_space: FreeSpaceSpec,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObjectGoalsSpec {
    pub max_goals: u32,
    pub box_shrink: f32,
    pub max_box_samples: u32,
    pub z_floor: f32,
    pub z_max: f32,
    pub min_object_points: u32,
    pub cluster_gap: f32,
    pub min_cluster_fraction: f32,
    pub max_depth_extent: f32,
    pub near_percentile: f32,
    pub robot_radius: f32,
    pub standoff_margin: f32,
    pub min_distance: f32,
    pub min_clearance: f32,
    pub snap_radius: f32,
    pub flat_object_fallback: bool,
    pub duplicate_distance: f32,
    pub duplicate_iou: f32,
}

impl Default for ObjectGoalsSpec {
    fn default() -> Self {
        Self {
            max_goals: 12,
            box_shrink: 0.1,
            max_box_samples: 16_384,
            z_floor: 0.10,
            z_max: 2.5,
            min_object_points: 20,
            cluster_gap: 0.30,
            min_cluster_fraction: 0.2,
            max_depth_extent: 3.0,
            near_percentile: 0.10,
            robot_radius: 0.5,
            standoff_margin: 0.25,
            min_distance: 1.0,
            min_clearance: 0.5,
            snap_radius: 1.0,
            flat_object_fallback: true,
            duplicate_distance: 0.5,
            duplicate_iou: 0.5,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FreeSpaceSpec {
    /// Free-space goals fill each frame up to this many goals in total (object goals count)…
    pub total_goals: u32,
    /// …unless a fixed number of free-space goals per frame is given.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fixed_count: Option<u32>,
    pub min_distance: f32,
    pub max_distance: f32,
    pub min_clearance: f32,
    pub min_spacing: f32,
    pub min_spacing_floor: f32,
    pub tries_per_goal: u32,
}

impl Default for FreeSpaceSpec {
    fn default() -> Self {
        Self {
            total_goals: 20,
            fixed_count: None,
            min_distance: 1.5,
            max_distance: 8.0,
            min_clearance: 0.6,
            min_spacing: 1.0,
            min_spacing_floor: 0.5,
            tries_per_goal: 32,
        }
    }
}

/// `[mppi]`: the paper's Appendix parameters (Tables "MPPI parameters" and "Cost weights").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MppiSpec {
    pub dt: f64,
    pub horizon_steps: u32,
    pub num_samples: u32,
    pub iterations: u32,
    pub v_min: f64,
    pub v_max: f64,
    pub w_min: f64,
    pub w_max: f64,
    pub noise_std_v: f64,
    pub noise_std_w: f64,
    pub lambda: f64,
    pub robot_radius: f64,
    pub safety_margin: f64,
    pub goal_tolerance: f64,
    pub w_terminal: f64,
    pub w_min_dist: f64,
    pub w_mean_dist: f64,
    pub w_clearance: f64,
    pub w_collision: f64,
    pub w_control: f64,
    pub w_smooth: f64,
    pub supervision_dt: f64,
    pub nominal_heading_gain: f64,
}

impl Default for MppiSpec {
    fn default() -> Self {
        Self {
            dt: 0.05,
            horizon_steps: 100,
            num_samples: 8192,
            iterations: 5,
            v_min: 0.0,
            v_max: 2.0,
            w_min: -2.5,
            w_max: 2.5,
            noise_std_v: 0.45,
            noise_std_w: 0.9,
            lambda: 1.0,
            robot_radius: 0.5,
            safety_margin: 0.35,
            goal_tolerance: 0.5,
            w_terminal: 25.0,
            w_min_dist: 5.0,
            w_mean_dist: 4.0,
            w_clearance: 8.0,
            w_collision: 5000.0,
            w_control: 0.02,
            w_smooth: 0.1,
            supervision_dt: 0.01,
            nominal_heading_gain: 2.0,
        }
    }
}

impl JobSpec {
    /// Parses and validates a TOML job spec.
    pub fn from_toml_str(text: &str) -> Result<Self, SpecError> {
        let spec: JobSpec = toml::from_str(text).map_err(|e| SpecError::Parse(e.to_string()))?;
        spec.validate()?;
        Ok(spec)
    }

    /// The spec as TOML with every field written out (what goes into shard metadata).
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("a JobSpec always serialises")
    }

    /// Checks ranges and that a file-backed source exists.
    pub fn validate(&self) -> Result<(), SpecError> {
        if self.source.trim().is_empty() {
            return Err(invalid("source", "is empty"));
        }
        let kind = self.source.split(':').next().unwrap_or("");
        match kind {
            "synthetic" => {
                if let Some(seed) = self.source.strip_prefix("synthetic:")
                    && seed.parse::<u64>().is_err()
                {
                    return Err(invalid("source", format!("synthetic seed `{seed}` is not an integer")));
                }
            }
            "rgbd" | "precomputed" | "video" => {
                let path = self.source[kind.len() + 1..].split('@').next().unwrap_or("");
                if path.is_empty() {
                    return Err(invalid("source", format!("`{kind}:` needs a path")));
                }
                if !std::path::Path::new(path).exists() {
                    return Err(invalid("source", format!("`{path}` does not exist")));
                }
            }
            "python" => {}
            other => {
                return Err(invalid(
                    "source",
                    format!("unknown source kind `{other}` (synthetic[:SEED], rgbd:MANIFEST.toml)"),
                ));
            }
        }
        if self.frame_end <= self.frame_start {
            return Err(invalid(
                "frame_end",
                format!("must be greater than frame_start ({} <= {})", self.frame_end, self.frame_start),
            ));
        }
        if self.frames_per_shard == 0 {
            return Err(invalid("frames_per_shard", "must be at least 1"));
        }
        if self.frame_end - self.frame_start > u64::from(u32::MAX) * u64::from(self.frames_per_shard) {
            return Err(invalid("frame_end", "too many shards"));
        }
        if !(1..=100).contains(&self.jpeg_quality) {
            return Err(invalid("jpeg_quality", "must be in 1..=100"));
        }
        let g = &self.geometry;
        positive("geometry.ransac.inlier_threshold", g.ransac.inlier_threshold)?;
        positive("geometry.bev.resolution", g.bev.resolution as f64)?;
        if g.bev.nx < 2 || g.bev.ny < 2 {
            return Err(invalid("geometry.bev.nx", "the grid needs at least 2×2 cells"));
        }
        if g.bev.z_max <= g.bev.z_min {
            return Err(invalid("geometry.bev.z_max", "must be greater than geometry.bev.z_min"));
        }
        if g.ransac.max_camera_height <= g.ransac.min_camera_height {
            return Err(invalid("geometry.ransac.max_camera_height", "must be greater than min_camera_height"));
        }
        if g.ransac.iterations == 0 {
            return Err(invalid("geometry.ransac.iterations", "must be at least 1"));
        }
        if g.ransac.subsample < 3 {
            return Err(invalid("geometry.ransac.subsample", "must be at least 3"));
        }
        if !matches!(g.visibility.blind_spot.as_str(), "assume_free" | "unknown") {
            return Err(invalid("geometry.visibility.blind_spot", "must be \"assume_free\" or \"unknown\""));
        }
        if !matches!(g.esdf.unknown_policy.as_str(), "paper" | "unknown_is_obstacle") {
            return Err(invalid("geometry.esdf.unknown_policy", "must be \"paper\" or \"unknown_is_obstacle\""));
        }
        if self.goals.object.max_goals > self.goals.free_space.total_goals {
            return Err(invalid("goals.object.max_goals", "must not exceed goals.free_space.total_goals"));
        }
        let m = &self.mppi;
        positive("mppi.dt", m.dt)?;
        positive("mppi.supervision_dt", m.supervision_dt)?;
        positive("mppi.lambda", m.lambda)?;
        if m.horizon_steps < 2 {
            return Err(invalid("mppi.horizon_steps", "must be at least 2"));
        }
        if m.num_samples == 0 || m.iterations == 0 {
            return Err(invalid("mppi.num_samples", "samples and iterations must be at least 1"));
        }
        if m.v_max < m.v_min || m.w_max < m.w_min {
            return Err(invalid("mppi.v_max", "control bounds are inverted"));
        }
        let substeps = m.dt / m.supervision_dt;
        if (substeps - substeps.round()).abs() > 1e-4 || substeps.round() < 1.0 {
            return Err(invalid("mppi.supervision_dt", "must divide dt into a whole number of steps"));
        }
        Ok(())
    }

    /// Splits the frame range into shards of `frames_per_shard` frames (the last one may be shorter).
    pub fn plan_shards(&self) -> Vec<ShardPlan> {
        let per = u64::from(self.frames_per_shard.max(1));
        let mut shards = Vec::new();
        let mut start = self.frame_start;
        while start < self.frame_end {
            let end = (start + per).min(self.frame_end);
            shards.push(ShardPlan { index: shards.len() as u32, frame_start: start, frame_end: end });
            start = end;
        }
        shards
    }

    pub fn n_frames(&self) -> u64 {
        self.frame_end.saturating_sub(self.frame_start)
    }
}

fn positive(field: &str, v: f64) -> Result<(), SpecError> {
    if v.is_finite() && v > 0.0 { Ok(()) } else { Err(invalid(field, format!("must be positive (got {v})"))) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_toml_parses_to_default() {
        let parsed = JobSpec::from_toml_str(DEFAULT_JOB_TOML).unwrap();
        assert_eq!(parsed, JobSpec::default());
    }

    #[test]
    fn round_trips_through_toml() {
        let spec = JobSpec { seed: 7, output: Some("/tmp/x".into()), ..JobSpec::default() };
        assert_eq!(JobSpec::from_toml_str(&spec.to_toml_string()).unwrap(), spec);
    }

    #[test]
    fn unknown_field_is_named() {
        let err = JobSpec::from_toml_str("sed = 3").unwrap_err().to_string();
        assert!(err.contains("sed"), "{err}");
        let err = JobSpec::from_toml_str("[mppi]\nsamplez = 3").unwrap_err().to_string();
        assert!(err.contains("samplez"), "{err}");
    }

    #[test]
    fn impossible_ranges_name_the_field() {
        let err = JobSpec::from_toml_str("frame_start = 10\nframe_end = 5").unwrap_err().to_string();
        assert!(err.contains("frame_end"), "{err}");
        let err = JobSpec::from_toml_str("frames_per_shard = 0").unwrap_err().to_string();
        assert!(err.contains("frames_per_shard"), "{err}");
        let err = JobSpec::from_toml_str("[geometry.bev]\nz_min = 2.0").unwrap_err().to_string();
        assert!(err.contains("geometry.bev.z_max"), "{err}");
        let err = JobSpec::from_toml_str("source = \"rgbd:/no/such/manifest.toml\"").unwrap_err().to_string();
        assert!(err.contains("source") && err.contains("/no/such"), "{err}");
    }

    #[test]
    fn shards_cover_the_range_once() {
        let spec = JobSpec { frame_start: 3, frame_end: 110, frames_per_shard: 25, ..JobSpec::default() };
        let shards = spec.plan_shards();
        assert_eq!(shards.len(), 5);
        let mut next = 3;
        for (i, s) in shards.iter().enumerate() {
            assert_eq!(s.index as usize, i);
            assert_eq!(s.frame_start, next);
            next = s.frame_end;
        }
        assert_eq!(next, 110);
        assert_eq!(shards[4].n_frames(), 7);
    }
}
