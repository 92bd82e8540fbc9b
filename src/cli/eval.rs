//! `thermoflow eval`.
use anyhow::Context;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// The run's output directory.
    #[arg(long)]
    out: PathBuf,
    /// The campaign with a ground_truth folder.
    #[arg(long)]
    truth: PathBuf,
    /// Also write the metrics as JSON to this file.
    #[arg(long)]
    json: Option<PathBuf>,
}

pub fn exec(args: Args) -> anyhow::Result<()> {
    let Args { out, truth, json } = args;

    let report = thermoflow::tools::eval::evaluate(&out, &truth)?;
    println!("{}", report.text());
    if let Some(path) = json {
        let body = serde_json::to_vec_pretty(&report)?;
        std::fs::write(&path, body).with_context(|| format!("{}: cannot write", path.display()))?;
    }
    Ok(())
}
