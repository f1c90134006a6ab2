//! The safety shield (`coopmerge::shield`) on constructed scenes: it never takes an action its
//! look-ahead proves unsafe when a safe one exists, keeps every action on an empty road, and
//! masks what a car alongside or a car closing fast from behind makes dangerous.

use coopmerge::model::action::{action_map, action_of_index, N_ACTIONS};
use coopmerge::model::config::ScenarioConfig;
use coopmerge::model::geometry::{Lane, MERGE_LANE_LENGTH};
use coopmerge::model::scenario::{Ego, Scenario};
use coopmerge::shield::{assess, choose, Decision, ShieldConfig, ShieldKind, Verdict};

fn kinds() -> [ShieldConfig; 3] {
    let d = ShieldConfig::default();
    [
        d,
        ShieldConfig {
            kind: ShieldKind::WorstCase,
            horizon: 4,
            ..d
        },
        ShieldConfig {
            kind: ShieldKind::Reference,
            ..d
        },
    ]
}

/// Whatever the proposal and preference, a safe action is taken when one exists.
fn never_picks_a_proven_unsafe_action(sc: &Scenario, v: &Verdict) {
    let any_safe = v.iter().any(Option::is_none);
    for proposed in 0..N_ACTIONS {
        for q in [None, Some([0.3, -1.0, 0.2, 0.9, 0.1, 0.5, -0.2])] {
            let (i, d) = choose(proposed, q.as_ref().map(|q| &q[..]), sc.ego.a, v);
            if any_safe {
                assert!(v[i].is_none(), "took unsafe action {i} of {v:?}");
                assert_eq!(
                    d,
                    if i == proposed && v[proposed].is_none() {
                        Decision::Kept
                    } else {
                        Decision::Replaced
                    }
                );
                if let (Some(q), Decision::Replaced) = (q, d) {
                    // The safe action of highest Q.
                    let best = (0..N_ACTIONS)
                        .filter(|&j| v[j].is_none())
                        .max_by(|&a, &b| q[a].total_cmp(&q[b]).then(b.cmp(&a)))
                        .unwrap();
                    assert_eq!(i, best);
                }
            } else {
                assert_eq!(d, Decision::NoneSafe);
                // The least unsafe: no action's first possible contact is later.
                assert!(v.iter().all(|t| t.unwrap() <= v[i].unwrap()), "{v:?}");
            }
        }
    }
}

#[test]
fn an_empty_road_keeps_every_action() {
    let cfg = ScenarioConfig::default();
    for (lane, s) in [
        (Lane::Merge, 10.0),
        (Lane::Merge, 45.0),
        (Lane::Main, 120.0),
    ] {
        let sc = Scenario::with_cars(
            Ego {
                lane,
                s,
                v: 5.0,
                a: 0.0,
            },
            &[],
        );
        for shield in kinds() {
            let v = assess(&sc, &cfg, &shield, None);
            assert_eq!(v, [None; N_ACTIONS], "{shield:?} at {lane:?} {s}");
            for p in 0..N_ACTIONS {
                assert_eq!(choose(p, None, 0.0, &v), (p, Decision::Kept));
            }
        }
    }
}

#[test]
fn a_car_alongside_at_the_merge_point_masks_going_and_keeps_braking() {
    let cfg = ScenarioConfig::default();
    // The ego 7 m before the merge point at 4 m/s, a non-yielding car about to pass the merge
    // point beside it: moving on puts the ego into the car within two steps; a hard brake stops
    // it short of the zone where a car can touch it (5.94 m, spec 1.4).
    let sc = Scenario::with_cars(
        Ego {
            lane: Lane::Merge,
            s: MERGE_LANE_LENGTH - 7.0,
            v: 4.0,
            a: 1.0,
        },
        &[(97.0, 5.0, 0.0, 5.0), (60.0, 5.0, 0.0, 5.0)],
    );
    for shield in kinds().into_iter().take(2) {
        let v = assess(&sc, &cfg, &shield, None);
        assert!(v[0].is_none(), "{shield:?}: hard brake is safe: {v:?}");
        assert!(v[5].is_some(), "{shield:?}: jerk +1 is not: {v:?}");
        never_picks_a_proven_unsafe_action(&sc, &v);
        // What the look-ahead proves: the true scene collides under jerk +1 then keep.
        let mut s = sc;
        let mut hit = false;
        for t in 0..4 {
            hit |= s.step(if t == 0 { 6 } else { 4 }, &cfg).collision;
        }
        assert!(hit, "the scene is as dangerous as the shield says");
    }
}

#[test]
fn a_car_closing_fast_from_behind_masks_braking() {
    let cfg = ScenarioConfig::default();
    // The ego on the main lane at 3 m/s with a car 7 m behind at 6 m/s: braking lets it hit
    // the ego (the C-IDM brakes at 2 m/s² at most); speeding up gets away.
    let sc = Scenario::with_cars(
        Ego {
            lane: Lane::Main,
            s: 125.0,
            v: 3.0,
            a: 0.0,
        },
        &[(118.0, 6.0, 0.0, 6.0)],
    );
    for shield in kinds().into_iter().take(2) {
        let v = assess(&sc, &cfg, &shield, None);
        assert!(v[0].is_some(), "{shield:?}: hard brake is unsafe: {v:?}");
        assert!(v[5].is_none(), "{shield:?}: jerk +1 is safe: {v:?}");
        never_picks_a_proven_unsafe_action(&sc, &v);
        let (i, d) = choose(0, None, sc.ego.a, &v);
        assert_eq!(d, Decision::Replaced);
        // The safe action nearest the hard brake in acceleration replaces it.
        let accel = |j: usize| action_map(sc.ego.a, action_of_index(j));
        assert!(v[i].is_none());
        for j in (0..N_ACTIONS).filter(|&j| v[j].is_none()) {
            assert!(
                (accel(i) + 4.0).abs() <= (accel(j) + 4.0).abs(),
                "{i} vs {j}: {v:?}"
            );
        }
    }
}

#[test]
fn sampled_scenes_never_get_a_proven_unsafe_action_and_bad_settings_are_refused() {
    let cfg = ScenarioConfig::default();
    let mut rng = coopmerge::rng::stream(7, 0, coopmerge::rng::Domain::Scenario);
    for _ in 0..40 {
        let mut sc = Scenario::sample(&cfg, &mut rng);
        // Walk the ego towards the merge point, where the shield has work.
        for _ in 0..8 {
            if sc.step(5, &cfg).terminated {
                break;
            }
        }
        for shield in kinds() {
            never_picks_a_proven_unsafe_action(&sc, &assess(&sc, &cfg, &shield, None));
        }
    }
    for (bad, field) in [
        (
            ShieldConfig {
                horizon: 0,
                ..ShieldConfig::default()
            },
            "shield.horizon",
        ),
        (
            ShieldConfig {
                confidence: 0.4,
                ..ShieldConfig::default()
            },
            "shield.confidence",
        ),
    ] {
        let e = bad.validate().unwrap_err();
        assert!(e.contains(field), "{e}");
    }
}
