//! `coopmerge train`: the flags and the printing of a training run; the run itself is
//! `coopmerge::experiment::train` (run config, run directory, checkpoints, resume).

use super::progress::Console;
use super::{enum_arg, ObsArg};
use anyhow::Result;
use clap::Args;
use coopmerge::experiment::overrides::{value_of, Sources};
use coopmerge::experiment::preset::Preset;
use coopmerge::experiment::train::{self, Algo, RunConfig};
use coopmerge_algos::backend::{BackendKind, DeviceKind};
use std::path::PathBuf;

#[derive(Args)]
pub struct TrainArgs {
    /// dqn, ddqn (Double DQN, the reference's), drqn (recurrent; the [drqn] table), pqn
    /// (parallel Q-learning on 256 envs unless --envs; the [pqn] table) or rpqn (recurrent PQN,
    /// LSTM; the [pqn] table)
    #[arg(long, value_parser = enum_arg::<Algo>, value_name = "dqn|ddqn|drqn|pqn|rpqn")]
    algo: Option<Algo>,
    #[command(flatten)]
    obs: ObsArg,
    /// scenario preset: paper (main-lane start speeds N(5, 1) m/s, the reference code's) or
    /// paper-v15 (N(15, 1), those its pretrained networks were trained with); applied after
    /// --config, before --set (docs/scenario.md)
    #[arg(long, value_parser = enum_arg::<Preset>, value_name = "paper|paper-v15")]
    preset: Option<Preset>,
    /// main-lane traffic preset
    #[arg(long, value_parser = enum_arg::<coopmerge::model::config::Traffic>, value_name = "dense|mixed")]
    traffic: Option<coopmerge::model::config::Traffic>,
    /// belief filter and encoding (with --obs belief)
    #[arg(long, value_parser = enum_arg::<coopmerge::model::config::BeliefMode>, value_name = "probability|reference|grid")]
    belief: Option<coopmerge::model::config::BeliefMode>,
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
    backend: Option<BackendKind>,
    /// device of the tch backend: cpu, cuda or auto (CUDA where present); sets
    /// dqn.backend.device and drqn.backend.device
    #[arg(long, value_name = "cpu|cuda|auto")]
    device: Option<DeviceKind>,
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
    #[arg(long, value_name = "DIR", conflicts_with_all = ["config", "set", "out", "algo", "obs", "preset", "traffic", "belief", "seed", "steps", "envs"])]
    resume: Option<PathBuf>,
}

impl TrainArgs {
    /// The run config: the defaults, `--config`, the flags, then `--set`; `--traffic` and
    /// `--belief` last.
    fn resolve(&self) -> Result<RunConfig> {
        let int = super::toml_int;
        let flags = [
            self.algo.map(|x| Ok(("train.algo", value_of(x)))),
            self.obs.obs.map(|x| Ok(("train.obs", value_of(x)))),
            self.seed.map(|x| Ok(("train.seed", int("--seed", x)?))),
            self.steps.map(|x| Ok(("train.steps", int("--steps", x)?))),
            self.envs
                .map(|x| Ok(("train.envs", int("--envs", x as u64)?))),
            self.threads
                .map(|x| Ok(("train.threads", int("--threads", x as u64)?))),
            self.eval_episodes.map(|x| {
                Ok((
                    "train.final_eval_episodes",
                    int("--eval-episodes", x as u64)?,
                ))
            }),
            self.backend.map(|x| Ok(("dqn.backend.kind", value_of(x)))),
            self.backend.map(|x| Ok(("drqn.backend.kind", value_of(x)))),
            self.device.map(|x| Ok(("dqn.backend.device", value_of(x)))),
            self.device
                .map(|x| Ok(("drqn.backend.device", value_of(x)))),
        ];
        let mut values = self.preset.map(Preset::values).unwrap_or_default();
        values.extend(flags.into_iter().flatten().collect::<Result<Vec<_>>>()?);
        let sources = Sources {
            file: self.config.as_deref(),
            values,
            sets: &self.set,
        };
        let mut cfg: RunConfig = sources.resolve(RunConfig::defaults_tree(), "run config")?;
        if let Some(t) = self.traffic {
            cfg.scenario.set_traffic(t);
        }
        if let Some(b) = self.belief {
            cfg.scenario.belief = Some(b.config());
        }
        cfg.finish()?;
        Ok(cfg)
    }
}

pub fn run(a: TrainArgs) -> Result<()> {
    let command = super::command_line();
    let report = match &a.resume {
        Some(dir) => train::resume(dir, a.backend, a.device, &command, &Console)?,
        None => {
            let cfg = a.resolve()?;
            let dir = a.out.clone().unwrap_or_else(|| cfg.default_dir());
            train::train(&cfg, &dir, &command, &Console)?
        }
    };
    println!("{}", report.json());
    Ok(())
}
