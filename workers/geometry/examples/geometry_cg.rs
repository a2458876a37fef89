//! Runs each geometry stage once on two synthetic 640×480 scenes, for instruction counting under
//! `valgrind --tool=callgrind` (inclusive cost of `fit_ground_plane`, `visibility`, `signed_esdf_into`).
use vega_geometry::{
    EdtScratch, GeometryParams, GeometryScratch, Grid, PointMap, bench::synthetic_floor_scene,
    fit_ground_plane, level, signed_esdf_into, visibility,
};

fn main() {
    let params = GeometryParams::default();
    let mut scratch = GeometryScratch::default();
    let mut es = EdtScratch::default();
    for seed in [3u64, 6] {
        let (pts, mask) = synthetic_floor_scene(640, 480, seed);
        let pm = PointMap::new(640, 480, &pts, Some(&mask)).expect("shape");
        let plane = fit_ground_plane(&pm, &params.ransac, seed, &mut scratch).expect("plane");
        let l = level(&plane, &params.level).expect("level");
        let vis = visibility(&pm, &l, &params.bev, &params.visibility, &mut scratch).expect("vis");
        let mut out = Grid { spec: vis.classes.spec, data: Vec::new() };
        signed_esdf_into(&vis.classes, params.esdf.unknown_policy, &mut es, &mut out);
        println!("{} {}", plane.n_inliers, out.data[12345]);
    }
}
