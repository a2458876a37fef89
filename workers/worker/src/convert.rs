//! Job spec → kernel parameters. The kernels know nothing of serde; the spec knows nothing of the kernels.
//! A test checks that the spec's defaults are exactly the kernels' defaults (the paper's values for MPPI).

use vega_geometry::{
    BevParams, BlindSpot, EsdfParams, GeometryParams, GridSpec, LevelParams, RansacParams, UnknownPolicy,
    VisibilityParams,
};
use vega_goals::{FreeSpaceCount, FreeSpaceParams, GoalParams, ObjectGoalParams};
use vega_mppi::MppiParams;
use vega_proto::spec::JobSpec;

use crate::WorkerError;

/// Every kernel's parameters for one job.
#[derive(Clone, Debug, PartialEq)]
pub struct KernelParams {
    pub geometry: GeometryParams,
    pub goals: GoalParams,
    pub mppi: MppiParams,
}

fn spec_err(field: &str, why: impl std::fmt::Display) -> WorkerError {
    WorkerError::Spec(format!("field `{field}`: {why}"))
}

impl KernelParams {
    /// Converts and validates (each kernel's own range checks, reported with the spec's field names).
    pub fn from_spec(spec: &JobSpec) -> Result<Self, WorkerError> {
        let g = &spec.geometry;
        let r = &g.ransac;
        let geometry = GeometryParams {
            ransac: RansacParams {
                iterations: r.iterations as usize,
                subsample: r.subsample as usize,
                inlier_threshold: r.inlier_threshold,
                refine_iterations: r.refine_iterations as usize,
                max_tilt_deg: r.max_tilt_deg,
                min_camera_height: r.min_camera_height,
                max_camera_height: r.max_camera_height,
                min_inlier_fraction: r.min_inlier_fraction,
                min_inliers: r.min_inliers as usize,
                below_margin: r.below_margin,
                max_below_fraction: r.max_below_fraction,
                min_valid_points: r.min_valid_points as usize,
            },
            level: LevelParams { min_axis_to_normal_deg: g.level.min_axis_to_normal_deg },
            bev: BevParams {
                grid: GridSpec {
                    nx: g.bev.nx as usize,
                    ny: g.bev.ny as usize,
                    resolution: g.bev.resolution,
                    origin_x: g.bev.origin_x,
                    origin_y: g.bev.origin_y,
                },
                z_min: g.bev.z_min,
                z_max: g.bev.z_max,
                min_points_per_cell: g.bev.min_points_per_cell,
            },
            visibility: VisibilityParams {
                blind_spot: match g.visibility.blind_spot.as_str() {
                    "assume_free" => BlindSpot::AssumeFree,
                    "unknown" => BlindSpot::Unknown,
                    other => return Err(spec_err("geometry.visibility.blind_spot", format!("unknown rule `{other}`"))),
                },
                free_below: g.visibility.free_below,
                footprint_radius: g.visibility.footprint_radius,
            },
            esdf: EsdfParams {
                unknown_policy: match g.esdf.unknown_policy.as_str() {
                    "paper" => UnknownPolicy::Paper,
                    "unknown_is_obstacle" => UnknownPolicy::UnknownIsObstacle,
                    other => return Err(spec_err("geometry.esdf.unknown_policy", format!("unknown policy `{other}`"))),
                },
            },
        };
        geometry.validate().map_err(|e| spec_err("geometry", e))?;

        let o = &spec.goals.object;
        let f = &spec.goals.free_space;
        let goals = GoalParams {
            object: ObjectGoalParams {
                max_goals: o.max_goals as usize,
                box_shrink: o.box_shrink,
                max_box_samples: o.max_box_samples as usize,
                z_floor: o.z_floor,
                z_max: o.z_max,
                min_object_points: o.min_object_points as usize,
                cluster_gap: o.cluster_gap,
                min_cluster_fraction: o.min_cluster_fraction,
                max_depth_extent: o.max_depth_extent,
                near_percentile: o.near_percentile,
                robot_radius: o.robot_radius,
                standoff_margin: o.standoff_margin,
                min_distance: o.min_distance,
                min_clearance: o.min_clearance,
                snap_radius: o.snap_radius,
                flat_object_fallback: o.flat_object_fallback,
                duplicate_distance: o.duplicate_distance,
                duplicate_iou: o.duplicate_iou,
            },
            free_space: FreeSpaceParams {
                count: match f.fixed_count {
                    Some(n) => FreeSpaceCount::Fixed(n as usize),
                    None => FreeSpaceCount::FillTo(f.total_goals as usize),
                },
                min_distance: f.min_distance,
                max_distance: f.max_distance,
                min_clearance: f.min_clearance,
                min_spacing: f.min_spacing,
                min_spacing_floor: f.min_spacing_floor,
                tries_per_goal: f.tries_per_goal as usize,
            },
        };

        let m = &spec.mppi;
        let substeps = (m.dt / m.supervision_dt).round();
        if !(substeps >= 1.0 && (m.dt / m.supervision_dt - substeps).abs() < 1e-6) {
            return Err(spec_err("mppi.supervision_dt", "must divide mppi.dt into a whole number of steps"));
        }
        let mppi = MppiParams {
            dt: m.dt,
            horizon_steps: m.horizon_steps as usize,
            v_min: m.v_min,
            v_max: m.v_max,
            w_min: m.w_min,
            w_max: m.w_max,
            samples: m.num_samples as usize,
            noise_std_v: m.noise_std_v,
            noise_std_w: m.noise_std_w,
            iterations: m.iterations as usize,
            lambda: m.lambda,
            robot_radius: m.robot_radius,
            safety_margin: m.safety_margin,
            w_terminal: m.w_terminal,
            w_min_dist: m.w_min_dist,
            w_mean_dist: m.w_mean_dist,
            w_clearance: m.w_clearance,
            w_collision: m.w_collision,
            w_control: m.w_control,
            w_smooth: m.w_smooth,
            goal_tolerance: m.goal_tolerance,
            supervision_substeps: substeps as usize,
            nominal_heading_gain: m.nominal_heading_gain,
        };
        mppi.validate().map_err(|e| spec_err("mppi", e))?;
        Ok(Self { geometry, goals, mppi })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spec_defaults_are_the_kernels_defaults() {
        let params = KernelParams::from_spec(&JobSpec::default()).unwrap();
        assert_eq!(params.geometry, GeometryParams::default());
        assert_eq!(params.goals, GoalParams::default());
        assert_eq!(params.mppi, MppiParams::default(), "the spec's [mppi] defaults must be the paper's");
    }

    #[test]
    fn kernel_range_errors_name_the_section() {
        let mut spec = JobSpec::default();
        spec.mppi.num_samples = 0;
        let err = KernelParams::from_spec(&spec).unwrap_err().to_string();
        assert!(err.contains("mppi"), "{err}");
        let mut spec = JobSpec::default();
        spec.geometry.bev.min_points_per_cell = 0;
        let err = KernelParams::from_spec(&spec).unwrap_err().to_string();
        assert!(err.contains("geometry"), "{err}");
    }
}
