//! Conformance cases of the spec: section 12.4 (action map, kinematics, lane transfer, wrap,
//! collisions, features, IDM / C-IDM), the tables of 1.4, 5.1, 5.3 and 6.2, the Appendix A trace
//! of runtests T3, and runtests T1 and T2 (12.1).

use coopmerge::model::action::action_map;
use coopmerge::model::cidm::Cars;
use coopmerge::model::cidm::{cidm_accelerations, idm_acceleration, EgoView};
use coopmerge::model::collision::vehicles_collide;
use coopmerge::model::config::{Cooperation, NegativeGap, ScenarioConfig};
use coopmerge::model::geometry::{self, global_pose, Lane, MERGE_LANE_LENGTH};
use coopmerge::model::observation::{decode_ego, NORMALISERS};
use coopmerge::model::scenario::{advance, advance_main, kinematics, wrap, Ego, Scenario};
use coopmerge::rng::{stream, Domain};
use rand::RngExt;

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

fn scene(ego: (Lane, f64, f64, f64), cars: &[(f64, f64, f64, f64)]) -> Scenario {
    Scenario::with_cars(
        Ego {
            lane: ego.0,
            s: ego.1,
            v: ego.2,
            a: ego.3,
        },
        cars,
    )
}

#[test]
fn action_map_12_4_1() {
    assert_eq!(action_map(3.0, 6), 3.5);
    assert_eq!(action_map(3.0, 5), 3.5);
    assert_eq!(action_map(3.0, 1), -4.0);
    assert_eq!(action_map(3.0, 7), 0.0);
    assert_eq!(action_map(3.0, 2), 2.0);
    assert_eq!(action_map(-3.8, 2), -4.0);
}

#[test]
fn kinematics_12_4_2() {
    assert_eq!(kinematics(1.5, -4.0), (0.25, 0.0));
    assert_eq!(kinematics(0.5, -4.0), (0.0, 0.0));
    assert_eq!(kinematics(5.0, 0.0).0, 2.5);
}

#[test]
fn lane_transfer_12_4_3() {
    assert_eq!(advance(Lane::Merge, 47.5, 2.5), (Lane::Main, 100.0));
    assert_eq!(advance(Lane::Merge, 48.0, 2.5), (Lane::Main, 100.5));
    assert_eq!(advance(Lane::Main, 149.0, 2.5), (Lane::Main, 150.0));
    // Landing exactly on L_R keeps the vehicle on the ramp for one more step (spec 2.3).
    assert_eq!(
        advance(Lane::Merge, MERGE_LANE_LENGTH - 2.0, 2.0),
        (Lane::Merge, MERGE_LANE_LENGTH)
    );
}

#[test]
fn wrap_12_4_4() {
    let cfg = ScenarioConfig::default();
    // A car at 147.9 with v = 5 and a = 0 is clamped to 150, then wrapped to 0 with v = 5.
    let (ds, v) = kinematics(5.0, 0.0);
    assert_eq!(advance_main(147.9, ds), 150.0);
    assert_eq!((wrap(advance_main(147.9, ds)), v), (0.0, 5.0));
    // In a full step the wrapped car keeps its id, speed and driver.
    let mut sc = scene((Lane::Merge, 0.0, 0.0, 0.0), &[(147.9, 5.0, 1.0, 6.0)]);
    sc.step(4, &cfg);
    let (_, v_expected) = kinematics(5.0, sc.car_a[0]);
    assert_eq!(
        (sc.n_cars(), sc.car_s()[0], sc.car_v[0]),
        (1, 0.0, v_expected)
    );
    assert_eq!((sc.cooperation[0], sc.desired_speed[0]), (1.0, 6.0));
    assert_eq!(wrap(148.5), 0.0);
    assert_eq!(wrap(147.99), 147.99);
    // The ego at 150 is not wrapped and is at the goal.
    let mut ego = scene((Lane::Main, 149.0, 5.0, 0.0), &[]);
    let o = ego.step(4, &cfg);
    assert_eq!(ego.ego.s, 150.0);
    assert!(o.goal && o.terminated && o.reward == 1.0);
}

#[test]
fn collision_main_lane_12_4_5() {
    let ego = |s| global_pose(Lane::Main, s);
    assert!(vehicles_collide(ego(100.0), ego(103.99)));
    assert!(vehicles_collide(ego(100.0), ego(104.0)));
    assert!(!vehicles_collide(ego(100.0), ego(104.01)));
    assert!(vehicles_collide(ego(100.0), ego(96.0)));
    assert!(!vehicles_collide(ego(100.0), ego(95.99)));
}

#[test]
fn collision_grid_spec_1_4() {
    let rows = [
        (0.0, "........XXXXXXXXX..."),
        (1.0, ".......XXXXXXXXX...."),
        (2.0, ".......XXXXXXXX....."),
        (3.0, ".......XXXXXXX......"),
        (4.0, ".......XXXXXX......."),
        (5.0, ".......XXXXX........"),
        (6.0, "...................."),
        (7.0, "...................."),
    ];
    for (delta, row) in rows {
        let ego = global_pose(Lane::Merge, MERGE_LANE_LENGTH - delta);
        let got: String = (88..108)
            .map(|sc| {
                if vehicles_collide(ego, global_pose(Lane::Main, sc as f64)) {
                    'X'
                } else {
                    '.'
                }
            })
            .collect();
        assert_eq!(got, row, "delta = {delta}");
    }
}

#[test]
fn largest_colliding_ramp_distance_spec_1_4() {
    for (s_c, expected) in [
        (96.0, 5.943),
        (98.0, 5.943),
        (100.0, 4.192),
        (102.0, 2.390),
        (104.0, 0.214),
    ] {
        let car = global_pose(Lane::Main, s_c);
        let mut largest = f64::NAN;
        for k in 0..=80_000 {
            let delta = k as f64 * 1e-4;
            if vehicles_collide(global_pose(Lane::Merge, MERGE_LANE_LENGTH - delta), car) {
                largest = delta;
            }
        }
        assert!(
            close(largest, expected, 1.5e-3),
            "s_c {s_c}: largest colliding delta {largest}, spec {expected}"
        );
    }
}

#[test]
fn idm_table_spec_5_1() {
    let f = NegativeGap::Formula;
    let b = NegativeGap::Brake;
    let cases = [
        (5.0, 5.0, 10.0, -1.805, -1.805),
        (5.0, 5.0, 20.0, -0.45125, -0.45125),
        (4.9, 4.9, 150.0, 0.147493, 0.147493),
        (5.0, 0.0, 5.0, -2.0, -2.0),
        (5.0, 5.0, -1.0, -2.0, -2.0),
        (0.0, 0.0, -4.0, 1.5, -2.0),
        (0.0, 5.0, -2.0, 0.0, -2.0),
    ];
    for (v, v_oth, g, a_formula, a_brake) in cases {
        assert!(
            close(idm_acceleration(v, v_oth, g, 5.0, f), a_formula, 1e-6),
            "formula {v} {v_oth} {g}"
        );
        assert!(
            close(idm_acceleration(v, v_oth, g, 5.0, b), a_brake, 1e-6),
            "brake {v} {v_oth} {g}"
        );
    }
}

fn one_car_cidm(car: (f64, f64), ego: (f64, f64), c: f64) -> f64 {
    let mut out = [0.0];
    cidm_accelerations(
        EgoView::Merge { s: ego.0, v: ego.1 },
        Cars::new(&[car.0], &[car.1], &[c], &[5.0]),
        NegativeGap::Formula,
        &mut out,
    );
    out[0]
}

#[test]
fn cidm_decision_table_spec_5_3() {
    let cases = [
        ((85.0, 4.9), (35.0, 5.0), 1.0, -2.0),
        ((85.0, 4.9), (35.0, 5.0), 0.5, 0.147493),
        ((85.0, 4.9), (35.0, 5.0), 0.0, 0.147493),
        ((85.0, 4.9), (19.0, 5.0), 1.0, 0.147493),
        ((85.0, 5.0), (35.0, 4.9), 1.0, -0.008022),
        ((101.0, 5.0), (45.0, 5.0), 1.0, -0.008022),
        ((80.0, 5.0), (40.0, 0.0), 1.0, -0.008022),
        ((70.0, 5.0), (30.0, 5.0), 0.6, -0.008022),
        ((70.0, 5.0), (30.0, 5.0), 0.7, -2.0),
    ];
    for (car, ego, c, expected) in cases {
        let a = one_car_cidm(car, ego, c);
        assert!(
            close(a, expected, 1e-6),
            "car {car:?} ego {ego:?} c {c}: {a} vs {expected}"
        );
    }
}

#[test]
fn cidm_non_finite_ttm_edge_cases_spec_5_3() {
    // A car stopped before the merge point: TTM_a = +inf. With c > 0 it yields to a moving
    // merging vehicle; with c = 0, 0 * inf = NaN and it does not.
    let yield_c1 = one_car_cidm((90.0, 0.0), (35.0, 5.0), 1.0);
    let no_yield_c0 = one_car_cidm((90.0, 0.0), (35.0, 5.0), 0.0);
    assert!(yield_c1 < no_yield_c0, "{yield_c1} vs {no_yield_c0}");
    // A car stopped exactly at s = 100: TTM_a = 0/0 = NaN, considered but never yields.
    let at_merge = one_car_cidm((100.0, 0.0), (35.0, 5.0), 1.0);
    let ring = idm_acceleration(0.0, 0.0, 150.0, 5.0, NegativeGap::Formula);
    assert_eq!(at_merge, ring);
}

#[test]
fn leader_ties_go_to_scene_order_and_ring_rule_spec_5_2() {
    // Two cars at the same s are each other's leader with headway -4: both brake at -2.
    let mut out = [0.0; 3];
    cidm_accelerations(
        EgoView::Absent,
        Cars::new(&[50.0, 50.0, 10.0], &[5.0, 5.0, 5.0], &[0.0; 3], &[5.0; 3]),
        NegativeGap::Brake,
        &mut out,
    );
    assert_eq!(&out[..2], &[-2.0, -2.0]);
    // The front-most car follows the rearmost over the 150 m ring, centre to centre.
    let mut out = [0.0; 2];
    cidm_accelerations(
        EgoView::Absent,
        Cars::new(&[140.0, 5.0], &[5.0, 3.0], &[0.0; 2], &[5.0; 2]),
        NegativeGap::Formula,
        &mut out,
    );
    assert_eq!(
        out[0],
        idm_acceleration(5.0, 3.0, 150.0 - 140.0 + 5.0, 5.0, NegativeGap::Formula)
    );
    // The ego on the main lane is a leader (bumper headway).
    let mut out = [0.0; 1];
    cidm_accelerations(
        EgoView::Main { s: 110.0, v: 2.0 },
        Cars::new(&[100.0], &[5.0], &[0.0], &[5.0]),
        NegativeGap::Formula,
        &mut out,
    );
    assert_eq!(
        out[0],
        idm_acceleration(5.0, 2.0, 6.0, 5.0, NegativeGap::Formula)
    );
}

#[test]
fn features_figure_paper_scene_spec_6_2() {
    let sc = scene(
        (Lane::Merge, 38.0, 10.0, 0.0),
        &[(80.0, 10.0, 1.0, 5.0), (107.0, 10.0, 0.0, 5.0)],
    );
    let raw = sc.features_raw(false);
    let expected = [
        -12.0, 10.0, 0.0, 7.0, 10.0, 0.0, 17.8116, 10.0, 0.0, 9.1884, 10.0, 0.0, 20.0, 10.0, 0.0,
    ];
    for k in 0..15 {
        assert!(
            close(raw[k], expected[k], 1e-4),
            "slot {}: {} vs {}",
            k + 1,
            raw[k],
            expected[k]
        );
    }
    let mut obs = [0.0f32; 15];
    sc.observe(false, &mut obs);
    let norm = [
        -0.12, 0.6667, -0.0, 0.07, 0.6667, 0.0, 0.178116, 0.6667, 0.0, 0.091884, 0.6667, 0.0, 0.2,
        0.6667, 0.0,
    ];
    for k in 0..15 {
        assert!(
            close(obs[k] as f64, norm[k], 1e-4),
            "normalised slot {}",
            k + 1
        );
    }
    assert!(obs[2].is_sign_negative(), "ego acceleration 0 / -4 = -0");
    // With full observation the cooperation slots hold the true levels.
    let fo = sc.features_raw(true);
    assert_eq!([fo[5], fo[8], fo[11], fo[14]], [0.0, 0.0, 1.0, 1.0]);
}

#[test]
fn features_ego_on_main_lane_spec_6_2() {
    let sc = scene(
        (Lane::Main, 110.0, 5.0, 1.0),
        &[(104.0, 5.0, 0.0, 5.0), (120.0, 4.0, 0.0, 5.0)],
    );
    assert_eq!(
        sc.features_raw(false),
        [10.0, 5.0, 1.0, 10.0, 4.0, 0.0, 10.0, 4.0, 0.0, 6.0, 5.0, 0.0, 6.0, 5.0, 0.0]
    );
    let mut obs = [0.0f32; 15];
    sc.observe(false, &mut obs);
    assert_eq!(obs[2], -0.25);
}

#[test]
fn features_no_cars_initial_state_spec_6_2() {
    let sc = scene((Lane::Merge, 0.0, 10.0, 0.0), &[]);
    let raw = sc.features_raw(true);
    assert_eq!(
        raw,
        [
            -49.99999999999999,
            10.0,
            0.0,
            -3.0,
            -3.0,
            0.0,
            -3.0,
            -3.0,
            0.0,
            -3.0,
            -3.0,
            0.0,
            -3.0,
            -3.0,
            0.0
        ]
    );
    assert_eq!(raw[0] / NORMALISERS[0], -0.49999999999999994);
    assert_eq!(raw[3] / NORMALISERS[3], -0.03);
    assert_eq!(raw[4] / NORMALISERS[4], -0.2);
}

#[test]
fn appendix_a_trace_runtests_t3() {
    let cfg = ScenarioConfig::default();
    let mut sc = scene((Lane::Merge, 35.0, 5.0, 0.0), &[(85.0, 4.9, 1.0, 5.0)]);
    // (step, ego lane, ego s, car s, car v, car accel)
    let rows = [
        (1, Lane::Merge, 37.5, 87.2, 3.9, -2.0),
        (2, Lane::Merge, 40.0, 88.9, 2.9, -2.0),
        (3, Lane::Merge, 42.5, 90.1, 1.9, -2.0),
        (4, Lane::Merge, 45.0, 90.8, 0.9, -2.0),
        (5, Lane::Merge, 47.5, 91.0, 0.0, -2.0),
        (6, Lane::Main, 100.0, 91.09, 0.36, 0.72),
        (7, Lane::Main, 102.5, 91.4733, 1.1731, 1.6262),
        (8, Lane::Main, 105.0, 92.2739, 2.0292, 1.7122),
        (10, Lane::Main, 110.0, 95.0779, 3.5114, 1.3472),
        (15, Lane::Main, 122.5, 105.4931, 4.4030, 0.0645),
        (20, Lane::Main, 135.0, 116.6384, 4.5046, 0.0331),
        (25, Lane::Main, 147.5, 127.9876, 4.5709, 0.0229),
        (26, Lane::Main, 150.0, 130.2757, 4.5816, 0.0215),
    ];
    let mut next = 0;
    for step in 1..=26u32 {
        let o = sc.step(7, &cfg);
        assert!(!o.collision, "no collision in T3 (step {step})");
        assert_eq!(o.terminated, step == 26, "terminal only at step 26");
        assert_eq!(o.reward, if step == 26 { 1.0 } else { 0.0 });
        assert_eq!(sc.ego.v, 5.0);
        if rows[next].0 == step {
            let (_, lane, ego_s, car_s, car_v, car_a) = rows[next];
            assert_eq!(sc.ego.lane, lane, "step {step}");
            assert!(
                close(sc.ego.s, ego_s, 1e-9),
                "step {step} ego s {}",
                sc.ego.s
            );
            assert!(
                close(sc.car_s()[0], car_s, 1e-4),
                "step {step} car s {}",
                sc.car_s()[0]
            );
            assert!(
                close(sc.car_v[0], car_v, 1e-4),
                "step {step} car v {}",
                sc.car_v[0]
            );
            assert!(
                close(sc.car_a[0], car_a, 1e-4),
                "step {step} car a {}",
                sc.car_a[0]
            );
            next += 1;
        }
    }
    assert_eq!(next, rows.len());
    assert!(sc.at_goal());
    // The ramp exit is strict against L_R: after step 5 the ego at 47.5 + 2.5 lands on the
    // main lane at exactly 100.0.
}

#[test]
fn runtests_t1_environment() {
    assert_eq!(geometry::ROAD_END, 150.0);
    let l12 = geometry::merge_lane_length(geometry::merge_lane_start(
        50.0,
        std::f64::consts::PI / 12.0,
    ));
    assert_eq!(l12, 50.0);
    let l7 =
        geometry::merge_lane_length(geometry::merge_lane_start(50.0, std::f64::consts::PI / 7.0));
    assert_eq!(l7, 49.99999999999999);
    assert_eq!(l7, MERGE_LANE_LENGTH);
}

#[test]
fn runtests_t2_generative_mdp_feature_round_trip() {
    let cfg = ScenarioConfig {
        min_cars: 1,
        max_cars: 12,
        cooperation: Cooperation::Grid,
        observe_cooperation: true,
        ego_initial_speed: 0.0,
        ..ScenarioConfig::default()
    };
    // The reference samples one car (n_cars_main = 1) on 12 slots: take the first seed whose
    // car count is 1.
    let mut sc = (0..)
        .map(|seed| Scenario::sample(&cfg, &mut stream(seed, 0, Domain::Scenario)))
        .find(|sc| sc.n_cars() == 1)
        .unwrap();
    let mut rng = stream(1, 0, Domain::Policy);
    let check = |sc: &Scenario| {
        let raw = sc.features_raw(true);
        let norm: Vec<f64> = (0..15).map(|k| raw[k] / NORMALISERS[k]).collect();
        let (lane, s, v) = decode_ego(&norm);
        assert_eq!(lane, sc.ego.lane);
        let (x0, y0, h0) = global_pose(sc.ego.lane, sc.ego.s);
        let (x1, y1, h1) = global_pose(lane, s);
        let tol = f64::EPSILON.sqrt();
        for (a, b) in [(x0, x1), (y0, y1), (h0, h1), (sc.ego.v, v)] {
            assert!(
                (a - b).abs() <= tol * a.abs().max(b.abs()).max(1.0),
                "{a} vs {b}"
            );
        }
    };
    check(&sc);
    for _ in 0..100 {
        let o = sc.step(rng.random_range(1..=7u8), &cfg);
        check(&sc);
        if o.terminated {
            break;
        }
    }
}
