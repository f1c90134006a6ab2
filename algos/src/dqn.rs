//! DQN and Double DQN (spec 9.2, 9.3) in one place: ε-greedy acting with the linear schedule,
//! a uniform warm-up, a replay buffer (uniform or prioritized, behind one trait), one batch
//! every `train_freq` env steps, a hard target copy every `target_update` env steps, and the
//! loss. Defaults are the reference's settings (spec 9.1); `double_q` turns Double DQN on.

use crate::argmax::{argmax_first, epsilon_greedy};
use crate::backend::{BackendConfig, BackendError, MlpPair, PairState, Which};
use crate::checkpoint::{
    read_json, read_safetensors, take, to_safetensors, write_atomic, CheckpointError, Tensors,
    FORMAT_VERSION,
};
use crate::env::EnvBatch;
use crate::learner::{Learner, LearnerError, LearnerMetrics};
use crate::qnet::{huber, QNet, QNetConfig};
use crate::replay::{
    Batch, PrioritizedConfig, PrioritizedReplay, Replay, ReplayState, Transition, UniformReplay,
};
use rand::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;
use std::path::Path;

/// How the importance weight enters the loss.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LossKind {
    /// mean Huber(w·δ): the reference's (the weight inside the Huber function)
    HuberOfWeighted,
    /// mean w·Huber(δ): the standard prioritized-replay loss
    WeightedHuber,
}

/// What the target-copy period counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TargetUnit {
    Steps,
    Episodes,
}

/// DQN settings; `Default` is the reference's (spec 9.1, 9.3).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DqnConfig {
    pub net: QNetConfig,
    /// total env steps of the run (for the ε schedule)
    pub max_steps: u64,
    pub buffer_size: usize,
    /// env steps of uniform random warm-up before learning
    pub train_start: u64,
    /// env steps per gradient step
    pub train_freq: u64,
    /// env steps (or episodes, see `target_update_unit`) per hard target copy
    pub target_update: u64,
    /// what `target_update` counts: env steps (the reference) or episodes (the paper's text)
    pub target_update_unit: TargetUnit,
    pub batch_size: usize,
    pub gamma: f32,
    pub eps_fraction: f64,
    pub eps_end: f64,
    pub double_q: bool,
    /// prioritized replay (the reference) or uniform replay
    pub prioritized_replay: bool,
    /// options of prioritized replay
    pub per: PrioritizedConfig,
    pub loss: LossKind,
    /// clip the gradient to this global L2 norm (the reference does not clip)
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_grad_norm: Option<f32>,
    /// which implementation computes the networks (native CPU kernels or libtorch)
    pub backend: BackendConfig,
}

impl Default for DqnConfig {
    fn default() -> Self {
        DqnConfig {
            net: QNetConfig::default(),
            max_steps: 3_000_000,
            buffer_size: 400_000,
            train_start: 1000,
            train_freq: 4,
            target_update: 5000,
            target_update_unit: TargetUnit::Steps,
            batch_size: 32,
            gamma: 0.95,
            eps_fraction: 0.5,
            eps_end: 0.01,
            double_q: true,
            prioritized_replay: true,
            per: PrioritizedConfig::default(),
            loss: LossKind::HuberOfWeighted,
            max_grad_norm: None,
            backend: BackendConfig::default(),
        }
    }
}

/// ε(t) = 1 − (1 − ε_end)·t / (fraction·T) until fraction·T, then ε_end (spec 9.2).
pub fn epsilon(t: u64, max_steps: u64, fraction: f64, eps_end: f64) -> f64 {
    let horizon = fraction * max_steps as f64;
    if (t as f64) < horizon {
        1.0 - (1.0 - eps_end) * t as f64 / horizon
    } else {
        eps_end
    }
}

/// The linear ε schedule of spec 9.2 over env steps `origin..origin + span`: the whole run, or
/// one curriculum stage trained as a new run (the reference's manual curriculum, spec 8.3).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Exploration {
    pub origin: u64,
    pub span: u64,
    pub fraction: f64,
    pub end: f64,
}

impl Exploration {
    pub fn new(span: u64, fraction: f64, end: f64) -> Self {
        Exploration {
            origin: 0,
            span,
            fraction,
            end,
        }
    }

    /// Run the schedule again from 1, over `origin..origin + span`. It is a function of the
    /// stage, not state: a resumed run sets it again from the stage.
    pub fn restart(&mut self, origin: u64, span: u64) {
        self.origin = origin;
        self.span = span.max(1);
    }

    /// ε after `env_steps` env steps.
    pub fn at(&self, env_steps: u64) -> f64 {
        epsilon(
            env_steps.saturating_sub(self.origin),
            self.span,
            self.fraction,
            self.end,
        )
    }
}

/// A DQN / Double DQN learner.
pub struct Dqn {
    pub cfg: DqnConfig,
    /// online and target networks with Adam, on the configured backend
    nets: MlpPair,
    replay: Box<dyn Replay + Send>,
    rng: Xoshiro256PlusPlus,
    n_actions: usize,
    obs_dim: usize,
    env_steps: u64,
    /// env steps already accounted for by updates / target copies
    trained_until: u64,
    targeted_until: u64,
    batch: Batch,
    d_out: Vec<f32>,
    /// Q_target(o′, a*) per row of the batch
    next_value: Vec<f32>,
    td: Vec<f32>,
    a_star: Vec<usize>,
    updates: u64,
    last_loss: Option<f32>,
    last_q: Option<f32>,
    /// episodes ended so far (for target updates counted in episodes)
    episodes: u64,
    targeted_episodes: u64,
    /// hard target copies so far
    pub target_copies: u64,
    exploration: Exploration,
}

impl Dqn {
    /// A learner whose networks are initialised from `seed` (the same first weights on every
    /// backend); an error where the configured backend is not available.
    pub fn new(
        obs_dim: usize,
        n_actions: usize,
        mut cfg: DqnConfig,
        seed: u64,
    ) -> Result<Self, BackendError> {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        cfg.net.sizes[0] = obs_dim;
        *cfg.net.sizes.last_mut().unwrap() = n_actions;
        let nets = MlpPair::init(&cfg.net.sizes, &mut rng, (&cfg.net).into(), &cfg.backend)?;
        let replay: Box<dyn Replay + Send> = if cfg.prioritized_replay {
            Box::new(PrioritizedReplay::new(
                cfg.buffer_size,
                obs_dim,
                cfg.per.clone(),
            ))
        } else {
            Box::new(UniformReplay::new(cfg.buffer_size, obs_dim))
        };
        Ok(Dqn {
            nets,
            replay,
            rng,
            n_actions,
            obs_dim,
            env_steps: 0,
            trained_until: 0,
            targeted_until: 0,
            batch: Batch::default(),
            d_out: Vec::new(),
            next_value: Vec::new(),
            td: Vec::new(),
            a_star: Vec::new(),
            updates: 0,
            last_loss: None,
            last_q: None,
            episodes: 0,
            targeted_episodes: 0,
            target_copies: 0,
            exploration: Exploration::new(cfg.max_steps, cfg.eps_fraction, cfg.eps_end),
            cfg,
        })
    }

    /// Where the networks run: `native` or `libtorch <device>`.
    pub fn placement(&self) -> String {
        self.nets.placement()
    }

    /// A host copy of the online network (the greedy policy).
    pub fn online(&self) -> QNet {
        self.nets.net(Which::Online)
    }

    /// A host copy of the target network.
    pub fn target(&self) -> QNet {
        self.nets.net(Which::Target)
    }

    /// Replace the online network's parameters (flat, `QNet` layout).
    pub fn set_online(&mut self, params: &[f32]) -> Result<(), BackendError> {
        self.nets.set_online(params)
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

    /// One gradient step on a sampled batch; returns the mean loss.
    fn train_batch(&mut self) -> f32 {
        let (b, na, gamma) = (self.cfg.batch_size, self.n_actions, self.cfg.gamma);
        self.replay.sample(b, &mut self.rng, &mut self.batch);
        // Target: y = r + (1 − terminated)·γ·Q_target(o′, a*), a* from the online net (Double
        // DQN) or the target net (DQN).
        self.a_star.clear();
        if self.cfg.double_q {
            let q_next_online = self.nets.forward(Which::Online, &self.batch.next_obs, b);
            self.a_star
                .extend(q_next_online.chunks_exact(na).map(argmax_first));
        }
        let q_next_target = self.nets.forward(Which::Target, &self.batch.next_obs, b);
        if !self.cfg.double_q {
            self.a_star
                .extend(q_next_target.chunks_exact(na).map(argmax_first));
        }
        self.next_value.clear();
        self.next_value.extend(
            q_next_target
                .chunks_exact(na)
                .zip(&self.a_star)
                .map(|(q, &a)| q[a]),
        );
        // Loss on Q_online(o, a): the backend keeps this pass for the backward one.
        let q = self.nets.forward_train(&self.batch.obs, b);
        self.d_out.clear();
        self.d_out.resize(b * na, 0.0);
        self.td.clear();
        let mut loss = 0.0;
        let mut q_taken = 0.0;
        for i in 0..b {
            let bootstrap = if self.batch.terminated[i] {
                0.0
            } else {
                gamma * self.next_value[i]
            };
            let y = self.batch.reward[i] + bootstrap;
            let a = self.batch.action[i] as usize;
            let delta = q[i * na + a] - y;
            q_taken += q[i * na + a] / b as f32;
            let w = self.batch.weight[i];
            let (l, dl) = match self.cfg.loss {
                LossKind::HuberOfWeighted => {
                    let (l, g) = huber(w * delta);
                    (l, g * w)
                }
                LossKind::WeightedHuber => {
                    let (l, g) = huber(delta);
                    (w * l, w * g)
                }
            };
            loss += l / b as f32;
            self.d_out[i * na + a] = dl / b as f32;
            self.td.push(delta);
        }
        self.nets.backward(&self.d_out, b);
        self.nets.step(self.cfg.max_grad_norm);
        self.replay.update_priorities(&self.batch.index, &self.td);
        self.updates += 1;
        self.last_loss = Some(loss);
        self.last_q = Some(q_taken);
        loss
    }
}

/// The non-tensor part of a DQN checkpoint (`dqn.json`).
#[derive(serde::Serialize, serde::Deserialize)]
struct DqnState {
    version: u32,
    sizes: Vec<usize>,
    double_q: bool,
    env_steps: u64,
    trained_until: u64,
    targeted_until: u64,
    adam_t: u64,
    rng: Xoshiro256PlusPlus,
    updates: u64,
    episodes: u64,
    targeted_episodes: u64,
    target_copies: u64,
    replay: Option<ReplayMeta>,
}

#[derive(serde::Serialize, serde::Deserialize)]
struct ReplayMeta {
    capacity: usize,
    len: usize,
    next: usize,
    action: Vec<u8>,
    terminated: Vec<bool>,
    priorities: Vec<f64>,
    max_priority: f64,
    samples: u64,
}

impl Dqn {
    /// Write a checkpoint into `dir` (`dqn.safetensors` + `dqn.json`): both networks, Adam's
    /// moments and step, the counters, the RNG, and with `with_replay` the whole replay buffer,
    /// so that loading it continues the run exactly.
    pub fn save(&self, dir: &Path, with_replay: bool) -> Result<(), CheckpointError> {
        std::fs::create_dir_all(dir).map_err(|cause| CheckpointError::Io {
            path: dir.display().to_string(),
            cause,
        })?;
        let n = self.nets.n_params();
        let nets = self.nets.state();
        let mut tensors = Tensors::new();
        tensors.insert("online".into(), (vec![n], nets.online));
        tensors.insert("target".into(), (vec![n], nets.target));
        tensors.insert("adam_m".into(), (vec![n], nets.adam_m));
        tensors.insert("adam_v".into(), (vec![n], nets.adam_v));
        let replay = with_replay.then(|| {
            let s = self.replay.export();
            tensors.insert("replay_obs".into(), (vec![s.len, s.dim], s.obs));
            tensors.insert("replay_next_obs".into(), (vec![s.len, s.dim], s.next_obs));
            tensors.insert("replay_reward".into(), (vec![s.len], s.reward));
            ReplayMeta {
                capacity: s.capacity,
                len: s.len,
                next: s.next,
                action: s.action,
                terminated: s.terminated,
                priorities: s.priorities,
                max_priority: s.max_priority,
                samples: s.samples,
            }
        });
        let state = DqnState {
            version: FORMAT_VERSION,
            sizes: self.nets.sizes().to_vec(),
            double_q: self.cfg.double_q,
            env_steps: self.env_steps,
            trained_until: self.trained_until,
            targeted_until: self.targeted_until,
            adam_t: nets.adam_t,
            rng: self.rng.clone(),
            updates: self.updates,
            episodes: self.episodes,
            targeted_episodes: self.targeted_episodes,
            target_copies: self.target_copies,
            replay,
        };
        write_atomic(&dir.join("dqn.safetensors"), &to_safetensors(&tensors))?;
        write_atomic(
            &dir.join("dqn.json"),
            serde_json::to_string(&state)
                .expect("serialisable")
                .as_bytes(),
        )
    }

    /// Restore a checkpoint written by `save` into a learner built with the same settings.
    pub fn load(&mut self, dir: &Path) -> Result<(), CheckpointError> {
        let state: DqnState = read_json(&dir.join("dqn.json"))?;
        if state.sizes != self.nets.sizes() {
            return Err(CheckpointError::Mismatch(format!(
                "network {:?}, this run has {:?}",
                state.sizes,
                self.nets.sizes()
            )));
        }
        let mut t = read_safetensors(&dir.join("dqn.safetensors"))?;
        let n = self.nets.n_params();
        let nets = PairState {
            online: take(&mut t, "online", &[n])?,
            target: take(&mut t, "target", &[n])?,
            adam_m: take(&mut t, "adam_m", &[n])?,
            adam_v: take(&mut t, "adam_v", &[n])?,
            adam_t: state.adam_t,
        };
        if let Some(m) = state.replay {
            let d = self.obs_dim;
            let s = ReplayState {
                dim: d,
                capacity: m.capacity,
                len: m.len,
                next: m.next,
                obs: take(&mut t, "replay_obs", &[m.len, d])?,
                next_obs: take(&mut t, "replay_next_obs", &[m.len, d])?,
                action: m.action,
                reward: take(&mut t, "replay_reward", &[m.len])?,
                terminated: m.terminated,
                priorities: m.priorities,
                max_priority: m.max_priority,
                samples: m.samples,
            };
            self.replay.import(s).map_err(CheckpointError::Mismatch)?;
        }
        self.nets
            .set_state(nets)
            .map_err(|e| CheckpointError::Mismatch(e.to_string()))?;
        self.env_steps = state.env_steps;
        self.trained_until = state.trained_until;
        self.targeted_until = state.targeted_until;
        self.rng = state.rng;
        self.updates = state.updates;
        self.episodes = state.episodes;
        self.targeted_episodes = state.targeted_episodes;
        self.target_copies = state.target_copies;
        Ok(())
    }
}

impl Learner for Dqn {
    fn act(&mut self, obs: &[f32], n: usize, explore: bool, actions: &mut [u8]) {
        let eps = if !explore {
            0.0
        } else if self.env_steps < self.cfg.train_start {
            1.0
        } else {
            self.epsilon()
        };
        let q = self.nets.forward(Which::Online, obs, n);
        epsilon_greedy(q, self.n_actions, eps, &mut self.rng, &mut actions[..n]);
    }

    fn observe(&mut self, obs: &[f32], actions: &[u8], out: &EnvBatch) {
        let d = self.obs_dim;
        for (i, &action) in actions.iter().enumerate() {
            let next = if out.has_final_obs[i] {
                &out.final_obs[i * d..(i + 1) * d]
            } else {
                &out.obs[i * d..(i + 1) * d]
            };
            self.replay.push(Transition {
                obs: &obs[i * d..(i + 1) * d],
                action,
                reward: out.reward[i],
                next_obs: next,
                terminated: out.terminated[i],
            });
        }
        self.env_steps += actions.len() as u64;
        self.episodes += out.has_final_obs[..actions.len()]
            .iter()
            .filter(|&&e| e)
            .count() as u64;
    }

    fn update(&mut self) -> Result<Option<f32>, LearnerError> {
        let mut loss = None;
        // One batch per `train_freq` env steps past the warm-up, however many envs step at once.
        while self.env_steps >= self.cfg.train_start
            && self.trained_until + self.cfg.train_freq <= self.env_steps
        {
            self.trained_until += self.cfg.train_freq;
            if self.trained_until >= self.cfg.train_start {
                // A non-finite loss put its TD errors into the priorities too: stop before
                // the next checkpoint keeps them.
                let l = self.train_batch();
                let l = LearnerError::check_loss(l, self.env_steps, self.updates)?;
                loss = Some(l);
            }
        }
        match self.cfg.target_update_unit {
            TargetUnit::Steps => {
                while self.targeted_until + self.cfg.target_update <= self.env_steps {
                    self.targeted_until += self.cfg.target_update;
                    self.nets.sync_target();
                    self.target_copies += 1;
                }
            }
            TargetUnit::Episodes => {
                while self.targeted_episodes + self.cfg.target_update <= self.episodes {
                    self.targeted_episodes += self.cfg.target_update;
                    self.nets.sync_target();
                    self.target_copies += 1;
                }
            }
        }
        Ok(loss)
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

    fn save(&self, dir: &Path, with_replay: bool) -> Result<(), CheckpointError> {
        Dqn::save(self, dir, with_replay)
    }

    fn load(&mut self, dir: &Path) -> Result<(), CheckpointError> {
        Dqn::load(self, dir)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::VecEnv;
    use crate::learner::train;
    use crate::testenv::Chain;

    #[test]
    fn a_non_finite_td_loss_stops_the_run_with_an_error() {
        // Issue 34: a NaN TD error used to become a NaN priority and NaN weights, silently.
        let cfg = DqnConfig {
            train_start: 4,
            train_freq: 1,
            batch_size: 4,
            buffer_size: 16,
            ..DqnConfig::default()
        };
        let mut d = Dqn::new(3, 2, cfg, 0).unwrap();
        let mut out = EnvBatch::new(1, 3);
        out.reward[0] = f32::NAN;
        let obs = vec![0.1f32; 3];
        let mut err = None;
        for _ in 0..8 {
            d.observe(&obs, &[0], &out);
            if let Err(e) = d.update() {
                err = Some(e);
                break;
            }
        }
        let e = err.expect("the NaN reward reaches a batch");
        assert!(e.to_string().contains("non-finite TD loss"), "{e}");
    }

    #[test]
    fn epsilon_schedule_spec_9_2() {
        assert!((epsilon(750_000, 3_000_000, 0.5, 0.01) - 0.505).abs() < 1e-12);
        assert_eq!(epsilon(0, 3_000_000, 0.5, 0.01), 1.0);
        assert_eq!(epsilon(2_000_000, 3_000_000, 0.5, 0.01), 0.01);
    }

    #[test]
    fn a_restarted_exploration_schedule_runs_from_one_over_its_stage() {
        let cfg = DqnConfig {
            max_steps: 3_000_000,
            ..DqnConfig::default()
        };
        let mut d = Dqn::new(3, 2, cfg, 0).unwrap();
        d.env_steps = 1_500_000;
        assert_eq!(d.epsilon(), 0.01);
        // The second of two 1.5e6-step stages, as a new run: ε(0) = 1, ε(375 000) = 0.505.
        d.set_exploration_schedule(1_500_000, 1_500_000);
        assert_eq!(d.epsilon(), 1.0);
        d.env_steps = 1_875_000;
        assert!((d.epsilon() - 0.505).abs() < 1e-12);
        d.env_steps = 2_250_000;
        assert_eq!(d.epsilon(), 0.01);
    }

    fn solves_chain(double_q: bool, prioritized: bool) {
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
            double_q,
            prioritized_replay: prioritized,
            ..DqnConfig::default()
        };
        let mut dqn = Dqn::new(env.obs_dim(), env.n_actions(), cfg, 7).unwrap();
        let greedy_right = |dqn: &mut Dqn| {
            (1..7)
                .filter(|&cell| {
                    let mut obs = vec![0.0f32; 8];
                    obs[cell] = 1.0;
                    let mut a = [9u8];
                    dqn.act(&obs, 1, false, &mut a);
                    a[0] == 1
                })
                .count()
        };
        assert!(
            greedy_right(&mut dqn) < 6,
            "the untrained network must not already solve it"
        );
        train(&mut dqn, &mut env, 12_000, 0, |_| {}).unwrap();
        // Greedy from every interior cell: always right.
        for cell in 1..7 {
            let mut obs = vec![0.0f32; 8];
            obs[cell] = 1.0;
            let mut a = [9u8];
            dqn.act(&obs, 1, false, &mut a);
            assert_eq!(
                a[0], 1,
                "cell {cell}: double {double_q}, prioritized {prioritized}"
            );
        }
    }

    #[test]
    fn target_copies_count_episodes_when_asked() {
        let cfg = DqnConfig {
            net: QNetConfig {
                sizes: vec![3, 4, 2],
                ..QNetConfig::default()
            },
            buffer_size: 100,
            train_start: 1,
            target_update: 3,
            target_update_unit: TargetUnit::Episodes,
            ..DqnConfig::default()
        };
        let mut dqn = Dqn::new(3, 2, cfg, 1).unwrap();
        let mut env = Chain::new(2, 3, 10);
        crate::learner::train(&mut dqn, &mut env, 300, 0, |_| {}).unwrap();
        assert!(dqn.episodes >= 30, "{}", dqn.episodes);
        assert_eq!(
            dqn.target_copies,
            dqn.episodes / 3,
            "one copy per 3 episodes"
        );
    }

    #[test]
    fn dqn_solves_the_chain() {
        solves_chain(false, false);
    }

    #[test]
    fn double_dqn_with_prioritized_replay_solves_the_chain() {
        solves_chain(true, true);
    }
}
