//! The coordinator's state machine: pure, no IO, no clock of its own.
//!
//! Time comes in as `now_ms` (milliseconds on the coordinator's monotonic clock). Every mutation records
//! which durable records it changed ([`Dirty`]); the server writes exactly those to redb in one transaction
//! per batch of requests before it answers any of them (group commit), so an acknowledged state change is
//! durable. Lease deadlines and progress are not durable on purpose: after a restart every lease that was in
//! flight gets a fresh deadline (its worker renews it or it expires normally).

use crate::protocol::*;
use serde::{Deserialize, Serialize};
use std::cmp::Reverse;
use std::collections::{BTreeMap, BTreeSet, HashMap};

/// Default lease duration (a worker renews every third of it).
pub const DEFAULT_LEASE_MS: u64 = 30_000;
/// Default number of attempts before a shard fails with its last error.
pub const DEFAULT_MAX_ATTEMPTS: u32 = 3;
/// How long an idle worker waits before asking again.
pub const IDLE_RETRY_MS: u64 = 250;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StateConfig {
    pub lease_ms: u64,
    pub max_attempts: u32,
}

impl Default for StateConfig {
    fn default() -> Self {
        StateConfig { lease_ms: DEFAULT_LEASE_MS, max_attempts: DEFAULT_MAX_ATTEMPTS }
    }
}

/// A validated, planned job, ready to enter the state.
#[derive(Clone, Debug, PartialEq)]
pub struct JobPlan {
    pub spec_toml: String,
    pub priority: i32,
    pub source: String,
    pub seed: u64,
    pub frame_start: u64,
    pub frame_end: u64,
    pub output: Option<String>,
    pub shards: Vec<ShardRange>,
}

/// Durable job record (redb table `jobs`, JSON value).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct JobRecord {
    pub id: u64,
    pub spec_toml: String,
    pub priority: i32,
    pub source: String,
    pub seed: u64,
    pub frame_start: u64,
    pub frame_end: u64,
    pub output: Option<String>,
    pub state: JobState,
    pub n_shards: u32,
}

/// Durable lease record inside a shard record.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, Eq)]
pub struct LeaseRecord {
    pub lease_id: u64,
    pub worker: String,
}

/// Durable result of a completed shard.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, Eq)]
pub struct DoneRecord {
    pub digest_hex: String,
    pub bytes: u64,
    pub n_frames: u64,
    pub n_rejects: u64,
    pub rejects_by_reason: BTreeMap<String, u64>,
    /// Where the bytes are: a path relative to the coordinator's state directory (uploaded), or an
    /// absolute path on the shared filesystem.
    pub path: String,
    /// True when `path` is on the job's shared `output` filesystem.
    pub shared: bool,
}

/// Durable shard record (redb table `shards`, key `(job, index)`, JSON value).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct ShardRecord {
    pub index: u32,
    pub frame_start: u64,
    pub frame_end: u64,
    pub state: ShardState,
    pub attempts: u32,
    pub last_error: Option<String>,
    pub lease: Option<LeaseRecord>,
    pub done: Option<DoneRecord>,
}

/// Which durable records a mutation changed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Dirty {
    Meta,
    Job(u64),
    Shard(u64, u32),
}

/// Durable counters (redb table `meta`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Meta {
    pub next_job_id: u64,
    pub next_lease_id: u64,
}

#[derive(Clone, Copy, Debug, Default)]
struct Live {
    frames_done: u64,
    rejects: u64,
    frames_per_s: f64,
}

#[derive(Debug)]
struct Job {
    rec: JobRecord,
    shards: Vec<ShardRecord>,
    live: Vec<Live>,
    pending: BTreeSet<u32>,
    n_leased: u32,
    n_done: u32,
    n_failed: u32,
}

#[derive(Clone, Debug)]
struct LeaseLive {
    job: u64,
    shard: u32,
    worker: String,
    deadline_ms: u64,
}

/// What the server must do about a completion before it can be recorded.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum CompleteCheck {
    /// Not done yet: verify the bytes, move them into place, then call [`State::complete`].
    Wanted,
    /// Already done with this digest.
    Done { digest_hex: String },
    /// Cancelled job or failed shard: drop it.
    Ignored,
}

/// The whole coordinator state.
#[derive(Debug)]
pub struct State {
    cfg: StateConfig,
    meta: Meta,
    jobs: BTreeMap<u64, Job>,
    /// Running jobs with pending shards, highest priority first, then oldest.
    queue: BTreeSet<(Reverse<i32>, u64)>,
    leases: HashMap<u64, LeaseLive>,
    workers: BTreeMap<String, bool>,
    dirty: BTreeSet<Dirty>,
    warnings: Vec<String>,
}

impl State {
    pub fn new(cfg: StateConfig) -> Self {
        State {
            cfg,
            meta: Meta { next_job_id: 1, next_lease_id: 1 },
            jobs: BTreeMap::new(),
            queue: BTreeSet::new(),
            leases: HashMap::new(),
            workers: BTreeMap::new(),
            dirty: BTreeSet::new(),
            warnings: Vec::new(),
        }
    }

    /// Rebuilds the state from durable records. Leases that were in flight get a fresh deadline.
    pub fn restore(
        cfg: StateConfig,
        meta: Meta,
        jobs: Vec<JobRecord>,
        shards: Vec<(u64, ShardRecord)>,
        now_ms: u64,
    ) -> Result<Self, String> {
        let mut st = State::new(cfg);
        st.meta = Meta { next_job_id: meta.next_job_id.max(1), next_lease_id: meta.next_lease_id.max(1) };
        for rec in jobs {
            let n = rec.n_shards as usize;
            st.meta.next_job_id = st.meta.next_job_id.max(rec.id + 1);
            st.jobs.insert(
                rec.id,
                Job {
                    rec,
                    shards: Vec::with_capacity(n),
                    live: vec![Live::default(); n],
                    pending: BTreeSet::new(),
                    n_leased: 0,
                    n_done: 0,
                    n_failed: 0,
                },
            );
        }
        for (job_id, s) in shards {
            let job = st.jobs.get_mut(&job_id).ok_or_else(|| format!("shard {} of unknown job {job_id}", s.index))?;
            if s.index as usize != job.shards.len() {
                return Err(format!("job {job_id}: shard {} out of order (expected {})", s.index, job.shards.len()));
            }
            job.shards.push(s);
        }
        for job in st.jobs.values_mut() {
            if job.shards.len() != job.rec.n_shards as usize {
                return Err(format!("job {}: {} shard records, expected {}", job.rec.id, job.shards.len(), job.rec.n_shards));
            }
            for s in &job.shards {
                match s.state {
                    ShardState::Pending => {
                        job.pending.insert(s.index);
                    }
                    ShardState::Leased => {
                        job.n_leased += 1;
                        if let Some(l) = &s.lease {
                            st.meta.next_lease_id = st.meta.next_lease_id.max(l.lease_id + 1);
                            st.leases.insert(
                                l.lease_id,
                                LeaseLive {
                                    job: job.rec.id,
                                    shard: s.index,
                                    worker: l.worker.clone(),
                                    deadline_ms: now_ms + cfg.lease_ms,
                                },
                            );
                        }
                    }
                    ShardState::Done => job.n_done += 1,
                    ShardState::Failed => job.n_failed += 1,
                    ShardState::Cancelled => {}
                }
            }
            if job.rec.state == JobState::Running && !job.pending.is_empty() {
                st.queue.insert((Reverse(job.rec.priority), job.rec.id));
            }
        }
        // A leased shard without a lease record cannot be renewed by anyone: return it to the queue.
        let orphans: Vec<(u64, u32)> = st
            .jobs
            .values()
            .flat_map(|j| {
                j.shards.iter().filter(|s| s.state == ShardState::Leased && s.lease.is_none()).map(|s| (j.rec.id, s.index))
            })
            .collect();
        for (j, s) in orphans {
            st.settle_unsuccessful(j, s, "lease record missing after restart".to_string());
        }
        Ok(st)
    }

    pub fn config(&self) -> StateConfig {
        self.cfg
    }

    pub fn meta(&self) -> Meta {
        self.meta
    }

    /// Records changed since the last call.
    pub fn take_dirty(&mut self) -> BTreeSet<Dirty> {
        std::mem::take(&mut self.dirty)
    }

    /// Warnings (digest mismatches) since the last call.
    pub fn take_warnings(&mut self) -> Vec<String> {
        std::mem::take(&mut self.warnings)
    }

    pub fn job_record(&self, job: u64) -> Option<&JobRecord> {
        self.jobs.get(&job).map(|j| &j.rec)
    }

    pub fn shard_record(&self, job: u64, shard: u32) -> Option<&ShardRecord> {
        self.jobs.get(&job).and_then(|j| j.shards.get(shard as usize))
    }

    /// `(lease id, job, shard)` of every lease in flight.
    pub fn live_leases(&self) -> Vec<(u64, u64, u32)> {
        self.leases.iter().map(|(id, l)| (*id, l.job, l.shard)).collect()
    }

    pub fn n_leases(&self) -> usize {
        self.leases.len()
    }

    /// Adds a job; all its shards start pending.
    pub fn submit(&mut self, plan: JobPlan) -> Result<SubmitReply, RpcError> {
        if plan.shards.is_empty() {
            return Err(RpcError::new("bad_spec", "the job has no frames (frame_start == frame_end)"));
        }
        if plan.shards.len() > u32::MAX as usize {
            return Err(RpcError::new("bad_spec", "too many shards"));
        }
        let id = self.meta.next_job_id;
        self.meta.next_job_id += 1;
        let n = plan.shards.len() as u32;
        let shards: Vec<ShardRecord> = plan
            .shards
            .iter()
            .enumerate()
            .map(|(i, r)| ShardRecord {
                index: i as u32,
                frame_start: r.frame_start,
                frame_end: r.frame_end,
                state: ShardState::Pending,
                attempts: 0,
                last_error: None,
                lease: None,
                done: None,
            })
            .collect();
        let rec = JobRecord {
            id,
            spec_toml: plan.spec_toml,
            priority: plan.priority,
            source: plan.source,
            seed: plan.seed,
            frame_start: plan.frame_start,
            frame_end: plan.frame_end,
            output: plan.output,
            state: JobState::Running,
            n_shards: n,
        };
        self.dirty.insert(Dirty::Meta);
        self.dirty.insert(Dirty::Job(id));
        for i in 0..n {
            self.dirty.insert(Dirty::Shard(id, i));
        }
        let n_frames = plan.frame_end - plan.frame_start;
        self.jobs.insert(
            id,
            Job {
                rec,
                live: vec![Live::default(); n as usize],
                pending: (0..n).collect(),
                shards,
                n_leased: 0,
                n_done: 0,
                n_failed: 0,
            },
        );
        self.queue.insert((Reverse(plan.priority), id));
        Ok(SubmitReply { job_id: id, n_shards: n, n_frames })
    }

    /// Marks a worker alive (its liveliness token appeared).
    pub fn worker_alive(&mut self, worker: &str) {
        self.workers.insert(worker.to_string(), true);
    }

    /// A worker's liveliness token disappeared: every lease it holds returns to the queue.
    pub fn worker_lost(&mut self, worker: &str) -> usize {
        self.workers.insert(worker.to_string(), false);
        let ids: Vec<u64> = self.leases.iter().filter(|(_, l)| l.worker == worker).map(|(id, _)| *id).collect();
        for id in &ids {
            self.drop_lease(*id, format!("worker {worker} lost (liveliness token gone)"));
        }
        ids.len()
    }

    /// Gives the next shard (highest priority job, then oldest, then lowest shard index) to `worker`.
    pub fn lease(&mut self, worker: &str, now_ms: u64) -> LeaseReply {
        self.workers.entry(worker.to_string()).or_insert(true);
        let Some(&(prio, job_id)) = self.queue.iter().next() else {
            return LeaseReply { grant: None, retry_after_ms: IDLE_RETRY_MS };
        };
        let lease_id = self.meta.next_lease_id;
        self.meta.next_lease_id += 1;
        let job = self.jobs.get_mut(&job_id).expect("queued job exists");
        let idx = job.pending.pop_first().expect("queued job has pending shards");
        if job.pending.is_empty() {
            self.queue.remove(&(prio, job_id));
        }
        let s = &mut job.shards[idx as usize];
        s.state = ShardState::Leased;
        s.attempts += 1;
        s.lease = Some(LeaseRecord { lease_id, worker: worker.to_string() });
        job.n_leased += 1;
        job.live[idx as usize] = Live::default();
        self.leases.insert(lease_id, LeaseLive { job: job_id, shard: idx, worker: worker.to_string(), deadline_ms: now_ms + self.cfg.lease_ms });
        self.dirty.insert(Dirty::Meta);
        self.dirty.insert(Dirty::Shard(job_id, idx));
        LeaseReply {
            grant: Some(LeaseGrant {
                lease_id,
                job_id,
                shard: ShardRange { index: idx, frame_start: s.frame_start, frame_end: s.frame_end },
                attempt: s.attempts,
                spec_toml: job.rec.spec_toml.clone(),
                lease_ms: self.cfg.lease_ms,
                output: job.rec.output.clone(),
            }),
            retry_after_ms: 0,
        }
    }

    /// Extends a lease and records progress. Not durable (nothing to write).
    pub fn renew(&mut self, req: &RenewRequest, now_ms: u64) -> RenewReply {
        let lease_ms = self.cfg.lease_ms;
        match self.leases.get_mut(&req.lease_id) {
            Some(l) if l.job == req.job_id && l.shard == req.shard => {
                l.deadline_ms = now_ms + lease_ms;
                if let Some(job) = self.jobs.get_mut(&req.job_id) {
                    if let Some(live) = job.live.get_mut(req.shard as usize) {
                        *live = Live { frames_done: req.frames_done, rejects: req.rejects, frames_per_s: req.frames_per_s };
                    }
                }
                RenewReply { valid: true, lease_ms }
            }
            _ => RenewReply { valid: false, lease_ms },
        }
    }

    /// Records a progress publication of a live lease (informational: renewals carry the same numbers
    /// reliably, this only makes status fresher). Events of unknown or stale leases are ignored; the lease
    /// deadline is not extended. Not durable.
    pub fn progress(&mut self, ev: &ProgressEvent) -> bool {
        match self.leases.get(&ev.lease_id) {
            Some(l) if l.job == ev.job_id && l.shard == ev.shard => {
                if let Some(live) = self.jobs.get_mut(&ev.job_id).and_then(|j| j.live.get_mut(ev.shard as usize)) {
                    *live = Live { frames_done: ev.frames_done, rejects: ev.rejects, frames_per_s: ev.frames_per_s };
                    return true;
                }
                false
            }
            _ => false,
        }
    }

    /// Returns expired leases to the queue. Returns how many expired.
    pub fn expire(&mut self, now_ms: u64) -> usize {
        let ids: Vec<u64> = self.leases.iter().filter(|(_, l)| l.deadline_ms <= now_ms).map(|(id, _)| *id).collect();
        for id in &ids {
            let w = self.leases[id].worker.clone();
            self.drop_lease(*id, format!("lease expired: worker {w} did not renew within {} ms", self.cfg.lease_ms));
        }
        ids.len()
    }

    /// The earliest lease deadline, if any.
    pub fn next_deadline(&self) -> Option<u64> {
        self.leases.values().map(|l| l.deadline_ms).min()
    }

    /// Is this completion wanted?
    pub fn check_complete(&self, job: u64, shard: u32) -> Result<CompleteCheck, RpcError> {
        let j = self.jobs.get(&job).ok_or_else(|| RpcError::new("unknown_job", format!("no job {job}")))?;
        let s = j.shards.get(shard as usize).ok_or_else(|| RpcError::new("unknown_shard", format!("job {job} has no shard {shard}")))?;
        Ok(match s.state {
            ShardState::Done => CompleteCheck::Done { digest_hex: s.done.as_ref().map(|d| d.digest_hex.clone()).unwrap_or_default() },
            ShardState::Failed | ShardState::Cancelled => CompleteCheck::Ignored,
            ShardState::Pending | ShardState::Leased if j.rec.state == JobState::Cancelled => CompleteCheck::Ignored,
            ShardState::Pending | ShardState::Leased => CompleteCheck::Wanted,
        })
    }

    /// Records a completion whose bytes the server has verified and stored at `path`. The first completion
    /// of a shard wins, whichever lease it came from; later ones are compared by digest and ignored.
    pub fn complete(&mut self, req: &CompleteRequest, path: String, shared: bool) -> Result<CompleteOutcome, RpcError> {
        match self.check_complete(req.job_id, req.shard)? {
            CompleteCheck::Ignored => return Ok(CompleteOutcome::Ignored),
            CompleteCheck::Done { digest_hex } => return Ok(self.duplicate(req, &digest_hex)),
            CompleteCheck::Wanted => {}
        }
        let job = self.jobs.get_mut(&req.job_id).expect("checked");
        let i = req.shard as usize;
        let s = &mut job.shards[i];
        if let Some(l) = s.lease.take() {
            self.leases.remove(&l.lease_id);
        }
        if s.state == ShardState::Leased {
            job.n_leased -= 1;
        } else {
            job.pending.remove(&req.shard);
            if job.pending.is_empty() {
                self.queue.remove(&(Reverse(job.rec.priority), job.rec.id));
            }
        }
        s.state = ShardState::Done;
        s.done = Some(DoneRecord {
            digest_hex: req.digest_hex.clone(),
            bytes: req.bytes,
            n_frames: req.n_frames,
            n_rejects: req.n_rejects,
            rejects_by_reason: req.rejects_by_reason.clone(),
            path,
            shared,
        });
        job.live[i] = Live { frames_done: s.frame_end - s.frame_start, rejects: req.n_rejects, frames_per_s: 0.0 };
        job.n_done += 1;
        self.dirty.insert(Dirty::Shard(req.job_id, req.shard));
        self.settle_job(req.job_id);
        Ok(CompleteOutcome::Accepted)
    }

    /// A completion of a shard already done: compare digests, warn on mismatch, ignore.
    pub fn duplicate(&mut self, req: &CompleteRequest, recorded: &str) -> CompleteOutcome {
        let digest_match = recorded == req.digest_hex;
        if !digest_match {
            self.warnings.push(format!(
                "job {} shard {}: late completion by {} (lease {}) has digest {} but the accepted one is {}; \
                 ignored (determinism violated?)",
                req.job_id, req.shard, req.worker, req.lease_id, req.digest_hex, recorded
            ));
        }
        // A late completion from the current lease holder still ends that lease.
        if let Some(l) = self.leases.get(&req.lease_id) {
            if l.job == req.job_id && l.shard == req.shard {
                self.leases.remove(&req.lease_id);
            }
        }
        CompleteOutcome::Duplicate { digest_match }
    }

    /// A worker reports that the shard failed. Counts as one attempt.
    pub fn fail(&mut self, req: &FailRequest) -> FailReply {
        let holds = matches!(self.leases.get(&req.lease_id), Some(l) if l.job == req.job_id && l.shard == req.shard);
        if !holds {
            return FailReply { shard_failed: false };
        }
        let failed = self.drop_lease(req.lease_id, format!("worker {}: {}", req.worker, req.error));
        FailReply { shard_failed: failed }
    }

    /// Cancels a job: pending shards are dropped, leases revoked (renewals answer invalid).
    pub fn cancel(&mut self, job_id: u64) -> Result<CancelReply, RpcError> {
        let job = self.jobs.get_mut(&job_id).ok_or_else(|| RpcError::new("unknown_job", format!("no job {job_id}")))?;
        if job.rec.state.is_terminal() {
            return Ok(CancelReply { cancelled: false, state: job.rec.state });
        }
        job.rec.state = JobState::Cancelled;
        self.dirty.insert(Dirty::Job(job_id));
        self.queue.remove(&(Reverse(job.rec.priority), job_id));
        job.pending.clear();
        for s in job.shards.iter_mut() {
            if matches!(s.state, ShardState::Pending | ShardState::Leased) {
                if let Some(l) = s.lease.take() {
                    self.leases.remove(&l.lease_id);
                }
                s.state = ShardState::Cancelled;
                self.dirty.insert(Dirty::Shard(job_id, s.index));
            }
        }
        job.n_leased = 0;
        Ok(CancelReply { cancelled: true, state: JobState::Cancelled })
    }

    /// Status of one or all jobs.
    pub fn status(&self, req: &StatusRequest) -> Result<StatusReply, RpcError> {
        let mut jobs = Vec::new();
        match req.job {
            Some(id) => {
                let j = self.jobs.get(&id).ok_or_else(|| RpcError::new("unknown_job", format!("no job {id}")))?;
                jobs.push(self.job_status(j, req.shards));
            }
            None => {
                for j in self.jobs.values() {
                    jobs.push(self.job_status(j, req.shards));
                }
            }
        }
        let mut held: BTreeMap<&str, u32> = BTreeMap::new();
        for l in self.leases.values() {
            *held.entry(l.worker.as_str()).or_default() += 1;
        }
        let workers = self
            .workers
            .iter()
            .map(|(id, alive)| WorkerStatus { id: id.clone(), alive: *alive, leases: held.get(id.as_str()).copied().unwrap_or(0) })
            .collect();
        Ok(StatusReply { jobs, workers, lease_ms: self.cfg.lease_ms })
    }

    fn job_status(&self, j: &Job, with_shards: bool) -> JobStatus {
        let mut frames_done = 0;
        let mut frames_kept = 0;
        let mut rejects = 0;
        let mut fps = 0.0;
        let mut by_reason: BTreeMap<String, u64> = BTreeMap::new();
        let mut failed = Vec::new();
        let mut shards = Vec::new();
        for (s, live) in j.shards.iter().zip(&j.live) {
            match s.state {
                ShardState::Done => {
                    let d = s.done.as_ref();
                    frames_done += s.frame_end - s.frame_start;
                    frames_kept += d.map_or(0, |d| d.n_frames);
                    rejects += d.map_or(0, |d| d.n_rejects);
                    if let Some(d) = d {
                        for (k, v) in &d.rejects_by_reason {
                            *by_reason.entry(k.clone()).or_default() += v;
                        }
                    }
                }
                ShardState::Leased => {
                    frames_done += live.frames_done;
                    fps += live.frames_per_s;
                }
                ShardState::Failed => failed.push((s.index, s.last_error.clone().unwrap_or_default())),
                _ => {}
            }
            if with_shards {
                let (fd, rj) = match s.state {
                    ShardState::Done => (s.frame_end - s.frame_start, s.done.as_ref().map_or(0, |d| d.n_rejects)),
                    ShardState::Leased => (live.frames_done, live.rejects),
                    _ => (0, 0),
                };
                shards.push(ShardStatus {
                    index: s.index,
                    frame_start: s.frame_start,
                    frame_end: s.frame_end,
                    state: s.state,
                    attempts: s.attempts,
                    worker: s.lease.as_ref().map(|l| l.worker.clone()),
                    frames_done: fd,
                    rejects: rj,
                    frames_per_s: if s.state == ShardState::Leased { live.frames_per_s } else { 0.0 },
                    last_error: s.last_error.clone(),
                    digest_hex: s.done.as_ref().map(|d| d.digest_hex.clone()),
                    bytes: s.done.as_ref().map_or(0, |d| d.bytes),
                });
            }
        }
        JobStatus {
            id: j.rec.id,
            state: j.rec.state,
            priority: j.rec.priority,
            source: j.rec.source.clone(),
            seed: j.rec.seed,
            frame_start: j.rec.frame_start,
            frame_end: j.rec.frame_end,
            n_shards: j.rec.n_shards,
            shards_pending: j.pending.len() as u32,
            shards_leased: j.n_leased,
            shards_done: j.n_done,
            shards_failed: j.n_failed,
            frames_total: j.rec.frame_end - j.rec.frame_start,
            frames_done,
            frames_kept,
            rejects,
            rejects_by_reason: by_reason,
            frames_per_s: fps,
            output: j.rec.output.clone(),
            failed,
            shards,
            spec_toml: j.rec.spec_toml.clone(),
        }
    }

    /// Ends a lease unsuccessfully. Returns true when the shard failed for good.
    fn drop_lease(&mut self, lease_id: u64, error: String) -> bool {
        let Some(l) = self.leases.remove(&lease_id) else { return false };
        self.settle_unsuccessful(l.job, l.shard, error)
    }

    fn settle_unsuccessful(&mut self, job_id: u64, shard: u32, error: String) -> bool {
        let max = self.cfg.max_attempts;
        let Some(job) = self.jobs.get_mut(&job_id) else { return false };
        let s = &mut job.shards[shard as usize];
        if s.state != ShardState::Leased {
            return false;
        }
        s.lease = None;
        s.last_error = Some(error);
        job.n_leased -= 1;
        job.live[shard as usize] = Live::default();
        self.dirty.insert(Dirty::Shard(job_id, shard));
        let failed = s.attempts >= max;
        if failed {
            s.state = ShardState::Failed;
            job.n_failed += 1;
        } else {
            s.state = ShardState::Pending;
            job.pending.insert(shard);
            if job.rec.state == JobState::Running {
                self.queue.insert((Reverse(job.rec.priority), job_id));
            }
        }
        self.settle_job(job_id);
        failed
    }

    fn settle_job(&mut self, job_id: u64) {
        let Some(job) = self.jobs.get_mut(&job_id) else { return };
        if job.rec.state != JobState::Running || !job.pending.is_empty() || job.n_leased > 0 {
            return;
        }
        job.rec.state = if job.n_failed > 0 { JobState::Failed } else { JobState::Done };
        self.dirty.insert(Dirty::Job(job_id));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan(n_shards: u32, prio: i32) -> JobPlan {
        JobPlan {
            spec_toml: format!("priority = {prio}"),
            priority: prio,
            source: "synthetic".into(),
            seed: 1,
            frame_start: 0,
            frame_end: n_shards as u64 * 4,
            output: None,
            shards: (0..n_shards)
                .map(|i| ShardRange { index: i, frame_start: i as u64 * 4, frame_end: i as u64 * 4 + 4 })
                .collect(),
        }
    }

    fn cfg() -> StateConfig {
        StateConfig { lease_ms: 1000, max_attempts: 2 }
    }

    fn done(g: &LeaseGrant, worker: &str, digest: &str) -> CompleteRequest {
        CompleteRequest {
            worker: worker.into(),
            lease_id: g.lease_id,
            job_id: g.job_id,
            shard: g.shard.index,
            digest_hex: digest.into(),
            bytes: 10,
            n_frames: 3,
            n_rejects: 1,
            rejects_by_reason: [("no_floor".to_string(), 1)].into_iter().collect(),
            shared_path: None,
        }
    }

    #[test]
    fn priority_then_fifo_then_index() {
        let mut st = State::new(cfg());
        let a = st.submit(plan(2, 0)).unwrap().job_id;
        let b = st.submit(plan(1, 5)).unwrap().job_id;
        let c = st.submit(plan(1, 5)).unwrap().job_id;
        let order: Vec<(u64, u32)> = (0..4)
            .map(|_| {
                let g = st.lease("w", 0).grant.unwrap();
                (g.job_id, g.shard.index)
            })
            .collect();
        assert_eq!(order, vec![(b, 0), (c, 0), (a, 0), (a, 1)]);
        let idle = st.lease("w", 0);
        assert!(idle.grant.is_none());
        assert!(idle.retry_after_ms > 0);
    }

    #[test]
    fn lease_expiry_requeues_then_attempt_cap_fails_with_last_error() {
        let mut st = State::new(cfg());
        let j = st.submit(plan(1, 0)).unwrap().job_id;
        let g = st.lease("w1", 0).grant.unwrap();
        assert_eq!(g.attempt, 1);
        // Renewal keeps it alive past the original deadline.
        let r = RenewRequest { worker: "w1".into(), lease_id: g.lease_id, job_id: j, shard: 0, frames_done: 2, rejects: 0, frames_total: 4, frames_per_s: 1.0 };
        assert!(st.renew(&r, 900).valid);
        assert_eq!(st.expire(1500), 0);
        assert_eq!(st.expire(1900), 1);
        assert!(!st.renew(&r, 1950).valid, "an expired lease cannot be renewed");
        let s = st.shard_record(j, 0).unwrap();
        assert_eq!(s.state, ShardState::Pending);
        assert!(s.last_error.as_deref().unwrap().contains("lease expired"));
        let g2 = st.lease("w2", 2000).grant.unwrap();
        assert_eq!(g2.attempt, 2);
        let f = st.fail(&FailRequest { worker: "w2".into(), lease_id: g2.lease_id, job_id: j, shard: 0, error: "source unreadable".into() });
        assert!(f.shard_failed);
        let s = st.shard_record(j, 0).unwrap();
        assert_eq!(s.state, ShardState::Failed);
        assert!(s.last_error.as_deref().unwrap().contains("source unreadable"));
        let status = st.status(&StatusRequest { job: Some(j), shards: false }).unwrap();
        assert_eq!(status.jobs[0].state, JobState::Failed);
        assert_eq!(status.jobs[0].failed.len(), 1);
    }

    #[test]
    fn worker_lost_requeues_its_leases_only() {
        let mut st = State::new(cfg());
        let j = st.submit(plan(3, 0)).unwrap().job_id;
        let g1 = st.lease("w1", 0).grant.unwrap();
        let _g2 = st.lease("w2", 0).grant.unwrap();
        let g3 = st.lease("w1", 0).grant.unwrap();
        assert_eq!(st.worker_lost("w1"), 2);
        assert_eq!(st.n_leases(), 1);
        let status = st.status(&StatusRequest { job: Some(j), shards: true }).unwrap();
        assert_eq!(status.jobs[0].shards_pending, 2);
        assert!(status.workers.iter().any(|w| w.id == "w1" && !w.alive));
        // The lost worker's late completion is still the first one: accepted.
        assert_eq!(st.complete(&done(&g1, "w1", "aa"), "p".into(), false).unwrap(), CompleteOutcome::Accepted);
        // Re-leasing gives the remaining pending shard (g3's).
        let g4 = st.lease("w3", 0).grant.unwrap();
        assert_eq!(g4.shard.index, g3.shard.index);
        assert_eq!(g4.attempt, 2);
    }

    #[test]
    fn first_completion_wins_and_mismatch_warns() {
        let mut st = State::new(cfg());
        let j = st.submit(plan(1, 0)).unwrap().job_id;
        let g1 = st.lease("w1", 0).grant.unwrap();
        st.expire(5000);
        let g2 = st.lease("w2", 5000).grant.unwrap();
        assert_eq!(st.check_complete(j, 0).unwrap(), CompleteCheck::Wanted);
        assert_eq!(st.complete(&done(&g2, "w2", "d1"), "p".into(), false).unwrap(), CompleteOutcome::Accepted);
        assert_eq!(st.check_complete(j, 0).unwrap(), CompleteCheck::Done { digest_hex: "d1".into() });
        assert_eq!(st.complete(&done(&g1, "w1", "d1"), "p".into(), false).unwrap(), CompleteOutcome::Duplicate { digest_match: true });
        assert!(st.take_warnings().is_empty());
        assert_eq!(st.complete(&done(&g1, "w1", "zz"), "p".into(), false).unwrap(), CompleteOutcome::Duplicate { digest_match: false });
        assert_eq!(st.take_warnings().len(), 1);
        let status = st.status(&StatusRequest { job: None, shards: false }).unwrap();
        assert_eq!(status.jobs[0].state, JobState::Done);
        assert_eq!(status.jobs[0].frames_kept, 3);
        assert_eq!(status.jobs[0].rejects_by_reason.get("no_floor"), Some(&1));
        assert_eq!(st.shard_record(j, 0).unwrap().done.as_ref().unwrap().digest_hex, "d1");
    }

    #[test]
    fn cancel_revokes_and_ignores() {
        let mut st = State::new(cfg());
        let j = st.submit(plan(2, 0)).unwrap().job_id;
        let g = st.lease("w", 0).grant.unwrap();
        assert!(st.cancel(j).unwrap().cancelled);
        assert!(!st.cancel(j).unwrap().cancelled);
        assert!(st.lease("w", 0).grant.is_none());
        let r = RenewRequest { worker: "w".into(), lease_id: g.lease_id, job_id: j, shard: 0, frames_done: 0, rejects: 0, frames_total: 4, frames_per_s: 0.0 };
        assert!(!st.renew(&r, 1).valid);
        assert_eq!(st.complete(&done(&g, "w", "x"), "p".into(), false).unwrap(), CompleteOutcome::Ignored);
        assert!(st.cancel(99).is_err());
    }

    #[test]
    fn restore_resumes_exactly_with_fresh_deadlines() {
        let mut st = State::new(cfg());
        let j = st.submit(plan(3, 2)).unwrap().job_id;
        let g0 = st.lease("w1", 0).grant.unwrap();
        let g1 = st.lease("w2", 0).grant.unwrap();
        st.complete(&done(&g0, "w1", "d0"), "shards/a".into(), false).unwrap();
        let _ = st.take_dirty();
        // Snapshot "durable" records.
        let jobs = vec![st.job_record(j).unwrap().clone()];
        let shards: Vec<(u64, ShardRecord)> = (0..3).map(|i| (j, st.shard_record(j, i).unwrap().clone())).collect();
        let meta = st.meta();
        let mut r = State::restore(cfg(), meta, jobs, shards, 100_000).unwrap();
        // The in-flight lease survives with a fresh deadline and can be renewed.
        let rn = RenewRequest { worker: "w2".into(), lease_id: g1.lease_id, job_id: j, shard: 1, frames_done: 1, rejects: 0, frames_total: 4, frames_per_s: 0.0 };
        assert_eq!(r.expire(100_500), 0);
        assert!(r.renew(&rn, 100_500).valid);
        let g2 = r.lease("w3", 100_500).grant.unwrap();
        assert_eq!(g2.shard.index, 2);
        assert!(g2.lease_id > g1.lease_id, "lease ids never repeat across restarts");
        assert!(r.lease("w3", 100_500).grant.is_none());
        assert_eq!(r.expire(200_000), 2);
        let g3 = r.lease("w4", 200_000).grant.unwrap();
        assert_eq!(g3.attempt, 2);
        let next = r.submit(plan(1, 0)).unwrap().job_id;
        assert!(next > j);
    }

    #[test]
    fn dirty_tracks_durable_changes_only() {
        let mut st = State::new(cfg());
        let j = st.submit(plan(2, 0)).unwrap().job_id;
        assert_eq!(st.take_dirty().len(), 4);
        let g = st.lease("w", 0).grant.unwrap();
        let d = st.take_dirty();
        assert!(d.contains(&Dirty::Shard(j, 0)) && d.contains(&Dirty::Meta));
        let r = RenewRequest { worker: "w".into(), lease_id: g.lease_id, job_id: j, shard: 0, frames_done: 1, rejects: 0, frames_total: 4, frames_per_s: 0.0 };
        st.renew(&r, 1);
        assert!(st.take_dirty().is_empty(), "renewals are not durable");
    }
}
