//! `synth --head-offset/--head-tilt`: the head as built differs from calibration.toml's design
//! values, as the seed's hardware did. Registration from the design values then shows pose
//! errors of the seed's order (seed 000: mRRE 2.24°, mRTE 0.14 m, OR(0.05) 0.62), while the
//! same campaign with an exact head registers exactly; ground_truth/rig.toml holds the truth.
mod common;
use thermoflow_datasets::synth::{write_campaign, SynthConfig};

fn pose_errors(head_offset_m: f64, head_tilt_deg: f64) -> thermoflow::eval::EvalReport {
    let t = tempfile::tempdir().unwrap();
    let c = t.path().join("campaign");
    let cfg =
        SynthConfig { rooms: 1, seed: 51, poses: 12, points_per_scan: 10_000, head_offset_m, head_tilt_deg, ..SynthConfig::default() };
    write_campaign(&c, &cfg).unwrap();
    let rig = std::fs::read_to_string(c.join("ground_truth/rig.toml")).unwrap();
    assert!(rig.contains("yaw_axis_point_m"));
    let out = t.path().join("out");
    let o = common::run(&c, &out, &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    thermoflow::eval::evaluate(&out, &c).unwrap()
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
