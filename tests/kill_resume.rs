//! A run killed with SIGKILL at any moment and resumed gives the uninterrupted run's outputs
//! byte for byte, and its directory never holds a partial file (issue 34, item 3): `train`
//! (feed-forward and recurrent), `reproduce` and `ablation` are started, killed after seeded random delays,
//! resumed until they finish, and compared with a run made straight through. After every kill,
//! every file of the directory that is not a `.tmp` of an unfinished atomic write must parse.
//! Each test makes 4 kills; `COOPMERGE_KILLS=N` makes N (`scripts/kill-resume.sh`, the
//! documented run in docs/benchmarks.md).

use rand::{RngExt, SeedableRng};
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

mod common;
use common::{assert_no_partial_file, metrics_without_wall_times, ok};

/// Kill-and-resume sequences until `kills` kills have landed: each sequence starts a run in a
/// new directory `dir_of(k)` (`start`; `resume` once it was started), kills every attempt with
/// SIGKILL after a delay drawn from `rng` below `max_delay` (0.6 of an uninterrupted run's time)
/// until an attempt finishes by itself, checks after every kill that no file is partial, and
/// hands the finished directory to `verify`. Returns the kills that landed, in how many
/// sequences.
#[allow(clippy::too_many_arguments)]
fn kill_and_resume(
    start: &dyn Fn(&Path) -> Vec<String>,
    resume: &dyn Fn(&Path) -> Vec<String>,
    started: &dyn Fn(&Path) -> bool,
    dir_of: &dyn Fn(usize) -> std::path::PathBuf,
    verify: &dyn Fn(&Path),
    kills: usize,
    max_delay: Duration,
    rng: &mut rand_xoshiro::Xoshiro256PlusPlus,
) -> (usize, usize) {
    let (mut landed, mut sequences) = (0, 0);
    while landed < kills {
        assert!(
            sequences < 4 * kills.max(1),
            "{landed} kills landed in {sequences} runs"
        );
        let dir = dir_of(sequences);
        sequences += 1;
        loop {
            let args = if started(&dir) {
                resume(&dir)
            } else {
                start(&dir)
            };
            let mut child = Command::new(env!("CARGO_BIN_EXE_coopmerge"))
                .args(&args)
                .stdout(std::process::Stdio::null())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .unwrap();
            let delay = max_delay.mul_f64(rng.random_range(0.0..1.0));
            let t = Instant::now();
            while t.elapsed() < delay && child.try_wait().unwrap().is_none() {
                std::thread::sleep(Duration::from_millis(2));
            }
            if child.try_wait().unwrap().is_none() {
                child.kill().unwrap(); // SIGKILL on Unix
                child.wait().unwrap();
                landed += 1;
                if dir.exists() {
                    assert_no_partial_file(&dir);
                }
                continue;
            }
            let out = child.wait_with_output().unwrap();
            assert!(
                out.status.success(),
                "{args:?}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
            break;
        }
        assert_no_partial_file(&dir);
        verify(&dir);
    }
    (landed, sequences)
}

/// Kills per test: 4, or `COOPMERGE_KILLS`.
/// A command that resumes itself when run again on its directory (`ablation`, `reproduce`):
/// run straight through into `tmp/straight`, then killed and rerun in fresh directories until
/// `kills()` kills landed, each finished directory checked against the straight one by
/// `verify(killed, straight)`.
fn rerun_resumes_after_random_kills(
    tmp: &Path,
    args: &dyn Fn(&Path) -> Vec<String>,
    seed: u64,
    verify: &dyn Fn(&Path, &Path),
    what: &str,
) {
    let straight = tmp.join("straight");
    let t = Instant::now();
    ok(&args(&straight)
        .iter()
        .map(String::as_str)
        .collect::<Vec<_>>());
    let run_time = t.elapsed();
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(seed);
    let (landed, runs) = kill_and_resume(
        args,
        args, // the same command resumes
        &|_| false,
        &|k| tmp.join(format!("killed-{k}")),
        &|killed| verify(killed, &straight),
        kills(),
        run_time.mul_f64(0.6),
        &mut rng,
    );
    eprintln!("{what}: {landed} kills landed in {runs} runs, each resumed to the same table");
}

/// The policies of every run under `sub` of `a` and `b` are the same bytes.
fn same_policies(a: &Path, b: &Path, sub: &str) {
    for run in std::fs::read_dir(b.join(sub)).unwrap() {
        let name = run.unwrap().file_name();
        let policy =
            |d: &Path| std::fs::read(d.join(sub).join(&name).join("policy.safetensors")).unwrap();
        assert_eq!(policy(a), policy(b), "{name:?}");
    }
}

fn kills() -> usize {
    std::env::var("COOPMERGE_KILLS")
        .ok()
        .map(|v| v.parse().expect("COOPMERGE_KILLS must be a number"))
        .unwrap_or(4)
}

fn strings(args: &[&str]) -> Vec<String> {
    args.iter().map(|s| s.to_string()).collect()
}

fn train_args(out: &Path, algo: &str) -> Vec<String> {
    strings(&[
        "train",
        "--algo",
        algo,
        "--steps",
        "12000",
        "--out",
        out.to_str().unwrap(),
        "--set",
        "train.checkpoint_every=1500",
        "--set",
        "train.final_eval_episodes=10",
        "--set",
        "dqn.train_start=500",
        "--set",
        "drqn.train_start=500",
        "--set",
        "drqn.trace_length=4",
        "--set",
        "drqn.batch_size=4",
        "--set",
        "drqn.buffer_size=20000",
    ])
}

fn train_is_resumed_exactly_after_random_kills(algo: &str, seed: u64) {
    let tmp = tempfile::tempdir().unwrap();
    let straight = tmp.path().join("straight");
    ok(&train_args(&straight, algo)
        .iter()
        .map(String::as_str)
        .collect::<Vec<_>>());
    let t = Instant::now();
    ok(&train_args(&tmp.path().join("timing"), algo)
        .iter()
        .map(String::as_str)
        .collect::<Vec<_>>());
    let run_time = t.elapsed();

    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(seed);
    let eval = |d: &Path| {
        let mut v: serde_json::Value =
            serde_json::from_slice(&std::fs::read(d.join("eval.json")).unwrap()).unwrap();
        v.as_object_mut()
            .unwrap()
            .retain(|k, _| !k.contains("second"));
        v
    };
    let verify = |killed: &Path| {
        assert_eq!(
            std::fs::read(killed.join("policy.safetensors")).unwrap(),
            std::fs::read(straight.join("policy.safetensors")).unwrap(),
            "{algo}: the killed and resumed run ends with another network"
        );
        assert_eq!(
            metrics_without_wall_times(&killed.join("metrics.csv")),
            metrics_without_wall_times(&straight.join("metrics.csv")),
            "{algo}: the killed and resumed run logged other metrics"
        );
        assert_eq!(eval(killed), eval(&straight), "{algo}: eval.json");
    };
    let (landed, runs) = kill_and_resume(
        &|d| train_args(d, algo),
        &|d| strings(&["train", "--resume", d.to_str().unwrap()]),
        &|d| d.join("config.toml").exists(),
        &|k| tmp.path().join(format!("killed-{k}")),
        &verify,
        kills(),
        run_time.mul_f64(0.6),
        &mut rng,
    );
    eprintln!("{algo}: {landed} kills landed in {runs} runs, each resumed to the same bits");
}

#[test]
fn double_dqn_training_killed_at_random_moments_resumes_to_the_same_bits() {
    train_is_resumed_exactly_after_random_kills("ddqn", 1);
}

#[test]
fn drqn_training_killed_at_random_moments_resumes_to_the_same_bits() {
    train_is_resumed_exactly_after_random_kills("drqn", 2);
}

#[test]
fn an_ablation_killed_at_random_moments_resumes_to_the_same_table() {
    let tmp = tempfile::tempdir().unwrap();
    let grid = tmp.path().join("grid.toml");
    std::fs::write(
        &grid,
        r#"
[ablation]
cells = [{ algo = "ddqn", obs = "plain" }, { algo = "dqn", obs = "belief" }]
seeds = [0, 1]
eval_episodes = 10
parallel = 2
[train]
steps = 6000
checkpoint_every = 1500
[dqn]
train_start = 500
"#,
    )
    .unwrap();
    let args = |out: &Path| {
        strings(&[
            "ablation",
            "--config",
            grid.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
    };
    let verify = |killed: &Path, straight: &Path| {
        assert_eq!(
            std::fs::read(killed.join("ablation.csv")).unwrap(),
            std::fs::read(straight.join("ablation.csv")).unwrap()
        );
        same_policies(killed, straight, "runs");
    };
    rerun_resumes_after_random_kills(tmp.path(), &args, 3, &verify, "ablation");
}

#[test]
fn a_reproduction_killed_at_random_moments_resumes_to_the_same_table() {
    let tmp = tempfile::tempdir().unwrap();
    let args = |out: &Path| {
        strings(&[
            "reproduce",
            "--quick",
            "--seeds",
            "1",
            "--set",
            "quick.steps=6000",
            "--set",
            "quick.pqn_steps=6000",
            "--set",
            "pqn_rows.envs=16",
            "--set",
            "quick.eval_episodes=10",
            "--set",
            "mcts.iterations=5",
            "--set",
            "mcts.depth=5",
            "--set",
            "reproduce.gif=false",
            "--set",
            "train.checkpoint_every=1500",
            "--set",
            "dqn.train_start=500",
            "--out",
            out.to_str().unwrap(),
        ])
    };
    let verify = |killed: &Path, straight: &Path| {
        assert_eq!(
            metrics_without_wall_times(&killed.join("results.csv")),
            metrics_without_wall_times(&straight.join("results.csv"))
        );
        same_policies(killed, straight, "train");
    };
    rerun_resumes_after_random_kills(tmp.path(), &args, 4, &verify, "reproduce");
}

#[test]
fn a_run_killed_before_its_first_checkpoint_resumes_from_step_0() {
    // Its directory holds only the config (and the command); --resume used to fail with "no
    // checkpoint in the run directory".
    let tmp = tempfile::tempdir().unwrap();
    let straight = tmp.path().join("straight");
    ok(&train_args(&straight, "ddqn")
        .iter()
        .map(String::as_str)
        .collect::<Vec<_>>());
    let early = tmp.path().join("early");
    std::fs::create_dir(&early).unwrap();
    std::fs::copy(straight.join("config.toml"), early.join("config.toml")).unwrap();
    let out = ok(&["train", "--resume", early.to_str().unwrap()]);
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("no checkpoint yet"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        std::fs::read(early.join("policy.safetensors")).unwrap(),
        std::fs::read(straight.join("policy.safetensors")).unwrap()
    );
}

#[test]
fn train_refuses_a_directory_that_holds_a_run() {
    // It overwrote the run's files and mixed its checkpoints with the new run's.
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    let args = train_args(&run, "ddqn");
    ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let policy = std::fs::read(run.join("policy.safetensors")).unwrap();
    common::fails_with(
        &args.iter().map(String::as_str).collect::<Vec<_>>(),
        "holds a run already",
    );
    assert_eq!(
        std::fs::read(run.join("policy.safetensors")).unwrap(),
        policy
    );
}
