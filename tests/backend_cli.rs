//! `--backend` of `train` and `bench update`: without the `tch` feature a tch run is refused
//! with the way to get it; with it (`cargo test --features tch --test backend_cli`, after
//! `source .libtorch.env`) a libtorch run trains, writes the usual files and an `eval`-able
//! policy, continues a native checkpoint, and `bench update` reports JSON.

mod common;
use common::coopmerge;
#[cfg(feature = "tch")]
use common::ok;

fn tiny_train<'a>(algo: &'a str, run: &'a str, backend: &'a str) -> Vec<&'a str> {
    vec![
        "train",
        "--algo",
        algo,
        "--backend",
        backend,
        "--steps",
        "2000",
        "--envs",
        "4",
        "--eval-episodes",
        "4",
        "--set",
        "dqn.train_start=500",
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
}

#[test]
fn an_unknown_backend_or_device_is_refused_by_name() {
    let out = coopmerge(&["train", "--backend", "cudnn", "--steps", "10"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown backend `cudnn`"));
    let out = coopmerge(&["bench", "update", "--device", "tpu"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown device `tpu`"));
}

#[test]
fn the_native_backend_refuses_a_cuda_device() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let mut args = tiny_train("ddqn", run.to_str().unwrap(), "native");
    args.extend(["--device", "cuda"]);
    let out = coopmerge(&args);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("CPU only"));
}

#[cfg(not(feature = "tch"))]
#[test]
fn without_the_feature_a_tch_run_says_how_to_build_one() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let out = coopmerge(&tiny_train("ddqn", run.to_str().unwrap(), "tch"));
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--features tch") && err.contains("setup-libtorch"),
        "{err}"
    );
    let out = coopmerge(&["bench", "update", "--backend", "tch", "--updates", "2"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("--features tch"));
}

#[cfg(feature = "tch")]
#[test]
fn a_tch_run_trains_and_writes_an_evaluable_policy() {
    let dir = tempfile::tempdir().unwrap();
    for algo in ["ddqn", "drqn"] {
        let run = dir.path().join(algo);
        let out = ok(&tiny_train(algo, run.to_str().unwrap(), "tch"));
        assert!(String::from_utf8_lossy(&out.stderr).contains("networks on libtorch Cpu"));
        let config = std::fs::read_to_string(run.join("config.toml")).unwrap();
        assert!(config.contains("kind = \"tch\""), "{config}");
        let p = run.join("policy.safetensors");
        let out = ok(&[
            "eval",
            "--policy",
            p.to_str().unwrap(),
            "--episodes",
            "3",
            "--json",
        ]);
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(v["episodes"], 3);
    }
}

#[cfg(feature = "tch")]
#[test]
fn a_native_checkpoint_continues_on_tch() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    ok(&tiny_train("ddqn", run.to_str().unwrap(), "native"));
    std::fs::write(run.join("checkpoints/LATEST"), "step-1000").unwrap();
    std::fs::remove_file(run.join("policy.safetensors")).unwrap();
    let out = ok(&[
        "train",
        "--resume",
        run.to_str().unwrap(),
        "--backend",
        "tch",
    ]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("resuming"));
    assert!(run.join("policy.safetensors").exists());
}

#[cfg(feature = "tch")]
#[test]
fn bench_update_reports_json_for_both_nets() {
    for net in ["mlp", "lstm"] {
        let out = ok(&[
            "bench",
            "update",
            "--backend",
            "tch",
            "--net",
            net,
            "--batch",
            "8",
            "--widths",
            "16-8",
            "--hidden",
            "8",
            "--trace-length",
            "4",
            "--updates",
            "3",
            "--json",
        ]);
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(v["backend"], "tch");
        assert_eq!(v["placement"], "libtorch Cpu");
        let r = &v["results"][0];
        assert_eq!(r["batch"], 8);
        assert!(r["median_us"].as_f64().unwrap() > 0.0, "{v}");
    }
}
