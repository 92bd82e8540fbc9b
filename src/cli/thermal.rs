//! `thermoflow thermal`.
use std::path::PathBuf;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Raw counts → temperatures for a JSON batch; prints `{"temperature_c": [°C or null, …]}`.
    ///
    /// The batch: `{"constants": {"planck_r1", "planck_r2", "planck_b", "planck_f",
    /// "planck_o", "atm_alpha1", "atm_alpha2", "atm_beta1", "atm_beta2", "atm_x"}, "model":
    /// "two-path" | "single-path", "cases": [{"raw", "emissivity", "distance_m",
    /// "reflected_c", "atmosphere_c", "relative_humidity" (fraction), "ir_window_c"?,
    /// "ir_window_transmission"?}]}`.
    Batch(BatchArgs),

    /// A FLIR radiometric JPEG: its embedded constants, temperature summary (with the
    /// camera's settings), chosen pixels, and optionally the temperature image as TIFF or CSV.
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
    /// The FLIR radiometric JPEG.
    file: PathBuf,
    /// Also print the raw count and temperature of this pixel, COLUMN,ROW (repeatable).
    #[arg(long = "pixel", value_parser = parse_pixel)]
    pixels: Vec<(u32, u32)>,
    /// Write the temperature image (°C, the camera's embedded settings) as a 32-bit float
    /// TIFF, NaN where undefined.
    #[arg(long)]
    tiff: Option<PathBuf>,
    /// Write the temperature image as a CSV matrix (°C, 3 decimals, empty where undefined).
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

fn parse_pixel(s: &str) -> Result<(u32, u32), String> {
    let (u, v) = s.split_once(',').ok_or_else(|| format!("{s}: expected COLUMN,ROW, e.g. 160,120"))?;
    let p = |x: &str| x.trim().parse::<u32>().map_err(|_| format!("{s}: '{x}' is not a pixel index"));
    Ok((p(u)?, p(v)?))
}

/// A value the camera stored as a 32-bit float, printed at that precision (0.85, not
/// 0.8500000238418579); others as they are.
fn stored(v: f64) -> String {
    if (v as f32) as f64 == v {
        format!("{}", v as f32)
    } else {
        format!("{v}")
    }
}

fn inspect(args: InspectArgs) -> anyhow::Result<()> {
    let InspectArgs { file, pixels, tiff, csv, json } = args;
    let (r, image) = thermoflow::input::flir::inspect(&file, &pixels)?;
    if let Some(path) = &tiff {
        thermoflow::tools::thermal::write_tiff(path, &image)?;
    }
    if let Some(path) = &csv {
        thermoflow::tools::thermal::write_csv(path, &image)?;
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        let c = &r.constants;
        println!("{}: {} {}×{} raw ({})", r.file, c.model, r.width, r.height, r.raw_container);
        let k = &c.radiometric;
        let s = stored;
        println!("  Planck R1 {} R2 {} B {} F {} O {}", s(k.planck_r1), s(k.planck_r2), s(k.planck_b), s(k.planck_f), s(k.planck_o));
        println!("  atmosphere α1 {} α2 {} β1 {} β2 {} X {}", s(k.atm_alpha1), s(k.atm_alpha2), s(k.atm_beta1), s(k.atm_beta2), s(k.atm_x));
        println!(
            "  scene ε {} distance {} m reflected {:.2} °C atmosphere {:.2} °C RH {:.1} % window {:.2} °C τ {}",
            s(c.emissivity),
            s(c.object_distance_m),
            c.reflected_temp_c,
            c.atmosphere_temp_c,
            c.relative_humidity * 100.0,
            c.ir_window_temp_c,
            s(c.ir_window_transmission)
        );
        println!("  raw {} … {} (mean {:.1})", r.raw_min, r.raw_max, r.raw_mean);
        println!(
            "  temperature {:.3} … {:.3} °C (mean {:.3}, median {:.3}), {} undefined",
            r.t_min_c, r.t_max_c, r.t_mean_c, r.t_median_c, r.n_undefined
        );
        for p in &r.pixels {
            let t = p.temperature_c.map_or_else(|| "undefined".to_string(), |t| format!("{t:.3} °C"));
            println!("  pixel {},{}: raw {} → {t}", p.u, p.v, p.raw);
        }
    }
    for (what, path) in [("TIFF", &tiff), ("CSV", &csv)] {
        if let Some(path) = path {
            eprintln!("wrote the temperature image ({what}) to {}", path.display());
        }
    }
    Ok(())
}
