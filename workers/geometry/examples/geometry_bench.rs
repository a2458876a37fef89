//! Rough single-core timings of the geometry stages on deterministic 640×480 synthetic point maps.
//! `cargo run --release -p vega-geometry --example geometry_bench [-- REPS]`
//!
//! Prints per-stage medians of wall time and, on Linux, of this thread's on-CPU time (from
//! `/proc/thread-self/schedstat`), which stays meaningful on a busy machine.

use std::time::Instant;
use vega_geometry::{
    EdtScratch, GeometryParams, GeometryScratch, Grid, PointMap, bench::synthetic_floor_scene,
    fit_ground_plane, level, signed_esdf_into, visibility,
};

/// This thread's on-CPU nanoseconds, if the kernel exposes them.
fn cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Runs `f` and returns (wall µs, cpu µs).
fn timed(mut f: impl FnMut()) -> (f64, f64) {
    let c0 = cpu_ns();
    let t0 = Instant::now();
    f();
    let wall = t0.elapsed().as_secs_f64() * 1e6;
    let cpu = match (c0, cpu_ns()) {
        (Some(a), Some(b)) => (b - a) as f64 / 1e3,
        _ => f64::NAN,
    };
    (wall, cpu)
}

fn main() {
    let reps: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(5);
    let params = GeometryParams::default();
    let mut scratch = GeometryScratch::default();
    let mut es = EdtScratch::default();
    let scenes: Vec<_> = (0..8u64)
        .map(|seed| synthetic_floor_scene(640, 480, seed))
        .collect();
    let mut t: [(Vec<f64>, Vec<f64>); 3] = Default::default();
    for _ in 0..reps {
        for (seed, (pts, mask)) in scenes.iter().enumerate() {
            let pm = PointMap::new(640, 480, pts, Some(mask)).expect("shape");
            let mut plane = None;
            let (w, c) = timed(|| {
                plane = fit_ground_plane(&pm, &params.ransac, seed as u64, &mut scratch).ok()
            });
            let Some(plane) = plane else {
                println!("scene {seed}: no plane");
                continue;
            };
            t[0].0.push(w);
            t[0].1.push(c);
            let mut vis = None;
            let (w, c) = timed(|| {
                let l = level(&plane, &params.level).expect("level");
                vis = visibility(&pm, &l, &params.bev, &params.visibility, &mut scratch).ok();
            });
            t[1].0.push(w);
            t[1].1.push(c);
            let classes = vis.expect("visibility").classes;
            let mut out = Grid {
                spec: classes.spec,
                data: Vec::new(),
            };
            // the ESDF is short: time 20 back-to-back runs
            let (w, c) = timed(|| {
                for _ in 0..20 {
                    signed_esdf_into(&classes, params.esdf.unknown_policy, &mut es, &mut out);
                }
            });
            t[2].0.push(w / 20.0);
            t[2].1.push(c / 20.0);
        }
    }
    for (name, (w, c)) in [
        "plane fit",
        "level + BEV + visibility",
        "signed ESDF 200×200",
    ]
    .iter()
    .zip(t.iter_mut())
    {
        // schedstat is tick-accounted on some kernels (4 ms steps): the mean over many runs is
        // unbiased where single runs are quantised
        let mean_c = c.iter().sum::<f64>() / c.len().max(1) as f64;
        println!(
            "{name:>26}: median wall {:>8.0} µs, on-CPU median {:>8.0} µs, mean {:>8.0} µs ({} runs)",
            median(w),
            median(c),
            mean_c,
            w.len()
        );
    }
}
