//! `coopmerge reproduce`: the flags and the printing of the paper's experiment; the experiment
//! itself is `coopmerge::experiment::reproduce`.

use super::enum_arg;
use super::progress::Console;
use anyhow::Result;
use clap::Args;
use coopmerge::experiment::overrides::Sources;
use coopmerge::experiment::preset::Preset;
use coopmerge::experiment::reproduce::{reproduce, ReproduceConfig};
use std::path::PathBuf;

#[derive(Args)]
pub struct ReproduceArgs {
    /// output directory (default runs/reproduce, or runs/reproduce-quick with --quick); an
    /// interrupted run resumes there
    #[arg(long)]
    out: Option<PathBuf>,
    /// training seeds per learned policy (reproduce.seeds)
    #[arg(long)]
    seeds: Option<usize>,
    /// the reduced budget of the config's [quick] table (about a minute), for a first look
    #[arg(long)]
    quick: bool,
    /// add the rows beyond the paper (reproduce.extended): belief MCTS, MCTS guided by the
    /// belief-RL network, and RL and belief RL behind the safety shield
    #[arg(long)]
    extended: bool,
    /// scenario preset: paper (main-lane start speeds N(5, 1) m/s, the reference code's) or
    /// paper-v15 (N(15, 1), those its pretrained networks were trained with); applied after
    /// --config, before --set (docs/scenario.md); the default is
    /// the config's [scenario]
    #[arg(long, value_parser = enum_arg::<Preset>, value_name = "paper|paper-v15")]
    preset: Option<Preset>,
    /// experiment config (TOML; default: the embedded configs/paper.toml; unknown keys rejected)
    #[arg(long)]
    config: Option<PathBuf>,
    /// override a config value by its dotted key, e.g. --set reproduce.eval_episodes=500
    /// (repeatable)
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// evaluation worker threads (reproduce.threads)
    #[arg(long)]
    threads: Option<usize>,
    /// trainings run at once (reproduce.parallel); results do not depend on it
    #[arg(long)]
    parallel: Option<usize>,
}

pub fn run(a: ReproduceArgs) -> Result<()> {
    let int = super::toml_int;
    let flags = [
        a.seeds
            .map(|k| Ok(("reproduce.seeds", int("--seeds", k as u64)?))),
        a.threads
            .map(|t| Ok(("reproduce.threads", int("--threads", t as u64)?))),
        a.parallel
            .map(|t| Ok(("reproduce.parallel", int("--parallel", t as u64)?))),
    ];
    let mut values = a.preset.map(Preset::values).unwrap_or_default();
    values.extend(flags.into_iter().flatten().collect::<Result<Vec<_>>>()?);
    if a.extended {
        values.push(("reproduce.extended", toml::Value::Boolean(true)));
    }
    let sources = Sources {
        file: a.config.as_deref(),
        values,
        sets: &a.set,
    };
    let cfg = ReproduceConfig::resolve(&sources, a.quick)?;
    let out = a.out.clone().unwrap_or_else(|| {
        PathBuf::from(if a.quick {
            "runs/reproduce-quick"
        } else {
            "runs/reproduce"
        })
    });
    let summary = reproduce(&cfg, &out, &super::command_line(), &Console)?;
    println!("{}", summary.table);
    Ok(())
}
