//! The `coopmerge` command line: rollout JSON lines, eval JSON and its thread independence,
//! bench JSON, clear errors on bad files, `--help` everywhere.

mod common;
use common::{coopmerge, fails_with, ok};

fn t3_scene(dir: &std::path::Path) -> std::path::PathBuf {
    let p = dir.join("t3.json");
    std::fs::write(
        &p,
        r#"{"ego":{"lane":"merge","s":35.0,"v":5.0,"a":0.0}, "cars":[{"s":85.0,"v":4.9,"cooperation":1.0,"desired_speed":5.0}], "observe_cooperation":false}"#,
    )
    .unwrap();
    p
}

#[test]
fn rollout_prints_one_json_object_per_step() {
    let dir = tempfile::tempdir().unwrap();
    let scene = t3_scene(dir.path());
    let actions = vec!["7"; 40].join(",");
    let out = coopmerge(&[
        "rollout",
        "--scene",
        scene.to_str().unwrap(),
        "--actions",
        &actions,
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<serde_json::Value> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines[0]["step"], 0);
    assert_eq!(lines[0]["obs"].as_array().unwrap().len(), 15);
    // Appendix A: goal at step 26, car 2 yields at -2 in step 1.
    assert_eq!(lines.len(), 27);
    assert_eq!(lines[1]["action"], 7);
    assert_eq!(lines[1]["cars"][0]["id"], 2);
    assert_eq!(lines[1]["cars"][0]["a"], -2.0);
    assert_eq!(lines[1]["ego"]["lane"], "merge");
    assert_eq!(lines[6]["ego"]["lane"], "main");
    let last = &lines[26];
    assert_eq!(last["step"], 26);
    assert_eq!(last["goal"], true);
    assert_eq!(last["terminated"], true);
    assert_eq!(last["reward"], 1.0);
    assert_eq!(last["collision"], false);
}

#[test]
fn rollout_stops_when_actions_run_out_and_supports_policies() {
    let dir = tempfile::tempdir().unwrap();
    let scene = t3_scene(dir.path());
    let s = scene.to_str().unwrap();
    let out = coopmerge(&["rollout", "--scene", s, "--actions", "7,7,4", "--json"]);
    assert_eq!(String::from_utf8(out.stdout).unwrap().lines().count(), 4);
    let out = coopmerge(&[
        "rollout",
        "--scene",
        s,
        "--policy",
        "random",
        "--max-steps",
        "5",
        "--json",
    ]);
    assert!(out.status.success());
    assert!(String::from_utf8(out.stdout).unwrap().lines().count() <= 6);
    let out = coopmerge(&["rollout", "--scene", s, "--policy", "keep"]);
    assert!(out.status.success());
    assert!(String::from_utf8(out.stdout).unwrap().contains("step"));
}

#[test]
fn rollout_rejects_bad_input_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.json");
    std::fs::write(&bad, r#"{"ego":{"lane":"merge","s":35.0,"v":5.0},"cars":[{"s":85.0,"v":-4.9,"cooperation":1.0,"desired_speed":5.0}]}"#).unwrap();
    let out = coopmerge(&[
        "rollout",
        "--scene",
        bad.to_str().unwrap(),
        "--actions",
        "4",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("cars[0].v"));
    let scene = t3_scene(dir.path());
    let out = coopmerge(&[
        "rollout",
        "--scene",
        scene.to_str().unwrap(),
        "--actions",
        "4,9",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("entry 2 is 9"));
    let out = coopmerge(&[
        "rollout",
        "--scene",
        dir.path().join("none.json").to_str().unwrap(),
        "--actions",
        "4",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("none.json"));
}

#[test]
fn eval_json_is_identical_for_any_thread_count() {
    let args = [
        "eval",
        "--policy",
        "random",
        "--traffic",
        "dense",
        "--episodes",
        "200",
        "--seed",
        "3",
        "--json",
    ];
    let one = coopmerge(&[&args[..], &["--threads", "1"]].concat());
    let two = coopmerge(&[&args[..], &["--threads", "2"]].concat());
    assert!(
        one.status.success(),
        "{}",
        String::from_utf8_lossy(&one.stderr)
    );
    assert_eq!(one.stdout, two.stdout);
    let v: serde_json::Value = serde_json::from_slice(&one.stdout).unwrap();
    assert_eq!(v["episodes"], 200);
    for key in [
        "collision_pct",
        "avg_steps",
        "timeout_pct",
        "avg_steps_success",
        "collision_pct_ci95",
        "timeout_pct_ci95",
        "avg_steps_ci95",
    ] {
        assert!(!v[key].is_null(), "missing {key}");
    }
    let c = v["collision_pct"].as_f64().unwrap();
    let ci = v["collision_pct_ci95"].as_array().unwrap();
    assert!(ci[0].as_f64().unwrap() <= c && c <= ci[1].as_f64().unwrap());
}

#[test]
fn eval_rejects_a_bad_config_file() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("c.toml");
    std::fs::write(&p, "max_cars = 99\n").unwrap();
    let out = coopmerge(&[
        "eval",
        "--policy",
        "keep",
        "--episodes",
        "3",
        "--config",
        p.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("max_cars"));
}

#[test]
fn bench_env_prints_json() {
    for engine in ["scalar", "batch"] {
        let out = coopmerge(&[
            "bench",
            "env",
            "--engine",
            engine,
            "--envs",
            "16",
            "--steps",
            "20",
            "--threads",
            "2",
            "--traffic",
            "dense",
            "--json",
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert!(v["env_steps_per_s"].as_f64().unwrap() > 0.0);
        assert_eq!(v["env_steps"], 320);
        // The record names the machine it was measured on.
        assert!(v["machine"].as_str().unwrap().contains("cores available"));
        // 16 envs are too few to split between two threads.
        assert!(v["thread_utilisation"].is_null());
    }
}

#[test]
fn bench_env_reports_how_busy_two_threads_were() {
    let out = coopmerge(&[
        "bench",
        "env",
        "--engine",
        "batch",
        "--envs",
        "1024",
        "--steps",
        "10",
        "--threads",
        "2",
        "--traffic",
        "dense",
        "--json",
    ]);
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let u = v["thread_utilisation"].as_f64().unwrap();
    assert!(u > 0.0 && u <= 1.0, "{u}");
}

#[test]
fn every_subcommand_has_help() {
    for args in [
        vec!["--help"],
        vec!["rollout", "--help"],
        vec!["eval", "--help"],
        vec!["bench", "--help"],
        vec!["bench", "env", "--help"],
        vec!["train", "--help"],
        vec!["reproduce", "--help"],
        vec!["render", "--help"],
        vec!["ablation", "--help"],
    ] {
        let out = coopmerge(&args);
        assert!(out.status.success());
        assert!(String::from_utf8_lossy(&out.stdout).contains("Usage"));
    }
}

#[test]
fn rollout_with_belief_prints_theta_per_car() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("b.json");
    std::fs::write(
        &p,
        r#"{"ego":{"lane":"merge","s":35.0,"v":5.0,"a":0.0},"cars":[{"s":85.0,"v":4.9,"cooperation":1.0,"desired_speed":5.0},{"s":70.0,"v":4.9,"cooperation":0.0,"desired_speed":5.0}]}"#,
    )
    .unwrap();
    for mode in ["probability", "reference", "grid"] {
        let out = coopmerge(&[
            "rollout",
            "--scene",
            p.to_str().unwrap(),
            "--actions",
            "7",
            "--belief",
            mode,
            "--json",
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let lines: Vec<serde_json::Value> = String::from_utf8(out.stdout)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines[0]["belief"][0]["id"], 2);
        assert_eq!(lines[0]["belief"][0]["theta"], 0.5);
        let theta2 = lines[1]["belief"][0]["theta"].as_f64().unwrap();
        let theta3 = lines[1]["belief"][1]["theta"].as_f64().unwrap();
        if mode == "grid" {
            assert!(theta2 > 0.5, "{theta2}");
        } else {
            assert!(
                (theta2 - 0.77258).abs() < 1e-5,
                "spec 7.3 worked example: {theta2}"
            );
        }
        assert_eq!(theta3, 0.5);
    }
}

#[test]
fn eval_and_bench_with_belief() {
    let out = coopmerge(&[
        "eval",
        "--policy",
        "random",
        "--episodes",
        "50",
        "--belief",
        "probability",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let acc = v["filter_accuracy_pct"].as_f64().unwrap();
    assert!((0.0..=100.0).contains(&acc));
    assert!(v["filter_judged"].as_u64().unwrap() > 0);
    let plain = coopmerge(&["eval", "--policy", "random", "--episodes", "50", "--json"]);
    let p: serde_json::Value = serde_json::from_slice(&plain.stdout).unwrap();
    assert!(p.get("filter_accuracy_pct").is_none());
    assert_eq!(
        p["collision_pct"], v["collision_pct"],
        "the filter does not change the episodes"
    );
    let out = coopmerge(&[
        "bench", "env", "--envs", "8", "--steps", "10", "--belief", "grid", "--json",
    ]);
    assert!(out.status.success());
}

#[test]
fn eval_of_a_network_policy_file() {
    let p = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("assets/reference/policy_false.safetensors");
    let out = coopmerge(&[
        "eval",
        "--policy",
        p.to_str().unwrap(),
        "--obs",
        "plain",
        "--episodes",
        "50",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["obs"], "plain");
    assert!(v["success_pct"].as_f64().unwrap() > 80.0);
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.safetensors");
    std::fs::write(&bad, b"garbage").unwrap();
    let out = coopmerge(&["eval", "--policy", bad.to_str().unwrap(), "--episodes", "5"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("bad.safetensors"));
}

#[test]
fn train_smoke_run_writes_a_loadable_policy() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let out = coopmerge(&[
        "train",
        "--algo",
        "ddqn",
        "--steps",
        "3000",
        "--envs",
        "4",
        "--eval-episodes",
        "20",
        "--out",
        run.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for f in [
        "command.txt",
        "config.toml",
        "metrics.csv",
        "policy.safetensors",
        "eval.json",
        "checkpoints/LATEST",
    ] {
        assert!(run.join(f).exists(), "{f} missing");
    }
    let metrics = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    assert!(metrics.starts_with("env_steps,episodes,charts/episodic_return"));
    assert!(metrics.lines().count() >= 3);
    let eval: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("eval.json")).unwrap()).unwrap();
    assert_eq!(eval["eval"]["episodes"], 20);
    // The saved network is a valid --policy for eval.
    let p = run.join("policy.safetensors");
    let out = coopmerge(&[
        "eval",
        "--policy",
        p.to_str().unwrap(),
        "--episodes",
        "5",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn train_resume_from_a_checkpoint_reproduces_the_uninterrupted_run() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let args = [
        "train",
        "--steps",
        "6000",
        "--envs",
        "4",
        "--eval-episodes",
        "10",
        "--set",
        "train.checkpoint_every=2000",
        "--set",
        "dqn.train_start=500",
        "--out",
        run.to_str().unwrap(),
    ];
    let out = coopmerge(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let finished = std::fs::read(run.join("policy.safetensors")).unwrap();
    // Pretend the run stopped after the checkpoint at 4000 env steps.
    std::fs::write(run.join("checkpoints/LATEST"), "step-4000").unwrap();
    std::fs::remove_file(run.join("policy.safetensors")).unwrap();
    let out = coopmerge(&["train", "--resume", run.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("resuming"));
    assert_eq!(
        std::fs::read(run.join("policy.safetensors")).unwrap(),
        finished,
        "the resumed run ends with the same network"
    );
}

#[test]
fn train_config_errors_name_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let (r, r2, none) = (
        dir.path().join("r"),
        dir.path().join("r2"),
        dir.path().join("nothing"),
    );
    fails_with(
        &[
            "train",
            "--steps",
            "100",
            "--set",
            "train.stepz=5",
            "--out",
            r.to_str().unwrap(),
        ],
        "stepz",
    );
    fails_with(
        &[
            "train",
            "--set",
            "dqn.gamma=high",
            "--out",
            r2.to_str().unwrap(),
        ],
        "gamma",
    );
    fails_with(
        &["train", "--resume", none.to_str().unwrap()],
        "config.toml",
    );
}

#[test]
fn train_with_a_curriculum_switches_traffic_between_stages() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("cur.toml");
    std::fs::write(
        &cfg,
        "[train]\nsteps = 4000\nenvs = 4\nfinal_eval_episodes = 10\n\n[[train.curriculum]]\nsteps = 2000\nmin_cars = 5\nmax_cars = 12\n\n[[train.curriculum]]\nsteps = 2000\nmin_cars = 10\nmax_cars = 14\nkeep_replay = false\n",
    )
    .unwrap();
    let run = dir.path().join("run");
    let out = coopmerge(&[
        "train",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stderr)
        .contains("curriculum stage 1 at 2000 env steps: 10-14 cars"));
    let resolved = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(resolved.contains("[[train.curriculum]]"));
    std::fs::write(
        &cfg,
        "[train]\nsteps = 100\n[[train.curriculum]]\nsteps = 50\nmin_cars = 5\nmax_cars = 12\n",
    )
    .unwrap();
    let out = coopmerge(&[
        "train",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        dir.path().join("r2").to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("add up to 50"));
}

#[test]
fn eval_of_the_mcts_baselines() {
    for p in ["mcts-fo", "mcts-c0", "mcts-c0.5", "mcts-c1"] {
        let args = [
            "eval",
            "--policy",
            p,
            "--episodes",
            "4",
            "--iterations",
            "20",
            "--depth",
            "10",
            "--json",
        ];
        let one = coopmerge(&[&args[..], &["--threads", "1"]].concat());
        assert!(
            one.status.success(),
            "{p}: {}",
            String::from_utf8_lossy(&one.stderr)
        );
        let two = coopmerge(&[&args[..], &["--threads", "2"]].concat());
        assert_eq!(
            one.stdout, two.stdout,
            "{p}: results do not depend on the threads"
        );
        let v: serde_json::Value = serde_json::from_slice(&one.stdout).unwrap();
        assert_eq!(v["episodes"], 4);
    }
    fails_with(
        &["eval", "--policy", "mcts-c2", "--episodes", "1"],
        "mcts-c2",
    );
}

#[test]
fn bench_mcts_prints_decisions_per_second() {
    let out = coopmerge(&[
        "bench",
        "mcts",
        "--decisions",
        "20",
        "--iterations",
        "10",
        "--depth",
        "5",
        "--threads",
        "2",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["decisions_per_s"].as_f64().unwrap() > 0.0);
    assert_eq!(v["decisions"], 20);
}

#[test]
fn enum_flags_take_the_config_names_and_list_them_when_wrong() {
    // The library's enums carry no clap derive; the CLI reads their serde (config) names.
    for (flag, bad, listed) in [
        ("--traffic", "heavy", "expected `dense` or `mixed`"),
        ("--belief", "exact", "`probability`, `reference`, `grid`"),
        ("--obs", "full", "`plain`, `fo`, `belief`"),
    ] {
        fails_with(&["eval", "--policy", "keep", flag, bad], listed);
    }
    fails_with(
        &["bench", "env", "--engine", "gpu"],
        "expected `scalar` or `batch`",
    );
    fails_with(&["train", "--algo", "ppo"], "`dqn`, `ddqn`, `drqn`");
    let out = ok(&[
        "eval",
        "--policy",
        "keep",
        "--traffic",
        "mixed",
        "--obs",
        "fo",
        "--episodes",
        "3",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(
        (v["min_cars"].as_u64(), v["obs"].as_str()),
        (Some(5), Some("fo"))
    );
}

#[test]
fn a_seed_beyond_toml_integers_is_refused_by_name_not_wrapped() {
    // 2^63: `as i64` once turned it into -2^63.
    fails_with(
        &["train", "--seed", "9223372036854775808", "--steps", "10"],
        "--seed 9223372036854775808: at most 9223372036854775807",
    );
}

#[test]
fn a_belief_filter_for_another_input_is_refused_by_name() {
    // It used to train on the belief under the plain input's name.
    fails_with(
        &["train", "--belief", "grid", "--steps", "10"],
        "train.obs = \"plain\" with a [scenario.belief] filter",
    );
    fails_with(
        &[
            "train",
            "--obs",
            "fo",
            "--set",
            "scenario.belief.filter=grid",
            "--steps",
            "10",
        ],
        "the belief input is train.obs = \"belief\" (--obs belief)",
    );
}
