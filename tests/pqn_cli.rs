//! `coopmerge train --algo pqn|rpqn`: a parallel Q-learning run writes the same outputs as the
//! replay learners, its policy (LayerNorm tensors for PQN, LSTM tensors for recurrent PQN) is a
//! valid `eval --policy`, a resumed run ends with the same network, and `bench train` reports
//! the loop's parts.

mod common;
use common::ok;

/// A tiny PQN run: 32 envs, rollouts of 8 steps in 4 minibatches, checkpoints every 1024 steps.
fn tiny(run: &str, obs: &str, threads: &str) -> Vec<String> {
    tiny_of("pqn", run, obs, threads)
}

fn tiny_of(algo: &str, run: &str, obs: &str, threads: &str) -> Vec<String> {
    [
        "train",
        "--algo",
        algo,
        "--obs",
        obs,
        "--steps",
        "4096",
        "--envs",
        "32",
        "--threads",
        threads,
        "--eval-episodes",
        "6",
        "--set",
        "pqn.num_steps=8",
        "--set",
        "pqn.minibatches=4",
        "--set",
        "train.checkpoint_every=1024",
        "--out",
        run,
    ]
    .map(String::from)
    .to_vec()
}

#[test]
fn rpqn_train_writes_a_recurrent_policy_that_eval_loads_and_resumes_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let mut args = tiny_of("rpqn", run.to_str().unwrap(), "plain", "2");
    args.extend(["--set", "pqn.lstm_hidden=16"].map(String::from));
    ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let config = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(
        config.contains("algo = \"rpqn\"") && config.contains("lstm_hidden = 16"),
        "{config}"
    );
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
        "--episodes",
        "4",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["episodes"], 4);
    let finished = std::fs::read(&p).unwrap();
    std::fs::write(run.join("checkpoints/LATEST"), "step-3072").unwrap();
    std::fs::remove_file(&p).unwrap();
    ok(&["train", "--resume", run.to_str().unwrap()]);
    assert_eq!(
        std::fs::read(&p).unwrap(),
        finished,
        "the resumed run ends with the same network"
    );
}

#[test]
fn pqn_train_writes_a_layer_norm_policy_that_eval_loads() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let args = tiny(run.to_str().unwrap(), "belief", "1");
    ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    for f in [
        "config.toml",
        "metrics.csv",
        "policy.safetensors",
        "eval.json",
        "learning_curves.png",
        "learning_curves.svg",
    ] {
        assert!(run.join(f).exists(), "{f} missing");
    }
    // Two runs' curves in one figure, each labelled.
    let svg = dir.path().join("curves.svg");
    ok(&[
        "render",
        "--curves",
        run.to_str().unwrap(),
        "--curves",
        run.to_str().unwrap(),
        "--out",
        svg.to_str().unwrap(),
    ]);
    let text = std::fs::read_to_string(&svg).unwrap();
    assert!(
        text.contains("PQN (belief), run") && text.contains("wall time"),
        "curves.svg"
    );
    let config = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(
        config.contains("[pqn]")
            && config.contains("algo = \"pqn\"")
            && config.contains("envs = 32"),
        "{config}"
    );
    let bytes = std::fs::read(run.join("policy.safetensors")).unwrap();
    let header = String::from_utf8_lossy(&bytes[..bytes.len().min(2000)]).to_string();
    assert!(
        header.contains("ln1.weight") && header.contains("ln2.bias") && header.contains("l3.bias"),
        "{header}"
    );
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("eval.json")).unwrap()).unwrap();
    assert_eq!(report["algo"], "pqn");
    assert_eq!(report["env_steps"], 4096);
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
}

/// `args` with `--envs n`.
fn with_envs(mut args: Vec<String>, n: &str) -> Vec<String> {
    let i = args.iter().position(|a| a == "--envs").unwrap();
    args[i + 1] = n.into();
    args
}

#[test]
fn pqn_resume_and_thread_count_leave_the_network_unchanged() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    // 128 envs: acting is two 64-row shards (on the env's step helper as well as the caller)
    // and each minibatch four (on the update's team of two), so the second thread takes part.
    let args = with_envs(tiny(run.to_str().unwrap(), "plain", "1"), "128");
    ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let finished = std::fs::read(run.join("policy.safetensors")).unwrap();
    // The same run on two threads.
    let two = dir.path().join("two");
    let args = with_envs(tiny(two.to_str().unwrap(), "plain", "2"), "128");
    ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(
        std::fs::read(two.join("policy.safetensors")).unwrap(),
        finished,
        "two threads train the same network"
    );
    // Resumed from the checkpoint at 3072 env steps (the newest two are kept: 3072 and 4096).
    std::fs::write(run.join("checkpoints/LATEST"), "step-3072").unwrap();
    std::fs::remove_file(run.join("policy.safetensors")).unwrap();
    let out = ok(&["train", "--resume", run.to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("resuming"));
    assert_eq!(
        std::fs::read(run.join("policy.safetensors")).unwrap(),
        finished,
        "the resumed run ends with the same network"
    );
}

#[test]
fn bench_train_reports_the_rate_and_the_share_of_each_part() {
    let out = ok(&[
        "bench",
        "train",
        "--algo",
        "pqn",
        "--envs",
        "16",
        "--steps",
        "2048",
        "--threads",
        "1",
        "--set",
        "pqn.num_steps=8",
        "--set",
        "pqn.minibatches=2",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["algo"], "pqn");
    assert_eq!(v["env_steps"], 2048);
    assert!(v["env_steps_per_s"].as_f64().unwrap() > 0.0);
    let shares: f64 = ["act_share", "env_share", "observe_share", "update_share"]
        .iter()
        .map(|k| v[k].as_f64().unwrap())
        .sum();
    assert!((shares - 1.0).abs() < 1e-9, "{v}");
}
