//! `--preset paper|paper-v15` (issue 35): every command that takes it sets the main-lane start
//! speeds it names and nothing else, the same as writing the keys by hand; an unknown name is
//! refused with the names it accepts. `reproduce` reports its table's fit to the paper's, and
//! evaluates the reference's pretrained networks as rows of their own.

use std::path::Path;
mod common;
use common::{coopmerge, fails_with, ok};

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn eval(extra: &[&str]) -> serde_json::Value {
    // `keep` (no acceleration change) collides; when, depends on the traffic's speeds.
    let mut args = vec![
        "eval",
        "--policy",
        "keep",
        "--episodes",
        "12",
        "--seed",
        "3",
        "--json",
    ];
    args.extend_from_slice(extra);
    serde_json::from_slice(&ok(&args).stdout).unwrap()
}

#[test]
fn eval_with_a_preset_equals_the_keys_written_by_hand() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("v15.toml");
    std::fs::write(&file, "initial_speed_mean = 15.0\n").unwrap();
    let by_hand = eval(&["--config", file.to_str().unwrap()]);
    assert_eq!(eval(&["--preset", "paper-v15"]), by_hand);
    // The preset applies after the file: `paper` puts the reference code's N(5, 1) back.
    let back = eval(&["--config", file.to_str().unwrap(), "--preset", "paper"]);
    assert_eq!(back, eval(&[]));
    assert_ne!(back, by_hand, "the start speeds change the episodes");
    fails_with(
        &["eval", "--policy", "keep", "--preset", "paper-v5"],
        "paper-v15",
    );
}

#[test]
fn train_records_the_preset_in_its_run_config() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    ok(&[
        "train",
        "--algo",
        "pqn",
        "--steps",
        "2048",
        "--envs",
        "32",
        "--eval-episodes",
        "2",
        "--set",
        "pqn.num_steps=8",
        "--set",
        "pqn.minibatches=4",
        "--preset",
        "paper-v15",
        "--out",
        run.to_str().unwrap(),
    ]);
    let cfg: toml::Value =
        toml::from_str(&std::fs::read_to_string(run.join("config.toml")).unwrap()).unwrap();
    assert_eq!(cfg["scenario"]["initial_speed_mean"].as_float(), Some(15.0));
    assert_eq!(cfg["scenario"]["initial_speed_std"].as_float(), Some(1.0));
    assert_eq!(
        cfg["scenario"]["idm_negative_gap"].as_str(),
        Some("formula")
    );
}

#[test]
fn reproduce_reports_its_fit_and_the_reference_networks_under_a_preset() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("r");
    let run = |setting: &[&str]| {
        let mut args = vec![
            "reproduce",
            "--quick",
            "--out",
            out.to_str().unwrap(),
            "--set",
            "quick.eval_episodes=8",
            "--set",
            "mcts.iterations=4",
            "--set",
            "mcts.depth=6",
            "--set",
            "reproduce.policies=[\"mcts-fo\", \"reference-rl\", \"reference-belief-rl\"]",
        ];
        args.extend_from_slice(setting);
        coopmerge(&args)
    };
    let first = run(&["--preset", "paper-v15"]);
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    let cfg: toml::Value =
        toml::from_str(&std::fs::read_to_string(out.join("config.toml")).unwrap()).unwrap();
    assert_eq!(cfg["scenario"]["initial_speed_mean"].as_float(), Some(15.0));
    let results = json(&out.join("results.json"));
    assert!(
        results["setting"]
            .as_str()
            .unwrap()
            .contains("N(15, 1) m/s (preset `paper-v15`)"),
        "{}",
        results["setting"]
    );
    let rows = results["rows"].as_array().unwrap();
    assert_eq!(rows[1]["policy"], "reference-rl");
    assert_eq!(rows[1]["paper_collision_pct"], 2.09);
    assert_eq!(rows[2]["paper_timeout_pct"], 3.7);
    let fit = &results["fit"];
    assert_eq!(fit["planners"]["terms"], 3);
    assert_eq!(fit["reference"]["terms"], 6);
    // The reference networks sit beside the paper's rows, not among them.
    assert_eq!(fit["total"]["terms"], 3);
    assert_eq!(fit["total"]["sum_z2"], fit["planners"]["sum_z2"]);
    let terms = fit["terms"].as_array().unwrap();
    assert_eq!(terms.len(), 9);
    // Each term is the row's value against the paper's, as the table prints them.
    for (k, m) in ["collision_pct", "avg_steps", "timeout_pct"]
        .iter()
        .enumerate()
    {
        assert_eq!(terms[3 + k]["metric"], *m);
        assert_eq!(terms[3 + k]["ours"], rows[1][m]);
        assert_eq!(terms[3 + k]["paper"], rows[1][format!("paper_{m}")]);
    }
    let md = std::fs::read_to_string(out.join("results.md")).unwrap();
    assert!(md.contains("Fit to the paper"), "{md}");
    assert!(md.contains("| RL (reference network) |"), "{md}");

    // The keys written by hand are the same config: the run is found finished.
    let again = run(&["--set", "scenario.initial_speed_mean=15.0"]);
    assert!(again.status.success());
    let err = String::from_utf8_lossy(&again.stderr);
    assert_eq!(err.matches("finished earlier, kept").count(), 3, "{err}");
    // The other preset is another config, refused in the same directory.
    let other = run(&["--preset", "paper"]);
    assert!(!other.status.success());
    assert!(String::from_utf8_lossy(&other.stderr).contains("another config"));
}
