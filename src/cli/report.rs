//! `thermoflow report`.
use std::path::PathBuf;
use thermoflow::tools::report::{report, Options, DEFAULT_DRAW_POINTS, DEFAULT_MAX_POINTS};

#[derive(clap::Args)]
pub struct Args {
    /// The run's output directory.
    out: PathBuf,
    /// The report's folder (default: OUT/report); an earlier report there is replaced.
    #[arg(long = "out")]
    dir: Option<PathBuf>,
    /// Only this room (repeatable).
    #[arg(long = "room")]
    rooms: Vec<String>,
    /// Points the report holds at most: a uniform subsample of the run's beyond that
    /// (about 30 bytes each on disk).
    #[arg(long, default_value_t = DEFAULT_MAX_POINTS)]
    max_points: u64,
    /// Points the viewer draws when it opens (a slider changes it).
    #[arg(long, default_value_t = DEFAULT_DRAW_POINTS)]
    draw_points: u64,
    /// Print what was written as JSON.
    #[arg(long)]
    json: bool,
}

pub fn exec(args: Args) -> anyhow::Result<()> {
    let Args { out, dir, rooms, max_points, draw_points, json } = args;
    let dir = dir.unwrap_or_else(|| out.join("report"));
    let quiet = json;
    let progress = |s: &str| {
        if !quiet {
            eprintln!("report: {s}");
        }
    };
    let s = report(&out, &dir, &Options { rooms, max_points, draw_points }, &progress)?;
    for w in &s.warnings {
        eprintln!("warning: {w}");
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&s)?);
    } else {
        println!(
            "wrote {}/index.html: {} rooms, {} of {} points, {} elements, {:.1} MB in {} files",
            s.dir,
            s.rooms,
            s.points_in_report,
            s.points_total,
            s.elements,
            s.bytes as f64 / 1e6,
            s.files
        );
    }
    Ok(())
}
