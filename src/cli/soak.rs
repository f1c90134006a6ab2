//! `coopmerge soak`: the flags and the printing of the engines' soak; the soak itself is
//! `coopmerge::experiment::soak`.

use super::enum_arg;
use super::progress::Console;
use anyhow::{bail, Result};
use clap::Args;
use coopmerge::experiment::soak::{soak, SoakConfig, Variant};
use coopmerge::par::Par;
use std::path::PathBuf;

#[derive(Args)]
pub struct SoakArgs {
    /// env steps in all, shared by the variants (an integer or a float such as 1e10)
    #[arg(long, default_value = "1e10", value_parser = count)]
    steps: u64,
    /// envs of each job's vectorized env
    #[arg(long, default_value_t = SoakConfig::default().envs)]
    envs: usize,
    /// jobs per variant (the work's split, independent of the threads)
    #[arg(long, default_value_t = SoakConfig::default().shards)]
    shards: usize,
    /// envs of each job also run by the scalar engine and compared bit for bit at every step
    #[arg(long, default_value_t = SoakConfig::default().mirror_envs)]
    mirror_envs: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// the variants, comma-separated (default: all)
    #[arg(long, value_delimiter = ',', value_parser = enum_arg::<Variant>, value_name = "dense,mixed,...")]
    variants: Vec<Variant>,
    /// threads (the results do not depend on them)
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// keep each finished job here (soak.toml, jobs/, report.json); rerun to resume
    #[arg(long)]
    out: Option<PathBuf>,
    /// print the report as JSON
    #[arg(long)]
    json: bool,
}

/// A count as an integer or a float with an integral value (1e10).
fn count(s: &str) -> Result<u64, String> {
    if let Ok(n) = s.parse::<u64>() {
        return Ok(n);
    }
    match s.parse::<f64>() {
        Ok(x) if x >= 0.0 && x.fract() == 0.0 && x < 1.8e19 => Ok(x as u64),
        _ => Err(format!("{s}: not a whole number of steps")),
    }
}

pub fn run(a: SoakArgs) -> Result<()> {
    if !coopmerge::par::threads_ok(a.threads) {
        bail!(
            "--threads must be in 1..={}, got {}",
            coopmerge::par::MAX_THREADS,
            a.threads
        );
    }
    let cfg = SoakConfig {
        env_steps: a.steps,
        envs: a.envs,
        shards: a.shards,
        mirror_envs: a.mirror_envs,
        seed: a.seed,
        variants: if a.variants.is_empty() {
            Variant::ALL.to_vec()
        } else {
            a.variants
        },
    };
    let r = soak(&cfg, Par::threads(a.threads), a.out.as_deref(), &Console)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(());
    }
    println!(
        "| variant | env steps | episodes | collisions | goals | time-outs | both flags | mirror env steps | sampled steps |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for (v, c) in r
        .variants
        .iter()
        .map(|(v, c)| (v.name(), c))
        .chain([("total", &r.total)])
    {
        println!(
            "| {v} | {} | {} | {} | {} | {} | {} | {} | {} |",
            c.env_steps,
            c.episodes,
            c.collisions,
            c.goals,
            c.timeouts,
            c.terminal_at_time_limit,
            c.mirror_env_steps,
            c.sampled_steps
        );
    }
    println!(
        "clean: every invariant held at every step; {} jobs run in {:.1} s ({:.2} M env steps/s, {} threads)",
        r.jobs_run,
        r.wall_s,
        r.env_steps_per_s / 1e6,
        r.threads
    );
    Ok(())
}
