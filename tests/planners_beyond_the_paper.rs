//! Belief MCTS, RL-guided MCTS and the shield as `eval` policies: the belief sampler's draws,
//! determinism across threads, and settings refused by name.

use coopmerge::belief::Belief;
use coopmerge::experiment::eval::{evaluate_baseline, summarise, Policy};
use coopmerge::experiment::policy::{policy_by_name, ObsMode, PlannerOptions};
use coopmerge::model::config::{BeliefConfig, DesiredSpeed, ScenarioConfig};
use coopmerge::par::Par;
use coopmerge::plan::BeliefSampler;
use coopmerge::shield::ShieldConfig;
use coopmerge_algos::mcts::RootSampler;
use rand::SeedableRng;

const REFERENCE_RL: &str = "assets/reference/policy_false.safetensors";

#[test]
fn the_belief_sampler_draws_desired_speeds_from_the_scenario_and_levels_from_the_belief() {
    let cfg = ScenarioConfig::default();
    let root = coopmerge::model::scenario::Scenario::sample(
        &cfg,
        &mut coopmerge::rng::stream(1, 0, coopmerge::rng::Domain::Scenario),
    );
    let belief = Belief::new(&BeliefConfig::default());
    let mut sampler = BeliefSampler {
        belief: &belief,
        desired_speed: DesiredSpeed::Reference,
        speeds: None,
    };
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(2);
    let (mut speeds, mut ones, mut draws) = ([0usize; 3], 0usize, 0usize);
    for _ in 0..5000 {
        let s = sampler.sample(&root, &mut rng);
        assert_eq!(s.car_s(), root.car_s(), "only the hidden part is drawn");
        for k in 0..s.n_cars() {
            speeds[(s.desired_speed[k] - 4.0) as usize] += 1;
            ones += (s.cooperation[k] == 1.0) as usize;
            draws += 1;
        }
    }
    // The reference's weights 0.2 / 0.3 / 0.5 and the prior θ = 0.5, within 4 standard errors.
    for (n, p) in speeds.iter().zip([0.2, 0.3, 0.5]) {
        let f = *n as f64 / draws as f64;
        assert!(
            (f - p).abs() < 4.0 * (p * (1.0 - p) / draws as f64).sqrt(),
            "{speeds:?}"
        );
    }
    let f = ones as f64 / draws as f64;
    assert!((f - 0.5).abs() < 4.0 * (0.25 / draws as f64).sqrt(), "{f}");
}

#[test]
fn the_desired_speed_filter_finds_each_cars_level_from_its_accelerations() {
    use coopmerge::model::geometry::Lane;
    use coopmerge::model::scenario::{Ego, Scenario};
    use coopmerge::plan::DesiredSpeedFilter;
    let cfg = ScenarioConfig::default();
    // Three cars far apart, the ego at the ramp's start (no car considers it): each follows its
    // free-road IDM, whose acceleration tells its desired speed.
    let mut sc = Scenario::with_cars(
        Ego {
            lane: Lane::Merge,
            s: 0.0,
            v: 0.0,
            a: 0.0,
        },
        &[
            (10.0, 4.5, 0.0, 6.0),
            (60.0, 4.5, 1.0, 4.0),
            (110.0, 4.9, 0.0, 5.0),
        ],
    );
    let belief = Belief::new(&BeliefConfig::default());
    let mut f = DesiredSpeedFilter::new(DesiredSpeed::Reference);
    assert_eq!(f.posterior(0), [0.2, 0.3, 0.5]);
    for _ in 0..4 {
        let prev = sc;
        sc.step(7, &cfg);
        f.update(&prev, &sc, &cfg, &belief);
    }
    for (k, level) in [(0, 2), (1, 0), (2, 1)] {
        assert!(
            f.posterior(k)[level] > 0.99,
            "car {k}: {:?}",
            f.posterior(k)
        );
    }
    // One desired speed: nothing to learn.
    let mut one = DesiredSpeedFilter::new(DesiredSpeed::Constant(15.0));
    let prev = sc;
    sc.step(7, &cfg);
    one.update(&prev, &sc, &cfg, &belief);
    assert_eq!((one.levels(), one.posterior(0)), (&[15.0][..], &[1.0][..]));
}

fn planner(guide: Option<&str>, obs: ObsMode) -> PlannerOptions {
    PlannerOptions {
        iterations: 30,
        depth: 15,
        guide: guide.map(String::from),
        guide_obs: obs,
        ..PlannerOptions::default()
    }
}

#[test]
fn new_policies_give_the_same_episodes_on_one_and_two_threads() {
    let mut cfg = ScenarioConfig::default();
    ObsMode::Belief.apply(&mut cfg);
    let net = coopmerge::experiment::policy::policy_from_file(REFERENCE_RL.as_ref()).unwrap();
    let cases: Vec<(&str, Policy)> = vec![
        (
            "mcts-belief",
            policy_by_name("mcts-belief", &planner(None, ObsMode::Plain)).unwrap(),
        ),
        (
            "mcts-guided",
            policy_by_name("mcts-guided", &planner(Some(REFERENCE_RL), ObsMode::Plain)).unwrap(),
        ),
        (
            "mcts-belief-guided",
            policy_by_name(
                "mcts-belief-guided",
                &planner(Some(REFERENCE_RL), ObsMode::Belief),
            )
            .unwrap(),
        ),
        (
            "shielded network",
            Policy::shielded(net, ShieldConfig::default()).unwrap(),
        ),
        (
            "shielded planner",
            Policy::shielded(
                policy_by_name("mcts-belief", &planner(None, ObsMode::Plain)).unwrap(),
                ShieldConfig::default(),
            )
            .unwrap(),
        ),
    ];
    for (name, p) in cases {
        let one = evaluate_baseline(&cfg, p.clone(), 6, 3, Par::Seq, &|_| {});
        let two = evaluate_baseline(&cfg, p, 6, 3, Par::threads(2), &|_| {});
        assert_eq!(one, two, "{name}");
        let s = summarise(&one);
        assert_eq!(s.episodes, 6);
        if name.starts_with("shielded") {
            assert!(s.shield_replaced_pct.is_some() && s.shield_none_safe.is_some());
        }
    }
}

#[test]
fn guided_planners_need_a_feed_forward_guide_and_other_policies_refuse_one() {
    let e = policy_by_name("mcts-guided", &planner(None, ObsMode::Plain))
        .unwrap_err()
        .to_string();
    assert!(e.contains("needs --guide PATH"), "{e}");
    let e = policy_by_name("mcts-fo", &planner(Some(REFERENCE_RL), ObsMode::Plain))
        .unwrap_err()
        .to_string();
    assert!(e.contains("--guide is read by mcts-guided"), "{e}");
    let e = policy_by_name(
        "mcts-guided",
        &planner(Some("no/such/file"), ObsMode::Plain),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("no/such/file"), "{e}");
    let bad = PlannerOptions {
        guide_temperature: 0.0,
        ..planner(Some(REFERENCE_RL), ObsMode::Plain)
    };
    let e = policy_by_name("mcts-guided", &bad).unwrap_err().to_string();
    assert!(e.contains("guide.temperature"), "{e}");
    let net = coopmerge::experiment::policy::policy_from_file(REFERENCE_RL.as_ref()).unwrap();
    let shielded = Policy::shielded(net, ShieldConfig::default()).unwrap();
    let e = Policy::shielded(shielded, ShieldConfig::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("already shielded"), "{e}");
}
