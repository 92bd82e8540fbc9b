//! thermoflow: a dataflow engine for tri-modal (LiDAR + RGB + thermal) building scans.
//!
//! Layers, each using only those before it: [`config`] (campaign, pipeline) → [`input`]
//! (sensor files) → [`output`] (schemas, sink) → [`incremental`] (lineage, caches) →
//! [`stages`] (per-scan) → [`elements`] (room-level) → [`engine`] (dataflow, run, watch) →
//! [`tools`] (calibration, evaluation, pictures). Kernels live in `thermoflow-operators`.
#![warn(missing_docs)]

pub mod config;
pub mod elements;
pub mod engine;
pub mod error;
pub mod incremental;
pub mod input;
pub mod output;
pub mod stages;
pub mod tools;

pub use error::{Error, Result};

/// Memory: jemalloc, configured in `.cargo/config.toml` (one arena, freed pages kept for
/// reuse, transparent huge pages). With glibc's malloc the engine's peak RSS grew with the
/// campaign while its live memory did not: each thread's arena kept the buffers it had
/// allocated once another thread freed them (the paired measurements are in the README,
/// "Pipelines and the engine"). Declared in the library so that the tests and benches
/// measure what the binary runs.
#[cfg(target_os = "linux")]
#[global_allocator]
static ALLOCATOR: tikv_jemallocator::Jemalloc = tikv_jemallocator::Jemalloc;
