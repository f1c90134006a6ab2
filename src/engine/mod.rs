//! The batch engine (spec 2, 5, 6 as `crate::model` implements them): scenarios in
//! structure-of-arrays chunks of four, one per `f64x4` lane, stepped by SIMD kernels that agree
//! bit for bit with the scalar reference engine (`model::scenario`).
//!
//! - [`simd`]: the kernels, free functions over lane vectors, each the twin of a scalar one;
//! - [`batch`]: `Chunk`, four scenarios with their cars in road order, stepped by the kernels.

pub mod batch;
pub mod simd;
