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

impl ObsMode {
    /// Configure the scenario for this observation mode (a belief keeps any `--belief` choice).
    pub fn apply(self, cfg: &mut coopmerge::config::ScenarioConfig) {
        match self {
            ObsMode::Plain => {}
            ObsMode::Fo => cfg.observe_cooperation = true,
            ObsMode::Belief => {
                cfg.belief.get_or_insert_with(Default::default);
            }
        }
    }
}

/// A Q-network policy from a safetensors file: a feed-forward MLP (`l1.weight`, `l1.bias`,
/// ...) or a recurrent one (`lstm.weight_ih`, `lstm.weight_hh`, `lstm.bias`, then `l1.*`, ...),
/// checked against merge-v0's 15 inputs and 7 actions.
pub fn policy_from_safetensors(bytes: &[u8]) -> Result<Policy> {
    use coopmerge_algos::lstm::RecurrentQNet;
    let (inputs, outputs, policy) = if RecurrentQNet::is_recurrent(bytes) {
        let net = RecurrentQNet::from_safetensors(bytes).map_err(|e| anyhow::anyhow!(e))?;
        (
            net.shape.inputs,
            net.shape.outputs,
            Policy::Recurrent(std::sync::Arc::new(net)),
        )
    } else {
        let net = Mlp::from_safetensors(bytes)?;
        (
            net.inputs(),
            net.outputs(),
            Policy::Network(std::sync::Arc::new(net)),
        )
    };
    anyhow::ensure!(
        inputs == OBS_DIM && outputs == N_ACTIONS,
        "the network maps {inputs} inputs to {outputs} outputs; merge-v0 needs {OBS_DIM} -> {N_ACTIONS}"
    );
    Ok(policy)
}

/// `policy_from_safetensors` of a file, naming the file in any error.
pub fn policy_from_file(path: &std::path::Path) -> Result<Policy> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    policy_from_safetensors(&bytes).with_context(|| format!("{}", path.display()))
}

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
    a.obs.apply(&mut cfg);
    let policy: Policy = match a.policy.as_str() {
        "keep" => BaselinePolicy::Keep.into(),
        "random" => BaselinePolicy::Random.into(),
        p if p.starts_with("mcts-") => {
            use coopmerge::plan::Assumption;
            let assumption = match &p[5..] {
                "fo" => Assumption::TrueModel,
                c => {
                    let level: f64 = c
                        .strip_prefix('c')
                        .and_then(|x| x.parse().ok())
                        .filter(|x: &f64| (0.0..=1.0).contains(x))
                        .with_context(|| {
                            format!("--policy {p}: expected mcts-fo or mcts-cX with X in [0, 1]")
                        })?;
                    Assumption::Cooperation {
                        level,
                        true_desired_speed: a.assume_true_desired_speed,
                    }
                }
            };
            anyhow::ensure!(
                a.iterations > 0 && a.depth > 0,
                "--iterations and --depth must be at least 1"
            );
            let dpw = coopmerge_algos::mcts::DpwConfig {
                iterations: a.iterations,
                depth: a.depth,
                max_time: a.budget_ms.map(std::time::Duration::from_millis),
                ..Default::default()
            };
            Policy::Planner { assumption, dpw }
        }
        path => policy_from_file(std::path::Path::new(path))
            .with_context(|| format!("--policy {path}"))?,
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
