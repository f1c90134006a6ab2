//! The entry points of the fuzz targets (`fuzz/fuzz_targets/`, cargo-fuzz and libFuzzer) and of
//! the replay of their corpora in `.ci/run` (`tests/fuzz_corpora_replay.rs`), issue 34: each
//! takes arbitrary bytes the way a user's file or argument reaches coopmerge. Whatever it is
//! given, it returns: an error is a fine answer, a panic, a hang or an abort is a bug. An input
//! that is accepted is then used, so that the fuzzer reaches the code behind the parser: a scene
//! that validates is stepped by both engines (which must agree bit for bit), a scenario config
//! builds envs of both engines and steps them, a run config is resolved with its `--set` lines
//! and its memory estimated, a policy that loads plays an episode, a mutated checkpoint that
//! loads is a whole checkpoint, the Python constructor's arguments that build an env step it.
//!
//! The targets assume `COOPMERGE_MAX_MEMORY` caps the memory an input may ask for (the fuzz
//! scripts set 1 GiB, under libFuzzer's 2 GiB limit): with the machine's whole memory
//! available, an env of millions of envs is a legitimate request, not a bug.

use crate::engine::batch::Chunk;
use crate::experiment::env_args::EnvArgs;
use crate::experiment::overrides::{apply_sets, merge_text};
use crate::experiment::train::{load_checkpoint, RunConfig};
use crate::model::config::ScenarioConfig;
use crate::model::scene::SceneFile;
use crate::par::Par;
use crate::vecenv::audit::same_state;
use crate::vecenv::{Autoreset, Engine, StepBatch, VecEnv};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The targets by name, as `fuzz/fuzz_targets/NAME.rs` and `fuzz/corpus/NAME/` name them.
pub const TARGETS: [&str; 6] = [
    "scene_json",
    "scenario_toml",
    "run_config",
    "checkpoint",
    "policy_file",
    "env_args",
];

/// Run target `name` on `data`; `false` for an unknown name.
pub fn run(name: &str, data: &[u8]) -> bool {
    match name {
        "scene_json" => scene_json(data),
        "scenario_toml" => scenario_toml(data),
        "run_config" => run_config(data),
        "checkpoint" => checkpoint(data),
        "policy_file" => policy_file(data),
        "env_args" => env_args(data),
        _ => return false,
    }
    true
}

/// A scene file (`coopmerge rollout --scene`, `render --scene`): parsed and validated; a valid
/// scene is stepped ten times with every action in turn by the scalar engine and, in one lane
/// of a chunk, by the batch engine, and the two must hold the same state after every step.
pub fn scene_json(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(scene) = SceneFile::from_json(text, "fuzz") else {
        return;
    };
    let cfg = ScenarioConfig {
        observe_cooperation: scene.observe_cooperation,
        ..ScenarioConfig::default()
    };
    let mut scalar = scene.to_scenario();
    let mut chunk = Chunk::default();
    chunk.write_lane(0, &scalar);
    let mut acc = [crate::engine::simd::F::ZERO; crate::model::config::MAX_CARS];
    let mut obs = [0.0f32; crate::model::observation::OBS_DIM];
    for step in 0..10u8 {
        let action = 1 + step % 7;
        let o = scalar.step(action, &cfg);
        let lanes =
            chunk.step_lanes_unchecked(&[action], &cfg, crate::model::config::MAX_CARS, &mut acc);
        let batch = chunk.read_lane(0);
        if let Some(what) = same_state(&batch, &scalar) {
            // NaN states (from speeds near f64::MAX) compare unequal to themselves; the engines
            // must agree on everything else.
            if !what.contains("NaN") {
                panic!(
                    "scene {text:?}: the batch engine left the scalar one at step {step}: {what}"
                );
            }
        }
        let b = lanes.lane(0, &cfg);
        assert_eq!(
            (b.terminated, b.truncated, b.collision, b.goal),
            (o.terminated, o.truncated, o.collision, o.goal),
            "scene {text:?}: outcomes differ at step {step}"
        );
        scalar.observe(cfg.observe_cooperation, &mut obs);
        if o.terminated {
            break;
        }
    }
}

/// Step both engines' envs of `cfg` from one seed, comparing their observations.
fn step_both(cfg: &ScenarioConfig, n_envs: usize, steps: usize) {
    let make = |engine| VecEnv::new(cfg.clone(), n_envs, engine, Autoreset::SameStep, Par::Seq);
    let (Ok(mut a), Ok(mut b)) = (make(Engine::Scalar), make(Engine::Batch)) else {
        return;
    };
    let (mut oa, mut ob) = (StepBatch::new(n_envs), StepBatch::new(n_envs));
    a.reset(7, &mut oa).expect("a built env resets");
    b.reset(7, &mut ob).expect("a built env resets");
    let bits = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    for step in 0..steps {
        let actions: Vec<u8> = (0..n_envs).map(|i| 1 + ((i + step) % 7) as u8).collect();
        a.step(&actions, &mut oa).expect("valid actions step");
        b.step(&actions, &mut ob).expect("valid actions step");
        assert_eq!(
            bits(&oa.obs),
            bits(&ob.obs),
            "config {cfg:?}: engines differ at step {step}"
        );
    }
}

/// A scenario config file (`--config`): parsed and validated; a valid one builds four envs of
/// each engine, which step five times with equal observations.
pub fn scenario_toml(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(cfg) = ScenarioConfig::from_toml_str(text, "fuzz") else {
        return;
    };
    step_both(&cfg, 4, 5);
}

/// A run config (`train --config`) and its `--set` overrides: the lines of the input that start
/// with `--set ` are overrides, the others the TOML file; resolved as `train` resolves them,
/// finished (every value checked) and its memory estimated.
pub fn run_config(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let (mut toml_lines, mut sets) = (String::new(), Vec::new());
    for line in text.lines() {
        match line.strip_prefix("--set ") {
            Some(kv) => sets.push(kv.to_string()),
            None => {
                toml_lines.push_str(line);
                toml_lines.push('\n');
            }
        }
    }
    let mut tree = RunConfig::defaults_tree();
    if merge_text(&mut tree, &toml_lines, "fuzz").is_err() || apply_sets(&mut tree, &sets).is_err()
    {
        return;
    }
    let Ok(mut cfg) = tree.try_into::<RunConfig>() else {
        return;
    };
    if cfg.finish().is_ok() {
        let _ = cfg.memory_estimate().total();
        let _ = cfg.check_memory(crate::mem::available_bytes());
    }
}

/// The checkpoints the `checkpoint` target mutates: one small run of each learner, trained
/// once per process into a temporary folder.
fn checkpoint_runs() -> &'static [(RunConfig, PathBuf)] {
    static RUNS: OnceLock<Vec<(RunConfig, PathBuf)>> = OnceLock::new();
    RUNS.get_or_init(|| {
        let base = std::env::temp_dir().join(format!("coopmerge-fuzz-ck-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&base);
        let sets = |algo: &str| -> Vec<String> {
            let mut v = vec![
                format!("train.algo=\"{algo}\""),
                "train.steps=600".into(),
                "train.checkpoint_every=300".into(),
                "train.final_eval_episodes=0".into(),
                "dqn.buffer_size=200".into(),
                "dqn.train_start=100".into(),
                "drqn.buffer_size=200".into(),
                "drqn.train_start=100".into(),
                "pqn.num_steps=8".into(),
                "pqn.minibatches=1".into(),
            ];
            if algo == "pqn" || algo == "rpqn" {
                v.push("train.envs=4".into());
            }
            v
        };
        ["ddqn", "drqn", "pqn", "rpqn"]
            .iter()
            .map(|algo| {
                let s = sets(algo);
                let src = crate::experiment::overrides::Sources {
                    sets: &s,
                    ..Default::default()
                };
                let mut cfg: RunConfig = src
                    .resolve(RunConfig::defaults_tree(), "run")
                    .expect("fuzz run config");
                cfg.finish().expect("fuzz run config is valid");
                let dir = base.join(algo);
                crate::experiment::train::train(&cfg, &dir, "fuzz", &crate::experiment::Silent)
                    .expect("the fuzz target's run trains");
                let latest = std::fs::read_to_string(dir.join("checkpoints/LATEST")).unwrap();
                (cfg, dir.join("checkpoints").join(latest.trim()))
            })
            .collect()
    })
}

fn copy_dir(from: &Path, to: &Path) -> std::io::Result<()> {
    std::fs::create_dir_all(to)?;
    for e in std::fs::read_dir(from)? {
        let e = e?;
        std::fs::copy(e.path(), to.join(e.file_name()))?;
    }
    Ok(())
}

/// A checkpoint directory (`train --resume`): byte 0 picks the learner's checkpoint (Double
/// DQN, DRQN, PQN, recurrent PQN), byte 1 one of its files (sorted by name), the rest replaces
/// that file; the mutated copy is loaded as `--resume` loads it. A checkpoint that loads gives
/// a policy that loads.
pub fn checkpoint(data: &[u8]) {
    let [which, file, rest @ ..] = data else {
        return;
    };
    let runs = checkpoint_runs();
    let (cfg, ck) = &runs[*which as usize % runs.len()];
    let mut files: Vec<PathBuf> = std::fs::read_dir(ck)
        .expect("the checkpoint exists")
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    let target = &files[*file as usize % files.len()];
    let scratch =
        std::env::temp_dir().join(format!("coopmerge-fuzz-ck-{}-scratch", std::process::id()));
    let _ = std::fs::remove_dir_all(&scratch);
    copy_dir(ck, &scratch).expect("copy the checkpoint");
    std::fs::write(scratch.join(target.file_name().unwrap()), rest).expect("write the mutation");
    let _ = load_checkpoint(cfg, &scratch);
}

/// An external policy file (`eval --policy FILE.safetensors`): loaded as a Q-network of either
/// kind; one that loads plays one seeded episode.
pub fn policy_file(data: &[u8]) {
    let Ok(policy) = crate::experiment::policy::policy_from_safetensors(data) else {
        return;
    };
    let cfg = ScenarioConfig::default();
    let _ = crate::experiment::eval::evaluate_baseline(&cfg, policy, 1, 0, Par::Seq, &|_| {});
}

/// The Python constructor's arguments (`coopmerge.make`, `VecEnvCore(...)`), one per line:
/// num_envs, config JSON, traffic, belief, obs, engine, autoreset, threads (an empty line is
/// None for the optional ones, the default for the others). Arguments that build an env of at
/// most 4096 envs reset it and step it twice.
pub fn env_args(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let f: Vec<&str> = text.split('\n').collect();
    let get = |i: usize| f.get(i).copied().filter(|s| !s.is_empty());
    let num = |i: usize, d: usize| get(i).map_or(Some(d), |s| s.trim().parse().ok());
    let (Some(num_envs), Some(threads)) = (num(0, 1), num(7, 1)) else {
        return;
    };
    let args = EnvArgs {
        num_envs,
        config_json: get(1),
        traffic: get(2),
        belief: get(3),
        obs: get(4),
        engine: get(5).unwrap_or("batch"),
        autoreset: get(6).unwrap_or("next-step"),
        threads,
    };
    let Ok((mut env, _)) = args.build() else {
        return;
    };
    let n = env.n_envs();
    // Stepping a few hundred thousand envs is seconds of legitimate work, not a defect (the
    // fuzzer's first timeout, 888 595 envs: fuzz/regressions/env_args); such an env is built
    // (its memory estimate checked, its state allocated) and not stepped.
    if n > 4096 {
        return;
    }
    let mut out = StepBatch::new(n);
    env.reset(1, &mut out).expect("a built env resets");
    for _ in 0..2 {
        env.step(&vec![4; n], &mut out).expect("valid actions step");
    }
}
