//! Fault injection with real processes: a coordinator process and worker processes (this test binary
//! re-executed in a "role", running the real coordinator and the real lease loop around the fake runner),
//! real Zenoh on loopback, real SIGKILL / SIGSTOP. After every fault the job completes and every shard's
//! digest equals the fault-free one (the fake runner's bytes are a pure function of seed and frame ids).

mod common;

use common::lease::{self, LeaseConfig};
use common::*;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use vega_coordinator::net::NetConfig;
use vega_coordinator::protocol::*;
use vega_coordinator::{Coordinator, CoordinatorConfig};

const ROLE: &str = "VEGA_FAULT_TEST_ROLE";
const LEASE_MS: u64 = 1500;
const TRANSPORT_LEASE_MS: u64 = 1000;

/// Entry point of the child processes; a no-op in the normal test run.
#[test]
fn child_entry() {
    let Ok(role) = std::env::var(ROLE) else { return };
    let env = |k: &str| std::env::var(k).unwrap_or_else(|_| panic!("{k} unset"));
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    rt.block_on(async move {
        let stop = async {
            let mut t = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).unwrap();
            t.recv().await;
        };
        match role.as_str() {
            "coordinator" => {
                let mut net = NetConfig::router(&env("EP"));
                net.transport_lease_ms = Some(TRANSPORT_LEASE_MS);
                let cfg = CoordinatorConfig {
                    cluster: "f".into(),
                    state_dir: PathBuf::from(env("STATE")),
                    net,
                    lease_ms: LEASE_MS,
                    max_attempts: 1000,
                };
                let c = Coordinator::start(cfg).await.unwrap();
                c.serve_until(stop).await.unwrap();
            }
            "worker" => {
                let (tx, rx) = tokio::sync::watch::channel(false);
                tokio::spawn(async move {
                    stop.await;
                    let _ = tx.send(true);
                });
                let cfg = LeaseConfig {
                    connect: vec![env("EP")],
                    cluster: "f".into(),
                    worker_id: env("WORKER_ID"),
                    work_dir: PathBuf::from(env("WORK")),
                    transport_lease_ms: Some(TRANSPORT_LEASE_MS),
                    zenoh_config: None,
                    max_shards: None,
                    exit_when_idle: None,
                };
                let runner = FakeRunner::new(env("FRAME_MS").parse().unwrap(), env("FRAME_BYTES").parse().unwrap());
                lease::run_lease_loop(cfg, runner, rx).await.unwrap();
            }
            other => panic!("unknown role {other}"),
        }
    });
}

struct Proc {
    child: Child,
}

impl Proc {
    fn signal(&self, sig: &str) {
        let _ = Command::new("kill").arg(format!("-{sig}")).arg(self.child.id().to_string()).stderr(Stdio::null()).status();
    }
    fn kill9(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            self.signal("CONT");
        }
        self.kill9();
    }
}

fn spawn(role: &str, envs: &[(&str, String)], log: &Path) -> Proc {
    let exe = std::env::current_exe().unwrap();
    let log = std::fs::OpenOptions::new().create(true).append(true).open(log).unwrap();
    let mut cmd = Command::new(exe);
    cmd.args(["child_entry", "--exact", "--nocapture", "--test-threads=1"])
        .env(ROLE, role)
        .stdin(Stdio::null())
        .stdout(log.try_clone().unwrap())
        .stderr(log);
    for (k, v) in envs {
        cmd.env(k, v);
    }
    Proc { child: cmd.spawn().unwrap() }
}

struct Cluster {
    dir: PathBuf,
    ep: String,
    coord: Option<Proc>,
    workers: Vec<Option<Proc>>,
    frame_ms: u64,
    frame_bytes: usize,
    upload_pause_ms: Option<u64>,
    spawned: usize,
}

impl Cluster {
    fn new(name: &str, frame_ms: u64, frame_bytes: usize) -> Cluster {
        let dir = tmpdir(&format!("faults-{name}"));
        let mut c = Cluster { dir, ep: free_endpoint(), coord: None, workers: Vec::new(), frame_ms, frame_bytes, upload_pause_ms: None, spawned: 0 };
        c.start_coordinator();
        c
    }
    fn log(&self) -> PathBuf {
        self.dir.join("log.txt")
    }
    fn start_coordinator(&mut self) {
        let state = self.dir.join("state").to_string_lossy().into_owned();
        self.coord = Some(spawn("coordinator", &[("EP", self.ep.clone()), ("STATE", state)], &self.log()));
    }
    fn start_worker(&mut self) -> usize {
        let i = self.spawned;
        self.spawned += 1;
        let mut envs = vec![
            ("EP", self.ep.clone()),
            ("WORKER_ID", format!("fw{i}-{}", std::process::id())),
            ("WORK", self.dir.join(format!("w{i}")).to_string_lossy().into_owned()),
            ("FRAME_MS", self.frame_ms.to_string()),
            ("FRAME_BYTES", self.frame_bytes.to_string()),
        ];
        if let Some(p) = self.upload_pause_ms {
            envs.push(("VEGA_FAULT_UPLOAD_PAUSE_MS", p.to_string()));
        }
        let p = spawn("worker", &envs, &self.log());
        self.workers.push(Some(p));
        self.workers.len() - 1
    }
    fn uploads(&self) -> Vec<PathBuf> {
        std::fs::read_dir(self.dir.join("state/uploads")).map(|r| r.flatten().map(|e| e.path()).collect()).unwrap_or_default()
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        self.workers.clear();
        self.coord = None;
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.dir);
        } else {
            eprintln!("logs kept in {}", self.log().display());
        }
    }
}

/// splitmix64: seeded, reproducible fault times.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn range(&mut self, lo: u64, hi: u64) -> u64 {
        lo + self.next() % (hi - lo)
    }
}

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap()
}

const FC: &str = "f";

async fn fclient(ep: &str) -> vega_coordinator::Client {
    let mut c = vega_coordinator::Client::connect_ready(&NetConfig::client(ep), FC, Duration::from_secs(30)).await.unwrap();
    c.timeout = Duration::from_secs(5);
    c
}

async fn fwait(c: &vega_coordinator::Client, job: u64, within: Duration) -> JobStatus {
    let t0 = Instant::now();
    loop {
        if let Ok(mut st) = c.status(Some(job), true).await {
            let j = st.jobs.remove(0);
            if j.state.is_terminal() {
                return j;
            }
        }
        assert!(t0.elapsed() < within, "job {job} not finished within {within:?}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[test]
fn sigkill_workers_at_random_points() {
    let mut cl = Cluster::new("kill", 40, 2048);
    for _ in 0..3 {
        cl.start_worker();
    }
    let mut rng = Rng(0x5eed_0001);
    let spec = spec_toml(30, 3, 21);
    rt().block_on(async {
        let c = fclient(&cl.ep).await;
        let mut kills = 0;
        let mut jobs = Vec::new();
        while kills < 20 {
            let job = c.submit(&spec).await.unwrap().job_id;
            jobs.push(job);
            loop {
                tokio::time::sleep(Duration::from_millis(rng.range(50, 700))).await;
                let st = c.status(Some(job), false).await.unwrap();
                if st.jobs[0].state.is_terminal() || kills >= 20 {
                    break;
                }
                let alive: Vec<usize> = (0..cl.workers.len()).filter(|i| cl.workers[*i].is_some()).collect();
                let victim = alive[(rng.next() % alive.len() as u64) as usize];
                cl.workers[victim].take().unwrap().kill9();
                kills += 1;
                cl.start_worker();
            }
        }
        for job in jobs {
            let j = fwait(&c, job, Duration::from_secs(60)).await;
            check_digests(&j, &spec, 2048);
        }
        c.close().await;
    });
}

#[test]
fn sigstopped_worker_loses_its_lease_and_its_late_completion_is_ignored() {
    let mut cl = Cluster::new("stop", 150, 1024);
    let w0 = cl.start_worker();
    let spec = spec_toml(8, 4, 5);
    rt().block_on(async {
        let c = fclient(&cl.ep).await;
        let job = c.submit(&spec).await.unwrap().job_id;
        // Wait until the worker is inside a shard, then freeze it past its lease.
        let t0 = Instant::now();
        loop {
            let st = c.status(Some(job), true).await.unwrap();
            if st.jobs[0].shards.iter().any(|s| s.state == ShardState::Leased && s.frames_done >= 1) {
                break;
            }
            assert!(t0.elapsed() < Duration::from_secs(20));
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        cl.workers[w0].as_ref().unwrap().signal("STOP");
        tokio::time::sleep(Duration::from_millis(LEASE_MS + TRANSPORT_LEASE_MS + 500)).await;
        let st = c.status(Some(job), true).await.unwrap();
        assert_eq!(st.jobs[0].shards_leased, 0, "the frozen worker's lease is gone: {:?}", st.jobs[0].shards);
        cl.start_worker();
        let j = fwait(&c, job, Duration::from_secs(30)).await;
        check_digests(&j, &spec, 1024);
        // Thaw it: it may finish its shard late; the coordinator ignores that, nothing changes.
        cl.workers[w0].as_ref().unwrap().signal("CONT");
        tokio::time::sleep(Duration::from_millis(1500)).await;
        let j2 = c.status(Some(job), true).await.unwrap().jobs.remove(0);
        assert_eq!(j2.state, JobState::Done);
        for (a, b) in j.shards.iter().zip(&j2.shards) {
            assert_eq!(a.digest_hex, b.digest_hex);
        }
        c.close().await;
    });
}

#[test]
fn sigkilled_coordinator_restarts_and_resumes() {
    let mut cl = Cluster::new("coord", 40, 4096);
    for _ in 0..2 {
        cl.start_worker();
    }
    let mut rng = Rng(0x5eed_0002);
    let spec = spec_toml(36, 3, 9);
    rt().block_on(async {
        let job = {
            let c = fclient(&cl.ep).await;
            let job = c.submit(&spec).await.unwrap().job_id;
            c.close().await;
            job
        };
        for _ in 0..3 {
            tokio::time::sleep(Duration::from_millis(rng.range(100, 900))).await;
            cl.coord.take().unwrap().kill9();
            tokio::time::sleep(Duration::from_millis(rng.range(50, 500))).await;
            cl.start_coordinator();
        }
        let c = fclient(&cl.ep).await;
        let j = fwait(&c, job, Duration::from_secs(60)).await;
        check_digests(&j, &spec, 4096);
        c.close().await;
    });
}

#[test]
fn worker_killed_during_upload() {
    // 3 frames x 500 KiB = 1.5 MB shards: two chunks, with a pause after each.
    let mut cl = Cluster::new("upload", 10, 500 * 1024);
    cl.upload_pause_ms = Some(800);
    let w0 = cl.start_worker();
    let spec = spec_toml(8, 4, 13);
    rt().block_on(async {
        let c = fclient(&cl.ep).await;
        let job = c.submit(&spec).await.unwrap().job_id;
        let t0 = Instant::now();
        while cl.uploads().is_empty() {
            assert!(t0.elapsed() < Duration::from_secs(20), "no upload started");
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        cl.workers[w0].take().unwrap().kill9();
        cl.upload_pause_ms = None;
        cl.start_worker();
        let j = fwait(&c, job, Duration::from_secs(30)).await;
        check_digests(&j, &spec, 500 * 1024);
        let pulled = cl.dir.join("pulled");
        let s = c.pull_job(job, &pulled, |_, _| {}).await.unwrap();
        assert_eq!(s.fetched, 2);
        c.close().await;
    });
    // No partial upload is left behind.
    let t0 = Instant::now();
    while !cl.uploads().is_empty() {
        assert!(t0.elapsed() < Duration::from_secs(5), "stale uploads: {:?}", cl.uploads());
        std::thread::sleep(Duration::from_millis(50));
    }
}
