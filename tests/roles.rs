//! Split worker roles with real processes: a coordinator, one `vega worker --role perception` and
//! `vega worker --role planner` processes on one iceoryx2 instance, real SIGKILL. Every job's shards must
//! have the digests `vega generate` gives for the same spec and seed (so no frame is missing or duplicated).
//! Every wait has a timeout.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

const CLUSTER: &str = "roles";
const FRAMES: u64 = 12;
const PER_SHARD: u32 = 4;
const SEED: u64 = 23;
const TIMEOUT: Duration = Duration::from_secs(240);

fn spec_text() -> String {
    format!(
        "source = \"synthetic\"\nframe_start = 0\nframe_end = {FRAMES}\nframes_per_shard = {PER_SHARD}\nseed = {SEED}\n\
         [goals.object]\nmax_goals = 2\n[goals.free_space]\ntotal_goals = 4\n[mppi]\nnum_samples = 256\niterations = 2\n"
    )
}

fn vega(args: &[&str]) -> std::process::Output {
    let out = Command::new(env!("CARGO_BIN_EXE_vega")).args(args).stdin(Stdio::null()).output().unwrap();
    assert!(out.status.success(), "vega {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    out
}

/// file name -> BLAKE3 of `vega generate` of the spec (computed once per test binary).
fn reference() -> &'static BTreeMap<String, String> {
    static REF: std::sync::OnceLock<BTreeMap<String, String>> = std::sync::OnceLock::new();
    REF.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("vega-roles-ref-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("job.toml"), spec_text()).unwrap();
        let (spec, out) = (dir.join("job.toml"), dir.join("out"));
        vega(&["generate", "--config", spec.to_str().unwrap(), "--out", out.to_str().unwrap(), "--quiet"]);
        let job: Value = serde_json::from_str(&std::fs::read_to_string(out.join("job.json")).unwrap()).unwrap();
        let _ = std::fs::remove_dir_all(&dir);
        job["shards"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| (s["file"].as_str().unwrap().to_string(), s["blake3"].as_str().unwrap().to_string()))
            .collect()
    })
}

/// A coordinator and the processes of one host, all logging into `dir/log.txt`.
struct Host {
    dir: PathBuf,
    ep: String,
    instance: String,
    procs: Vec<Child>,
}

impl Host {
    fn new(name: &str) -> Host {
        let dir = std::env::temp_dir().join(format!("vega-roles-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let mut h = Host { dir, ep: format!("tcp/127.0.0.1:{port}"), instance: format!("rt{}-{name}", std::process::id()), procs: vec![] };
        let state = h.dir.join("state");
        h.spawn(&["coordinator", "--listen", &h.ep.clone(), "--cluster", CLUSTER, "--lease-ms", "2000"], &[], Some(&state));
        h
    }

    fn spawn(&mut self, args: &[&str], env: &[(&str, &str)], state: Option<&Path>) -> usize {
        let log = std::fs::OpenOptions::new().create(true).append(true).open(self.dir.join("log.txt")).unwrap();
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_vega"));
        cmd.args(args).stdin(Stdio::null()).stdout(log.try_clone().unwrap()).stderr(log);
        if let Some(s) = state {
            cmd.args(["--transport-lease-ms", "1000", "--max-attempts", "100", "--state"]).arg(s);
        }
        cmd.envs(env.iter().copied());
        self.procs.push(cmd.spawn().unwrap());
        self.procs.len() - 1
    }

    fn perception(&mut self, extra: &[&str]) -> usize {
        let n = self.procs.len();
        let work = self.dir.join(format!("w{n}"));
        let (ep, inst) = (self.ep.clone(), self.instance.clone());
        let mut args = vec!["worker", "--role", "perception", "--connect", &ep, "--cluster", CLUSTER];
        args.extend(["--shm-instance", &inst, "--transport-lease-ms", "1000", "--work-dir", work.to_str().unwrap()]);
        args.extend(extra);
        self.spawn(&args, &[], None)
    }

    fn planner(&mut self, extra: &[&str], env: &[(&str, &str)]) -> usize {
        let inst = self.instance.clone();
        let mut args = vec!["worker", "--role", "planner", "--shm-instance", &inst, "--threads", "1"];
        args.extend(extra);
        self.spawn(&args, env, None)
    }

    fn kill9(&mut self, i: usize) {
        let _ = self.procs[i].kill();
        let _ = self.procs[i].wait();
    }

    fn log(&self) -> String {
        std::fs::read_to_string(self.dir.join("log.txt")).unwrap_or_default()
    }

    fn submit(&self) -> u64 {
        let spec = self.dir.join("job.toml");
        std::fs::write(&spec, spec_text()).unwrap();
        let out = vega(&["submit", spec.to_str().unwrap(), "--connect", &self.ep, "--cluster", CLUSTER, "--wait", "30"]);
        String::from_utf8_lossy(&out.stdout).trim().parse().expect("submit prints the job id")
    }

    fn wait_log(&self, what: &str, count: usize) {
        let t0 = Instant::now();
        while self.log().matches(what).count() < count {
            assert!(t0.elapsed() < TIMEOUT, "no {count}× {what:?} in the log:\n{}", self.log());
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Waits for the job to finish and checks every shard's digest against `vega generate`.
    fn check_done(&self, job: u64) {
        let t0 = Instant::now();
        let j = loop {
            let out = Command::new(env!("CARGO_BIN_EXE_vega"))
                .args(["status", &job.to_string(), "--json", "--connect", &self.ep, "--cluster", CLUSTER, "--wait", "3"])
                .stdin(Stdio::null())
                .output()
                .unwrap();
            if let Ok(v) = serde_json::from_slice::<Value>(&out.stdout)
                && v["jobs"][0]["state"] != "running"
            {
                break v["jobs"][0].clone();
            }
            assert!(t0.elapsed() < TIMEOUT, "job {job} did not finish:\n{}", self.log());
            std::thread::sleep(Duration::from_millis(200));
        };
        assert_eq!(j["state"], "done", "{j}\n{}", self.log());
        let shards = j["shards"].as_array().unwrap();
        assert_eq!(shards.len(), reference().len());
        for s in shards {
            let name = format!("shard-{:05}.mcap", s["index"].as_u64().unwrap());
            assert_eq!(s["digest_hex"].as_str(), Some(reference()[&name].as_str()), "{name}\n{}", self.log());
        }
    }

    fn exit_code(&mut self, i: usize, within: Duration) -> Option<i32> {
        let t0 = Instant::now();
        loop {
            if let Some(st) = self.procs[i].try_wait().unwrap() {
                return st.code();
            }
            assert!(t0.elapsed() < within, "process {i} did not exit:\n{}", self.log());
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Host {
    fn drop(&mut self) {
        for i in 0..self.procs.len() {
            self.kill9(i);
        }
        if std::thread::panicking() {
            eprintln!("roles test files kept in {}", self.dir.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// Frames each planner reported when it stopped.
fn planner_frames(log: &str) -> Vec<u64> {
    log.lines()
        .filter_map(|l| l.strip_prefix("vega planner: stopped after ")?.split(' ').next()?.parse().ok())
        .collect()
}

#[test]
fn roles_one_perception_two_planners_match_generate() {
    let _ = reference();
    let mut h = Host::new("split");
    let p = h.perception(&["--exit-when-idle", "8"]);
    let a = h.planner(&["--exit-when-idle", "3"], &[]);
    let b = h.planner(&["--exit-when-idle", "3"], &[]);
    let job = h.submit();
    h.check_done(job);
    // SIGTERM-free clean exit: perception leaves when idle and says End; the planners then leave too.
    for i in [p, a, b] {
        assert_eq!(h.exit_code(i, Duration::from_secs(60)), Some(0), "{}", h.log());
    }
    let frames = planner_frames(&h.log());
    assert_eq!(frames.len(), 2, "{}", h.log());
    assert_eq!(frames.iter().sum::<u64>(), FRAMES, "every frame planned exactly once: {frames:?}");
    assert!(frames.iter().all(|&n| n > 0), "both planners got frames: {frames:?}");
    // Leases in frame order: every shard after the first had its first frames handed to the planners
    // while the previous shard finished (and was still planned exactly once, above).
    let log = h.log();
    let handed: Vec<u64> = log
        .lines()
        .filter_map(|l| l.split(" frames from planners (").nth(1)?.split(' ').next()?.parse().ok())
        .collect();
    assert_eq!(handed.len() as u64, FRAMES.div_ceil(u64::from(PER_SHARD)), "{log}");
    assert_eq!(handed[0], 0, "{log}");
    assert!(handed[1..].iter().all(|&n| n == vega_worker::split::LOOKAHEAD_FRAMES.min(u64::from(PER_SHARD))), "{log}");
}

#[test]
fn roles_sigkilled_planner_frames_are_redelivered() {
    let _ = reference();
    let mut h = Host::new("kill-planner");
    h.perception(&[]);
    // Planner a holds every frame it takes for 3 s (so it holds frames when it is killed), b is fast.
    let a = h.planner(&[], &[("VEGA_FAULT_PLANNER_ACK_DELAY_MS", "3000")]);
    h.planner(&[], &[]);
    let job = h.submit();
    // kill it while it holds a frame (it logs each frame it holds before acknowledging it)
    h.wait_log("vega planner: fault injection: holding frame", 1);
    h.kill9(a);
    h.check_done(job);
    let log = h.log();
    let redelivered: u64 = log
        .lines()
        .filter_map(|l| l.split(" deliveries, ").nth(1)?.split(' ').next()?.parse().ok())
        .max()
        .unwrap_or(0);
    assert!(redelivered >= 1, "the killed planner's frames were redelivered:\n{log}");
}

#[test]
fn roles_sigkilled_perception_is_replaced_and_the_job_completes() {
    let _ = reference();
    let mut h = Host::new("kill-perception");
    let p = h.perception(&[]);
    h.planner(&[], &[("VEGA_FAULT_PLANNER_ACK_DELAY_MS", "100")]);
    h.planner(&[], &[("VEGA_FAULT_PLANNER_ACK_DELAY_MS", "100")]);
    let job = h.submit();
    h.wait_log("vega perception: shard", 1);
    h.kill9(p);
    // A new perception process on the same instance finds no stale service; the coordinator re-leases.
    h.perception(&[]);
    h.check_done(job);
    h.wait_log("perception for instance", 2);
}
