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
    /// A non-finite loss or gradient stops the run with an error rather than corrupting it.
    fn update(&mut self) -> Result<Option<f32>, LearnerError>;
    /// Env `env` starts a new episode. Memoryless learners do nothing; recurrent ones reset
    /// that env's hidden state.
    fn episode_start(&mut self, env: usize);
    /// Env steps observed so far.
    fn env_steps(&self) -> u64;
    /// Current training statistics.
    fn metrics(&self) -> LearnerMetrics;
    /// Write everything needed to continue exactly into `dir` (`with_replay`: the replay too).
    fn save(
        &self,
        dir: &std::path::Path,
        with_replay: bool,
    ) -> Result<(), crate::checkpoint::CheckpointError>;
    /// Restore what `save` wrote, into a learner built with the same settings.
    fn load(&mut self, dir: &std::path::Path) -> Result<(), crate::checkpoint::CheckpointError>;
}

/// Why a learner cannot go on.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LearnerError {
    #[error(
        "the learner diverged: non-finite {what} at env step {env_steps} (after {updates} \
         gradient steps); lower the learning rate or clip the gradient, and resume from the \
         last checkpoint"
    )]
    NonFinite {
        what: &'static str,
        env_steps: u64,
        updates: u64,
    },
}

impl LearnerError {
    /// `loss` if it is finite, else the error of a TD loss gone non-finite.
    pub fn check_loss(loss: f32, env_steps: u64, updates: u64) -> Result<f32, LearnerError> {
        if loss.is_finite() {
            Ok(loss)
        } else {
            Err(LearnerError::NonFinite {
                what: "TD loss",
                env_steps,
                updates,
            })
        }
    }
}

/// Statistics a learner reports (CleanRL-style names in the metrics file).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LearnerMetrics {
    /// rollout/exploration_rate
    pub exploration_rate: f64,
    /// gradient steps so far
    pub updates: u64,
    /// losses/td_loss of the last update
    pub td_loss: Option<f32>,
    /// losses/q_values: mean Q of the taken actions in the last update
    pub q_values: Option<f32>,
}

/// Progress of a training run.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainProgress {
    pub env_steps: u64,
    pub episodes: u64,
    /// last update's loss
    pub loss: Option<f32>,
    /// undiscounted returns of the episodes that ended in the last vector step
    pub finished_returns: Vec<f32>,
}

/// The training loop's own state between vector steps, so a caller can drive it, checkpoint
/// between steps and continue later.
pub struct Trainer {
    out: EnvBatch,
    obs: Vec<f32>,
    actions: Vec<u8>,
    pub progress: TrainProgress,
}

impl Trainer {
    /// Reset the envs with `seed` and start fresh episodes.
    pub fn start<L: Learner, E: VecEnv>(
        learner: &mut L,
        env: &mut E,
        seed: u64,
    ) -> Result<Self, EnvError> {
        let (n, d) = (env.n_envs(), env.obs_dim());
        let mut out = EnvBatch::new(n, d);
        env.reset(seed, &mut out)?;
        for i in 0..n {
            learner.episode_start(i);
        }
        Ok(Trainer {
            obs: out.obs.clone(),
            out,
            actions: vec![0; n],
            progress: TrainProgress::default(),
        })
    }

    /// Continue from the envs' current state (after restoring a checkpoint of both).
    pub fn resume<E: VecEnv>(env: &E, progress: TrainProgress) -> Self {
        let (n, d) = (env.n_envs(), env.obs_dim());
        let mut out = EnvBatch::new(n, d);
        env.current_obs(&mut out);
        Trainer {
            obs: out.obs.clone(),
            out,
            actions: vec![0; n],
            progress,
        }
    }

    /// One vector step: act, step, store, learn.
    pub fn step<L: Learner, E: VecEnv>(
        &mut self,
        learner: &mut L,
        env: &mut E,
    ) -> Result<&TrainProgress, EnvError> {
        let n = self.actions.len();
        learner.act(&self.obs, n, true, &mut self.actions);
        env.step(&self.actions, &mut self.out)?;
        learner.observe(&self.obs, &self.actions, &self.out);
        self.progress.loss = learner.update()?.or(self.progress.loss);
        self.progress.finished_returns.clear();
        for i in 0..n {
            if self.out.has_final_obs[i] {
                self.progress.episodes += 1;
                self.progress
                    .finished_returns
                    .push(self.out.episode_return[i]);
                learner.episode_start(i);
            }
        }
        self.progress.env_steps = learner.env_steps();
        self.obs.copy_from_slice(&self.out.obs);
        Ok(&self.progress)
    }
}

/// Train `learner` on `env` until it has observed `steps` env steps.
pub fn train<L: Learner, E: VecEnv>(
    learner: &mut L,
    env: &mut E,
    steps: u64,
    seed: u64,
    mut log: impl FnMut(&TrainProgress),
) -> Result<(), EnvError> {
    let mut trainer = Trainer::start(learner, env, seed)?;
    while learner.env_steps() < steps {
        log(trainer.step(learner, env)?);
    }
    Ok(())
}
