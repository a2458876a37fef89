//! Cluster tests with real processes: `vega coordinator` and `vega worker` processes of the built binary,
//! real Zenoh on loopback, real SIGKILL / SIGSTOP, and the real pipeline on a tiny job. After every fault
//! the job completes and every shard is byte-identical to `vega generate` of the same spec and seed (so no
//! frame is missing or duplicated). Every wait has a timeout; fault times come from a seeded generator.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use serde_json::Value;

const CLUSTER: &str = "t";
const LEASE_MS: u64 = 2000;
const TRANSPORT_LEASE_MS: u64 = 1000;
/// Whole-job timeout (generous: the test binary may share 2 cores with other tests).
const JOB_TIMEOUT: Duration = Duration::from_secs(180);

/// A tiny job: synthetic frames, small MPPI, few goals.
fn spec_text(frames: u64, per_shard: u32, seed: u64) -> String {
    format!(
        "source = \"synthetic\"\nframe_start = 0\nframe_end = {frames}\nframes_per_shard = {per_shard}\nseed = {seed}\n\
         [goals.object]\nmax_goals = 2\n[goals.free_space]\ntotal_goals = 4\n[mppi]\nnum_samples = 256\niterations = 2\n"
    )
}

const FRAMES: u64 = 12;
const PER_SHARD: u32 = 2;
const SEED: u64 = 17;

fn vega() -> &'static str {
    env!("CARGO_BIN_EXE_vega")
}

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("vega-cluster-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn free_endpoint() -> String {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    format!("tcp/127.0.0.1:{}", l.local_addr().unwrap().port())
}

fn run_ok(args: &[&str]) -> Output {
    let out = Command::new(vega()).args(args).stdin(Stdio::null()).output().unwrap();
    assert!(
        out.status.success(),
        "vega {args:?} failed: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// `vega generate` of the test spec, once per test binary: shard file name -> bytes.
fn reference() -> &'static BTreeMap<String, Vec<u8>> {
    &reference_full().0
}

/// The BLAKE3 digest `vega generate` recorded for a shard file.
fn ref_digest(name: &str) -> &'static str {
    reference_full().1[name].as_str()
}

fn reference_full() -> &'static (BTreeMap<String, Vec<u8>>, BTreeMap<String, String>) {
    static REF: OnceLock<(BTreeMap<String, Vec<u8>>, BTreeMap<String, String>)> = OnceLock::new();
    REF.get_or_init(|| {
        let dir = tmpdir("reference");
        let spec = dir.join("job.toml");
        std::fs::write(&spec, spec_text(FRAMES, PER_SHARD, SEED)).unwrap();
        let out = dir.join("out");
        run_ok(&["generate", "--config", spec.to_str().unwrap(), "--out", out.to_str().unwrap(), "--quiet", "--threads", "1"]);
        let shards = read_shards(&out);
        assert_eq!(shards.len(), (FRAMES as usize).div_ceil(PER_SHARD as usize));
        let job: Value = serde_json::from_str(&std::fs::read_to_string(out.join("job.json")).unwrap()).unwrap();
        let digests: BTreeMap<String, String> = job["shards"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| (s["file"].as_str().unwrap().to_string(), s["blake3"].as_str().unwrap().to_string()))
            .collect();
        assert_eq!(digests.len(), shards.len());
        let _ = std::fs::remove_dir_all(&dir);
        (shards, digests)
    })
}

fn read_shards(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut m = BTreeMap::new();
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if name.starts_with("shard-") && name.ends_with(".mcap") {
            m.insert(name, std::fs::read(e.path()).unwrap());
        }
    }
    m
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

/// A coordinator and workers, each a `vega` process, logging into one file.
struct Cluster {
    dir: PathBuf,
    ep: String,
    coord: Option<Proc>,
    workers: Vec<Option<Proc>>,
    spawned: usize,
}

impl Cluster {
    fn new(name: &str) -> Cluster {
        let dir = tmpdir(name);
        let mut c = Cluster { dir, ep: free_endpoint(), coord: None, workers: Vec::new(), spawned: 0 };
        c.start_coordinator();
        c
    }

    fn log(&self) -> std::fs::File {
        std::fs::OpenOptions::new().create(true).append(true).open(self.dir.join("log.txt")).unwrap()
    }

    fn start_coordinator(&mut self) {
        let log = self.log();
        let child = Command::new(vega())
            .args(["coordinator", "--listen", &self.ep, "--cluster", CLUSTER])
            .args(["--lease-ms", &LEASE_MS.to_string(), "--transport-lease-ms", &TRANSPORT_LEASE_MS.to_string()])
            .args(["--max-attempts", "100"])
            .arg("--state")
            .arg(self.dir.join("state"))
            .stdin(Stdio::null())
            .stdout(log.try_clone().unwrap())
            .stderr(log)
            .spawn()
            .unwrap();
        self.coord = Some(Proc { child });
    }

    fn start_worker_with(&mut self, env: &[(&str, &str)]) -> usize {
        let i = self.spawned;
        self.spawned += 1;
        let log = self.log();
        let mut cmd = Command::new(vega());
        cmd.args(["worker", "--connect", &self.ep, "--cluster", CLUSTER, "--threads", "1"])
            .args(["--transport-lease-ms", &TRANSPORT_LEASE_MS.to_string()])
            .args(["--id", &format!("tw{i}-{}", std::process::id())])
            .arg("--work-dir")
            .arg(self.dir.join(format!("w{i}")))
            .stdin(Stdio::null())
            .stdout(log.try_clone().unwrap())
            .stderr(log);
        for (k, v) in env {
            cmd.env(k, v);
        }
        self.workers.push(Some(Proc { child: cmd.spawn().unwrap() }));
        self.workers.len() - 1
    }

    fn start_worker(&mut self) -> usize {
        self.start_worker_with(&[])
    }

    fn submit(&self) -> u64 {
        let spec = self.dir.join("job.toml");
        std::fs::write(&spec, spec_text(FRAMES, PER_SHARD, SEED)).unwrap();
        let out = run_ok(&["submit", spec.to_str().unwrap(), "--connect", &self.ep, "--cluster", CLUSTER, "--wait", "30"]);
        String::from_utf8_lossy(&out.stdout).trim().parse().expect("submit prints the job id")
    }

    /// `vega status JOB --json`; `None` while the coordinator is unreachable.
    fn status(&self, job: u64) -> Option<Value> {
        let out = Command::new(vega())
            .args(["status", &job.to_string(), "--json", "--connect", &self.ep, "--cluster", CLUSTER, "--wait", "3"])
            .stdin(Stdio::null())
            .output()
            .ok()?;
        if !out.status.success() {
            return None;
        }
        let v: Value = serde_json::from_slice(&out.stdout).ok()?;
        Some(v["jobs"][0].clone())
    }

    fn wait_until(&self, job: u64, what: &str, pred: impl Fn(&Value) -> bool) -> Value {
        let t0 = Instant::now();
        loop {
            if let Some(j) = self.status(job) {
                if pred(&j) {
                    return j;
                }
                if j["state"] != "running" && what != "terminal" {
                    panic!("job {job} ended ({}) while waiting for {what}: {j}\n{}", j["state"], self.logs());
                }
            }
            assert!(t0.elapsed() < JOB_TIMEOUT, "timed out waiting for {what} of job {job}\n{}", self.logs());
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    fn wait_done(&self, job: u64) -> Value {
        let j = self.wait_until(job, "terminal", |j| j["state"] != "running");
        assert_eq!(j["state"], "done", "job {job}: {j}\n{}", self.logs());
        j
    }

    fn logs(&self) -> String {
        std::fs::read_to_string(self.dir.join("log.txt")).unwrap_or_default()
    }

    /// Every shard's digest equals the reference; pulled bytes are identical; every frame accounted once.
    fn check_job(&self, job: u64, j: &Value) {
        let reference = reference();
        let shards = j["shards"].as_array().unwrap();
        assert_eq!(shards.len(), reference.len());
        for s in shards {
            let name = format!("shard-{:05}.mcap", s["index"].as_u64().unwrap());
            assert_eq!(s["state"], "done");
            assert_eq!(s["digest_hex"].as_str().unwrap(), ref_digest(&name), "job {job} {name}");
        }
        assert_eq!(j["frames_kept"].as_u64().unwrap() + j["rejects"].as_u64().unwrap(), FRAMES);
        let to = self.dir.join(format!("pulled-{job}"));
        run_ok(&["pull", &job.to_string(), "--to", to.to_str().unwrap(), "--connect", &self.ep, "--cluster", CLUSTER]);
        let pulled = read_shards(&to);
        assert_eq!(&pulled, reference, "pulled shards of job {job} are byte-identical to `vega generate`");
    }

    fn uploads(&self) -> usize {
        std::fs::read_dir(self.dir.join("state/uploads")).map(|r| r.count()).unwrap_or(0)
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        self.workers.clear();
        self.coord = None;
        if std::thread::panicking() {
            eprintln!("cluster test files kept in {}", self.dir.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// splitmix64 for reproducible fault times.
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

#[test]
fn cluster_two_workers_match_generate() {
    let _ = reference();
    let mut c = Cluster::new("two");
    c.start_worker();
    c.start_worker();
    let job = c.submit();
    let j = c.wait_done(job);
    c.check_job(job, &j);
    // The human status renders.
    let out = run_ok(&["status", "--connect", &c.ep, "--cluster", CLUSTER]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains(&format!("job {job} [done]")), "{text}");
}

#[test]
fn cluster_up_matches_generate() {
    let reference = reference();
    let dir = tmpdir("up");
    let spec = dir.join("job.toml");
    std::fs::write(&spec, spec_text(FRAMES, PER_SHARD, SEED)).unwrap();
    let out = dir.join("out");
    run_ok(&["up", "--workers", "2", "--threads", "2", "--config", spec.to_str().unwrap(), "--out", out.to_str().unwrap(), "--quiet"]);
    assert_eq!(&read_shards(&out), reference);
    let job: Value = serde_json::from_str(&std::fs::read_to_string(out.join("job.json")).unwrap()).unwrap();
    assert_eq!(job["state"], "done");
    assert_eq!(job["frames_requested"], FRAMES);
    for s in job["shards"].as_array().unwrap() {
        let name = s["file"].as_str().unwrap();
        assert_eq!(s["blake3"].as_str().unwrap(), ref_digest(name));
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn cluster_sigkill_workers_at_random_points() {
    let _ = reference();
    let mut c = Cluster::new("kill");
    for _ in 0..2 {
        c.start_worker();
    }
    let mut rng = Rng(0x0c1a_5e7e);
    let mut kills = 0;
    let mut jobs = Vec::new();
    while kills < 20 {
        let job = c.submit();
        jobs.push(job);
        loop {
            std::thread::sleep(Duration::from_millis(rng.range(100, 1200)));
            let finished = c.status(job).is_some_and(|j| j["state"] != "running");
            if finished || kills >= 20 {
                break;
            }
            let alive: Vec<usize> = (0..c.workers.len()).filter(|i| c.workers[*i].is_some()).collect();
            let victim = alive[(rng.next() % alive.len() as u64) as usize];
            c.workers[victim].take().unwrap().kill9();
            kills += 1;
            c.start_worker();
        }
    }
    for job in jobs {
        let j = c.wait_done(job);
        c.check_job(job, &j);
    }
}

#[test]
fn cluster_sigstopped_worker_is_replaced_and_its_late_completion_ignored() {
    let _ = reference();
    let mut c = Cluster::new("stop");
    let w0 = c.start_worker();
    let job = c.submit();
    c.wait_until(job, "a leased shard", |j| j["shards_leased"].as_u64() >= Some(1));
    c.workers[w0].as_ref().unwrap().signal("STOP");
    std::thread::sleep(Duration::from_millis(LEASE_MS + TRANSPORT_LEASE_MS + 500));
    let j = c.status(job).unwrap();
    assert_eq!(j["shards_leased"], 0, "the stopped worker lost its lease: {j}");
    c.start_worker();
    let j = c.wait_done(job);
    c.workers[w0].as_ref().unwrap().signal("CONT");
    std::thread::sleep(Duration::from_millis(2000));
    let j2 = c.status(job).unwrap();
    assert_eq!(j2["state"], "done");
    let digests = |j: &Value| -> Vec<Value> { j["shards"].as_array().unwrap().iter().map(|s| s["digest_hex"].clone()).collect() };
    assert_eq!(digests(&j), digests(&j2), "the late completion changed nothing");
    c.check_job(job, &j2);
}

#[test]
fn cluster_sigkilled_coordinator_restarts_and_resumes() {
    let _ = reference();
    let mut c = Cluster::new("coord");
    c.start_worker();
    c.start_worker();
    let job = c.submit();
    let mut rng = Rng(0xc0_0d);
    for _ in 0..2 {
        std::thread::sleep(Duration::from_millis(rng.range(300, 1500)));
        c.coord.take().unwrap().kill9();
        std::thread::sleep(Duration::from_millis(rng.range(100, 800)));
        c.start_coordinator();
    }
    let j = c.wait_done(job);
    c.check_job(job, &j);
}

#[test]
fn cluster_worker_killed_during_upload() {
    let _ = reference();
    let mut c = Cluster::new("upload");
    let w0 = c.start_worker_with(&[("VEGA_FAULT_UPLOAD_PAUSE_MS", "1500")]);
    let job = c.submit();
    let t0 = Instant::now();
    while c.uploads() == 0 {
        assert!(t0.elapsed() < JOB_TIMEOUT, "no upload started\n{}", c.logs());
        std::thread::sleep(Duration::from_millis(10));
    }
    c.workers[w0].take().unwrap().kill9();
    c.start_worker();
    let j = c.wait_done(job);
    c.check_job(job, &j);
    assert_eq!(c.uploads(), 0, "partial uploads are cleaned up");
}

#[test]
fn cluster_bad_specs_are_rejected_naming_the_field() {
    let c = Cluster::new("bad");
    for (text, field) in [
        ("frame_endd = 3\n", "frame_endd"),
        ("frame_start = 10\nframe_end = 5\n", "frame_end"),
        ("[mppi]\nnum_samples = 0\n", "mppi.num_samples"),
        ("source = \"rgbd:/no/such/dir/manifest.toml\"\n", "source"),
    ] {
        let spec = c.dir.join("bad.toml");
        std::fs::write(&spec, text).unwrap();
        let out = Command::new(vega())
            .args(["submit", spec.to_str().unwrap(), "--connect", &c.ep, "--cluster", CLUSTER, "--wait", "10"])
            .stdin(Stdio::null())
            .output()
            .unwrap();
        assert!(!out.status.success(), "{text:?} was accepted");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(field), "{text:?}: the error names `{field}`: {err}");
    }
    let out = run_ok(&["status", "--json", "--connect", &c.ep, "--cluster", CLUSTER, "--wait", "30"]);
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["jobs"].as_array().unwrap().len(), 0, "nothing was submitted");
}
