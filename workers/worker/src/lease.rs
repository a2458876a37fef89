//! The worker's lease loop: ask the coordinator for a shard, run it, renew the lease with progress while it
//! runs, upload the finished shard in BLAKE3-checked 1 MiB chunks (or hand over its path on the job's
//! shared `output` filesystem), report completion; repeat until stopped.
//!
//! Key design decisions:
//! - The blocking pipeline runs on its own thread ([`ShardRunner::run`], via `spawn_blocking`); the async
//!   side renews every third of the lease and cancels the run (through its `AtomicBool`) when the
//!   coordinator says the lease is gone, or when no renewal got through before the lease's deadline (the
//!   coordinator is unreachable: abandon the shard, it will be given to someone else).
//! - A finished shard is handed over (upload, completion) in the background while the next shard is
//!   leased and computed, so the cores never wait on the network or the disk; at most one delivery is in
//!   flight. Progress is published every [`PROGRESS_INTERVAL`] (informational), renewals go every third
//!   of the lease.
//! - A finished shard is always offered, even after its lease was lost: the coordinator takes the first
//!   completion of a shard and ignores later ones (same bytes by determinism, digests compared).
//! - The worker's presence is a Zenoh liveliness token `vega/<cluster>/worker/<id>`: when the process dies
//!   its token vanishes and the coordinator requeues its shards at once.
//! - The wire types and keys are `vega_proto::wire`'s, the same definitions the coordinator uses, so
//!   `vega-worker` does not depend on `vega-coordinator`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use vega_proto::spec::{JobSpec, ShardPlan};
use zenoh::qos::CongestionControl;

use vega_proto::wire::{self, *};

/// Progress of the shard being computed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RunProgress {
    pub frames_done: u64,
    pub rejects: u64,
    pub frames_total: u64,
}

/// A finished shard file.
#[derive(Clone, Debug, PartialEq)]
pub struct RunOutput {
    pub path: PathBuf,
    pub digest_hex: String,
    pub bytes: u64,
    pub n_frames: u64,
    pub n_rejects: u64,
    pub rejects_by_reason: BTreeMap<String, u64>,
}

/// Why a run stopped without a shard.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum RunError {
    /// The cancel flag was raised.
    Cancelled,
    /// Anything else; the message goes to the coordinator as the shard's last error.
    Failed(String),
}

/// What computes a shard (the real pipeline in the CLI, a fake in tests). Blocking; may use all cores.
pub trait ShardRunner: Send + Sync + 'static {
    /// Checks that this worker can run the job at all (opens the source). Called once per job.
    fn check(&self, spec: &JobSpec) -> Result<(), String>;
    /// Writes `out_dir/shard-NNNNN.mcap` atomically, calling `progress` as frames finish, stopping with
    /// [`RunError::Cancelled`] soon after `cancel` is raised.
    fn run(
        &self,
        spec: &JobSpec,
        shard: &ShardPlan,
        out_dir: &Path,
        progress: &(dyn Fn(RunProgress) + Sync),
        cancel: &AtomicBool,
    ) -> Result<RunOutput, RunError>;
}

/// Errors of the lease loop itself (shard errors go to the coordinator instead).
#[derive(Debug, thiserror::Error)]
pub enum LeaseError {
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error("config: {0}")]
    Config(String),
    #[error("io: {0}")]
    Io(String),
}

/// Lease-loop settings.
#[derive(Clone, Debug)]
pub struct LeaseConfig {
    /// Router endpoints to connect to (client mode), e.g. `tcp/10.0.0.1:7447`.
    pub connect: Vec<String>,
    pub cluster: String,
    /// Unique id, one key segment (see [`default_worker_id`]).
    pub worker_id: String,
    /// Where shards are written before upload.
    pub work_dir: PathBuf,
    /// Zenoh transport lease in ms (how fast the router notices this worker is gone); `None` = Zenoh's.
    pub transport_lease_ms: Option<u64>,
    /// A Zenoh JSON5 config file to start from (TLS...).
    pub zenoh_config: Option<PathBuf>,
    /// Stop after this many shards were processed (for tests and benchmarks); `None` = never.
    pub max_shards: Option<u64>,
    /// Stop when no work was available for this long; `None` = never.
    pub exit_when_idle: Option<Duration>,
}

/// What the loop did.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct LeaseStats {
    pub leases: u64,
    pub accepted: u64,
    pub duplicates: u64,
    pub ignored: u64,
    pub failed: u64,
    pub abandoned: u64,
}

/// `<host>-<pid>-<hex nanos>`, restricted to key-segment-safe characters.
pub fn default_worker_id() -> String {
    let host = std::fs::read_to_string("/etc/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_else(|| "host".into());
    let host: String =
        host.trim().chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.' { c } else { '_' }).collect();
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.subsec_nanos()).unwrap_or(0);
    format!("{}-{}-{:x}", if host.is_empty() { "host" } else { &host }, std::process::id(), nanos)
}

fn zenoh_config(cfg: &LeaseConfig) -> Result<zenoh::Config, LeaseError> {
    let mut c = match &cfg.zenoh_config {
        Some(p) => zenoh::Config::from_file(p).map_err(|e| LeaseError::Config(format!("{}: {e}", p.display())))?,
        None => zenoh::Config::default(),
    };
    if cfg.connect.is_empty() {
        return Err(LeaseError::Config("no endpoint to connect to".into()));
    }
    let eps = serde_json::to_string(&cfg.connect).unwrap_or_default();
    let mut set = |k: &str, v: &str| c.insert_json5(k, v).map_err(|e| LeaseError::Config(format!("zenoh `{k}`: {e}")));
    set("mode", "\"client\"")?;
    set("connect/endpoints", &eps)?;
    set("connect/retry", "{ period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2 }")?;
    set("scouting/multicast/enabled", "false")?;
    set("scouting/gossip/enabled", "false")?;
    if let Some(ms) = cfg.transport_lease_ms {
        set("transport/link/tx/lease", &ms.max(100).to_string())?;
    }
    Ok(c)
}

#[derive(Clone)]
struct Rpc {
    session: zenoh::Session,
    cluster: String,
}

impl Rpc {
    async fn call<Q: serde::Serialize, R: for<'de> serde::Deserialize<'de>>(
        &self,
        method: &str,
        req: &Q,
        timeout: Duration,
    ) -> Result<R, String> {
        self.raw(wire::keys::rpc(&self.cluster, method), serde_json::to_vec(req).map_err(|e| e.to_string())?, timeout).await
    }

    async fn raw<R: for<'de> serde::Deserialize<'de>>(&self, key: String, payload: Vec<u8>, timeout: Duration) -> Result<R, String> {
        let replies =
            self.session.get(&key).payload(payload).timeout(timeout).await.map_err(|e| format!("get {key}: {e}"))?;
        let reply = replies.recv_async().await.map_err(|_| format!("no reply on {key}"))?;
        let bytes = match reply.result() {
            Ok(s) => s.payload().to_bytes().into_owned(),
            Err(e) => return Err(format!("{key}: {}", String::from_utf8_lossy(&e.payload().to_bytes()))),
        };
        match serde_json::from_slice::<RpcReply<R>>(&bytes) {
            Ok(RpcReply::Ok(r)) => Ok(r),
            Ok(RpcReply::Err(e)) => Err(format!("{}: {}", e.code, e.message)),
            Err(e) => Err(format!("reply on {key}: {e}")),
        }
    }
}

fn rpc_timeout(lease_ms: u64) -> Duration {
    Duration::from_millis((lease_ms / 3).clamp(500, 10_000))
}

/// Runs the lease loop until `stop` turns true (SIGTERM/SIGINT in the CLI), `max_shards` is reached or the
/// worker was idle for `exit_when_idle`.
pub async fn run_lease_loop(
    cfg: LeaseConfig,
    runner: Arc<dyn ShardRunner>,
    mut stop: tokio::sync::watch::Receiver<bool>,
) -> Result<LeaseStats, LeaseError> {
    vega_proto::keys::check_segment(&cfg.worker_id).map_err(|e| LeaseError::Config(format!("worker id: {e}")))?;
    vega_proto::keys::check_segment(&cfg.cluster).map_err(|e| LeaseError::Config(format!("cluster: {e}")))?;
    std::fs::create_dir_all(&cfg.work_dir).map_err(|e| LeaseError::Io(format!("create {}: {e}", cfg.work_dir.display())))?;
    let zcfg = zenoh_config(&cfg)?;
    // The router may not be up yet: keep trying.
    let session = loop {
        match zenoh::open(zcfg.clone()).await {
            Ok(s) => break s,
            Err(e) => {
                eprintln!("vega-worker {}: cannot reach {:?} yet ({e}); retrying", cfg.worker_id, cfg.connect);
                tokio::select! {
                    _ = tokio::time::sleep(Duration::from_millis(500)) => {}
                    _ = stop.wait_for(|s| *s) => return Ok(LeaseStats::default()),
                }
            }
        }
    };
    let token_key = wire::keys::worker_token(&cfg.cluster, &cfg.worker_id);
    let token = session.liveliness().declare_token(&token_key).await.map_err(|e| LeaseError::Zenoh(format!("{token_key}: {e}")))?;
    let rpc = Rpc { session: session.clone(), cluster: cfg.cluster.clone() };
    let mut stats = LeaseStats::default();
    let mut checked: BTreeMap<u64, Result<(), String>> = BTreeMap::new();
    let mut idle_since = Instant::now();
    let mut backoff = Duration::from_millis(100);
    let mut delivering: Option<tokio::task::JoinHandle<Outcome>> = None;
    while !*stop.borrow() {
        if cfg.max_shards.is_some_and(|m| stats.leases >= m) {
            break;
        }
        let req = LeaseRequest { worker: cfg.worker_id.clone(), protocol: PROTOCOL_VERSION };
        let reply: LeaseReply = match rpc.call(method::LEASE, &req, Duration::from_secs(3)).await {
            Ok(r) => {
                backoff = Duration::from_millis(100);
                r
            }
            Err(e) => {
                if backoff >= Duration::from_secs(2) {
                    eprintln!("vega-worker {}: lease request failed ({e}); retrying", cfg.worker_id);
                }
                tokio::select! {
                    _ = tokio::time::sleep(backoff) => {}
                    _ = stop.wait_for(|s| *s) => break,
                }
                backoff = (backoff * 2).min(Duration::from_secs(2));
                continue;
            }
        };
        let Some(grant) = reply.grant else {
            if cfg.exit_when_idle.is_some_and(|d| idle_since.elapsed() >= d) {
                break;
            }
            tokio::select! {
                _ = tokio::time::sleep(Duration::from_millis(reply.retry_after_ms.max(20))) => {}
                _ = stop.wait_for(|s| *s) => break,
            }
            continue;
        };
        stats.leases += 1;
        match run_one(&cfg, &rpc, &session, runner.clone(), &grant, &mut checked, &mut stop).await {
            Step::Done(o) => stats.count(o),
            // The next shard is computed while this one is handed over; at most one delivery is in
            // flight (so at most two finished shards wait on disk).
            Step::Delivering(h) => {
                if let Some(prev) = delivering.replace(h) {
                    stats.count(joined_delivery(prev).await);
                }
            }
        }
        idle_since = Instant::now();
    }
    if let Some(prev) = delivering.take() {
        stats.count(joined_delivery(prev).await);
    }
    drop(token);
    let _ = session.close().await;
    Ok(stats)
}

enum Outcome {
    Completed(CompleteOutcome),
    Failed,
    Abandoned,
}

/// What [`run_one`] left: a settled shard, or a finished one being handed over in the background.
enum Step {
    Done(Outcome),
    Delivering(tokio::task::JoinHandle<Outcome>),
}

async fn joined_delivery(h: tokio::task::JoinHandle<Outcome>) -> Outcome {
    // A delivery task that panicked delivered nothing: the lease expires and the shard is retried.
    h.await.unwrap_or(Outcome::Abandoned)
}

impl LeaseStats {
    fn count(&mut self, o: Outcome) {
        match o {
            Outcome::Completed(CompleteOutcome::Accepted) => self.accepted += 1,
            Outcome::Completed(CompleteOutcome::Duplicate { .. }) => self.duplicates += 1,
            Outcome::Completed(CompleteOutcome::Ignored) => self.ignored += 1,
            Outcome::Failed => self.failed += 1,
            Outcome::Abandoned => self.abandoned += 1,
        }
    }
}

/// Shared between the runner thread, the renew task and the main flow.
struct Shared {
    cancel: AtomicBool,
    /// Set when the coordinator said the lease is gone or could not be reached before the deadline.
    lost: AtomicBool,
    frames_done: AtomicU64,
    rejects: AtomicU64,
    frames_total: AtomicU64,
}

async fn run_one(
    cfg: &LeaseConfig,
    rpc: &Rpc,
    session: &zenoh::Session,
    runner: Arc<dyn ShardRunner>,
    g: &LeaseGrant,
    checked: &mut BTreeMap<u64, Result<(), String>>,
    stop: &mut tokio::sync::watch::Receiver<bool>,
) -> Step {
    let timeout = rpc_timeout(g.lease_ms);
    let spec = match JobSpec::from_toml_str(&g.spec_toml) {
        Ok(s) => s,
        Err(e) => return Step::Done(fail(cfg, rpc, g, format!("job spec: {e}"), timeout).await),
    };
    let check = match checked.get(&g.job_id) {
        Some(c) => c.clone(),
        None => {
            let r2 = runner.clone();
            let s2 = spec.clone();
            let c = tokio::task::spawn_blocking(move || r2.check(&s2)).await.unwrap_or_else(|e| Err(format!("check panicked: {e}")));
            checked.insert(g.job_id, c.clone());
            c
        }
    };
    if let Err(e) = check {
        return Step::Done(fail(cfg, rpc, g, e, timeout).await);
    }
    // On a shared `output`, each worker writes in its own hidden folder there and renames the finished
    // file into place: two workers on the same shard (a lease that expired) never share a temporary file.
    let out_dir = match &g.output {
        Some(o) => PathBuf::from(o).join(format!(".vega-tmp-{}", cfg.worker_id)),
        None => cfg.work_dir.join(format!("job-{}", g.job_id)),
    };
    let shared = Arc::new(Shared {
        cancel: AtomicBool::new(false),
        lost: AtomicBool::new(false),
        frames_done: AtomicU64::new(0),
        rejects: AtomicU64::new(0),
        frames_total: AtomicU64::new(g.shard.frame_end - g.shard.frame_start),
    });
    // Renewals run from now until the completion is acknowledged.
    let (renew_stop_tx, renew_stop_rx) = tokio::sync::watch::channel(false);
    let renew = tokio::spawn(renew_loop(
        Rpc { session: session.clone(), cluster: cfg.cluster.clone() },
        cfg.worker_id.clone(),
        g.clone(),
        shared.clone(),
        renew_stop_rx,
    ));
    let run = {
        let shared = shared.clone();
        let shard = g.shard;
        let out_dir = out_dir.clone();
        let spec = spec.clone();
        tokio::task::spawn_blocking(move || {
            let progress = |p: RunProgress| {
                shared.frames_done.store(p.frames_done, Ordering::Relaxed);
                shared.rejects.store(p.rejects, Ordering::Relaxed);
                shared.frames_total.store(p.frames_total, Ordering::Relaxed);
            };
            runner.run(&spec, &shard, &out_dir, &progress, &shared.cancel)
        })
    };
    tokio::pin!(run);
    let joined = tokio::select! {
        r = &mut run => r,
        _ = async { drop(stop.wait_for(|s| *s).await) } => {
            // Stopping (SIGTERM/SIGINT): cancel the shard and wait for the pipeline to notice.
            shared.cancel.store(true, Ordering::Relaxed);
            (&mut run).await
        }
    };
    let result = joined.unwrap_or_else(|e| Err(RunError::Failed(format!("shard runner panicked: {e}"))));
    let outcome = match result {
        Err(RunError::Cancelled) => Outcome::Abandoned,
        Err(RunError::Failed(e)) => {
            if shared.lost.load(Ordering::Relaxed) {
                Outcome::Abandoned
            } else {
                fail(cfg, rpc, g, e, timeout).await
            }
        }
        // Even when stopping: a finished shard is handed over, then the loop leaves. The lease keeps
        // being renewed until the coordinator acknowledged the completion.
        Ok(out) => {
            let (cfg, rpc, g) = (cfg.clone(), rpc.clone(), g.clone());
            return Step::Delivering(tokio::spawn(async move {
                let outcome = match &g.output {
                    None => deliver(&cfg, &rpc, &g, &out, timeout).await,
                    Some(o) => match move_into(out, Path::new(o), &g.shard) {
                        Ok(out) => deliver(&cfg, &rpc, &g, &out, timeout).await,
                        Err(e) => fail(&cfg, &rpc, &g, e, timeout).await,
                    },
                };
                let _ = renew_stop_tx.send(true);
                let _ = renew.await;
                outcome
            }));
        }
    };
    let _ = renew_stop_tx.send(true);
    let _ = renew.await;
    Step::Done(outcome)
}

/// Renames a finished shard into the shared output directory (atomic; the directory is fsynced).
fn move_into(mut out: RunOutput, dir: &Path, shard: &ShardPlan) -> Result<RunOutput, String> {
    let dest = dir.join(shard.file_name());
    std::fs::rename(&out.path, &dest).map_err(|e| format!("rename {} to {}: {e}", out.path.display(), dest.display()))?;
    if let Some(tmp) = out.path.parent() {
        let _ = std::fs::remove_dir(tmp);
    }
    std::fs::File::open(dir).and_then(|d| d.sync_all()).map_err(|e| format!("fsync {}: {e}", dir.display()))?;
    out.path = dest;
    Ok(out)
}

async fn fail(cfg: &LeaseConfig, rpc: &Rpc, g: &LeaseGrant, error: String, timeout: Duration) -> Outcome {
    eprintln!("vega-worker {}: job {} shard {} failed: {error}", cfg.worker_id, g.job_id, g.shard.index);
    let req = FailRequest { worker: cfg.worker_id.clone(), lease_id: g.lease_id, job_id: g.job_id, shard: g.shard.index, error };
    for _ in 0..3 {
        if rpc.call::<_, FailReply>(method::FAIL, &req, timeout).await.is_ok() {
            return Outcome::Failed;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    // Unreported: the lease expires and the shard is retried anyway.
    Outcome::Failed
}

/// Uploads (unless on shared storage) and reports completion, retrying through coordinator restarts for up
/// to a few lease periods.
async fn deliver(cfg: &LeaseConfig, rpc: &Rpc, g: &LeaseGrant, out: &RunOutput, timeout: Duration) -> Outcome {
    let shared_path = g.output.as_ref().map(|_| out.path.to_string_lossy().into_owned());
    let req = CompleteRequest {
        worker: cfg.worker_id.clone(),
        lease_id: g.lease_id,
        job_id: g.job_id,
        shard: g.shard.index,
        digest_hex: out.digest_hex.clone(),
        bytes: out.bytes,
        n_frames: out.n_frames,
        n_rejects: out.n_rejects,
        rejects_by_reason: out.rejects_by_reason.clone(),
        shared_path: shared_path.clone(),
    };
    let give_up = Instant::now() + Duration::from_millis(g.lease_ms.saturating_mul(3).max(10_000));
    let mut wait = Duration::from_millis(100);
    loop {
        let attempt = async {
            if shared_path.is_none() && !upload(cfg, rpc, g, out, timeout).await? {
                return Ok(CompleteOutcome::Ignored);
            }
            rpc.call::<_, CompleteReply>(method::COMPLETE, &req, timeout.max(Duration::from_secs(5))).await.map(|r| r.outcome)
        };
        match attempt.await {
            Ok(o) => {
                if shared_path.is_none() {
                    let _ = std::fs::remove_file(&out.path);
                }
                return Outcome::Completed(o);
            }
            Err(e) if Instant::now() < give_up => {
                eprintln!("vega-worker {}: delivering job {} shard {}: {e}; retrying", cfg.worker_id, g.job_id, g.shard.index);
                tokio::time::sleep(wait).await;
                wait = (wait * 2).min(Duration::from_secs(2));
            }
            Err(e) => {
                eprintln!("vega-worker {}: giving up on job {} shard {}: {e}", cfg.worker_id, g.job_id, g.shard.index);
                return Outcome::Abandoned;
            }
        }
    }
}

/// Fault injection for tests: `VEGA_FAULT_UPLOAD_PAUSE_MS` makes the worker pause after each uploaded
/// chunk, so a test can kill it in the middle of an upload.
fn fault_upload_pause_ms() -> Option<u64> {
    std::env::var("VEGA_FAULT_UPLOAD_PAUSE_MS").ok().and_then(|v| v.trim().parse().ok())
}

/// Pushes the file in chunks. `Ok(false)`: the coordinator does not want it (already done elsewhere).
async fn upload(cfg: &LeaseConfig, rpc: &Rpc, g: &LeaseGrant, out: &RunOutput, timeout: Duration) -> Result<bool, String> {
    use std::io::Read;
    let mut f = std::fs::File::open(&out.path).map_err(|e| format!("open {}: {e}", out.path.display()))?;
    let key = wire::keys::upload(&rpc.cluster, g.job_id, g.shard.index);
    let mut buf = vec![0u8; CHUNK_SIZE];
    let mut offset = 0u64;
    loop {
        let mut n = 0;
        while n < buf.len() {
            let k = f.read(&mut buf[n..]).map_err(|e| format!("read {}: {e}", out.path.display()))?;
            if k == 0 {
                break;
            }
            n += k;
        }
        if n == 0 && offset > 0 {
            return Ok(true);
        }
        let header = UploadHeader {
            worker: cfg.worker_id.clone(),
            lease_id: g.lease_id,
            job_id: g.job_id,
            shard: g.shard.index,
            offset,
            total_bytes: out.bytes,
            chunk_blake3: blake3::hash(&buf[..n]).to_hex().to_string(),
        };
        let r: UploadReply = rpc.raw(key.clone(), encode_frame(&header, &buf[..n]), timeout).await?;
        if !r.wanted {
            return Ok(false);
        }
        offset += n as u64;
        if let Some(ms) = fault_upload_pause_ms() {
            tokio::time::sleep(Duration::from_millis(ms)).await;
        }
        if n < buf.len() || offset >= out.bytes {
            return Ok(true);
        }
    }
}

/// How often a running shard publishes its progress (informational, for `vega status`): renewals, which
/// carry the same numbers reliably, are sent only every third of the lease.
pub const PROGRESS_INTERVAL: Duration = Duration::from_millis(1000);

async fn renew_loop(rpc: Rpc, worker: String, g: LeaseGrant, shared: Arc<Shared>, mut stop: tokio::sync::watch::Receiver<bool>) {
    let t0 = Instant::now();
    let mut lease_ms = g.lease_ms.max(3);
    let mut last_ok = Instant::now();
    let mut last_renew = Instant::now();
    let mut last_published = None;
    let progress_key = wire::keys::progress(&rpc.cluster, g.job_id, g.shard.index);
    let publisher = rpc.session.declare_publisher(progress_key).congestion_control(CongestionControl::Block).await.ok();
    loop {
        let renew_every = Duration::from_millis(lease_ms / 3);
        let next_renew = renew_every.saturating_sub(last_renew.elapsed());
        tokio::select! {
            _ = tokio::time::sleep(next_renew.min(PROGRESS_INTERVAL)) => {}
            _ = stop.wait_for(|s| *s) => return,
        }
        let frames_done = shared.frames_done.load(Ordering::Relaxed);
        let elapsed = t0.elapsed().as_secs_f64().max(1e-3);
        let req = RenewRequest {
            worker: worker.clone(),
            lease_id: g.lease_id,
            job_id: g.job_id,
            shard: g.shard.index,
            frames_done,
            rejects: shared.rejects.load(Ordering::Relaxed),
            frames_total: shared.frames_total.load(Ordering::Relaxed),
            frames_per_s: frames_done as f64 / elapsed,
        };
        if let Some(p) = &publisher
            && last_published != Some(frames_done)
        {
            let ev: &ProgressEvent = &req;
            if p.put(serde_json::to_vec(ev).unwrap_or_default()).await.is_ok() {
                last_published = Some(frames_done);
            }
        }
        if last_renew.elapsed() < renew_every {
            continue;
        }
        last_renew = Instant::now();
        match rpc.call::<_, RenewReply>(method::RENEW, &req, rpc_timeout(lease_ms)).await {
            Ok(r) if r.valid => {
                last_ok = Instant::now();
                lease_ms = r.lease_ms.max(3);
            }
            Ok(_) => {
                // The coordinator gave the shard to someone else, finished it, or the job was cancelled.
                shared.lost.store(true, Ordering::Relaxed);
                shared.cancel.store(true, Ordering::Relaxed);
                return;
            }
            Err(_) => {
                if last_ok.elapsed() >= Duration::from_millis(lease_ms) {
                    eprintln!(
                        "vega-worker {worker}: could not renew the lease of job {} shard {} before its deadline; abandoning it",
                        g.job_id, g.shard.index
                    );
                    shared.lost.store(true, Ordering::Relaxed);
                    shared.cancel.store(true, Ordering::Relaxed);
                    return;
                }
            }
        }
    }
}
