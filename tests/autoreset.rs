//! Gymnasium autoreset semantics of the vectorized env: `SameStep` (final observation kept),
//! `NextStep` (the step after the end resets, its action ignored) and `Disabled` (caller resets).

use coopmerge::model::config::ScenarioConfig;
use coopmerge::model::scenario::Scenario;
use coopmerge::par::Par;
use coopmerge::rng::{stream, Domain};
use coopmerge::vecenv::{Autoreset, Engine, EnvError, StepBatch, VecEnv};

fn cfg() -> ScenarioConfig {
    // Episodes end by time-out after 3 steps under "keep" if nothing else happens first.
    ScenarioConfig {
        time_limit: 3,
        ..ScenarioConfig::default()
    }
}

fn obs_of(sc: &Scenario, cfg: &ScenarioConfig) -> Vec<f32> {
    let mut o = vec![0.0; 15];
    sc.observe(cfg.observe_cooperation, &mut o);
    o
}

#[test]
fn same_step_resets_inside_the_ending_step() {
    for engine in [Engine::Scalar, Engine::Batch] {
        let cfg = cfg();
        let mut env = VecEnv::new(cfg.clone(), 3, engine, Autoreset::SameStep, Par::Seq).unwrap();
        let mut out = StepBatch::new(3);
        env.reset(21, &mut out).unwrap();
        // Env 1's stream gives its first and second episodes.
        let mut rng = stream(21, 1, Domain::Scenario);
        let mut first = Scenario::sample(&cfg, &mut rng);
        let second = Scenario::sample(&cfg, &mut rng);
        assert_eq!(out.obs_row(1), obs_of(&first, &cfg).as_slice());
        for _ in 0..3 {
            first.step(4, &cfg);
        }
        env.step(&[4; 3], &mut out).unwrap();
        env.step(&[4; 3], &mut out).unwrap();
        assert!(!out.has_final_obs[1]);
        env.step(&[4; 3], &mut out).unwrap();
        assert!(out.truncated[1] && out.timeout[1] && out.has_final_obs[1]);
        assert_eq!(out.episode_length[1], 3);
        assert_eq!(&out.final_obs[15..30], obs_of(&first, &cfg).as_slice());
        assert_eq!(out.obs_row(1), obs_of(&second, &cfg).as_slice());
        assert_eq!(env.scenario(1), second);
    }
}

#[test]
fn next_step_resets_on_the_following_step_and_ignores_its_action() {
    for engine in [Engine::Scalar, Engine::Batch] {
        let cfg = cfg();
        let run = |last_action: u8| {
            let mut env =
                VecEnv::new(cfg.clone(), 2, engine, Autoreset::NextStep, Par::Seq).unwrap();
            let mut out = StepBatch::new(2);
            env.reset(8, &mut out).unwrap();
            for _ in 0..3 {
                env.step(&[4, 4], &mut out).unwrap();
            }
            assert!(out.truncated[0] && !out.has_final_obs[0]);
            let terminal_obs = out.obs_row(0).to_vec();
            env.step(&[last_action, last_action], &mut out).unwrap();
            assert_eq!(out.reward[0], 0.0);
            assert!(!out.terminated[0] && !out.truncated[0]);
            assert_eq!(out.episode_length[0], 0);
            assert_ne!(out.obs_row(0), terminal_obs.as_slice());
            (out.obs.clone(), env.scenario(0))
        };
        assert_eq!(run(1), run(7), "the reset step's action is ignored");
        let mut rng = stream(8, 0, Domain::Scenario);
        Scenario::sample(&cfg, &mut rng);
        assert_eq!(run(4).1, Scenario::sample(&cfg, &mut rng));
    }
}

#[test]
fn disabled_autoreset_requires_an_explicit_reset() {
    for engine in [Engine::Scalar, Engine::Batch] {
        let mut env = VecEnv::new(cfg(), 2, engine, Autoreset::Disabled, Par::Seq).unwrap();
        let mut out = StepBatch::new(2);
        env.reset(1, &mut out).unwrap();
        for _ in 0..3 {
            env.step(&[4, 4], &mut out).unwrap();
        }
        assert!(env.is_done(0) && env.is_done(1));
        assert!(matches!(
            env.step(&[4, 4], &mut out),
            Err(EnvError::NeedsReset { env: 0 })
        ));
        env.reset_done(&mut out).unwrap();
        assert!(!env.is_done(0));
        assert_eq!(out.episode_length[0], 0);
        env.step(&[4, 4], &mut out).unwrap();
        assert_eq!(out.episode_length, vec![1, 1]);
    }
}

#[test]
fn episode_return_and_length_accumulate() {
    // A scene that ends in a goal: the ego alone on the main lane 2.5 m before the road end.
    let cfg = ScenarioConfig::default();
    let mut env = VecEnv::new(cfg, 1, Engine::Batch, Autoreset::SameStep, Par::Seq).unwrap();
    let mut out = StepBatch::new(1);
    env.reset(0, &mut out).unwrap();
    let mut sc = Scenario::empty();
    sc.ego.lane = coopmerge::model::geometry::Lane::Main;
    sc.ego.s = 145.0;
    sc.ego.v = 5.0;
    env.set_scenario(0, &sc);
    env.step(&[4], &mut out).unwrap();
    assert_eq!(
        (out.reward[0], out.goal[0], out.terminated[0]),
        (0.0, false, false)
    );
    env.step(&[4], &mut out).unwrap();
    assert_eq!(
        (out.reward[0], out.goal[0], out.terminated[0]),
        (1.0, true, true)
    );
    assert_eq!((out.episode_length[0], out.episode_return[0]), (2, 1.0));
    assert!(out.has_final_obs[0]);
}
