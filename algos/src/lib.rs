//! Environment-agnostic learners and planners for coopmerge.
//!
//! This crate never imports the simulator. Today it holds the evaluation statistics that every
//! experiment reports (Wilson intervals for rates, Student-t intervals for means) and the
//! feed-forward Q-network loader for external weights; the learner zoo (VecEnv and Learner
//! traits, trainable Q-networks, replay, DQN/DRQN, MCTS-DPW) builds on it.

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
pub mod lstm;
pub mod mcts;
pub mod mlp;
pub mod qnet;
pub mod replay;
pub mod seqreplay;
pub mod stats;
pub mod testenv;
