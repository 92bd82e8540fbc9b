//! The `thermoflow` command line.
use anyhow::Context;
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;
use thermoflow::engine::run::{run, RunOptions};
use thermoflow_datasets::synth::{self, SynthConfig};

/// The cores this process may use (1 when unknown).
fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

#[derive(Parser)]
#[command(name = "thermoflow", version, about = "Dataflow engine for tri-modal (LiDAR + RGB + thermal) building scans")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum PipelineCommand {
    /// Validates a spec and prints its graph and every parameter with its value, default,
    /// range and doc (no FILE: the built-in trimodal-360).
    Show {
        /// Pipeline spec (pipelines/*.toml).
        file: Option<PathBuf>,
    },
}

#[derive(Subcommand)]
enum Command {
    /// Process a campaign into points and scans tables (no CAMPAIGN: the built-in demo).
    Run {
        /// Campaign directory (DESIGN §2).
        campaign: Option<PathBuf>,
        /// Output directory.
        #[arg(long, default_value = "thermoflow-out")]
        out: PathBuf,
        /// Pipeline spec (default: the built-in trimodal-360, pipelines/trimodal-360.toml).
        #[arg(long)]
        pipeline: Option<PathBuf>,
        /// Timely worker threads (per process), each one core's worth of compute (default: the
        /// cores this process may use). Tables are identical for any number.
        #[arg(long, default_value_t = cores())]
        workers: usize,
        /// Processes of a timely cluster (each started with its own --process).
        #[arg(long, default_value_t = 1)]
        processes: usize,
        /// This process's index in the cluster, 0..processes; process 0 writes the run-level
        /// tables and run.json, every process writes the points partitions of its scans.
        #[arg(long, default_value_t = 0)]
        process: usize,
        /// The cluster's addresses: one host:port per line, process 0 first.
        #[arg(long)]
        hostfile: Option<PathBuf>,
        /// Process scans as they appear while the rig is still capturing (a scan is taken
        /// when its pose.toml exists and its files stay unchanged for one poll interval);
        /// Ctrl-C or --idle-exit ends the watch and writes the final tables.
        #[arg(long)]
        watch: bool,
        /// With --watch: seconds between looks at the campaign.
        #[arg(long, default_value_t = 0.5)]
        poll: f64,
        /// With --watch: finish when no new scan completed for this many seconds.
        #[arg(long)]
        idle_exit: Option<f64>,
        /// No progress output.
        #[arg(long)]
        quiet: bool,
        /// Print run.json to stdout instead of the summary.
        #[arg(long)]
        json: bool,
        /// List what a run on OUT would recompute and why (from the lineage stored with
        /// every partition), without running; with --json as JSON.
        #[arg(long)]
        explain: bool,
    },
    /// Pipeline specs: show the graph and every parameter.
    #[command(subcommand)]
    Pipeline(PipelineCommand),
    /// Camera-model tools.
    #[command(subcommand)]
    Camera(CameraCommand),
    /// Calibration of the rig from measurements.
    #[command(subcommand)]
    Calibrate(CalibrateCommand),
    /// Thermal-image tools.
    #[command(subcommand)]
    Thermal(ThermalCommand),
    /// Object temperature against ε, reflected temperature, humidity and distance (seed Fig. 10):
    /// a CSV table and a PNG plot.
    Sensitivity {
        /// Output directory.
        #[arg(long, default_value = "sensitivity")]
        out: PathBuf,
        /// Take Planck and atmospheric constants from this calibration.toml (default: the
        /// seed's FLIR constants of DESIGN §2).
        #[arg(long)]
        calibration: Option<PathBuf>,
        /// Object temperature at the base setting, °C.
        #[arg(long, default_value_t = 30.0)]
        object_temp_c: f64,
    },
    /// Metrics of a run against a synthetic campaign's ground truth (DESIGN §7).
    Eval {
        /// The run's output directory.
        #[arg(long)]
        out: PathBuf,
        /// The campaign with a ground_truth folder.
        #[arg(long)]
        truth: PathBuf,
        /// Also write the metrics as JSON to this file.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Euclidean connected components of a CSV point set (columns x, y, z) with the engine's
    /// incremental clustering; prints `point,cluster` (cluster empty below --min-points).
    Cluster {
        /// CSV file with a header naming x, y and z.
        input: PathBuf,
        /// Link radius, metres.
        #[arg(long, default_value_t = thermoflow_operators::clustering::DEFAULT_RADIUS_M)]
        radius: f64,
        /// Smallest cluster.
        #[arg(long, default_value_t = thermoflow_operators::clustering::DEFAULT_MIN_POINTS)]
        min_points: usize,
        /// Points fed per incremental step.
        #[arg(long, default_value_t = 10_000)]
        chunk: usize,
    },
    /// PNG pictures of a run per room: a temperature panorama from the rig (seed 002 Eq. 3)
    /// and the ceiling seen from below with the detected (and true) elements.
    Render {
        /// The run's output directory.
        #[arg(long)]
        out: PathBuf,
        /// Where the PNGs go (default: OUT/render).
        #[arg(long)]
        dir: Option<PathBuf>,
        /// A synthetic campaign whose true elements are drawn too.
        #[arg(long)]
        truth: Option<PathBuf>,
        /// Only this room.
        #[arg(long)]
        room: Option<String>,
        /// Panorama resolution, degrees per pixel.
        #[arg(long, default_value_t = 0.25)]
        step_deg: f64,
    },
    /// Head poses covering the range of motion (seed 000 Algorithm 1) and a visiting order
    /// of least weighted travel; CSV `index,yaw_deg,pitch_deg` in visiting order on stdout.
    Plan {
        /// Common field of view of the cameras, degrees, across (yaw) x along (pitch).
        #[arg(long, default_value = "50x60", value_parser = parse_angles)]
        fov: (f64, f64),
        /// Range of motion, degrees: yaw (360) x pitch from up.
        #[arg(long, default_value = "360x150", value_parser = parse_angles)]
        rom: (f64, f64),
        /// Share of its image a pose has in common with its neighbours.
        #[arg(long, default_value_t = 0.05)]
        overlap: f64,
        /// Travel weights yaw,pitch (cost w_yaw·|Δyaw| + w_pitch·|Δpitch|).
        #[arg(long, default_value = "1,1", value_parser = parse_weights)]
        weights: (f64, f64),
        /// Print the plan and its checks as JSON instead of CSV.
        #[arg(long)]
        json: bool,
        /// Also draw the frusta on the sphere with the tour into this PNG.
        #[arg(long)]
        png: Option<PathBuf>,
        /// Order these poses (CSV with yaw_deg, pitch_deg; the first is the start) instead of
        /// planning; coverage is still checked against --fov and --rom.
        #[arg(long)]
        poses: Option<PathBuf>,
    },
    /// A room's [station] from control points (CSV `name,station_x,station_y,station_z,
    /// room_x,room_y,room_z`: the station's frame W ↔ the room frame) by absolute orientation
    /// (Umeyama); prints residuals; `--write` puts rotation/translation into room.toml.
    RegisterStations {
        /// The campaign.
        campaign: PathBuf,
        /// The room.
        #[arg(long)]
        room: String,
        /// The control points.
        #[arg(long)]
        control: PathBuf,
        /// Fit a scale too (7 DoF); reported, not writable ([station] is rigid).
        #[arg(long)]
        with_scale: bool,
        /// Write [station] into the room's room.toml, other lines kept.
        #[arg(long)]
        write: bool,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Write a synthetic campaign with ground truth.
    Synth {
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
        /// differ from the recorded pose.toml by Gaussian noise of this size.
        #[arg(long, default_value_t = 0.0)]
        angle_noise: f64,
        /// Write RGB images as rgb.jpg (quality 90) instead of rgb.png.
        #[arg(long)]
        rgb_jpeg: bool,
    },
}

#[derive(Subcommand)]
enum ThermalCommand {
    /// Raw → temperature for a JSON batch (see `thermoflow::tools::thermal_tool`); prints JSON.
    Batch {
        /// The batch file.
        input: PathBuf,
    },
    /// Print a FLIR radiometric JPEG's constants and temperature summary.
    Inspect {
        /// The FLIR JPEG.
        file: PathBuf,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand)]
enum CalibrateCommand {
    /// Import a camera's intrinsics from OpenCV (FileStorage YAML/JSON) or COLMAP
    /// (cameras.txt) into calibration.toml (other lines kept), or print them.
    Import {
        /// The OpenCV .yml/.yaml/.json or COLMAP cameras.txt.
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
        camera: Option<String>,
    },
    /// Intrinsics (Brown-Conrady k1 k2 p1 p2 k3) by Zhang's method, from chessboard images
    /// (corners detected with sub-pixel refinement; RGB or 8/16-bit thermal) or from a corners
    /// file: a JSON object image name → [[u, v] or null, …] in OpenCV's corner order.
    Intrinsics {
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
        /// Write the result into this calibration.toml (with --camera), other lines kept.
        #[arg(long)]
        calibration: Option<PathBuf>,
        /// Which camera to write: rgb or tir.
        #[arg(long)]
        camera: Option<String>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Target extraction: retro-reflective targets as clusters of high-intensity LiDAR points,
    /// hot/cold (TIR) or bright/dark (RGB) blobs in the images, paired by projecting the LiDAR
    /// targets with the current calibration (mutual nearest within --max-px). Writes the
    /// proposed correspondences as the `calibrate pnp` CSV, for the user to confirm.
    Targets {
        /// The campaign.
        campaign: PathBuf,
        /// Which camera: rgb or tir.
        #[arg(long)]
        camera: String,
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
    },
    /// Head self-calibration: the yaw and pitch axes (directions and points) that make the
    /// station's overlapping scans agree best (point-to-plane, Gauss-Newton on the 8
    /// observable parameters), against calibration.toml's [rig]; `--write` proposes them there.
    Head {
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
    },
    /// A camera's extrinsics from targets: SQPnP with RANSAC and Levenberg-Marquardt, from a
    /// CSV `target,x,y,z,u,v` (LiDAR-frame metres, pixel column/row); prints per-target
    /// errors, RMS and outliers; `--write` puts rotation/translation into calibration.toml.
    Pnp {
        /// calibration.toml of the rig (intrinsics and lens model are read from it).
        #[arg(long)]
        calibration: PathBuf,
        /// Which camera: rgb or tir.
        #[arg(long)]
        camera: String,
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
    },
}

#[derive(Subcommand)]
enum CameraCommand {
    /// Project points and undistort pixels given in a JSON batch; prints JSON results.
    Batch {
        /// The batch file (see `thermoflow::tools::camera_tool`).
        input: PathBuf,
    },
    /// Write an undistorted (rectified) copy of a camera image, for display.
    Rectify {
        /// calibration.toml of the rig.
        #[arg(long)]
        calibration: PathBuf,
        /// Which camera: rgb or tir.
        #[arg(long)]
        camera: String,
        /// The image (rgb.png/jpg, tir.png/tiff).
        input: PathBuf,
        /// Where to write the rectified PNG.
        output: PathBuf,
    },
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s.split_once('x').ok_or_else(|| format!("expected WxH, got '{s}'"))?;
    let p = |v: &str| v.parse::<u32>().ok().filter(|v| *v > 0).ok_or_else(|| format!("bad size '{s}'"));
    Ok((p(w)?, p(h)?))
}

fn main() -> ExitCode {
    match real_main() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn real_main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Run { campaign, out, pipeline, workers, processes, process, hostfile, watch, poll, idle_exit, quiet, json, explain } => {
            let pipeline = match pipeline {
                Some(p) => thermoflow::config::pipeline::read_pipeline(&p)?,
                None => thermoflow::config::pipeline::Pipeline::default(),
            };
            let campaign = match campaign {
                Some(c) => c,
                None => thermoflow::tools::demo::ensure_demo()?,
            };
            if workers == 0 || processes == 0 {
                anyhow::bail!("--workers and --processes must be at least 1");
            }
            if process >= processes {
                anyhow::bail!("--process {process} is not below --processes {processes}");
            }
            let addresses = match (processes, hostfile) {
                (1, _) => Vec::new(),
                (_, Some(h)) => thermoflow::engine::dataflow::read_hostfile(&h, processes)?,
                (_, None) => anyhow::bail!("--processes {processes} needs --hostfile"),
            };
            if watch && processes > 1 {
                anyhow::bail!("--watch runs in one process (use --workers)");
            }
            if !(poll.is_finite() && poll > 0.0) || idle_exit.is_some_and(|t| !(t.is_finite() && t >= 0.0)) {
                anyhow::bail!("--poll must be > 0 and --idle-exit ≥ 0 seconds");
            }
            let layout = thermoflow::engine::dataflow::Layout { workers, process, addresses };
            let opts =
                RunOptions { campaign, out: out.clone(), layout, pipeline: pipeline.name, params: pipeline.params, progress: !quiet };
            if explain {
                let c = thermoflow::config::campaign::Campaign::open(&opts.campaign)?;
                let plan = thermoflow::engine::run::plan(&opts, &c);
                if json {
                    println!("{}", serde_json::to_string_pretty(&plan.to_json())?);
                } else {
                    println!("{}", plan.explain());
                }
                return Ok(());
            }
            let report = if watch {
                let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
                let flag = stop.clone();
                ctrlc::set_handler(move || flag.store(true, std::sync::atomic::Ordering::Relaxed))?;
                let w = thermoflow::engine::watch::WatchOptions {
                    poll: std::time::Duration::from_secs_f64(poll),
                    idle_exit: idle_exit.map(std::time::Duration::from_secs_f64),
                    stop,
                };
                thermoflow::engine::watch::watch(&opts, &w)?
            } else {
                run(&opts)?
            };
            if process > 0 {
                println!("process {process}: done; process 0 writes the run-level tables and run.json");
            } else if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                println!("{}", report.summary(&out));
            }
        }
        Command::Pipeline(PipelineCommand::Show { file }) => {
            let (p, source) = match &file {
                Some(f) => (thermoflow::config::pipeline::read_pipeline(f)?, f.display().to_string()),
                None => (thermoflow::config::pipeline::Pipeline::default(), "built in: pipelines/trimodal-360.toml".into()),
            };
            print!("{}", p.show(&source));
        }
        Command::Calibrate(CalibrateCommand::Import { from, fisheye, camera_id, calibration, camera }) => {
            let colmap = from.file_name().is_some_and(|n| n.to_string_lossy().ends_with(".txt"));
            let imported = if colmap {
                thermoflow::tools::calibrate::read_colmap(&from, camera_id)?
            } else {
                thermoflow::tools::calibrate::read_opencv(&from, fisheye)?
            };
            match (&calibration, &camera) {
                (Some(cal), Some(cam)) if cam == "rgb" || cam == "tir" => imported.write(cal, cam)?,
                (None, None) => {}
                _ => anyhow::bail!("--calibration and --camera (rgb or tir) go together"),
            }
            println!("{}", serde_json::to_string_pretty(&imported)?);
        }
        Command::Calibrate(CalibrateCommand::Intrinsics {
            corners,
            images,
            board,
            square,
            size,
            min_corners,
            window,
            half_outer_squares,
            save_corners,
            calibration,
            camera,
            json,
        }) => {
            if !(square.is_finite() && square > 0.0) {
                anyhow::bail!("--square must be > 0 (metres)");
            }
            let report = match (corners, images.is_empty()) {
                (Some(corners), true) => {
                    let size = size.ok_or_else(|| anyhow::anyhow!("--corners needs --size WxH"))?;
                    thermoflow::tools::calibrate::intrinsics(&corners, board, square, size)?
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
                    if let Some(f) = &save_corners {
                        thermoflow::output::sink::write_bytes(
                            f,
                            thermoflow::tools::calibrate::corners_json(&d.views).to_string().as_bytes(),
                        )?;
                    }
                    if size.is_some_and(|s| s != d.size) {
                        anyhow::bail!("--size differs from the images' {}x{}", d.size.0, d.size.1);
                    }
                    let first = images[0].clone();
                    thermoflow::tools::calibrate::intrinsics_from_views(&d.views, board, square, d.size)
                        .map_err(|e| thermoflow::Error::input(first, e))?
                }
                _ => anyhow::bail!("give --corners FILE or --images FILE|DIR …"),
            };
            match (&calibration, &camera) {
                (Some(cal), Some(cam)) if cam == "rgb" || cam == "tir" => report.write(cal, cam)?,
                (None, None) => {}
                _ => anyhow::bail!("--calibration and --camera (rgb or tir) go together"),
            }
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                print!("{}", report.text());
            }
        }
        Command::Calibrate(CalibrateCommand::Targets { campaign, camera, rooms, scans, min_intensity, cold, max_px, out, json }) => {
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
        }
        Command::Calibrate(CalibrateCommand::Head { campaign, rooms, write, json }) => {
            let report = thermoflow::tools::calibrate::calibrate_head(&campaign, &rooms)?;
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
        }
        Command::Calibrate(CalibrateCommand::Pnp { calibration, camera, targets, threshold_px, write, no_refine, json }) => {
            if !(threshold_px.is_finite() && threshold_px > 0.0) {
                anyhow::bail!("--threshold-px must be > 0");
            }
            let report = thermoflow::tools::calibrate::pnp(&calibration, &camera, &targets, threshold_px, !no_refine)?;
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
        }
        Command::Camera(CameraCommand::Batch { input }) => {
            let results = thermoflow::tools::camera_tool::batch(&input)?;
            println!("{}", serde_json::to_string(&serde_json::json!({ "cases": results }))?);
        }
        Command::Camera(CameraCommand::Rectify { calibration, camera, input, output }) => {
            thermoflow::tools::camera_tool::rectify(&calibration, &camera, &input, &output)?;
            println!("wrote {}", output.display());
        }
        Command::Thermal(ThermalCommand::Batch { input }) => {
            let t = thermoflow::tools::thermal_tool::batch(&input)?;
            println!("{}", serde_json::to_string(&serde_json::json!({ "temperature_c": t }))?);
        }
        Command::Thermal(ThermalCommand::Inspect { file, json }) => {
            let r = thermoflow::input::flir::inspect(&file)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                let c = &r.constants;
                println!("{}: {} {}×{} raw ({})", r.file, c.model, r.width, r.height, r.raw_container);
                let k = &c.radiometric;
                println!("  Planck R1 {} R2 {} B {} F {} O {}", k.planck_r1, k.planck_r2, k.planck_b, k.planck_f, k.planck_o);
                println!("  atmosphere α1 {} α2 {} β1 {} β2 {} X {}", k.atm_alpha1, k.atm_alpha2, k.atm_beta1, k.atm_beta2, k.atm_x);
                println!(
                    "  scene ε {} distance {} m reflected {:.3} °C atmosphere {:.3} °C RH {:.3} window {:.3} °C τ {}",
                    c.emissivity,
                    c.object_distance_m,
                    c.reflected_temp_c,
                    c.atmosphere_temp_c,
                    c.relative_humidity,
                    c.ir_window_temp_c,
                    c.ir_window_transmission
                );
                println!("  raw {} … {} (mean {:.1})", r.raw_min, r.raw_max, r.raw_mean);
                println!("  temperature {:.4} … {:.4} °C (mean {:.4}), {} undefined", r.t_min_c, r.t_max_c, r.t_mean_c, r.n_undefined);
            }
        }
        Command::Sensitivity { out, calibration, object_temp_c } => {
            use thermoflow_operators::radiometry::{AtmosphereConstants, PlanckConstants};
            let (planck, atmosphere) = match calibration {
                Some(c) => {
                    let cal = thermoflow::config::campaign::read_calibration(&c)?;
                    (cal.radiometry.planck, cal.radiometry.atmosphere)
                }
                None => (
                    PlanckConstants { r1: 21106.77, r2: 0.012545258, b: 1501.0, f: 1.0, o: -7340.0 },
                    AtmosphereConstants { alpha1: 0.006569, alpha2: 0.01262, beta1: -0.002276, beta2: -0.00667, x: 1.9 },
                ),
            };
            let rows = thermoflow::tools::sensitivity::table(planck, atmosphere, object_temp_c);
            thermoflow::tools::sensitivity::write(&out, &rows)?;
            for model in ["two-path", "single-path"] {
                println!("{model}: ± half-range of T_obj over each sweep (object {object_temp_c} °C; base ε 0.9, 20 °C, RH 60 %, 3 m):");
                for (p, _) in thermoflow::tools::sensitivity::sweeps() {
                    println!("  {p:<18} ±{:.4} K", thermoflow::tools::sensitivity::spread(&rows, p, model));
                }
            }
            println!("wrote {}/sensitivity.csv and sensitivity.png", out.display());
        }
        Command::Plan { fov, rom, overlap, weights, json, png, poses } => {
            let fov = thermoflow_operators::planning::Fov { h_deg: fov.0, v_deg: fov.1 };
            let given = poses.map(|p| thermoflow::tools::plan::read_poses(&p)).transpose()?;
            let plan = thermoflow::tools::plan::make_plan(fov, [rom.0, rom.1], overlap, [weights.0, weights.1], given)
                .map_err(anyhow::Error::msg)?;
            if let Some(png) = png {
                plan.write_png(&png)?;
            }
            if json {
                println!("{}", serde_json::to_string_pretty(&plan)?);
            } else {
                print!("{}", plan.csv());
                eprintln!("{}", plan.summary());
            }
        }
        Command::Cluster { input, radius, min_points, chunk } => {
            if !(radius.is_finite() && radius > 0.0) || min_points == 0 {
                anyhow::bail!("--radius must be > 0 and --min-points ≥ 1");
            }
            let points = thermoflow::elements::read_xyz_csv(&input)?;
            let labels = thermoflow::elements::cluster_points(
                &points,
                thermoflow_operators::clustering::ClusterParams { radius_m: radius, min_points },
                chunk,
            );
            let mut s = String::from("point,cluster\n");
            for (i, l) in labels.iter().enumerate() {
                s += &match l {
                    Some(l) => format!("{i},{l}\n"),
                    None => format!("{i},\n"),
                };
            }
            print!("{s}");
        }
        Command::Render { out, dir, truth, room, step_deg } => {
            let dir = dir.unwrap_or_else(|| out.join("render"));
            for f in thermoflow::tools::render::render(&out, &dir, truth.as_deref(), room.as_deref(), step_deg)? {
                println!("wrote {}", f.display());
            }
        }
        Command::Eval { out, truth, json } => {
            let report = thermoflow::tools::eval::evaluate(&out, &truth)?;
            println!("{}", report.text());
            if let Some(path) = json {
                let body = serde_json::to_vec_pretty(&report)?;
                std::fs::write(&path, body).with_context(|| format!("{}: cannot write", path.display()))?;
            }
        }
        Command::RegisterStations { campaign, room, control, with_scale, write, json } => {
            let c = thermoflow::config::campaign::Campaign::open(&campaign)?;
            if !c.rooms.iter().any(|r| r.name == room) {
                anyhow::bail!("{}: no room '{room}'", campaign.join("rooms").display());
            }
            let fit = thermoflow::tools::register::fit_station(&room, &control, with_scale)?;
            if write {
                let path = fit.write(&campaign)?;
                eprintln!("wrote [station] of {}", path.display());
            }
            if json {
                println!("{}", serde_json::to_string_pretty(&fit)?);
            } else {
                print!("{}", fit.text());
            }
        }
        Command::Synth {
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
        } => {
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
        }
    }
    Ok(())
}

fn parse_angles(s: &str) -> Result<(f64, f64), String> {
    let (a, b) = s.split_once(['x', 'X']).ok_or_else(|| format!("{s}: expected AxB in degrees, e.g. 50x60"))?;
    let p = |v: &str| v.trim().parse::<f64>().map_err(|_| format!("{s}: '{v}' is not a number"));
    Ok((p(a)?, p(b)?))
}

fn parse_weights(s: &str) -> Result<(f64, f64), String> {
    let (a, b) = s.split_once(',').ok_or_else(|| format!("{s}: expected W_YAW,W_PITCH, e.g. 1,1"))?;
    let p = |v: &str| v.trim().parse::<f64>().map_err(|_| format!("{s}: '{v}' is not a number"));
    Ok((p(a)?, p(b)?))
}

fn parse_board(s: &str) -> Result<(usize, usize), String> {
    let (a, b) = s.split_once(['x', 'X']).ok_or_else(|| format!("{s}: expected COLSxROWS, e.g. 9x6"))?;
    let p = |v: &str| v.trim().parse::<usize>().ok().filter(|n| *n >= 2).ok_or_else(|| format!("{s}: '{v}' is not a count ≥ 2"));
    Ok((p(a)?, p(b)?))
}
