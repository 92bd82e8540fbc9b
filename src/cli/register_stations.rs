//! `thermoflow register-stations`.
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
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
}

pub fn exec(args: Args) -> anyhow::Result<()> {
    let Args { campaign, room, control, with_scale, write, json } = args;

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
    Ok(())
}
