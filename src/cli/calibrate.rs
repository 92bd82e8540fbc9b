//! `thermoflow calibrate`.
use super::parse::{parse_board, parse_size};
use std::path::PathBuf;
use thermoflow::config::params::CameraName;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Import a camera's intrinsics from OpenCV (FileStorage YAML/JSON) or COLMAP
    /// (cameras.txt or cameras.bin) into calibration.toml (other lines kept), or print them.
    Import(ImportArgs),

    /// Intrinsics (Brown-Conrady k1 k2 p1 p2 k3) by Zhang's method, from chessboard images
    /// (corners detected with sub-pixel refinement; RGB or 8/16-bit thermal) or from a corners
    /// file: a JSON object image name → [[u, v] or null, …] in OpenCV's corner order.
    Intrinsics(IntrinsicsArgs),

    /// Target extraction: retro-reflective targets as clusters of high-intensity LiDAR points,
    /// hot/cold (TIR) or bright/dark (RGB) blobs in the images, paired by projecting the LiDAR
    /// targets with the current calibration (mutual nearest within --max-px). Writes the
    /// proposed correspondences as the `calibrate pnp` CSV, for the user to confirm.
    Targets(TargetsArgs),

    /// Head self-calibration: the yaw and pitch axes (directions and points) that make the
    /// station's overlapping scans agree best (point-to-plane, Gauss-Newton on the 8
    /// observable parameters), against calibration.toml's [rig]; `--write` proposes them there.
    Head(HeadArgs),

    /// A camera's extrinsics from targets: SQPnP with RANSAC and Levenberg-Marquardt, from a
    /// CSV `target,x,y,z,u,v` (LiDAR-frame metres, pixel column/row); prints per-target
    /// errors, RMS and outliers; `--write` puts rotation/translation into calibration.toml.
    Pnp(PnpArgs),
}

/// Runs the subcommand.
pub fn exec(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Import(a) => import(a),
        Command::Intrinsics(a) => intrinsics(a),
        Command::Targets(a) => targets(a),
        Command::Head(a) => head(a),
        Command::Pnp(a) => pnp(a),
    }
}

#[derive(clap::Args)]
pub struct ImportArgs {
    /// The OpenCV .yml/.yaml/.json or COLMAP cameras.txt / cameras.bin.
    from: PathBuf,
    /// The source's camera model for OpenCV files: cv::fisheye's 4 coefficients.
    #[arg(long)]
    fisheye: bool,
    /// COLMAP camera id (default: the first).
    #[arg(long)]
    camera_id: Option<u32>,
    /// Write into this calibration.toml (with --camera).
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// Which camera to write: rgb or tir.
    #[arg(long)]
    camera: Option<CameraName>,
}

pub fn import(args: ImportArgs) -> anyhow::Result<()> {
    let ImportArgs { from, fisheye, camera_id, calibration, camera } = args;

    let colmap = from.file_name().is_some_and(|n| {
        let n = n.to_string_lossy();
        n.ends_with(".txt") || n.ends_with(".bin")
    });
    let imported = if colmap {
        thermoflow::tools::calibrate::read_colmap(&from, camera_id)?
    } else {
        thermoflow::tools::calibrate::read_opencv(&from, fisheye)?
    };
    match (&calibration, &camera) {
        (Some(cal), Some(cam)) => imported.write(cal, *cam)?,
        (None, None) => {}
        _ => anyhow::bail!("--calibration and --camera go together"),
    }
    println!("{}", serde_json::to_string_pretty(&imported)?);
    Ok(())
}

#[derive(clap::Args)]
pub struct IntrinsicsArgs {
    /// The corners file (instead of --images).
    #[arg(long, conflicts_with = "images")]
    corners: Option<PathBuf>,
    /// Chessboard images: files or directories (png, jpg, tif, bmp, pgm).
    #[arg(long, num_args = 1..)]
    images: Vec<PathBuf>,
    /// Inner corners of the board, COLSxROWS.
    #[arg(long, value_parser = parse_board)]
    board: (usize, usize),
    /// Square size, metres.
    #[arg(long)]
    square: f64,
    /// Image size, WxH (with --corners; images give their own).
    #[arg(long, value_parser = parse_size)]
    size: Option<(u32, u32)>,
    /// With --images: a board counts with at least this many corners found (default: all;
    /// fewer for a coded target whose marker hides some).
    #[arg(long)]
    min_corners: Option<usize>,
    /// With --images: largest sub-pixel half-window, pixels (OpenCV's sample: 11).
    #[arg(long, default_value_t = 11)]
    window: i64,
    /// With --images: the squares beyond the outer corners are cut to half (as on the MRT
    /// coded target), so the outer corners' windows stay inside them.
    #[arg(long)]
    half_outer_squares: bool,
    /// With --images: write the detected corners (the --corners format) to this file.
    #[arg(long)]
    save_corners: Option<PathBuf>,
    /// Keep every view, also those whose RMS is an outlier (over 3× the median view's and
    /// 0.5 px; by default they are refused and the calibration fitted without them).
    #[arg(long)]
    keep_all_views: bool,
    /// Write the result into this calibration.toml (with --camera), other lines kept.
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// Which camera to write: rgb or tir.
    #[arg(long)]
    camera: Option<CameraName>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

pub fn intrinsics(args: IntrinsicsArgs) -> anyhow::Result<()> {
    let IntrinsicsArgs {
        corners,
        images,
        board,
        square,
        size,
        min_corners,
        window,
        half_outer_squares,
        save_corners,
        keep_all_views,
        calibration,
        camera,
        json,
    } = args;
    use thermoflow::tools::calibrate::Views;
    let keep = if keep_all_views { Views::All } else { Views::RefuseOutliers };

    if !(square.is_finite() && square > 0.0) {
        anyhow::bail!("--square must be > 0 (metres)");
    }
    let report = match (corners, images.is_empty()) {
        (Some(corners), true) => {
            let size = size.ok_or_else(|| anyhow::anyhow!("--corners needs --size WxH"))?;
            thermoflow::tools::calibrate::intrinsics(&corners, board, square, size, keep)?
        }
        (None, false) => {
            let all = board.0 * board.1;
            let min = min_corners.unwrap_or(all);
            if !(6..=all).contains(&min) || !(2..=50).contains(&window) {
                anyhow::bail!("--min-corners must be 6..={all} and --window 2..=50");
            }
            let d = thermoflow::tools::calibrate::detect_corners(&images, board, window, min, half_outer_squares)?;
            for m in &d.missed {
                eprintln!("{}: no board found (at least {min} of {all} corners); skipped", m.display());
            }
            let n: usize = d.views.iter().map(|(_, c)| c.iter().flatten().count()).sum();
            eprintln!("{} of {} images with a board, {n} corners", d.views.len(), d.views.len() + d.missed.len());
            if let Some((name, (c, r))) = d.sub_grids.first() {
                eprintln!(
                    "warning: in {} of {} images the board's corners go on beyond the {}x{} asked (e.g. {name}: {c}x{r} found): \
                     a sub-grid of a larger board; give the printed board's inner corners with --board",
                    d.sub_grids.len(),
                    d.views.len(),
                    board.0,
                    board.1
                );
            }
            if let Some(f) = &save_corners {
                thermoflow::output::sink::write_bytes(f, thermoflow::tools::calibrate::corners_json(&d.views).to_string().as_bytes())?;
            }
            if size.is_some_and(|s| s != d.size) {
                anyhow::bail!("--size differs from the images' {}x{}", d.size.0, d.size.1);
            }
            let first = images[0].clone();
            thermoflow::tools::calibrate::intrinsics_from_views(&d.views, board, square, d.size, keep)
                .map_err(|e| thermoflow::Error::input(first, e))?
        }
        _ => anyhow::bail!("give --corners FILE or --images FILE|DIR …"),
    };
    for (name, rms) in &report.refused {
        eprintln!("{name}: RMS {rms:.3} px, an outlier among the views; refused (--keep-all-views keeps it)");
    }
    match (&calibration, &camera) {
        (Some(cal), Some(cam)) => report.write(cal, *cam)?,
        (None, None) => {}
        _ => anyhow::bail!("--calibration and --camera go together"),
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", report.text());
    }
    Ok(())
}

#[derive(clap::Args)]
pub struct TargetsArgs {
    /// The campaign.
    campaign: PathBuf,
    /// Which camera: rgb or tir.
    #[arg(long)]
    camera: CameraName,
    /// Only this room (repeatable).
    #[arg(long = "room")]
    rooms: Vec<String>,
    /// Only this scan (repeatable).
    #[arg(long = "scan")]
    scans: Vec<String>,
    /// LiDAR intensity of retro-reflective points (default: median + 10 robust σ).
    #[arg(long)]
    min_intensity: Option<f64>,
    /// Cooled targets (TIR) or dark ones (RGB) instead of heated / bright.
    #[arg(long)]
    cold: bool,
    /// Largest offset between a projected LiDAR target and its blob, pixels.
    #[arg(long, default_value_t = 25.0)]
    max_px: f64,
    /// Write the correspondences CSV here (default: print it).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

pub fn targets(args: TargetsArgs) -> anyhow::Result<()> {
    let TargetsArgs { campaign, camera, rooms, scans, min_intensity, cold, max_px, out, json } = args;

    use thermoflow_operators::targets::Polarity;
    if !(max_px.is_finite() && max_px > 0.0) || min_intensity.is_some_and(|v| !v.is_finite()) {
        anyhow::bail!("--max-px must be > 0 and --min-intensity finite");
    }
    let search = thermoflow::tools::calibrate::TargetSearch {
        camera,
        rooms,
        scans,
        min_intensity,
        polarity: if cold { Polarity::Below } else { Polarity::Above },
        max_px,
    };
    let report = thermoflow::tools::calibrate::extract_targets(&campaign, &search)?;
    if report.scans.is_empty() {
        anyhow::bail!("{}: no scans match --room/--scan", campaign.display());
    }
    let csv = report.csv();
    match &out {
        Some(f) => thermoflow::output::sink::write_bytes(f, csv.as_bytes())?,
        None if !json => print!("{csv}"),
        None => {}
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        eprint!("{}", report.text());
    }
    Ok(())
}

#[derive(clap::Args)]
pub struct HeadArgs {
    /// The campaign.
    campaign: PathBuf,
    /// Station (room) to use (default: the first with ≥ 3 scans).
    #[arg(long = "room")]
    rooms: Vec<String>,
    /// Write the estimated axes into calibration.toml's [rig], other lines kept.
    #[arg(long)]
    write: bool,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

pub fn head(args: HeadArgs) -> anyhow::Result<()> {
    let HeadArgs { campaign, rooms, write, json } = args;

    let report = thermoflow::stages::head::calibrate_head(&campaign, &rooms)?;
    if write {
        report.write(&campaign.join("calibration.toml"))?;
        eprintln!("wrote [rig] of {}", campaign.join("calibration.toml").display());
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        let names = ["yaw_axis", "yaw_axis_point_m", "pitch_axis", "pitch_axis_point_m"];
        for (k, n) in names.iter().enumerate() {
            println!("{n:<20} {:?} (design {:?})", report.estimated[k], report.design[k]);
        }
        println!(
                "yaw axis tilted {:.4}°, moved {:.4} m; pitch axis tilted {:.4}°, moved {:.4} m; scan-to-scan RMS {:.4} → {:.4} m ({} pairs, {})",
                report.tilt_deg[0],
                report.shift_m[0],
                report.tilt_deg[1],
                report.shift_m[1],
                report.rms_before_m,
                report.rms_after_m,
                report.pairs,
                report.rooms.join(", ")
            );
    }
    Ok(())
}

#[derive(clap::Args)]
pub struct PnpArgs {
    /// calibration.toml of the rig (intrinsics and lens model are read from it).
    #[arg(long)]
    calibration: PathBuf,
    /// Which camera: rgb or tir.
    #[arg(long)]
    camera: CameraName,
    /// The correspondences.
    #[arg(long)]
    targets: PathBuf,
    /// RANSAC inlier threshold, pixels.
    #[arg(long, default_value_t = 4.0)]
    threshold_px: f64,
    /// Rewrite the camera's rotation and translation in calibration.toml (other lines kept).
    #[arg(long)]
    write: bool,
    /// Stop at SQPnP's solution (its object-space optimum), without the Levenberg-Marquardt
    /// refinement of the pixel reprojection error.
    #[arg(long)]
    no_refine: bool,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

pub fn pnp(args: PnpArgs) -> anyhow::Result<()> {
    let PnpArgs { calibration, camera, targets, threshold_px, write, no_refine, json } = args;

    if !(threshold_px.is_finite() && threshold_px > 0.0) {
        anyhow::bail!("--threshold-px must be > 0");
    }
    let report = thermoflow::tools::calibrate::pnp(&calibration, camera, &targets, threshold_px, !no_refine)?;
    if write {
        thermoflow::tools::calibrate::write_extrinsics(&calibration, &report)?;
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", report.text());
        if write {
            println!("wrote [cameras.{camera}] rotation and translation to {}", calibration.display());
        }
    }
    Ok(())
}
