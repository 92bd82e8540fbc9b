//! `thermoflow render`.
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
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
}

pub fn exec(args: Args) -> anyhow::Result<()> {
    let Args { out, dir, truth, room, step_deg } = args;

    let dir = dir.unwrap_or_else(|| out.join("render"));
    for f in thermoflow::tools::render::render(&out, &dir, truth.as_deref(), room.as_deref(), step_deg)? {
        println!("wrote {}", f.display());
    }
    Ok(())
}
