//! `thermoflow plan`.
use super::parse::{parse_angles, parse_weights};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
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
}

pub fn exec(args: Args) -> anyhow::Result<()> {
    let Args { fov, rom, overlap, weights, json, png, poses } = args;

    let fov = thermoflow_operators::planning::Fov { h_deg: fov.0, v_deg: fov.1 };
    let given = poses.map(|p| thermoflow::tools::plan::read_poses(&p)).transpose()?;
    let plan =
        thermoflow::tools::plan::make_plan(fov, [rom.0, rom.1], overlap, [weights.0, weights.1], given).map_err(anyhow::Error::msg)?;
    if let Some(png) = png {
        plan.write_png(&png)?;
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&plan)?);
    } else {
        print!("{}", plan.csv());
        eprintln!("{}", plan.summary());
    }
    Ok(())
}
