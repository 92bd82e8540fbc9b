//! `thermoflow synth`.
use super::parse::parse_size;
use anyhow::Context;
use std::path::PathBuf;
use thermoflow_datasets::sfm::SfmConfig;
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
    /// An image-based campaign instead: this many view pairs (digital + thermal camera) per
    /// room along a loop through it, a COLMAP model of them per room in DIR/captures/ROOM,
    /// imported as the campaign's rooms (docs/image-based.md). --poses, --points and the
    /// head options do not apply.
    #[arg(long)]
    views: Option<usize>,
    /// Image-based: dense points per view.
    #[arg(long, default_value_t = SfmConfig::default().points_per_view)]
    view_points: usize,
    /// Image-based: error of the COLMAP poses written, rotation in degrees…
    #[arg(long, default_value_t = 0.0)]
    pose_noise_deg: f64,
    /// …and camera centre in metres.
    #[arg(long, default_value_t = 0.0)]
    pose_noise_m: f64,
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
        views,
        view_points,
        pose_noise_deg,
        pose_noise_m,
    } = args;
    if let Some(views) = views {
        let size = |given: (u32, u32), scan_default: (u32, u32), own: (u32, u32)| if given == scan_default { own } else { given };
        let d = SfmConfig::default();
        let cfg = SfmConfig {
            seed,
            views,
            points_per_view: view_points,
            rgb_size: size(rgb_size, (640, 360), d.rgb_size),
            tir_size: size(tir_size, (464, 348), d.tir_size),
            netd_mk,
            pose_noise_deg,
            pose_noise_m,
        };
        if !(pose_noise_deg.is_finite()
            && pose_noise_m.is_finite()
            && (0.0..=5.0).contains(&pose_noise_deg)
            && (0.0..=0.5).contains(&pose_noise_m))
        {
            anyhow::bail!("--pose-noise-deg must be within 0…5° and --pose-noise-m within 0…0.5 m");
        }
        return image_based(&out, rooms, &cfg);
    }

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

/// An image-based campaign: per room a capture (COLMAP model, photos, thermal images, the
/// pair's calibration, control points), imported as the campaign's room, then the truth.
fn image_based(out: &std::path::Path, rooms: usize, cfg: &SfmConfig) -> anyhow::Result<()> {
    use thermoflow::tools::import_colmap::{import_colmap, ColmapImport, Pairing};
    if rooms == 0 {
        anyhow::bail!("--rooms must be > 0");
    }
    if out.exists() && std::fs::read_dir(out)?.next().is_some() {
        anyhow::bail!("{} exists and is not empty", out.display());
    }
    std::fs::create_dir_all(out)?;
    std::fs::write(
        out.join("campaign.toml"),
        format!(
            "name = \"synthetic-image-based-seed{}\"\nformat_version = 1\n\n[thermal]\nemissivity = {:?}\ndistance = \"range\"\nmodel = \"two-path\"\n\n[thermal.emissivity_by_label]\n\"{}\" = {:?}\n",
            cfg.seed,
            synth::SURFACE_EMISSIVITY,
            thermoflow_datasets::scene::label::BOARD,
            synth::BOARD_EMISSIVITY
        ),
    )?;
    let mut truths = Vec::new();
    for r in 0..rooms {
        let room = format!("room{r:02}");
        let capture = out.join("captures").join(&room);
        let truth = thermoflow_datasets::sfm::write_capture(&capture, cfg, r).with_context(|| format!("writing {}", capture.display()))?;
        let (model, images, thermal) = (capture.join("sparse"), capture.join("images"), capture.join("thermal"));
        let (calibration, control, dense, room_toml) =
            (capture.join("calibration.toml"), capture.join("control.csv"), capture.join("fused.ply"), capture.join("room.toml"));
        let opts = ColmapImport {
            model: &model,
            images: &images,
            thermal: &thermal,
            pairing: Pairing::Name,
            calibration: &calibration,
            control: Some(&control),
            dense: Some(&dense),
            room_toml: Some(&room_toml),
            campaign: out,
            room: &room,
        };
        let report = import_colmap(&opts, &|_, _, _| {})?;
        truths.push((truth, report.assignment));
    }
    thermoflow_datasets::sfm::write_truth(out, &truths)?;
    println!(
        "wrote synthetic image-based campaign ({rooms} rooms × {} views, seed {}) to {} (captures in {})",
        cfg.views,
        cfg.seed,
        out.display(),
        out.join("captures").display()
    );
    Ok(())
}
