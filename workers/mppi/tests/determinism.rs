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
