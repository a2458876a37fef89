//! Integration tests of vega-perception, one module per topic.

/// Helpers shared by the modules.
mod common {
    use std::path::PathBuf;

    use vega_perception::Frame;

    /// Every byte of a frame's payload (points by bit pattern, so NaNs compare), for identity tests.
    pub fn frame_bytes(f: &Frame) -> Vec<u8> {
        let mut out = Vec::new();
        out.extend_from_slice(&f.id.to_le_bytes());
        out.extend_from_slice(&f.timestamp_ns.to_le_bytes());
        out.extend_from_slice(&f.width.to_le_bytes());
        out.extend_from_slice(&f.height.to_le_bytes());
        out.extend_from_slice(&f.rgb);
        for p in &f.points {
            for c in p {
                out.extend_from_slice(&c.to_bits().to_le_bytes());
            }
        }
        out.extend_from_slice(&f.mask);
        for d in &f.detections {
            out.extend_from_slice(d.label.as_bytes());
            for c in d.bbox {
                out.extend_from_slice(&c.to_bits().to_le_bytes());
            }
        }
        out.extend_from_slice(format!("{:?}", f.truth).as_bytes());
        out
    }

    /// The repo's sibling `shared/` data folder, or `None` (after printing why) when it is absent; panics
    /// when absent and `CI=true`.
    pub fn shared_rgbd() -> Option<PathBuf> {
        let mut dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
        loop {
            let candidate = dir.join("shared/data/rgbd");
            if candidate.is_dir() {
                return Some(candidate);
            }
            if !dir.pop() {
                break;
            }
        }
        if std::env::var("CI").is_ok_and(|v| v == "true") {
            panic!(
                "shared/data/rgbd not found above {} and CI=true",
                env!("CARGO_MANIFEST_DIR")
            );
        }
        eprintln!(
            "skipping: shared/data/rgbd not found above {}",
            env!("CARGO_MANIFEST_DIR")
        );
        None
    }

    /// A fresh scratch folder under the target dir.
    pub fn scratch_dir(name: &str) -> PathBuf {
        let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
            .join("vega-perception")
            .join(name);
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("create scratch dir");
        dir
    }
}

/// The synthetic source: determinism, truth consistency, detections, archetypes, timing.
mod synthetic {
    use std::collections::BTreeSet;

    use vega_perception::{
        Archetype, FrameSource, ObjectTruth, PerceptionError, SyntheticParams, SyntheticSource,
        open_source,
    };

    use super::common::frame_bytes;

    fn exact() -> SyntheticParams {
        SyntheticParams {
            depth_noise_std: 0.0,
            outlier_fraction: 0.0,
            ..SyntheticParams::default()
        }
    }

    fn robot_point(truth: &vega_perception::SceneTruth, p: [f32; 3]) -> [f64; 3] {
        let q = truth.leveling().to_robot(p);
        [q[0] as f64, q[1] as f64, q[2] as f64]
    }

    /// Whether a robot-frame point lies in an object's bounds grown by `tol`, and 5 mm above its bottom
    /// (so floor points around it do not count).
    fn inside(o: &ObjectTruth, p: [f64; 3], tol: f64) -> bool {
        let (dx, dy) = (p[0] - o.centre[0] as f64, p[1] - o.centre[1] as f64);
        let in_z = p[2] > o.z_range[0] as f64 + 0.005 && p[2] <= o.z_range[1] as f64 + tol;
        if o.round {
            return in_z && dx.hypot(dy) <= o.size[0] as f64 / 2.0 + tol;
        }
        let (s, c) = (o.yaw as f64).sin_cos();
        let (f, l) = (c * dx + s * dy, -s * dx + c * dy);
        in_z && f.abs() <= o.size[0] as f64 / 2.0 + tol && l.abs() <= o.size[1] as f64 / 2.0 + tol
    }

    #[test]
    fn same_seed_and_id_give_identical_bytes_and_ids_differ() {
        let a = SyntheticSource::new(7, SyntheticParams::default()).unwrap();
        let b = open_source("synthetic:7").unwrap();
        let f1 = frame_bytes(&a.frame(3).unwrap());
        let f2 = frame_bytes(&b.frame(3).unwrap());
        assert_eq!(f1, f2);
        // The same frame rendered on one thread is the same bytes.
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let f3 = pool.install(|| frame_bytes(&a.frame(3).unwrap()));
        assert_eq!(f1, f3);
        // Order of requests does not matter.
        let _ = a.frame(100).unwrap();
        assert_eq!(f1, frame_bytes(&a.frame(3).unwrap()));
        assert_ne!(f1, frame_bytes(&a.frame(4).unwrap()));
        let other_seed = SyntheticSource::new(8, SyntheticParams::default()).unwrap();
        assert_ne!(f1, frame_bytes(&other_seed.frame(3).unwrap()));
    }

    #[test]
    fn frame_layout_mask_and_timestamp() {
        let src = SyntheticSource::new(1, SyntheticParams::default()).unwrap();
        let f = src.frame(12).unwrap();
        assert_eq!((f.width, f.height), (640, 480));
        assert_eq!(f.points.len(), 640 * 480);
        assert_eq!(f.rgb.len(), 640 * 480 * 3);
        assert_eq!(f.timestamp_ns, 12 * 100_000_000);
        let k = f.intrinsics;
        assert!((k.fx - 512.0).abs() < 1e-6 && k.fx == k.fy, "fx {}", k.fx);
        assert_eq!((k.cx, k.cy), (319.5, 239.5));
        for (p, &m) in f.points.iter().zip(&f.mask) {
            let finite = p.iter().all(|c| c.is_finite());
            assert_eq!(m != 0, finite, "mask and finiteness disagree at {p:?}");
            if finite {
                assert!(p[2] > 0.0);
            }
        }
        let pm = f.point_map();
        assert_eq!((pm.width(), pm.height()), (640, 480));
        assert_eq!(
            (0..pm.len()).filter(|&i| pm.is_valid(i)).count(),
            f.n_valid()
        );
        assert!(f.try_point_map().is_ok());
    }

    #[test]
    fn truth_plane_levelling_and_points_agree() {
        let src = SyntheticSource::new(11, exact()).unwrap();
        for id in 0..12 {
            let f = src.frame(id).unwrap();
            let t = f.truth.as_ref().unwrap();
            let n = t.floor_normal;
            assert!(((n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt() - 1.0).abs() < 1e-12);
            assert!(t.floor_offset == t.camera_height && (0.3..=1.8).contains(&t.camera_height));
            assert!(
                (0.0..=25f64.to_radians()).contains(&t.pitch) && t.roll.abs() <= 5f64.to_radians()
            );
            // The camera sits above the floor: the plane value of the origin is +offset.
            // The optical axis projects onto robot +x (heading 0).
            let r = t.camera_to_robot;
            assert!(r[1][2].abs() < 1e-12 && r[0][2] > 0.0);
            // Normal in the camera frame is the robot's up axis: R · n = e_z.
            let up = [0, 1, 2].map(|i| r[i][0] * n[0] + r[i][1] * n[1] + r[i][2] * n[2]);
            assert!((up[2] - 1.0).abs() < 1e-12);
            let mut on_floor = 0usize;
            let mut valid = 0usize;
            for (p, &m) in f.points.iter().zip(&f.mask) {
                if m == 0 {
                    continue;
                }
                valid += 1;
                let plane =
                    n[0] * p[0] as f64 + n[1] * p[1] as f64 + n[2] * p[2] as f64 + t.floor_offset;
                let q = robot_point(t, *p);
                assert!(
                    (plane - q[2]).abs() < 1e-4,
                    "plane value and robot height differ"
                );
                assert!(
                    plane > -1e-3,
                    "frame {id}: a point {plane} m below the floor"
                );
                if plane.abs() < 1e-3 {
                    on_floor += 1;
                }
                let range = (p[0] as f64).hypot(p[1] as f64).hypot(p[2] as f64);
                assert!(range <= 20.0 + 1e-3, "frame {id}: range {range}");
            }
            assert!(
                valid > 640 * 480 / 3,
                "frame {id}: only {valid} valid points"
            );
            assert!(
                on_floor > 640 * 480 / 20,
                "frame {id}: only {on_floor} floor points"
            );
        }
    }

    #[test]
    fn floor_points_satisfy_the_plane_within_noise() {
        let params = SyntheticParams {
            depth_noise_std: 0.01,
            ..SyntheticParams::default()
        };
        let exact_src = SyntheticSource::new(5, exact()).unwrap();
        let noisy_src = SyntheticSource::new(5, params).unwrap();
        let (e, f) = (exact_src.frame(9).unwrap(), noisy_src.frame(9).unwrap());
        let t = f.truth.as_ref().unwrap();
        let n = t.floor_normal;
        let mut k = 0usize;
        let mut sum_sq = 0.0;
        for (pe, pn) in e.points.iter().zip(&f.points) {
            if !pe[2].is_finite() {
                continue;
            }
            let plane_exact =
                n[0] * pe[0] as f64 + n[1] * pe[1] as f64 + n[2] * pe[2] as f64 + t.floor_offset;
            if plane_exact.abs() > 1e-4 {
                continue; // not a floor pixel
            }
            let z = pe[2] as f64;
            let plane =
                n[0] * pn[0] as f64 + n[1] * pn[1] as f64 + n[2] * pn[2] as f64 + t.floor_offset;
            // A relative depth error δ moves the point along its ray by δ·z·|ray|; its plane distance
            // changes by δ·h (the camera height), so |plane| ≤ 6σ·h.
            assert!(
                plane.abs() <= 6.0 * 0.01 * t.camera_height + 1e-4,
                "floor point {plane} m off at z {z}"
            );
            sum_sq += (plane / t.camera_height).powi(2);
            k += 1;
        }
        assert!(k > 10_000, "{k} floor pixels");
        let rel_std = (sum_sq / k as f64).sqrt();
        assert!(
            (rel_std - 0.01).abs() < 0.001,
            "relative noise std {rel_std}, expected 0.01"
        );
    }

    #[test]
    fn detection_boxes_hold_their_objects_points() {
        let src = SyntheticSource::new(21, exact()).unwrap();
        let mut checked = 0;
        for id in 0..15 {
            let f = src.frame(id).unwrap();
            let t = f.truth.as_ref().unwrap();
            let w = f.width as usize;
            for o in &t.objects {
                let Some(k) = o.detection else { continue };
                let d = &f.detections[k];
                assert_eq!(d.label, o.label);
                let [x1, y1, x2, y2] = d.bbox;
                assert!(
                    0.0 <= x1
                        && x1 < x2
                        && x2 <= f.width as f32
                        && 0.0 <= y1
                        && y1 < y2
                        && y2 <= f.height as f32
                );
                // Count the box pixels whose point lies on this object.
                let mut in_box = 0u32;
                for v in y1 as usize..y2 as usize {
                    for u in x1 as usize..x2 as usize {
                        if let Some(p) = f.point_map().get(v * w + u)
                            && inside(o, robot_point(t, p), 0.01)
                        {
                            in_box += 1;
                        }
                    }
                }
                assert!(
                    in_box as f64 >= 0.98 * o.visible_pixels as f64 && in_box > 0,
                    "frame {id} {}: {in_box} of its {} visible pixels in its box",
                    o.label,
                    o.visible_pixels
                );
                // And no point of the object lies outside the box (one pixel of slack for the
                // tolerance band at the silhouette; objects keep >= 1 cm apart, so the band holds no
                // other object's points).
                let mut outside = 0;
                for (i, p) in f.points.iter().enumerate() {
                    if f.mask[i] == 0 {
                        continue;
                    }
                    let (u, v) = ((i % w) as f32, (i / w) as f32);
                    if (u < x1 - 1.0 || u >= x2 + 1.0 || v < y1 - 1.0 || v >= y2 + 1.0)
                        && inside(o, robot_point(t, *p), 0.003)
                    {
                        outside += 1;
                    }
                }
                assert_eq!(
                    outside, 0,
                    "frame {id} {}: {outside} object points outside its box",
                    o.label
                );
                checked += 1;
            }
        }
        assert!(checked >= 20, "only {checked} detections checked");
    }

    #[test]
    fn detections_only_for_visible_objects() {
        let src = SyntheticSource::new(2, SyntheticParams::default()).unwrap();
        let mut hidden = 0;
        let mut detected = 0;
        for id in 0..40 {
            let f = src.frame(id).unwrap();
            let t = f.truth.as_ref().unwrap();
            let referenced: Vec<usize> = t.objects.iter().filter_map(|o| o.detection).collect();
            assert_eq!(
                referenced.len(),
                f.detections.len(),
                "frame {id}: every detection is an object's"
            );
            assert!(referenced.windows(2).all(|w| w[0] < w[1]));
            for o in &t.objects {
                assert_eq!(
                    o.detection.is_some(),
                    o.visible_pixels >= 200,
                    "frame {id} {}: {}",
                    o.label,
                    o.visible_pixels
                );
                if let Some(k) = o.detection {
                    detected += 1;
                    let [x1, y1, x2, y2] = f.detections[k].bbox;
                    assert!((x2 - x1) * (y2 - y1) >= o.visible_pixels as f32);
                } else {
                    hidden += 1;
                }
                assert!(o.label != "wall");
                assert!(
                    o.nearest_distance > 0.4 && o.nearest_distance < 20.0,
                    "{}",
                    o.nearest_distance
                );
            }
            for wall in &t.walls {
                assert_eq!(wall.label, "wall");
                assert!(wall.detection.is_none());
            }
            for d in &f.detections {
                assert!(
                    [
                        "person",
                        "chair",
                        "box",
                        "cabinet",
                        "table",
                        "pillar",
                        "trash bin"
                    ]
                    .contains(&d.label.as_str())
                );
            }
        }
        assert!(detected > 100, "{detected} detected objects over 40 frames");
        assert!(hidden > 0, "some objects should be occluded or out of view");
    }

    #[test]
    fn every_archetype_occurs_and_scenes_have_content() {
        let src = SyntheticSource::new(0, SyntheticParams::default()).unwrap();
        let seen: BTreeSet<Archetype> = (0..50).map(|id| src.archetype(id)).collect();
        assert_eq!(seen.len(), Archetype::ALL.len(), "seen {seen:?}");
        let mut labels = BTreeSet::new();
        let mut with_walls = BTreeSet::new();
        for id in 0..25 {
            let f = src.frame(id).unwrap();
            let t = f.truth.unwrap();
            assert!(
                !f.detections.is_empty() || t.archetype == Archetype::Doorway,
                "frame {id} has no detections"
            );
            labels.extend(f.detections.iter().map(|d| d.label.clone()));
            if !t.walls.is_empty() {
                with_walls.insert(t.archetype);
            }
            if t.archetype == Archetype::Crowd {
                assert!(t.objects.iter().filter(|o| o.label == "person").count() >= 3);
            }
            if t.archetype == Archetype::Doorway {
                assert!(
                    t.walls.iter().any(|w| w.z_range[0] > 1.9),
                    "a doorway has a lintel"
                );
            }
        }
        for label in ["person", "chair", "box", "cabinet", "trash bin"] {
            assert!(
                labels.contains(label),
                "no {label} detected in 25 frames: {labels:?}"
            );
        }
        for a in [
            Archetype::Corridor,
            Archetype::Doorway,
            Archetype::RoomCorner,
        ] {
            if seen.contains(&a) {
                // Walls are part of these archetypes whenever they occur in the first 25 frames.
                let occurs = (0..25).any(|id| src.archetype(id) == a);
                assert!(!occurs || with_walls.contains(&a), "{a:?} without walls");
            }
        }
    }

    #[test]
    fn outliers_and_resolution_are_configurable() {
        let params = SyntheticParams {
            width: 320,
            height: 240,
            outlier_fraction: 0.05,
            depth_noise_std: 0.0,
            ..SyntheticParams::default()
        };
        let src = SyntheticSource::new(4, params).unwrap();
        let clean = SyntheticSource::new(
            4,
            SyntheticParams {
                outlier_fraction: 0.0,
                ..src.params().clone()
            },
        )
        .unwrap();
        let (f, g) = (src.frame(1).unwrap(), clean.frame(1).unwrap());
        assert_eq!(f.points.len(), 320 * 240);
        assert!((f.intrinsics.fx - 256.0).abs() < 1e-6);
        let valid = g.n_valid();
        let moved = f
            .points
            .iter()
            .zip(&g.points)
            .filter(|(a, b)| b[2].is_finite() && a[2] != b[2])
            .count();
        let frac = moved as f64 / valid as f64;
        assert!((0.04..0.06).contains(&frac), "outlier fraction {frac}");
        let spec = open_source("synthetic:0x10:320x240").unwrap();
        assert_eq!(spec.frame(0).unwrap().width, 320);
        assert_eq!(spec.describe().spec, "synthetic:16:320x240");
        assert_eq!(spec.len(), None);
    }

    #[test]
    fn params_deserialise_with_defaults_and_feed_open_source_with() {
        let p: SyntheticParams =
            toml::from_str("depth_noise_std = 0.0\nwidth = 64\nheight = 48\n").unwrap();
        assert_eq!(
            p,
            SyntheticParams {
                depth_noise_std: 0.0,
                width: 64,
                height: 48,
                ..SyntheticParams::default()
            }
        );
        assert!(
            toml::from_str::<SyntheticParams>("noise = 0.1\n")
                .unwrap_err()
                .to_string()
                .contains("noise")
        );
        let src = vega_perception::open_source_with("synthetic:3", &p).unwrap();
        let f = src.frame(0).unwrap();
        assert_eq!((f.width, f.height), (64, 48));
        assert_eq!(src.describe().spec, "synthetic:3:64x48");
        let bad = SyntheticParams { width: 0, ..p };
        assert!(vega_perception::open_source_with("synthetic:3", &bad).is_err());
    }

    #[test]
    fn bad_specs_and_params_are_errors() {
        for spec in [
            "synthetic:abc",
            "synthetic:1:640",
            "synthetic:1:0x0",
            "synthetic:1:64x48:extra",
            "lidar:x",
            "video:",
            "video:clip.mp4@0",
            "python:m:f@synthetic",
            "rgbd:",
        ] {
            let err = open_source(spec)
                .err()
                .unwrap_or_else(|| panic!("{spec} should fail"));
            assert!(
                matches!(err, PerceptionError::BadSpec { .. }),
                "{spec}: {err}"
            );
            assert!(
                err.to_string().contains(spec.split(':').next().unwrap()),
                "{err}"
            );
        }
        let bad = SyntheticParams {
            depth_noise_std: -0.1,
            ..SyntheticParams::default()
        };
        let err = SyntheticSource::new(0, bad).unwrap_err();
        assert!(err.to_string().contains("depth_noise_std"), "{err}");
        let bad = SyntheticParams {
            camera_height_range: [2.0, 1.0],
            ..SyntheticParams::default()
        };
        assert!(SyntheticSource::new(0, bad).is_err());
    }

    #[test]
    fn timing_print() {
        let src = SyntheticSource::new(0, SyntheticParams::default()).unwrap();
        let _ = src.frame(0).unwrap(); // warm the thread pool
        let n = 20;
        let start = std::time::Instant::now();
        for id in 0..n {
            let _ = src.frame(id).unwrap();
        }
        let ms = start.elapsed().as_secs_f64() * 1000.0 / n as f64;
        eprintln!(
            "synthetic 640x480: {ms:.1} ms/frame on {} rayon threads (rough; shared machine)",
            rayon::current_num_threads()
        );
    }
}

/// RGB-D manifests: the three shared folders, a round trip through files, and bad input.
mod rgbd {
    use std::path::Path;

    use image::{ImageBuffer, Luma, Rgb};
    use vega_perception::{
        FrameSource, PerceptionError, RgbdSource, SyntheticParams, SyntheticSource, open_source,
    };

    use super::common::{scratch_dir, shared_rgbd};

    fn testdata(name: &str) -> String {
        format!("{}/testdata/{name}", env!("CARGO_MANIFEST_DIR"))
    }

    /// (manifest, frames, valid fraction, min depth, max depth) from shared/data/rgbd/README.md.
    const SHARED: [(&str, u64, f64, f64, f64); 3] = [
        ("tum_office.toml", 1, 0.81, 1.46, 9.33),
        ("sun_corridor.toml", 1, 0.82, 1.06, 9.87),
        ("redwood_livingroom.toml", 5, 0.87, 0.96, 2.70),
    ];

    #[test]
    fn shared_folders_load_with_the_documented_statistics() {
        if shared_rgbd().is_none() {
            return;
        }
        for (manifest, n_frames, valid_frac, z_min, z_max) in SHARED {
            let src = open_source(&format!("rgbd:{}", testdata(manifest)))
                .unwrap_or_else(|e| panic!("{manifest}: {e}"));
            assert_eq!(src.len(), Some(n_frames), "{manifest}");
            assert_eq!(src.describe().kind, "rgbd");
            for id in 0..n_frames {
                let f = src.frame(id).unwrap_or_else(|e| panic!("{manifest}: {e}"));
                assert_eq!((f.width, f.height), (640, 480));
                assert_eq!(f.rgb.len(), 640 * 480 * 3);
                assert!(f.truth.is_none() && f.detections.is_empty());
                let frac = f.n_valid() as f64 / (640.0 * 480.0);
                let (mut lo, mut hi) = (f32::INFINITY, 0f32);
                for (p, &m) in f.points.iter().zip(&f.mask) {
                    if m != 0 {
                        lo = lo.min(p[2]);
                        hi = hi.max(p[2]);
                    }
                }
                eprintln!(
                    "{manifest} frame {id}: valid {:.1} %, depth {lo:.2}-{hi:.2} m",
                    frac * 100.0
                );
                assert!(
                    (frac - valid_frac).abs() < 0.03,
                    "{manifest} frame {id}: valid fraction {frac}"
                );
                assert!(
                    (lo as f64 - z_min).abs() < 0.15 && (hi as f64 - z_max).abs() < 0.3,
                    "{manifest}: {lo}-{hi}"
                );
                // The colour image is not blank.
                let mean = f.rgb.iter().map(|&c| c as f64).sum::<f64>() / f.rgb.len() as f64;
                assert!(
                    mean > 20.0 && mean < 235.0,
                    "{manifest}: mean colour {mean}"
                );
            }
            assert!(matches!(
                src.frame(n_frames),
                Err(PerceptionError::FrameOutOfRange { .. })
            ));
        }
        // Redwood's frames are paired in file-name order with 30 Hz timestamps.
        let src = RgbdSource::open(testdata("redwood_livingroom.toml")).unwrap();
        assert_eq!(src.frame(3).unwrap().timestamp_ns, 100_000_000);
    }

    #[test]
    fn sun3d_needs_its_bit_rotation() {
        if shared_rgbd().is_none() {
            return;
        }
        // Read with a plain millimetre scale, SUN3D's depths come out absurd (hundreds of metres and more),
        // so almost nothing falls in the valid range.
        let dir = scratch_dir("sun3d_plain");
        let text = std::fs::read_to_string(testdata("sun_corridor.toml"))
            .unwrap()
            .replace("\"sun3d\"", "\"scale\"");
        let text = text.replace(
            "../../../../shared",
            &format!(
                "{}",
                shared_rgbd()
                    .unwrap()
                    .parent()
                    .unwrap()
                    .parent()
                    .unwrap()
                    .display()
            ),
        );
        let manifest = dir.join("plain.toml");
        std::fs::write(&manifest, text).unwrap();
        let f = RgbdSource::open(&manifest).unwrap().frame(0).unwrap();
        assert!(
            (f.n_valid() as f64) < 0.5 * 640.0 * 480.0,
            "{} valid",
            f.n_valid()
        );
    }

    /// Writes a synthetic frame as a millimetre PNG pair and reads it back through a manifest.
    #[test]
    fn round_trip_through_files_matches_the_point_map() {
        let dir = scratch_dir("round_trip");
        let params = SyntheticParams {
            width: 160,
            height: 120,
            ..SyntheticParams::default()
        };
        let src = SyntheticSource::new(3, params).unwrap();
        std::fs::create_dir_all(dir.join("color")).unwrap();
        std::fs::create_dir_all(dir.join("depth")).unwrap();
        std::fs::create_dir_all(dir.join("det")).unwrap();
        let mut frames = Vec::new();
        for id in 0..3 {
            let f = src.frame(id).unwrap();
            let depth = ImageBuffer::<Luma<u16>, _>::from_fn(160, 120, |u, v| {
                let p = f.points[(v * 160 + u) as usize];
                Luma([if p[2].is_finite() {
                    (p[2] * 1000.0).round() as u16
                } else {
                    0
                }])
            });
            depth.save(dir.join(format!("depth/{id:05}.png"))).unwrap();
            let color = ImageBuffer::<Rgb<u8>, _>::from_raw(160, 120, f.rgb.clone()).unwrap();
            color.save(dir.join(format!("color/{id:05}.png"))).unwrap();
            let od = format!(
                r#"{{"<OD>": {{"bboxes": [{}], "labels": [{}]}}}}"#,
                f.detections
                    .iter()
                    .map(|d| format!("{:?}", d.bbox))
                    .collect::<Vec<_>>()
                    .join(", "),
                f.detections
                    .iter()
                    .map(|d| format!("{:?}", d.label))
                    .collect::<Vec<_>>()
                    .join(", ")
            );
            std::fs::write(dir.join(format!("det/{id:05}.json")), od).unwrap();
            frames.push(f);
        }
        let k = frames[0].intrinsics;
        let manifest = format!(
            "color_dir = \"color\"\ndepth_dir = \"depth\"\ndetections_dir = \"det\"\nframe_rate = 10.0\n\
             [intrinsics]\nfx = {}\nfy = {}\ncx = {}\ncy = {}\nwidth = 160\nheight = 120\n[depth]\ndivisor = 1000.0\n",
            k.fx, k.fy, k.cx, k.cy
        );
        std::fs::write(dir.join("m.toml"), manifest).unwrap();
        let rgbd = open_source(&format!("rgbd:{}", dir.join("m.toml").display())).unwrap();
        assert_eq!(rgbd.len(), Some(3));
        for (id, want) in frames.iter().enumerate() {
            let got = rgbd.frame(id as u64).unwrap();
            assert_eq!(got.timestamp_ns, want.timestamp_ns);
            assert_eq!(got.rgb, want.rgb);
            assert_eq!(got.detections, want.detections);
            for (i, (a, b)) in got.points.iter().zip(&want.points).enumerate() {
                let keep = b[2].is_finite() && b[2] >= 0.1;
                assert_eq!(got.mask[i] != 0, keep, "pixel {i}");
                if keep {
                    for c in 0..3 {
                        assert!(
                            (a[c] - b[c]).abs() <= 0.0006 * (1.0 + b[2].abs()),
                            "pixel {i}: {a:?} vs {b:?}"
                        );
                    }
                }
            }
        }
    }

    fn write(path: &Path, text: &str) {
        std::fs::write(path, text).unwrap();
    }

    const INTRINSICS: &str =
        "[intrinsics]\nfx = 100.0\nfy = 100.0\ncx = 15.5\ncy = 11.5\nwidth = 32\nheight = 24\n";

    #[test]
    fn bad_manifests_and_files_are_clear_errors() {
        let dir = scratch_dir("bad");
        // Good images to point at.
        ImageBuffer::<Luma<u16>, _>::from_pixel(32, 24, Luma([1500u16]))
            .save(dir.join("d.png"))
            .unwrap();
        ImageBuffer::<Rgb<u8>, _>::from_pixel(32, 24, Rgb([10u8, 20, 30]))
            .save(dir.join("c.png"))
            .unwrap();
        ImageBuffer::<Rgb<u8>, _>::from_pixel(30, 24, Rgb([10u8, 20, 30]))
            .save(dir.join("small.png"))
            .unwrap();
        ImageBuffer::<Luma<u8>, _>::from_pixel(32, 24, Luma([15u8]))
            .save(dir.join("d8.png"))
            .unwrap();
        write(&dir.join("garbage.png"), "this is not an image");
        write(
            &dir.join("bad.json"),
            r#"{"bboxes": [[1, 2, 3]], "labels": ["x"]}"#,
        );

        let open = |name: &str, text: &str| {
            let path = dir.join(name);
            write(&path, text);
            RgbdSource::open(&path)
        };
        let frame = |color: &str, depth: &str| {
            format!("[[frames]]\ncolor = \"{color}\"\ndepth = \"{depth}\"\n")
        };

        // A good one first.
        let good = open(
            "good.toml",
            &format!("{INTRINSICS}{}", frame("c.png", "d.png")),
        )
        .unwrap();
        let f = good.frame(0).unwrap();
        assert_eq!(f.n_valid(), 32 * 24);
        assert!((f.points[0][2] - 1.5).abs() < 1e-6);

        // Unknown field.
        let err = open("unknown.toml", &format!("colour_dir = \"x\"\n{INTRINSICS}")).unwrap_err();
        assert!(
            matches!(err, PerceptionError::Manifest { .. })
                && err.to_string().contains("colour_dir"),
            "{err}"
        );
        let err = open("unknown2.toml", &format!("{INTRINSICS}skew = 0.0\n")).unwrap_err();
        assert!(err.to_string().contains("skew"), "{err}");
        // Bad encoding, bad intrinsics, no frames, both frame kinds, missing manifest.
        let err = open(
            "enc.toml",
            &format!(
                "{INTRINSICS}[depth]\nencoding = \"inverse\"\n{}",
                frame("c.png", "d.png")
            ),
        )
        .unwrap_err();
        assert!(err.to_string().contains("inverse"), "{err}");
        let err = open("k.toml", &INTRINSICS.replace("fx = 100.0", "fx = -1.0")).unwrap_err();
        assert!(err.to_string().contains("focal"), "{err}");
        let err = open("none.toml", INTRINSICS).unwrap_err();
        assert!(err.to_string().contains("no frames"), "{err}");
        let err = open(
            "both.toml",
            &format!(
                "color_dir = \".\"\ndepth_dir = \".\"\n{INTRINSICS}{}",
                frame("c.png", "d.png")
            ),
        )
        .unwrap_err();
        assert!(err.to_string().contains("not both"), "{err}");
        let err = RgbdSource::open(dir.join("does-not-exist.toml")).unwrap_err();
        assert!(
            matches!(err, PerceptionError::Io { .. })
                && err.to_string().contains("does-not-exist.toml"),
            "{err}"
        );
        let err = open("syntax.toml", "[intrinsics\n").unwrap_err();
        assert!(matches!(err, PerceptionError::Manifest { .. }), "{err}");

        // Errors at frame time name the frame and the file.
        let missing = open(
            "missing.toml",
            &format!(
                "{INTRINSICS}{}{}",
                frame("c.png", "d.png"),
                frame("c.png", "nope.png")
            ),
        )
        .unwrap();
        assert!(missing.frame(0).is_ok());
        let err = missing.frame(1).unwrap_err();
        assert!(
            matches!(err, PerceptionError::Io { frame: Some(1), .. }),
            "{err}"
        );
        assert!(
            err.to_string().contains("frame 1") && err.to_string().contains("nope.png"),
            "{err}"
        );
        let err = missing.frame(2).unwrap_err();
        assert!(
            err.to_string().contains("frame 2 is out of range")
                && err.to_string().contains("2 frames"),
            "{err}"
        );

        let cases = [
            (frame("c.png", "garbage.png"), "garbage.png"),
            (frame("garbage.png", "d.png"), "garbage.png"),
            (frame("c.png", "d8.png"), "16-bit"),
            (frame("small.png", "d.png"), "30x24, expected 32x24"),
            (frame("c.png", "c.png"), "16-bit"),
            (
                format!("{}detections = \"bad.json\"\n", frame("c.png", "d.png")),
                "3 numbers",
            ),
            (
                format!("{}detections = \"no.json\"\n", frame("c.png", "d.png")),
                "no.json",
            ),
        ];
        for (k, (frames, needle)) in cases.iter().enumerate() {
            let src = open(&format!("case{k}.toml"), &format!("{INTRINSICS}{frames}")).unwrap();
            let err = src.frame(0).unwrap_err();
            let msg = err.to_string();
            assert!(
                msg.contains("frame 0") && msg.contains(needle),
                "case {k}: {msg}"
            );
        }
        // Intrinsics that disagree with the images.
        let src = open(
            "size.toml",
            &format!(
                "{}{}",
                INTRINSICS.replace("width = 32", "width = 64"),
                frame("c.png", "d.png")
            ),
        )
        .unwrap();
        let err = src.frame(0).unwrap_err();
        assert!(
            matches!(err, PerceptionError::SizeMismatch { frame: 0, .. }),
            "{err}"
        );
        assert!(err.to_string().contains("d.png"), "{err}");

        // Mixed timestamps, bad depth range.
        let text = format!(
            "{INTRINSICS}{}timestamp = 1.0\n{}",
            frame("c.png", "d.png"),
            frame("c.png", "d.png")
        );
        assert!(
            open("ts.toml", &text)
                .unwrap_err()
                .to_string()
                .contains("timestamp")
        );
        let text = format!(
            "{INTRINSICS}[depth]\nmin = 5.0\nmax = 1.0\n{}",
            frame("c.png", "d.png")
        );
        assert!(
            open("range.toml", &text)
                .unwrap_err()
                .to_string()
                .contains("min")
        );
        // Depth range applies: 1.5 m is outside [2, 3].
        let text = format!(
            "{INTRINSICS}[depth]\nmin = 2.0\nmax = 3.0\n{}",
            frame("c.png", "d.png")
        );
        assert_eq!(
            open("range2.toml", &text)
                .unwrap()
                .frame(0)
                .unwrap()
                .n_valid(),
            0
        );
    }
}
