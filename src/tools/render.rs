//! `thermoflow render`: the pictures a surveyor looks at, per room, from a run's tables.
//!
//! * `panorama_<room>.png`: the room seen from the rig (the element recognition paper, Eq. 3): azimuth across,
//!   elevation down, `step_deg` per pixel, each pixel the temperature of the nearest point
//!   (z-buffer on range) of every scan, holes filled from neighbours; a colour bar in °C.
//! * `ceiling_<room>.png`: the ceiling slice (the top `CEILING_SLICE_M` of the room) seen from
//!   below, coloured by temperature, with the detected elements (rings: magenta hot, cyan
//!   cold, numbered) and, with `--truth`, the true elements (white crosses); a colour bar.
//!   `ceiling_<room>.json` gives the pixel mapping and the drawn markers.
use crate::error::{Error, Result};
use crate::output::read::{column, partitions, read_batches};
use crate::tools::draw::{line, put, text};
use crate::tools::eval::{read_detected, read_scan_poses, read_truth_elements, ElementRow};
use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Float64Type};
use arrow_array::Array;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Depth of the ceiling slice below the room's highest surface, metres.
pub const CEILING_SLICE_M: f64 = 0.6;
/// Pixels per metre of the ceiling view (reduced for rooms larger than 16 m).
const CEILING_PX_PER_M: f64 = 100.0;
/// Height of the colour bar area, pixels.
const BAR_H: u32 = 40;
/// Marker colours.
pub const HOT_MARKER: [u8; 3] = [255, 0, 255];
/// Cold elements' rings.
pub const COLD_MARKER: [u8; 3] = [0, 255, 255];
/// True elements' crosses.
pub const TRUTH_MARKER: [u8; 3] = [255, 255, 255];
/// Ring radius of a detected element, pixels.
pub const RING_PX: f64 = 9.0;
const EMPTY: [u8; 3] = [40, 40, 40];

/// One marker drawn on the ceiling view.
#[derive(Debug, Clone, Serialize)]
pub struct Marker {
    /// Element number (detected) or truth element id.
    pub element: u32,
    /// "hot" or "cold".
    pub kind: String,
    /// Whether it comes from the ground truth.
    pub truth: bool,
    /// Pixel column of the centre.
    pub px: f64,
    /// Pixel row of the centre.
    pub py: f64,
}

/// The sidecar of a ceiling view.
#[derive(Debug, Clone, Serialize)]
pub struct CeilingView {
    /// Room.
    pub room: String,
    /// Room-frame x of pixel column 0, metres.
    pub x0: f64,
    /// Room-frame y of pixel row 0 (y grows upwards in the room, downwards in the image).
    pub y0: f64,
    /// Pixels per metre.
    pub px_per_m: f64,
    /// Lower bound of the slice, metres.
    pub z_min: f64,
    /// Temperature range of the colours, °C.
    pub t_range_c: [f32; 2],
    /// Markers drawn.
    pub markers: Vec<Marker>,
}

struct RoomPoints {
    xyz: Vec<[f64; 3]>,
    temp: Vec<f32>,
}

fn read_room(rdir: &Path) -> Result<RoomPoints> {
    let mut r = RoomPoints { xyz: Vec::new(), temp: Vec::new() };
    for (_, sdir) in partitions(rdir, "scan=")? {
        let path = sdir.join("part-0.parquet");
        for b in read_batches(&path)? {
            let c: Vec<_> =
                ["x", "y", "z"].iter().map(|n| column(&path, &b, n).map(|a| a.as_primitive::<Float64Type>())).collect::<Result<_>>()?;
            let t = column(&path, &b, "temperature_c")?.as_primitive::<Float32Type>();
            for i in 0..b.num_rows() {
                if t.is_valid(i) {
                    r.xyz.push([c[0].value(i), c[1].value(i), c[2].value(i)]);
                    r.temp.push(t.value(i));
                }
            }
        }
    }
    Ok(r)
}

/// A perceptual dark-to-bright map (black → purple → red → yellow → white).
pub fn colour(t: f32, range: [f32; 2]) -> [u8; 3] {
    const STOPS: [[f32; 3]; 5] = [[0.0, 0.0, 4.0], [87.0, 16.0, 110.0], [188.0, 55.0, 84.0], [249.0, 142.0, 9.0], [252.0, 255.0, 164.0]];
    let u = ((t - range[0]) / (range[1] - range[0]).max(1e-6)).clamp(0.0, 1.0) * 4.0;
    let i = (u.floor() as usize).min(3);
    let f = u - i as f32;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    [0, 1, 2].map(|k| (a[k] + f * (b[k] - a[k])).round() as u8)
}

fn percentile_range(t: &[f32]) -> [f32; 2] {
    if t.is_empty() {
        return [0.0, 1.0];
    }
    let mut s = t.to_vec();
    s.sort_unstable_by(f32::total_cmp);
    let at = |q: f64| s[((s.len() - 1) as f64 * q).round() as usize];
    let (lo, hi) = (at(0.01), at(0.99));
    if hi > lo {
        [lo, hi]
    } else {
        [lo - 0.5, lo + 0.5]
    }
}

/// Fills empty pixels from filled 8-neighbours, `passes` times.
fn fill_holes(img: &mut image::RgbImage, filled: &mut [bool], passes: usize) {
    let (w, h) = (img.width() as i64, img.height() as i64);
    for _ in 0..passes {
        let snapshot = filled.to_vec();
        let src = img.clone();
        for y in 0..h {
            for x in 0..w {
                if snapshot[(y * w + x) as usize] {
                    continue;
                }
                let mut acc = [0u32; 3];
                let mut n = 0;
                for (dx, dy) in [(-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (1, 1), (-1, 1), (1, -1)] {
                    let (xx, yy) = (x + dx, y + dy);
                    if xx >= 0 && yy >= 0 && xx < w && yy < h && snapshot[(yy * w + xx) as usize] {
                        let p = src.get_pixel(xx as u32, yy as u32).0;
                        for k in 0..3 {
                            acc[k] += p[k] as u32;
                        }
                        n += 1;
                    }
                }
                if n >= 2 {
                    img.put_pixel(x as u32, y as u32, image::Rgb(acc.map(|a| (a / n) as u8)));
                    filled[(y * w + x) as usize] = true;
                }
            }
        }
    }
}

/// Draws the colour bar with labels in the bottom `BAR_H` rows.
fn colour_bar(img: &mut image::RgbImage, range: [f32; 2]) {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let top = h - BAR_H as i64;
    for y in top..h {
        for x in 0..w {
            put(img, x, y, [0, 0, 0]);
        }
    }
    let (x0, x1) = (10, w - 10);
    for x in x0..x1 {
        let t = range[0] + (range[1] - range[0]) * (x - x0) as f32 / (x1 - x0 - 1).max(1) as f32;
        for y in top + 4..top + 18 {
            put(img, x, y, colour(t, range));
        }
    }
    for k in 0..=4 {
        let x = x0 + (x1 - x0 - 1) * k / 4;
        let t = range[0] + (range[1] - range[0]) * k as f32 / 4.0;
        let label = format!("{t:.1} °C");
        let width = label.chars().count() as i64 * 7;
        let tx = (x - width / 2).clamp(0, (w - width).max(0));
        text(img, tx, top + 20, &label, 13, [230, 230, 230]);
    }
}

/// The room panorama (module doc); returns the image.
pub fn panorama(xyz: &[[f64; 3]], temp: &[f32], origin: [f64; 3], step_deg: f64) -> image::RgbImage {
    let step = step_deg.to_radians();
    let (w, h) = ((360.0 / step_deg).round() as u32, (180.0 / step_deg).round() as u32);
    let mut img = image::RgbImage::from_pixel(w, h + BAR_H, image::Rgb(EMPTY));
    let mut depth = vec![f64::INFINITY; (w * h) as usize];
    let mut filled = vec![false; (w * (h + BAR_H)) as usize];
    let range = percentile_range(temp);
    for (p, t) in xyz.iter().zip(temp) {
        let v = [p[0] - origin[0], p[1] - origin[1], p[2] - origin[2]];
        let r = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        let (az, el) = (v[1].atan2(v[0]), v[2].atan2(v[0].hypot(v[1])));
        let px = (((az + std::f64::consts::PI) / step) as u32).min(w - 1);
        let py = (((std::f64::consts::FRAC_PI_2 - el) / step) as u32).min(h - 1);
        let i = (py * w + px) as usize;
        if r < depth[i] {
            depth[i] = r;
            img.put_pixel(px, py, image::Rgb(colour(*t, range)));
            filled[i] = true;
        }
    }
    // The bar rows count as filled so holes are not filled from them.
    for f in filled.iter_mut().skip((w * h) as usize) {
        *f = true;
    }
    fill_holes(&mut img, &mut filled, 2);
    colour_bar(&mut img, range);
    img
}

/// The ceiling view of a room (module doc).
pub fn ceiling(
    room: &str,
    xyz: &[[f64; 3]],
    temp: &[f32],
    detected: &[ElementRow],
    truth: &[ElementRow],
) -> (image::RgbImage, CeilingView) {
    let mut zs: Vec<f64> = xyz.iter().map(|p| p[2]).collect();
    zs.sort_unstable_by(f64::total_cmp);
    let z_top = zs.get(((zs.len().max(1) - 1) as f64 * 0.995) as usize).copied().unwrap_or(0.0);
    let z_min = z_top - CEILING_SLICE_M;
    let sel: Vec<usize> = (0..xyz.len()).filter(|&i| xyz[i][2] >= z_min).collect();
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for &i in &sel {
        for k in 0..2 {
            lo[k] = lo[k].min(xyz[i][k]);
            hi[k] = hi[k].max(xyz[i][k]);
        }
    }
    if sel.is_empty() {
        (lo, hi) = ([0.0; 2], [1.0; 2]);
    }
    let margin = 0.3;
    let span = (hi[0] - lo[0] + 2.0 * margin).max(hi[1] - lo[1] + 2.0 * margin);
    let ppm = CEILING_PX_PER_M.min(1600.0 / span);
    let (x0, y0) = (lo[0] - margin, hi[1] + margin);
    let w = ((hi[0] - lo[0] + 2.0 * margin) * ppm).ceil() as u32;
    let h = ((hi[1] - lo[1] + 2.0 * margin) * ppm).ceil() as u32;
    let temps: Vec<f32> = sel.iter().map(|&i| temp[i]).collect();
    let range = percentile_range(&temps);
    let mut img = image::RgbImage::from_pixel(w, h + BAR_H, image::Rgb(EMPTY));
    let mut lowest = vec![f64::INFINITY; (w * h) as usize];
    let mut filled = vec![false; (w * (h + BAR_H)) as usize];
    let to_px = |x: f64, y: f64| ((x - x0) * ppm, (y0 - y) * ppm);
    for &i in &sel {
        let (px, py) = to_px(xyz[i][0], xyz[i][1]);
        let (px, py) = ((px as u32).min(w - 1), (py as u32).min(h - 1));
        let k = (py * w + px) as usize;
        // Seen from below: the lowest surface of the slice in front.
        if xyz[i][2] < lowest[k] {
            lowest[k] = xyz[i][2];
            img.put_pixel(px, py, image::Rgb(colour(temp[i], range)));
            filled[k] = true;
        }
    }
    for f in filled.iter_mut().skip((w * h) as usize) {
        *f = true;
    }
    fill_holes(&mut img, &mut filled, 3);
    let mut markers = Vec::new();
    for e in truth.iter().filter(|e| e.centroid[2] >= z_min) {
        let (px, py) = to_px(e.centroid[0], e.centroid[1]);
        line(&mut img, (px - 6.0, py), (px + 6.0, py), TRUTH_MARKER);
        line(&mut img, (px, py - 6.0), (px, py + 6.0), TRUTH_MARKER);
        markers.push(Marker { element: e.element, kind: e.kind.clone(), truth: true, px, py });
    }
    for e in detected.iter().filter(|e| e.centroid[2] >= z_min) {
        let (px, py) = to_px(e.centroid[0], e.centroid[1]);
        let col = if e.kind == "hot" { HOT_MARKER } else { COLD_MARKER };
        for a in 0..72 {
            let (s, co) = (a as f64 * 5f64.to_radians()).sin_cos();
            for dr in [-0.5, 0.0, 0.5, 1.0] {
                put(&mut img, (px + (RING_PX + dr) * co).round() as i64, (py + (RING_PX + dr) * s).round() as i64, col);
            }
        }
        text(&mut img, (px + RING_PX + 3.0) as i64, (py - RING_PX - 4.0) as i64, &e.element.to_string(), 13, col);
        markers.push(Marker { element: e.element, kind: e.kind.clone(), truth: false, px, py });
    }
    colour_bar(&mut img, range);
    (img, CeilingView { room: room.to_string(), x0, y0, px_per_m: ppm, z_min, t_range_c: range, markers })
}

/// Renders every room of the run in `out` (or only `only_room`) into `dir`; returns the files.
pub fn render(out: &Path, dir: &Path, truth: Option<&Path>, only_room: Option<&str>, step_deg: f64) -> Result<Vec<PathBuf>> {
    if !(step_deg > 0.01 && step_deg <= 5.0) {
        return Err(Error::input(Path::new("--step-deg"), format!("{step_deg} is out of range (0.01, 5]")));
    }
    std::fs::create_dir_all(dir).map_err(|e| Error::output(dir, e))?;
    let truth_rows = match truth {
        Some(t) => read_truth_elements(&t.join("ground_truth").join("elements.csv"))?,
        None => Vec::new(),
    };
    let detected_rows = read_detected(out)?;
    let poses = read_scan_poses(out)?;
    let mut written = Vec::new();
    for (room, rdir) in partitions(&out.join("points"), "room=")? {
        if only_room.is_some_and(|r| r != room) {
            continue;
        }
        let pts = read_room(&rdir)?;
        written.extend(write_room(dir, &room, &pts.xyz, &pts.temp, rig_origin(&poses, &room), &detected_rows, &truth_rows, step_deg)?);
    }
    Ok(written)
}

/// The rig of a room: the mean LiDAR origin of its scans (rows of the scans table).
pub fn rig_origin(poses: &[(String, String, [f64; 16])], room: &str) -> [f64; 3] {
    let o: Vec<[f64; 3]> = poses.iter().filter(|p| p.0 == room).map(|p| [p.2[3], p.2[7], p.2[11]]).collect();
    let n = o.len().max(1) as f64;
    o.iter().fold([0.0; 3], |a, p| [a[0] + p[0] / n, a[1] + p[1] / n, a[2] + p[2] / n])
}

/// Writes one room's panorama, ceiling view and its marker JSON into `dir` from its points
/// with a temperature (`detected`, `truth`: elements of every room; the room's are drawn).
#[allow(clippy::too_many_arguments)]
pub fn write_room(
    dir: &Path,
    room: &str,
    xyz: &[[f64; 3]],
    temp: &[f32],
    origin: [f64; 3],
    detected: &[ElementRow],
    truth: &[ElementRow],
    step_deg: f64,
) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).map_err(|e| Error::output(dir, e))?;
    let save = |img: &image::RgbImage, name: String| -> Result<PathBuf> {
        let path = dir.join(name);
        crate::output::sink::write_atomic(&path, |f| img.write_to(f, image::ImageFormat::Png).map_err(|e| Error::output(&path, e)))?;
        Ok(path)
    };
    let mut written = vec![save(&panorama(xyz, temp, origin, step_deg), format!("panorama_{room}.png"))?];
    let in_room = |rows: &[ElementRow]| rows.iter().filter(|r| r.room == room).cloned().collect::<Vec<_>>();
    let (img, view) = ceiling(room, xyz, temp, &in_room(detected), &in_room(truth));
    written.push(save(&img, format!("ceiling_{room}.png"))?);
    let json = serde_json::to_vec_pretty(&view).map_err(|e| Error::Internal(e.to_string()))?;
    let jpath = dir.join(format!("ceiling_{room}.json"));
    crate::output::sink::write_atomic(&jpath, |f| std::io::Write::write_all(f, &json).map_err(|e| Error::output(&jpath, e)))?;
    written.push(jpath);
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colour_map_ends() {
        assert_eq!(colour(0.0, [0.0, 1.0]), [0, 0, 4]);
        assert_eq!(colour(5.0, [0.0, 1.0]), [252, 255, 164]);
    }
}
