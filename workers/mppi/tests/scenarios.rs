use crate::common::{Map, boxd, disc, pool};
use vega_mppi::{MppiParams, NoiseKey, Planner};

fn plan(map: &Map, goal: [f32; 2], seed: u64) -> vega_mppi::Plan {
    let mut planner = Planner::new(MppiParams::default());
    pool(2)
        .install(|| {
            planner.plan(
                &map.view(),
                goal,
                NoiseKey {
                    seed,
                    frame_id: 0,
                    goal_index: 0,
                },
            )
        })
        .expect("plan")
}

fn check_shape(p: &vega_mppi::Plan) {
    let h = MppiParams::default().horizon_steps;
    assert_eq!(p.controls.len(), h);
    assert_eq!(p.poses.len(), h + 1);
    assert_eq!(p.path_100hz.len(), 5 * h + 1);
    assert_eq!(p.poses[0], [0.0, 0.0, 0.0]);
    assert_eq!(p.path_100hz[0], [0.0, 0.0]);
    for u in &p.controls {
        assert!(
            (0.0..=2.0).contains(&u[0]) && (-2.5..=2.5).contains(&u[1]),
            "control {u:?} out of bounds"
        );
    }
    for q in &p.poses {
        assert!((-std::f32::consts::PI..=std::f32::consts::PI).contains(&q[2]));
    }
    // the 100 Hz path agrees with the 20 Hz poses to integration error
    let last = p.path_100hz[5 * h];
    let pose = p.poses[h];
    assert!((last[0] - pose[0]).abs() < 0.2 && (last[1] - pose[1]).abs() < 0.2);
    assert!(p.cost.is_finite() && p.sampled_cost.is_finite());
    // the f32 sampler's cost of the chosen sample agrees with the float64 re-evaluation
    assert!(
        ((p.sampled_cost as f64) - p.cost).abs() <= 2e-4 * p.cost.max(1.0),
        "{} vs {}",
        p.sampled_cost,
        p.cost
    );
}

#[test]
fn open_floor_reaches_6m_goal() {
    // all free except a small disc in the far corner
    let map = Map::from_sdf(|x, y| disc(x, y, 9.5, 4.5, 0.2));
    let p = plan(&map, [6.0, 0.0], 1);
    check_shape(&p);
    assert!(p.reached, "closest {}", p.closest_dist);
    assert!(p.collision_free && p.min_clearance > 0.0);
    assert!(p.final_dist < 0.5, "final {}", p.final_dist);
}

#[test]
fn wall_across_the_straight_line_is_avoided() {
    let map = Map::from_sdf(|x, y| boxd(x, y, 2.8, 3.1, -0.8, 0.8));
    let goal = [6.0, 0.0];
    let p = plan(&map, goal, 2);
    check_shape(&p);
    assert!(p.collision_free, "min clearance {}", p.min_clearance);
    assert!(p.reached, "closest {}", p.closest_dist);
    // it went around: some pose beside the wall's end
    assert!(
        p.poses
            .iter()
            .any(|q| (q[0] - 3.0).abs() < 0.3 && q[1].abs() > 1.2),
        "did not pass the wall's end"
    );
}

#[test]
fn goal_inside_obstacle_gives_partial_plan() {
    let map = Map::from_sdf(|x, y| disc(x, y, 5.0, 0.0, 1.0));
    let p = plan(&map, [5.0, 0.0], 3);
    check_shape(&p);
    assert!(!p.reached, "reached a goal inside an obstacle");
    assert!(
        p.collision_free,
        "best partial should stay out of the obstacle"
    );
}

#[test]
fn goal_outside_domain_gives_partial_plan() {
    let map = Map::from_sdf(|x, y| disc(x, y, 9.5, 4.5, 0.2));
    for goal in [[14.0, 0.0], [-3.0, 0.0], [5.0, 9.0]] {
        let p = plan(&map, goal, 4);
        check_shape(&p);
        assert!(!p.reached, "goal {goal:?}");
    }
}
