//! Development helper: writes small but real VEGA-Bench shards (paper ESDF of a synthetic class grid, real
//! MPPI plans) without the `vega` CLI, for working on the Python package before the CLI is built. The tests
//! use `vega generate`; this is only a fallback for development.
//!
//! Usage: cargo run --release --example make_shards -- OUT_DIR N_FRAMES FRAMES_PER_SHARD [WIDTH HEIGHT]

use vega_geometry::{CellCounts, Grid, GridSpec, GroundPlane, Leveling, UnknownPolicy, signed_esdf};
use vega_mppi::{EsdfView, MppiParams, NoiseKey, Planner};
use vega_shard::*;

struct Rng(u64);
impl Rng {
    fn f32(&mut self) -> f32 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 40) as f32 / (1u64 << 24) as f32
    }
}

fn frame(id: u64, seed: u64, w: u32, h: u32, planner: &mut Planner) -> FrameRecord {
    let mut rng = Rng(id * 7919 + seed);
    let spec = GridSpec::default();
    let obstacles: Vec<([f32; 2], f32)> =
        (0..6).map(|_| ([1.5 + rng.f32() * 7.0, -3.5 + rng.f32() * 7.0], 0.2 + rng.f32() * 0.5)).collect();
    let mut classes = Grid::filled(spec, 0u8);
    let mut counts = CellCounts::default();
    for ix in 0..spec.nx {
        for iy in 0..spec.ny {
            let c = spec.cell_centre(ix, iy);
            let occ = obstacles.iter().any(|(o, r)| (c[0] - o[0]).hypot(c[1] - o[1]) < *r);
            let unknown = c[1].abs() > c[0] * 0.9 + 0.6;
            let k = spec.index(ix, iy);
            classes.data[k] = if occ {
                counts.occupied += 1;
                1
            } else if unknown {
                counts.unknown += 1;
                2
            } else {
                counts.free += 1;
                0
            };
        }
    }
    let esdf = signed_esdf(&classes, UnknownPolicy::Paper);
    let labels = ["chair", "door", "table", "plant", "sofa"];
    let mut px = Vec::with_capacity((w * h * 3) as usize);
    for v in 0..h {
        for _u in 0..w {
            let n = rng.f32() * 20.0;
            let base = if v > h / 2 { 110.0 + 80.0 * v as f32 / h as f32 } else { 190.0 - 40.0 * v as f32 / h as f32 };
            px.extend_from_slice(&[(base + n) as u8, (base * 0.9 + n) as u8, (base * 0.75 + n) as u8]);
        }
    }
    let (mut goals, mut trajs, mut dets) = (Vec::new(), Vec::new(), Vec::new());
    let view = EsdfView {
        data: &esdf.data,
        nx: spec.nx,
        ny: spec.ny,
        resolution: spec.resolution,
        origin_x: spec.origin_x,
        origin_y: spec.origin_y,
    };
    for i in 0..8u32 {
        let object = i < 3;
        let wp = [1.0 + rng.f32() * 7.0, -2.5 + rng.f32() * 5.0];
        let x1 = rng.f32() * (w as f32 * 0.7);
        let y1 = rng.f32() * (h as f32 * 0.6);
        let bbox = [x1, y1, x1 + 10.0 + rng.f32() * w as f32 * 0.25, y1 + 10.0 + rng.f32() * h as f32 * 0.3];
        let label = labels[(id as usize + i as usize) % labels.len()].to_string();
        if object {
            dets.push((label.clone(), bbox));
        }
        goals.push(GoalRecord {
            index: i,
            kind: if object { GoalKindRecord::Object } else { GoalKindRecord::FreeSpace },
            label: object.then(|| label.clone()),
            bbox: object.then_some(bbox),
            waypoint: wp,
        });
        let p = planner.plan(&view, wp, NoiseKey { seed, frame_id: id, goal_index: i }).expect("plan");
        trajs.push(TrajectoryRecord {
            goal_index: i,
            dt: TrajectoryRecord::PAPER_DT,
            path_dt: TrajectoryRecord::PAPER_PATH_DT,
            controls: p.controls,
            poses: p.poses,
            path_100hz: p.path_100hz,
            cost: p.cost,
            reached: p.reached,
            collision_free: p.collision_free,
            min_clearance: p.min_clearance,
            final_dist: p.final_dist,
            closest_dist: p.closest_dist,
        });
    }
    let pitch = 0.2f64;
    let (sp, cp) = pitch.sin_cos();
    FrameRecord {
        frame_id: id,
        timestamp_ns: id * 33_333_333,
        width: w,
        height: h,
        intrinsics: [w as f64 * 0.8, w as f64 * 0.8, w as f64 / 2.0, h as f64 / 2.0],
        rgb_jpeg: encode_jpeg(&px, w, h, DEFAULT_JPEG_QUALITY).expect("jpeg"),
        detections: dets,
        plane: GroundPlane { normal: [0.0, -cp, sp], offset: 1.2, n_inliers: 1000, inlier_ratio: 0.4, rms_residual: 0.01 },
        leveling: Leveling {
            rotation: [[0.0, -sp, cp], [-1.0, 0.0, 0.0], [0.0, -cp, -sp]],
            translation: [0.0, 0.0, 1.2],
            camera_height: 1.2,
            pitch,
            roll: 0.0,
        },
        n_valid: (w * h) as usize,
        counts,
        classes,
        esdf,
        goals,
        trajectories: trajs,
        dropped: vec![],
    }
}

fn main() {
    let a: Vec<String> = std::env::args().collect();
    if a.len() < 4 {
        eprintln!("usage: make_shards OUT_DIR N_FRAMES FRAMES_PER_SHARD [WIDTH HEIGHT]");
        std::process::exit(2);
    }
    let out = std::path::PathBuf::from(&a[1]);
    let n: u64 = a[2].parse().expect("N_FRAMES");
    let per: u64 = a[3].parse().expect("FRAMES_PER_SHARD");
    let w: u32 = a.get(4).map_or(640, |s| s.parse().expect("WIDTH"));
    let h: u32 = a.get(5).map_or(480, |s| s.parse().expect("HEIGHT"));
    std::fs::create_dir_all(&out).expect("mkdir");
    let seed = 5;
    let mut planner = Planner::new(MppiParams::default());
    let mut start = 0;
    let mut index = 0;
    while start < n {
        let end = (start + per).min(n);
        let meta = ShardMeta {
            shard_index: index,
            frame_start: start,
            frame_end: end,
            job_spec_toml: "[job]\nname = \"dev\"\n".into(),
            seed,
            source: "dev".into(),
            software_version: "vega-py make_shards".into(),
            models: vec![],
        };
        let mut wr = ShardWriter::create(&out, meta).expect("create");
        for id in start..end {
            if id % 5 == 4 {
                wr.write_reject(&RejectRecord {
                    frame_id: id,
                    timestamp_ns: id,
                    stage: "geometry".into(),
                    code: "no_plane".into(),
                    message: "dev reject".into(),
                })
                .expect("reject");
            } else {
                wr.write_frame(&frame(id, seed, w, h, &mut planner)).expect("frame");
            }
        }
        let info = wr.finish().expect("finish");
        println!("{} {} frames", info.path.display(), info.n_frames);
        start = end;
        index += 1;
    }
}
