//! `coopmerge reproduce` and `coopmerge render` on a tiny budget: every output file, the seven
//! rows beside the paper's numbers and the three PQN rows beside them, resuming without redoing a stage, refusing a changed config
//! or a bad key, and renders of a scene and of a run's episode.

use std::path::Path;
mod common;
use common::{coopmerge, ok};

/// A budget of seconds: 3000 training steps (PQN's on 16 envs), 6 episodes, planners of 4
/// iterations.
const TINY: [&str; 14] = [
    "--set",
    "quick.steps=3000",
    "--set",
    "quick.pqn_steps=3000",
    "--set",
    "pqn_rows.envs=16",
    "--set",
    "quick.eval_episodes=6",
    "--set",
    "mcts.iterations=4",
    "--set",
    "mcts.depth=6",
    "--set",
    "train.checkpoint_every=1000",
];

fn reproduce(out: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec!["reproduce", "--quick", "--out", out.to_str().unwrap()];
    args.extend_from_slice(&TINY);
    args.extend_from_slice(extra);
    coopmerge(&args)
}

#[test]
fn reproduce_writes_the_table_and_figures_and_resumes_without_redoing_stages() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("r");
    let first = reproduce(&out, &["--seeds", "1"]);
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    for f in [
        "config.toml",
        "command.txt",
        "results.csv",
        "results.json",
        "results.md",
        "barplots.png",
        "barplots.svg",
        "trajectory.png",
        "trajectory.svg",
        "episode.gif",
        "train/belief-rl-seed0/policy.safetensors",
        "train/belief-pqn-seed0/policy.safetensors",
        "eval/mcts-c0.5.json",
        "eval/rl-seed0.json",
        "eval/pqn-fo-seed0.json",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let png = std::fs::read(out.join("barplots.png")).unwrap();
    assert_eq!(&png[..4], b"\x89PNG");
    let gif = std::fs::read(out.join("episode.gif")).unwrap();
    assert_eq!(&gif[..3], b"GIF");
    let svg = std::fs::read_to_string(out.join("trajectory.svg")).unwrap();
    assert!(svg.contains("<svg") && svg.contains("merge point"));

    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    let rows = json["rows"].as_array().unwrap();
    let names: Vec<&str> = rows.iter().map(|r| r["policy"].as_str().unwrap()).collect();
    assert_eq!(
        names,
        [
            "mcts-fo",
            "mcts-c0",
            "mcts-c1",
            "mcts-c0.5",
            "rl-fo",
            "rl",
            "belief-rl",
            "pqn-fo",
            "pqn",
            "belief-pqn"
        ]
    );
    // The PQN rows are PQN's: its config, its budget, no paper values.
    let pqn_cfg = std::fs::read_to_string(out.join("train/pqn-seed0/config.toml")).unwrap();
    assert!(
        pqn_cfg.contains("algo = \"pqn\"") && pqn_cfg.contains("envs = 16"),
        "{pqn_cfg}"
    );
    let rl_cfg = std::fs::read_to_string(out.join("train/rl-seed0/config.toml")).unwrap();
    assert!(rl_cfg.contains("algo = \"ddqn\""), "{rl_cfg}");
    assert_eq!(json["pqn_train_steps"], 3000);
    for r in &rows[7..10] {
        assert!(r["paper_avg_steps"].is_null() && r["label"].as_str().unwrap().contains("PQN"));
        assert_eq!(r["seeds"], serde_json::json!([0]));
    }
    // spec 11.1, verbatim
    assert_eq!(rows[0]["paper_avg_steps"], 58.57);
    // The fit to the paper covers its 21 numbers, planners and learned policies apart.
    let fit = &json["fit"];
    assert_eq!(fit["total"]["terms"], 21);
    assert_eq!(
        (
            fit["planners"]["terms"].clone(),
            fit["learned"]["terms"].clone()
        ),
        (12.into(), 9.into())
    );
    assert!(json["setting"]
        .as_str()
        .unwrap()
        .contains("N(15, 1) m/s (preset `paper-v15`)"));
    assert_eq!(rows[6]["paper_timeout_pct"], 3.7);
    for r in rows {
        assert_eq!(r["episodes"], 6);
        let c = r["collision_pct"].as_f64().unwrap();
        let ci = r["collision_pct_ci95"].as_array().unwrap();
        assert!(ci[0].as_f64().unwrap() <= c && c <= ci[1].as_f64().unwrap());
        let steps = r["avg_steps"].as_f64().unwrap();
        assert!((1.0..=100.0).contains(&steps), "{steps}");
    }
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    assert_eq!(csv.lines().count(), 11);
    assert!(csv.starts_with("policy,label,collision_pct,"));
    let md = std::fs::read_to_string(out.join("results.md")).unwrap();
    assert!(md.contains("| Belief RL |") && md.contains("45.648"));
    assert!(
        md.contains("| Belief PQN |") && md.contains("3000 for the PQN rows"),
        "{md}"
    );
    let table = String::from_utf8(first.stdout).unwrap();
    assert!(table.contains("| MCTS (c=0.5) |"), "{table}");

    // Again: every stage is found finished and the results are the same.
    let again = reproduce(&out, &["--seeds", "1"]);
    assert!(again.status.success());
    let err = String::from_utf8_lossy(&again.stderr);
    assert_eq!(err.matches("finished earlier, kept").count(), 16, "{err}");
    assert_eq!(
        std::fs::read_to_string(out.join("results.csv")).unwrap(),
        csv
    );

    // Another config in the same directory is refused, not mixed in.
    let other = reproduce(&out, &["--seeds", "1", "--set", "reproduce.eval_seed=5"]);
    assert!(!other.status.success());
    assert!(String::from_utf8_lossy(&other.stderr).contains("another config"));

    // More seeds extend the run: the first seed's stages are kept, the learned rows now give
    // intervals across seeds.
    let more = reproduce(&out, &["--seeds", "2"]);
    assert!(
        more.status.success(),
        "{}",
        String::from_utf8_lossy(&more.stderr)
    );
    let err = String::from_utf8_lossy(&more.stderr);
    assert_eq!(err.matches("finished earlier, kept").count(), 16, "{err}");
    assert!(out.join("train/rl-fo-seed1/policy.safetensors").is_file());
    assert!(out.join("train/pqn-fo-seed1/policy.safetensors").is_file());
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    let rows = json["rows"].as_array().unwrap();
    assert_eq!(rows[6]["interval"], "seeds");
    assert_eq!(rows[6]["seeds"], serde_json::json!([0, 1]));
    assert_eq!(rows[0]["interval"], "episodes");

    // --extended adds the rows beyond the paper to the same directory, reusing every stage:
    // belief MCTS once, the guided planner and both shielded networks per seed.
    let ext = reproduce(&out, &["--seeds", "2", "--extended"]);
    assert!(
        ext.status.success(),
        "{}",
        String::from_utf8_lossy(&ext.stderr)
    );
    let err = String::from_utf8_lossy(&ext.stderr);
    assert_eq!(err.matches("finished earlier, kept").count(), 28, "{err}");
    for f in [
        "eval/mcts-belief.json",
        "eval/mcts-guided-seed1.json",
        "eval/rl-shield-seed0.json",
        "eval/belief-rl-shield-seed1.json",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    let rows = json["rows"].as_array().unwrap();
    let names: Vec<&str> = rows.iter().map(|r| r["policy"].as_str().unwrap()).collect();
    assert_eq!(
        names[10..],
        [
            "mcts-belief",
            "mcts-guided",
            "rl-shield",
            "belief-rl-shield"
        ]
    );
    assert!(rows[10]["paper_avg_steps"].is_null());
    assert_eq!(rows[11]["seeds"], serde_json::json!([0, 1]));
    assert!(rows[13]["shield_replaced_pct"].as_f64().is_some());
    assert!(rows[6]["shield_replaced_pct"].is_null());
    // The fit still covers the paper's 21 numbers only.
    assert_eq!(json["fit"]["total"]["terms"], 21);
    let md = std::fs::read_to_string(out.join("results.md")).unwrap();
    assert!(md.contains("| Belief RL + shield |") && md.contains("the shield replaced"));

    // render --run draws an evaluation episode of the run.
    let svg = dir.path().join("e.svg");
    ok(&[
        "render",
        "--run",
        out.to_str().unwrap(),
        "--policy",
        "rl",
        "--episode",
        "2",
        "--out",
        svg.to_str().unwrap(),
    ]);
    assert!(std::fs::read_to_string(&svg)
        .unwrap()
        .contains("RL, evaluation episode 2"));
}

#[test]
fn reproduce_rejects_bad_keys_and_values_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("r");
    for (set, needle) in [
        ("reproduce.bogus=1", "bogus"),
        ("reproduce.policies=[\"mcts-c2\"]", "mcts-c2"),
        ("reproduce.seeds=0", "reproduce.seeds"),
        ("scenario.min_cars=20", "min_cars"),
    ] {
        let o = reproduce(&out, &["--set", set]);
        assert!(!o.status.success(), "{set} accepted");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(needle), "{set}: `{needle}` not in {err}");
    }
}

#[test]
fn render_draws_a_scene_as_png_svg_and_gif_and_refuses_other_formats() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("t3.json");
    std::fs::write(
        &scene,
        r#"{"ego":{"lane":"merge","s":35.0,"v":5.0,"a":0.0}, "cars":[{"s":85.0,"v":4.9,"cooperation":1.0,"desired_speed":5.0},{"s":70.0,"v":5.0,"cooperation":0.0,"desired_speed":5.0}], "observe_cooperation":false}"#,
    )
    .unwrap();
    let s = scene.to_str().unwrap();
    for (name, magic) in [
        ("a.png", &b"\x89PNG"[..]),
        ("a.gif", b"GIF8"),
        ("a.svg", b"<svg"),
    ] {
        let p = dir.path().join(name);
        ok(&["render", "--scene", s, "--out", p.to_str().unwrap()]);
        let bytes = std::fs::read(&p).unwrap();
        assert!(
            bytes.windows(magic.len()).take(64).any(|w| w == magic),
            "{name}"
        );
    }
    let out = coopmerge(&["render", "--scene", s, "--out", "x.jpg"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains(".png, .svg or .gif"));
    let out = coopmerge(&[
        "render",
        "--run",
        dir.path().to_str().unwrap(),
        "--out",
        "x.png",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("config.toml"));
}

#[test]
fn a_planner_row_under_a_wall_clock_budget_is_evaluated_again_not_kept() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("r");
    let budget = [
        "--set",
        "reproduce.policies=[\"mcts-fo\"]",
        "--set",
        "mcts.budget_ms=1",
        "--set",
        "reproduce.gif=false",
    ];
    let first = reproduce(&out, &budget);
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    let again = reproduce(&out, &budget);
    assert!(
        again.status.success(),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    let err = String::from_utf8_lossy(&again.stderr);
    assert!(err.contains("not reproducible: evaluated again"), "{err}");
    assert!(!err.contains("finished earlier, kept"), "{err}");
    // Without the budget the same row is kept on a second call.
    let out2 = dir.path().join("iterations");
    let plain = [
        "--set",
        "reproduce.policies=[\"mcts-fo\"]",
        "--set",
        "reproduce.gif=false",
    ];
    assert!(reproduce(&out2, &plain).status.success());
    let kept = reproduce(&out2, &plain);
    assert!(String::from_utf8_lossy(&kept.stderr).contains("mcts-fo: finished earlier, kept"));
}
