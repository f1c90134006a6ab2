//! The belief filter of spec 7: the worked example of 7.3, the lock, the underflow reset, the
//! shared-prediction filter against the literal re-simulation on >= 1000 random episodes, the
//! grid filter against the binary one, the encodings of the observation (7.5), and the grid
//! filter's accuracy advantage on continuous cooperation levels.

#![allow(clippy::needless_range_loop)]

use coopmerge::belief::{update_binary_literal, Belief, PRIOR};
use coopmerge::model::config::{
    BeliefConfig, BeliefEncoding, Cooperation, FilterKind, ScenarioConfig, Traffic,
};
use coopmerge::model::geometry::Lane;
use coopmerge::model::scenario::{Ego, Scenario};
use coopmerge::rng::{stream, Domain};
use rand::RngExt;

fn binary() -> BeliefConfig {
    BeliefConfig::default()
}

fn grid(points: usize) -> BeliefConfig {
    BeliefConfig {
        filter: FilterKind::Grid,
        grid_points: points,
        ..BeliefConfig::default()
    }
}

fn worked_example() -> Scenario {
    Scenario::with_cars(
        Ego {
            lane: Lane::Merge,
            s: 35.0,
            v: 5.0,
            a: 0.0,
        },
        &[(85.0, 4.9, 1.0, 5.0), (70.0, 4.9, 0.0, 5.0)],
    )
}

#[test]
fn worked_example_spec_7_3() {
    let cfg = ScenarioConfig::default();
    let prev = worked_example();
    let mut next = prev;
    next.step(7, &cfg);
    assert_eq!(next.car_a[0], -2.0, "the true car 2 yields");
    let mut b = Belief::new(&binary());
    b.update(&prev, 7, &next, &cfg);
    assert!(
        (b.estimate(0) - 0.77258).abs() < 1e-5,
        "theta_2 = {}",
        b.estimate(0)
    );
    assert_eq!(b.estimate(1), PRIOR, "car 3 is not a neighbour");
    // The literal re-simulation agrees bit for bit.
    let mut theta = [PRIOR; 2];
    update_binary_literal(&prev, 7, &next, &cfg, &mut theta);
    assert_eq!(theta[0].to_bits(), b.estimate(0).to_bits());
    assert_eq!(theta[1], PRIOR);
}

#[test]
fn belief_converges_and_locks_near_one() {
    let cfg = ScenarioConfig::default();
    let mut sc = worked_example();
    let mut b = Belief::new(&binary());
    let mut thetas = Vec::new();
    for _ in 0..5 {
        let prev = sc;
        sc.step(7, &cfg);
        b.update(&prev, 7, &sc, &cfg);
        thetas.push(b.estimate(0));
    }
    assert!(thetas.windows(2).all(|w| w[1] >= w[0]), "{thetas:?}");
    // Lock: theta within sqrt(eps) of 1 is never updated again, even by contrary evidence.
    let mut theta = [1.0 - 1e-9, PRIOR];
    let prev = worked_example();
    let mut next = prev;
    next.cooperation[0] = 0.0;
    next.step(7, &cfg);
    update_binary_literal(&prev, 7, &next, &cfg, &mut theta);
    assert_eq!(theta[0], 1.0 - 1e-9);
}

#[test]
fn underflow_resets_to_the_prior() {
    let cfg = ScenarioConfig::default();
    let prev = worked_example();
    let mut next = prev;
    next.step(7, &cfg);
    // An observation 60 m away from every prediction: both densities underflow to 0.
    next.ego.s = 0.0;
    next.set_car_s(0, 140.0);
    let mut theta = [0.8, 0.3];
    update_binary_literal(&prev, 7, &next, &cfg, &mut theta);
    assert_eq!(theta, [PRIOR, PRIOR]);
    let mut b = Belief::new(&binary());
    b.update(&prev, 7, &next, &cfg);
    assert_eq!(b.estimate(0), PRIOR);
}

/// Random-action episodes; calls `f(prev, action, next)` on every transition.
fn episodes(
    cfg: &ScenarioConfig,
    n: usize,
    seed: u64,
    mut f: impl FnMut(usize, &Scenario, u8, &Scenario),
) {
    for e in 0..n {
        let mut sc = Scenario::sample(cfg, &mut stream(seed, e as u64, Domain::Scenario));
        let mut rng = stream(seed, e as u64, Domain::Policy);
        loop {
            let a = rng.random_range(1..=7u8);
            let prev = sc;
            let o = sc.step(a, cfg);
            f(e, &prev, a, &sc);
            if o.terminated || o.truncated {
                break;
            }
        }
    }
}

#[test]
fn shared_prediction_filter_matches_literal_resimulation() {
    for (traffic, seed) in [(Traffic::Dense, 1), (Traffic::Mixed, 2)] {
        let cfg = ScenarioConfig::with_traffic(traffic);
        let mut fast = Belief::new(&binary());
        let mut literal = [PRIOR; 16];
        let mut current = usize::MAX;
        let mut moved = 0;
        episodes(&cfg, 500, seed, |e, prev, a, next| {
            if e != current {
                current = e;
                fast.reset();
                literal = [PRIOR; 16];
            }
            fast.update(prev, a, next, &cfg);
            update_binary_literal(prev, a, next, &cfg, &mut literal);
            for k in 0..prev.n_cars() {
                assert_eq!(
                    fast.estimate(k).to_bits(),
                    literal[k].to_bits(),
                    "episode {e} car {k}"
                );
                moved += (literal[k] != PRIOR) as usize;
            }
        });
        assert!(moved > 1000, "the beliefs must actually move ({moved})");
    }
}

#[test]
fn two_point_grid_equals_the_binary_filter() {
    let cfg = ScenarioConfig::default();
    let (mut b, mut g) = (Belief::new(&binary()), Belief::new(&grid(2)));
    let mut current = usize::MAX;
    episodes(&cfg, 200, 3, |e, prev, a, next| {
        if e != current {
            current = e;
            b.reset();
            g.reset();
        }
        b.update(prev, a, next, &cfg);
        g.update(prev, a, next, &cfg);
        for k in 0..prev.n_cars() {
            assert!(
                (b.estimate(k) - g.estimate(k)).abs() < 1e-12,
                "{} vs {}",
                b.estimate(k),
                g.estimate(k)
            );
        }
    });
}

#[test]
fn grid_filter_estimates_continuous_levels_better() {
    let cfg = ScenarioConfig {
        cooperation: Cooperation::Uniform,
        ..ScenarioConfig::default()
    };
    let (mut b, mut g) = (Belief::new(&binary()), Belief::new(&grid(11)));
    let (mut err_b, mut err_g, mut count) = (0.0, 0.0, 0usize);
    let mut current = usize::MAX;
    episodes(&cfg, 400, 4, |e, prev, a, next| {
        if e != current {
            current = e;
            b.reset();
            g.reset();
        }
        b.update(prev, a, next, &cfg);
        g.update(prev, a, next, &cfg);
        let order = next.order();
        let nb = coopmerge::model::observation::neighbours_sorted(
            next.ego.lane,
            next.ego.s,
            &next.car_s()[..next.n_cars()],
            &order[..next.n_cars()],
        );
        for (k, _) in nb.into_iter().flatten() {
            err_b += (b.estimate(k) - next.cooperation[k]).abs();
            err_g += (g.estimate(k) - next.cooperation[k]).abs();
            count += 1;
        }
    });
    let (mae_b, mae_g) = (err_b / count as f64, err_g / count as f64);
    assert!(count > 10_000);
    println!(
        "cooperation MAE over {count} neighbour observations: binary {mae_b:.4}, grid {mae_g:.4}"
    );
    assert!(
        mae_g < mae_b,
        "grid MAE {mae_g:.4} must beat binary MAE {mae_b:.4}"
    );
}

#[test]
fn encodings_spec_7_5() {
    let cfg = ScenarioConfig::default();
    // figure_paper scene: car 3 (k = 1) is front and fore_main, car 2 (k = 0) rear_main and merge.
    let sc = Scenario::with_cars(
        Ego {
            lane: Lane::Merge,
            s: 38.0,
            v: 10.0,
            a: 0.0,
        },
        &[(80.0, 10.0, 1.0, 5.0), (107.0, 10.0, 0.0, 5.0)],
    );
    let mut b = Belief::new(&binary());
    let prev = sc;
    let mut next = sc;
    next.step(4, &cfg);
    b.update(&prev, 4, &next, &cfg);
    let theta = *b.estimates();
    let mut obs = [0.0f32; 15];
    next.observe(false, &mut obs);
    let base = obs;
    b.encode(&next, BeliefEncoding::Probability, &mut obs);
    assert_eq!(
        [obs[5], obs[8], obs[11], obs[14]],
        [
            theta[1] as f32,
            theta[1] as f32,
            theta[0] as f32,
            theta[0] as f32
        ]
    );
    let mut obs = base;
    b.encode(&next, BeliefEncoding::Reference, &mut obs);
    let ind = |k: usize| if theta[k] > 0.5 { 1.0 } else { 0.0 };
    // front -> 6, merge -> 9, fore_main -> 12, rear_main -> 15 (1-based)
    assert_eq!(
        [obs[5], obs[8], obs[11], obs[14]],
        [ind(1), ind(0), ind(1), ind(0)]
    );
    // The leak: with no car behind the merge point the reference's merge slot (9) has no
    // neighbour and keeps its base value, which under observe_cooperation is fore_main's true c.
    let mut lone = Scenario::empty();
    lone.ego = Ego {
        lane: Lane::Merge,
        s: 38.0,
        v: 10.0,
        a: 0.0,
    };
    lone.push_car(107.0, 10.0, 1.0, 5.0);
    let mut obs = [0.0f32; 15];
    lone.observe(true, &mut obs);
    assert_eq!(
        (obs[5], obs[8]),
        (1.0, 1.0),
        "FO base: front and fore_main hold c = 1"
    );
    Belief::new(&binary()).encode(&lone, BeliefEncoding::Reference, &mut obs);
    assert_eq!(obs[5], 0.0, "front: 1{{0.5 > 0.5}} = 0");
    assert_eq!(obs[11], 0.0, "fore_main's indicator goes to slot 12");
    assert_eq!(obs[8], 1.0, "slot 9 leaks the true level");
    assert_eq!(obs[14], 0.0, "slot 15 (rear_main) absent, base 0");
}

#[test]
fn vecenv_writes_the_belief_into_the_observation() {
    use coopmerge::par::Par;
    use coopmerge::vecenv::{Autoreset, Engine, StepBatch, VecEnv};
    for engine in [Engine::Scalar, Engine::Batch] {
        let cfg = ScenarioConfig {
            belief: Some(binary()),
            ..ScenarioConfig::default()
        };
        let mut env = VecEnv::new(cfg, 1, engine, Autoreset::SameStep, Par::Seq).unwrap();
        let mut out = StepBatch::new(1);
        env.reset(0, &mut out).unwrap();
        env.set_scenario(0, &worked_example());
        env.step(&[7], &mut out).unwrap();
        let theta = env.belief(0).unwrap().estimate(0);
        assert!((theta - 0.77258).abs() < 1e-5);
        // Car 2 (at 87.2 m after the step) is the fore_main and merge neighbour of the ego.
        assert_eq!(out.obs[14], theta as f32, "merge slot");
        assert_eq!(out.obs[5], 0.0, "no car past the merge point: front absent");
    }
}

#[test]
fn beliefs_are_kept_per_id_across_a_wrap_around() {
    let cfg = ScenarioConfig::default();
    // Car 2 yields in front of the ego (the worked example); car 3 is about to wrap.
    let mut sc = worked_example();
    sc.push_car(147.0, 5.0, 0.0, 5.0);
    let mut b = Belief::new(&binary());
    let prev = sc;
    sc.step(7, &cfg);
    b.update(&prev, 7, &sc, &cfg);
    let theta2 = b.estimate(0);
    assert!(theta2 > 0.7);
    assert_eq!(
        sc.car_s()[2],
        0.0,
        "car 4 wrapped to s = 0 and kept its id (index 2)"
    );
    // The next update still tracks car 2 at index 0 and leaves car 4's prior untouched.
    let prev = sc;
    sc.step(7, &cfg);
    b.update(&prev, 7, &sc, &cfg);
    assert!(b.estimate(0) >= theta2);
    assert_eq!(b.estimate(2), PRIOR);
    // Updates are independent across ids in the steady-state model: updating a car alone, from
    // the same transition, gives the same value as updating every car in id order.
    let mut all = [PRIOR; 3];
    update_binary_literal(&prev, 7, &sc, &cfg, &mut all);
    let mut only_car_2 = [PRIOR, 1.0, 1.0]; // locked cars are skipped
    update_binary_literal(&prev, 7, &sc, &cfg, &mut only_car_2);
    assert_eq!(all[0].to_bits(), only_car_2[0].to_bits());
}
