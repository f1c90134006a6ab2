//! Same seed, same results, bit for bit: across thread counts, batch sizes, engines, repeated
//! resets and evaluation thread counts (DEVELOPERS.md "Determinism is a contract").

use coopmerge::experiment::eval::{evaluate_baseline, summarise, BaselinePolicy};
use coopmerge::model::config::{ScenarioConfig, Traffic};
use coopmerge::par::Par;
use coopmerge::rng::{stream, Domain};
use coopmerge::vecenv::{Autoreset, Engine, StepBatch, VecEnv};
use rand::RngExt;

/// Obs of the first `keep` envs over `steps` steps; env i's actions come from stream (99, i).
fn trace(engine: Engine, n_envs: usize, keep: usize, threads: usize, steps: usize) -> Vec<u32> {
    let cfg = ScenarioConfig::with_traffic(Traffic::Dense);
    let mut env = VecEnv::new(
        cfg,
        n_envs,
        engine,
        Autoreset::SameStep,
        Par::threads(threads),
    )
    .unwrap();
    let mut out = StepBatch::new(n_envs);
    env.reset(5, &mut out).unwrap();
    let mut rngs: Vec<_> = (0..n_envs)
        .map(|i| stream(99, i as u64, Domain::Policy))
        .collect();
    let mut actions = vec![4u8; n_envs];
    let mut t = Vec::new();
    for _ in 0..steps {
        for (a, r) in actions.iter_mut().zip(rngs.iter_mut()) {
            *a = r.random_range(1..=7u8);
        }
        env.step(&actions, &mut out).unwrap();
        t.extend(out.obs[..keep * 15].iter().map(|x| x.to_bits()));
        t.extend(out.reward[..keep].iter().map(|x| x.to_bits()));
        t.extend(out.terminated[..keep].iter().map(|&x| x as u32));
    }
    t
}

#[test]
fn results_do_not_depend_on_threads() {
    // 1024 envs are enough for each thread to take a share, sized to its speed as the steps go.
    for (engine, n_envs, steps) in [
        (Engine::Batch, 64, 200),
        (Engine::Scalar, 64, 200),
        (Engine::Batch, 1024, 60),
        (Engine::Scalar, 1024, 30),
    ] {
        assert_eq!(
            trace(engine, n_envs, n_envs, 1, steps),
            trace(engine, n_envs, n_envs, 2, steps),
            "{engine:?}, {n_envs} envs"
        );
    }
}

#[test]
fn results_do_not_depend_on_batch_size() {
    let small = trace(Engine::Batch, 5, 5, 1, 300);
    assert_eq!(small, trace(Engine::Batch, 8, 5, 1, 300));
    assert_eq!(small, trace(Engine::Batch, 103, 5, 2, 300));
    assert_eq!(small, trace(Engine::Scalar, 1000, 5, 2, 300));
}

#[test]
fn reset_with_the_same_seed_repeats_the_run() {
    let cfg = ScenarioConfig::default();
    let mut env = VecEnv::new(cfg, 16, Engine::Batch, Autoreset::NextStep, Par::Seq).unwrap();
    let mut out = StepBatch::new(16);
    env.reset(3, &mut out).unwrap();
    let first = out.obs.clone();
    env.step(&[5; 16], &mut out).unwrap();
    env.reset(3, &mut out).unwrap();
    assert_eq!(first, out.obs);
    env.reset(4, &mut out).unwrap();
    assert_ne!(first, out.obs);
}

#[test]
fn evaluation_does_not_depend_on_threads() {
    let cfg = ScenarioConfig::with_traffic(Traffic::Mixed);
    let a = summarise(&evaluate_baseline(
        &cfg,
        BaselinePolicy::Random,
        300,
        7,
        Par::Seq,
        &|_| {},
    ));
    let b = summarise(&evaluate_baseline(
        &cfg,
        BaselinePolicy::Random,
        300,
        7,
        Par::threads(2),
        &|_| {},
    ));
    assert_eq!(a, b);
    let c = summarise(&evaluate_baseline(
        &cfg,
        BaselinePolicy::Random,
        300,
        8,
        Par::Seq,
        &|_| {},
    ));
    assert_ne!(a, c);
}

/// `reproduce` compares policies on the same states: the observation options (RL (FO), belief)
/// draw nothing, so evaluation episode e starts from the same scene in every mode.
#[test]
fn evaluation_states_are_the_same_for_every_observation_mode() {
    use coopmerge::experiment::eval::episode_start;
    let plain = ScenarioConfig::with_traffic(Traffic::Dense);
    let fo = ScenarioConfig {
        observe_cooperation: true,
        ..plain.clone()
    };
    let belief = ScenarioConfig {
        belief: Some(Default::default()),
        ..plain.clone()
    };
    for e in 0..50 {
        let a = episode_start(&plain, 2019, e);
        for cfg in [&fo, &belief] {
            let b = episode_start(cfg, 2019, e);
            assert_eq!(
                serde_json::to_string(&a).unwrap(),
                serde_json::to_string(&b).unwrap()
            );
        }
    }
}
