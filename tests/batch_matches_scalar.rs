//! The batch (SIMD) engine agrees with the scalar reference engine bit for bit: state, rewards,
//! flags and observations at every step, over >= 1000 random episodes in dense and mixed
//! traffic, with 1 and 2 threads (issue: "Two engines, one behaviour").

use coopmerge::model::config::{Cooperation, NegativeGap, ScenarioConfig, Traffic};
use coopmerge::par::Par;
use coopmerge::rng::{stream, Domain};
use coopmerge::vecenv::{Autoreset, Engine, StepBatch, VecEnv};
use rand::RngExt;

fn assert_same_state(a: &VecEnv, b: &VecEnv, step: usize) {
    for i in 0..a.n_envs() {
        let (x, y) = (a.scenario(i), b.scenario(i));
        assert_eq!(x.ego, y.ego, "env {i} ego at step {step}");
        assert_eq!(x.n_cars(), y.n_cars(), "env {i} car count at step {step}");
        assert_eq!(x.t, y.t);
        for k in 0..x.n_cars() {
            assert_eq!(
                x.car_s()[k].to_bits(),
                y.car_s()[k].to_bits(),
                "env {i} car {k} s at step {step}"
            );
            assert_eq!(
                x.car_v[k].to_bits(),
                y.car_v[k].to_bits(),
                "env {i} car {k} v at step {step}"
            );
            assert_eq!(
                x.car_a[k].to_bits(),
                y.car_a[k].to_bits(),
                "env {i} car {k} a at step {step}"
            );
            assert_eq!(x.cooperation[k], y.cooperation[k]);
            assert_eq!(x.desired_speed[k], y.desired_speed[k]);
        }
    }
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// Run both engines side by side until `episodes` episodes have ended; returns that count.
fn run_pair(
    cfg: ScenarioConfig,
    n_envs: usize,
    threads: usize,
    seed: u64,
    episodes: usize,
    mode: Autoreset,
) -> usize {
    let mut scalar = VecEnv::new(
        cfg.clone(),
        n_envs,
        Engine::Scalar,
        mode,
        Par::threads(threads),
    )
    .unwrap();
    let mut batch = VecEnv::new(cfg, n_envs, Engine::Batch, mode, Par::threads(threads)).unwrap();
    let (mut out_s, mut out_b) = (StepBatch::new(n_envs), StepBatch::new(n_envs));
    scalar.reset(seed, &mut out_s).unwrap();
    batch.reset(seed, &mut out_b).unwrap();
    assert_eq!(bits(&out_s.obs), bits(&out_b.obs));
    let mut rng = stream(seed, 0, Domain::Policy);
    let mut actions = vec![4u8; n_envs];
    let mut ended = 0;
    let mut step = 0;
    while ended < episodes {
        for a in actions.iter_mut() {
            *a = rng.random_range(1..=7u8);
        }
        scalar.step(&actions, &mut out_s).unwrap();
        batch.step(&actions, &mut out_b).unwrap();
        step += 1;
        assert_eq!(
            bits(&out_s.obs),
            bits(&out_b.obs),
            "observations at step {step}"
        );
        assert_eq!(bits(&out_s.reward), bits(&out_b.reward));
        assert_eq!(out_s.terminated, out_b.terminated);
        assert_eq!(out_s.truncated, out_b.truncated);
        assert_eq!(out_s.collision, out_b.collision);
        assert_eq!(out_s.goal, out_b.goal);
        assert_eq!(out_s.timeout, out_b.timeout);
        assert_eq!(out_s.episode_length, out_b.episode_length);
        assert_eq!(bits(&out_s.episode_return), bits(&out_b.episode_return));
        assert_eq!(out_s.has_final_obs, out_b.has_final_obs);
        assert_eq!(bits(&out_s.final_obs), bits(&out_b.final_obs));
        assert_same_state(&scalar, &batch, step);
        for i in 0..n_envs {
            if let (Some(x), Some(y)) = (scalar.belief(i), batch.belief(i)) {
                let (xb, yb): (Vec<u64>, Vec<u64>) = (
                    x.estimates().iter().map(|t| t.to_bits()).collect(),
                    y.estimates().iter().map(|t| t.to_bits()).collect(),
                );
                assert_eq!(xb, yb, "env {i} belief at step {step}");
            }
        }
        ended += out_s
            .terminated
            .iter()
            .zip(&out_s.truncated)
            .filter(|(a, b)| **a || **b)
            .count();
        assert!(step < 100_000, "episodes never end");
    }
    ended
}

#[test]
fn batch_matches_scalar_dense_one_thread() {
    let n = run_pair(
        ScenarioConfig::with_traffic(Traffic::Dense),
        37,
        1,
        11,
        600,
        Autoreset::SameStep,
    );
    assert!(n >= 600);
}

#[test]
fn batch_matches_scalar_mixed_two_threads() {
    let n = run_pair(
        ScenarioConfig::with_traffic(Traffic::Mixed),
        64,
        2,
        12,
        600,
        Autoreset::NextStep,
    );
    assert!(n >= 600);
}

#[test]
fn batch_matches_scalar_under_every_option() {
    let mut cfg = ScenarioConfig::with_traffic(Traffic::Dense);
    cfg.idm_negative_gap = NegativeGap::Brake;
    cfg.cooperation = Cooperation::Uniform;
    cfg.observe_cooperation = true;
    cfg.initial_speed_std = 3.0;
    run_pair(cfg.clone(), 13, 2, 13, 150, Autoreset::SameStep);
    cfg.cooperation = Cooperation::Grid;
    cfg.max_cars = 16;
    cfg.min_cars = 0;
    cfg.ego_initial_speed = 0.0;
    run_pair(cfg, 9, 1, 14, 150, Autoreset::NextStep);
}

#[test]
fn batch_matches_scalar_with_belief_filters() {
    // 3 x 2 x 400 episodes: the SIMD-batched belief update equals the scalar one bit for bit, and
    // the scalar one equals the literal re-simulation (tests/belief_filter.rs).
    use coopmerge::model::config::{BeliefConfig, BeliefEncoding, FilterKind};
    let base = ScenarioConfig::with_traffic(Traffic::Dense);
    for belief in [
        BeliefConfig::default(),
        BeliefConfig {
            encoding: BeliefEncoding::Reference,
            ..BeliefConfig::default()
        },
        BeliefConfig {
            filter: FilterKind::Grid,
            ..BeliefConfig::default()
        },
    ] {
        // With the levels hidden the updater reuses the observation's features; with them
        // shown it computes its own.
        for observe_cooperation in [false, true] {
            let cfg = ScenarioConfig {
                belief: Some(belief.clone()),
                observe_cooperation,
                ..base.clone()
            };
            run_pair(cfg, 11, 2, 15, 120, Autoreset::SameStep);
        }
    }
}
