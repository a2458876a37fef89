use crate::common::{Map, disc};
use vega_mppi::{EsdfView, MppiError, MppiParams, NoiseKey, Planner};

#[test]
fn invalid_params_are_typed_errors() {
    let map = Map::from_sdf(|x, y| disc(x, y, 9.0, 4.0, 0.2));
    let bad = [
        MppiParams {
            dt: 0.0,
            ..Default::default()
        },
        MppiParams {
            horizon_steps: 1,
            ..Default::default()
        },
        MppiParams {
            samples: 0,
            ..Default::default()
        },
        MppiParams {
            lambda: -1.0,
            ..Default::default()
        },
        MppiParams {
            v_min: 3.0,
            ..Default::default()
        },
        MppiParams {
            noise_std_w: f64::NAN,
            ..Default::default()
        },
        MppiParams {
            iterations: 0,
            ..Default::default()
        },
    ];
    for p in bad {
        let mut pl = Planner::new(p.clone());
        let r = pl.plan(&map.view(), [5.0, 0.0], NoiseKey::default());
        assert!(
            matches!(r, Err(MppiError::InvalidParams { .. })),
            "{p:?} gave {r:?}"
        );
    }
}

#[test]
fn inconsistent_views_and_goals_are_typed_errors() {
    let data = vec![1.0f32; 100];
    let mut pl = Planner::new(MppiParams {
        samples: 64,
        iterations: 1,
        ..Default::default()
    });
    let views = [
        EsdfView {
            data: &data,
            nx: 10,
            ny: 11,
            resolution: 0.05,
            origin_x: 0.0,
            origin_y: 0.0,
        },
        EsdfView {
            data: &data,
            nx: 100,
            ny: 1,
            resolution: 0.05,
            origin_x: 0.0,
            origin_y: 0.0,
        },
        EsdfView {
            data: &data,
            nx: 10,
            ny: 10,
            resolution: 0.0,
            origin_x: 0.0,
            origin_y: 0.0,
        },
        EsdfView {
            data: &data,
            nx: 10,
            ny: 10,
            resolution: 0.05,
            origin_x: f32::NAN,
            origin_y: 0.0,
        },
    ];
    for v in views {
        assert!(matches!(
            pl.plan(&v, [1.0, 0.0], NoiseKey::default()),
            Err(MppiError::InvalidEsdf(_))
        ));
    }
    let mut nan = data.clone();
    nan[5] = f32::NAN;
    let v = EsdfView {
        data: &nan,
        nx: 10,
        ny: 10,
        resolution: 0.05,
        origin_x: 0.0,
        origin_y: 0.0,
    };
    assert!(matches!(
        pl.plan(&v, [1.0, 0.0], NoiseKey::default()),
        Err(MppiError::InvalidEsdf(_))
    ));
    let ok = EsdfView {
        data: &data,
        nx: 10,
        ny: 10,
        resolution: 0.05,
        origin_x: 0.0,
        origin_y: -0.25,
    };
    assert!(matches!(
        pl.plan(&ok, [f32::INFINITY, 0.0], NoiseKey::default()),
        Err(MppiError::NonFiniteGoal(..))
    ));
    // a tiny valid grid (0.5 m square): every sample toward the 3 m goal leaves the domain, which counts
    // as collision; still a plan (`reached` is the distance criterion only, as in the reference)
    let p = pl.plan(&ok, [3.0, 0.0], NoiseKey::default()).unwrap();
    assert!(!p.collision_free);
    assert!(p.cost >= 5000.0);
    assert_eq!(p.controls.len(), 100);
}
