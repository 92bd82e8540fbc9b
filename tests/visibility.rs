//! Visibility against the generator's ground truth with the cameras 25 cm from the LiDAR:
//! the occlusion test must be right on almost every point and clearly beat no test at all.
mod common;
use common::*;
use std::path::Path;
use thermoflow_datasets::synth::{write_campaign, SynthConfig};

fn eval(campaign: &std::path::Path, out: &std::path::Path, pipeline: Option<&std::path::Path>) -> thermoflow::tools::eval::EvalReport {
    let mut extra = vec![];
    if let Some(p) = pipeline {
        extra = vec!["--pipeline", p.to_str().unwrap()];
    }
    let o = run(campaign, out, &extra);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    thermoflow::tools::eval::evaluate(out, campaign).unwrap()
}

#[test]
fn occlusion_test_against_truth_with_parallax() {
    let t = tempfile::tempdir().unwrap();
    let c = t.path().join("campaign");
    let cfg = SynthConfig {
        rooms: 1,
        seed: 31,
        poses: 5,
        points_per_scan: 12_000,
        rgb_size: (320, 180),
        tir_size: (232, 174),
        camera_offset_m: 0.25,
        ..SynthConfig::default()
    };
    write_campaign(&c, &cfg).unwrap();
    let on = eval(&c, &t.path().join("on"), None);
    let off_spec = spec_with(t.path(), "off", &[("rgb.occlusion", "false"), ("tir.occlusion", "false")]);
    let off = eval(&c, &t.path().join("off"), Some(&off_spec));
    let room_spec = Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines/trimodal-360-room.toml");
    let room = eval(&c, &t.path().join("room"), Some(&room_spec));
    // Occluders beyond the LiDAR's field of view, from the room's other scans.
    let unseen_spec = spec_with(t.path(), "unseen", &[("rgb.scope", "\"unseen\""), ("tir.scope", "\"unseen\"")]);
    let unseen = eval(&c, &t.path().join("unseen"), Some(&unseen_spec));
    eprintln!("unseen:        {}", unseen.text());
    for (name, u, a) in [("rgb", &unseen.rgb_visibility, &on.rgb_visibility), ("tir", &unseen.tir_visibility, &on.tir_visibility)] {
        assert!(u.precision >= a.precision && u.accuracy >= a.accuracy - 2e-4, "{name}: unseen {u:?} vs scan {a:?}");
    }
    // The same tables with one worker as with two.
    let one = run(&c, &t.path().join("unseen1"), &["--pipeline", unseen_spec.to_str().unwrap(), "--workers", "1"]);
    assert!(one.status.success(), "{}", String::from_utf8_lossy(&one.stderr));
    let two = run(&c, &t.path().join("unseen2"), &["--pipeline", unseen_spec.to_str().unwrap(), "--workers", "2"]);
    assert!(two.status.success(), "{}", String::from_utf8_lossy(&two.stderr));
    let parquet = |d: &Path| files(d).into_iter().filter(|f| f.extension().is_some_and(|e| e == "parquet")).collect::<Vec<_>>();
    let (a, b) = (t.path().join("unseen1"), t.path().join("unseen2"));
    assert_eq!(parquet(&a), parquet(&b));
    assert!(parquet(&a).len() >= 5, "{:?}", parquet(&a));
    for f in parquet(&a) {
        assert!(std::fs::read(a.join(&f)).unwrap() == std::fs::read(b.join(&f)).unwrap(), "{} differs", f.display());
    }
    eprintln!("occlusion on:  {}", on.text());
    eprintln!("occlusion off: {}", off.text());
    eprintln!("room + bilinear: {}", room.text());
    for (name, a, b) in [("rgb", &on.rgb_visibility, &off.rgb_visibility), ("tir", &on.tir_visibility, &off.tir_visibility)] {
        assert!(a.accuracy >= 0.995, "{name}: {}", a.accuracy);
        assert!(a.precision > b.precision + 0.01, "{name}: occlusion test must remove false positives: {} vs {}", a.precision, b.precision);
    }
    assert!(room.tir_visibility.accuracy >= 0.995 && room.rgb_visibility.accuracy >= 0.995);
    // Edge-aware bilinear sampling does not cost accuracy in temperature.
    assert!(room.temperature_mae_k <= on.temperature_mae_k * 1.05, "{} vs {}", room.temperature_mae_k, on.temperature_mae_k);
}

/// Per point of one scan's partition: temperature_c (None when null).
fn temperatures(path: &std::path::Path) -> Vec<Option<f32>> {
    use arrow_array::cast::AsArray;
    use arrow_array::types::Float32Type;
    let f = std::fs::File::open(path).unwrap();
    let mut out = Vec::new();
    for b in parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(f).unwrap().build().unwrap() {
        out.extend(b.unwrap().column_by_name("temperature_c").unwrap().as_primitive::<Float32Type>().iter());
    }
    out
}

/// One scan's TIR image is wrong everywhere (+3000 counts, like a failed NUC): with median
/// fusion, its points that other scans' cameras see take a right view's value: the points
/// fusion changes are right (within 1 K of the truth).
#[test]
fn median_fusion_outvotes_a_wrong_image() {
    let t = tempfile::tempdir().unwrap();
    let c = t.path().join("campaign");
    let cfg = SynthConfig { rooms: 1, seed: 5, poses: 12, points_per_scan: 20_000, ..SynthConfig::default() };
    write_campaign(&c, &cfg).unwrap();
    let tir = c.join("rooms/room00/scans/s006/tir.png");
    let mut img = image::open(&tir).unwrap().into_luma16();
    img.pixels_mut().for_each(|p| p.0[0] = p.0[0].saturating_add(3000));
    img.save(&tir).unwrap();
    let spec = |name: &str, fusion: &str| spec_with(t.path(), name, &[("tir.scope", "\"room\""), ("tir.fusion", &format!("\"{fusion}\""))]);
    let scan = |out: &str| temperatures(&t.path().join(out).join("points/room=room00/scan=s006/part-0.parquet"));
    let truth = temperatures(&c.join("ground_truth/points/room=room00/scan=s006/part-0.parquet"));
    for (name, fusion) in [("off", "off"), ("median", "median")] {
        let o = run(&c, &t.path().join(name), &["--pipeline", spec(name, fusion).to_str().unwrap()]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let (off, median) = (scan("off"), scan("median"));
    let (mut changed, mut right) = (0, 0);
    for ((a, b), t) in off.iter().zip(&median).zip(&truth) {
        assert_eq!(a.is_some(), b.is_some(), "fusion never changes which points have a temperature");
        if let (Some(a), Some(b), Some(t)) = (a, b, t) {
            assert!(*a > t + 5.0, "every own value is wrong: {a} vs truth {t}");
            if a != b {
                changed += 1;
                right += usize::from((b - t).abs() < 1.0);
            }
        }
    }
    eprintln!("median fusion: {changed} points changed, {right} within 1 K of the truth");
    assert!(changed > 500, "{changed}");
    assert!(right as f64 >= 0.99 * changed as f64, "{right} of {changed}");
}

/// Per point of the campaign (room, scan, point order): (temperature_c, tir_visible) of a
/// points table under `dir` (a run's `points`, or the truth's `ground_truth/points`).
fn thermal_columns(dir: &std::path::Path, scans: &[(String, String)]) -> Vec<(Option<f32>, bool)> {
    use arrow_array::cast::AsArray;
    use arrow_array::types::Float32Type;
    let mut out = Vec::new();
    for (room, scan) in scans {
        let path = dir.join(format!("room={room}/scan={scan}/part-0.parquet"));
        for b in thermoflow::output::read::read_batches(&path).unwrap() {
            let t = b.column_by_name("temperature_c").unwrap().as_primitive::<Float32Type>();
            let v = b.column_by_name("tir_visible").unwrap().as_boolean();
            out.extend(t.iter().zip(v.iter()).map(|(t, v)| (t, v.unwrap())));
        }
    }
    out
}

/// A point whose TIR pixel sees the surface across an edge (a light's rim, a pipe on a wall)
/// gets no temperature rather than one kelvins off: with the edge test off, dozens of truly
/// visible points are more than 1 K off; with the default `edge_k` almost none, for under 1 %
/// of the visible points flagged (counted in run.json), and a lower MAE. The occluder test
/// (`occluder_k`) then takes the temperature from points the depth test calls visible beside
/// a silhouette that hold the occluder's: fewer points with a temperature more than 1 K off,
/// for a few more flagged.
#[test]
fn thermal_edges_get_no_temperature() {
    let t = tempfile::tempdir().unwrap();
    let c = t.path().join("campaign");
    let cfg = SynthConfig { rooms: 1, seed: 5, poses: 8, points_per_scan: 30_000, camera_offset_m: 0.25, ..SynthConfig::default() };
    write_campaign(&c, &cfg).unwrap();
    let scans: Vec<(String, String)> = (0..cfg.poses).map(|k| ("room00".to_string(), format!("s{k:03}"))).collect();
    let truth = thermal_columns(&c.join("ground_truth/points"), &scans);
    let off_spec = spec_with(t.path(), "off", &[("temperature.edge_k", "\"off\""), ("temperature.occluder_k", "\"off\"")]);
    let edge_spec = spec_with(t.path(), "edge", &[("temperature.occluder_k", "\"off\"")]);
    let mut figures = Vec::new();
    let mut over_1k = Vec::new();
    for (name, spec) in [("off", Some(off_spec.as_path())), ("edge", Some(edge_spec.as_path())), ("on", None)] {
        let out = t.path().join(name);
        let ev = eval(&c, &out, spec);
        let ours = thermal_columns(&out.join("points"), &scans);
        assert_eq!(ours.len(), truth.len());
        let both: Vec<_> = ours.iter().zip(&truth).filter(|(o, t)| o.1 && t.1).collect();
        let off_by_1k = both.iter().filter(|(o, t)| o.0.is_some_and(|x| (x - t.0.unwrap()).abs() > 1.0)).count();
        let flagged = ours.iter().filter(|o| o.1 && o.0.is_none()).count();
        let run: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("run.json")).unwrap()).unwrap();
        let null = &run["counts"]["null_temperature"];
        let counted = ["thermal_edge", "formula_undefined", "occluder_edge"].map(|k| null[k].as_u64().unwrap());
        assert_eq!(flagged as u64, counted.iter().sum::<u64>());
        assert!(name == "on" || counted[2] == 0, "{name}: the occluder test is off");
        // eval's own counts: every truly visible point, those without a temperature, and the
        // points > 1 K off among all with one (the truly visible ones counted here among them).
        assert_eq!(ev.tir_truly_visible, truth.iter().filter(|t| t.1).count() as u64);
        assert_eq!(ev.tir_truly_visible_without_temperature, ours.iter().zip(&truth).filter(|(o, t)| t.1 && o.0.is_none()).count() as u64);
        assert!(ev.temperature_over_1k_points >= off_by_1k as u64, "{} vs {off_by_1k}", ev.temperature_over_1k_points);
        eprintln!(
            "edge test {name}: {off_by_1k} of {} truly visible points > 1 K off, {flagged} flagged, MAE {:.4} K",
            both.len(),
            ev.temperature_mae_k
        );
        eprintln!("  {} of all points with a temperature > 1 K off", ev.temperature_over_1k_points);
        figures.push((off_by_1k, flagged, both.len(), ev.temperature_mae_k));
        over_1k.push(ev.temperature_over_1k_points);
    }
    let ((off_bad, off_flagged, _, off_mae), (on_bad, on_flagged, n, on_mae)) = (figures[0], figures[1]);
    assert!(off_bad >= 20 && off_flagged == 0, "the campaign has too few edge points to test: {off_bad}");
    assert!((on_bad as f64) <= (1e-4 * n as f64).max(2.0), "{on_bad} of {n} still more than 1 K off");
    assert!(on_flagged > 0 && (on_flagged as f64) < 0.01 * n as f64, "{on_flagged} of {n} flagged");
    assert!(on_mae < off_mae, "{on_mae} vs {off_mae}");
    // The occluder test on top of the edge test.
    let ((_, edge_flagged, _, _), (_, all_flagged, _, _)) = (figures[1], figures[2]);
    assert!(over_1k[2] < over_1k[1], "occluder test: {} > 1 K off against {} without", over_1k[2], over_1k[1]);
    assert!(
        all_flagged > edge_flagged && ((all_flagged - edge_flagged) as f64) < 0.002 * n as f64,
        "{all_flagged} vs {edge_flagged} flagged"
    );
}
