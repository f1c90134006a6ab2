//! `coopmerge eval`: the flags and the printing of an evaluation; the evaluation itself is
//! `coopmerge::experiment::evaluate`.

use super::progress::Console;
use super::{ObsArg, ScenarioArgs};
use anyhow::Result;
use clap::Args;
use coopmerge::experiment::evaluate::{evaluate, EvalRequest};
use coopmerge::experiment::policy::{ObsMode, PlannerOptions};

#[derive(Args)]
pub struct EvalArgs {
    /// policy to evaluate: `keep`, `random`, a planner `mcts-fo`, `mcts-c0`, `mcts-c0.5`,
    /// `mcts-c1`, or a Q-network file (safetensors, tensors l1.weight [out, in], l1.bias, l2.*,
    /// ... in float32, with lstm.weight_ih, lstm.weight_hh, lstm.bias first for a recurrent
    /// network), acted on greedily
    #[arg(long)]
    policy: String,
    /// planner iterations per decision
    #[arg(long, default_value_t = 100)]
    iterations: usize,
    /// planner search depth, decisions
    #[arg(long, default_value_t = 40)]
    depth: usize,
    /// planner wall-clock budget per decision, ms (on top of --iterations); off by default as
    /// in the paper's experiments
    #[arg(long)]
    budget_ms: Option<u64>,
    /// assumed-c planners use the true desired speeds instead of the reference's 15 m/s
    #[arg(long)]
    assume_true_desired_speed: bool,
    #[command(flatten)]
    obs: ObsArg,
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

pub fn run(a: EvalArgs) -> Result<()> {
    let cfg = a.scenario.resolve()?;
    let req = EvalRequest {
        policy: a.policy.clone(),
        obs: a.obs.obs.unwrap_or(ObsMode::Plain),
        planner: PlannerOptions {
            iterations: a.iterations,
            depth: a.depth,
            budget_ms: a.budget_ms,
            assume_true_desired_speed: a.assume_true_desired_speed,
        },
        episodes: a.episodes,
        seed: a.seed,
        threads: a.threads,
    };
    let start = std::time::Instant::now();
    let r = evaluate(&cfg, &req, &Console)?;
    if a.json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        let s = &r.summary;
        println!(
            "policy {}, {} episodes, {}-{} cars, seed {}",
            r.policy, s.episodes, r.min_cars, r.max_cars, r.seed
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
