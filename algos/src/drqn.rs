//! DRQN: deep recurrent Q-learning (the reference's `--recurrent` mode, spec 9.5), with the
//! schedules of DQN (spec 9.2: uniform warm-up, linear ε, one batch every `train_freq` env steps,
//! hard target copies) and R2D2's replay options (stored or zero start state, burn-in).
//!
//! Acting: one LSTM state per env, advanced by every action query and reset when that env
//! starts an episode. Learning, on B windows of T steps from the sequence replay:
//!   state  s_0   = burn-in of the online / target net from the window's start state
//!   target y_t   = r_t + γ·(1 − terminated_t)·Q_target(o_{t+1}, a*),
//!          a*    = argmax_a Q_online(o_{t+1}, a) (Double DQN) or of Q_target (DQN),
//!   loss   L     = Σ_t Σ_i mask_it·Huber(Q_online(o_it, a_it) − y_it) / (B·T),
//! both nets unrolled once over o_0..o_T (o_{t+1} continues the state of o_t, where the
//! reference re-unrolled the o′ sequence from a reset state).

use crate::argmax::argmax_first;
use crate::backend::{BackendConfig, BackendError, PairState, RecurrentPair, Unroll, Which};
use crate::checkpoint::{
    read_json, read_safetensors, take, to_safetensors, write_atomic, CheckpointError, Tensors,
    FORMAT_VERSION,
};
use crate::dqn::Exploration;
use crate::env::EnvBatch;
use crate::learner::{Learner, LearnerError, LearnerMetrics};
use crate::lstm::{RecurrentQNet, RecurrentShape, Workspace};
use crate::qnet::{huber, QNetConfig};
use crate::seqreplay::{SeqBatch, SeqReplayState, SequenceReplay, StartState, Step};
use rand::{RngExt, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use std::path::Path;

/// DRQN settings; defaults are the reference's recurrent run (spec 9.1, 9.5) with DQN's
/// schedules.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DrqnConfig {
    pub net: RecurrentShape,
    /// Adam step size and constants (`sizes` is unused: the shape is `net`)
    pub learning_rate: f32,
    /// env steps of the run (for the ε schedule)
    pub max_steps: u64,
    /// replay capacity, transitions
    pub buffer_size: usize,
    /// uniform random env steps before learning
    pub train_start: u64,
    /// env steps per gradient step (when `replay_ratio` is 0)
    pub train_freq: u64,
    /// sampled steps per env step: a batch of `batch_size` windows of `trace_length` steps
    /// every batch_size·trace_length / replay_ratio env steps. The default 8 is Double DQN's
    /// (32 transitions every 4 env steps); the reference's recurrent run (train_freq 4 with
    /// 32 x 40 windows) replays 320 per env step, 40 times the feed-forward learner's, which
    /// made a 3e6-step run take 77 minutes here and over-fit the replay (docs/results.md).
    /// 0: one batch every `train_freq` env steps instead
    pub replay_ratio: f64,
    /// clip the gradient to this global L2 norm (0: no clipping; the reference does not clip,
    /// and its one full-budget run here diverged, docs/results.md)
    pub max_grad_norm: f32,
    /// env steps between hard target copies
    pub target_update: u64,
    /// windows per batch (B)
    pub batch_size: usize,
    /// steps per window (T, the reference's trace length)
    pub trace_length: usize,
    /// steps before each window that only warm the state
    pub burn_in: usize,
    pub start_state: StartState,
    pub gamma: f32,
    pub eps_fraction: f64,
    pub eps_end: f64,
    pub double_q: bool,
    /// threads for an update: with 2, the online and target unrolls run side by side, then the
    /// two halves of the batch through BPTT (the result is the same for any value)
    pub threads: usize,
    /// which implementation computes the networks (native CPU kernels or libtorch)
    pub backend: BackendConfig,
}

impl Default for DrqnConfig {
    fn default() -> Self {
        DrqnConfig {
            net: RecurrentShape::default(),
            learning_rate: 1e-4,
            max_steps: 3_000_000,
            buffer_size: 400_000,
            train_start: 1000,
            train_freq: 4,
            replay_ratio: 8.0,
            max_grad_norm: 10.0,
            target_update: 5000,
            batch_size: 32,
            trace_length: 40,
            burn_in: 0,
            start_state: StartState::Zero,
            gamma: 0.95,
            eps_fraction: 0.5,
            eps_end: 0.01,
            double_q: true,
            threads: 1,
            backend: BackendConfig::default(),
        }
    }
}

impl DrqnConfig {
    /// Env steps per gradient step: from `replay_ratio` (rounded, at least 1) unless it is 0.
    pub fn effective_train_freq(&self) -> u64 {
        if self.replay_ratio > 0.0 {
            let sampled = (self.batch_size * self.trace_length) as f64;
            ((sampled / self.replay_ratio).round() as u64).max(1)
        } else {
            self.train_freq
        }
    }
}

/// The episode an env is in, until it ends and goes to the replay.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
struct Pending {
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    action: Vec<u8>,
    reward: Vec<f32>,
    terminated: Vec<bool>,
    state: Vec<f32>,
}

impl Pending {
    fn clear(&mut self) {
        self.obs.clear();
        self.next_obs.clear();
        self.action.clear();
        self.reward.clear();
        self.terminated.clear();
        self.state.clear();
    }
}

pub struct Drqn {
    pub cfg: DrqnConfig,
    /// online and target networks with Adam, on the configured backend
    nets: RecurrentPair,
    replay: SequenceReplay,
    rng: Xoshiro256PlusPlus,
    obs_dim: usize,
    n_actions: usize,
    /// per-env (h, c), [n x H] each
    h: Vec<f32>,
    c: Vec<f32>,
    /// the states the last `act` started from (stored with the transitions)
    acted_h: Vec<f32>,
    acted_c: Vec<f32>,
    pending: Vec<Pending>,
    env_steps: u64,
    trained_until: u64,
    targeted_until: u64,
    updates: u64,
    last_loss: Option<f32>,
    last_q: Option<f32>,
    exploration: Exploration,
    batch: SeqBatch,
    d_q: Vec<f32>,
    s0: Vec<f32>,
    s_on: Vec<f32>,
    s_tg: Vec<f32>,
}

impl Drqn {
    /// A learner whose networks are initialised from `seed` (the same first weights on every
    /// backend); an error where the configured backend is not available.
    pub fn new(
        obs_dim: usize,
        n_actions: usize,
        mut cfg: DrqnConfig,
        seed: u64,
    ) -> Result<Self, BackendError> {
        cfg.net.inputs = obs_dim;
        cfg.net.outputs = n_actions;
        cfg.train_freq = cfg.effective_train_freq();
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        let online = RecurrentQNet::new(&cfg.net, &mut rng);
        let state_dim = match cfg.start_state {
            StartState::Zero => 0,
            StartState::Stored => 2 * cfg.net.hidden,
        };
        let adam_cfg = QNetConfig {
            learning_rate: cfg.learning_rate,
            ..QNetConfig::default()
        };
        Ok(Drqn {
            nets: RecurrentPair::new(online, (&adam_cfg).into(), &cfg.backend)?,
            replay: SequenceReplay::new(cfg.buffer_size, obs_dim, state_dim),
            rng,
            obs_dim,
            n_actions,
            h: Vec::new(),
            c: Vec::new(),
            acted_h: Vec::new(),
            acted_c: Vec::new(),
            pending: Vec::new(),
            env_steps: 0,
            trained_until: 0,
            targeted_until: 0,
            updates: 0,
            last_loss: None,
            last_q: None,
            exploration: Exploration::new(cfg.max_steps, cfg.eps_fraction, cfg.eps_end),
            batch: SeqBatch::default(),
            d_q: Vec::new(),
            s0: Vec::new(),
            s_on: Vec::new(),
            s_tg: Vec::new(),
            cfg,
        })
    }

    /// Where the networks run: `native` or `libtorch <device>`.
    pub fn placement(&self) -> String {
        self.nets.placement()
    }

    /// A host copy of the online network (the greedy policy).
    pub fn online(&self) -> RecurrentQNet {
        self.nets.net(Which::Online)
    }

    /// A host copy of the target network.
    pub fn target(&self) -> RecurrentQNet {
        self.nets.net(Which::Target)
    }

    /// Replace the online network's parameters (flat: LSTM then head).
    pub fn set_online(&mut self, params: &[f32]) -> Result<(), BackendError> {
        self.nets.set_online(params)
    }

    fn hidden(&self) -> usize {
        self.cfg.net.hidden
    }

    /// Grow the per-env state to `n` envs.
    fn ensure_envs(&mut self, n: usize) {
        let h = self.hidden();
        if self.h.len() < n * h {
            self.h.resize(n * h, 0.0);
            self.c.resize(n * h, 0.0);
            self.acted_h.resize(n * h, 0.0);
            self.acted_c.resize(n * h, 0.0);
            self.pending.resize_with(n, Pending::default);
        }
    }

    /// Forget the replay buffer (a curriculum stage that does not keep it).
    pub fn clear_replay(&mut self) {
        self.replay.clear();
    }

    /// See `Exploration::restart`.
    pub fn set_exploration_schedule(&mut self, origin: u64, span: u64) {
        self.exploration.restart(origin, span);
    }

    /// Current exploration rate.
    pub fn epsilon(&self) -> f64 {
        self.exploration.at(self.env_steps)
    }

    /// One gradient step on a batch of windows; the mean loss.
    fn train_batch(&mut self) -> f32 {
        let (b, t, k) = (self.cfg.batch_size, self.cfg.trace_length, self.cfg.burn_in);
        let (h, na) = (self.hidden(), self.n_actions);
        self.replay.sample(b, t, k, &mut self.rng, &mut self.batch);
        // Start state: zeros, or the stored (h, c) laid out as [b x H] twice.
        self.s0.clear();
        self.s0.resize(2 * b * h, 0.0);
        if self.cfg.start_state == StartState::Stored {
            for r in 0..b {
                let st = &self.batch.state[r * 2 * h..(r + 1) * 2 * h];
                self.s0[r * h..(r + 1) * h].copy_from_slice(&st[..h]);
                self.s0[(b + r) * h..(b + r + 1) * h].copy_from_slice(&st[h..]);
            }
        }
        let (h0, c0) = self.s0.split_at(b * h);
        // Burn-in: both nets warm their state on the prefix.
        self.s_on.clear();
        self.s_tg.clear();
        if k > 0 {
            for (which, s) in [
                (Which::Online, &mut self.s_on),
                (Which::Target, &mut self.s_tg),
            ] {
                let warm = self.nets.warm(
                    which,
                    &self.batch.burn_obs,
                    k,
                    b,
                    &self.batch.burn_start,
                    h0,
                    c0,
                );
                s.extend_from_slice(warm.h);
                s.extend_from_slice(warm.c);
            }
        } else {
            self.s_on.extend_from_slice(&self.s0);
            self.s_tg.extend_from_slice(&self.s0);
        }
        let obs = &self.batch.obs[..(t + 1) * b * self.obs_dim];
        let (th, tc) = self.s_tg.split_at(b * h);
        let (oh, oc) = self.s_on.split_at(b * h);
        let (q_on, q_tg) =
            self.nets
                .forward_train(obs, t + 1, b, (oh, oc), (th, tc), self.cfg.threads);
        // The loss reads step t's Q-values only as the target, so its gradient covers steps
        // 0..t and BPTT starts at step t - 1.
        self.d_q.clear();
        self.d_q.resize(t * b * na, 0.0);
        let norm = 1.0 / (b * t) as f32;
        let (mut loss, mut q_sum, mut n_real) = (0.0f32, 0.0f32, 0.0f32);
        for s in 0..t {
            for r in 0..b {
                let i = s * b + r;
                let m = self.batch.mask[i];
                if m == 0.0 {
                    continue;
                }
                let next = &q_tg[(i + b) * na..(i + b + 1) * na];
                let a_star = if self.cfg.double_q {
                    argmax_first(&q_on[(i + b) * na..(i + b + 1) * na])
                } else {
                    argmax_first(next)
                };
                let done = self.batch.terminated[i] as u8 as f32;
                let y = self.batch.reward[i] + (1.0 - done) * self.cfg.gamma * next[a_star];
                let a = self.batch.action[i] as usize;
                let q = q_on[i * na + a];
                let (l, dl) = huber(m * (q - y));
                loss += l * norm;
                self.d_q[i * na + a] = dl * m * norm;
                q_sum += q;
                n_real += 1.0;
            }
        }
        self.nets.backward(&self.d_q, t, self.cfg.threads);
        let clip = self.cfg.max_grad_norm;
        self.nets.step((clip > 0.0).then_some(clip));
        self.last_q = Some(q_sum / n_real.max(1.0));
        loss
    }

    /// Greedy actions of a recurrent policy given its own state: a helper for evaluation
    /// outside training (the state `h`, `c` [n x H] is advanced in place).
    pub fn greedy_step(
        net: &RecurrentQNet,
        obs: &[f32],
        n: usize,
        h: &mut [f32],
        c: &mut [f32],
        ws: &mut Workspace,
        actions: &mut [u8],
    ) {
        net.forward(obs, 1, n, h, c, ws);
        let (hn, cn) = ws.state(1, net.shape.hidden);
        let step = Unroll {
            q: ws.q(),
            h: hn,
            c: cn,
        };
        greedy_and_advance(step, net.shape.outputs, h, c, &mut actions[..n]);
    }
}

/// The greedy action of each of the `actions.len()` rows of a one-step unroll, and the state
/// (`h`, `c` [n x H]) advanced to the unroll's end.
fn greedy_and_advance(
    step: Unroll<'_>,
    n_actions: usize,
    h: &mut [f32],
    c: &mut [f32],
    actions: &mut [u8],
) {
    for (i, a) in actions.iter_mut().enumerate() {
        *a = argmax_first(&step.q[i * n_actions..(i + 1) * n_actions]) as u8;
    }
    h[..step.h.len()].copy_from_slice(step.h);
    c[..step.c.len()].copy_from_slice(step.c);
}

impl Learner for Drqn {
    fn act(&mut self, obs: &[f32], n: usize, explore: bool, actions: &mut [u8]) {
        self.ensure_envs(n);
        let h = self.hidden();
        if self.cfg.start_state == StartState::Stored {
            // The replay keeps the state each step was acted from.
            self.acted_h[..n * h].copy_from_slice(&self.h[..n * h]);
            self.acted_c[..n * h].copy_from_slice(&self.c[..n * h]);
        }
        let eps = if !explore {
            0.0
        } else if self.env_steps < self.cfg.train_start {
            1.0
        } else {
            self.epsilon()
        };
        // The state advances on every query, explored or not (the reference's Flux.Recur).
        let step = self
            .nets
            .forward(Which::Online, obs, 1, n, &self.h[..n * h], &self.c[..n * h]);
        greedy_and_advance(
            step,
            self.n_actions,
            &mut self.h,
            &mut self.c,
            &mut actions[..n],
        );
        for a in actions.iter_mut().take(n) {
            if eps > 0.0 && self.rng.random::<f64>() < eps {
                *a = self.rng.random_range(0..self.n_actions) as u8;
            }
        }
    }

    fn observe(&mut self, obs: &[f32], actions: &[u8], out: &EnvBatch) {
        let n = actions.len();
        self.ensure_envs(n);
        let (d, h) = (self.obs_dim, self.hidden());
        let stored = self.cfg.start_state == StartState::Stored;
        for i in 0..n {
            let p = &mut self.pending[i];
            p.obs.extend_from_slice(&obs[i * d..(i + 1) * d]);
            let next = if out.has_final_obs[i] {
                &out.final_obs[i * d..(i + 1) * d]
            } else {
                &out.obs[i * d..(i + 1) * d]
            };
            p.next_obs.extend_from_slice(next);
            p.action.push(actions[i]);
            p.reward.push(out.reward[i]);
            p.terminated.push(out.terminated[i]);
            if stored {
                p.state.extend_from_slice(&self.acted_h[i * h..(i + 1) * h]);
                p.state.extend_from_slice(&self.acted_c[i * h..(i + 1) * h]);
            }
            if out.has_final_obs[i] {
                // Terminal or cut by the time limit: the episode is stored on its own.
                let len = p.action.len();
                let steps = (0..len).map(|k| Step {
                    obs: &p.obs[k * d..(k + 1) * d],
                    action: p.action[k],
                    reward: p.reward[k],
                    terminated: p.terminated[k],
                    next_obs: &p.next_obs[k * d..(k + 1) * d],
                    state: stored.then(|| &p.state[k * 2 * h..(k + 1) * 2 * h]),
                });
                self.replay.push_episode(steps);
                p.clear();
            }
        }
        self.env_steps += n as u64;
    }

    fn update(&mut self) -> Result<Option<f32>, LearnerError> {
        let mut loss = None;
        if self.env_steps >= self.cfg.train_start && !self.replay.is_empty() {
            while self.trained_until + self.cfg.train_freq <= self.env_steps {
                self.trained_until += self.cfg.train_freq;
                let l = self.train_batch();
                let l = LearnerError::check_loss(l, self.env_steps, self.updates)?;
                loss = Some(l);
                self.updates += 1;
            }
        } else {
            self.trained_until = self.env_steps - self.env_steps % self.cfg.train_freq;
        }
        while self.targeted_until + self.cfg.target_update <= self.env_steps {
            self.targeted_until += self.cfg.target_update;
            self.nets.sync_target();
        }
        if loss.is_some() {
            self.last_loss = loss;
        }
        Ok(loss)
    }

    fn episode_start(&mut self, env: usize) {
        self.ensure_envs(env + 1);
        let h = self.hidden();
        self.h[env * h..(env + 1) * h].fill(0.0);
        self.c[env * h..(env + 1) * h].fill(0.0);
    }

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

    fn save(&self, dir: &Path, with_replay: bool) -> Result<(), CheckpointError> {
        std::fs::create_dir_all(dir).map_err(|cause| CheckpointError::Io {
            path: dir.display().to_string(),
            cause,
        })?;
        let mut t = Tensors::new();
        let mut put = |name: &str, v: &[f32]| {
            t.insert(name.into(), (vec![v.len()], v.to_vec()));
        };
        // The file keeps LSTM and head apart (one Adam over both moves each the same).
        let nets = self.nets.state();
        let nl = self.nets.n_lstm();
        put("online_lstm", &nets.online[..nl]);
        put("online_head", &nets.online[nl..]);
        put("target_lstm", &nets.target[..nl]);
        put("target_head", &nets.target[nl..]);
        put("adam_lstm_m", &nets.adam_m[..nl]);
        put("adam_lstm_v", &nets.adam_v[..nl]);
        put("adam_head_m", &nets.adam_m[nl..]);
        put("adam_head_v", &nets.adam_v[nl..]);
        put("hidden_h", &self.h);
        put("hidden_c", &self.c);
        let replay = with_replay.then(|| {
            let (state, cols, action, terminated) = self.replay.export();
            for (name, col) in [
                "replay_obs",
                "replay_next_obs",
                "replay_reward",
                "replay_state",
            ]
            .iter()
            .zip(cols)
            {
                put(name, col);
            }
            ReplayMeta {
                state,
                action: action.to_vec(),
                terminated: terminated.to_vec(),
                pending: self.pending.clone(),
            }
        });
        let state = DrqnState {
            version: FORMAT_VERSION,
            shape: self.nets.shape().clone(),
            adam_t: [nets.adam_t, nets.adam_t],
            rng: self.rng.clone(),
            env_steps: self.env_steps,
            trained_until: self.trained_until,
            targeted_until: self.targeted_until,
            updates: self.updates,
            replay,
        };
        write_atomic(&dir.join("drqn.safetensors"), &to_safetensors(&t))?;
        write_atomic(
            &dir.join("drqn.json"),
            serde_json::to_string(&state)
                .expect("serialisable")
                .as_bytes(),
        )
    }

    fn load(&mut self, dir: &Path) -> Result<(), CheckpointError> {
        let s: DrqnState = read_json(&dir.join("drqn.json"))?;
        if &s.shape != self.nets.shape() {
            return Err(CheckpointError::Mismatch(format!(
                "recurrent network {:?}, this run has {:?}",
                s.shape,
                self.nets.shape()
            )));
        }
        if s.adam_t[0] != s.adam_t[1] {
            return Err(CheckpointError::Mismatch(format!(
                "Adam steps {:?} of LSTM and head differ",
                s.adam_t
            )));
        }
        let mut t = read_safetensors(&dir.join("drqn.safetensors"))?;
        let nl = self.nets.n_lstm();
        let nh = self.nets.n_params() - nl;
        let mut both = |a: &str, b: &str| -> Result<Vec<f32>, CheckpointError> {
            Ok([take(&mut t, a, &[nl])?, take(&mut t, b, &[nh])?].concat())
        };
        let nets = PairState {
            online: both("online_lstm", "online_head")?,
            target: both("target_lstm", "target_head")?,
            adam_m: both("adam_lstm_m", "adam_head_m")?,
            adam_v: both("adam_lstm_v", "adam_head_v")?,
            adam_t: s.adam_t[0],
        };
        self.nets
            .set_state(nets)
            .map_err(|e| CheckpointError::Mismatch(e.to_string()))?;
        let n = t.get("hidden_h").map_or(0, |x| x.1.len());
        self.h = take(&mut t, "hidden_h", &[n])?;
        self.c = take(&mut t, "hidden_c", &[n])?;
        let envs = n / self.hidden();
        self.acted_h = vec![0.0; n];
        self.acted_c = vec![0.0; n];
        self.pending = vec![Pending::default(); envs];
        if let Some(m) = s.replay {
            let mut col = |name: &str| -> Result<Vec<f32>, CheckpointError> {
                let len = t.get(name).map_or(0, |x| x.1.len());
                take(&mut t, name, &[len])
            };
            let cols = [
                col("replay_obs")?,
                col("replay_next_obs")?,
                col("replay_reward")?,
                col("replay_state")?,
            ];
            self.replay
                .import(m.state, cols, m.action, m.terminated)
                .map_err(CheckpointError::Mismatch)?;
            if m.pending.len() != envs {
                return Err(CheckpointError::Mismatch(format!(
                    "{} pending episodes for {envs} envs",
                    m.pending.len()
                )));
            }
            self.pending = m.pending;
        }
        self.rng = s.rng;
        self.env_steps = s.env_steps;
        self.trained_until = s.trained_until;
        self.targeted_until = s.targeted_until;
        self.updates = s.updates;
        Ok(())
    }
}

#[derive(serde::Serialize, serde::Deserialize)]
struct ReplayMeta {
    state: SeqReplayState,
    action: Vec<u8>,
    terminated: Vec<bool>,
    pending: Vec<Pending>,
}

#[derive(serde::Serialize, serde::Deserialize)]
struct DrqnState {
    version: u32,
    shape: RecurrentShape,
    adam_t: [u64; 2],
    rng: Xoshiro256PlusPlus,
    env_steps: u64,
    trained_until: u64,
    targeted_until: u64,
    updates: u64,
    replay: Option<ReplayMeta>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dqn::{Dqn, DqnConfig};
    use crate::env::VecEnv;
    use crate::learner::train;
    use crate::testenv::Cue;

    #[test]
    fn the_default_replay_ratio_is_double_dqns_eight_sampled_steps_per_env_step() {
        // 32 windows x 40 steps every 160 env steps; 0 keeps train_freq.
        assert_eq!(DrqnConfig::default().effective_train_freq(), 160);
        let off = DrqnConfig {
            replay_ratio: 0.0,
            ..DrqnConfig::default()
        };
        assert_eq!(off.effective_train_freq(), 4);
        let dense = DrqnConfig {
            replay_ratio: 1e9,
            ..DrqnConfig::default()
        };
        assert_eq!(dense.effective_train_freq(), 1);
    }

    fn small(steps: u64) -> DrqnConfig {
        DrqnConfig {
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
            target_update: 500,
            batch_size: 16,
            trace_length: 8,
            eps_fraction: 0.3,
            eps_end: 0.02,
            ..DrqnConfig::default()
        }
    }

    /// Mean return of greedy episodes of the cue env (1 = always right, 0 = chance).
    fn greedy_score<L: Learner>(l: &mut L, env: &mut Cue, episodes: usize) -> f32 {
        let n = env.n_envs();
        let mut out = EnvBatch::new(n, env.obs_dim());
        env.reset(12345, &mut out).unwrap();
        for i in 0..n {
            l.episode_start(i);
        }
        let (mut total, mut done) = (0.0, 0);
        let mut actions = vec![0u8; n];
        while done < episodes {
            let obs = out.obs.clone();
            l.act(&obs, n, false, &mut actions);
            env.step(&actions, &mut out).unwrap();
            for i in 0..n {
                if out.has_final_obs[i] {
                    total += out.episode_return[i];
                    done += 1;
                    l.episode_start(i);
                }
            }
        }
        total / done as f32
    }

    #[test]
    fn drqn_solves_the_memory_task_that_dqn_cannot() {
        let steps = 30_000;
        let mut env = Cue::new(8, 4);
        let mut drqn = Drqn::new(env.obs_dim(), env.n_actions(), small(steps), 1).unwrap();
        train(&mut drqn, &mut env, steps, 7, |_| {}).unwrap();
        let drqn_score = greedy_score(&mut drqn, &mut env, 400);
        assert!(drqn_score > 0.9, "DRQN scores {drqn_score}");

        let mut env = Cue::new(8, 4);
        let cfg = DqnConfig {
            max_steps: steps,
            train_start: 500,
            target_update: 500,
            eps_fraction: 0.3,
            ..DqnConfig::default()
        };
        let mut dqn = Dqn::new(env.obs_dim(), env.n_actions(), cfg, 1).unwrap();
        train(&mut dqn, &mut env, steps, 7, |_| {}).unwrap();
        let dqn_score = greedy_score(&mut dqn, &mut env, 400);
        // The cue is gone when the answer is due: a memoryless policy is at chance (0).
        assert!(dqn_score.abs() < 0.25, "DQN scores {dqn_score}");
    }

    #[test]
    fn checkpoint_resume_continues_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let mut cfg = small(6000);
        cfg.start_state = StartState::Stored;
        cfg.burn_in = 2;
        let run = |stop: Option<u64>, resume: bool| -> Vec<f32> {
            let mut env = Cue::new(4, 3);
            let mut l = Drqn::new(env.obs_dim(), env.n_actions(), cfg.clone(), 3).unwrap();
            let mut trainer = if resume {
                l.load(dir.path()).unwrap();
                env.load_state(&std::fs::read(dir.path().join("env.json")).unwrap());
                crate::learner::Trainer::resume(&env, Default::default())
            } else {
                crate::learner::Trainer::start(&mut l, &mut env, 9).unwrap()
            };
            while l.env_steps() < 6000 {
                trainer.step(&mut l, &mut env).unwrap();
                if Some(l.env_steps()) == stop {
                    l.save(dir.path(), true).unwrap();
                    std::fs::write(dir.path().join("env.json"), env.save_state()).unwrap();
                    return Vec::new();
                }
            }
            l.online().lstm
        };
        let whole = run(None, false);
        run(Some(2000), false);
        let resumed = run(None, true);
        assert_eq!(whole, resumed);
    }

    #[test]
    fn the_update_does_not_depend_on_the_thread_count() {
        let run = |threads: usize| {
            let mut cfg = small(3000);
            cfg.threads = threads;
            let mut env = Cue::new(4, 3);
            let mut l = Drqn::new(env.obs_dim(), env.n_actions(), cfg, 5).unwrap();
            train(&mut l, &mut env, 3000, 1, |_| {}).unwrap();
            let net = l.online();
            (net.lstm, net.head.params)
        };
        assert_eq!(run(1), run(2));
    }

    #[test]
    fn a_corrupt_checkpoint_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let l = Drqn::new(3, 2, small(100), 0).unwrap();
        l.save(dir.path(), false).unwrap();
        std::fs::write(dir.path().join("drqn.safetensors"), b"not a safetensors").unwrap();
        let mut m = Drqn::new(3, 2, small(100), 0).unwrap();
        assert!(m.load(dir.path()).is_err());
        let mut other = small(100);
        other.net.hidden = 8;
        l.save(dir.path(), false).unwrap();
        let mut m = Drqn::new(3, 2, other, 0).unwrap();
        let err = m.load(dir.path()).unwrap_err().to_string();
        assert!(err.contains("recurrent network"), "{err}");
    }
}
