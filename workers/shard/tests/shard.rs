//! Writer → reader round trip, determinism, random access, damage detection, bench and predictions.

mod common;

use common::*;
use vega_shard::*;

#[test]
fn round_trip_is_exact() {
    let dir = tmp_dir("roundtrip");
    let shape = FrameShape::small();
    let accepted = [10u64, 11, 13, 14, 17];
    let rejected = [12u64, 15, 16];
    let info = write_shard(&dir, 3, (10, 20), &accepted, &rejected, &shape);
    assert_eq!(info.path, dir.join("shard-00003.mcap"));
    assert_eq!((info.n_frames, info.n_rejects), (5, 3));
    assert_eq!(info.bytes, std::fs::metadata(&info.path).unwrap().len());
    assert!(!dir.join(".shard-00003.mcap.tmp").exists());

    let r = ShardReader::open(&info.path).unwrap();
    assert_eq!(r.meta(), &meta(3, 10, 20));
    assert_eq!(r.frame_ids(), accepted.to_vec());
    assert_eq!(r.reject_ids(), rejected.to_vec());
    for &id in &accepted {
        let got = r.read_frame(id).unwrap().expect("frame present");
        let want = frame(id, &shape);
        assert_eq!(got, want, "frame {id}");
        let rgb = got.decode_rgb().unwrap();
        assert_eq!(rgb.len(), (shape.width * shape.height * 3) as usize);
        assert!(r.read_reject(id).unwrap().is_none());
    }
    for &id in &rejected {
        assert!(r.read_frame(id).unwrap().is_none());
        assert_eq!(r.read_reject(id).unwrap(), Some(reject(id)));
    }
    assert_eq!(r.rejects().unwrap(), rejected.iter().map(|&i| reject(i)).collect::<Vec<_>>());
    assert!(r.read_frame(19).unwrap().is_none());
    assert!(r.read_frame(1000).unwrap().is_none());
    r.verify().unwrap();
    r.verify_digest(&info.digest_hex).unwrap();
    r.verify_digest(&info.digest_hex.to_uppercase()).unwrap();
    assert!(matches!(r.verify_digest(&"0".repeat(64)), Err(ShardError::DigestMismatch { .. })));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn empty_shard_round_trips() {
    let dir = tmp_dir("empty");
    let info = write_shard(&dir, 0, (0, 0), &[], &[], &FrameShape::small());
    let r = ShardReader::open(&info.path).unwrap();
    assert!(r.frame_ids().is_empty() && r.reject_ids().is_empty());
    r.verify().unwrap();
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn same_records_give_identical_bytes() {
    let shape = FrameShape::small();
    let (a, b) = (tmp_dir("det-a"), tmp_dir("det-b"));
    let ia = write_shard(&a, 1, (0, 8), &[0, 1, 2, 4, 5], &[3, 7], &shape);
    let ib = write_shard(&b, 1, (0, 8), &[0, 1, 2, 4, 5], &[3, 7], &shape);
    assert_eq!(ia.digest_hex, ib.digest_hex);
    assert_eq!(std::fs::read(&ia.path).unwrap(), std::fs::read(&ib.path).unwrap());
    assert_eq!(blake3::hash(&std::fs::read(&ia.path).unwrap()).to_hex().to_string(), ia.digest_hex);
    // A different seed in the metadata changes the bytes.
    let c = tmp_dir("det-c");
    let mut m = meta(1, 0, 8);
    m.seed = 8;
    let mut w = ShardWriter::create(&c, m).unwrap();
    w.write_frame(&frame(0, &shape)).unwrap();
    let ic = w.finish().unwrap();
    assert_ne!(ic.digest_hex, ia.digest_hex);
    for d in [a, b, c] {
        std::fs::remove_dir_all(&d).ok();
    }
}

#[test]
fn random_access_reads_only_the_chunk_it_needs() {
    let dir = tmp_dir("random");
    let shape = FrameShape { n_goals: 20, ..FrameShape::small() };
    // Bigger grids so that the shard spans several 4 MiB chunks.
    let shape = FrameShape { grid: vega_geometry::GridSpec::default(), ..shape };
    let ids: Vec<u64> = (100..160).collect();
    let info = write_shard(&dir, 9, (100, 200), &ids, &[], &shape);
    let r = ShardReader::open(&info.path).unwrap();
    assert!(r.n_chunks() >= 3, "only {} chunks", r.n_chunks());
    let after_open = r.stats();
    assert_eq!(after_open.chunks_decompressed, 0, "open must not read chunks");
    assert!(after_open.bytes_read < info.bytes / 20, "open read {} of {} bytes", after_open.bytes_read, info.bytes);
    let f = r.read_frame(131).unwrap().unwrap();
    assert_eq!(f, frame(131, &shape));
    let s = r.stats();
    assert!(s.chunks_decompressed <= 2, "{s:?}");
    assert!(s.bytes_read - after_open.bytes_read <= 2 * 4 * 1024 * 1024, "{s:?}");
    // Reading it again is served from the cache.
    r.read_frame(131).unwrap().unwrap();
    assert_eq!(r.stats().chunks_decompressed, s.chunks_decompressed);
    // The last and first frames.
    assert_eq!(r.read_frame(159).unwrap().unwrap(), frame(159, &shape));
    assert_eq!(r.read_frame(100).unwrap().unwrap(), frame(100, &shape));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn prefetching_a_frame_decompresses_its_chunks_once_and_never_waits() {
    let dir = tmp_dir("prefetch");
    let shape = FrameShape { n_goals: 20, grid: vega_geometry::GridSpec::default(), ..FrameShape::small() };
    let ids: Vec<u64> = (100..160).collect();
    let info = write_shard(&dir, 9, (100, 200), &ids, &[], &shape);
    let r = ShardReader::open(&info.path).unwrap();
    assert!(r.n_chunks() >= 3, "only {} chunks", r.n_chunks());
    // Not an accepted frame of this shard: nothing read.
    assert!(!r.prefetch_frame(99, true).unwrap());
    assert_eq!(r.stats().chunks_decompressed, 0);
    assert!(r.prefetch_frame(159, false).unwrap());
    let s = r.stats();
    assert!((1..=2).contains(&s.chunks_decompressed), "{s:?}");
    // Prefetching again, and reading the frame, decompress nothing more; the frame is the same.
    assert!(r.prefetch_frame(159, false).unwrap());
    assert_eq!(r.read_frame_parts(159, false).unwrap(), ShardReader::open(&info.path).unwrap().read_frame_parts(159, false).unwrap());
    assert_eq!(r.stats().chunks_decompressed, s.chunks_decompressed);
    assert!(r.stats().chunk_cache_hits > s.chunk_cache_hits);
    // Prefetching from many threads at once while others read: every chunk decompressed once.
    r.clear_cache();
    r.set_chunk_cache_bytes(1 << 30); // nothing evicted: a second decompression would be a wasted one
    let before = r.stats().chunks_decompressed;
    std::thread::scope(|sc| {
        for t in 0..4u64 {
            let (r, ids, shape) = (&r, &ids, &shape);
            sc.spawn(move || {
                for &id in ids.iter().skip(t as usize) {
                    if t % 2 == 0 {
                        r.prefetch_frame(id, true).unwrap();
                    } else {
                        assert_eq!(r.read_frame(id).unwrap().unwrap(), frame(id, shape));
                    }
                }
            });
        }
    });
    // As many as one reader reading every frame in turn decompresses.
    let one = ShardReader::open(&info.path).unwrap();
    one.set_chunk_cache_bytes(1 << 30);
    for &id in &ids {
        one.read_frame(id).unwrap();
    }
    assert_eq!(r.stats().chunks_decompressed - before, one.stats().chunks_decompressed);
    std::fs::remove_dir_all(&dir).ok();
}

fn small_shard(name: &str) -> (std::path::PathBuf, Vec<u8>) {
    let dir = tmp_dir(name);
    let info = write_shard(&dir, 2, (0, 10), &[0, 1, 3], &[2], &FrameShape::small());
    let bytes = std::fs::read(&info.path).unwrap();
    (dir, bytes)
}

/// Opens, reads everything and verifies; the first error, if any.
fn open_and_check(path: &std::path::Path) -> Result<(), ShardError> {
    // `verify` reads every frame and reject too, so this also shows that reads never panic.
    ShardReader::open(path)?.verify()
}

#[test]
fn truncated_files_are_rejected_with_the_path() {
    let (dir, bytes) = small_shard("trunc");
    let p = dir.join("cut.mcap");
    let n = bytes.len();
    let mut cuts: Vec<usize> = (0..n).step_by(97).collect();
    cuts.extend([0, 1, 7, 8, 9, n / 2, n - 100, n - 38, n - 37, n - 9, n - 8, n - 1]);
    for cut in cuts {
        std::fs::write(&p, &bytes[..cut]).unwrap();
        match ShardReader::open(&p) {
            Ok(_) => panic!("a file cut at {cut} of {n} bytes opened"),
            Err(e) => {
                assert!(matches!(e, ShardError::Corrupt { .. }), "cut {cut}: {e}");
                assert!(e.to_string().contains("cut.mcap"), "{e}");
            }
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn every_corrupted_byte_is_detected_without_panicking() {
    let (dir, bytes) = small_shard("corrupt");
    let p = dir.join("bad.mcap");
    let n = bytes.len();
    let mut undetected = Vec::new();
    for pos in (0..n).step_by(29).chain(0..64).chain(n - 200..n) {
        let mut b = bytes.clone();
        b[pos] ^= 0x5a;
        std::fs::write(&p, &b).unwrap();
        match open_and_check(&p) {
            Ok(()) => undetected.push(pos),
            Err(e) => assert!(e.to_string().contains("bad.mcap"), "{e}"),
        }
    }
    assert!(undetected.is_empty(), "flips at {undetected:?} of {n} bytes went unnoticed");
    // Without the full check, reading a frame from a damaged chunk fails cleanly too.
    let r = ShardReader::open(dir.join("shard-00002.mcap")).unwrap();
    r.verify().unwrap();
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_damaged_chunk_fails_the_frame_read() {
    let (dir, mut bytes) = small_shard("chunkdamage");
    // Flip a byte in the middle of the data section (inside the one chunk).
    let mid = bytes.len() / 3;
    bytes[mid] ^= 0xff;
    let p = dir.join("damaged.mcap");
    std::fs::write(&p, &bytes).unwrap();
    let r = ShardReader::open(&p).unwrap();
    let e = r.read_frame(0).unwrap_err();
    assert!(matches!(e, ShardError::Corrupt { .. }), "{e}");
    assert!(e.to_string().contains("damaged.mcap"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn garbage_and_missing_files_are_errors() {
    let dir = tmp_dir("garbage");
    let p = dir.join("junk.mcap");
    std::fs::write(&p, vec![0u8; 5000]).unwrap();
    assert!(matches!(ShardReader::open(&p), Err(ShardError::Corrupt { .. })));
    assert!(matches!(ShardReader::open(dir.join("nope.mcap")), Err(ShardError::Io { .. })));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn writer_rejects_bad_records_and_cleans_up() {
    let dir = tmp_dir("badrec");
    let shape = FrameShape::small();
    {
        let mut w = ShardWriter::create(&dir, meta(4, 10, 20)).unwrap();
        assert!(dir.join(".shard-00004.mcap.tmp").exists());
        assert!(matches!(w.write_frame(&frame(9, &shape)), Err(ShardError::InvalidRecord { .. })));
        assert!(matches!(w.write_frame(&frame(20, &shape)), Err(ShardError::InvalidRecord { .. })));
        w.write_frame(&frame(12, &shape)).unwrap();
        assert!(matches!(w.write_frame(&frame(12, &shape)), Err(ShardError::InvalidRecord { .. })));
        assert!(matches!(w.write_reject(&reject(11)), Err(ShardError::InvalidRecord { .. })));
        let mut f = frame(13, &shape);
        f.trajectories.pop();
        assert!(matches!(w.write_frame(&f), Err(ShardError::InvalidRecord { .. })));
        let mut f = frame(13, &shape);
        f.esdf.data.pop();
        assert!(matches!(w.write_frame(&f), Err(ShardError::InvalidRecord { .. })));
        let mut f = frame(13, &shape);
        f.trajectories.swap(0, 1);
        assert!(matches!(w.write_frame(&f), Err(ShardError::InvalidRecord { .. })));
        // Dropped unfinished: nothing is left behind.
    }
    assert!(!dir.join(".shard-00004.mcap.tmp").exists());
    assert!(!dir.join("shard-00004.mcap").exists());
    assert!(encode_jpeg(&[0u8; 10], 4, 4, 90).is_err());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bench_spans_a_directory_of_shards() {
    let dir = tmp_dir("bench");
    let shape = FrameShape::small();
    write_shard(&dir, 0, (0, 5), &[0, 1, 3], &[2, 4], &shape);
    write_shard(&dir, 1, (5, 10), &[5, 8, 9], &[6], &shape);
    std::fs::write(dir.join("notes.txt"), "not a shard").unwrap();
    let b = Bench::open(&dir).unwrap();
    assert_eq!(b.shards().len(), 2);
    assert_eq!(b.frame_ids(), vec![0, 1, 3, 5, 8, 9]);
    assert_eq!(b.read_frame(8).unwrap().unwrap(), frame(8, &shape));
    assert!(b.read_frame(2).unwrap().is_none());
    let single = Bench::open(dir.join("shard-00001.mcap")).unwrap();
    assert_eq!(single.frame_ids(), vec![5, 8, 9]);

    // The straight baseline: every goal, each modality, 501 points, ending at the goal when reachable.
    let preds = baseline_straight(&b, &StraightParams::default()).unwrap();
    let expected: usize = b.frame_ids().iter().map(|&id| b.read_frame(id).unwrap().unwrap().goals.iter().map(|g| g.modalities().len()).sum::<usize>()).sum();
    assert_eq!(preds.len(), expected);
    for p in &preds {
        assert_eq!(p.points.len(), 501);
        assert_eq!(p.points[0], [0.0, 0.0]);
        let f = b.read_frame(p.frame_id).unwrap().unwrap();
        let (g, _) = f.goal(p.goal_index).unwrap();
        let goal = [g.waypoint[0] as f64, g.waypoint[1] as f64];
        let d = (goal[0].powi(2) + goal[1].powi(2)).sqrt();
        let end = p.points[500];
        let travelled = (end[0].powi(2) + end[1].powi(2)).sqrt();
        if d <= 5.0 {
            assert_eq!(end, goal);
        } else {
            assert!((travelled - 5.0).abs() < 1e-9, "{travelled}");
        }
        let step = ((p.points[1][0]).powi(2) + (p.points[1][1]).powi(2)).sqrt();
        assert!((step - 0.01).abs() < 1e-12 || d < 0.01);
    }
    // The reference baseline reproduces the MPPI paths.
    let refs = baseline_reference(&b).unwrap();
    assert_eq!(refs.len(), expected);
    let f = b.read_frame(3).unwrap().unwrap();
    let r0 = refs.iter().find(|p| p.frame_id == 3 && p.goal_index == 1).unwrap();
    assert_eq!(r0.points.len(), f.trajectories[1].path_100hz.len());
    assert_eq!(r0.points[7], [f.trajectories[1].path_100hz[7][0] as f64, f.trajectories[1].path_100hz[7][1] as f64]);

    // Predictions survive a write/read.
    let pf = dir.join("preds.jsonl");
    write_predictions_jsonl(&pf, &refs).unwrap();
    let back = read_predictions_jsonl(&pf).unwrap();
    assert!(back == refs, "predictions changed through JSONL");

    // Duplicate frames across shards are refused.
    let dup = tmp_dir("bench-dup");
    write_shard(&dup, 0, (0, 5), &[0, 1], &[], &shape);
    write_shard(&dup, 1, (0, 5), &[1, 2], &[], &shape);
    assert!(matches!(Bench::open(&dup), Err(ShardError::DuplicateFrame { frame_id: 1, .. })));
    let empty = tmp_dir("bench-empty");
    assert!(matches!(Bench::open(&empty), Err(ShardError::NoShards { .. })));
    for d in [dir, dup, empty] {
        std::fs::remove_dir_all(&d).ok();
    }
}

#[test]
fn predictions_errors_name_the_line() {
    let dir = tmp_dir("preds");
    let p = dir.join("p.jsonl");
    let good = r#"{"frame_id": 12, "goal_index": 3, "points": [[0, 0], [0.5, 0.25]]}"#;
    std::fs::write(&p, format!("{good}\n\n{{\"frame_id\": 12, \"goal_index\": 3, \"modality\": \"text\", \"points\": [[0, 0]]}}\n")).unwrap();
    let v = read_predictions_jsonl(&p).unwrap();
    assert_eq!(v.len(), 2);
    assert_eq!(v[0].modality, ModalityRecord::Waypoint);
    assert_eq!(v[0].points, vec![[0.0, 0.0], [0.5, 0.25]]);
    assert_eq!(v[1].modality, ModalityRecord::Text);
    let cases = [
        ("not json", 2),
        (r#"{"goal_index": 3, "points": [[0, 0]]}"#, 2),
        (r#"{"frame_id": -1, "goal_index": 3, "points": [[0, 0]]}"#, 2),
        (r#"{"frame_id": 1, "goal_index": 3, "modality": "audio", "points": [[0, 0]]}"#, 2),
        (r#"{"frame_id": 1, "goal_index": 3, "points": [[0, 0, 1]]}"#, 2),
        (r#"{"frame_id": 1, "goal_index": 3, "points": []}"#, 2),
        (r#"{"frame_id": 1, "goal_index": 3, "points": [["a", 0]]}"#, 2),
        (good, 2), // duplicate of line 1
    ];
    for (bad, line) in cases {
        std::fs::write(&p, format!("{good}\n{bad}\n")).unwrap();
        match read_predictions_jsonl(&p) {
            Err(ShardError::Predictions { line: l, ref why, .. }) => assert_eq!(l, line, "{bad}: {why}"),
            other => panic!("{bad}: {other:?}"),
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn straight_line_parameters_are_checked() {
    assert!(straight_line([1.0, 0.0], &StraightParams { dt: 0.0, ..Default::default() }).is_err());
    assert!(straight_line([1.0, 0.0], &StraightParams { speed: f64::NAN, ..Default::default() }).is_err());
    let l = straight_line([0.0, 0.0], &StraightParams::default()).unwrap();
    assert!(l.iter().all(|p| *p == [0.0, 0.0]));
    let l = straight_line([3.0, 4.0], &StraightParams { speed: 2.0, dt: 0.5, horizon: 5.0 }).unwrap();
    assert_eq!(l.len(), 11);
    assert_eq!(l[1], [0.6, 0.8]);
    assert_eq!(l[5], [3.0, 4.0]);
    assert_eq!(l[10], [3.0, 4.0]);
}

#[test]
fn paper_sized_frames_fit_the_budget() {
    let dir = tmp_dir("size");
    let shape = FrameShape::paper();
    let ids: Vec<u64> = (0..12).collect();
    let info = write_shard(&dir, 0, (0, 12), &ids, &[], &shape);
    let per_frame = info.bytes / ids.len() as u64;
    let f = frame(0, &shape);
    println!(
        "paper-sized frame: {} bytes/frame in the shard ({} bytes JPEG q{}), {} bytes total for {} frames",
        per_frame,
        f.rgb_jpeg.len(),
        DEFAULT_JPEG_QUALITY,
        info.bytes,
        ids.len()
    );
    assert!(per_frame <= 300_000, "{per_frame} bytes per frame");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn readers_are_send_and_sync() {
    fn check<T: Send + Sync>() {}
    check::<ShardReader>();
    check::<Bench>();
    check::<ShardWriter>();
}

#[test]
fn readers_share_across_threads() {
    let dir = tmp_dir("threads");
    let shape = FrameShape::small();
    let ids: Vec<u64> = (0..12).collect();
    let info = write_shard(&dir, 0, (0, 12), &ids, &[], &shape);
    let r = ShardReader::open(&info.path).unwrap();
    std::thread::scope(|s| {
        for t in 0..3u64 {
            let r = &r;
            let shape = &shape;
            s.spawn(move || {
                for id in (t..12).step_by(3) {
                    assert_eq!(r.read_frame(id).unwrap().unwrap(), frame(id, shape));
                }
            });
        }
    });
    std::fs::remove_dir_all(&dir).ok();
}

/// Every frame's goal modalities as `read_frame` gives them.
fn scanned_modalities(r: &ShardReader) -> Vec<FrameModalities> {
    r.frame_ids()
        .into_iter()
        .map(|id| {
            let rec = r.read_frame(id).unwrap().unwrap();
            let masks = rec
                .goals
                .iter()
                .map(|g| {
                    g.modalities().iter().fold(0u8, |a, m| {
                        a | match m {
                            ModalityRecord::Text => 1,
                            ModalityRecord::Box => 2,
                            ModalityRecord::Waypoint => 4,
                        }
                    })
                })
                .collect();
            FrameModalities { frame_id: id, masks, indices: rec.goals.iter().map(|g| g.index).collect() }
        })
        .collect()
}

#[test]
fn the_items_index_lists_every_frames_goal_modalities_without_reading_a_chunk() {
    let dir = tmp_dir("items");
    let shape = FrameShape::small();
    let info = write_shard(&dir, 4, (100, 130), &[100, 101, 105, 120, 129], &[102, 103], &shape);
    let r = ShardReader::open(&info.path).unwrap();
    assert!(r.has_items_index());
    let before = r.stats();
    let got = r.goal_modalities().unwrap();
    assert_eq!(r.stats().chunks_decompressed, before.chunks_decompressed, "the index needs no chunk");
    let want = scanned_modalities(&r);
    assert_eq!(got, want);
    // The test frames mix object goals (text, box, wp) and free-space goals (wp only).
    assert!(got.iter().flat_map(|f| &f.masks).any(|&m| m == 7) && got.iter().flat_map(|f| &f.masks).any(|&m| m == 4));
    let f = &got[0];
    let mods: Vec<_> = (0..f.masks.len()).map(|k| f.modalities(k).collect::<Vec<_>>()).collect();
    let rec = r.read_frame(f.frame_id).unwrap().unwrap();
    assert_eq!(mods, rec.goals.iter().map(|g| g.modalities()).collect::<Vec<_>>());
    r.verify().unwrap();
    // The bench over the directory gives the same, in frame order.
    assert_eq!(Bench::open(&dir).unwrap().goal_modalities().unwrap(), want);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn shards_without_the_items_index_are_scanned() {
    let dir = tmp_dir("items-old");
    let shape = FrameShape::small();
    let mut w = ShardWriter::create(&dir, meta(0, 0, 6)).unwrap();
    w.omit_items_index();
    for id in [0u64, 2, 3, 5] {
        w.write_frame(&frame(id, &shape)).unwrap();
    }
    let info = w.finish().unwrap();
    let r = ShardReader::open(&info.path).unwrap();
    assert!(!r.has_items_index());
    assert_eq!(r.goal_modalities().unwrap(), scanned_modalities(&r));
    assert!(r.stats().chunks_decompressed > 0);
    r.verify().unwrap();
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn reading_without_grids_gives_the_rest_of_the_frame() {
    let dir = tmp_dir("nogrids");
    let shape = FrameShape::small();
    let info = write_shard(&dir, 0, (0, 4), &[0, 1, 3], &[2], &shape);
    let r = ShardReader::open(&info.path).unwrap();
    for id in [0u64, 1, 3] {
        let full = r.read_frame(id).unwrap().unwrap();
        let mut part = r.read_frame_parts(id, false).unwrap().unwrap();
        assert!(part.esdf.data.is_empty() && part.classes.data.is_empty());
        assert_eq!((part.esdf.spec, part.classes.spec), (full.esdf.spec, full.classes.spec));
        part.esdf.data = full.esdf.data.clone();
        part.classes.data = full.classes.data.clone();
        assert_eq!(part, full, "frame {id}");
    }
    assert!(r.read_frame_parts(2, false).unwrap().is_none());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn goal_indices_must_increase_and_may_have_gaps() {
    let dir = tmp_dir("goal-order");
    let shape = FrameShape::small();
    let mut f = frame(0, &shape);
    assert!(f.goals.len() >= 2);
    f.goals.swap(0, 1);
    f.trajectories.swap(0, 1);
    let mut w = ShardWriter::create(&dir, meta(0, 0, 2)).unwrap();
    let e = w.write_frame(&f).unwrap_err().to_string();
    assert!(e.contains("must increase"), "{e}");
    // Gaps (dropped detections) are kept, in the record and in the items index.
    let mut g = frame(1, &shape);
    for (k, (goal, t)) in g.goals.iter_mut().zip(g.trajectories.iter_mut()).enumerate() {
        goal.index = 2 * k as u32 + 1;
        t.goal_index = goal.index;
    }
    w.write_frame(&g).unwrap();
    let info = w.finish().unwrap();
    let r = ShardReader::open(&info.path).unwrap();
    let got = r.goal_modalities().unwrap();
    assert_eq!(got, scanned_modalities(&r));
    assert_eq!(got[0].indices, (0..g.goals.len() as u32).map(|k| 2 * k + 1).collect::<Vec<_>>());
    r.verify().unwrap();
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn decoding_into_a_reused_buffer_gives_the_same_pixels() {
    let small = frame(3, &FrameShape::small());
    let big = frame(4, &FrameShape::paper());
    // A buffer used before for a larger and for a smaller image: the result is exactly `decode_rgb`'s.
    let mut buf = vec![9u8; 10];
    for f in [&small, &big, &small] {
        f.decode_rgb_into(&mut buf).unwrap();
        assert_eq!(buf, f.decode_rgb().unwrap(), "frame {}", f.frame_id);
    }
    // A grayscale JPEG (as a frame from another writer may hold) becomes RGB with equal channels.
    let (w, h) = (24u32, 16u32);
    let gray: Vec<u8> = (0..w * h).map(|i| (i * 5 % 256) as u8).collect();
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 95)
        .encode(&gray, w, h, image::ExtendedColorType::L8)
        .unwrap();
    let mut g = FrameRecord { rgb_jpeg: jpeg, width: w, height: h, ..small.clone() };
    g.decode_rgb_into(&mut buf).unwrap();
    assert_eq!(buf.len(), (w * h * 3) as usize);
    assert!(buf.chunks_exact(3).all(|p| p[0] == p[1] && p[1] == p[2]));
    assert_eq!(buf, g.decode_rgb().unwrap());
    // The frame's stated size is checked; a corrupt JPEG is an error naming the frame.
    g.width = 25;
    let e = g.decode_rgb_into(&mut buf).unwrap_err().to_string();
    assert!(e.contains("JPEG is 24×16, the frame says 25×16") && e.starts_with("frame 3:"), "{e}");
    g.rgb_jpeg.truncate(20);
    assert!(matches!(g.decode_rgb_into(&mut buf), Err(ShardError::Image { frame_id: 3, .. })));
}
