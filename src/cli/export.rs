//! `thermoflow export`.
use std::path::PathBuf;
use thermoflow::tools::export::{export, Format, Selection};

#[derive(clap::Args)]
pub struct Args {
    /// The run's output directory.
    out: PathBuf,
    /// ply (binary, named properties), las (LAS 1.4, point format 7, extra bytes), laz
    /// (the same, compressed), e57 (one cloud per scan with its pose, extension fields) or
    /// ifc (IFC4: the elements, each as the entity of its class, with its box and a
    /// property set).
    #[arg(long)]
    format: Format,
    /// The file to write.
    #[arg(long)]
    output: PathBuf,
    /// Only this room (repeatable; coordinates are in each room's own frame).
    #[arg(long = "room")]
    rooms: Vec<String>,
    /// Only this scan (repeatable).
    #[arg(long = "scan")]
    scans: Vec<String>,
    /// Only the points the thermal camera sees.
    #[arg(long)]
    visible_only: bool,
    /// PLY: `scalar_temperature_c` etc., the names CloudCompare loads as scalar fields
    /// without asking (it shows them without the prefix).
    #[arg(long)]
    cloudcompare_names: bool,
    /// Print what was written as JSON.
    #[arg(long)]
    json: bool,
}

pub fn exec(args: Args) -> anyhow::Result<()> {
    let Args { out, format, output, rooms, scans, visible_only, cloudcompare_names, json } = args;
    let sel = Selection { rooms, scans, tir_visible_only: visible_only, cloudcompare_names };
    let bar = indicatif::ProgressBar::new(0).with_style(
        indicatif::ProgressStyle::with_template("exporting {bar:30} {pos}/{len} scans")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let progress = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    if format == Format::Ifc {
        if !sel.scans.is_empty() || visible_only {
            return Err(crate::cli::Usage("--format ifc writes the elements of whole rooms: no --scan or --visible-only".into()).into());
        }
        let report = thermoflow::output::read::run_json(&out)?;
        let campaign = report["campaign_name"].as_str().unwrap_or("").to_string();
        let e = thermoflow::tools::ifc::export_ifc(&out, &output, &sel.rooms, &campaign)?;
        if json {
            println!("{}", serde_json::to_string_pretty(&e)?);
        } else {
            let classes: Vec<String> = e.classes.iter().map(|(c, n)| format!("{n} {c}")).collect();
            println!("wrote {}: {} elements in {} spaces ({})", e.file, e.elements, e.spaces, classes.join(", "));
        }
        return Ok(());
    }
    let e = export(&out, format, &output, &sel, &progress)?;
    bar.finish_and_clear();
    if json {
        println!("{}", serde_json::to_string_pretty(&e)?);
    } else {
        println!("wrote {}: {} points from {} scans", e.file, e.points, e.scans);
    }
    Ok(())
}
