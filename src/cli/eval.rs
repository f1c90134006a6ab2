//! `coopmerge eval`: the flags and the printing of an evaluation; the evaluation itself is
//! `coopmerge::experiment::evaluate`.

use super::progress::Console;
use super::{enum_arg, ObsArg, ScenarioArgs};
use anyhow::Result;
use clap::Args;
use coopmerge::experiment::evaluate::{evaluate, EvalRequest};
use coopmerge::experiment::policy::{ObsMode, PlannerOptions};
use coopmerge::plan::{DesiredSpeedBelief, PlannerReward};
use coopmerge::shield::{ShieldConfig, ShieldKind};

#[derive(Args)]
pub struct EvalArgs {
    /// policy to evaluate: `keep`, `random`, a planner `mcts-fo`, `mcts-c0`, `mcts-c0.5`,
    /// `mcts-c1`, belief MCTS `mcts-belief`, the RL-guided planners `mcts-guided` and
    /// `mcts-belief-guided` (with --guide), or a Q-network file (safetensors, tensors l1.weight [out, in], l1.bias, l2.*,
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
    /// the Q-network (feed-forward safetensors) that guides mcts-guided and
    /// mcts-belief-guided; it observes what --obs says (mcts-guided keeps one successor per
    /// action: the true model is deterministic)
    #[arg(long, value_name = "PATH")]
    guide: Option<String>,
    /// the guided planners' PUCT exploration constant
    #[arg(long, default_value_t = 1.0)]
    guide_exploration: f64,
    /// the guided planners' prior temperature (softmax of Q / T), reward units
    #[arg(long, default_value_t = 0.1)]
    guide_temperature: f64,
    /// the reward the planner's tree backs up: progress (spec 10.3) or env (merge-v0's own);
    /// default: progress for the paper's planners, env for the guided ones
    #[arg(long, value_parser = enum_arg::<PlannerReward>, value_name = "progress|env")]
    planner_reward: Option<PlannerReward>,
    /// where mcts-belief draws the drivers' desired speeds from: filtered (a posterior per car
    /// from its observed accelerations) or prior (the scenario's distribution)
    #[arg(long, value_parser = enum_arg::<DesiredSpeedBelief>, default_value = "filtered", value_name = "filtered|prior")]
    desired_speeds: DesiredSpeedBelief,
    /// put the safety shield around the policy (masks actions whose look-ahead can collide)
    #[arg(long)]
    shield: bool,
    /// the shield's look-ahead: hypotheses (k steps of the exact dynamics under three joint
    /// hypotheses on the hidden drivers), worst-case (k steps, cars at any C-IDM
    /// acceleration) or reference (the reference's one-step constant-velocity check, spec 3.2,
    /// fixed)
    #[arg(long, value_parser = enum_arg::<ShieldKind>, value_name = "hypotheses|worst-case|reference", requires = "shield")]
    shield_kind: Option<ShieldKind>,
    /// the look-ahead's horizon, decisions
    #[arg(long, requires = "shield")]
    shield_horizon: Option<u32>,
    /// the hypotheses look-ahead ignores the ego's filter (every car's level at both ends of
    /// its range)
    #[arg(long, requires = "shield")]
    shield_ignore_belief: bool,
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
            guide: a.guide.clone(),
            guide_exploration: a.guide_exploration,
            guide_temperature: a.guide_temperature,
            reward: a.planner_reward,
            desired_speeds: a.desired_speeds,
            ..PlannerOptions::default()
        },
        episodes: a.episodes,
        seed: a.seed,
        threads: a.threads,
        shield: a.shield.then(|| {
            let d = ShieldConfig::default();
            ShieldConfig {
                kind: a.shield_kind.unwrap_or(d.kind),
                horizon: a.shield_horizon.unwrap_or(d.horizon),
                use_belief: !a.shield_ignore_belief,
                ..d
            }
        }),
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
        if let (Some(r), Some(n)) = (s.shield_replaced_pct, s.shield_none_safe) {
            println!("shield: replaced {r:.2} % of the actions; no safe action at {n} decisions");
        }
    }
    eprintln!(
        "evaluated {} episodes in {:.2} s",
        a.episodes,
        start.elapsed().as_secs_f64()
    );
    Ok(())
}
