//! The merge scenario `merge-v0` as the reference code defines it (spec 1-6, 8): its options,
//! the road, the ego's actions, the main-lane drivers' C-IDM, the collision test, the
//! observation, scene files, and the scalar f64 reference engine that steps one scenario. The
//! SIMD engine (`crate::engine`) is this module's twin, bit for bit.

pub mod action;
pub mod cidm;
pub mod collision;
pub mod config;
pub mod geometry;
pub mod observation;
pub mod scenario;
pub mod scene;
