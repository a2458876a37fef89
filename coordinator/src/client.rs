//! The client side of the protocol: RPCs to the coordinator and shard pulls, for the CLI (`vega submit`,
//! `status`, `pull`, `cancel`, `up`) and for tests.

use crate::net::{self, NetConfig};
use crate::protocol::*;
use crate::CoordinatorError;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Default time a single RPC waits for its reply.
pub const DEFAULT_RPC_TIMEOUT: Duration = Duration::from_secs(10);

/// A connection to a coordinator.
pub struct Client {
    session: zenoh::Session,
    cluster: String,
    /// Time one RPC waits for its reply.
    pub timeout: Duration,
}

/// What [`Client::pull_shard`] did.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum PullOutcome {
    /// The destination already held a file with the recorded digest.
    Skipped { path: PathBuf },
    /// Fetched `bytes` bytes (`resumed_from` > 0 when an interrupted pull was resumed).
    Fetched { path: PathBuf, bytes: u64, resumed_from: u64 },
}

/// Result of pulling a whole job.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct PullSummary {
    pub fetched: u32,
    pub skipped: u32,
    pub bytes: u64,
    /// Shards not done yet (pending or leased) when the pull looked.
    pub not_ready: u32,
    /// Shards that failed for good.
    pub failed: u32,
}

fn blake3_file(path: &Path) -> std::io::Result<(String, u64)> {
    let mut f = std::fs::File::open(path)?;
    let mut h = blake3::Hasher::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut n_total = 0u64;
    loop {
        let n = f.read(&mut buf)?;
        if n == 0 {
            break;
        }
        n_total += n as u64;
        h.update(&buf[..n]);
    }
    Ok((h.finalize().to_hex().to_string(), n_total))
}

fn io(ctx: impl std::fmt::Display) -> impl FnOnce(std::io::Error) -> CoordinatorError {
    move |e| CoordinatorError::Io(format!("{ctx}: {e}"))
}

impl Client {
    /// Opens a client session (`net` should be [`NetConfig::client`]) for `cluster`.
    pub async fn connect(net: &NetConfig, cluster: &str) -> Result<Client, CoordinatorError> {
        let session = net::open(net).await?;
        Ok(Client { session, cluster: cluster.to_string(), timeout: DEFAULT_RPC_TIMEOUT })
    }

    /// Connects, retrying until a coordinator answers `ping` or `within` has passed.
    pub async fn connect_ready(net: &NetConfig, cluster: &str, within: Duration) -> Result<Client, CoordinatorError> {
        let t0 = Instant::now();
        let mut last;
        loop {
            match Client::connect(net, cluster).await {
                Ok(c) => match c.wait_ready(within.saturating_sub(t0.elapsed())).await {
                    Ok(_) => return Ok(c),
                    Err(e) => {
                        c.close().await;
                        last = e;
                    }
                },
                Err(e) => last = e,
            }
            if t0.elapsed() >= within {
                return Err(CoordinatorError::Timeout(format!("no coordinator answered within {within:?}: {last}")));
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
    }

    /// Wraps an existing session.
    pub fn with_session(session: zenoh::Session, cluster: &str) -> Client {
        Client { session, cluster: cluster.to_string(), timeout: DEFAULT_RPC_TIMEOUT }
    }

    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    pub fn cluster(&self) -> &str {
        &self.cluster
    }

    pub async fn close(self) {
        let _ = self.session.close().await;
    }

    /// One query, one reply: the reply's payload, or the error reply as [`RpcError`].
    async fn query(&self, key: String, payload: Vec<u8>) -> Result<Vec<u8>, CoordinatorError> {
        let replies = self
            .session
            .get(&key)
            .payload(payload)
            .timeout(self.timeout)
            .await
            .map_err(|e| CoordinatorError::Zenoh(format!("get {key}: {e}")))?;
        match replies.recv_async().await {
            Ok(reply) => match reply.result() {
                Ok(sample) => Ok(sample.payload().to_bytes().into_owned()),
                Err(err) => {
                    let bytes = err.payload().to_bytes();
                    match serde_json::from_slice::<RpcError>(&bytes) {
                        Ok(e) => Err(CoordinatorError::Rpc(e)),
                        Err(_) => Err(CoordinatorError::Zenoh(format!("{key}: {}", String::from_utf8_lossy(&bytes)))),
                    }
                }
            },
            Err(_) => Err(CoordinatorError::Timeout(format!("no reply on {key} within {:?}", self.timeout))),
        }
    }

    /// A JSON RPC.
    pub async fn rpc<Q: serde::Serialize, R: for<'de> serde::Deserialize<'de>>(&self, method: &str, req: &Q) -> Result<R, CoordinatorError> {
        let body = serde_json::to_vec(req).map_err(|e| CoordinatorError::Protocol(e.to_string()))?;
        let bytes = self.query(keys::rpc(&self.cluster, method), body).await?;
        match serde_json::from_slice::<RpcReply<R>>(&bytes) {
            Ok(RpcReply::Ok(r)) => Ok(r),
            Ok(RpcReply::Err(e)) => Err(CoordinatorError::Rpc(e)),
            Err(e) => Err(CoordinatorError::Protocol(format!("reply to {method}: {e}"))),
        }
    }

    pub async fn ping(&self) -> Result<PingReply, CoordinatorError> {
        self.rpc(method::PING, &()).await
    }

    /// Pings until the coordinator answers or `within` has passed.
    pub async fn wait_ready(&self, within: Duration) -> Result<PingReply, CoordinatorError> {
        let t0 = Instant::now();
        loop {
            let saved = self.timeout;
            let r = {
                let c = Client { session: self.session.clone(), cluster: self.cluster.clone(), timeout: saved.min(Duration::from_secs(2)) };
                c.ping().await
            };
            match r {
                Ok(p) => {
                    if p.protocol != PROTOCOL_VERSION {
                        return Err(CoordinatorError::Protocol(format!(
                            "coordinator speaks protocol {}, this client {}",
                            p.protocol, PROTOCOL_VERSION
                        )));
                    }
                    return Ok(p);
                }
                Err(e) if t0.elapsed() >= within => return Err(e),
                Err(_) => tokio::time::sleep(Duration::from_millis(100)).await,
            }
        }
    }

    pub async fn submit(&self, spec_toml: &str) -> Result<SubmitReply, CoordinatorError> {
        self.rpc(method::SUBMIT, &SubmitRequest { spec_toml: spec_toml.to_string(), output: None }).await
    }

    /// Submits a job whose workers write their shards into `output` (an absolute directory that they and
    /// the coordinator share) instead of uploading them.
    pub async fn submit_to(&self, spec_toml: &str, output: &Path) -> Result<SubmitReply, CoordinatorError> {
        let output = Some(output.to_string_lossy().into_owned());
        self.rpc(method::SUBMIT, &SubmitRequest { spec_toml: spec_toml.to_string(), output }).await
    }

    pub async fn status(&self, job: Option<u64>, shards: bool) -> Result<StatusReply, CoordinatorError> {
        self.rpc(method::STATUS, &StatusRequest { job, shards }).await
    }

    pub async fn cancel(&self, job: u64) -> Result<CancelReply, CoordinatorError> {
        self.rpc(method::CANCEL, &CancelRequest { job }).await
    }

    /// Fetches one finished shard into `dir/shard-NNNNN.mcap`: skipped when the file there already has
    /// `digest_hex`; otherwise pulled in 1 MiB chunks (each checked) into `dir/.shard-NNNNN.mcap.part`
    /// (resuming an interrupted pull), checked whole, fsynced and renamed into place.
    pub async fn pull_shard(&self, job: u64, shard: u32, digest_hex: &str, dir: &Path) -> Result<PullOutcome, CoordinatorError> {
        std::fs::create_dir_all(dir).map_err(io(format!("create {}", dir.display())))?;
        let name = format!("shard-{shard:05}.mcap");
        let dest = dir.join(&name);
        if dest.exists() {
            if let Ok((d, _)) = blake3_file(&dest) {
                if d == digest_hex {
                    return Ok(PullOutcome::Skipped { path: dest });
                }
            }
        }
        let part = dir.join(format!(".{name}.part"));
        for attempt in 0..2 {
            let mut offset = match std::fs::metadata(&part) {
                Ok(m) if attempt == 0 => m.len() / CHUNK_SIZE as u64 * CHUNK_SIZE as u64,
                _ => 0,
            };
            let resumed_from = offset;
            let mut f = std::fs::OpenOptions::new()
                .create(true)
                .write(true)
                .truncate(false)
                .open(&part)
                .map_err(io(format!("open {}", part.display())))?;
            f.set_len(offset).map_err(io(format!("truncate {}", part.display())))?;
            use std::io::Seek;
            f.seek(std::io::SeekFrom::Start(offset)).map_err(io("seek"))?;
            let key = keys::shard(&self.cluster, job, shard);
            let total = loop {
                let req = serde_json::to_vec(&PullRequest { offset, len: CHUNK_SIZE as u64 }).unwrap_or_default();
                let frame = self.query(key.clone(), req).await?;
                let (h, bytes): (PullHeader, &[u8]) = decode_frame(&frame).map_err(CoordinatorError::Protocol)?;
                if h.digest_hex != digest_hex {
                    return Err(CoordinatorError::Digest(format!(
                        "job {job} shard {shard}: coordinator serves digest {}, status said {digest_hex}",
                        h.digest_hex
                    )));
                }
                if h.offset != offset {
                    return Err(CoordinatorError::Protocol(format!("asked offset {offset}, got {}", h.offset)));
                }
                let got = blake3::hash(bytes).to_hex().to_string();
                if got != h.chunk_blake3 {
                    return Err(CoordinatorError::Digest(format!("job {job} shard {shard} chunk at {offset}")));
                }
                f.write_all(bytes).map_err(io(format!("write {}", part.display())))?;
                offset += bytes.len() as u64;
                if offset >= h.total_bytes || bytes.is_empty() {
                    break h.total_bytes;
                }
            };
            f.sync_all().map_err(io(format!("fsync {}", part.display())))?;
            drop(f);
            let (d, n) = blake3_file(&part).map_err(io(format!("hash {}", part.display())))?;
            if d == digest_hex && n == total {
                std::fs::rename(&part, &dest).map_err(io(format!("rename to {}", dest.display())))?;
                std::fs::File::open(dir).and_then(|d| d.sync_all()).map_err(io(format!("fsync {}", dir.display())))?;
                return Ok(PullOutcome::Fetched { path: dest, bytes: total, resumed_from });
            }
            // A stale or corrupt partial file: start over once from zero.
            let _ = std::fs::remove_file(&part);
        }
        Err(CoordinatorError::Digest(format!("job {job} shard {shard}: pulled bytes do not match {digest_hex}")))
    }

    /// Pulls every shard of `job` that is done now. Call again (or use `follow`) while the job runs.
    pub async fn pull_job(
        &self,
        job: u64,
        dir: &Path,
        mut on_shard: impl FnMut(u32, &PullOutcome),
    ) -> Result<PullSummary, CoordinatorError> {
        let st = self.status(Some(job), true).await?;
        let j = st.jobs.into_iter().next().ok_or_else(|| CoordinatorError::Rpc(RpcError::new("unknown_job", format!("no job {job}"))))?;
        let mut sum = PullSummary::default();
        for s in &j.shards {
            match s.state {
                ShardState::Done => {
                    let digest = s.digest_hex.clone().unwrap_or_default();
                    let o = self.pull_shard(job, s.index, &digest, dir).await?;
                    match &o {
                        PullOutcome::Skipped { .. } => sum.skipped += 1,
                        PullOutcome::Fetched { bytes, .. } => {
                            sum.fetched += 1;
                            sum.bytes += bytes;
                        }
                    }
                    on_shard(s.index, &o);
                }
                ShardState::Pending | ShardState::Leased => sum.not_ready += 1,
                ShardState::Failed => sum.failed += 1,
                ShardState::Cancelled => {}
            }
        }
        Ok(sum)
    }
}
