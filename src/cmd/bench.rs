//! `vega bench`: benchmarks a user can run; each prints medians (and JSON with `--json`).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use vega_mppi::{EsdfView, MppiParams, NoiseKey, Planner};

#[derive(clap::Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    which: Which,
}

#[derive(clap::Subcommand)]
enum Which {
    /// Plane fit, levelling + BEV + visibility, and ESDF on fixed-seed 640×480 point maps.
    Geometry {
        #[arg(long)]
        json: bool,
        /// Timed repetitions per seed.
        #[arg(long, default_value_t = 20)]
        repeats: usize,
        /// Threads of the pool the frames run in, as in `vega generate` (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
    },
    /// The paper's MPPI on the reference map and goals (or `--esdf`/`--goals` files).
    Mppi {
        #[arg(long)]
        json: bool,
        /// Timed runs per goal (after one warm-up).
        #[arg(long, default_value_t = 5)]
        repeats: usize,
        /// ESDF .npy (esdf[ix, iy], 0.05 m, origin (0, -5)); default: the built-in reference map.
        #[arg(long)]
        esdf: Option<PathBuf>,
        /// goals.json in the reference's layout ({"goals": [{"xy": [x, y]}, ...]}).
        #[arg(long)]
        goals: Option<PathBuf>,
        /// Worker threads (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
    },
    /// Coordinator lease/progress throughput, coordinator RSS for a 250k-frame job, `vega up` vs `generate`.
    Cluster(super::cluster::BenchClusterArgs),
    /// Per-frame handoff of a 640×480 perception frame through iceoryx2 shared memory vs an in-process copy.
    Handoff {
        #[arg(long)]
        json: bool,
        /// Measured frames per mode.
        #[arg(long, default_value_t = 200)]
        frames: usize,
    },
}

pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    match args.which {
        Which::Geometry { json, repeats, threads } => {
            // inside the pool, as `vega generate` runs its frames: a stage's `rayon::join` then hands half
            // of its work to the other worker instead of waking the pool from outside
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads.unwrap_or(0)).build()?;
            pool.install(|| bench_geometry(json, repeats))
        }
        Which::Cluster(a) => super::cluster::run_bench_cluster(a),
        Which::Handoff { json, frames } => {
            let params = vega_shm::HandoffBenchParams { frames, ..Default::default() };
            // iceoryx2 against a Zenoh put + ack on loopback and an in-process copy, and the ratio to the
            // planning time of the same frame (3 frames planned).
            let report = vega_worker::split::bench_handoff_comparison(&params, 3)?;
            if json {
                outln!("{}", report.to_json()?);
            } else {
                outln!("{report:#?}");
            }
            Ok(())
        }
        Which::Mppi { json, repeats, esdf, goals, threads } => {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads.unwrap_or(0)).build()?;
            pool.install(|| bench_mppi(json, repeats, esdf, goals))
        }
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) }
}

fn bench_mppi(json: bool, repeats: usize, esdf: Option<PathBuf>, goals: Option<PathBuf>) -> anyhow::Result<()> {
    let (data, nx, ny) = match &esdf {
        Some(path) => {
            let npy = crate::npy::read_f32_2d(path)?;
            (npy.data, npy.shape.0, npy.shape.1)
        }
        None => {
            let e = crate::reference_map::esdf();
            (e.data, e.spec.nx, e.spec.ny)
        }
    };
    let goal_list: Vec<[f32; 2]> = match &goals {
        Some(path) => {
            let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
            let v: serde_json::Value = serde_json::from_str(&text).context("goals file is not JSON")?;
            let arr = v["goals"].as_array().context("goals file has no \"goals\" list")?;
            arr.iter()
                .map(|g| match (g["xy"][0].as_f64(), g["xy"][1].as_f64()) {
                    (Some(x), Some(y)) => Ok([x as f32, y as f32]),
                    _ => bail!("a goal has no \"xy\": [x, y]"),
                })
                .collect::<anyhow::Result<_>>()?
        }
        None => crate::reference_map::GOALS.to_vec(),
    };
    let view = EsdfView { data: &data, nx, ny, resolution: 0.05, origin_x: 0.0, origin_y: -5.0 };
    let params = MppiParams::default();
    let steps_per_goal = (params.samples * params.horizon_steps * params.iterations) as f64;
    let mut planner = Planner::new(params);
    let mut per_goal = Vec::new();
    let mut all = Vec::new();
    for (i, &goal) in goal_list.iter().enumerate() {
        // Quality: fixed seed per goal, as the reference (seed = goal index).
        let key = NoiseKey { seed: i as u64, frame_id: 0, goal_index: i as u32 };
        let plan = planner.plan(&view, goal, key)?;
        let mut times = Vec::new();
        for r in 0..repeats {
            let key = NoiseKey { seed: 1000 + 100 * i as u64 + r as u64, frame_id: 0, goal_index: i as u32 };
            let t = Instant::now();
            std::hint::black_box(planner.plan(&view, goal, key)?);
            times.push(t.elapsed().as_secs_f64());
        }
        all.extend_from_slice(&times);
        let round = |v: f32| (v as f64 * 1e4).round() / 1e4;
        per_goal.push(serde_json::json!({
            "goal": [round(goal[0]), round(goal[1])],
            "cost": plan.cost,
            "reached": plan.reached,
            "collision_free": plan.collision_free,
            "min_clearance": plan.min_clearance,
            "closest_dist": plan.closest_dist,
            "median_ms": median(times) * 1e3,
        }));
    }
    let med = median(all);
    let out = serde_json::json!({
        "bench": "mppi",
        "threads": rayon::current_num_threads(),
        "samples": params_summary().0,
        "horizon_steps": params_summary().1,
        "iterations": params_summary().2,
        "repeats_per_goal": repeats,
        "median_ms_per_goal": med * 1e3,
        "rollout_steps_per_s": steps_per_goal / med,
        "goals": per_goal,
    });
    if json {
        outln!("{}", serde_json::to_string(&out)?);
    } else {
        outln!(
            "mppi: {:.2} ms/goal (median over {} goals × {repeats}), {:.3e} rollout-steps/s, {} threads",
            med * 1e3,
            goal_list.len(),
            steps_per_goal / med,
            rayon::current_num_threads()
        );
        for g in out["goals"].as_array().unwrap() {
            outln!(
                "  goal {:>12}: cost {:>9.3}  reached {:5}  collision-free {:5}  min clearance {:.3}",
                g["goal"].to_string(),
                g["cost"].as_f64().unwrap(),
                g["reached"],
                g["collision_free"],
                g["min_clearance"].as_f64().unwrap()
            );
        }
    }
    Ok(())
}

fn params_summary() -> (usize, usize, usize) {
    let p = MppiParams::default();
    (p.samples, p.horizon_steps, p.iterations)
}

fn bench_geometry(json: bool, repeats: usize) -> anyhow::Result<()> {
    let params = vega_geometry::GeometryParams::default();
    let mut scratch = vega_geometry::GeometryScratch::default();
    let (mut plane, mut bev, mut esdf) = (Vec::new(), Vec::new(), Vec::new());
    for seed in 0..5u64 {
        let (points, mask) = vega_geometry::bench::synthetic_floor_scene(640, 480, seed);
        let pm = vega_geometry::PointMap::new(640, 480, &points, Some(&mask))?;
        for _ in 0..repeats.max(1) {
            let g = vega_geometry::process_frame(&pm, &params, seed, &mut scratch)
                .map_err(|e| anyhow::anyhow!("bench scene {seed} rejected: {e}"))?;
            plane.push(g.timings.plane_us as f64 * 1e-3);
            bev.push(g.timings.level_bev_vis_us as f64 * 1e-3);
            esdf.push(g.timings.esdf_us as f64 * 1e-3);
        }
    }
    let (p, b, e) = (median(plane), median(bev), median(esdf));
    if json {
        outln!(
            "{}",
            serde_json::json!({
                "bench": "geometry", "width": 640, "height": 480, "grid": [200, 200], "seeds": 5,
                "repeats": repeats, "threads": rayon::current_num_threads(),
                "plane_fit_ms": p, "level_bev_visibility_ms": b, "esdf_ms": e, "total_ms": p + b + e,
            })
        );
    } else {
        outln!(
            "geometry (640×480, 200×200 grid, medians over 5 seeds × {repeats}, {} threads):",
            rayon::current_num_threads()
        );
        outln!("  plane fit                   {p:.3} ms");
        outln!("  levelling + BEV + visibility {b:.3} ms");
        outln!("  signed ESDF                 {e:.3} ms");
    }
    Ok(())
}
