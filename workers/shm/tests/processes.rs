//! Multi-process tests: real producer and planner processes (`vega-shm-demo`), SIGKILL fault injection.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

const DEMO: &str = env!("CARGO_BIN_EXE_vega-shm-demo");

struct Proc {
    child: Child,
    lines: Receiver<String>,
    seen: Vec<String>,
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn spawn(args: &[&str]) -> Proc {
    let mut child = Command::new(DEMO)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn vega-shm-demo");
    let out = child.stdout.take().expect("stdout");
    let (tx, rx) = channel();
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    Proc { child, lines: rx, seen: Vec::new() }
}

impl Proc {
    /// Waits for a line starting with `prefix`; returns it.
    fn wait_line(&mut self, prefix: &str, timeout: Duration) -> String {
        let t0 = Instant::now();
        if let Some(l) = self.seen.iter().find(|l| l.starts_with(prefix)) {
            return l.clone();
        }
        loop {
            let left = timeout.checked_sub(t0.elapsed()).unwrap_or_default();
            match self.lines.recv_timeout(left) {
                Ok(l) => {
                    self.seen.push(l.clone());
                    if l.starts_with(prefix) {
                        return l;
                    }
                }
                Err(_) => panic!("no line {prefix:?} within {timeout:?}; seen {:?}", self.seen),
            }
        }
    }

    fn count(&mut self, prefix: &str) -> usize {
        while let Ok(l) = self.lines.try_recv() {
            self.seen.push(l);
        }
        self.seen.iter().filter(|l| l.starts_with(prefix)).count()
    }

    /// Waits for the exit code, then drains the output.
    fn wait_exit(&mut self, timeout: Duration) -> i32 {
        let t0 = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait().expect("try_wait") {
                // The reader thread ends at EOF; collect everything it got.
                while let Ok(l) = self.lines.recv_timeout(Duration::from_secs(2)) {
                    self.seen.push(l);
                }
                return status.code().unwrap_or(-1);
            }
            assert!(t0.elapsed() < timeout, "process did not exit within {timeout:?}; seen {:?}", self.seen);
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Frame ids (and attempts) of the `done` lines.
    fn done(&self) -> Vec<(u64, u32)> {
        self.seen
            .iter()
            .filter_map(|l| {
                let mut f = l.strip_prefix("done ")?.split(' ');
                Some((f.next()?.parse().ok()?, f.next()?.parse().ok()?))
            })
            .collect()
    }
}

fn instance(name: &str) -> String {
    format!("t{}-{name}", std::process::id())
}

const T: Duration = Duration::from_secs(60);

fn ids_sorted(lists: &[&[(u64, u32)]]) -> Vec<u64> {
    let mut ids: Vec<u64> = lists.iter().flat_map(|l| l.iter().map(|&(id, _)| id)).collect();
    ids.sort_unstable();
    ids
}

#[test]
fn two_planners_get_every_frame_exactly_once_bit_exact() {
    let inst = instance("once");
    let n = 24u64;
    let common = ["--instance", &inst, "--width", "640", "--height", "480", "--jpeg", "60000"];
    let frames = n.to_string();
    let mut p = spawn(&[&["producer", "--frames", &frames][..], &common[..]].concat());
    p.wait_line("created", T);
    let mut a = spawn(&[&["consumer", "--work-ms", "20"][..], &common[..]].concat());
    let mut b = spawn(&[&["consumer", "--work-ms", "20"][..], &common[..]].concat());
    assert_eq!(a.wait_exit(T), 0, "planner a: {:?}", a.seen);
    assert_eq!(b.wait_exit(T), 0, "planner b: {:?}", b.seen);
    assert_eq!(p.wait_exit(T), 0, "producer: {:?}", p.seen);
    let (da, db) = (a.done(), b.done());
    assert_eq!(ids_sorted(&[&da, &db]), (0..n).collect::<Vec<_>>(), "a {da:?} b {db:?}");
    assert!(!da.is_empty() && !db.is_empty(), "load is balanced: a {da:?} b {db:?}");
    assert!(da.iter().chain(&db).all(|&(_, attempt)| attempt == 0));
    let fin = p.wait_line("finished", T);
    assert!(fin.contains(&format!("acked={n} ")) && fin.contains("redelivered=0"), "{fin}");
}

#[test]
fn a_killed_planners_frame_is_redelivered_to_the_other() {
    let inst = instance("kill-planner");
    let n = 16u64;
    let frames = n.to_string();
    let mut p = spawn(&["producer", "--instance", &inst, "--frames", &frames]);
    p.wait_line("created", T);
    let mut a = spawn(&["consumer", "--instance", &inst, "--die-after", "2"]);
    let took = a.wait_line("took ", T);
    let held: u64 = took.split(' ').nth(1).and_then(|s| s.parse().ok()).expect("took <id>");
    let mut b = spawn(&["consumer", "--instance", &inst, "--work-ms", "5"]);
    b.wait_line("ready", T);
    a.child.kill().expect("SIGKILL planner a");
    let _ = a.wait_exit(T);
    assert_eq!(b.wait_exit(T), 0, "planner b: {:?}", b.seen);
    assert_eq!(p.wait_exit(T), 0, "producer: {:?}", p.seen);
    let (da, db) = (a.done(), b.done());
    assert_eq!(ids_sorted(&[&da, &db]), (0..n).collect::<Vec<_>>(), "a {da:?} b {db:?}");
    assert!(db.iter().any(|&(id, attempt)| id == held && attempt >= 1), "frame {held} redelivered to b: {db:?}");
    let fin = p.wait_line("finished", T);
    assert!(fin.contains(&format!("acked={n} ")) && !fin.contains("redelivered=0"), "{fin}");
}

#[test]
fn a_killed_producer_is_noticed_and_a_restarted_one_finds_no_stale_service() {
    let inst = instance("kill-producer");
    let mut p = spawn(&["producer", "--instance", &inst, "--frames", "1000000"]);
    p.wait_line("created", T);
    let mut a = spawn(&["consumer", "--instance", &inst, "--work-ms", "5"]);
    let mut b = spawn(&["consumer", "--instance", &inst, "--work-ms", "5"]);
    let t0 = Instant::now();
    while a.count("done") < 3 || b.count("done") < 3 {
        assert!(t0.elapsed() < T, "planners made no progress: {:?} {:?}", a.seen, b.seen);
        std::thread::sleep(Duration::from_millis(10));
    }
    p.child.kill().expect("SIGKILL producer");
    let _ = p.wait_exit(T);
    assert_eq!(a.wait_exit(Duration::from_secs(20)), 3, "planner a: {:?}", a.seen);
    assert_eq!(b.wait_exit(Duration::from_secs(20)), 3, "planner b: {:?}", b.seen);
    assert!(a.count("producer-gone") == 1 && b.count("producer-gone") == 1);

    // A restarted producer serves the same instance; a new planner gets all of its frames.
    let mut p2 = spawn(&["producer", "--instance", &inst, "--frames", "8", "--start", "100"]);
    p2.wait_line("created", T);
    let mut c = spawn(&["consumer", "--instance", &inst]);
    assert_eq!(c.wait_exit(T), 0, "planner c: {:?}", c.seen);
    assert_eq!(p2.wait_exit(T), 0, "producer 2: {:?}", p2.seen);
    assert_eq!(ids_sorted(&[&c.done()]), (100..108).collect::<Vec<_>>());
}

#[test]
fn a_producer_killed_with_nobody_around_leaves_nothing_that_blocks_a_restart() {
    let inst = instance("stale");
    let mut p = spawn(&["producer", "--instance", &inst, "--frames", "5"]);
    p.wait_line("created", T);
    p.child.kill().expect("SIGKILL producer");
    let _ = p.wait_exit(T);
    // Its node, server port and service are still registered; the restart must clean them up.
    let mut p2 = spawn(&["producer", "--instance", &inst, "--frames", "5"]);
    // (`cleaned=` may be 0 here: any iceoryx2 process on the host, e.g. a parallel test, may have
    // cleaned the dead node first. What matters is that the restart can serve the instance.)
    p2.wait_line("created", T);
    let mut c = spawn(&["consumer", "--instance", &inst]);
    assert_eq!(c.wait_exit(T), 0, "planner: {:?}", c.seen);
    assert_eq!(p2.wait_exit(T), 0, "producer 2: {:?}", p2.seen);
    assert_eq!(ids_sorted(&[&c.done()]), (0..5).collect::<Vec<_>>());
}

#[test]
fn repeated_planner_deaths_leak_no_shared_memory_and_poison_frames_are_reported() {
    // 2 planners × prefetch 1 + 1 = 3 response chunks: if a killed planner's chunk were not reclaimed,
    // the fourth death would leave the producer nothing to loan and the last planner would starve.
    let inst = instance("leak");
    let n = 6u64;
    let frames = n.to_string();
    let sizing = ["--instance", &inst, "--planners", "2", "--prefetch", "1"];
    let mut p = spawn(&[&["producer", "--frames", &frames][..], &sizing[..]].concat());
    p.wait_line("created", T);
    let mut taken = Vec::new();
    for _ in 0..4 {
        let mut d = spawn(&[&["consumer", "--die-after", "1"][..], &sizing[..]].concat());
        let took = d.wait_line("took ", T);
        taken.push(took.split(' ').nth(1).and_then(|s| s.parse::<u64>().ok()).expect("took <id>"));
        d.child.kill().expect("SIGKILL planner");
        let _ = d.wait_exit(T);
    }
    let mut c = spawn(&[&["consumer"][..], &sizing[..]].concat());
    assert_eq!(c.wait_exit(T), 0, "last planner: {:?}", c.seen);
    assert_eq!(p.wait_exit(T), 0, "producer: {:?}", p.seen);
    let fin = p.wait_line("finished", T);
    let failed: Vec<u64> = fin
        .split("failed=[")
        .nth(1)
        .and_then(|r| r.split(']').next())
        .map(|l| l.split(", ").filter_map(|x| x.parse().ok()).collect())
        .unwrap_or_default();
    let done = c.done();
    let mut all: Vec<u64> = done.iter().map(|d| d.0).chain(failed.iter().copied()).collect();
    all.sort_unstable();
    assert_eq!(all, (0..n).collect::<Vec<_>>(), "done {done:?} failed {failed:?} ({fin})");
    for id in &taken {
        assert!(failed.contains(id) || done.iter().any(|d| d.0 == *id && d.1 >= 1), "{id} came back: {fin}");
    }
}

#[test]
fn with_an_ack_timeout_a_hung_planners_frame_goes_to_another() {
    // SIGSTOP instead of SIGKILL: the planner stays alive (iceoryx2 sees no dead node), so only the ack
    // timeout can move its frame.
    let inst = instance("hung");
    let mut p = spawn(&["producer", "--instance", &inst, "--frames", "6", "--ack-timeout-ms", "300"]);
    p.wait_line("created", T);
    let mut a = spawn(&["consumer", "--instance", &inst, "--die-after", "1"]);
    let took = a.wait_line("took ", T);
    let held: u64 = took.split(' ').nth(1).and_then(|s| s.parse().ok()).expect("took <id>");
    let stopped = Command::new("kill").args(["-STOP", &a.child.id().to_string()]).status().expect("kill -STOP");
    assert!(stopped.success());
    let mut b = spawn(&["consumer", "--instance", &inst]);
    let t0 = Instant::now();
    while !b.done().iter().any(|&(id, attempt)| id == held && attempt >= 1) {
        assert!(t0.elapsed() < T, "frame {held} never reached b: {:?}", b.seen);
        let _ = b.count("done");
        std::thread::sleep(Duration::from_millis(10));
    }
    // The hung planner is then killed (its node dies): b finishes the run.
    a.child.kill().expect("SIGKILL");
    assert_eq!(b.wait_exit(T), 0, "planner b: {:?}", b.seen);
    assert_eq!(p.wait_exit(T), 0, "producer: {:?}", p.seen);
    assert_eq!(ids_sorted(&[&b.done()]), (0..6).collect::<Vec<_>>());
}
