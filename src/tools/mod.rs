//! The library side of the commands other than `run`: calibration from measurements,
//! evaluation against ground truth, pictures, pose planning, the demo campaign.
pub mod calibrate;
pub mod colmap;
pub mod demo;
pub mod draw;
pub mod eval;
pub mod export;
pub mod ifc;
pub mod import;
pub mod import_colmap;
pub mod plan;
pub mod register;
pub mod render;
pub mod report;
pub mod sensitivity;
pub mod thermal;
