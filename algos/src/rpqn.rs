//! Recurrent PQN (Gallici et al. 2024 with an LSTM, as CleanRL's `pqn_atari_envpool_lstm.py`),
//! read top to bottom: PQN's rollouts, Q(λ) targets and epochs of minibatches (`pqn.rs`, whose
//! rollout, optimiser and clipping it shares) over the native LSTM Q-network
//! (`lstm.rs`, LSTM(15 → 64) → Dense(32, ReLU) → Dense(7)). Each env's hidden state is carried
//! across rollouts and zeroed when its episode starts; training unrolls each env's rollout from
//! the state stored at its first step, so the network is trained from the states it acted from,
//! restarts the state at the episode starts inside the rollout, and back-propagates through the
//! whole rollout. A minibatch is a set of envs (whole sequences), not of transitions.

use crate::argmax::epsilon_greedy;
use crate::checkpoint::{
    read_json, read_safetensors, take, CheckpointError, Tensors, FORMAT_VERSION,
};
use crate::dqn::Exploration;
use crate::env::EnvBatch;
use crate::learner::{Learner, LearnerError, LearnerMetrics};
use crate::lstm::{RecurrentQNet, RecurrentShape, Workspace};
use crate::pqn::{
    check_permutation, clip_global_norm, learner_pool, learning_rate, on_pool, shuffle,
    write_checkpoint, OptimizerState, PqnConfig, PqnConfigError, Rollout, RolloutMeta,
};
use rand::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;
use std::path::Path;

/// The recurrent PQN learner (settings: the `[pqn]` table, with `lstm_hidden` and `lstm_dense`
/// for the network).
pub struct RecurrentPqn {
    pub cfg: PqnConfig,
    net: RecurrentQNet,
    n_envs: usize,
    obs_dim: usize,
    n_actions: usize,
    threads: usize,
    /// the workers of `update` (threads > 1), which runs on one of them (as `Pqn`)
    pool: Option<std::sync::Arc<rayon::ThreadPool>>,
    opt: OptimizerState,
    grad: Vec<f32>,
    rollout: Rollout,
    /// [step x env]: the env's episode started at this step (its state was zeroed before it)
    resets: Vec<bool>,
    /// each env's state before the rollout's first step [env x H]
    h0: Vec<f32>,
    c0: Vec<f32>,
    /// each env's state now, the one its next action is chosen from [env x H]
    h: Vec<f32>,
    c: Vec<f32>,
    /// the env starts an episode at its next step
    fresh: Vec<bool>,
    exploration: Exploration,
    rng: Xoshiro256PlusPlus,
    env_steps: u64,
    updates: u64,
    last_loss: Option<f32>,
    last_q: Option<f32>,
    // working buffers
    act_ws: Workspace,
    train_ws: Workspace,
    acted_max_q: Vec<f32>,
    acted: bool,
    gather: Vec<f32>,
    gather_env: Vec<usize>,
    gather_h: Vec<f32>,
    gather_c: Vec<f32>,
    mb_x: Vec<f32>,
    mb_h0: Vec<f32>,
    mb_c0: Vec<f32>,
    mb_resets: Vec<bool>,
    d_q: Vec<f32>,
    /// env order of the minibatches, shuffled in place each epoch
    order: Vec<u32>,
}

impl RecurrentPqn {
    /// A learner for `n_envs` environments; `threads` (1: the calling thread only) splits the
    /// backward pass in the same two halves whatever its value, so it never changes a result.
    pub fn new(
        obs_dim: usize,
        n_actions: usize,
        n_envs: usize,
        cfg: PqnConfig,
        seed: u64,
        threads: usize,
    ) -> Result<Self, PqnConfigError> {
        cfg.validate_recurrent(n_envs)?;
        if obs_dim == 0 || n_actions == 0 || n_actions > 256 {
            return Err(PqnConfigError::Zero("obs_dim and n_actions (at most 256)"));
        }
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        let shape = RecurrentShape {
            inputs: obs_dim,
            hidden: cfg.lstm_hidden,
            dense: cfg.lstm_dense.clone(),
            outputs: n_actions,
        };
        let net = RecurrentQNet::new(&shape, &mut rng);
        let (np, h, t) = (net.n_params(), cfg.lstm_hidden, cfg.num_steps);
        let b = n_envs / cfg.minibatches;
        Ok(RecurrentPqn {
            exploration: Exploration::new(cfg.max_steps, cfg.eps_fraction, cfg.eps_end),
            opt: OptimizerState::new(np),
            grad: vec![0.0; np],
            rollout: Rollout::new(t, n_envs, obs_dim),
            resets: vec![false; t * n_envs],
            h0: vec![0.0; n_envs * h],
            c0: vec![0.0; n_envs * h],
            h: vec![0.0; n_envs * h],
            c: vec![0.0; n_envs * h],
            fresh: vec![true; n_envs],
            rng,
            env_steps: 0,
            updates: 0,
            last_loss: None,
            last_q: None,
            act_ws: Workspace::default(),
            train_ws: Workspace::default(),
            acted_max_q: vec![0.0; n_envs],
            acted: false,
            gather: vec![0.0; n_envs * obs_dim],
            gather_env: Vec::with_capacity(n_envs),
            gather_h: vec![0.0; n_envs * h],
            gather_c: vec![0.0; n_envs * h],
            mb_x: vec![0.0; t * b * obs_dim],
            mb_h0: vec![0.0; b * h],
            mb_c0: vec![0.0; b * h],
            mb_resets: vec![false; t * b],
            d_q: vec![0.0; t * b * n_actions],
            order: (0..n_envs as u32).collect(),
            net,
            n_envs,
            obs_dim,
            n_actions,
            threads,
            pool: learner_pool(threads, "rpqn"),
            cfg,
        })
    }

    /// The Q-network (the greedy policy).
    pub fn online(&self) -> &RecurrentQNet {
        &self.net
    }

    /// The network's parameters, LSTM then head.
    pub fn params(&self) -> Vec<f32> {
        [self.net.lstm.as_slice(), &self.net.head.params].concat()
    }

    /// Replace the network's parameters (LSTM then head; to restore the best-evaluated ones).
    pub fn set_online(&mut self, params: &[f32]) -> Result<(), CheckpointError> {
        if params.len() != self.net.n_params() {
            return Err(CheckpointError::Mismatch(format!(
                "{} parameters, the network has {}",
                params.len(),
                self.net.n_params()
            )));
        }
        let (l, hd) = params.split_at(self.net.lstm.len());
        self.net.lstm.copy_from_slice(l);
        self.net.head.params.copy_from_slice(hd);
        Ok(())
    }

    /// Run the ε schedule again from 1 over env steps `origin..origin + span`.
    pub fn set_exploration_schedule(&mut self, origin: u64, span: u64) {
        self.exploration.restart(origin, span);
    }

    pub fn epsilon(&self) -> f64 {
        self.exploration.at(self.env_steps)
    }

    // ---- acting --------------------------------------------------------------------------

    /// One step of the LSTM for `k` rows of `x` from the states (`h`, `c`) [k x H]: the
    /// Q-values go to `ws.q()` and the next states to `ws.state(1)`.
    fn step_rows(
        net: &RecurrentQNet,
        x: &[f32],
        k: usize,
        h: &[f32],
        c: &[f32],
        ws: &mut Workspace,
    ) {
        net.forward(x, 1, k, h, c, ws);
    }

    fn max_of(q: &[f32]) -> f32 {
        q.iter().copied().fold(f32::NEG_INFINITY, f32::max)
    }

    /// The acting step on every env from its current state: max Q into `acted_max_q`, the
    /// state after it left in `act_ws.state(1)` (committed by `observe`).
    fn act_all(&mut self, obs: &[f32]) {
        let n = self.n_envs;
        Self::step_rows(&self.net, obs, n, &self.h, &self.c, &mut self.act_ws);
        let na = self.n_actions;
        for e in 0..n {
            self.acted_max_q[e] = Self::max_of(&self.act_ws.q()[e * na..(e + 1) * na]);
        }
    }

    // ---- learning ------------------------------------------------------------------------

    /// One gradient step on the whole rollouts of envs `order[lo..hi]`, unrolled from their
    /// stored start states with the episode starts as resets: loss = mean (Q(o, a) − G)² over
    /// their steps, back-propagated through time, clipped and applied. `None` for a non-finite
    /// loss or gradient (the step is not applied).
    fn gradient_step(&mut self, lo: usize, hi: usize) -> Option<(f32, f32)> {
        let (n, d, na, hd) = (
            self.n_envs,
            self.obs_dim,
            self.n_actions,
            self.cfg.lstm_hidden,
        );
        let (t, b) = (self.rollout.len, hi - lo);
        for (j, &e) in self.order[lo..hi].iter().enumerate() {
            let e = e as usize;
            self.mb_h0[j * hd..(j + 1) * hd].copy_from_slice(&self.h0[e * hd..(e + 1) * hd]);
            self.mb_c0[j * hd..(j + 1) * hd].copy_from_slice(&self.c0[e * hd..(e + 1) * hd]);
            for s in 0..t {
                let (src, dst) = (s * n + e, s * b + j);
                self.mb_x[dst * d..(dst + 1) * d]
                    .copy_from_slice(&self.rollout.obs[src * d..(src + 1) * d]);
                self.mb_resets[dst] = self.resets[src];
            }
        }
        self.net.forward_with_resets(
            &self.mb_x[..t * b * d],
            t,
            b,
            &self.mb_h0[..b * hd],
            &self.mb_c0[..b * hd],
            &self.mb_resets[..t * b],
            &mut self.train_ws,
        );
        let q = self.train_ws.q();
        let rows = t * b;
        let scale = 2.0 / rows as f32;
        self.d_q[..rows * na].fill(0.0);
        let (mut sq, mut qs) = (0.0f64, 0.0f64);
        for (j, &e) in self.order[lo..hi].iter().enumerate() {
            for s in 0..t {
                let (src, row) = (s * n + e as usize, s * b + j);
                let a = self.rollout.action[src] as usize;
                let diff = q[row * na + a] - self.rollout.target[src];
                sq += (diff as f64).powi(2);
                qs += q[row * na + a] as f64;
                self.d_q[row * na + a] = scale * diff;
            }
        }
        let loss = (sq / rows as f64) as f32;
        if !loss.is_finite() {
            return None;
        }
        self.net.backward(
            &self.d_q[..rows * na],
            t,
            &mut self.train_ws,
            &mut self.grad,
            self.threads,
        );
        clip_global_norm(&mut self.grad, self.cfg.max_grad_norm)?;
        let lr = learning_rate(&self.cfg, self.env_steps);
        let nl = self.net.lstm.len();
        // One optimiser over the LSTM and the head, their parameters as one vector.
        let mut params = std::mem::take(&mut self.net.lstm);
        params.extend_from_slice(&self.net.head.params);
        self.opt.step(&self.cfg, lr, &mut params, &self.grad);
        self.net.head.params.copy_from_slice(&params[nl..]);
        params.truncate(nl);
        self.net.lstm = params;
        Some((loss, (qs / rows as f64) as f32))
    }

    /// Targets, then `epochs` passes over the envs in `minibatches` shuffled groups.
    fn learn(&mut self) -> Result<f32, LearnerError> {
        self.rollout
            .compute_targets(self.n_envs, self.cfg.gamma, self.cfg.lambda);
        let (n, k) = (self.n_envs, self.cfg.minibatches);
        let mb = n / k;
        let mut last = None;
        for _ in 0..self.cfg.epochs {
            shuffle(&mut self.order, &mut self.rng);
            for m in 0..k {
                let step = self.gradient_step(m * mb, (m + 1) * mb);
                let (loss, q) = step.ok_or(LearnerError::NonFinite {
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

impl Learner for RecurrentPqn {
    fn act(&mut self, obs: &[f32], n: usize, explore: bool, actions: &mut [u8]) {
        assert_eq!(
            n, self.n_envs,
            "recurrent PQN acts on its {} envs at once",
            self.n_envs
        );
        self.act_all(obs);
        let eps = if explore { self.epsilon() } else { 0.0 };
        epsilon_greedy(
            self.act_ws.q(),
            self.n_actions,
            eps,
            &mut self.rng,
            &mut actions[..n],
        );
        self.acted = true;
    }

    fn observe(&mut self, obs: &[f32], actions: &[u8], out: &EnvBatch) {
        let (n, d, hd) = (self.n_envs, self.obs_dim, self.cfg.lstm_hidden);
        assert_eq!(
            actions.len(),
            n,
            "recurrent PQN observes all {n} of its envs at once"
        );
        if !self.acted {
            self.act_all(obs);
        }
        self.acted = false;
        let t = self.rollout.len;
        if t == 0 {
            // The states this rollout starts from, for its training unroll.
            self.h0.copy_from_slice(&self.h);
            self.c0.copy_from_slice(&self.c);
        }
        for e in 0..n {
            self.resets[t * n + e] = std::mem::take(&mut self.fresh[e]);
        }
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
        // The state after the step acted on.
        let (h1, c1) = self.act_ws.state(1, hd);
        self.h.copy_from_slice(h1);
        self.c.copy_from_slice(c1);
        // Truncated envs bootstrap from max Q of their final observation, one more step of
        // their own state.
        let k = self.gather_env.len();
        if k > 0 {
            for (j, &e) in self.gather_env.iter().enumerate() {
                self.gather_h[j * hd..(j + 1) * hd].copy_from_slice(&self.h[e * hd..(e + 1) * hd]);
                self.gather_c[j * hd..(j + 1) * hd].copy_from_slice(&self.c[e * hd..(e + 1) * hd]);
            }
            Self::step_rows(
                &self.net,
                &self.gather[..k * d],
                k,
                &self.gather_h[..k * hd],
                &self.gather_c[..k * hd],
                &mut self.act_ws,
            );
            let na = self.n_actions;
            for (j, &e) in self.gather_env.iter().enumerate() {
                self.rollout.truncation_value[t * n + e] =
                    Self::max_of(&self.act_ws.q()[j * na..(j + 1) * na]);
            }
        }
        if self.rollout.len == self.cfg.num_steps {
            // The value after the rollout's last step (used only where the episode goes on,
            // so the state is the one that continues).
            Self::step_rows(&self.net, &out.obs, n, &self.h, &self.c, &mut self.act_ws);
            let na = self.n_actions;
            for e in 0..n {
                self.rollout.last_value[e] = Self::max_of(&self.act_ws.q()[e * na..(e + 1) * na]);
            }
        }
        self.env_steps += n as u64;
    }

    fn update(&mut self) -> Result<Option<f32>, LearnerError> {
        if self.rollout.len < self.cfg.num_steps {
            return Ok(None);
        }
        // On a worker of the learner's pool: each `join` of the backward pass then runs one
        // half on this thread, where it went to rayon's global pool and waited.
        let pool = self.pool.clone();
        let loss = on_pool(pool.as_deref(), || self.learn());
        self.rollout.len = 0;
        loss.map(Some)
    }

    fn episode_start(&mut self, env: usize) {
        let hd = self.cfg.lstm_hidden;
        self.h[env * hd..(env + 1) * hd].fill(0.0);
        self.c[env * hd..(env + 1) * hd].fill(0.0);
        self.fresh[env] = true;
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

    fn save(&self, dir: &Path, _with_replay: bool) -> Result<(), CheckpointError> {
        let np = self.net.n_params();
        let (n, hd) = (self.n_envs, self.cfg.lstm_hidden);
        let mut t = Tensors::new();
        t.insert("params".into(), (vec![np], self.params()));
        t.insert("opt_m".into(), (vec![np], self.opt.m.clone()));
        t.insert("opt_v".into(), (vec![np], self.opt.v.clone()));
        for (name, v) in [
            ("h0", &self.h0),
            ("c0", &self.c0),
            ("h", &self.h),
            ("c", &self.c),
        ] {
            t.insert(format!("state_{name}"), (vec![n, hd], v.clone()));
        }
        let rollout = self.rollout.save(n, self.obs_dim, &mut t);
        let cells = self.rollout.len * n;
        let state = RpqnState {
            version: FORMAT_VERSION,
            shape: self.net.shape.clone(),
            n_envs: n,
            opt_t: self.opt.t,
            rng: self.rng.clone(),
            env_steps: self.env_steps,
            updates: self.updates,
            last_loss: self.last_loss,
            last_q: self.last_q,
            rollout,
            resets: self.resets[..cells].to_vec(),
            fresh: self.fresh.clone(),
            order: self.order.clone(),
        };
        write_checkpoint(dir, "rpqn", &t, &state)
    }

    fn load(&mut self, dir: &Path) -> Result<(), CheckpointError> {
        let s: RpqnState = read_json(&dir.join("rpqn.json"))?;
        if s.shape != self.net.shape || s.n_envs != self.n_envs {
            return Err(CheckpointError::Mismatch(format!(
                "network {:?} on {} envs, this run has {:?} on {}",
                s.shape, s.n_envs, self.net.shape, self.n_envs
            )));
        }
        let (n, hd) = (self.n_envs, self.cfg.lstm_hidden);
        let cells = s.rollout.rollout_len * n;
        if s.resets.len() != cells || s.fresh.len() != n {
            return Err(CheckpointError::Mismatch(
                "the stored episode starts do not match the rollout".into(),
            ));
        }
        check_permutation(&s.order, n)?;
        let mut t = read_safetensors(&dir.join("rpqn.safetensors"))?;
        let np = self.net.n_params();
        let params = take(&mut t, "params", &[np])?;
        let m = take(&mut t, "opt_m", &[np])?;
        let v = take(&mut t, "opt_v", &[np])?;
        let mut states = Vec::new();
        for name in ["h0", "c0", "h", "c"] {
            states.push(take(&mut t, &format!("state_{name}"), &[n, hd])?);
        }
        let meta: RolloutMeta = s.rollout;
        self.rollout
            .load(n, self.obs_dim, self.n_actions, meta, &mut t)?;
        self.set_online(&params)?;
        self.opt = OptimizerState { m, v, t: s.opt_t };
        let mut it = states.into_iter();
        (self.h0, self.c0, self.h, self.c) = (
            it.next().expect("four states"),
            it.next().expect("four states"),
            it.next().expect("four states"),
            it.next().expect("four states"),
        );
        self.resets[..cells].copy_from_slice(&s.resets);
        self.fresh = s.fresh;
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

/// What `rpqn.json` holds beside the tensors.
#[derive(serde::Serialize, serde::Deserialize)]
struct RpqnState {
    version: u32,
    shape: RecurrentShape,
    n_envs: usize,
    opt_t: u64,
    rng: Xoshiro256PlusPlus,
    env_steps: u64,
    updates: u64,
    last_loss: Option<f32>,
    last_q: Option<f32>,
    rollout: RolloutMeta,
    resets: Vec<bool>,
    fresh: Vec<bool>,
    order: Vec<u32>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::VecEnv;
    use crate::learner::{train, Trainer};
    use crate::testenv::Cue;

    fn cue_cfg(steps: u64) -> PqnConfig {
        PqnConfig {
            num_steps: 8,
            minibatches: 4,
            epochs: 4,
            lstm_hidden: 16,
            lstm_dense: vec![16],
            learning_rate: 3e-3,
            max_steps: steps,
            ..PqnConfig::default()
        }
    }

    /// Mean return of the greedy policy over the Cue episodes of 100 vector steps.
    fn cue_score(p: &mut RecurrentPqn, delay: u32) -> f32 {
        let n = p.n_envs;
        let mut env = Cue::new(n, delay);
        let mut out = EnvBatch::new(n, 3);
        env.reset(99, &mut out).unwrap();
        for e in 0..n {
            p.episode_start(e);
        }
        let mut a = vec![0u8; n];
        let (mut total, mut episodes) = (0.0, 0);
        for _ in 0..100 {
            let obs = out.obs.clone();
            p.act(&obs, n, false, &mut a);
            env.step(&a, &mut out).unwrap();
            // Commit the state as training does, without learning from it.
            let (h1, c1) = p.act_ws.state(1, p.cfg.lstm_hidden);
            p.h.copy_from_slice(h1);
            p.c.copy_from_slice(c1);
            p.acted = false;
            for e in 0..n {
                if out.has_final_obs[e] {
                    total += out.episode_return[e];
                    episodes += 1;
                    p.episode_start(e);
                }
            }
        }
        total / episodes as f32
    }

    #[test]
    fn recurrent_pqn_solves_the_memory_task() {
        let steps = 60_000;
        let mut env = Cue::new(16, 2);
        let mut p = RecurrentPqn::new(3, 2, 16, cue_cfg(steps), 0, 1).unwrap();
        train(&mut p, &mut env, steps, 0, |_| {}).unwrap();
        // Memoryless PQN scores about 0 here (pqn.rs); remembering the cue scores 1.
        let s = cue_score(&mut p, 2);
        assert!(s > 0.9, "recurrent score {s}");
    }

    fn run(threads: usize, steps: u64) -> RecurrentPqn {
        let mut env = Cue::new(16, 3);
        let mut p = RecurrentPqn::new(3, 2, 16, cue_cfg(steps), 4, threads).unwrap();
        train(&mut p, &mut env, steps, 0, |_| {}).unwrap();
        p
    }

    #[test]
    fn training_does_not_depend_on_the_thread_count() {
        let (a, b) = (run(1, 4096), run(2, 4096));
        assert!(a.updates > 0);
        assert_eq!(a.params(), b.params());
    }

    #[test]
    fn resume_equals_an_uninterrupted_run() {
        let dir = tempfile::tempdir().unwrap();
        let steps = 16 * 40;
        let whole = run(1, steps);
        let mut env = Cue::new(16, 3);
        let mut p = RecurrentPqn::new(3, 2, 16, cue_cfg(steps), 4, 1).unwrap();
        let mut tr = Trainer::start(&mut p, &mut env, 0).unwrap();
        // 13 vector steps: one rollout of 8 learned, 5 steps of the next stored.
        for _ in 0..13 {
            tr.step(&mut p, &mut env).unwrap();
        }
        p.save(dir.path(), true).unwrap();
        let env_state = env.save_state();
        let progress = tr.progress.clone();
        let mut q = RecurrentPqn::new(3, 2, 16, cue_cfg(steps), 99, 2).unwrap();
        q.load(dir.path()).unwrap();
        let mut env2 = Cue::new(16, 3);
        env2.load_state(&env_state);
        let mut tr = Trainer::resume(&env2, progress);
        while q.env_steps() < steps {
            tr.step(&mut q, &mut env2).unwrap();
        }
        assert_eq!(q.params(), whole.params());
        assert_eq!(q.updates, whole.updates);
    }

    #[test]
    fn minibatches_that_do_not_divide_the_envs_are_refused() {
        let cfg = PqnConfig {
            minibatches: 3,
            ..PqnConfig::default()
        };
        let e = RecurrentPqn::new(3, 2, 16, cfg, 0, 1).err().unwrap();
        assert!(
            e.to_string()
                .contains("pqn.minibatches = 3 does not divide the 16 envs"),
            "{e}"
        );
    }
}
