//! The interface every learner shares (DQN, Double DQN, and later DRQN), and the generic
//! training loop over a `VecEnv`. "Env step" = one transition of one env; every schedule counts
//! env steps.

use crate::env::{EnvBatch, EnvError, VecEnv};

/// A learning agent acting on a batch of environments.
pub trait Learner {
    /// Actions for the `n` observations in `obs` (rows); `explore` turns on the learner's
    /// exploration (ε-greedy for DQN), otherwise greedy.
    fn act(&mut self, obs: &[f32], n: usize, explore: bool, actions: &mut [u8]);
    /// Record one step of each env: the observations acted on, the actions taken, and the
    /// env's outputs (with `final_obs` for the envs whose episode ended).
    fn observe(&mut self, obs: &[f32], actions: &[u8], out: &EnvBatch);
    /// Run the gradient updates due at the current env-step count; the mean loss of the last.
    fn update(&mut self) -> Option<f32>;
    /// Env `env` starts a new episode. Memoryless learners do nothing; recurrent ones reset
    /// that env's hidden state.
    fn episode_start(&mut self, env: usize);
    /// Env steps observed so far.
    fn env_steps(&self) -> u64;
}

/// Progress of a training run, passed to the logger after every vector step.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrainProgress {
    pub env_steps: u64,
    pub episodes: u64,
    /// last update's loss
    pub loss: Option<f32>,
    /// undiscounted returns of the episodes that ended in this vector step
    pub finished_returns: Vec<f32>,
}

/// Train `learner` on `env` until it has observed `steps` env steps.
pub fn train<L: Learner, E: VecEnv>(
    learner: &mut L,
    env: &mut E,
    steps: u64,
    seed: u64,
    mut log: impl FnMut(&TrainProgress),
) -> Result<(), EnvError> {
    let (n, d) = (env.n_envs(), env.obs_dim());
    let mut out = EnvBatch::new(n, d);
    env.reset(seed, &mut out)?;
    let mut obs = out.obs.clone();
    let mut actions = vec![0u8; n];
    let mut progress = TrainProgress::default();
    for i in 0..n {
        learner.episode_start(i);
    }
    while learner.env_steps() < steps {
        learner.act(&obs, n, true, &mut actions);
        env.step(&actions, &mut out)?;
        learner.observe(&obs, &actions, &out);
        progress.loss = learner.update().or(progress.loss);
        progress.finished_returns.clear();
        for i in 0..n {
            if out.has_final_obs[i] {
                progress.episodes += 1;
                progress.finished_returns.push(out.episode_return[i]);
                learner.episode_start(i);
            }
        }
        progress.env_steps = learner.env_steps();
        log(&progress);
        obs.copy_from_slice(&out.obs);
    }
    Ok(())
}
