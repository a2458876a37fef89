//! In-process end-to-end tests: a real coordinator (Zenoh router on loopback, redb state) and real worker
//! lease loops (the very `workers/worker/src/lease.rs`, compiled in here so this crate need not depend on
//! vega-worker) around a fake, deterministic shard runner.

mod common;

use common::lease::{self, LeaseConfig, ShardRunner};
use common::*;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use vega_coordinator::net::NetConfig;
use vega_coordinator::protocol::*;
use vega_coordinator::{Coordinator, CoordinatorConfig, CoordinatorError, PullOutcome};
use vega_proto::spec::JobSpec;

fn coord_cfg(ep: &str, dir: &Path, lease_ms: u64, max_attempts: u32) -> CoordinatorConfig {
    let mut net = NetConfig::router(ep);
    net.transport_lease_ms = Some(1000);
    CoordinatorConfig { cluster: "t".into(), state_dir: dir.to_path_buf(), net, lease_ms, max_attempts }
}

struct Workers {
    stop: tokio::sync::watch::Sender<bool>,
    handles: Vec<tokio::task::JoinHandle<Result<lease::LeaseStats, lease::LeaseError>>>,
}

fn spawn_workers(ep: &str, n: usize, runner: Arc<dyn ShardRunner>, work: &Path) -> Workers {
    let (stop, rx) = tokio::sync::watch::channel(false);
    let handles = (0..n)
        .map(|i| {
            let cfg = LeaseConfig {
                connect: vec![ep.to_string()],
                cluster: "t".into(),
                worker_id: format!("w{i}-{}", std::process::id()),
                work_dir: work.join(format!("w{i}")),
                transport_lease_ms: Some(1000),
                zenoh_config: None,
                max_shards: None,
                exit_when_idle: None,
            };
            tokio::spawn(lease::run_lease_loop(cfg, runner.clone(), rx.clone()))
        })
        .collect();
    Workers { stop, handles }
}

impl Workers {
    async fn stop(self) -> Vec<lease::LeaseStats> {
        let _ = self.stop.send(true);
        let mut out = Vec::new();
        for h in self.handles {
            out.push(tokio::time::timeout(Duration::from_secs(20), h).await.expect("worker stops").unwrap().unwrap());
        }
        out
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn two_workers_finish_a_job_and_pulls_match() {
    let dir = tmpdir("two");
    let ep = free_endpoint();
    let coord = Coordinator::start(coord_cfg(&ep, &dir.join("state"), 2000, 3)).await.unwrap();
    // 3 frames × 400 KiB per shard → multi-chunk uploads.
    let runner = FakeRunner::new(5, 400 * 1024);
    let workers = spawn_workers(&ep, 2, runner.clone(), &dir.join("work"));
    let c = client(&ep).await;
    let spec = spec_toml(16, 4, 7);
    let sub = c.submit(&spec).await.unwrap();
    assert_eq!(sub.n_shards, 4);
    let j = wait_terminal(&c, sub.job_id, Duration::from_secs(60)).await;
    check_digests(&j, &spec, 400 * 1024);
    assert_eq!(j.rejects_by_reason.get("no_floor"), Some(&4));
    // Pull, then pull again: the second pass skips everything.
    let out = dir.join("pulled");
    let s1 = c.pull_job(sub.job_id, &out, |_, _| {}).await.unwrap();
    assert_eq!(s1.fetched, 4);
    let s2 = c.pull_job(sub.job_id, &out, |_, _| {}).await.unwrap();
    assert_eq!((s2.fetched, s2.skipped), (0, 4));
    let spec_p = JobSpec::from_toml_str(&spec).unwrap();
    for p in spec_p.plan_shards() {
        let got = std::fs::read(out.join(p.file_name())).unwrap();
        assert_eq!(got, fake_bytes(7, &p, 400 * 1024));
    }
    // An interrupted pull (a partial temp file) resumes and ends with the right bytes.
    let p0 = spec_p.plan_shards()[0];
    std::fs::remove_file(out.join(p0.file_name())).unwrap();
    let full = fake_bytes(7, &p0, 400 * 1024);
    std::fs::write(out.join(format!(".{}.part", p0.file_name())), &full[..(1 << 20) + 10]).unwrap();
    let o = c.pull_shard(sub.job_id, 0, &j.shards[0].digest_hex.clone().unwrap(), &out).await.unwrap();
    assert!(matches!(o, PullOutcome::Fetched { resumed_from, .. } if resumed_from == 1 << 20), "{o:?}");
    assert_eq!(std::fs::read(out.join(p0.file_name())).unwrap(), full);
    let stats = workers.stop().await;
    assert_eq!(stats.iter().map(|s| s.accepted).sum::<u64>(), 4);
    c.close().await;
    coord.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn bad_specs_are_rejected_naming_the_field() {
    let dir = tmpdir("bad");
    let ep = free_endpoint();
    let coord = Coordinator::start(coord_cfg(&ep, &dir.join("state"), 2000, 3)).await.unwrap();
    let c = client(&ep).await;
    for (spec, field) in [
        ("frame_endd = 3\n", "frame_endd"),
        ("frame_start = 10\nframe_end = 5\n", "frame_end"),
        ("frames_per_shard = 0\n", "frames_per_shard"),
        ("source = \"rgbd:/no/such/manifest.toml\"\n", "source"),
        ("output = \"relative/dir\"\n", "output"),
    ] {
        match c.submit(spec).await {
            Err(CoordinatorError::Rpc(e)) => {
                assert_eq!(e.code, "bad_spec");
                assert!(e.message.contains(field), "{spec:?}: {e}");
            }
            other => panic!("{spec:?} accepted: {other:?}"),
        }
    }
    assert!(c.status(None, false).await.unwrap().jobs.is_empty());
    assert!(matches!(c.cancel(42).await, Err(CoordinatorError::Rpc(e)) if e.code == "unknown_job"));
    c.close().await;
    coord.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn expired_lease_is_retried_and_late_completion_is_ignored() {
    let dir = tmpdir("late");
    let ep = free_endpoint();
    let coord = Coordinator::start(coord_cfg(&ep, &dir.join("state"), 600, 3)).await.unwrap();
    let c = client(&ep).await;
    let spec = spec_toml(4, 4, 3);
    let sub = c.submit(&spec).await.unwrap();
    // A "stopped" worker: takes the lease and goes silent.
    let g: LeaseReply = c.rpc(method::LEASE, &LeaseRequest { worker: "ghost".into(), protocol: PROTOCOL_VERSION }).await.unwrap();
    let g = g.grant.unwrap();
    tokio::time::sleep(Duration::from_millis(900)).await;
    let st = c.status(Some(sub.job_id), true).await.unwrap();
    assert_eq!(st.jobs[0].shards[0].state, ShardState::Pending, "the silent lease expired");
    assert!(st.jobs[0].shards[0].last_error.as_deref().unwrap().contains("lease expired"));
    let renew = RenewRequest { worker: "ghost".into(), lease_id: g.lease_id, job_id: sub.job_id, shard: 0, frames_done: 1, rejects: 0, frames_total: 4, frames_per_s: 1.0 };
    let r: RenewReply = c.rpc(method::RENEW, &renew).await.unwrap();
    assert!(!r.valid);
    // A real worker finishes it.
    let workers = spawn_workers(&ep, 1, FakeRunner::new(1, 64), &dir.join("work"));
    let j = wait_terminal(&c, sub.job_id, Duration::from_secs(30)).await;
    check_digests(&j, &spec, 64);
    assert_eq!(j.shards[0].attempts, 2);
    // The ghost comes back and delivers: ignored (same digest), the accepted bytes stay.
    let shard = JobSpec::from_toml_str(&spec).unwrap().plan_shards()[0];
    let bytes = fake_bytes(3, &shard, 64);
    let mk = |digest: String| CompleteRequest {
        worker: "ghost".into(),
        lease_id: g.lease_id,
        job_id: sub.job_id,
        shard: 0,
        digest_hex: digest,
        bytes: bytes.len() as u64,
        n_frames: 3,
        n_rejects: 1,
        rejects_by_reason: BTreeMap::new(),
        shared_path: None,
    };
    let r: CompleteReply = c.rpc(method::COMPLETE, &mk(blake3::hash(&bytes).to_hex().to_string())).await.unwrap();
    assert_eq!(r.outcome, CompleteOutcome::Duplicate { digest_match: true });
    let r: CompleteReply = c.rpc(method::COMPLETE, &mk("00".repeat(32))).await.unwrap();
    assert_eq!(r.outcome, CompleteOutcome::Duplicate { digest_match: false });
    let j2 = c.status(Some(sub.job_id), true).await.unwrap().jobs.remove(0);
    assert_eq!(j2.shards[0].digest_hex, j.shards[0].digest_hex);
    workers.stop().await;
    c.close().await;
    coord.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn source_error_fails_the_shard_with_it_after_the_attempts_cap() {
    let dir = tmpdir("srcerr");
    let ep = free_endpoint();
    let coord = Coordinator::start(coord_cfg(&ep, &dir.join("state"), 2000, 2)).await.unwrap();
    let runner = Arc::new(FakeRunner { frame_delay: Duration::ZERO, frame_bytes: 8, runs: AtomicU64::new(0), fail_source: true });
    let workers = spawn_workers(&ep, 1, runner.clone(), &dir.join("work"));
    let c = client(&ep).await;
    let sub = c.submit(&spec_toml(8, 4, 1)).await.unwrap();
    let j = wait_terminal(&c, sub.job_id, Duration::from_secs(30)).await;
    assert_eq!(j.state, JobState::Failed);
    assert_eq!(j.failed.len(), 2);
    for (_, e) in &j.failed {
        assert!(e.contains("cannot be opened"), "{e}");
    }
    assert!(j.shards.iter().all(|s| s.attempts == 2));
    assert_eq!(runner.runs.load(Ordering::Relaxed), 0);
    workers.stop().await;
    c.close().await;
    coord.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn coordinator_restart_resumes_the_job() {
    let dir = tmpdir("restart");
    let ep = free_endpoint();
    let state = dir.join("state");
    let coord = Coordinator::start(coord_cfg(&ep, &state, 1500, 5)).await.unwrap();
    let workers = spawn_workers(&ep, 2, FakeRunner::new(60, 1024), &dir.join("work"));
    let spec = spec_toml(24, 3, 11);
    let job = {
        let c = client(&ep).await;
        let sub = c.submit(&spec).await.unwrap();
        // Let some shards finish.
        let t0 = Instant::now();
        loop {
            let j = c.status(Some(sub.job_id), false).await.unwrap().jobs.remove(0);
            if j.shards_done >= 2 {
                break;
            }
            assert!(t0.elapsed() < Duration::from_secs(30));
            tokio::time::sleep(Duration::from_millis(30)).await;
        }
        c.close().await;
        sub.job_id
    };
    coord.stop().await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let coord = Coordinator::start(coord_cfg(&ep, &state, 1500, 5)).await.unwrap();
    let c = client(&ep).await;
    let j = wait_terminal(&c, job, Duration::from_secs(60)).await;
    check_digests(&j, &spec, 1024);
    workers.stop().await;
    c.close().await;
    coord.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn priorities_cancel_and_shared_output() {
    let dir = tmpdir("prio");
    let ep = free_endpoint();
    let coord = Coordinator::start(coord_cfg(&ep, &dir.join("state"), 2000, 3)).await.unwrap();
    let c = client(&ep).await;
    let low = c.submit(&spec_toml(8, 4, 1)).await.unwrap().job_id;
    let shared = dir.join("shared");
    let high_spec = format!("{}priority = 5\noutput = \"{}\"\n", spec_toml(8, 4, 2), shared.display());
    let high = c.submit(&high_spec).await.unwrap().job_id;
    let doomed = c.submit(&format!("{}priority = -1\n", spec_toml(8, 4, 3))).await.unwrap().job_id;
    let cr = c.cancel(doomed).await.unwrap();
    assert!(cr.cancelled);
    // The first lease goes to the high-priority job.
    let g: LeaseReply = c.rpc(method::LEASE, &LeaseRequest { worker: "probe".into(), protocol: PROTOCOL_VERSION }).await.unwrap();
    assert_eq!(g.grant.as_ref().unwrap().job_id, high);
    assert!(g.grant.as_ref().unwrap().output.is_some());
    let f = FailRequest { worker: "probe".into(), lease_id: g.grant.unwrap().lease_id, job_id: high, shard: 0, error: "probe".into() };
    let _: FailReply = c.rpc(method::FAIL, &f).await.unwrap();
    let workers = spawn_workers(&ep, 1, FakeRunner::new(1, 32), &dir.join("work"));
    let jh = wait_terminal(&c, high, Duration::from_secs(30)).await;
    check_digests(&jh, &high_spec, 32);
    assert!(shared.join("shard-00000.mcap").exists(), "shared-output shards are written in place");
    let jl = wait_terminal(&c, low, Duration::from_secs(30)).await;
    check_digests(&jl, &spec_toml(8, 4, 1), 32);
    // Pulls work for shared-output jobs too.
    let s = c.pull_job(high, &dir.join("pulled"), |_, _| {}).await.unwrap();
    assert_eq!(s.fetched, 2);
    let st = c.status(Some(doomed), true).await.unwrap();
    assert_eq!(st.jobs[0].state, JobState::Cancelled);
    assert!(st.jobs[0].shards.iter().all(|s| s.state == ShardState::Cancelled));
    workers.stop().await;
    c.close().await;
    coord.stop().await.unwrap();
}


#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn submit_to_writes_in_place_and_progress_publications_refresh_status() {
    let dir = tmpdir("submit-to");
    let ep = free_endpoint();
    // A long lease: renewals (every 20 s) cannot be what refreshes the status below.
    let coord = Coordinator::start(coord_cfg(&ep, &dir.join("state"), 60_000, 3)).await.unwrap();
    let c = client(&ep).await;
    let shared = dir.join("out");
    std::fs::create_dir_all(&shared).unwrap();
    let spec = spec_toml(12, 12, 5);
    let sub = c.submit_to(&spec, &shared).await.unwrap();
    let st = c.status(Some(sub.job_id), false).await.unwrap();
    assert_eq!(st.jobs[0].output.as_deref(), Some(shared.to_str().unwrap()));
    assert!(!st.jobs[0].spec_toml.contains("output"), "the output override stays out of the spec");
    let workers = spawn_workers(&ep, 1, FakeRunner::new(300, 16), &dir.join("work"));
    let t0 = Instant::now();
    loop {
        let j = c.status(Some(sub.job_id), true).await.unwrap().jobs.remove(0);
        assert!(j.state == JobState::Running, "the job ended before any progress was seen: {j:?}");
        if j.shards_leased == 1 && j.frames_done > 0 {
            assert!(j.shards[0].frames_done > 0 && j.frames_per_s > 0.0, "{j:?}");
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(30), "no progress publication reached the status: {j:?}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let j = wait_terminal(&c, sub.job_id, Duration::from_secs(60)).await;
    check_digests(&j, &spec, 16);
    assert!(shared.join("shard-00000.mcap").exists(), "written straight into the output directory");
    assert!(!dir.join("state/shards").join(format!("job-{}", sub.job_id)).exists(), "nothing was uploaded");
    let names: Vec<String> = std::fs::read_dir(&shared).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert_eq!(names, ["shard-00000.mcap"], "no temporary folder is left behind");
    workers.stop().await;
    c.close().await;
    coord.stop().await.unwrap();
}
