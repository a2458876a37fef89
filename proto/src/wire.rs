//! The cluster wire protocol between the coordinator, the workers and the CLI: serde request and reply
//! types, RPC method names, key-expression builders and the chunk framing. One definition, used by both
//! sides (`vega-coordinator` and `vega-worker`, which must not depend on each other's crates).
//!
//! Every RPC is a Zenoh query (`get`) on `vega/<cluster>/coord/<method>` whose payload is the JSON of the
//! method's request struct; the single reply is the JSON of [`RpcReply<T>`]. Queries are reliable (the
//! reply is the acknowledgement), so nothing that must arrive is ever sent with a droppable `put`.
//! Binary payloads (upload chunks, pull chunks) are framed by [`encode_frame`]: a 4-byte little-endian
//! header length, a JSON header, then the raw bytes. Chunks carry their BLAKE3 digest; the whole file's
//! digest is checked at the end.
//!
//! Like the rest of this crate, this module knows no transport: keys are plain strings.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Bumped when a request or reply changes shape incompatibly.
pub const PROTOCOL_VERSION: u32 = 2;
/// Size of one upload or pull chunk.
pub const CHUNK_SIZE: usize = 1 << 20;
/// Cluster name used when none is given.
pub const DEFAULT_CLUSTER: &str = "default";

/// RPC method names (the last chunk of `vega/<cluster>/coord/<method>`).
pub mod method {
    pub const SUBMIT: &str = "submit";
    pub const STATUS: &str = "status";
    pub const CANCEL: &str = "cancel";
    pub const LEASE: &str = "lease";
    pub const RENEW: &str = "renew";
    pub const COMPLETE: &str = "complete";
    pub const FAIL: &str = "fail";
    pub const PING: &str = "ping";
}

/// Key-expression builders. Every key lives under `vega/<cluster>/`; the layout is the one documented in
/// [`crate::keys`] (shard segments have five digits), plus `coord/fail`, `coord/ping` and
/// `job/<job>/upload/<shard>`.
pub mod keys {
    use crate::keys as k;

    /// `vega/<cluster>/coord/<method>`: the coordinator's RPC queryables.
    pub fn rpc(cluster: &str, method: &str) -> String {
        format!("{}/coord/{method}", k::cluster_prefix(cluster))
    }
    /// `vega/<cluster>/coord/*`
    pub fn rpc_all(cluster: &str) -> String {
        k::coord_all(cluster)
    }
    /// `vega/<cluster>/worker/<id>`: a worker's liveliness token.
    pub fn worker_token(cluster: &str, worker: &str) -> String {
        k::worker(cluster, worker)
    }
    /// `vega/<cluster>/worker/*`
    pub fn worker_tokens(cluster: &str) -> String {
        k::workers_all(cluster)
    }
    /// `vega/<cluster>/job/<job>/progress/<shard>`: progress publications (informational).
    pub fn progress(cluster: &str, job: u64, shard: u32) -> String {
        k::job_progress(cluster, &job.to_string(), shard)
    }
    /// `vega/<cluster>/job/*/progress/*`
    pub fn progress_all(cluster: &str) -> String {
        format!("{}/job/*/progress/*", k::cluster_prefix(cluster))
    }
    /// `vega/<cluster>/job/<job>/upload/<shard>`: a worker pushes one chunk per query.
    pub fn upload(cluster: &str, job: u64, shard: u32) -> String {
        format!("{}/upload/{}", k::job_prefix(cluster, &job.to_string()), k::shard_segment(shard))
    }
    /// `vega/<cluster>/job/*/upload/*`
    pub fn upload_all(cluster: &str) -> String {
        format!("{}/job/*/upload/*", k::cluster_prefix(cluster))
    }
    /// `vega/<cluster>/job/<job>/shard/<shard>`: a client pulls one chunk per query.
    pub fn shard(cluster: &str, job: u64, shard: u32) -> String {
        k::job_shard(cluster, &job.to_string(), shard)
    }
    /// `vega/<cluster>/job/*/shard/*`
    pub fn shard_all(cluster: &str) -> String {
        format!("{}/job/*/shard/*", k::cluster_prefix(cluster))
    }
    /// Parses `vega/<cluster>/job/<job>/<kind>/<shard>` into `(job, shard)`.
    pub fn parse_job_shard(key: &str, kind: &str) -> Option<(u64, u32)> {
        let parts: Vec<&str> = key.split('/').collect();
        if parts.len() != 6 || parts[0] != k::ROOT || parts[2] != "job" || parts[4] != kind {
            return None;
        }
        if !parts[5].bytes().all(|b| b.is_ascii_digit()) {
            return None;
        }
        Some((parts[3].parse().ok()?, parts[5].parse().ok()?))
    }
    /// The worker id of a liveliness key.
    pub fn parse_worker(cluster: &str, key: &str) -> Option<String> {
        k::parse_worker(cluster, key)
    }
    /// The last chunk of a key expression.
    pub fn last(key: &str) -> &str {
        key.rsplit('/').next().unwrap_or(key)
    }
}

/// The reply envelope of every RPC.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum RpcReply<T> {
    Ok(T),
    Err(RpcError),
}

/// A typed RPC failure.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, Eq)]
pub struct RpcError {
    /// Stable snake_case code: `bad_request`, `bad_spec`, `unknown_job`, `unknown_shard`, `io`, `digest`,
    /// `unavailable`, `not_ready`.
    pub code: String,
    /// Human sentence.
    pub message: String,
}

impl RpcError {
    pub fn new(code: &str, message: impl Into<String>) -> Self {
        RpcError { code: code.to_string(), message: message.into() }
    }
}

impl std::fmt::Display for RpcError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} ({})", self.message, self.code)
    }
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, Eq)]
pub struct PingReply {
    pub protocol: u32,
    pub cluster: String,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, Eq)]
pub struct SubmitRequest {
    /// The job spec as TOML ([`crate::spec::JobSpec`]).
    pub spec_toml: String,
    /// Where workers write the shards (a directory every worker and the coordinator can reach, such as
    /// `vega up`'s output on its own host) instead of uploading them; overrides the spec's `output`
    /// without entering the spec, so the shards stay byte-identical to `vega generate`'s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub output: Option<String>,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, Eq)]
pub struct SubmitReply {
    pub job_id: u64,
    pub n_shards: u32,
    pub n_frames: u64,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, Eq)]
pub struct StatusRequest {
    /// One job, or all when `None`.
    pub job: Option<u64>,
    /// Include per-shard rows.
    pub shards: bool,
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq, PartialOrd, Ord, Hash)]
#[serde(rename_all = "snake_case")]
pub enum JobState {
    /// Shards waiting or leased.
    Running,
    /// Every shard done.
    Done,
    /// Every shard settled, at least one failed after its attempts cap.
    Failed,
    /// Cancelled by a user.
    Cancelled,
}

impl JobState {
    pub fn is_terminal(self) -> bool {
        !matches!(self, JobState::Running)
    }
    pub fn as_str(self) -> &'static str {
        match self {
            JobState::Running => "running",
            JobState::Done => "done",
            JobState::Failed => "failed",
            JobState::Cancelled => "cancelled",
        }
    }
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq, PartialOrd, Ord, Hash)]
#[serde(rename_all = "snake_case")]
pub enum ShardState {
    Pending,
    Leased,
    Done,
    Failed,
    Cancelled,
}

impl ShardState {
    pub fn as_str(self) -> &'static str {
        match self {
            ShardState::Pending => "pending",
            ShardState::Leased => "leased",
            ShardState::Done => "done",
            ShardState::Failed => "failed",
            ShardState::Cancelled => "cancelled",
        }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct ShardStatus {
    pub index: u32,
    pub frame_start: u64,
    pub frame_end: u64,
    pub state: ShardState,
    pub attempts: u32,
    pub worker: Option<String>,
    /// Frames processed (done shards: all of them; leased: the last renewal's count).
    pub frames_done: u64,
    pub rejects: u64,
    pub frames_per_s: f64,
    pub last_error: Option<String>,
    pub digest_hex: Option<String>,
    pub bytes: u64,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct JobStatus {
    pub id: u64,
    pub state: JobState,
    pub priority: i32,
    pub source: String,
    pub seed: u64,
    pub frame_start: u64,
    pub frame_end: u64,
    pub n_shards: u32,
    pub shards_pending: u32,
    pub shards_leased: u32,
    pub shards_done: u32,
    pub shards_failed: u32,
    pub frames_total: u64,
    /// Frames of done shards plus the in-flight progress of leased ones.
    pub frames_done: u64,
    /// Frames kept in done shards.
    pub frames_kept: u64,
    pub rejects: u64,
    pub rejects_by_reason: BTreeMap<String, u64>,
    /// Sum of the leased shards' last reported rates.
    pub frames_per_s: f64,
    /// Output path on a shared filesystem when the spec set one.
    pub output: Option<String>,
    /// `(shard index, last error)` of failed shards.
    pub failed: Vec<(u32, String)>,
    /// Per-shard rows when requested.
    pub shards: Vec<ShardStatus>,
    pub spec_toml: String,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct WorkerStatus {
    pub id: String,
    pub alive: bool,
    pub leases: u32,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct StatusReply {
    pub jobs: Vec<JobStatus>,
    pub workers: Vec<WorkerStatus>,
    /// The coordinator's lease duration in milliseconds.
    pub lease_ms: u64,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, Eq)]
pub struct CancelRequest {
    pub job: u64,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, Eq)]
pub struct CancelReply {
    /// False when the job had already finished.
    pub cancelled: bool,
    pub state: JobState,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, Eq)]
pub struct LeaseRequest {
    pub worker: String,
    pub protocol: u32,
}

/// One shard: a frame range of a job (the spec's shard plan).
pub type ShardRange = crate::spec::ShardPlan;

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, Eq)]
pub struct LeaseGrant {
    pub lease_id: u64,
    pub job_id: u64,
    pub shard: ShardRange,
    /// 1 for the first attempt.
    pub attempt: u32,
    pub spec_toml: String,
    /// Lease duration in milliseconds: renew well before it runs out (every third of it).
    pub lease_ms: u64,
    /// When set, the worker writes the shard there (shared filesystem) instead of uploading it.
    pub output: Option<String>,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, Eq)]
pub struct LeaseReply {
    pub grant: Option<LeaseGrant>,
    /// When no work is available: ask again after this long.
    pub retry_after_ms: u64,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct RenewRequest {
    pub worker: String,
    pub lease_id: u64,
    pub job_id: u64,
    pub shard: u32,
    pub frames_done: u64,
    pub rejects: u64,
    pub frames_total: u64,
    pub frames_per_s: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, Eq)]
pub struct RenewReply {
    /// False: the lease is gone (expired, reassigned, shard done or job cancelled): stop working on it.
    pub valid: bool,
    pub lease_ms: u64,
}

/// Header of an upload chunk (payload framed with [`encode_frame`]).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, Eq)]
pub struct UploadHeader {
    pub worker: String,
    pub lease_id: u64,
    pub job_id: u64,
    pub shard: u32,
    pub offset: u64,
    pub total_bytes: u64,
    /// BLAKE3 of this chunk's bytes.
    pub chunk_blake3: String,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, Eq)]
pub struct UploadReply {
    /// False: the coordinator does not want this shard any more (already done, job cancelled).
    pub wanted: bool,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct CompleteRequest {
    pub worker: String,
    pub lease_id: u64,
    pub job_id: u64,
    pub shard: u32,
    /// BLAKE3 of the whole shard file.
    pub digest_hex: String,
    pub bytes: u64,
    pub n_frames: u64,
    pub n_rejects: u64,
    pub rejects_by_reason: BTreeMap<String, u64>,
    /// Set when the worker wrote the shard to the job's shared `output` path; otherwise it was uploaded.
    pub shared_path: Option<String>,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum CompleteOutcome {
    /// First completion: recorded.
    Accepted,
    /// The shard was already done; `digest_match` says whether the bytes agreed.
    Duplicate { digest_match: bool },
    /// The job was cancelled or the shard failed; nothing recorded.
    Ignored,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, Eq)]
pub struct CompleteReply {
    pub outcome: CompleteOutcome,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, Eq)]
pub struct FailRequest {
    pub worker: String,
    pub lease_id: u64,
    pub job_id: u64,
    pub shard: u32,
    pub error: String,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, Eq)]
pub struct FailReply {
    /// True when this failure used up the shard's attempts and the shard is now failed.
    pub shard_failed: bool,
}

/// Header of a pull query's payload.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, Eq)]
pub struct PullRequest {
    pub offset: u64,
    pub len: u64,
}

/// Header of a pull reply (payload framed with [`encode_frame`]).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, Eq)]
pub struct PullHeader {
    pub offset: u64,
    pub total_bytes: u64,
    /// BLAKE3 of the whole file (as recorded at completion).
    pub digest_hex: String,
    /// BLAKE3 of this chunk.
    pub chunk_blake3: String,
}

/// Progress publication on [`keys::progress`] (informational, about once a second): the numbers of a
/// renewal, sent without waiting for a reply; renewals carry them reliably every third of the lease.
pub type ProgressEvent = RenewRequest;

/// Frames a JSON header and raw bytes: `u32 LE header length | header JSON | bytes`.
pub fn encode_frame<H: Serialize>(header: &H, bytes: &[u8]) -> Vec<u8> {
    let h = serde_json::to_vec(header).unwrap_or_default();
    let mut out = Vec::with_capacity(4 + h.len() + bytes.len());
    out.extend_from_slice(&(h.len() as u32).to_le_bytes());
    out.extend_from_slice(&h);
    out.extend_from_slice(bytes);
    out
}

/// Splits a frame made by [`encode_frame`].
pub fn decode_frame<H: for<'de> Deserialize<'de>>(frame: &[u8]) -> Result<(H, &[u8]), String> {
    if frame.len() < 4 {
        return Err(format!("frame of {} bytes is shorter than its length prefix", frame.len()));
    }
    let n = u32::from_le_bytes([frame[0], frame[1], frame[2], frame[3]]) as usize;
    if frame.len() < 4 + n {
        return Err(format!("frame header of {n} bytes overruns the {}-byte frame", frame.len()));
    }
    let header = serde_json::from_slice(&frame[4..4 + n]).map_err(|e| format!("frame header: {e}"))?;
    Ok((header, &frame[4 + n..]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_roundtrip_and_truncation() {
        let h = PullRequest { offset: 7, len: 9 };
        let f = encode_frame(&h, b"abc");
        let (h2, b): (PullRequest, &[u8]) = decode_frame(&f).unwrap();
        assert_eq!(h2, h);
        assert_eq!(b, b"abc");
        assert!(decode_frame::<PullRequest>(&f[..3]).is_err());
        assert!(decode_frame::<PullRequest>(&f[..6]).is_err());
    }

    #[test]
    fn keys_parse() {
        assert_eq!(keys::parse_job_shard(&keys::upload("c", 12, 3), "upload"), Some((12, 3)));
        assert_eq!(keys::parse_job_shard(&keys::shard("c", 12, 3), "upload"), None);
        assert_eq!(keys::parse_job_shard("vega/c/job/x/upload/3", "upload"), None);
        assert_eq!(keys::last(&keys::rpc("c", method::LEASE)), "lease");
    }

    #[test]
    fn submit_output_is_optional_on_the_wire() {
        let r: SubmitRequest = serde_json::from_str(r#"{"spec_toml":"seed = 1"}"#).unwrap();
        assert_eq!(r.output, None);
        assert_eq!(serde_json::to_string(&r).unwrap(), r#"{"spec_toml":"seed = 1"}"#);
        let o = SubmitRequest { spec_toml: String::new(), output: Some("/o".into()) };
        assert_eq!(serde_json::from_slice::<SubmitRequest>(&serde_json::to_vec(&o).unwrap()).unwrap(), o);
    }

    #[test]
    fn worker_keys_have_the_documented_shape() {
        assert_eq!(keys::rpc("lab", method::LEASE), "vega/lab/coord/lease");
        assert_eq!(keys::upload("lab", 7, 3), "vega/lab/job/7/upload/00003");
        assert_eq!(keys::progress("lab", 7, 3), "vega/lab/job/7/progress/00003");
        assert_eq!(keys::parse_job_shard(&keys::progress("lab", 7, 3), "progress"), Some((7, 3)));
        assert_eq!(keys::parse_worker("lab", &keys::worker_token("lab", "w-1")), Some("w-1".into()));
    }

    #[test]
    fn reply_json_shape() {
        let r: RpcReply<CancelReply> = RpcReply::Ok(CancelReply { cancelled: true, state: JobState::Cancelled });
        let s = serde_json::to_string(&r).unwrap();
        assert_eq!(s, r#"{"ok":{"cancelled":true,"state":"cancelled"}}"#);
        let e: RpcReply<CancelReply> = RpcReply::Err(RpcError::new("unknown_job", "no job 3"));
        let back: RpcReply<CancelReply> = serde_json::from_str(&serde_json::to_string(&e).unwrap()).unwrap();
        assert_eq!(back, e);
    }
}
