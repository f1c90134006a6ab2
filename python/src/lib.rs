//! The extension module `coopmerge._coopmerge`: the batch engine's `VecEnv` (spec 2-8 through
//! `coopmerge::vecenv`) and the experiment layer's `train`, `evaluate`, `reproduce` and `ablation` for
//! Python, with numpy arrays in and out and the GIL released while Rust works. The Gymnasium
//! classes around it are Python (`coopmerge/env.py`); this file only moves data and errors.
//!
//! Actions arrive in Gymnasium's `Discrete(7)` numbering, 0..=6, and become the spec's 1..=7
//! here. Errors keep the Rust message: a bad config key or value is a `ValueError` naming it,
//! a file that cannot be read an `OSError`, anything else a `RuntimeError`.
//!
//! Everything is behind the `python` feature (maturin turns it on): without it the crate is
//! empty, so the workspace builds and tests on a machine without Python.
#![cfg(feature = "python")]

use coopmerge::experiment::ablation::{self, AblationConfig};
use coopmerge::experiment::env_args::EnvArgs;
use coopmerge::experiment::error::ExperimentError;
use coopmerge::experiment::evaluate::{evaluate as evaluate_policy, EvalRequest};
use coopmerge::experiment::observer::{Observer, Silent, Task};
use coopmerge::experiment::overrides::Sources;
use coopmerge::experiment::reproduce::{reproduce as reproduce_paper, ReproduceConfig};
use coopmerge::experiment::train::{self, RunConfig};
use coopmerge::model::action::N_ACTIONS;
use coopmerge::model::config::{ConfigError, ScenarioConfig};
use coopmerge::model::observation::{OBS_DIM, OBS_NAMES};
use coopmerge::rng::{stream_seed, Domain};
use coopmerge::vecenv::{Autoreset, Engine, EnvError, StepBatch, VecEnv};
use numpy::ndarray::Array3;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray1};
use pyo3::exceptions::{PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyTuple;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

// ---------------------------------------------------------------------------------------------
// Errors

/// The Python exception of an experiment error: its whole message, in the class that says whose
/// fault it is.
fn experiment_error(e: ExperimentError) -> PyErr {
    fn kind(e: &ExperimentError) -> u8 {
        match e {
            ExperimentError::Context { cause, .. } => kind(cause),
            ExperimentError::Io(_) => 1,
            ExperimentError::Scenario(ConfigError::Io { .. }) => 1,
            ExperimentError::Invalid(_)
            | ExperimentError::Scenario(_)
            | ExperimentError::Env(_)
            | ExperimentError::Pqn(_)
            | ExperimentError::Model(_)
            | ExperimentError::TomlRead(_)
            | ExperimentError::Json(_) => 0,
            _ => 2,
        }
    }
    let msg = e.to_string();
    match kind(&e) {
        0 => PyValueError::new_err(msg),
        1 => PyOSError::new_err(msg),
        _ => PyRuntimeError::new_err(msg),
    }
}

fn env_error(e: EnvError) -> PyErr {
    match e {
        EnvError::Config(ConfigError::Io { .. }) => PyOSError::new_err(e.to_string()),
        EnvError::NeedsReset { .. } => PyRuntimeError::new_err(e.to_string()),
        _ => PyValueError::new_err(e.to_string()),
    }
}

// ---------------------------------------------------------------------------------------------
// The scenario of an env

/// The scenario config of the Python arguments (`coopmerge::experiment::env_args`).
fn resolve_scenario(
    config_json: Option<&str>,
    traffic: Option<&str>,
    belief: Option<&str>,
    obs: Option<&str>,
) -> PyResult<ScenarioConfig> {
    let args = EnvArgs {
        config_json,
        traffic,
        belief,
        obs,
        ..EnvArgs::default()
    };
    args.scenario().map_err(experiment_error)
}

/// The resolved scenario config as TOML (what `coopmerge --config` reads), for inspection.
#[pyfunction]
#[pyo3(signature = (config_json=None, traffic=None, belief=None, obs=None))]
fn scenario_toml(
    config_json: Option<&str>,
    traffic: Option<&str>,
    belief: Option<&str>,
    obs: Option<&str>,
) -> PyResult<String> {
    Ok(resolve_scenario(config_json, traffic, belief, obs)?.to_toml())
}

/// The 64-bit stream seed of env `index` of a `VecEnv` reset with `seed` (rng.rs's rule).
#[pyfunction]
fn env_stream_seed(seed: u64, index: u64) -> u64 {
    stream_seed(seed, index, Domain::Scenario)
}

// ---------------------------------------------------------------------------------------------
// The vector env

/// `num_envs` merge scenarios stepped together (the Rust `VecEnv`); `coopmerge.MergeVectorEnv`
/// and `coopmerge.MergeEnv` are the Gymnasium classes around it.
#[pyclass(module = "coopmerge._coopmerge")]
struct VecEnvCore {
    env: VecEnv,
    out: StepBatch,
    actions: Vec<u8>,
    engine: Engine,
}

impl VecEnvCore {
    fn obs_array<'py>(&self, py: Python<'py>, rows: &[f32]) -> PyResult<Bound<'py, PyArray2<f32>>> {
        PyArray1::from_slice(py, rows).reshape([self.env.n_envs(), OBS_DIM])
    }

    /// Gymnasium's actions 0..=6 (any integer dtype numpy gives) as the engine's 1..=7.
    fn load_actions(&mut self, actions: &Bound<'_, PyAny>) -> PyResult<()> {
        let n = self.env.n_envs();
        let arr: PyReadonlyArray1<'_, i64> = match actions.extract() {
            Ok(a) => a,
            Err(_) => {
                let np = actions.py().import("numpy")?;
                let a = np.call_method1("asarray", (actions,))?;
                let kind: String = a.getattr("dtype")?.getattr("kind")?.extract()?;
                if kind != "i" && kind != "u" {
                    return Err(PyValueError::new_err(format!(
                        "actions must be integers in 0..{N_ACTIONS} (Discrete({N_ACTIONS})), got dtype {}",
                        a.getattr("dtype")?.str()?
                    )));
                }
                a.call_method1("astype", ("int64",))?
                    .call_method1("reshape", (-1,))?
                    .extract()?
            }
        };
        let view = arr.as_array();
        if view.len() != n {
            return Err(PyValueError::new_err(format!(
                "expected {n} actions (one per env), got {}",
                view.len()
            )));
        }
        for (i, (&a, slot)) in view.iter().zip(self.actions.iter_mut()).enumerate() {
            if !(0..N_ACTIONS as i64).contains(&a) {
                return Err(PyValueError::new_err(format!(
                    "actions[{i}] = {a}: actions are 0..={} (Discrete({N_ACTIONS}))",
                    N_ACTIONS - 1
                )));
            }
            *slot = a as u8 + 1;
        }
        Ok(())
    }

    fn mask_of(&self, mask: Option<Vec<bool>>) -> PyResult<Vec<bool>> {
        let n = self.env.n_envs();
        match mask {
            None => Ok(vec![true; n]),
            Some(m) if m.len() == n => Ok(m),
            Some(m) => Err(PyValueError::new_err(format!(
                "reset_mask has {} entries, the env has {n} envs",
                m.len()
            ))),
        }
    }
}

/// A one-env step: `(obs, reward, terminated, truncated, collision, goal, timeout)`.
type OneStep<'py> = (Bound<'py, PyArray1<f32>>, f64, bool, bool, bool, bool, bool);

#[pymethods]
impl VecEnvCore {
    #[new]
    #[pyo3(signature = (num_envs, config_json=None, traffic=None, belief=None, obs=None, engine="batch", autoreset="next-step", threads=1))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        num_envs: usize,
        config_json: Option<&str>,
        traffic: Option<&str>,
        belief: Option<&str>,
        obs: Option<&str>,
        engine: &str,
        autoreset: &str,
        threads: usize,
    ) -> PyResult<Self> {
        let (env, engine) = EnvArgs {
            num_envs,
            config_json,
            traffic,
            belief,
            obs,
            engine,
            autoreset,
            threads,
        }
        .build()
        .map_err(experiment_error)?;
        Ok(VecEnvCore {
            env,
            out: StepBatch::new(num_envs),
            actions: vec![0; num_envs],
            engine,
        })
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.env.n_envs()
    }
    #[getter]
    fn obs_dim(&self) -> usize {
        OBS_DIM
    }
    #[getter]
    fn n_actions(&self) -> usize {
        N_ACTIONS
    }
    #[getter]
    fn obs_names(&self) -> Vec<&'static str> {
        OBS_NAMES.to_vec()
    }
    #[getter]
    fn config_toml(&self) -> String {
        self.env.config().to_toml()
    }
    #[getter]
    fn engine(&self) -> &'static str {
        match self.engine {
            Engine::Batch => "batch",
            Engine::Scalar => "scalar",
        }
    }
    #[getter]
    fn autoreset(&self) -> &'static str {
        match self.env.autoreset() {
            Autoreset::NextStep => "next-step",
            Autoreset::SameStep => "same-step",
            Autoreset::Disabled => "disabled",
        }
    }
    #[getter]
    fn threads(&self) -> usize {
        self.env.par().n_threads()
    }
    /// env steps taken so far (a vector step of N envs counts N)
    #[getter]
    fn env_steps(&self) -> u64 {
        self.env.env_steps()
    }
    /// The box that holds every observation of this config, (low, high) per slot
    /// (`coopmerge::model::observation::ObsBounds`, which the soak checks at every step).
    #[getter]
    fn obs_bounds(&self) -> (Vec<f32>, Vec<f32>) {
        let b = coopmerge::model::observation::ObsBounds::of(self.env.config());
        (b.low.to_vec(), b.high.to_vec())
    }
    #[getter]
    fn ego_initial_speed(&self) -> f64 {
        self.env.config().ego_initial_speed
    }

    /// Re-seed the envs of `mask` (all when None) as single envs seeded with `seeds[i]` (env i
    /// then runs exactly as `MergeEnv().reset(seed=seeds[i])` does) and start new episodes.
    #[pyo3(signature = (seeds, mask=None))]
    fn reset_seeds<'py>(
        &mut self,
        py: Python<'py>,
        seeds: Vec<u64>,
        mask: Option<Vec<bool>>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let mask = self.mask_of(mask)?;
        let streams: Vec<u64> = seeds
            .iter()
            .map(|&s| stream_seed(s, 0, Domain::Scenario))
            .collect();
        let (env, out) = (&mut self.env, &mut self.out);
        py.detach(|| env.reset_envs_with_seeds(&mask, &streams, out))
            .map_err(env_error)?;
        self.obs_array(py, &self.out.obs)
    }

    /// Reset every env as the Rust `VecEnv::reset(seed)` does (env i takes stream (seed, i)).
    fn reset_vecenv<'py>(
        &mut self,
        py: Python<'py>,
        seed: u64,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let (env, out) = (&mut self.env, &mut self.out);
        py.detach(|| env.reset(seed, out)).map_err(env_error)?;
        self.obs_array(py, &self.out.obs)
    }

    /// Start new episodes in the envs of `mask` (all when None), continuing their streams.
    #[pyo3(signature = (mask=None))]
    fn reset_continue<'py>(
        &mut self,
        py: Python<'py>,
        mask: Option<Vec<bool>>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let mask = self.mask_of(mask)?;
        let (env, out) = (&mut self.env, &mut self.out);
        py.detach(|| env.reset_envs(&mask, out))
            .map_err(env_error)?;
        self.obs_array(py, &self.out.obs)
    }

    /// One vector step. Returns `(obs, reward, terminated, truncated, collision, goal, timeout,
    /// final_obs, has_final_obs)`, fresh arrays; the last two are None unless autoreset is
    /// same-step.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        self.load_actions(actions)?;
        let (env, out, acts) = (&mut self.env, &mut self.out, &self.actions);
        py.detach(|| env.step(acts, out)).map_err(env_error)?;
        let o = &self.out;
        let reward: Vec<f64> = o.reward.iter().map(|&r| r as f64).collect();
        let same_step = self.env.autoreset() == Autoreset::SameStep;
        let (final_obs, has_final) = if same_step {
            (
                self.obs_array(py, &o.final_obs)?.into_any(),
                PyArray1::from_slice(py, &o.has_final_obs).into_any(),
            )
        } else {
            (py.None().into_bound(py), py.None().into_bound(py))
        };
        PyTuple::new(
            py,
            [
                self.obs_array(py, &o.obs)?.into_any(),
                reward.into_pyarray(py).into_any(),
                PyArray1::from_slice(py, &o.terminated).into_any(),
                PyArray1::from_slice(py, &o.truncated).into_any(),
                PyArray1::from_slice(py, &o.collision).into_any(),
                PyArray1::from_slice(py, &o.goal).into_any(),
                PyArray1::from_slice(py, &o.timeout).into_any(),
                final_obs,
                has_final,
            ],
        )
    }

    /// One step of a one-env core (the single env's path: scalars out, no arrays but the
    /// observation). Returns `(obs, reward, terminated, truncated, collision, goal, timeout)`.
    fn step_one<'py>(&mut self, py: Python<'py>, action: i64) -> PyResult<OneStep<'py>> {
        if self.env.n_envs() != 1 {
            return Err(PyValueError::new_err(format!(
                "step_one steps a one-env core; this one has {} envs",
                self.env.n_envs()
            )));
        }
        if !(0..N_ACTIONS as i64).contains(&action) {
            return Err(PyValueError::new_err(format!(
                "action {action}: actions are 0..={} (Discrete({N_ACTIONS}))",
                N_ACTIONS - 1
            )));
        }
        self.actions[0] = action as u8 + 1;
        // One scenario steps in a few hundred nanoseconds: releasing the GIL would cost more
        // than it frees.
        self.env
            .step(&self.actions, &mut self.out)
            .map_err(env_error)?;
        let o = &self.out;
        Ok((
            PyArray1::from_slice(py, &o.obs[..OBS_DIM]),
            o.reward[0] as f64,
            o.terminated[0],
            o.truncated[0],
            o.collision[0],
            o.goal[0],
            o.timeout[0],
        ))
    }

    /// Env `i`'s belief: the estimated cooperation level of each main-lane car, or None without
    /// a belief filter.
    fn belief(&self, i: usize) -> PyResult<Option<Vec<f64>>> {
        self.check_index(i)?;
        let n = self.env.scenario(i).n_cars();
        Ok(self
            .env
            .belief(i)
            .map(|b| (0..n).map(|k| b.estimate(k)).collect()))
    }

    /// Env `i`'s top-down frame, `height x width x 3` uint8 (the frame `coopmerge render`
    /// draws), with the belief above the cars when there is one.
    fn render_rgb<'py>(
        &self,
        py: Python<'py>,
        i: usize,
    ) -> PyResult<Bound<'py, numpy::PyArray3<u8>>> {
        self.check_index(i)?;
        let sc = self.env.scenario(i);
        let belief = self.belief(i)?;
        let (buf, (w, h)) = py
            .detach(|| coopmerge::experiment::figures::scene_rgb(&sc, belief.as_deref()))
            .map_err(experiment_error)?;
        let img = Array3::from_shape_vec((h as usize, w as usize, 3), buf)
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        Ok(img.into_pyarray(py))
    }
}

impl VecEnvCore {
    fn check_index(&self, i: usize) -> PyResult<()> {
        if i >= self.env.n_envs() {
            return Err(PyValueError::new_err(format!(
                "env index {i}: the env has {} envs",
                self.env.n_envs()
            )));
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------
// The experiment layer

/// An observer that prints news and a line per tenth of each task to stderr, or nothing.
struct Log {
    verbose: bool,
}

struct LogTask {
    label: String,
    total: u64,
    shown: AtomicU64,
    verbose: bool,
}

impl Observer for Log {
    fn note(&self, line: &str) {
        if self.verbose {
            eprintln!("{line}");
        }
    }
    fn task(&self, label: &str, total: u64) -> Box<dyn Task + '_> {
        if !self.verbose {
            return Silent.task(label, total);
        }
        Box::new(LogTask {
            label: label.to_string(),
            total: total.max(1),
            shown: AtomicU64::new(0),
            verbose: self.verbose,
        })
    }
}

impl Task for LogTask {
    fn set(&self, done: u64, status: &str) {
        let tenth = done.saturating_mul(10) / self.total;
        if self.verbose && self.shown.fetch_max(tenth, Ordering::Relaxed) < tenth {
            eprintln!("{}: {done}/{} {status}", self.label, self.total);
        }
    }
    fn finish(&self) {}
}

fn path_opt(p: Option<PathBuf>) -> Option<PathBuf> {
    p.filter(|p| !p.as_os_str().is_empty())
}

/// The run config of `coopmerge train --config FILE --set ...`: the defaults, then the TOML file
/// `config`, then `sets`, checked (`RunConfig::finish`).
fn run_config(config: Option<PathBuf>, sets: &[String]) -> Result<RunConfig, ExperimentError> {
    let config = path_opt(config);
    let sources = Sources {
        file: config.as_deref(),
        values: Vec::new(),
        sets,
    };
    let mut cfg: RunConfig = sources.resolve(RunConfig::defaults_tree(), "run config")?;
    cfg.finish()?;
    Ok(cfg)
}

/// Train a policy (`coopmerge train`): the run config is the defaults, then the TOML file
/// `config`, then `sets` (`KEY=VALUE`, as `--set`); the run directory is `out` (default
/// `runs/merge-v0__ALGO__OBS__seedK__UNIXTIME`). With `resume`, continue the interrupted run
/// in that directory instead. Returns the JSON report `coopmerge train` prints.
#[pyfunction]
#[pyo3(signature = (config=None, sets=Vec::new(), out=None, resume=None, command="coopmerge.train (Python)", verbose=false))]
fn train_json(
    py: Python<'_>,
    config: Option<PathBuf>,
    sets: Vec<String>,
    out: Option<PathBuf>,
    resume: Option<PathBuf>,
    command: &str,
    verbose: bool,
) -> PyResult<String> {
    let log = Log { verbose };
    let report = py
        .detach(|| match path_opt(resume) {
            Some(dir) => train::resume(&dir, None, None, command, &log),
            None => {
                let cfg = run_config(config, &sets)?;
                let dir = path_opt(out).unwrap_or_else(|| cfg.default_dir());
                train::train(&cfg, &dir, command, &log)
            }
        })
        .map_err(experiment_error)?;
    Ok(report.json().to_string())
}

/// Evaluate a policy (`coopmerge eval`): `request_json` holds `EvalRequest`'s keys (policy,
/// obs, planner, episodes, seed, threads; unknown keys refused), the scenario is resolved as
/// the envs' is. Returns the JSON summary `coopmerge eval --json` prints.
#[pyfunction]
#[pyo3(signature = (request_json, config_json=None, traffic=None, belief=None, verbose=false))]
fn evaluate_json(
    py: Python<'_>,
    request_json: &str,
    config_json: Option<&str>,
    traffic: Option<&str>,
    belief: Option<&str>,
    verbose: bool,
) -> PyResult<String> {
    let req: EvalRequest = serde_json::from_str(request_json)
        .map_err(|e| PyValueError::new_err(format!("evaluate: {e}")))?;
    let scenario = resolve_scenario(config_json, traffic, belief, None)?;
    let log = Log { verbose };
    let report = py
        .detach(|| evaluate_policy(&scenario, &req, &log))
        .map_err(experiment_error)?;
    json_of(&report)
}

/// Reproduce the paper's table (`coopmerge reproduce`) in `out`: the embedded configs/paper.toml,
/// then the file `config`, then `sets`, scaled down by `quick`. Returns the summary as JSON
/// (rows, Markdown table, wall time).
#[pyfunction]
#[pyo3(signature = (out, config=None, sets=Vec::new(), quick=false, command="coopmerge.reproduce (Python)", verbose=false))]
fn reproduce_json(
    py: Python<'_>,
    out: PathBuf,
    config: Option<PathBuf>,
    sets: Vec<String>,
    quick: bool,
    command: &str,
    verbose: bool,
) -> PyResult<String> {
    let log = Log { verbose };
    let summary = py
        .detach(|| {
            let config = path_opt(config);
            let sources = Sources {
                file: config.as_deref(),
                values: Vec::new(),
                sets: &sets,
            };
            let cfg = ReproduceConfig::resolve(&sources, quick)?;
            reproduce_paper(&cfg, Path::new(&out), command, &log)
        })
        .map_err(experiment_error)?;
    json_of(&summary)
}

// ---------------------------------------------------------------------------------------------
// The ablation grid, in the three steps a sweep's driver and workers call
// (coopmerge::experiment::ablation: prepare, run_one, report)

/// The sources of a grid: the TOML file `config` (optional here: a dict from Python arrives as
/// `sets`), then `sets`.
fn ablation_config(
    config: Option<PathBuf>,
    sets: &[String],
) -> Result<AblationConfig, ExperimentError> {
    let config = path_opt(config);
    AblationConfig::resolve_sources(&Sources {
        file: config.as_deref(),
        values: Vec::new(),
        sets,
    })
}

fn json_of(value: &impl serde::Serialize) -> PyResult<String> {
    serde_json::to_string(value).map_err(|e| PyRuntimeError::new_err(e.to_string()))
}

fn toml_of(value: &impl serde::Serialize) -> PyResult<String> {
    toml::to_string(value).map_err(|e| PyRuntimeError::new_err(e.to_string()))
}

/// Run the whole grid here (`coopmerge ablation`), `ablation.parallel` runs at a time. Returns
/// the summary (report Markdown, every run's evaluation) as JSON.
#[pyfunction]
#[pyo3(signature = (out, config=None, sets=Vec::new(), command="coopmerge.ablation (Python)", verbose=false))]
fn ablation_json(
    py: Python<'_>,
    out: PathBuf,
    config: Option<PathBuf>,
    sets: Vec<String>,
    command: &str,
    verbose: bool,
) -> PyResult<String> {
    let log = Log { verbose };
    let summary = py
        .detach(|| {
            let cfg = ablation_config(config, &sets)?;
            ablation::ablation(&cfg, &out, command, &log)
        })
        .map_err(experiment_error)?;
    json_of(&summary)
}

/// A sweep's first step: resolve the grid, claim `out` for it (`config.toml`, `command.txt`;
/// a directory holding another grid is refused) and list its runs. Returns JSON:
/// `{"config_toml": the resolved grid, "runs": [{"cell", "cell_name", "seed", "name",
/// "finished"}]}`, `cell` being the index into `ablation.cells`.
#[pyfunction]
#[pyo3(signature = (out, config=None, sets=Vec::new(), command="coopmerge.sweep (Python)"))]
fn ablation_prepare(
    out: PathBuf,
    config: Option<PathBuf>,
    sets: Vec<String>,
    command: &str,
) -> PyResult<String> {
    let (cfg, runs) = (|| {
        let cfg = ablation_config(config, &sets)?;
        let runs = ablation::prepare(&cfg, &out, command)?;
        Ok((cfg, runs))
    })()
    .map_err(experiment_error)?;
    let text = toml_of(&cfg)?;
    let runs: Vec<serde_json::Value> = runs
        .iter()
        .map(|(cell, seed, done)| {
            let index = cfg.ablation.cells.iter().position(|c| c == cell);
            serde_json::json!({
                "cell": index,
                "cell_name": cell.name(),
                "seed": seed,
                "name": ablation::run_name(*cell, *seed),
                "finished": done.is_some(),
            })
        })
        .collect();
    json_of(&serde_json::json!({ "config_toml": text, "runs": runs }))
}

/// A sweep worker's step: train and evaluate the run (`ablation.cells[cell]`, `seed`) of the
/// resolved grid `config_toml` in `out/runs/NAME/` (any directory: the worker's own), the
/// function `coopmerge ablation` runs for each run. Returns the run's evaluation as JSON.
#[pyfunction]
#[pyo3(signature = (config_toml, cell, seed, out, verbose=false))]
fn ablation_run(
    py: Python<'_>,
    config_toml: &str,
    cell: usize,
    seed: u64,
    out: PathBuf,
    verbose: bool,
) -> PyResult<String> {
    let log = Log { verbose };
    let eval = py
        .detach(|| {
            let cfg = AblationConfig::from_resolved_toml(config_toml)?;
            let Some(&c) = cfg.ablation.cells.get(cell) else {
                return Err(ExperimentError::Invalid(format!(
                    "ablation_run: cell {cell} does not exist (the grid has {} cells)",
                    cfg.ablation.cells.len()
                )));
            };
            let label = format!("{} seed {seed}", c.name());
            ablation::run_one(&cfg, &out, c, seed, &label, &log)
        })
        .map_err(experiment_error)?;
    json_of(&eval)
}

/// A sweep's last step: the report of the finished grid in `out` (`ablation.csv`,
/// `ablation-timings.csv`, `ablation.md`), recomputed from the runs' files, as JSON.
#[pyfunction]
#[pyo3(signature = (config_toml, out, command="coopmerge.sweep (Python)"))]
fn ablation_report(config_toml: &str, out: PathBuf, command: &str) -> PyResult<String> {
    let summary = AblationConfig::from_resolved_toml(config_toml)
        .and_then(|cfg| ablation::report(&cfg, &out, command))
        .map_err(experiment_error)?;
    json_of(&summary)
}

/// The run config of `coopmerge train --config FILE --set ...`, resolved and checked, as the TOML
/// a run directory's `config.toml` holds (every key, the defaults included). A search's driver
/// checks its base config and writes its best one with it.
#[pyfunction]
#[pyo3(signature = (config=None, sets=Vec::new()))]
fn run_config_toml(config: Option<PathBuf>, sets: Vec<String>) -> PyResult<String> {
    toml_of(&run_config(config, &sets).map_err(experiment_error)?)
}

/// A JSON object as a TOML document (tables for objects), for the configs Python writes.
#[pyfunction]
fn toml_of_json(json: &str) -> PyResult<String> {
    let value: toml::Value = serde_json::from_str(json)
        .map_err(|e| PyValueError::new_err(format!("toml_of_json: {e}")))?;
    toml::to_string(&value).map_err(|e| PyValueError::new_err(format!("toml_of_json: {e}")))
}

/// What this build of the module was compiled for: the target CPU features the SIMD kernels
/// use (checked against the running CPU by `coopmerge/_cpu.py` before this module loads).
#[pyfunction]
fn build_info() -> Vec<(&'static str, bool)> {
    vec![
        ("sse2", cfg!(target_feature = "sse2")),
        ("avx", cfg!(target_feature = "avx")),
        ("avx2", cfg!(target_feature = "avx2")),
        ("fma", cfg!(target_feature = "fma")),
        ("bmi2", cfg!(target_feature = "bmi2")),
        ("avx512f", cfg!(target_feature = "avx512f")),
    ]
}

#[pymodule]
fn _coopmerge(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<VecEnvCore>()?;
    m.add_function(wrap_pyfunction!(scenario_toml, m)?)?;
    m.add_function(wrap_pyfunction!(env_stream_seed, m)?)?;
    m.add_function(wrap_pyfunction!(train_json, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate_json, m)?)?;
    m.add_function(wrap_pyfunction!(reproduce_json, m)?)?;
    m.add_function(wrap_pyfunction!(build_info, m)?)?;
    m.add_function(wrap_pyfunction!(ablation_json, m)?)?;
    m.add_function(wrap_pyfunction!(ablation_prepare, m)?)?;
    m.add_function(wrap_pyfunction!(ablation_run, m)?)?;
    m.add_function(wrap_pyfunction!(ablation_report, m)?)?;
    m.add_function(wrap_pyfunction!(run_config_toml, m)?)?;
    m.add_function(wrap_pyfunction!(toml_of_json, m)?)?;
    m.add("OBS_DIM", OBS_DIM)?;
    m.add("N_ACTIONS", N_ACTIONS)?;
    m.add(
        "ACTION_NAMES",
        coopmerge::model::action::ACTION_NAMES.to_vec(),
    )?;
    m.add("SCENARIO_ID", coopmerge::model::config::SCENARIO_ID)?;
    Ok(())
}
