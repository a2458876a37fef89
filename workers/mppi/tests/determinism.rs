use crate::common::{Map, boxd, pool};
use vega_mppi::{Backend, MppiParams, NoiseKey, Plan, Planner};

fn bits(p: &Plan) -> Vec<u64> {
    let mut v: Vec<u64> = Vec::new();
    v.extend(
        p.controls
            .iter()
            .flat_map(|u| u.map(|x| x.to_bits() as u64)),
    );
    v.extend(p.poses.iter().flat_map(|u| u.map(|x| x.to_bits() as u64)));
    v.extend(
        p.path_100hz
            .iter()
            .flat_map(|u| u.map(|x| x.to_bits() as u64)),
    );
    v.extend([
        p.cost.to_bits(),
        p.sampled_cost.to_bits() as u64,
        p.min_clearance.to_bits() as u64,
    ]);
    v.extend([
        p.reached as u64,
        p.collision_free as u64,
        p.best_iteration as u64,
        p.best_sample as u64,
    ]);
    v
}

fn map() -> Map {
    Map::from_sdf(|x, y| boxd(x, y, 2.8, 3.2, -1.0, 1.0).min(boxd(x, y, 5.0, 5.5, 1.0, 3.0)))
}

fn run(params: &MppiParams, backend: Backend, threads: usize, key: NoiseKey) -> Plan {
    let m = map();
    let mut planner = Planner::with_backend(params.clone(), backend);
    pool(threads)
        .install(|| planner.plan(&m.view(), [6.0, 1.0], key))
        .unwrap()
}

#[test]
fn same_seed_same_bits_for_1_and_2_threads_and_reruns() {
    let key = NoiseKey {
        seed: 11,
        frame_id: 5,
        goal_index: 2,
    };
    let p = MppiParams::default();
    let a = run(&p, Backend::Auto, 1, key);
    let b = run(&p, Backend::Auto, 2, key);
    let c = run(&p, Backend::Auto, 2, key);
    assert_eq!(bits(&a), bits(&b));
    assert_eq!(bits(&b), bits(&c));
    // and a different key gives a different plan
    let d = run(
        &p,
        Backend::Auto,
        2,
        NoiseKey {
            goal_index: 3,
            ..key
        },
    );
    assert_ne!(bits(&a), bits(&d));
}

#[test]
fn planner_reuse_is_deterministic() {
    let m = map();
    let key = NoiseKey {
        seed: 1,
        frame_id: 0,
        goal_index: 0,
    };
    let mut planner = Planner::new(MppiParams::default());
    let a = planner.plan(&m.view(), [6.0, 1.0], key).unwrap();
    let _ = planner
        .plan(&m.view(), [3.0, -2.0], NoiseKey { seed: 9, ..key })
        .unwrap();
    let b = planner.plan(&m.view(), [6.0, 1.0], key).unwrap();
    assert_eq!(bits(&a), bits(&b));
}

#[test]
fn portable_avx2_and_avx512_give_the_same_bits() {
    // fewer samples (and a ragged last block) to keep the portable path quick
    let params = MppiParams {
        samples: 1000,
        ..MppiParams::default()
    };
    let key = NoiseKey {
        seed: 3,
        frame_id: 1,
        goal_index: 7,
    };
    let portable = run(&params, Backend::Portable, 2, key);
    for b in [Backend::Auto, Backend::Avx2, Backend::Avx512] {
        let mut pl = Planner::with_backend(params.clone(), b);
        eprintln!("backend {b:?} -> {:?}", pl.backend());
        let m = map();
        let q = pool(2)
            .install(|| pl.plan(&m.view(), [6.0, 1.0], key))
            .unwrap();
        assert_eq!(
            bits(&portable),
            bits(&q),
            "backend {b:?} ({:?}) differs from portable",
            pl.backend()
        );
    }
}

/// The kernel's less common paths: a per-step turn |ω|·Δt above π/4 (full sincos with range reduction
/// instead of the small-angle polynomial) and a padded grid above 2^24 cells (integer cell indices
/// instead of f32 ones). Each must give the same bits in every backend and a sampled cost that agrees
/// with the float64 re-evaluation.
#[test]
fn large_turn_and_large_grid_paths_agree_across_backends() {
    let key = NoiseKey {
        seed: 4,
        frame_id: 2,
        goal_index: 1,
    };
    let check = |params: &MppiParams, view: &vega_mppi::EsdfView<'_>, goal: [f32; 2]| {
        let mut reference: Option<Vec<u64>> = None;
        for b in [
            Backend::Portable,
            Backend::Avx2,
            Backend::Avx512,
            Backend::Auto,
        ] {
            let mut pl = Planner::with_backend(params.clone(), b);
            let p = pool(2).install(|| pl.plan(view, goal, key)).unwrap();
            assert!(
                ((p.sampled_cost as f64) - p.cost).abs() <= 2e-4 * p.cost.max(1.0),
                "{b:?}: sampled {} vs evaluated {}",
                p.sampled_cost,
                p.cost
            );
            match &reference {
                None => reference = Some(bits(&p)),
                Some(r) => assert_eq!(r, &bits(&p), "backend {b:?} differs from portable"),
            }
        }
    };

    // |ω|·Δt up to 1.0 rad per step
    let turn = MppiParams {
        w_min: -20.0,
        w_max: 20.0,
        samples: 300,
        iterations: 2,
        ..MppiParams::default()
    };
    let m = map();
    check(&turn, &m.view(), [6.0, 1.0]);

    // 4097 × 4097 cells at 5 mm: the padded grid has 4099² > 2^24 cells
    let (n, res, x0, y0) = (4097usize, 0.005f32, -5.0f32, -10.24f32);
    let mut data = vec![0.0f32; n * n];
    for ix in 0..n {
        let x = x0 as f64 + (ix as f64 + 0.5) * res as f64;
        for iy in 0..n {
            let y = y0 as f64 + (iy as f64 + 0.5) * res as f64;
            data[ix * n + iy] = (crate::common::disc(x, y, 3.0, 0.3, 0.6)) as f32;
        }
    }
    let view = vega_mppi::EsdfView {
        data: &data,
        nx: n,
        ny: n,
        resolution: res,
        origin_x: x0,
        origin_y: y0,
    };
    let big = MppiParams {
        samples: 64,
        iterations: 1,
        ..MppiParams::default()
    };
    check(&big, &view, [5.5, 0.4]);
}
