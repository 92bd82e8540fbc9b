//! The `thermoflow` commands: one module and one clap `Args` per command. They live in the
//! binary, so the library cannot depend on them.
mod calibrate;
mod camera;
mod camera_tool;
mod cluster;
mod colmap;
mod eval;
mod export;
mod import;
mod parse;
mod pipeline;
mod plan;
mod register_stations;
mod render;
mod report;
mod run;
mod sensitivity;
mod synth;
mod thermal;
mod thermal_tool;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Exit codes a script can rely on (docs/commands.md, "Exit codes").
pub mod exit {
    /// Done: every scan processed (or, for other commands, the command did its work).
    pub const SUCCESS: u8 = 0;
    /// Writing an output failed, or an internal error.
    pub const FAILURE: u8 = 1;
    /// Bad campaign, file or arguments (clap's own usage errors are 2 too).
    pub const BAD_INPUT: u8 = 2;
    /// `run`: some scans were skipped (each named on the terminal and in run.json); the tables
    /// are complete for the rest.
    pub const SOME_SKIPPED: u8 = 3;
    /// `run`: no scan was processed (every one skipped, or none found).
    pub const NOTHING_PROCESSED: u8 = 4;
    /// `run`: the output directory is in use by another run.
    pub const BUSY: u8 = 5;
    /// `run` in a cluster: another process did not join, or was lost during the run.
    pub const PEER_LOST: u8 = thermoflow::engine::cluster::PEER_LOST_EXIT;
}

/// Arguments the parser accepts but the command refuses (exit code [`exit::BAD_INPUT`]).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct Usage(pub String);

/// The exit code for a command's error.
pub fn exit_code(e: &anyhow::Error) -> u8 {
    if e.downcast_ref::<Usage>().is_some() {
        return exit::BAD_INPUT;
    }
    match e.downcast_ref::<thermoflow::Error>() {
        Some(thermoflow::Error::Input { .. }) => exit::BAD_INPUT,
        Some(thermoflow::Error::Busy { .. }) => exit::BUSY,
        Some(thermoflow::Error::Peer { .. }) => exit::PEER_LOST,
        _ => exit::FAILURE,
    }
}

#[derive(Parser)]
#[command(name = "thermoflow", version, about = "Dataflow engine for tri-modal (LiDAR + RGB + thermal) building scans")]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Process a campaign (no CAMPAIGN: the built-in demo): reads its campaign.toml,
    /// calibration.toml and rooms/*/scans/*; writes OUT/points, scans, elements and
    /// element_points (Parquet) and OUT/run.json, recomputing only what changed since the last
    /// run on OUT.
    Run(run::Args),

    /// Pipeline specs: a spec's graph and every parameter, or the whole reference.
    #[command(subcommand)]
    Pipeline(pipeline::Command),

    /// Camera-model tools: projection batches, rectified images.
    #[command(subcommand)]
    Camera(camera::Command),

    /// Calibration of the rig from measurements: intrinsics, extrinsics, targets, the head;
    /// results printed, and written into calibration.toml with --write/--calibration.
    #[command(subcommand)]
    Calibrate(calibrate::Command),

    /// Thermal-image tools: FLIR radiometric JPEGs, raw → temperature batches.
    #[command(subcommand)]
    Thermal(thermal::Command),

    /// COLMAP reconstructions: a sparse model's cameras, poses and points as thermoflow
    /// reads them.
    #[command(subcommand)]
    Colmap(colmap::Command),

    /// How the object temperature moves with ε, reflected temperature, humidity and distance
    /// (the tri-modal scanning paper's Fig. 10): writes OUT/sensitivity.csv and a chart,
    /// OUT/sensitivity.png.
    Sensitivity(sensitivity::Args),

    /// Metrics of a run against a synthetic campaign's ground truth: reads the run's tables and
    /// the campaign's ground_truth/; prints visibility, temperature, pose and element metrics
    /// (and writes them as JSON with --json).
    Eval(eval::Args),

    /// A run's points as one PLY, LAS, LAZ or E57 file for CloudCompare, PDAL, QGIS, laspy or
    /// scanner software: every attribute (colour, temperature, raw count, emissivity,
    /// visibility, intensity, label) as a named property, a described extra-bytes field or an
    /// E57 extension field.
    Export(export::Args),

    /// A campaign from another program's file: `import e57 FILE --out CAMPAIGN --calibration
    /// CAL` makes each E57 point cloud a scan placed by its pose and each cloud's pinhole
    /// image its RGB view.
    Import(import::Args),

    /// Euclidean connected components of a CSV point set (columns x, y, z) with the engine's
    /// incremental clustering; prints `point,cluster` (cluster empty below --min-points).
    Cluster(cluster::Args),

    /// Pictures of a run, per room: reads the run's tables; writes a temperature panorama
    /// from the rig (the element recognition paper's Eq. 3) and the ceiling seen from below
    /// with the detected (and true) elements, as PNG with a JSON of the markers.
    Render(render::Args),

    /// The audit report of a run: one folder that opens from disk in a browser (no server, no
    /// network) with a WebGL viewer of the thermo-colour cloud, per room the panorama, ceiling
    /// view and elements with a crop of each from its best thermal view, and the campaign's
    /// scans, skipped scans, calibration, pipeline, sensitivity and registration residuals.
    Report(report::Args),

    /// Head poses covering the range of motion (the tri-modal scanning paper's Algorithm 1)
    /// and a visiting order of least weighted travel; prints CSV `index,yaw_deg,pitch_deg` in
    /// visiting order (or JSON), optionally a PNG of the frusta and the tour.
    Plan(plan::Args),

    /// A room's [station] from control points (CSV `name,station_x,station_y,station_z,
    /// room_x,room_y,room_z`: the station's frame W ↔ the room frame) by absolute orientation
    /// (Umeyama); prints residuals; `--write` puts rotation/translation into room.toml.
    RegisterStations(register_stations::Args),

    /// Write a synthetic campaign with ground truth into OUT: rooms with walls, furniture,
    /// lights, cooling panels, pipes, a radiator and a low-emissivity board, scanned by a
    /// simulated rig (LiDAR noise, lens distortion, parallax, thermal noise).
    Synth(synth::Args),
}

/// Parses the command line and runs the command.
pub fn main() -> anyhow::Result<ExitCode> {
    let done = |r: anyhow::Result<()>| r.map(|()| ExitCode::SUCCESS);
    match Cli::parse().command {
        Command::Run(a) => run::exec(a),
        Command::Pipeline(a) => done(pipeline::exec(a)),
        Command::Camera(a) => done(camera::exec(a)),
        Command::Calibrate(a) => done(calibrate::exec(a)),
        Command::Thermal(a) => done(thermal::exec(a)),
        Command::Colmap(a) => done(colmap::exec(a)),
        Command::Sensitivity(a) => done(sensitivity::exec(a)),
        Command::Eval(a) => done(eval::exec(a)),
        Command::Cluster(a) => done(cluster::exec(a)),
        Command::Export(a) => done(export::exec(a)),
        Command::Import(a) => done(import::exec(a)),
        Command::Render(a) => done(render::exec(a)),
        Command::Report(a) => done(report::exec(a)),
        Command::Plan(a) => done(plan::exec(a)),
        Command::RegisterStations(a) => done(register_stations::exec(a)),
        Command::Synth(a) => done(synth::exec(a)),
    }
}
