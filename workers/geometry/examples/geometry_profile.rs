//! Runs each geometry stage once per deterministic 640×480 scene (seeds 0..5, as `vega bench geometry`),
//! for instruction counting: `valgrind --tool=callgrind --collect-atstart=no
//! --toggle-collect='vega_geometry::plane::fit_ground_plane' target/release/examples/geometry_profile`.
use vega_geometry::{
    EdtScratch, GeometryParams, GeometryScratch, Grid, PointMap, bench::synthetic_floor_scene,
    fit_ground_plane, level, signed_esdf_into, visibility,
};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// `wall [REPS]`: medians of `process_frame`'s stage timings over seeds 0..5 × REPS, as
/// `vega bench geometry` reports them.
fn wall(reps: usize) {
    let params = GeometryParams::default();
    let mut scratch = GeometryScratch::default();
    let mut t: [Vec<f64>; 3] = Default::default();
    for seed in 0..5u64 {
        let (pts, mask) = synthetic_floor_scene(640, 480, seed);
        let pm = PointMap::new(640, 480, &pts, Some(&mask)).expect("shape");
        for _ in 0..reps {
            let g =
                vega_geometry::process_frame(&pm, &params, seed, &mut scratch).expect("accepted");
            t[0].push(g.timings.plane_us as f64 * 1e-3);
            t[1].push(g.timings.level_bev_vis_us as f64 * 1e-3);
            t[2].push(g.timings.esdf_us as f64 * 1e-3);
        }
    }
    let mins = t.clone().map(|mut v| {
        v.sort_by(f64::total_cmp);
        (v[0], v[v.len() / 10])
    });
    let [p, b, e] = t.map(median);
    println!(
        "plane {p:.3} ms, level+BEV+vis {b:.3} ms, ESDF {e:.3} ms ({} runs each)",
        5 * reps
    );
    let [(p0, p1), (b0, b1), (e0, e1)] = mins;
    println!(
        "  min / p10: plane {p0:.3} / {p1:.3} ms, level+BEV+vis {b0:.3} / {b1:.3} ms, ESDF {e0:.3} / {e1:.3} ms"
    );
}

/// `esdf [REPS]`: per-call wall time of the signed ESDF of the five scenes' class grids on one and two
/// rayon threads: minimum, 10th percentile and median (the low quantiles stay meaningful on a busy
/// machine).
fn esdf(reps: usize) {
    let params = GeometryParams::default();
    let mut scratch = GeometryScratch::default();
    let grids: Vec<_> = (0..5u64)
        .map(|seed| {
            let (pts, mask) = synthetic_floor_scene(640, 480, seed);
            let pm = PointMap::new(640, 480, &pts, Some(&mask)).expect("shape");
            let plane = fit_ground_plane(&pm, &params.ransac, seed, &mut scratch).expect("plane");
            let l = level(&plane, &params.level).expect("level");
            visibility(&pm, &l, &params.bev, &params.visibility, &mut scratch)
                .expect("vis")
                .classes
        })
        .collect();
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool");
        let mut t = pool.install(|| {
            let mut es = EdtScratch::default();
            let mut out = Grid {
                spec: params.bev.grid,
                data: Vec::new(),
            };
            let mut t = Vec::with_capacity(reps * grids.len());
            for _ in 0..reps {
                for g in &grids {
                    let t0 = std::time::Instant::now();
                    signed_esdf_into(
                        std::hint::black_box(g),
                        params.esdf.unknown_policy,
                        &mut es,
                        &mut out,
                    );
                    t.push(t0.elapsed().as_secs_f64() * 1e6);
                }
            }
            t
        });
        t.sort_by(f64::total_cmp);
        println!(
            "ESDF {threads} thread(s): min {:.0} µs, p10 {:.0} µs, median {:.0} µs ({} calls)",
            t[0],
            t[t.len() / 10],
            t[t.len() / 2],
            t.len()
        );
    }
}

fn main() {
    let mut args = std::env::args().skip(1);
    match args.next().as_deref() {
        Some("wall") => return wall(args.next().and_then(|s| s.parse().ok()).unwrap_or(20)),
        // 2 runs per scene, for `--toggle-collect='vega_geometry::process_frame'`
        Some("frames") => return wall(2),
        Some("esdf") => return esdf(args.next().and_then(|s| s.parse().ok()).unwrap_or(200)),
        _ => {}
    }
    let params = GeometryParams::default();
    let mut scratch = GeometryScratch::default();
    let mut es = EdtScratch::default();
    let mut out = Grid {
        spec: params.bev.grid,
        data: Vec::new(),
    };
    for seed in 0..5u64 {
        let (pts, mask) = synthetic_floor_scene(640, 480, seed);
        let pm = PointMap::new(640, 480, &pts, Some(&mask)).expect("shape");
        // warm the scratch (first-frame allocation and LUT) outside the counted calls
        let plane = fit_ground_plane(&pm, &params.ransac, seed, &mut scratch).expect("plane");
        let l = level(&plane, &params.level).expect("level");
        let vis = visibility(&pm, &l, &params.bev, &params.visibility, &mut scratch).expect("vis");
        signed_esdf_into(&vis.classes, params.esdf.unknown_policy, &mut es, &mut out);
        let p2 = std::hint::black_box(fit_ground_plane(&pm, &params.ransac, seed, &mut scratch))
            .expect("plane");
        assert_eq!(p2, plane);
        let vis2 = std::hint::black_box(visibility(
            &pm,
            &l,
            &params.bev,
            &params.visibility,
            &mut scratch,
        ))
        .expect("vis");
        assert_eq!(vis2, vis);
        signed_esdf_into(
            std::hint::black_box(&vis.classes),
            params.esdf.unknown_policy,
            &mut es,
            &mut out,
        );
        let fnv = |it: &mut dyn Iterator<Item = u32>| {
            it.fold(0xcbf2_9ce4_8422_2325u64, |h, v| {
                (h ^ v as u64).wrapping_mul(0x100_0000_01b3)
            })
        };
        let he = fnv(&mut out.data.iter().map(|v| v.to_bits()));
        let hc = fnv(&mut vis.classes.data.iter().map(|&v| v as u32));
        println!(
            "seed {seed}: n={:?} d={:?} inl={} rms={:?} counts={:?} obst={} classes={hc:016x} esdf={he:016x}",
            plane.normal,
            plane.offset,
            plane.n_inliers,
            plane.rms_residual,
            vis.counts,
            vis.n_obstacle_points
        );
    }
}
