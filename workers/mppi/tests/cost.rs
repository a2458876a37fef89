use vega_mppi::{EsdfView, MppiParams, evaluate};

/// A grid whose ESDF is the linear field 1.5 − 0.3·x on x ∈ [0, 3.5], y ∈ [−0.5, 0.5] (bilinear lookup
/// reproduces a linear field exactly), and a straight rollout through it: clearance, collision and
/// out-of-domain steps all occur.
#[test]
fn evaluator_matches_a_hand_computation_term_by_term() {
    let (nx, ny, res) = (70usize, 20usize, 0.05f64);
    let field = |x: f64| 1.5 - 0.3 * x;
    let mut data = vec![0.0f32; nx * ny];
    for ix in 0..nx {
        for iy in 0..ny {
            data[ix * ny + iy] = field((ix as f64 + 0.5) * res) as f32;
        }
    }
    let view = EsdfView {
        data: &data,
        nx,
        ny,
        resolution: 0.05,
        origin_x: 0.0,
        origin_y: -0.5,
    };
    let h = 100;
    // heading stays 0: v alternates 1.0 / 0.5, ω = 0
    let controls: Vec<[f32; 2]> = (0..h)
        .map(|t| [if t % 2 == 0 { 1.0 } else { 0.5 }, 0.0])
        .collect();
    let goal = [2.0f32, 0.3f32];
    let params = MppiParams::default();
    let ev = evaluate(&view, &controls, goal, &params);

    // by hand
    let (gx, gy) = (2.0f64, 0.3f64);
    let mut x = 0.0f64;
    let (mut term_sum, mut min_d2, mut sum_d, mut sum_pen2, mut n_coll, mut min_c) =
        (0.0, f64::INFINITY, 0.0, 0.0, 0u32, f64::INFINITY);
    for (t, u) in controls.iter().enumerate() {
        x += u[0] as f64 * 0.05;
        let d2 = (x - gx).powi(2) + gy * gy;
        sum_d += d2.sqrt();
        min_d2 = f64::min(min_d2, d2);
        let inside = x <= 3.5;
        let value = if inside {
            field(x.clamp(0.025, 3.475))
        } else {
            0.0
        };
        let c = value - 0.5;
        min_c = f64::min(min_c, c);
        let pen = f64::max(0.0, 0.35 - c);
        sum_pen2 += pen * pen;
        if c < 0.0 || !inside {
            n_coll += 1;
        }
        if t == h - 1 {
            term_sum = d2;
        }
    }
    let terminal = 25.0 * term_sum;
    let closest = 5.0 * min_d2;
    let running = 4.0 * sum_d / h as f64;
    let clearance = 8.0 * sum_pen2 / h as f64;
    let collision = 5000.0 * n_coll as f64;
    let control = 0.02 * (50.0 * 1.0 + 50.0 * 0.25) / h as f64;
    let smooth = 0.1 * (99.0 * 0.25) / 99.0;
    let expected = terminal + closest + running + clearance + collision + control + smooth;
    // the path ends at x = 3.75: x > 3.5 for the last steps, c < 0 from x > 3.33
    assert!(n_coll > 5 && n_coll < 20, "collision steps {n_coll}");
    assert_eq!(ev.collision_steps, n_coll);
    assert!(!ev.collision_free);
    assert!(
        (ev.cost - expected).abs() < 1e-9 * expected,
        "cost {} vs hand {expected}",
        ev.cost
    );
    assert!((ev.min_clearance - min_c).abs() < 1e-9);
    assert!((ev.closest_dist - min_d2.sqrt()).abs() < 1e-12);
    assert!((ev.final_dist - term_sum.sqrt()).abs() < 1e-12);
    assert_eq!(ev.reached, min_d2.sqrt() <= 0.5);
    assert!(ev.reached);
    // each term is visible: remove the collision and clearance terms and compare the rest
    let rest = ev.cost - collision - clearance;
    assert!((rest - (terminal + closest + running + control + smooth)).abs() < 1e-9 * expected);
}

#[test]
fn evaluator_turning_rollout_follows_the_unicycle() {
    // constant v = 1, ω = 1: a circle of radius 1; free map with value 10 everywhere
    let data = vec![10.0f32; 200 * 200];
    let view = EsdfView {
        data: &data,
        nx: 200,
        ny: 200,
        resolution: 0.05,
        origin_x: 0.0,
        origin_y: -5.0,
    };
    let controls = vec![[1.0f32, 1.0f32]; 100];
    let ev = evaluate(&view, &controls, [0.0, 2.0], &MppiParams::default());
    // after 5 s the discrete unicycle has turned 5 rad (heading wrapped), position near (sin 5, 1 − cos 5)
    let p = vega_mppi::integrate_poses(&controls, 0.05);
    let last = p[100];
    assert!(
        (last[0] as f64 - 5f64.sin()).abs() < 0.05
            && (last[1] as f64 - (1.0 - 5f64.cos())).abs() < 0.05
    );
    assert!((last[2] as f64 - (5.0 - 2.0 * std::f64::consts::PI)).abs() < 1e-5);
    // x < 0 at some point: out of the domain (x ∈ [0, 10]) → collisions counted
    assert!(!ev.collision_free);
    let path = vega_mppi::integrate_100hz(&controls, 0.05, 5);
    assert_eq!(path.len(), 501);
    assert!((path[500][0] - last[0]).abs() < 0.1 && (path[500][1] - last[1]).abs() < 0.1);
}

/// Rebuild one MPPI iteration outside the planner from the public noise function and the float64
/// evaluator, and compare: the chosen sample's controls (bit for bit) and the softmin update.
#[test]
fn one_iteration_matches_an_independent_reconstruction() {
    use crate::common::{Map, disc};
    use vega_mppi::{NoiseKey, Planner, iteration_key, nominal_controls, standard_normal_pair};
    let map = Map::from_sdf(|x, y| disc(x, y, 3.0, 0.3, 0.6).min(disc(x, y, 6.0, 2.2, 0.6)));
    let params = MppiParams {
        samples: 300,
        iterations: 1,
        ..MppiParams::default()
    };
    let goal = [5.5f32, 0.4f32];
    let key = NoiseKey {
        seed: 5,
        frame_id: 9,
        goal_index: 1,
    };
    let mut planner = Planner::new(params.clone());
    let plan = planner.plan(&map.view(), goal, key).unwrap();

    let nominal = nominal_controls(goal, &params);
    let k_it = iteration_key(key, 0);
    let h = params.horizon_steps;
    let f = |x: f64| x as f32;
    let samples: Vec<Vec<[f32; 2]>> = (0..params.samples as u64)
        .map(|k| {
            (0..h)
                .map(|t| {
                    let (ev, ew) = standard_normal_pair(k_it, h, k, t as u64);
                    let v = f(params.noise_std_v)
                        .mul_add(ev, nominal[t][0])
                        .max(f(params.v_min))
                        .min(f(params.v_max));
                    let w = f(params.noise_std_w)
                        .mul_add(ew, nominal[t][1])
                        .max(f(params.w_min))
                        .min(f(params.w_max));
                    [v, w]
                })
                .collect()
        })
        .collect();
    let costs: Vec<f64> = samples
        .iter()
        .map(|u| evaluate(&map.view(), u, goal, &params).cost)
        .collect();
    let best = (0..costs.len())
        .min_by(|&a, &b| costs[a].partial_cmp(&costs[b]).unwrap())
        .unwrap();
    assert_eq!(plan.best_sample as usize, best, "best sample differs");
    assert_eq!(plan.controls, samples[best]);
    assert!((plan.cost - costs[best]).abs() < 1e-9);

    let m = costs[best];
    let w: Vec<f64> = costs
        .iter()
        .map(|c| (-(c - m) / params.lambda).exp())
        .collect();
    let total: f64 = w.iter().sum();
    let got = planner.nominal();
    let mut worst = 0.0f64;
    for t in 0..h {
        for c in 0..2 {
            let u: f64 = samples
                .iter()
                .zip(&w)
                .map(|(s, wk)| wk * s[t][c] as f64)
                .sum::<f64>()
                / total;
            worst = worst.max((u - got[t][c] as f64).abs());
        }
    }
    assert!(
        worst < 2e-3,
        "softmin update differs from the reconstruction by {worst}"
    );
}
