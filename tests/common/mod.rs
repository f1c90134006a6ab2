//! Helpers the CLI integration tests share: run the built `coopmerge` binary.
#![allow(dead_code)] // each test crate uses its own subset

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
