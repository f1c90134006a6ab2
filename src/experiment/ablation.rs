//! The ablation (`coopmerge ablation`): a grid of (algorithm x observation mode x seed) trainings,
//! each evaluated greedily on the same seeded episodes, summarised per cell as the mean and 95 %
//! interval over seeds. It answers questions like the one `configs/belief-vs-memory.toml` asks:
//! does an explicit belief input beat implicit recurrent memory (DRQN) on the merge task?
//!
//! Each run is a `train` run directory (`DIR/runs/ALGO-OBS-seedS/`) with its evaluation
//! (`eval.json` there, per-episode summary); finished runs are skipped and interrupted ones
//! resume from their checkpoint, so the command can be rerun until the grid is complete.

use super::error::{ensure, Context, Result};
use super::observer::Observer;
use super::overrides::{tree_of, Sources};
use super::policy::{policy_from_file, ObsMode};
use super::train::{
    train_or_resume, Algo, RunConfig, StoredTrainTime, TrainSettings, POLICY_FILE, REPORT_FILE,
};
use super::{claim_dir, read_json, stored, write_json};
use crate::experiment::eval::{evaluate_baseline, summarise};
use crate::model::config::ScenarioConfig;
use crate::par::Par;
use coopmerge_algos::checkpoint::write_atomic;
use coopmerge_algos::dqn::DqnConfig;
use coopmerge_algos::drqn::DrqnConfig;
use coopmerge_algos::pqn::PqnConfig;
use coopmerge_algos::stats::mean_interval;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

/// One cell of the grid.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Cell {
    pub algo: Algo,
    pub obs: ObsMode,
}

impl Cell {
    /// The cell's name in directories and files, `ALGO-OBS`.
    pub fn name(&self) -> String {
        format!("{}-{}", self.algo.name(), self.obs.name())
    }

    /// The cell's name in tables.
    pub fn label(&self) -> String {
        let obs = match self.obs {
            ObsMode::Plain => "plain",
            ObsMode::Fo => "FO",
            ObsMode::Belief => "belief",
        };
        format!("{} ({obs})", self.algo.label())
    }
}

/// The grid's own settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GridSettings {
    pub cells: Vec<Cell>,
    /// training seeds of every cell
    pub seeds: Vec<u64>,
    /// greedy evaluation episodes per run, on the same states for every run
    pub eval_episodes: usize,
    pub eval_seed: u64,
    /// runs trained at once (each on one core)
    pub parallel: usize,
}

impl Default for GridSettings {
    fn default() -> Self {
        let c = |algo, obs| Cell { algo, obs };
        GridSettings {
            cells: vec![
                c(Algo::Dqn, ObsMode::Plain),
                c(Algo::Ddqn, ObsMode::Plain),
                c(Algo::Drqn, ObsMode::Plain),
                c(Algo::Ddqn, ObsMode::Belief),
                c(Algo::Drqn, ObsMode::Belief),
                c(Algo::Ddqn, ObsMode::Fo),
            ],
            seeds: vec![0, 1, 2],
            eval_episodes: 1000,
            eval_seed: 2019,
            parallel: 2,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct AblationConfig {
    pub ablation: GridSettings,
    /// the training of every run (algo, obs and seed are set per run)
    pub train: TrainSettings,
    pub dqn: DqnConfig,
    pub drqn: DrqnConfig,
    pub pqn: PqnConfig,
    pub scenario: ScenarioConfig,
}

impl AblationConfig {
    /// The grid of `file` (required: the grid is the question) with `--set` overrides over the
    /// defaults, checked.
    pub fn resolve(file: &Path, sets: &[String]) -> Result<Self> {
        let sources = Sources {
            file: Some(file),
            sets,
            ..Sources::default()
        };
        let cfg: AblationConfig = sources
            .resolve(tree_of(&AblationConfig::default()), "ablation config")
            .with_context(|| format!("{}", file.display()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn run_config(&self, cell: Cell, seed: u64) -> Result<RunConfig> {
        let mut run = RunConfig {
            train: TrainSettings {
                algo: cell.algo,
                obs: cell.obs,
                seed,
                final_eval_episodes: 0,
                threads: 1,
                ..self.train.clone()
            },
            dqn: self.dqn.clone(),
            drqn: self.drqn.clone(),
            pqn: self.pqn.clone(),
            scenario: self.scenario.clone(),
        };
        run.finish()
            .with_context(|| format!("the runs of {}", cell.name()))?;
        Ok(run)
    }

    pub fn validate(&self) -> Result<()> {
        let g = &self.ablation;
        ensure!(!g.cells.is_empty(), "ablation.cells is empty");
        ensure!(!g.seeds.is_empty(), "ablation.seeds is empty");
        ensure!(
            g.eval_episodes >= 1 && g.parallel >= 1,
            "ablation.eval_episodes and ablation.parallel must be at least 1"
        );
        for (i, c) in g.cells.iter().enumerate() {
            ensure!(
                !g.cells[..i].contains(c),
                "ablation.cells: {} twice",
                c.name()
            );
            self.run_config(*c, g.seeds[0])?;
        }
        Ok(())
    }
}

/// One run's evaluation, as stored in its directory.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunEval {
    pub cell: String,
    pub seed: u64,
    pub eval_seed: u64,
    pub episodes: usize,
    pub collision_pct: f64,
    pub avg_steps: f64,
    pub timeout_pct: f64,
    pub success_pct: f64,
    pub avg_return: f64,
    pub train_s: f64,
    pub eval_s: f64,
}

const EVAL_FILE: &str = "ablation-eval.json";

/// The run directory of `cell` with training seed `seed`.
fn run_dir(out: &Path, cell: Cell, seed: u64) -> PathBuf {
    out.join("runs").join(format!("{}-seed{seed}", cell.name()))
}

/// Train and evaluate one run of the grid unless it finished earlier.
pub fn run_one(
    cfg: &AblationConfig,
    out: &Path,
    cell: Cell,
    seed: u64,
    label: &str,
    obs: &dyn Observer,
) -> Result<()> {
    let run = cfg.run_config(cell, seed)?;
    let dir = run_dir(out, cell, seed);
    let path = dir.join(EVAL_FILE);
    let same = |old: &RunEval| {
        old.eval_seed == cfg.ablation.eval_seed && old.episodes == cfg.ablation.eval_episodes
    };
    if stored(&path, same)?.is_some() {
        obs.note(&format!("{label}: finished earlier, kept"));
        return Ok(());
    }
    train_or_resume(&run, &dir, label, obs)?;
    let policy = policy_from_file(&dir.join(POLICY_FILE))?;
    let report: StoredTrainTime = read_json(&dir.join(REPORT_FILE))?;
    let start = Instant::now();
    let s = summarise(&evaluate_baseline(
        &run.scenario,
        policy,
        cfg.ablation.eval_episodes,
        cfg.ablation.eval_seed,
        Par::Seq,
        &|_| {},
    ));
    let e = RunEval {
        cell: cell.name(),
        seed,
        eval_seed: cfg.ablation.eval_seed,
        episodes: s.episodes,
        collision_pct: s.collision_pct,
        avg_steps: s.avg_steps,
        timeout_pct: s.timeout_pct,
        success_pct: s.success_pct,
        avg_return: s.avg_return,
        train_s: report.train_seconds_this_session,
        eval_s: start.elapsed().as_secs_f64(),
    };
    write_json(&path, &e)?;
    obs.note(&format!(
        "{label}: collisions {:.1} %, steps {:.2}, time-outs {:.1} %",
        e.collision_pct, e.avg_steps, e.timeout_pct
    ));
    Ok(())
}

/// What `ablation` returns: the report's Markdown (also `ablation.md`) and every run's
/// evaluation (the rows of `ablation.csv`), cell by cell.
#[derive(Debug, Clone, Serialize)]
pub struct AblationSummary {
    pub out: PathBuf,
    pub markdown: String,
    pub runs: Vec<RunEval>,
}

/// Run the grid `cfg` in `out` (created; rerun with the same config to resume; a directory
/// holding another config is refused): every (cell, seed) trained and evaluated,
/// `ablation.parallel` at a time, then the report recomputed from the runs' files.
pub fn ablation(
    cfg: &AblationConfig,
    out: &Path,
    command: &str,
    obs: &dyn Observer,
) -> Result<AblationSummary> {
    claim_dir(
        out,
        "config.toml",
        cfg,
        |_| Ok(()),
        |_| {
            format!(
                "{} holds an ablation with another config; use another --out",
                out.display()
            )
        },
    )?;
    write_atomic(&out.join("command.txt"), command.as_bytes())?;

    let g = &cfg.ablation;
    let jobs: Vec<(Cell, u64)> = g
        .cells
        .iter()
        .flat_map(|&c| g.seeds.iter().map(move |&s| (c, s)))
        .collect();
    obs.note(&format!(
        "ablation: {} cells x {} seeds, {} env steps each, {} at a time",
        g.cells.len(),
        g.seeds.len(),
        cfg.train.steps,
        g.parallel
    ));
    let start = Instant::now();
    let next = AtomicUsize::new(0);
    let failures: Mutex<Vec<String>> = Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..g.parallel.min(jobs.len()) {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(&(cell, seed)) = jobs.get(i) else {
                    break;
                };
                let label = format!("[{}/{}] {} seed {seed}", i + 1, jobs.len(), cell.name());
                if let Err(e) = run_one(cfg, out, cell, seed, &label, obs) {
                    failures
                        .lock()
                        .expect("no panics hold it")
                        .push(format!("{label}: {e}"));
                }
            });
        }
    });
    let failures = failures.into_inner().expect("threads joined");
    ensure!(
        failures.is_empty(),
        "{} run(s) failed:\n{}",
        failures.len(),
        failures.join("\n")
    );

    // The report, recomputed from the runs' files.
    let mut csv = String::from("cell,algo,obs,seed,collision_pct,avg_steps,timeout_pct,success_pct,avg_return,train_s,eval_s\n");
    let mut runs = Vec::new();
    let mut md = String::from(
        "| cell | collisions % | steps | time-outs % | return |\n|---|---|---|---|---|\n",
    );
    for cell in &g.cells {
        let evals: Vec<RunEval> = g
            .seeds
            .iter()
            .map(|&s| read_json(&run_dir(out, *cell, s).join(EVAL_FILE)))
            .collect::<Result<_>>()?;
        for e in &evals {
            csv += &format!(
                "{},{},{},{},{},{},{},{},{},{:.1},{:.1}\n",
                e.cell,
                cell.algo.name(),
                cell.obs.name(),
                e.seed,
                e.collision_pct,
                e.avg_steps,
                e.timeout_pct,
                e.success_pct,
                e.avg_return,
                e.train_s,
                e.eval_s
            );
        }
        // Mean and 95 % Student-t interval over the seeds, clipped to the metric's range.
        let cellf = |f: fn(&RunEval) -> f64, range: (f64, f64), digits: usize| {
            let m = mean_interval(&evals.iter().map(f).collect::<Vec<_>>());
            if m.half_width.is_finite() {
                format!(
                    "{:.digits$} [{:.digits$}, {:.digits$}]",
                    m.mean,
                    (m.mean - m.half_width).max(range.0),
                    (m.mean + m.half_width).min(range.1)
                )
            } else {
                format!("{:.digits$}", m.mean)
            }
        };
        let steps = (0.0, cfg.scenario.time_limit as f64);
        let ret = (cfg.scenario.collision_reward, cfg.scenario.goal_reward);
        md += &format!(
            "| {} | {} | {} | {} | {} |\n",
            cell.label(),
            cellf(|e| e.collision_pct, (0.0, 100.0), 1),
            cellf(|e| e.avg_steps, steps, 2),
            cellf(|e| e.timeout_pct, (0.0, 100.0), 1),
            cellf(|e| e.avg_return, ret, 3)
        );
        runs.extend(evals);
    }
    let md = format!(
        "# coopmerge ablation\n\n`{command}`\n\n{} seeds per cell ({:?}), {} env steps each, {} evaluation episodes (seed {}, the same states for every run). Mean and 95 % Student-t interval over seeds, clipped to each metric's range.\n\n{md}",
        g.seeds.len(),
        g.seeds,
        cfg.train.steps,
        g.eval_episodes,
        g.eval_seed
    );
    write_atomic(&out.join("ablation.csv"), csv.as_bytes())?;
    write_atomic(&out.join("ablation.md"), md.as_bytes())?;
    obs.note(&format!(
        "ablation done in {:.1} s; {}",
        start.elapsed().as_secs_f64(),
        out.join("ablation.md").display()
    ));
    Ok(AblationSummary {
        out: out.to_path_buf(),
        markdown: md,
        runs,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::overrides::merge;

    #[test]
    fn shipped_belief_vs_memory_config_is_valid() {
        let text = include_str!("../../configs/belief-vs-memory.toml");
        let file: toml::Table = toml::from_str(text).unwrap();
        let mut tree = toml::Value::try_from(AblationConfig::default()).unwrap();
        merge(&mut tree, toml::Value::Table(file));
        let cfg: AblationConfig = tree.try_into().unwrap();
        cfg.validate().unwrap();
        assert_eq!(cfg.ablation.cells.len(), 6);
        assert!(cfg.ablation.seeds.len() >= 3);
        assert_eq!((cfg.scenario.min_cars, cfg.scenario.max_cars), (10, 14));
    }
}
