//! Learners set up for timing one update (criterion's algos/benches/learner.rs and the CLI's
//! `bench update`): replay filled with random transitions of the merge task's shapes (15
//! observations, 7 actions), every further env step making exactly one update due.

use crate::backend::BackendError;
use crate::dqn::{Dqn, DqnConfig};
use crate::drqn::{Drqn, DrqnConfig};
use crate::env::EnvBatch;
use crate::learner::Learner;
use rand::{RngExt, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use std::time::Instant;

pub const OBS: usize = 15;
pub const ACTIONS: usize = 7;

fn random_step(rng: &mut Xoshiro256PlusPlus, out: &mut EnvBatch, end: bool) -> Vec<f32> {
    let obs: Vec<f32> = (0..OBS).map(|_| rng.random_range(-1.0..1.0)).collect();
    out.obs
        .iter_mut()
        .for_each(|x| *x = rng.random_range(-1.0..1.0));
    out.final_obs.copy_from_slice(&out.obs);
    out.reward[0] = if end { 1.0 } else { 0.0 };
    out.terminated[0] = end;
    out.has_final_obs[0] = end;
    obs
}

/// A DQN (with `cfg`'s network, batch and backend) whose replay holds `max(5000, 2·batch)`
/// random transitions; each `observe` after this makes one update due.
pub fn filled_dqn(mut cfg: DqnConfig) -> Result<Dqn, BackendError> {
    let fill = (2 * cfg.batch_size).max(5000);
    cfg.buffer_size = cfg.buffer_size.max(2 * fill);
    cfg.train_start = fill as u64;
    cfg.train_freq = 1;
    let mut dqn = Dqn::new(OBS, ACTIONS, cfg, 0)?;
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
    let mut out = EnvBatch::new(1, OBS);
    for k in 0..fill - 1 {
        let obs = random_step(&mut rng, &mut out, k % 7 == 6);
        dqn.observe(&obs, &[rng.random_range(0..ACTIONS as u8)], &out);
    }
    Ok(dqn)
}

/// A DRQN whose replay holds 400 random 50-step episodes; each `observe` after this makes one
/// update due.
pub fn filled_drqn(mut cfg: DrqnConfig) -> Result<Drqn, BackendError> {
    let fill = 20_000;
    cfg.buffer_size = cfg.buffer_size.max(2 * fill);
    cfg.train_start = fill as u64 + 1;
    cfg.train_freq = 1;
    cfg.replay_ratio = 0.0;
    let mut drqn = Drqn::new(OBS, ACTIONS, cfg, 0)?;
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
    let mut out = EnvBatch::new(1, OBS);
    for k in 0..fill {
        let obs = random_step(&mut rng, &mut out, k % 50 == 49);
        drqn.observe(&obs, &[rng.random_range(0..ACTIONS as u8)], &out);
        drqn.update()
            .expect("random transitions of bounded values give a finite loss");
    }
    Ok(drqn)
}

/// One env step of a random transition followed by the update it makes due.
pub fn one_update<L: Learner>(l: &mut L, out: &EnvBatch, obs: &[f32]) -> Option<f32> {
    l.observe(obs, &[3], out);
    l.update()
        .expect("random transitions of bounded values give a finite loss")
}

/// Wall time of `n` updates after `warmup` untimed ones, seconds each, sorted.
pub fn time_updates<L: Learner>(l: &mut L, warmup: usize, n: usize) -> Vec<f64> {
    let mut out = EnvBatch::new(1, OBS);
    out.obs.fill(0.1);
    let obs = vec![0.1f32; OBS];
    for _ in 0..warmup {
        assert!(one_update(l, &out, &obs).is_some(), "an update was due");
    }
    let mut times: Vec<f64> = (0..n)
        .map(|_| {
            let t0 = Instant::now();
            let loss = one_update(l, &out, &obs);
            let dt = t0.elapsed().as_secs_f64();
            assert!(loss.is_some(), "an update was due");
            dt
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_timed_step_is_one_update() {
        let mut dqn = filled_dqn(DqnConfig {
            batch_size: 8,
            ..DqnConfig::default()
        })
        .unwrap();
        let before = dqn.metrics().updates;
        let t = time_updates(&mut dqn, 2, 5);
        assert_eq!(t.len(), 5);
        assert_eq!(dqn.metrics().updates, before + 7);
        let mut drqn = filled_drqn(DrqnConfig {
            batch_size: 4,
            trace_length: 4,
            ..DrqnConfig::default()
        })
        .unwrap();
        let before = drqn.metrics().updates;
        time_updates(&mut drqn, 1, 3);
        assert_eq!(drqn.metrics().updates, before + 4);
    }
}
