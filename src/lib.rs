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
