//! The paper's whole experiment (`coopmerge reproduce`) (paper section "Experiments"; spec 8.3
//! curriculum, 9 DQN, 10 MCTS baselines, 11 protocol) from one TOML config
//! (`configs/paper.toml`, embedded): train RL, RL (FO) and belief RL with the curriculum,
//! evaluate them and the four MCTS baselines on the same seeded dense-traffic episodes (with,
//! beside the paper's rows, the same three inputs learned by PQN: `[pqn_rows]`), and write
//! the table beside the paper's numbers, its bar plots (Fig. 4) and a belief-RL episode as a
//! time-space diagram with the ego's belief (Fig. 3) and as an animation.
//!
//! The output directory holds every stage's result (`train/NAME-seedK/` run directories,
//! `eval/NAME[-seedK].json` per-episode outcomes); a stage whose result is there is not redone,
//! so an interrupted `reproduce` resumes where it stopped (a training from its checkpoint).

use super::error::{ensure, Context, ExperimentError, Result};
use super::fit::{fit, Fit, RowSample};
use super::observer::Observer;
use super::overrides::Sources;
pub use super::paper::PolicyId;
use super::policy::policy_from_file;
use super::train::{
    train_or_resume, Algo, RunConfig, Stage, StoredTrainTime, TrainSettings, POLICY_FILE,
    REPORT_FILE,
};
use super::{claim_dir, read_json, stored, write_json};
use crate::experiment::eval::{
    evaluate_baseline, summarise, EpisodeStats, EvalSummary, FilterStats, PlannerPolicy, Policy,
    ShieldStats,
};
use crate::experiment::policy::ObsMode;
use crate::model::config::ScenarioConfig;
use crate::par::Par;
use crate::plan::Assumption;
use coopmerge_algos::checkpoint::write_atomic;
use coopmerge_algos::dqn::DqnConfig;
use coopmerge_algos::mcts::DpwConfig;
use coopmerge_algos::pqn::PqnConfig;
use coopmerge_algos::stats::mean_interval;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The shipped config; its values are the defaults (a test checks they agree).
pub const PAPER_TOML: &str = include_str!("../../configs/paper.toml");

/// The experiment's own settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Settings {
    /// training seeds: seed k of K trains with `train.seed + k`
    pub seeds: usize,
    /// evaluation episodes per policy (the paper: 1000)
    pub eval_episodes: usize,
    /// evaluation seed: episode e starts from stream (eval_seed, e), the same states for every
    /// policy
    pub eval_seed: u64,
    /// worker threads for evaluations (results do not depend on it)
    pub threads: usize,
    /// trainings run at once, each on `train.threads` threads (results do not depend on it;
    /// the learners of the paper's rows use one thread each, so 2 fills a 2-core machine)
    pub parallel: usize,
    /// the policies to run, by name
    pub policies: Vec<String>,
    /// the figures show the first evaluation episode from this index on in which belief RL
    /// reaches the goal
    pub figure_episode: usize,
    /// also write `episode.gif`, a top-down animation of that episode
    pub gif: bool,
    /// add the rows beyond the paper (`PolicyId::EXTENDED`: belief MCTS, RL-guided MCTS, RL
    /// and belief RL with the shield) to `policies`
    pub extended: bool,
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            seeds: 3,
            eval_episodes: 1000,
            eval_seed: 2019,
            threads: 2,
            parallel: 2,
            policies: PolicyId::PAPER
                .iter()
                .chain(PolicyId::PQN.iter())
                .map(|p| p.name().to_string())
                .collect(),
            figure_episode: 0,
            gif: true,
            extended: false,
        }
    }
}

/// The reduced budget of `--quick`: the training steps (curriculum stages scaled alike) and the
/// evaluation episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Quick {
    /// env steps of each training of the paper's learner (Double DQN)
    pub steps: u64,
    /// env steps of each PQN training (`[pqn_rows]`)
    pub pqn_steps: u64,
    /// episodes of each policy's evaluation and of each training's periodic evaluations
    pub eval_episodes: usize,
}

impl Default for Quick {
    fn default() -> Self {
        Quick {
            steps: 600_000,
            pqn_steps: 3_000_000,
            eval_episodes: 200,
        }
    }
}

/// The PQN rows' training (rows beyond the paper: PQN, issue 29, learns the paper's three
/// inputs with the same curriculum, scaled to these steps, and the same scenario and seeds; its
/// other settings are the `[pqn]` table, `coopmerge train --algo pqn`'s defaults).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PqnRows {
    /// env steps of each training (PQN's curves have flattened by 3e6: docs/results.md, "PQN")
    pub steps: u64,
    /// parallel environments (PQN's own default, docs/benchmarks.md)
    pub envs: usize,
    /// threads of each training (results do not depend on it); `reproduce.parallel` trainings
    /// run at once
    pub threads: usize,
    /// env steps between the greedy evaluations that keep the best weights (0: off, PQN's own
    /// procedure, which keeps its last weights); in place of `train.eval_every`
    pub eval_every: u64,
}

impl Default for PqnRows {
    fn default() -> Self {
        PqnRows {
            steps: 3_000_000,
            envs: super::train::PQN_DEFAULT_ENVS,
            threads: 1,
            eval_every: 0,
        }
    }
}

/// `stages` (a curriculum of `old` steps in all) scaled to `new` steps: each stage keeps its
/// share, rounded down, and the last one takes what is left.
fn scaled_curriculum(stages: &mut [Stage], old: u64, new: u64) {
    let n = stages.len();
    let mut left = new;
    for (k, s) in stages.iter_mut().enumerate() {
        s.steps = if k + 1 == n {
            left
        } else {
            (s.steps as u128 * new as u128 / old.max(1) as u128) as u64
        };
        left -= s.steps.min(left);
    }
}

/// Planner settings of the MCTS baselines (spec 10.2, 10.4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MctsSettings {
    /// iterations per decision
    pub iterations: usize,
    /// search depth, decisions
    pub depth: usize,
    /// wall-clock budget per decision, ms, on top of the iterations (0: off, as the paper's runs)
    pub budget_ms: u64,
    /// assumed-c planners use the true desired speeds (the reference used 15 m/s)
    pub assume_true_desired_speed: bool,
}

impl Default for MctsSettings {
    fn default() -> Self {
        MctsSettings {
            iterations: 100,
            depth: 40,
            budget_ms: 0,
            assume_true_desired_speed: false,
        }
    }
}

/// Everything the experiment depends on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReproduceConfig {
    pub reproduce: Settings,
    pub quick: Quick,
    /// the learners' training (obs and seed are set per policy and seed)
    pub train: TrainSettings,
    pub dqn: DqnConfig,
    /// the PQN rows' budget, envs and threads (the rest of their training is `train`'s)
    pub pqn_rows: PqnRows,
    /// the PQN rows' learner settings
    pub pqn: PqnConfig,
    pub mcts: MctsSettings,
    /// the shield of the `rl-shield` and `belief-rl-shield` rows
    pub shield: crate::shield::ShieldConfig,
    /// the evaluation scenario (dense traffic, main-lane start speeds N(15, 1): the `paper-v15`
    /// preset); training uses it with the curriculum's car ranges
    pub scenario: ScenarioConfig,
}

impl Default for ReproduceConfig {
    fn default() -> Self {
        // The paper's curriculum (section "Training"; spec 8.3): mixed traffic (5 to 12 cars),
        // then dense (10 to 14). The reference ran it by hand as two training runs, the second
        // loading the first's weights with a new solver: fresh ε schedule and replay buffer.
        let train = TrainSettings {
            algo: Algo::Ddqn,
            steps: 3_000_000,
            // The reference's 8 envs, written out as configs/paper.toml has them.
            envs: Some(Algo::Ddqn.default_envs()),
            // The reference's greedy evaluation every 1e4 env steps over 1000 episodes, whose
            // best weights it restores at the end (spec 9.1-9.2): 300 evaluations of about
            // 0.1 s each, where a training takes 25-55 s.
            eval_every: 10_000,
            eval_episodes: 1000,
            final_eval_episodes: 0,
            curriculum: vec![
                Stage {
                    steps: 1_500_000,
                    min_cars: 5,
                    max_cars: 12,
                    keep_replay: true,
                    restart_exploration: false,
                },
                Stage {
                    steps: 1_500_000,
                    min_cars: 10,
                    max_cars: 14,
                    keep_replay: false,
                    restart_exploration: true,
                },
            ],
            ..TrainSettings::default()
        };
        ReproduceConfig {
            reproduce: Settings::default(),
            quick: Quick::default(),
            train,
            dqn: DqnConfig::default(),
            pqn_rows: PqnRows::default(),
            pqn: PqnConfig::default(),
            mcts: MctsSettings::default(),
            shield: Default::default(),
            // The start speeds the paper's table fits (docs/results.md, "Which start speeds").
            scenario: {
                let mut s = ScenarioConfig::default();
                super::preset::Preset::PaperV15.apply(&mut s);
                s
            },
        }
    }
}

impl ReproduceConfig {
    /// The policies to run, checked.
    pub fn policies(&self) -> Result<Vec<PolicyId>> {
        let mut out: Vec<PolicyId> = Vec::new();
        for n in &self.reproduce.policies {
            let p = PolicyId::parse(n).context("reproduce.policies")?;
            ensure!(!out.contains(&p), "reproduce.policies: `{n}` twice");
            out.push(p);
        }
        if self.reproduce.extended {
            for p in PolicyId::EXTENDED {
                if !out.contains(&p) {
                    out.push(p);
                }
            }
        }
        ensure!(!out.is_empty(), "reproduce.policies is empty");
        // Figure order, whatever the order given.
        out.sort_by_key(|p| PolicyId::ALL.iter().position(|q| q == p));
        Ok(out)
    }

    /// The config of `--config FILE`, typed flags and `--set` overrides over the embedded
    /// `configs/paper.toml`, scaled to the `[quick]` budget when `quick`, and checked.
    pub fn resolve(sources: &Sources, quick: bool) -> Result<Self> {
        let tree: toml::Value = toml::from_str(PAPER_TOML).context("configs/paper.toml")?;
        let mut cfg: ReproduceConfig = sources.resolve(tree, "reproduce config")?;
        if quick {
            cfg.apply_quick();
        }
        cfg.validate()?;
        Ok(cfg)
    }

    /// Scale the budget down to `--quick`'s.
    pub fn apply_quick(&mut self) {
        let (old, new) = (self.train.steps, self.quick.steps);
        self.train.steps = new;
        scaled_curriculum(&mut self.train.curriculum, old, new);
        self.pqn_rows.steps = self.quick.pqn_steps;
        self.reproduce.eval_episodes = self.quick.eval_episodes;
        self.train.eval_episodes = self.quick.eval_episodes;
    }

    pub fn validate(&self) -> Result<()> {
        let r = &self.reproduce;
        ensure!(r.seeds >= 1, "reproduce.seeds must be at least 1");
        ensure!(
            r.eval_episodes >= 1,
            "reproduce.eval_episodes must be at least 1"
        );
        ensure!(
            crate::par::threads_ok(r.threads),
            "reproduce.threads must be in 1..={}, got {}",
            crate::par::MAX_THREADS,
            r.threads
        );
        ensure!(
            crate::par::threads_ok(r.parallel),
            "reproduce.parallel must be in 1..={}, got {}",
            crate::par::MAX_THREADS,
            r.parallel
        );
        ensure!(
            self.quick.steps >= 1 && self.quick.pqn_steps >= 1 && self.quick.eval_episodes >= 1,
            "quick.steps, quick.pqn_steps and quick.eval_episodes must be at least 1"
        );
        // train.steps and the envs are checked with each run's config below.
        ensure!(
            self.pqn_rows.steps >= 1,
            "pqn_rows.steps must be at least 1"
        );
        self.dpw()
            .validate()
            .map_err(|e| ExperimentError::Invalid(format!("mcts: {e}")))?;
        self.scenario.validate().context("scenario")?;
        self.shield.validate().map_err(ExperimentError::Invalid)?;
        for p in self.trained()? {
            self.run_config(p, 0)?;
        }
        Ok(())
    }

    /// The learned policies to train: the rows' own, and those whose networks a row beyond the
    /// paper uses, in table order.
    pub fn trained(&self) -> Result<Vec<PolicyId>> {
        let policies = self.policies()?;
        Ok(PolicyId::ALL
            .into_iter()
            .filter(|q| {
                q.learned().is_some() && policies.iter().any(|p| p == q || p.base() == Some(*q))
            })
            .collect())
    }

    /// The env steps of each PQN row's training, when a PQN row is trained.
    pub fn pqn_steps(&self) -> Result<Option<u64>> {
        Ok(self
            .trained()?
            .iter()
            .any(|p| p.is_pqn())
            .then_some(self.pqn_rows.steps))
    }

    /// The training run of learned policy `p` with seed index `k`.
    pub fn run_config(&self, p: PolicyId, k: usize) -> Result<RunConfig> {
        let obs = p.learned().context("not a learned policy")?;
        let mut train = TrainSettings {
            obs,
            seed: self.train.seed + k as u64,
            ..self.train.clone()
        };
        if p.is_pqn() {
            // The same curriculum, scenario and seeds as the paper's rows; PQN's own budget,
            // envs and threads.
            train.algo = Algo::Pqn;
            scaled_curriculum(&mut train.curriculum, train.steps, self.pqn_rows.steps);
            train.steps = self.pqn_rows.steps;
            train.envs = Some(self.pqn_rows.envs);
            train.threads = self.pqn_rows.threads;
            train.eval_every = self.pqn_rows.eval_every;
        }
        let mut cfg = RunConfig {
            train,
            dqn: self.dqn.clone(),
            drqn: Default::default(),
            pqn: self.pqn.clone(),
            scenario: self.scenario.clone(),
        };
        cfg.finish()
            .with_context(|| format!("the training of {}", p.name()))?;
        Ok(cfg)
    }

    /// The evaluation scenario of policy `p` (its observation mode applied; a reference
    /// network's belief encoding).
    pub fn eval_scenario(&self, p: PolicyId) -> ScenarioConfig {
        let mut cfg = self.scenario.clone();
        if let Some(obs) = p.base().unwrap_or(p).learned() {
            obs.apply(&mut cfg);
        }
        if p == PolicyId::MctsBelief {
            // Its filter: the scenario's `[belief]` table, or the default one.
            ObsMode::Belief.apply(&mut cfg);
        }
        if let Some((_, Some(belief))) = p.reference() {
            cfg.belief = Some(belief.config());
        }
        cfg
    }

    pub fn dpw(&self) -> DpwConfig {
        DpwConfig {
            iterations: self.mcts.iterations,
            depth: self.mcts.depth,
            max_time: (self.mcts.budget_ms > 0)
                .then(|| std::time::Duration::from_millis(self.mcts.budget_ms)),
            ..Default::default()
        }
    }

    /// Seed indices whose results make policy `p`'s row: one run for a planner.
    fn seed_indices(&self, p: PolicyId) -> Vec<Option<usize>> {
        if p.learned().is_some() || p.base().is_some() {
            (0..self.reproduce.seeds).map(Some).collect()
        } else {
            vec![None]
        }
    }
}

/// One evaluation episode, as stored in `eval/*.json`.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
struct EpisodeRecord {
    steps: u32,
    /// "goal", "collision", "timeout" (time limit without goal or collision)
    outcome: Outcome,
    ret: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
enum Outcome {
    Goal,
    Collision,
    Timeout,
}

/// The stored result of one policy's evaluation.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct EvalRecord {
    policy: String,
    seed_index: Option<usize>,
    eval_seed: u64,
    wall_s: f64,
    filter: Option<[f64; 3]>,
    /// the shield's (replaced, no safe action) decisions over all episodes (shielded rows)
    #[serde(default, skip_serializing_if = "Option::is_none")]
    shield: Option<[u64; 2]>,
    episodes: Vec<EpisodeRecord>,
}

impl EvalRecord {
    fn stats(&self) -> Vec<EpisodeStats> {
        let filter = FilterStats::default();
        let mut out: Vec<EpisodeStats> = self
            .episodes
            .iter()
            .map(|e| EpisodeStats {
                steps: e.steps,
                collision: e.outcome == Outcome::Collision,
                goal: e.outcome == Outcome::Goal,
                timeout: e.outcome == Outcome::Timeout,
                ret: e.ret,
                filter,
                shield: None,
            })
            .collect();
        if let Some([replaced, none_safe]) = self.shield {
            for e in out.iter_mut() {
                e.shield = Some(Default::default());
            }
            if let Some(first) = out.first_mut() {
                first.shield = Some(ShieldStats {
                    replaced: replaced as u32,
                    none_safe: none_safe as u32,
                });
            }
        }
        if let (Some([judged, correct, abs_error]), Some(first)) = (self.filter, out.first_mut()) {
            first.filter = FilterStats {
                judged: judged as u64,
                correct: correct as u64,
                abs_error,
            };
        }
        out
    }

    fn summary(&self) -> EvalSummary {
        summarise(&self.stats())
    }
}

/// One row of the results table.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub policy: &'static str,
    pub label: &'static str,
    pub collision_pct: f64,
    pub collision_pct_ci95: [f64; 2],
    pub avg_steps: f64,
    pub avg_steps_ci95: [f64; 2],
    pub timeout_pct: f64,
    pub timeout_pct_ci95: [f64; 2],
    /// intervals over seeds (Student t) with several seeds, else over episodes (Wilson / t)
    pub interval: &'static str,
    pub seeds: Vec<u64>,
    pub episodes: usize,
    pub eval_seed: u64,
    pub train_wall_s: Option<f64>,
    pub eval_wall_s: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub filter_accuracy_pct: Option<f64>,
    /// shielded rows: the share of decisions whose action the shield replaced, %
    #[serde(skip_serializing_if = "Option::is_none")]
    pub shield_replaced_pct: Option<f64>,
    /// shielded rows: decisions without a safe action, summed over the seeds
    #[serde(skip_serializing_if = "Option::is_none")]
    pub shield_none_safe: Option<u64>,
    /// the paper's values (none for a row beyond the paper)
    pub paper_collision_pct: Option<f64>,
    pub paper_avg_steps: Option<f64>,
    pub paper_timeout_pct: Option<f64>,
}

/// The run directory of learned policy `p`, seed index `k`.
fn train_dir(out: &Path, p: PolicyId, k: usize) -> PathBuf {
    out.join("train").join(format!("{}-seed{k}", p.name()))
}

fn eval_path(out: &Path, p: PolicyId, k: Option<usize>) -> PathBuf {
    let name = match k {
        Some(k) => format!("{}-seed{k}.json", p.name()),
        None => format!("{}.json", p.name()),
    };
    out.join("eval").join(name)
}

/// Train learned policy `p` with seed index `k` unless its run is finished; resumes an
/// interrupted one.
fn train_stage(
    cfg: &ReproduceConfig,
    out: &Path,
    p: PolicyId,
    k: usize,
    label: &str,
    obs: &dyn Observer,
) -> Result<()> {
    train_or_resume(&cfg.run_config(p, k)?, &train_dir(out, p, k), label, obs)
}

/// The policy to evaluate for `p` (seed index `k` for a learned one).
pub fn policy_of(
    cfg: &ReproduceConfig,
    out: &Path,
    p: PolicyId,
    k: Option<usize>,
) -> Result<Policy> {
    match p {
        PolicyId::MctsGuided => {
            let path = train_dir(out, PolicyId::BeliefRl, k.unwrap_or(0)).join(POLICY_FILE);
            let guide = super::policy::guide_from_file(&path, ObsMode::Belief, Default::default())?;
            let dpw = super::policy::deterministic_dpw(cfg.dpw());
            return Ok(Policy::Planner(
                PlannerPolicy::new(Assumption::TrueModel, dpw)?.with_guide(guide)?,
            ));
        }
        PolicyId::RlShield | PolicyId::BeliefRlShield => {
            let base = p.base().expect("a shielded row has a base");
            return Policy::shielded(policy_of(cfg, out, base, k)?, cfg.shield);
        }
        _ => {}
    }
    if let Some(assumption) = p.assumption(cfg.mcts.assume_true_desired_speed) {
        return Ok(Policy::Planner(PlannerPolicy::new(assumption, cfg.dpw())?));
    }
    if let Some((bytes, _)) = p.reference() {
        return super::policy::policy_from_safetensors(bytes)
            .with_context(|| format!("the embedded network of {}", p.name()));
    }
    policy_from_file(&train_dir(out, p, k.unwrap_or(0)).join(POLICY_FILE))
}

fn eval_stage(
    cfg: &ReproduceConfig,
    out: &Path,
    p: PolicyId,
    k: Option<usize>,
    label: &str,
    obs: &dyn Observer,
) -> Result<()> {
    let path = eval_path(out, p, k);
    let same = |old: &EvalRecord| {
        old.eval_seed == cfg.reproduce.eval_seed
            && old.episodes.len() == cfg.reproduce.eval_episodes
    };
    // A wall-clock budget per decision makes a planner's result depend on the machine's speed
    // at the time: such a row is evaluated at every call, never kept as if it were reproducible.
    let timed = p.is_planner() && cfg.mcts.budget_ms > 0;
    if timed && path.exists() {
        obs.note(&format!(
            "{label}: mcts.budget_ms = {} is a wall-clock budget, not reproducible: evaluated again",
            cfg.mcts.budget_ms
        ));
    } else if stored(&path, same)?.is_some() {
        obs.note(&format!("{label}: finished earlier, kept"));
        return Ok(());
    }
    let scenario = cfg.eval_scenario(p);
    let policy = policy_of(cfg, out, p, k)?;
    let n = cfg.reproduce.eval_episodes;
    let task = obs.task(label, n as u64);
    let start = Instant::now();
    let eps = evaluate_baseline(
        &scenario,
        policy,
        n,
        cfg.reproduce.eval_seed,
        Par::threads(cfg.reproduce.threads),
        &|d| task.set(d as u64, ""),
    );
    task.finish();
    let wall_s = start.elapsed().as_secs_f64();
    let f = eps.iter().fold(FilterStats::default(), |a, e| FilterStats {
        judged: a.judged + e.filter.judged,
        correct: a.correct + e.filter.correct,
        abs_error: a.abs_error + e.filter.abs_error,
    });
    let record = EvalRecord {
        policy: p.name().into(),
        seed_index: k,
        eval_seed: cfg.reproduce.eval_seed,
        wall_s,
        filter: (f.judged > 0).then_some([f.judged as f64, f.correct as f64, f.abs_error]),
        shield: eps.first().and_then(|e| e.shield).map(|_| {
            let total = |f: fn(&ShieldStats) -> u32| {
                eps.iter()
                    .filter_map(|e| e.shield.as_ref().map(f))
                    .map(u64::from)
                    .sum()
            };
            [total(|s| s.replaced), total(|s| s.none_safe)]
        }),
        episodes: eps
            .iter()
            .map(|e| EpisodeRecord {
                steps: e.steps,
                outcome: if e.goal {
                    Outcome::Goal
                } else if e.collision {
                    Outcome::Collision
                } else {
                    Outcome::Timeout
                },
                ret: e.ret,
            })
            .collect(),
    };
    std::fs::create_dir_all(out.join("eval"))?;
    write_json(&path, &record)?;
    let s = record.summary();
    obs.note(&format!(
        "{label}: collisions {:.1} %, steps {:.2}, time-outs {:.1} % ({wall_s:.1} s)",
        s.collision_pct, s.avg_steps, s.timeout_pct
    ));
    Ok(())
}

/// The stored evaluations of policy `p`, one per seed index.
fn records_of(cfg: &ReproduceConfig, out: &Path, p: PolicyId) -> Result<Vec<EvalRecord>> {
    cfg.seed_indices(p)
        .into_iter()
        .map(|k| read_json(&eval_path(out, p, k)))
        .collect()
}

fn row_of(cfg: &ReproduceConfig, out: &Path, p: PolicyId, records: &[EvalRecord]) -> Result<Row> {
    let sums: Vec<EvalSummary> = records.iter().map(EvalRecord::summary).collect();
    let paper = p.paper();
    let (metric, interval) = if sums.len() == 1 {
        let s = &sums[0];
        (
            [
                (s.collision_pct, s.collision_pct_ci95),
                (s.avg_steps, s.avg_steps_ci95),
                (s.timeout_pct, s.timeout_pct_ci95),
            ],
            "episodes",
        )
    } else {
        // Student t over the seeds' values, clipped to the metric's range.
        let across = |f: fn(&EvalSummary) -> f64, hi: f64| {
            let m = mean_interval(&sums.iter().map(f).collect::<Vec<_>>());
            (
                m.mean,
                [
                    (m.mean - m.half_width).max(0.0),
                    (m.mean + m.half_width).min(hi),
                ],
            )
        };
        let limit = cfg.scenario.time_limit as f64;
        (
            [
                across(|s| s.collision_pct, 100.0),
                across(|s| s.avg_steps, limit),
                across(|s| s.timeout_pct, 100.0),
            ],
            "seeds",
        )
    };
    let shield_pct: Vec<f64> = sums.iter().filter_map(|s| s.shield_replaced_pct).collect();
    let shield_none_safe: Option<u64> =
        sums.iter().map(|s| s.shield_none_safe).sum::<Option<u64>>();
    let train_wall_s = if p.learned().is_some() {
        let mut total = 0.0;
        for k in 0..cfg.reproduce.seeds {
            let t: StoredTrainTime = read_json(&train_dir(out, p, k).join(REPORT_FILE))?;
            total += t.train_seconds_this_session;
        }
        Some(total)
    } else {
        None
    };
    let filter = sums
        .iter()
        .filter_map(|s| s.filter_accuracy_pct)
        .collect::<Vec<_>>();
    Ok(Row {
        policy: p.name(),
        label: p.label(),
        collision_pct: metric[0].0,
        collision_pct_ci95: metric[0].1,
        avg_steps: metric[1].0,
        avg_steps_ci95: metric[1].1,
        timeout_pct: metric[2].0,
        timeout_pct_ci95: metric[2].1,
        interval,
        seeds: if p.learned().is_some() || p.base().is_some() {
            (0..cfg.reproduce.seeds as u64)
                .map(|k| cfg.train.seed + k)
                .collect()
        } else {
            Vec::new()
        },
        episodes: cfg.reproduce.eval_episodes,
        eval_seed: cfg.reproduce.eval_seed,
        train_wall_s,
        eval_wall_s: records.iter().map(|r| r.wall_s).sum(),
        filter_accuracy_pct: (!filter.is_empty())
            .then(|| filter.iter().sum::<f64>() / filter.len() as f64),
        shield_replaced_pct: (!shield_pct.is_empty())
            .then(|| shield_pct.iter().sum::<f64>() / shield_pct.len() as f64),
        shield_none_safe,
        paper_collision_pct: paper.map(|v| v[0]),
        paper_avg_steps: paper.map(|v| v[1]),
        paper_timeout_pct: paper.map(|v| v[2]),
    })
}

fn fmt_ci(v: f64, ci: [f64; 2], digits: usize) -> String {
    format!("{v:.digits$} [{:.digits$}, {:.digits$}]", ci[0], ci[1])
}

/// A paper value as `scripts/results.csv` writes it, with at least one decimal ("-" for a row
/// beyond the paper).
fn paper(v: Option<f64>) -> String {
    match v {
        None => "-".into(),
        Some(v) if v.fract() == 0.0 => format!("{v:.1}"),
        Some(v) => v.to_string(),
    }
}

/// The Markdown table: reproduced values with 95 % intervals beside the paper's.
pub fn markdown_table(rows: &[Row]) -> String {
    let mut s = String::from(
        "| policy | collisions % | paper | steps | paper | time-outs % | paper |\n|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        s += &format!(
            "| {} | {} | {} | {} | {} | {} | {} |\n",
            r.label,
            fmt_ci(r.collision_pct, r.collision_pct_ci95, 1),
            paper(r.paper_collision_pct),
            fmt_ci(r.avg_steps, r.avg_steps_ci95, 2),
            paper(r.paper_avg_steps),
            fmt_ci(r.timeout_pct, r.timeout_pct_ci95, 1),
            paper(r.paper_timeout_pct)
        );
    }
    s
}

fn csv(rows: &[Row]) -> String {
    let mut s = super::csv_record([
        "policy",
        "label",
        "collision_pct",
        "collision_pct_lo",
        "collision_pct_hi",
        "avg_steps",
        "avg_steps_lo",
        "avg_steps_hi",
        "timeout_pct",
        "timeout_pct_lo",
        "timeout_pct_hi",
        "interval",
        "seeds",
        "episodes",
        "eval_seed",
        "train_wall_s",
        "eval_wall_s",
        "paper_collision_pct",
        "paper_avg_steps",
        "paper_timeout_pct",
    ]);
    for r in rows {
        s += &super::csv_record([
            r.policy.to_string(),
            r.label.to_string(),
            r.collision_pct.to_string(),
            r.collision_pct_ci95[0].to_string(),
            r.collision_pct_ci95[1].to_string(),
            r.avg_steps.to_string(),
            r.avg_steps_ci95[0].to_string(),
            r.avg_steps_ci95[1].to_string(),
            r.timeout_pct.to_string(),
            r.timeout_pct_ci95[0].to_string(),
            r.timeout_pct_ci95[1].to_string(),
            r.interval.to_string(),
            r.seeds
                .iter()
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
                .join(" "),
            r.episodes.to_string(),
            r.eval_seed.to_string(),
            r.train_wall_s.map_or(String::new(), |w| format!("{w:.1}")),
            ((r.eval_wall_s * 10.0).round() / 10.0).to_string(),
            r.paper_collision_pct
                .map_or(String::new(), |v| v.to_string()),
            r.paper_avg_steps.map_or(String::new(), |v| v.to_string()),
            r.paper_timeout_pct.map_or(String::new(), |v| v.to_string()),
        ]);
    }
    s
}

/// The policy, episode index and frames of the figure episode: the first evaluation episode from
/// `figure_episode` on in which the figure's policy (belief RL when it ran) reaches the goal.
#[cfg(feature = "figures")]
fn figure_episode(
    cfg: &ReproduceConfig,
    out: &Path,
) -> Result<(PolicyId, u64, Vec<crate::experiment::eval::Frame>)> {
    use crate::experiment::eval::{episode_rng, episode_start, record_episode};
    let policies = cfg.policies()?;
    let p = [
        PolicyId::BeliefRl,
        PolicyId::Rl,
        PolicyId::RlFo,
        PolicyId::MctsFo,
    ]
    .into_iter()
    .chain(policies.iter().copied())
    .find(|p| policies.contains(p))
    .expect("at least one policy");
    let k = p.learned().map(|_| 0);
    let record: EvalRecord = read_json(&eval_path(out, p, k))?;
    let from = cfg.reproduce.figure_episode.min(record.episodes.len() - 1);
    let e = (from..record.episodes.len())
        .find(|&e| record.episodes[e].outcome == Outcome::Goal)
        .unwrap_or(from) as u64;
    let scenario = cfg.eval_scenario(p);
    let policy = policy_of(cfg, out, p, k)?;
    let seed = cfg.reproduce.eval_seed;
    let (_, frames) = record_episode(
        episode_start(&scenario, seed, e),
        &scenario,
        &policy,
        &mut episode_rng(seed, e),
    );
    Ok((p, e, frames))
}

/// The figures of the report: the bar plots (Fig. 4) and the figure episode (Fig. 3) as a
/// time-space diagram and an animation. Returns the Markdown that shows them.
#[cfg(feature = "figures")]
fn report_figures(cfg: &ReproduceConfig, out: &Path, rows: &[Row]) -> Result<String> {
    use super::figures::{self, Bar};
    let panels = [
        ("Collisions (%)", 0usize),
        ("Number of steps", 1),
        ("Time-out failures (%)", 2),
    ]
    .map(|(title, m)| {
        (
            title,
            rows.iter()
                .map(|r| {
                    let p = PolicyId::parse(r.policy).expect("known policy");
                    let (value, ci95) = match m {
                        0 => (r.collision_pct, r.collision_pct_ci95),
                        1 => (r.avg_steps, r.avg_steps_ci95),
                        _ => (r.timeout_pct, r.timeout_pct_ci95),
                    };
                    Bar {
                        label: r.label.to_string(),
                        value,
                        ci95,
                        paper: p.paper().map(|v| v[m]),
                    }
                })
                .collect::<Vec<_>>(),
        )
    });
    figures::barplots(&panels, &out.join("barplots.png"))?;
    figures::barplots(&panels, &out.join("barplots.svg"))?;
    let (fp, e, frames) = figure_episode(cfg, out)?;
    let title = format!(
        "{} in dense traffic, evaluation episode {e} (seed {})",
        fp.label(),
        cfg.reproduce.eval_seed
    );
    let dt = crate::model::scenario::DT;
    figures::trajectory(&frames, dt, &title, &out.join("trajectory.png"))?;
    figures::trajectory(&frames, dt, &title, &out.join("trajectory.svg"))?;
    if cfg.reproduce.gif {
        figures::episode(&frames, &out.join("episode.gif"))?;
    }
    Ok(format!(
        "\n![bar plots](barplots.png)\n\n![{} episode {e}](trajectory.png)\n",
        fp.label()
    ))
}

/// A build without the `figures` feature writes the tables only.
#[cfg(not(feature = "figures"))]
fn report_figures(_cfg: &ReproduceConfig, _out: &Path, _rows: &[Row]) -> Result<String> {
    Ok("\nFigures: not drawn (a build without the `figures` feature).\n".into())
}

/// `results.json`: the rows with what produced them. Fields in alphabetical order, the order
/// the file has always had (the rows go through `serde_json::Value`, whose maps sort their keys,
/// for the same reason).
#[derive(Serialize)]
struct ResultsFile<'a> {
    command: &'a str,
    eval_episodes: usize,
    eval_seed: u64,
    /// the table's fit to the paper's (`experiment::fit`)
    fit: &'a Fit,
    machine: &'a str,
    /// env steps of each PQN row's training (absent without PQN rows)
    #[serde(skip_serializing_if = "Option::is_none")]
    pqn_train_steps: Option<u64>,
    rows: serde_json::Value,
    scenario: &'static str,
    seeds: usize,
    /// the evaluation scenario's start speeds and IDM variant
    setting: &'a str,
    stage_wall_s_this_invocation: BTreeMap<&'a str, f64>,
    train_steps: u64,
}

/// The fit of the stored evaluations (each policy's records) to the paper's table.
fn table_fit(records: &[(PolicyId, Vec<EvalRecord>)]) -> Fit {
    let stats: Vec<(PolicyId, Vec<Vec<EpisodeStats>>)> = records
        .iter()
        .filter(|(p, _)| p.paper().is_some())
        .map(|(p, rs)| (*p, rs.iter().map(EvalRecord::stats).collect()))
        .collect();
    let samples: Vec<RowSample> = stats
        .iter()
        .map(|(p, runs)| RowSample {
            policy: p.label(),
            group: p.group(),
            paper: p.paper().expect("rows beyond the paper are left out above"),
            runs: runs.iter().map(Vec::as_slice).collect(),
        })
        .collect();
    fit(&samples)
}

fn report_stage(
    cfg: &ReproduceConfig,
    out: &Path,
    command: &str,
    timings: &[(String, f64)],
) -> Result<Vec<Row>> {
    // Every evaluation is read once, for its row and for the fit.
    let records: Vec<(PolicyId, Vec<EvalRecord>)> = cfg
        .policies()?
        .into_iter()
        .map(|p| Ok((p, records_of(cfg, out, p)?)))
        .collect::<Result<_>>()?;
    let rows: Vec<Row> = records
        .iter()
        .map(|(p, rs)| row_of(cfg, out, *p, rs))
        .collect::<Result<_>>()?;
    let machine = super::machine_info();
    let fit = table_fit(&records);
    let setting = super::preset::describe(&cfg.scenario);
    let pqn_train_steps = cfg.pqn_steps()?;
    write_atomic(&out.join("results.csv"), csv(&rows).as_bytes())?;
    write_json(
        &out.join("results.json"),
        &ResultsFile {
            command,
            eval_episodes: cfg.reproduce.eval_episodes,
            eval_seed: cfg.reproduce.eval_seed,
            fit: &fit,
            machine: &machine,
            pqn_train_steps,
            rows: serde_json::to_value(&rows)?,
            scenario: crate::model::config::SCENARIO_ID,
            seeds: cfg.reproduce.seeds,
            setting: &setting,
            stage_wall_s_this_invocation: timings.iter().map(|(k, v)| (k.as_str(), *v)).collect(),
            train_steps: cfg.train.steps,
        },
    )?;
    let figures_md = report_figures(cfg, out, &rows)?;
    let mut md = format!(
        "# coopmerge reproduce\n\n`{command}`\n\n{} evaluation episodes of dense traffic per policy (seed {}, the same initial states for every policy), {setting}; {} training seed(s) of {} env steps per learned policy{}{}. 95 % intervals: {}.\n\nMachine: {}.\n\n",
        cfg.reproduce.eval_episodes,
        cfg.reproduce.eval_seed,
        cfg.reproduce.seeds,
        cfg.train.steps,
        pqn_train_steps.map_or(String::new(), |n| format!(
            " ({n} for the PQN rows, the same curriculum scaled)"
        )),
        if cfg.train.eval_every > 0 {
            format!(
                "; the Double DQN rows keep the weights of their best greedy evaluation, one every {} env steps over {} episodes (the reference's procedure, spec 9.2)",
                cfg.train.eval_every, cfg.train.eval_episodes
            )
        } else {
            String::new()
        },
        if cfg.reproduce.seeds > 1 {
            "over seeds (Student t) for the learned policies, over episodes (Wilson for rates, t for steps) for the planners"
        } else {
            "over episodes (Wilson for rates, t for steps)"
        },
        machine
    );
    md += &markdown_table(&rows);
    md += "\nPaper values: `scripts/results.csv` of the reference (spec 11.1).\n";
    if rows.iter().any(|r| r.paper_avg_steps.is_none()) {
        md += "Rows without paper values go beyond the paper; they are not in the fit. The PQN rows are the paper's three inputs learned by PQN (issue 29) instead of the paper's Double DQN (docs/results.md, \"PQN\"); the others are `--extended`'s (docs/results.md, \"Beyond the paper's planners\").\n";
    }
    for r in rows.iter().filter(|r| r.shield_replaced_pct.is_some()) {
        md += &format!(
            "{}: the shield replaced {:.2} % of the actions; no action was safe at {} decisions (all seeds).\n",
            r.label,
            r.shield_replaced_pct.unwrap_or(0.0),
            r.shield_none_safe.unwrap_or(0)
        );
    }
    md += "\n";
    md += &super::fit::markdown(&fit);
    md += "\n";
    // Wall times as recorded when each stage ran (a resumed stage keeps its first timing).
    md += "| policy | training wall time (s, all seeds) | evaluation wall time (s) |\n|---|---|---|\n";
    for r in &rows {
        md += &format!(
            "| {} | {} | {:.1} |\n",
            r.label,
            r.train_wall_s.map_or("-".into(), |w| format!("{w:.1}")),
            r.eval_wall_s
        );
    }
    // The last timing is the total; the others are its stages.
    let this: f64 = timings
        .iter()
        .find(|t| t.0 == "total before the report")
        .map_or_else(|| timings.iter().map(|t| t.1).sum(), |t| t.1);
    md += &format!("\nThis invocation: {this:.1} s before the report.\n");
    md += &figures_md;
    write_atomic(&out.join("results.md"), md.as_bytes())?;
    Ok(rows)
}

/// What `reproduce` returns: the table's rows (also in `results.csv` / `.json`) and its
/// Markdown (`results.md` holds it with the rest of the report).
#[derive(Debug, Clone, Serialize)]
pub struct ReproduceSummary {
    pub out: PathBuf,
    pub rows: Vec<Row>,
    pub table: String,
    pub wall_s: f64,
}

/// Run the experiment `cfg` in `out` (created; an interrupted run there resumes, a directory
/// holding another config is refused): train the learned policies, evaluate every policy on the
/// same episodes, and write the report. `command` is recorded as what produced it.
pub fn reproduce(
    cfg: &ReproduceConfig,
    out: &Path,
    command: &str,
    obs: &dyn Observer,
) -> Result<ReproduceSummary> {
    // More (or fewer) seeds reuse the finished ones: every stage is kept per seed.
    let claim = claim_dir(
        out,
        "config.toml",
        cfg,
        |old: &mut ReproduceConfig| {
            // Every stage is kept per policy and seed: more seeds or rows reuse the others.
            old.reproduce.seeds = cfg.reproduce.seeds;
            old.reproduce.policies = cfg.reproduce.policies.clone();
            old.reproduce.extended = cfg.reproduce.extended;
            // How many workers run the stages changes no result.
            old.reproduce.threads = cfg.reproduce.threads;
            old.reproduce.parallel = cfg.reproduce.parallel;
            Ok(())
        },
        |_| {
            format!(
            "{} holds a run with another config (see its config.toml); use another --out, or the same settings to resume it",
            out.display()
        )
        },
    )?;
    if claim == super::Claim::Resumed {
        obs.note(&format!("resuming {}", out.display()));
    }
    write_atomic(&out.join("command.txt"), command.as_bytes())?;
    let policies = cfg.policies()?;
    let mut timings: Vec<(String, f64)> = Vec::new();
    let total = Instant::now();

    let learned = cfg.trained()?;
    let trainings: Vec<(usize, PolicyId)> = (0..cfg.reproduce.seeds)
        .flat_map(|k| learned.iter().map(move |&p| (k, p)))
        .collect();
    let n_train = trainings.len();
    let at_once = cfg.reproduce.parallel.min(n_train).max(1);
    obs.note(&format!(
        "== stage 1/3: training {} policies x {} seed(s), {} env steps each{}, {at_once} at a time",
        learned.len(),
        cfg.reproduce.seeds,
        cfg.train.steps,
        cfg.pqn_steps()?
            .map_or(String::new(), |n| format!(" ({n} for PQN)"))
    ));
    // After a failure no new training starts; the running ones finish (and stay resumable);
    // the first failure in job order is returned as it was raised, any other is noted.
    let label = |i: usize| {
        let (k, p) = trainings[i];
        format!("[{}/{n_train}] train {} seed {k}", i + 1, p.name())
    };
    let results = super::run_jobs(n_train, at_once, true, |i| {
        let (k, p) = trainings[i];
        let t = Instant::now();
        train_stage(cfg, out, p, k, &label(i), obs)?;
        Ok(t.elapsed().as_secs_f64())
    });
    let mut first_failure = None;
    for (i, r) in results.into_iter().enumerate() {
        let (k, p) = trainings[i];
        match r {
            Some(Ok(secs)) => timings.push((format!("train {} seed {k}", p.name()), secs)),
            Some(Err(e)) if first_failure.is_none() => first_failure = Some(e),
            Some(Err(e)) => obs.note(&format!("{} failed too: {e}", label(i))),
            None => {}
        }
    }
    if let Some(e) = first_failure {
        return Err(e);
    }

    let jobs: Vec<(PolicyId, Option<usize>)> = policies
        .iter()
        .flat_map(|&p| cfg.seed_indices(p).into_iter().map(move |k| (p, k)))
        .collect();
    obs.note(&format!(
        "== stage 2/3: evaluating {} policies on {} dense episodes (seed {})",
        jobs.len(),
        cfg.reproduce.eval_episodes,
        cfg.reproduce.eval_seed
    ));
    for (i, &(p, k)) in jobs.iter().enumerate() {
        let name = match k {
            Some(k) => format!("{} seed {k}", p.name()),
            None => p.name().to_string(),
        };
        let t = Instant::now();
        eval_stage(
            cfg,
            out,
            p,
            k,
            &format!("[{}/{}] eval {name}", i + 1, jobs.len()),
            obs,
        )?;
        timings.push((format!("eval {name}"), t.elapsed().as_secs_f64()));
    }

    obs.note("== stage 3/3: table and figures");
    let t = Instant::now();
    timings.push((
        "total before the report".into(),
        total.elapsed().as_secs_f64(),
    ));
    let rows = report_stage(cfg, out, command, &timings)?;
    obs.note(&format!(
        "report in {:.1} s; total {:.1} s; results in {}",
        t.elapsed().as_secs_f64(),
        total.elapsed().as_secs_f64(),
        out.display()
    ));
    Ok(ReproduceSummary {
        out: out.to_path_buf(),
        table: markdown_table(&rows),
        rows,
        wall_s: total.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_paper_toml_is_the_defaults() {
        let parsed: ReproduceConfig = toml::from_str(PAPER_TOML).expect("configs/paper.toml");
        assert_eq!(parsed, ReproduceConfig::default());
        parsed.validate().unwrap();
    }

    #[test]
    fn quick_scales_the_curriculum_to_its_budget() {
        let mut c = ReproduceConfig::default();
        c.apply_quick();
        assert_eq!(c.train.steps, 600_000);
        let stages: Vec<u64> = c.train.curriculum.iter().map(|s| s.steps).collect();
        assert_eq!(stages, vec![300_000, 300_000]);
        assert_eq!(c.reproduce.eval_episodes, 200);
        c.validate().unwrap();
        // The PQN rows keep their own budget, with the curriculum scaled to it.
        let pqn = c.run_config(PolicyId::BeliefPqn, 1).unwrap();
        assert_eq!(
            (pqn.train.algo, pqn.train.obs),
            (Algo::Pqn, ObsMode::Belief)
        );
        assert_eq!(pqn.train.steps, c.quick.pqn_steps);
        let stages: Vec<u64> = pqn.train.curriculum.iter().map(|s| s.steps).collect();
        assert_eq!(stages, vec![1_500_000, 1_500_000]);
        assert_eq!((pqn.train.seed, pqn.train.envs), (1, Some(256)));
        let rl = c.run_config(PolicyId::BeliefRl, 1).unwrap();
        assert_eq!((rl.train.algo, rl.train.steps), (Algo::Ddqn, 600_000));
        // The paper's rows keep the reference's evaluation cadence, on --quick's episodes; the
        // PQN rows keep their last weights.
        assert_eq!((rl.train.eval_every, rl.train.eval_episodes), (10_000, 200));
        assert_eq!(pqn.train.eval_every, 0);
    }

    #[test]
    fn the_paper_rows_keep_their_best_evaluated_weights_as_the_reference_did() {
        // spec 9.1-9.2: a greedy evaluation every 1e4 env steps over 1000 episodes, the best
        // weights restored at the end.
        let c = ReproduceConfig::default();
        for p in [PolicyId::RlFo, PolicyId::Rl, PolicyId::BeliefRl] {
            let t = c.run_config(p, 0).unwrap().train;
            assert_eq!(
                (t.eval_every, t.eval_episodes),
                (10_000, 1000),
                "{}",
                p.name()
            );
        }
        for p in PolicyId::PQN {
            assert_eq!(
                c.run_config(p, 0).unwrap().train.eval_every,
                0,
                "{}",
                p.name()
            );
        }
    }

    #[test]
    fn curricula_scale_by_share_and_the_last_stage_takes_the_rest() {
        let stage = |steps| Stage {
            steps,
            min_cars: 5,
            max_cars: 12,
            keep_replay: true,
            restart_exploration: false,
        };
        let mut s = vec![stage(1_000_000), stage(2_000_000)];
        scaled_curriculum(&mut s, 3_000_000, 1_000_001);
        assert_eq!((s[0].steps, s[1].steps), (333_333, 666_668));
        let mut one = vec![stage(3_000_000)];
        scaled_curriculum(&mut one, 3_000_000, 7);
        assert_eq!(one[0].steps, 7);
    }

    #[test]
    fn the_pqn_rows_train_by_default_and_can_be_left_out() {
        let c = ReproduceConfig::default();
        assert!(c.trained().unwrap().iter().filter(|p| p.is_pqn()).count() == 3);
        assert_eq!(c.pqn_steps().unwrap(), Some(3_000_000));
        let mut paper_only = c.clone();
        paper_only.reproduce.policies = PolicyId::PAPER.map(|p| p.name().to_string()).to_vec();
        assert_eq!(paper_only.pqn_steps().unwrap(), None);
        assert!(paper_only.trained().unwrap().iter().all(|p| !p.is_pqn()));
        let mut bad = c;
        bad.pqn_rows.envs = 0;
        let err = bad.validate().unwrap_err().to_string();
        assert!(err.contains("pqn") && err.contains("envs"), "{err}");
    }
}
