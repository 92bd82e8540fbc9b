//! `thermoflow cluster`.
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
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
}

pub fn exec(args: Args) -> anyhow::Result<()> {
    let Args { input, radius, min_points, chunk } = args;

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
    Ok(())
}
