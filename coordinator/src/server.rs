//! The coordinator process: Zenoh queryables and liveliness in, one state-machine thread, redb out.
//!
//! Threads: Zenoh callbacks only enqueue; the **actor** thread owns [`State`] and [`Store`], drains up to
//! [`MAX_BATCH`] messages, applies them, commits their durable changes in one redb transaction and only then
//! replies; **IO** threads write upload chunks, hash finished files and serve pull chunks, so no disk read
//! or hash ever blocks the state machine. Completed uploads are hashed and fsynced by an IO thread and
//! renamed into `shards/job-<id>/shard-NNNNN.mcap` by the actor, which decides whether the completion is
//! the first.

use crate::net::{self, NetConfig};
use crate::protocol::*;
use crate::state::{CompleteCheck, JobPlan, State, StateConfig};
use crate::store::Store;
use crate::CoordinatorError;
use std::collections::{HashMap, HashSet};
use std::io::{Read, Write};
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::sync::{Arc, Mutex, RwLock};
use std::time::{Duration, Instant};
use crate::spec::JobSpec;
use zenoh::sample::SampleKind;
use zenoh::Wait;

/// Most messages applied per redb transaction.
pub const MAX_BATCH: usize = 1024;
/// IO threads (upload writes, hashing, pulls).
pub const IO_THREADS: usize = 4;

/// Everything a coordinator needs.
#[derive(Clone, Debug)]
pub struct CoordinatorConfig {
    pub cluster: String,
    /// Holds `state.redb`, `shards/` and `uploads/`.
    pub state_dir: PathBuf,
    pub net: NetConfig,
    pub lease_ms: u64,
    pub max_attempts: u32,
}

impl CoordinatorConfig {
    /// A router coordinator on `listen` with defaults, overridable by the environment variables
    /// `VEGA_LEASE_MS`, `VEGA_MAX_ATTEMPTS` and `VEGA_TRANSPORT_LEASE_MS`.
    pub fn new(listen: &str, state_dir: &Path) -> Result<Self, CoordinatorError> {
        let mut net = NetConfig::router(listen);
        net.transport_lease_ms = net::env_ms("VEGA_TRANSPORT_LEASE_MS")?;
        let max_attempts = match std::env::var("VEGA_MAX_ATTEMPTS") {
            Ok(v) => v.trim().parse().map_err(|_| CoordinatorError::Config(format!("VEGA_MAX_ATTEMPTS={v}: not a whole number")))?,
            Err(_) => crate::DEFAULT_MAX_ATTEMPTS,
        };
        Ok(CoordinatorConfig {
            cluster: DEFAULT_CLUSTER.to_string(),
            state_dir: state_dir.to_path_buf(),
            net,
            lease_ms: net::env_ms("VEGA_LEASE_MS")?.unwrap_or(crate::DEFAULT_LEASE_MS),
            max_attempts,
        })
    }
}

/// Where a finished shard's bytes are, for pulls.
#[derive(Clone, Debug)]
struct DoneInfo {
    path: PathBuf,
    digest_hex: String,
    bytes: u64,
}

/// What the IO threads may know of the state (updated by the actor after each commit).
#[derive(Default)]
struct View {
    /// Shards that take no more uploads (done, failed, cancelled).
    settled: HashSet<(u64, u32)>,
    done: HashMap<(u64, u32), DoneInfo>,
}

enum Msg {
    Rpc(zenoh::query::Query),
    Verified { req: CompleteRequest, query: zenoh::query::Query, result: Result<PathBuf, RpcError> },
    Liveliness { worker: String, alive: bool },
    Progress(ProgressEvent),
    Shutdown,
}

enum IoJob {
    Upload(zenoh::query::Query),
    Pull(zenoh::query::Query),
    Verify { req: CompleteRequest, query: zenoh::query::Query, path: PathBuf, fsync: bool },
}

/// A running coordinator. Dropping it without [`Coordinator::stop`] leaves the threads running until the
/// process exits.
pub struct Coordinator {
    session: zenoh::Session,
    tx: mpsc::Sender<Msg>,
    actor: Option<std::thread::JoinHandle<Result<(), CoordinatorError>>>,
    io: Vec<std::thread::JoinHandle<()>>,
    io_tx: Option<mpsc::Sender<IoJob>>,
    done: tokio::sync::watch::Receiver<bool>,
    _decls: Vec<Box<dyn std::any::Any + Send>>,
}

fn reply_json<T: serde::Serialize>(query: &zenoh::query::Query, r: &RpcReply<T>) {
    let bytes = serde_json::to_vec(r).unwrap_or_default();
    if let Err(e) = query.reply(query.key_expr().clone(), bytes).wait() {
        eprintln!("vega-coordinator: reply on {} failed: {e}", query.key_expr());
    }
}

fn reply_err(query: &zenoh::query::Query, e: RpcError) {
    let bytes = serde_json::to_vec(&e).unwrap_or_default();
    if let Err(err) = query.reply_err(bytes).wait() {
        eprintln!("vega-coordinator: error reply on {} failed: {err}", query.key_expr());
    }
}

fn parse_req<T: for<'de> serde::Deserialize<'de>>(query: &zenoh::query::Query) -> Result<T, RpcError> {
    let bytes = query.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
    serde_json::from_slice(&bytes).map_err(|e| RpcError::new("bad_request", format!("{}: {e}", query.key_expr())))
}

fn shard_rel_path(job: u64, shard: u32) -> PathBuf {
    PathBuf::from(format!("shards/job-{job}/shard-{shard:05}.mcap"))
}

fn part_path(state_dir: &Path, job: u64, shard: u32, lease: u64) -> PathBuf {
    state_dir.join("uploads").join(format!("j{job}-s{shard}-l{lease}.part"))
}

fn fsync_dir(dir: &Path) -> std::io::Result<()> {
    std::fs::File::open(dir)?.sync_all()
}

/// Plans a submitted job: its spec, and where workers write the shards when not uploading them (the
/// request's `output`, else the spec's).
pub fn plan_job(req: &SubmitRequest) -> Result<JobPlan, RpcError> {
    let spec = JobSpec::from_toml_str(&req.spec_toml).map_err(|e| RpcError::new("bad_spec", e.to_string()))?;
    let output = req.output.clone().or_else(|| spec.output.clone());
    if let Some(out) = &output {
        if !Path::new(out).is_absolute() {
            return Err(RpcError::new("bad_spec", format!("field `output`: `{out}` must be an absolute path on a shared filesystem")));
        }
    }
    Ok(JobPlan {
        spec_toml: spec.to_toml_string(),
        priority: spec.priority,
        source: spec.source.clone(),
        seed: spec.seed,
        frame_start: spec.frame_start,
        frame_end: spec.frame_end,
        output,
        shards: spec.plan_shards(),
    })
}

impl Coordinator {
    /// Opens the store, restores the state, opens the Zenoh session (router or client) and starts serving.
    pub async fn start(cfg: CoordinatorConfig) -> Result<Coordinator, CoordinatorError> {
        vega_proto::keys::check_segment(&cfg.cluster)
            .map_err(|e| CoordinatorError::Config(format!("cluster name: {e}")))?;
        if cfg.lease_ms == 0 || cfg.max_attempts == 0 {
            return Err(CoordinatorError::Config("lease_ms and max_attempts must be at least 1".into()));
        }
        let store = Store::open(&cfg.state_dir)?;
        let (meta, jobs, shards) = store.load()?;
        let t0 = Instant::now();
        let scfg = StateConfig { lease_ms: cfg.lease_ms, max_attempts: cfg.max_attempts };
        let mut state = State::restore(scfg, meta, jobs, shards, 0).map_err(CoordinatorError::Store)?;
        let dirty = state.take_dirty();
        store.persist(&state, &dirty)?;
        for d in ["shards", "uploads"] {
            std::fs::create_dir_all(cfg.state_dir.join(d)).map_err(|e| CoordinatorError::Io(format!("create {d}: {e}")))?;
        }
        let view = Arc::new(RwLock::new(View::default()));
        refresh_view_all(&state, &cfg.state_dir, &view);
        clean_uploads(&state, &cfg.state_dir);

        let session = net::open(&cfg.net).await?;
        let (tx, rx) = mpsc::channel::<Msg>();
        let (io_tx, io_rx) = mpsc::channel::<IoJob>();
        let io_rx = Arc::new(Mutex::new(io_rx));
        let mut decls: Vec<Box<dyn std::any::Any + Send>> = Vec::new();

        let t = tx.clone();
        let q = session
            .declare_queryable(keys::rpc_all(&cfg.cluster))
            .callback(move |query| {
                let _ = t.send(Msg::Rpc(query));
            })
            .await?;
        decls.push(Box::new(q));
        let it = io_tx.clone();
        let q = session
            .declare_queryable(keys::upload_all(&cfg.cluster))
            .callback(move |query| {
                let _ = it.send(IoJob::Upload(query));
            })
            .await?;
        decls.push(Box::new(q));
        let it = io_tx.clone();
        let q = session
            .declare_queryable(keys::shard_all(&cfg.cluster))
            .callback(move |query| {
                let _ = it.send(IoJob::Pull(query));
            })
            .await?;
        decls.push(Box::new(q));
        let t = tx.clone();
        let cluster = cfg.cluster.clone();
        let l = session
            .liveliness()
            .declare_subscriber(keys::worker_tokens(&cfg.cluster))
            .history(true)
            .callback(move |sample| {
                if let Some(worker) = keys::parse_worker(&cluster, sample.key_expr().as_str()) {
                    let _ = t.send(Msg::Liveliness { worker, alive: sample.kind() == SampleKind::Put });
                }
            })
            .await?;
        decls.push(Box::new(l));
        let t = tx.clone();
        let p = session
            .declare_subscriber(keys::progress_all(&cfg.cluster))
            .callback(move |sample| {
                if let Ok(ev) = serde_json::from_slice::<ProgressEvent>(&sample.payload().to_bytes()) {
                    let _ = t.send(Msg::Progress(ev));
                }
            })
            .await?;
        decls.push(Box::new(p));

        let mut io = Vec::new();
        for i in 0..IO_THREADS {
            let rx = io_rx.clone();
            let view = view.clone();
            let tx = tx.clone();
            let dir = cfg.state_dir.clone();
            io.push(
                std::thread::Builder::new()
                    .name(format!("vega-coord-io-{i}"))
                    .spawn(move || io_loop(rx, view, tx, dir))
                    .map_err(|e| CoordinatorError::Io(format!("spawn io thread: {e}")))?,
            );
        }
        let actor_cfg = cfg.clone();
        let io_tx2 = io_tx.clone();
        let (done_tx, done) = tokio::sync::watch::channel(false);
        let actor = std::thread::Builder::new()
            .name("vega-coord-actor".into())
            .spawn(move || {
                let mut a = Actor { cfg: actor_cfg, state, store, view, io_tx: io_tx2, t0 };
                let r = a.run(rx);
                let _ = done_tx.send(true);
                r
            })
            .map_err(|e| CoordinatorError::Io(format!("spawn actor thread: {e}")))?;
        Ok(Coordinator { session, tx, actor: Some(actor), io, io_tx: Some(io_tx), done, _decls: decls })
    }

    /// The Zenoh session (for locators, tests).
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// Stops serving, waits for the threads, closes the session.
    pub async fn stop(mut self) -> Result<(), CoordinatorError> {
        self._decls.clear();
        let _ = self.tx.send(Msg::Shutdown);
        let res = match self.actor.take() {
            Some(h) => h.join().unwrap_or_else(|_| Err(CoordinatorError::Store("actor thread panicked".into()))),
            None => Ok(()),
        };
        self.io_tx.take();
        let _ = self.session.close().await;
        for h in self.io.drain(..) {
            let _ = h.join();
        }
        res
    }

    /// Runs until the actor stops (a fatal store error) or `shutdown` resolves.
    pub async fn serve_until(self, shutdown: impl std::future::Future<Output = ()>) -> Result<(), CoordinatorError> {
        let mut done = self.done.clone();
        tokio::select! {
            _ = shutdown => {}
            _ = done.wait_for(|d| *d) => {}
        }
        self.stop().await
    }
}

fn refresh_view_all(state: &State, dir: &Path, view: &RwLock<View>) {
    let status = state.status(&StatusRequest { job: None, shards: true });
    let mut v = view.write().unwrap_or_else(|e| e.into_inner());
    if let Ok(s) = status {
        for j in s.jobs {
            for sh in j.shards {
                update_view_one(state, dir, &mut v, j.id, sh.index);
            }
        }
    }
}

fn update_view_one(state: &State, dir: &Path, v: &mut View, job: u64, shard: u32) {
    let Some(rec) = state.shard_record(job, shard) else { return };
    let cancelled = state.job_record(job).is_some_and(|j| j.state == JobState::Cancelled);
    if matches!(rec.state, ShardState::Done | ShardState::Failed | ShardState::Cancelled) || cancelled {
        v.settled.insert((job, shard));
    }
    if let Some(d) = &rec.done {
        let path = if d.shared { PathBuf::from(&d.path) } else { dir.join(&d.path) };
        v.done.insert((job, shard), DoneInfo { path, digest_hex: d.digest_hex.clone(), bytes: d.bytes });
    }
}

/// Removes upload parts that no live lease can finish.
fn clean_uploads(state: &State, dir: &Path) {
    let live: HashSet<u64> = state.live_leases().into_iter().map(|(l, _, _)| l).collect();
    let Ok(rd) = std::fs::read_dir(dir.join("uploads")) else { return };
    for e in rd.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let lease = name.strip_suffix(".part").and_then(|n| n.rsplit("-l").next()).and_then(|l| l.parse::<u64>().ok());
        if lease.is_none_or(|l| !live.contains(&l)) {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

fn remove_parts_of(dir: &Path, job: u64, shard: u32) {
    let prefix = format!("j{job}-s{shard}-l");
    let Ok(rd) = std::fs::read_dir(dir.join("uploads")) else { return };
    for e in rd.flatten() {
        if e.file_name().to_string_lossy().starts_with(&prefix) {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

struct Actor {
    cfg: CoordinatorConfig,
    state: State,
    store: Store,
    view: Arc<RwLock<View>>,
    io_tx: mpsc::Sender<IoJob>,
    t0: Instant,
}

enum Deferred {
    Json(zenoh::query::Query, Vec<u8>),
    Err(zenoh::query::Query, RpcError),
}

impl Actor {
    fn now_ms(&self) -> u64 {
        self.t0.elapsed().as_millis() as u64
    }

    fn run(&mut self, rx: mpsc::Receiver<Msg>) -> Result<(), CoordinatorError> {
        loop {
            let now = self.now_ms();
            let wait = self.state.next_deadline().map_or(250, |d| d.saturating_sub(now).clamp(1, 250));
            let first = match rx.recv_timeout(Duration::from_millis(wait)) {
                Ok(m) => Some(m),
                Err(mpsc::RecvTimeoutError::Timeout) => None,
                Err(mpsc::RecvTimeoutError::Disconnected) => return Ok(()),
            };
            let mut batch: Vec<Msg> = first.into_iter().collect();
            while batch.len() < MAX_BATCH {
                match rx.try_recv() {
                    Ok(m) => batch.push(m),
                    Err(_) => break,
                }
            }
            let now = self.now_ms();
            let expired = self.state.expire(now);
            if expired > 0 {
                eprintln!("vega-coordinator: {expired} lease(s) expired; shard(s) back in the queue");
            }
            let mut out: Vec<Deferred> = Vec::with_capacity(batch.len());
            let mut shutdown = false;
            for m in batch {
                match m {
                    Msg::Shutdown => shutdown = true,
                    Msg::Liveliness { worker, alive } => {
                        if alive {
                            self.state.worker_alive(&worker);
                        } else {
                            let n = self.state.worker_lost(&worker);
                            if n > 0 {
                                eprintln!("vega-coordinator: worker {worker} lost; {n} shard(s) back in the queue");
                            }
                        }
                    }
                    Msg::Progress(ev) => {
                        self.state.progress(&ev);
                    }
                    Msg::Rpc(query) => self.rpc(query, now, &mut out),
                    Msg::Verified { req, query, result } => self.verified(req, query, result, &mut out),
                }
            }
            let dirty = self.state.take_dirty();
            if let Err(e) = self.store.persist(&self.state, &dirty) {
                // Nothing of this batch is acknowledged: callers time out and retry against a restarted
                // coordinator, which resumes from the last commit.
                eprintln!("vega-coordinator: fatal: cannot commit state: {e}");
                return Err(e);
            }
            if !dirty.is_empty() {
                let mut v = self.view.write().unwrap_or_else(|e| e.into_inner());
                for d in &dirty {
                    match *d {
                        crate::state::Dirty::Shard(j, s) => update_view_one(&self.state, &self.cfg.state_dir, &mut v, j, s),
                        crate::state::Dirty::Job(j) => {
                            if self.state.job_record(j).is_some_and(|r| r.state == JobState::Cancelled) {
                                let n = self.state.job_record(j).map_or(0, |r| r.n_shards);
                                for s in 0..n {
                                    v.settled.insert((j, s));
                                }
                            }
                        }
                        crate::state::Dirty::Meta => {}
                    }
                }
            }
            for w in self.state.take_warnings() {
                eprintln!("vega-coordinator: warning: {w}");
            }
            for d in out {
                match d {
                    Deferred::Json(q, bytes) => {
                        if let Err(e) = q.reply(q.key_expr().clone(), bytes).wait() {
                            eprintln!("vega-coordinator: reply on {} failed: {e}", q.key_expr());
                        }
                    }
                    Deferred::Err(q, e) => reply_err(&q, e),
                }
            }
            if shutdown {
                return Ok(());
            }
        }
    }

    fn push<T: serde::Serialize>(out: &mut Vec<Deferred>, q: zenoh::query::Query, r: Result<T, RpcError>) {
        let env = match r {
            Ok(v) => RpcReply::Ok(v),
            Err(e) => RpcReply::Err(e),
        };
        let bytes = serde_json::to_vec(&env).unwrap_or_default();
        out.push(Deferred::Json(q, bytes));
    }

    fn rpc(&mut self, query: zenoh::query::Query, now: u64, out: &mut Vec<Deferred>) {
        let method = keys::last(query.key_expr().as_str()).to_string();
        match method.as_str() {
            method::PING => {
                let r: Result<PingReply, RpcError> = Ok(PingReply { protocol: PROTOCOL_VERSION, cluster: self.cfg.cluster.clone() });
                Self::push(out, query, r)
            }
            method::SUBMIT => {
                let r = parse_req::<SubmitRequest>(&query).and_then(|req| plan_job(&req)).and_then(|p| self.state.submit(p));
                if let Ok(s) = &r {
                    eprintln!("vega-coordinator: job {} submitted: {} frames in {} shards", s.job_id, s.n_frames, s.n_shards);
                }
                Self::push(out, query, r)
            }
            method::STATUS => {
                let r = parse_req::<StatusRequest>(&query).and_then(|req| self.state.status(&req));
                Self::push(out, query, r)
            }
            method::CANCEL => {
                let r = parse_req::<CancelRequest>(&query).and_then(|req| self.state.cancel(req.job));
                Self::push(out, query, r)
            }
            method::LEASE => {
                let r = parse_req::<LeaseRequest>(&query).and_then(|req| {
                    if req.protocol != PROTOCOL_VERSION {
                        return Err(RpcError::new(
                            "bad_request",
                            format!("worker speaks protocol {}, coordinator {}", req.protocol, PROTOCOL_VERSION),
                        ));
                    }
                    vega_proto::keys::check_segment(&req.worker).map_err(|e| RpcError::new("bad_request", format!("worker id: {e}")))?;
                    Ok(self.state.lease(&req.worker, now))
                });
                Self::push(out, query, r)
            }
            method::RENEW => {
                let r = parse_req::<RenewRequest>(&query).map(|req| self.state.renew(&req, now));
                Self::push(out, query, r)
            }
            method::FAIL => {
                let r = parse_req::<FailRequest>(&query).map(|req| {
                    let f = self.state.fail(&req);
                    if f.shard_failed {
                        eprintln!("vega-coordinator: job {} shard {} failed for good: {}", req.job_id, req.shard, req.error);
                    }
                    f
                });
                Self::push(out, query, r)
            }
            method::COMPLETE => match parse_req::<CompleteRequest>(&query) {
                Err(e) => Self::push::<CompleteReply>(out, query, Err(e)),
                Ok(req) => self.complete(req, query, out),
            },
            other => Self::push::<()>(out, query, Err(RpcError::new("bad_request", format!("unknown method `{other}`")))),
        }
    }

    fn complete(&mut self, req: CompleteRequest, query: zenoh::query::Query, out: &mut Vec<Deferred>) {
        match self.state.check_complete(req.job_id, req.shard) {
            Err(e) => Self::push::<CompleteReply>(out, query, Err(e)),
            Ok(CompleteCheck::Ignored) => {
                remove_parts_of(&self.cfg.state_dir, req.job_id, req.shard);
                Self::push(out, query, Ok(CompleteReply { outcome: CompleteOutcome::Ignored }))
            }
            Ok(CompleteCheck::Done { digest_hex }) => {
                let outcome = self.state.duplicate(&req, &digest_hex);
                let _ = std::fs::remove_file(part_path(&self.cfg.state_dir, req.job_id, req.shard, req.lease_id));
                Self::push(out, query, Ok(CompleteReply { outcome }))
            }
            Ok(CompleteCheck::Wanted) => {
                let (path, fsync) = match &req.shared_path {
                    Some(p) => {
                        let Some(outdir) = self.state.job_record(req.job_id).and_then(|j| j.output.clone()) else {
                            return Self::push::<CompleteReply>(
                                out,
                                query,
                                Err(RpcError::new("bad_request", "shared_path given but the job has no `output`")),
                            );
                        };
                        let p = PathBuf::from(p);
                        if !p.starts_with(&outdir) {
                            return Self::push::<CompleteReply>(
                                out,
                                query,
                                Err(RpcError::new("bad_request", format!("{} is not under the job's output {outdir}", p.display()))),
                            );
                        }
                        (p, false)
                    }
                    None => (part_path(&self.cfg.state_dir, req.job_id, req.shard, req.lease_id), true),
                };
                let _ = self.io_tx.send(IoJob::Verify { req, query, path, fsync });
            }
        }
    }

    fn verified(&mut self, req: CompleteRequest, query: zenoh::query::Query, result: Result<PathBuf, RpcError>, out: &mut Vec<Deferred>) {
        let path = match result {
            Ok(p) => p,
            Err(e) => return out.push(Deferred::Err(query, e)),
        };
        match self.state.check_complete(req.job_id, req.shard) {
            Err(e) => Self::push::<CompleteReply>(out, query, Err(e)),
            Ok(CompleteCheck::Ignored) => {
                if req.shared_path.is_none() {
                    let _ = std::fs::remove_file(&path);
                }
                Self::push(out, query, Ok(CompleteReply { outcome: CompleteOutcome::Ignored }))
            }
            Ok(CompleteCheck::Done { digest_hex }) => {
                if req.shared_path.is_none() {
                    let _ = std::fs::remove_file(&path);
                }
                let outcome = self.state.duplicate(&req, &digest_hex);
                Self::push(out, query, Ok(CompleteReply { outcome }))
            }
            Ok(CompleteCheck::Wanted) => {
                let (stored, shared) = if req.shared_path.is_some() {
                    (path.to_string_lossy().into_owned(), true)
                } else {
                    let rel = shard_rel_path(req.job_id, req.shard);
                    let dest = self.cfg.state_dir.join(&rel);
                    let moved = dest
                        .parent()
                        .map_or(Ok(()), std::fs::create_dir_all)
                        .and_then(|_| std::fs::rename(&path, &dest))
                        .and_then(|_| dest.parent().map_or(Ok(()), fsync_dir));
                    if let Err(e) = moved {
                        return Self::push::<CompleteReply>(
                            out,
                            query,
                            Err(RpcError::new("io", format!("store shard at {}: {e}", dest.display()))),
                        );
                    }
                    (rel.to_string_lossy().into_owned(), false)
                };
                let r = self.state.complete(&req, stored, shared);
                remove_parts_of(&self.cfg.state_dir, req.job_id, req.shard);
                Self::push(out, query, r.map(|outcome| CompleteReply { outcome }))
            }
        }
    }
}

fn io_loop(rx: Arc<Mutex<mpsc::Receiver<IoJob>>>, view: Arc<RwLock<View>>, tx: mpsc::Sender<Msg>, dir: PathBuf) {
    loop {
        let job = {
            let guard = rx.lock().unwrap_or_else(|e| e.into_inner());
            guard.recv()
        };
        let Ok(job) = job else { return };
        match job {
            IoJob::Upload(q) => {
                let r = handle_upload(&q, &view, &dir);
                reply_json(&q, &match r {
                    Ok(v) => RpcReply::Ok(v),
                    Err(e) => RpcReply::Err(e),
                });
            }
            IoJob::Pull(q) => match handle_pull(&q, &view) {
                Ok(frame) => {
                    if let Err(e) = q.reply(q.key_expr().clone(), frame).wait() {
                        eprintln!("vega-coordinator: pull reply failed: {e}");
                    }
                }
                Err(e) => reply_err(&q, e),
            },
            IoJob::Verify { req, query, path, fsync } => {
                let result = verify_file(&path, &req.digest_hex, req.bytes, fsync);
                let _ = tx.send(Msg::Verified { req, query, result: result.map(|_| path) });
            }
        }
    }
}

fn handle_upload(q: &zenoh::query::Query, view: &RwLock<View>, dir: &Path) -> Result<UploadReply, RpcError> {
    let payload = q.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
    let (h, bytes): (UploadHeader, &[u8]) = decode_frame(&payload).map_err(|e| RpcError::new("bad_request", e))?;
    if keys::parse_job_shard(q.key_expr().as_str(), "upload") != Some((h.job_id, h.shard)) {
        return Err(RpcError::new("bad_request", "upload header does not match its key"));
    }
    if view.read().unwrap_or_else(|e| e.into_inner()).settled.contains(&(h.job_id, h.shard)) {
        return Ok(UploadReply { wanted: false });
    }
    if bytes.len() > CHUNK_SIZE || h.offset + bytes.len() as u64 > h.total_bytes {
        return Err(RpcError::new("bad_request", format!("chunk at {} of {} bytes overruns {}", h.offset, bytes.len(), h.total_bytes)));
    }
    let got = blake3::hash(bytes).to_hex().to_string();
    if got != h.chunk_blake3 {
        return Err(RpcError::new("digest", format!("chunk at offset {}: BLAKE3 {got}, header says {}", h.offset, h.chunk_blake3)));
    }
    let path = part_path(dir, h.job_id, h.shard, h.lease_id);
    let f = std::fs::OpenOptions::new()
        .create(true)
        .write(true)
        .truncate(false)
        .open(&path)
        .map_err(|e| RpcError::new("io", format!("open {}: {e}", path.display())))?;
    f.write_all_at(bytes, h.offset).map_err(|e| RpcError::new("io", format!("write {}: {e}", path.display())))?;
    if h.offset == 0 {
        f.set_len(h.total_bytes).map_err(|e| RpcError::new("io", format!("size {}: {e}", path.display())))?;
    }
    Ok(UploadReply { wanted: true })
}

fn handle_pull(q: &zenoh::query::Query, view: &RwLock<View>) -> Result<Vec<u8>, RpcError> {
    let (job, shard) = keys::parse_job_shard(q.key_expr().as_str(), "shard")
        .ok_or_else(|| RpcError::new("bad_request", format!("not a shard key: {}", q.key_expr())))?;
    let payload = q.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
    let req: PullRequest = serde_json::from_slice(&payload).map_err(|e| RpcError::new("bad_request", format!("pull request: {e}")))?;
    let info = view
        .read()
        .unwrap_or_else(|e| e.into_inner())
        .done
        .get(&(job, shard))
        .cloned()
        .ok_or_else(|| RpcError::new("not_ready", format!("job {job} shard {shard} is not done")))?;
    let len = req.len.min(CHUNK_SIZE as u64).min(info.bytes.saturating_sub(req.offset));
    let mut buf = vec![0u8; len as usize];
    let f = std::fs::File::open(&info.path).map_err(|e| RpcError::new("io", format!("open {}: {e}", info.path.display())))?;
    f.read_exact_at(&mut buf, req.offset).map_err(|e| RpcError::new("io", format!("read {}: {e}", info.path.display())))?;
    let header = PullHeader {
        offset: req.offset,
        total_bytes: info.bytes,
        digest_hex: info.digest_hex.clone(),
        chunk_blake3: blake3::hash(&buf).to_hex().to_string(),
    };
    Ok(encode_frame(&header, &buf))
}

/// Hashes a whole file and checks size and digest; fsyncs it when asked.
pub fn verify_file(path: &Path, digest_hex: &str, bytes: u64, fsync: bool) -> Result<(), RpcError> {
    let mut f = std::fs::File::open(path).map_err(|e| RpcError::new("io", format!("open {}: {e}", path.display())))?;
    let len = f.metadata().map_err(|e| RpcError::new("io", format!("stat {}: {e}", path.display())))?.len();
    if len != bytes {
        return Err(RpcError::new("digest", format!("{} has {len} bytes, the worker reported {bytes}", path.display())));
    }
    let mut h = blake3::Hasher::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f.read(&mut buf).map_err(|e| RpcError::new("io", format!("read {}: {e}", path.display())))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    let got = h.finalize().to_hex().to_string();
    if got != digest_hex {
        return Err(RpcError::new("digest", format!("{}: BLAKE3 {got}, the worker reported {digest_hex}", path.display())));
    }
    if fsync {
        let mut f = std::fs::OpenOptions::new().write(true).open(path).map_err(|e| RpcError::new("io", format!("{e}")))?;
        f.sync_all().map_err(|e| RpcError::new("io", format!("fsync {}: {e}", path.display())))?;
        let _ = f.flush();
    }
    Ok(())
}
