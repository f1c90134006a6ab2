//! Helpers the CLI integration tests share: run the built `coopmerge` binary.
#![allow(dead_code)] // each test crate uses its own subset

use std::path::Path;
use std::process::{Command, Output};

/// Run `coopmerge args`, whatever its exit status.
pub fn coopmerge(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_coopmerge"))
        .args(args)
        .output()
        .expect("run coopmerge")
}

/// Run `coopmerge args` and expect success (stderr in the failure message).
pub fn ok(args: &[&str]) -> Output {
    let out = coopmerge(args);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Run `args`, expect a failure whose message mentions `needle`.
pub fn fails_with(args: &[&str], needle: &str) {
    let out = coopmerge(args);
    assert!(!out.status.success(), "{args:?} should fail");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(needle), "{args:?}: `{needle}` not in {err}");
}

/// What a run's metrics.csv measures of the machine rather than of the run.
const WALL_COLUMNS: [&str; 4] = ["time/env_sps", "wall_s", "train_wall_s", "eval_wall_s"];

/// Every file under `dir` is whole: JSON and TOML parse, safetensors deserialise, CSVs end
/// with a line end. `.tmp` files are the unfinished halves of atomic writes, never read.
pub fn assert_no_partial_file(dir: &Path) {
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
                continue;
            }
            let name = p.file_name().unwrap().to_string_lossy().to_string();
            if name.ends_with(".tmp") {
                continue;
            }
            let bytes = std::fs::read(&p).unwrap();
            let what = p.display();
            match p.extension().and_then(|x| x.to_str()) {
                Some("json") => {
                    serde_json::from_slice::<serde_json::Value>(&bytes)
                        .unwrap_or_else(|e| panic!("{what}: partial JSON ({e})"));
                }
                Some("toml") => {
                    toml::from_str::<toml::Table>(std::str::from_utf8(&bytes).unwrap())
                        .unwrap_or_else(|e| panic!("{what}: partial TOML ({e})"));
                }
                Some("safetensors") => {
                    coopmerge_algos::checkpoint::read_safetensors(&p)
                        .unwrap_or_else(|e| panic!("{what}: partial safetensors ({e})"));
                }
                Some("csv") => {
                    assert!(
                        bytes.is_empty() || bytes.ends_with(b"\n"),
                        "{what}: no final line end"
                    );
                }
                _ => {}
            }
        }
    }
}

/// A run's metrics.csv (or a reproduction's results.csv) without the columns that time the
/// machine.
pub fn metrics_without_wall_times(path: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let keep: Vec<usize> = (0..header.len())
        .filter(|&i| !WALL_COLUMNS.contains(&header[i]))
        .collect();
    std::iter::once(header.iter().map(|s| s.to_string()).collect::<Vec<_>>())
        .chain(lines.map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            keep.iter().map(|&i| f[i].to_string()).collect()
        }))
        .collect()
}
