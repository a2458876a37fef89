//! Shared by the coordinator's integration tests: the worker's real lease loop (compiled in from
//! `workers/worker/src/lease.rs`) and a fake, deterministic shard runner.
#![allow(dead_code)]

#[path = "../../../workers/worker/src/lease.rs"]
pub mod lease;

use lease::{RunError, RunOutput, RunProgress, ShardRunner};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use vega_coordinator::net::NetConfig;
use vega_coordinator::protocol::*;
use vega_proto::spec::{JobSpec, ShardPlan};
use vega_coordinator::Client;

/// Deterministic shard bytes from (seed, frame ids); every 5th frame is "rejected".
pub struct FakeRunner {
    pub frame_delay: Duration,
    /// Bytes per frame (large values make multi-chunk uploads).
    pub frame_bytes: usize,
    pub runs: AtomicU64,
    pub fail_source: bool,
}

impl FakeRunner {
    pub fn new(frame_delay_ms: u64, frame_bytes: usize) -> Arc<Self> {
        Arc::new(FakeRunner { frame_delay: Duration::from_millis(frame_delay_ms), frame_bytes, runs: AtomicU64::new(0), fail_source: false })
    }
}

pub fn fake_bytes(seed: u64, shard: &ShardPlan, frame_bytes: usize) -> Vec<u8> {
    let mut out = Vec::new();
    for f in shard.frame_start..shard.frame_end {
        if f % 5 == 0 {
            continue;
        }
        let mut h = blake3::Hasher::new();
        h.update(&seed.to_le_bytes());
        h.update(&f.to_le_bytes());
        let mut xof = h.finalize_xof();
        let mut buf = vec![0u8; frame_bytes];
        xof.fill(&mut buf);
        out.extend_from_slice(&buf);
    }
    out
}

pub fn expected_digest(seed: u64, shard: &ShardPlan, frame_bytes: usize) -> String {
    blake3::hash(&fake_bytes(seed, shard, frame_bytes)).to_hex().to_string()
}

impl ShardRunner for FakeRunner {
    fn check(&self, spec: &JobSpec) -> Result<(), String> {
        if self.fail_source {
            return Err(format!("source `{}` cannot be opened on this worker", spec.source));
        }
        Ok(())
    }
    fn run(
        &self,
        spec: &JobSpec,
        shard: &ShardPlan,
        out_dir: &Path,
        progress: &(dyn Fn(RunProgress) + Sync),
        cancel: &AtomicBool,
    ) -> Result<RunOutput, RunError> {
        self.runs.fetch_add(1, Ordering::Relaxed);
        let total = shard.frame_end - shard.frame_start;
        let mut rejects = 0;
        for (i, f) in (shard.frame_start..shard.frame_end).enumerate() {
            if cancel.load(Ordering::Relaxed) {
                return Err(RunError::Cancelled);
            }
            std::thread::sleep(self.frame_delay);
            if f % 5 == 0 {
                rejects += 1;
            }
            progress(RunProgress { frames_done: i as u64 + 1, rejects, frames_total: total });
        }
        let bytes = fake_bytes(spec.seed, shard, self.frame_bytes);
        std::fs::create_dir_all(out_dir).map_err(|e| RunError::Failed(e.to_string()))?;
        let path = out_dir.join(shard.file_name());
        let tmp = out_dir.join(format!(".{}.tmp-{}", shard.file_name(), std::process::id()));
        std::fs::write(&tmp, &bytes).and_then(|_| std::fs::rename(&tmp, &path)).map_err(|e| RunError::Failed(e.to_string()))?;
        let mut by_reason = BTreeMap::new();
        if rejects > 0 {
            by_reason.insert("no_floor".to_string(), rejects);
        }
        Ok(RunOutput {
            path,
            digest_hex: blake3::hash(&bytes).to_hex().to_string(),
            bytes: bytes.len() as u64,
            n_frames: total - rejects,
            n_rejects: rejects,
            rejects_by_reason: by_reason,
        })
    }
}

pub fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("vega-coord-e2e-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

pub fn free_endpoint() -> String {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    format!("tcp/127.0.0.1:{}", l.local_addr().unwrap().port())
}


pub fn spec_toml(frames: u64, per_shard: u32, seed: u64) -> String {
    format!("source = \"synthetic\"\nframe_start = 0\nframe_end = {frames}\nframes_per_shard = {per_shard}\nseed = {seed}\n")
}

pub async fn client(ep: &str) -> Client {
    let mut c = Client::connect_ready(&NetConfig::client(ep), "t", Duration::from_secs(20)).await.expect("coordinator reachable");
    c.timeout = Duration::from_secs(5);
    c
}

pub async fn wait_terminal(c: &Client, job: u64, within: Duration) -> JobStatus {
    let t0 = Instant::now();
    loop {
        if let Ok(st) = c.status(Some(job), true).await {
            let j = st.jobs.into_iter().next().unwrap();
            if j.state.is_terminal() {
                return j;
            }
            assert!(t0.elapsed() < within, "job {job} not finished within {within:?}: {j:?}");
        } else {
            assert!(t0.elapsed() < within, "coordinator unreachable for {within:?}");
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

pub fn check_digests(j: &JobStatus, spec: &str, frame_bytes: usize) {
    let spec = JobSpec::from_toml_str(spec).unwrap();
    let plan = spec.plan_shards();
    assert_eq!(j.state, JobState::Done, "{j:?}");
    assert_eq!(j.shards.len(), plan.len());
    let mut kept = 0;
    for (s, p) in j.shards.iter().zip(&plan) {
        assert_eq!(s.state, ShardState::Done);
        assert_eq!((s.frame_start, s.frame_end), (p.frame_start, p.frame_end));
        assert_eq!(s.digest_hex.as_deref(), Some(expected_digest(spec.seed, p, frame_bytes).as_str()), "shard {}", s.index);
        kept += s.frame_end - s.frame_start;
    }
    assert_eq!(kept, spec.n_frames());
    assert_eq!(j.frames_kept + j.rejects, spec.n_frames(), "every frame is kept or rejected exactly once");
}

