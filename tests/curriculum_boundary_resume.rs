//! A run resumed from a checkpoint taken at the first step of a curriculum stage makes that
//! stage's transition as the run without the stop made it (its car range, its exploration
//! schedule, and the replay cleared where `keep_replay = false`), so it ends with the same
//! policy bit for bit. The checkpoint holds the stage last applied; resumed as the new stage,
//! the transition and its clearing of the replay were skipped (found by the kill harness on
//! `reproduce --quick`, whose curriculum has a boundary on a checkpoint, 2026-12-20).

mod common;
use common::ok;
use std::path::Path;

const CONFIG: &str = r#"
[train]
algo = "ddqn"
steps = 6000
checkpoint_every = 3000
final_eval_episodes = 0
[[train.curriculum]]
steps = 3000
min_cars = 5
max_cars = 12
keep_replay = true
restart_exploration = false
[[train.curriculum]]
steps = 3000
min_cars = 10
max_cars = 14
keep_replay = false
restart_exploration = true
[dqn]
train_start = 500
"#;

#[test]
fn a_checkpoint_on_a_stage_boundary_resumes_to_the_same_policy() {
    let tmp = tempfile::tempdir().unwrap();
    let config = tmp.path().join("run.toml");
    std::fs::write(&config, CONFIG).unwrap();
    let straight = tmp.path().join("straight");
    ok(&[
        "train",
        "--config",
        config.to_str().unwrap(),
        "--out",
        straight.to_str().unwrap(),
    ]);

    // The run as it stood when its checkpoint at step 3000 (the second stage's first step) was
    // the latest: a copy without the final checkpoint and outputs.
    let cut = tmp.path().join("cut");
    copy_tree(&straight, &cut);
    std::fs::remove_dir_all(cut.join("checkpoints/step-6000")).unwrap();
    std::fs::write(cut.join("checkpoints/LATEST"), "step-3000").unwrap();
    for f in ["policy.safetensors", "eval.json"] {
        let _ = std::fs::remove_file(cut.join(f));
    }
    ok(&["train", "--resume", cut.to_str().unwrap()]);
    assert!(
        std::fs::read(cut.join("policy.safetensors")).unwrap()
            == std::fs::read(straight.join("policy.safetensors")).unwrap(),
        "the resumed run's policy differs from the straight run's"
    );
}

fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let dst = to.join(e.file_name());
        if e.path().is_dir() {
            copy_tree(&e.path(), &dst);
        } else {
            std::fs::copy(e.path(), dst).unwrap();
        }
    }
}
