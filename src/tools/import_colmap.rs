//! `thermoflow import colmap`: a room of a campaign from an image-based capture — a COLMAP
//! reconstruction of the digital images, the thermal images paired with them, the pair's
//! calibration and optional control points (the workflow of "An automated vision-based method
//! for rapid 3D energy performance modeling of existing buildings using thermal and digital
//! imagery").
//!
//! Every registered image whose photo and thermal partner are there becomes a scan of the
//! room: its "LiDAR" frame is the digital camera's frame, so `pose.toml` holds the image's
//! pose as `[lidar_to_world]` (world = the site frame after control points), `[cameras.rgb]`
//! is COLMAP's camera with identity extrinsics and `[cameras.tir]` the thermal camera relative
//! to the digital one. Each reconstructed point goes to one scan — its reference view: among
//! the views that observed it (the sparse point's track, or `fused.ply.vis` for dense points;
//! every view when neither says) the nearest one whose thermal image holds it, else the
//! nearest whose photo holds it — and is written in that view's frame to its `lidar.ply`.
//! The run then tests every point against the room's surface in every view and fuses the
//! thermal views that see it (pipelines/image-based.toml).
//!
//! Scale: with control points (`name,model_x,…,site_z`) the model is brought to metres and
//! the site frame by a similarity (Umeyama), residuals reported; without, the room is marked
//! `scale = "arbitrary"` in room.toml's `[sfm]` and every run says its tables are not in
//! metres.
use crate::config::campaign::{read_calibration, valid_name, Calibration};
use crate::config::edit::{fmt_matrix, fmt_vec};
use crate::error::{Error, Result};
use crate::input::colmap::{read_model, Image, Model};
use crate::input::points::LidarPoints;
use crate::tools::calibrate::ImportedCamera;
use crate::tools::colmap::{fit, transform, Alignment};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// What to import.
pub struct ColmapImport<'a> {
    /// The sparse model folder (cameras, images, points3D; text or binary).
    pub model: &'a Path,
    /// The folder of the digital images (the names images.txt gives are relative to it).
    pub images: &'a Path,
    /// The folder of the thermal images: `STEM.png`, `.tiff`, `.tif` or a radiometric `.jpg`
    /// for the digital image `STEM.*`, unless `pairs` says otherwise.
    pub thermal: &'a Path,
    /// How photos find their thermal images.
    pub pairing: Pairing<'a>,
    /// calibration.toml of the pair: `[cameras.tir]` relative to the digital camera and its
    /// radiometry; its `[cameras.rgb]` is replaced by COLMAP's camera.
    pub calibration: &'a Path,
    /// Control points (model and site coordinates).
    pub control: Option<&'a Path>,
    /// Dense points (COLMAP's `fused.ply`, model frame) instead of the sparse points; a
    /// `fused.ply.vis` beside it gives each point's views.
    pub dense: Option<&'a Path>,
    /// A room.toml whose `[thermal]` the room takes.
    pub room_toml: Option<&'a Path>,
    /// The campaign: created when it has no campaign.toml, else the room is added (with the
    /// same cameras; a campaign.toml without calibration.toml takes the pair's).
    pub campaign: &'a Path,
    /// The room to create.
    pub room: &'a str,
}

/// How each photo finds its thermal image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pairing<'a> {
    /// The thermal image of the photo's file stem.
    Name,
    /// A CSV `image,thermal` of file names, for pairs whose names differ.
    Csv(&'a Path),
    /// By capture time (EXIF).
    Time(TimePairing),
}

impl Pairing<'_> {
    /// "name", "csv" or "time".
    pub fn name(&self) -> &'static str {
        match self {
            Pairing::Name => "name",
            Pairing::Csv(_) => "csv",
            Pairing::Time(_) => "time",
        }
    }
}

/// Pairing by capture time: each photo with the thermal image taken nearest to it, one to one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimePairing {
    /// Largest difference of the two capture times, seconds.
    pub max_dt_s: f64,
    /// The thermal camera's clock minus the digital camera's, seconds (subtracted from the
    /// thermal images' times first).
    pub thermal_clock_offset_s: f64,
}

/// Default of [`TimePairing::max_dt_s`]: a handheld pair triggered together, with EXIF times
/// to the second on some cameras.
pub const DEFAULT_MAX_PAIR_DT_S: f64 = 1.0;

/// One photo or thermal image with its capture time.
#[derive(Debug, Clone)]
pub struct Timed {
    /// File name (photos: as images.txt gives it; thermal images: in the thermal folder).
    pub name: String,
    /// Seconds (see [`crate::input::capture_time::CaptureTime`]).
    pub seconds: f64,
}

/// Pairs photos with thermal images by time: candidate pairs within `max_dt_s` (after the
/// clock offset), taken closest first (ties by name), each image at most once. Returns photo →
/// (thermal, time difference in seconds: thermal − offset − photo).
pub fn pair_by_time(photos: &[Timed], thermal: &[Timed], p: &TimePairing) -> BTreeMap<String, (String, f64)> {
    let mut candidates: Vec<(f64, usize, usize)> = Vec::new();
    for (i, a) in photos.iter().enumerate() {
        for (j, b) in thermal.iter().enumerate() {
            let dt = b.seconds - p.thermal_clock_offset_s - a.seconds;
            if dt.abs() <= p.max_dt_s {
                candidates.push((dt, i, j));
            }
        }
    }
    candidates.sort_by(|x, y| {
        x.0.abs()
            .total_cmp(&y.0.abs())
            .then_with(|| photos[x.1].name.cmp(&photos[y.1].name))
            .then_with(|| thermal[x.2].name.cmp(&thermal[y.2].name))
    });
    let (mut used_a, mut used_b) = (vec![false; photos.len()], vec![false; thermal.len()]);
    let mut out = BTreeMap::new();
    for (dt, i, j) in candidates {
        if !used_a[i] && !used_b[j] {
            (used_a[i], used_b[j]) = (true, true);
            out.insert(photos[i].name.clone(), (thermal[j].name.clone(), dt));
        }
    }
    out
}

/// The thermal clock's offset from the photos' that pairs the most images: the median of the
/// densest window of `2 · max_dt_s` among all time differences (thermal − photo); photos are
/// thinned evenly to keep the differences under 4 million.
pub fn clock_offset(photos: &[Timed], thermal: &[Timed], max_dt_s: f64) -> f64 {
    let step = (photos.len() * thermal.len()).div_ceil(4_000_000).max(1);
    let mut d: Vec<f64> = photos.iter().step_by(step).flat_map(|a| thermal.iter().map(move |b| b.seconds - a.seconds)).collect();
    if d.is_empty() {
        return 0.0;
    }
    d.sort_by(f64::total_cmp);
    let (mut best, mut lo) = ((0usize, 0usize), 0usize);
    for hi in 0..d.len() {
        while d[hi] - d[lo] > 2.0 * max_dt_s {
            lo += 1;
        }
        if hi - lo > best.1 - best.0 {
            best = (lo, hi);
        }
    }
    d[(best.0 + best.1) / 2]
}

/// Thermal image file extensions the import reads.
const THERMAL_EXTENSIONS: [&str; 4] = ["png", "tiff", "tif", "jpg"];

/// The time pairing of a capture: the pairs, and per photo left unpaired its reason; the
/// thermal images that have no capture time or pair with no photo are reasons too.
fn time_pairs(opts: &ColmapImport, model: &Model, camera_id: u32, p: &TimePairing) -> Result<(BTreeMap<String, String>, Vec<String>, f64)> {
    use crate::input::capture_time::capture_time;
    let mut notes = Vec::new();
    let mut photos = Vec::new();
    for im in model.images.values().filter(|im| im.camera_id == camera_id) {
        let path = opts.images.join(&im.name);
        match capture_time(&path) {
            Ok(Some(t)) => photos.push(Timed { name: im.name.clone(), seconds: t.seconds }),
            // A missing or unreadable photo is reported by the import itself.
            Ok(None) if path.is_file() => notes.push(format!("image {} ({}): no capture time in its EXIF", im.id, im.name)),
            _ => {}
        }
    }
    let entries = std::fs::read_dir(opts.thermal).map_err(|e| Error::input(opts.thermal, e))?;
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.extension().is_some_and(|e| THERMAL_EXTENSIONS.iter().any(|x| e.eq_ignore_ascii_case(x))))
        .collect();
    files.sort();
    let mut thermal = Vec::new();
    for f in &files {
        let name = f.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        match capture_time(f) {
            Ok(Some(t)) => thermal.push(Timed { name, seconds: t.seconds }),
            Ok(None) => notes.push(format!("thermal image {}: no capture time in its EXIF, not paired", f.display())),
            Err(e) => notes.push(format!("thermal image {}: {e}, not paired", f.display())),
        }
    }
    if photos.is_empty() || thermal.is_empty() {
        let what = if photos.is_empty() { opts.images } else { opts.thermal };
        return Err(Error::input(what, "--pair-by time: no image here has a capture time (EXIF DateTimeOriginal)"));
    }
    let pairs = pair_by_time(&photos, &thermal, p);
    if pairs.is_empty() {
        // Most likely the two clocks differ: say by how much.
        let offset = clock_offset(&photos, &thermal, p.max_dt_s);
        return Err(Error::input(
            opts.thermal,
            format!(
                "--pair-by time: no thermal image taken within {} s of any photo (clock offset {} s); the thermal images' clock reads {offset:+.3} s from the photos' (the most common time difference): try --thermal-clock-offset-s {offset:.3}",
                p.max_dt_s, p.thermal_clock_offset_s
            ),
        ));
    }
    let worst = pairs.values().map(|(_, dt)| dt.abs()).fold(0.0, f64::max);
    for a in photos.iter().filter(|a| !pairs.contains_key(&a.name)) {
        notes.push(format!("image {}: no thermal image taken within {} s of it", a.name, p.max_dt_s));
    }
    let paired: std::collections::BTreeSet<&str> = pairs.values().map(|(t, _)| t.as_str()).collect();
    for b in thermal.iter().filter(|b| !paired.contains(b.name.as_str())) {
        notes.push(format!("thermal image {}: no photo taken within {} s of it", b.name, p.max_dt_s));
    }
    Ok((pairs.into_iter().map(|(a, (b, _))| (a, b)).collect(), notes, worst))
}

/// One imported view.
#[derive(Debug, Clone, Serialize)]
pub struct ImportedView {
    /// Scan name.
    pub scan: String,
    /// COLMAP image id.
    pub image_id: u32,
    /// The digital image's file name.
    pub image: String,
    /// The thermal image's file name.
    pub thermal: String,
    /// Points it is the reference view of.
    pub points: usize,
}

/// What the import did.
#[derive(Debug, Clone, Serialize)]
pub struct ColmapImportReport {
    /// The campaign.
    pub campaign: PathBuf,
    /// The room written.
    pub room: String,
    /// "metric" (control points) or "arbitrary".
    pub scale: &'static str,
    /// The fit to the control points.
    pub alignment: Option<Alignment>,
    /// Views written.
    pub views: Vec<ImportedView>,
    /// Images left out, each with its reason.
    pub skipped: Vec<String>,
    /// How photos found their thermal images: "name", "csv" or "time".
    pub paired_by: &'static str,
    /// With "time": the largest capture-time difference of a pair, seconds.
    pub max_pair_dt_s: Option<f64>,
    /// Points written.
    pub points: usize,
    /// Points no imported view holds (left out).
    pub dropped_points: usize,
    /// Whether the points are the dense ones.
    pub dense: bool,
    /// Seconds.
    pub seconds: f64,
    /// Per scan, the index (in the model's or fused.ply's order) of each of its rows.
    #[serde(skip)]
    pub assignment: Vec<(String, Vec<u32>)>,
}

/// The part of a file name a scan may be named after.
fn scan_name(image: &str, taken: &std::collections::BTreeSet<String>) -> String {
    let stem = Path::new(image).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let mut s: String = stem.chars().map(|c| if c.is_ascii_alphanumeric() || "._-".contains(c) { c } else { '_' }).collect();
    if !s.starts_with(|c: char| c.is_ascii_alphabetic()) {
        s = format!("v{s}");
    }
    s.truncate(60);
    let mut name = s.clone();
    let mut k = 2;
    while taken.contains(&name) || !valid_name(&name) {
        name = format!("{s}_{k}");
        k += 1;
    }
    name
}

/// Reads `fused.ply.vis`: a u64 count, then per point a u32 count and that many u32 image
/// indices (the model's images in id order, from 0).
fn read_vis(path: &Path, n_points: usize) -> Result<Vec<Vec<u32>>> {
    let data = std::fs::read(path).map_err(|e| Error::input(path, e))?;
    let bad = |what: String| Error::input(path, what);
    let mut pos = 0usize;
    let mut take = |k: usize| -> Result<&[u8]> {
        let s = data.get(pos..pos + k).ok_or_else(|| Error::input(path, format!("truncated at byte {pos}")))?;
        pos += k;
        Ok(s)
    };
    let n = u64::from_le_bytes(take(8)?.try_into().expect("8 bytes")) as usize;
    if n != n_points {
        return Err(bad(format!("holds {n} points, the dense cloud {n_points}")));
    }
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let k = u32::from_le_bytes(take(4)?.try_into().expect("4 bytes")) as usize;
        let raw = take(4 * k)?;
        out.push(raw.chunks_exact(4).map(|c| u32::from_le_bytes(c.try_into().expect("4 bytes"))).collect());
    }
    Ok(out)
}

/// The pairing CSV: `image,thermal` file names, a header line first.
fn read_pairs_csv(path: &Path) -> Result<BTreeMap<String, String>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::input(path, e))?;
    let mut out = BTreeMap::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let Some((a, b)) = line.split_once(',') else {
            return Err(Error::input(path, format!("line {}: expected image,thermal", i + 1)));
        };
        out.insert(a.trim().to_string(), b.trim().to_string());
    }
    Ok(out)
}

fn image_size(path: &Path) -> std::result::Result<(u32, u32), String> {
    image::ImageReader::open(path)
        .and_then(|r| r.with_guessed_format())
        .map_err(|e| e.to_string())
        .and_then(|r| r.into_dimensions().map_err(|e| e.to_string()))
}

/// A view with its poses in the (aligned) world frame.
struct View {
    scan: String,
    image: Image,
    photo: PathBuf,
    thermal: PathBuf,
    /// `X_C = R·X_W + t` of the digital camera.
    cam_from_world: ([[f64; 3]; 3], [f64; 3]),
}

fn apply(rt: &([[f64; 3]; 3], [f64; 3]), p: [f64; 3]) -> [f64; 3] {
    thermoflow_operators::frames::apply_parts(&rt.0, &rt.1, p)
}

fn norm(p: [f64; 3]) -> f64 {
    (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt()
}

/// The campaign's calibration text: the pair's, with `[cameras.rgb]` set to the model's
/// camera at the identity (the digital camera frame is each scan's frame).
fn calibration_text(pair: &Path, camera: &ImportedCamera, staging: &Path) -> Result<Calibration> {
    let text = std::fs::read_to_string(pair).map_err(|e| Error::input(pair, e))?;
    read_calibration(pair)?;
    let cal = staging.join("calibration.toml");
    std::fs::write(&cal, &text).map_err(|e| Error::output(&cal, e))?;
    camera.write(&cal, crate::config::params::CameraName::Rgb)?;
    crate::output::sink::rewrite_calibration(
        &cal,
        "cameras.rgb",
        &[("rotation", fmt_matrix(&[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])), ("translation", fmt_vec(&[0.0; 3]))],
    )?;
    read_calibration(&cal)
}

/// Imports a capture as a room (module doc).
pub fn import_colmap(opts: &ColmapImport, progress: &dyn Fn(&str, usize, usize)) -> Result<ColmapImportReport> {
    let t0 = std::time::Instant::now();
    if !valid_name(opts.room) {
        return Err(Error::input(opts.campaign, format!("--room '{}' is not a valid name (^[A-Za-z][A-Za-z0-9._-]{{0,63}}$)", opts.room)));
    }
    let room_dir = opts.campaign.join("rooms").join(opts.room);
    if room_dir.exists() {
        return Err(Error::output(&room_dir, "exists: import adds a new room"));
    }
    let model = read_model(opts.model)?;
    let model_file = model.dir.join(match model.encoding {
        crate::input::colmap::Encoding::Binary => "cameras.bin",
        crate::input::colmap::Encoding::Text => "cameras.txt",
    });
    if model.images.is_empty() {
        return Err(Error::input(opts.model, "the model has no registered image"));
    }
    let alignment = opts.control.map(fit).transpose()?;
    let model: Model = match &alignment {
        Some(a) => transform(&model, a),
        None => model,
    };
    // The digital camera: the one most images use (a campaign has one RGB camera).
    let mut uses: BTreeMap<u32, usize> = BTreeMap::new();
    for im in model.images.values() {
        *uses.entry(im.camera_id).or_default() += 1;
    }
    let (&camera_id, _) = uses.iter().max_by_key(|(id, n)| (**n, std::cmp::Reverse(**id))).expect("at least one image");
    let camera = ImportedCamera::from_colmap(&model.cameras[&camera_id], &model_file)?;
    let (pairs, pair_notes, max_pair_dt_s) = match &opts.pairing {
        Pairing::Time(p) => {
            let (pairs, notes, worst) = time_pairs(opts, &model, camera_id, p)?;
            (Some(pairs), notes, Some(worst))
        }
        Pairing::Csv(csv) => (Some(read_pairs_csv(csv)?), Vec::new(), None),
        Pairing::Name => (None, Vec::new(), None),
    };

    // Staging: beside the campaign when it is new, inside it when a room is added.
    let new_campaign = !opts.campaign.join("campaign.toml").is_file();
    let staging = if new_campaign {
        if opts.campaign.exists() && std::fs::read_dir(opts.campaign).map(|mut d| d.next().is_some()).unwrap_or(true) {
            return Err(Error::output(opts.campaign, "exists, is not empty and holds no campaign.toml"));
        }
        let parent = opts.campaign.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
        std::fs::create_dir_all(parent).map_err(|e| Error::output(parent, e))?;
        let stem = opts.campaign.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "campaign".into());
        parent.join(format!(".{stem}.import-{}", std::process::id()))
    } else {
        opts.campaign.join(format!(".import-{}-{}", opts.room, std::process::id()))
    };
    let _ = std::fs::remove_dir_all(&staging);
    std::fs::create_dir_all(&staging).map_err(|e| Error::output(&staging, e))?;
    let result = write_room(opts, &model, &camera, camera_id, pairs.as_ref(), &staging, new_campaign, alignment.clone(), progress);
    let report = match result {
        Ok(r) => r,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&staging);
            return Err(e);
        }
    };
    let finish = || -> Result<()> {
        if new_campaign {
            if opts.campaign.exists() {
                std::fs::remove_dir(opts.campaign).map_err(|e| Error::output(opts.campaign, e))?;
            }
            std::fs::rename(&staging, opts.campaign).map_err(|e| Error::output(opts.campaign, e))
        } else {
            std::fs::create_dir_all(opts.campaign.join("rooms")).map_err(|e| Error::output(opts.campaign, e))?;
            std::fs::rename(staging.join("rooms").join(opts.room), &room_dir).map_err(|e| Error::output(&room_dir, e))?;
            // A campaign.toml written by hand and no calibration yet: the pair's becomes it.
            let cal = opts.campaign.join("calibration.toml");
            if !cal.exists() {
                std::fs::rename(staging.join("calibration.toml"), &cal).map_err(|e| Error::output(&cal, e))?;
            }
            std::fs::remove_dir_all(&staging).map_err(|e| Error::output(&staging, e))
        }
    };
    if let Err(e) = finish() {
        let _ = std::fs::remove_dir_all(&staging);
        return Err(e);
    }
    let skipped = pair_notes.into_iter().chain(report.skipped).collect();
    Ok(ColmapImportReport {
        seconds: t0.elapsed().as_secs_f64(),
        campaign: opts.campaign.to_path_buf(),
        skipped,
        paired_by: opts.pairing.name(),
        max_pair_dt_s,
        ..report
    })
}

#[allow(clippy::too_many_arguments)]
fn write_room(
    opts: &ColmapImport,
    model: &Model,
    camera: &ImportedCamera,
    camera_id: u32,
    pairs: Option<&BTreeMap<String, String>>,
    staging: &Path,
    new_campaign: bool,
    alignment: Option<Alignment>,
    progress: &dyn Fn(&str, usize, usize),
) -> Result<ColmapImportReport> {
    let cal = calibration_text(opts.calibration, camera, staging)?;
    let existing = opts.campaign.join("calibration.toml");
    if !new_campaign && existing.is_file() {
        let theirs = read_calibration(&existing)?;
        if format!("{:?}", theirs.rgb) != format!("{:?}", cal.rgb) || format!("{:?}", theirs.tir) != format!("{:?}", cal.tir) {
            return Err(Error::input(
                &existing,
                format!(
                    "its cameras differ from this capture's ({} with COLMAP's camera {camera_id}): a campaign has one camera pair, so reconstruct every room with the same fixed intrinsics",
                    opts.calibration.display()
                ),
            ));
        }
        let _ = std::fs::remove_file(staging.join("calibration.toml"));
    } else if new_campaign {
        let name = opts.campaign.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "imported".into());
        let text = format!("# image-based campaign written by thermoflow import colmap\nname = {name:?}\nformat_version = 1\n");
        std::fs::write(staging.join("campaign.toml"), text).map_err(|e| Error::output(staging, e))?;
    }
    // Views: every image with its photo and thermal partner, in image id order.
    let mut skipped = Vec::new();
    let mut views: Vec<View> = Vec::new();
    let mut taken = std::collections::BTreeSet::new();
    let tir = &cal.tir.camera.intrinsics;
    for im in model.images.values() {
        let label = format!("image {} ({})", im.id, im.name);
        if im.camera_id != camera_id {
            skipped.push(format!("{label}: taken with camera {}, not the campaign's digital camera {camera_id}", im.camera_id));
            continue;
        }
        let photo = opts.images.join(&im.name);
        match image_size(&photo) {
            Err(e) => {
                skipped.push(format!("{label}: {}: {e}", photo.display()));
                continue;
            }
            Ok(s) if s != (camera.width, camera.height) => {
                skipped.push(format!("{label}: {} is {}×{}, its camera {}×{}", photo.display(), s.0, s.1, camera.width, camera.height));
                continue;
            }
            Ok(_) => {}
        }
        let stem = Path::new(&im.name).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        let thermal = match pairs {
            Some(p) => p.get(&im.name).map(|t| opts.thermal.join(t)).filter(|t| t.is_file()),
            None => THERMAL_EXTENSIONS.iter().map(|e| opts.thermal.join(format!("{stem}.{e}"))).find(|p| p.is_file()),
        };
        let Some(thermal) = thermal else {
            // Pairing by time has said why already.
            if !matches!(opts.pairing, Pairing::Time(_)) {
                skipped.push(format!("{label}: no thermal image paired with it in {}", opts.thermal.display()));
            }
            continue;
        };
        let is_flir = thermal.extension().is_some_and(|e| e.eq_ignore_ascii_case("jpg"));
        if !is_flir {
            match image_size(&thermal) {
                Ok(s) if s == (tir.width, tir.height) => {}
                Ok(s) => {
                    skipped.push(format!("{label}: {} is {}×{}, [cameras.tir] {}×{}", thermal.display(), s.0, s.1, tir.width, tir.height));
                    continue;
                }
                Err(e) => {
                    skipped.push(format!("{label}: {}: {e}", thermal.display()));
                    continue;
                }
            }
        }
        let scan = scan_name(&im.name, &taken);
        taken.insert(scan.clone());
        views.push(View { scan, image: im.clone(), photo, thermal, cam_from_world: im.cam_from_world() });
    }
    if views.is_empty() {
        return Err(Error::input(opts.model, format!("no image could be imported: {}", skipped.first().map_or("", |s| s.as_str()))));
    }
    // Points and the views that observed each (by index into `views`).
    let index_of_id: BTreeMap<u32, usize> = views.iter().enumerate().map(|(k, v)| (v.image.id, k)).collect();
    let (points, observed): (LidarPoints, Vec<Vec<usize>>) = match opts.dense {
        Some(ply) => {
            let mut pts = crate::input::ply::read_ply(ply)?;
            pts.intensity = None;
            if let Some(a) = &alignment {
                let sim =
                    thermoflow_operators::registration::Similarity { scale: a.scale, rotation: a.rotation, translation: a.translation };
                for p in &mut pts.xyz {
                    *p = sim.apply(*p);
                }
            }
            let vis_path = PathBuf::from(format!("{}.vis", ply.display()));
            let ids: Vec<u32> = model.images.keys().copied().collect();
            let observed = if vis_path.is_file() {
                read_vis(&vis_path, pts.len())?
                    .into_iter()
                    .map(|v| v.iter().filter_map(|&k| ids.get(k as usize).and_then(|id| index_of_id.get(id)).copied()).collect())
                    .collect()
            } else {
                vec![Vec::new(); pts.len()]
            };
            (pts, observed)
        }
        None => {
            let mut pts = LidarPoints::with_capacity(model.points.len(), false, false);
            let mut observed = Vec::with_capacity(model.points.len());
            for p in &model.points {
                pts.xyz.push(p.xyz);
                let mut v: Vec<usize> = p.track.iter().filter_map(|(id, _)| index_of_id.get(id).copied()).collect();
                v.dedup();
                observed.push(v);
            }
            (pts, observed)
        }
    };
    // Reference views (module doc).
    let rgb_cam = &cal.rgb.camera;
    let tir_cam = &cal.tir.camera;
    let tir_from_rgb = cal.tir.camera_from_lidar.matrix_parts();
    let all: Vec<usize> = (0..views.len()).collect();
    let choose = |p: [f64; 3], cands: &[usize]| -> Option<usize> {
        let mut best_tir: Option<(f64, usize)> = None;
        let mut best_rgb: Option<(f64, usize)> = None;
        for &k in cands {
            let c = apply(&views[k].cam_from_world, p);
            let ct = apply(&tir_from_rgb, c);
            if tir_cam.project(ct).is_ok() {
                let d = norm(ct);
                if best_tir.is_none_or(|(b, _)| d < b) {
                    best_tir = Some((d, k));
                }
            } else if rgb_cam.project(c).is_ok() {
                let d = norm(c);
                if best_rgb.is_none_or(|(b, _)| d < b) {
                    best_rgb = Some((d, k));
                }
            }
        }
        best_tir.or(best_rgb).map(|b| b.1)
    };
    use rayon::prelude::*;
    let owner: Vec<Option<usize>> = (0..points.len())
        .into_par_iter()
        .map(|i| {
            let cands = if observed[i].is_empty() { &all[..] } else { &observed[i][..] };
            choose(points.xyz[i], cands)
        })
        .collect();
    let mut rows: Vec<Vec<u32>> = vec![Vec::new(); views.len()];
    for (i, o) in owner.iter().enumerate() {
        if let Some(k) = o {
            rows[*k].push(i as u32);
        }
    }
    let dropped_points = owner.iter().filter(|o| o.is_none()).count();
    // A point's reference view is one of its observers wherever the model names any.
    let observed = owner.iter().zip(&observed).all(|(o, v)| o.is_none() || !v.is_empty());
    // The room.
    let rdir = staging.join("rooms").join(opts.room);
    let mut room_toml = String::new();
    if let Some(r) = opts.room_toml {
        let text = std::fs::read_to_string(r).map_err(|e| Error::input(r, e))?;
        let value: toml::Table = toml::from_str(&text).map_err(|e| Error::input(r, e.message().to_string()))?;
        if let Some(k) = value.keys().find(|k| *k != "thermal") {
            return Err(Error::input(r, format!("[{k}]: only [thermal] is taken from a capture's room.toml")));
        }
        room_toml.push_str(&text);
        room_toml.push('\n');
    }
    let scale = if alignment.is_some() { "metric" } else { "arbitrary" };
    room_toml += &format!(
        "# written by thermoflow import colmap\n[sfm]\nmodel = {:?}\nscale = \"{scale}\"\nviews = {}\npoints = {}\nobserved = {observed}\n",
        opts.model.display().to_string(),
        views.len(),
        points.len() - dropped_points
    );
    if let Some(a) = &alignment {
        room_toml += &format!("control_rms_m = {:?}\nmodel_scale = {:?}\n", a.rms_m, a.scale);
    }
    std::fs::create_dir_all(&rdir).map_err(|e| Error::output(&rdir, e))?;
    std::fs::write(rdir.join("room.toml"), room_toml).map_err(|e| Error::output(&rdir, e))?;
    let mut out_views = Vec::with_capacity(views.len());
    let mut assignment = Vec::with_capacity(views.len());
    for (k, v) in views.iter().enumerate() {
        let dir = rdir.join("scans").join(&v.scan);
        std::fs::create_dir_all(&dir).map_err(|e| Error::output(&dir, e))?;
        // world_from_camera = (R, t)⁻¹ = (Rᵀ, −Rᵀ·t).
        let (r, t) = v.cam_from_world;
        let rt = [0, 1, 2].map(|i| [0, 1, 2].map(|j| r[j][i]));
        let centre = [0, 1, 2].map(|i| -(rt[i][0] * t[0] + rt[i][1] * t[1] + rt[i][2] * t[2]));
        crate::tools::import::write_text(
            &dir.join("pose.toml"),
            &format!(
                "# image {} ({}) of a COLMAP reconstruction: placed by its pose, not by head angles\nyaw_deg = 0.0\npitch_deg = 0.0\n\n[lidar_to_world]\nrotation = {}\ntranslation = {}\n",
                v.image.id,
                v.image.name,
                fmt_matrix(&rt),
                fmt_vec(&centre)
            ),
        )?;
        let mut pts = LidarPoints::with_capacity(rows[k].len(), false, points.label.is_some());
        for &i in &rows[k] {
            pts.xyz.push(apply(&v.cam_from_world, points.xyz[i as usize]));
            if let (Some(out), Some(l)) = (pts.label.as_mut(), points.label.as_ref()) {
                out.push(l[i as usize]);
            }
        }
        crate::tools::import::write_lidar_ply(&dir.join("lidar.ply"), &pts, &format!("view {} of {}", v.image.name, opts.model.display()))?;
        let ext = |p: &Path| p.extension().map(|e| e.to_string_lossy().to_ascii_lowercase()).unwrap_or_default();
        let photo_ext = match ext(&v.photo).as_str() {
            "png" => "png",
            "jpeg" => "jpeg",
            _ => "jpg",
        };
        let tir_ext = match ext(&v.thermal).as_str() {
            "tif" => "tif",
            "tiff" => "tiff",
            "jpg" => "jpg",
            _ => "png",
        };
        for (from, to) in [(&v.photo, dir.join(format!("rgb.{photo_ext}"))), (&v.thermal, dir.join(format!("tir.{tir_ext}")))] {
            if std::fs::hard_link(from, &to).is_err() {
                std::fs::copy(from, &to).map_err(|e| Error::output(&to, e))?;
            }
        }
        out_views.push(ImportedView {
            scan: v.scan.clone(),
            image_id: v.image.id,
            image: v.image.name.clone(),
            thermal: v.thermal.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default(),
            points: rows[k].len(),
        });
        assignment.push((v.scan.clone(), std::mem::take(&mut rows[k])));
        progress("views", k + 1, views.len());
    }
    let written = out_views.iter().map(|v| v.points).sum();
    Ok(ColmapImportReport {
        campaign: opts.campaign.to_path_buf(),
        room: opts.room.to_string(),
        scale,
        alignment,
        views: out_views,
        skipped,
        points: written,
        dropped_points,
        dense: opts.dense.is_some(),
        seconds: 0.0,
        paired_by: "name",
        max_pair_dt_s: None,
        assignment,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_pairs_are_one_to_one_and_closest_first() {
        let t = |name: &str, seconds: f64| Timed { name: name.into(), seconds };
        let photos = [t("a", 0.0), t("b", 2.0), t("c", 4.0), t("d", 30.0)];
        // x is 0.3 s after a and 1.7 s before b; y 0.1 s after b; z between c and nothing.
        let thermal = [t("x", 10.3), t("y", 12.1), t("z", 14.9), t("w", 12.15)];
        let p = TimePairing { max_dt_s: 1.0, thermal_clock_offset_s: 10.0 };
        let got = pair_by_time(&photos, &thermal, &p);
        let names: Vec<(&str, &str)> = got.iter().map(|(a, (b, _))| (a.as_str(), b.as_str())).collect();
        // b takes y (0.1 s) before w (0.15 s); w then has no photo left within 1 s.
        assert_eq!(names, [("a", "x"), ("b", "y"), ("c", "z")]);
        assert!((got["c"].1 - 0.9).abs() < 1e-9 && (got["a"].1 - 0.3).abs() < 1e-9);
        assert!(pair_by_time(&photos, &thermal, &TimePairing { max_dt_s: 1.0, thermal_clock_offset_s: 0.0 }).is_empty());
        // The offset that pairs most: every photo 2 s apart, the thermal clock 3600.2 s ahead,
        // one thermal image missing.
        let photos: Vec<Timed> = (0..16).map(|k| t(&format!("p{k}"), 2.0 * k as f64)).collect();
        let thermal: Vec<Timed> = (0..16).filter(|k| *k != 9).map(|k| t(&format!("t{k}"), 3600.2 + 2.0 * k as f64)).collect();
        assert!((clock_offset(&photos, &thermal, 0.5) - 3600.2).abs() < 1e-9);
    }
}
