//! Prints fingerprints of every stage's outputs on deterministic synthetic scenes (a regression check
//! for optimisations: the ESDF and classes must not change).
use vega_geometry::{
    GeometryParams, GeometryScratch, PointMap, UnknownPolicy, bench::synthetic_floor_scene,
    process_frame, signed_esdf,
};

fn fnv(h: &mut u64, bytes: &[u8]) {
    for &b in bytes {
        *h ^= b as u64;
        *h = h.wrapping_mul(0x100_0000_01b3);
    }
}

fn main() {
    let params = GeometryParams::default();
    let mut scratch = GeometryScratch::default();
    for seed in 0..12u64 {
        let (pts, mask) = synthetic_floor_scene(640, 480, seed);
        let pm = PointMap::new(640, 480, &pts, Some(&mask)).expect("shape");
        match process_frame(&pm, &params, seed, &mut scratch) {
            Ok(g) => {
                let mut hc = 0xcbf2_9ce4_8422_2325u64;
                fnv(&mut hc, &g.classes.data);
                let mut he = 0xcbf2_9ce4_8422_2325u64;
                for v in &g.esdf.data {
                    fnv(&mut he, &v.to_bits().to_le_bytes());
                }
                let e2 = signed_esdf(&g.classes, UnknownPolicy::UnknownIsObstacle);
                let mut h2 = 0xcbf2_9ce4_8422_2325u64;
                for v in &e2.data {
                    fnv(&mut h2, &v.to_bits().to_le_bytes());
                }
                println!(
                    "seed {seed}: n=[{:.6},{:.6},{:.6}] d={:.6} inl={} obs={} counts={:?} classes={hc:016x} esdf={he:016x} esdf_u={h2:016x}",
                    g.plane.normal[0], g.plane.normal[1], g.plane.normal[2], g.plane.offset,
                    g.plane.n_inliers, g.n_obstacle_points, g.counts
                );
            }
            Err(e) => println!("seed {seed}: {}", e.code()),
        }
    }
}
