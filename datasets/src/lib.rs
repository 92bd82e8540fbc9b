//! Synthetic tri-modal campaigns with ground truth (DESIGN §7) for thermoflow's tests,
//! benches and demo: analytic indoor scenes ([`scene`]), ray-cast sensors and the campaign
//! writer ([`synth`]).
#![warn(missing_docs)]

pub mod exif_time;
pub mod rng;
pub mod scene;
pub mod sfm;
pub mod synth;
