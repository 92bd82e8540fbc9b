//! `synth --head-offset/--head-tilt`: the head as built differs from calibration.toml's design
//! values, as the seed's hardware did. Registration from the design values then shows pose
//! errors of the seed's order (seed 000: mRRE 2.24°, mRTE 0.14 m, OR(0.05) 0.62), while the
//! same campaign with an exact head registers exactly; ground_truth/rig.toml holds the truth.
mod common;
use thermoflow_datasets::synth::{write_campaign, SynthConfig};

/// Runs `pipeline` (a file of `pipelines/`; the default pipeline when None) on `campaign` into
/// `out`, and evaluates the output against the campaign's truth.
fn run_and_evaluate(campaign: &std::path::Path, out: &std::path::Path, pipeline: Option<&str>) -> thermoflow::tools::eval::EvalReport {
    let spec = pipeline.map(|p| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines").join(p).display().to_string());
    let args: Vec<&str> = spec.iter().flat_map(|s| ["--pipeline", s.as_str()]).collect();
    let o = common::run(campaign, out, &args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    thermoflow::tools::eval::evaluate(out, campaign).unwrap()
}

fn pose_errors(head_offset_m: f64, head_tilt_deg: f64) -> thermoflow::tools::eval::EvalReport {
    let t = tempfile::tempdir().unwrap();
    let c = t.path().join("campaign");
    let cfg =
        SynthConfig { rooms: 1, seed: 51, poses: 12, points_per_scan: 10_000, head_offset_m, head_tilt_deg, ..SynthConfig::default() };
    write_campaign(&c, &cfg).unwrap();
    let rig = std::fs::read_to_string(c.join("ground_truth/rig.toml")).unwrap();
    assert!(rig.contains("yaw_axis_point_m"));
    run_and_evaluate(&c, &t.path().join("out"), None)
}

/// Seed 51, 12 scans of 40 k points, the head built 3 cm / 1.5° off, with the given angle
/// encoder error (degrees).
fn head_off_campaign(dir: &std::path::Path, angle_noise_deg: f64) -> std::path::PathBuf {
    let c = dir.join("campaign");
    let cfg = SynthConfig {
        rooms: 1,
        seed: 51,
        poses: 12,
        points_per_scan: 40_000,
        head_offset_m: 0.03,
        head_tilt_deg: 1.5,
        angle_noise_deg,
        ..SynthConfig::default()
    };
    write_campaign(&c, &cfg).unwrap();
    c
}

#[test]
fn design_values_of_a_head_built_off_show_the_seeds_errors() {
    let exact = pose_errors(0.0, 0.0);
    let off = pose_errors(0.03, 1.5);
    eprintln!(
        "exact head: mRRE {:.4}°, mRTE {:.4} m; head off by 3 cm / 1.5°: mRRE {:.3}°, mRTE {:.4} m, OR(0.05) {:.3} (exact {:.3})",
        exact.mrre_deg, exact.mrte_m, off.mrre_deg, off.mrte_m, off.overlap_ratio["0.05"], exact.overlap_ratio["0.05"]
    );
    assert!(exact.mrre_deg < 1e-6 && exact.mrte_m < 1e-6);
    assert!(off.mrre_deg > 1.0 && off.mrte_m > 0.02 && off.overlap_ratio["0.05"] < exact.overlap_ratio["0.05"] - 0.1);
}

/// Self-calibration: the head's axes from the scans' overlaps recover the head as built
/// (axis directions within 0.1°, axis lines within 5 mm), and registering with them brings
/// the poses to mRRE ≤ 0.2°, mRTE ≤ 0.01 m.
#[test]
fn head_self_calibration_recovers_the_head_as_built() {
    let t = tempfile::tempdir().unwrap();
    let c = head_off_campaign(t.path(), 0.0);
    let report = thermoflow::stages::head::calibrate_head(&c, &[]).unwrap();
    let truth = {
        let text = std::fs::read_to_string(c.join("ground_truth/rig.toml")).unwrap();
        let v: toml::Table = toml::from_str(&text).unwrap();
        let g = |k: &str| -> [f64; 3] {
            let a = v[k].as_array().unwrap();
            [0, 1, 2].map(|i| a[i].as_float().unwrap())
        };
        [g("yaw_axis"), g("yaw_axis_point_m"), g("pitch_axis"), g("pitch_axis_point_m")]
    };
    use thermoflow_operators::registration::{axis_angle_deg as angle, distance_to_axis_m};
    let off_line = |axis: [f64; 3], p: [f64; 3], q: [f64; 3]| distance_to_axis_m(axis, q, p);
    let e = report.estimated;
    let dirs = [angle(e[0], truth[0]), angle(e[2], truth[2])];
    let lines = [off_line(truth[0], e[1], truth[1]), off_line(truth[2], e[3], truth[3])];
    let before = [angle(report.design[0], truth[0]), angle(report.design[2], truth[2])];
    let before_l = [off_line(truth[0], report.design[1], truth[1]), off_line(truth[2], report.design[3], truth[3])];
    eprintln!(
        "head: yaw axis {:.3}° → {:.4}°, line {:.4} → {:.4} m; pitch axis {:.3}° → {:.4}°, line {:.4} → {:.4} m; residual RMS {:.4} → {:.4} m over {} pairs",
        before[0], dirs[0], before_l[0], lines[0], before[1], dirs[1], before_l[1], lines[1], report.rms_before_m, report.rms_after_m, report.pairs
    );
    // The pipeline stage does the same within a run, calibration.toml untouched.
    let ev = run_and_evaluate(&c, &t.path().join("staged"), Some("trimodal-360-selfcal.toml"));
    eprintln!("trimodal-360-selfcal: mRRE {:.4}°, mRTE {:.4} m, OR(0.05) {:.3}", ev.mrre_deg, ev.mrte_m, ev.overlap_ratio["0.05"]);
    assert!(ev.mrre_deg <= 0.2 && ev.mrte_m <= 0.01, "{} {}", ev.mrre_deg, ev.mrte_m);
    report.write(&c.join("calibration.toml")).unwrap();
    let ev = run_and_evaluate(&c, &t.path().join("out"), None);
    eprintln!(
        "registered with the estimated head: mRRE {:.4}°, mRTE {:.4} m, OR(0.05) {:.3}",
        ev.mrre_deg, ev.mrte_m, ev.overlap_ratio["0.05"]
    );
    assert!(dirs.iter().all(|d| *d < 0.1) && lines.iter().all(|l| *l < 0.005), "{dirs:?} {lines:?}");
    assert!(ev.mrre_deg <= 0.2 && ev.mrte_m <= 0.01, "{} {}", ev.mrre_deg, ev.mrte_m);
}

/// Angle encoder errors (`synth --angle-noise`): each scan's true yaw and pitch differ from the
/// recorded ones by 0.2° (σ), which no head model reproduces. The ICP stage (pipeline
/// trimodal-360-icp: the self-calibrated head, then multi-view point-to-plane ICP of the
/// room's scans) brings the poses within mRRE 0.2° and mRTE 1 cm and below the head alone.
#[test]
fn icp_refinement_absorbs_angle_encoder_errors() {
    let t = tempfile::tempdir().unwrap();
    let c = head_off_campaign(t.path(), 0.2);
    // The self-calibrated head alone (the stage's first step), measured against the truth.
    let campaign = thermoflow::config::campaign::Campaign::open(&c).unwrap();
    let room = &campaign.rooms[0];
    // poses.csv: room ← LiDAR, row-major 4×4, in the room's scan order.
    let truth: Vec<[f64; 16]> = std::fs::read_to_string(c.join("ground_truth/poses.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| <[f64; 16]>::try_from(l.split(',').skip(2).map(|v| v.parse().unwrap()).collect::<Vec<f64>>()).unwrap())
        .collect();
    let mean_error = |poses: &[[f64; 16]]| {
        let e: Vec<(f64, f64)> = poses.iter().zip(&truth).map(|(a, b)| thermoflow_operators::metrics::pose_error(a, b)).collect();
        (e.iter().map(|x| x.0).sum::<f64>() / e.len() as f64, e.iter().map(|x| x.1).sum::<f64>() / e.len() as f64)
    };
    let (st, errors) = thermoflow::stages::head::load_station(room);
    assert!(errors.is_empty());
    let design = thermoflow::stages::head::read_head(&c.join("calibration.toml")).unwrap();
    let h = thermoflow::stages::head::head_of(&st, &design).unwrap();
    let rig = thermoflow_operators::rig::RigAxes::new(h.axes[0], h.axes[1], h.axes[2], h.axes[3]).unwrap();
    let head: Vec<[f64; 16]> =
        st.angles.iter().map(|(y, p)| (room.room_from_world * rig.world_from_lidar(*y, *p)).to_row_major()).collect();
    let e_head = mean_error(&head);
    // The pipeline stage end to end.
    let ev = run_and_evaluate(&c, &t.path().join("out"), Some("trimodal-360-icp.toml"));
    eprintln!(
        "encoder errors 0.2°: self-calibrated head mRRE {:.4}°, mRTE {:.4} m; trimodal-360-icp (head + ICP) {:.4}°, {:.4} m, OR(0.05) {:.3}",
        e_head.0, e_head.1, ev.mrre_deg, ev.mrte_m, ev.overlap_ratio["0.05"]
    );
    assert!(ev.mrre_deg <= 0.2 && ev.mrte_m <= 0.01, "{} {}", ev.mrre_deg, ev.mrte_m);
    assert!(ev.mrre_deg < 0.7 * e_head.0, "ICP does not improve on the head: {e_head:?} → {}", ev.mrre_deg);
}

/// Where the head is exact and the angles true, registering costs nothing: the head estimated
/// from the scans fits them no better than the design, so the design head is kept (run.json
/// says so) and the poses stay within 0.02° and 1 mm of the truth, the registration issue's
/// figures (25 scans of 15 k points; with the estimated head kept they were 0.031° and 0.7 mm,
/// the estimated pitch axis's own error).
#[test]
fn encoder_registration_keeps_exact_poses() {
    let t = tempfile::tempdir().unwrap();
    let c = t.path().join("campaign");
    let cfg = SynthConfig { rooms: 1, seed: 7, poses: 25, points_per_scan: 15_000, ..SynthConfig::default() };
    write_campaign(&c, &cfg).unwrap();
    let out = t.path().join("out");
    let ev = run_and_evaluate(&c, &out, Some("trimodal-360-encoders.toml"));
    eprintln!("exact head and angles: trimodal-360-encoders mRRE {:.4}°, mRTE {:.5} m", ev.mrre_deg, ev.mrte_m);
    assert!(ev.mrre_deg <= 0.02 && ev.mrte_m <= 0.001, "{}° {} m", ev.mrre_deg, ev.mrte_m);
    let run: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("run.json")).unwrap()).unwrap();
    assert_eq!(run["registration"][0]["head_estimated"], false, "{}", run["registration"][0]);
    assert_eq!(run["registration"][0]["head_tilt_deg"], serde_json::json!([0.0, 0.0]));
}

/// Encoder errors of a degree on a head built 4 cm / 2° off (25 scans of 15 k points): pipeline
/// trimodal-360-encoders estimates the head and each scan's yaw and pitch correction together,
/// pinned by the scan at yaw 0 / pitch 0, and reports them per scan in run.json. The head's
/// design poses are degrees off; the registered ones within 0.45° and 5 mm (0.35° and 0.8 mm
/// measured: what is left is the station's rotation about the yaw axis, which only the
/// reference scan's overlaps pin), every scan held by its pairs at the LiDAR's noise.
#[test]
fn encoder_registration_recovers_degree_errors() {
    let t = tempfile::tempdir().unwrap();
    let c = t.path().join("campaign");
    let cfg = SynthConfig {
        rooms: 1,
        seed: 7,
        poses: 25,
        points_per_scan: 15_000,
        head_offset_m: 0.04,
        head_tilt_deg: 2.0,
        angle_noise_deg: 1.0,
        ..SynthConfig::default()
    };
    write_campaign(&c, &cfg).unwrap();
    let before = run_and_evaluate(&c, &t.path().join("design"), None);
    let out = t.path().join("out");
    let ev = run_and_evaluate(&c, &out, Some("trimodal-360-encoders.toml"));
    eprintln!(
        "encoder errors 1°, head 4 cm / 2°: design poses mRRE {:.3}°, mRTE {:.4} m; trimodal-360-encoders {:.4}°, {:.4} m, OR(0.05) {:.3}",
        before.mrre_deg, before.mrte_m, ev.mrre_deg, ev.mrte_m, ev.overlap_ratio["0.05"]
    );
    assert!(before.mrre_deg > 1.0, "the campaign's errors are too small to test: {}", before.mrre_deg);
    assert!(ev.mrre_deg <= 0.45 && ev.mrte_m <= 0.005, "{}° {} m", ev.mrre_deg, ev.mrte_m);
    // What is left is one turn of the scans together (eval's split of the room's error); the
    // design poses' errors are each scan's own.
    let (split, design) = (&ev.poses_by_room[0], &before.poses_by_room[0]);
    eprintln!(
        "shared turn {:.4}° (axis {:.1}° from vertical), each scan about it {:.4}°; design poses {:.3}° about {:.3}°",
        split.common_rotation_deg, split.common_axis_from_vertical_deg, split.scatter_deg, design.scatter_deg, design.common_rotation_deg
    );
    assert_eq!(ev.poses_by_room.len(), 1);
    assert!(split.scatter_deg < 0.05 && split.scatter_deg < 0.2 * split.common_rotation_deg, "{split:?}");
    assert!(split.common_axis_from_vertical_deg < 10.0, "{split:?}");
    assert!(design.scatter_deg > 1.0, "{design:?}");
    let run: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("run.json")).unwrap()).unwrap();
    let reg = &run["registration"][0];
    // A head 2° off is estimated, not replaced by the design.
    assert_eq!(reg["head_estimated"], true, "{reg}");
    let scans = reg["scans"].as_array().unwrap();
    assert_eq!(scans.len(), 25);
    assert_eq!(scans.iter().filter(|s| s["reference"] == true).count(), 1);
    assert!(
        scans.iter().all(|s| s["held"] == false && s["rms_m"].as_f64().unwrap() < 0.01 && s["pairs"].as_u64().unwrap() > 100),
        "{scans:?}"
    );
    assert!(reg["rms_after_m"].as_f64().unwrap() < 0.5 * reg["rms_before_m"].as_f64().unwrap());
    // Corrections of the encoders' size were applied.
    assert!(scans.iter().any(|s| s["yaw_correction_deg"].as_f64().unwrap().abs() > 0.3));
    // The registration table holds the same, one row per scan.
    use arrow_array::cast::AsArray;
    use arrow_array::types::Float64Type;
    let batches = thermoflow::output::read::read_batches(&out.join("registration/part-0.parquet")).unwrap();
    let rows: Vec<(String, f64, bool)> = batches
        .iter()
        .flat_map(|b| {
            let scan = b.column_by_name("scan").unwrap().as_string::<i32>().clone();
            let yaw = b.column_by_name("yaw_correction_deg").unwrap().as_primitive::<Float64Type>().clone();
            let reference = b.column_by_name("reference").unwrap().as_boolean().clone();
            (0..b.num_rows()).map(move |i| (scan.value(i).to_string(), yaw.value(i), reference.value(i)))
        })
        .collect();
    assert_eq!(rows.len(), 25);
    for s in scans {
        let row = rows.iter().find(|r| r.0 == s["scan"].as_str().unwrap()).unwrap();
        assert_eq!((row.1, row.2), (s["yaw_correction_deg"].as_f64().unwrap(), s["reference"] == true), "{row:?}");
    }
}
