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
    /// Extra arguments of the coordinator (`--zenoh-config ...`).
    coord_args: Vec<String>,
    /// Extra arguments of every worker and client command.
    client_args: Vec<String>,
}

impl Cluster {
    fn new(name: &str) -> Cluster {
        Cluster::with(tmpdir(name), free_endpoint(), Vec::new(), Vec::new())
    }

    fn with(dir: PathBuf, ep: String, coord_args: Vec<String>, client_args: Vec<String>) -> Cluster {
        let mut c = Cluster { dir, ep, coord: None, workers: Vec::new(), spawned: 0, coord_args, client_args };
        c.start_coordinator();
        c
    }

    /// `--connect EP --cluster CLUSTER` plus the client arguments.
    fn net(&self) -> Vec<String> {
        let mut v = vec!["--connect".to_string(), self.ep.clone(), "--cluster".into(), CLUSTER.into()];
        v.extend(self.client_args.iter().cloned());
        v
    }

    /// `vega ARGS... <net>`, which must succeed.
    fn vega_ok(&self, args: &[&str]) -> Output {
        let mut all: Vec<String> = args.iter().map(|a| a.to_string()).collect();
        all.extend(self.net());
        let refs: Vec<&str> = all.iter().map(String::as_str).collect();
        run_ok(&refs)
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
            .args(&self.coord_args)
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
        cmd.arg("worker")
            .args(self.net())
            .args(["--threads", "1"])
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
        let out = self.vega_ok(&["submit", spec.to_str().unwrap(), "--wait", "30"]);
        String::from_utf8_lossy(&out.stdout).trim().parse().expect("submit prints the job id")
    }

    /// `vega status JOB --json`; `None` while the coordinator is unreachable.
    fn status(&self, job: u64) -> Option<Value> {
        let out = Command::new(vega())
            .args(["status", &job.to_string(), "--json", "--wait", "3"])
            .args(self.net())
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

    /// [`Cluster::wait_done`] under a supervisor that restarts a coordinator or worker that exits on its
    /// own, as `deploy/systemd`'s units do (`Restart=always`), at most `max_restarts` times in all. Returns
    /// the finished job and the exits it restarted. (Processes here only exit when killed, so any exit
    /// during the job is a crash; the job must still end `done` with the fault-free digests.)
    fn wait_done_supervised(&mut self, job: u64, max_restarts: usize) -> (Value, Vec<String>) {
        let t0 = Instant::now();
        let mut exits = Vec::new();
        loop {
            if let Some(j) = self.status(job) {
                if j["state"] != "running" {
                    assert_eq!(j["state"], "done", "job {job} (restarts: {exits:?}): {j}\n{}", self.logs());
                    return (j, exits);
                }
            }
            if let Some(st) = self.coord.as_mut().and_then(|p| p.child.try_wait().ok().flatten()) {
                exits.push(format!("coordinator exited ({st})"));
                assert!(exits.len() <= max_restarts, "too many crashes: {exits:?}\n{}", self.logs());
                self.start_coordinator();
            }
            let crashed: Vec<usize> = (0..self.workers.len())
                .filter(|&i| self.workers[i].as_mut().is_some_and(|p| matches!(p.child.try_wait(), Ok(Some(_)))))
                .collect();
            for i in crashed {
                exits.push(format!("worker {i} exited"));
                assert!(exits.len() <= max_restarts, "too many crashes: {exits:?}\n{}", self.logs());
                self.workers[i] = None;
                self.start_worker();
            }
            assert!(t0.elapsed() < JOB_TIMEOUT, "timed out waiting for job {job} (restarts: {exits:?})\n{}", self.logs());
            std::thread::sleep(Duration::from_millis(200));
        }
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
        self.vega_ok(&["pull", &job.to_string(), "--to", to.to_str().unwrap()]);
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
    // The human status renders: every job, and with `--shards` a row per shard.
    let out = c.vega_ok(&["status"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains(&format!("job {job} [done]")), "{text}");
    assert!(text.contains("workers: 2 alive"), "{text}");
    assert!(text.contains(&format!("{FRAMES}/{FRAMES} frames")), "{text}");
    let out = c.vega_ok(&["status", &job.to_string(), "--shards"]);
    let text = String::from_utf8_lossy(&out.stdout);
    let rows = text.lines().filter(|l| l.trim_start().starts_with("shard ") && l.contains("done")).count();
    assert_eq!(rows, reference().len(), "{text}");
    // JSON: the coordinator's reply, with per-shard rows and digests.
    let out = c.vega_ok(&["status", &job.to_string(), "--json"]);
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["jobs"][0]["state"], "done");
    assert_eq!(v["jobs"][0]["frames_done"], FRAMES);
    assert_eq!(v["jobs"][0]["shards"].as_array().unwrap().len(), reference().len());
    assert_eq!(v["workers"].as_array().unwrap().iter().filter(|w| w["alive"] == true).count(), 2);
    // `--watch` on a finished job prints its final table and exits 0 (not a terminal: no bars).
    let out = c.vega_ok(&["status", &job.to_string(), "--watch", "--interval", "0.1"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains(&format!("job {job} [done]")), "{text}");
}

#[test]
fn cluster_status_watch_follows_a_job_to_its_end() {
    let _ = reference();
    let mut c = Cluster::new("watch");
    let job = c.submit();
    // Watching starts before any worker exists (the workers start once it printed its first line); it
    // must follow the job to the end and exit 0.
    let mut cmd = Command::new(vega());
    cmd.args(["status", &job.to_string(), "--watch", "--interval", "0.2"]).args(c.net()).stdin(Stdio::null());
    let mut watch = cmd.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    let stdout = watch.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    let reader = std::thread::spawn(move || {
        use std::io::BufRead;
        for line in std::io::BufReader::new(stdout).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let first = rx.recv_timeout(JOB_TIMEOUT).unwrap_or_else(|_| panic!("the watch printed nothing\n{}", c.logs()));
    assert!(first.starts_with(&format!("job {job} [running]")) && first.contains(&format!("0/{FRAMES} frames")), "{first}");
    c.start_worker();
    c.start_worker();
    let out = wait_output(watch, JOB_TIMEOUT, &c);
    reader.join().unwrap();
    let text: Vec<String> = rx.try_iter().collect();
    let text = text.join("\n");
    assert!(out.status.success(), "watch failed: {text}\n{}", String::from_utf8_lossy(&out.stderr));
    // One line per change, then the final table with the done job.
    assert!(text.contains(&format!("job {job} [done]")), "{text}");
    let j = c.wait_done(job);
    c.check_job(job, &j);

    // A cancelled job ends the watch with a non-zero status naming it.
    let job2 = c.submit();
    let mut cmd = Command::new(vega());
    cmd.args(["status", &job2.to_string(), "--watch", "--interval", "0.1"]).args(c.net()).stdin(Stdio::null());
    let watch = cmd.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    c.vega_ok(&["cancel", &job2.to_string()]);
    let out = wait_output(watch, JOB_TIMEOUT, &c);
    assert!(!out.status.success(), "watching a cancelled job exits non-zero");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&format!("job {job2} was cancelled")), "{err}");
}

/// Waits for a child with a timeout (killing it and failing the test when it runs past).
fn wait_output(mut child: Child, within: Duration, c: &Cluster) -> Output {
    let t0 = Instant::now();
    loop {
        if child.try_wait().unwrap().is_some() {
            return child.wait_with_output().unwrap();
        }
        if t0.elapsed() > within {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            panic!("still running after {within:?}: {}\n{}", String::from_utf8_lossy(&out.stdout), c.logs());
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// `openssl ARGS` in `dir` (arguments separated by spaces).
fn openssl(dir: &Path, args: &str) {
    let out = Command::new("openssl").args(args.split(' ')).current_dir(dir).stdin(Stdio::null()).output().unwrap();
    assert!(out.status.success(), "openssl {args}: {}", String::from_utf8_lossy(&out.stderr));
}

/// A CA and certificates signed by it, made with the `openssl` CLI as in deploy/README.md.
fn make_tls_material(dir: &Path) {
    let ec = "-newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes";
    openssl(dir, &format!("req -x509 {ec} -days 30 -subj /CN=vega-test-ca -keyout ca-key.pem -out ca.pem"));
    for who in ["coordinator", "worker"] {
        openssl(
            dir,
            &format!("req {ec} -subj /CN=vega-{who} -addext subjectAltName=IP:127.0.0.1,DNS:localhost -keyout {who}-key.pem -out {who}.csr"),
        );
        openssl(
            dir,
            &format!("x509 -req -in {who}.csr -CA ca.pem -CAkey ca-key.pem -CAcreateserial -days 30 -copy_extensions copy -out {who}.pem"),
        );
    }
}

#[test]
fn cluster_over_mutual_tls_completes_a_job() {
    if Command::new("openssl").arg("version").stdout(Stdio::null()).stderr(Stdio::null()).status().is_err() {
        assert_ne!(std::env::var("CI").as_deref(), Ok("true"), "the openssl CLI is needed for the TLS test under CI=true");
        eprintln!("skipping: no openssl CLI to make the test certificates");
        return;
    }
    let _ = reference();
    let dir = tmpdir("tls");
    make_tls_material(&dir);
    let p = |f: &str| dir.join(f).to_string_lossy().into_owned();
    let coord_cfg = dir.join("coordinator.json5");
    std::fs::write(
        &coord_cfg,
        format!(
            "{{ transport: {{ link: {{ tls: {{ root_ca_certificate: {:?}, listen_private_key: {:?}, listen_certificate: {:?}, enable_mtls: true }} }} }} }}\n",
            p("ca.pem"),
            p("coordinator-key.pem"),
            p("coordinator.pem")
        ),
    )
    .unwrap();
    let client_cfg = dir.join("client.json5");
    std::fs::write(
        &client_cfg,
        format!(
            "{{ transport: {{ link: {{ tls: {{ root_ca_certificate: {:?}, connect_private_key: {:?}, connect_certificate: {:?}, enable_mtls: true, verify_name_on_connect: true }} }} }} }}\n",
            p("ca.pem"),
            p("worker-key.pem"),
            p("worker.pem")
        ),
    )
    .unwrap();
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let ep = format!("tls/127.0.0.1:{port}");
    let z = |f: &Path| vec!["--zenoh-config".to_string(), f.to_string_lossy().into_owned()];
    let mut c = Cluster::with(dir, ep, z(&coord_cfg), z(&client_cfg));
    c.start_worker();
    let job = c.submit();
    // zenoh-link-tls (1.10) reads and writes one rustls stream from two tasks at once through an
    // `UnsafeCell` (eclipse-zenoh/zenoh#2557, open upstream): once in seven full test runs of 2026-12-20, a process
    // aborts with a corrupt allocation inside rustls. Deployed units restart on exit and the job resumes
    // exactly (tested for the coordinator and workers elsewhere in this file), so the test supervises the
    // same way and still demands a finished job with the fault-free digests; every restart is reported.
    let (j, restarts) = c.wait_done_supervised(job, 3);
    if !restarts.is_empty() {
        eprintln!("TLS cluster: restarted after upstream crashes (zenoh#2557): {restarts:?}");
    }
    c.check_job(job, &j);
    // Without the CA, a client cannot get in: the connection is refused, not silently downgraded.
    let plain = Command::new(vega())
        .args(["status", "--json", "--connect", &c.ep, "--cluster", CLUSTER, "--wait", "2"])
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert!(!plain.status.success(), "a client without the TLS config reached the coordinator");
}

#[test]
fn cluster_up_matches_generate() {
    let reference = reference();
    // both worker layouts: the default perception/planner split over iceoryx2, and all-role workers
    for (roles, logs) in [("split", &["perception", "planner0", "planner1"][..]), ("all", &["w0", "w1"][..])] {
        let dir = tmpdir(&format!("up-{roles}"));
        let spec = dir.join("job.toml");
        std::fs::write(&spec, spec_text(FRAMES, PER_SHARD, SEED)).unwrap();
        let out = dir.join("out");
        run_ok(&[
            "up", "--roles", roles, "--workers", "2", "--threads", "2", "--config", spec.to_str().unwrap(), "--out",
            out.to_str().unwrap(), "--quiet",
        ]);
        assert_eq!(&read_shards(&out), reference, "--roles {roles}");
        let job: Value = serde_json::from_str(&std::fs::read_to_string(out.join("job.json")).unwrap()).unwrap();
        assert_eq!(job["state"], "done");
        assert_eq!(job["frames_requested"], FRAMES);
        assert!(job["timing"]["finished_s"].as_f64().unwrap() >= job["timing"]["submitted_s"].as_f64().unwrap());
        for w in logs {
            let log = std::fs::read_to_string(out.join("logs").join(format!("{w}.log"))).unwrap();
            assert!(log.contains("stopped after"), "worker {w} (--roles {roles}) logged its summary: {log}");
        }
        for s in job["shards"].as_array().unwrap() {
            let name = s["file"].as_str().unwrap();
            assert_eq!(s["blake3"].as_str().unwrap(), ref_digest(name));
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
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
    let out = c.vega_ok(&["status", "--json", "--wait", "30"]);
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["jobs"].as_array().unwrap().len(), 0, "nothing was submitted");
}
