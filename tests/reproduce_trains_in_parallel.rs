//! `coopmerge reproduce` runs its trainings `reproduce.parallel` at a time: two at a time and
//! one at a time give byte-identical policies and the same table, and a resumed run may change
//! the setting (it changes no result).

use std::path::Path;
mod common;
use common::coopmerge;

fn reproduce(out: &Path, parallel: &str) -> std::process::Output {
    coopmerge(&[
        "reproduce",
        "--quick",
        "--out",
        out.to_str().unwrap(),
        "--seeds",
        "2",
        "--parallel",
        parallel,
        "--set",
        "quick.steps=3000",
        "--set",
        "quick.eval_episodes=6",
        "--set",
        "train.checkpoint_every=1000",
        "--set",
        "reproduce.policies=[\"rl\", \"belief-rl\"]",
        "--set",
        "reproduce.gif=false",
    ])
}

/// The table's rows without their wall times.
fn rows(out: &Path) -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(out.join("results.json")).unwrap();
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    json["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            let mut r = r.clone();
            let m = r.as_object_mut().unwrap();
            m.remove("train_wall_s");
            m.remove("eval_wall_s");
            r
        })
        .collect()
}

#[test]
fn two_trainings_at_a_time_give_the_policies_and_table_of_one_at_a_time() {
    let dir = tempfile::tempdir().unwrap();
    let (one, two) = (dir.path().join("one"), dir.path().join("two"));
    for (out, parallel) in [(&one, "1"), (&two, "2")] {
        let o = reproduce(out, parallel);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let log = String::from_utf8_lossy(&o.stderr);
        assert!(log.contains(&format!("{parallel} at a time")), "{log}");
    }
    for run in ["rl-seed0", "rl-seed1", "belief-rl-seed0", "belief-rl-seed1"] {
        let file = Path::new("train").join(run).join("policy.safetensors");
        assert_eq!(
            std::fs::read(one.join(&file)).unwrap(),
            std::fs::read(two.join(&file)).unwrap(),
            "{run}"
        );
    }
    assert_eq!(rows(&one), rows(&two));
    // The same directory again with the other setting: resumed, nothing trained again.
    let again = reproduce(&one, "2");
    let log = String::from_utf8_lossy(&again.stderr);
    assert!(again.status.success(), "{log}");
    // four trainings and four evaluations
    assert_eq!(log.matches("finished earlier, kept").count(), 8, "{log}");
    assert_eq!(rows(&one), rows(&two));
    let zero = reproduce(&dir.path().join("zero"), "0");
    assert!(!zero.status.success());
    assert!(String::from_utf8_lossy(&zero.stderr).contains("reproduce.parallel"));
}
