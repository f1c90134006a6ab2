//! `coopmerge ablation` on a tiny grid: one row per run in ablation.csv, one per cell in
//! ablation.md and cells.csv, the comparisons the grid asks in comparisons.csv, the bar figure,
//! every run on the same evaluation states, a rerun keeps finished runs, and bad grids are
//! refused by name.

mod common;
use common::coopmerge;

const GRID: &str = r#"
[ablation]
cells = [{ algo = "ddqn", obs = "plain" }, { algo = "ddqn", obs = "belief" }, { algo = "drqn", obs = "plain" }]
seeds = [0, 1, 2]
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
    assert_eq!(csv.lines().count(), 1 + 3 * 3, "{csv}");
    assert!(csv.contains("drqn-plain,drqn,plain,1,"));
    let md = std::fs::read_to_string(out_dir.join("ablation.md")).unwrap();
    for label in [
        "| Double DQN (plain) |",
        "| Double DQN (belief) |",
        "| DRQN (plain) |",
        "| belief vs plain | Double DQN (belief) | Double DQN (plain) |",
        "| belief vs memory | Double DQN (belief) | DRQN (plain) |",
    ] {
        assert!(md.contains(label), "{label} missing in {md}");
    }
    assert!(out_dir
        .join("runs/drqn-plain-seed2/policy.safetensors")
        .is_file());

    // Per cell: the mean over the three seeds, inside its interval.
    let cells = std::fs::read_to_string(out_dir.join("cells.csv")).unwrap();
    let rows: Vec<Vec<&str>> = cells.lines().map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 4, "{cells}");
    assert_eq!(
        rows[0][..7],
        [
            "cell",
            "algo",
            "obs",
            "seeds",
            "collision_pct",
            "collision_pct_lo",
            "collision_pct_hi"
        ]
    );
    let runs: Vec<Vec<&str>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    for row in &rows[1..] {
        assert_eq!(row[3], "3");
        let seeds: Vec<f64> = runs
            .iter()
            .filter(|r| r[0] == row[0])
            .map(|r| r[4].parse().unwrap())
            .collect();
        let mean: f64 = row[4].parse().unwrap();
        assert!(
            (mean - seeds.iter().sum::<f64>() / 3.0).abs() < 1e-9,
            "{row:?} {seeds:?}"
        );
        let (lo, hi): (f64, f64) = (row[5].parse().unwrap(), row[6].parse().unwrap());
        assert!(lo <= mean && mean <= hi, "{row:?}");
    }
    // Two questions (belief vs plain, belief vs memory) x four metrics, exact permutations.
    let cmp = std::fs::read_to_string(out_dir.join("comparisons.csv")).unwrap();
    let rows: Vec<Vec<&str>> = cmp.lines().map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 1 + 2 * 4, "{cmp}");
    for row in &rows[1..] {
        let p: f64 = row[7].parse().unwrap();
        assert!((0.0..=1.0).contains(&p), "{row:?}");
        // 3 seeds against 3: 20 relabellings, so p is a multiple of 1/20.
        assert!(((p * 20.0) - (p * 20.0).round()).abs() < 1e-9, "{row:?}");
        assert_eq!((row[8], row[9], row[10]), ("true", "3", "3"));
        let (d, lo, hi): (f64, f64, f64) = (
            row[4].parse().unwrap(),
            row[5].parse().unwrap(),
            row[6].parse().unwrap(),
        );
        assert!(lo <= d + 1e-9 && d <= hi + 1e-9, "{row:?}");
    }
    for f in [
        "ablation-bars.png",
        "ablation-bars.svg",
        "ablation-curves-ddqn.png",
        "ablation-curves-ddqn.svg",
        "ablation-curves-drqn.svg",
    ] {
        assert!(out_dir.join(f).is_file(), "{f} missing");
    }
    let svg = std::fs::read_to_string(out_dir.join("ablation-curves-ddqn.svg")).unwrap();
    assert!(
        svg.contains("Double DQN (belief) (3 seeds)") && svg.contains("mean ± 1 sd over seeds"),
        "the legend names the cells and the band"
    );

    let again = coopmerge(&args);
    assert!(again.status.success());
    let err = String::from_utf8_lossy(&again.stderr);
    assert_eq!(err.matches("finished earlier, kept").count(), 9, "{err}");
    for (f, before) in [
        ("ablation.csv", &csv),
        ("comparisons.csv", &cmp),
        ("cells.csv", &cells),
    ] {
        assert_eq!(
            &std::fs::read_to_string(out_dir.join(f)).unwrap(),
            before,
            "{f}"
        );
    }
}

#[test]
fn ablation_refuses_bad_grids_by_name() {
    let dir = tempfile::tempdir().unwrap();
    for (grid, needle) in [
        (
            GRID.replace("parallel = 2", "parallel = 2\nbogus = 1"),
            "bogus",
        ),
        (GRID.replace("\"belief\"", "\"plain\""), "twice"),
        (
            GRID.replace("seeds = [0, 1, 2]", "seeds = []"),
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
