//! Element recognition: the incremental (differential) clustering equals batch clustering
//! after every step of a seeded random sequence of scan insertions, replacements and
//! retractions; and the run writes elements tables that match the campaign's truth.
mod common;

use std::collections::BTreeMap;
use thermoflow::elements::{IncrementalClusters, ScanSelection, SelectedPoint, Selection};
use thermoflow_datasets::rng::Rng;
use thermoflow_operators::clustering::{components, same_partition, ClusterParams, Grid};
use thermoflow_operators::selection::Kind;

/// A scan's selected points: pieces of a few "elements" (clumps and thin strips) and noise.
fn random_scan(rng: &mut Rng, room: u32, scan: u32) -> ScanSelection {
    let mut points = Vec::new();
    let centres = [[0.5, 0.5, 2.9], [1.4, 0.5, 2.9], [0.5, 1.6, 2.9], [2.4, 1.0, 2.5]];
    for (e, c) in centres.iter().enumerate() {
        if rng.unit() < 0.35 {
            continue;
        }
        let kind = if e % 2 == 0 { Kind::Hot } else { Kind::Cold };
        let n = rng.int(20, 300);
        // A strip for element 3 (a pipe), patches otherwise; a random sub-window per scan.
        let (sx, sy) = if e == 3 { (0.04, 1.5) } else { (0.5, 0.5) };
        let (lo, hi) = (rng.range(0.0, 0.5), rng.range(0.5, 1.0));
        for _ in 0..n {
            let u = rng.range(lo, hi);
            let p = [c[0] + u * sx, c[1] + rng.unit() * sy, c[2] + rng.range(0.0, 0.02)];
            points.push(SelectedPoint { point: points.len() as u32, position: p, temperature_c: 30.0, kind });
        }
    }
    for _ in 0..rng.int(0, 30) {
        let p = [rng.range(0.0, 3.0), rng.range(0.0, 3.0), rng.range(0.0, 3.0)];
        let kind = if rng.unit() < 0.5 { Kind::Hot } else { Kind::Cold };
        points.push(SelectedPoint { point: points.len() as u32, position: p, temperature_c: 30.0, kind });
    }
    ScanSelection {
        room,
        scan,
        name: format!("s{scan:03}"),
        origin: [1.5, 1.5, 1.4],
        spacing_rad: 0.004,
        points: Selection { selected: points, unmeasured: Vec::new() },
    }
}

/// Batch clustering of every current point, per (room, kind), vs the incremental labels.
fn check(current: &BTreeMap<(u32, u32), ScanSelection>, inc: &IncrementalClusters, params: &ClusterParams, step: usize) -> u32 {
    let grid = Grid::new(params.radius_m);
    let labels = inc.labels();
    let mut groups: BTreeMap<(u32, Kind), Vec<[f64; 3]>> = BTreeMap::new();
    for sel in current.values() {
        for p in &sel.points.selected {
            groups.entry((sel.room, p.kind)).or_default().push(p.position);
        }
    }
    let mut n_clusters = 0;
    for ((room, kind), pts) in &groups {
        let batch = components(pts, params);
        n_clusters += batch.iter().flatten().max().map_or(0, |m| m + 1);
        // The incremental label of a point is its cube's; map labels to small ids to compare.
        let mut ids: BTreeMap<(u32, Kind, [i32; 3]), u32> = BTreeMap::new();
        let incremental: Vec<Option<u32>> = pts
            .iter()
            .map(|p| {
                labels.get(&(*room, *kind, grid.cell(p))).map(|l| {
                    let next = ids.len() as u32;
                    *ids.entry(*l).or_insert(next)
                })
            })
            .collect();
        assert!(same_partition(&batch, &incremental), "step {step}: room {room} {kind:?} partitions differ");
    }
    // Cubes of dropped clusters must not linger.
    let live: usize = groups.values().map(|pts| pts.len()).sum();
    assert!(labels.len() <= live, "step {step}");
    n_clusters
}

#[test]
fn incremental_equals_batch_under_random_edits() {
    for seed in [1u64, 2, 3] {
        timely::execute_directly(move |worker| {
            let params = ClusterParams { radius_m: 0.05, min_points: 50 };
            let mut inc = IncrementalClusters::new(worker, params);
            let mut rng = Rng::new(seed);
            let mut current: BTreeMap<(u32, u32), ScanSelection> = BTreeMap::new();
            let mut order: Vec<(u32, u32)> = (0..2).flat_map(|r| (0..10).map(move |s| (r, s))).collect();
            // Seeded shuffle of the arrival order.
            for i in (1..order.len()).rev() {
                order.swap(i, rng.int(0, i));
            }
            let mut clusters_seen = 0;
            for (step, (room, scan)) in order.into_iter().enumerate() {
                let sel = random_scan(&mut rng, room, scan);
                inc.upsert(&sel);
                current.insert((room, scan), sel);
                // Sometimes replace or retract an earlier scan.
                let r = rng.unit();
                if r < 0.3 && !current.is_empty() {
                    let keys: Vec<_> = current.keys().copied().collect();
                    let k = keys[rng.int(0, keys.len() - 1)];
                    let sel = random_scan(&mut rng, k.0, k.1);
                    inc.upsert(&sel);
                    current.insert(k, sel);
                } else if r < 0.45 {
                    let keys: Vec<_> = current.keys().copied().collect();
                    let k = keys[rng.int(0, keys.len() - 1)];
                    inc.retract(k.0, k.1);
                    current.remove(&k);
                }
                inc.settle(worker);
                clusters_seen += check(&current, &inc, &params, step);
            }
            assert!(clusters_seen > 20, "the sequence must exercise clusters: {clusters_seen}");
            // Retract everything: no cluster is left.
            for k in current.keys().copied().collect::<Vec<_>>() {
                inc.retract(k.0, k.1);
            }
            inc.settle(worker);
            assert!(inc.labels().is_empty());
        });
    }
}

#[test]
fn run_finds_the_elements_of_a_synthetic_campaign() {
    let out = tempfile::tempdir().unwrap();
    let campaign = common::campaign();
    let o = common::thermoflow(&["run", campaign.to_str().unwrap(), "--out", out.path().to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for room in ["room00", "room01"] {
        for table in ["elements", "element_points"] {
            assert!(out.path().join(table).join(format!("room={room}")).join("part-0.parquet").is_file(), "{table} {room}");
        }
    }
    let report = thermoflow::tools::eval::evaluate(out.path(), campaign).unwrap();
    let e = &report.elements;
    // A 3-pose, 4000-point campaign sees few elements well; those it reports are right.
    assert!(e.detected > 0 && e.truth > 0, "{e:?}");
    assert!(e.precision >= 0.99, "{e:?}");
    assert!(e.centroid_rmse_m <= 0.1, "{e:?}");
    // Pictures: both PNGs per room, the ceiling markers drawn where the table puts them.
    let pics = out.path().join("pics");
    let o = common::thermoflow(&[
        "render",
        "--out",
        out.path().to_str().unwrap(),
        "--dir",
        pics.to_str().unwrap(),
        "--truth",
        campaign.to_str().unwrap(),
        "--step-deg",
        "0.5",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mut rings = 0;
    for room in ["room00", "room01"] {
        let pano = image::open(pics.join(format!("panorama_{room}.png"))).unwrap();
        assert_eq!((pano.width(), pano.height()), (720, 360 + 40));
        let ceiling = image::open(pics.join(format!("ceiling_{room}.png"))).unwrap().to_rgb8();
        let view: serde_json::Value = serde_json::from_slice(&std::fs::read(pics.join(format!("ceiling_{room}.json"))).unwrap()).unwrap();
        let (x0, y0, ppm) = (view["x0"].as_f64().unwrap(), view["y0"].as_f64().unwrap(), view["px_per_m"].as_f64().unwrap());
        let table = read_elements(&out.path().join("elements").join(format!("room={room}")).join("part-0.parquet"));
        for m in view["markers"].as_array().unwrap().iter().filter(|m| !m["truth"].as_bool().unwrap()) {
            let id = m["element"].as_u64().unwrap() as u32;
            let (cx, cy, kind) = table.iter().find(|t| t.0 == id).map(|t| (t.1, t.2, t.3.clone())).expect("marker of a table element");
            let (px, py) = ((cx - x0) * ppm, (y0 - cy) * ppm);
            assert!((px - m["px"].as_f64().unwrap()).abs() < 1e-6 && (py - m["py"].as_f64().unwrap()).abs() < 1e-6);
            let colour = if kind == "hot" { thermoflow::tools::render::HOT_MARKER } else { thermoflow::tools::render::COLD_MARKER };
            // The ring's leftmost pixel (the right side may carry the number).
            let p = ceiling.get_pixel((px - thermoflow::tools::render::RING_PX).round() as u32, py.round() as u32).0;
            assert_eq!(p, colour, "{room} element {id}");
            rings += 1;
        }
    }
    assert!(rings > 0);
}

/// (element, cx, cy, kind) of an elements partition.
fn read_elements(path: &std::path::Path) -> Vec<(u32, f64, f64, String)> {
    use arrow_array::cast::AsArray;
    use arrow_array::types::{Float64Type, UInt32Type};
    let f = std::fs::File::open(path).unwrap();
    let r = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(f).unwrap().build().unwrap();
    let mut out = Vec::new();
    for b in r {
        let b = b.unwrap();
        let id = b.column_by_name("element").unwrap().as_primitive::<UInt32Type>().clone();
        let cx = b.column_by_name("cx").unwrap().as_primitive::<Float64Type>().clone();
        let cy = b.column_by_name("cy").unwrap().as_primitive::<Float64Type>().clone();
        let kind = b.column_by_name("kind").unwrap().as_string::<i32>().clone();
        for i in 0..b.num_rows() {
            out.push((id.value(i), cx.value(i), cy.value(i), kind.value(i).to_string()));
        }
    }
    out
}
