//! Environment-agnostic learners and planners for coopmerge.
//!
//! This crate never imports the simulator. It holds the learner zoo behind the `VecEnv` and
//! `Learner` traits (trainable Q-networks, replay, DQN / Double DQN, DRQN, PQN), MCTS-DPW, the
//! Q-network loader for external weights, and the evaluation statistics every experiment
//! reports (Wilson intervals for rates, Student-t intervals for means).

// Index loops over parallel SoA columns read better than zipped iterators.
#![allow(clippy::needless_range_loop)]

pub mod argmax;
pub mod backend;
pub mod bench;
pub mod checkpoint;
pub mod dqn;
pub mod drqn;
pub mod env;
pub mod learner;
pub mod lnmlp;
pub mod lstm;
pub mod mcts;
pub mod mlp;
pub mod pqn;
pub mod qnet;
pub mod replay;
pub mod rpqn;
pub mod seqreplay;
pub mod stats;
pub mod team;
pub mod testenv;
