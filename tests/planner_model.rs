//! The merge scenario as the planners' generative model (spec 10.3, 10.4): the MCTS reward
//! and the drivers the baselines assume.

use coopmerge::model::config::ScenarioConfig;
use coopmerge::model::geometry::Lane;
use coopmerge::model::scenario::{Ego, Scenario};
use coopmerge::plan::{Assumption, MergeModel, DEFAULT_DESIRED_SPEED, PROGRESS_REWARD};
use coopmerge_algos::mcts::GenerativeModel;
use rand::SeedableRng;

#[test]
fn mcts_reward_spec_10_3() {
    let m = MergeModel::new(ScenarioConfig::default());
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(0);
    // Forward motion on the ramp: the progress bonus only.
    let sc = Scenario::with_cars(
        Ego {
            lane: Lane::Merge,
            s: 10.0,
            v: 5.0,
            a: 0.0,
        },
        &[],
    );
    assert_eq!(m.step(&sc, 3, &mut rng).1, PROGRESS_REWARD);
    // Standing still: nothing.
    let still = Scenario::with_cars(
        Ego {
            lane: Lane::Merge,
            s: 10.0,
            v: 0.0,
            a: 0.0,
        },
        &[],
    );
    assert_eq!(m.step(&still, 3, &mut rng).1, 0.0);
    // Reaching the goal: +1 plus the progress bonus.
    let near = Scenario::with_cars(
        Ego {
            lane: Lane::Main,
            s: 148.0,
            v: 5.0,
            a: 0.0,
        },
        &[],
    );
    let (next, r) = m.step(&near, 3, &mut rng);
    assert!(m.is_terminal(&next));
    assert_eq!(r, 1.0 + PROGRESS_REWARD);
    // A crash: -1 + 0.1 = -0.9 (spec 10.5 counts it by the sign of the last reward).
    let crash = Scenario::with_cars(
        Ego {
            lane: Lane::Main,
            s: 100.0,
            v: 5.0,
            a: 0.0,
        },
        &[(104.0, 0.0, 0.0, 5.0)],
    );
    let (next, r) = m.step(&crash, 3, &mut rng);
    assert!(m.is_terminal(&next));
    assert!((r - (-1.0 + PROGRESS_REWARD)).abs() < 1e-12);
}

#[test]
fn baseline_assumptions_spec_10_4() {
    let sc = Scenario::with_cars(
        Ego {
            lane: Lane::Merge,
            s: 0.0,
            v: 10.0,
            a: 0.0,
        },
        &[(50.0, 5.0, 1.0, 4.0), (80.0, 5.0, 0.0, 6.0)],
    );
    assert_eq!(Assumption::TrueModel.model_of(&sc), sc);
    let half = Assumption::Cooperation {
        level: 0.5,
        true_desired_speed: false,
    }
    .model_of(&sc);
    assert_eq!(&half.cooperation[..2], &[0.5, 0.5]);
    assert_eq!(&half.desired_speed[..2], &[DEFAULT_DESIRED_SPEED; 2]);
    let corrected = Assumption::Cooperation {
        level: 0.0,
        true_desired_speed: true,
    }
    .model_of(&sc);
    assert_eq!(&corrected.desired_speed[..2], &[4.0, 6.0]);
    assert_eq!(corrected.car_s()[..2], sc.car_s()[..2]);
}

/// The rollouts step in place; that path must be the copying `step` exactly.
#[test]
fn step_in_place_is_step() {
    use coopmerge::rng::{stream, Domain};
    let cfg = ScenarioConfig::default();
    let m = MergeModel::new(cfg.clone());
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(1);
    for e in 0..50 {
        let mut a = Scenario::sample(&cfg, &mut stream(8, e, Domain::Scenario));
        for k in 0..60 {
            let action = (k * 5 + e as usize) % 7;
            let (b, r) = m.step(&a, action, &mut rng);
            let r2 = m.step_in_place(&mut a, action, &mut rng);
            assert_eq!(r, r2);
            assert_eq!(
                serde_json::to_string(&a).unwrap(),
                serde_json::to_string(&b).unwrap()
            );
            if m.is_terminal(&a) {
                break;
            }
        }
    }
}
