//! `thermoflow import`.
use std::path::PathBuf;
use thermoflow::tools::import::{import_e57, ImportOptions};

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    format: Source,
}

#[derive(clap::Subcommand)]
enum Source {
    /// An E57 file (ASTM E2807): each point cloud a scan placed by its pose, each cloud's
    /// pinhole image its RGB view with the camera it was taken with.
    E57(E57Args),
    /// An image-based capture: a COLMAP reconstruction of the digital photos, the thermal
    /// images paired with them and the pair's calibration, as a new room (each view a scan).
    Colmap(ColmapArgs),
}

#[derive(clap::Args)]
struct ColmapArgs {
    /// The capture folder: sparse/ (or sparse/0/) with the COLMAP model, images/, thermal/,
    /// calibration.toml, and optionally control.csv, fused.ply (+ fused.ply.vis), room.toml;
    /// each can be given elsewhere with the options below.
    capture: PathBuf,
    /// The campaign to add the room to (created when it does not exist).
    #[arg(long)]
    campaign: PathBuf,
    /// The room to create.
    #[arg(long)]
    room: String,
    /// The COLMAP sparse model folder (text or binary).
    #[arg(long)]
    model: Option<PathBuf>,
    /// The digital images.
    #[arg(long)]
    images: Option<PathBuf>,
    /// The thermal images (paired by file stem unless --pairs).
    #[arg(long)]
    thermal: Option<PathBuf>,
    /// CSV `image,thermal` of file names, for pairs whose names differ.
    #[arg(long, conflicts_with = "pair_by")]
    pairs: Option<PathBuf>,
    /// How photos find their thermal images: "name" (the same file stem) or "time" (the
    /// thermal image taken nearest to the photo, by their EXIF capture times, one to one).
    #[arg(long, default_value = "name", value_parser = ["name", "time"])]
    pair_by: String,
    /// --pair-by time: the largest difference of a pair's capture times, seconds.
    #[arg(long, default_value_t = thermoflow::tools::import_colmap::DEFAULT_MAX_PAIR_DT_S)]
    max_pair_dt_s: f64,
    /// --pair-by time: the thermal camera's clock minus the digital camera's, seconds.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    thermal_clock_offset_s: f64,
    /// calibration.toml of the pair: [cameras.tir] relative to the digital camera, radiometry.
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// Control points `name,model_x,model_y,model_z,site_x,site_y,site_z`.
    #[arg(long)]
    control: Option<PathBuf>,
    /// Ignore the capture's control.csv (the tables stay in COLMAP's scale, and say so).
    #[arg(long, conflicts_with = "control")]
    no_control: bool,
    /// Dense points (COLMAP's fused.ply; its .vis beside it gives each point's views).
    #[arg(long)]
    dense: Option<PathBuf>,
    /// Use the sparse model's points even where a fused.ply is there.
    #[arg(long, conflicts_with = "dense")]
    sparse: bool,
    /// Print what was written as JSON.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct E57Args {
    /// The E57 file.
    file: PathBuf,
    /// The campaign directory to create (new, or empty).
    #[arg(long)]
    out: PathBuf,
    /// The room for clouds whose names are not ROOM/SCAN (default "imported"); given, every
    /// cloud goes to it.
    #[arg(long)]
    room: Option<String>,
    /// A calibration.toml for the rig and the thermal camera (an E57 file holds neither);
    /// its [cameras.rgb] is replaced by the camera of the file's pinhole images, if any.
    #[arg(long)]
    calibration: PathBuf,
    /// Print what was written as JSON.
    #[arg(long)]
    json: bool,
}

pub fn exec(args: Args) -> anyhow::Result<()> {
    let a = match args.format {
        Source::E57(a) => a,
        Source::Colmap(c) => return exec_colmap(c),
    };
    let bar = indicatif::ProgressBar::new(0).with_style(
        indicatif::ProgressStyle::with_template("importing {bar:30} {pos}/{len} point clouds")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let progress = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let opts = ImportOptions { file: &a.file, out: &a.out, room: a.room.as_deref(), calibration: &a.calibration };
    let r = import_e57(&opts, &progress)?;
    bar.finish_and_clear();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(());
    }
    let rgb = r.scans.iter().filter(|s| s.rgb.is_some()).count();
    println!(
        "wrote {}: {} scans, {} points ({:.1} M points/s), {} with an RGB view",
        r.out.display(),
        r.scans.len(),
        r.points,
        r.points as f64 / r.seconds.max(1e-9) / 1e6,
        rgb
    );
    for s in &r.skipped_images {
        println!("left out: {s}");
    }
    Ok(())
}

/// The capture's file or folder `name`, when it is there.
fn in_capture(capture: &std::path::Path, names: &[&str]) -> Option<PathBuf> {
    names.iter().map(|n| capture.join(n)).find(|p| p.exists())
}

fn exec_colmap(a: ColmapArgs) -> anyhow::Result<()> {
    use thermoflow::tools::import_colmap::{import_colmap, ColmapImport, Pairing, TimePairing};
    let c = &a.capture;
    let need = |given: &Option<PathBuf>, names: &[&str], what: &str| -> anyhow::Result<PathBuf> {
        given
            .clone()
            .or_else(|| in_capture(c, names))
            .ok_or_else(|| anyhow::anyhow!("{}: no {what} (looked for {}; or give it with an option)", c.display(), names.join(", ")))
    };
    let model = match &a.model {
        Some(m) => m.clone(),
        None => ["sparse/0", "sparse", "."]
            .iter()
            .map(|n| c.join(n))
            .find(|p| p.join("cameras.txt").is_file() || p.join("cameras.bin").is_file())
            .ok_or_else(|| {
                anyhow::anyhow!("{}: no COLMAP model in sparse/0, sparse or the folder itself (or give --model)", c.display())
            })?,
    };
    let images = need(&a.images, &["images"], "digital images folder")?;
    let thermal = need(&a.thermal, &["thermal"], "thermal images folder")?;
    let calibration = need(&a.calibration, &["calibration.toml"], "pair calibration")?;
    let control = if a.no_control { None } else { a.control.clone().or_else(|| in_capture(c, &["control.csv"])) };
    let dense = if a.sparse { None } else { a.dense.clone().or_else(|| in_capture(c, &["fused.ply", "dense/fused.ply"])) };
    let room_toml = in_capture(c, &["room.toml"]);
    if !(a.max_pair_dt_s.is_finite() && a.max_pair_dt_s >= 0.0 && a.thermal_clock_offset_s.is_finite()) {
        anyhow::bail!("--max-pair-dt-s must be a number ≥ 0 and --thermal-clock-offset-s a number");
    }
    let opts = ColmapImport {
        model: &model,
        images: &images,
        thermal: &thermal,
        pairing: match (&a.pairs, a.pair_by.as_str()) {
            (Some(csv), _) => Pairing::Csv(csv),
            (None, "time") => Pairing::Time(TimePairing { max_dt_s: a.max_pair_dt_s, thermal_clock_offset_s: a.thermal_clock_offset_s }),
            (None, _) => Pairing::Name,
        },
        calibration: &calibration,
        control: control.as_deref(),
        dense: dense.as_deref(),
        room_toml: room_toml.as_deref(),
        campaign: &a.campaign,
        room: &a.room,
    };
    let bar = indicatif::ProgressBar::new(0).with_style(
        indicatif::ProgressStyle::with_template("importing {bar:30} {pos}/{len} views")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let progress = |_: &str, done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let r = import_colmap(&opts, &progress)?;
    bar.finish_and_clear();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(());
    }
    println!(
        "wrote room {} of {}: {} views, {} {} points ({} held by no view, left out), {:.2} s",
        r.room,
        r.campaign.display(),
        r.views.len(),
        r.points,
        if r.dense { "dense" } else { "sparse" },
        r.dropped_points,
        r.seconds
    );
    if let Some(dt) = r.max_pair_dt_s {
        println!("paired by capture time: {} pairs, the largest time difference {dt:.3} s", r.views.len());
    }
    match &r.alignment {
        Some(al) => print!("control points: {}", al.text()),
        None => println!("warning: no control points: the room stays in COLMAP's arbitrary scale and frame (not metres)"),
    }
    for s in &r.skipped {
        println!("left out: {s}");
    }
    Ok(())
}
