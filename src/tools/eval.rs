//! `thermoflow eval`: metrics of a run's tables against a synthetic campaign's ground truth
//! (docs/campaign-format.md): visibility per camera, temperature MAE, pose errors, overlap ratio, element
//! precision, recall and centroid RMSE.
use crate::error::{Error, Result};
use crate::output::read::{column, partitions, read_batches};
use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Float64Type, Int32Type, UInt32Type};
use arrow_array::Array;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;
use thermoflow_operators::metrics::{common_rotation, overlap_ratio, pose_error, world_rotation_error, BinaryCounts};

/// Overlap-ratio distances (docs/campaign-format.md), metres.
pub const OVERLAP_LAMBDAS_M: [f64; 3] = [0.05, 0.10, 0.15];

/// Visibility figures of one camera.
#[derive(Debug, Clone, Default, Serialize)]
pub struct VisibilityMetrics {
    /// Share of points whose flag equals the truth.
    pub accuracy: f64,
    /// Of the points called visible, the share truly visible.
    pub precision: f64,
    /// Of the truly visible points, the share called visible.
    pub recall: f64,
    /// Points compared.
    pub points: u64,
}

impl From<BinaryCounts> for VisibilityMetrics {
    fn from(c: BinaryCounts) -> Self {
        VisibilityMetrics { accuracy: c.accuracy(), precision: c.precision(), recall: c.recall(), points: c.tp + c.fp + c.tn + c.fn_ }
    }
}

/// All metrics of a run.
#[derive(Debug, Clone, Default, Serialize)]
pub struct EvalReport {
    /// Scans compared.
    pub scans: u64,
    /// RGB visibility.
    pub rgb_visibility: VisibilityMetrics,
    /// TIR visibility.
    pub tir_visibility: VisibilityMetrics,
    /// RGB visibility of points within 10 px of an occlusion edge (when the truth says).
    pub rgb_visibility_near_edges: Option<VisibilityMetrics>,
    /// TIR visibility of points within 10 px of an occlusion edge.
    pub tir_visibility_near_edges: Option<VisibilityMetrics>,
    /// Mean |T − T_true| over points with a temperature, K.
    pub temperature_mae_k: f64,
    /// The same per input label.
    pub temperature_mae_k_by_label: BTreeMap<i32, f64>,
    /// Points with a temperature.
    pub temperature_points: u64,
    /// Of those, points more than 1 K from the truth (another surface's temperature, mostly).
    pub temperature_over_1k_points: u64,
    /// temperature_over_1k_points / temperature_points.
    pub temperature_over_1k_share: f64,
    /// Points the TIR camera truly sees (truth tir_visible).
    pub tir_truly_visible: u64,
    /// Of those, points without a temperature (out of view or occluded by our test, or
    /// flagged: the thermal-edge test, no valid raw count).
    pub tir_truly_visible_without_temperature: u64,
    /// tir_truly_visible_without_temperature / tir_truly_visible.
    pub tir_truly_visible_without_temperature_share: f64,
    /// Mean rotation error over scans, degrees.
    pub mrre_deg: f64,
    /// Mean translation error over scans, metres.
    pub mrte_m: f64,
    /// Per room, the rotation error its scans share and their scatter about it.
    pub poses_by_room: Vec<RoomPoseError>,
    /// Overlap ratio per λ (keys "0.05", "0.10", "0.15"), over all rooms' reference points.
    pub overlap_ratio: BTreeMap<String, f64>,
    /// Element recognition against ground_truth/elements.csv.
    pub elements: ElementMetrics,
    /// Image-based truths (a `tir_views` column): how many points some thermal view truly
    /// sees, and how many of those got a temperature.
    pub thermal_coverage: Option<ThermalCoverage>,
}

/// A room's pose errors split into what its scans share and what is each scan's own: a
/// registration that aligns the scans with each other but turns them all together (about the
/// yaw axis, where only the reference scan's overlaps hold the station) shows a large common
/// rotation and a small scatter.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RoomPoseError {
    /// Room name.
    pub room: String,
    /// Scans compared.
    pub scans: u64,
    /// Mean rotation error of its scans, degrees.
    pub mrre_deg: f64,
    /// The mean of its scans' world-frame rotation errors (rotation vectors), the reference scan
    /// (yaw 0, pitch 0) left out: its angle, degrees…
    pub common_rotation_deg: f64,
    /// …and its axis's angle from the world's vertical (0 for a turn about it), degrees.
    pub common_axis_from_vertical_deg: f64,
    /// RMS distance of each scan's rotation error from that mean, degrees.
    pub scatter_deg: f64,
}

/// Thermal view coverage of an image-based campaign.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ThermalCoverage {
    /// Points.
    pub points: u64,
    /// Points at least one thermal view truly sees.
    pub seen: u64,
    /// Of those, points with a temperature.
    pub seen_with_temperature: u64,
    /// seen_with_temperature / seen.
    pub share: f64,
    /// Mean number of thermal views that truly see a seen point.
    pub mean_views: f64,
}

/// Element detection figures: a detection matches a true element of the same room and kind
/// whose centroid is within [`ELEMENT_MATCH_M`]; pairs are taken closest first, one to one.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ElementMetrics {
    /// Detected elements.
    pub detected: u64,
    /// True elements.
    pub truth: u64,
    /// Matched pairs.
    pub matched: u64,
    /// matched / detected (1 when nothing was detected).
    pub precision: f64,
    /// matched / truth (1 when there is no true element).
    pub recall: f64,
    /// Root mean squared centroid distance of the matched pairs, metres.
    pub centroid_rmse_m: f64,
    /// Detections without a match.
    pub false_positives: Vec<ElementRow>,
    /// True elements without a match.
    pub missed: Vec<ElementRow>,
    /// The matched pairs, largest centroid error first.
    pub matches: Vec<ElementMatch>,
}

/// A detection and the true element it matched.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ElementMatch {
    /// Room.
    pub room: String,
    /// "hot" or "cold".
    pub kind: String,
    /// The detection's number within the room (the `elements` table's `element`).
    pub detected: u32,
    /// The true element's number (`ground_truth/elements.csv`).
    pub truth: u32,
    /// Detected minus true centroid, room frame, metres.
    pub offset_m: [f64; 3],
    /// Its length, metres.
    pub distance_m: f64,
}

/// Match distance of the element metrics (docs/campaign-format.md), metres.
pub const ELEMENT_MATCH_M: f64 = 0.5;

/// Matched elements the text report lists, largest centroid error first (`--json` has all).
pub const LARGEST_ERRORS_SHOWN: usize = 3;

/// An element as a table or the ground truth lists it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ElementRow {
    /// Room.
    pub room: String,
    /// Number within the room.
    pub element: u32,
    /// "hot" or "cold".
    pub kind: String,
    /// Centroid, room frame.
    pub centroid: [f64; 3],
}

/// The elements of a run's `elements` tables (none when the run wrote none).
pub fn read_detected(out: &Path) -> Result<Vec<ElementRow>> {
    let mut rows = Vec::new();
    let dir = out.join("elements");
    if !dir.is_dir() {
        return Ok(rows);
    }
    for (room, rdir) in partitions(&dir, "room=")? {
        let path = rdir.join("part-0.parquet");
        for b in read_batches(&path)? {
            let element = column(&path, &b, "element")?.as_primitive::<UInt32Type>();
            let kind = column(&path, &b, "kind")?.as_string::<i32>();
            let c: Vec<_> =
                ["cx", "cy", "cz"].iter().map(|n| column(&path, &b, n).map(|a| a.as_primitive::<Float64Type>())).collect::<Result<_>>()?;
            for i in 0..b.num_rows() {
                rows.push(ElementRow {
                    room: room.clone(),
                    element: element.value(i),
                    kind: kind.value(i).to_string(),
                    centroid: [c[0].value(i), c[1].value(i), c[2].value(i)],
                });
            }
        }
    }
    Ok(rows)
}

/// The true elements of `ground_truth/elements.csv` (docs/campaign-format.md).
pub fn read_truth_elements(path: &Path) -> Result<Vec<ElementRow>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::input(path, e))?;
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let c: Vec<f64> = f.iter().skip(3).filter_map(|v| v.parse().ok()).collect();
        let element = f.get(1).and_then(|v| v.parse().ok());
        let (Some(element), true) = (element, f.len() == 6 && c.len() == 3) else {
            return Err(Error::input(path, format!("line {}: expected room,element,kind,cx,cy,cz", i + 1)));
        };
        rows.push(ElementRow { room: f[0].to_string(), element, kind: f[2].to_string(), centroid: [c[0], c[1], c[2]] });
    }
    Ok(rows)
}

/// Precision, recall and centroid RMSE of `detected` against `truth` (struct doc).
pub fn match_elements(detected: &[ElementRow], truth: &[ElementRow]) -> ElementMetrics {
    let dist = |a: &[f64; 3], b: &[f64; 3]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (i, d) in detected.iter().enumerate() {
        for (j, t) in truth.iter().enumerate() {
            let e = dist(&d.centroid, &t.centroid);
            if d.room == t.room && d.kind == t.kind && e <= ELEMENT_MATCH_M {
                pairs.push((e, i, j));
            }
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    let (mut used_d, mut used_t) = (vec![false; detected.len()], vec![false; truth.len()]);
    let (mut matched, mut sq) = (0u64, 0.0);
    let mut matches = Vec::new();
    for (e, i, j) in pairs {
        if !used_d[i] && !used_t[j] {
            used_d[i] = true;
            used_t[j] = true;
            matched += 1;
            sq += e * e;
            let (d, t) = (&detected[i], &truth[j]);
            matches.push(ElementMatch {
                room: d.room.clone(),
                kind: d.kind.clone(),
                detected: d.element,
                truth: t.element,
                offset_m: [0, 1, 2].map(|k| d.centroid[k] - t.centroid[k]),
                distance_m: e,
            });
        }
    }
    // Largest error first; ties in the order the pairs were taken.
    matches.sort_by(|a, b| b.distance_m.total_cmp(&a.distance_m));
    let ratio = |a: u64, b: usize| if b == 0 { 1.0 } else { a as f64 / b as f64 };
    ElementMetrics {
        detected: detected.len() as u64,
        truth: truth.len() as u64,
        matched,
        precision: ratio(matched, detected.len()),
        recall: ratio(matched, truth.len()),
        centroid_rmse_m: if matched == 0 { 0.0 } else { (sq / matched as f64).sqrt() },
        false_positives: detected.iter().zip(&used_d).filter(|(_, u)| !**u).map(|(d, _)| d.clone()).collect(),
        missed: truth.iter().zip(&used_t).filter(|(_, u)| !**u).map(|(t, _)| t.clone()).collect(),
        matches,
    }
}

/// One row of a run's scans table, as the metrics read it.
struct ScanRow {
    room: String,
    scan: String,
    /// The scan was recorded at yaw 0, pitch 0.
    at_zero: bool,
    /// lidar_to_world, row-major.
    pose: [f64; 16],
}

/// Every row of a run's scans table.
fn read_scan_rows(out: &Path) -> Result<Vec<ScanRow>> {
    let path = out.join("scans").join("part-0.parquet");
    let mut rows = Vec::new();
    for b in read_batches(&path)? {
        let room = column(&path, &b, "room")?.as_string::<i32>();
        let scan = column(&path, &b, "scan")?.as_string::<i32>();
        let yaw = column(&path, &b, "yaw_deg")?.as_primitive::<Float64Type>();
        let pitch = column(&path, &b, "pitch_deg")?.as_primitive::<Float64Type>();
        let m = column(&path, &b, "lidar_to_world")?.as_list::<i32>();
        for i in 0..b.num_rows() {
            let vals = m.value(i);
            let Ok(pose) = <[f64; 16]>::try_from(vals.as_primitive::<Float64Type>().values().to_vec()) else {
                return Err(Error::input(&path, format!("row {i}: lidar_to_world must hold 16 values")));
            };
            let at_zero = yaw.value(i) == 0.0 && pitch.value(i) == 0.0;
            rows.push(ScanRow { room: room.value(i).to_string(), scan: scan.value(i).to_string(), at_zero, pose });
        }
    }
    Ok(rows)
}

/// (room, scan, lidar_to_world row-major) of every row of a run's scans table.
pub fn read_scan_poses(out: &Path) -> Result<Vec<(String, String, [f64; 16])>> {
    Ok(read_scan_rows(out)?.into_iter().map(|r| (r.room, r.scan, r.pose)).collect())
}

/// The scans that define their stations' frames (room, scan): a room's one scan recorded at
/// yaw 0, pitch 0. A room with several such scans (the views of an image-based room, which no
/// head turns) has none.
fn reference_scans(rows: &[ScanRow]) -> std::collections::BTreeSet<(&str, &str)> {
    let mut at_zero: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
    for r in rows.iter().filter(|r| r.at_zero) {
        at_zero.entry(&r.room).or_default().push(&r.scan);
    }
    at_zero.into_iter().filter(|(_, scans)| scans.len() == 1).map(|(room, scans)| (room, scans[0])).collect()
}

/// Computes the metrics of the run in `out` against `truth`'s ground_truth folder.
pub fn evaluate(out: &Path, truth: &Path) -> Result<EvalReport> {
    let gt = truth.join("ground_truth");
    if !gt.is_dir() {
        return Err(Error::input(&gt, "no ground truth (only synthetic campaigns have one)"));
    }
    let mut report = EvalReport::default();
    let (mut rgb, mut tir) = (BinaryCounts::default(), BinaryCounts::default());
    let (mut rgb_edge, mut tir_edge) = (BinaryCounts::default(), BinaryCounts::default());
    let mut have_edges = true;
    let (mut abs_sum, mut n_temp) = (0.0f64, 0u64);
    let mut by_label: BTreeMap<i32, (f64, u64)> = BTreeMap::new();
    let mut clouds: BTreeMap<String, Vec<[f64; 3]>> = BTreeMap::new();
    let mut coverage: Option<ThermalCoverage> = None;
    for (room, rdir) in partitions(&out.join("points"), "room=")? {
        for (scan, sdir) in partitions(&rdir, "scan=")? {
            let ours_path = sdir.join("part-0.parquet");
            let truth_path = gt.join("points").join(format!("room={room}")).join(format!("scan={scan}")).join("part-0.parquet");
            let ours = read_batches(&ours_path)?;
            let theirs = read_batches(&truth_path)?;
            let mut t_temp = Vec::new();
            let (mut t_rgb, mut t_tir) = (Vec::new(), Vec::new());
            let (mut e_rgb, mut e_tir) = (Vec::new(), Vec::new());
            let mut t_views: Vec<u32> = Vec::new();
            for b in &theirs {
                if let Some(c) = b.column_by_name("tir_views") {
                    t_views.extend(
                        c.as_primitive_opt::<UInt32Type>()
                            .ok_or_else(|| Error::input(&truth_path, "tir_views is not uint32"))?
                            .values()
                            .iter()
                            .copied(),
                    );
                }
                t_temp.extend(column(&truth_path, b, "temperature_c")?.as_primitive::<Float32Type>().values().iter().copied());
                t_rgb.extend(column(&truth_path, b, "rgb_visible")?.as_boolean().iter().map(|v| v.unwrap_or(false)));
                t_tir.extend(column(&truth_path, b, "tir_visible")?.as_boolean().iter().map(|v| v.unwrap_or(false)));
                match (b.column_by_name("rgb_near_edge"), b.column_by_name("tir_near_edge")) {
                    (Some(r), Some(t)) => {
                        e_rgb.extend(r.as_boolean().iter().map(|v| v.unwrap_or(false)));
                        e_tir.extend(t.as_boolean().iter().map(|v| v.unwrap_or(false)));
                    }
                    _ => have_edges = false,
                }
            }
            let cloud = clouds.entry(room.clone()).or_default();
            for b in &ours {
                let point = column(&ours_path, b, "point")?.as_primitive::<UInt32Type>();
                let xyz: Vec<_> = ["x", "y", "z"]
                    .iter()
                    .map(|c| column(&ours_path, b, c).map(|a| a.as_primitive::<Float64Type>()))
                    .collect::<Result<_>>()?;
                let rv = column(&ours_path, b, "rgb_visible")?.as_boolean();
                let tv = column(&ours_path, b, "tir_visible")?.as_boolean();
                let temp = column(&ours_path, b, "temperature_c")?.as_primitive::<Float32Type>();
                let label = column(&ours_path, b, "label")?.as_primitive::<Int32Type>();
                for i in 0..b.num_rows() {
                    let p = point.value(i) as usize;
                    if p >= t_temp.len() {
                        return Err(Error::input(&truth_path, format!("has no row for point {p}")));
                    }
                    cloud.push([xyz[0].value(i), xyz[1].value(i), xyz[2].value(i)]);
                    rgb.add(rv.value(i), t_rgb[p]);
                    tir.add(tv.value(i), t_tir[p]);
                    if have_edges && e_rgb[p] {
                        rgb_edge.add(rv.value(i), t_rgb[p]);
                    }
                    if have_edges && e_tir[p] {
                        tir_edge.add(tv.value(i), t_tir[p]);
                    }
                    if let Some(&v) = t_views.get(p) {
                        let c = coverage.get_or_insert_with(ThermalCoverage::default);
                        c.points += 1;
                        if v > 0 {
                            c.seen += 1;
                            c.mean_views += v as f64;
                            c.seen_with_temperature += u64::from(temp.is_valid(i));
                        }
                    }
                    if t_tir[p] {
                        report.tir_truly_visible += 1;
                        report.tir_truly_visible_without_temperature += u64::from(!temp.is_valid(i));
                    }
                    if temp.is_valid(i) {
                        let e = (temp.value(i) as f64 - t_temp[p] as f64).abs();
                        abs_sum += e;
                        n_temp += 1;
                        report.temperature_over_1k_points += u64::from(e > 1.0);
                        if label.is_valid(i) {
                            let s = by_label.entry(label.value(i)).or_default();
                            s.0 += e;
                            s.1 += 1;
                        }
                    }
                }
            }
            report.scans += 1;
        }
    }
    report.rgb_visibility = rgb.into();
    report.tir_visibility = tir.into();
    if have_edges {
        report.rgb_visibility_near_edges = Some(rgb_edge.into());
        report.tir_visibility_near_edges = Some(tir_edge.into());
    }
    report.temperature_points = n_temp;
    report.thermal_coverage = coverage.map(|c| ThermalCoverage {
        share: c.seen_with_temperature as f64 / c.seen.max(1) as f64,
        mean_views: c.mean_views / c.seen.max(1) as f64,
        ..c
    });
    report.temperature_mae_k = abs_sum / n_temp.max(1) as f64;
    report.temperature_over_1k_share = report.temperature_over_1k_points as f64 / n_temp.max(1) as f64;
    report.tir_truly_visible_without_temperature_share =
        report.tir_truly_visible_without_temperature as f64 / report.tir_truly_visible.max(1) as f64;
    report.temperature_mae_k_by_label = by_label.into_iter().map(|(k, (s, n))| (k, s / n.max(1) as f64)).collect();
    // Poses.
    let poses_path = gt.join("poses.csv");
    let text = std::fs::read_to_string(&poses_path).map_err(|e| Error::input(&poses_path, e))?;
    let mut truth_poses = BTreeMap::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let m: Vec<f64> = f.iter().skip(2).filter_map(|v| v.parse().ok()).collect();
        if f.len() != 18 || m.len() != 16 {
            return Err(Error::input(&poses_path, format!("line {}: expected room,scan and 16 numbers", i + 1)));
        }
        truth_poses.insert((f[0].to_string(), f[1].to_string()), <[f64; 16]>::try_from(m).expect("16 values"));
    }
    let (mut rre, mut rte, mut n_pose) = (0.0, 0.0, 0u64);
    // Per room: the scans' angle errors and world rotation errors.
    let mut by_room: BTreeMap<String, (Vec<f64>, Vec<[f64; 3]>)> = BTreeMap::new();
    let rows = read_scan_rows(out)?;
    let references = reference_scans(&rows);
    for row in &rows {
        if let Some(t) = truth_poses.get(&(row.room.clone(), row.scan.clone())) {
            let (r, tr) = pose_error(&row.pose, t);
            rre += r;
            rte += tr;
            n_pose += 1;
            let e = by_room.entry(row.room.clone()).or_default();
            e.0.push(r);
            // The reference keeps its pose by definition: what the others share is measured
            // against it.
            if !references.contains(&(row.room.as_str(), row.scan.as_str())) {
                e.1.push(world_rotation_error(&row.pose, t));
            }
        }
    }
    report.mrre_deg = rre / n_pose.max(1) as f64;
    report.mrte_m = rte / n_pose.max(1) as f64;
    report.poses_by_room = by_room
        .into_iter()
        .filter_map(|(room, (angles, errors))| {
            let (mean, scatter) = common_rotation(&errors)?;
            let norm = (mean[0] * mean[0] + mean[1] * mean[1] + mean[2] * mean[2]).sqrt();
            Some(RoomPoseError {
                room,
                scans: angles.len() as u64,
                mrre_deg: angles.iter().sum::<f64>() / angles.len() as f64,
                common_rotation_deg: norm.to_degrees(),
                common_axis_from_vertical_deg: if norm > 0.0 { (mean[2].abs() / norm).clamp(0.0, 1.0).acos().to_degrees() } else { 0.0 },
                scatter_deg: scatter.to_degrees(),
            })
        })
        .collect();
    // Overlap ratio against the reference ("TLS") cloud (image-based truths have none).
    let truth_has_no_reference = !gt.join("reference").is_dir();
    let mut hits = [0.0f64; 3];
    let mut n_ref = 0usize;
    for (room, cloud) in &clouds {
        let ref_path = gt.join("reference").join(format!("room={room}")).join("part-0.parquet");
        if !ref_path.is_file() && truth_has_no_reference {
            continue;
        }
        let mut reference = Vec::new();
        for b in read_batches(&ref_path)? {
            let c: Vec<_> =
                ["x", "y", "z"].iter().map(|n| column(&ref_path, &b, n).map(|a| a.as_primitive::<Float64Type>())).collect::<Result<_>>()?;
            reference.extend((0..b.num_rows()).map(|i| [c[0].value(i), c[1].value(i), c[2].value(i)]));
        }
        let or = overlap_ratio(&reference, cloud, &OVERLAP_LAMBDAS_M);
        for k in 0..3 {
            hits[k] += or[k] * reference.len() as f64;
        }
        n_ref += reference.len();
    }
    if n_ref > 0 {
        report.overlap_ratio = OVERLAP_LAMBDAS_M.iter().zip(hits).map(|(l, h)| (format!("{l:.2}"), h / n_ref as f64)).collect();
    }
    // Elements: only the rooms this run processed.
    let detected = read_detected(out)?;
    let truth_elements: Vec<ElementRow> =
        read_truth_elements(&gt.join("elements.csv"))?.into_iter().filter(|t| clouds.contains_key(&t.room)).collect();
    report.elements = match_elements(&detected, &truth_elements);
    Ok(report)
}

impl EvalReport {
    /// Human-readable lines.
    pub fn text(&self) -> String {
        let v = |n: &str, m: &VisibilityMetrics| {
            format!(
                "  {n} visibility  accuracy {:.4}, precision {:.4}, recall {:.4} ({} points)\n",
                m.accuracy, m.precision, m.recall, m.points
            )
        };
        let mut s = format!("scans compared   {}\n", self.scans);
        s += &v("rgb", &self.rgb_visibility);
        s += &v("tir", &self.tir_visibility);
        if let (Some(r), Some(t)) = (&self.rgb_visibility_near_edges, &self.tir_visibility_near_edges) {
            s += &v("rgb edge", r);
            s += &v("tir edge", t);
        }
        s += &format!("  temperature MAE {:.4} K over {} points\n", self.temperature_mae_k, self.temperature_points);
        s += &format!(
            "  temperature > 1 K off: {} points ({:.2e}); truly TIR-visible without a temperature: {} of {} ({:.4})\n",
            self.temperature_over_1k_points,
            self.temperature_over_1k_share,
            self.tir_truly_visible_without_temperature,
            self.tir_truly_visible,
            self.tir_truly_visible_without_temperature_share
        );
        for (l, m) in &self.temperature_mae_k_by_label {
            s += &format!("    label {l:>2}: {m:.4} K\n");
        }
        s += &format!("  poses           mRRE {:.4}°, mRTE {:.4} m\n", self.mrre_deg, self.mrte_m);
        for r in &self.poses_by_room {
            s += &format!(
                "    {}: mRRE {:.4}°: the scans turned together by {:.4}° (axis {:.1}° from vertical), each about that by {:.4}° RMS\n",
                r.room, r.mrre_deg, r.common_rotation_deg, r.common_axis_from_vertical_deg, r.scatter_deg
            );
        }
        if self.overlap_ratio.is_empty() {
            s += "  overlap ratio   (no reference cloud in the truth)";
        } else {
            s += &format!(
                "  overlap ratio   {}",
                self.overlap_ratio.iter().map(|(k, v)| format!("OR({k}) = {v:.3}")).collect::<Vec<_>>().join(", ")
            );
        }
        if let Some(c) = &self.thermal_coverage {
            s += &format!(
                "\n  thermal views   {} of {} points seen by ≥ 1 thermal view ({:.2} views each), {:.4} of them with a temperature",
                c.seen, c.points, c.mean_views, c.share
            );
        }
        let e = &self.elements;
        s += &format!(
            "\n  elements        precision {:.3}, recall {:.3}, centroid RMSE {:.3} m ({} detected, {} true, {} matched)",
            e.precision, e.recall, e.centroid_rmse_m, e.detected, e.truth, e.matched
        );
        for m in e.matches.iter().take(LARGEST_ERRORS_SHOWN) {
            let o = m.offset_m;
            s += &format!(
                "\n    off by {:.3} m  {} {} element {} (true {}): ({:+.3}, {:+.3}, {:+.3})",
                m.distance_m, m.room, m.kind, m.detected, m.truth, o[0], o[1], o[2]
            );
        }
        for (what, rows) in [("false positive", &e.false_positives), ("missed        ", &e.missed)] {
            for r in rows {
                let c = r.centroid;
                s += &format!("\n    {what} {} {} at ({:.2}, {:.2}, {:.2})", r.room, r.kind, c[0], c[1], c[2]);
            }
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(room: &str, element: u32, kind: &str, c: [f64; 3]) -> ElementRow {
        ElementRow { room: room.into(), element, kind: kind.into(), centroid: c }
    }

    #[test]
    fn matches_are_one_to_one_by_room_and_kind_and_listed_worst_first() {
        let truth = [
            row("r0", 0, "hot", [0.0, 0.0, 2.8]),
            row("r0", 1, "cold", [2.0, 0.0, 2.8]),
            row("r1", 0, "hot", [0.0, 0.0, 2.8]),
            row("r1", 1, "hot", [5.0, 5.0, 2.8]),
        ];
        let detected = [
            // r0's hot element, 3 cm off; a cold detection 10 cm from r0's cold element.
            row("r0", 0, "hot", [0.03, 0.0, 2.8]),
            row("r0", 1, "cold", [2.0, 0.1, 2.8]),
            // Near r0's hot element but in r1: matches r1's element 0, 1 cm off.
            row("r1", 0, "hot", [0.0, -0.01, 2.8]),
            // A second detection beside r1's element 0: that one is taken (false positive).
            row("r1", 1, "hot", [0.0, 0.2, 2.8]),
            // The wrong kind beside r1's element 1: no match.
            row("r1", 2, "cold", [5.0, 5.0, 2.8]),
        ];
        let m = match_elements(&detected, &truth);
        assert_eq!((m.detected, m.truth, m.matched), (5, 4, 3));
        let order: Vec<(&str, u32, u32)> = m.matches.iter().map(|x| (x.room.as_str(), x.detected, x.truth)).collect();
        assert_eq!(order, [("r0", 1, 1), ("r0", 0, 0), ("r1", 0, 0)]);
        let worst = &m.matches[0];
        assert!((worst.distance_m - 0.1).abs() < 1e-12 && (worst.offset_m[1] - 0.1).abs() < 1e-12, "{worst:?}");
        assert_eq!(m.matches[2].offset_m.map(|v| (v * 1e3).round()), [0.0, -10.0, 0.0]);
        let rmse = ((0.1f64.powi(2) + 0.03f64.powi(2) + 0.01f64.powi(2)) / 3.0).sqrt();
        assert!((m.centroid_rmse_m - rmse).abs() < 1e-12);
        assert_eq!(m.false_positives.iter().map(|r| (r.room.as_str(), r.element)).collect::<Vec<_>>(), [("r1", 1), ("r1", 2)]);
        assert_eq!(m.missed.iter().map(|r| (r.room.as_str(), r.element)).collect::<Vec<_>>(), [("r1", 1)]);
    }
}
