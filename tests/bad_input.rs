//! Bad input gets a clear error naming what is wrong: config files with unknown keys or
//! out-of-range values, malformed scene files, and misuse of the env API.

use coopmerge::model::config::ScenarioConfig;
use coopmerge::model::scene::SceneFile;
use coopmerge::par::Par;
use coopmerge::vecenv::{Autoreset, Engine, EnvError, StepBatch, VecEnv};

fn config_error(text: &str) -> String {
    ScenarioConfig::from_toml_str(text, "test.toml")
        .unwrap_err()
        .to_string()
}

#[test]
fn config_unknown_key_is_rejected() {
    let e = config_error("min_car = 3\n");
    assert!(e.contains("min_car"), "{e}");
}

#[test]
fn config_out_of_range_values_name_the_key() {
    for (text, key) in [
        ("min_cars = 15\nmax_cars = 14\n", "min_cars"),
        ("max_cars = 17\n", "max_cars"),
        ("max_cars = 1\nmin_cars = 0\n", "max_cars"),
        ("cooperation = { constant = 1.5 }\n", "cooperation.constant"),
        (
            "desired_speed = { constant = -1.0 }\n",
            "desired_speed.constant",
        ),
        ("initial_speed_std = -1.0\n", "initial_speed_std"),
        ("ego_initial_speed = -2.0\n", "ego_initial_speed"),
        ("burn_in_min = 30\n", "burn_in_min"),
        ("time_limit = 0\n", "time_limit"),
    ] {
        let e = config_error(text);
        assert!(e.contains(key), "{text:?} gave {e}");
        assert!(e.contains("must be"), "{e}");
    }
}

#[test]
fn config_wrong_types_and_variants_are_rejected() {
    assert!(config_error("cooperation = \"sometimes\"\n").contains("cooperation"));
    assert!(config_error("min_cars = \"ten\"\n").contains("min_cars"));
    assert!(config_error("idm_negative_gap = \"ignore\"\n").contains("idm_negative_gap"));
}

#[test]
fn config_file_round_trip_and_missing_file() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("c.toml");
    std::fs::write(&p, "min_cars = 5\nmax_cars = 12\ncooperation = \"grid\"\n").unwrap();
    let c = ScenarioConfig::load(&p).unwrap();
    assert_eq!((c.min_cars, c.max_cars), (5, 12));
    let e = ScenarioConfig::load(&dir.path().join("absent.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("absent.toml"), "{e}");
}

fn scene_error(text: &str) -> String {
    SceneFile::from_json(text, "scene.json")
        .unwrap_err()
        .to_string()
}

#[test]
fn scene_errors_name_the_field() {
    let ok = r#"{"ego":{"lane":"merge","s":35.0,"v":5.0,"a":0.0},"cars":[{"s":85.0,"v":4.9,"cooperation":1.0,"desired_speed":5.0}],"observe_cooperation":false}"#;
    assert_eq!(SceneFile::from_json(ok, "ok").unwrap().cars.len(), 1);
    for (text, field) in [
        (r#"{"ego":{"lane":"merge","s":60.0,"v":5.0}}"#, "ego.s"),
        (r#"{"ego":{"lane":"main","s":10.0,"v":-1.0}}"#, "ego.v"),
        (
            r#"{"ego":{"lane":"main","s":10.0,"v":1.0,"a":5.0}}"#,
            "ego.a",
        ),
        (r#"{"ego":{"lane":"ramp","s":10.0,"v":1.0}}"#, "ramp"),
        (
            r#"{"ego":{"lane":"main","s":10.0,"v":1.0},"cars":[{"s":85.0,"v":4.9,"cooperation":2.0,"desired_speed":5.0}]}"#,
            "cars[0].cooperation",
        ),
        (
            r#"{"ego":{"lane":"main","s":10.0,"v":1.0},"cars":[{"s":85.0,"v":4.9,"desired_speed":5.0}]}"#,
            "cooperation",
        ),
        (
            r#"{"ego":{"lane":"main","s":10.0,"v":1.0},"cars":[{"s":151.0,"v":4.9,"cooperation":1.0,"desired_speed":5.0}]}"#,
            "cars[0].s",
        ),
        (
            r#"{"ego":{"lane":"main","s":10.0,"v":1.0},"speed":3}"#,
            "speed",
        ),
        (r#"{"ego":{"lane":"main","s":10.0,"v":1.0}"#, "EOF"),
    ] {
        let e = scene_error(text);
        assert!(e.contains(field), "{text} gave {e}");
    }
}

#[test]
fn env_rejects_misuse() {
    assert!(matches!(
        VecEnv::new(
            ScenarioConfig::default(),
            0,
            Engine::Batch,
            Autoreset::SameStep,
            Par::Seq
        ),
        Err(EnvError::NoEnvs)
    ));
    let bad = ScenarioConfig {
        max_cars: 40,
        ..ScenarioConfig::default()
    };
    assert!(matches!(
        VecEnv::new(bad, 4, Engine::Batch, Autoreset::SameStep, Par::Seq),
        Err(EnvError::Config(_))
    ));
    let mut env = VecEnv::new(
        ScenarioConfig::default(),
        4,
        Engine::Batch,
        Autoreset::SameStep,
        Par::Seq,
    )
    .unwrap();
    let mut out = StepBatch::new(4);
    env.reset(0, &mut out).unwrap();
    assert!(matches!(
        env.step(&[4, 4, 4], &mut out),
        Err(EnvError::ShapeMismatch {
            expected: 4,
            got: 3
        })
    ));
    assert!(matches!(
        env.step(&[4, 0, 4, 4], &mut out),
        Err(EnvError::InvalidAction { env: 1, action: 0 })
    ));
    assert!(matches!(
        env.step(&[4, 4, 4, 8], &mut out),
        Err(EnvError::InvalidAction { env: 3, action: 8 })
    ));
    let mut small = StepBatch::new(2);
    assert!(matches!(
        env.step(&[4; 4], &mut small),
        Err(EnvError::BatchSize {
            expected: 4,
            got: 2
        })
    ));
    assert!(matches!(
        env.reset_with_seeds(&[1, 2], &mut out),
        Err(EnvError::ShapeMismatch { .. })
    ));
}

#[test]
fn a_step_batch_with_a_resized_column_is_refused_by_name() {
    // StepBatch's columns are public: a caller that resized one gets an error naming it, on
    // both engines, from step, reset and the masked reset, never an index out of bounds.
    for engine in [Engine::Batch, Engine::Scalar] {
        let mut env = VecEnv::new(
            ScenarioConfig::default(),
            5,
            engine,
            Autoreset::SameStep,
            Par::Seq,
        )
        .unwrap();
        let mut good = StepBatch::new(5);
        env.reset(0, &mut good).unwrap();
        type Cut = fn(&mut StepBatch);
        let cuts: [(&str, Cut); 4] = [
            ("obs", |b| b.obs.truncate(3)),
            ("episode_length", |b| {
                b.episode_length.pop().map(drop).unwrap()
            }),
            ("final_obs", |b| b.final_obs.push(0.0)),
            ("has_final_obs", |b| b.has_final_obs.clear()),
        ];
        for (column, cut) in cuts {
            let mut out = good.clone();
            cut(&mut out);
            for e in [
                env.step(&[4; 5], &mut out).unwrap_err(),
                env.reset(1, &mut out).unwrap_err(),
                env.reset_envs(&[true; 5], &mut out).unwrap_err(),
            ] {
                assert!(
                    matches!(e, EnvError::BatchColumn { column: c, n_envs: 5, .. } if c == column),
                    "{engine:?} {column}: {e}"
                );
                assert!(e.to_string().contains(column), "{e}");
            }
        }
    }
}

#[test]
fn belief_table_in_config() {
    let c = ScenarioConfig::from_toml_str(
        "[belief]\nencoding = \"reference\"\nfilter = \"grid\"\ngrid_points = 21\n",
        "b.toml",
    )
    .unwrap();
    let b = c.belief.unwrap();
    assert_eq!(b.grid_points, 21);
    assert!(config_error("[belief]\ngrid_points = 1\n").contains("belief.grid_points"));
    assert!(config_error("[belief]\nfilter = \"particle\"\n").contains("filter"));
    assert!(config_error("[belief]\nencodings = \"none\"\n").contains("encodings"));
}
