//! `thermoflow synth`.
use super::parse::parse_size;
use anyhow::Context;
use std::path::PathBuf;
use thermoflow_datasets::synth::{self, SynthConfig};

#[derive(clap::Args)]
pub struct Args {
    /// Output directory (must not exist or be empty).
    #[arg(long)]
    out: PathBuf,
    /// Rooms.
    #[arg(long, default_value_t = 1)]
    rooms: usize,
    /// Random seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Scan poses per room.
    #[arg(long, default_value_t = SynthConfig::default().poses)]
    poses: usize,
    /// LiDAR points per scan.
    #[arg(long, default_value_t = SynthConfig::default().points_per_scan)]
    points: usize,
    /// RGB image size, WxH.
    #[arg(long, default_value = "640x360", value_parser = parse_size)]
    rgb_size: (u32, u32),
    /// TIR image size, WxH.
    #[arg(long, default_value = "464x348", value_parser = parse_size)]
    tir_size: (u32, u32),
    /// Distance of each camera from the LiDAR origin, metres (parallax).
    #[arg(long, default_value_t = synth::DEFAULT_CAMERA_OFFSET_M)]
    camera_offset: f64,
    /// TIR noise (NETD) in millikelvin; 0 for noise-free counts.
    #[arg(long, default_value_t = synth::DEFAULT_NETD_MK)]
    netd_mk: f64,
    /// Calibration targets per room: 20 cm retro-reflective heated squares on the walls
    /// (ground_truth/targets.csv), for `calibrate targets`.
    #[arg(long, default_value_t = 0)]
    targets: usize,
    /// The head as built differs from calibration.toml's design values: each axis point
    /// moved by this much, metres (ground_truth/rig.toml holds the truth).
    #[arg(long, default_value_t = 0.0)]
    head_offset: f64,
    /// …and each axis tilted by this much, degrees.
    #[arg(long, default_value_t = 0.0)]
    head_tilt: f64,
    /// Angle encoder error, degrees (standard deviation): the head turns to angles that
    /// differ from the recorded pose.toml by Gaussian noise of this size (none at yaw 0,
    /// pitch 0, where the encoders are zeroed: that scan defines the station frame).
    #[arg(long, default_value_t = 0.0)]
    angle_noise: f64,
    /// Write RGB images as rgb.jpg (quality 90) instead of rgb.png.
    #[arg(long)]
    rgb_jpeg: bool,
}

pub fn exec(args: Args) -> anyhow::Result<()> {
    let Args {
        out,
        rooms,
        seed,
        poses,
        points,
        rgb_size,
        tir_size,
        camera_offset,
        netd_mk,
        targets,
        head_offset,
        head_tilt,
        angle_noise,
        rgb_jpeg,
    } = args;

    if !(head_offset.is_finite() && head_tilt.is_finite() && head_offset.abs() <= 0.5 && head_tilt.abs() <= 20.0) {
        anyhow::bail!("--head-offset must be within ±0.5 m and --head-tilt within ±20°");
    }
    if !(angle_noise.is_finite() && (0.0..=5.0).contains(&angle_noise)) {
        anyhow::bail!("--angle-noise must be within 0…5°");
    }
    let cfg = SynthConfig {
        rooms,
        seed,
        poses,
        points_per_scan: points,
        rgb_size,
        tir_size,
        camera_offset_m: camera_offset,
        netd_mk,
        targets,
        head_offset_m: head_offset,
        head_tilt_deg: head_tilt,
        angle_noise_deg: angle_noise,
        rgb_jpeg,
    };
    synth::write_campaign(&out, &cfg).with_context(|| format!("writing {}", out.display()))?;
    println!("wrote synthetic campaign ({rooms} rooms × {poses} scans, seed {seed}) to {}", out.display());
    Ok(())
}
