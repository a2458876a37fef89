//! Deterministic synthetic records for the shard tests.
#![allow(dead_code)]

use vega_geometry::{CellCounts, Grid, GridSpec, GroundPlane, Leveling};
use vega_shard::*;

/// SplitMix64: a tiny deterministic generator for test data.
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    pub fn f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
}

pub struct FrameShape {
    pub width: u32,
    pub height: u32,
    pub grid: GridSpec,
    pub n_goals: usize,
    pub horizon_steps: usize,
}

impl FrameShape {
    /// The paper's sizes: 640×480 RGB, 200×200 ESDF, 20 goals, 100 steps (501 points at 100 Hz).
    pub fn paper() -> Self {
        Self { width: 640, height: 480, grid: GridSpec::default(), n_goals: 20, horizon_steps: 100 }
    }
    pub fn small() -> Self {
        Self {
            width: 64,
            height: 48,
            grid: GridSpec { nx: 40, ny: 30, resolution: 0.25, origin_x: 0.0, origin_y: -3.75 },
            n_goals: 4,
            horizon_steps: 20,
        }
    }
}

/// A smooth synthetic scene image with some texture (JPEG sizes like a real indoor frame).
pub fn image(w: u32, h: u32, seed: u64) -> Vec<u8> {
    let mut rng = Rng(seed);
    let mut px = Vec::with_capacity((w * h * 3) as usize);
    for v in 0..h {
        for u in 0..w {
            let floor = v > h / 2;
            let base = if floor { 120.0 + 60.0 * (v as f32 / h as f32) } else { 200.0 - 50.0 * (v as f32 / h as f32) };
            let stripe = if ((u / 37) + (v / 29)) % 5 == 0 { 40.0 } else { 0.0 };
            let noise = rng.f32() * 24.0;
            let r = (base + stripe + noise).min(255.0);
            let g = (base * 0.9 + noise).min(255.0);
            let b = (base * 0.8 + stripe * 0.5 + noise).min(255.0);
            px.extend_from_slice(&[r as u8, g as u8, b as u8]);
        }
    }
    px
}

pub fn frame(id: u64, shape: &FrameShape) -> FrameRecord {
    let mut rng = Rng(id.wrapping_mul(7919).wrapping_add(13));
    let rgb = image(shape.width, shape.height, id);
    let rgb_jpeg = encode_jpeg(&rgb, shape.width, shape.height, DEFAULT_JPEG_QUALITY).unwrap();
    let spec = shape.grid;
    // ESDF like an exact EDT on cell centres: distance (in whole cells) to the nearest of a few round
    // obstacles whose centres and radii are whole cells, minus the radius.
    let obstacles: Vec<(i64, i64, i64)> = (0..5)
        .map(|_| {
            let cx = (rng.f32() * spec.nx as f32) as i64;
            let cy = (rng.f32() * spec.ny as f32) as i64;
            (cx, cy, 2 + (rng.f32() * 10.0) as i64)
        })
        .collect();
    let mut esdf = Grid::filled(spec, 0.0f32);
    let mut classes = Grid::filled(spec, 0u8);
    let mut counts = CellCounts::default();
    for ix in 0..spec.nx {
        for iy in 0..spec.ny {
            let c = spec.cell_centre(ix, iy);
            let d = obstacles
                .iter()
                .map(|&(ox, oy, r)| {
                    let (dx, dy) = (ix as i64 - ox, iy as i64 - oy);
                    (((dx * dx + dy * dy) as f32).sqrt() - r as f32) * spec.resolution
                })
                .fold(f32::INFINITY, f32::min);
            let unknown = c[1].abs() > c[0] * 0.9 + 0.5;
            let k = spec.index(ix, iy);
            esdf.data[k] = if unknown { -spec.resolution } else { d };
            classes.data[k] = if unknown {
                counts.unknown += 1;
                2
            } else if d < 0.0 {
                counts.occupied += 1;
                1
            } else {
                counts.free += 1;
                0
            };
        }
    }
    let n_obj = shape.n_goals / 2;
    let labels = ["chair", "door", "table", "plant", "sofa", "person"];
    let mut detections = Vec::new();
    let mut goals = Vec::new();
    let mut trajectories = Vec::new();
    for i in 0..shape.n_goals {
        let object = i < n_obj;
        let wp = [0.5 + rng.f32() * 8.0, -3.0 + rng.f32() * 6.0];
        let bbox = [rng.f32() * 500.0, rng.f32() * 300.0, 0.0, 0.0];
        let bbox = [bbox[0], bbox[1], bbox[0] + 20.0 + rng.f32() * 100.0, bbox[1] + 20.0 + rng.f32() * 100.0];
        let label = labels[i % labels.len()].to_string();
        if object {
            detections.push((label.clone(), bbox));
        }
        goals.push(GoalRecord {
            index: i as u32,
            kind: if object { GoalKindRecord::Object } else { GoalKindRecord::FreeSpace },
            label: object.then(|| label.clone()),
            bbox: object.then_some(bbox),
            waypoint: wp,
        });
        // A unicycle rollout toward the waypoint.
        let h = shape.horizon_steps;
        let dt = TrajectoryRecord::PAPER_DT;
        let mut controls = Vec::with_capacity(h);
        let mut poses = vec![[0.0f32, 0.0, 0.0]];
        let (mut x, mut y, mut th) = (0.0f32, 0.0f32, 0.0f32);
        for _ in 0..h {
            let bearing = (wp[1] - y).atan2(wp[0] - x) - th;
            let w = bearing.sin().atan2(bearing.cos()).clamp(-2.5, 2.5) + (rng.f32() - 0.5) * 0.1;
            let v = (((wp[0] - x).powi(2) + (wp[1] - y).powi(2)).sqrt()).min(2.0) * (0.9 + 0.1 * rng.f32());
            controls.push([v, w]);
            x += v * th.cos() * dt;
            y += v * th.sin() * dt;
            th += w * dt;
            poses.push([x, y, th]);
        }
        let sub = 5;
        let mut path = Vec::with_capacity(h * sub + 1);
        for k in 0..h {
            let (a, b) = (poses[k], poses[k + 1]);
            for s in 0..sub {
                let t = s as f32 / sub as f32;
                path.push([a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t]);
            }
        }
        path.push([poses[h][0], poses[h][1]]);
        let fd = ((x - wp[0]).powi(2) + (y - wp[1]).powi(2)).sqrt();
        trajectories.push(TrajectoryRecord {
            goal_index: i as u32,
            dt,
            path_dt: TrajectoryRecord::PAPER_PATH_DT,
            controls,
            poses,
            path_100hz: path,
            cost: 10.0 * rng.f32() as f64 + 1.0 / 3.0,
            reached: fd < 0.5,
            collision_free: rng.f32() > 0.2,
            min_clearance: rng.f32() - 0.1,
            final_dist: fd,
            closest_dist: fd * 0.9,
        });
    }
    let dropped = vec![DroppedGoalRecord {
        label: "lamp".into(),
        bbox: [10.0, 20.0, 30.5, 44.25],
        code: "no_floor_contact".into(),
        message: format!("frame {id}: the box bottom hits no floor point within 0.30 m"),
    }];
    detections.push(("lamp".into(), [10.0, 20.0, 30.5, 44.25]));
    let pitch = 0.1 + 0.01 * (id % 7) as f64;
    let (sp, cp) = pitch.sin_cos();
    FrameRecord {
        frame_id: id,
        timestamp_ns: 1_700_000_000_000_000_000 + id * 33_333_333,
        width: shape.width,
        height: shape.height,
        intrinsics: [525.0, 525.5, shape.width as f64 / 2.0 - 0.5, shape.height as f64 / 2.0 + 0.25],
        rgb_jpeg,
        detections,
        plane: GroundPlane {
            normal: [0.0, -cp, sp],
            offset: 1.2,
            n_inliers: 100_000 + id as usize,
            inlier_ratio: 0.41234,
            rms_residual: 0.0123,
        },
        leveling: Leveling {
            rotation: [[0.0, -sp, cp], [-1.0, 0.0, 0.0], [0.0, -cp, -sp]],
            translation: [0.0, 0.0, 1.2],
            camera_height: 1.2,
            pitch,
            roll: 0.001,
        },
        n_valid: 250_000 + id as usize,
        counts,
        classes,
        esdf,
        goals,
        trajectories,
        dropped,
    }
}

pub fn reject(id: u64) -> RejectRecord {
    RejectRecord {
        frame_id: id,
        timestamp_ns: 1_700_000_000_000_000_000 + id * 33_333_333,
        stage: "geometry".into(),
        code: "no_plane".into(),
        message: format!("frame {id}: no plane with ≥ 5000 inliers"),
    }
}

pub fn meta(shard_index: u32, frame_start: u64, frame_end: u64) -> ShardMeta {
    ShardMeta {
        shard_index,
        frame_start,
        frame_end,
        job_spec_toml: "[job]\nname = \"test\"\nseed = 7\n\n[mppi]\nsamples = 8192\n".into(),
        seed: 7,
        source: "synthetic:7".into(),
        software_version: "vega 0.1.0 (test)".into(),
        models: vec!["synthetic-depth v1".into(), "synthetic-detector v1".into()],
    }
}

/// A fresh empty directory under the target dir's tmp space.
pub fn tmp_dir(name: &str) -> std::path::PathBuf {
    let base = std::env::var_os("CARGO_TARGET_TMPDIR")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(std::env::temp_dir);
    let d = base.join(format!("vega-shard-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Writes `frames` (accepted ids) and `rejects` (rejected ids) interleaved by id into `dir`.
pub fn write_shard(dir: &std::path::Path, index: u32, range: (u64, u64), accepted: &[u64], rejected: &[u64], shape: &FrameShape) -> ShardInfo {
    let mut w = ShardWriter::create(dir, meta(index, range.0, range.1)).unwrap();
    let mut ids: Vec<(u64, bool)> = accepted.iter().map(|&i| (i, true)).chain(rejected.iter().map(|&i| (i, false))).collect();
    ids.sort();
    for (id, ok) in ids {
        if ok {
            w.write_frame(&frame(id, shape)).unwrap();
        } else {
            w.write_reject(&reject(id)).unwrap();
        }
    }
    w.finish().unwrap()
}
