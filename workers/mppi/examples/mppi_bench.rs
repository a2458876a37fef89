//! Timing and cost distribution on the reference map: `cargo run --release -p vega-mppi --example
//! mppi_bench -- [REPEATS] [SEEDS|ref] [THREADS] [auto|portable|avx2|avx512]`. Reads `shared/reference/mppi/data` (walks up from the crate).
use std::time::Instant;
use vega_mppi::{Backend, EsdfView, MppiParams, NoiseKey, Planner};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let repeats: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(5);
    // SEEDS = "ref": one plan per goal with seed = goal index (the protocol of `vega bench mppi`).
    let ref_seeds = args.get(2).map(String::as_str) == Some("ref");
    let seeds: u64 = args
        .get(2)
        .and_then(|s| s.parse().ok())
        .unwrap_or(if ref_seeds { 1 } else { 0 });
    let threads: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(2);
    let backend = match args.get(4).map(String::as_str) {
        Some("portable") => Backend::Portable,
        Some("avx2") => Backend::Avx2,
        Some("avx512") => Backend::Avx512,
        _ => Backend::Auto,
    };
    let mut dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let data = loop {
        let c = dir.join("shared/reference/mppi/data");
        if c.exists() {
            break c;
        }
        assert!(dir.pop(), "shared/reference/mppi/data not found");
    };
    let bytes = std::fs::read(data.join("esdf_200.npy")).unwrap();
    let hlen = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let esdf: Vec<f32> = bytes[10 + hlen..]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    let goals = [
        [5.5, 0.4],
        [7.0, -2.0],
        [4.0, -3.0],
        [5.5, 3.5],
        [7.9, 0.4],
        [4.2, -0.8],
        [6.0, -4.2],
        [7.0, 3.2],
    ];
    let view = EsdfView {
        data: &esdf,
        nx: 200,
        ny: 200,
        resolution: 0.05,
        origin_x: 0.0,
        origin_y: -5.0,
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let mut planner = Planner::with_backend(MppiParams::default(), backend);
    println!("backend {:?}, threads {threads}", planner.backend());
    pool.install(|| {
        // FNV-1a over every plan's controls and cost bits: equal fingerprints = bit-identical plans.
        let mut fingerprint = 0xcbf2_9ce4_8422_2325u64;
        for (i, g) in goals.iter().enumerate() {
            let costs: Vec<String> = (0..seeds)
                .map(|seed| {
                    let seed = if ref_seeds { i as u64 } else { seed };
                    let p = planner
                        .plan(
                            &view,
                            *g,
                            NoiseKey {
                                seed,
                                frame_id: 0,
                                goal_index: i as u32,
                            },
                        )
                        .unwrap();
                    for b in p
                        .controls
                        .iter()
                        .flat_map(|u| u.map(f32::to_bits))
                        .chain([p.sampled_cost.to_bits()])
                    {
                        fingerprint = (fingerprint ^ b as u64).wrapping_mul(0x0100_0000_01b3);
                    }
                    if ref_seeds {
                        format!(
                            "cost {:.3} reached {} collision_free {} min_clearance {:.3} closest {:.3}",
                            p.cost, p.reached, p.collision_free, p.min_clearance, p.closest_dist
                        )
                    } else {
                        format!("{:.2}{}", p.cost, if p.collision_free { "" } else { "!" })
                    }
                })
                .collect();
            println!("goal {i}: {}", costs.join(" "));
        }
        if seeds > 0 {
            println!("fingerprint {fingerprint:016x}");
        }
        let mut times = Vec::new();
        let cpu0 = cpu_ns();
        for _ in 0..repeats {
            for (i, g) in goals.iter().enumerate() {
                let t0 = Instant::now();
                let p = planner
                    .plan(
                        &view,
                        *g,
                        NoiseKey {
                            seed: 0,
                            frame_id: 0,
                            goal_index: i as u32,
                        },
                    )
                    .unwrap();
                times.push(t0.elapsed().as_secs_f64());
                std::hint::black_box(p);
            }
        }
        let cpu = cpu_ns().zip(cpu0).map(|(b, a)| b.saturating_sub(a));
        if times.is_empty() {
            return;
        }
        times.sort_by(|a, b| a.partial_cmp(b).unwrap());
        let med = times[times.len() / 2];
        println!(
            "median {:.3} ms/goal, min {:.3} ms, {:.3e} rollout-steps/s",
            med * 1e3,
            times[0] * 1e3,
            MppiParams::default().rollout_steps() as f64 / med
        );
        if let Some(ns) = cpu {
            // on a shared machine, CPU time (summed over threads) is steadier than wall time
            println!(
                "cpu {:.3} ms/goal (all threads, mean)",
                ns as f64 * 1e-6 / times.len() as f64
            );
        }
    });
}

/// CPU time of this process so far, summed over its threads (Linux `schedstat`, ns); `None` elsewhere.
fn cpu_ns() -> Option<u64> {
    let mut total = 0u64;
    for task in std::fs::read_dir("/proc/self/task").ok()? {
        let stat = std::fs::read_to_string(task.ok()?.path().join("schedstat")).ok()?;
        total += stat.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(total)
}
