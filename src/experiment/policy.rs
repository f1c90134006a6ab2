//! Which policy an experiment evaluates and what it observes: the observation modes of the
//! paper's learners (plain, FO, belief; spec 6.2, 7.5), Q-network files (safetensors, checked
//! against merge-v0's shape), and policies by name (`keep`, `random`, the MCTS baselines of
//! spec 10, belief MCTS and the RL-guided planners beyond them, or a file).

use super::error::{Context, ExperimentError, Result};
use crate::experiment::eval::{BaselinePolicy, GuideSpec, MergeNet, PlannerPolicy, Policy};
use crate::model::config::ScenarioConfig;
use crate::plan::{Assumption, DesiredSpeedBelief, PlannerReward};
use coopmerge_algos::lstm::RecurrentQNet;
use coopmerge_algos::mcts::{DpwConfig, GuideConfig};
use coopmerge_algos::mlp::Mlp;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// What the policy observes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ObsMode {
    /// the 15 features with the cooperation slots 0 (RL)
    Plain,
    /// the true cooperation levels in their slots (RL (FO))
    Fo,
    /// the belief in the cooperation slots (belief RL; the scenario's `[belief]` table picks the
    /// filter and encoding)
    Belief,
}

impl ObsMode {
    pub const ALL: [ObsMode; 3] = [ObsMode::Plain, ObsMode::Fo, ObsMode::Belief];

    /// The config name (`plain`, `fo`, `belief`).
    pub fn name(self) -> &'static str {
        match self {
            ObsMode::Plain => "plain",
            ObsMode::Fo => "fo",
            ObsMode::Belief => "belief",
        }
    }

    /// The paper's name of the learned policy that observes this (spec 11.1).
    pub fn paper_label(self) -> &'static str {
        match self {
            ObsMode::Plain => "RL",
            ObsMode::Fo => "RL (FO)",
            ObsMode::Belief => "Belief RL",
        }
    }

    /// Configure the scenario for this observation mode (a belief keeps any `[belief]` choice).
    pub fn apply(self, cfg: &mut ScenarioConfig) {
        match self {
            ObsMode::Plain => {}
            ObsMode::Fo => cfg.observe_cooperation = true,
            ObsMode::Belief => {
                cfg.belief.get_or_insert_with(Default::default);
            }
        }
    }
}

/// A Q-network policy from safetensors bytes: a feed-forward MLP (`l1.weight`, `l1.bias`, ...)
/// or a recurrent one (`lstm.weight_ih`, `lstm.weight_hh`, `lstm.bias`, then `l1.*`, ...),
/// checked against merge-v0's 15 inputs and 7 actions.
pub fn policy_from_safetensors(bytes: &[u8]) -> Result<Policy> {
    Ok(if RecurrentQNet::is_recurrent(bytes) {
        let net = RecurrentQNet::from_safetensors(bytes).map_err(ExperimentError::Other)?;
        Policy::Recurrent(MergeNet::new(net)?)
    } else {
        Policy::Network(MergeNet::new(Mlp::from_safetensors(bytes)?)?)
    })
}

/// `policy_from_safetensors` of a file, naming the file in any error.
pub fn policy_from_file(path: &Path) -> Result<Policy> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    policy_from_safetensors(&bytes).with_context(|| format!("{}", path.display()))
}

/// The search settings of a planner policy (spec 10.2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerOptions {
    /// iterations per decision
    pub iterations: usize,
    /// search depth, decisions
    pub depth: usize,
    /// wall-clock budget per decision, ms, on top of the iterations (none: off, as in the
    /// paper's runs)
    pub budget_ms: Option<u64>,
    /// assumed-c planners use the true desired speeds instead of the reference's 15 m/s
    pub assume_true_desired_speed: bool,
    /// the guided planners' Q-network file (feed-forward safetensors)
    pub guide: Option<String>,
    /// what the guide network observes at the tree's states
    pub guide_obs: ObsMode,
    /// the guided planners' PUCT exploration constant
    pub guide_exploration: f64,
    /// the guided planners' prior temperature, reward units
    pub guide_temperature: f64,
    /// the reward the tree backs up (none: the paper's progress reward for the unguided
    /// planners, merge-v0's reward for the guided ones)
    pub reward: Option<PlannerReward>,
    /// where belief MCTS draws the drivers' desired speeds from
    pub desired_speeds: DesiredSpeedBelief,
}

impl Default for PlannerOptions {
    fn default() -> Self {
        let g = GuideConfig::default();
        PlannerOptions {
            iterations: 100,
            depth: 40,
            budget_ms: None,
            assume_true_desired_speed: false,
            guide: None,
            guide_obs: ObsMode::Plain,
            guide_exploration: g.exploration,
            guide_temperature: g.temperature,
            reward: None,
            desired_speeds: DesiredSpeedBelief::default(),
        }
    }
}

impl PlannerOptions {
    pub fn dpw(&self) -> DpwConfig {
        DpwConfig {
            iterations: self.iterations,
            depth: self.depth,
            max_time: self.budget_ms.map(std::time::Duration::from_millis),
            ..Default::default()
        }
    }
}

/// The search settings of RL-guided MCTS on the true model: DPW's with one successor per
/// action. The true model is deterministic (spec 2.2: the rng is unused), so state widening
/// only adds copies of the same successor, each a new node that the guide evaluates again; with
/// one, the iterations go into depth (measured in docs/results.md, "Beyond the paper's
/// planners": 0.1 % collisions over three networks with widening, 0.0 % without).
pub fn deterministic_dpw(dpw: DpwConfig) -> DpwConfig {
    DpwConfig {
        k_state: 0.5,
        alpha_state: 0.0,
        ..dpw
    }
}

/// The guide of a guided planner: a feed-forward Q-network file, what it observes and how it
/// enters the search.
pub fn guide_from_file(path: &Path, obs: ObsMode, cfg: GuideConfig) -> Result<GuideSpec> {
    let net = match policy_from_file(path)? {
        Policy::Network(net) => net,
        _ => {
            return Err(ExperimentError::Invalid(format!(
                "--guide {}: a recurrent network cannot guide the search (its Q-values depend on the history before each tree state); give a feed-forward one",
                path.display()
            )))
        }
    };
    Ok(GuideSpec { net, obs, cfg })
}

/// The planner names `policy_by_name` knows besides `mcts-cX`.
pub const PLANNER_NAMES: [&str; 4] = [
    "mcts-fo",
    "mcts-belief",
    "mcts-guided",
    "mcts-belief-guided",
];

/// A policy by name: `keep`, `random`, a planner `mcts-fo` or `mcts-cX` (X in [0, 1]: the
/// level every driver is assumed to have), belief MCTS `mcts-belief`, the RL-guided planners
/// `mcts-guided` (the search of MCTS (FO)) and `mcts-belief-guided` (belief MCTS's) with the
/// network `planner.guide`, or else a Q-network file.
pub fn policy_by_name(name: &str, planner: &PlannerOptions) -> Result<Policy> {
    let guided = matches!(name, "mcts-guided" | "mcts-belief-guided");
    if planner.guide.is_some() && !guided {
        return Err(ExperimentError::Invalid(format!(
            "--guide is read by mcts-guided and mcts-belief-guided only, not by --policy {name}"
        )));
    }
    Ok(match name {
        "keep" => BaselinePolicy::Keep.into(),
        "random" => BaselinePolicy::Random.into(),
        p if guided => {
            let path = planner.guide.as_deref().with_context(|| {
                format!("--policy {p} needs --guide PATH, the Q-network that guides its search")
            })?;
            let assumption = if p == "mcts-guided" {
                Assumption::TrueModel
            } else {
                Assumption::Belief
            };
            let cfg = GuideConfig {
                exploration: planner.guide_exploration,
                temperature: planner.guide_temperature,
            };
            let guide = guide_from_file(Path::new(path), planner.guide_obs, cfg)
                .with_context(|| format!("--policy {p}"))?;
            let dpw = if assumption == Assumption::TrueModel {
                deterministic_dpw(planner.dpw())
            } else {
                planner.dpw()
            };
            let mut pp = PlannerPolicy::new(assumption, dpw)?
                .with_guide(guide)?
                .with_desired_speeds(planner.desired_speeds);
            if let Some(r) = planner.reward {
                pp = pp.with_reward(r);
            }
            Policy::Planner(pp)
        }
        p if p.starts_with("mcts-") => {
            let assumption = match &p[5..] {
                "fo" => Assumption::TrueModel,
                "belief" => Assumption::Belief,
                c => {
                    let level: f64 = c
                        .strip_prefix('c')
                        .and_then(|x| x.parse().ok())
                        .filter(|x: &f64| (0.0..=1.0).contains(x))
                        .with_context(|| {
                            format!(
                                "--policy {p}: expected {} or mcts-cX with X in [0, 1]",
                                PLANNER_NAMES.join(", ")
                            )
                        })?;
                    Assumption::Cooperation {
                        level,
                        true_desired_speed: planner.assume_true_desired_speed,
                    }
                }
            };
            let mut pp = PlannerPolicy::new(assumption, planner.dpw())?
                .with_desired_speeds(planner.desired_speeds);
            if let Some(r) = planner.reward {
                pp = pp.with_reward(r);
            }
            Policy::Planner(pp)
        }
        path => policy_from_file(Path::new(path)).with_context(|| format!("--policy {path}"))?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn observation_names_are_the_config_names() {
        for m in ObsMode::ALL {
            assert_eq!(
                toml::Value::try_from(m).unwrap().as_str(),
                Some(m.name()),
                "the config name is the serde name"
            );
        }
    }

    #[test]
    fn planner_names_are_checked() {
        let o = PlannerOptions::default();
        assert!(matches!(
            policy_by_name("mcts-c0.5", &o).unwrap(),
            Policy::Planner(_)
        ));
        for bad in ["mcts-c2", "mcts-x", "mcts-c"] {
            let e = policy_by_name(bad, &o).unwrap_err().to_string();
            assert!(
                e.contains(
                    "expected mcts-fo, mcts-belief, mcts-guided, mcts-belief-guided or mcts-cX"
                ),
                "{bad}: {e}"
            );
        }
        let zero = PlannerOptions {
            depth: 0,
            ..PlannerOptions::default()
        };
        assert!(policy_by_name("mcts-fo", &zero).is_err());
    }
}
