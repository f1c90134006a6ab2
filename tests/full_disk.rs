//! A full disk in the middle of a run gives a clear error naming the file and the cause, leaves
//! no partial file, and leaves the previous checkpoint loadable: once there is room again,
//! `train --resume` finishes the run with the uninterrupted run's outputs byte for byte (issue
//! 34, item 3). The disk is a 6 MiB tmpfs where the process may mount one (root in `.ci/run`);
//! elsewhere a file-size limit (`ulimit -f`, SIGXFSZ ignored) makes the same checkpoint write
//! fail with EFBIG instead of ENOSPC. Either way the third checkpoint (4.5 MB of replay) cannot
//! be written and the first two can.

mod common;
use common::{assert_no_partial_file, metrics_without_wall_times, ok};
use std::path::Path;
use std::process::Command;

const TRAIN: [&str; 10] = [
    "--algo",
    "ddqn",
    "--set",
    "train.steps=40000",
    "--set",
    "train.checkpoint_every=10000",
    "--set",
    "train.final_eval_episodes=20",
    "--set",
    "dqn.train_start=1000",
];

fn train_cmd(out: &Path, resume: bool) -> Vec<String> {
    let mut a = vec!["train".to_string()];
    if resume {
        a.extend(["--resume".into(), out.display().to_string()]);
    } else {
        a.extend(TRAIN.iter().map(|s| s.to_string()));
        a.extend(["--out".into(), out.display().to_string()]);
    }
    a
}

fn shell_quote(args: &[String]) -> String {
    args.iter()
        .map(|a| format!("'{}'", a.replace('\'', "'\\''")))
        .collect::<Vec<_>>()
        .join(" ")
}

/// Run coopmerge under `limit` (a `ulimit -f` in KiB, or none) and return (success, stderr).
fn run_limited(args: &[String], limit_kib: Option<u64>) -> (bool, String) {
    let bin = env!("CARGO_BIN_EXE_coopmerge");
    let limit = limit_kib.map_or(String::new(), |k| format!("trap '' XFSZ; ulimit -f {k}; "));
    let out = Command::new("sh")
        .arg("-c")
        .arg(format!("{limit}exec '{bin}' {}", shell_quote(args)))
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).to_string(),
    )
}

fn mount_tmpfs(dir: &Path, size: &str) -> bool {
    Command::new("mount")
        .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
        .arg(dir)
        .output()
        .is_ok_and(|o| o.status.success())
}

#[test]
fn a_full_disk_fails_clearly_and_the_run_resumes_from_the_last_checkpoint() {
    let base = std::env::temp_dir().join(format!("coopmerge-full-disk-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    std::fs::create_dir_all(&base).unwrap();
    let straight = base.join("straight");
    let args: Vec<String> = train_cmd(&straight, false);
    ok(&args.iter().map(|s| s.as_str()).collect::<Vec<_>>());

    let disk = base.join("disk");
    std::fs::create_dir_all(&disk).unwrap();
    let tmpfs = mount_tmpfs(&disk, "6m");
    let run = disk.join("run");
    let limit = if tmpfs { None } else { Some(4096) };
    eprintln!(
        "full disk by {}",
        if tmpfs {
            "a 6 MiB tmpfs"
        } else {
            "ulimit -f 4096"
        }
    );
    let (done, err) = run_limited(&train_cmd(&run, false), limit);
    assert!(!done, "the run fit on the small disk");
    let cause = if tmpfs {
        "No space left on device"
    } else {
        "File too large"
    };
    assert!(err.contains(cause) && err.contains("step-30000"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(err.matches(cause).count(), 1, "the cause told twice: {err}");
    assert_no_partial_file(&run);
    let latest = std::fs::read_to_string(run.join("checkpoints/LATEST")).unwrap();
    assert_eq!(latest.trim(), "step-20000");

    // Room again: the run resumes from step-20000 and ends where the straight run ended.
    if tmpfs {
        let o = Command::new("mount")
            .args(["-o", "remount,size=64m"])
            .arg(&disk)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let (done, err) = run_limited(&train_cmd(&run, true), None);
    assert!(done, "{err}");
    assert!(err.contains("resuming") && err.contains("20000"), "{err}");
    let read = |d: &Path, f: &str| std::fs::read(d.join(f)).unwrap();
    assert!(read(&straight, "policy.safetensors") == read(&run, "policy.safetensors"));
    // eval.json less the session's wall time
    let eval = |d: &Path| {
        let mut v: serde_json::Value = serde_json::from_slice(&read(d, "eval.json")).unwrap();
        v.as_object_mut()
            .unwrap()
            .remove("train_seconds_this_session");
        v
    };
    assert_eq!(eval(&straight), eval(&run));
    assert_eq!(
        metrics_without_wall_times(&straight.join("metrics.csv")),
        metrics_without_wall_times(&run.join("metrics.csv"))
    );
    if tmpfs {
        let _ = Command::new("umount").arg(&disk).output();
    }
    let _ = std::fs::remove_dir_all(&base);
}
