//! `coopmerge eval`: evaluate a policy on seeded episodes with the paper's metrics.

use super::progress::Progress;
use super::ScenarioArgs;
use anyhow::Context;
use anyhow::Result;
use clap::Args;
use coopmerge::action::N_ACTIONS;
use coopmerge::eval::{evaluate_baseline, summarise, BaselinePolicy, Policy};
use coopmerge::observation::OBS_DIM;
use coopmerge::par::Par;
use coopmerge_algos::mlp::Mlp;
use serde::Serialize;

/// What the policy observes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ObsMode {
    /// the 15 features with the cooperation slots 0 (RL)
    Plain,
    /// the true cooperation levels in their slots (RL (FO))
    Fo,
    /// the belief in the cooperation slots (belief RL; `--belief` picks the filter/encoding)
    Belief,
}

#[derive(Args)]
pub struct EvalArgs {
    /// policy to evaluate: `keep`, `random`, or a Q-network file (safetensors, tensors l1.weight
    /// [out, in], l1.bias, l2.*, ... in float32), acted on greedily
    #[arg(long)]
    policy: String,
    /// what a network policy observes
    #[arg(long, value_enum, default_value_t = ObsMode::Plain)]
    obs: ObsMode,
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
    policy: &'a str,
    obs: ObsMode,
    seed: u64,
    min_cars: usize,
    max_cars: usize,
}

pub fn run(a: EvalArgs) -> Result<()> {
    anyhow::ensure!(a.episodes > 0, "--episodes must be at least 1");
    anyhow::ensure!(a.threads > 0, "--threads must be at least 1");
    let mut cfg = a.scenario.resolve()?;
    match a.obs {
        ObsMode::Plain => {}
        ObsMode::Fo => cfg.observe_cooperation = true,
        ObsMode::Belief => {
            if cfg.belief.is_none() {
                cfg.belief = Some(coopmerge::belief::BeliefConfig::default());
            }
        }
    }
    let policy: Policy = match a.policy.as_str() {
        "keep" => BaselinePolicy::Keep.into(),
        "random" => BaselinePolicy::Random.into(),
        path => {
            let net = Mlp::load(std::path::Path::new(path))
                .with_context(|| format!("--policy {path}"))?;
            anyhow::ensure!(
                net.inputs() == OBS_DIM && net.outputs() == N_ACTIONS,
                "--policy {path}: the network maps {} inputs to {} outputs; merge-v0 needs {OBS_DIM} -> {N_ACTIONS}",
                net.inputs(),
                net.outputs()
            );
            Policy::Network(std::sync::Arc::new(net))
        }
    };
    let progress = Progress::new("eval", a.episodes, false);
    let start = std::time::Instant::now();
    let eps = evaluate_baseline(
        &cfg,
        policy,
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
            policy: &a.policy,
            obs: a.obs,
            seed: a.seed,
            min_cars: cfg.min_cars,
            max_cars: cfg.max_cars,
        };
        println!("{}", serde_json::to_string(&r)?);
    } else {
        println!(
            "policy {}, {} episodes, {}-{} cars, seed {}",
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
