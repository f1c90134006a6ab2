//! The soak's invariant checks (`vecenv::audit`) hold on real runs of both engines and catch
//! each kind of broken state they name: a speed jump, a negative or NaN speed, a car moved
//! backwards, a changed car count, an ego moved back, a bad observation, bad flags. The short
//! soak over every variant is clean and its counts do not depend on the threads (issue 34).

use coopmerge::experiment::soak::{soak, SoakConfig, Variant};
use coopmerge::experiment::Silent;
use coopmerge::model::config::ScenarioConfig;
use coopmerge::model::scenario::Scenario;
use coopmerge::par::Par;
use coopmerge::vecenv::audit::Audit;
use coopmerge::vecenv::{Autoreset, Engine, StepBatch, VecEnv};

fn env(engine: Engine) -> (VecEnv, StepBatch) {
    let mut e = VecEnv::new(
        ScenarioConfig::default(),
        6,
        engine,
        Autoreset::NextStep,
        Par::Seq,
    )
    .unwrap();
    let mut out = StepBatch::new(6);
    e.reset(3, &mut out).unwrap();
    (e, out)
}

/// Step `env` a few times (audited), then break env 1's state with `edit` after one more step
/// and return the audit's message.
fn broken(
    engine: Engine,
    edit: impl Fn(&mut Scenario),
    columns: impl Fn(&mut StepBatch),
) -> String {
    let (mut e, mut out) = env(engine);
    let mut audit = Audit::new(&e, &out).unwrap();
    for _ in 0..5 {
        e.step(&[4; 6], &mut out).unwrap();
        audit.check_step(&e, &out).unwrap();
    }
    e.step(&[4; 6], &mut out).unwrap();
    let mut sc = e.scenario(1);
    assert!(sc.t > 0 && !e.is_done(1), "env 1 must be in an episode");
    edit(&mut sc);
    e.set_scenario(1, &sc);
    columns(&mut out);
    let err = audit.check_step(&e, &out).unwrap_err();
    assert_eq!(err.env, 1, "{err}");
    assert_eq!(err.step, 6);
    err.to_string()
}

fn state(edit: impl Fn(&mut Scenario) + Copy) -> [String; 2] {
    [Engine::Scalar, Engine::Batch].map(|e| broken(e, edit, |_| {}))
}

#[test]
fn a_car_speed_jump_is_caught() {
    for m in state(|sc| sc.car_v[2] += 3.0) {
        assert!(m.contains("car 2 speed went from"), "{m}");
    }
}

#[test]
fn negative_and_nan_speeds_are_caught() {
    for m in state(|sc| sc.car_v[0] = -0.25) {
        assert!(m.contains("car 0") && m.contains("v = -0.25"), "{m}");
    }
    for m in state(|sc| sc.car_v[3] = f64::NAN) {
        assert!(m.contains("car 3") && m.contains("NaN"), "{m}");
    }
}

#[test]
fn a_car_moved_backwards_is_caught() {
    for m in state(|sc| {
        let s = sc.car_s()[4];
        sc.set_car_s(4, if s > 10.0 { s - 10.0 } else { s + 130.0 });
    }) {
        assert!(m.contains("car 4 moved"), "{m}");
    }
}

#[test]
fn an_ego_moved_back_or_off_its_span_is_caught() {
    for m in state(|sc| sc.ego.s -= 10.0) {
        assert!(
            m.contains("the ego moved back") || m.contains("ego at s"),
            "{m}"
        );
    }
    for m in state(|sc| sc.ego.a = 3.75) {
        assert!(m.contains("ego acceleration 3.75"), "{m}");
    }
}

#[test]
fn a_changed_car_count_is_caught() {
    for m in state(|sc| sc.push_car(75.0, 5.0, 0.0, 5.0)) {
        assert!(m.contains("car count went from"), "{m}");
    }
}

#[test]
fn bad_columns_are_caught() {
    for engine in [Engine::Scalar, Engine::Batch] {
        let m = broken(engine, |_| {}, |o| o.obs[15 + 1] = f32::NAN);
        assert!(m.contains("observation 1 = NaN"), "{m}");
        let m = broken(engine, |_| {}, |o| o.collision[1] = true);
        assert!(m.contains("terminated = false but collision = true"), "{m}");
        let m = broken(engine, |_| {}, |o| o.truncated[1] = true);
        assert!(
            m.contains("timeout differs") || m.contains("truncated = true"),
            "{m}"
        );
        let m = broken(engine, |_| {}, |o| o.reward[1] = 0.5);
        assert!(m.contains("reward 0.5"), "{m}");
    }
}

#[test]
fn a_short_soak_of_every_variant_is_clean_whatever_the_threads() {
    let cfg = SoakConfig {
        env_steps: 10 * 2 * 64 * 150,
        envs: 64,
        shards: 2,
        mirror_envs: 5,
        seed: 11,
        variants: Variant::ALL.to_vec(),
    };
    let one = soak(&cfg, Par::Seq, None, &Silent).unwrap();
    let two = soak(&cfg, Par::threads(2), None, &Silent).unwrap();
    assert_eq!(one.variants, two.variants);
    assert_eq!(one.total.env_steps, 10 * 2 * 64 * 150);
    for (v, c) in &one.variants {
        assert!(c.episodes > 64, "{}: {} episodes", v.name(), c.episodes);
        assert!(c.collisions > 0 && c.timeouts > 0, "{}: {c:?}", v.name());
        assert_eq!(c.mirror_env_steps, 2 * 5 * 150, "{}", v.name());
        assert!(c.sampled_steps > 0);
    }
}

#[test]
fn a_soak_directory_resumes_and_refuses_another_soak() {
    let dir = std::env::temp_dir().join(format!("coopmerge-soak-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let cfg = SoakConfig {
        env_steps: 2 * 32 * 40,
        envs: 32,
        shards: 2,
        mirror_envs: 1,
        seed: 5,
        variants: vec![Variant::Dense],
    };
    let first = soak(&cfg, Par::Seq, Some(&dir), &Silent).unwrap();
    assert_eq!(first.jobs_run, 2);
    std::fs::remove_file(dir.join("jobs/dense-1.json")).unwrap();
    let again = soak(&cfg, Par::Seq, Some(&dir), &Silent).unwrap();
    assert_eq!(again.jobs_run, 1);
    assert_eq!(again.variants, first.variants);
    let other = SoakConfig { seed: 6, ..cfg };
    let err = soak(&other, Par::Seq, Some(&dir), &Silent)
        .unwrap_err()
        .to_string();
    assert!(err.contains("holds another soak"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}
