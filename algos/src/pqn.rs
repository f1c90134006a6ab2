//! PQN, parallel Q-learning (Gallici et al. 2024, "Simplifying Deep Temporal Difference
//! Learning"; CleanRL's `pqn.py` is the public reference for its details), read top to bottom:
//! ε-greedy acting on every environment at once, a rollout of `num_steps` vector steps, Q(λ)
//! targets computed backwards over it, then `epochs` × `minibatches` gradient steps on the
//! rollout with no replay and no target network; the LayerNorm after every hidden layer
//! (`lnmlp`) is what keeps that stable. Adam or RAdam, global grad-norm clipping, a linear ε and
//! an optional linear learning-rate decay.
//!
//! Parallelism: the batched forward (acting) and each minibatch's gradient run on shards of
//! `SHARD_ROWS` rows whose results are combined in shard order, so the bits do not depend on the
//! thread count; the threads only decide who computes which shard. Acting's shards go to the
//! calling thread and a rayon pool (in `train`, the env's step helpers: `share_acting_pool`);
//! the update's go to a `team::Team` kept for it, whose helpers wait for the next minibatch
//! spinning, since a minibatch's shard is less work than rayon's hand-over of it costs.

use crate::argmax::epsilon_greedy;
use crate::checkpoint::{
    read_json, read_safetensors, take, to_safetensors, write_atomic, CheckpointError, Tensors,
    FORMAT_VERSION,
};
use crate::dqn::Exploration;
use crate::env::EnvBatch;
use crate::learner::{Learner, LearnerError, LearnerMetrics};
use crate::lnmlp::{LnMlp, Workspace};
use crate::lstm::{load8, store8};
use crate::team::{self, Team};
use rand::{RngExt, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use std::path::Path;
use std::sync::Arc;

/// Rows per shard of a batched forward or gradient: fixed, so that results do not depend on
/// the thread count (a shard is the unit of work a thread takes).
pub const SHARD_ROWS: usize = 64;

/// The optimiser of the Q-network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Optimizer {
    /// Adam (Kingma and Ba 2015)
    Adam,
    /// Rectified Adam (Liu et al. 2020), CleanRL's choice for PQN: Adam whose early steps, while
    /// the second-moment estimate is unreliable, are plain momentum steps
    Radam,
}

/// PQN settings. `Default` is the setting measured to train merge-v0 fastest to the issue's
/// quality targets (docs/results.md, "PQN"); CleanRL's values where it did not matter.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PqnConfig {
    /// widths of the hidden layers
    pub hidden: Vec<usize>,
    /// LayerNorm after every hidden layer (PQN's; off only for ablations)
    pub layer_norm: bool,
    /// vector steps per rollout (each gives one transition per env)
    pub num_steps: usize,
    /// passes over each rollout
    pub epochs: usize,
    /// minibatches per pass; must divide envs × num_steps
    pub minibatches: usize,
    pub gamma: f32,
    /// λ of the Q(λ) targets, in [0, 1] (0: one-step Q-learning, 1: Monte-Carlo returns to
    /// the rollout's end)
    pub lambda: f32,
    /// optimiser step size
    pub learning_rate: f32,
    /// decay the step size linearly to 0 over the run
    pub anneal_lr: bool,
    pub optimizer: Optimizer,
    pub beta1: f32,
    pub beta2: f32,
    pub epsilon: f32,
    /// clip the gradient to this global L2 norm (0: no clipping)
    pub max_grad_norm: f32,
    /// ε at the end of its linear decay
    pub eps_end: f64,
    /// fraction of the run over which ε decays from 1 to `eps_end`
    pub eps_fraction: f64,
    /// env steps of the run (set from `train.steps`; the ε and learning-rate schedules)
    pub max_steps: u64,
    /// recurrent PQN: the LSTM's width
    pub lstm_hidden: usize,
    /// recurrent PQN: the widths of the ReLU layers between the LSTM and the output
    pub lstm_dense: Vec<usize>,
}

impl Default for PqnConfig {
    fn default() -> Self {
        PqnConfig {
            hidden: vec![64, 32],
            layer_norm: true,
            num_steps: 32,
            epochs: 4,
            minibatches: 64,
            gamma: 0.95,
            lambda: 0.65,
            learning_rate: 1e-3,
            anneal_lr: true,
            optimizer: Optimizer::Radam,
            beta1: 0.9,
            beta2: 0.999,
            epsilon: 1e-8,
            max_grad_norm: 10.0,
            eps_end: 0.01,
            eps_fraction: 0.5,
            max_steps: 3_000_000,
            lstm_hidden: 64,
            lstm_dense: vec![32],
        }
    }
}

/// A setting PQN cannot run with, named.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PqnConfigError {
    #[error("pqn: {0} must be at least 1")]
    Zero(&'static str),
    #[error("pqn.lambda = {0} is outside [0, 1]")]
    Lambda(f32),
    #[error("pqn.gamma = {0} is outside [0, 1]")]
    Gamma(f32),
    #[error(
        "pqn.minibatches = {minibatches} does not divide the rollout of {envs} envs x \
         {num_steps} steps = {} transitions", envs * num_steps
    )]
    Minibatches {
        minibatches: usize,
        envs: usize,
        num_steps: usize,
    },
    #[error(
        "pqn.minibatches = {minibatches} does not divide the {envs} envs (recurrent PQN's \
         minibatches are groups of whole env sequences)"
    )]
    MinibatchesOfEnvs { minibatches: usize, envs: usize },
    #[error("pqn.{name} = {value} must be {expected}")]
    Value {
        name: &'static str,
        value: f64,
        expected: &'static str,
    },
}

impl PqnConfig {
    /// Check the settings for a recurrent PQN run on `envs` environments.
    pub fn validate_recurrent(&self, envs: usize) -> Result<(), PqnConfigError> {
        // Before `validate`, whose rollout-size rule this one implies and names less well.
        if self.minibatches > 0 && envs % self.minibatches != 0 {
            return Err(PqnConfigError::MinibatchesOfEnvs {
                minibatches: self.minibatches,
                envs,
            });
        }
        self.validate(envs)?;
        if self.lstm_hidden == 0 || self.lstm_dense.contains(&0) {
            return Err(PqnConfigError::Zero(
                "lstm_hidden and every lstm_dense width",
            ));
        }
        Ok(())
    }

    /// Check the settings for a run on `envs` environments.
    pub fn validate(&self, envs: usize) -> Result<(), PqnConfigError> {
        for (name, v) in [
            ("envs", envs),
            ("num_steps", self.num_steps),
            ("epochs", self.epochs),
            ("minibatches", self.minibatches),
        ] {
            if v == 0 {
                return Err(PqnConfigError::Zero(name));
            }
        }
        if self.hidden.contains(&0) {
            return Err(PqnConfigError::Zero("every hidden width"));
        }
        if !(0.0..=1.0).contains(&self.lambda) {
            return Err(PqnConfigError::Lambda(self.lambda));
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return Err(PqnConfigError::Gamma(self.gamma));
        }
        if (envs * self.num_steps) % self.minibatches != 0 {
            return Err(PqnConfigError::Minibatches {
                minibatches: self.minibatches,
                envs,
                num_steps: self.num_steps,
            });
        }
        let value = |name, value: f64, expected| PqnConfigError::Value {
            name,
            value,
            expected,
        };
        let lr = self.learning_rate as f64;
        if !(lr.is_finite() && lr > 0.0) {
            return Err(value("learning_rate", lr, "positive"));
        }
        for (name, b) in [("beta1", self.beta1), ("beta2", self.beta2)] {
            if !(0.0..1.0).contains(&b) {
                return Err(value(name, b as f64, "in [0, 1)"));
            }
        }
        if !(self.epsilon > 0.0 && self.epsilon.is_finite()) {
            return Err(value("epsilon", self.epsilon as f64, "positive"));
        }
        if !(self.max_grad_norm >= 0.0 && self.max_grad_norm.is_finite()) {
            return Err(value(
                "max_grad_norm",
                self.max_grad_norm as f64,
                "0 or positive",
            ));
        }
        if !(0.0..=1.0).contains(&self.eps_end) {
            return Err(value("eps_end", self.eps_end, "in [0, 1]"));
        }
        if !(self.eps_fraction > 0.0 && self.eps_fraction <= 1.0) {
            return Err(value("eps_fraction", self.eps_fraction, "in (0, 1]"));
        }
        Ok(())
    }
}

/// One rollout, [step x env] in every column (recurrent PQN keeps the same columns).
#[derive(Debug, Clone)]
pub(crate) struct Rollout {
    pub(crate) obs: Vec<f32>,
    pub(crate) action: Vec<u8>,
    pub(crate) reward: Vec<f32>,
    pub(crate) terminated: Vec<bool>,
    /// ended by the time limit (or any end that is not a termination): bootstrap from
    /// `truncation_value`, never from the next episode
    pub(crate) truncated: Vec<bool>,
    /// max_a Q(o_t, a) of the observation acted on, from the acting network
    pub(crate) max_q: Vec<f32>,
    /// max_a Q(final o) of a truncated step
    pub(crate) truncation_value: Vec<f32>,
    /// max_a Q of the observation after the rollout's last step, per env
    pub(crate) last_value: Vec<f32>,
    /// the Q(λ) targets
    pub(crate) target: Vec<f32>,
    /// steps filled
    pub(crate) len: usize,
}

impl Rollout {
    pub(crate) fn new(steps: usize, n_envs: usize, obs_dim: usize) -> Self {
        let cells = steps * n_envs;
        Rollout {
            obs: vec![0.0; cells * obs_dim],
            action: vec![0; cells],
            reward: vec![0.0; cells],
            terminated: vec![false; cells],
            truncated: vec![false; cells],
            max_q: vec![0.0; cells],
            truncation_value: vec![0.0; cells],
            last_value: vec![0.0; n_envs],
            target: vec![0.0; cells],
            len: 0,
        }
    }

    /// Store step `len` of `n` envs (its observations, actions and the env's outputs), with
    /// the acting network's max Q of each observation; the rows of truncated envs go to
    /// `truncated_rows` (their final observations, to bootstrap from) and their env indices to
    /// `truncated_envs`.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn push(
        &mut self,
        n: usize,
        d: usize,
        obs: &[f32],
        actions: &[u8],
        out: &EnvBatch,
        max_q: &[f32],
        truncated_rows: &mut [f32],
        truncated_envs: &mut Vec<usize>,
    ) {
        let base = self.len * n;
        self.obs[base * d..(base + n) * d].copy_from_slice(&obs[..n * d]);
        self.action[base..base + n].copy_from_slice(&actions[..n]);
        self.reward[base..base + n].copy_from_slice(&out.reward[..n]);
        self.max_q[base..base + n].copy_from_slice(&max_q[..n]);
        truncated_envs.clear();
        for e in 0..n {
            // Gymnasium never sets both; a termination wins if an env does.
            let term = out.terminated[e];
            let trunc = out.truncated[e] && !term;
            self.terminated[base + e] = term;
            self.truncated[base + e] = trunc;
            self.truncation_value[base + e] = 0.0;
            if trunc {
                let k = truncated_envs.len();
                truncated_rows[k * d..(k + 1) * d]
                    .copy_from_slice(&out.final_obs[e * d..(e + 1) * d]);
                truncated_envs.push(e);
            }
        }
        self.len += 1;
    }

    /// Q(λ) targets of `n` envs, backwards over the rollout for each env:
    /// G_t = r_t                                                 if step t terminated,
    /// G_t = r_t + γ·max_a Q(final o_t, a)                       if it was truncated,
    /// G_t = r_t + γ·max_a Q(o_{t+1}, a)                         at the rollout's last step,
    /// G_t = r_t + γ·((1 − λ)·max_a Q(o_{t+1}, a) + λ·G_{t+1})   otherwise,
    /// with the Q-values of the network that acted (no target network).
    pub(crate) fn compute_targets(&mut self, n: usize, gamma: f32, lambda: f32) {
        let steps = self.len;
        for e in 0..n {
            let mut next = 0.0f32;
            for t in (0..steps).rev() {
                let s = t * n + e;
                let g = if self.terminated[s] {
                    self.reward[s]
                } else if self.truncated[s] {
                    self.reward[s] + gamma * self.truncation_value[s]
                } else if t + 1 == steps {
                    self.reward[s] + gamma * self.last_value[e]
                } else {
                    let v = self.max_q[s + n];
                    self.reward[s] + gamma * ((1.0 - lambda) * v + lambda * next)
                };
                self.target[s] = g;
                next = g;
            }
        }
    }

    /// The filled steps into `t` (tensors) and the returned columns (for JSON).
    pub(crate) fn save(&self, n: usize, d: usize, t: &mut Tensors) -> RolloutMeta {
        let cells = self.len * n;
        t.insert(
            "rollout_obs".into(),
            (vec![cells, d], self.obs[..cells * d].to_vec()),
        );
        for (name, col) in [
            ("rollout_reward", &self.reward),
            ("rollout_max_q", &self.max_q),
            ("rollout_truncation_value", &self.truncation_value),
        ] {
            t.insert(name.into(), (vec![cells], col[..cells].to_vec()));
        }
        RolloutMeta {
            rollout_len: self.len,
            action: self.action[..cells].to_vec(),
            terminated: self.terminated[..cells].to_vec(),
            truncated: self.truncated[..cells].to_vec(),
        }
    }

    /// Restore what `save` wrote, checked against this rollout's shape.
    pub(crate) fn load(
        &mut self,
        n: usize,
        d: usize,
        n_actions: usize,
        meta: RolloutMeta,
        t: &mut Tensors,
    ) -> Result<(), CheckpointError> {
        let cells = meta.rollout_len * n;
        if cells > self.action.len()
            || [
                meta.action.len(),
                meta.terminated.len(),
                meta.truncated.len(),
            ] != [cells; 3]
        {
            return Err(CheckpointError::Mismatch(format!(
                "a rollout of {} steps of {n} envs does not fit this run's ({} steps)",
                meta.rollout_len,
                self.action.len() / n
            )));
        }
        if meta.action.iter().any(|&a| a as usize >= n_actions) {
            return Err(CheckpointError::Mismatch(format!(
                "a stored action outside 0..{n_actions}"
            )));
        }
        let obs = take(t, "rollout_obs", &[cells, d])?;
        let reward = take(t, "rollout_reward", &[cells])?;
        let max_q = take(t, "rollout_max_q", &[cells])?;
        let tv = take(t, "rollout_truncation_value", &[cells])?;
        self.obs[..cells * d].copy_from_slice(&obs);
        self.reward[..cells].copy_from_slice(&reward);
        self.max_q[..cells].copy_from_slice(&max_q);
        self.truncation_value[..cells].copy_from_slice(&tv);
        self.action[..cells].copy_from_slice(&meta.action);
        self.terminated[..cells].copy_from_slice(&meta.terminated);
        self.truncated[..cells].copy_from_slice(&meta.truncated);
        self.len = meta.rollout_len;
        Ok(())
    }
}

/// The rollout columns a checkpoint keeps in JSON.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub(crate) struct RolloutMeta {
    pub(crate) rollout_len: usize,
    pub(crate) action: Vec<u8>,
    pub(crate) terminated: Vec<bool>,
    pub(crate) truncated: Vec<bool>,
}

/// The optimiser's state: first and second moments and the step count.
#[derive(Debug, Clone)]
pub(crate) struct OptimizerState {
    pub(crate) m: Vec<f32>,
    pub(crate) v: Vec<f32>,
    pub(crate) t: u64,
}

impl OptimizerState {
    pub(crate) fn new(n: usize) -> Self {
        OptimizerState {
            m: vec![0.0; n],
            v: vec![0.0; n],
            t: 0,
        }
    }

    /// Adam (PyTorch's `optim.Adam`), or RAdam as PyTorch's `optim.RAdam` computes it: with
    /// ρ∞ = 2/(1 − β₂) − 1 and ρ_t = ρ∞ − 2tβ₂ᵗ/(1 − β₂ᵗ), the rectified adaptive step
    /// lr·r_t·m̂·√(1 − β₂ᵗ)/(√v + ε) when ρ_t > 5, else the bias-corrected momentum lr·m̂.
    pub(crate) fn step(&mut self, cfg: &PqnConfig, lr: f32, params: &mut [f32], grad: &[f32]) {
        let rule = self.next_rule(cfg, lr);
        rule.apply(params, grad, 1.0, &mut self.m, &mut self.v);
    }

    /// Count the step and return its coefficients (`step` is this, then `StepRule::apply` on
    /// every parameter; the update of a team applies it in ranges, one per member).
    pub(crate) fn next_rule(&mut self, cfg: &PqnConfig, lr: f32) -> StepRule {
        self.t += 1;
        let t = self.t.min(i32::MAX as u64) as i32;
        let (b1, b2) = (cfg.beta1, cfg.beta2);
        let c1 = 1.0 - (b1 as f64).powi(t);
        let c2 = 1.0 - (b2 as f64).powi(t);
        let lr = lr as f64;
        // The coefficients in f64 once; per parameter, one update of each moment and one step.
        let rule = match cfg.optimizer {
            Optimizer::Adam => Rule::Adam {
                step: (lr / c1) as f32,
                sqrt_c2: c2.sqrt() as f32,
            },
            Optimizer::Radam => {
                let rho_inf = 2.0 / (1.0 - b2 as f64) - 1.0;
                let rho_t = rho_inf - 2.0 * t as f64 * (b2 as f64).powi(t) / c2;
                if rho_t > 5.0 {
                    let rect = ((rho_t - 4.0) * (rho_t - 2.0) * rho_inf
                        / ((rho_inf - 4.0) * (rho_inf - 2.0) * rho_t))
                        .sqrt();
                    Rule::Rectified {
                        step: (lr / c1 * rect * c2.sqrt()) as f32,
                    }
                } else {
                    Rule::Momentum {
                        step: (lr / c1) as f32,
                    }
                }
            }
        };
        StepRule {
            rule,
            b1,
            b2,
            eps: cfg.epsilon,
        }
    }
}

#[derive(Debug, Clone, Copy)]
enum Rule {
    Adam { step: f32, sqrt_c2: f32 },
    Rectified { step: f32 },
    Momentum { step: f32 },
}

/// One optimiser step's coefficients (`OptimizerState::next_rule`).
#[derive(Debug, Clone, Copy)]
pub(crate) struct StepRule {
    rule: Rule,
    b1: f32,
    b2: f32,
    eps: f32,
}

impl StepRule {
    /// The step on `params` with gradient `grad` · `scale` (the clip's factor; 1: none) and
    /// moments `m`, `v`, all of one length: elementwise, so a range of the parameters gets
    /// the bits it gets in a step on all of them.
    pub(crate) fn apply(
        &self,
        params: &mut [f32],
        grad: &[f32],
        scale: f32,
        m: &mut [f32],
        v: &mut [f32],
    ) {
        let (b1, b2, eps) = (self.b1, self.b2, self.eps);
        // One loop per rule, so that each is a straight vector loop (sqrt and division in 8
        // lanes); every parameter sees the same operations as in a scalar loop. The clip's
        // scale is the same multiplication `clip_global_norm` makes.
        let moments = params
            .iter_mut()
            .zip(grad)
            .zip(m.iter_mut().zip(v.iter_mut()));
        let moment = |g: f32, m: &mut f32, v: &mut f32| {
            let g = if scale != 1.0 { g * scale } else { g };
            *m = b1 * *m + (1.0 - b1) * g;
            *v = b2 * *v + (1.0 - b2) * g * g;
        };
        match self.rule {
            Rule::Adam { step, sqrt_c2 } => {
                for ((p, &g), (m, v)) in moments {
                    moment(g, m, v);
                    *p -= step * *m / (v.sqrt() / sqrt_c2 + eps);
                }
            }
            Rule::Rectified { step } => {
                for ((p, &g), (m, v)) in moments {
                    moment(g, m, v);
                    *p -= step * *m / (v.sqrt() + eps);
                }
            }
            Rule::Momentum { step } => {
                for ((p, &g), (m, v)) in moments {
                    moment(g, m, v);
                    *p -= step * *m;
                }
            }
        }
    }
}

/// The global L2 norm of `grad` (`clip_global_norm`'s, in its order).
pub(crate) fn global_norm(grad: &[f32]) -> f64 {
    // Eight running sums in f64 (a vector loop), added in a fixed order.
    let mut acc = [0.0f64; 8];
    let chunks = grad.chunks_exact(8);
    let tail: f64 = chunks.remainder().iter().map(|&g| (g as f64).powi(2)).sum();
    for c in chunks {
        for (a, &g) in acc.iter_mut().zip(c) {
            *a += (g as f64) * (g as f64);
        }
    }
    (((acc[0] + acc[4]) + (acc[2] + acc[6])) + ((acc[1] + acc[5]) + (acc[3] + acc[7])) + tail)
        .sqrt()
}

/// The factor `clip_global_norm` scales a gradient of global norm `norm` by (1: none).
pub(crate) fn clip_factor(norm: f64, max: f32) -> f32 {
    let max = max as f64;
    if max > 0.0 && norm > max {
        (max / (norm + 1e-6)) as f32
    } else {
        1.0
    }
}

/// Clip `grad` to global L2 norm `max` as PyTorch's `clip_grad_norm_` does (scale by
/// max / (norm + 1e-6) when that is below 1; `max` = 0: no clipping). `None` for a
/// non-finite norm (nothing is scaled).
pub(crate) fn clip_global_norm(grad: &mut [f32], max: f32) -> Option<f64> {
    let norm = global_norm(grad);
    if !norm.is_finite() {
        return None;
    }
    let c = clip_factor(norm, max);
    if c != 1.0 {
        for g in grad.iter_mut() {
            *g *= c;
        }
    }
    Some(norm)
}

/// The worker threads of a learner's update (none for one thread: the caller's).
pub(crate) fn learner_pool(threads: usize, name: &'static str) -> Option<Arc<rayon::ThreadPool>> {
    (threads > 1).then(|| named_pool(threads, name))
}

/// A rayon pool of `threads` threads named `coopmerge-{name}-{i}`.
fn named_pool(threads: usize, name: &'static str) -> Arc<rayon::ThreadPool> {
    Arc::new(
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(move |i| format!("coopmerge-{name}-{i}"))
            .build()
            .expect("cannot start the rayon thread pool"),
    )
}

/// Run `f` (a whole update) on a worker of `pool`, or here without one. On a worker, each
/// parallel step splits its work between that worker and the others; from outside, the calling
/// thread would hand every step's work over and wait for it, step after step.
pub(crate) fn on_pool<R: Send>(
    pool: Option<&rayon::ThreadPool>,
    f: impl FnOnce() -> R + Send,
) -> R {
    match pool {
        Some(pool) => pool.install(f),
        None => f(),
    }
}

/// `dst` ← `src` for a row as short as an observation: in 8-lane pieces, the last one
/// overlapping the one before, where `copy_from_slice` calls memcpy, which cost more than
/// the copy (1 % of PQN's loop, one call per gathered row).
#[inline(always)]
pub(crate) fn copy_row(dst: &mut [f32], src: &[f32]) {
    let n = src.len();
    if n < 8 {
        dst[..n].copy_from_slice(src);
        return;
    }
    let mut o = 0;
    while o + 8 <= n {
        store8(dst, o, load8(src, o));
        o += 8;
    }
    if o < n {
        store8(dst, n - 8, load8(src, n - 8));
    }
}

/// Shuffle `order` in place (Fisher-Yates) with the learner's own stream.
pub(crate) fn shuffle(order: &mut [u32], rng: &mut Xoshiro256PlusPlus) {
    for i in (1..order.len()).rev() {
        let j = rng.random_range(0..=i);
        order.swap(i, j);
    }
}

/// The step size after `env_steps` of `cfg.max_steps`: decayed linearly to 0 with
/// `anneal_lr`.
pub(crate) fn learning_rate(cfg: &PqnConfig, env_steps: u64) -> f32 {
    if cfg.anneal_lr {
        let left = 1.0 - env_steps as f64 / cfg.max_steps.max(1) as f64;
        (cfg.learning_rate as f64 * left.max(0.0)) as f32
    } else {
        cfg.learning_rate
    }
}

/// A worker's buffers for one shard of rows.
#[derive(Debug, Clone, Default)]
struct Shard {
    ws: Workspace,
    x: Vec<f32>,
    d_out: Vec<f32>,
    grad: Vec<f32>,
    /// Σ (Q − G)² and Σ Q over the shard's rows, in f64
    sq_err: f64,
    q_sum: f64,
}

/// The PQN learner.
pub struct Pqn {
    pub cfg: PqnConfig,
    net: LnMlp,
    n_envs: usize,
    obs_dim: usize,
    n_actions: usize,
    opt: OptimizerState,
    grad: Vec<f32>,
    rollout: Rollout,
    exploration: Exploration,
    rng: Xoshiro256PlusPlus,
    env_steps: u64,
    updates: u64,
    last_loss: Option<f32>,
    last_q: Option<f32>,
    // working buffers
    shards: Vec<Shard>,
    q: Vec<f32>,
    acted_max_q: Vec<f32>,
    acted: bool,
    gather: Vec<f32>,
    gather_env: Vec<usize>,
    order: Vec<u32>,
    /// acting's batched forward
    pool: Option<Arc<rayon::ThreadPool>>,
    /// the update's threads, no more than a minibatch has shards
    team: Team,
}

impl Pqn {
    /// A learner for `n_envs` environments of `obs_dim` observations and `n_actions` actions;
    /// `threads` (1: the calling thread only) never changes a result.
    pub fn new(
        obs_dim: usize,
        n_actions: usize,
        n_envs: usize,
        cfg: PqnConfig,
        seed: u64,
        threads: usize,
    ) -> Result<Self, PqnConfigError> {
        cfg.validate(n_envs)?;
        if obs_dim == 0 || n_actions == 0 || n_actions > 256 {
            return Err(PqnConfigError::Zero("obs_dim and n_actions (at most 256)"));
        }
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        let mut sizes = vec![obs_dim];
        sizes.extend(&cfg.hidden);
        sizes.push(n_actions);
        let net = LnMlp::new(&sizes, cfg.layer_norm, &mut rng).expect("validated widths");
        let np = net.params.len();
        let cells = cfg.num_steps * n_envs;
        let rollout = Rollout::new(cfg.num_steps, n_envs, obs_dim);
        let minibatch = cells / cfg.minibatches;
        let n_shards = n_envs.max(minibatch).div_ceil(SHARD_ROWS);
        let shards = (0..n_shards)
            .map(|_| Shard {
                x: vec![0.0; SHARD_ROWS * obs_dim],
                d_out: vec![0.0; SHARD_ROWS * n_actions],
                grad: vec![0.0; np],
                ..Shard::default()
            })
            .collect();
        // Acting's helpers, one fewer than the threads: the calling thread takes shards too.
        let pool = (threads > 1).then(|| named_pool(threads - 1, "pqn-act"));
        Ok(Pqn {
            exploration: Exploration::new(cfg.max_steps, cfg.eps_fraction, cfg.eps_end),
            opt: OptimizerState::new(np),
            grad: vec![0.0; np],
            net,
            n_envs,
            obs_dim,
            n_actions,
            rollout,
            rng,
            env_steps: 0,
            updates: 0,
            last_loss: None,
            last_q: None,
            shards,
            q: vec![0.0; n_envs * n_actions],
            acted_max_q: vec![0.0; n_envs],
            acted: false,
            gather: vec![0.0; n_envs * obs_dim],
            gather_env: Vec::with_capacity(n_envs),
            order: (0..cells as u32).collect(),
            pool,
            // No more members than a minibatch has shards: one without a shard would only spin.
            team: Team::new(threads.min(minibatch.div_ceil(SHARD_ROWS)), "pqn-update"),
            cfg,
        })
    }

    /// Act on `pool`'s threads (and the caller's) from now on, in place of the learner's own:
    /// an env's step helpers, which are awake when the next action is asked for. `None`:
    /// the calling thread alone. Results do not change.
    pub fn share_acting_pool(&mut self, pool: Option<Arc<rayon::ThreadPool>>) {
        self.pool = pool;
    }

    /// The Q-network (the greedy policy).
    pub fn online(&self) -> &LnMlp {
        &self.net
    }

    /// Replace the network's parameters (to restore the best-evaluated weights).
    pub fn set_online(&mut self, params: &[f32]) -> Result<(), CheckpointError> {
        if params.len() != self.net.params.len() {
            return Err(CheckpointError::Mismatch(format!(
                "{} parameters, the network has {}",
                params.len(),
                self.net.params.len()
            )));
        }
        self.net.params.copy_from_slice(params);
        Ok(())
    }

    /// Run the ε schedule again from 1 over env steps `origin..origin + span` (a curriculum
    /// stage trained as a new run).
    pub fn set_exploration_schedule(&mut self, origin: u64, span: u64) {
        self.exploration.restart(origin, span);
    }

    pub fn epsilon(&self) -> f64 {
        self.exploration.at(self.env_steps)
    }

    /// The step size now: the configured one, decayed linearly to 0 over the run when
    /// `anneal_lr` is on.
    pub fn learning_rate(&self) -> f32 {
        learning_rate(&self.cfg, self.env_steps)
    }

    // ---- acting --------------------------------------------------------------------------

    /// Q-values of `n` rows of `x` into `self.q` [n x actions], shard by shard.
    fn forward_rows(&mut self, x: &[f32], n: usize) {
        let (d, na) = (self.obs_dim, self.n_actions);
        if self.q.len() < n * na {
            self.q.resize(n * na, 0.0);
        }
        let net = &self.net;
        let need = n.div_ceil(SHARD_ROWS);
        if self.shards.len() < need {
            self.shards.resize(need, Shard::default());
        }
        let rows = |k: usize| SHARD_ROWS.min(n - k * SHARD_ROWS);
        team::claim_each_mut(self.pool.as_deref(), &mut self.shards[..need], |k, s| {
            let x0 = k * SHARD_ROWS * d;
            net.forward(&x[x0..x0 + rows(k) * d], rows(k), &mut s.ws);
        });
        for (k, q) in self.q[..n * na].chunks_mut(SHARD_ROWS * na).enumerate() {
            q.copy_from_slice(self.shards[k].ws.output(rows(k)));
        }
    }

    /// max_a Q of row `r` of the last `forward_rows`.
    fn max_q(&self, r: usize) -> f32 {
        let na = self.n_actions;
        self.q[r * na..(r + 1) * na]
            .iter()
            .copied()
            .fold(f32::NEG_INFINITY, f32::max)
    }

    // ---- learning ------------------------------------------------------------------------

    /// One gradient step on the rollout transitions `order[lo..hi]`: loss = mean (Q(o, a) − G)²
    /// (CleanRL's MSE), the gradient summed over shards in shard order, clipped to the global
    /// norm, and the optimiser's step. Returns (loss, mean Q of the taken actions), or `None`
    /// for a non-finite loss or gradient (the step is not applied).
    fn gradient_step(&mut self, lo: usize, hi: usize) -> Option<(f32, f32)> {
        let (d, na) = (self.obs_dim, self.n_actions);
        let rows = hi - lo;
        let scale = 2.0 / rows as f32;
        let (net, r, order) = (&self.net, &self.rollout, &self.order[lo..hi]);
        let work = |(idx, s): (&[u32], &mut Shard)| {
            let b = idx.len();
            for (j, &i) in idx.iter().enumerate() {
                let i = i as usize;
                copy_row(&mut s.x[j * d..(j + 1) * d], &r.obs[i * d..(i + 1) * d]);
            }
            net.forward(&s.x, b, &mut s.ws);
            let q = s.ws.output(b);
            s.d_out[..b * na].fill(0.0);
            (s.sq_err, s.q_sum) = (0.0, 0.0);
            for (j, &i) in idx.iter().enumerate() {
                let i = i as usize;
                let a = r.action[i] as usize;
                let diff = q[j * na + a] - r.target[i];
                s.sq_err += (diff as f64).powi(2);
                s.q_sum += q[j * na + a] as f64;
                s.d_out[j * na + a] = scale * diff;
            }
            net.backward(&s.d_out, b, &mut s.ws, &mut s.grad);
        };
        let n_shards = rows.div_ceil(SHARD_ROWS);
        self.team
            .for_each_mut(&mut self.shards[..n_shards], |k, s| {
                let hi = ((k + 1) * SHARD_ROWS).min(rows);
                work((&order[k * SHARD_ROWS..hi], s))
            });
        let (mut sq, mut qs) = (0.0f64, 0.0f64);
        self.grad.fill(0.0);
        for s in &self.shards[..n_shards] {
            sq += s.sq_err;
            qs += s.q_sum;
            for (g, &x) in self.grad.iter_mut().zip(&s.grad) {
                *g += x;
            }
        }
        let loss = (sq / rows as f64) as f32;
        if !loss.is_finite() {
            return None;
        }
        let norm = global_norm(&self.grad);
        if !norm.is_finite() {
            return None;
        }
        let scale = clip_factor(norm, self.cfg.max_grad_norm);
        // The clip's scaling and the optimiser's step, elementwise, one range per member: the
        // square root and division of every parameter were the update's largest serial part.
        let rule = self.opt.next_rule(&self.cfg, self.learning_rate());
        let OptimizerState { m, v, .. } = &mut self.opt;
        self.team.for_each_range_mut(
            [&mut self.net.params, &mut self.grad, m, v],
            |_, [p, g, m, v]| rule.apply(p, g, scale, m, v),
        );
        Some((loss, (qs / rows as f64) as f32))
    }

    /// Shuffle the rollout, then `epochs` passes of `minibatches` gradient steps, each
    /// minibatch's shards shared by `team`.
    fn learn(&mut self) -> Result<f32, LearnerError> {
        self.rollout
            .compute_targets(self.n_envs, self.cfg.gamma, self.cfg.lambda);
        let cells = self.rollout.len * self.n_envs;
        let mb = cells / self.cfg.minibatches;
        let mut last = None;
        for _ in 0..self.cfg.epochs {
            shuffle(&mut self.order[..cells], &mut self.rng);
            for k in 0..self.cfg.minibatches {
                let (loss, q) =
                    self.gradient_step(k * mb, (k + 1) * mb)
                        .ok_or(LearnerError::NonFinite {
                            what: "loss or gradient",
                            env_steps: self.env_steps,
                            updates: self.updates,
                        })?;
                self.updates += 1;
                last = Some((loss, q));
            }
        }
        let (loss, q) = last.expect("at least one epoch and minibatch");
        self.last_loss = Some(loss);
        self.last_q = Some(q);
        Ok(loss)
    }
}

impl Learner for Pqn {
    fn act(&mut self, obs: &[f32], n: usize, explore: bool, actions: &mut [u8]) {
        self.forward_rows(obs, n);
        let eps = if explore { self.epsilon() } else { 0.0 };
        epsilon_greedy(
            &self.q[..n * self.n_actions],
            self.n_actions,
            eps,
            &mut self.rng,
            &mut actions[..n],
        );
        self.acted = explore && n == self.n_envs;
        if self.acted {
            for r in 0..n {
                self.acted_max_q[r] = self.max_q(r);
            }
        }
    }

    fn observe(&mut self, obs: &[f32], actions: &[u8], out: &EnvBatch) {
        let (n, d) = (self.n_envs, self.obs_dim);
        assert_eq!(actions.len(), n, "PQN observes all {n} of its envs at once");
        if !self.acted {
            // The step was not acted on by this learner's exploring `act` (a caller that
            // chose the actions itself): its bootstrap values are computed here.
            self.forward_rows(obs, n);
            for r in 0..n {
                self.acted_max_q[r] = self.max_q(r);
            }
        }
        self.acted = false;
        let base = self.rollout.len * n;
        self.rollout.push(
            n,
            d,
            obs,
            actions,
            out,
            &self.acted_max_q,
            &mut self.gather,
            &mut self.gather_env,
        );
        let full = self.rollout.len == self.cfg.num_steps;
        if !self.gather_env.is_empty() {
            let k = self.gather_env.len();
            let x = std::mem::take(&mut self.gather);
            self.forward_rows(&x, k);
            self.gather = x;
            for j in 0..k {
                let v = self.max_q(j);
                self.rollout.truncation_value[base + self.gather_env[j]] = v;
            }
        }
        if full {
            self.forward_rows(&out.obs, n);
            for e in 0..n {
                self.rollout.last_value[e] = self.max_q(e);
            }
        }
        self.env_steps += n as u64;
    }

    fn update(&mut self) -> Result<Option<f32>, LearnerError> {
        if self.rollout.len < self.cfg.num_steps {
            return Ok(None);
        }
        let loss = self.learn();
        self.rollout.len = 0;
        loss.map(Some)
    }

    fn episode_start(&mut self, _env: usize) {}

    fn env_steps(&self) -> u64 {
        self.env_steps
    }

    fn metrics(&self) -> LearnerMetrics {
        LearnerMetrics {
            exploration_rate: self.epsilon(),
            updates: self.updates,
            td_loss: self.last_loss,
            q_values: self.last_q,
        }
    }

    fn save(&self, dir: &Path, _with_replay: bool) -> Result<(), CheckpointError> {
        // The rollout in progress is always kept (it is no replay: at most one rollout, and
        // an exact resume needs it).
        let np = self.net.params.len();
        let mut t = Tensors::new();
        t.insert("params".into(), (vec![np], self.net.params.clone()));
        t.insert("opt_m".into(), (vec![np], self.opt.m.clone()));
        t.insert("opt_v".into(), (vec![np], self.opt.v.clone()));
        let rollout = self.rollout.save(self.n_envs, self.obs_dim, &mut t);
        let state = PqnState {
            version: FORMAT_VERSION,
            sizes: self.net.sizes.clone(),
            layer_norm: self.net.layer_norm,
            n_envs: self.n_envs,
            opt_t: self.opt.t,
            rng: self.rng.clone(),
            env_steps: self.env_steps,
            updates: self.updates,
            last_loss: self.last_loss,
            last_q: self.last_q,
            rollout,
            order: self.order.clone(),
        };
        write_checkpoint(dir, "pqn", &t, &state)
    }

    fn load(&mut self, dir: &Path) -> Result<(), CheckpointError> {
        let s: PqnState = read_json(&dir.join("pqn.json"))?;
        if s.sizes != self.net.sizes || s.layer_norm != self.net.layer_norm {
            return Err(CheckpointError::Mismatch(format!(
                "network {:?} (layer norm {}), this run has {:?} (layer norm {})",
                s.sizes, s.layer_norm, self.net.sizes, self.net.layer_norm
            )));
        }
        if s.n_envs != self.n_envs {
            return Err(CheckpointError::Mismatch(format!(
                "{} envs, this run has {}",
                s.n_envs, self.n_envs
            )));
        }
        check_permutation(&s.order, self.order.len())?;
        let mut t = read_safetensors(&dir.join("pqn.safetensors"))?;
        let np = self.net.params.len();
        let params = take(&mut t, "params", &[np])?;
        let m = take(&mut t, "opt_m", &[np])?;
        let v = take(&mut t, "opt_v", &[np])?;
        self.rollout
            .load(self.n_envs, self.obs_dim, self.n_actions, s.rollout, &mut t)?;
        self.net.params = params;
        self.opt = OptimizerState { m, v, t: s.opt_t };
        self.order = s.order;
        self.rng = s.rng;
        self.env_steps = s.env_steps;
        self.updates = s.updates;
        self.last_loss = s.last_loss;
        self.last_q = s.last_q;
        self.acted = false;
        Ok(())
    }
}

/// Write `NAME.safetensors` and `NAME.json` into `dir` (created), each atomically.
pub(crate) fn write_checkpoint(
    dir: &Path,
    name: &str,
    tensors: &Tensors,
    state: &impl serde::Serialize,
) -> Result<(), CheckpointError> {
    std::fs::create_dir_all(dir).map_err(|cause| CheckpointError::Io {
        path: dir.display().to_string(),
        cause,
    })?;
    write_atomic(
        &dir.join(format!("{name}.safetensors")),
        &to_safetensors(tensors),
    )?;
    write_atomic(
        &dir.join(format!("{name}.json")),
        serde_json::to_string(state)
            .expect("state serialises")
            .as_bytes(),
    )
}

/// A stored minibatch order must be a permutation of 0..n.
pub(crate) fn check_permutation(order: &[u32], n: usize) -> Result<(), CheckpointError> {
    let mut seen = vec![false; n];
    for &i in order {
        match seen.get_mut(i as usize) {
            Some(x) if !*x => *x = true,
            _ => {
                return Err(CheckpointError::Mismatch(
                    "the stored minibatch order is not a permutation".into(),
                ))
            }
        }
    }
    if order.len() != n {
        return Err(CheckpointError::Mismatch(format!(
            "a minibatch order of {} entries, this run's has {n}",
            order.len()
        )));
    }
    Ok(())
}

/// What `pqn.json` holds beside the tensors.
#[derive(serde::Serialize, serde::Deserialize)]
struct PqnState {
    version: u32,
    sizes: Vec<usize>,
    layer_norm: bool,
    n_envs: usize,
    opt_t: u64,
    rng: Xoshiro256PlusPlus,
    env_steps: u64,
    updates: u64,
    last_loss: Option<f32>,
    last_q: Option<f32>,
    rollout: RolloutMeta,
    /// the minibatch permutation is shuffled in place, so the next shuffle starts from it
    order: Vec<u32>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::VecEnv;
    use crate::learner::train;
    use crate::testenv::{Chain, Cue};

    fn learner(n_envs: usize, cfg: PqnConfig) -> Pqn {
        Pqn::new(3, 2, n_envs, cfg, 0, 1).unwrap()
    }

    /// A one-env rollout of 4 steps with hand-set values, its targets checked by hand.
    fn targets(lambda: f32, terminated: [bool; 4], truncated: [bool; 4]) -> Vec<f32> {
        let cfg = PqnConfig {
            num_steps: 4,
            minibatches: 1,
            lambda,
            gamma: 0.5,
            ..PqnConfig::default()
        };
        let mut p = learner(1, cfg);
        let r = &mut p.rollout;
        r.len = 4;
        r.reward.copy_from_slice(&[1.0, 2.0, 3.0, 4.0]);
        r.max_q.copy_from_slice(&[10.0, 20.0, 30.0, 40.0]);
        r.truncation_value
            .copy_from_slice(&[100.0, 200.0, 300.0, 400.0]);
        r.last_value[0] = 50.0;
        r.terminated.copy_from_slice(&terminated);
        r.truncated.copy_from_slice(&truncated);
        p.rollout.compute_targets(1, 0.5, lambda);
        p.rollout.target.clone()
    }

    #[test]
    fn q_lambda_targets_match_a_hand_computed_rollout() {
        let none = [false; 4];
        // λ = 0: one-step targets r + γ·max Q(next); the last bootstraps from last_value.
        assert_eq!(
            targets(0.0, none, none),
            vec![1.0 + 10.0, 2.0 + 15.0, 3.0 + 20.0, 4.0 + 25.0]
        );
        // λ = 1: discounted returns to the rollout's end, bootstrapped there.
        // G3 = 4 + 25 = 29, G2 = 3 + 14.5, G1 = 2 + 8.75, G0 = 1 + 5.375.
        assert_eq!(targets(1.0, none, none), vec![6.375, 10.75, 17.5, 29.0]);
        // λ = 0.5: G3 = 29, G2 = 3 + 0.5·(0.5·40 + 0.5·29) = 20.25,
        // G1 = 2 + 0.5·(0.5·30 + 0.5·20.25) = 14.5625, G0 = 1 + 0.5·(10 + 7.28125).
        assert_eq!(
            targets(0.5, none, none),
            vec![9.640625, 14.5625, 20.25, 29.0]
        );
        // A termination at step 1 cuts the return there: G1 = 2; G0 = 1 + 0.5·(0.5·20 + 0.5·2)
        // with λ = 0.5; the next episode (steps 2, 3) is unaffected.
        assert_eq!(
            targets(0.5, [false, true, false, false], none),
            vec![6.5, 2.0, 20.25, 29.0]
        );
        // A truncation at step 1 bootstraps from the final observation's value (200), never
        // from the next episode's first: G1 = 2 + 0.5·200 = 102, G0 = 1 + 0.5·(10 + 51).
        assert_eq!(
            targets(0.5, none, [false, true, false, false]),
            vec![31.5, 102.0, 20.25, 29.0]
        );
        // A termination at the rollout's last step does not bootstrap from last_value.
        assert_eq!(targets(0.0, [false, false, false, true], none)[3], 4.0);
    }

    #[test]
    fn copy_row_copies_every_width_and_nothing_past_it() {
        for n in 0..40usize {
            let src: Vec<f32> = (0..n).map(|k| k as f32 + 0.5).collect();
            let mut dst = vec![-1.0f32; n + 3];
            copy_row(&mut dst[..n], &src);
            assert_eq!(&dst[..n], &src[..], "width {n}");
            assert!(
                dst[n..].iter().all(|&v| v == -1.0),
                "width {n} wrote past the row"
            );
        }
    }

    #[test]
    fn bad_settings_are_refused_by_name() {
        let new = |cfg: PqnConfig, envs: usize| Pqn::new(3, 2, envs, cfg, 0, 1).err().unwrap();
        assert_eq!(new(PqnConfig::default(), 0), PqnConfigError::Zero("envs"));
        let e = new(
            PqnConfig {
                minibatches: 3,
                ..PqnConfig::default()
            },
            8,
        );
        assert!(
            e.to_string()
                .contains("pqn.minibatches = 3 does not divide"),
            "{e}"
        );
        for lambda in [-0.1, 1.5, f32::NAN] {
            let e = new(
                PqnConfig {
                    lambda,
                    ..PqnConfig::default()
                },
                8,
            );
            assert!(e.to_string().starts_with("pqn.lambda = "), "{e}");
        }
        let e = new(
            PqnConfig {
                learning_rate: 0.0,
                ..PqnConfig::default()
            },
            8,
        );
        assert!(e.to_string().contains("pqn.learning_rate"), "{e}");
        let e = new(
            PqnConfig {
                epochs: 0,
                ..PqnConfig::default()
            },
            8,
        );
        assert_eq!(e.to_string(), "pqn: epochs must be at least 1");
    }

    fn chain_cfg(steps: u64) -> PqnConfig {
        PqnConfig {
            num_steps: 8,
            minibatches: 2,
            epochs: 2,
            learning_rate: 3e-3,
            max_steps: steps,
            ..PqnConfig::default()
        }
    }

    /// Greedy return of the first episode of env 0 from a reset.
    fn greedy_chain_return(p: &mut Pqn, env: &mut Chain) -> f32 {
        let mut out = EnvBatch::new(env.n_envs(), env.obs_dim());
        env.reset(0, &mut out).unwrap();
        let mut a = vec![0u8; env.n_envs()];
        for _ in 0..env.limit {
            let obs = out.obs.clone();
            p.act(&obs, env.n_envs(), false, &mut a);
            env.step(&a, &mut out).unwrap();
            if out.has_final_obs[0] {
                return out.episode_return[0];
            }
        }
        0.0
    }

    #[test]
    fn pqn_solves_the_chain() {
        let steps = 40_000;
        let mut env = Chain::new(16, 8, 30);
        let mut p = Pqn::new(8, 2, 16, chain_cfg(steps), 1, 1).unwrap();
        train(&mut p, &mut env, steps, 0, |_| {}).unwrap();
        // Moving right all the way pays 1; the near end pays 0.1.
        assert_eq!(greedy_chain_return(&mut p, &mut env), 1.0);
    }

    /// Mean reward of the greedy policy's last step over many Cue episodes.
    fn cue_score(p: &mut Pqn, delay: u32) -> f32 {
        let mut env = Cue::new(p.n_envs, delay);
        let mut out = EnvBatch::new(env.n_envs(), 3);
        env.reset(99, &mut out).unwrap();
        let mut a = vec![0u8; env.n_envs()];
        let (mut total, mut episodes) = (0.0, 0);
        for _ in 0..50 * (delay + 1) {
            let obs = out.obs.clone();
            p.act(&obs, env.n_envs(), false, &mut a);
            env.step(&a, &mut out).unwrap();
            for i in 0..env.n_envs() {
                if out.has_final_obs[i] {
                    total += out.episode_return[i];
                    episodes += 1;
                }
            }
        }
        total / episodes as f32
    }

    #[test]
    fn memoryless_pqn_cannot_solve_the_memory_task() {
        let steps = 30_000;
        let mut env = Cue::new(16, 2);
        let cfg = PqnConfig {
            max_steps: steps,
            num_steps: 8,
            minibatches: 2,
            ..PqnConfig::default()
        };
        let mut p = Pqn::new(3, 2, 16, cfg, 0, 1).unwrap();
        train(&mut p, &mut env, steps, 0, |_| {}).unwrap();
        // It sees the same observation at the last step whatever the cue: a coin flip.
        let s = cue_score(&mut p, 2);
        assert!(s.abs() < 0.3, "memoryless score {s}");
    }

    fn run(threads: usize, steps: u64) -> Pqn {
        let mut env = Chain::new(300, 6, 20);
        let cfg = PqnConfig {
            num_steps: 4,
            minibatches: 2,
            max_steps: steps,
            ..PqnConfig::default()
        };
        let mut p = Pqn::new(6, 2, 300, cfg, 3, threads).unwrap();
        train(&mut p, &mut env, steps, 0, |_| {}).unwrap();
        p
    }

    #[test]
    fn training_does_not_depend_on_the_thread_count() {
        // 300 envs: the acting forward takes two shards, a minibatch of 600 three.
        let (a, b) = (run(1, 12_000), run(2, 12_000));
        assert!(a.updates > 0);
        assert_eq!(a.net.params, b.net.params);
        assert_eq!(a.net.to_safetensors(), b.net.to_safetensors());
    }

    #[test]
    fn resume_equals_an_uninterrupted_run() {
        let dir = tempfile::tempdir().unwrap();
        let steps = 20 * 300;
        let whole = run(1, steps);
        // Stop mid-rollout (after 6 vector steps of rollouts of 4), save, load into a fresh
        // learner and a copy of the env, and continue.
        let mut env = Chain::new(300, 6, 20);
        let cfg = PqnConfig {
            num_steps: 4,
            minibatches: 2,
            max_steps: steps,
            ..PqnConfig::default()
        };
        let mut p = Pqn::new(6, 2, 300, cfg.clone(), 3, 1).unwrap();
        let mut tr = crate::learner::Trainer::start(&mut p, &mut env, 0).unwrap();
        for _ in 0..6 {
            tr.step(&mut p, &mut env).unwrap();
        }
        p.save(dir.path(), true).unwrap();
        let progress = tr.progress.clone();
        let mut q = Pqn::new(6, 2, 300, cfg, 77, 2).unwrap();
        q.load(dir.path()).unwrap();
        let mut tr = crate::learner::Trainer::resume(&env, progress);
        while q.env_steps() < steps {
            tr.step(&mut q, &mut env).unwrap();
        }
        assert_eq!(q.net.params, whole.net.params);
        assert_eq!(q.updates, whole.updates);
    }

    #[test]
    fn a_checkpoint_of_another_shape_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        learner(8, PqnConfig::default())
            .save(dir.path(), true)
            .unwrap();
        let mut other = Pqn::new(3, 2, 4, PqnConfig::default(), 0, 1).unwrap();
        let e = other.load(dir.path()).unwrap_err();
        assert!(e.to_string().contains("8 envs, this run has 4"), "{e}");
    }

    #[test]
    fn a_diverging_update_stops_with_an_error_instead_of_corrupting_the_network() {
        let cfg = PqnConfig {
            num_steps: 2,
            minibatches: 1,
            ..PqnConfig::default()
        };
        let mut p = learner(2, cfg);
        let mut out = EnvBatch::new(2, 3);
        out.reward = vec![f32::NAN, 0.0];
        let obs = vec![0.5f32; 6];
        let mut a = vec![0u8; 2];
        for _ in 0..2 {
            p.act(&obs, 2, true, &mut a);
            p.observe(&obs, &a, &out);
        }
        let before = p.net.params.clone();
        let e = p.update().unwrap_err();
        assert!(e.to_string().contains("non-finite loss or gradient"), "{e}");
        assert_eq!(p.net.params, before);
    }

    #[test]
    fn the_global_norm_is_the_l2_norm_and_clipping_scales_to_it() {
        // 19 values: two blocks of the eight running sums and a tail of three.
        let g: Vec<f32> = (0..19).map(|k| (k as f32 - 9.0) * 0.25).collect();
        let exact = g.iter().map(|&x| (x as f64).powi(2)).sum::<f64>().sqrt();
        let mut below = g.clone();
        let norm = clip_global_norm(&mut below, 100.0).unwrap();
        assert!((norm - exact).abs() <= 1e-12 * exact, "{norm} vs {exact}");
        assert_eq!(below, g, "a gradient under the limit is left alone");
        let mut above = g.clone();
        clip_global_norm(&mut above, 1.0).unwrap();
        let clipped = above
            .iter()
            .map(|&x| (x as f64).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!((clipped - 1.0).abs() < 1e-5, "{clipped}");
        let mut off = g.clone();
        clip_global_norm(&mut off, 0.0).unwrap();
        assert_eq!(off, g, "0 turns clipping off");
        let mut bad = g.clone();
        bad[17] = f32::NAN;
        assert!(clip_global_norm(&mut bad, 1.0).is_none());
        assert_eq!(
            bad[..17],
            g[..17],
            "nothing is scaled when the norm is not finite"
        );
    }

    #[test]
    fn radam_takes_momentum_steps_until_its_variance_estimate_is_usable() {
        // ρ_t > 5 first at t = 6 for β₂ = 0.999: steps 1-5 are lr·m̂ exactly.
        let cfg = PqnConfig {
            anneal_lr: false,
            learning_rate: 0.1,
            ..PqnConfig::default()
        };
        let mut p = learner(8, cfg);
        p.net.params.fill(0.0);
        p.grad.fill(0.0);
        let mut grad = vec![0.0; p.grad.len()];
        grad[0] = 2.0;
        let lr = p.learning_rate();
        p.opt.step(&p.cfg, lr, &mut p.net.params, &grad);
        // m̂ = g after one step.
        assert!((p.net.params[0] + 0.2).abs() < 1e-6, "{}", p.net.params[0]);
    }
}
