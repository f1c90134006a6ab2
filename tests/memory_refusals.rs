//! A run or env that would need more memory than the machine has is refused before anything is
//! allocated, with the estimate by part in the message (issue 34): a replay buffer, a rollout
//! or an env count of absurd size ends in a clear error within a second, never in the
//! allocator's abort minutes into a run.

mod common;

use coopmerge::experiment::overrides::Sources;
use coopmerge::experiment::train::RunConfig;
use coopmerge::model::config::ScenarioConfig;
use coopmerge::par::Par;
use coopmerge::vecenv::{Autoreset, Engine, EnvError, VecEnv};

fn run_config(sets: &[&str]) -> RunConfig {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    let src = Sources {
        sets: &sets,
        ..Sources::default()
    };
    let mut cfg: RunConfig = src
        .resolve(RunConfig::defaults_tree(), "run config")
        .unwrap();
    cfg.finish().unwrap();
    cfg
}

const GIB: u64 = 1 << 30;

#[test]
fn the_paper_run_fits_and_its_estimate_is_about_its_replay() {
    let cfg = run_config(&[]);
    let e = cfg.memory_estimate();
    // 400 000 transitions of 2 x 15 f32 and 6 bytes, with a priority and two sum-tree nodes
    // (prioritized replay, the paper's), twice (the checkpoint's copy).
    let replay = e.parts.iter().find(|p| p.0 == "replay").unwrap().1;
    assert_eq!(replay, 400_000 * (126 + 24));
    assert!(e.total() < GIB / 4, "{e:?}");
    assert!(cfg.check_memory(Some(GIB)).is_ok());
}

#[test]
fn a_replay_too_large_for_the_machine_is_refused_with_the_estimate() {
    let cfg = run_config(&["dqn.buffer_size=100000000000"]);
    let m = cfg.check_memory(Some(24 * GIB)).unwrap_err().to_string();
    assert!(m.contains("this ddqn run needs about 27939.68 GiB"), "{m}");
    assert!(m.contains("replay 13969.84 GiB"), "{m}");
    assert!(m.contains("24.00 GiB available"), "{m}");
    let cfg = run_config(&["train.algo=\"drqn\"", "drqn.buffer_size=100000000000"]);
    let m = cfg.check_memory(Some(24 * GIB)).unwrap_err().to_string();
    assert!(
        m.contains("drqn run needs about") && m.contains("replay"),
        "{m}"
    );
}

#[test]
fn a_rollout_too_large_for_the_machine_is_refused_with_the_estimate() {
    let cfg = run_config(&[
        "train.algo=\"pqn\"",
        "train.envs=1048576",
        "pqn.num_steps=65536",
        "pqn.minibatches=1",
    ]);
    let m = cfg.check_memory(Some(24 * GIB)).unwrap_err().to_string();
    assert!(
        m.contains("pqn run needs about") && m.contains("rollout"),
        "{m}"
    );
}

#[test]
fn too_many_envs_are_refused_before_allocating() {
    let e = VecEnv::new(
        ScenarioConfig::default(),
        1 << 40,
        Engine::Batch,
        Autoreset::NextStep,
        Par::Seq,
    );
    match e {
        Err(EnvError::TooLarge { n_envs, message }) => {
            assert_eq!(n_envs, 1 << 40);
            assert!(
                message.contains("needs about") && message.contains("envs"),
                "{message}"
            );
        }
        Err(other) => panic!("expected TooLarge, got {other}"),
        Ok(_) => panic!("2^40 envs were built"),
    }
}

#[test]
fn train_refuses_an_oversized_replay_at_once() {
    let dir = std::env::temp_dir().join(format!("coopmerge-mem-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let start = std::time::Instant::now();
    common::fails_with(
        &[
            "train",
            "--algo",
            "ddqn",
            "--set",
            "dqn.buffer_size=1000000000000",
            "--out",
            dir.to_str().unwrap(),
        ],
        "needs about",
    );
    // Refused before the replay was allocated (which would take minutes, or abort), and
    // before the run directory was made.
    assert!(start.elapsed().as_secs() < 60);
    assert!(!dir.exists(), "the refused run left {}", dir.display());
    let _ = std::fs::remove_dir_all(&dir);
}
