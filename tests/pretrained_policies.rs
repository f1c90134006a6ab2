//! The reference's pretrained Q-networks, vendored in `assets/reference/` (spec Appendix B): the
//! files are the recorded ones (`SHA256SUMS`), the loader reproduces their forward checks, and
//! the RL agent evaluated greedily in `merge-v0` lands near the paper's RL row (2.09 %
//! collisions, 46.95 steps, 0.78 % time-outs), which a faithful simulator must give
//! (assets/reference/README.md).

use coopmerge::experiment::eval::{evaluate_baseline, summarise, MergeNet, Policy};
use coopmerge::model::config::{NegativeGap, ScenarioConfig};
use coopmerge::par::Par;
use coopmerge_algos::mlp::{Mlp, ModelError};
use std::path::PathBuf;
use std::sync::Arc;

fn pretrained(file: &str) -> PathBuf {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("assets/reference")
        .join(file);
    assert!(p.exists(), "{} is missing from the checkout", p.display());
    p
}

#[test]
fn vendored_files_match_their_recorded_digests() {
    use sha2::{Digest, Sha256};
    let sums = std::fs::read_to_string(pretrained("SHA256SUMS")).unwrap();
    let mut names = Vec::new();
    for line in sums.lines() {
        let (want, name) = line
            .split_once("  ")
            .unwrap_or_else(|| panic!("SHA256SUMS line {line:?} is not `digest  name`"));
        let bytes = std::fs::read(pretrained(name)).unwrap();
        let got: String = Sha256::digest(&bytes)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        assert_eq!(got, want, "{name} differs from the recorded file");
        names.push(name);
    }
    assert_eq!(
        names,
        [
            "forward_checks.json",
            "policy_false.safetensors",
            "policy_true.safetensors"
        ]
    );
}

#[test]
fn forward_checks_of_both_networks() {
    let text = std::fs::read_to_string(pretrained("forward_checks.json")).unwrap();
    let checks: serde_json::Value = serde_json::from_str(&text).unwrap();
    let cases = checks["cases"].as_array().unwrap();
    assert!(cases.len() >= 12);
    for policy in ["policy_false", "policy_true"] {
        assert!(
            cases.iter().any(|c| c["policy"] == policy),
            "no forward check of {policy}"
        );
    }
    for case in cases {
        let net = Mlp::load(&pretrained(&format!(
            "{}.safetensors",
            case["policy"].as_str().unwrap()
        )))
        .unwrap();
        assert_eq!((net.inputs(), net.outputs()), (15, 7));
        let x: Vec<f64> = case["x"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        let q = net.forward(&x).unwrap();
        for (got, want) in q.iter().zip(case["q"].as_array().unwrap()) {
            assert!(
                (got - want.as_f64().unwrap()).abs() < 1e-6,
                "{}: {got} vs {want}",
                case["name"]
            );
        }
        assert_eq!(
            net.greedy(&x).unwrap() + 1,
            case["action"].as_u64().unwrap() as usize,
            "{}",
            case["name"]
        );
    }
}

#[test]
fn malformed_networks_get_clear_errors() {
    let bytes = std::fs::read(pretrained("policy_false.safetensors")).unwrap();
    assert!(matches!(
        Mlp::from_safetensors(&bytes[..bytes.len() / 2]),
        Err(ModelError::Format(_))
    ));
    let net = Mlp::from_safetensors(&bytes).unwrap();
    assert!(matches!(
        net.forward(&[0.0; 12]),
        Err(ModelError::Input {
            expected: 15,
            got: 12
        })
    ));
    let e =
        Mlp::load(&pretrained("policy_false.safetensors").with_extension("missing")).unwrap_err();
    assert!(e.to_string().contains("policy_false.missing"), "{e}");
}

#[test]
fn pretrained_rl_policy_lands_near_the_papers_rl_row() {
    let net = Arc::new(Mlp::load(&pretrained("policy_false.safetensors")).unwrap());
    let cfg = ScenarioConfig::default();
    let s = summarise(&evaluate_baseline(
        &cfg,
        Policy::Network(MergeNet::new(net.clone()).unwrap()),
        400,
        0,
        Par::threads(2),
        &|_| {},
    ));
    // Paper: 2.09 % collisions, 46.95 steps, 0.78 % time-outs. Bounds: about three standard
    // errors of a 400-episode estimate around the paper's row.
    assert!(s.collision_pct <= 4.5, "collisions {}", s.collision_pct);
    assert!(
        (43.5..=50.0).contains(&s.avg_steps),
        "steps {}",
        s.avg_steps
    );
    assert!(s.timeout_pct <= 2.5, "time-outs {}", s.timeout_pct);
    // ADM 0.7.12's negative-headway braking makes the same agent visibly faster (spec 5.1:
    // about 42 steps), which is why the paper era is the default.
    let brake = ScenarioConfig {
        idm_negative_gap: NegativeGap::Brake,
        ..cfg
    };
    let b = summarise(&evaluate_baseline(
        &brake,
        Policy::Network(MergeNet::new(net).unwrap()),
        400,
        0,
        Par::threads(2),
        &|_| {},
    ));
    assert!(
        b.avg_steps < s.avg_steps - 1.5,
        "brake {} vs formula {}",
        b.avg_steps,
        s.avg_steps
    );
}
