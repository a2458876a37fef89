use crate::common::{goals_from_json, pool, read_npy_f32, reference_costs, reference_dir};
use vega_mppi::{EsdfView, MppiParams, NoiseKey, Planner};

/// Noise keys per goal. MPPI is stochastic and the hard goals (1, 3, 4, 7) are bimodal: the numpy
/// reference itself, rerun with other seeds, lands on either side of its own fixed-seed costs (goal 4:
/// 9 of 24 numpy seeds end near 600 instead of 114), so one run per goal compared digit by digit with one
/// numpy run is a coin flip per goal. The comparison is therefore of our median over `KEYS` keys.
const KEYS: u64 = 5;

#[test]
fn quality_vs_numpy_reference() {
    let Some(dir) = reference_dir() else { return };
    let (esdf, shape) = read_npy_f32(&dir.join("data/esdf_200.npy"));
    assert_eq!(shape, vec![200, 200]);
    let goals = goals_from_json(&std::fs::read_to_string(dir.join("data/goals.json")).unwrap());
    assert_eq!(goals.len(), 8);
    let quality = std::fs::read_to_string(dir.join("results/mppi_reference_quality.json")).unwrap();
    let ref_costs = reference_costs(&quality, "mppi_numpy[loop]");
    assert_eq!(ref_costs.len(), 8, "{ref_costs:?}");
    // the goals the reference reached (its fixed-seed costs below 20 on this map: 0, 2, 5, 6)
    let view = EsdfView {
        data: &esdf,
        nx: 200,
        ny: 200,
        resolution: 0.05,
        origin_x: 0.0,
        origin_y: -5.0,
    };
    let mut planner = Planner::new(MppiParams::default());
    let mut median_ok = 0;
    let mut seed0_ok = 0;
    for (i, g) in goals.iter().enumerate() {
        let plans: Vec<_> = (0..KEYS)
            .map(|seed| {
                pool(2)
                    .install(|| {
                        planner.plan(
                            &view,
                            *g,
                            NoiseKey {
                                seed,
                                frame_id: 0,
                                goal_index: i as u32,
                            },
                        )
                    })
                    .unwrap()
            })
            .collect();
        let mut costs: Vec<f64> = plans.iter().map(|p| p.cost).collect();
        let seed0 = costs[0];
        costs.sort_by(|a, b| a.partial_cmp(b).unwrap());
        let median = costs[costs.len() / 2];
        let reached = plans.iter().filter(|p| p.reached).count();
        println!(
            "goal {i} {g:?}: numpy {:.3} | ours seed0 {seed0:.3}, median {median:.3}, all {costs:.2?}, reached {reached}/{KEYS}",
            ref_costs[i]
        );
        for p in &plans {
            assert!(p.collision_free, "goal {i} collides");
            assert!(((p.sampled_cost as f64) - p.cost).abs() <= 2e-4 * p.cost.max(1.0));
        }
        if ref_costs[i] < 20.0 {
            assert!(
                reached >= KEYS as usize - 1,
                "goal {i}: reference reached it, we did in {reached}/{KEYS}"
            );
        }
        if median <= 1.10 * ref_costs[i] + 0.5 {
            median_ok += 1;
        }
        if seed0 <= ref_costs[i] {
            seed0_ok += 1;
        }
    }
    println!(
        "median within 10% of numpy on {median_ok}/8 goals; seed-0 cost <= numpy on {seed0_ok}/8"
    );
    assert!(
        median_ok >= 6,
        "median cost within 10% of the numpy reference on only {median_ok} of 8 goals"
    );
}
