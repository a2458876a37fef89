//! Integration tests of vega-geometry, one module per topic.

use vega_geometry::bench::{Aabb, Scene};
use vega_geometry::*;

/// Brute-force signed ESDF, the paper's definition with the given policy.
fn brute_esdf(classes: &ClassGrid, policy: UnknownPolicy) -> Vec<f32> {
    let s = classes.spec;
    let res = s.resolution as f64;
    let diag = ((s.nx as f64 * res).hypot(s.ny as f64 * res)) as f32;
    let free = CellClass::Free as u8;
    let mut out = vec![0f32; s.len()];
    for ix in 0..s.nx {
        for iy in 0..s.ny {
            let c = classes.at(ix, iy);
            let target = |o: u8| {
                if c == free {
                    match policy {
                        UnknownPolicy::Paper => o == CellClass::Occupied as u8,
                        UnknownPolicy::UnknownIsObstacle => o != free,
                    }
                } else {
                    o == free
                }
            };
            let mut best = f64::INFINITY;
            for jx in 0..s.nx {
                for jy in 0..s.ny {
                    if target(classes.at(jx, jy)) {
                        let d = ((ix as f64 - jx as f64).powi(2) + (iy as f64 - jy as f64).powi(2))
                            .sqrt();
                        best = best.min(d);
                    }
                }
            }
            let mag = if best.is_finite() {
                (best * res) as f32
            } else {
                diag
            };
            out[s.index(ix, iy)] = if c == free { mag } else { -mag };
        }
    }
    out
}

fn spec(nx: usize, ny: usize, res: f32) -> GridSpec {
    GridSpec {
        nx,
        ny,
        resolution: res,
        origin_x: 0.0,
        origin_y: -(ny as f32) * res / 2.0,
    }
}

/// Exact EDT and signed ESDF against brute force, scipy's reference map, Lipschitz property.
mod esdf {
    use super::*;
    use proptest::prelude::*;

    fn class_grid() -> impl Strategy<Value = ClassGrid> {
        (1usize..14, 1usize..14, 0u8..5, any::<u64>()).prop_map(|(nx, ny, mode, seed)| {
            let s = spec(nx, ny, 0.05);
            let mut g = Grid::filled(s, CellClass::Unknown as u8);
            let mut state = seed | 1;
            for v in g.data.iter_mut() {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                *v = match mode {
                    0 => CellClass::Free as u8,
                    1 => CellClass::Occupied as u8,
                    2 => CellClass::Unknown as u8,
                    3 => (state % 3) as u8,
                    // mostly free with sparse obstacles and unknowns
                    _ => [0u8, 0, 0, 0, 0, 0, 1, 2][(state % 8) as usize],
                };
            }
            g
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(300))]
        #[test]
        fn equals_brute_force(g in class_grid()) {
            for policy in [UnknownPolicy::Paper, UnknownPolicy::UnknownIsObstacle] {
                let e = signed_esdf(&g, policy);
                let b = brute_esdf(&g, policy);
                prop_assert_eq!(e.spec, g.spec);
                for (i, (x, y)) in e.data.iter().zip(&b).enumerate() {
                    prop_assert!((x - y).abs() <= 1e-5, "cell {} esdf {} brute {} ({:?})", i, x, y, policy);
                }
            }
        }

        #[test]
        fn one_lipschitz_between_neighbouring_free_cells(g in class_grid()) {
            let e = signed_esdf(&g, UnknownPolicy::Paper);
            let s = g.spec;
            let free = CellClass::Free as u8;
            for ix in 0..s.nx {
                for iy in 0..s.ny {
                    for (jx, jy) in [(ix + 1, iy), (ix, iy + 1)] {
                        if jx < s.nx && jy < s.ny && g.at(ix, iy) == free && g.at(jx, jy) == free {
                            let d = (e.at(ix, iy) - e.at(jx, jy)).abs();
                            prop_assert!(d <= s.resolution + 1e-6, "jump {} at ({},{})", d, ix, iy);
                        }
                    }
                }
            }
        }

        #[test]
        fn edt_1d_equals_brute_force(f in proptest::collection::vec(prop_oneof![Just(u32::MAX), 0u32..400], 0..40)) {
            let mut out = vec![0u32; f.len()];
            edt_squared_1d(&f, &mut out, &mut EdtScratch::default());
            prop_assert_eq!(brute_1d(&f), out);
        }

        /// Plateaus and repeated values (what pass 1 of a binary image produces) exercise the pruning
        /// of sites that are at least as high as both neighbours.
        #[test]
        fn edt_1d_with_plateaus_equals_brute_force(f in proptest::collection::vec(prop_oneof![Just(u32::MAX), Just(0u32), Just(1), Just(4), Just(9), Just(16)], 0..60)) {
            let mut out = vec![0u32; f.len()];
            let mut scratch = EdtScratch::default();
            // twice with one scratch: reuse must not leak state between rows
            for _ in 0..2 {
                edt_squared_1d(&f, &mut out, &mut scratch);
                prop_assert_eq!(&brute_1d(&f), &out);
            }
        }

        /// Rows of at least 66 cells take the vectorised 64-cell site masks (and the overlapping last
        /// window), shorter rows the cell-by-cell path.
        #[test]
        fn edt_1d_long_rows_equal_brute_force(f in proptest::collection::vec(prop_oneof![Just(u32::MAX), Just(0u32), Just(1), Just(4), 0u32..3000], 60..300)) {
            let mut out = vec![0u32; f.len()];
            edt_squared_1d(&f, &mut out, &mut EdtScratch::default());
            prop_assert_eq!(brute_1d(&f), out);
        }

        /// The signed ESDF of grids with long rows (the vectorised site masks of pass 2) against brute
        /// force, both policies.
        #[test]
        fn wide_grids_equal_brute_force(nx in 1usize..7, ny in 60usize..200, mode in 0u8..3, seed in any::<u64>()) {
            let g = random_classes(nx, ny, mode, seed);
            for policy in [UnknownPolicy::Paper, UnknownPolicy::UnknownIsObstacle] {
                let e = signed_esdf(&g, policy);
                let b = brute_esdf(&g, policy);
                for (i, (x, y)) in e.data.iter().zip(&b).enumerate() {
                    prop_assert!((x - y).abs() <= 1e-5, "cell {} esdf {} brute {} ({:?})", i, x, y, policy);
                }
            }
        }

        #[test]
        fn edt_2d_squared_equals_brute_force(nx in 1usize..33, ny in 1usize..33, density in 0u64..6, seed in any::<u64>()) {
            let mut state = seed | 1;
            let feat: Vec<bool> = (0..nx * ny).map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                state % 64 < density * density
            }).collect();
            let mut out = Vec::new();
            edt_squared(nx, ny, |i| feat[i], &mut out, &mut EdtScratch::default());
            prop_assert_eq!(out.len(), nx * ny);
            for ix in 0..nx {
                for iy in 0..ny {
                    let mut best = u32::MAX;
                    for jx in 0..nx {
                        for jy in 0..ny {
                            if feat[jx * ny + jy] {
                                best = best.min((ix.abs_diff(jx).pow(2) + iy.abs_diff(jy).pow(2)) as u32);
                            }
                        }
                    }
                    prop_assert_eq!(out[ix * ny + iy], best, "cell ({}, {}) of {}×{}", ix, iy, nx, ny);
                }
            }
        }
    }

    #[test]
    fn degenerate_grids() {
        // all free: +diagonal; all occupied / unknown: −diagonal; single cell; 1×N
        let s = spec(3, 4, 0.1);
        let diag = (0.3f32).hypot(0.4);
        for (c, sign) in [
            (CellClass::Free, 1.0),
            (CellClass::Occupied, -1.0),
            (CellClass::Unknown, -1.0),
        ] {
            let e = signed_esdf(&Grid::filled(s, c as u8), UnknownPolicy::Paper);
            assert!(
                e.data.iter().all(|&v| (v - sign * diag).abs() < 1e-6),
                "{c:?}: {:?}",
                e.data
            );
        }
        let one = Grid::filled(spec(1, 1, 0.05), CellClass::Occupied as u8);
        assert_eq!(
            signed_esdf(&one, UnknownPolicy::Paper).data,
            vec![-(0.05f32).hypot(0.05)]
        );
        let mut row = Grid::filled(spec(1, 7, 0.5), CellClass::Free as u8);
        row.data[2] = CellClass::Occupied as u8;
        row.data[6] = CellClass::Unknown as u8;
        let e = signed_esdf(&row, UnknownPolicy::Paper);
        assert_eq!(e.data, vec![1.0, 0.5, -0.5, 0.5, 1.0, 1.5, -0.5]);
        let e = signed_esdf(&row, UnknownPolicy::UnknownIsObstacle);
        assert_eq!(e.data, vec![1.0, 0.5, -0.5, 0.5, 1.0, 0.5, -0.5]);
        // zero-size grid and a grid whose data does not match its spec do not panic
        let empty = Grid {
            spec: spec(0, 0, 0.05),
            data: vec![],
        };
        assert!(signed_esdf(&empty, UnknownPolicy::Paper).data.is_empty());
        let broken = Grid {
            spec: spec(2, 2, 0.05),
            data: vec![0u8],
        };
        assert_eq!(signed_esdf(&broken, UnknownPolicy::Paper).data.len(), 4);
    }

    #[test]
    fn mask_edt_matches_scipy_formula() {
        // (edt(free) − edt(!free)) · res equals the signed ESDF of an occupancy without unknowns
        let s = spec(23, 17, 0.05);
        let mut g = Grid::filled(s, CellClass::Free as u8);
        for (i, v) in g.data.iter_mut().enumerate() {
            if (i * 7919) % 13 == 0 || (i / 17 > 10 && i / 17 < 13 && i % 17 > 4) {
                *v = CellClass::Occupied as u8;
            }
        }
        let free: Vec<bool> = g.data.iter().map(|&c| c == 0).collect();
        let not_free: Vec<bool> = free.iter().map(|f| !f).collect();
        let a = edt(&free, &s).unwrap();
        let b = edt(&not_free, &s).unwrap();
        let e = signed_esdf(&g, UnknownPolicy::Paper);
        for i in 0..s.len() {
            assert!((a[i] - b[i] - e.data[i]).abs() < 1e-6);
        }
        assert!(edt(&free[1..], &s).is_err());
    }

    /// The reference MPPI map (`shared/reference/mppi/data/esdf_200.npy`, made with scipy) rebuilt from its
    /// obstacle list.
    #[test]
    fn equals_scipy_reference_map() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../../shared/reference/mppi/data");
        let Ok(bytes) = std::fs::read(dir.join("esdf_200.npy")) else {
            assert!(
                std::env::var("CI").as_deref() != Ok("true"),
                "shared/ reference data missing under CI"
            );
            eprintln!("skipping: {} not found", dir.display());
            return;
        };
        // .npy v1: magic, version, u16 header length, header, little-endian f32 data
        let hlen = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        let header = std::str::from_utf8(&bytes[10..10 + hlen]).unwrap();
        assert!(
            header.contains("<f4") && header.contains("(200, 200)") && header.contains("False"),
            "{header}"
        );
        let data: Vec<f32> = bytes[10 + hlen..]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        let s = GridSpec::default();
        let circles = [
            (3.0, 0.3, 0.6),
            (6.0, 2.2, 0.6),
            (7.5, -3.5, 0.6),
            (2.2, -2.6, 0.5),
        ];
        let boxes = [
            (5.0, 5.6, -3.0, -1.2),
            (4.0, 4.5, 1.4, 3.6),
            (6.6, 7.0, -0.4, 1.2),
        ];
        let mut g = Grid::filled(s, CellClass::Free as u8);
        for ix in 0..200 {
            for iy in 0..200 {
                let x = 0.0 + (ix as f64 + 0.5) * 0.05;
                let y = -5.0 + (iy as f64 + 0.5) * 0.05;
                let occ = circles.iter().any(|&(cx, cy, r): &(f64, f64, f64)| {
                    (x - cx).powi(2) + (y - cy).powi(2) <= r * r
                }) || boxes
                    .iter()
                    .any(|&(x0, x1, y0, y1)| x >= x0 && x <= x1 && y >= y0 && y <= y1);
                if occ {
                    g.data[s.index(ix, iy)] = CellClass::Occupied as u8;
                }
            }
        }
        let e = signed_esdf(&g, UnknownPolicy::Paper);
        let max_err = e
            .data
            .iter()
            .zip(&data)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(max_err <= 1e-6, "max |ours − scipy| = {max_err}");
    }
}

/// The reference bilinear lookup (common.py) at corners, edges, centres and outside.
mod bilinear {
    use super::*;

    #[test]
    fn matches_hand_computation() {
        let s = GridSpec {
            nx: 3,
            ny: 2,
            resolution: 0.5,
            origin_x: 1.0,
            origin_y: -1.0,
        };
        // value = 10·ix + iy
        let mut g = Grid::filled(s, 0f32);
        for ix in 0..3 {
            for iy in 0..2 {
                g.data[s.index(ix, iy)] = (10 * ix + iy) as f32;
            }
        }
        let near = |a: Option<f64>, b: f64| a.is_some_and(|a| (a - b).abs() < 1e-9);
        // cell centres
        assert!(near(g.bilinear(1.25, -0.75), 0.0));
        assert!(near(g.bilinear(1.75, -0.25), 11.0));
        // midway between centres: fx = 0.5, fy = 0.5
        assert!(near(g.bilinear(1.5, -0.5), 5.5));
        // lower-left domain corner: fx, fy clamp to 0
        assert!(near(g.bilinear(1.0, -1.0), 0.0));
        // upper-right domain corner (closed domain): fx clamps to 2, i0 = 1, tx = 1; fy to 1, j0 = 0, ty = 1
        assert!(near(g.bilinear(2.5, 0.0), 21.0));
        // right edge between rows: x = 2.5 (fx = 2.5 → 2), y = −0.6 (fy = 0.3)
        assert!(near(g.bilinear(2.5, -0.6), 20.3));
        // interior: x = 2.1 → fx = 1.7 (i0 1, tx .7); y = −0.4 → fy = .7
        assert!(near(g.bilinear(2.1, -0.4), 10.0 * 1.7 + 0.7));
        // just outside every edge
        for (x, y) in [
            (0.999, -0.5),
            (2.501, -0.5),
            (1.5, -1.001),
            (1.5, 0.001),
            (f64::NAN, 0.0),
        ] {
            assert_eq!(g.bilinear(x, y), None, "({x}, {y})");
        }
        // a grid with fewer than 2 cells along an axis has no bilinear lookup
        let thin = Grid::filled(GridSpec { nx: 1, ny: 4, ..s }, 1f32);
        assert_eq!(thin.bilinear(1.2, -0.5), None);
    }
}

fn fit(
    pts: &[[f32; 3]],
    mask: &[u8],
    w: usize,
    h: usize,
    seed: u64,
) -> Result<GroundPlane, GeometryReject> {
    let pm = PointMap::new(w, h, pts, Some(mask)).unwrap();
    fit_ground_plane(
        &pm,
        &RansacParams::default(),
        seed,
        &mut GeometryScratch::default(),
    )
}

fn angle_deg(a: [f64; 3], b: [f64; 3]) -> f64 {
    (a[0] * b[0] + a[1] * b[1] + a[2] * b[2])
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

/// Ground-plane accuracy, floor-vs-table/wall choice, equivariance, degenerate inputs.
mod plane {
    use super::*;
    use proptest::prelude::*;

    fn random_scene(seed: u64) -> Scene {
        let mut s = Scene::random_indoor(seed);
        let u = |k: u64| {
            (seed
                .wrapping_mul(0x9E37_79B9_7F4A_7C15)
                .wrapping_add(k * 0xD1B5_4A32_D192_ED03)
                >> 11) as f64
                / (1u64 << 53) as f64
        };
        s.camera_height = 0.3 + 1.5 * u(1);
        s.pitch = (2.0 + 23.0 * u(2)).to_radians();
        s.roll = (-6.0 + 12.0 * u(3)).to_radians();
        s.outlier_fraction = 0.02;
        s.noise_std = 0.005;
        s
    }

    #[test]
    fn synthetic_floor_within_half_degree_and_two_cm() {
        for seed in 0..16u64 {
            let scene = random_scene(seed);
            let (pts, mask) = scene.render(320, 240, seed);
            let p = fit(&pts, &mask, 320, 240, seed).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
            let (n, d) = scene.floor_plane();
            let ang = angle_deg(p.normal, n);
            assert!(ang < 0.5, "seed {seed}: normal off by {ang}°");
            assert!(
                (p.offset - d).abs() < 0.02,
                "seed {seed}: height {} vs {d}",
                p.offset
            );
            assert!(p.inlier_ratio > 0.2 && p.rms_residual < 0.02, "{p:?}");
        }
    }

    /// A plane whose inliers spread evenly over the threshold band (a slice through structure, the
    /// signature of the tilted planes that cut people and walls) is not a floor, even though it passes
    /// every other floor test; the same floor with concentrated (Gaussian) noise is accepted.
    #[test]
    fn evenly_spread_band_is_not_a_floor() {
        let scene = Scene::default();
        let (pts, mask) = scene.render(320, 240, 1);
        let (n, d) = scene.floor_plane();
        let mut st = 0x2545_F491_4F6C_DD1Du64;
        let mut unit = || {
            st ^= st << 13;
            st ^= st >> 7;
            st ^= st << 17;
            (st >> 11) as f64 / (1u64 << 53) as f64
        };
        // every point displaced along the floor normal by a uniform offset in ±5 cm
        let slab: Vec<[f32; 3]> = pts
            .iter()
            .map(|p| {
                let u = (unit() - 0.5) * 0.10;
                [0, 1, 2].map(|k| p[k] + (n[k] * u) as f32)
            })
            .collect();
        match fit(&slab, &mask, 320, 240, 0) {
            Err(e @ GeometryReject::NotFloorLike { why, .. }) => {
                assert!(why.contains("evenly"), "{e}");
                assert_eq!(e.code(), "plane_not_floor");
            }
            other => panic!("{other:?}"),
        }
        // Gaussian offsets of σ = 1.5 cm along the normal (a quarter of them beyond half the threshold)
        let gauss: Vec<[f32; 3]> = pts
            .iter()
            .map(|p| {
                let (u1, u2) = (unit().max(1e-300), unit());
                let g = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos() * 0.015;
                [0, 1, 2].map(|k| p[k] + (n[k] * g) as f32)
            })
            .collect();
        let p = fit(&gauss, &mask, 320, 240, 0).expect("a noisy floor is a floor");
        assert!(
            angle_deg(p.normal, n) < 0.5 && (p.offset - d).abs() < 0.02,
            "{p:?}"
        );
    }

    #[test]
    fn deterministic_for_a_seed() {
        let scene = random_scene(5);
        let (pts, mask) = scene.render(160, 120, 5);
        assert_eq!(fit(&pts, &mask, 160, 120, 9), fit(&pts, &mask, 160, 120, 9));
    }

    #[test]
    fn table_top_is_not_the_floor() {
        // a large table top 0.75 m high fills most of the lower view; the floor shows around it
        let scene = Scene {
            camera_height: 1.4,
            pitch: 35f64.to_radians() * 0.8,
            boxes: vec![Aabb {
                min: [0.6, -1.0, 0.72],
                max: [3.0, 1.0, 0.75],
            }],
            noise_std: 0.003,
            outlier_fraction: 0.01,
            ..Scene::default()
        };
        let (pts, mask) = scene.render(320, 240, 1);
        // check that the table top really dominates
        let table = pts
            .iter()
            .filter(|p| scene_height(&scene, **p).is_some_and(|z| (z - 0.75).abs() < 0.02))
            .count();
        let floor = pts
            .iter()
            .filter(|p| scene_height(&scene, **p).is_some_and(|z| z.abs() < 0.02))
            .count();
        assert!(table > floor, "table {table} floor {floor}");
        let p = fit(&pts, &mask, 320, 240, 3).unwrap();
        let (n, d) = scene.floor_plane();
        assert!(
            angle_deg(p.normal, n) < 0.5 && (p.offset - d).abs() < 0.02,
            "{p:?} vs {d}"
        );
    }

    fn scene_height(scene: &Scene, p: [f32; 3]) -> Option<f64> {
        let (n, d) = scene.floor_plane();
        p[0].is_finite()
            .then(|| n[0] * p[0] as f64 + n[1] * p[1] as f64 + n[2] * p[2] as f64 + d)
    }

    #[test]
    fn wall_filling_most_of_the_view_leaves_the_floor() {
        let scene = Scene {
            camera_height: 1.2,
            pitch: 0.1,
            boxes: vec![Aabb {
                min: [3.0, -10.0, 0.0],
                max: [3.2, 10.0, 4.0],
            }],
            noise_std: 0.003,
            ..Scene::default()
        };
        let (pts, mask) = scene.render(320, 240, 2);
        let wall = pts
            .iter()
            .filter(|p| scene_height(&scene, **p).is_some_and(|z| z > 0.05))
            .count();
        assert!(
            wall * 2 > pts.len(),
            "the wall should fill most of the view: {wall}"
        );
        let p = fit(&pts, &mask, 320, 240, 4).unwrap();
        let (n, d) = scene.floor_plane();
        assert!(
            angle_deg(p.normal, n) < 0.5 && (p.offset - d).abs() < 0.02,
            "{p:?}"
        );
    }

    #[test]
    fn wall_alone_is_rejected() {
        let scene = Scene {
            floor: false,
            boxes: vec![Aabb {
                min: [2.0, -10.0, -5.0],
                max: [2.2, 10.0, 5.0],
            }],
            noise_std: 0.003,
            ..Scene::default()
        };
        let (pts, mask) = scene.render(160, 120, 2);
        let e = fit(&pts, &mask, 160, 120, 4).unwrap_err();
        assert_eq!(e.code(), "plane_not_floor", "{e}");
        assert!(e.to_string().contains('°'), "{e}");
    }

    #[test]
    fn ceiling_alone_is_rejected() {
        let scene = Scene {
            floor: false,
            pitch: -0.2,
            boxes: vec![Aabb {
                min: [-20.0, -20.0, 2.5],
                max: [20.0, 20.0, 2.6],
            }],
            ..Scene::default()
        };
        let (pts, mask) = scene.render(160, 120, 2);
        assert_eq!(
            fit(&pts, &mask, 160, 120, 4).unwrap_err().code(),
            "plane_not_floor"
        );
    }

    #[test]
    fn degenerate_inputs_are_typed() {
        let mut s = GeometryScratch::default();
        let rp = RansacParams::default();
        let nan = vec![[f32::NAN; 3]; 64 * 48];
        let pm = PointMap::new(64, 48, &nan, None).unwrap();
        assert_eq!(
            fit_ground_plane(&pm, &rp, 0, &mut s).unwrap_err().code(),
            "too_few_valid_points"
        );
        // empty mask over good points
        let (pts, _) = Scene::default().render(64, 48, 0);
        let zeros = vec![0u8; 64 * 48];
        let pm = PointMap::new(64, 48, &pts, Some(&zeros)).unwrap();
        let e = fit_ground_plane(&pm, &rp, 0, &mut s).unwrap_err();
        assert_eq!(
            e,
            GeometryReject::TooFewValidPoints {
                n_valid: 0,
                min_valid: rp.min_valid_points
            }
        );
        // three points (even with a permissive minimum)
        let three = [[0.0, 1.0, 2.0], [1.0, 1.0, 3.0], [-1.0, 1.0, 4.0]];
        let pm = PointMap::new(3, 1, &three, None).unwrap();
        assert_eq!(
            fit_ground_plane(&pm, &rp, 0, &mut s).unwrap_err().code(),
            "too_few_valid_points"
        );
        let loose = RansacParams {
            min_valid_points: 3,
            min_inliers: 3,
            min_inlier_fraction: 0.5,
            ..rp
        };
        let r = fit_ground_plane(&pm, &loose, 0, &mut s);
        assert!(r.is_ok() || r.is_err()); // any typed outcome, no panic
        // zero-size map
        let pm = PointMap::new(0, 0, &[], None).unwrap();
        assert_eq!(
            fit_ground_plane(&pm, &rp, 0, &mut s).unwrap_err().code(),
            "too_few_valid_points"
        );
        // all points identical, collinear points, huge finite coordinates
        let same = vec![[0.5f32, 1.0, 2.0]; 4000];
        let pm = PointMap::new(80, 50, &same, None).unwrap();
        assert_eq!(
            fit_ground_plane(&pm, &rp, 0, &mut s).unwrap_err().code(),
            "no_plane"
        );
        let line: Vec<[f32; 3]> = (0..4000)
            .map(|i| [0.0, 1.0, 1.0 + i as f32 * 0.001])
            .collect();
        let pm = PointMap::new(80, 50, &line, None).unwrap();
        assert_eq!(
            fit_ground_plane(&pm, &rp, 0, &mut s).unwrap_err().code(),
            "no_plane"
        );
        let huge: Vec<[f32; 3]> = (0..4000)
            .map(|i| [i as f32 * 1e35, 3e38, -(i as f32) * 1e34])
            .collect();
        let pm = PointMap::new(80, 50, &huge, None).unwrap();
        assert!(fit_ground_plane(&pm, &rp, 0, &mut s).is_err());
        // invalid params are typed too
        let bad = RansacParams {
            inlier_threshold: f64::NAN,
            ..rp
        };
        assert_eq!(
            fit_ground_plane(&pm, &bad, 0, &mut s).unwrap_err().code(),
            "invalid_params"
        );
    }

    fn rot(ax: f64, ay: f64, az: f64) -> [[f64; 3]; 3] {
        let (sa, ca) = ax.sin_cos();
        let (sb, cb) = ay.sin_cos();
        let (sc, cc) = az.sin_cos();
        let rx = [[1.0, 0.0, 0.0], [0.0, ca, -sa], [0.0, sa, ca]];
        let ry = [[cb, 0.0, sb], [0.0, 1.0, 0.0], [-sb, 0.0, cb]];
        let rz = [[cc, -sc, 0.0], [sc, cc, 0.0], [0.0, 0.0, 1.0]];
        let mul = |a: [[f64; 3]; 3], b: [[f64; 3]; 3]| {
            let mut m = [[0.0; 3]; 3];
            for i in 0..3 {
                for j in 0..3 {
                    m[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
                }
            }
            m
        };
        mul(rz, mul(ry, rx))
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]
        /// Moving the camera-frame points rigidly, p' = R p + t, moves the fitted plane the same way:
        /// n' = R n, d' = d − n'·t (small motions keep the plane floor-like).
        #[test]
        fn equivariant_under_rigid_motions(
            seed in 0u64..1000, ax in -0.1f64..0.1, ay in -0.1f64..0.1, az in -0.1f64..0.1,
            tx in -0.2f64..0.2, ty in -0.2f64..0.2, tz in -0.2f64..0.2,
        ) {
            let scene = random_scene(seed);
            let (pts, mask) = scene.render(160, 120, seed);
            let p = fit(&pts, &mask, 160, 120, seed).unwrap();
            let r = rot(ax, ay, az);
            // the motion must keep the floor acceptable (a 0.3 m camera moved 0.2 m down is "on the
            // floor" and rightly rejected): judged from the *expected* plane, so a bad fit still fails
            let n = p.normal;
            let rn = [0, 1, 2].map(|i| r[i][0] * n[0] + r[i][1] * n[1] + r[i][2] * n[2]);
            let d2 = p.offset - (rn[0] * tx + rn[1] * ty + rn[2] * tz);
            let rp = vega_geometry::RansacParams::default();
            prop_assume!(d2 >= rp.min_camera_height + 0.05 && d2 <= rp.max_camera_height - 0.05);
            prop_assume!((-rn[1]).clamp(-1.0, 1.0).acos().to_degrees() <= rp.max_tilt_deg - 2.0);
            let moved: Vec<[f32; 3]> = pts.iter().map(|q| {
                let q = [q[0] as f64, q[1] as f64, q[2] as f64];
                let m = |i: usize| (r[i][0] * q[0] + r[i][1] * q[1] + r[i][2] * q[2]) + [tx, ty, tz][i];
                [m(0) as f32, m(1) as f32, m(2) as f32]
            }).collect();
            let p2 = fit(&moved, &mask, 160, 120, seed).unwrap();
            prop_assert!(angle_deg(p2.normal, rn) < 0.05, "normal {:?} vs {:?}", p2.normal, rn);
            prop_assert!((p2.offset - d2).abs() < 1e-3, "offset {} vs {}", p2.offset, d2);
        }
    }
}

/// Levelling: pose and robot frame of known planes, looking straight down.
mod level {
    use super::*;

    #[test]
    fn recovers_pose_and_maps_the_world() {
        for (h, pitch, roll) in [
            (1.2, 0.2, 0.0),
            (0.5, 0.0, 0.05),
            (2.0, 0.6, -0.1),
            (1.0, -0.1, 0.3),
        ] {
            let scene = Scene {
                camera_height: h,
                pitch,
                roll,
                ..Scene::default()
            };
            let l = level(&scene.ground_plane(), &LevelParams::default()).unwrap();
            assert!((l.camera_height - h).abs() < 1e-12);
            assert!(
                (l.pitch - pitch).abs() < 1e-9 && (l.roll - roll).abs() < 1e-9,
                "{l:?}"
            );
            for w in [[2.0, 0.5, 0.0], [5.0, -1.0, 0.7], [0.3, 0.0, 1.5]] {
                let c = scene.world_to_camera(w);
                let r = l.to_robot([c[0] as f32, c[1] as f32, c[2] as f32]);
                for k in 0..3 {
                    assert!((r[k] as f64 - w[k]).abs() < 1e-5, "{w:?} -> {r:?}");
                }
            }
            // a proper rotation
            let m = l.rotation;
            let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
                - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
                + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
            assert!((det - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn looking_straight_down_is_rejected() {
        let plane = GroundPlane {
            normal: [0.0, -0.02, -1.0],
            offset: 1.0,
            n_inliers: 0,
            inlier_ratio: 0.0,
            rms_residual: 0.0,
        };
        let e = level(&plane, &LevelParams::default()).unwrap_err();
        assert_eq!(e.code(), "looking_straight_down");
        let zero = GroundPlane {
            normal: [0.0; 3],
            ..plane
        };
        assert_eq!(
            level(&zero, &LevelParams::default()).unwrap_err().code(),
            "invalid_params"
        );
    }
}

/// BEV occupancy, visibility classes, blind spot, start clearance.
mod visibility {
    use super::*;

    fn run(scene: &Scene, params: &GeometryParams) -> FrameGeometry {
        let (pts, mask) = scene.render(320, 240, 7);
        let pm = PointMap::new(320, 240, &pts, Some(&mask)).unwrap();
        process_frame(&pm, params, 1, &mut GeometryScratch::default()).unwrap()
    }

    #[test]
    fn empty_flat_floor_has_a_free_start() {
        let scene = Scene {
            camera_height: 1.3,
            pitch: 0.2,
            ..Scene::default()
        };
        let g = run(&scene, &GeometryParams::default());
        assert_eq!(g.counts.occupied, 0);
        for (x, y) in [(0.0, 0.0), (0.5, 0.0), (1.0, 0.0), (4.0, 0.5)] {
            let v = g.esdf.bilinear(x, y).unwrap();
            assert!(v > 0.5, "ESDF({x}, {y}) = {v}");
        }
        // straight ahead the floor is seen to the far edge; behind the camera's side limits it is unknown
        let s = g.classes.spec;
        let (ix, iy) = s.cell_of(9.0, 0.0).unwrap();
        assert_eq!(g.classes.at(ix, iy), CellClass::Free as u8);
        let (ix, iy) = s.cell_of(0.5, 4.5).unwrap();
        assert_eq!(g.classes.at(ix, iy), CellClass::Unknown as u8);
    }

    #[test]
    fn blind_spot_rule_is_configurable() {
        let scene = Scene {
            camera_height: 1.5,
            pitch: 0.0,
            ..Scene::default()
        };
        let mut params = GeometryParams::default();
        let g = run(&scene, &params);
        let s = g.classes.spec;
        // the lowest ray meets the floor ≈ h / tan(vfov/2) ≈ 3.9 m ahead
        let (ix, iy) = s.cell_of(2.0, 0.0).unwrap();
        assert_eq!(g.classes.at(ix, iy), CellClass::Free as u8);
        params.visibility.blind_spot = BlindSpot::Unknown;
        let g2 = run(&scene, &params);
        assert_eq!(g2.classes.at(ix, iy), CellClass::Unknown as u8);
        // the footprint disc stays free, far floor is free in both
        let (jx, jy) = s.cell_of(0.1, 0.0).unwrap();
        assert_eq!(g2.classes.at(jx, jy), CellClass::Free as u8);
        let (jx, jy) = s.cell_of(6.0, 0.0).unwrap();
        assert_eq!(g2.classes.at(jx, jy), CellClass::Free as u8);
        assert!(g2.counts.free < g.counts.free);
    }

    #[test]
    fn boxes_are_occupied_and_cast_unknown_shadows() {
        let scene = Scene {
            camera_height: 1.2,
            pitch: 0.15,
            boxes: vec![Aabb {
                min: [3.0, -0.5, 0.0],
                max: [3.5, 0.5, 0.6],
            }],
            ..Scene::default()
        };
        let g = run(&scene, &GeometryParams::default());
        let s = g.classes.spec;
        let class = |x: f32, y: f32| {
            let (ix, iy) = s.cell_of(x, y).unwrap();
            CellClass::from_u8(g.classes.at(ix, iy)).unwrap()
        };
        // the visible front face is occupied; the floor before it free; the floor hidden behind it unknown
        assert_eq!(class(3.02, 0.0), CellClass::Occupied);
        assert_eq!(class(2.5, 0.0), CellClass::Free);
        assert_eq!(class(4.2, 0.0), CellClass::Unknown);
        // beside the box the floor is free far away
        assert_eq!(class(4.2, 1.5), CellClass::Free);
        // the ESDF is negative in the box face cells and positive with the right distance in front
        let e = g.esdf.bilinear(2.5, 0.0).unwrap();
        assert!((e - 0.5).abs() < 0.06, "ESDF in front of the box {e}");
        assert!(g.n_obstacle_points > 100);
        // the counts add up
        assert_eq!(
            g.counts.free + g.counts.occupied + g.counts.unknown,
            s.len()
        );
        // the permissive free rule frees the shadow (rays pass over the 0.6 m box, under z_max)
        let mut p = GeometryParams::default();
        p.visibility.free_below = Some(p.bev.z_max);
        let g2 = run(&scene, &p);
        let (ix, iy) = s.cell_of(4.2, 0.0).unwrap();
        assert_eq!(g2.classes.at(ix, iy), CellClass::Free as u8);
    }

    /// Frames with at least `VIS_PARALLEL_MIN_POINTS` valid points accumulate visibility on two threads:
    /// classes, counts and obstacle points are identical to one thread (and so is the ESDF).
    #[test]
    fn two_thread_visibility_equals_one_thread() {
        for seed in [1u64, 4, 9] {
            let scene = Scene::random_indoor(seed);
            let (pts, mask) = scene.render(320, 240, seed);
            let pm = PointMap::new(320, 240, &pts, Some(&mask)).unwrap();
            let params = GeometryParams::default();
            let run = |threads| {
                pool(threads).install(|| process_frame(&pm, &params, 0, &mut GeometryScratch::default()).unwrap())
            };
            let (one, two) = (run(1), run(2));
            assert!(one.n_valid >= vega_geometry::VIS_PARALLEL_MIN_POINTS, "seed {seed}: the two-thread path runs");
            assert!(one.n_obstacle_points > 0, "seed {seed}: obstacles in view");
            assert_eq!(one.classes.data, two.classes.data, "seed {seed}");
            assert_eq!(one.counts, two.counts, "seed {seed}");
            assert_eq!(one.n_obstacle_points, two.n_obstacle_points, "seed {seed}");
            assert_eq!(esdf_bits(&one.esdf), esdf_bits(&two.esdf), "seed {seed}");
            // and the scratch is reusable: a second frame through the same scratch gives the same answer
            let mut scratch = GeometryScratch::default();
            let again = pool(2).install(|| {
                process_frame(&pm, &params, 0, &mut scratch).unwrap();
                process_frame(&pm, &params, 0, &mut scratch).unwrap()
            });
            assert_eq!(again.classes.data, one.classes.data, "seed {seed}: reused scratch");
        }
    }

    /// The polar difference-array visibility agrees with a brute-force march of every ray through the grid
    /// (blind spot and footprint off, so only ray evidence counts).
    #[test]
    fn polar_visibility_agrees_with_ray_marching() {
        let scene = Scene::random_indoor(4);
        let (pts, mask) = scene.render(320, 240, 4);
        let pm = PointMap::new(320, 240, &pts, Some(&mask)).unwrap();
        let mut params = GeometryParams::default();
        params.visibility.blind_spot = BlindSpot::Unknown;
        params.visibility.footprint_radius = 0.0;
        let g = process_frame(&pm, &params, 0, &mut GeometryScratch::default()).unwrap();
        let s = g.classes.spec;
        let (zmin, h) = (params.bev.z_min, g.leveling.camera_height as f32);
        let mut brute = vec![false; s.len()];
        for i in 0..pm.len() {
            let Some(p) = pm.get(i) else { continue };
            let [x, y, z] = g.leveling.to_robot(p);
            let rho = x.hypot(y);
            if z >= zmin || rho < 1e-3 {
                continue; // only floor points free anything when the free height is z_min < h
            }
            let s_enter = rho * (h - zmin) / (h - z);
            let s_end = if z < 0.0 { rho * h / (h - z) } else { rho };
            let mut t = s_enter;
            while t <= s_end {
                if let Some((ix, iy)) = s.cell_of(x * t / rho, y * t / rho) {
                    brute[s.index(ix, iy)] = true;
                }
                t += 0.005;
            }
        }
        let ours: Vec<bool> = g
            .classes
            .data
            .iter()
            .map(|&c| c == CellClass::Free as u8)
            .collect();
        let occ: Vec<bool> = g
            .classes
            .data
            .iter()
            .map(|&c| c == CellClass::Occupied as u8)
            .collect();
        let (mut inter, mut union) = (0usize, 0usize);
        for i in 0..s.len() {
            if occ[i] {
                continue;
            }
            inter += (ours[i] && brute[i]) as usize;
            union += (ours[i] || brute[i]) as usize;
        }
        let iou = inter as f64 / union.max(1) as f64;
        eprintln!("free-space IoU polar vs ray march: {iou:.4} over {union} cells");
        assert!(
            union > 5000 && iou > 0.9,
            "free-space IoU {iou} over {union} cells"
        );
    }

    #[test]
    fn occupancy_matches_point_counts() {
        let scene = Scene::random_indoor(3);
        let (pts, mask) = scene.render(320, 240, 3);
        let pm = PointMap::new(320, 240, &pts, Some(&mask)).unwrap();
        let params = GeometryParams::default();
        let g = process_frame(&pm, &params, 0, &mut GeometryScratch::default()).unwrap();
        let occ = bev_occupancy(&pm, &g.leveling, &params.bev);
        assert_eq!(occ.n_obstacle_points, g.n_obstacle_points);
        let s = params.bev.grid;
        for ix in 0..s.nx {
            for iy in 0..s.ny {
                let o = occ.is_occupied(ix, iy, params.bev.min_points_per_cell);
                assert_eq!(o, g.classes.at(ix, iy) == CellClass::Occupied as u8);
            }
        }
        // and every box footprint seen from the front has occupied cells
        assert!(g.counts.occupied > 50);
    }

    /// `process_frame` feeds visibility the valid points the plane fit gathered; the public
    /// `visibility` gathers them itself. Masked-out and non-finite pixels must drop out of both alike.
    #[test]
    fn visibility_from_the_plane_scratch_equals_the_public_path() {
        for seed in 0..3u64 {
            let scene = Scene::random_indoor(seed);
            let (mut pts, mut mask) = scene.render(320, 240, seed);
            for i in (0..pts.len()).step_by(97) {
                mask[i] = 0;
            }
            for i in (0..pts.len()).step_by(101) {
                pts[i][(i / 101) % 3] = if i % 2 == 0 { f32::INFINITY } else { f32::NAN };
                mask[i] = 1;
            }
            let pm = PointMap::new(320, 240, &pts, Some(&mask)).unwrap();
            let params = GeometryParams::default();
            let g = process_frame(&pm, &params, seed, &mut GeometryScratch::default()).unwrap();
            let v = visibility(
                &pm,
                &g.leveling,
                &params.bev,
                &params.visibility,
                &mut GeometryScratch::default(),
            )
            .unwrap();
            assert_eq!(v.classes, g.classes, "seed {seed}");
            assert_eq!(v.counts, g.counts, "seed {seed}");
            assert_eq!(v.n_obstacle_points, g.n_obstacle_points, "seed {seed}");
            let n_valid = (0..pm.len()).filter(|&i| pm.is_valid(i)).count();
            assert_eq!(g.n_valid, n_valid, "seed {seed}");
        }
    }

    #[test]
    fn scratch_reuse_gives_identical_results() {
        let mut scratch = GeometryScratch::default();
        let params = GeometryParams::default();
        let mut first = Vec::new();
        for round in 0..2 {
            for seed in 0..3u64 {
                let (pts, mask) = Scene::random_indoor(seed).render(160, 120, seed);
                let pm = PointMap::new(160, 120, &pts, Some(&mask)).unwrap();
                let mut g = process_frame(&pm, &params, seed, &mut scratch).unwrap();
                g.timings = StageTimings::default();
                if round == 0 {
                    first.push(g);
                } else {
                    assert_eq!(first[seed as usize], g);
                }
            }
        }
    }
}

/// `process_frame` rejects, codes and messages.
mod pipeline {
    use super::*;

    #[test]
    fn rejects_are_typed_and_never_panic() {
        let params = GeometryParams::default();
        let mut s = GeometryScratch::default();
        let pm = PointMap::new(0, 0, &[], None).unwrap();
        let e = process_frame(&pm, &params, 0, &mut s).unwrap_err();
        assert_eq!(e.code(), "too_few_valid_points");
        assert!(e.to_string().contains("0 valid points"), "{e}");
        let (pts, mask) = Scene::default().render(160, 120, 0);
        let pm = PointMap::new(160, 120, &pts, Some(&mask)).unwrap();
        for bad in [
            GeometryParams {
                bev: BevParams {
                    z_min: 1.0,
                    z_max: 0.5,
                    ..params.bev
                },
                ..params
            },
            GeometryParams {
                bev: BevParams {
                    grid: GridSpec {
                        nx: 0,
                        ..params.bev.grid
                    },
                    ..params.bev
                },
                ..params
            },
            GeometryParams {
                bev: BevParams {
                    grid: GridSpec {
                        resolution: 0.0,
                        ..params.bev.grid
                    },
                    ..params.bev
                },
                ..params
            },
        ] {
            assert_eq!(
                process_frame(&pm, &bad, 0, &mut s).unwrap_err().code(),
                "invalid_params"
            );
        }
        let codes = [
            GeometryReject::TooFewValidPoints {
                n_valid: 1,
                min_valid: 2,
            },
            GeometryReject::NoPlane {
                best_inliers: 1,
                n_scored: 2,
                needed: 3,
            },
            GeometryReject::NotFloorLike {
                why: "x",
                tilt_deg: 1.0,
                camera_height: 1.0,
                inlier_ratio: 0.5,
            },
            GeometryReject::LookingStraightDown {
                axis_to_normal_deg: 1.0,
                min_deg: 5.0,
            },
            GeometryReject::InvalidParams { what: "x" },
        ]
        .map(|e| e.code());
        assert_eq!(
            codes,
            [
                "too_few_valid_points",
                "no_plane",
                "plane_not_floor",
                "looking_straight_down",
                "invalid_params"
            ]
        );
    }

    #[test]
    fn bench_scene_is_deterministic_and_accepted() {
        let (a, ma) = bench::synthetic_floor_scene(640, 480, 11);
        let (b, mb) = bench::synthetic_floor_scene(640, 480, 11);
        assert_eq!(ma, mb);
        assert!(
            a.iter()
                .zip(&b)
                .all(|(p, q)| p.iter().zip(q).all(|(x, y)| x.to_bits() == y.to_bits()))
        );
        let pm = PointMap::new(640, 480, &a, Some(&ma)).unwrap();
        let g = process_frame(
            &pm,
            &GeometryParams::default(),
            0,
            &mut GeometryScratch::default(),
        )
        .unwrap();
        let truth = Scene::random_indoor(11);
        assert!((g.leveling.camera_height - truth.camera_height).abs() < 0.02);
        assert!(g.esdf.bilinear(0.0, 0.0).unwrap() > 0.0);
    }
}

/// Grids of at least `PARALLEL_MIN_ROWS` x-rows run the signed ESDF in parallel: the result is
/// bit-identical to one thread (and exact against brute force where that is affordable).
#[test]
fn two_thread_signed_esdf_equals_one_thread() {
    for (nx, ny, seed) in [
        (PARALLEL_MIN_ROWS, 37, 1u64),
        (PARALLEL_MIN_ROWS + 1, 12, 5),
        (201, 200, 2),
        (130, 64, 3),
    ] {
        let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let kinds = [
            CellClass::Free,
            CellClass::Free,
            CellClass::Free,
            CellClass::Occupied,
            CellClass::Unknown,
        ];
        let data: Vec<u8> = (0..nx * ny)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                kinds[(state % 5) as usize] as u8
            })
            .collect();
        let g = Grid {
            spec: spec(nx, ny, 0.05),
            data,
        };
        for policy in [UnknownPolicy::Paper, UnknownPolicy::UnknownIsObstacle] {
            let one = pool(1).install(|| signed_esdf(&g, policy));
            let two = pool(2).install(|| signed_esdf(&g, policy));
            assert_eq!(esdf_bits(&one), esdf_bits(&two), "{nx}x{ny} {policy:?}");
            if nx * ny <= 4096 {
                let brute = brute_esdf(&g, policy);
                for (a, b) in two.data.iter().zip(&brute) {
                    assert!(
                        (a - b).abs() <= 1e-5,
                        "{nx}x{ny} {policy:?}: {a} vs brute {b}"
                    );
                }
            }
        }
    }
}

/// A random class grid: `mode` 0 uniform over the three classes, 1 mostly free with sparse obstacles
/// and unknowns, 2 mostly unknown with a few free and occupied cells.
fn random_classes(nx: usize, ny: usize, mode: u8, seed: u64) -> ClassGrid {
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let table: [u8; 8] = match mode {
        0 => [0, 1, 2, 0, 1, 2, 0, 1],
        1 => [0, 0, 0, 0, 0, 0, 1, 2],
        _ => [2, 2, 2, 2, 2, 2, 0, 1],
    };
    let data = (0..nx * ny)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            table[(state % 8) as usize]
        })
        .collect();
    Grid {
        spec: spec(nx, ny, 0.05),
        data,
    }
}

/// In parallel each quarter of the rows starts pass 1 from carry rows swept over the other rows: grids
/// whose features of one side lie only in one half (or only far away in the other) are exact and
/// bit-identical to one thread.
#[test]
fn two_thread_signed_esdf_with_one_sided_halves() {
    let (nx, ny) = (PARALLEL_MIN_ROWS + 6, 70);
    let mut grids = Vec::new();
    for (k, (a, b)) in [(0u8, 2u8), (2, 0), (1, 2), (2, 1), (0, 1)]
        .into_iter()
        .enumerate()
    {
        // rows before the middle drawn from `a` (a class, or random), the others from `b`
        let mut g = random_classes(nx, ny, 1, k as u64 + 11);
        for ix in 0..nx {
            let fill = if ix < nx / 2 { a } else { b };
            for iy in 0..ny {
                if (ix * 7 + iy * 3 + k) % 11 != 0 {
                    g.data[ix * ny + iy] = fill;
                }
            }
        }
        grids.push(g);
    }
    // one obstacle in the last row only, one free cell in the first row only
    let mut g = Grid::filled(spec(nx, ny, 0.05), CellClass::Unknown as u8);
    g.data[(nx - 1) * ny + 5] = CellClass::Occupied as u8;
    g.data[3] = CellClass::Free as u8;
    grids.push(g);
    for g in &grids {
        for policy in [UnknownPolicy::Paper, UnknownPolicy::UnknownIsObstacle] {
            let one = pool(1).install(|| signed_esdf(g, policy));
            let two = pool(2).install(|| signed_esdf(g, policy));
            assert_eq!(esdf_bits(&one), esdf_bits(&two), "{policy:?}");
            let brute = brute_esdf(g, policy);
            for (i, (a, b)) in two.data.iter().zip(&brute).enumerate() {
                assert!(
                    (a - b).abs() <= 1e-5,
                    "cell {i} {policy:?}: {a} vs brute {b}"
                );
            }
        }
    }
}

/// The bits of an ESDF, for exact comparisons.
fn esdf_bits(g: &Esdf) -> Vec<u32> {
    g.data.iter().map(|v| v.to_bits()).collect()
}

/// A rayon pool of `n` threads.
fn pool(n: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build()
        .unwrap()
}

/// Brute-force 1-D squared distance transform (`u32::MAX` = +∞), saturating as `edt_squared_1d`.
fn brute_1d(f: &[u32]) -> Vec<u32> {
    (0..f.len())
        .map(|q| {
            f.iter()
                .enumerate()
                .filter(|(_, v)| **v != u32::MAX)
                .map(|(p, &v)| (q as i64 - p as i64).pow(2) as u64 + v as u64)
                .min()
                .map_or(u32::MAX, |b| b.min(u32::MAX as u64 - 1) as u32)
        })
        .collect()
}
