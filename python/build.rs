//! Records the CPU features this extension module is compiled for in
//! `coopmerge/_target.py`, which `coopmerge/_cpu.py` checks against the running CPU before it
//! loads the module (a missing instruction would otherwise be a SIGILL with no message). Only
//! with the `python` feature, the build maturin makes.

use std::path::PathBuf;

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-env-changed=RUSTFLAGS");
    println!("cargo:rerun-if-env-changed=CARGO_ENCODED_RUSTFLAGS");
    if std::env::var_os("CARGO_FEATURE_PYTHON").is_none() {
        return;
    }
    let arch = std::env::var("CARGO_CFG_TARGET_ARCH").unwrap_or_default();
    let mut features: Vec<String> = std::env::var("CARGO_CFG_TARGET_FEATURE")
        .unwrap_or_default()
        .split(',')
        .filter(|f| !f.is_empty())
        .map(str::to_string)
        .collect();
    features.sort();
    let list = features
        .iter()
        .map(|f| format!("{f:?}"))
        .collect::<Vec<_>>()
        .join(", ");
    let text = format!(
        "# Written by python/build.rs: the target of the compiled extension module.\n\
         ARCH = {arch:?}\nTARGET_FEATURES = frozenset({{{list}}})\n"
    );
    let path = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("set by cargo"))
        .join("coopmerge")
        .join("_target.py");
    if std::fs::read_to_string(&path).ok().as_deref() != Some(text.as_str()) {
        std::fs::write(&path, text).expect("writing python/coopmerge/_target.py");
    }
}
