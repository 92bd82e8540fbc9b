//! `thermoflow colmap`.
use std::path::PathBuf;
use thermoflow::input::colmap::read_model;

#[derive(clap::Args)]
pub struct AlignArgs {
    /// The model's folder.
    model: PathBuf,
    /// CSV `name,model_x,model_y,model_z,site_x,site_y,site_z`: at least 3 points, not on
    /// one line, in the model's frame and in the site frame (metres).
    #[arg(long)]
    control: PathBuf,
    /// Where the aligned model goes (cameras.txt, images.txt, points3D.txt); must differ
    /// from MODEL.
    #[arg(long)]
    out: PathBuf,
    /// Print the fit as JSON.
    #[arg(long)]
    json: bool,
}

pub fn align(args: AlignArgs) -> anyhow::Result<()> {
    let AlignArgs { model, control, out, json } = args;
    if out.canonicalize().ok().is_some_and(|o| model.canonicalize().ok() == Some(o)) {
        return Err(crate::cli::Usage("--out must be another folder than the model's".into()).into());
    }
    let m = read_model(&model)?;
    let fit = thermoflow::tools::colmap::fit(&control)?;
    thermoflow::tools::colmap::write_text(&thermoflow::tools::colmap::transform(&m, &fit), &out)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&fit)?);
    } else {
        print!("{}", fit.text());
        println!("wrote {} ({} images, {} points)", out.display(), m.images.len(), m.points.len());
    }
    Ok(())
}

#[derive(clap::Subcommand)]
pub enum Command {
    /// A COLMAP sparse model (text or binary): its cameras, images with their poses
    /// (cam_from_world, COLMAP's convention, and the camera centre in the model's frame),
    /// points and tracks, as thermoflow reads them.
    Inspect(InspectArgs),

    /// Brings a model to metres and to a site or room frame: a similarity (scale, rotation,
    /// translation) fitted to control points by absolute orientation (Umeyama), residuals
    /// printed, the transformed model written as COLMAP text files.
    Align(AlignArgs),
}

/// Runs the subcommand.
pub fn exec(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Inspect(a) => inspect(a),
        Command::Align(a) => align(a),
    }
}

#[derive(clap::Args)]
pub struct InspectArgs {
    /// The model's folder (cameras, images, points3D as .txt or .bin).
    model: PathBuf,
    /// Print everything as JSON (cameras, every image's pose, point count).
    #[arg(long)]
    json: bool,
}

pub fn inspect(args: InspectArgs) -> anyhow::Result<()> {
    let InspectArgs { model, json } = args;
    let m = read_model(&model)?;
    let observations: usize = m.points.iter().map(|p| p.track.len()).sum();
    let keypoints: usize = m.images.values().map(|i| i.points2d.len()).sum();
    if json {
        let images: Vec<_> = m
            .images
            .values()
            .map(|i| {
                serde_json::json!({
                    "id": i.id, "name": i.name, "camera_id": i.camera_id, "q_wxyz": i.q_wxyz, "t": i.t,
                    "centre": i.centre(), "keypoints": i.points2d.len(),
                })
            })
            .collect();
        let v = serde_json::json!({
            "dir": m.dir, "encoding": m.encoding, "cameras": m.cameras.values().collect::<Vec<_>>(), "images": images,
            "points": m.points.len(), "observations": observations, "keypoints": keypoints,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!(
        "{} ({:?}): {} cameras, {} images, {} points, {} observations",
        m.dir.display(),
        m.encoding,
        m.cameras.len(),
        m.images.len(),
        m.points.len(),
        observations
    );
    for c in m.cameras.values() {
        println!(
            "  camera {}: {} {}×{} [{}]",
            c.id,
            c.model,
            c.width,
            c.height,
            c.params.iter().map(|p| format!("{p}")).collect::<Vec<_>>().join(", ")
        );
    }
    for i in m.images.values() {
        let c = i.centre();
        println!(
            "  image {} {}: camera {}, centre ({:.4}, {:.4}, {:.4}), {} keypoints",
            i.id,
            i.name,
            i.camera_id,
            c[0],
            c[1],
            c[2],
            i.points2d.len()
        );
    }
    Ok(())
}
