//! Pure-Rust kernels of **eal**, embodied active learning for object detection.
//!
//! This crate has no Python dependency: it is tested with `cargo test` and benchmarked with
//! Criterion on its own, and `eal_py` binds it to Python as `eal._eal`.
//!
//! - [`lattice`]: the agent's state lattice (grid cell, yaw, pitch) and its 8 actions.
//! - [`planner`]: path-aware acquisition (one Dijkstra from the start, alpha per candidate).
//! - [`discrepancy`]: Prediction Discrepancy between overlapping frames.
//! - [`ccms`]: Class-Conditioned Matching Similarity between images (PPAL).
//! - [`forest`]: a histogram random-forest regressor, evaluated over the whole lattice at once.
//! - [`kmedoids`]: k-medoids with fixed medoids (the already annotated frames).
//!
//! Every fallible function returns [`EalError`]; no input makes these kernels panic.

pub mod ccms;
pub mod discrepancy;
pub mod error;
pub mod forest;
pub mod kmedoids;
pub mod lattice;
pub mod planner;
pub mod rng;

pub use error::{EalError, Result};
