//! `thermoflow report`: a run's results as one folder that opens from disk in a browser with
//! no server and no network — a WebGL viewer of the thermo-colour cloud, per room its
//! panorama, ceiling view and elements (each with a crop of its best thermal view), and the
//! campaign: scans, skipped scans, calibration and pipeline with their lineage hashes, the
//! radiometric sensitivity at the campaign's own settings, registration residuals. The page,
//! its script and the vendored chart library are embedded in the binary; the engine writes
//! the data: `data/meta.js` (one JSON object) and one binary chunk of points per room
//! ([`cloud`]) wrapped in a script file, since a page opened from disk may not fetch files.
//! Written aside and renamed into place whole (docs/report.md).
pub mod cloud;

use crate::config::campaign::{find_file, Campaign, Distance};
use crate::error::{Error, Result};
use crate::input::images::{read_tir, TIR_EXTENSIONS};
use crate::output::read::{column, partitions, read_batches, run_json};
use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Float64Type, UInt32Type, UInt8Type};
use arrow_array::Array;
use base64::Engine as _;
use cloud::{Histogram, Kept};
use rayon::prelude::*;
use serde::Serialize;
use serde_json::{json, Value};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// Points the report holds by default (about 22 bytes each, 30 as base64 text).
pub const DEFAULT_MAX_POINTS: u64 = 2_000_000;
/// Points the viewer draws by default (a prefix of each room's chunk): chosen so that orbiting
/// holds 30 frames/s in Chromium's software WebGL on a 2-core machine (docs/benchmarks.md).
pub const DEFAULT_DRAW_POINTS: u64 = 30_000;
/// Bins of the temperature histograms.
const HISTOGRAM_BINS: usize = 80;
/// Width of an element's thumbnail, pixels.
const THUMB_W: u32 = 192;

/// What to put in the report.
#[derive(Debug, Clone)]
pub struct Options {
    /// Only these rooms (all when empty).
    pub rooms: Vec<String>,
    /// Points the report holds at most (a uniform subsample beyond).
    pub max_points: u64,
    /// Points the viewer draws at first.
    pub draw_points: u64,
}

impl Default for Options {
    fn default() -> Self {
        Self { rooms: Vec::new(), max_points: DEFAULT_MAX_POINTS, draw_points: DEFAULT_DRAW_POINTS }
    }
}

/// What a report holds.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// The folder.
    pub dir: String,
    /// Rooms.
    pub rooms: usize,
    /// Points of those rooms in the run.
    pub points_total: u64,
    /// Points in the report's cloud.
    pub points_in_report: u64,
    /// Elements listed.
    pub elements: usize,
    /// Bytes of every file of the folder.
    pub bytes: u64,
    /// Files written.
    pub files: usize,
    /// Thumbnails that could not be made, each with its reason.
    pub warnings: Vec<String>,
}

/// The page's own files, embedded at build time.
const ASSETS: [(&str, &str); 4] = [
    ("index.html", include_str!("assets/index.html")),
    ("report.css", include_str!("assets/report.css")),
    ("report.js", include_str!("assets/report.js")),
    ("viewer.js", include_str!("assets/viewer.js")),
];
/// Vendored third-party files (src/tools/report/vendor/VENDOR.toml).
const VENDORED: [(&str, &str); 3] = [
    ("vendor/chart.umd.min.js", include_str!("vendor/chart.umd.min.js")),
    ("vendor/chart.js.LICENSE.md", include_str!("vendor/chart.js.LICENSE.md")),
    ("vendor/VENDOR.toml", include_str!("vendor/VENDOR.toml")),
];

/// An element's TIR pixels, per scan index.
type PixelsByScan = BTreeMap<u16, Vec<(f32, f32)>>;

/// One scan partition read for the report.
struct ScanRead {
    kept: Vec<Kept>,
    histogram: Histogram,
    /// (element, TIR u, TIR v) of the scan's element points.
    element_pixels: Vec<(u32, f32, f32)>,
    /// Ranges of a sample of the scan's TIR-visible points (the sensitivity's base distance).
    ranges: Vec<f32>,
    /// Every point with a temperature: position and °C (the room's panorama and ceiling view).
    warm_xyz: Vec<[f64; 3]>,
    warm_t: Vec<f32>,
    /// Every finite z (the room's floor and ceiling heights, for the elements' classes).
    z: Vec<f64>,
}

fn f32s(path: &Path, b: &arrow_array::RecordBatch, name: &str) -> Result<Vec<Option<f32>>> {
    let c = column(path, b, name)?
        .as_primitive_opt::<Float32Type>()
        .ok_or_else(|| Error::input(path, format!("column {name} is not float32")))?;
    Ok((0..c.len()).map(|i| c.is_valid(i).then(|| c.value(i)).filter(|v| v.is_finite())).collect())
}

#[allow(clippy::too_many_arguments)]
fn read_scan(
    path: &Path,
    room: &str,
    scan: &str,
    scan_index: u16,
    threshold: u64,
    t_range: [f64; 2],
    elements_of: Option<&HashMap<u32, u32>>,
) -> Result<ScanRead> {
    let mut r = ScanRead {
        kept: Vec::new(),
        histogram: Histogram::new(t_range[0], t_range[1], HISTOGRAM_BINS),
        element_pixels: Vec::new(),
        ranges: Vec::new(),
        warm_xyz: Vec::new(),
        warm_t: Vec::new(),
        z: Vec::new(),
    };
    for b in read_batches(path)? {
        let point =
            column(path, &b, "point")?.as_primitive_opt::<UInt32Type>().ok_or_else(|| Error::input(path, "column point is not uint32"))?;
        let xyz: Vec<_> = ["x", "y", "z"]
            .iter()
            .map(|n| {
                column(path, &b, n)?
                    .as_primitive_opt::<Float64Type>()
                    .ok_or_else(|| Error::input(path, format!("column {n} is not float64")))
            })
            .collect::<Result<_>>()?;
        let rgb: Vec<_> = ["r", "g", "b"]
            .iter()
            .map(|n| {
                column(path, &b, n)?.as_primitive_opt::<UInt8Type>().ok_or_else(|| Error::input(path, format!("column {n} is not uint8")))
            })
            .collect::<Result<_>>()?;
        let flag = |n: &str| -> Result<arrow_array::BooleanArray> {
            column(path, &b, n)?.as_boolean_opt().cloned().ok_or_else(|| Error::input(path, format!("column {n} is not bool")))
        };
        let (rgb_visible, tir_visible) = (flag("rgb_visible")?, flag("tir_visible")?);
        let temp = f32s(path, &b, "temperature_c")?;
        let emissivity = f32s(path, &b, "emissivity")?;
        let range = f32s(path, &b, "range_m")?;
        let (tir_u, tir_v) = (f32s(path, &b, "tir_u")?, f32s(path, &b, "tir_v")?);
        for i in 0..b.num_rows() {
            let p = point.value(i);
            let xyz = [xyz[0].value(i), xyz[1].value(i), xyz[2].value(i)];
            if xyz[2].is_finite() {
                r.z.push(xyz[2]);
            }
            if let Some(t) = temp[i] {
                r.warm_xyz.push(xyz);
                r.warm_t.push(t);
                r.histogram.add(t as f64);
                if i.is_multiple_of(16) {
                    r.ranges.extend(range[i]);
                }
            }
            if let Some(e) = elements_of.and_then(|m| m.get(&p)) {
                if let (Some(u), Some(v), true) = (tir_u[i], tir_v[i], tir_visible.value(i)) {
                    r.element_pixels.push((*e, u, v));
                }
            }
            let key = cloud::key(room, scan, p);
            if key >= threshold {
                continue;
            }
            if !xyz.iter().all(|v| v.is_finite()) {
                continue;
            }
            let seen_rgb = rgb_visible.value(i) && rgb.iter().all(|c| c.is_valid(i));
            r.kept.push(Kept {
                key,
                scan: scan_index,
                point: p,
                xyz,
                temperature_c: temp[i],
                rgb: if seen_rgb { [rgb[0].value(i), rgb[1].value(i), rgb[2].value(i)] } else { [0; 3] },
                flags: u8::from(rgb_visible.value(i)) | (u8::from(tir_visible.value(i)) << 1),
                emissivity: emissivity[i].unwrap_or(0.0),
                range_m: range[i].unwrap_or(0.0),
            });
        }
    }
    Ok(r)
}

/// Rows of a partition, from its footer.
fn num_rows(path: &Path) -> Result<u64> {
    use parquet::file::reader::{FileReader, SerializedFileReader};
    let f = std::fs::File::open(path).map_err(|e| Error::input(path, e))?;
    let r = SerializedFileReader::new(f).map_err(|e| Error::input(path, e))?;
    Ok(r.metadata().file_metadata().num_rows().max(0) as u64)
}

/// (point → element) of a room's element_points table, per scan.
fn element_points(out: &Path, room: &str) -> Result<HashMap<String, HashMap<u32, u32>>> {
    let path = crate::output::layout::elements_path(out, "element_points", room);
    let mut m: HashMap<String, HashMap<u32, u32>> = HashMap::new();
    if !path.is_file() {
        return Ok(m);
    }
    for b in read_batches(&path)? {
        let scan = column(&path, &b, "scan")?.as_string_opt::<i32>().ok_or_else(|| Error::input(&path, "column scan is not utf8"))?;
        let point = column(&path, &b, "point")?
            .as_primitive_opt::<UInt32Type>()
            .ok_or_else(|| Error::input(&path, "column point is not uint32"))?;
        let element = column(&path, &b, "element")?
            .as_primitive_opt::<UInt32Type>()
            .ok_or_else(|| Error::input(&path, "column element is not uint32"))?;
        for i in 0..b.num_rows() {
            m.entry(scan.value(i).to_string()).or_default().insert(point.value(i), element.value(i));
        }
    }
    Ok(m)
}

/// A crop of a scan's TIR image around an element's pixels, coloured over the crop's own
/// range of raw counts, the element's pixel box drawn; None with the reason when the image
/// cannot be read.
fn thumbnail(
    campaign: Option<&Campaign>,
    room: &str,
    scan: &str,
    pixels: &[(f32, f32)],
) -> std::result::Result<(image::RgbImage, Value), String> {
    let c = campaign.ok_or("the campaign is not at the path run.json names")?;
    let r = c.rooms.iter().find(|r| r.name == room).ok_or(format!("room {room} is not in the campaign"))?;
    let s = r.scans.iter().find(|s| s.scan == scan).ok_or(format!("scan {room}/{scan} is not in the campaign"))?;
    let path = find_file(&s.dir, "tir", &TIR_EXTENSIONS).map_err(|e| e.to_string())?;
    let size = (c.calibration.tir.camera.intrinsics.width, c.calibration.tir.camera.intrinsics.height);
    let (img, _) = read_tir(&path, size).map_err(|e| e.to_string())?;
    let (w, h, raw) = (img.width, img.height, img.data);
    let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
    for &(u, v) in pixels {
        lo = [lo[0].min(u), lo[1].min(v)];
        hi = [hi[0].max(u), hi[1].max(v)];
    }
    let margin = 6.0f32.max(0.25 * (hi[0] - lo[0]).max(hi[1] - lo[1]));
    let clampx = |v: f32, n: u32| (v.floor() as i64).clamp(0, n as i64 - 1) as u32;
    let (x0, x1) = (clampx(lo[0] - margin, w), clampx(hi[0] + margin, w));
    let (y0, y1) = (clampx(lo[1] - margin, h), clampx(hi[1] + margin, h));
    let (cw, ch) = (x1 - x0 + 1, y1 - y0 + 1);
    let mut counts: Vec<f32> = Vec::with_capacity((cw * ch) as usize);
    for y in y0..=y1 {
        for x in x0..=x1 {
            counts.push(raw[(y * w + x) as usize] as f32);
        }
    }
    let q = cloud::percentiles(&mut counts.clone(), &[0.02, 0.98]).unwrap_or(vec![0.0, 1.0]);
    let scale = (THUMB_W as f32 / cw as f32).max(1.0).floor() as u32;
    let mut img = image::RgbImage::new(cw * scale, ch * scale);
    for (k, &v) in counts.iter().enumerate() {
        let c = crate::tools::render::colour(v, [q[0], q[1].max(q[0] + 1.0)]);
        let (x, y) = ((k as u32 % cw) * scale, (k as u32 / cw) * scale);
        for dy in 0..scale {
            for dx in 0..scale {
                img.put_pixel(x + dx, y + dy, image::Rgb(c));
            }
        }
    }
    let to = |u: f32, o: u32| (u - o as f32) * scale as f32;
    let (bx0, bx1, by0, by1) = (to(lo[0], x0), to(hi[0] + 1.0, x0), to(lo[1], y0), to(hi[1] + 1.0, y0));
    for (a, b) in [((bx0, by0), (bx1, by0)), ((bx1, by0), (bx1, by1)), ((bx1, by1), (bx0, by1)), ((bx0, by1), (bx0, by0))] {
        crate::tools::draw::line(&mut img, (a.0 as f64, a.1 as f64), (b.0 as f64, b.1 as f64), [255, 255, 255]);
    }
    Ok((img, json!({"scan": scan, "crop_px": [x0, y0, cw, ch], "raw_range": [q[0], q[1]], "pixels": pixels.len()})))
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<u64> {
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d).map_err(|e| Error::output(d, e))?;
    }
    std::fs::write(path, bytes).map_err(|e| Error::output(path, e))?;
    Ok(bytes.len() as u64)
}

fn png(img: &image::RgbImage, path: &Path) -> Result<u64> {
    let mut buf = std::io::Cursor::new(Vec::new());
    img.write_to(&mut buf, image::ImageFormat::Png).map_err(|e| Error::output(path, e))?;
    write_file(path, buf.get_ref())
}

/// The scans table's rows per room: scan, yaw, pitch, points, RGB- and TIR-visible points.
fn scan_rows(out: &Path) -> Result<HashMap<String, Vec<Value>>> {
    use arrow_array::types::UInt64Type;
    let path = out.join("scans").join("part-0.parquet");
    let mut m: HashMap<String, Vec<Value>> = HashMap::new();
    for b in read_batches(&path)? {
        let s =
            |n: &str| column(&path, &b, n)?.as_string_opt::<i32>().ok_or_else(|| Error::input(&path, format!("column {n} is not utf8")));
        let f = |n: &str| {
            column(&path, &b, n)?.as_primitive_opt::<Float64Type>().ok_or_else(|| Error::input(&path, format!("column {n} is not float64")))
        };
        let u = |n: &str| {
            column(&path, &b, n)?.as_primitive_opt::<UInt64Type>().ok_or_else(|| Error::input(&path, format!("column {n} is not uint64")))
        };
        let (room, scan, yaw, pitch) = (s("room")?, s("scan")?, f("yaw_deg")?, f("pitch_deg")?);
        let (n, rgb, tir) = (u("n_points")?, u("n_rgb_visible")?, u("n_tir_visible")?);
        for i in 0..b.num_rows() {
            m.entry(room.value(i).to_string()).or_default().push(json!({
                "scan": scan.value(i), "yaw_deg": yaw.value(i), "pitch_deg": pitch.value(i),
                "n_points": n.value(i), "n_rgb_visible": rgb.value(i), "n_tir_visible": tir.value(i),
            }));
        }
    }
    Ok(m)
}

/// The lineage parts of a room's first scan that name a calibration section, a pipeline
/// part, the campaign's thermal settings or the program (not the scan's own files).
fn lineage_parts(out: &Path, room: &str, scan: &str) -> BTreeMap<String, String> {
    let path = crate::output::layout::points_path(out, room, scan);
    let mut parts = BTreeMap::new();
    if let Some(l) = crate::incremental::lineage::read_stored::<crate::incremental::lineage::ScanLineage>(&path) {
        for g in [&l.keys.geometry, &l.keys.rgb, &l.keys.tir, &l.keys.thermal] {
            for (k, v) in &g.parts {
                if !k.starts_with(&format!("{scan}/")) && !matches!(k.as_str(), "geometry" | "tir") {
                    parts.insert(k.clone(), v.clone());
                }
            }
        }
    }
    if let Some(l) = crate::incremental::lineage::read_stored::<crate::incremental::lineage::RoomLineage>(
        &crate::output::layout::elements_path(out, "elements", room),
    ) {
        for (k, v) in &l.key.parts {
            if k.starts_with("pipeline") {
                parts.insert(k.clone(), v.clone());
            }
        }
    }
    parts
}

/// Writes the report of the run in `out` into `dir` (module doc); `progress` hears each step.
pub fn report(out: &Path, dir: &Path, opts: &Options, progress: &dyn Fn(&str)) -> Result<Summary> {
    let run = run_json(out)?;
    let points_dir = out.join("points");
    let mut rooms = partitions(&points_dir, "room=")?;
    for r in &opts.rooms {
        if !rooms.iter().any(|(n, _)| n == r) {
            return Err(Error::input(&points_dir, format!("no room '{r}' in the points table")));
        }
    }
    if !opts.rooms.is_empty() {
        rooms.retain(|(n, _)| opts.rooms.contains(n));
    }
    if rooms.is_empty() {
        return Err(Error::input(&points_dir, "no rooms with points: nothing to report"));
    }
    if opts.max_points == 0 {
        return Err(Error::input(Path::new("--max-points"), "must be at least 1"));
    }
    // The campaign gives the thumbnails' TIR images and the sensitivity's settings; a report
    // of a run whose campaign has moved goes on without them and says so.
    let mut early_warnings = Vec::new();
    let campaign = match run["campaign"].as_str().map(|c| Campaign::open(Path::new(c))) {
        Some(Ok(c)) => Some(c),
        Some(Err(e)) => {
            early_warnings.push(format!("no element thumbnails or sensitivity: {e}"));
            None
        }
        None => None,
    };
    let t_range = {
        let c = &run["counts"];
        match (c["temperature_min_c"].as_f64(), c["temperature_max_c"].as_f64()) {
            (Some(a), Some(b)) if b > a => [a, b],
            (Some(a), _) => [a - 0.5, a + 0.5],
            _ => [0.0, 1.0],
        }
    };
    let (_, elements) = if out.join("elements").is_dir() { crate::tools::ifc::read_elements(out, &[])? } else { (Vec::new(), Vec::new()) };

    // Every scan partition, with its room's element points.
    let mut jobs = Vec::new();
    let mut room_scans: Vec<Vec<String>> = Vec::new();
    let mut total = 0u64;
    let mut element_maps = Vec::new();
    for (ri, (room, rdir)) in rooms.iter().enumerate() {
        let scans = partitions(rdir, "scan=")?;
        if scans.len() > u16::MAX as usize {
            return Err(Error::input(rdir, "more than 65535 scans in one room"));
        }
        element_maps.push(element_points(out, room)?);
        room_scans.push(scans.iter().map(|(s, _)| s.clone()).collect());
        for (si, (scan, sdir)) in scans.into_iter().enumerate() {
            let path = sdir.join("part-0.parquet");
            total += num_rows(&path)?;
            jobs.push((ri, si as u16, scan, path));
        }
    }
    let threshold = cloud::threshold(opts.max_points, total);
    let tmp =
        dir.with_file_name(format!(".{}.partial-{}", dir.file_name().and_then(|n| n.to_str()).unwrap_or("report"), std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).map_err(|e| Error::output(&tmp, e))?;
    let result = (|| -> Result<Summary> {
        let mut bytes = 0u64;
        let mut warnings = early_warnings;
        let mut histograms: Vec<Histogram> = Vec::new();
        let mut ranges = Vec::new();
        // Per room: the cloud chunk, renders, elements with thumbnails.
        // One room at a time, its scans read in parallel: memory holds one room's kept points.
        let mut rooms_meta = Vec::new();
        let mut boxes = Vec::new();
        let mut in_report = 0u64;
        let run_registration = run["registration"].as_array().cloned().unwrap_or_default();
        let mut scans_of = scan_rows(out)?;
        let poses = crate::tools::eval::read_scan_poses(out)?;
        let detected: Vec<crate::tools::eval::ElementRow> = elements
            .iter()
            .map(|e| crate::tools::eval::ElementRow {
                room: e.room.clone(),
                element: e.element,
                kind: e.kind.clone(),
                centroid: e.centroid,
            })
            .collect();
        for (ri, (room, _)) in rooms.iter().enumerate() {
            let room_jobs: Vec<_> = jobs.iter().filter(|j| j.0 == ri).collect();
            progress(&format!("room {room}: reading {} scans", room_jobs.len()));
            let reads: Vec<(u16, ScanRead)> = room_jobs
                .par_iter()
                .map(|(_, si, scan, path)| {
                    read_scan(path, room, scan, *si, threshold, t_range, element_maps[ri].get(scan)).map(|r| (*si, r))
                })
                .collect::<Result<_>>()?;
            let mut histogram = Histogram::new(t_range[0], t_range[1], HISTOGRAM_BINS);
            let mut pixels: BTreeMap<u32, PixelsByScan> = BTreeMap::new();
            let sum = |f: &dyn Fn(&ScanRead) -> usize| reads.iter().map(|(_, r)| f(r)).sum::<usize>();
            let mut warm_xyz = Vec::with_capacity(sum(&|r| r.warm_xyz.len()));
            let mut warm_t = Vec::with_capacity(sum(&|r| r.warm_t.len()));
            let mut z = Vec::with_capacity(sum(&|r| r.z.len()));
            let mut pts = Vec::with_capacity(sum(&|r| r.kept.len()));
            for (si, r) in reads {
                warm_xyz.extend(r.warm_xyz);
                warm_t.extend(r.warm_t);
                z.extend(r.z);
                histogram.merge(&r.histogram);
                for (e, u, v) in r.element_pixels {
                    pixels.entry(e).or_default().entry(si).or_default().push((u, v));
                }
                ranges.extend(r.ranges);
                pts.extend(r.kept);
            }
            pts.sort_unstable_by_key(|k| (k.key, k.scan, k.point));
            progress(&format!("room {room}: cloud, pictures, elements"));
            let (lo, span) = cloud::bounds(&pts);
            boxes.push((lo, span));
            let chunk = cloud::encode(&pts, lo, span, t_range);
            let b64 = base64::engine::general_purpose::STANDARD.encode(&chunk);
            let file = format!("data/cloud-{ri:03}.js");
            bytes += write_file(&tmp.join(&file), format!("thermoflowCloud({ri},{},\"{b64}\");\n", pts.len()).as_bytes())?;
            in_report += pts.len() as u64;
            let img_dir = tmp.join("img");
            let origin = crate::tools::render::rig_origin(&poses, room);
            for f in crate::tools::render::write_room(&img_dir, room, &warm_xyz, &warm_t, origin, &detected, &[], 0.25)? {
                bytes += std::fs::metadata(&f).map(|m| m.len()).unwrap_or(0);
            }
            drop((warm_xyz, warm_t));
            let ceiling: Value = std::fs::read(img_dir.join(format!("ceiling_{room}.json")))
                .ok()
                .and_then(|b| serde_json::from_slice(&b).ok())
                .unwrap_or(Value::Null);
            let (floor, ceil) = crate::tools::ifc::heights(&mut z).unwrap_or((0.0, 0.0));
            let mut els = Vec::new();
            for e in elements.iter().filter(|e| &e.room == room) {
                let class = thermoflow_operators::elements::classify(e.kind == "hot", e.lo, e.hi, e.centroid, floor, ceil).name();
                let best = pixels.get(&e.element).and_then(|m| m.iter().max_by_key(|(si, v)| (v.len(), std::cmp::Reverse(**si))));
                let thumb = match best {
                    // Without the campaign one warning said so already.
                    Some((si, px)) if campaign.is_some() => {
                        let scan = &room_scans[ri][*si as usize];
                        match thumbnail(campaign.as_ref(), room, scan, px) {
                            Ok((img, info)) => {
                                let f = format!("img/element_{room}_{}.png", e.element);
                                bytes += png(&img, &tmp.join(&f))?;
                                json!({"file": f, "view": info})
                            }
                            Err(why) => {
                                warnings.push(format!("{room} element {}: no thumbnail ({why})", e.element));
                                Value::Null
                            }
                        }
                    }
                    _ => Value::Null,
                };
                els.push(json!({
                    "element": e.element, "kind": e.kind, "class": class, "n_points": e.n_points, "n_scans": e.n_scans,
                    "centroid": e.centroid, "min": e.lo, "max": e.hi,
                    "t_mean_c": e.t[0], "t_min_c": e.t[1], "t_max_c": e.t[2], "thumbnail": thumb,
                }));
            }
            let reg = run_registration.iter().find(|r| r["room"].as_str() == Some(room)).cloned().unwrap_or(Value::Null);
            rooms_meta.push(json!({
                "name": room, "index": ri, "scans": room_scans[ri], "points_total": histogram.counts.iter().sum::<u64>(),
                "points_in_report": pts.len(), "cloud": file, "lo": lo, "span": span,
                "panorama": format!("img/panorama_{room}.png"), "ceiling": format!("img/ceiling_{room}.png"), "ceiling_view": ceiling,
                "elements": els, "histogram": histogram, "registration": reg,
                "scan_rows": scans_of.remove(room).unwrap_or_default(),
                "lineage": lineage_parts(out, room, room_scans[ri].first().map(String::as_str).unwrap_or("")),
            }));
            histograms.push(histogram);
        }

        for (m, offset) in rooms_meta.iter_mut().zip(grid_layout(&boxes)) {
            m["offset"] = json!(offset);
        }
        // The viewer's default range and the sensitivity's object: percentiles of every
        // temperature of the run (from the histograms, interpolated within a bin).
        let mut all = Histogram::new(t_range[0], t_range[1], HISTOGRAM_BINS);
        for h in &histograms {
            all.merge(h);
        }
        let palette_range = [0.01, 0.5, 0.99].map(|q| all.quantile(q).unwrap_or(t_range[0]) as f32);

        // The campaign's radiometric sensitivity at its own settings.
        let sensitivity = campaign.as_ref().and_then(|c| {
            let th = &c.rooms.first()?.thermal;
            let distance = match th.distance {
                Distance::Fixed(d) => d,
                Distance::Range => *cloud::percentiles(&mut ranges, &[0.5])?.first()? as f64,
            };
            let base = thermoflow_operators::radiometry::Scene {
                emissivity: th.emissivity,
                reflected: th.reflected,
                atmosphere: th.atmosphere,
                relative_humidity: th.relative_humidity,
            };
            let object = palette_range[1] as f64;
            let rows = crate::tools::sensitivity::table_at(
                c.calibration.radiometry.planck,
                c.calibration.radiometry.atmosphere,
                base,
                distance,
                object,
            );
            Some(json!({
                "object_temp_c": object, "distance_m": distance, "emissivity": th.emissivity,
                "reflected_temp_c": thermoflow_operators::radiometry::Celsius::from(th.reflected).0,
                "relative_humidity": th.relative_humidity, "rows": rows,
            }))
        });
        let calibration_text = run["campaign"].as_str().and_then(|c| std::fs::read_to_string(Path::new(c).join("calibration.toml")).ok());
        let meta = json!({
            "format": 1,
            "thermoflow_version": env!("CARGO_PKG_VERSION"),
            "run": {
                "campaign": run["campaign"], "campaign_name": run["campaign_name"], "pipeline": run["pipeline"],
                "thermoflow_version": run["thermoflow_version"], "start_time": run["start_time"], "wall_seconds": run["wall_seconds"],
                "workers": run["workers"], "processes": run["processes"], "counts": run["counts"], "stage_seconds": run["stage_seconds"],
                "skipped": run["skipped"],
            },
            "calibration_toml": calibration_text,
            "cloud": {"bytes_per_point": cloud::BYTES_PER_POINT, "t_range_c": t_range, "points_total": total, "points_in_report": in_report,
                       "draw_points": opts.draw_points.min(in_report.max(1)), "palette_range_c": [palette_range[0], palette_range[2]]},
            "rooms": rooms_meta,
            "sensitivity": sensitivity,
            "warnings": warnings,
        });
        let text = serde_json::to_string(&meta).map_err(|e| Error::Internal(e.to_string()))?;
        // `</` would end the script element early if the page ever inlined the file.
        bytes += write_file(&tmp.join("data/meta.js"), format!("window.THERMOFLOW_META = {};\n", text.replace("</", "<\\/")).as_bytes())?;
        for (name, body) in ASSETS.iter().chain(VENDORED.iter()) {
            bytes += write_file(&tmp.join(name), body.as_bytes())?;
        }
        let files = walk(&tmp).len();
        Ok(Summary {
            dir: dir.display().to_string(),
            rooms: rooms.len(),
            points_total: total,
            points_in_report: in_report,
            elements: elements.iter().filter(|e| rooms.iter().any(|(r, _)| r == &e.room)).count(),
            bytes,
            files,
            warnings,
        })
    })();
    match result {
        Ok(s) => {
            replace_dir(&tmp, dir)?;
            Ok(s)
        }
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            Err(e)
        }
    }
}

/// Where the viewer puts each room (added to its room-frame coordinates): the rooms on a
/// grid of ⌈√n⌉ columns, 1.5 m apart, rows stacked along +y, each room's box corner at its
/// cell's corner, floors at the height they have in their own frames.
fn grid_layout(boxes: &[([f64; 3], [f64; 3])]) -> Vec<[f64; 3]> {
    const GAP_M: f64 = 1.5;
    let cols = (boxes.len() as f64).sqrt().ceil().max(1.0) as usize;
    let mut out = Vec::with_capacity(boxes.len());
    let mut y = 0.0;
    for row in boxes.chunks(cols) {
        let mut x = 0.0;
        for (lo, span) in row {
            out.push([x - lo[0], y - lo[1], 0.0]);
            x += span[0] + GAP_M;
        }
        y += row.iter().map(|(_, s)| s[1]).fold(0.0, f64::max) + GAP_M;
    }
    out
}

/// Every file under `dir`.
fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    if let Ok(rd) = std::fs::read_dir(dir) {
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                out.extend(walk(&p));
            } else {
                out.push(p);
            }
        }
    }
    out
}

/// Puts the finished folder `tmp` at `dir`; an earlier report there is replaced, anything
/// else there is left alone and refused.
fn replace_dir(tmp: &Path, dir: &Path) -> Result<()> {
    if dir.exists() {
        let earlier = dir.join("data").join("meta.js").is_file() && dir.join("index.html").is_file();
        let empty = std::fs::read_dir(dir).map(|mut r| r.next().is_none()).unwrap_or(false);
        if !earlier && !empty {
            let _ = std::fs::remove_dir_all(tmp);
            return Err(Error::output(dir, "exists and is not a thermoflow report (not replaced; choose another --out)"));
        }
        let old = tmp.with_extension("old");
        std::fs::rename(dir, &old).map_err(|e| Error::output(dir, e))?;
        std::fs::rename(tmp, dir).map_err(|e| Error::output(dir, e))?;
        let _ = std::fs::remove_dir_all(&old);
    } else {
        if let Some(p) = dir.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(p).map_err(|e| Error::output(p, e))?;
        }
        std::fs::rename(tmp, dir).map_err(|e| Error::output(dir, e))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rooms_are_laid_on_a_grid_without_overlap() {
        let boxes: Vec<([f64; 3], [f64; 3])> = (0..5).map(|i| ([i as f64, -3.0, 0.0], [4.0 + i as f64, 3.0 + i as f64, 2.8])).collect();
        let at = grid_layout(&boxes);
        let placed: Vec<[f64; 4]> =
            boxes.iter().zip(&at).map(|((lo, s), o)| [lo[0] + o[0], lo[1] + o[1], lo[0] + o[0] + s[0], lo[1] + o[1] + s[1]]).collect();
        // Three columns for five rooms, the first room's corner at the origin.
        assert_eq!((placed[0][0], placed[0][1]), (0.0, 0.0));
        assert!(placed[3][1] > placed[0][3] && (placed[3][0] - placed[0][0]).abs() < 1e-12);
        for (i, a) in placed.iter().enumerate() {
            for b in &placed[i + 1..] {
                let apart =
                    a[2] + 1.5 <= b[0] + 1e-9 || b[2] + 1.5 <= a[0] + 1e-9 || a[3] + 1.5 <= b[1] + 1e-9 || b[3] + 1.5 <= a[1] + 1e-9;
                assert!(apart, "{a:?} and {b:?} closer than 1.5 m");
            }
        }
    }
}
