//! `coopmerge ablation`: the flags and the printing of a grid of (algorithm x observation x
//! seed) runs; the grid itself is `coopmerge::experiment::ablation`.

use super::progress::Console;
use anyhow::Result;
use clap::Args;
use coopmerge::experiment::ablation::{ablation, AblationConfig};
use std::path::PathBuf;

#[derive(Args)]
pub struct AblationArgs {
    /// the grid (TOML: [ablation] cells, seeds, eval_episodes, eval_seed, parallel; [train],
    /// [dqn], [drqn], [scenario] as for `train`; unknown keys rejected)
    #[arg(long)]
    config: PathBuf,
    /// output directory; rerun with the same config to resume
    #[arg(long)]
    out: PathBuf,
    /// override a config value by its dotted key, e.g. --set train.steps=1000000 (repeatable)
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
}

pub fn run(a: AblationArgs) -> Result<()> {
    let cfg = AblationConfig::resolve(&a.config, &a.set)?;
    let summary = ablation(&cfg, &a.out, &super::command_line(), &Console)?;
    println!("{}", summary.markdown);
    Ok(())
}
