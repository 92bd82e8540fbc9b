//! `thermoflow camera`.
use std::path::PathBuf;
use thermoflow::config::params::CameraName;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Project points and undistort pixels given in a JSON batch; prints JSON results.
    ///
    /// The batch: `{"cases": [{"camera": {"model", "width", "height", "fx", "fy", "cx", "cy",
    /// "distortion"}, "points": [[x, y, z], …] (camera frame, metres), "pixels": [[u, v],
    /// …]}]}`. Per case it prints `projected` ([u, v] or null), `reject` (null, "behind",
    /// "beyond-turning-point") and `undistorted` ([x/z, y/z], or null where the inverse does
    /// not converge).
    Batch(BatchArgs),

    /// Write an undistorted (rectified) copy of a camera image, for display.
    Rectify(RectifyArgs),
}

/// Runs the subcommand.
pub fn exec(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Batch(a) => batch(a),
        Command::Rectify(a) => rectify(a),
    }
}

#[derive(clap::Args)]
pub struct BatchArgs {
    /// The batch file.
    input: PathBuf,
}

pub fn batch(args: BatchArgs) -> anyhow::Result<()> {
    let BatchArgs { input } = args;

    let results = super::camera_tool::batch(&input)?;
    println!("{}", serde_json::to_string(&serde_json::json!({ "cases": results }))?);
    Ok(())
}

#[derive(clap::Args)]
pub struct RectifyArgs {
    /// calibration.toml of the rig.
    #[arg(long)]
    calibration: PathBuf,
    /// Which camera: rgb or tir.
    #[arg(long)]
    camera: CameraName,
    /// The image (rgb.png/jpg, tir.png/tiff).
    input: PathBuf,
    /// Where to write the rectified PNG.
    output: PathBuf,
}

pub fn rectify(args: RectifyArgs) -> anyhow::Result<()> {
    let RectifyArgs { calibration, camera, input, output } = args;

    super::camera_tool::rectify(&calibration, camera, &input, &output)?;
    println!("wrote {}", output.display());
    Ok(())
}
