//! Test and demo helper: a fake perception producer and a fake planner, as separate processes.
//!
//! ```text
//! vega-shm-demo producer --instance I --frames N [--start S] [--width W] [--height H] [--jpeg BYTES]
//!                        [--planners P] [--prefetch K] [--ack-timeout-ms A]
//!                        [--timeout-s T]
//! vega-shm-demo consumer --instance I [--width W] [--height H] [--jpeg BYTES] [--planners P]
//!                        [--prefetch K] [--work-ms M] [--die-after K] [--timeout-s T]
//! ```
//! The consumer regenerates every frame it receives with the same deterministic generator and checks it
//! bit for bit, checks its point map lies in a `/dev/shm` mapping, then prints `done <id> <attempt>`.
//! With `--die-after K` it prints `took <id>` on its K-th frame and then hangs without acking (to be
//! SIGKILLed by a test). Exit codes: 0 done, 2 error or content mismatch, 3 the producer is gone.

use std::io::Write;
use std::process::ExitCode;
use std::time::Duration;

use vega_shm::fake::{compare, fake_frame};
use vega_shm::{FrameConsumer, FrameProducer, ShmConfig, ShmError};

struct Args {
    role: String,
    instance: String,
    frames: u64,
    start: u64,
    width: u32,
    height: u32,
    jpeg: usize,
    planners: usize,
    prefetch: usize,
    work_ms: u64,
    die_after: Option<u64>,
    ack_timeout_ms: Option<u64>,
    timeout: Duration,
}

fn parse() -> Result<Args, String> {
    let mut it = std::env::args().skip(1);
    let role = it.next().ok_or("usage: vega-shm-demo producer|consumer [options]")?;
    let mut a = Args {
        role,
        instance: "demo".into(),
        frames: 10,
        start: 0,
        width: 64,
        height: 48,
        jpeg: 5_000,
        planners: 4,
        prefetch: 2,
        work_ms: 0,
        die_after: None,
        ack_timeout_ms: None,
        timeout: Duration::from_secs(20),
    };
    while let Some(k) = it.next() {
        let v = it.next().ok_or_else(|| format!("{k} needs a value"))?;
        let num = |v: &str| v.parse::<u64>().map_err(|e| format!("{k} {v}: {e}"));
        match k.as_str() {
            "--instance" => a.instance = v,
            "--frames" => a.frames = num(&v)?,
            "--start" => a.start = num(&v)?,
            "--width" => a.width = num(&v)? as u32,
            "--height" => a.height = num(&v)? as u32,
            "--jpeg" => a.jpeg = num(&v)? as usize,
            "--planners" => a.planners = num(&v)? as usize,
            "--prefetch" => a.prefetch = num(&v)? as usize,
            "--work-ms" => a.work_ms = num(&v)?,
            "--die-after" => a.die_after = Some(num(&v)?),
            "--ack-timeout-ms" => a.ack_timeout_ms = Some(num(&v)?),
            "--timeout-s" => a.timeout = Duration::from_secs(num(&v)?),
            _ => return Err(format!("unknown option {k}")),
        }
    }
    Ok(a)
}

fn config(a: &Args) -> ShmConfig {
    let mut cfg = ShmConfig::for_instance(&a.instance);
    cfg.max_width = a.width;
    cfg.max_height = a.height;
    cfg.max_rgb_bytes = a.jpeg.max(a.width as usize * a.height as usize * 3);
    cfg.max_planners = a.planners;
    cfg.prefetch = a.prefetch;
    cfg.ack_timeout = a.ack_timeout_ms.map(Duration::from_millis);
    cfg
}

macro_rules! say {
    ($($t:tt)*) => {{
        let mut out = std::io::stdout().lock();
        let _ = writeln!(out, $($t)*);
        let _ = out.flush();
    }};
}

/// The `/proc/self/maps` path of the mapping holding `addr`, if any.
fn mapping_of(addr: usize) -> Option<String> {
    let maps = std::fs::read_to_string("/proc/self/maps").ok()?;
    maps.lines().find_map(|line| {
        let mut f = line.split_whitespace();
        let (lo, hi) = f.next()?.split_once('-')?;
        let (lo, hi) = (usize::from_str_radix(lo, 16).ok()?, usize::from_str_radix(hi, 16).ok()?);
        (lo <= addr && addr < hi).then(|| f.nth(4).unwrap_or("").to_string())
    })
}

fn producer(a: &Args) -> Result<(), ShmError> {
    let cfg = config(a);
    let mut p = FrameProducer::create(&cfg)?;
    say!("created cleaned={}", p.stats().dead_nodes_cleaned);
    for id in a.start..a.start + a.frames {
        let f = fake_frame(id, a.width, a.height, a.jpeg);
        p.send(f, a.timeout)?;
    }
    let s = p.finish(a.timeout)?;
    say!(
        "finished deliveries={} acked={} redelivered={} failed={:?} cleaned={}",
        s.deliveries, s.acked, s.redelivered, s.failed, s.dead_nodes_cleaned
    );
    Ok(())
}

fn consumer(a: &Args) -> Result<bool, ShmError> {
    let cfg = config(a);
    let mut c = FrameConsumer::connect(&cfg, a.timeout)?;
    say!("ready");
    let mut count = 0u64;
    let mut ok = true;
    while let Some(frame) = c.next(a.timeout)? {
        count += 1;
        let view = frame.view()?;
        let want = fake_frame(view.id(), a.width, a.height, a.jpeg);
        if let Err(diff) = compare(&view, &want) {
            say!("mismatch {} {diff}", view.id());
            ok = false;
        }
        let map = mapping_of(view.points_ptr_range().start).unwrap_or_default();
        if !map.starts_with("/dev/shm/") {
            say!("not-zero-copy {} {map:?}", view.id());
            ok = false;
        }
        if a.die_after == Some(count) {
            say!("took {} {}", view.id(), view.delivery_attempt());
            loop {
                std::thread::sleep(Duration::from_secs(1));
            }
        }
        if a.work_ms > 0 {
            std::thread::sleep(Duration::from_millis(a.work_ms));
        }
        let (id, attempt) = (view.id(), view.delivery_attempt());
        c.ack(frame, a.timeout)?;
        say!("done {id} {attempt}");
    }
    say!("end");
    c.close(a.timeout)?;
    Ok(ok)
}

fn main() -> ExitCode {
    let a = match parse() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("{e}");
            return ExitCode::from(2);
        }
    };
    let r = match a.role.as_str() {
        "producer" => producer(&a).map(|()| true),
        "consumer" => consumer(&a),
        r => {
            eprintln!("unknown role {r}");
            return ExitCode::from(2);
        }
    };
    match r {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(2),
        Err(ShmError::ProducerGone { .. }) => {
            say!("producer-gone");
            ExitCode::from(3)
        }
        Err(e) => {
            say!("error {e}");
            ExitCode::from(2)
        }
    }
}
