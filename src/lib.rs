//! coopmerge: a high-throughput vectorized simulator of the merge scenario of Bouton et al.,
//! "Cooperation-Aware Reinforcement Learning for Merging in Dense Traffic" (ITSC 2019), as
//! specified in `docs/spec/merge-scenario.md` (cited throughout as "spec §x").
//!
//! The layers, each importing only those above it (docs/architecture.md):
//! - [`model`]: the merge scenario itself: scenario options, road, actions, C-IDM drivers,
//!   collisions, observation, and the scalar f64 reference engine (one scenario; the oracle);
//! - [`belief`]: the ego's belief over the drivers' cooperation levels (spec 7);
//! - [`engine`]: the structure-of-arrays SIMD engine over thousands of scenarios, with its
//!   kernels' scalar twins in `model`;
//! - [`vecenv`]: the Gymnasium-style vectorized environment over either engine, and its thread
//!   scheduler;
//! - [`plan`]: the planners' generative model of the scenario (spec 10);
//! - [`experiment`]: policies, evaluation, training, the paper's reproduction, ablations,
//!   figures: what the CLI, Python and sweeps call.
//!
//! [`fuzz`] holds the fuzz targets' entry points (fuzz/, issue 34).
//!
//! [`par`] (explicit parallelism), [`rng`] (the per-env stream rule) and [`mem`] (the memory
//! estimates that refuse work too large for the machine) serve every layer.

// Index loops over parallel SoA arrays read better than zipped iterators; negated float
// comparisons and hand-written clamps are deliberate (NaN must fall into a defined branch).
#![allow(
    clippy::needless_range_loop,
    clippy::neg_cmp_op_on_partial_ord,
    clippy::manual_clamp
)]

pub mod belief;
pub mod engine;
pub mod experiment;
pub mod fuzz;
pub mod mem;
pub mod model;
pub mod par;
pub mod plan;
pub mod rng;
pub mod shield;
pub mod vecenv;

pub use model::config::{ScenarioConfig, Traffic};
pub use model::scenario::{Scenario, StepOutcome};
