//! The paper's table (spec 11.1): its seven policies in the order of its figure, their names,
//! labels and published values, and what each one is: a learned policy and its observation, or
//! an MCTS baseline and its driver assumption (spec 10.4).

use super::error::{Context, Result};
use super::policy::ObsMode;
use crate::plan::Assumption;
use serde::{Deserialize, Serialize};

/// The seven policies of the paper's table, in the order of its figure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum PolicyId {
    #[serde(rename = "mcts-fo")]
    MctsFo,
    #[serde(rename = "mcts-c0")]
    MctsC0,
    #[serde(rename = "mcts-c1")]
    MctsC1,
    #[serde(rename = "mcts-c0.5")]
    MctsC05,
    #[serde(rename = "rl-fo")]
    RlFo,
    #[serde(rename = "rl")]
    Rl,
    #[serde(rename = "belief-rl")]
    BeliefRl,
}

impl PolicyId {
    pub const ALL: [PolicyId; 7] = [
        PolicyId::MctsFo,
        PolicyId::MctsC0,
        PolicyId::MctsC1,
        PolicyId::MctsC05,
        PolicyId::RlFo,
        PolicyId::Rl,
        PolicyId::BeliefRl,
    ];

    /// The config and file name.
    pub fn name(self) -> &'static str {
        match self {
            PolicyId::MctsFo => "mcts-fo",
            PolicyId::MctsC0 => "mcts-c0",
            PolicyId::MctsC1 => "mcts-c1",
            PolicyId::MctsC05 => "mcts-c0.5",
            PolicyId::RlFo => "rl-fo",
            PolicyId::Rl => "rl",
            PolicyId::BeliefRl => "belief-rl",
        }
    }

    pub fn parse(name: &str) -> Result<Self> {
        PolicyId::ALL
            .into_iter()
            .find(|p| p.name() == name)
            .with_context(|| {
                format!(
                    "unknown policy `{name}`; expected one of {}",
                    PolicyId::ALL.map(|p| p.name()).join(", ")
                )
            })
    }

    /// The paper's label (spec 11.1).
    pub fn label(self) -> &'static str {
        match self {
            PolicyId::MctsFo => "MCTS (FO)",
            PolicyId::MctsC0 => "MCTS (c=0)",
            PolicyId::MctsC1 => "MCTS (c=1)",
            PolicyId::MctsC05 => "MCTS (c=0.5)",
            PolicyId::RlFo => "RL (FO)",
            PolicyId::Rl => "RL",
            PolicyId::BeliefRl => "Belief RL",
        }
    }

    /// The paper's (collisions %, steps, time-outs %): `scripts/results.csv`, spec 11.1.
    pub fn paper(self) -> [f64; 3] {
        match self {
            PolicyId::MctsFo => [0.0, 58.57, 12.6],
            PolicyId::MctsC0 => [8.2, 91.673, 78.4],
            PolicyId::MctsC1 => [32.8, 44.817, 6.8],
            PolicyId::MctsC05 => [19.5, 71.833, 44.0],
            PolicyId::RlFo => [0.64, 49.7, 0.53],
            PolicyId::Rl => [2.09, 46.95, 0.78],
            PolicyId::BeliefRl => [0.6, 45.648, 3.7],
        }
    }

    /// The observation of a learned policy (None for a planner).
    pub fn learned(self) -> Option<ObsMode> {
        match self {
            PolicyId::RlFo => Some(ObsMode::Fo),
            PolicyId::Rl => Some(ObsMode::Plain),
            PolicyId::BeliefRl => Some(ObsMode::Belief),
            _ => None,
        }
    }

    /// The driver assumption of a planner (None for a learned policy), spec 10.4.
    pub fn assumption(self, true_desired_speed: bool) -> Option<Assumption> {
        let c = |level| {
            Some(Assumption::Cooperation {
                level,
                true_desired_speed,
            })
        };
        match self {
            PolicyId::MctsFo => Some(Assumption::TrueModel),
            PolicyId::MctsC0 => c(0.0),
            PolicyId::MctsC1 => c(1.0),
            PolicyId::MctsC05 => c(0.5),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn policy_names_round_trip_and_unknown_names_are_refused() {
        for p in PolicyId::ALL {
            assert_eq!(PolicyId::parse(p.name()).unwrap(), p);
        }
        let err = PolicyId::parse("mcts-c2").unwrap_err().to_string();
        assert!(err.contains("mcts-c0.5"), "{err}");
    }
}
