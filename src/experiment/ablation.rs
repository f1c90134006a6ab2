//! The ablation (`coopmerge ablation`): a grid of (algorithm x observation mode x seed) trainings,
//! each evaluated greedily on the same seeded episodes, summarised per cell as the mean and 95 %
//! interval over seeds. It answers questions like the one `configs/belief-vs-memory.toml` asks:
//! does an explicit belief input beat implicit recurrent memory (DRQN) on the merge task?
//!
//! Each run is a `train` run directory (`DIR/runs/ALGO-OBS-seedS/`) with its evaluation
//! (`ablation-eval.json` there); finished runs are skipped and interrupted ones resume from their
//! checkpoint, so the command can be rerun until the grid is complete.
//!
//! The grid is three steps that other drivers reuse: [`prepare`] claims `DIR` and lists the runs,
//! [`run_one`] trains and evaluates one (cell, seed) in any directory, [`report`] recomputes the
//! tables from the runs' files. `coopmerge ablation` runs them on threads here; the Python
//! package's Ray sweep (`python -m coopmerge.sweep`) runs `run_one` in Ray workers and copies
//! their run directories back into the same layout, so both write the same `ablation.csv`.
//! `ablation.csv` holds only results, which are the same bits wherever a run was made; the wall
//! times are in `ablation-timings.csv`.

use super::error::{ensure, Context, ExperimentError, Result};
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
        Self::resolve_sources(&sources).with_context(|| format!("{}", file.display()))
    }

    /// The grid of `sources` (file, values, `--set`s, in that order) over the defaults, checked.
    pub fn resolve_sources(sources: &Sources) -> Result<Self> {
        let cfg: AblationConfig =
            sources.resolve(tree_of(&AblationConfig::default()), "ablation config")?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The run of `cell` with training seed `seed`. The grid's `[scenario.belief]` table, if
    /// any, configures the filter of its belief cells; the other cells run without one.
    pub fn run_config(&self, cell: Cell, seed: u64) -> Result<RunConfig> {
        let mut scenario = self.scenario.clone();
        if cell.obs != ObsMode::Belief {
            scenario.belief = None;
        }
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
            scenario,
        };
        run.finish()
            .with_context(|| format!("the runs of {}", cell.name()))?;
        Ok(run)
    }

    /// A grid stored by [`prepare`] (`DIR/config.toml`, the resolved config), as the workers of
    /// a sweep receive it: parsed with unknown keys refused, then checked.
    pub fn from_resolved_toml(text: &str) -> Result<Self> {
        let cfg: AblationConfig = toml::from_str(text)
            .map_err(|e| ExperimentError::Invalid(format!("ablation config: {e}")))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Every (cell, seed) of the grid, cell by cell: the order of the runs and of the report.
    pub fn jobs(&self) -> Vec<(Cell, u64)> {
        let g = &self.ablation;
        g.cells
            .iter()
            .flat_map(|&c| g.seeds.iter().map(move |&s| (c, s)))
            .collect()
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

/// The file in a run directory that marks the run finished: its evaluation, written last.
pub const EVAL_FILE: &str = "ablation-eval.json";

/// The run directory's name of `cell` with training seed `seed` (under `DIR/runs/`).
pub fn run_name(cell: Cell, seed: u64) -> String {
    format!("{}-seed{seed}", cell.name())
}

/// The run directory of `cell` with training seed `seed`.
pub fn run_dir(out: &Path, cell: Cell, seed: u64) -> PathBuf {
    out.join("runs").join(run_name(cell, seed))
}

/// The evaluation of the finished run `(cell, seed)` in `out`, or None when it has not
/// finished; an evaluation of other episodes is refused (the directory holds another grid).
pub fn finished(
    cfg: &AblationConfig,
    out: &Path,
    cell: Cell,
    seed: u64,
) -> Result<Option<RunEval>> {
    let same = |old: &RunEval| {
        old.eval_seed == cfg.ablation.eval_seed && old.episodes == cfg.ablation.eval_episodes
    };
    stored(&run_dir(out, cell, seed).join(EVAL_FILE), same)
}

/// Train and evaluate one run of the grid in `out/runs/NAME/` unless it finished earlier, and
/// return its evaluation.
pub fn run_one(
    cfg: &AblationConfig,
    out: &Path,
    cell: Cell,
    seed: u64,
    label: &str,
    obs: &dyn Observer,
) -> Result<RunEval> {
    let run = cfg.run_config(cell, seed)?;
    let dir = run_dir(out, cell, seed);
    let path = dir.join(EVAL_FILE);
    if let Some(old) = finished(cfg, out, cell, seed)? {
        obs.note(&format!("{label}: finished earlier, kept"));
        return Ok(old);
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
    Ok(e)
}

/// What `ablation` returns: the report's Markdown (also `ablation.md`) and every run's
/// evaluation (the rows of `ablation.csv`), cell by cell.
#[derive(Debug, Clone, Serialize)]
pub struct AblationSummary {
    pub out: PathBuf,
    pub markdown: String,
    pub runs: Vec<RunEval>,
}

/// Claim `out` for the grid `cfg` (created with `config.toml`, the resolved config, and
/// `command.txt`; a directory holding another config is refused) and return its runs in order,
/// each with its evaluation where it finished earlier.
pub fn prepare(
    cfg: &AblationConfig,
    out: &Path,
    command: &str,
) -> Result<Vec<(Cell, u64, Option<RunEval>)>> {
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
    cfg.jobs()
        .into_iter()
        .map(|(cell, seed)| Ok((cell, seed, finished(cfg, out, cell, seed)?)))
        .collect()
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
    let jobs = prepare(cfg, out, command)?;
    let g = &cfg.ablation;
    obs.note(&format!(
        "ablation: {} cells x {} seeds, {} env steps each, {} at a time",
        g.cells.len(),
        g.seeds.len(),
        cfg.train.steps,
        g.parallel
    ));
    let start = Instant::now();
    let label = |i: usize| {
        let (cell, seed, _) = jobs[i];
        format!("[{}/{}] {} seed {seed}", i + 1, jobs.len(), cell.name())
    };
    let failures: Vec<String> = super::run_jobs(jobs.len(), g.parallel, false, |i| {
        let (cell, seed, _) = jobs[i];
        run_one(cfg, out, cell, seed, &label(i), obs)
    })
    .into_iter()
    .enumerate()
    .filter_map(|(i, r)| match r {
        Some(Err(e)) => Some(format!("{}: {e}", label(i))),
        _ => None,
    })
    .collect();
    ensure!(
        failures.is_empty(),
        "{} run(s) failed:\n{}",
        failures.len(),
        failures.join("\n")
    );
    let summary = report(cfg, out, command)?;
    obs.note(&format!(
        "ablation done in {:.1} s; {}",
        start.elapsed().as_secs_f64(),
        out.join("ablation.md").display()
    ));
    Ok(summary)
}

/// The metrics of a run the report summarises: (column, label, range given the config, digits).
fn metrics(cfg: &AblationConfig) -> [(&'static str, &'static str, (f64, f64), usize); 4] {
    let steps = (0.0, cfg.scenario.time_limit as f64);
    let ret = (cfg.scenario.collision_reward, cfg.scenario.goal_reward);
    [
        ("collision_pct", "collisions %", (0.0, 100.0), 1),
        ("avg_steps", "steps", steps, 2),
        ("timeout_pct", "time-outs %", (0.0, 100.0), 1),
        ("avg_return", "return", ret, 3),
    ]
}

fn metric_of(e: &RunEval, column: &str) -> f64 {
    match column {
        "collision_pct" => e.collision_pct,
        "avg_steps" => e.avg_steps,
        "timeout_pct" => e.timeout_pct,
        "avg_return" => e.avg_return,
        _ => unreachable!("a metric of `metrics`"),
    }
}

/// A cell's mean over seeds with its 95 % Student-t interval, clipped to the metric's range
/// (the interval is the mean alone with one seed).
fn cell_interval(values: &[f64], range: (f64, f64)) -> (f64, [f64; 2]) {
    let m = mean_interval(values);
    if m.half_width.is_finite() {
        (
            m.mean,
            [
                (m.mean - m.half_width).max(range.0),
                (m.mean + m.half_width).min(range.1),
            ],
        )
    } else {
        (m.mean, [m.mean, m.mean])
    }
}

/// Bootstrap resamples and permutation draws of each comparison (exact permutations below
/// `EXACT_PERMUTATIONS` relabellings, which covers 10 seeds against 10).
pub const COMPARISON_RESAMPLES: usize = 10_000;

/// One comparison the grid is about: cell `a` against cell `b` (difference a - b).
#[derive(Debug, Clone, PartialEq)]
pub struct Question {
    /// "belief vs plain", "belief vs memory" or "FO vs belief"
    pub kind: &'static str,
    pub a: Cell,
    pub b: Cell,
}

/// The comparisons among `cells` that the belief-versus-memory question asks, in this order:
/// for each learner, belief against plain input; for each feed-forward learner with a
/// recurrent twin (DQN and Double DQN: DRQN; PQN: recurrent PQN), its belief input against the
/// twin's memory on plain input; and the FO input, the ceiling, against belief.
pub fn questions(cells: &[Cell]) -> Vec<Question> {
    let find = |algo, obs| {
        cells
            .iter()
            .copied()
            .find(|c| c.algo == algo && c.obs == obs)
    };
    let mut out = Vec::new();
    let mut algos: Vec<Algo> = Vec::new();
    for c in cells {
        if !algos.contains(&c.algo) {
            algos.push(c.algo);
        }
    }
    let mut ask = |kind, a: Option<Cell>, b: Option<Cell>| {
        if let (Some(a), Some(b)) = (a, b) {
            out.push(Question { kind, a, b });
        }
    };
    for &algo in &algos {
        ask(
            "belief vs plain",
            find(algo, ObsMode::Belief),
            find(algo, ObsMode::Plain),
        );
    }
    for &algo in &algos {
        let twin = match algo {
            Algo::Dqn | Algo::Ddqn => Algo::Drqn,
            Algo::Pqn => Algo::Rpqn,
            Algo::Drqn | Algo::Rpqn => continue,
        };
        ask(
            "belief vs memory",
            find(algo, ObsMode::Belief),
            find(twin, ObsMode::Plain),
        );
    }
    for &algo in &algos {
        ask(
            "FO vs belief",
            find(algo, ObsMode::Fo),
            find(algo, ObsMode::Belief),
        );
    }
    out
}

/// The report of the finished grid in `out`, recomputed from the runs' files:
/// - `ablation.csv`: one row per run, results only (the same bits wherever the runs were made);
/// - `ablation-timings.csv`: the runs' wall times;
/// - `cells.csv`: each cell's mean and 95 % Student-t interval over seeds per metric;
/// - `comparisons.csv`: for each of [`questions`] and each metric, the difference of the cells'
///   means with a bootstrap 95 % interval and a permutation-test p-value over seeds;
/// - `ablation.md`: both tables; `ablation-bars.png` / `.svg`: the cells with their intervals;
///   `ablation-curves-ALGO.png` / `.svg`: learning curves with bands over seeds.
pub fn report(cfg: &AblationConfig, out: &Path, command: &str) -> Result<AblationSummary> {
    use super::csv_record;
    let g = &cfg.ablation;
    let metrics = metrics(cfg);
    let mut csv = csv_record([
        "cell",
        "algo",
        "obs",
        "seed",
        "collision_pct",
        "avg_steps",
        "timeout_pct",
        "success_pct",
        "avg_return",
    ]);
    let mut timings = csv_record(["cell", "seed", "train_s", "eval_s"]);
    let mut cells_csv = csv_record(
        ["cell", "algo", "obs", "seeds"]
            .into_iter()
            .map(String::from)
            .chain(metrics.iter().flat_map(|m| {
                [
                    m.0.to_string(),
                    format!("{}_lo", m.0),
                    format!("{}_hi", m.0),
                ]
            })),
    );
    let mut runs = Vec::new();
    let mut md = String::from(
        "| cell | collisions % | steps | time-outs % | return |\n|---|---|---|---|---|\n",
    );
    let mut per_cell: Vec<(Cell, Vec<RunEval>)> = Vec::new();
    for cell in &g.cells {
        let evals: Vec<RunEval> = g
            .seeds
            .iter()
            .map(|&s| read_json(&run_dir(out, *cell, s).join(EVAL_FILE)))
            .collect::<Result<_>>()?;
        for e in &evals {
            csv += &csv_record([
                e.cell.clone(),
                cell.algo.name().to_string(),
                cell.obs.name().to_string(),
                e.seed.to_string(),
                e.collision_pct.to_string(),
                e.avg_steps.to_string(),
                e.timeout_pct.to_string(),
                e.success_pct.to_string(),
                e.avg_return.to_string(),
            ]);
            timings += &csv_record([
                e.cell.clone(),
                e.seed.to_string(),
                format!("{:.1}", e.train_s),
                format!("{:.1}", e.eval_s),
            ]);
        }
        let mut record = vec![
            cell.name(),
            cell.algo.name().to_string(),
            cell.obs.name().to_string(),
            evals.len().to_string(),
        ];
        let mut md_cells = Vec::new();
        for &(column, _, range, digits) in &metrics {
            let values: Vec<f64> = evals.iter().map(|e| metric_of(e, column)).collect();
            let (mean, ci) = cell_interval(&values, range);
            record.extend([mean.to_string(), ci[0].to_string(), ci[1].to_string()]);
            md_cells.push(if evals.len() > 1 {
                format!("{mean:.digits$} [{:.digits$}, {:.digits$}]", ci[0], ci[1])
            } else {
                format!("{mean:.digits$}")
            });
        }
        cells_csv += &csv_record(record);
        md += &format!("| {} | {} |\n", cell.label(), md_cells.join(" | "));
        per_cell.push((*cell, evals));
    }
    let evals_of = |c: Cell| {
        &per_cell
            .iter()
            .find(|(x, _)| *x == c)
            .expect("a cell of the grid")
            .1
    };
    let mut comparisons = csv_record([
        "question", "a", "b", "metric", "diff", "diff_lo", "diff_hi", "p_value", "exact",
        "seeds_a", "seeds_b",
    ]);
    let qs = questions(&g.cells);
    let mut md_q = String::new();
    if !qs.is_empty() {
        md_q += &format!(
            "\n## The comparisons\n\nDifference of the means over seeds (a - b), with a percentile-bootstrap 95 % interval ({COMPARISON_RESAMPLES} resamples) and a two-sided permutation-test p-value (exact where the relabellings number at most {}).\n\n| question | a | b | collisions % | time-outs % | steps | return |\n|---|---|---|---|---|---|---|\n",
            coopmerge_algos::stats::EXACT_PERMUTATIONS
        );
    }
    for (qi, q) in qs.iter().enumerate() {
        let (ea, eb) = (evals_of(q.a), evals_of(q.b));
        let mut md_cells = [String::new(), String::new(), String::new(), String::new()];
        for (mi, &(column, _, _, digits)) in metrics.iter().enumerate() {
            let va: Vec<f64> = ea.iter().map(|e| metric_of(e, column)).collect();
            let vb: Vec<f64> = eb.iter().map(|e| metric_of(e, column)).collect();
            // One seed per (question, metric), so that adding a question leaves the others'.
            let seed = (qi as u64) << 8 | mi as u64;
            let d = coopmerge_algos::stats::difference(&va, &vb, COMPARISON_RESAMPLES, seed);
            comparisons += &csv_record([
                q.kind.to_string(),
                q.a.name(),
                q.b.name(),
                column.to_string(),
                d.diff.to_string(),
                d.ci95[0].to_string(),
                d.ci95[1].to_string(),
                d.p_value.to_string(),
                d.exact.to_string(),
                va.len().to_string(),
                vb.len().to_string(),
            ]);
            // The Markdown table's order: collisions, time-outs, steps, return.
            let slot = [0, 2, 1, 3][mi];
            md_cells[slot] = format!(
                "{:+.digits$} [{:+.digits$}, {:+.digits$}], p = {:.3}",
                d.diff, d.ci95[0], d.ci95[1], d.p_value
            );
        }
        md_q += &format!(
            "| {} | {} | {} | {} |\n",
            q.kind,
            q.a.label(),
            q.b.label(),
            md_cells.join(" | ")
        );
    }
    for (_, evals) in per_cell {
        runs.extend(evals);
    }
    let md = format!(
        "# coopmerge ablation\n\n`{command}`\n\n{} seeds per cell ({:?}), {} env steps each, {} evaluation episodes (seed {}, the same states for every run), {}. Mean and 95 % Student-t interval over seeds, clipped to each metric's range.\n\n{md}{md_q}",
        g.seeds.len(),
        g.seeds,
        cfg.train.steps,
        g.eval_episodes,
        g.eval_seed,
        super::preset::describe(&cfg.scenario),
    );
    write_atomic(&out.join("ablation.csv"), csv.as_bytes())?;
    write_atomic(&out.join("ablation-timings.csv"), timings.as_bytes())?;
    write_atomic(&out.join("cells.csv"), cells_csv.as_bytes())?;
    write_atomic(&out.join("comparisons.csv"), comparisons.as_bytes())?;
    let md = md + &report_figure(cfg, out, &runs)?;
    write_atomic(&out.join("ablation.md"), md.as_bytes())?;
    Ok(AblationSummary {
        out: out.to_path_buf(),
        markdown: md,
        runs,
    })
}

/// `ablation-bars.png` and `.svg`: one bar per cell with its 95 % interval over seeds, for
/// collisions, steps and time-outs; `ablation-curves-ALGO.png` and `.svg`: each learner's
/// learning curves, a band over seeds per input. Returns the Markdown that shows them.
#[cfg(feature = "figures")]
fn report_figure(cfg: &AblationConfig, out: &Path, runs: &[RunEval]) -> Result<String> {
    use super::figures::{barplots, Bar};
    let metrics = metrics(cfg);
    let panels: Vec<(&str, Vec<Bar>)> = [0usize, 1, 2]
        .into_iter()
        .map(|mi| {
            let (column, title, range, _) = metrics[mi];
            let bars = cfg
                .ablation
                .cells
                .iter()
                .map(|c| {
                    let values: Vec<f64> = runs
                        .iter()
                        .filter(|e| e.cell == c.name())
                        .map(|e| metric_of(e, column))
                        .collect();
                    let (value, ci95) = cell_interval(&values, range);
                    Bar {
                        label: c.label(),
                        value,
                        ci95,
                        paper: None,
                    }
                })
                .collect();
            (title, bars)
        })
        .collect();
    barplots(&panels, &out.join("ablation-bars.png"))?;
    barplots(&panels, &out.join("ablation-bars.svg"))?;
    let mut md = String::from("\n![cells](ablation-bars.png)\n");
    // Learning curves, one figure per learner: its inputs' bands over seeds.
    let mut algos: Vec<Algo> = Vec::new();
    for c in &cfg.ablation.cells {
        if !algos.contains(&c.algo) {
            algos.push(c.algo);
        }
    }
    for algo in algos {
        let mut groups = Vec::new();
        for c in cfg.ablation.cells.iter().filter(|c| c.algo == algo) {
            let seeds = cfg
                .ablation
                .seeds
                .iter()
                .map(|&s| {
                    let path = run_dir(out, *c, s).join("metrics.csv");
                    let text = std::fs::read_to_string(&path)
                        .with_context(|| format!("reading {}", path.display()))?;
                    super::figures::curve_of_metrics(&text)
                        .with_context(|| path.display().to_string())
                })
                .collect::<Result<Vec<_>>>()?;
            groups.push((c.label(), seeds));
        }
        let name = format!("ablation-curves-{}", algo.name());
        super::figures::learning_curve_bands(&groups, &out.join(format!("{name}.png")))?;
        super::figures::learning_curve_bands(&groups, &out.join(format!("{name}.svg")))?;
        md += &format!("\n![{} learning curves]({name}.png)\n", algo.label());
    }
    Ok(md)
}

/// A build without the `figures` feature writes the tables only.
#[cfg(not(feature = "figures"))]
fn report_figure(_cfg: &AblationConfig, _out: &Path, _runs: &[RunEval]) -> Result<String> {
    Ok(String::new())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::overrides::merge;

    /// A shipped grid file over the defaults, as `coopmerge ablation --config` reads it, checked.
    fn shipped(text: &str) -> AblationConfig {
        let file: toml::Table = toml::from_str(text).unwrap();
        let mut tree = toml::Value::try_from(AblationConfig::default()).unwrap();
        merge(&mut tree, toml::Value::Table(file));
        let cfg: AblationConfig = tree.try_into().unwrap();
        cfg.validate().unwrap();
        cfg
    }

    #[test]
    fn questions_pair_the_cells_the_grid_is_about() {
        let c = |algo, obs| Cell { algo, obs };
        use Algo::*;
        use ObsMode::*;
        let cells = [
            c(Ddqn, Plain),
            c(Drqn, Plain),
            c(Ddqn, Belief),
            c(Drqn, Belief),
            c(Ddqn, Fo),
            c(Pqn, Belief),
            c(Rpqn, Plain),
        ];
        let got: Vec<(&str, String, String)> = questions(&cells)
            .into_iter()
            .map(|q| (q.kind, q.a.name(), q.b.name()))
            .collect();
        let want = [
            ("belief vs plain", "ddqn-belief", "ddqn-plain"),
            ("belief vs plain", "drqn-belief", "drqn-plain"),
            ("belief vs memory", "ddqn-belief", "drqn-plain"),
            ("belief vs memory", "pqn-belief", "rpqn-plain"),
            ("FO vs belief", "ddqn-fo", "ddqn-belief"),
        ];
        assert_eq!(got, want.map(|(k, a, b)| (k, a.to_string(), b.to_string())));
        assert!(questions(&[c(Dqn, Plain)]).is_empty());
    }

    #[test]
    fn shipped_uniform_config_gives_the_grid_filter_to_its_belief_cells_only() {
        let cfg = shipped(include_str!("../../configs/belief-vs-memory-uniform.toml"));
        assert_eq!(cfg.ablation.cells.len(), 15);
        for &cell in &cfg.ablation.cells {
            let run = cfg.run_config(cell, 0).unwrap();
            let s = &run.scenario;
            assert_eq!((s.min_cars, s.max_cars), (5, 12));
            assert_eq!(s.cooperation, crate::model::config::Cooperation::Uniform);
            match cell.obs {
                ObsMode::Belief => assert_eq!(
                    s.belief.as_ref().map(|b| b.filter),
                    Some(crate::model::config::FilterKind::Grid)
                ),
                _ => assert!(s.belief.is_none(), "{}", cell.name()),
            }
        }
    }

    #[test]
    fn shipped_belief_vs_memory_config_is_valid() {
        let cfg = shipped(include_str!("../../configs/belief-vs-memory.toml"));
        // Five learners x three inputs, ten seeds (issue 30).
        assert_eq!(cfg.ablation.cells.len(), 15);
        assert!(cfg.ablation.seeds.len() >= 10);
        assert_eq!((cfg.scenario.min_cars, cfg.scenario.max_cars), (10, 14));
        let kinds: Vec<&str> = questions(&cfg.ablation.cells)
            .iter()
            .map(|q| q.kind)
            .collect();
        assert_eq!(
            kinds.iter().filter(|k| **k == "belief vs memory").count(),
            3
        );
        // Each learner acts on its own number of envs: 8 for the replay learners, 256 for PQN.
        let envs = |algo| {
            cfg.run_config(
                Cell {
                    algo,
                    obs: ObsMode::Plain,
                },
                0,
            )
            .unwrap()
            .train
            .envs
        };
        assert_eq!((envs(Algo::Ddqn), envs(Algo::Pqn)), (Some(8), Some(256)));
    }
}
