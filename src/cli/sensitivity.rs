//! `thermoflow sensitivity`.
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Output directory.
    #[arg(long, default_value = "sensitivity")]
    out: PathBuf,
    /// Take Planck and atmospheric constants from this calibration.toml (default: the
    /// FLIR constants of the tri-modal scanning paper, as in docs/campaign-format.md).
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// Object temperature at the base setting, °C.
    #[arg(long, default_value_t = 30.0)]
    object_temp_c: f64,
}

pub fn exec(args: Args) -> anyhow::Result<()> {
    let Args { out, calibration, object_temp_c } = args;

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
    Ok(())
}
