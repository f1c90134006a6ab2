//! Which policy an experiment evaluates and what it observes: the observation modes of the
//! paper's learners (plain, FO, belief; spec 6.2, 7.5), Q-network files (safetensors, checked
//! against merge-v0's shape), and policies by name (`keep`, `random`, the MCTS baselines of
//! spec 10, or a file).

use super::error::{Context, ExperimentError, Result};
use crate::experiment::eval::{BaselinePolicy, MergeNet, PlannerPolicy, Policy};
use crate::model::config::ScenarioConfig;
use crate::plan::Assumption;
use coopmerge_algos::lstm::RecurrentQNet;
use coopmerge_algos::mcts::DpwConfig;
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
}

impl Default for PlannerOptions {
    fn default() -> Self {
        PlannerOptions {
            iterations: 100,
            depth: 40,
            budget_ms: None,
            assume_true_desired_speed: false,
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

/// A policy by name: `keep`, `random`, a planner `mcts-fo` or `mcts-cX` (X in [0, 1]: the
/// level every driver is assumed to have), or else a Q-network file.
pub fn policy_by_name(name: &str, planner: &PlannerOptions) -> Result<Policy> {
    Ok(match name {
        "keep" => BaselinePolicy::Keep.into(),
        "random" => BaselinePolicy::Random.into(),
        p if p.starts_with("mcts-") => {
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
                        true_desired_speed: planner.assume_true_desired_speed,
                    }
                }
            };
            Policy::Planner(PlannerPolicy::new(assumption, planner.dpw())?)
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
            assert!(e.contains("expected mcts-fo or mcts-cX"), "{bad}: {e}");
        }
        let zero = PlannerOptions {
            depth: 0,
            ..PlannerOptions::default()
        };
        assert!(policy_by_name("mcts-fo", &zero).is_err());
    }
}
