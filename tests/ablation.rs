//! `coopmerge ablation` on a tiny grid: one row per run in ablation.csv, one per cell in
//! ablation.md, every run on the same evaluation states, a rerun keeps finished runs, and bad
//! grids are refused by name.

mod common;
use common::coopmerge;

const GRID: &str = r#"
[ablation]
cells = [{ algo = "ddqn", obs = "plain" }, { algo = "drqn", obs = "belief" }, { algo = "ddqn", obs = "fo" }]
seeds = [0, 1]
eval_episodes = 5
parallel = 2
[train]
steps = 2000
checkpoint_every = 1000
[dqn]
train_start = 500
[drqn]
train_start = 500
trace_length = 4
batch_size = 4
net = { hidden = 8 }
"#;

#[test]
fn ablation_runs_the_grid_writes_its_tables_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("grid.toml");
    std::fs::write(&cfg, GRID).unwrap();
    let out_dir = dir.path().join("out");
    let args = [
        "ablation",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        out_dir.to_str().unwrap(),
    ];
    let out = coopmerge(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let csv = std::fs::read_to_string(out_dir.join("ablation.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 3 * 2, "{csv}");
    assert!(csv.contains("drqn-belief,drqn,belief,1,"));
    let md = std::fs::read_to_string(out_dir.join("ablation.md")).unwrap();
    for label in [
        "| Double DQN (plain) |",
        "| DRQN (belief) |",
        "| Double DQN (FO) |",
    ] {
        assert!(md.contains(label), "{label} missing in {md}");
    }
    assert!(out_dir
        .join("runs/drqn-belief-seed1/policy.safetensors")
        .is_file());

    let again = coopmerge(&args);
    assert!(again.status.success());
    let err = String::from_utf8_lossy(&again.stderr);
    assert_eq!(err.matches("finished earlier, kept").count(), 6, "{err}");
    assert_eq!(
        std::fs::read_to_string(out_dir.join("ablation.csv")).unwrap(),
        csv
    );
}

#[test]
fn ablation_refuses_bad_grids_by_name() {
    let dir = tempfile::tempdir().unwrap();
    for (grid, needle) in [
        (
            GRID.replace("parallel = 2", "parallel = 2\nbogus = 1"),
            "bogus",
        ),
        (GRID.replace("\"fo\"", "\"plain\""), "twice"),
        (
            GRID.replace("seeds = [0, 1]", "seeds = []"),
            "ablation.seeds",
        ),
        (GRID.replace("algo = \"drqn\"", "algo = \"ppo\""), "ppo"),
    ] {
        let cfg = dir.path().join("grid.toml");
        std::fs::write(&cfg, grid).unwrap();
        let out = coopmerge(&[
            "ablation",
            "--config",
            cfg.to_str().unwrap(),
            "--out",
            dir.path().join("o").to_str().unwrap(),
        ]);
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "`{needle}` not in {err}");
    }
}
