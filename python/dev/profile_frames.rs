//! Development helper: where one frame's time goes when `VegaDataset` builds its tuples (process CPU time,
//! per frame, medians over passes): chunk decompression, protobuf decode + record conversion, JPEG decode
//! , resize, planar conversion, the tuple arrays.
//!
//! Usage: cargo run --release --example profile_frames -- SHARD_DIR [PASSES] [H W [ONLY]]

use std::time::Duration;

use vega_shard::{Bench, ModalityRecord};

fn cpu_now() -> Duration {
    // The process CPU time (utime + stime of all threads, clock ticks of 10 ms) from /proc.
    let s = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let f: Vec<&str> = s.rsplit(')').next().unwrap_or("").split_whitespace().collect();
    let tick = |i: usize| f.get(i).and_then(|v| v.parse::<u64>().ok()).unwrap_or(0);
    Duration::from_millis((tick(11) + tick(12)) * 10)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dir = args.get(1).expect("SHARD_DIR");
    let passes: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(5);
    let size: Option<(u32, u32)> = match (args.get(3), args.get(4)) {
        (Some(h), Some(w)) => Some((h.parse().unwrap(), w.parse().unwrap())),
        _ => None,
    };
    let bench = Bench::open(dir).expect("open");
    let ids = bench.frame_ids();
    let n = ids.len() as f64 * passes as f64;
    let spec = _vega_bench::tuples::TupleSpec {
        modalities: ModalityRecord::ALL.to_vec(),
        image_size: size,
        traj_stride: if size.is_some() { 5 } else { 1 },
        image: true,
        esdf: false,
    };
    // An optional 5th argument runs only the sections whose label contains it (for callgrind).
    let only = args.get(5).cloned().unwrap_or_default();
    let per_frame = |label: &str, f: &mut dyn FnMut()| {
        if !label.contains(only.as_str()) {
            return 0.0;
        }
        let c0 = cpu_now();
        for _ in 0..passes {
            f();
        }
        let ms = (cpu_now() - c0).as_secs_f64() * 1e3 / n;
        println!("  {label:<44} {ms:7.3} ms/frame");
        ms
    };
    println!("{dir}: {} frames, {passes} passes, image_size {size:?}; process CPU time per frame", ids.len());
    // Cold: every frame from a cleared chunk cache (decompression + protobuf), warm: cache hit (protobuf).
    let cold = per_frame("read_frame, chunk cache cleared each frame", &mut || {
        for &id in &ids {
            for s in bench.shards() {
                s.clear_cache();
            }
            std::hint::black_box(bench.read_frame(id).unwrap());
        }
    });
    let seq = per_frame("read_frame, in order (chunks read once)", &mut || {
        for &id in &ids {
            std::hint::black_box(bench.read_frame(id).unwrap());
        }
    });
    println!("    => decompression+CRC per cold frame ~{:.3} ms", cold - seq);
    let recs: Vec<_> = ids.iter().map(|&id| bench.read_frame(id).unwrap().unwrap()).collect();
    per_frame("JPEG decode, full (image/zune-jpeg)", &mut || {
        for r in &recs {
            std::hint::black_box(r.decode_rgb().unwrap());
        }
    });
    let mut dec = _vega_bench::tuples::ImageDecoder::default();
    if let Some((h, w)) = size {
        let full: Vec<Vec<u8>> = recs.iter().map(|r| r.decode_rgb().unwrap()).collect();
        per_frame("resize full -> target (fast_image_resize)", &mut || {
            for (r, px) in recs.iter().zip(&full) {
                std::hint::black_box(
                    _vega_bench::tuples::resize_rgb(&mut dec.resizer, px.clone(), (r.width, r.height), (w, h)).unwrap(),
                );
            }
        });
        per_frame("decode+resize", &mut || {
            for r in &recs {
                std::hint::black_box(dec.decode(r, Some((h, w))).unwrap());
            }
        });
    }
    let (ph, pw) = size.unwrap_or((recs[0].height, recs[0].width));
    let px = vec![7u8; (ph * pw * 3) as usize];
    per_frame("planar conversion", &mut || {
        for _ in &recs {
            std::hint::black_box(_vega_bench::tuples::to_planar(&px, (ph * pw) as usize));
        }
    });
    let mut no_image = spec.clone();
    no_image.image = false;
    per_frame("tuple arrays (no image)", &mut || {
        for r in &recs {
            std::hint::black_box(_vega_bench::tuples::frame_tuples(&mut dec, r.clone(), &no_image).unwrap());
        }
    });
    per_frame("record clone (bench overhead, subtract)", &mut || {
        for r in &recs {
            std::hint::black_box(r.clone());
        }
    });
    let budget = _vega_bench::tuples::ChunkBudget::new(vega_shard::ShardReader::DEFAULT_CHUNK_CACHE_BYTES);
    for threads in [1, 2] {
        per_frame(&format!("build_many {threads} thread(s), in order (process CPU)"), &mut || {
            std::hint::black_box(_vega_bench::tuples::build_many(&bench, &budget, &ids, &spec, threads).unwrap());
        });
    }
}
