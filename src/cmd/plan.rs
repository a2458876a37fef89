//! `vega plan`: the paper's MPPI for one goal on any ESDF a user hands it.

use std::path::PathBuf;

use anyhow::{Context, bail};
use vega_mppi::{EsdfView, MppiParams, NoiseKey, Planner};

#[derive(clap::Args)]
pub struct PlanArgs {
    /// Signed ESDF, float32 .npy indexed esdf[ix, iy] (x forward, y left), metres.
    #[arg(long)]
    esdf: PathBuf,
    /// Goal "X,Y" in metres (robot frame; the robot starts at (0, 0) heading +x).
    #[arg(long, value_parser = super::parse_xy)]
    goal: [f32; 2],
    /// Cell size (metres).
    #[arg(long, default_value_t = 0.05)]
    resolution: f32,
    /// Robot-frame x of the grid's lower edge.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    origin_x: f32,
    /// Robot-frame y of the grid's lower edge.
    #[arg(long, default_value_t = -5.0, allow_hyphen_values = true)]
    origin_y: f32,
    /// Noise seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print JSON (controls, poses, 100 Hz path, cost, flags) instead of a summary.
    #[arg(long)]
    json: bool,
}

pub fn run(args: PlanArgs) -> anyhow::Result<()> {
    let npy = crate::npy::read_f32_2d(&args.esdf)?;
    if npy.shape.0 < 2 || npy.shape.1 < 2 {
        bail!("{}: the ESDF needs at least 2×2 cells", args.esdf.display());
    }
    let view = EsdfView {
        data: &npy.data,
        nx: npy.shape.0,
        ny: npy.shape.1,
        resolution: args.resolution,
        origin_x: args.origin_x,
        origin_y: args.origin_y,
    };
    let mut planner = Planner::new(MppiParams::default());
    let plan = planner
        .plan(&view, args.goal, NoiseKey { seed: args.seed, frame_id: 0, goal_index: 0 })
        .context("planning")?;
    if args.json {
        let out = serde_json::json!({
            "goal": args.goal,
            "cost": plan.cost,
            "reached": plan.reached,
            "collision_free": plan.collision_free,
            "min_clearance": plan.min_clearance,
            "final_dist": plan.final_dist,
            "closest_dist": plan.closest_dist,
            "dt": 0.05,
            "controls": plan.controls,
            "poses": plan.poses,
            "path_100hz": plan.path_100hz,
        });
        outln!("{}", serde_json::to_string(&out)?);
    } else {
        outln!(
            "goal ({:.2}, {:.2}): cost {:.3}, reached {}, collision-free {}, min clearance {:.3} m, final {:.3} m, closest {:.3} m",
            args.goal[0],
            args.goal[1],
            plan.cost,
            plan.reached,
            plan.collision_free,
            plan.min_clearance,
            plan.final_dist,
            plan.closest_dist
        );
    }
    Ok(())
}
