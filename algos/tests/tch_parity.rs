//! Parity of the libtorch backend with the native one (feature `tch`): the same weights give
//! the same Q-values, one Adam step moves them the same way, checkpoints cross over, and a
//! short seeded training gives the same greedy policy (docs/architecture.md, "Q-network
//! backends"). Run with `cargo test -p coopmerge-algos --features tch` after sourcing
//! `.libtorch.env` (scripts/setup-libtorch.sh).
#![cfg(feature = "tch")]
#![allow(clippy::needless_range_loop)]

use coopmerge_algos::backend::{
    AdamConfig, BackendConfig, BackendKind, MlpPair, RecurrentPair, Which,
};
use coopmerge_algos::dqn::{Dqn, DqnConfig};
use coopmerge_algos::drqn::{Drqn, DrqnConfig};
use coopmerge_algos::env::{EnvBatch, VecEnv};
use coopmerge_algos::learner::{train, Learner};
use coopmerge_algos::lstm::{RecurrentQNet, RecurrentShape};
use coopmerge_algos::qnet::{QNet, QNetConfig};
use coopmerge_algos::testenv::{Chain, Cue};
use rand::{RngExt, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

const TOL: f32 = 1e-5;

fn tch() -> BackendConfig {
    BackendConfig {
        kind: BackendKind::Tch,
        ..BackendConfig::default()
    }
}

fn native() -> BackendConfig {
    BackendConfig::default()
}

fn close(what: &str, a: &[f32], b: &[f32], tol: f32) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    let worst = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    assert!(
        worst <= tol,
        "{what}: largest difference {worst:e} > {tol:e}"
    );
}

fn uniform(rng: &mut Xoshiro256PlusPlus, n: usize, a: f32) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-a..a)).collect()
}

fn adam() -> AdamConfig {
    (&QNetConfig {
        learning_rate: 1e-3,
        ..QNetConfig::default()
    })
        .into()
}

/// Both backends from the same `QNet`.
fn mlp_pairs(sizes: &[usize], seed: u64) -> (MlpPair, MlpPair, Xoshiro256PlusPlus) {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let net = QNet::new(sizes, &mut rng);
    let n = MlpPair::new(net.clone(), adam(), &native()).unwrap();
    let t = MlpPair::new(net, adam(), &tch()).unwrap();
    (n, t, rng)
}

#[test]
fn mlp_q_values_agree() {
    for sizes in [vec![15, 64, 32, 7], vec![15, 256, 256, 7]] {
        let (mut n, mut t, mut rng) = mlp_pairs(&sizes, 1);
        for b in [1, 32, 257] {
            let x = uniform(&mut rng, b * 15, 1.5);
            let qn = n.forward(Which::Online, &x, b).to_vec();
            let qt = t.forward(Which::Online, &x, b).to_vec();
            close(&format!("{sizes:?} b={b}"), &qn, &qt, TOL);
            close("target", &qn, t.forward(Which::Target, &x, b), TOL);
        }
    }
}

/// One update on both: the same derivative of a Huber loss with respect to Q.
fn mlp_update(p: &mut MlpPair, x: &[f32], b: usize, d: &[f32], clip: Option<f32>) -> Vec<f32> {
    let q = p.forward_train(x, b).to_vec();
    let d_q: Vec<f32> = q
        .iter()
        .zip(d)
        .map(|(q, y)| (q - y).clamp(-1.0, 1.0) / b as f32)
        .collect();
    p.backward(&d_q, b);
    let g = p.grad();
    p.step(clip);
    g
}

#[test]
fn one_adam_step_moves_the_mlp_the_same_way() {
    for clip in [None, Some(0.05)] {
        let (mut n, mut t, mut rng) = mlp_pairs(&[15, 64, 32, 7], 2);
        let b = 32;
        let x = uniform(&mut rng, b * 15, 1.0);
        let y = uniform(&mut rng, b * 7, 2.0);
        let gn = mlp_update(&mut n, &x, b, &y, clip);
        let gt = mlp_update(&mut t, &x, b, &y, clip);
        close("gradient", &gn, &gt, TOL);
        let (sn, st) = (n.state(), t.state());
        assert_eq!((sn.adam_t, st.adam_t), (1, 1));
        close("parameters after one step", &sn.online, &st.online, TOL);
        close("first moments", &sn.adam_m, &st.adam_m, TOL);
        // A second step, from the moments of the first, and a target copy.
        mlp_update(&mut n, &x, b, &y, clip);
        mlp_update(&mut t, &x, b, &y, clip);
        n.sync_target();
        t.sync_target();
        close("after two steps", &n.state().target, &t.state().target, TOL);
    }
}

fn recurrent_pairs(shape: &RecurrentShape, seed: u64) -> (RecurrentPair, RecurrentPair) {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let net = RecurrentQNet::new(shape, &mut rng);
    (
        RecurrentPair::new(net.clone(), adam(), &native()).unwrap(),
        RecurrentPair::new(net, adam(), &tch()).unwrap(),
    )
}

#[test]
fn lstm_unrolls_agree_with_and_without_burn_in_padding() {
    let shape = RecurrentShape::default();
    let (mut n, mut t) = recurrent_pairs(&shape, 3);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(4);
    let (steps, b, h) = (12, 5, shape.hidden);
    let x = uniform(&mut rng, steps * b * 15, 1.5);
    let h0 = uniform(&mut rng, b * h, 0.5);
    let c0 = uniform(&mut rng, b * h, 0.5);
    let un = n.forward(Which::Online, &x, steps, b, &h0, &c0);
    let (qn, hn, cn) = (un.q.to_vec(), un.h.to_vec(), un.c.to_vec());
    let ut = t.forward(Which::Online, &x, steps, b, &h0, &c0);
    close("Q over 12 steps", &qn, ut.q, TOL);
    close("final h", &hn, ut.h, TOL);
    close("final c", &cn, ut.c, TOL);
    let starts = [0, 3, 12, 1, 7];
    let wn = n.warm(Which::Target, &x, steps, b, &starts, &h0, &c0);
    let (hn, cn) = (wn.h.to_vec(), wn.c.to_vec());
    let wt = t.warm(Which::Target, &x, steps, b, &starts, &h0, &c0);
    close("warmed h", &hn, wt.h, TOL);
    close("warmed c", &cn, wt.c, TOL);
    // Row 2 starts after the last step: its state is the initial one, exactly.
    assert_eq!(&wt.h[2 * h..3 * h], &h0[2 * h..3 * h]);
}

#[test]
fn one_adam_step_moves_the_lstm_the_same_way() {
    let shape = RecurrentShape::default();
    let (mut n, mut t) = recurrent_pairs(&shape, 5);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(6);
    let (steps, b, h) = (8, 32, shape.hidden);
    let x = uniform(&mut rng, steps * b * 15, 1.0);
    let y = uniform(&mut rng, steps * b * 7, 1.0);
    let mask: Vec<f32> = (0..steps * b).map(|i| (i % 5 != 0) as u8 as f32).collect();
    let z = vec![0.0; b * h];
    let update = |p: &mut RecurrentPair| {
        let (q, _) = p.forward_train(&x, steps, b, (&z, &z), (&z, &z), 1);
        // The masked sequence loss: Σ mask·Huber(Q − y) / (B·T).
        let norm = 1.0 / (b * steps) as f32;
        let d_q: Vec<f32> = q
            .iter()
            .zip(&y)
            .enumerate()
            .map(|(k, (q, y))| mask[k / 7] * (q - y).clamp(-1.0, 1.0) * norm)
            .collect();
        p.backward(&d_q, steps, 1);
        let g = p.grad();
        p.step(None);
        g
    };
    let (gn, gt) = (update(&mut n), update(&mut t));
    close("BPTT gradient", &gn, &gt, TOL);
    close(
        "parameters after one step",
        &n.state().online,
        &t.state().online,
        TOL,
    );
}

#[test]
fn a_checkpoint_written_by_tch_loads_into_native() {
    let dir = tempfile::tempdir().unwrap();
    let mut env = Chain::new(2, 6, 20);
    let cfg = |backend| DqnConfig {
        net: QNetConfig {
            sizes: vec![6, 16, 2],
            ..QNetConfig::default()
        },
        train_start: 50,
        buffer_size: 1000,
        backend,
        ..DqnConfig::default()
    };
    let mut a = Dqn::new(6, 2, cfg(tch()), 3).unwrap();
    train(&mut a, &mut env, 400, 0, |_| {}).unwrap();
    a.save(dir.path(), true).unwrap();
    let mut b = Dqn::new(6, 2, cfg(native()), 99).unwrap();
    b.load(dir.path()).unwrap();
    assert_eq!(a.online().params, b.online().params);
    assert_eq!(a.target().params, b.target().params);
}

fn greedy_chain(dqn: &mut Dqn) -> Vec<u8> {
    (0..8)
        .map(|cell| {
            let mut obs = vec![0.0f32; 8];
            obs[cell] = 1.0;
            let mut a = [9u8];
            dqn.act(&obs, 1, false, &mut a);
            a[0]
        })
        .collect()
}

#[test]
fn seeded_dqn_training_gives_the_same_greedy_policy_on_both_backends() {
    let run = |backend: BackendConfig| {
        let mut env = Chain::new(4, 8, 30);
        let cfg = DqnConfig {
            net: QNetConfig {
                sizes: vec![8, 32, 2],
                learning_rate: 1e-3,
                ..QNetConfig::default()
            },
            max_steps: 12_000,
            buffer_size: 10_000,
            train_start: 500,
            train_freq: 1,
            target_update: 200,
            double_q: true,
            backend,
            ..DqnConfig::default()
        };
        let mut dqn = Dqn::new(env.obs_dim(), env.n_actions(), cfg, 7).unwrap();
        train(&mut dqn, &mut env, 12_000, 0, |_| {}).unwrap();
        greedy_chain(&mut dqn)
    };
    let (pn, pt) = (run(native()), run(tch()));
    assert_eq!(pn, pt);
    // Both learned the task: right from every interior cell.
    assert!(pn[1..7].iter().all(|&a| a == 1), "{pn:?}");
}

/// The greedy answers (the last action of each episode, the only one that is rewarded) over a
/// fixed set of cue episodes, and the mean return.
fn greedy_cue<L: Learner>(l: &mut L) -> (Vec<u8>, f32) {
    let mut env = Cue::new(4, 3);
    let mut out = EnvBatch::new(4, env.obs_dim());
    env.reset(2024, &mut out).unwrap();
    for i in 0..4 {
        l.episode_start(i);
    }
    let (mut seen, mut ret, mut done) = (Vec::new(), 0.0, 0);
    let mut actions = [0u8; 4];
    while done < 100 {
        let obs = out.obs.clone();
        l.act(&obs, 4, false, &mut actions);
        env.step(&actions, &mut out).unwrap();
        for i in 0..4 {
            if out.has_final_obs[i] {
                seen.push(actions[i]);
                ret += out.episode_return[i];
                done += 1;
                l.episode_start(i);
            }
        }
    }
    (seen, ret / done as f32)
}

#[test]
fn seeded_drqn_training_gives_the_same_greedy_policy_on_both_backends() {
    let run = |backend: BackendConfig| {
        let steps = 16_000;
        let mut env = Cue::new(4, 3);
        let cfg = DrqnConfig {
            net: RecurrentShape {
                hidden: 16,
                dense: vec![16],
                ..RecurrentShape::default()
            },
            learning_rate: 3e-3,
            max_steps: steps,
            buffer_size: 20_000,
            train_start: 500,
            train_freq: 4,
            replay_ratio: 0.0,
            max_grad_norm: 0.0,
            target_update: 500,
            batch_size: 16,
            trace_length: 8,
            eps_fraction: 0.3,
            eps_end: 0.02,
            backend,
            ..DrqnConfig::default()
        };
        let mut l = Drqn::new(env.obs_dim(), env.n_actions(), cfg, 1).unwrap();
        train(&mut l, &mut env, steps, 7, |_| {}).unwrap();
        greedy_cue(&mut l)
    };
    let ((an, rn), (at, rt)) = (run(native()), run(tch()));
    assert!(rn > 0.9 && rt > 0.9, "greedy returns {rn}, {rt}");
    // The waiting steps' actions are unrewarded, so the two nets may differ there (the fused
    // libtorch LSTM rounds differently, and 16 000 steps of training amplify it); the answers
    // are the policy.
    assert_eq!(an, at);
}
