//! `coopmerge eval`: evaluate a policy on seeded episodes with the paper's metrics.

use super::progress::Progress;
use super::ScenarioArgs;
use anyhow::Result;
use clap::Args;
use coopmerge::eval::{evaluate_baseline, summarise, BaselinePolicy};
use coopmerge::par::Par;
use serde::Serialize;

#[derive(Args)]
pub struct EvalArgs {
    /// policy to evaluate
    #[arg(long, value_enum)]
    policy: BaselinePolicy,
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// number of episodes (episode e starts from stream (seed, e))
    #[arg(long, default_value_t = 1000)]
    episodes: usize,
    /// evaluation seed
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// worker threads (results do not depend on it)
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// print one JSON object instead of a table
    #[arg(long)]
    json: bool,
}

#[derive(Serialize)]
struct Report<'a> {
    scenario: &'static str,
    #[serde(flatten)]
    summary: &'a coopmerge::eval::EvalSummary,
    policy: BaselinePolicy,
    seed: u64,
    min_cars: usize,
    max_cars: usize,
}

pub fn run(a: EvalArgs) -> Result<()> {
    anyhow::ensure!(a.episodes > 0, "--episodes must be at least 1");
    anyhow::ensure!(a.threads > 0, "--threads must be at least 1");
    let cfg = a.scenario.resolve()?;
    let progress = Progress::new("eval", a.episodes, false);
    let start = std::time::Instant::now();
    let eps = evaluate_baseline(
        &cfg,
        a.policy,
        a.episodes,
        a.seed,
        Par::threads(a.threads),
        &|k| progress.set(k),
    );
    progress.finish();
    let s = summarise(&eps);
    if a.json {
        let r = Report {
            scenario: coopmerge::config::SCENARIO_ID,
            summary: &s,
            policy: a.policy,
            seed: a.seed,
            min_cars: cfg.min_cars,
            max_cars: cfg.max_cars,
        };
        println!("{}", serde_json::to_string(&r)?);
    } else {
        println!(
            "policy {:?}, {} episodes, {}-{} cars, seed {}",
            a.policy, s.episodes, cfg.min_cars, cfg.max_cars, a.seed
        );
        println!("{:<22} {:>10} {:>20}", "metric", "value", "95% interval");
        let row = |name: &str, v: f64, ci: [f64; 2]| {
            println!(
                "{name:<22} {v:>10.3} {:>20}",
                format!("[{:.3}, {:.3}]", ci[0], ci[1])
            )
        };
        row("collisions %", s.collision_pct, s.collision_pct_ci95);
        row("steps (all episodes)", s.avg_steps, s.avg_steps_ci95);
        row("time-outs %", s.timeout_pct, s.timeout_pct_ci95);
        row("success %", s.success_pct, s.success_pct_ci95);
        row(
            "steps (successes)",
            s.avg_steps_success,
            s.avg_steps_success_ci95,
        );
    }
    eprintln!(
        "evaluated {} episodes in {:.2} s",
        a.episodes,
        start.elapsed().as_secs_f64()
    );
    Ok(())
}
