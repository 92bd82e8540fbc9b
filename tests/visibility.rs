//! Visibility against the generator's ground truth with the cameras 25 cm from the LiDAR:
//! the occlusion test must be right on almost every point and clearly beat no test at all.
mod common;
use common::*;
use thermoflow_datasets::synth::{write_campaign, SynthConfig};

fn eval(campaign: &std::path::Path, out: &std::path::Path, pipeline: Option<&std::path::Path>) -> thermoflow::eval::EvalReport {
    let mut extra = vec![];
    if let Some(p) = pipeline {
        extra = vec!["--pipeline", p.to_str().unwrap()];
    }
    let o = run(campaign, out, &extra);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    thermoflow::eval::evaluate(out, campaign).unwrap()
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
    let off_spec = t.path().join("off.toml");
    std::fs::write(&off_spec, "[visibility.rgb]\nocclusion = false\n[visibility.tir]\nocclusion = false\n").unwrap();
    let off = eval(&c, &t.path().join("off"), Some(&off_spec));
    let room_spec = t.path().join("room.toml");
    std::fs::write(
        &room_spec,
        "[visibility.rgb]\nscope = \"room\"\n[visibility.tir]\nscope = \"room\"\n[sampling]\nmethod = \"bilinear\"\n",
    )
    .unwrap();
    let room = eval(&c, &t.path().join("room"), Some(&room_spec));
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
