//! Target extraction against the generator's ground truth: a campaign with 16 retro-reflective
//! heated targets per room; the TIR extrinsics perturbed by 1° and 3.7 cm; `calibrate targets`
//! must propose only true pairs (LiDAR centre and blob centroid close to the truth), and
//! `calibrate pnp` on them must bring the extrinsics back near the truth.
use nalgebra::{Matrix3, Rotation3, Vector3};
use std::collections::HashMap;
use thermoflow::config::edit::replace_keys;
use thermoflow::tools::calibrate::{extract_targets, pnp, TargetSearch};
use thermoflow_datasets::synth::{write_campaign, SynthConfig};
use thermoflow_operators::targets::Polarity;

fn read_csv(path: &std::path::Path) -> Vec<Vec<String>> {
    std::fs::read_to_string(path).unwrap().lines().skip(1).map(|l| l.split(',').map(str::to_string).collect()).collect()
}

fn rotation_deg(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    (((a * b.transpose()).trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
}

fn m3(r: &[[f64; 3]; 3]) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| r[i][j])
}

#[test]
fn targets_are_found_paired_and_recalibrate_the_tir_camera() {
    let t = tempfile::tempdir().unwrap();
    let c = t.path().join("campaign");
    let cfg = SynthConfig { rooms: 1, seed: 3, poses: 12, points_per_scan: 60_000, targets: 16, ..SynthConfig::default() };
    write_campaign(&c, &cfg).unwrap();
    let cal_path = c.join("calibration.toml");
    let truth = thermoflow::config::campaign::read_calibration(&cal_path).unwrap();
    let (r_true, t_true) = truth.tir.camera_from_lidar.matrix_parts();

    // True target centres in each scan's LiDAR frame.
    let centres: Vec<[f64; 3]> = read_csv(&c.join("ground_truth/targets.csv"))
        .iter()
        .map(|r| [r[2].parse().unwrap(), r[3].parse().unwrap(), r[4].parse().unwrap()])
        .collect();
    let mut lidar_from_room: HashMap<String, nalgebra::Matrix4<f64>> = HashMap::new();
    for r in read_csv(&c.join("ground_truth/poses.csv")) {
        let m = nalgebra::Matrix4::from_row_iterator(r[2..18].iter().map(|v| v.parse::<f64>().unwrap()));
        lidar_from_room.insert(r[1].clone(), m.try_inverse().unwrap());
    }

    // Perturb the TIR extrinsics.
    let dr = Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(Vector3::new(0.3, -1.0, 0.5)), 1f64.to_radians()).into_inner();
    let r_bad = dr * m3(&r_true);
    let t_bad = [t_true[0] + 0.03, t_true[1] - 0.02, t_true[2] + 0.01];
    let fmt_r = |m: &Matrix3<f64>| {
        format!("[{}]", (0..3).map(|i| format!("[{:?}, {:?}, {:?}]", m[(i, 0)], m[(i, 1)], m[(i, 2)])).collect::<Vec<_>>().join(", "))
    };
    let text = std::fs::read_to_string(&cal_path).unwrap();
    let text = replace_keys(
        &text,
        "cameras.tir",
        &[("rotation", fmt_r(&r_bad)), ("translation", format!("[{:?}, {:?}, {:?}]", t_bad[0], t_bad[1], t_bad[2]))],
    )
    .unwrap();
    std::fs::write(&cal_path, text).unwrap();

    let search = TargetSearch {
        camera: thermoflow::config::params::CameraName::Tir,
        rooms: vec![],
        scans: vec![],
        min_intensity: None,
        polarity: Polarity::Above,
        max_px: 40.0,
    };
    let report = extract_targets(&c, &search).unwrap();
    eprint!("{}", report.text());
    assert!(report.proposed.len() >= 10, "{}", report.proposed.len());
    let (mut worst_m, mut worst_px) = (0.0f64, 0.0f64);
    for p in &report.proposed {
        let m = lidar_from_room[&p.scan];
        let (d, truth_px) = centres
            .iter()
            .map(|q| {
                let l = m * nalgebra::Vector4::new(q[0], q[1], q[2], 1.0);
                let l = [l[0], l[1], l[2]];
                let d = ((l[0] - p.lidar[0]).powi(2) + (l[1] - p.lidar[1]).powi(2) + (l[2] - p.lidar[2]).powi(2)).sqrt();
                (d, truth.tir.camera.project(truth.tir.camera_from_lidar.apply(l)).ok())
            })
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .unwrap();
        let px = truth_px.map_or(f64::INFINITY, |q| (q.u - p.pixel[0]).hypot(q.v - p.pixel[1]));
        worst_m = worst_m.max(d);
        worst_px = worst_px.max(px);
    }
    eprintln!(
        "{} pairs, all true; LiDAR centre within {:.4} m of the truth, blob centroid within {:.3} px of the true centre's projection",
        report.proposed.len(),
        worst_m,
        worst_px
    );
    // Every pair is a true one: the LiDAR centre is that target's (targets are ≥ 0.8 m apart)
    // and the blob is where that target projects.
    assert!(worst_m < 0.03 && worst_px < 1.5, "{worst_m} {worst_px}");

    let csv = t.path().join("targets.csv");
    std::fs::write(&csv, report.csv()).unwrap();
    let fit = pnp(&cal_path, thermoflow::config::params::CameraName::Tir, &csv, 4.0, true).unwrap();
    let rot_before = rotation_deg(&r_bad, &m3(&r_true));
    let rot_after = rotation_deg(&m3(&fit.rotation), &m3(&r_true));
    let dist = |a: [f64; 3]| ((a[0] - t_true[0]).powi(2) + (a[1] - t_true[1]).powi(2) + (a[2] - t_true[2]).powi(2)).sqrt();
    eprintln!(
        "TIR extrinsics: rotation off {rot_before:.3}° → {rot_after:.3}°, translation off {:.4} m → {:.4} m; RMS {:.3} px over {} targets",
        dist(t_bad),
        dist(fit.translation),
        fit.rms_px,
        fit.targets.len()
    );
    assert!(rot_after < 0.25 && dist(fit.translation) < 0.025 && fit.rms_px < 1.0, "{rot_after} {}", dist(fit.translation));
}
