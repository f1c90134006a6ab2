//! `coopmerge train`: DQN / Double DQN on merge-v0 (spec 9). One `RunConfig` is the source of
//! truth for the TOML file (`--config`), the flags and `--set a.b=c`; the resolved config goes to
//! `DIR/config.toml`. The run directory also gets `command.txt`, `metrics.csv`, checkpoints
//! (`checkpoints/step-N/`, the newest named in `checkpoints/LATEST`), `policy.safetensors` and
//! `eval.json`, all written atomically; `--resume DIR` continues an interrupted run exactly.

use super::eval::ObsMode;
use super::progress::Progress;
use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use coopmerge::config::ScenarioConfig;
use coopmerge::eval::{evaluate_baseline, summarise, EvalSummary};
use coopmerge::learn::MergeVecEnv;
use coopmerge::par::Par;
use coopmerge_algos::checkpoint::write_atomic;
use coopmerge_algos::dqn::{Dqn, DqnConfig};
use coopmerge_algos::drqn::{Drqn, DrqnConfig};
use coopmerge_algos::env::VecEnv as _;
use coopmerge_algos::learner::{Learner, TrainProgress, Trainer};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Algo {
    /// DQN (the target network picks the bootstrap action)
    Dqn,
    /// Double DQN (the reference's setting)
    Ddqn,
    /// recurrent DRQN (LSTM, sequence replay, Double-Q targets; the `[drqn]` table)
    Drqn,
}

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
    /// parallel environments
    pub envs: usize,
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
            envs: 8,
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
    pub scenario: ScenarioConfig,
}

#[derive(Args)]
pub struct TrainArgs {
    #[arg(long, value_enum)]
    algo: Option<Algo>,
    /// what the agent observes
    #[arg(long, value_enum)]
    obs: Option<ObsMode>,
    /// main-lane traffic preset
    #[arg(long, value_enum)]
    traffic: Option<coopmerge::config::Traffic>,
    /// belief filter and encoding (with --obs belief)
    #[arg(long, value_enum)]
    belief: Option<coopmerge::belief::BeliefMode>,
    #[arg(long)]
    seed: Option<u64>,
    /// env steps to train for (train.steps; the reference's run is 3e6)
    #[arg(long)]
    steps: Option<u64>,
    /// parallel environments (train.envs)
    #[arg(long)]
    envs: Option<usize>,
    /// env worker threads (train.threads)
    #[arg(long)]
    threads: Option<usize>,
    /// episodes of the final greedy evaluation (train.final_eval_episodes)
    #[arg(long)]
    eval_episodes: Option<usize>,
    /// Q-network backend: native (CPU kernels, the default) or tch (libtorch; a build with
    /// `--features tch`); sets dqn.backend.kind and drqn.backend.kind
    #[arg(long, value_name = "native|tch")]
    backend: Option<coopmerge_algos::backend::BackendKind>,
    /// device of the tch backend: cpu, cuda or auto (CUDA where present); sets
    /// dqn.backend.device and drqn.backend.device
    #[arg(long, value_name = "cpu|cuda|auto")]
    device: Option<coopmerge_algos::backend::DeviceKind>,
    /// run config (TOML with [train], [dqn] and [scenario] tables; unknown keys rejected)
    #[arg(long)]
    config: Option<PathBuf>,
    /// override a config value by its dotted key, e.g. --set train.steps=200000 (repeatable)
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// run directory (default runs/merge-v0__ALGO__OBS__seedK__UNIXTIME)
    #[arg(long)]
    out: Option<PathBuf>,
    /// continue the interrupted run in DIR from its latest checkpoint
    #[arg(long, value_name = "DIR", conflicts_with_all = ["config", "set", "out", "algo", "obs", "traffic", "belief", "seed", "steps", "envs"])]
    resume: Option<PathBuf>,
}

/// Set `key` (dotted) in a TOML tree to `raw`, read as a TOML value (or a string).
pub(crate) fn set_key(root: &mut toml::Value, key: &str, raw: &str) -> Result<()> {
    let value: toml::Value = match toml::from_str::<toml::Table>(&format!("v = {raw}")) {
        Ok(mut t) => t.remove("v").expect("parsed"),
        Err(_) => toml::Value::String(raw.to_string()),
    };
    let mut node = root;
    let parts: Vec<&str> = key.split('.').collect();
    for (i, part) in parts.iter().enumerate() {
        let table = node
            .as_table_mut()
            .with_context(|| format!("--set {key}: `{}` is not a table", parts[..i].join(".")))?;
        if i + 1 == parts.len() {
            table.insert(part.to_string(), value);
            return Ok(());
        }
        node = table
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(Default::default()));
    }
    bail!("--set needs KEY=VALUE")
}

impl RunConfig {
    fn resolve(a: &TrainArgs) -> Result<Self> {
        let mut tree = toml::Value::try_from(RunConfig::default()).expect("defaults serialise");
        if let Some(p) = &a.config {
            merge_file(&mut tree, p)?;
        }
        let flags = [
            a.algo
                .map(|x| ("train.algo", toml::Value::try_from(x).unwrap())),
            a.obs
                .map(|x| ("train.obs", toml::Value::try_from(x).unwrap())),
            a.seed
                .map(|x| ("train.seed", toml::Value::Integer(x as i64))),
            a.steps
                .map(|x| ("train.steps", toml::Value::Integer(x as i64))),
            a.envs
                .map(|x| ("train.envs", toml::Value::Integer(x as i64))),
            a.threads
                .map(|x| ("train.threads", toml::Value::Integer(x as i64))),
            a.eval_episodes
                .map(|x| ("train.final_eval_episodes", toml::Value::Integer(x as i64))),
            a.backend
                .map(|x| ("dqn.backend.kind", toml::Value::try_from(x).unwrap())),
            a.backend
                .map(|x| ("drqn.backend.kind", toml::Value::try_from(x).unwrap())),
            a.device
                .map(|x| ("dqn.backend.device", toml::Value::try_from(x).unwrap())),
            a.device
                .map(|x| ("drqn.backend.device", toml::Value::try_from(x).unwrap())),
        ];
        for (k, v) in flags.into_iter().flatten() {
            set_key(&mut tree, k, &v.to_string())?;
        }
        apply_sets(&mut tree, &a.set)?;
        let mut cfg: RunConfig = tree.try_into().context("invalid run config")?;
        if let Some(t) = a.traffic {
            cfg.scenario.set_traffic(t);
        }
        if let Some(b) = a.belief {
            cfg.scenario.belief = Some(b.config());
        }
        cfg.finish()?;
        Ok(cfg)
    }

    /// Apply the observation mode and check every value.
    pub(crate) fn finish(&mut self) -> Result<()> {
        self.train.obs.apply(&mut self.scenario);
        self.dqn.double_q = self.train.algo == Algo::Ddqn;
        self.dqn.max_steps = self.train.steps;
        self.drqn.max_steps = self.train.steps;
        self.scenario.validate()?;
        let t = &self.train;
        anyhow::ensure!(t.steps > 0, "train.steps must be at least 1");
        anyhow::ensure!(
            t.envs > 0 && t.threads > 0,
            "train.envs and train.threads must be at least 1"
        );
        anyhow::ensure!(
            self.dqn.batch_size > 0 && self.dqn.train_freq > 0 && self.dqn.target_update > 0,
            "dqn.batch_size, dqn.train_freq and dqn.target_update must be at least 1"
        );
        anyhow::ensure!(
            self.dqn.buffer_size >= self.dqn.batch_size,
            "dqn.buffer_size must hold at least one batch"
        );
        let r = &self.drqn;
        anyhow::ensure!(
            r.batch_size > 0
                && r.train_freq > 0
                && r.target_update > 0
                && r.trace_length > 0
                && r.buffer_size > 0
                && r.net.hidden > 0,
            "drqn.batch_size, train_freq, target_update, trace_length, buffer_size and net.hidden must be at least 1"
        );
        if !t.curriculum.is_empty() {
            let total: u64 = t.curriculum.iter().map(|s| s.steps).sum();
            anyhow::ensure!(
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
}

/// Merge the TOML file `path` over `tree` (a `--config`).
pub(crate) fn merge_file(tree: &mut toml::Value, path: &Path) -> Result<()> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let file: toml::Table =
        toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    merge(tree, toml::Value::Table(file));
    Ok(())
}

/// Apply `--set KEY=VALUE` overrides to `tree`.
pub(crate) fn apply_sets(tree: &mut toml::Value, sets: &[String]) -> Result<()> {
    for kv in sets {
        let (k, v) = kv
            .split_once('=')
            .with_context(|| format!("--set {kv}: expected KEY=VALUE"))?;
        set_key(tree, k.trim(), v.trim())?;
    }
    Ok(())
}

pub(crate) fn merge(base: &mut toml::Value, over: toml::Value) {
    match (base, over) {
        (toml::Value::Table(b), toml::Value::Table(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(slot) => merge(slot, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (slot, v) => *slot = v,
    }
}

/// The learner of a run: the loop below is the same for every algorithm.
enum Agent {
    Dqn(Box<Dqn>),
    Drqn(Box<Drqn>),
}

impl Agent {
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
        })
    }

    fn learner(&mut self) -> &mut dyn Learner {
        match self {
            Agent::Dqn(d) => d.as_mut(),
            Agent::Drqn(d) => d.as_mut(),
        }
    }

    fn learner_ref(&self) -> &dyn Learner {
        match self {
            Agent::Dqn(d) => d.as_ref(),
            Agent::Drqn(d) => d.as_ref(),
        }
    }

    fn set_exploration_schedule(&mut self, origin: u64, span: u64) {
        match self {
            Agent::Dqn(d) => d.set_exploration_schedule(origin, span),
            Agent::Drqn(d) => d.set_exploration_schedule(origin, span),
        }
    }

    fn clear_replay(&mut self) {
        match self {
            Agent::Dqn(d) => d.clear_replay(),
            Agent::Drqn(d) => d.clear_replay(),
        }
    }

    /// The greedy policy's network as safetensors (the layout `eval --policy` loads).
    fn policy_bytes(&self) -> Vec<u8> {
        match self {
            Agent::Dqn(d) => d.online().to_safetensors(),
            Agent::Drqn(d) => d.online().to_safetensors(),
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
        }
    }

    fn set_params(&mut self, p: &[f32]) -> Result<()> {
        match self {
            Agent::Dqn(d) => d.set_online(p)?,
            Agent::Drqn(d) => d.set_online(p)?,
        }
        Ok(())
    }
}

/// `Learner` by delegation, so `Trainer` drives either algorithm.
impl Learner for Agent {
    fn act(&mut self, obs: &[f32], n: usize, explore: bool, actions: &mut [u8]) {
        self.learner().act(obs, n, explore, actions)
    }
    fn observe(&mut self, obs: &[f32], actions: &[u8], out: &coopmerge_algos::env::EnvBatch) {
        self.learner().observe(obs, actions, out)
    }
    fn update(&mut self) -> Option<f32> {
        self.learner().update()
    }
    fn episode_start(&mut self, env: usize) {
        self.learner().episode_start(env)
    }
    fn env_steps(&self) -> u64 {
        self.learner_ref().env_steps()
    }
    fn metrics(&self) -> coopmerge_algos::learner::LearnerMetrics {
        self.learner_ref().metrics()
    }
    fn save(
        &self,
        dir: &Path,
        with_replay: bool,
    ) -> Result<(), coopmerge_algos::checkpoint::CheckpointError> {
        self.learner_ref().save(dir, with_replay)
    }
    fn load(&mut self, dir: &Path) -> Result<(), coopmerge_algos::checkpoint::CheckpointError> {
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
}

/// The trained network in a run directory (written last, atomically: a run with it is done).
pub const POLICY_FILE: &str = "policy.safetensors";

const METRICS_HEADER: &str = "env_steps,episodes,charts/episodic_return,rollout/exploration_rate,losses/td_loss,losses/q_values,train/collision_rate,train/timeout_rate,eval/collision_rate,eval/timeout_rate,eval/success_rate,eval/avg_steps,time/env_sps,wall_s\n";

fn save_checkpoint(
    dir: &Path,
    dqn: &Agent,
    env: &MergeVecEnv,
    state: &LoopState,
    with_replay: bool,
) -> Result<()> {
    let name = format!("step-{}", dqn.env_steps());
    let ck = dir.join("checkpoints").join(&name);
    dqn.save(&ck, with_replay)?;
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

fn evaluate(cfg: &RunConfig, dqn: &Agent, episodes: usize, seed: u64) -> Result<EvalSummary> {
    let policy = super::eval::policy_from_safetensors(&dqn.policy_bytes())?;
    Ok(summarise(&evaluate_baseline(
        &cfg.scenario,
        policy,
        episodes,
        seed,
        Par::threads(cfg.train.threads),
        &|_| {},
    )))
}

pub fn run(a: TrainArgs) -> Result<()> {
    let (cfg, dir, resume) = match &a.resume {
        Some(dir) => {
            let text = std::fs::read_to_string(dir.join("config.toml"))
                .with_context(|| format!("--resume {}: no config.toml", dir.display()))?;
            let mut cfg: RunConfig =
                toml::from_str(&text).with_context(|| format!("{}/config.toml", dir.display()))?;
            // Checkpoints do not depend on the backend, so a run may continue on another one.
            for backend in [&mut cfg.dqn.backend, &mut cfg.drqn.backend] {
                backend.kind = a.backend.unwrap_or(backend.kind);
                backend.device = a.device.unwrap_or(backend.device);
            }
            cfg.finish()?;
            (cfg, dir.clone(), true)
        }
        None => {
            let cfg = RunConfig::resolve(&a)?;
            let t = &cfg.train;
            let dir = a.out.clone().unwrap_or_else(|| {
                let now = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map(|d| d.as_secs())
                    .unwrap_or(0);
                let algo = serde_json::to_value(t.algo)
                    .unwrap()
                    .as_str()
                    .unwrap()
                    .to_string();
                let obs = serde_json::to_value(t.obs)
                    .unwrap()
                    .as_str()
                    .unwrap()
                    .to_string();
                PathBuf::from(format!(
                    "runs/{}__{algo}__{obs}__seed{}__{now}",
                    coopmerge::config::SCENARIO_ID,
                    t.seed
                ))
            });
            std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
            write_atomic(&dir.join("config.toml"), toml::to_string(&cfg)?.as_bytes())?;
            (cfg, dir, false)
        }
    };
    let cmd = std::env::args().collect::<Vec<_>>().join(" ");
    write_atomic(
        &dir.join(if resume {
            "command-resume.txt"
        } else {
            "command.txt"
        }),
        cmd.as_bytes(),
    )?;
    let report = train_run(&cfg, &dir, resume, "train")?;
    println!("{}", serde_json::to_string(&report)?);
    Ok(())
}

/// Train (or, with `resume`, continue from the latest checkpoint in `dir`) the run `cfg`
/// describes, writing the run directory; returns the report also written to `eval.json` (whose
/// greedy evaluation is skipped when `train.final_eval_episodes` is 0). `label` prefixes the
/// progress display.
pub fn train_run(
    cfg: &RunConfig,
    dir: &Path,
    resume: bool,
    label: &str,
) -> Result<serde_json::Value> {
    let t = cfg.train.clone();
    let mut env = MergeVecEnv::new(cfg.scenario.clone(), t.envs, Par::threads(t.threads))?;
    let mut dqn = Agent::new(cfg, env.obs_dim(), env.n_actions())?;
    let placement = match &dqn {
        Agent::Dqn(d) => d.placement(),
        Agent::Drqn(d) => d.placement(),
    };
    if placement != "native" {
        eprintln!("networks on {placement}");
    }
    let outcomes = env.outcomes();
    let mut state = LoopState {
        version: coopmerge_algos::checkpoint::FORMAT_VERSION,
        progress: TrainProgress::default(),
        best_return: None,
        best_params: None,
        metrics: METRICS_HEADER.to_string(),
    };
    let mut trainer = if resume {
        let latest = std::fs::read_to_string(dir.join("checkpoints/LATEST"))
            .context("--resume: no checkpoint in the run directory")?;
        let ck = dir.join("checkpoints").join(latest.trim());
        dqn.load(&ck)?;
        env.load(&ck)?;
        state = coopmerge_algos::checkpoint::read_json(&ck.join("loop.json"))?;
        eprintln!(
            "resuming {} at {} env steps",
            dir.display(),
            dqn.env_steps()
        );
        Trainer::resume(&env, state.progress.clone())
    } else {
        Trainer::start(&mut dqn, &mut env, t.seed).map_err(|e| anyhow::anyhow!("{e}"))?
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
    let schedule = |dqn: &mut Agent, k: usize| {
        let mut origin = 0;
        let mut span = t.steps;
        for (j, s) in t.curriculum[..=k].iter().enumerate() {
            if s.restart_exploration {
                origin = t.curriculum[..j].iter().map(|s| s.steps).sum();
                span = s.steps;
            }
        }
        dqn.set_exploration_schedule(origin, span);
    };
    let mut stage = None;
    if let Some(now) = stage_at(dqn.env_steps()) {
        for s in &t.curriculum[..=now] {
            env.set_car_range(s.min_cars, s.max_cars)?;
        }
        schedule(&mut dqn, now);
        stage = Some(now);
    }
    let log_every = (t.steps / 200).max(1000);
    let mut next_log = (dqn.env_steps() / log_every + 1) * log_every;
    let next_multiple = |every: u64| {
        dqn.env_steps()
            .checked_div(every)
            .map_or(u64::MAX, |k| (k + 1) * every)
    };
    let mut next_ckpt = next_multiple(t.checkpoint_every);
    let mut next_eval = next_multiple(t.eval_every);
    let (mut window, mut last) = (
        Vec::new(),
        (dqn.env_steps(), *outcomes.lock().unwrap(), 0.0f64),
    );
    let progress = Progress::new(label, t.steps as usize, false);
    let start = Instant::now();
    while dqn.env_steps() < t.steps {
        let now = stage_at(dqn.env_steps());
        if now != stage {
            let k = now.expect("stages only advance");
            let s = &t.curriculum[k];
            env.set_car_range(s.min_cars, s.max_cars)?;
            if !s.keep_replay {
                dqn.clear_replay();
            }
            schedule(&mut dqn, k);
            eprintln!(
                "curriculum stage {k} at {} env steps: {}-{} cars",
                dqn.env_steps(),
                s.min_cars,
                s.max_cars
            );
            stage = now;
        }
        let p = trainer
            .step(&mut dqn, &mut env)
            .map_err(|e| anyhow::anyhow!("{e}"))?
            .clone();
        window.extend_from_slice(&p.finished_returns);
        let mut eval_cols: Option<String> = None;
        if p.env_steps >= next_eval {
            next_eval += t.eval_every;
            // Greedy evaluation on seeds apart from training; the best weights are kept.
            let s = evaluate(cfg, &dqn, t.eval_episodes, t.seed + 2_000_000)?;
            eval_cols = Some(format!(
                "{},{},{},{}",
                s.collision_pct / 100.0,
                s.timeout_pct / 100.0,
                s.success_pct / 100.0,
                s.avg_steps
            ));
            if state.best_return.is_none_or(|b| s.avg_return > b) {
                state.best_return = Some(s.avg_return);
                state.best_params = Some(dqn.params());
            }
        }
        if p.env_steps >= next_log || p.env_steps >= t.steps || eval_cols.is_some() {
            let eval_cols = eval_cols.unwrap_or_else(|| ",,,".into());
            next_log = next_log.max((p.env_steps / log_every + 1) * log_every);
            let o = *outcomes.lock().unwrap();
            let m = dqn.metrics();
            let done = (o.episodes - last.1.episodes).max(1) as f64;
            let wall = start.elapsed().as_secs_f64();
            state.metrics += &format!(
                "{},{},{},{},{},{},{},{},{eval_cols},{},{wall}\n",
                p.env_steps,
                p.episodes,
                window.iter().sum::<f32>() / window.len().max(1) as f32,
                m.exploration_rate,
                m.td_loss.map_or(String::new(), |l| l.to_string()),
                m.q_values.map_or(String::new(), |q| q.to_string()),
                (o.collisions - last.1.collisions) as f64 / done,
                (o.timeouts - last.1.timeouts) as f64 / done,
                (p.env_steps - last.0) as f64 / (wall - last.2).max(1e-9),
            );
            let status = format!(
                "eps {:.3}  collisions {:.1} %  time-outs {:.1} %",
                m.exploration_rate,
                100.0 * (o.collisions - last.1.collisions) as f64 / done,
                100.0 * (o.timeouts - last.1.timeouts) as f64 / done
            );
            window.clear();
            last = (p.env_steps, o, wall);
            progress.set_with(p.env_steps as usize, &status);
        }
        if p.env_steps >= next_ckpt {
            next_ckpt += t.checkpoint_every;
            state.progress = p.clone();
            write_atomic(&dir.join("metrics.csv"), state.metrics.as_bytes())?;
            save_checkpoint(dir, &dqn, &env, &state, t.checkpoint_replay)?;
        }
    }
    progress.finish();
    let train_s = start.elapsed().as_secs_f64();
    state.progress = trainer.progress.clone();
    write_atomic(&dir.join("metrics.csv"), state.metrics.as_bytes())?;
    save_checkpoint(dir, &dqn, &env, &state, t.checkpoint_replay)?;
    if let Some(best) = &state.best_params {
        // The reference restores the best-evaluated weights at the end (spec 9.2).
        dqn.set_params(best)?;
    }
    let policy_path = dir.join(POLICY_FILE);
    write_atomic(&policy_path, &dqn.policy_bytes())?;
    eprintln!(
        "trained to {} env steps in {train_s:.1} s this session; policy in {}",
        dqn.env_steps(),
        policy_path.display()
    );
    let s = if t.final_eval_episodes > 0 {
        Some(evaluate(
            cfg,
            &dqn,
            t.final_eval_episodes,
            t.seed + 1_000_000,
        )?)
    } else {
        None
    };
    let report = serde_json::json!({
        "scenario": coopmerge::config::SCENARIO_ID, "algo": t.algo, "obs": t.obs, "env_steps": dqn.env_steps(),
        "train_seconds_this_session": train_s, "eval_seed": t.seed + 1_000_000, "best_eval_return": state.best_return, "eval": s,
    });
    write_atomic(
        &dir.join("eval.json"),
        serde_json::to_string_pretty(&report)?.as_bytes(),
    )?;
    Ok(report)
}

/// Train `run` in `dir` unless that run is finished there; an interrupted one continues from its
/// latest checkpoint. A directory holding another config is an error, not overwritten.
pub fn train_or_resume(run: &RunConfig, dir: &Path, label: &str) -> Result<()> {
    let saved = dir.join("config.toml");
    let resume = if saved.exists() {
        let text = std::fs::read_to_string(&saved)?;
        let mut old: RunConfig =
            toml::from_str(&text).with_context(|| format!("{}: corrupt", saved.display()))?;
        old.finish()?;
        anyhow::ensure!(
            &old == run,
            "{} was trained with another config; use another --out or remove it",
            dir.display()
        );
        if dir.join("eval.json").exists() && dir.join(POLICY_FILE).exists() {
            eprintln!("{label}: finished earlier, kept");
            return Ok(());
        }
        dir.join("checkpoints/LATEST").exists()
    } else {
        false
    };
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    if !resume {
        write_atomic(&saved, toml::to_string(run)?.as_bytes())?;
    }
    let report = train_run(run, dir, resume, label)?;
    eprintln!(
        "{label}: {} env steps in {:.1} s",
        report["env_steps"], report["train_seconds_this_session"]
    );
    Ok(())
}
