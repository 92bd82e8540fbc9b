//! What a run is told: the campaign on disk (layout, calibration, rooms, poses) and the
//! pipeline spec with its stage parameters. Depends on nothing else in the crate.
pub mod campaign;
pub mod edit;
pub mod params;
pub mod pipeline;
