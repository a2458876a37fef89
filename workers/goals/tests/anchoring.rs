//! Goal anchoring on a ray-cast scene with known truth: floor, a box, a cylinder and a far wall seen by a
//! camera at a known height and pitch.

use vega_geometry::{CellClass, ClassGrid, Esdf, Grid, GridSpec, Leveling, PointMap};
use vega_goals::*;

const W: usize = 320;
const H: usize = 240;
const FX: f64 = 260.0;
const CX: f64 = 160.0;
const CY: f64 = 120.0;
const CAM_H: f64 = 1.2;
const PITCH: f64 = 0.25;

/// Box footprint x ∈ [4.0, 4.6], y ∈ [−1.4, −0.6], height 0.8.
const BOX: [f64; 6] = [4.0, 4.6, -1.4, -0.6, 0.0, 0.8];
/// Cylinder centre (5.0, 1.0), radius 0.35, height 1.4.
const CYL: [f64; 4] = [5.0, 1.0, 0.35, 1.4];
/// Wall plane x = 8.5, up to 2.2 m (the top image rows see the sky).
const WALL_X: f64 = 8.5;
const WALL_TOP: f64 = 2.2;

struct Scene {
    points: Vec<[f32; 3]>,
    leveling: Leveling,
}

fn rotation() -> [[f64; 3]; 3] {
    // Columns: camera x (right), y (down), z (forward) expressed in the robot frame.
    let (s, c) = PITCH.sin_cos();
    let xr = [0.0, -1.0, 0.0];
    let yr = [-s, 0.0, -c];
    let zr = [c, 0.0, -s];
    [[xr[0], yr[0], zr[0]], [xr[1], yr[1], zr[1]], [xr[2], yr[2], zr[2]]]
}

fn leveling() -> Leveling {
    Leveling { rotation: rotation(), translation: [0.0, 0.0, CAM_H], camera_height: CAM_H, pitch: PITCH, roll: 0.0 }
}

/// Nearest hit parameter of the robot-frame ray `o + t d` with the scene (`wall`: include the wall).
fn cast(o: [f64; 3], d: [f64; 3], wall: bool) -> Option<f64> {
    let mut best = f64::INFINITY;
    // Floor z = 0.
    if d[2] < 0.0 {
        best = best.min(-o[2] / d[2]);
    }
    // Box (slabs).
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    let mut hit = true;
    for a in 0..3 {
        let (lo, hi) = (BOX[2 * a], BOX[2 * a + 1]);
        if d[a].abs() < 1e-12 {
            if o[a] < lo || o[a] > hi {
                hit = false;
            }
        } else {
            let (mut ta, mut tb) = ((lo - o[a]) / d[a], (hi - o[a]) / d[a]);
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            t0 = t0.max(ta);
            t1 = t1.min(tb);
        }
    }
    if hit && t0 <= t1 && t0 > 0.0 {
        best = best.min(t0);
    }
    // Cylinder side.
    let (px, py) = (o[0] - CYL[0], o[1] - CYL[1]);
    let a = d[0] * d[0] + d[1] * d[1];
    let b = 2.0 * (px * d[0] + py * d[1]);
    let c = px * px + py * py - CYL[2] * CYL[2];
    let disc = b * b - 4.0 * a * c;
    if a > 0.0 && disc >= 0.0 {
        let t = (-b - disc.sqrt()) / (2.0 * a);
        let z = o[2] + t * d[2];
        if t > 0.0 && (0.0..=CYL[3]).contains(&z) {
            best = best.min(t);
        }
    }
    if wall && d[0] > 0.0 {
        let t = (WALL_X - o[0]) / d[0];
        let z = o[2] + t * d[2];
        if t > 0.0 && (0.0..=WALL_TOP).contains(&z) {
            best = best.min(t);
        }
    }
    best.is_finite().then_some(best)
}

fn render(wall: bool) -> Scene {
    let r = rotation();
    let o = [0.0, 0.0, CAM_H];
    let mut points = Vec::with_capacity(W * H);
    for v in 0..H {
        for u in 0..W {
            let dc = [(u as f64 + 0.5 - CX) / FX, (v as f64 + 0.5 - CY) / FX, 1.0];
            let dr = [
                r[0][0] * dc[0] + r[0][1] * dc[1] + r[0][2] * dc[2],
                r[1][0] * dc[0] + r[1][1] * dc[1] + r[1][2] * dc[2],
                r[2][0] * dc[0] + r[2][1] * dc[1] + r[2][2] * dc[2],
            ];
            points.push(match cast(o, dr, wall) {
                // The ray parameter is the same in both frames, so the camera-frame point is t · dc.
                Some(t) => [(t * dc[0]) as f32, (t * dc[1]) as f32, (t * dc[2]) as f32],
                None => [f32::NAN; 3],
            });
        }
    }
    Scene { points, leveling: leveling() }
}

/// Projects robot-frame points and returns their pixel bounding box.
fn project_box(corners: &[[f64; 3]]) -> [f32; 4] {
    let r = rotation();
    let mut bb = [f32::INFINITY, f32::INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY];
    for p in corners {
        let q = [p[0], p[1], p[2] - CAM_H];
        // p_cam = Rᵀ (p − t)
        let pc = [
            r[0][0] * q[0] + r[1][0] * q[1] + r[2][0] * q[2],
            r[0][1] * q[0] + r[1][1] * q[1] + r[2][1] * q[2],
            r[0][2] * q[0] + r[1][2] * q[1] + r[2][2] * q[2],
        ];
        let u = (FX * pc[0] / pc[2] + CX) as f32;
        let v = (FX * pc[1] / pc[2] + CY) as f32;
        bb = [bb[0].min(u), bb[1].min(v), bb[2].max(u), bb[3].max(v)];
    }
    bb
}

fn box_bbox() -> [f32; 4] {
    let mut c = Vec::new();
    for &x in &BOX[0..2] {
        for &y in &BOX[2..4] {
            for &z in &BOX[4..6] {
                c.push([x, y, z]);
            }
        }
    }
    project_box(&c)
}

fn cyl_bbox() -> [f32; 4] {
    let mut c = Vec::new();
    for k in 0..64 {
        let a = k as f64 * std::f64::consts::TAU / 64.0;
        for z in [0.0, CYL[3]] {
            c.push([CYL[0] + CYL[2] * a.cos(), CYL[1] + CYL[2] * a.sin(), z]);
        }
    }
    project_box(&c)
}

fn pad(b: [f32; 4], frac: f32) -> [f32; 4] {
    let (w, h) = (b[2] - b[0], b[3] - b[1]);
    [b[0] - frac * w, b[1] - frac * h, b[2] + frac * w, b[3] + frac * h]
}

/// Truth of the near-side waypoint: on the bearing of the footprint centre, the first footprint boundary
/// point, moved toward the robot by the standoff.
fn truth_waypoint(centre: [f64; 2], near_range: f64, standoff: f64) -> [f64; 2] {
    let b = centre[1].atan2(centre[0]);
    [(near_range - standoff) * b.cos(), (near_range - standoff) * b.sin()]
}

fn box_truth(standoff: f64) -> [f64; 2] {
    let c = [(BOX[0] + BOX[1]) / 2.0, (BOX[2] + BOX[3]) / 2.0];
    let b = c[1].atan2(c[0]);
    truth_waypoint(c, BOX[0] / b.cos(), standoff)
}

fn cyl_truth(standoff: f64) -> [f64; 2] {
    let c = [CYL[0], CYL[1]];
    truth_waypoint(c, c[0].hypot(c[1]) - CYL[2], standoff)
}

/// Test maps on a 0.1 m grid: footprints and the wall occupied, the camera's floor wedge free, the rest
/// unknown; the ESDF by brute force (distance between cell centres to the nearest cell of the other side).
fn maps(spec: GridSpec) -> (ClassGrid, Esdf) {
    let hfov = (CX / FX).atan();
    let near = CAM_H / (PITCH + (CY / FX).atan()).tan();
    let mut classes = Grid::filled(spec, CellClass::Unknown as u8);
    for ix in 0..spec.nx {
        for iy in 0..spec.ny {
            let [x, y] = spec.cell_centre(ix, iy);
            let (x, y) = (x as f64, y as f64);
            let occ = (BOX[0]..=BOX[1]).contains(&x) && (BOX[2]..=BOX[3]).contains(&y)
                || (x - CYL[0]).hypot(y - CYL[1]) <= CYL[2]
                || x >= WALL_X;
            let seen = y.atan2(x).abs() < hfov && x.hypot(y) >= near;
            let i = spec.index(ix, iy);
            classes.data[i] = if occ {
                CellClass::Occupied as u8
            } else if seen {
                CellClass::Free as u8
            } else {
                CellClass::Unknown as u8
            };
        }
    }
    (classes.clone(), esdf_of(&classes))
}

fn esdf_of(classes: &ClassGrid) -> Esdf {
    let spec = classes.spec;
    let free: Vec<bool> = classes.data.iter().map(|&c| c == CellClass::Free as u8).collect();
    let mut esdf = Grid::filled(spec, 0.0f32);
    let cells: Vec<(i64, i64)> =
        (0..spec.nx).flat_map(|ix| (0..spec.ny).map(move |iy| (ix as i64, iy as i64))).collect();
    for (k, &(ix, iy)) in cells.iter().enumerate() {
        let me = free[k];
        let mut best = i64::MAX;
        for (j, &(jx, jy)) in cells.iter().enumerate() {
            if free[j] != me {
                best = best.min((ix - jx).pow(2) + (iy - jy).pow(2));
            }
        }
        let d = if best == i64::MAX { 1e3 } else { (best as f64).sqrt() * spec.resolution as f64 };
        esdf.data[k] = if me { d as f32 } else { -(d as f32) };
    }
    esdf
}

fn grid10() -> GridSpec {
    GridSpec { nx: 100, ny: 100, resolution: 0.1, origin_x: 0.0, origin_y: -5.0 }
}

fn dist(a: [f32; 2], b: [f64; 2]) -> f64 {
    (a[0] as f64 - b[0]).hypot(a[1] as f64 - b[1])
}

struct Fixture {
    scene: Scene,
    classes: ClassGrid,
    esdf: Esdf,
}

fn fixture() -> Fixture {
    let scene = render(true);
    let (classes, esdf) = maps(grid10());
    Fixture { scene, classes, esdf }
}

fn anchor(f: &Fixture, dets: &[(String, [f32; 4])], params: &GoalParams, seed: u64, frame: u64) -> GoalSet {
    let pm = PointMap::new(W, H, &f.scene.points, None).unwrap();
    anchor_goals(&pm, &f.scene.leveling, &f.classes, &f.esdf, dets, params, seed, frame)
}

fn det(label: &str, b: [f32; 4]) -> (String, [f32; 4]) {
    (label.to_string(), b)
}

#[test]
fn near_side_waypoints_match_truth() {
    let f = fixture();
    let params = GoalParams::default();
    let standoff = params.object.standoff() as f64;
    let set = anchor(&f, &[det("box", box_bbox()), det("bin", cyl_bbox())], &params, 1, 0);
    assert!(set.dropped.is_empty(), "{:?}", set.dropped);
    assert_eq!(set.anchors.len(), 2);
    let eb = dist(set.goals[0].waypoint, box_truth(standoff));
    let ec = dist(set.goals[1].waypoint, cyl_truth(standoff));
    println!("box wp {:?} truth {:?} err {eb:.3}", set.goals[0].waypoint, box_truth(standoff));
    println!("cyl wp {:?} truth {:?} err {ec:.3}", set.goals[1].waypoint, cyl_truth(standoff));
    assert!(eb <= 0.10, "box waypoint error {eb}");
    assert!(ec <= 0.10, "cylinder waypoint error {ec}");
    for (a, g) in set.anchors.iter().zip(&set.goals) {
        assert_eq!(a.method, AnchorMethod::NearSide);
        assert_eq!(a.snap_distance, 0.0);
        assert_eq!(a.goal_index, g.index);
        // The waypoint is observed free space with room for the robot.
        let e = f.esdf.bilinear(g.waypoint[0] as f64, g.waypoint[1] as f64).unwrap();
        assert!(e >= 0.5, "waypoint ESDF {e}");
    }
    // The robust centre lies within the object's footprint extent (visible side biases it toward the robot).
    let cb = set.anchors[0].centre;
    assert!((BOX[0] as f32..=BOX[1] as f32).contains(&cb[0]) && (BOX[2] as f32..=BOX[3] as f32).contains(&cb[1]));
    let cc = set.anchors[1].centre;
    assert!(dist(cc, [CYL[0], CYL[1]]) <= CYL[2], "cylinder centre {cc:?}");
}

#[test]
fn background_inside_a_loose_box_does_not_pull_the_waypoint() {
    let f = fixture();
    let params = GoalParams::default();
    let standoff = params.object.standoff() as f64;
    let loose = pad(cyl_bbox(), 0.6);
    let set = anchor(&f, &[det("bin", loose)], &params, 1, 0);
    assert_eq!(set.n_object_goals(), 1, "{:?}", set.dropped);
    let e = dist(set.goals[0].waypoint, cyl_truth(standoff));
    assert!(e <= 0.10, "loose-box waypoint error {e}");

    // The test has teeth: the box really holds wall points that would drag a naive centroid far back.
    let lev = leveling();
    let (mut sx, mut sy, mut n, mut n_wall) = (0.0f64, 0.0f64, 0usize, 0usize);
    for v in (loose[1].max(0.0) as usize)..(loose[3].min(H as f32) as usize) {
        for u in (loose[0].max(0.0) as usize)..(loose[2].min(W as f32) as usize) {
            let p = f.scene.points[v * W + u];
            if !p[0].is_finite() {
                continue;
            }
            let q = lev.to_robot(p);
            if q[2] >= 0.1 {
                sx += q[0] as f64;
                sy += q[1] as f64;
                n += 1;
                n_wall += (q[0] > 8.0) as usize;
            }
        }
    }
    assert!(n_wall * 5 > n, "wall points {n_wall} of {n}");
    let naive = [sx / n as f64, sy / n as f64];
    assert!((naive[0] - CYL[0]).hypot(naive[1] - CYL[1]) > 1.0, "naive centroid {naive:?}");
}

#[test]
fn waypoint_is_the_same_without_the_wall() {
    // Removing the background changes the box's points but not the waypoint.
    let f = fixture();
    let params = GoalParams::default();
    let without = Fixture { scene: render(false), classes: f.classes.clone(), esdf: f.esdf.clone() };
    let b = pad(cyl_bbox(), 0.3);
    let a = anchor(&f, &[det("bin", b)], &params, 1, 0);
    let c = anchor(&without, &[det("bin", b)], &params, 1, 0);
    let d = dist(a.goals[0].waypoint, [c.goals[0].waypoint[0] as f64, c.goals[0].waypoint[1] as f64]);
    assert!(d <= 0.02, "{:?} vs {:?}", a.goals[0].waypoint, c.goals[0].waypoint);
}

#[test]
fn box_without_valid_points_is_dropped() {
    let f = fixture();
    // The top rows look at the sky above the wall: no valid points.
    let sky = [100.0, 0.0, 200.0, 6.0];
    assert!(f.scene.points[2 * W + 150][0].is_nan());
    let set = anchor(&f, &[det("cloud", sky)], &GoalParams::default(), 1, 0);
    assert_eq!(set.n_object_goals(), 0);
    assert_eq!(set.dropped.len(), 1);
    assert_eq!(set.dropped[0].reason, DropReason::NoValidPoints);
    assert_eq!(set.dropped[0].reason.code(), "no_valid_points");
    assert_eq!(set.dropped[0].reason.to_string(), "no valid points in the box");
    assert_eq!(set.dropped[0].label, "cloud");

    // A masked-out box is the same.
    let mask: Vec<u8> =
        (0..W * H).map(|i| if (i % W) >= 100 && (i % W) < 220 { 0 } else { 1 }).collect();
    let pm = PointMap::new(W, H, &f.scene.points, Some(&mask)).unwrap();
    let set = anchor_goals(
        &pm, &f.scene.leveling, &f.classes, &f.esdf, &[det("x", [120.0, 50.0, 200.0, 200.0])],
        &GoalParams::default(), 1, 0,
    );
    assert_eq!(set.dropped[0].reason.code(), "no_valid_points");
}

#[test]
fn invalid_boxes_are_dropped() {
    let f = fixture();
    let dets = [
        det("nan", [f32::NAN, 0.0, 10.0, 10.0]),
        det("flipped", [50.0, 50.0, 40.0, 60.0]),
        det("outside", [400.0, 10.0, 500.0, 50.0]),
        det("empty", [30.0, 30.0, 30.0, 60.0]),
    ];
    let set = anchor(&f, &dets, &GoalParams::default(), 1, 0);
    assert_eq!(set.dropped.len(), 4);
    assert!(set.dropped.iter().all(|d| d.reason == DropReason::InvalidBox), "{:?}", set.dropped);
}

#[test]
fn waypoint_outside_the_domain_is_dropped() {
    // A 6 m deep map: the wall (8.5 m) is beyond it, the box (4 m) is not.
    let spec = GridSpec { nx: 60, ny: 100, resolution: 0.1, origin_x: 0.0, origin_y: -5.0 };
    let (classes, esdf) = maps(spec);
    let f = Fixture { scene: render(true), classes, esdf };
    let wall = project_box(&[[WALL_X, -0.2, 1.6], [WALL_X, 0.2, 2.1]]);
    let set = anchor(&f, &[det("wall", wall), det("box", box_bbox())], &GoalParams::default(), 1, 0);
    assert_eq!(set.n_object_goals(), 1);
    assert_eq!(set.goals[0].label.as_deref(), Some("box"));
    let d = &set.dropped[0];
    assert_eq!(d.label, "wall");
    assert_eq!(d.reason.code(), "outside_domain");
    match d.reason {
        DropReason::OutsideDomain { x, .. } => assert!((x as f64 - (WALL_X - 0.75)).abs() < 0.1, "{x}"),
        ref r => panic!("{r:?}"),
    }
    assert!(d.reason.to_string().contains("outside the BEV domain"));
}

#[test]
fn unknown_goal_cells_snap_or_drop() {
    let f = fixture();
    let params = GoalParams::default();
    let truth = box_truth(params.object.standoff() as f64);
    let with_hole = |radius: f64| {
        let mut classes = f.classes.clone();
        for ix in 0..classes.spec.nx {
            for iy in 0..classes.spec.ny {
                let c = classes.spec.cell_centre(ix, iy);
                if (c[0] as f64 - truth[0]).hypot(c[1] as f64 - truth[1]) <= radius {
                    let i = classes.spec.index(ix, iy);
                    classes.data[i] = CellClass::Unknown as u8;
                }
            }
        }
        let esdf = esdf_of(&classes);
        Fixture { scene: render(true), classes, esdf }
    };
    // A small unobserved patch: the goal moves to the nearest free cell with room for the robot.
    let small = with_hole(0.15);
    let set = anchor(&small, &[det("box", box_bbox())], &params, 1, 0);
    assert_eq!(set.n_object_goals(), 1, "{:?}", set.dropped);
    let a = &set.anchors[0];
    let wp = set.goals[0].waypoint;
    assert!(a.snap_distance > 0.0 && a.snap_distance <= params.object.snap_radius);
    let (ix, iy) = small.classes.spec.cell_of(wp[0], wp[1]).unwrap();
    assert_eq!(small.classes.at(ix, iy), CellClass::Free as u8);
    assert!(small.esdf.at(ix, iy) >= params.object.min_clearance);

    // A large one: nothing within the snap radius, dropped as not reachable.
    let big = with_hole(1.2);
    let set = anchor(&big, &[det("box", box_bbox())], &params, 1, 0);
    assert_eq!(set.n_object_goals(), 0);
    assert_eq!(set.dropped[0].reason.code(), "not_reachable");
    assert!(set.dropped[0].reason.to_string().contains("unobserved"), "{}", set.dropped[0].reason);
}

#[test]
fn duplicates_and_the_goal_limit() {
    let f = fixture();
    let b = box_bbox();
    let shifted = [b[0] + 2.0, b[1] + 1.0, b[2] + 2.0, b[3] + 1.0];
    let set = anchor(
        &f,
        &[det("box", b), det("Box ", shifted), det("crate", b), det("bin", cyl_bbox())],
        &GoalParams::default(),
        1,
        0,
    );
    // The same label twice is one goal; another label on the same box is another text goal.
    assert_eq!(set.n_object_goals(), 3);
    assert_eq!(set.dropped.len(), 1);
    assert_eq!(set.dropped[0].reason, DropReason::Duplicate { of: 0 });
    assert_eq!(set.dropped[0].reason.to_string(), "duplicate of goal 0");

    let mut params = GoalParams::default();
    params.object.max_goals = 1;
    let set = anchor(&f, &[det("box", b), det("bin", cyl_bbox())], &params, 1, 0);
    assert_eq!(set.n_object_goals(), 1);
    assert_eq!(set.dropped[0].reason, DropReason::GoalLimit { max: 1 });
    assert_eq!(set.dropped[0].reason.code(), "goal_limit");
}

#[test]
fn flat_boxes_use_the_floor_or_are_dropped() {
    let f = fixture();
    // A "rug" box on the floor between the robot and the objects.
    let rug = project_box(&[[2.8, -0.4, 0.0], [3.4, 0.4, 0.0]]);
    let set = anchor(&f, &[det("rug", rug)], &GoalParams::default(), 1, 0);
    assert_eq!(set.n_object_goals(), 1, "{:?}", set.dropped);
    assert_eq!(set.anchors[0].method, AnchorMethod::Floor);
    assert!(dist(set.goals[0].waypoint, [3.1, 0.0]) < 0.15, "{:?}", set.goals[0].waypoint);

    let mut params = GoalParams::default();
    params.object.flat_object_fallback = false;
    let set = anchor(&f, &[det("rug", rug)], &params, 1, 0);
    assert_eq!(set.dropped[0].reason.code(), "too_few_points");
}

#[test]
fn free_space_goals_are_free_spread_and_deterministic() {
    let f = fixture();
    let params = GoalParams::default();
    let dets = [det("box", box_bbox()), det("bin", cyl_bbox())];
    let set = anchor(&f, &dets, &params, 7, 42);
    assert_eq!(set.goals.len(), DEFAULT_TOTAL_GOALS, "{:?}", set.free_space);
    for (i, g) in set.goals.iter().enumerate() {
        assert_eq!(g.index as usize, i);
        assert_eq!(g.kind, if i < 2 { GoalKind::Object } else { GoalKind::FreeSpace });
    }
    let fs = &params.free_space;
    for g in set.goals.iter().filter(|g| g.kind == GoalKind::FreeSpace) {
        assert!(g.label.is_none() && g.bbox.is_none());
        let (ix, iy) = f.classes.spec.cell_of(g.waypoint[0], g.waypoint[1]).unwrap();
        assert_eq!(f.classes.at(ix, iy), CellClass::Free as u8);
        let e = f.esdf.bilinear(g.waypoint[0] as f64, g.waypoint[1] as f64).unwrap();
        assert!(e >= fs.min_clearance as f64, "clearance {e}");
        let r = (g.waypoint[0] as f64).hypot(g.waypoint[1] as f64);
        assert!(r >= fs.min_distance as f64 && r <= fs.max_distance as f64, "distance {r}");
    }
    for (i, a) in set.goals.iter().enumerate() {
        for b in &set.goals[i + 1..] {
            let d = ((a.waypoint[0] - b.waypoint[0]) as f64).hypot((a.waypoint[1] - b.waypoint[1]) as f64);
            if b.kind == GoalKind::FreeSpace {
                assert!(d >= fs.min_spacing_floor as f64 - 1e-6, "spacing {d}");
            }
        }
    }
    // The first free-space goals keep the full spacing from everything before them.
    for (j, b) in set.goals.iter().enumerate().skip(2).take(8) {
        for a in &set.goals[..j] {
            let d = ((a.waypoint[0] - b.waypoint[0]) as f64).hypot((a.waypoint[1] - b.waypoint[1]) as f64);
            assert!(d >= fs.min_spacing as f64 - 1e-6, "goal {j}: spacing {d}");
        }
    }
    assert_eq!(set.free_space.requested, 18);
    assert_eq!(set.free_space.placed, 18);
    // Same key, same goals; another frame or seed, other goals.
    assert_eq!(anchor(&f, &dets, &params, 7, 42), set);
    assert_ne!(anchor(&f, &dets, &params, 7, 43).goals[2..], set.goals[2..]);
    assert_ne!(anchor(&f, &dets, &params, 8, 42).goals[2..], set.goals[2..]);

    let mut fixed = params.clone();
    fixed.free_space.count = FreeSpaceCount::Fixed(3);
    assert_eq!(anchor(&f, &dets, &fixed, 7, 42).goals.len(), 5);
}

#[test]
fn free_space_sampling_is_bounded_when_space_is_scarce() {
    let f = fixture();
    let mut params = GoalParams::default();
    params.free_space.min_spacing = 5.0;
    params.free_space.min_spacing_floor = 3.0;
    let set = anchor(&f, &[], &params, 1, 0);
    assert!(set.free_space.placed < 20 && set.free_space.placed >= 1, "{:?}", set.free_space);
    assert!(set.free_space.tries <= 2 * 20 * params.free_space.tries_per_goal);
    for (i, a) in set.goals.iter().enumerate() {
        for b in &set.goals[i + 1..] {
            let d = ((a.waypoint[0] - b.waypoint[0]) as f64).hypot((a.waypoint[1] - b.waypoint[1]) as f64);
            assert!(d >= 3.0 - 1e-6, "spacing {d}");
        }
    }
    // No free cell at all: no goals, no panic.
    let occupied = Grid::filled(f.classes.spec, CellClass::Occupied as u8);
    let esdf = Grid::filled(f.classes.spec, -1.0f32);
    let (goals, info) = sample_free_space_goals(&occupied, &esdf, &[], 20, &params.free_space, 1, 0);
    assert!(goals.is_empty());
    assert_eq!(info.candidates, 0);
}

#[test]
fn inconsistent_maps_drop_everything_without_panicking() {
    let f = fixture();
    let small = Grid::filled(GridSpec { nx: 10, ..grid10() }, 0.0f32);
    let pm = PointMap::new(W, H, &f.scene.points, None).unwrap();
    let set = anchor_goals(&pm, &f.scene.leveling, &f.classes, &small, &[det("box", box_bbox())],
        &GoalParams::default(), 1, 0);
    assert!(set.goals.is_empty());
    assert_eq!(set.dropped[0].reason.code(), "invalid_maps");
}

#[test]
fn modalities() {
    assert_eq!(GoalKind::Object.modalities(), &[Modality::Text, Modality::Box, Modality::Waypoint]);
    assert_eq!(GoalKind::FreeSpace.modalities(), &[Modality::Waypoint]);
    for m in Modality::ALL {
        assert_eq!(Modality::parse(m.as_str()), Some(m));
        assert_eq!(m.as_str().parse::<Modality>(), Ok(m));
    }
    assert_eq!(Modality::Waypoint.as_str(), "wp");
    assert!("image".parse::<Modality>().is_err());
    for k in [GoalKind::Object, GoalKind::FreeSpace] {
        assert_eq!(GoalKind::parse(k.as_str()), Some(k));
    }
}

#[test]
fn end_to_end_with_the_geometry_stage() {
    // The real geometry stage (RANSAC floor, levelling, BEV, visibility, ESDF) on the ray-cast frame, then
    // anchoring: the estimated levelling and maps still put the near-side waypoints on the truth.
    let scene = render(true);
    let pm = PointMap::new(W, H, &scene.points, None).unwrap();
    let params = vega_geometry::GeometryParams::default();
    let mut scratch = vega_geometry::GeometryScratch::default();
    let geo = vega_geometry::process_frame(&pm, &params, 3, &mut scratch).expect("geometry accepts the frame");
    assert!((geo.leveling.camera_height - CAM_H).abs() < 0.02, "{}", geo.leveling.camera_height);
    let goal_params = GoalParams::default();
    let dets = [det("box", box_bbox()), det("bin", cyl_bbox())];
    let set = anchor_goals(&pm, &geo.leveling, &geo.classes, &geo.esdf, &dets, &goal_params, 5, 9);
    assert_eq!(set.n_object_goals(), 2, "{:?}", set.dropped);
    let standoff = goal_params.object.standoff() as f64;
    let eb = dist(set.goals[0].waypoint, box_truth(standoff));
    let ec = dist(set.goals[1].waypoint, cyl_truth(standoff));
    println!("geometry stage: box err {eb:.3}, cylinder err {ec:.3}, snaps {:?}",
        set.anchors.iter().map(|a| a.snap_distance).collect::<Vec<_>>());
    assert!(eb <= 0.15 && ec <= 0.15, "box {eb}, cylinder {ec}");
    for g in &set.goals {
        let (ix, iy) = geo.classes.spec.cell_of(g.waypoint[0], g.waypoint[1]).unwrap();
        assert_eq!(geo.classes.at(ix, iy), CellClass::Free as u8, "goal {} {:?}", g.index, g.waypoint);
    }
    println!("free space: {:?}", set.free_space);
    assert_eq!(set.goals.len(), DEFAULT_TOTAL_GOALS, "{:?}", set.free_space);
}
