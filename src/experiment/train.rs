//! Training on merge-v0 (spec 9): one `RunConfig` is the source of truth for the TOML file, the
//! CLI's flags and `--set a.b=c`; the resolved config goes to `DIR/config.toml`. The run
//! directory also gets `command.txt`, `metrics.csv`, checkpoints (`checkpoints/step-N/`, the
//! newest named in `checkpoints/LATEST`), `policy.safetensors` and `eval.json`, all written
//! atomically; a run continues from its latest checkpoint exactly (`resume`). The paper's
//! curriculum (spec 8.3) is a list of stages.

use super::error::{ensure, Context, ExperimentError, Result};
use super::observer::Observer;
use super::overrides::tree_of;
use super::policy::{policy_from_safetensors, ObsMode};
use super::{claim_dir, Claim};
use crate::experiment::eval::{evaluate_baseline, summarise, EvalSummary};
use crate::experiment::learn::{MergeVecEnv, Outcomes};
use crate::model::config::ScenarioConfig;
use crate::par::Par;
use coopmerge_algos::backend::{BackendKind, DeviceKind};
use coopmerge_algos::checkpoint::{write_atomic, CheckpointError};
use coopmerge_algos::dqn::{Dqn, DqnConfig};
use coopmerge_algos::drqn::{Drqn, DrqnConfig};
use coopmerge_algos::env::{EnvBatch, VecEnv as _};
use coopmerge_algos::learner::{Learner, LearnerError, LearnerMetrics, TrainProgress, Trainer};
use coopmerge_algos::pqn::{Pqn, PqnConfig};
use coopmerge_algos::rpqn::RecurrentPqn;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Algo {
    /// DQN (the target network picks the bootstrap action)
    Dqn,
    /// Double DQN (the reference's setting)
    Ddqn,
    /// recurrent DRQN (LSTM, sequence replay, Double-Q targets; the `[drqn]` table)
    Drqn,
    /// parallel Q-learning over many envs (LayerNorm MLP, Q(λ) rollouts, no replay and no
    /// target network; the `[pqn]` table)
    Pqn,
    /// recurrent PQN: PQN over the LSTM Q-network, trained through each rollout from the
    /// states it acted from (the `[pqn]` table, `lstm_hidden` and `lstm_dense`)
    Rpqn,
}

impl Algo {
    pub const ALL: [Algo; 5] = [Algo::Dqn, Algo::Ddqn, Algo::Drqn, Algo::Pqn, Algo::Rpqn];

    /// The config name (`dqn`, `ddqn`, `drqn`, `pqn`, `rpqn`).
    pub fn name(self) -> &'static str {
        match self {
            Algo::Dqn => "dqn",
            Algo::Ddqn => "ddqn",
            Algo::Drqn => "drqn",
            Algo::Pqn => "pqn",
            Algo::Rpqn => "rpqn",
        }
    }

    /// The name in tables and figures.
    pub fn label(self) -> &'static str {
        match self {
            Algo::Dqn => "DQN",
            Algo::Ddqn => "Double DQN",
            Algo::Drqn => "DRQN",
            Algo::Pqn => "PQN",
            Algo::Rpqn => "recurrent PQN",
        }
    }

    /// The env count of a run that does not set `train.envs`: the reference's 8 for the
    /// replay learners (each env step is one transition of the replay, so the count changes
    /// nothing but the speed), and for PQN the count measured to train fastest on two cores
    /// (docs/benchmarks.md, "PQN"): its rollouts are envs × `pqn.num_steps` transitions.
    pub fn default_envs(self) -> usize {
        match self {
            Algo::Dqn | Algo::Ddqn | Algo::Drqn => 8,
            Algo::Pqn | Algo::Rpqn => PQN_DEFAULT_ENVS,
        }
    }
}

/// `train.envs` of a PQN run that does not set it.
pub const PQN_DEFAULT_ENVS: usize = 256;

/// One curriculum stage: `steps` env steps with episodes of `min_cars`..=`max_cars` cars.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stage {
    pub steps: u64,
    pub min_cars: usize,
    pub max_cars: usize,
    /// keep the replay buffer from the previous stage (otherwise it starts empty)
    #[serde(default = "yes")]
    pub keep_replay: bool,
    /// run the ε schedule again from 1 over this stage, as a second training run would (the
    /// reference's manual curriculum, spec 8.3); otherwise one schedule spans the whole run
    #[serde(default)]
    pub restart_exploration: bool,
}

fn yes() -> bool {
    true
}

/// Settings of the run itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainSettings {
    pub algo: Algo,
    pub obs: ObsMode,
    /// env steps (transitions) to train for
    pub steps: u64,
    /// parallel environments; unset: the algorithm's default (`Algo::default_envs`: 8 for the
    /// replay learners, 256 for PQN), which the resolved `config.toml` records
    #[serde(skip_serializing_if = "Option::is_none")]
    pub envs: Option<usize>,
    pub seed: u64,
    /// env worker threads (results do not depend on it)
    pub threads: usize,
    /// env steps between checkpoints (0: only at the end)
    pub checkpoint_every: u64,
    /// keep the replay buffer in checkpoints (needed for an exact resume)
    pub checkpoint_replay: bool,
    /// env steps between greedy evaluations that keep the best weights (0: off)
    pub eval_every: u64,
    /// episodes of each of those evaluations
    pub eval_episodes: usize,
    /// episodes of the final evaluation
    pub final_eval_episodes: usize,
    /// curriculum stages in order (e.g. mixed traffic, then dense); empty: the scenario's car
    /// range throughout. Their steps must add up to `steps`; one ε schedule spans the run
    /// unless a stage restarts it.
    pub curriculum: Vec<Stage>,
}

impl Default for TrainSettings {
    fn default() -> Self {
        TrainSettings {
            algo: Algo::Ddqn,
            obs: ObsMode::Plain,
            steps: 3_000_000,
            envs: None,
            seed: 0,
            threads: 1,
            checkpoint_every: 500_000,
            checkpoint_replay: true,
            eval_every: 0,
            eval_episodes: 200,
            final_eval_episodes: 1000,
            curriculum: Vec::new(),
        }
    }
}

/// Everything a run depends on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    pub train: TrainSettings,
    pub dqn: DqnConfig,
    pub drqn: DrqnConfig,
    pub pqn: PqnConfig,
    pub scenario: ScenarioConfig,
}

/// The evaluation seed of a run's periodic greedy evaluations (apart from training's).
const PERIODIC_EVAL_SEED_OFFSET: u64 = 2_000_000;
/// The evaluation seed of a run's final evaluation.
pub const FINAL_EVAL_SEED_OFFSET: u64 = 1_000_000;

impl RunConfig {
    /// The defaults as a TOML tree, for `overrides::Sources::resolve`.
    pub fn defaults_tree() -> toml::Value {
        tree_of(&RunConfig::default())
    }

    /// Apply the observation mode and check every value.
    pub fn finish(&mut self) -> Result<()> {
        // A belief filter puts the belief in the observation's cooperation slots: with another
        // input the run would train on the belief under that input's name.
        ensure!(
            self.train.obs == ObsMode::Belief || self.scenario.belief.is_none(),
            "train.obs = \"{}\" with a [scenario.belief] filter: the belief input is train.obs = \"belief\" (--obs belief)",
            self.train.obs.name()
        );
        self.train.obs.apply(&mut self.scenario);
        self.dqn.double_q = self.train.algo == Algo::Ddqn;
        self.dqn.max_steps = self.train.steps;
        self.drqn.max_steps = self.train.steps;
        self.pqn.max_steps = self.train.steps;
        let envs = *self
            .train
            .envs
            .get_or_insert_with(|| self.train.algo.default_envs());
        self.scenario.validate()?;
        let t = &self.train;
        ensure!(t.steps > 0, "train.steps must be at least 1");
        ensure!(envs > 0, "train.envs must be at least 1");
        ensure!(
            crate::par::threads_ok(t.threads),
            "train.threads must be in 1..={}, got {}",
            crate::par::MAX_THREADS,
            t.threads
        );
        if matches!(t.algo, Algo::Pqn | Algo::Rpqn) {
            if t.algo == Algo::Rpqn {
                self.pqn.validate_recurrent(envs)?;
            } else {
                self.pqn.validate(envs)?;
            }
            let native = |b: &coopmerge_algos::backend::BackendConfig| {
                b.kind == BackendKind::Native && b.device == DeviceKind::Cpu
            };
            ensure!(
                native(&self.dqn.backend) && native(&self.drqn.backend),
                "PQN runs on the native CPU backend only (--backend/--device, dqn.backend and \
                 drqn.backend are for the replay learners)"
            );
        }
        ensure!(
            self.dqn.batch_size > 0 && self.dqn.train_freq > 0 && self.dqn.target_update > 0,
            "dqn.batch_size, dqn.train_freq and dqn.target_update must be at least 1"
        );
        ensure!(
            self.dqn.buffer_size >= self.dqn.batch_size,
            "dqn.buffer_size must hold at least one batch"
        );
        let r = &self.drqn;
        ensure!(
            r.batch_size > 0
                && r.train_freq > 0
                && r.target_update > 0
                && r.trace_length > 0
                && r.buffer_size > 0
                && r.net.hidden > 0,
            "drqn.batch_size, train_freq, target_update, trace_length, buffer_size and net.hidden must be at least 1"
        );
        ensure!(
            r.replay_ratio.is_finite() && r.replay_ratio >= 0.0,
            "drqn.replay_ratio = {} must be 0 (use drqn.train_freq) or positive",
            r.replay_ratio
        );
        ensure!(
            r.max_grad_norm.is_finite() && r.max_grad_norm >= 0.0,
            "drqn.max_grad_norm = {} must be 0 (no clipping) or positive",
            r.max_grad_norm
        );
        if !t.curriculum.is_empty() {
            let total: u64 = t.curriculum.iter().map(|s| s.steps).sum();
            ensure!(
                total == t.steps,
                "train.steps = {} but the curriculum stages add up to {total}",
                t.steps
            );
            for (k, s) in t.curriculum.iter().enumerate() {
                let mut c = self.scenario.clone();
                c.min_cars = s.min_cars;
                c.max_cars = s.max_cars;
                c.validate()
                    .with_context(|| format!("train.curriculum[{k}]"))?;
            }
        }
        Ok(())
    }

    /// The memory the run takes once its learner and envs exist (finished, so `train.envs` is
    /// set): the envs, the replay buffer (with a second copy while a checkpoint that keeps it
    /// is written) or the rollout, and the networks with their gradients and optimiser moments.
    /// `train_run` refuses a run that does not fit the machine before allocating any of it.
    pub fn memory_estimate(&self) -> crate::mem::Estimate {
        use crate::mem::product;
        use crate::model::observation::OBS_DIM;
        let t = &self.train;
        let envs = t.envs.unwrap_or(t.algo.default_envs());
        let mut e = crate::vecenv::VecEnv::memory_estimate(
            &self.scenario,
            envs,
            crate::vecenv::Engine::Batch,
        );
        let obs = OBS_DIM as u64;
        // obs and next obs as f32, the action, reward and terminated flag
        let transition = 2 * obs * 4 + 6;
        let layers = |sizes: &[usize]| -> u64 {
            sizes.windows(2).fold(0u64, |n, w| {
                n.saturating_add(product(&[w[0] as u64 + 1, w[1] as u64]))
            })
        };
        // weights, target copy, gradient and Adam's two moments, f32
        let nets = |params: u64| product(&[params, 5 * 4]);
        match t.algo {
            Algo::Dqn | Algo::Ddqn => {
                let d = &self.dqn;
                let per = if d.prioritized_replay { 8 + 16 } else { 0 };
                let replay = product(&[d.buffer_size as u64, transition + per]);
                e.add("replay", replay);
                if t.checkpoint_replay {
                    e.add("replay checkpoint", replay);
                }
                e.add("networks", nets(layers(&d.net.sizes)));
            }
            Algo::Drqn => {
                let d = &self.drqn;
                let h = d.net.hidden as u64;
                let state = if d.start_state == coopmerge_algos::seqreplay::StartState::Stored {
                    2 * h * 4
                } else {
                    0
                };
                let replay = product(&[d.buffer_size as u64, transition + state]);
                e.add("replay", replay);
                if t.checkpoint_replay {
                    e.add("replay checkpoint", replay);
                }
                let lstm = product(&[4 * h, obs + h + 1]);
                let mut head = vec![h as usize];
                head.extend(&d.net.dense);
                head.push(d.net.outputs);
                e.add("networks", nets(lstm.saturating_add(layers(&head))));
                // the unrolled batch: gates and states of every step of every sequence
                let steps = product(&[d.batch_size as u64, (d.trace_length + d.burn_in) as u64]);
                e.add("unroll", product(&[steps, 8 * h * 4]));
            }
            Algo::Pqn | Algo::Rpqn => {
                let p = &self.pqn;
                let cells = product(&[envs as u64, p.num_steps as u64]);
                // obs, action, reward, flags, max Q, truncation value and target per cell
                e.add("rollout", product(&[cells, obs * 4 + 19]));
                let mut sizes = vec![OBS_DIM];
                if t.algo == Algo::Rpqn {
                    let h = p.lstm_hidden as u64;
                    e.add("networks", nets(product(&[4 * h, obs + h + 1])));
                    e.add("unroll", product(&[cells, 8 * h * 4]));
                    sizes = vec![p.lstm_hidden];
                    sizes.extend(&p.lstm_dense);
                } else {
                    sizes.extend(&p.hidden);
                }
                sizes.push(crate::model::action::N_ACTIONS);
                e.add("head", nets(layers(&sizes)));
            }
        }
        e
    }

    /// `memory_estimate` against the machine's available memory: `Err` names the estimate.
    pub fn check_memory(&self, available: Option<u64>) -> Result<()> {
        self.memory_estimate().check(available).map_err(|m| {
            ExperimentError::Invalid(format!(
                "this {} run {m}; lower train.envs, the replay's buffer_size or the rollout's num_steps",
                self.train.algo.name()
            ))
        })
    }

    /// The config saved in run directory `dir`, checked.
    pub fn load(dir: &Path) -> Result<Self> {
        let path = dir.join(CONFIG_FILE);
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("{}: no {CONFIG_FILE}", dir.display()))?;
        let mut cfg: RunConfig =
            toml::from_str(&text).with_context(|| format!("{}: corrupt", path.display()))?;
        cfg.finish()?;
        Ok(cfg)
    }

    /// The default run directory, `runs/merge-v0__ALGO__OBS__seedK__UNIXTIME`.
    pub fn default_dir(&self) -> PathBuf {
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        PathBuf::from(format!(
            "runs/{}__{}__{}__seed{}__{now}",
            crate::model::config::SCENARIO_ID,
            self.train.algo.name(),
            self.train.obs.name(),
            self.train.seed
        ))
    }
}

/// The learner of a run: the loop below is the same for every algorithm.
enum Agent {
    Dqn(Box<Dqn>),
    Drqn(Box<Drqn>),
    Pqn(Box<Pqn>),
    Rpqn(Box<RecurrentPqn>),
}

impl Agent {
    /// The learner of `cfg` (finished, so `train.envs` is set).
    fn new(cfg: &RunConfig, obs_dim: usize, n_actions: usize) -> Result<Self> {
        let seed = cfg.train.seed;
        Ok(match cfg.train.algo {
            Algo::Dqn | Algo::Ddqn => Agent::Dqn(Box::new(Dqn::new(
                obs_dim,
                n_actions,
                cfg.dqn.clone(),
                seed,
            )?)),
            Algo::Drqn => Agent::Drqn(Box::new(Drqn::new(
                obs_dim,
                n_actions,
                cfg.drqn.clone(),
                seed,
            )?)),
            Algo::Pqn => Agent::Pqn(Box::new(Pqn::new(
                obs_dim,
                n_actions,
                cfg.train.envs.expect("a finished config sets train.envs"),
                cfg.pqn.clone(),
                seed,
                cfg.train.threads,
            )?)),
            Algo::Rpqn => Agent::Rpqn(Box::new(RecurrentPqn::new(
                obs_dim,
                n_actions,
                cfg.train.envs.expect("a finished config sets train.envs"),
                cfg.pqn.clone(),
                seed,
                cfg.train.threads,
            )?)),
        })
    }

    fn learner(&mut self) -> &mut dyn Learner {
        match self {
            Agent::Dqn(d) => d.as_mut(),
            Agent::Drqn(d) => d.as_mut(),
            Agent::Pqn(d) => d.as_mut(),
            Agent::Rpqn(d) => d.as_mut(),
        }
    }

    fn learner_ref(&self) -> &dyn Learner {
        match self {
            Agent::Dqn(d) => d.as_ref(),
            Agent::Drqn(d) => d.as_ref(),
            Agent::Pqn(d) => d.as_ref(),
            Agent::Rpqn(d) => d.as_ref(),
        }
    }

    /// PQN acts on the env's step helpers (`MergeVecEnv::helpers`), which its actions come
    /// between: a pool of its own slept through each step and was woken for each action.
    fn share_env_threads(&mut self, env: &MergeVecEnv) {
        if let (Agent::Pqn(p), Some(pool)) = (self, env.helpers()) {
            p.share_acting_pool(Some(pool));
        }
    }

    fn placement(&self) -> String {
        match self {
            Agent::Dqn(d) => d.placement(),
            Agent::Drqn(d) => d.placement(),
            Agent::Pqn(_) | Agent::Rpqn(_) => "native".into(),
        }
    }

    fn set_exploration_schedule(&mut self, origin: u64, span: u64) {
        match self {
            Agent::Dqn(d) => d.set_exploration_schedule(origin, span),
            Agent::Drqn(d) => d.set_exploration_schedule(origin, span),
            Agent::Pqn(d) => d.set_exploration_schedule(origin, span),
            Agent::Rpqn(d) => d.set_exploration_schedule(origin, span),
        }
    }

    fn clear_replay(&mut self) {
        match self {
            Agent::Dqn(d) => d.clear_replay(),
            Agent::Drqn(d) => d.clear_replay(),
            // No replay: each rollout is learned from once and dropped.
            Agent::Pqn(_) | Agent::Rpqn(_) => {}
        }
    }

    /// The greedy policy's network as safetensors (the layout `eval --policy` loads).
    fn policy_bytes(&self) -> Vec<u8> {
        match self {
            Agent::Dqn(d) => d.online().to_safetensors(),
            Agent::Drqn(d) => d.online().to_safetensors(),
            Agent::Pqn(d) => d.online().to_safetensors(),
            Agent::Rpqn(d) => d.online().to_safetensors(),
        }
    }

    /// The online network's parameters, flat (to keep the best-evaluated weights).
    fn params(&self) -> Vec<f32> {
        match self {
            Agent::Dqn(d) => d.online().params,
            Agent::Drqn(d) => {
                let net = d.online();
                [net.lstm, net.head.params].concat()
            }
            Agent::Pqn(d) => d.online().params.clone(),
            Agent::Rpqn(d) => d.params(),
        }
    }

    fn set_params(&mut self, p: &[f32]) -> Result<()> {
        match self {
            Agent::Dqn(d) => d.set_online(p)?,
            Agent::Drqn(d) => d.set_online(p)?,
            Agent::Pqn(d) => d.set_online(p)?,
            Agent::Rpqn(d) => d.set_online(p)?,
        }
        Ok(())
    }
}

/// `Learner` by delegation, so `Trainer` drives either algorithm.
impl Learner for Agent {
    fn act(&mut self, obs: &[f32], n: usize, explore: bool, actions: &mut [u8]) {
        self.learner().act(obs, n, explore, actions)
    }
    fn observe(&mut self, obs: &[f32], actions: &[u8], out: &EnvBatch) {
        self.learner().observe(obs, actions, out)
    }
    fn update(&mut self) -> Result<Option<f32>, LearnerError> {
        self.learner().update()
    }
    fn episode_start(&mut self, env: usize) {
        self.learner().episode_start(env)
    }
    fn env_steps(&self) -> u64 {
        self.learner_ref().env_steps()
    }
    fn metrics(&self) -> LearnerMetrics {
        self.learner_ref().metrics()
    }
    fn save(&self, dir: &Path, with_replay: bool) -> Result<(), CheckpointError> {
        self.learner_ref().save(dir, with_replay)
    }
    fn load(&mut self, dir: &Path) -> Result<(), CheckpointError> {
        self.learner().load(dir)
    }
}

/// The loop's own state in a checkpoint.
#[derive(Serialize, Deserialize)]
struct LoopState {
    version: u32,
    progress: TrainProgress,
    best_return: Option<f64>,
    best_params: Option<Vec<f32>>,
    metrics: String,
    /// the returns of the episodes finished since the last metrics row, and where that row
    /// was: the next row after a resume covers the same episodes as without the stop.
    /// (Checkpoints written before 2026-12-20 lack them; their first row after a resume
    /// covers the episodes since the checkpoint only.)
    #[serde(default)]
    log_window: Vec<f32>,
    #[serde(default)]
    log_mark: Option<LogMark>,
    /// the curriculum stage last applied (its car range, its exploration schedule): a resume
    /// applies this one and lets the loop make the next transition, as the run without the stop
    /// made it. (A checkpoint taken at a stage's first step holds the stage before; resumed as
    /// the new stage, its transition, which clears the replay where `keep_replay = false`, was
    /// skipped: found by the kill harness on `reproduce`, 2026-12-20. Older checkpoints lack it
    /// and resume in the stage of their step, as they did.)
    #[serde(default)]
    stage: Option<usize>,
}

/// The env steps and outcome counts at the last metrics row.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
struct LogMark {
    env_steps: u64,
    episodes: u64,
    collisions: u64,
    goals: u64,
    timeouts: u64,
}

/// The trained network in a run directory (written last, atomically: a run with it is done).
pub const POLICY_FILE: &str = "policy.safetensors";
/// The run's report (`TrainReport`) in its directory.
pub const REPORT_FILE: &str = "eval.json";
/// The resolved config in a run directory.
pub const CONFIG_FILE: &str = "config.toml";

const METRICS_HEADER: &str = "env_steps,episodes,charts/episodic_return,rollout/exploration_rate,losses/td_loss,losses/q_values,train/collision_rate,train/timeout_rate,eval/collision_rate,eval/timeout_rate,eval/success_rate,eval/avg_steps,time/env_sps,wall_s\n";

/// What a finished run reports (also `DIR/eval.json`, written through `TrainReport::json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrainReport {
    pub algo: Algo,
    /// the best periodic evaluation's mean return (with `train.eval_every`)
    pub best_eval_return: Option<f64>,
    pub env_steps: u64,
    /// the final greedy evaluation (none when `train.final_eval_episodes` is 0)
    pub eval: Option<EvalSummary>,
    pub eval_seed: u64,
    pub obs: ObsMode,
    pub scenario: &'static str,
    /// the wall time of the training in the call that finished it
    pub train_seconds_this_session: f64,
}

impl TrainReport {
    /// The report as JSON with every object's keys sorted, nested ones included: the layout
    /// `eval.json` and `coopmerge train`'s output have always had.
    pub fn json(&self) -> serde_json::Value {
        serde_json::to_value(self).expect("a report serialises")
    }
}

/// The one field of a stored report that later stages read back.
#[derive(Deserialize)]
pub(crate) struct StoredTrainTime {
    pub train_seconds_this_session: f64,
}

fn save_checkpoint(
    dir: &Path,
    agent: &Agent,
    env: &MergeVecEnv,
    state: &LoopState,
    with_replay: bool,
) -> Result<()> {
    let name = format!("step-{}", agent.env_steps());
    let ck = dir.join("checkpoints").join(&name);
    agent.save(&ck, with_replay)?;
    env.save(&ck)?;
    write_atomic(
        &ck.join("loop.json"),
        serde_json::to_string(state)?.as_bytes(),
    )?;
    write_atomic(&dir.join("checkpoints").join("LATEST"), name.as_bytes())?;
    // Keep the newest two checkpoints.
    let mut old: Vec<(u64, PathBuf)> = std::fs::read_dir(dir.join("checkpoints"))?
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            e.file_name()
                .to_str()?
                .strip_prefix("step-")?
                .parse()
                .ok()
                .map(|n: u64| (n, e.path()))
        })
        .collect();
    old.sort();
    for (_, p) in old.iter().rev().skip(2) {
        std::fs::remove_dir_all(p).ok();
    }
    Ok(())
}

fn evaluate(cfg: &RunConfig, agent: &Agent, episodes: usize, seed: u64) -> Result<EvalSummary> {
    let policy = policy_from_safetensors(&agent.policy_bytes())?;
    Ok(summarise(&evaluate_baseline(
        &cfg.scenario,
        policy,
        episodes,
        seed,
        Par::threads(cfg.train.threads),
        &|_| {},
    )))
}

/// A new run of `cfg` in `dir` (created; `config.toml` and `command.txt` written first). A
/// directory that holds a run already is refused: its checkpoints and results would be
/// overwritten, or mixed with the new run's.
pub fn train(
    cfg: &RunConfig,
    dir: &Path,
    command: &str,
    obs: &dyn Observer,
) -> Result<TrainReport> {
    ensure!(
        !dir.join(CONFIG_FILE).exists(),
        "{} holds a run already (its config.toml): continue it with --resume {}, or use another --out",
        dir.display(),
        dir.display()
    );
    // Refused before the directory is made: a run too large leaves nothing to clean up.
    cfg.check_memory(crate::mem::available_bytes())?;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    write_atomic(&dir.join(CONFIG_FILE), toml::to_string(cfg)?.as_bytes())?;
    write_atomic(&dir.join("command.txt"), command.as_bytes())?;
    train_run(cfg, dir, false, "train", obs)
}

/// Continue the interrupted run in `dir` from its latest checkpoint, optionally on another
/// backend or device (checkpoints do not depend on the backend).
pub fn resume(
    dir: &Path,
    backend: Option<BackendKind>,
    device: Option<DeviceKind>,
    command: &str,
    obs: &dyn Observer,
) -> Result<TrainReport> {
    let text = std::fs::read_to_string(dir.join(CONFIG_FILE))
        .with_context(|| format!("--resume {}: no config.toml", dir.display()))?;
    let mut cfg: RunConfig =
        toml::from_str(&text).with_context(|| format!("{}/config.toml", dir.display()))?;
    for b in [&mut cfg.dqn.backend, &mut cfg.drqn.backend] {
        b.kind = backend.unwrap_or(b.kind);
        b.device = device.unwrap_or(b.device);
    }
    cfg.finish()?;
    write_atomic(&dir.join("command-resume.txt"), command.as_bytes())?;
    // A run stopped before its first checkpoint has only its config: it starts again from
    // step 0, which gives the bits it would have had (the seed is in the config).
    let from_checkpoint = dir.join("checkpoints/LATEST").exists();
    if !from_checkpoint {
        obs.note(&format!(
            "{}: no checkpoint yet; training again from step 0",
            dir.display()
        ));
    }
    train_run(&cfg, dir, from_checkpoint, "train", obs)
}

/// Load checkpoint `ck` into `agent` and `env`, returning the loop's state.
fn restore(ck: &Path, agent: &mut Agent, env: &mut MergeVecEnv) -> Result<LoopState> {
    agent.load(ck)?;
    env.load(ck)?;
    let state: LoopState = coopmerge_algos::checkpoint::read_json(&ck.join("loop.json"))?;
    Ok(state)
}

/// Load checkpoint directory `ck` of a run of `cfg` (finished) into a new learner and env, as
/// `--resume` does before it trains on, and return the env steps it holds: `Ok` says the
/// checkpoint is whole and fits the config. (The fuzz target `checkpoint` runs every mutated
/// checkpoint through this.)
pub fn load_checkpoint(cfg: &RunConfig, ck: &Path) -> Result<u64> {
    let t = &cfg.train;
    let envs = t.envs.unwrap_or(t.algo.default_envs());
    cfg.check_memory(crate::mem::available_bytes())?;
    let mut env = MergeVecEnv::new(cfg.scenario.clone(), envs, Par::Seq)?;
    let mut agent = Agent::new(cfg, env.obs_dim(), env.n_actions())?;
    restore(ck, &mut agent, &mut env)?;
    policy_from_safetensors(&agent.policy_bytes())?;
    Ok(agent.env_steps())
}

/// Train (or, with `resume`, continue from the latest checkpoint in `dir`) the run `cfg`
/// describes, writing the run directory; returns the report also written to `eval.json` (whose
/// greedy evaluation is skipped when `train.final_eval_episodes` is 0). `label` names the task
/// for the observer.
pub fn train_run(
    cfg: &RunConfig,
    dir: &Path,
    resume: bool,
    label: &str,
    obs: &dyn Observer,
) -> Result<TrainReport> {
    let t = cfg.train.clone();
    let envs = t.envs.unwrap_or(t.algo.default_envs());
    cfg.check_memory(crate::mem::available_bytes())?;
    let mut env = MergeVecEnv::new(cfg.scenario.clone(), envs, Par::threads(t.threads))?;
    let mut agent = Agent::new(cfg, env.obs_dim(), env.n_actions())?;
    agent.share_env_threads(&env);
    let placement = agent.placement();
    if placement != "native" {
        obs.note(&format!("networks on {placement}"));
    }
    let outcomes = env.outcomes();
    let mut state = LoopState {
        version: coopmerge_algos::checkpoint::FORMAT_VERSION,
        progress: TrainProgress::default(),
        best_return: None,
        best_params: None,
        metrics: METRICS_HEADER.to_string(),
        log_window: Vec::new(),
        log_mark: None,
        stage: None,
    };
    let learner_error = |e: coopmerge_algos::env::EnvError| ExperimentError::Other(e.to_string());
    let mut trainer = if resume {
        let latest = std::fs::read_to_string(dir.join("checkpoints/LATEST"))
            .context("--resume: no checkpoint in the run directory")?;
        let ck = dir.join("checkpoints").join(latest.trim());
        state = restore(&ck, &mut agent, &mut env)?;
        obs.note(&format!(
            "resuming {} at {} env steps",
            dir.display(),
            agent.env_steps()
        ));
        Trainer::resume(&env, state.progress.clone())
    } else {
        Trainer::start(&mut agent, &mut env, t.seed).map_err(learner_error)?
    };

    // Curriculum: the stage of the current env step, applied before every vector step.
    let stage_at = |steps: u64| -> Option<usize> {
        let mut end = 0;
        for (k, s) in t.curriculum.iter().enumerate() {
            end += s.steps;
            if steps < end {
                return Some(k);
            }
        }
        t.curriculum.len().checked_sub(1)
    };
    // The ε schedule of stage k: restarted at the latest restarting stage up to k.
    let schedule = |agent: &mut Agent, k: usize| {
        let mut origin = 0;
        let mut span = t.steps;
        for (j, s) in t.curriculum[..=k].iter().enumerate() {
            if s.restart_exploration {
                origin = t.curriculum[..j].iter().map(|s| s.steps).sum();
                span = s.steps;
            }
        }
        agent.set_exploration_schedule(origin, span);
    };
    let mut stage = None;
    let applied = match state.stage.take() {
        Some(k) if resume => Some(k),
        _ => stage_at(agent.env_steps()),
    };
    if let Some(now) = applied {
        for s in &t.curriculum[..=now] {
            env.set_car_range(s.min_cars, s.max_cars)?;
        }
        schedule(&mut agent, now);
        stage = Some(now);
    }
    let log_every = (t.steps / 200).max(1000);
    let mut next_log = (agent.env_steps() / log_every + 1) * log_every;
    let next_multiple = |every: u64| {
        agent
            .env_steps()
            .checked_div(every)
            .map_or(u64::MAX, |k| (k + 1) * every)
    };
    let mut next_ckpt = next_multiple(t.checkpoint_every);
    let mut next_eval = next_multiple(t.eval_every);
    // The metrics window continues where the checkpoint left it (empty on a new run).
    let (mut window, mut last) = (
        std::mem::take(&mut state.log_window),
        match state.log_mark.take() {
            Some(m) => (
                m.env_steps,
                Outcomes {
                    episodes: m.episodes,
                    collisions: m.collisions,
                    goals: m.goals,
                    timeouts: m.timeouts,
                },
                0.0f64,
            ),
            None => (agent.env_steps(), *outcomes.lock().unwrap(), 0.0f64),
        },
    );
    let mark_of = |last: &(u64, Outcomes, f64)| LogMark {
        env_steps: last.0,
        episodes: last.1.episodes,
        collisions: last.1.collisions,
        goals: last.1.goals,
        timeouts: last.1.timeouts,
    };
    let task = obs.task(label, t.steps);
    let start = Instant::now();
    while agent.env_steps() < t.steps {
        let now = stage_at(agent.env_steps());
        if now != stage {
            let k = now.expect("stages only advance");
            let s = &t.curriculum[k];
            env.set_car_range(s.min_cars, s.max_cars)?;
            if !s.keep_replay {
                agent.clear_replay();
            }
            schedule(&mut agent, k);
            obs.note(&format!(
                "curriculum stage {k} at {} env steps: {}-{} cars",
                agent.env_steps(),
                s.min_cars,
                s.max_cars
            ));
            stage = now;
        }
        let p = trainer
            .step(&mut agent, &mut env)
            .map_err(learner_error)?
            .clone();
        window.extend_from_slice(&p.finished_returns);
        let mut eval_cols: Option<[String; 4]> = None;
        if p.env_steps >= next_eval {
            next_eval += t.eval_every;
            // Greedy evaluation on seeds apart from training; the best weights are kept.
            let s = evaluate(
                cfg,
                &agent,
                t.eval_episodes,
                t.seed + PERIODIC_EVAL_SEED_OFFSET,
            )?;
            eval_cols = Some([
                (s.collision_pct / 100.0).to_string(),
                (s.timeout_pct / 100.0).to_string(),
                (s.success_pct / 100.0).to_string(),
                s.avg_steps.to_string(),
            ]);
            // A NaN average would win the first comparison and lose every later one, keeping
            // its weights as the "best" for good: it can only be a defect, so it stops the run.
            ensure!(
                s.avg_return.is_finite(),
                "the evaluation at {} env steps gave a non-finite average return {}",
                p.env_steps,
                s.avg_return
            );
            if state.best_return.is_none_or(|b| s.avg_return > b) {
                state.best_return = Some(s.avg_return);
                state.best_params = Some(agent.params());
            }
        }
        if p.env_steps >= next_log || p.env_steps >= t.steps || eval_cols.is_some() {
            let eval_cols = eval_cols.unwrap_or_default();
            next_log = next_log.max((p.env_steps / log_every + 1) * log_every);
            let o = *outcomes.lock().unwrap();
            let m = agent.metrics();
            let done = (o.episodes - last.1.episodes).max(1) as f64;
            let wall = start.elapsed().as_secs_f64();
            let [e0, e1, e2, e3] = eval_cols;
            state.metrics += &super::csv_record([
                p.env_steps.to_string(),
                p.episodes.to_string(),
                (window.iter().sum::<f32>() / window.len().max(1) as f32).to_string(),
                m.exploration_rate.to_string(),
                m.td_loss.map_or(String::new(), |l| l.to_string()),
                m.q_values.map_or(String::new(), |q| q.to_string()),
                ((o.collisions - last.1.collisions) as f64 / done).to_string(),
                ((o.timeouts - last.1.timeouts) as f64 / done).to_string(),
                e0,
                e1,
                e2,
                e3,
                ((p.env_steps - last.0) as f64 / (wall - last.2).max(1e-9)).to_string(),
                wall.to_string(),
            ]);
            let status = format!(
                "eps {:.3}  collisions {:.1} %  time-outs {:.1} %",
                m.exploration_rate,
                100.0 * (o.collisions - last.1.collisions) as f64 / done,
                100.0 * (o.timeouts - last.1.timeouts) as f64 / done
            );
            window.clear();
            last = (p.env_steps, o, wall);
            task.set(p.env_steps, &status);
        }
        if p.env_steps >= next_ckpt {
            next_ckpt += t.checkpoint_every;
            state.progress = p.clone();
            state.log_window.clone_from(&window);
            state.log_mark = Some(mark_of(&last));
            state.stage = stage;
            write_atomic(&dir.join("metrics.csv"), state.metrics.as_bytes())?;
            save_checkpoint(dir, &agent, &env, &state, t.checkpoint_replay)?;
        }
    }
    task.finish();
    let train_s = start.elapsed().as_secs_f64();
    state.progress = trainer.progress.clone();
    state.log_window.clone_from(&window);
    state.log_mark = Some(mark_of(&last));
    state.stage = stage;
    write_atomic(&dir.join("metrics.csv"), state.metrics.as_bytes())?;
    save_checkpoint(dir, &agent, &env, &state, t.checkpoint_replay)?;
    if let Some(best) = &state.best_params {
        // The reference restores the best-evaluated weights at the end (spec 9.2).
        agent.set_params(best)?;
    }
    let policy_path = dir.join(POLICY_FILE);
    write_atomic(&policy_path, &agent.policy_bytes())?;
    obs.note(&format!(
        "trained to {} env steps in {train_s:.1} s this session; policy in {}",
        agent.env_steps(),
        policy_path.display()
    ));
    let eval_seed = t.seed + FINAL_EVAL_SEED_OFFSET;
    let eval = if t.final_eval_episodes > 0 {
        Some(evaluate(cfg, &agent, t.final_eval_episodes, eval_seed)?)
    } else {
        None
    };
    let report = TrainReport {
        algo: t.algo,
        best_eval_return: state.best_return,
        env_steps: agent.env_steps(),
        eval,
        eval_seed,
        obs: t.obs,
        scenario: crate::model::config::SCENARIO_ID,
        train_seconds_this_session: train_s,
    };
    write_atomic(
        &dir.join(REPORT_FILE),
        serde_json::to_string_pretty(&report.json())?.as_bytes(),
    )?;
    // Drawn from metrics.csv once the run's results are safe: a figure that cannot be drawn
    // costs the figure, not the run.
    #[cfg(feature = "figures")]
    if let Err(e) = write_learning_curves(dir, &t, &state.metrics) {
        obs.note(&format!("learning curves not drawn: {e}"));
    }
    Ok(report)
}

/// `learning_curves.png` and `.svg` of a run from its metrics (none for a run too short to
/// log a row).
#[cfg(feature = "figures")]
fn write_learning_curves(dir: &Path, t: &TrainSettings, metrics: &str) -> Result<()> {
    let points = super::figures::curve_of_metrics(metrics)?;
    if points.is_empty() {
        return Ok(());
    }
    let runs = [(format!("{} ({})", t.algo.label(), t.obs.name()), points)];
    for ext in ["png", "svg"] {
        super::figures::learning_curves(&runs, &dir.join(format!("learning_curves.{ext}")))?;
    }
    Ok(())
}

/// Train `run` in `dir` unless that run is finished there; an interrupted one continues from its
/// latest checkpoint. A directory holding another config is an error, not overwritten.
pub fn train_or_resume(run: &RunConfig, dir: &Path, label: &str, obs: &dyn Observer) -> Result<()> {
    let claim = claim_dir(
        dir,
        CONFIG_FILE,
        run,
        |old: &mut RunConfig| old.finish(),
        |_| {
            format!(
                "{} was trained with another config; use another --out or remove it",
                dir.display()
            )
        },
    )?;
    if claim == Claim::Resumed && dir.join(REPORT_FILE).exists() && dir.join(POLICY_FILE).exists() {
        obs.note(&format!("{label}: finished earlier, kept"));
        return Ok(());
    }
    let resume = claim == Claim::Resumed && dir.join("checkpoints/LATEST").exists();
    let report = train_run(run, dir, resume, label, obs)?;
    obs.note(&format!(
        "{label}: {} env steps in {:.1} s",
        report.env_steps, report.train_seconds_this_session
    ));
    Ok(())
}

/// The training loop's speed (`coopmerge bench train`): env steps per second of the whole
/// loop and the share of each of its parts.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrainBench {
    pub algo: Algo,
    pub obs: ObsMode,
    pub envs: usize,
    pub threads: usize,
    pub env_steps: u64,
    pub seconds: f64,
    pub env_steps_per_s: f64,
    /// the learner choosing actions (the batched forward and ε-greedy)
    pub act_share: f64,
    /// the batch engine stepping the envs
    pub env_share: f64,
    /// the learner storing the step (PQN: its rollout, with the bootstrap values)
    pub observe_share: f64,
    /// gradient updates (PQN: the Q(λ) targets and the epochs over the rollout)
    pub update_share: f64,
    pub updates: u64,
    /// CPU model and cores
    pub machine: String,
}

/// Time `cfg`'s training loop (no checkpoints, logs or evaluations) over `train.steps` env
/// steps, after a warm-up of a tenth as many that is not timed (buffers grow, replay learners
/// pass their uniform warm-up).
pub fn bench_train(cfg: &RunConfig) -> Result<TrainBench> {
    let mut cfg = cfg.clone();
    cfg.finish()?;
    let t = &cfg.train;
    let envs = t.envs.unwrap_or(t.algo.default_envs());
    let mut env = MergeVecEnv::new(cfg.scenario.clone(), envs, Par::threads(t.threads))?;
    let mut agent = Agent::new(&cfg, env.obs_dim(), env.n_actions())?;
    agent.share_env_threads(&env);
    let learner_error = |e: coopmerge_algos::env::EnvError| ExperimentError::Other(e.to_string());
    let mut out = EnvBatch::new(envs, env.obs_dim());
    env.reset(t.seed, &mut out).map_err(learner_error)?;
    let mut obs = out.obs.clone();
    let mut actions = vec![0u8; envs];
    let mut clock = [0.0f64; 4];
    let warm_up = t.steps / 10;
    let mut timed_from = None;
    let start = Instant::now();
    while agent.env_steps() < warm_up + t.steps {
        if timed_from.is_none() && agent.env_steps() >= warm_up {
            timed_from = Some((Instant::now(), agent.env_steps(), agent.metrics().updates));
            clock = [0.0; 4];
        }
        let t0 = Instant::now();
        agent.act(&obs, envs, true, &mut actions);
        let t1 = Instant::now();
        env.step(&actions, &mut out).map_err(learner_error)?;
        let t2 = Instant::now();
        agent.observe(&obs, &actions, &out);
        let t3 = Instant::now();
        agent
            .update()
            .map_err(|e| ExperimentError::Other(e.to_string()))?;
        let t4 = Instant::now();
        for (c, (a, b)) in clock
            .iter_mut()
            .zip([(t0, t1), (t1, t2), (t2, t3), (t3, t4)])
        {
            *c += (b - a).as_secs_f64();
        }
        for i in 0..envs {
            if out.has_final_obs[i] {
                agent.episode_start(i);
            }
        }
        obs.copy_from_slice(&out.obs);
    }
    let (t0, steps0, updates0) = timed_from.unwrap_or((start, 0, 0));
    let seconds = t0.elapsed().as_secs_f64();
    let env_steps = agent.env_steps() - steps0;
    let total: f64 = clock.iter().sum::<f64>().max(1e-12);
    Ok(TrainBench {
        algo: t.algo,
        obs: t.obs,
        envs,
        threads: t.threads,
        env_steps,
        seconds,
        env_steps_per_s: env_steps as f64 / seconds,
        act_share: clock[0] / total,
        env_share: clock[1] / total,
        observe_share: clock[2] / total,
        update_share: clock[3] / total,
        updates: agent.metrics().updates - updates0,
        machine: super::machine_info(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_training_benchmark_accounts_for_every_part_of_the_loop() {
        let mut cfg = RunConfig::default();
        cfg.train.algo = Algo::Pqn;
        cfg.train.envs = Some(16);
        cfg.train.steps = 16 * 64;
        cfg.pqn.num_steps = 8;
        cfg.pqn.minibatches = 2;
        let b = bench_train(&cfg).unwrap();
        assert_eq!(b.env_steps, 16 * 64);
        // A tenth of the steps warm up untimed: 64 timed vector steps are 8 rollouts, each
        // 4 epochs of 2 minibatches.
        assert_eq!(b.updates, 8 * 4 * 2);
        let shares = b.act_share + b.env_share + b.observe_share + b.update_share;
        assert!((shares - 1.0).abs() < 1e-9 && b.update_share > 0.0, "{b:?}");
    }

    #[test]
    fn an_unset_env_count_is_the_algorithms_default_and_recorded() {
        let mut cfg = RunConfig::default();
        cfg.train.algo = Algo::Pqn;
        cfg.finish().unwrap();
        assert_eq!(cfg.train.envs, Some(PQN_DEFAULT_ENVS));
        let text = toml::to_string(&cfg).unwrap();
        assert!(text.contains("envs = 256"), "{text}");
        let mut ddqn = RunConfig::default();
        ddqn.finish().unwrap();
        assert_eq!(ddqn.train.envs, Some(8));
    }

    #[test]
    fn pqn_settings_that_cannot_run_are_refused_by_name() {
        let mut cfg = RunConfig::default();
        cfg.train.algo = Algo::Pqn;
        cfg.train.envs = Some(3);
        cfg.pqn.num_steps = 5;
        let e = cfg.finish().unwrap_err().to_string();
        assert!(
            e.contains("pqn.minibatches = 64 does not divide the rollout of 3 envs x 5 steps"),
            "{e}"
        );
        // The same settings are no concern of another learner.
        cfg.train.algo = Algo::Ddqn;
        cfg.finish().unwrap();
        let mut tch = RunConfig::default();
        tch.train.algo = Algo::Pqn;
        tch.dqn.backend.kind = BackendKind::Tch;
        let e = tch.finish().unwrap_err().to_string();
        assert!(e.contains("PQN runs on the native CPU backend only"), "{e}");
    }

    #[test]
    fn algorithm_names_are_the_config_names() {
        // Run directories (`ALGO-OBS-seedK`, `merge-v0__ALGO__OBS__...`) are named by these.
        for a in Algo::ALL {
            assert_eq!(toml::Value::try_from(a).unwrap().as_str(), Some(a.name()));
        }
    }
}
