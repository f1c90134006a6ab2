//! Every input kept for the fuzz targets, their corpora (`fuzz/corpus/TARGET/`) and the crashes
//! they found (`fuzz/regressions/TARGET/`, each named after what it pins), runs through the
//! target's function (`coopmerge::fuzz`) without a panic: what the fuzzers found stays found,
//! on stable Rust and in seconds, in every `.ci/run` (issue 34).

use std::path::Path;

const MAX_MEMORY: &str = "1073741824";

fn inputs(target: &str) -> Vec<std::path::PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz");
    let mut files = Vec::new();
    for kind in ["corpus", "regressions"] {
        let dir = root.join(kind).join(target);
        if let Ok(entries) = std::fs::read_dir(&dir) {
            files.extend(entries.map(|e| e.unwrap().path()).filter(|p| p.is_file()));
        }
    }
    files.sort();
    files
}

#[test]
fn every_kept_input_of_every_target_runs_without_a_panic() {
    // The fuzz targets' memory cap (the fuzz scripts set it too): a corpus input asking for
    // a huge env must be refused by the estimate, as under the fuzzer.
    std::env::set_var("COOPMERGE_MAX_MEMORY", MAX_MEMORY);
    let mut failed = Vec::new();
    let mut counts = Vec::new();
    for target in coopmerge::fuzz::TARGETS {
        let files = inputs(target);
        assert!(!files.is_empty(), "no corpus for fuzz target {target}");
        for f in &files {
            let data = std::fs::read(f).unwrap();
            let r = std::panic::catch_unwind(|| coopmerge::fuzz::run(target, &data));
            match r {
                Ok(true) => {}
                Ok(false) => panic!("unknown target {target}"),
                Err(_) => failed.push(f.display().to_string()),
            }
        }
        counts.push(format!("{target}: {}", files.len()));
    }
    eprintln!("replayed {}", counts.join(", "));
    assert!(failed.is_empty(), "inputs that panic: {failed:#?}");
}

#[test]
fn an_unknown_target_is_refused() {
    assert!(!coopmerge::fuzz::run("no_such_target", b""));
}
