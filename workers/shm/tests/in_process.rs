//! Layout and transport tests inside one process (planner on a thread).

use std::time::Duration;

use vega_shm::fake::{compare, fake_frame};
use vega_shm::layout::{self, FrameView, HEADER_BYTES, SECTION_ALIGN};
use vega_shm::{FrameConsumer, FrameProducer, HandoffBenchParams, ShmConfig, ShmError, bench_handoff};

const T: Duration = Duration::from_secs(30);

fn instance(name: &str) -> String {
    format!("u{}-{name}", std::process::id())
}

#[test]
fn layout_round_trips_bit_exact_with_aligned_sections() {
    let f = fake_frame(7, 640, 480, 60_000);
    let mut buf = Vec::new();
    let n = f.parts().encode_to_vec(&mut buf).unwrap();
    assert_eq!(n, buf.len());
    assert_eq!(n % SECTION_ALIGN, 0);
    let view = FrameView::parse(&buf).unwrap();
    compare(&view, &f).unwrap();
    let h = view.header();
    for off in [h.points_offset, h.mask_offset, h.rgb_offset, h.detections_offset] {
        assert_eq!(off as usize % SECTION_ALIGN, 0);
    }
    assert_eq!(view.point_map().len(), 640 * 480);
    assert_eq!(view.jpeg().map(<[u8]>::len), Some(60_000));
    assert_eq!(view.detections().count(), (7 % 5 + 1) as usize);
    assert_eq!(view.detections_owned()[0].0, f.detections[0].0);
    assert!(n <= ShmConfig::default().max_payload_bytes());
}

#[test]
fn corrupt_payloads_are_typed_errors_not_panics() {
    let f = fake_frame(3, 32, 24, 1000);
    let mut buf = Vec::new();
    f.parts().encode_to_vec(&mut buf).unwrap();
    let corrupt = |b: &[u8]| matches!(FrameView::parse(b), Err(ShmError::Corrupt(_)));
    assert!(corrupt(&buf[..100]), "shorter than a header");
    assert!(corrupt(&buf[..buf.len() - 64]), "truncated");
    let mut bad = buf.clone();
    bad[0] ^= 1;
    assert!(corrupt(&bad), "magic");
    let mut bad = buf.clone();
    bad[8] = 9;
    assert!(corrupt(&bad), "version");
    // rgb_len (offset 104) pointing past the end.
    let mut bad = buf.clone();
    bad[104..112].copy_from_slice(&u64::MAX.to_le_bytes());
    assert!(corrupt(&bad), "rgb out of bounds");
    // A label that is not UTF-8.
    let mut bad = buf.clone();
    let det = u64::from_le_bytes(bad[112..120].try_into().unwrap()) as usize;
    bad[det + 20] = 0xFF;
    assert!(corrupt(&bad), "label utf-8");
    // Points at an odd offset cannot be viewed in place.
    let mut bad = buf.clone();
    bad[80..88].copy_from_slice(&((HEADER_BYTES + 1) as u64).to_le_bytes());
    assert!(corrupt(&bad), "misaligned points");
    // Random garbage never panics.
    let mut x = 0x1234_5678_u64;
    for _ in 0..200 {
        let mut g = buf.clone();
        for _ in 0..8 {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let i = (x >> 33) as usize % HEADER_BYTES;
            g[i] = (x >> 17) as u8;
        }
        let _ = FrameView::parse(&g);
    }
}

#[test]
fn frames_outside_the_layout_limits_are_rejected() {
    let mut f = fake_frame(1, 16, 8, 100);
    f.detections = (0..65).map(|i| (format!("d{i}"), [0.0; 4])).collect();
    assert!(matches!(f.parts().validate(), Err(ShmError::InvalidFrame { .. })));
    f.detections = vec![("x".repeat(65), [0.0; 4])];
    assert!(matches!(f.parts().validate(), Err(ShmError::InvalidFrame { .. })));
    f.detections = vec![("y".repeat(64), [0.0; 4])];
    assert!(f.parts().validate().is_ok());
    f.points.pop();
    assert!(matches!(f.parts().validate(), Err(ShmError::InvalidFrame { .. })));
}

/// The path of the `/proc/self/maps` mapping holding `addr`.
fn mapping_of(addr: usize) -> Option<String> {
    let maps = std::fs::read_to_string("/proc/self/maps").ok()?;
    maps.lines().find_map(|line| {
        let mut f = line.split_whitespace();
        let (lo, hi) = f.next()?.split_once('-')?;
        let (lo, hi) = (usize::from_str_radix(lo, 16).ok()?, usize::from_str_radix(hi, 16).ok()?);
        (lo <= addr && addr < hi).then(|| f.nth(4).unwrap_or("").to_string())
    })
}

#[test]
fn planner_point_map_lives_in_the_shared_memory_segment() {
    let cfg = ShmConfig::for_instance(&instance("zero-copy"));
    let mut producer = FrameProducer::create(&cfg).unwrap();
    let pc = cfg.clone();
    let planner = std::thread::spawn(move || -> Result<Vec<(u64, String)>, ShmError> {
        let mut c = FrameConsumer::connect(&pc, T)?;
        let mut seen = Vec::new();
        while let Some(frame) = c.next(T)? {
            let view = frame.view()?;
            compare(&view, &fake_frame(view.id(), 640, 480, 60_000)).map_err(ShmError::Corrupt)?;
            let pm = view.point_map();
            let bytes = frame.bytes().as_ptr_range();
            let p = pm.points().as_ptr() as usize;
            assert!(bytes.start as usize <= p && p < bytes.end as usize, "point map borrows the payload");
            seen.push((view.id(), mapping_of(p).unwrap_or_default()));
            c.ack(frame, T)?;
        }
        c.close(T)?;
        Ok(seen)
    });
    for id in 0..4 {
        producer.send(fake_frame(id, 640, 480, 60_000), T).unwrap();
    }
    let stats = producer.finish(T).unwrap();
    let seen = planner.join().unwrap().unwrap();
    assert_eq!(seen.iter().map(|s| s.0).collect::<Vec<_>>(), vec![0, 1, 2, 3]);
    for (id, map) in &seen {
        assert!(map.starts_with("/dev/shm/"), "frame {id}: points in {map:?}, not a shared-memory mapping");
    }
    assert_eq!((stats.acked, stats.redelivered), (4, 0));
}

#[test]
fn without_planners_send_blocks_and_loses_nothing() {
    let mut cfg = ShmConfig::for_instance(&instance("backpressure"));
    cfg.max_width = 64;
    cfg.max_height = 48;
    let mut producer = FrameProducer::create(&cfg).unwrap();
    producer.send(fake_frame(0, 64, 48, 500), Duration::from_millis(50)).unwrap();
    // queue_depth = 1: the second frame must wait for a planner.
    let r = producer.send(fake_frame(1, 64, 48, 500), Duration::from_millis(100));
    assert!(matches!(r, Err(ShmError::Timeout { .. })), "{r:?}");
    assert_eq!(producer.queued(), 2, "the timed-out frame stays queued");
    assert!(matches!(producer.send(fake_frame(1, 64, 48, 500), T), Err(ShmError::DuplicateFrame(1))));
    let pc = cfg.clone();
    let planner = std::thread::spawn(move || -> Result<Vec<u64>, ShmError> {
        let mut c = FrameConsumer::connect(&pc, T)?;
        let mut ids = Vec::new();
        while let Some(f) = c.next(T)? {
            ids.push(f.id());
            c.ack(f, T)?;
        }
        c.close(T)?;
        Ok(ids)
    });
    producer.finish(T).unwrap();
    assert_eq!(planner.join().unwrap().unwrap(), vec![0, 1]);
}

#[test]
fn a_second_producer_for_one_instance_is_refused() {
    let cfg = ShmConfig::for_instance(&instance("twice"));
    let _p = FrameProducer::create(&cfg).unwrap();
    assert!(matches!(FrameProducer::create(&cfg), Err(ShmError::ProducerExists { .. })));
}

#[test]
fn a_planner_without_producer_gives_up_in_time() {
    let cfg = ShmConfig::for_instance(&instance("nobody"));
    let r = FrameConsumer::connect(&cfg, Duration::from_millis(200));
    assert!(matches!(r, Err(ShmError::ProducerGone { .. })));
}

#[test]
fn bad_config_is_a_typed_error() {
    let mut cfg = ShmConfig::for_instance("bad/name");
    assert!(matches!(FrameProducer::create(&cfg), Err(ShmError::Config(_))));
    cfg.instance = "ok".into();
    cfg.prefetch = 0;
    assert!(matches!(FrameConsumer::connect(&cfg, T), Err(ShmError::Config(_))));
}

#[test]
fn handoff_bench_runs_and_confirms_zero_copy() {
    let p = HandoffBenchParams { frames: 20, warmup: 2, instance: instance("bench"), ..Default::default() };
    let r = bench_handoff(&p).unwrap();
    assert!(r.planner_zero_copy);
    assert_eq!(r.planner_frames_checked, 2 * 22);
    let ctx = fake_frame(0, 640, 480, 60_000).context.len();
    assert_eq!(r.payload_bytes, layout::section_layout(640 * 480, true, 60_000, 1, ctx).total_len);
    assert!(r.copy_mean_us > 0.0 && r.shm_roundtrip_mean_us > 0.0 && r.shm_pipelined_us_per_frame > 0.0);
    println!("{}", r.to_json());
}
