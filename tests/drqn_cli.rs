//! `coopmerge train --algo drqn`: a recurrent run writes the same outputs as DQN, its policy
//! (LSTM tensors first) is a valid `eval --policy`, and a resumed run ends with the same network.

mod common;
use common::ok;

/// A tiny recurrent run: 4 envs, windows of 4 steps, 4 per batch.
fn tiny(run: &str, obs: &str) -> Vec<String> {
    [
        "train",
        "--algo",
        "drqn",
        "--obs",
        obs,
        "--steps",
        "3000",
        "--envs",
        "4",
        "--eval-episodes",
        "6",
        "--set",
        "drqn.train_start=500",
        "--set",
        "drqn.trace_length=4",
        "--set",
        "drqn.batch_size=4",
        "--set",
        "drqn.net.hidden=16",
        "--set",
        "train.checkpoint_every=1000",
        "--out",
        run,
    ]
    .map(String::from)
    .to_vec()
}

#[test]
fn drqn_train_writes_a_recurrent_policy_that_eval_loads() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let args = tiny(run.to_str().unwrap(), "belief");
    ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    for f in [
        "config.toml",
        "metrics.csv",
        "policy.safetensors",
        "eval.json",
    ] {
        assert!(run.join(f).exists(), "{f} missing");
    }
    let config = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(config.contains("[drqn]") && config.contains("algo = \"drqn\""));
    let bytes = std::fs::read(run.join("policy.safetensors")).unwrap();
    let header = String::from_utf8_lossy(&bytes[..bytes.len().min(2000)]).to_string();
    assert!(
        header.contains("lstm.weight_ih") && header.contains("l2.bias"),
        "{header}"
    );
    let p = run.join("policy.safetensors");
    let out = ok(&[
        "eval",
        "--policy",
        p.to_str().unwrap(),
        "--obs",
        "belief",
        "--episodes",
        "4",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["episodes"], 4);
    // A recurrent run's episode renders like any other.
    let svg = dir.path().join("e.svg");
    ok(&[
        "render",
        "--run",
        run.to_str().unwrap(),
        "--out",
        svg.to_str().unwrap(),
    ]);
    assert!(std::fs::read_to_string(&svg).unwrap().contains("DRQN"));
}

#[test]
fn drqn_resume_from_a_checkpoint_reproduces_the_uninterrupted_run() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let args = tiny(run.to_str().unwrap(), "plain");
    ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let finished = std::fs::read(run.join("policy.safetensors")).unwrap();
    std::fs::write(run.join("checkpoints/LATEST"), "step-2000").unwrap();
    std::fs::remove_file(run.join("policy.safetensors")).unwrap();
    let out = ok(&["train", "--resume", run.to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("resuming"));
    assert_eq!(
        std::fs::read(run.join("policy.safetensors")).unwrap(),
        finished,
        "the resumed recurrent run ends with the same network"
    );
}
