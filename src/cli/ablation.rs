//! `coopmerge ablation`: the flags and the printing of a grid of (algorithm x observation x
//! seed) runs; the grid itself is `coopmerge::experiment::ablation`.

use super::enum_arg;
use super::progress::Console;
use anyhow::{Context, Result};
use clap::Args;
use coopmerge::experiment::ablation::{ablation, AblationConfig};
use coopmerge::experiment::overrides::Sources;
use coopmerge::experiment::preset::Preset;
use std::path::PathBuf;

#[derive(Args)]
pub struct AblationArgs {
    /// the grid (TOML: [ablation] cells, seeds, eval_episodes, eval_seed, parallel; [train],
    /// [dqn], [drqn], [scenario] as for `train`; unknown keys rejected)
    #[arg(long)]
    config: PathBuf,
    /// scenario preset: paper (main-lane start speeds N(5, 1) m/s, the reference code's) or
    /// paper-v15 (N(15, 1), those its pretrained networks were trained with); applied after
    /// --config, before --set (docs/scenario.md)
    #[arg(long, value_parser = enum_arg::<Preset>, value_name = "paper|paper-v15")]
    preset: Option<Preset>,
    /// output directory; rerun with the same config to resume
    #[arg(long)]
    out: PathBuf,
    /// override a config value by its dotted key, e.g. --set train.steps=1000000 (repeatable)
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
}

pub fn run(a: AblationArgs) -> Result<()> {
    let cfg = AblationConfig::resolve_sources(&Sources {
        file: Some(&a.config),
        values: a.preset.map(Preset::values).unwrap_or_default(),
        sets: &a.set,
    })
    .with_context(|| a.config.display().to_string())?;
    let summary = ablation(&cfg, &a.out, &super::command_line(), &Console)?;
    println!("{}", summary.markdown);
    Ok(())
}
