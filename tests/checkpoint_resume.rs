//! Checkpoints continue a run exactly: training straight through and training with a
//! save / restore of the learner and the envs in the middle give the same network, bit for bit.
//! Corrupt or mismatched checkpoints get clear errors.

use coopmerge::experiment::learn::MergeVecEnv;
use coopmerge::model::config::ScenarioConfig;
use coopmerge::par::Par;
use coopmerge_algos::checkpoint::CheckpointError;
use coopmerge_algos::dqn::{Dqn, DqnConfig};
use coopmerge_algos::env::VecEnv;
use coopmerge_algos::learner::{Learner, Trainer};

fn setup() -> (Dqn, MergeVecEnv) {
    let env = MergeVecEnv::new(ScenarioConfig::default(), 4, Par::Seq).unwrap();
    let cfg = DqnConfig {
        max_steps: 2400,
        buffer_size: 5000,
        train_start: 200,
        target_update: 300,
        ..DqnConfig::default()
    };
    (
        Dqn::new(env.obs_dim(), env.n_actions(), cfg, 11).unwrap(),
        env,
    )
}

fn run_until(trainer: &mut Trainer, dqn: &mut Dqn, env: &mut MergeVecEnv, steps: u64) {
    while dqn.env_steps() < steps {
        trainer.step(dqn, env).unwrap();
    }
}

#[test]
fn resumed_training_equals_uninterrupted_training() {
    let (mut a, mut env_a) = setup();
    let mut ta = Trainer::start(&mut a, &mut env_a, 5).unwrap();
    run_until(&mut ta, &mut a, &mut env_a, 2400);

    let dir = tempfile::tempdir().unwrap();
    {
        let (mut b, mut env_b) = setup();
        let mut tb = Trainer::start(&mut b, &mut env_b, 5).unwrap();
        run_until(&mut tb, &mut b, &mut env_b, 1200);
        b.save(dir.path(), true).unwrap();
        env_b.save(dir.path()).unwrap();
    }
    let (mut c, mut env_c) = setup();
    c.load(dir.path()).unwrap();
    env_c.load(dir.path()).unwrap();
    assert_eq!(c.env_steps(), 1200);
    let mut tc = Trainer::resume(&env_c, Default::default());
    run_until(&mut tc, &mut c, &mut env_c, 2400);

    let bits = |p: &[f32]| p.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(
        bits(&a.online().params),
        bits(&c.online().params),
        "online network"
    );
    assert_eq!(
        bits(&a.target().params),
        bits(&c.target().params),
        "target network"
    );
    assert_ne!(
        bits(&a.online().params),
        bits(&setup().0.online().params),
        "training changed the network"
    );
}

#[test]
fn bad_checkpoints_are_refused_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let (d, env) = setup();
    d.save(dir.path(), false).unwrap();
    env.save(dir.path()).unwrap();
    // A different network size.
    let cfg = DqnConfig {
        net: coopmerge_algos::qnet::QNetConfig {
            sizes: vec![15, 32, 7],
            ..Default::default()
        },
        ..DqnConfig::default()
    };
    let mut other = Dqn::new(15, 7, cfg, 0).unwrap();
    assert!(matches!(
        other.load(dir.path()),
        Err(CheckpointError::Mismatch(_))
    ));
    // A truncated tensor file.
    let st = dir.path().join("dqn.safetensors");
    let bytes = std::fs::read(&st).unwrap();
    std::fs::write(&st, &bytes[..bytes.len() / 3]).unwrap();
    let (mut e, _) = setup();
    let err = e.load(dir.path()).unwrap_err();
    assert!(matches!(err, CheckpointError::Corrupt { .. }), "{err}");
    assert!(err.to_string().contains("dqn.safetensors"));
    // Another format version.
    let js = dir.path().join("dqn.json");
    let text = std::fs::read_to_string(&js)
        .unwrap()
        .replacen("\"version\":1", "\"version\":99", 1);
    std::fs::write(&js, text).unwrap();
    assert!(matches!(
        e.load(dir.path()),
        Err(CheckpointError::Version { found: 99, .. })
    ));
    // An env checkpoint for another number of envs.
    let mut wide = MergeVecEnv::new(ScenarioConfig::default(), 8, Par::Seq).unwrap();
    assert!(matches!(
        wide.load(dir.path()),
        Err(CheckpointError::Mismatch(_))
    ));
}
