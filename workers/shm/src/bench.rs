//! `bench_handoff`: the per-frame cost of handing a 640×480 frame to a planner through iceoryx2, next to
//! an in-process copy of the same bytes.

use std::time::{Duration, Instant};

use crate::fake::{FAKE_JPEG_BYTES, fake_frame};
use crate::layout::FrameView;
use crate::transport::{FrameConsumer, FrameProducer, ShmConfig};
use crate::ShmError;

/// What to measure.
#[derive(Clone, Debug, PartialEq)]
pub struct HandoffBenchParams {
    pub width: u32,
    pub height: u32,
    pub jpeg_bytes: usize,
    /// Measured frames per mode (after `warmup`).
    pub frames: usize,
    pub warmup: usize,
    /// iceoryx2 instance name; must be unused on this host.
    pub instance: String,
    /// Bound on every wait.
    pub timeout: Duration,
}

impl Default for HandoffBenchParams {
    fn default() -> Self {
        Self {
            width: 640,
            height: 480,
            jpeg_bytes: FAKE_JPEG_BYTES,
            frames: 200,
            warmup: 10,
            instance: format!("bench-{}", std::process::id()),
            timeout: Duration::from_secs(30),
        }
    }
}

/// Timings in microseconds (rough: wall clock on whatever else the machine runs).
#[derive(Clone, Debug, PartialEq)]
pub struct HandoffReport {
    pub width: u32,
    pub height: u32,
    pub payload_bytes: usize,
    pub frames: usize,
    /// In-process baseline: encode the frame into a reused `Vec<u8>` and view it (one copy of the bytes).
    pub copy_mean_us: f64,
    pub copy_p50_us: f64,
    /// iceoryx2, lock-step (one frame at a time): `send` → planner views it in shared memory → ack seen
    /// by the producer. Includes the producer's copy into the segment and both sides' poll wake-ups.
    pub shm_roundtrip_mean_us: f64,
    pub shm_roundtrip_p50_us: f64,
    pub shm_roundtrip_p99_us: f64,
    /// iceoryx2, pipelined (prefetch 2): wall time per frame in steady state.
    pub shm_pipelined_us_per_frame: f64,
    /// Every frame's point map borrowed the received shared-memory payload (no copy on the planner side).
    pub planner_zero_copy: bool,
    pub planner_frames_checked: u64,
}

impl HandoffReport {
    /// One JSON object (no serde dependency in this crate).
    pub fn to_json(&self) -> String {
        format!(
            concat!(
                "{{\"width\":{},\"height\":{},\"payload_bytes\":{},\"frames\":{},",
                "\"copy_mean_us\":{:.3},\"copy_p50_us\":{:.3},",
                "\"shm_roundtrip_mean_us\":{:.3},\"shm_roundtrip_p50_us\":{:.3},\"shm_roundtrip_p99_us\":{:.3},",
                "\"shm_pipelined_us_per_frame\":{:.3},\"planner_zero_copy\":{},\"planner_frames_checked\":{}}}"
            ),
            self.width,
            self.height,
            self.payload_bytes,
            self.frames,
            self.copy_mean_us,
            self.copy_p50_us,
            self.shm_roundtrip_mean_us,
            self.shm_roundtrip_p50_us,
            self.shm_roundtrip_p99_us,
            self.shm_pipelined_us_per_frame,
            self.planner_zero_copy,
            self.planner_frames_checked
        )
    }
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn summary(mut us: Vec<f64>) -> (f64, f64, f64) {
    us.sort_by(f64::total_cmp);
    let mean = us.iter().sum::<f64>() / us.len().max(1) as f64;
    (mean, percentile(&us, 0.5), percentile(&us, 0.99))
}

/// The planner thread: views each frame in place, checks the point map borrows the payload, acks.
fn planner(cfg: ShmConfig, timeout: Duration) -> Result<(bool, u64), ShmError> {
    let mut consumer = FrameConsumer::connect(&cfg, timeout)?;
    let mut zero_copy = true;
    let mut checked = 0u64;
    while let Some(frame) = consumer.next(timeout)? {
        {
            let bytes = frame.bytes().as_ptr_range();
            let view = frame.view()?;
            let pm = view.point_map();
            let pts = view.points_ptr_range();
            zero_copy &= bytes.start as usize <= pts.start && pts.end <= bytes.end as usize;
            // Touch the map at both ends, as a planner reading it would.
            let first = pm.points().first().copied().unwrap_or_default();
            let last = pm.points().last().copied().unwrap_or_default();
            std::hint::black_box((first, last, pm.len()));
            checked += 1;
        }
        consumer.ack(frame, timeout)?;
    }
    consumer.close(timeout)?;
    Ok((zero_copy, checked))
}

/// Measures the in-process copy, the lock-step iceoryx2 round trip and the pipelined iceoryx2 rate.
pub fn bench_handoff(p: &HandoffBenchParams) -> Result<HandoffReport, ShmError> {
    let template = fake_frame(0, p.width, p.height, p.jpeg_bytes);
    let n = p.frames.max(1);

    // In-process copy of the same bytes.
    let mut buf = Vec::new();
    let mut copy_us = Vec::with_capacity(n);
    let mut payload_bytes = 0;
    for i in 0..(p.warmup + n) {
        let t = Instant::now();
        payload_bytes = template.parts().encode_to_vec(&mut buf)?;
        let view = FrameView::parse(&buf)?;
        std::hint::black_box(view.point_map().len());
        if i >= p.warmup {
            copy_us.push(t.elapsed().as_secs_f64() * 1e6);
        }
    }
    let (copy_mean_us, copy_p50_us, _) = summary(copy_us);

    let mut cfg = ShmConfig::for_instance(&p.instance);
    cfg.max_width = p.width;
    cfg.max_height = p.height;
    cfg.max_rgb_bytes = p.jpeg_bytes.max(p.width as usize * p.height as usize * 3);
    cfg.max_planners = 1;

    let mut results = Vec::new();
    for (mode, prefetch) in [("lockstep", 1usize), ("pipelined", 2usize)] {
        let mut cfg = cfg.clone();
        cfg.instance = format!("{}-{mode}", p.instance);
        cfg.prefetch = prefetch;
        let mut producer = FrameProducer::create(&cfg)?;
        let (pc, timeout) = (cfg.clone(), p.timeout);
        let handle = std::thread::spawn(move || planner(pc, timeout));
        let mut samples = Vec::with_capacity(n);
        let next_frame = |producer: &mut FrameProducer, id: u64| {
            let mut f = producer.recycle().unwrap_or_else(|| template.clone());
            f.id = id;
            f
        };
        let t_all = Instant::now();
        let mut t_steady = t_all;
        for i in 0..(p.warmup + n) {
            if i == p.warmup {
                t_steady = Instant::now();
            }
            let f = next_frame(&mut producer, i as u64);
            let t = Instant::now();
            producer.send(f, p.timeout)?;
            if prefetch == 1 {
                producer.wait_idle(p.timeout)?;
                if i >= p.warmup {
                    samples.push(t.elapsed().as_secs_f64() * 1e6);
                }
            }
        }
        producer.wait_idle(p.timeout)?;
        let steady = t_steady.elapsed().as_secs_f64() * 1e6 / n as f64;
        producer.finish(p.timeout)?;
        let planner = handle.join().map_err(|_| ShmError::Config("planner thread panicked".into()))??;
        results.push((samples, steady, planner));
    }
    let (lock, pipe) = (results.remove(0), results.remove(0));
    let (rt_mean, rt_p50, rt_p99) = summary(lock.0);
    Ok(HandoffReport {
        width: p.width,
        height: p.height,
        payload_bytes,
        frames: n,
        copy_mean_us,
        copy_p50_us,
        shm_roundtrip_mean_us: rt_mean,
        shm_roundtrip_p50_us: rt_p50,
        shm_roundtrip_p99_us: rt_p99,
        shm_pipelined_us_per_frame: pipe.1,
        planner_zero_copy: lock.2.0 && pipe.2.0,
        planner_frames_checked: lock.2.1 + pipe.2.1,
    })
}
