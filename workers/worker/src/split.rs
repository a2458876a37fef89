//! Split worker roles on one host: a **perception** process reads a shard's frames from the job's source and
//! hands them to **planner** processes through iceoryx2 shared memory (`vega-shm`); planners run geometry,
//! goals and MPPI directly on the shared-memory slices and send each frame's outcome back; perception writes
//! the shard in frame order through the same [`ShardWriter`] path as `--role all`, so the bytes are
//! identical.
//!
//! Protocol (on top of `vega-shm`'s pull service, see `vega_shm::transport`):
//! - Every frame carries the job spec TOML as its *context* and the first 8 bytes of the spec's BLAKE3 as
//!   the context digest. A planner parses a spec only when the digest changes (once per job), so frames are
//!   self-contained: a redelivered frame needs nothing else, and no control message can be missed.
//! - A planner's ack of a frame carries the frame's outcome, encoded by [`encode_outcome`] (a versioned,
//!   little-endian, bit-exact record: JPEG, grids, goals, trajectories — a few hundred KB). An ack names
//!   (frame id, context digest), so a late result of another job is never taken for this one.
//! - Colour goes to planners as raw RGB: the JPEG is encoded on the planner (it is the planner's CPU that
//!   scales), exactly as `process_frame` does in one process.
//! - Frames the service cannot carry (larger than its sizing, too many detections, inconsistent buffers)
//!   and frames given up after repeated planner deaths are computed in the perception process itself with
//!   the same `process_frame`: same bytes, only slower.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, TryRecvError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use vega_geometry::{CellCounts, Grid, GridSpec, GroundPlane, Leveling};
use vega_perception::{Frame, PerceptionError};
use vega_proto::spec::{JobSpec, ShardPlan};
use vega_shard::{
    DroppedGoalRecord, FrameRecord, GoalKindRecord, GoalRecord, RejectRecord, ShardInfo, ShardWriter, TrajectoryRecord,
};
use vega_shm::transport::MAX_PREFETCH;
use vega_shm::{FrameConsumer, FrameProducer, Next, ProducerStats, ReceivedFrame, RgbEncoding, ShmConfig, ShmError, ShmFrame};

use crate::WorkerError;
use crate::convert::KernelParams;
use crate::pipeline::{
    FrameContext, FrameInput, FrameOutcome, RgbInput, ShardOutput, ShardProgress, StageClock, open_source, process_frame,
    run_frame, shard_meta,
};

/// Most planners one perception process serves.
pub const MAX_PLANNERS: usize = 16;
/// Frames in flight at once across all planners (shared-memory chunks of ~5 MB each for 640×480).
pub const MAX_IN_FLIGHT: usize = 16;
/// Frames the perception process reads ahead of what planners have taken.
pub const READ_AHEAD: usize = 2;
/// How long a planner waits for a producer per connection attempt.
const CONNECT_POLL: Duration = Duration::from_millis(500);
/// Bound on a single ack / close (the producer is local; this only guards against a hung one).
const ACK_TIMEOUT: Duration = Duration::from_secs(10);
/// After this long without progress, a perception process says it is waiting for planners.
const STALL_NOTICE: Duration = Duration::from_secs(10);

/// Frames of the job's next shard that the perception side reads and hands to the planners while the
/// current shard's last frames are planned, so that neither the planners nor a model-running source idle
/// at shard boundaries (finishing the shard, completing the lease, leasing the next one). Their outcomes
/// wait in the runner for the next lease; if that lease is another shard or job they are dropped (the
/// shard's own run computes every frame it does not find). Outcomes are keyed by frame id and the job
/// spec's digest, and are the same bytes whoever computes them, so the shards do not change.
pub const LOOKAHEAD_FRAMES: u64 = 4;

/// The default instance name: `vega-<cluster>` (host-local: iceoryx2 services live in this host's
/// `/dev/shm` and `/tmp/iceoryx2`).
pub fn default_instance(cluster: &str) -> String {
    format!("vega-{cluster}")
}

/// The service sizing both roles use (they must agree on it).
pub fn shm_config(instance: &str) -> ShmConfig {
    let mut cfg = ShmConfig::for_instance(instance);
    cfg.max_planners = MAX_PLANNERS;
    cfg.max_in_flight = Some(MAX_IN_FLIGHT);
    cfg
}

/// Creates the producer, retrying for a few seconds while a dead predecessor's server is still registered
/// (its dead node may be in the middle of being cleaned up by a planner).
fn create_producer(cfg: &ShmConfig) -> Result<FrameProducer, WorkerError> {
    let t0 = Instant::now();
    loop {
        match FrameProducer::create(cfg) {
            Err(ShmError::ProducerExists { .. }) if t0.elapsed() < Duration::from_secs(5) => {
                std::thread::sleep(Duration::from_millis(100));
            }
            r => return r.map_err(shm_err),
        }
    }
}

fn shm_err(e: ShmError) -> WorkerError {
    match e {
        ShmError::Interrupted => WorkerError::Cancelled,
        e => WorkerError::Io(format!("shared memory: {e}")),
    }
}

/// The job's context as frames carry it: the spec TOML and the first 8 bytes of its BLAKE3.
pub fn spec_context(spec: &JobSpec) -> (Arc<[u8]>, u64) {
    let toml = spec.to_toml_string().into_bytes();
    let h = blake3::hash(&toml);
    let mut d = [0u8; 8];
    d.copy_from_slice(&h.as_bytes()[..8]);
    (Arc::from(toml), u64::from_le_bytes(d))
}

// ---------------------------------------------------------------------------------------------------------
// Outcome codec

const OUTCOME_MAGIC: &[u8; 8] = b"VEGAOUT1";
const TAG_ACCEPTED: u8 = 1;
const TAG_REJECTED: u8 = 2;
const TAG_ERROR: u8 = 3;

struct Enc<'a>(&'a mut Vec<u8>);

impl Enc<'_> {
    fn u8(&mut self, v: u8) {
        self.0.push(v);
    }
    fn u32(&mut self, v: u32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f32(&mut self, v: f32) {
        self.u32(v.to_bits());
    }
    fn f64(&mut self, v: f64) {
        self.u64(v.to_bits());
    }
    fn bytes(&mut self, b: &[u8]) {
        self.u64(b.len() as u64);
        self.0.extend_from_slice(b);
    }
    fn str(&mut self, s: &str) {
        self.bytes(s.as_bytes());
    }
    fn f32s<const N: usize>(&mut self, v: &[[f32; N]]) {
        self.u64(v.len() as u64);
        for a in v {
            for &x in a {
                self.f32(x);
            }
        }
    }
    fn bbox(&mut self, b: &[f32; 4]) {
        for &x in b {
            self.f32(x);
        }
    }
    fn spec(&mut self, s: &GridSpec) {
        self.u64(s.nx as u64);
        self.u64(s.ny as u64);
        self.f32(s.resolution);
        self.f32(s.origin_x);
        self.f32(s.origin_y);
    }
}

struct Dec<'a> {
    b: &'a [u8],
    pos: usize,
}

type DecResult<T> = Result<T, String>;

impl<'a> Dec<'a> {
    fn take(&mut self, n: usize) -> DecResult<&'a [u8]> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.b.len()).ok_or_else(|| {
            format!("truncated outcome: {n} bytes wanted at {} of {}", self.pos, self.b.len())
        })?;
        let s = &self.b[self.pos..end];
        self.pos = end;
        Ok(s)
    }
    fn arr<const N: usize>(&mut self) -> DecResult<[u8; N]> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N)?);
        Ok(a)
    }
    fn u8(&mut self) -> DecResult<u8> {
        Ok(self.take(1)?[0])
    }
    fn bool(&mut self) -> DecResult<bool> {
        match self.u8()? {
            0 => Ok(false),
            1 => Ok(true),
            v => Err(format!("bad bool {v}")),
        }
    }
    fn u32(&mut self) -> DecResult<u32> {
        Ok(u32::from_le_bytes(self.arr()?))
    }
    fn u64(&mut self) -> DecResult<u64> {
        Ok(u64::from_le_bytes(self.arr()?))
    }
    fn usize(&mut self) -> DecResult<usize> {
        usize::try_from(self.u64()?).map_err(|e| e.to_string())
    }
    fn f32(&mut self) -> DecResult<f32> {
        Ok(f32::from_bits(self.u32()?))
    }
    fn f64(&mut self) -> DecResult<f64> {
        Ok(f64::from_bits(self.u64()?))
    }
    /// A length that must fit in the rest of the buffer at `elem` bytes per element.
    fn len(&mut self, elem: usize) -> DecResult<usize> {
        let n = self.usize()?;
        if n.checked_mul(elem).is_none_or(|b| b > self.b.len() - self.pos) {
            return Err(format!("length {n} exceeds the outcome"));
        }
        Ok(n)
    }
    fn bytes(&mut self) -> DecResult<Vec<u8>> {
        let n = self.len(1)?;
        Ok(self.take(n)?.to_vec())
    }
    fn str(&mut self) -> DecResult<String> {
        String::from_utf8(self.bytes()?).map_err(|e| e.to_string())
    }
    fn f32s<const N: usize>(&mut self) -> DecResult<Vec<[f32; N]>> {
        let n = self.len(4 * N)?;
        (0..n).map(|_| self.bbox_n::<N>()).collect()
    }
    fn bbox_n<const N: usize>(&mut self) -> DecResult<[f32; N]> {
        let mut a = [0f32; N];
        for x in &mut a {
            *x = self.f32()?;
        }
        Ok(a)
    }
    fn spec(&mut self) -> DecResult<GridSpec> {
        Ok(GridSpec { nx: self.usize()?, ny: self.usize()?, resolution: self.f32()?, origin_x: self.f32()?, origin_y: self.f32()? })
    }
}

/// Encodes what became of a frame (bit-exact: every float by its bits) into `out` (cleared first).
pub fn encode_outcome(o: &FrameOutcome, out: &mut Vec<u8>) {
    out.clear();
    out.extend_from_slice(OUTCOME_MAGIC);
    let mut e = Enc(out);
    match o {
        FrameOutcome::Rejected(r) => {
            e.u8(TAG_REJECTED);
            e.u64(r.frame_id);
            e.u64(r.timestamp_ns);
            e.str(&r.stage);
            e.str(&r.code);
            e.str(&r.message);
        }
        FrameOutcome::Accepted(r) => {
            e.u8(TAG_ACCEPTED);
            e.u64(r.frame_id);
            e.u64(r.timestamp_ns);
            e.u32(r.width);
            e.u32(r.height);
            r.intrinsics.iter().for_each(|&v| e.f64(v));
            e.bytes(&r.rgb_jpeg);
            e.u64(r.detections.len() as u64);
            for (label, bbox) in &r.detections {
                e.str(label);
                e.bbox(bbox);
            }
            let p = &r.plane;
            p.normal.iter().for_each(|&v| e.f64(v));
            e.f64(p.offset);
            e.u64(p.n_inliers as u64);
            e.f64(p.inlier_ratio);
            e.f64(p.rms_residual);
            let l = &r.leveling;
            l.rotation.iter().flatten().for_each(|&v| e.f64(v));
            l.translation.iter().for_each(|&v| e.f64(v));
            e.f64(l.camera_height);
            e.f64(l.pitch);
            e.f64(l.roll);
            e.u64(r.n_valid as u64);
            e.u64(r.counts.free as u64);
            e.u64(r.counts.occupied as u64);
            e.u64(r.counts.unknown as u64);
            e.spec(&r.classes.spec);
            e.bytes(&r.classes.data);
            e.spec(&r.esdf.spec);
            e.u64(r.esdf.data.len() as u64);
            r.esdf.data.iter().for_each(|&v| e.f32(v));
            e.u64(r.goals.len() as u64);
            for g in &r.goals {
                e.u32(g.index);
                e.u8(match g.kind {
                    GoalKindRecord::Object => 0,
                    GoalKindRecord::FreeSpace => 1,
                });
                match &g.label {
                    Some(s) => {
                        e.u8(1);
                        e.str(s);
                    }
                    None => e.u8(0),
                }
                match &g.bbox {
                    Some(b) => {
                        e.u8(1);
                        e.bbox(b);
                    }
                    None => e.u8(0),
                }
                e.f32(g.waypoint[0]);
                e.f32(g.waypoint[1]);
            }
            e.u64(r.trajectories.len() as u64);
            for t in &r.trajectories {
                e.u32(t.goal_index);
                e.f32(t.dt);
                e.f32(t.path_dt);
                e.f32s(&t.controls);
                e.f32s(&t.poses);
                e.f32s(&t.path_100hz);
                e.f64(t.cost);
                e.u8(t.reached as u8);
                e.u8(t.collision_free as u8);
                e.f32(t.min_clearance);
                e.f32(t.final_dist);
                e.f32(t.closest_dist);
            }
            e.u64(r.dropped.len() as u64);
            for d in &r.dropped {
                e.str(&d.label);
                e.bbox(&d.bbox);
                e.str(&d.code);
                e.str(&d.message);
            }
        }
    }
}

fn encode_error(message: &str, out: &mut Vec<u8>) {
    out.clear();
    out.extend_from_slice(OUTCOME_MAGIC);
    let mut e = Enc(out);
    e.u8(TAG_ERROR);
    e.str(message);
}

/// Decodes [`encode_outcome`]'s bytes. A planner that could not process the frame at all (say, a spec it
/// cannot parse) sends an error, which comes back as `WorkerError::Spec`.
pub fn decode_outcome(bytes: &[u8]) -> Result<FrameOutcome, WorkerError> {
    let bad = |why: String| WorkerError::Io(format!("planner result: {why}"));
    if bytes.get(..8) != Some(&OUTCOME_MAGIC[..]) {
        return Err(bad("not a vega outcome (bad magic)".into()));
    }
    let mut d = Dec { b: bytes, pos: 8 };
    let o = match d.u8().map_err(bad)? {
        TAG_REJECTED => decode_reject(&mut d).map_err(bad)?,
        TAG_ACCEPTED => FrameOutcome::Accepted(Box::new(decode_record(&mut d).map_err(bad)?)),
        TAG_ERROR => return Err(WorkerError::Spec(format!("planner: {}", d.str().map_err(bad)?))),
        t => return Err(bad(format!("unknown tag {t}"))),
    };
    if d.pos != bytes.len() {
        return Err(bad(format!("{} trailing bytes", bytes.len() - d.pos)));
    }
    Ok(o)
}

fn decode_reject(d: &mut Dec<'_>) -> DecResult<FrameOutcome> {
    Ok(FrameOutcome::Rejected(RejectRecord {
        frame_id: d.u64()?,
        timestamp_ns: d.u64()?,
        stage: d.str()?,
        code: d.str()?,
        message: d.str()?,
    }))
}

fn decode_record(d: &mut Dec<'_>) -> DecResult<FrameRecord> {
    let frame_id = d.u64()?;
    let timestamp_ns = d.u64()?;
    let (width, height) = (d.u32()?, d.u32()?);
    let intrinsics = [d.f64()?, d.f64()?, d.f64()?, d.f64()?];
    let rgb_jpeg = d.bytes()?;
    let n = d.len(8 + 16)?;
    let detections = (0..n).map(|_| Ok((d.str()?, d.bbox_n::<4>()?))).collect::<DecResult<_>>()?;
    let plane = GroundPlane {
        normal: [d.f64()?, d.f64()?, d.f64()?],
        offset: d.f64()?,
        n_inliers: d.usize()?,
        inlier_ratio: d.f64()?,
        rms_residual: d.f64()?,
    };
    let mut rotation = [[0f64; 3]; 3];
    for v in rotation.iter_mut().flatten() {
        *v = d.f64()?;
    }
    let leveling = Leveling {
        rotation,
        translation: [d.f64()?, d.f64()?, d.f64()?],
        camera_height: d.f64()?,
        pitch: d.f64()?,
        roll: d.f64()?,
    };
    let n_valid = d.usize()?;
    let counts = CellCounts { free: d.usize()?, occupied: d.usize()?, unknown: d.usize()? };
    let classes = Grid { spec: d.spec()?, data: d.bytes()? };
    let esdf_spec = d.spec()?;
    let n = d.len(4)?;
    let esdf = Grid { spec: esdf_spec, data: (0..n).map(|_| d.f32()).collect::<DecResult<_>>()? };
    let n = d.len(4 + 1 + 1 + 1 + 8)?;
    let goals = (0..n)
        .map(|_| {
            let index = d.u32()?;
            let kind = match d.u8()? {
                0 => GoalKindRecord::Object,
                1 => GoalKindRecord::FreeSpace,
                k => return Err(format!("bad goal kind {k}")),
            };
            let label = if d.bool()? { Some(d.str()?) } else { None };
            let bbox = if d.bool()? { Some(d.bbox_n::<4>()?) } else { None };
            Ok(GoalRecord { index, kind, label, bbox, waypoint: [d.f32()?, d.f32()?] })
        })
        .collect::<DecResult<_>>()?;
    let n = d.len(4 + 4 + 4 + 24 + 8 + 2 + 12)?;
    let trajectories = (0..n)
        .map(|_| {
            Ok(TrajectoryRecord {
                goal_index: d.u32()?,
                dt: d.f32()?,
                path_dt: d.f32()?,
                controls: d.f32s::<2>()?,
                poses: d.f32s::<3>()?,
                path_100hz: d.f32s::<2>()?,
                cost: d.f64()?,
                reached: d.bool()?,
                collision_free: d.bool()?,
                min_clearance: d.f32()?,
                final_dist: d.f32()?,
                closest_dist: d.f32()?,
            })
        })
        .collect::<DecResult<_>>()?;
    let n = d.len(8 + 16 + 8 + 8)?;
    let dropped = (0..n)
        .map(|_| Ok(DroppedGoalRecord { label: d.str()?, bbox: d.bbox_n::<4>()?, code: d.str()?, message: d.str()? }))
        .collect::<DecResult<_>>()?;
    Ok(FrameRecord {
        frame_id,
        timestamp_ns,
        width,
        height,
        intrinsics,
        rgb_jpeg,
        detections,
        plane,
        leveling,
        n_valid,
        counts,
        classes,
        esdf,
        goals,
        trajectories,
        dropped,
    })
}

// ---------------------------------------------------------------------------------------------------------
// Perception role

/// What a perception process did for one shard.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct PerceptionShardStats {
    /// Frames whose outcome came from a planner.
    pub from_planners: u64,
    /// Frames computed in this process (did not fit the service, or given up after planner deaths).
    pub local: u64,
    /// Frames of this shard handed to the planners during the previous shard (see [`LOOKAHEAD_FRAMES`]);
    /// they are counted in `from_planners` too.
    pub from_lookahead: u64,
}

/// Lookahead frames of the next shard (see [`LOOKAHEAD_FRAMES`]).
#[derive(Debug, Default)]
struct Ahead {
    /// The job spec digest they belong to.
    digest: u64,
    /// Handed to the producer, no outcome yet.
    pending: BTreeSet<u64>,
    /// Outcomes waiting for their shard's run.
    done: BTreeMap<u64, FrameOutcome>,
    /// `frame_end` of the last shard this runner completed for the job. Lookahead is on while the leases
    /// come in frame order (one perception worker per job, as `vega up` runs it) and off once a lease
    /// does not continue the previous one (several perception workers share the job), so no worker
    /// keeps computing frames that another worker's shard computes.
    last_end: Option<u64>,
}

/// The perception side: one producer, kept across shards (planners stay connected between leases).
pub struct PerceptionRunner {
    cfg: ShmConfig,
    producer: Mutex<Option<FrameProducer>>,
    ahead: Mutex<Ahead>,
}

/// The outcome of a source error, exactly as [`run_frame`] makes it.
fn source_reject(id: u64, e: &PerceptionError) -> FrameOutcome {
    FrameOutcome::Rejected(RejectRecord {
        frame_id: id,
        timestamp_ns: id * 100_000_000,
        stage: "source".into(),
        code: "source_error".into(),
        message: format!("frame {id}: {e}"),
    })
}

fn to_shm(frame: Frame, context: &Arc<[u8]>, context_digest: u64) -> ShmFrame {
    let k = frame.intrinsics;
    ShmFrame {
        id: frame.id,
        timestamp_ns: frame.timestamp_ns,
        width: frame.width,
        height: frame.height,
        intrinsics: [k.fx, k.fy, k.cx, k.cy],
        points: frame.points,
        mask: Some(frame.mask),
        rgb: frame.rgb,
        rgb_encoding: RgbEncoding::Raw,
        detections: frame.detections.into_iter().map(|d| (d.label, d.bbox)).collect(),
        context: context.clone(),
        context_digest,
    }
}

/// The planner's view of a frame (borrowed from shared memory, or from an `ShmFrame` run locally).
fn input_of<'a>(
    id: u64,
    timestamp_ns: u64,
    size: (u32, u32),
    intrinsics: [f64; 4],
    point_map: vega_geometry::PointMap<'a>,
    rgb: RgbInput<'a>,
    detections: Vec<(String, [f32; 4])>,
) -> FrameInput<'a> {
    FrameInput { id, timestamp_ns, width: size.0, height: size.1, intrinsics, point_map, rgb, detections }
}

impl PerceptionRunner {
    /// A runner for the instance `cfg` names; the producer is created with the first frame (sized for at
    /// least that frame).
    pub fn new(cfg: ShmConfig) -> Self {
        Self { cfg: ShmConfig { handle_signals: false, ..cfg }, producer: Mutex::new(None), ahead: Mutex::new(Ahead::default()) }
    }

    /// The producer's counters so far (None before the first frame).
    pub fn producer_stats(&self) -> Option<ProducerStats> {
        self.lock().as_ref().map(|p| p.stats().clone())
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Option<FrameProducer>> {
        self.producer.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Creates the producer now (so planners can connect before the first lease).
    pub fn start(&self) -> Result<(), WorkerError> {
        let mut guard = self.lock();
        if guard.is_none() {
            *guard = Some(create_producer(&self.cfg)?);
        }
        Ok(())
    }

    /// Tells the planners there is nothing more (they reconnect to whichever perception process serves
    /// the instance next) and waits up to `timeout` for them to leave.
    pub fn finish(&self, timeout: Duration) -> Result<(), WorkerError> {
        if let Some(p) = self.lock().as_mut() {
            p.abandon();
            p.finish(timeout).map_err(shm_err)?;
        }
        Ok(())
    }

    /// Computes one shard with the planners and writes it atomically into `out_dir`, byte-identical to
    /// [`crate::pipeline::run_shard`]. `cancel` abandons the shard's frames (planners' late acks are ignored).
    pub fn run_shard(
        &self,
        spec: &JobSpec,
        shard: &ShardPlan,
        out_dir: &Path,
        progress: &(dyn Fn(ShardProgress) + Sync),
        cancel: &AtomicBool,
        clock: &StageClock,
    ) -> Result<(ShardOutput, PerceptionShardStats), WorkerError> {
        let params = KernelParams::from_spec(spec)?;
        let source = open_source(spec)?;
        std::fs::create_dir_all(out_dir).map_err(|e| WorkerError::Io(format!("{}: {e}", out_dir.display())))?;
        let (context, digest) = spec_context(spec);
        let mut writer = ShardWriter::create(out_dir, shard_meta(spec, source.as_ref(), shard))?;
        let mut guard = self.lock();
        let mut ahead = self.ahead.lock().unwrap_or_else(|p| p.into_inner());
        let mut local_ctx: Option<FrameContext> = None;
        let mut stats = PerceptionShardStats::default();
        let mut ready: BTreeMap<u64, FrameOutcome> = BTreeMap::new();
        let range = shard.frame_start..shard.frame_end;
        // The previous run's lookahead: keep what belongs to this shard; anything else in the producer
        // (another shard's or job's frames) is dropped before this shard's frames go in.
        if ahead.digest != digest || ahead.pending.iter().any(|id| !range.contains(id)) {
            if !ahead.pending.is_empty()
                && let Some(p) = guard.as_mut()
            {
                p.abandon();
            }
            ahead.pending.clear();
        }
        if ahead.digest != digest {
            ahead.done.clear();
            ahead.last_end = None;
        }
        ahead.digest = digest;
        for (id, outcome) in std::mem::take(&mut ahead.done) {
            if range.contains(&id) {
                ready.insert(id, outcome);
                stats.from_planners += 1;
                stats.from_lookahead += 1;
            }
        }
        stats.from_lookahead += ahead.pending.len() as u64;
        // Frames the reader skips: outcomes already here, or in the planners' hands.
        let skip: BTreeSet<u64> = ready.keys().chain(ahead.pending.iter()).copied().collect();
        let in_order = ahead.last_end.is_none_or(|e| e == shard.frame_start);
        let look_end = if in_order {
            shard.frame_end.saturating_add(LOOKAHEAD_FRAMES.min(u64::from(spec.frames_per_shard.max(1)))).min(spec.frame_end)
        } else {
            shard.frame_end
        };
        let mut next_write = shard.frame_start;
        let mut rejects_by_reason = BTreeMap::new();
        let (mut done, mut rejects) = (0u64, 0u64);
        let mut failed_seen = guard.as_ref().map_or(0, |p| p.stats().failed.len());
        let source = source.as_ref();
        let reader_cancel = AtomicBool::new(false);
        let reader_cancel = &reader_cancel;
        let result = std::thread::scope(|s| -> Result<(), WorkerError> {
            let (tx, rx) = mpsc::sync_channel::<(u64, Result<Frame, PerceptionError>)>(READ_AHEAD);
            let skip = &skip;
            s.spawn(move || {
                for id in (shard.frame_start..look_end).filter(|id| !skip.contains(id)) {
                    if cancel.load(Ordering::Relaxed) || reader_cancel.load(Ordering::Relaxed) {
                        break;
                    }
                    let t = Instant::now();
                    let f = source.frame(id);
                    clock.source_us.fetch_add(t.elapsed().as_micros() as u64, Ordering::Relaxed);
                    if tx.send((id, f)).is_err() {
                        break;
                    }
                }
            });
            let stop_reader = || reader_cancel.store(true, Ordering::Relaxed);
            let mut reader_open = true;
            let mut last_progress = Instant::now();
            let mut noticed = false;
            let mut sleep = Duration::from_micros(20);
            loop {
                if cancel.load(Ordering::Relaxed) {
                    stop_reader();
                    if let Some(p) = guard.as_mut() {
                        p.abandon();
                    }
                    ahead.pending.clear();
                    return Err(WorkerError::Cancelled);
                }
                let mut progressed = false;
                let complete = next_write >= shard.frame_end;
                // Feed: keep at most READ_AHEAD frames queued in the producer (all that is left once the
                // shard is complete: only lookahead frames remain then, and the lease should not wait).
                while reader_open && (complete || guard.as_ref().is_none_or(|p| p.queued() < READ_AHEAD)) {
                    let (id, frame) = match rx.try_recv() {
                        Ok(x) => x,
                        Err(TryRecvError::Empty) => break,
                        Err(TryRecvError::Disconnected) => {
                            reader_open = false;
                            break;
                        }
                    };
                    progressed = true;
                    let lookahead = id >= shard.frame_end;
                    let frame = match frame {
                        Ok(f) => f,
                        Err(e) if lookahead => {
                            ahead.done.insert(id, source_reject(id, &e));
                            continue;
                        }
                        Err(e) => {
                            ready.insert(id, source_reject(id, &e));
                            continue;
                        }
                    };
                    // A lookahead frame goes to the planners or nowhere (its own shard's run computes it).
                    if lookahead && frame.try_point_map().is_err() {
                        continue;
                    }
                    let local_ctx = &mut local_ctx;
                    let mut run_local = |input: &FrameInput<'_>| {
                        let ctx = local_ctx.get_or_insert_with(|| FrameContext::new(&params));
                        process_frame(input, spec, &params, ctx, clock)
                    };
                    if frame.try_point_map().is_err() {
                        ready.insert(id, run_local(&FrameInput::from_frame(&frame)));
                        stats.local += 1;
                        continue;
                    }
                    let sf = to_shm(frame, &context, digest);
                    let need = sf.parts().validate().map(|l| l.total_len);
                    if guard.is_none()
                        && let Ok(_) = need
                    {
                        let mut cfg = self.cfg.clone();
                        cfg.max_width = cfg.max_width.max(sf.width);
                        cfg.max_height = cfg.max_height.max(sf.height);
                        cfg.max_rgb_bytes = cfg.max_rgb_bytes.max(sf.rgb.len());
                        *guard = Some(create_producer(&cfg)?);
                        failed_seen = 0;
                    }
                    let fits = match (&need, guard.as_ref()) {
                        (Ok(n), Some(p)) => *n <= p.config().max_payload_bytes(),
                        _ => false,
                    };
                    if fits && let Some(p) = guard.as_mut() {
                        p.enqueue(sf).map_err(shm_err)?;
                        if lookahead {
                            ahead.pending.insert(id);
                        }
                    } else if lookahead {
                        continue;
                    } else {
                        let pm = vega_geometry::PointMap::new(sf.width as usize, sf.height as usize, &sf.points, sf.mask.as_deref())
                            .map_err(|e| WorkerError::Source(format!("frame {id}: {e}")))?;
                        let input = input_of(
                            id,
                            sf.timestamp_ns,
                            (sf.width, sf.height),
                            sf.intrinsics,
                            pm,
                            RgbInput::Raw(&sf.rgb),
                            sf.detections.clone(),
                        );
                        ready.insert(id, run_local(&input));
                        stats.local += 1;
                    }
                }
                // Pump the service and collect results.
                if let Some(p) = guard.as_mut() {
                    progressed |= p.poll().map_err(shm_err)?;
                    while let Some(r) = p.take_result() {
                        progressed = true;
                        let was_ahead = r.context_digest == digest && ahead.pending.remove(&r.frame_id);
                        if was_ahead && r.frame_id >= shard.frame_end {
                            let outcome = decode_outcome(&r.bytes)?;
                            if outcome.frame_id() == r.frame_id {
                                ahead.done.insert(r.frame_id, outcome);
                            }
                            continue;
                        }
                        let ours = r.context_digest == digest && (next_write..shard.frame_end).contains(&r.frame_id);
                        if ours && !ready.contains_key(&r.frame_id) {
                            let outcome = decode_outcome(&r.bytes)?;
                            if outcome.frame_id() != r.frame_id {
                                return Err(WorkerError::Io(format!(
                                    "planner result for frame {} holds frame {}",
                                    r.frame_id,
                                    outcome.frame_id()
                                )));
                            }
                            ready.insert(r.frame_id, outcome);
                            stats.from_planners += 1;
                        }
                    }
                    // Frames given up after `max_attempts` planner deaths: compute them here.
                    let failed: Vec<u64> = p.stats().failed[failed_seen.min(p.stats().failed.len())..].to_vec();
                    failed_seen += failed.len();
                    for id in failed {
                        // a lookahead frame given up: its own shard's run computes it
                        ahead.pending.remove(&id);
                        if (next_write..shard.frame_end).contains(&id) && !ready.contains_key(&id) {
                            let ctx = local_ctx.get_or_insert_with(|| FrameContext::new(&params));
                            ready.insert(id, run_frame(source, id, spec, &params, ctx, clock));
                            stats.local += 1;
                            progressed = true;
                        }
                    }
                }
                // Write what is next in frame order.
                let t = Instant::now();
                while let Some(outcome) = ready.remove(&next_write) {
                    match outcome {
                        FrameOutcome::Accepted(record) => writer.write_frame(&record)?,
                        FrameOutcome::Rejected(record) => {
                            *rejects_by_reason.entry(record.code.clone()).or_insert(0) += 1;
                            rejects += 1;
                            writer.write_reject(&record)?;
                        }
                    }
                    next_write += 1;
                    done += 1;
                    progress(ShardProgress { frames_done: done, rejects, frames_total: shard.n_frames() });
                }
                clock.write_us.fetch_add(t.elapsed().as_micros() as u64, Ordering::Relaxed);
                // Done when every frame is written and the lookahead frames are handed over.
                if next_write >= shard.frame_end && !reader_open {
                    ahead.last_end = Some(shard.frame_end);
                    return Ok(());
                }
                if progressed {
                    last_progress = Instant::now();
                    sleep = Duration::from_micros(20);
                    continue;
                }
                if !noticed && last_progress.elapsed() >= STALL_NOTICE {
                    noticed = true;
                    let planners = guard.as_ref().map_or(0, |p| p.planners());
                    eprintln!(
                        "vega perception {}: shard {} waits for planners ({planners} connected)",
                        self.cfg.instance, shard.index
                    );
                }
                match guard.as_ref() {
                    Some(p) => p.wait(sleep).map_err(shm_err)?,
                    None => std::thread::sleep(sleep),
                }
                sleep = (sleep * 2).min(Duration::from_millis(1));
            }
        });
        drop(guard);
        result?;
        let t = Instant::now();
        let info: ShardInfo = writer.finish()?;
        clock.write_us.fetch_add(t.elapsed().as_micros() as u64, Ordering::Relaxed);
        Ok((ShardOutput::from_info(info, rejects_by_reason), stats))
    }
}

// ---------------------------------------------------------------------------------------------------------
// Planner role

/// Planner settings.
#[derive(Clone, Debug)]
pub struct PlannerConfig {
    /// The instance to serve (its `prefetch` is set from the rayon pool: threads + 1).
    pub shm: ShmConfig,
    /// Exit after this long without a perception process to serve; `None` = never.
    pub exit_when_idle: Option<Duration>,
    /// Test fault injection: sleep this long before acknowledging each frame.
    pub fault_ack_delay: Option<Duration>,
}

impl PlannerConfig {
    pub fn new(shm: ShmConfig) -> Self {
        Self { shm, exit_when_idle: None, fault_ack_delay: None }
    }
}

/// What a planner did.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct PlannerStats {
    /// Frames planned and acknowledged.
    pub frames: u64,
    /// Connections to a perception process (one per producer it served).
    pub connections: u64,
    /// Connections that ended because the producer died or went away without `End`.
    pub producers_lost: u64,
    /// Job specs parsed (one per job seen).
    pub specs_parsed: u64,
}

/// One job as a planner knows it: spec, kernel parameters and per-thread scratch.
struct Job {
    digest: u64,
    spec: JobSpec,
    params: KernelParams,
    contexts: Mutex<Vec<FrameContext>>,
}

fn job_of(view: &vega_shm::FrameView<'_>) -> Result<Job, String> {
    let text = std::str::from_utf8(view.context()).map_err(|e| format!("job spec is not UTF-8: {e}"))?;
    let spec = JobSpec::from_toml_str(text).map_err(|e| format!("job spec: {e}"))?;
    let params = KernelParams::from_spec(&spec).map_err(|e| e.to_string())?;
    Ok(Job { digest: view.context_digest(), spec, params, contexts: Mutex::new(Vec::new()) })
}

/// Plans one frame in place (its point map and RGB are read from shared memory) and encodes the outcome.
fn plan_frame(frame: &ReceivedFrame, job: &Job, out: &mut Vec<u8>) {
    let view = match frame.view() {
        Ok(v) => v,
        Err(e) => return encode_error(&format!("frame {}: {e}", frame.id()), out),
    };
    let rgb = match view.rgb_encoding() {
        RgbEncoding::Raw => RgbInput::Raw(view.rgb()),
        RgbEncoding::Jpeg => RgbInput::Jpeg(view.rgb()),
    };
    let input = input_of(
        view.id(),
        view.timestamp_ns(),
        (view.width(), view.height()),
        view.intrinsics(),
        view.point_map(),
        rgb,
        view.detections_owned(),
    );
    let mut ctx = job.contexts.lock().unwrap_or_else(|p| p.into_inner()).pop().unwrap_or_else(|| FrameContext::new(&job.params));
    let outcome = process_frame(&input, &job.spec, &job.params, &mut ctx, &StageClock::default());
    job.contexts.lock().unwrap_or_else(|p| p.into_inner()).push(ctx);
    encode_outcome(&outcome, out);
}

/// Serves perception processes of `cfg.shm.instance` until a termination signal (or `exit_when_idle`).
/// Frames are planned on the current rayon pool, `threads + 1` outstanding so every core stays busy.
/// A producer that ends or dies is followed by the next one on the same instance.
pub fn run_planner(cfg: &PlannerConfig) -> Result<PlannerStats, WorkerError> {
    let mut shm = cfg.shm.clone();
    shm.prefetch = (rayon::current_num_threads() + 1).min(MAX_PREFETCH);
    let mut stats = PlannerStats::default();
    let mut idle_since = Instant::now();
    let mut job: Option<Arc<Job>> = None;
    loop {
        let consumer = match FrameConsumer::connect(&shm, CONNECT_POLL) {
            Ok(c) => c,
            Err(ShmError::ProducerGone { .. }) => {
                if cfg.exit_when_idle.is_some_and(|d| idle_since.elapsed() >= d) {
                    return Ok(stats);
                }
                continue;
            }
            Err(ShmError::Interrupted) => return Ok(stats),
            Err(e) => return Err(shm_err(e)),
        };
        stats.connections += 1;
        match serve(consumer, cfg, &mut job, &mut stats) {
            Ok(()) => {}
            Err(ShmError::ProducerGone { .. }) => stats.producers_lost += 1,
            Err(ShmError::Interrupted) => return Ok(stats),
            Err(e) => return Err(shm_err(e)),
        }
        idle_since = Instant::now();
    }
}

/// One connection: pull, plan on the pool, ack with results; returns at `End` (Ok) or an error.
fn serve(
    mut consumer: FrameConsumer,
    cfg: &PlannerConfig,
    job: &mut Option<Arc<Job>>,
    stats: &mut PlannerStats,
) -> Result<(), ShmError> {
    let (tx, rx) = mpsc::channel::<(ReceivedFrame, Vec<u8>)>();
    let busy = Arc::new(AtomicU64::new(0));
    let mut buffers: Vec<Vec<u8>> = Vec::new();
    let delay = cfg.fault_ack_delay;
    let ack = |consumer: &mut FrameConsumer, frame: ReceivedFrame, bytes: Vec<u8>, buffers: &mut Vec<Vec<u8>>, stats: &mut PlannerStats| {
        if let Some(d) = delay {
            eprintln!("vega planner: fault injection: holding frame {} for {} ms", frame.id(), d.as_millis());
            std::thread::sleep(d);
        }
        let r = consumer.ack_with(frame, &bytes, ACK_TIMEOUT);
        buffers.push(bytes);
        stats.frames += u64::from(r.is_ok());
        r
    };
    // On any exit, wait for the pool to hand back the frames it holds (unacked: they go to another planner).
    let drain = |rx: &mpsc::Receiver<(ReceivedFrame, Vec<u8>)>, busy: &AtomicU64| {
        while busy.load(Ordering::Acquire) > 0 {
            if rx.recv_timeout(Duration::from_millis(10)).is_ok() {
                busy.fetch_sub(1, Ordering::AcqRel);
            }
        }
    };
    let result = (|| -> Result<(), ShmError> {
        loop {
            let mut progressed = false;
            while let Ok((frame, bytes)) = rx.try_recv() {
                busy.fetch_sub(1, Ordering::AcqRel);
                ack(&mut consumer, frame, bytes, &mut buffers, stats)?;
                progressed = true;
            }
            match consumer.try_next()? {
                Next::Frame(frame) => {
                    progressed = true;
                    let digest = frame.context_digest();
                    if job.as_ref().is_none_or(|j| j.digest != digest) {
                        let parsed = frame.view().map_err(|e| e.to_string()).and_then(|v| job_of(&v));
                        match parsed {
                            Ok(j) => {
                                stats.specs_parsed += 1;
                                *job = Some(Arc::new(j));
                            }
                            Err(e) => {
                                let mut out = buffers.pop().unwrap_or_default();
                                encode_error(&e, &mut out);
                                ack(&mut consumer, frame, out, &mut buffers, stats)?;
                                continue;
                            }
                        }
                    }
                    let Some(j) = job.clone() else { continue };
                    let mut out = buffers.pop().unwrap_or_default();
                    let (tx, busy) = (tx.clone(), busy.clone());
                    busy.fetch_add(1, Ordering::AcqRel);
                    rayon::spawn(move || {
                        plan_frame(&frame, &j, &mut out);
                        if tx.send((frame, out)).is_err() {
                            busy.fetch_sub(1, Ordering::AcqRel);
                        }
                    });
                }
                Next::End => {
                    if busy.load(Ordering::Acquire) == 0 {
                        return Ok(());
                    }
                }
                Next::Empty => {}
            }
            if !progressed {
                if busy.load(Ordering::Acquire) > 0 {
                    if let Ok((frame, bytes)) = rx.recv_timeout(Duration::from_micros(500)) {
                        busy.fetch_sub(1, Ordering::AcqRel);
                        ack(&mut consumer, frame, bytes, &mut buffers, stats)?;
                    }
                    consumer.wait(Duration::ZERO)?;
                } else {
                    consumer.wait(Duration::from_micros(500))?;
                }
            }
        }
    })();
    drain(&rx, &busy);
    match &result {
        Ok(()) | Err(ShmError::Interrupted) => {
            let _ = consumer.close(ACK_TIMEOUT);
        }
        Err(_) => {}
    }
    result
}

// ---------------------------------------------------------------------------------------------------------
// Handoff benchmark: iceoryx2 vs Zenoh on loopback vs an in-process copy, next to a frame's planning time

/// `vega bench handoff`: the shared-memory report plus the same frame over Zenoh and the planning time.
#[derive(Clone, Debug, PartialEq)]
pub struct HandoffComparison {
    pub shm: vega_shm::HandoffReport,
    /// Lock-step Zenoh round trip on loopback TCP (a peer and a client session in this process): encode the
    /// frame, `put` it, the subscriber views it (`FrameView::parse`, copying only if Zenoh fragmented it),
    /// a tiny ack `put` back.
    pub zenoh_roundtrip_mean_us: f64,
    pub zenoh_roundtrip_p50_us: f64,
    /// Geometry + goals + MPPI + JPEG of one synthetic 640×480 frame with the default (paper) spec, median.
    pub planning_ms_per_frame: f64,
    pub frames_planned: usize,
}

impl HandoffComparison {
    /// One JSON object: the shared-memory report's fields, the Zenoh and planning numbers, and the ratios
    /// of each handoff to a frame's planning time.
    pub fn to_json(&self) -> Result<String, WorkerError> {
        let mut v: serde_json::Value =
            serde_json::from_str(&self.shm.to_json()).map_err(|e| WorkerError::Io(format!("handoff report: {e}")))?;
        let plan_us = self.planning_ms_per_frame * 1e3;
        let ratio = |us: f64| if plan_us > 0.0 { us / plan_us } else { f64::NAN };
        let extra = serde_json::json!({
            "bench": "handoff",
            "zenoh_roundtrip_mean_us": self.zenoh_roundtrip_mean_us,
            "zenoh_roundtrip_p50_us": self.zenoh_roundtrip_p50_us,
            "planning_ms_per_frame": self.planning_ms_per_frame,
            "frames_planned": self.frames_planned,
            "shm_roundtrip_over_planning": ratio(self.shm.shm_roundtrip_mean_us),
            "shm_pipelined_over_planning": ratio(self.shm.shm_pipelined_us_per_frame),
            "zenoh_roundtrip_over_planning": ratio(self.zenoh_roundtrip_mean_us),
            "copy_over_planning": ratio(self.shm.copy_mean_us),
            "zenoh_over_shm_roundtrip": self.zenoh_roundtrip_mean_us / self.shm.shm_roundtrip_mean_us.max(1e-9),
        });
        if let (Some(o), Some(e)) = (v.as_object_mut(), extra.as_object()) {
            o.extend(e.clone());
        }
        serde_json::to_string(&v).map_err(|e| WorkerError::Io(e.to_string()))
    }
}

fn zerr(what: &str) -> impl Fn(zenoh::Error) -> WorkerError + '_ {
    move |e| WorkerError::Io(format!("zenoh {what}: {e}"))
}

fn zenoh_roundtrips(p: &vega_shm::HandoffBenchParams) -> Result<Vec<f64>, WorkerError> {
    use zenoh::Wait;
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map_err(|e| WorkerError::Io(format!("loopback port: {e}")))?
        .port();
    let ep = format!("[\"tcp/127.0.0.1:{port}\"]");
    let config = |mode: &str, key: &str| -> Result<zenoh::Config, WorkerError> {
        let mut c = zenoh::Config::default();
        for (k, v) in [("mode", mode), (key, ep.as_str()), ("scouting/multicast/enabled", "false"), ("scouting/gossip/enabled", "false")] {
            c.insert_json5(k, v).map_err(|e| WorkerError::Io(format!("zenoh config {k}: {e}")))?;
        }
        Ok(c)
    };
    let perception = zenoh::open(config("\"peer\"", "listen/endpoints")?).wait().map_err(zerr("open"))?;
    let planner = zenoh::open(config("\"client\"", "connect/endpoints")?).wait().map_err(zerr("open"))?;
    let base = format!("vega/bench/handoff/{}", std::process::id());
    let frames = planner.declare_subscriber(format!("{base}/frame")).wait().map_err(zerr("subscriber"))?;
    let acks = perception.declare_subscriber(format!("{base}/ack")).wait().map_err(zerr("subscriber"))?;
    let publisher = perception
        .declare_publisher(format!("{base}/frame"))
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .wait()
        .map_err(zerr("publisher"))?;
    let ack_key = format!("{base}/ack");
    let stop = AtomicBool::new(false);
    let template = vega_shm::fake::fake_frame(0, p.width, p.height, p.jpeg_bytes);
    std::thread::scope(|s| -> Result<Vec<f64>, WorkerError> {
        let (planner, stop) = (&planner, &stop);
        s.spawn(move || {
            let mut aligned: Vec<u8> = Vec::new();
            while !stop.load(Ordering::Relaxed) {
                let Ok(Some(sample)) = frames.recv_timeout(Duration::from_millis(50)) else { continue };
                let bytes = sample.payload().to_bytes();
                let seen = |v: vega_shm::FrameView<'_>| v.point_map().len() as u64 ^ v.id();
                // Zenoh's buffer need not be aligned for an in-place view: then the planner must copy.
                let id = match vega_shm::FrameView::parse(&bytes) {
                    Ok(v) => seen(v),
                    Err(_) => {
                        aligned.clear();
                        aligned.resize(bytes.len() + 64, 0u8);
                        let off = aligned.as_ptr().align_offset(64);
                        let dst = &mut aligned[off..off + bytes.len()];
                        dst.copy_from_slice(&bytes);
                        vega_shm::FrameView::parse(dst).map(seen).unwrap_or(u64::MAX)
                    }
                };
                let _ = planner.put(&ack_key, id.to_le_bytes().to_vec()).wait();
            }
        });
        let result = (|| {
            let mut buf = Vec::new();
            let mut f = template.clone();
            // Until the subscription has propagated, a put may go nowhere: retry the first frame.
            let t0 = Instant::now();
            loop {
                f.parts().encode_to_vec(&mut buf).map_err(shm_err)?;
                publisher.put(buf.clone()).wait().map_err(zerr("put"))?;
                if acks.recv_timeout(Duration::from_millis(200)).map_err(zerr("recv"))?.is_some() {
                    break;
                }
                if t0.elapsed() > p.timeout {
                    return Err(WorkerError::Io("zenoh: no subscriber on loopback".into()));
                }
            }
            let mut us = Vec::with_capacity(p.frames);
            for i in 0..(p.warmup + p.frames.max(1)) {
                f.id = i as u64 + 1;
                let t = Instant::now();
                f.parts().encode_to_vec(&mut buf).map_err(shm_err)?;
                publisher.put(buf.clone()).wait().map_err(zerr("put"))?;
                acks.recv_timeout(p.timeout).map_err(zerr("recv"))?.ok_or_else(|| WorkerError::Io("zenoh: ack timed out".into()))?;
                if i >= p.warmup {
                    us.push(t.elapsed().as_secs_f64() * 1e6);
                }
            }
            Ok(us)
        })();
        stop.store(true, Ordering::Relaxed);
        result
    })
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

/// Runs `vega_shm::bench_handoff`, the Zenoh round trip of the same frame, and `plan_frames` synthetic
/// frames through the pipeline (default spec) to compare handoff cost with planning time.
pub fn bench_handoff_comparison(p: &vega_shm::HandoffBenchParams, plan_frames: usize) -> Result<HandoffComparison, WorkerError> {
    let shm = vega_shm::bench_handoff(p).map_err(shm_err)?;
    let mut zenoh = zenoh_roundtrips(p)?;
    let zenoh_roundtrip_mean_us = zenoh.iter().sum::<f64>() / zenoh.len().max(1) as f64;
    zenoh.sort_by(f64::total_cmp);
    let zenoh_roundtrip_p50_us = median(zenoh);
    let spec = JobSpec::default();
    let params = KernelParams::from_spec(&spec)?;
    let source = open_source(&spec)?;
    let mut ctx = FrameContext::new(&params);
    let clock = StageClock::default();
    let mut ms = Vec::new();
    for id in 0..plan_frames.max(1) as u64 {
        let frame = source.frame(id).map_err(|e| WorkerError::Source(e.to_string()))?;
        let t = Instant::now();
        std::hint::black_box(process_frame(&FrameInput::from_frame(&frame), &spec, &params, &mut ctx, &clock));
        ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    Ok(HandoffComparison {
        shm,
        zenoh_roundtrip_mean_us,
        zenoh_roundtrip_p50_us,
        planning_ms_per_frame: median(ms),
        frames_planned: plan_frames.max(1),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record() -> FrameRecord {
        let spec = GridSpec { nx: 3, ny: 2, resolution: 0.05, origin_x: 0.0, origin_y: -0.05 };
        FrameRecord {
            frame_id: 7,
            timestamp_ns: 700,
            width: 4,
            height: 2,
            intrinsics: [1.0, 2.0, 3.0, 4.0],
            rgb_jpeg: vec![0xFF, 0xD8, 1, 2, 3],
            detections: vec![("chair — ä".into(), [1.0, 2.0, 3.0, 4.5])],
            plane: GroundPlane { normal: [0.0, -1.0, 0.0], offset: 1.2, n_inliers: 5, inlier_ratio: 0.5, rms_residual: 0.01 },
            leveling: Leveling {
                rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                translation: [0.0, 0.0, 1.2],
                camera_height: 1.2,
                pitch: 0.1,
                roll: -0.0,
            },
            n_valid: 8,
            counts: CellCounts { free: 3, occupied: 2, unknown: 1 },
            classes: Grid { spec, data: vec![0, 1, 2, 0, 1, 2] },
            esdf: Grid { spec, data: vec![f32::NAN, -0.5, f32::INFINITY, 0.25, 1.0, -0.0] },
            goals: vec![
                GoalRecord { index: 0, kind: GoalKindRecord::Object, label: Some("chair".into()), bbox: Some([1.0; 4]), waypoint: [1.0, 0.5] },
                GoalRecord { index: 1, kind: GoalKindRecord::FreeSpace, label: None, bbox: None, waypoint: [2.0, -0.5] },
            ],
            trajectories: (0..2)
                .map(|i| TrajectoryRecord {
                    goal_index: i,
                    dt: 0.05,
                    path_dt: 0.01,
                    controls: vec![[0.5, 0.1]; 3],
                    poses: vec![[0.0, 0.0, 0.0]; 4],
                    path_100hz: vec![[0.1, 0.2]; 16],
                    cost: 1.5,
                    reached: i == 0,
                    collision_free: true,
                    min_clearance: 0.3,
                    final_dist: 0.1,
                    closest_dist: 0.05,
                })
                .collect(),
            dropped: vec![DroppedGoalRecord { label: "door".into(), bbox: [0.0; 4], code: "too_far".into(), message: "far".into() }],
        }
    }

    #[test]
    fn outcomes_round_trip_bit_exact() {
        let mut a = Vec::new();
        let mut b = Vec::new();
        let accepted = FrameOutcome::Accepted(Box::new(record()));
        encode_outcome(&accepted, &mut a);
        let back = decode_outcome(&a).unwrap();
        encode_outcome(&back, &mut b);
        assert_eq!(a, b, "re-encoding the decoded outcome gives the same bytes (NaN bits included)");
        let FrameOutcome::Accepted(r) = back else { panic!("accepted") };
        assert_eq!(r.esdf.data[0].to_bits(), f32::NAN.to_bits());
        assert_eq!(r.trajectories, record().trajectories);
        assert_eq!(r.goals, record().goals);
        let reject = FrameOutcome::Rejected(RejectRecord {
            frame_id: 3,
            timestamp_ns: 1,
            stage: "geometry".into(),
            code: "no_plane".into(),
            message: "frame 3: no plane".into(),
        });
        encode_outcome(&reject, &mut a);
        match decode_outcome(&a).unwrap() {
            FrameOutcome::Rejected(r) => assert_eq!(r.code, "no_plane"),
            FrameOutcome::Accepted(_) => panic!("rejected"),
        }
    }

    #[test]
    fn corrupt_outcomes_are_errors_not_panics() {
        let mut a = Vec::new();
        encode_outcome(&FrameOutcome::Accepted(Box::new(record())), &mut a);
        for cut in [0, 7, 8, 9, 40, a.len() / 2, a.len() - 1] {
            assert!(decode_outcome(&a[..cut]).is_err(), "cut at {cut}");
        }
        let mut long = a.clone();
        long.push(0);
        assert!(decode_outcome(&long).is_err(), "trailing bytes");
        // A huge length field must not allocate or panic.
        let mut huge = a.clone();
        let jpeg_len_at = 8 + 1 + 8 + 8 + 4 + 4 + 32;
        huge[jpeg_len_at..jpeg_len_at + 8].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(decode_outcome(&huge).is_err());
        let mut e = Vec::new();
        encode_error("job spec: bad", &mut e);
        assert!(matches!(decode_outcome(&e), Err(WorkerError::Spec(m)) if m.contains("bad")));
    }

    #[test]
    fn handoff_comparison_runs_over_both_transports() {
        let p = vega_shm::HandoffBenchParams {
            width: 64,
            height: 48,
            jpeg_bytes: 2000,
            frames: 5,
            warmup: 1,
            instance: format!("split-bench-{}", std::process::id()),
            ..Default::default()
        };
        let r = bench_handoff_comparison(&p, 1).unwrap();
        assert!(r.shm.planner_zero_copy);
        assert!(r.zenoh_roundtrip_mean_us > 0.0 && r.planning_ms_per_frame > 0.0);
        let v: serde_json::Value = serde_json::from_str(&r.to_json().unwrap()).unwrap();
        assert!(v["zenoh_over_shm_roundtrip"].as_f64().is_some() && v["shm_roundtrip_mean_us"].as_f64().is_some());
    }

    #[test]
    fn spec_context_digest_follows_the_spec() {
        let a = JobSpec::default();
        let mut b = JobSpec::default();
        b.seed = 1;
        let (ca, da) = spec_context(&a);
        assert_eq!(JobSpec::from_toml_str(std::str::from_utf8(&ca).unwrap()).unwrap(), a);
        assert_eq!(spec_context(&a).1, da);
        assert_ne!(spec_context(&b).1, da);
    }
}
