//! Evaluation of one policy on seeded episodes with the paper's metrics (`coopmerge eval`,
//! spec 11.4): the policy by name, what it observes, the episodes and the seed in; the summary
//! with 95 % intervals out. Episode e starts from stream (seed, e), whatever the threads.

use super::error::{ensure, Result};
use super::observer::Observer;
use super::policy::{policy_by_name, ObsMode, PlannerOptions};
use crate::experiment::eval::{evaluate_baseline, summarise, EvalSummary};
use crate::model::config::ScenarioConfig;
use crate::par::Par;
use serde::{Deserialize, Serialize};

/// What to evaluate, and on which episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalRequest {
    /// `keep`, `random`, `mcts-fo`, `mcts-cX`, or a Q-network file (`policy::policy_by_name`)
    pub policy: String,
    /// what a network policy observes
    pub obs: ObsMode,
    /// the planners' search settings
    pub planner: PlannerOptions,
    /// episodes `0..episodes`
    pub episodes: usize,
    /// evaluation seed
    pub seed: u64,
    /// worker threads (results do not depend on it)
    pub threads: usize,
    /// the safety shield around the policy (none: off)
    pub shield: Option<crate::shield::ShieldConfig>,
}

impl Default for EvalRequest {
    fn default() -> Self {
        EvalRequest {
            policy: "random".into(),
            obs: ObsMode::Plain,
            planner: PlannerOptions::default(),
            episodes: 1000,
            seed: 0,
            threads: 1,
            shield: None,
        }
    }
}

/// The result of an evaluation (what `coopmerge eval --json` prints).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalReport {
    pub scenario: &'static str,
    #[serde(flatten)]
    pub summary: EvalSummary,
    pub policy: String,
    pub obs: ObsMode,
    pub seed: u64,
    pub min_cars: usize,
    pub max_cars: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub shield: Option<crate::shield::ShieldConfig>,
}

/// Evaluate `req.policy` on `scenario` (with `req.obs` applied).
pub fn evaluate(
    scenario: &ScenarioConfig,
    req: &EvalRequest,
    obs: &dyn Observer,
) -> Result<EvalReport> {
    ensure!(req.episodes > 0, "--episodes must be at least 1");
    ensure!(
        crate::par::threads_ok(req.threads),
        "--threads must be in 1..={}, got {}",
        crate::par::MAX_THREADS,
        req.threads
    );
    let mut cfg = scenario.clone();
    req.obs.apply(&mut cfg);
    cfg.validate()?;
    let planner = PlannerOptions {
        guide_obs: req.obs,
        ..req.planner.clone()
    };
    let mut policy = policy_by_name(&req.policy, &planner)?;
    if let Some(sh) = req.shield {
        policy = crate::experiment::eval::Policy::shielded(policy, sh)?;
    }
    let task = obs.task("eval", req.episodes as u64);
    let eps = evaluate_baseline(
        &cfg,
        policy,
        req.episodes,
        req.seed,
        Par::threads(req.threads),
        &|k| task.set(k as u64, ""),
    );
    task.finish();
    Ok(EvalReport {
        scenario: crate::model::config::SCENARIO_ID,
        summary: summarise(&eps),
        policy: req.policy.clone(),
        obs: req.obs,
        seed: req.seed,
        min_cars: cfg.min_cars,
        max_cars: cfg.max_cars,
        shield: req.shield,
    })
}
