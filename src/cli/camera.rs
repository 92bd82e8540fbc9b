//! `thermoflow camera`.
use std::path::PathBuf;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Project points and undistort pixels given in a JSON batch; prints JSON results.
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
    /// The batch file (see `thermoflow::tools::camera_tool`).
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
    camera: String,
    /// The image (rgb.png/jpg, tir.png/tiff).
    input: PathBuf,
    /// Where to write the rectified PNG.
    output: PathBuf,
}

pub fn rectify(args: RectifyArgs) -> anyhow::Result<()> {
    let RectifyArgs { calibration, camera, input, output } = args;

    super::camera_tool::rectify(&calibration, &camera, &input, &output)?;
    println!("wrote {}", output.display());
    Ok(())
}
