//! The paper's table (spec 11.1): its seven policies in the order of its figure, their names,
//! labels and published values, and what each one is: a learned policy and its observation, or
//! an MCTS baseline and its driver assumption (spec 10.4). Two more rows are the reference's
//! own pretrained networks (`assets/reference/`, spec Appendix B), set beside the paper's RL and
//! belief-RL rows. Four more go beyond the paper (`reproduce --extended`, its Section V): belief
//! MCTS, MCTS guided by the belief-RL network, and RL and belief RL behind the safety shield.

use super::error::{Context, Result};
use super::fit::Group;
use super::policy::ObsMode;
use crate::model::config::BeliefMode;
use crate::plan::Assumption;
use serde::{Deserialize, Serialize};

/// The seven policies of the paper's table, in the order of its figure, then the reference's
/// two pretrained networks.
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
    /// `assets/reference/policy_false.safetensors`, the reference's RL network (plain input)
    #[serde(rename = "reference-rl")]
    ReferenceRl,
    /// `assets/reference/policy_true.safetensors`, the reference's belief network (its own
    /// belief encoding, spec 7.5; most likely not the network behind the paper's row)
    #[serde(rename = "reference-belief-rl")]
    ReferenceBeliefRl,
    /// MCTS-DPW with root sampling from the ego's belief (`--policy mcts-belief`)
    #[serde(rename = "mcts-belief")]
    MctsBelief,
    /// the search of MCTS (FO) guided by the trained belief-RL network of the same seed
    #[serde(rename = "mcts-guided")]
    MctsGuided,
    /// the trained RL network behind the safety shield
    #[serde(rename = "rl-shield")]
    RlShield,
    /// the trained belief-RL network behind the safety shield
    #[serde(rename = "belief-rl-shield")]
    BeliefRlShield,
    /// PQN (issue 29) on the full observation, trained by `reproduce` with the curriculum
    #[serde(rename = "pqn-fo")]
    PqnFo,
    /// PQN on the plain observation
    #[serde(rename = "pqn")]
    Pqn,
    /// PQN on the belief observation (the same filter and encoding as belief RL)
    #[serde(rename = "belief-pqn")]
    BeliefPqn,
}

/// The reference's RL network, embedded so that a binary outside the repository has it.
const REFERENCE_RL: &[u8] = include_bytes!("../../assets/reference/policy_false.safetensors");
/// The reference's belief network.
const REFERENCE_BELIEF_RL: &[u8] = include_bytes!("../../assets/reference/policy_true.safetensors");

impl PolicyId {
    /// The paper's seven rows, the default of `reproduce.policies`.
    pub const PAPER: [PolicyId; 7] = [
        PolicyId::MctsFo,
        PolicyId::MctsC0,
        PolicyId::MctsC1,
        PolicyId::MctsC05,
        PolicyId::RlFo,
        PolicyId::Rl,
        PolicyId::BeliefRl,
    ];

    /// The rows beyond the paper that `reproduce --extended` adds.
    pub const EXTENDED: [PolicyId; 4] = [
        PolicyId::MctsBelief,
        PolicyId::MctsGuided,
        PolicyId::RlShield,
        PolicyId::BeliefRlShield,
    ];

    /// The paper's three learned rows learned by PQN instead of Double DQN, in the order of
    /// the paper's (FO, plain, belief); in the default `reproduce.policies`.
    pub const PQN: [PolicyId; 3] = [PolicyId::PqnFo, PolicyId::Pqn, PolicyId::BeliefPqn];

    /// Every policy `reproduce` knows, in table order: the paper's rows, the PQN rows, the
    /// reference networks, then the rows beyond the paper of `--extended`.
    pub const ALL: [PolicyId; 16] = {
        let mut all = [PolicyId::ReferenceBeliefRl; 16];
        let mut i = 0;
        while i < Self::PAPER.len() {
            all[i] = Self::PAPER[i];
            i += 1;
        }
        let mut q = 0;
        while q < Self::PQN.len() {
            all[7 + q] = Self::PQN[q];
            q += 1;
        }
        all[10] = PolicyId::ReferenceRl;
        all[11] = PolicyId::ReferenceBeliefRl;
        let mut j = 0;
        while j < Self::EXTENDED.len() {
            all[12 + j] = Self::EXTENDED[j];
            j += 1;
        }
        all
    };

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
            PolicyId::ReferenceRl => "reference-rl",
            PolicyId::ReferenceBeliefRl => "reference-belief-rl",
            PolicyId::MctsBelief => "mcts-belief",
            PolicyId::MctsGuided => "mcts-guided",
            PolicyId::RlShield => "rl-shield",
            PolicyId::BeliefRlShield => "belief-rl-shield",
            PolicyId::PqnFo => "pqn-fo",
            PolicyId::Pqn => "pqn",
            PolicyId::BeliefPqn => "belief-pqn",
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
            PolicyId::ReferenceRl => "RL (reference network)",
            PolicyId::ReferenceBeliefRl => "Belief RL (reference network)",
            PolicyId::MctsBelief => "Belief MCTS",
            PolicyId::MctsGuided => "RL-guided MCTS",
            PolicyId::RlShield => "RL + shield",
            PolicyId::BeliefRlShield => "Belief RL + shield",
            PolicyId::PqnFo => "PQN (FO)",
            PolicyId::Pqn => "PQN",
            PolicyId::BeliefPqn => "Belief PQN",
        }
    }

    /// The paper's (collisions %, steps, time-outs %): `scripts/results.csv`, spec 11.1. A
    /// reference network is set beside the row of its kind; a row beyond the paper has none.
    pub fn paper(self) -> Option<[f64; 3]> {
        Some(match self {
            PolicyId::MctsFo => [0.0, 58.57, 12.6],
            PolicyId::MctsC0 => [8.2, 91.673, 78.4],
            PolicyId::MctsC1 => [32.8, 44.817, 6.8],
            PolicyId::MctsC05 => [19.5, 71.833, 44.0],
            PolicyId::RlFo => [0.64, 49.7, 0.53],
            PolicyId::Rl | PolicyId::ReferenceRl => [2.09, 46.95, 0.78],
            PolicyId::BeliefRl | PolicyId::ReferenceBeliefRl => [0.6, 45.648, 3.7],
            _ => return None,
        })
    }

    /// The learned row whose trained networks a row beyond the paper uses (one run per seed).
    pub fn base(self) -> Option<PolicyId> {
        match self {
            PolicyId::MctsGuided | PolicyId::BeliefRlShield => Some(PolicyId::BeliefRl),
            PolicyId::RlShield => Some(PolicyId::Rl),
            _ => None,
        }
    }

    /// A planner row (MCTS of any kind).
    pub fn is_planner(self) -> bool {
        self.assumption(false).is_some()
    }

    /// The observation of a policy trained by `reproduce` (None for a planner or a reference
    /// network).
    pub fn learned(self) -> Option<ObsMode> {
        match self {
            PolicyId::RlFo | PolicyId::PqnFo => Some(ObsMode::Fo),
            PolicyId::Rl | PolicyId::Pqn => Some(ObsMode::Plain),
            PolicyId::BeliefRl | PolicyId::BeliefPqn => Some(ObsMode::Belief),
            _ => None,
        }
    }

    /// A row learned by PQN (`[pqn_rows]`) rather than by the paper's Double DQN (`[train]`).
    pub fn is_pqn(self) -> bool {
        Self::PQN.contains(&self)
    }

    /// A reference network: its safetensors bytes and the belief encoding its input needs
    /// (None: the plain observation).
    pub fn reference(self) -> Option<(&'static [u8], Option<BeliefMode>)> {
        match self {
            PolicyId::ReferenceRl => Some((REFERENCE_RL, None)),
            PolicyId::ReferenceBeliefRl => Some((REFERENCE_BELIEF_RL, Some(BeliefMode::Reference))),
            _ => None,
        }
    }

    /// The part of the table this row is in, for the fit's sums.
    pub fn group(self) -> Group {
        match self {
            _ if self.paper().is_none() => Group::Extended,
            _ if self.learned().is_some() => Group::Learned,
            _ if self.reference().is_some() => Group::Reference,
            _ => Group::Planners,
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
            PolicyId::MctsBelief => Some(Assumption::Belief),
            PolicyId::MctsGuided => Some(Assumption::TrueModel),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_networks_load_and_sit_beside_their_rows() {
        for p in [PolicyId::ReferenceRl, PolicyId::ReferenceBeliefRl] {
            let (bytes, _) = p.reference().unwrap();
            crate::experiment::policy::policy_from_safetensors(bytes).unwrap();
            assert_eq!(p.group(), Group::Reference);
            assert!(p.learned().is_none() && p.assumption(false).is_none());
        }
        assert_eq!(PolicyId::ReferenceRl.paper(), PolicyId::Rl.paper());
        assert_eq!(PolicyId::ALL[..7], PolicyId::PAPER);
        assert_eq!(PolicyId::ALL[7..10], PolicyId::PQN);
        assert_eq!(
            PolicyId::ALL[10..12],
            [PolicyId::ReferenceRl, PolicyId::ReferenceBeliefRl]
        );
        assert_eq!(PolicyId::ALL[12..], PolicyId::EXTENDED);
        for p in PolicyId::EXTENDED {
            assert_eq!(p.group(), Group::Extended);
            assert!(p.paper().is_none() && p.learned().is_none());
        }
        // The PQN rows learn the paper's three inputs, outside the fit.
        let inputs = |rows: [PolicyId; 3]| rows.map(|p| p.learned());
        assert_eq!(
            inputs(PolicyId::PQN),
            inputs([PolicyId::RlFo, PolicyId::Rl, PolicyId::BeliefRl])
        );
        for p in PolicyId::PQN {
            assert_eq!(p.group(), Group::Extended);
            assert!(p.is_pqn() && p.paper().is_none() && p.base().is_none());
        }
        assert!(!PolicyId::ALL
            .iter()
            .any(|p| p.is_pqn() && PolicyId::PAPER.contains(p)));
        assert_eq!(PolicyId::Rl.group(), Group::Learned);
        assert_eq!(PolicyId::MctsC1.group(), Group::Planners);
    }

    #[test]
    fn policy_names_round_trip_and_unknown_names_are_refused() {
        for p in PolicyId::ALL {
            assert_eq!(PolicyId::parse(p.name()).unwrap(), p);
        }
        let err = PolicyId::parse("mcts-c2").unwrap_err().to_string();
        assert!(err.contains("mcts-c0.5"), "{err}");
        assert!(err.contains("reference-rl"), "{err}");
    }
}
