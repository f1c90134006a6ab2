//! coopmerge: a high-throughput vectorized simulator of the merge scenario of Bouton et al.,
//! "Cooperation-Aware Reinforcement Learning for Merging in Dense Traffic" (ITSC 2019), as
//! specified in `docs/spec/merge-scenario.md` (cited throughout as "spec §x").
//!
//! - [`scenario`]: the scalar f64 reference engine (one scenario; the oracle).
//! - [`batch`]: the structure-of-arrays SIMD engine over thousands of scenarios.
//! - [`vecenv`]: the Gymnasium-style vectorized environment over either engine.

// Index loops over parallel SoA arrays read better than zipped iterators; negated float
// comparisons and hand-written clamps are deliberate (NaN must fall into a defined branch).
#![allow(
    clippy::needless_range_loop,
    clippy::neg_cmp_op_on_partial_ord,
    clippy::manual_clamp
)]

pub mod action;
pub mod batch;
pub mod belief;
pub mod cidm;
pub mod collision;
pub mod config;
pub mod eval;
pub mod experiment;
pub mod geometry;
pub mod learn;
pub mod observation;
pub mod par;
pub mod plan;
pub mod rng;
pub mod scenario;
pub mod scene;
pub mod simd;
pub mod vecenv;

pub use config::{ScenarioConfig, Traffic};
pub use scenario::{Scenario, StepOutcome};
