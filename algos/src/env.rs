//! The environment interface learners train on: a batch of environments stepped together with
//! Gymnasium semantics and same-step autoreset (an ending env's last observation goes to
//! `final_obs`, its `obs` row already holds the next episode's first observation). Actions are
//! 0-based here; an environment maps them to its own numbering.

/// Errors of an environment, whatever it is.
pub type EnvError = Box<dyn std::error::Error + Send + Sync>;

/// Per-step outputs of `n` envs, as columns; rows of `obs` / `final_obs` have `obs_dim` values.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EnvBatch {
    pub obs: Vec<f32>,
    pub reward: Vec<f32>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    pub final_obs: Vec<f32>,
    pub has_final_obs: Vec<bool>,
    pub episode_return: Vec<f32>,
    pub episode_length: Vec<u32>,
}

impl EnvBatch {
    pub fn new(n: usize, obs_dim: usize) -> Self {
        EnvBatch {
            obs: vec![0.0; n * obs_dim],
            reward: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            final_obs: vec![0.0; n * obs_dim],
            has_final_obs: vec![false; n],
            episode_return: vec![0.0; n],
            episode_length: vec![0; n],
        }
    }
}

/// A vectorized environment with same-step autoreset.
pub trait VecEnv {
    fn n_envs(&self) -> usize;
    fn obs_dim(&self) -> usize;
    fn n_actions(&self) -> usize;
    /// Re-seed every env and start new episodes; first observations go to `out.obs`.
    fn reset(&mut self, seed: u64, out: &mut EnvBatch) -> Result<(), EnvError>;
    /// One step of every env with `actions[i]` in `0..n_actions()`.
    fn step(&mut self, actions: &[u8], out: &mut EnvBatch) -> Result<(), EnvError>;
    /// The current observation of every env into `out.obs`, without stepping (to continue a
    /// restored run).
    fn current_obs(&self, out: &mut EnvBatch);
}
