//! `thermoflow thermal`.
use std::path::PathBuf;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Raw → temperature for a JSON batch (see `thermoflow::tools::thermal_tool`); prints JSON.
    Batch(BatchArgs),

    /// Print a FLIR radiometric JPEG's constants and temperature summary.
    Inspect(InspectArgs),
}

/// Runs the subcommand.
pub fn exec(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Batch(a) => batch(a),
        Command::Inspect(a) => inspect(a),
    }
}

#[derive(clap::Args)]
pub struct BatchArgs {
    /// The batch file.
    input: PathBuf,
}

pub fn batch(args: BatchArgs) -> anyhow::Result<()> {
    let BatchArgs { input } = args;

    let t = super::thermal_tool::batch(&input)?;
    println!("{}", serde_json::to_string(&serde_json::json!({ "temperature_c": t }))?);
    Ok(())
}

#[derive(clap::Args)]
pub struct InspectArgs {
    /// The FLIR JPEG.
    file: PathBuf,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

pub fn inspect(args: InspectArgs) -> anyhow::Result<()> {
    let InspectArgs { file, json } = args;

    let r = thermoflow::input::flir::inspect(&file)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        let c = &r.constants;
        println!("{}: {} {}×{} raw ({})", r.file, c.model, r.width, r.height, r.raw_container);
        let k = &c.radiometric;
        println!("  Planck R1 {} R2 {} B {} F {} O {}", k.planck_r1, k.planck_r2, k.planck_b, k.planck_f, k.planck_o);
        println!("  atmosphere α1 {} α2 {} β1 {} β2 {} X {}", k.atm_alpha1, k.atm_alpha2, k.atm_beta1, k.atm_beta2, k.atm_x);
        println!(
            "  scene ε {} distance {} m reflected {:.3} °C atmosphere {:.3} °C RH {:.3} window {:.3} °C τ {}",
            c.emissivity,
            c.object_distance_m,
            c.reflected_temp_c,
            c.atmosphere_temp_c,
            c.relative_humidity,
            c.ir_window_temp_c,
            c.ir_window_transmission
        );
        println!("  raw {} … {} (mean {:.1})", r.raw_min, r.raw_max, r.raw_mean);
        println!("  temperature {:.4} … {:.4} °C (mean {:.4}), {} undefined", r.t_min_c, r.t_max_c, r.t_mean_c, r.n_undefined);
    }
    Ok(())
}
