//! thermoflow: a dataflow engine for tri-modal (LiDAR + RGB + thermal) building scans.
//!
//! Campaign I/O ([`campaign`], [`lidar`], [`ply`], [`images`]), the per-scan stages
//! ([`process`]) wired as a timely dataflow ([`engine`]), the Parquet sinks ([`sink`],
//! [`schema`]) and the run orchestration ([`run`]). Kernels live in `thermoflow-operators`.
#![warn(missing_docs)]

pub mod calibrate;
pub mod camera_tool;
pub mod campaign;
pub mod demo;
pub mod elements;
pub mod engine;
pub mod error;
pub mod eval;
pub mod flir;
pub mod images;
pub mod lidar;
pub mod lineage;
pub mod meshcache;
pub mod pipeline;
pub mod plan;
pub mod ply;
pub mod process;
pub mod register;
pub mod render;
pub mod run;
pub mod schema;
pub mod sensitivity;
pub mod sink;
pub mod thermal_tool;
pub mod watch;
pub mod weightcache;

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
