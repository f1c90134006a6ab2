//! `coopmerge reproduce`: the flags and the printing of the paper's experiment; the experiment
//! itself is `coopmerge::experiment::reproduce`.

use super::progress::Console;
use anyhow::Result;
use clap::Args;
use coopmerge::experiment::overrides::Sources;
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
}

pub fn run(a: ReproduceArgs) -> Result<()> {
    let int = super::toml_int;
    let flags = [
        a.seeds
            .map(|k| Ok(("reproduce.seeds", int("--seeds", k as u64)?))),
        a.threads
            .map(|t| Ok(("reproduce.threads", int("--threads", t as u64)?))),
    ];
    let sources = Sources {
        file: a.config.as_deref(),
        values: flags.into_iter().flatten().collect::<Result<_>>()?,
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
