//! The single-host pipeline: frame → geometry → goals → MPPI → shard records.
//!
//! A frame's outcome is a pure function of (frame input, job spec, job seed, frame id): every random
//! number is keyed by those, frames are processed in parallel but written in frame order, and timings never
//! enter a shard. That is what makes a shard's bytes independent of threads, workers, retries and crashes.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Instant;

use rayon::prelude::*;
use serde::Serialize;
use vega_geometry::{GeometryScratch, PointMap};
use vega_mppi::{EsdfView, NoiseKey, Planner};
use vega_perception::{Frame, FrameSource};
use vega_proto::spec::{JobSpec, ShardPlan};
use vega_shard::{
    DroppedGoalRecord, FrameRecord, GoalKindRecord, GoalRecord, RejectRecord, ShardInfo, ShardMeta, ShardWriter,
    TrajectoryRecord,
};

use crate::WorkerError;
use crate::convert::KernelParams;

/// Progress of one shard, reported after every frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct ShardProgress {
    pub frames_done: u64,
    pub rejects: u64,
    pub frames_total: u64,
}

/// A finished shard.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ShardOutput {
    pub path: PathBuf,
    pub digest_hex: String,
    pub bytes: u64,
    pub n_frames: u64,
    pub n_rejects: u64,
    pub rejects_by_reason: BTreeMap<String, u64>,
}

impl ShardOutput {
    /// The output of a shard the writer has finished.
    pub fn from_info(info: ShardInfo, rejects_by_reason: BTreeMap<String, u64>) -> Self {
        ShardOutput {
            path: info.path,
            digest_hex: info.digest_hex,
            bytes: info.bytes,
            n_frames: info.n_frames,
            n_rejects: info.n_rejects,
            rejects_by_reason,
        }
    }
}

/// Wall time spent per stage, summed over frames (microseconds; not deterministic, never in a shard).
#[derive(Debug, Default)]
pub struct StageClock {
    pub source_us: AtomicU64,
    pub geometry_us: AtomicU64,
    pub goals_us: AtomicU64,
    pub mppi_us: AtomicU64,
    pub encode_us: AtomicU64,
    pub write_us: AtomicU64,
    pub goals_planned: AtomicU64,
}

impl StageClock {
    fn add(counter: &AtomicU64, since: Instant) {
        counter.fetch_add(since.elapsed().as_micros() as u64, Ordering::Relaxed);
    }

    /// Seconds per stage, for `job.json` and progress displays.
    pub fn snapshot(&self) -> BTreeMap<&'static str, f64> {
        let s = |c: &AtomicU64| c.load(Ordering::Relaxed) as f64 * 1e-6;
        BTreeMap::from([
            ("source_s", s(&self.source_us)),
            ("geometry_s", s(&self.geometry_us)),
            ("goals_s", s(&self.goals_us)),
            ("mppi_s", s(&self.mppi_us)),
            ("encode_s", s(&self.encode_us)),
            ("write_s", s(&self.write_us)),
        ])
    }
}

/// What became of one frame.
#[derive(Clone, Debug)]
pub enum FrameOutcome {
    Accepted(Box<FrameRecord>),
    Rejected(RejectRecord),
}

impl FrameOutcome {
    pub fn frame_id(&self) -> u64 {
        match self {
            FrameOutcome::Accepted(r) => r.frame_id,
            FrameOutcome::Rejected(r) => r.frame_id,
        }
    }
}

/// The geometry stage's seed for one frame: a 64-bit mix of (job seed, frame id), so frames never share
/// their RANSAC subsample stream.
pub fn frame_seed(seed: u64, frame_id: u64) -> u64 {
    fn splitmix(mut z: u64) -> u64 {
        z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    splitmix(seed ^ splitmix(frame_id))
}

fn reject(frame_id: u64, timestamp_ns: u64, stage: &str, code: &str, message: String) -> FrameOutcome {
    FrameOutcome::Rejected(RejectRecord {
        frame_id,
        timestamp_ns,
        stage: stage.to_string(),
        code: code.to_string(),
        message,
    })
}

/// Per-thread state: the planner's and geometry's scratch buffers.
pub struct FrameContext {
    planner: Planner,
    geometry: GeometryScratch,
}

impl FrameContext {
    pub fn new(params: &KernelParams) -> Self {
        Self { planner: Planner::new(params.mppi.clone()), geometry: GeometryScratch::default() }
    }
}

/// The colour image of a frame: raw H×W×3 RGB (encoded to JPEG by the pipeline) or already JPEG.
#[derive(Clone, Copy, Debug)]
pub enum RgbInput<'a> {
    Raw(&'a [u8]),
    Jpeg(&'a [u8]),
}

/// One frame as the planner side sees it: borrowed, so it can sit on a source's `Frame` or on a
/// shared-memory sample without a copy.
#[derive(Clone, Debug)]
pub struct FrameInput<'a> {
    pub id: u64,
    pub timestamp_ns: u64,
    pub width: u32,
    pub height: u32,
    /// fx, fy, cx, cy in pixels.
    pub intrinsics: [f64; 4],
    pub point_map: PointMap<'a>,
    pub rgb: RgbInput<'a>,
    pub detections: Vec<(String, [f32; 4])>,
}

impl<'a> FrameInput<'a> {
    /// A view of a source's frame.
    pub fn from_frame(frame: &'a Frame) -> Self {
        let k = &frame.intrinsics;
        Self {
            id: frame.id,
            timestamp_ns: frame.timestamp_ns,
            width: frame.width,
            height: frame.height,
            intrinsics: [k.fx, k.fy, k.cx, k.cy],
            point_map: frame.point_map(),
            rgb: RgbInput::Raw(&frame.rgb),
            detections: frame.detections.iter().map(|d| (d.label.clone(), d.bbox)).collect(),
        }
    }
}

/// Runs geometry, goals and MPPI on one frame.
pub fn process_frame(
    frame: &FrameInput<'_>,
    spec: &JobSpec,
    params: &KernelParams,
    ctx: &mut FrameContext,
    clock: &StageClock,
) -> FrameOutcome {
    let (id, ts) = (frame.id, frame.timestamp_ns);
    let point_map = &frame.point_map;
    let t = Instant::now();
    let geometry = match vega_geometry::process_frame(point_map, &params.geometry, frame_seed(spec.seed, id), &mut ctx.geometry)
    {
        Ok(g) => g,
        Err(reason) => {
            StageClock::add(&clock.geometry_us, t);
            return reject(id, ts, "geometry", reason.code(), format!("frame {id}: {reason}"));
        }
    };
    StageClock::add(&clock.geometry_us, t);

    let t = Instant::now();
    let detections = &frame.detections;
    let goal_set = vega_goals::anchor_goals(
        point_map,
        &geometry.leveling,
        &geometry.classes,
        &geometry.esdf,
        detections,
        &params.goals,
        spec.seed,
        id,
    );
    StageClock::add(&clock.goals_us, t);

    let t = Instant::now();
    let esdf = &geometry.esdf;
    let view = EsdfView {
        data: &esdf.data,
        nx: esdf.spec.nx,
        ny: esdf.spec.ny,
        resolution: esdf.spec.resolution,
        origin_x: esdf.spec.origin_x,
        origin_y: esdf.spec.origin_y,
    };
    let mut trajectories = Vec::with_capacity(goal_set.goals.len());
    let mut kept_goals = Vec::with_capacity(goal_set.goals.len());
    let mut unplannable = Vec::new();
    for goal in &goal_set.goals {
        let key = NoiseKey { seed: spec.seed, frame_id: id, goal_index: goal.index };
        let plan = match ctx.planner.plan(&view, goal.waypoint, key) {
            Ok(plan) => plan,
            Err(e) => {
                StageClock::add(&clock.mppi_us, t);
                return reject(id, ts, "mppi", "planner_error", format!("frame {id}, goal {}: {e}", goal.index));
            }
        };
        // The paper keeps the lowest-cost *collision-free* rollout, or the best collision-free partial
        // trajectory that makes progress; a goal with neither has no reference trajectory.
        let start_dist = (goal.waypoint[0].powi(2) + goal.waypoint[1].powi(2)).sqrt();
        let drop = if !plan.collision_free {
            Some(("no_collision_free_trajectory", format!(
                "no collision-free rollout toward goal {} at ({:.2}, {:.2}) (min clearance {:.3} m)",
                goal.index, goal.waypoint[0], goal.waypoint[1], plan.min_clearance
            )))
        } else if !plan.reached && plan.final_dist >= start_dist {
            Some(("no_progress", format!(
                "the best collision-free rollout toward goal {} at ({:.2}, {:.2}) makes no progress",
                goal.index, goal.waypoint[0], goal.waypoint[1]
            )))
        } else {
            None
        };
        if let Some((code, message)) = drop {
            unplannable.push(DroppedGoalRecord {
                label: goal.label.clone().unwrap_or_else(|| "free space".to_string()),
                bbox: goal.bbox.unwrap_or([0.0; 4]),
                code: code.to_string(),
                message,
            });
            continue;
        }
        kept_goals.push(goal);
        trajectories.push(TrajectoryRecord {
            goal_index: goal.index,
            dt: params.mppi.dt as f32,
            path_dt: (params.mppi.dt / params.mppi.supervision_substeps as f64) as f32,
            controls: plan.controls,
            poses: plan.poses,
            path_100hz: plan.path_100hz,
            cost: plan.cost,
            reached: plan.reached,
            collision_free: plan.collision_free,
            min_clearance: plan.min_clearance,
            final_dist: plan.final_dist,
            closest_dist: plan.closest_dist,
        });
    }
    clock.goals_planned.fetch_add(goal_set.goals.len() as u64, Ordering::Relaxed);
    StageClock::add(&clock.mppi_us, t);

    let t = Instant::now();
    let rgb_jpeg = match frame.rgb {
        RgbInput::Raw(rgb) => match vega_shard::encode_jpeg(rgb, frame.width, frame.height, spec.jpeg_quality) {
            Ok(jpeg) => jpeg,
            Err(e) => {
                StageClock::add(&clock.encode_us, t);
                return reject(id, ts, "encode", "image_error", format!("frame {id}: {e}"));
            }
        },
        RgbInput::Jpeg(jpeg) => jpeg.to_vec(),
    };
    StageClock::add(&clock.encode_us, t);

    let goals = kept_goals
        .iter()
        .map(|g| GoalRecord {
            index: g.index,
            kind: match g.kind {
                vega_goals::GoalKind::Object => GoalKindRecord::Object,
                vega_goals::GoalKind::FreeSpace => GoalKindRecord::FreeSpace,
            },
            label: g.label.clone(),
            bbox: g.bbox,
            waypoint: g.waypoint,
        })
        .collect();
    let dropped = goal_set
        .dropped
        .iter()
        .map(|d| DroppedGoalRecord {
            label: d.label.clone(),
            bbox: d.bbox,
            code: d.reason.code().to_string(),
            message: d.reason.to_string(),
        })
        .chain(unplannable)
        .collect();
    FrameOutcome::Accepted(Box::new(FrameRecord {
        frame_id: id,
        timestamp_ns: ts,
        width: frame.width,
        height: frame.height,
        intrinsics: frame.intrinsics,
        rgb_jpeg,
        detections: frame.detections.clone(),
        plane: geometry.plane,
        leveling: geometry.leveling,
        n_valid: geometry.n_valid,
        counts: geometry.counts,
        classes: geometry.classes,
        esdf: geometry.esdf,
        goals,
        trajectories,
        dropped,
    }))
}

/// Reads frame `id` from the source and processes it; source errors become rejects.
pub fn run_frame(
    source: &dyn FrameSource,
    id: u64,
    spec: &JobSpec,
    params: &KernelParams,
    ctx: &mut FrameContext,
    clock: &StageClock,
) -> FrameOutcome {
    let t = Instant::now();
    let frame = source.frame(id);
    StageClock::add(&clock.source_us, t);
    match frame {
        Ok(frame) => process_frame(&FrameInput::from_frame(&frame), spec, params, ctx, clock),
        Err(e) => reject(id, id * 100_000_000, "source", "source_error", format!("frame {id}: {e}")),
    }
}

/// Opens the job's source (fails with the source's own error message): `python:MODULE:FUNCTION@SOURCE`
/// through vega-pyhost (the `python-source` feature), every other kind through vega-perception.
pub fn open_source(spec: &JobSpec) -> Result<Box<dyn FrameSource>, WorkerError> {
    let source = spec.source.trim();
    if source.starts_with("python:") {
        #[cfg(feature = "python-source")]
        {
            return vega_pyhost::PythonSource::open(source)
                .map(|s| Box::new(s) as Box<dyn FrameSource>)
                .map_err(|e| WorkerError::Source(e.to_string()));
        }
        #[cfg(not(feature = "python-source"))]
        {
            return Err(WorkerError::Source(format!(
                "source `{source}`: this build has no Python support (build vega with its `python-source` feature)"
            )));
        }
    }
    vega_perception::open_source(source).map_err(|e| WorkerError::Source(e.to_string()))
}

/// Checks that a job's source opens and its parameters convert (what a worker does before leasing).
pub fn check_source(spec: &JobSpec) -> Result<(), WorkerError> {
    KernelParams::from_spec(spec)?;
    let source = open_source(spec)?;
    if let Some(len) = source.len()
        && spec.frame_end > len
    {
        return Err(WorkerError::Source(format!(
            "source `{}` has {len} frames, the job asks for frames up to {}",
            spec.source, spec.frame_end
        )));
    }
    Ok(())
}

/// The metadata record every shard of a job carries.
pub fn shard_meta(spec: &JobSpec, source: &dyn FrameSource, shard: &ShardPlan) -> ShardMeta {
    let info = source.describe();
    ShardMeta {
        shard_index: shard.index,
        frame_start: shard.frame_start,
        frame_end: shard.frame_end,
        job_spec_toml: spec.to_toml_string(),
        seed: spec.seed,
        source: format!("{} ({})", info.spec, info.description),
        software_version: format!("vega {}", env!("CARGO_PKG_VERSION")),
        models: info.models,
    }
}

/// Computes one shard and writes it atomically into `out_dir`.
///
/// Frames run in parallel on the current rayon pool; records are written in frame order. `cancel` is
/// checked between frames: a cancelled shard leaves no file behind.
pub fn run_shard(
    spec: &JobSpec,
    shard: &ShardPlan,
    out_dir: &Path,
    progress: &(dyn Fn(ShardProgress) + Sync),
    cancel: &AtomicBool,
) -> Result<ShardOutput, WorkerError> {
    let source = open_source(spec)?;
    let clock = StageClock::default();
    run_shard_with(spec, source.as_ref(), shard, out_dir, progress, cancel, &clock)
}

/// [`run_shard`] with a source already opened and a caller's stage clock.
pub fn run_shard_with(
    spec: &JobSpec,
    source: &dyn FrameSource,
    shard: &ShardPlan,
    out_dir: &Path,
    progress: &(dyn Fn(ShardProgress) + Sync),
    cancel: &AtomicBool,
    clock: &StageClock,
) -> Result<ShardOutput, WorkerError> {
    let params = KernelParams::from_spec(spec)?;
    std::fs::create_dir_all(out_dir).map_err(|e| WorkerError::Io(format!("{}: {e}", out_dir.display())))?;
    let total = shard.n_frames();
    let done = AtomicU64::new(0);
    let rejects = AtomicU64::new(0);
    let contexts: Mutex<Vec<FrameContext>> = Mutex::new(Vec::new());

    // Frames in windows so memory stays bounded (a record is a few hundred KB) while every core is busy.
    let window = (rayon::current_num_threads() * 2).max(2) as u64;
    let mut writer = ShardWriter::create(out_dir, shard_meta(spec, source, shard))?;
    let mut rejects_by_reason = BTreeMap::new();
    let mut start = shard.frame_start;
    while start < shard.frame_end {
        if cancel.load(Ordering::Relaxed) {
            return Err(WorkerError::Cancelled);
        }
        let end = (start + window).min(shard.frame_end);
        let outcomes: Vec<FrameOutcome> = (start..end)
            .into_par_iter()
            .map(|id| {
                let mut ctx = contexts.lock().unwrap().pop().unwrap_or_else(|| FrameContext::new(&params));
                let outcome = if cancel.load(Ordering::Relaxed) {
                    None
                } else {
                    Some(run_frame(source, id, spec, &params, &mut ctx, clock))
                };
                contexts.lock().unwrap().push(ctx);
                if let Some(FrameOutcome::Rejected(_)) = &outcome {
                    rejects.fetch_add(1, Ordering::Relaxed);
                }
                let n = done.fetch_add(1, Ordering::Relaxed) + 1;
                progress(ShardProgress { frames_done: n, rejects: rejects.load(Ordering::Relaxed), frames_total: total });
                outcome
            })
            .collect::<Option<Vec<_>>>()
            .ok_or(WorkerError::Cancelled)?;
        let t = Instant::now();
        for outcome in outcomes {
            match outcome {
                FrameOutcome::Accepted(record) => writer.write_frame(&record)?,
                FrameOutcome::Rejected(record) => {
                    *rejects_by_reason.entry(record.code.clone()).or_insert(0) += 1;
                    writer.write_reject(&record)?;
                }
            }
        }
        StageClock::add(&clock.write_us, t);
        start = end;
    }
    let t = Instant::now();
    let info: ShardInfo = writer.finish()?;
    StageClock::add(&clock.write_us, t);
    Ok(ShardOutput::from_info(info, rejects_by_reason))
}
