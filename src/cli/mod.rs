//! Command-line interface (clap): `rollout`, `eval`, `bench`, `train`, `reproduce`, `render`,
//! `ablation`, `soak`. It parses arguments, shows progress and prints; the work is the library's
//! (`coopmerge::experiment` for training, evaluation, the reproduction and the ablation).

mod ablation;
mod bench;
mod eval;
mod progress;
mod render;
mod reproduce;
mod rollout;
mod soak;
mod train;

use anyhow::Result;
use clap::{Args, Parser, Subcommand};
use coopmerge::experiment::policy::ObsMode;
use coopmerge::experiment::preset::Preset;
use coopmerge::model::config::{ScenarioConfig, Traffic};
use serde::de::{value::StrDeserializer, DeserializeOwned};
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "coopmerge",
    version,
    about = "Cooperation-aware merging in dense traffic: simulator, evaluation, benchmarks"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the scalar engine from a scene file and print each step
    Rollout(rollout::RolloutArgs),
    /// Evaluate a policy on seeded episodes (collisions %, steps, time-outs % with 95 % intervals)
    Eval(eval::EvalArgs),
    /// Measure throughput
    Bench(bench::BenchArgs),
    /// Train DQN, Double DQN, DRQN, PQN or recurrent PQN on merge-v0 and evaluate the result greedily
    Train(train::TrainArgs),
    /// Reproduce the paper: train RL, RL (FO) and belief RL, evaluate them and the four MCTS
    /// baselines on the same dense episodes, write the table and the figures
    Reproduce(reproduce::ReproduceArgs),
    /// Draw a scene file or an evaluation episode of a run directory (png, svg or gif)
    Render(render::RenderArgs),
    /// Train and evaluate a grid of (algorithm x observation x seed) runs; a table per cell
    Ablation(ablation::AblationArgs),
    /// Step the batch engine for billions of env steps in every configuration, checking every
    /// invariant after every step and the scalar engine's agreement on a sample
    Soak(soak::SoakArgs),
}

/// A flag whose values are a library enum's serde names (`dense`, `mixed`, ...): the library's
/// types know nothing of clap, and a wrong value is refused with the names it accepts.
pub fn enum_arg<T: DeserializeOwned>(s: &str) -> Result<T, String> {
    T::deserialize(StrDeserializer::<serde::de::value::Error>::new(s)).map_err(|e| e.to_string())
}

/// `--obs`: what a network policy observes.
#[derive(Args, Clone)]
pub struct ObsArg {
    /// what the agent observes: plain (RL), fo (the true cooperation levels, RL (FO)) or
    /// belief (belief RL; `--belief` picks the filter and encoding)
    #[arg(long, value_parser = enum_arg::<ObsMode>, value_name = "plain|fo|belief")]
    pub obs: Option<ObsMode>,
}

/// Scenario options shared by subcommands.
#[derive(Args, Clone)]
pub struct ScenarioArgs {
    /// scenario config file (TOML; unknown keys are rejected); defaults are the spec's values
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// scenario preset: paper (main-lane start speeds N(5, 1) m/s, the reference code's) or
    /// paper-v15 (N(15, 1), those its pretrained networks were trained with); applied after
    /// --config, before --set (docs/scenario.md)
    #[arg(long, value_parser = enum_arg::<Preset>, value_name = "paper|paper-v15")]
    pub preset: Option<Preset>,
    /// main-lane traffic preset (sets min_cars and max_cars; overrides the config file)
    #[arg(long, value_parser = enum_arg::<Traffic>, value_name = "dense|mixed")]
    pub traffic: Option<Traffic>,
    /// track the ego's belief over cooperation levels and put it in the observation:
    /// binary filter with the paper's probability encoding, the reference code's encoding, or
    /// the grid filter (posterior mean)
    #[arg(long, value_parser = enum_arg::<coopmerge::model::config::BeliefMode>, value_name = "probability|reference|grid")]
    pub belief: Option<coopmerge::model::config::BeliefMode>,
}

impl ScenarioArgs {
    pub fn resolve(&self) -> Result<ScenarioConfig> {
        let mut cfg = match &self.config {
            Some(p) => ScenarioConfig::load(p)?,
            None => ScenarioConfig::default(),
        };
        if let Some(p) = self.preset {
            p.apply(&mut cfg);
        }
        if let Some(t) = self.traffic {
            cfg.set_traffic(t);
        }
        if let Some(b) = self.belief {
            cfg.belief = Some(b.config());
        }
        cfg.validate()?;
        Ok(cfg)
    }
}

/// A numeric flag as the TOML integer of its config key. TOML's integers are 64-bit signed, so
/// a value above `i64::MAX` is refused by name rather than wrapped (`as i64` made a seed of
/// 2^63 the seed -2^63, and the config then failed to read back).
pub fn toml_int(flag: &str, x: u64) -> Result<toml::Value> {
    let v = i64::try_from(x).map_err(|_| {
        anyhow::anyhow!(
            "{flag} {x}: at most {} (config values are TOML integers)",
            i64::MAX
        )
    })?;
    Ok(toml::Value::Integer(v))
}

/// The command as typed, recorded in run directories.
pub fn command_line() -> String {
    std::env::args().collect::<Vec<_>>().join(" ")
}

pub fn run() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Rollout(a) => rollout::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Train(a) => train::run(a),
        Command::Reproduce(a) => reproduce::run(a),
        Command::Render(a) => render::run(a),
        Command::Ablation(a) => ablation::run(a),
        Command::Soak(a) => soak::run(a),
    }
}
