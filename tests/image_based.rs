//! Image-based campaigns (`thermoflow import colmap`, docs/image-based.md) against the
//! generator's truth: temperatures at the noise floor on the points a thermal view sees, the
//! scale from four control points, elements found; and the bad inputs a capture can have.
mod common;
use common::*;
use std::path::{Path, PathBuf};

fn pipeline() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines/image-based.toml")
}

fn synth(dir: &Path, view_points: &str) {
    let args = ["synth", "--out", dir.to_str().unwrap(), "--rooms", "1", "--views", "16", "--view-points", view_points, "--seed", "7"];
    let o = thermoflow(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

fn toml_f64(path: &Path, table: Option<&str>, key: &str) -> f64 {
    let v: toml::Table = toml::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let t = match table {
        Some(t) => v[t].as_table().unwrap().clone(),
        None => v,
    };
    t[key].as_float().unwrap()
}

#[test]
fn an_image_based_campaign_against_its_truth() {
    let t = tempfile::tempdir().unwrap();
    let c = t.path().join("c");
    synth(&c, "1500");
    let out = t.path().join("out");
    // Two workers, one room: the worker that holds it tests its views on both threads.
    let o = run(&c, &out, &["--pipeline", pipeline().to_str().unwrap(), "--workers", "2"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let summary = String::from_utf8_lossy(&o.stdout);
    assert!(summary.contains("image-based (16 views), in metres from control points"), "{summary}");
    // The views' rate beside the points' (16 views in well under 16 s).
    let time = summary.lines().find(|l| l.trim_start().starts_with("time")).expect("a time line");
    let views_per_s: f64 = time.split(", ").find_map(|f| f.strip_suffix(" views/s")).and_then(|v| v.parse().ok()).expect(time);
    assert!(views_per_s >= 1.0, "{time}");
    let e = thermoflow::tools::eval::evaluate(&out, &c).unwrap();
    eprintln!("{}", e.text());
    let cov = e.thermal_coverage.clone().expect("an image-based truth has tir_views");
    assert!(cov.seen > 15_000 && cov.share > 0.97, "{cov:?}");
    // 35 mK of sensor noise: MAE ≈ 0.8 σ = 0.028 K for one view; the median of several less.
    assert!(e.temperature_mae_k < 0.05, "MAE {}", e.temperature_mae_k);
    assert!(e.temperature_points as f64 > 0.97 * cov.seen as f64);
    assert!(e.mrre_deg < 0.05 && e.mrte_m < 0.005, "poses {} ° {} m", e.mrre_deg, e.mrte_m);
    // No view is a station's reference: the exact model's views share the one rotation the
    // control points leave, all of them counted.
    let split = &e.poses_by_room[0];
    assert!(e.poses_by_room.len() == 1 && split.scans == 16, "{:?}", e.poses_by_room);
    assert!(split.scatter_deg < 1e-3 && (split.common_rotation_deg - split.mrre_deg).abs() < 1e-3, "{split:?}");
    // A sparse capture (about 2 thermal views per point): the discs of the room's points hide
    // some points their neighbours' discs overhang (0.984 here; 0.993 with the views' meshes,
    // at a higher temperature error); the photo of the view that observed a point shows it.
    assert!(e.tir_visibility.accuracy > 0.98 && e.rgb_visibility.accuracy > 0.999, "{:?} {:?}", e.tir_visibility, e.rgb_visibility);
    assert!(e.elements.truth >= 2 && e.elements.precision >= 0.95 && e.elements.recall >= 0.95, "{:?}", e.elements);
    // The scale from 4 control points (2 mm of noise on their model coordinates) within 0.1 %.
    let fitted = toml_f64(&c.join("rooms/room00/room.toml"), Some("sfm"), "model_scale");
    let truth = 1.0 / toml_f64(&c.join("captures/room00/model_frame.toml"), None, "scale");
    assert!((fitted / truth - 1.0).abs() < 1e-3, "scale {fitted} against {truth}");
    // The run.json says where the room came from.
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("run.json")).unwrap()).unwrap();
    assert_eq!(report["image_based"][0]["scale"], "metric");
    assert_eq!(report["image_based"][0]["views"], 16);
    // Every point's reference view observed it: its photo is not tested for occlusion.
    assert_eq!(report["image_based"][0]["observed"], true);
    assert_eq!(report["counts"]["rgb_occluded"], 0);
    // The same tables with one worker (one thread).
    let one = run(&c, &t.path().join("one"), &["--pipeline", pipeline().to_str().unwrap(), "--workers", "1"]);
    assert!(one.status.success());
    assert_same_tables(&out, &t.path().join("one"));
}

#[test]
fn importing_a_capture_by_hand_and_its_bad_inputs() {
    let t = tempfile::tempdir().unwrap();
    let c = t.path().join("c");
    synth(&c, "400");
    let capture = c.join("captures/room00");
    let import = |campaign: &Path, room: &str, extra: &[&str]| {
        let mut args = vec!["import", "colmap", capture.to_str().unwrap(), "--campaign", campaign.to_str().unwrap(), "--room", room];
        args.extend_from_slice(extra);
        thermoflow(&args)
    };
    // The same room as synth imported it.
    let again = t.path().join("again");
    let o = import(&again, "room00", &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in files(&c.join("rooms/room00")) {
        let name = f.to_string_lossy().into_owned();
        if name.ends_with("room.toml") {
            continue;
        }
        assert!(
            std::fs::read(c.join("rooms/room00").join(&f)).unwrap() == std::fs::read(again.join("rooms/room00").join(&f)).unwrap(),
            "{name}"
        );
    }
    // A second room into the same campaign; the same room again is refused.
    let o = import(&again, "room01", &["--sparse", "--no-control"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("sparse points") && text.contains("arbitrary scale"), "{text}");
    let o = import(&again, "room01", &[]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("exists"));
    // Without control points the run says its tables are not in metres.
    let out = t.path().join("out");
    let o = run(&again, &out, &["--pipeline", pipeline().to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("room room01 is an image-based reconstruction without control points"));
    // Dense points with their fused.ply.vis and sparse points with their tracks: every point's
    // reference view observed it. Without the .vis, the views are the nearest, and the photo is
    // tested against its view's points.
    let observed = |campaign: &Path, room: &str| {
        let v: toml::Table =
            toml::from_str(&std::fs::read_to_string(campaign.join("rooms").join(room).join("room.toml")).unwrap()).unwrap();
        v["sfm"]["observed"].as_bool().unwrap()
    };
    assert!(observed(&c, "room00") && observed(&again, "room01"));
    let unseen = t.path().join("no-vis");
    copy_dir(&capture, &unseen);
    std::fs::remove_file(unseen.join("fused.ply.vis")).unwrap();
    let nv = t.path().join("nv");
    let o = thermoflow(&["import", "colmap", unseen.to_str().unwrap(), "--campaign", nv.to_str().unwrap(), "--room", "r"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!observed(&nv, "r"));
    let o = run(&nv, &t.path().join("nv-out"), &["--pipeline", pipeline().to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(t.path().join("nv-out/run.json")).unwrap()).unwrap();
    assert!(report["counts"]["rgb_occluded"].as_u64().unwrap() > 0, "{}", report["counts"]);
    // A photo missing, a thermal image unpaired: those views are left out, named, the rest goes on.
    let broken = t.path().join("broken");
    copy_dir(&capture, &broken);
    std::fs::remove_file(broken.join("images/v003.jpg")).unwrap();
    std::fs::remove_file(broken.join("thermal/v005.png")).unwrap();
    let mut args = vec!["import", "colmap", broken.to_str().unwrap()];
    let b = t.path().join("b");
    args.extend(["--campaign", b.to_str().unwrap(), "--room", "r"]);
    let o = thermoflow(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("left out: image 4 (v003.jpg)") && text.contains("v003.jpg"), "{text}");
    assert!(text.contains("left out: image 6 (v005.jpg): no thermal image paired"), "{text}");
    assert!(text.contains("14 views"), "{text}");
    // Degenerate control points: one line naming the file, nothing written.
    let cp = broken.join("control.csv");
    std::fs::write(&cp, "name,model_x,model_y,model_z,site_x,site_y,site_z\na,0,0,0,0,0,0\nb,1,1,1,2,2,2\nc,2,2,2,4,4,4\n").unwrap();
    let d = t.path().join("d");
    let o = thermoflow(&["import", "colmap", broken.to_str().unwrap(), "--campaign", d.to_str().unwrap(), "--room", "r"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("control.csv") && err.lines().count() == 1, "{err}");
    assert!(!d.exists(), "nothing written for a failed import");
    // No model at all.
    let o = thermoflow(&["import", "colmap", t.path().to_str().unwrap(), "--campaign", d.to_str().unwrap(), "--room", "r"]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("no COLMAP model"));
}

/// A 16-bit PNG of `from`'s pixels whose EXIF says it was taken at `seconds`.
fn thermal_taken_at(from: &Path, to: &Path, seconds: Option<f64>) {
    let img = image::open(from).unwrap().into_luma16();
    std::fs::write(to, thermoflow_datasets::exif_time::png16(img.width(), img.height(), img.as_raw(), seconds).unwrap()).unwrap();
}

#[test]
fn pairing_by_capture_time() {
    use thermoflow::input::capture_time::capture_time;
    use thermoflow_datasets::sfm::{CAPTURE_START_S, THERMAL_LAG_S, VIEW_INTERVAL_S};
    let t = tempfile::tempdir().unwrap();
    let c = t.path().join("c");
    synth(&c, "400");
    let capture = c.join("captures/room00");
    // The synthetic photos and thermal images carry their capture times.
    let photo = capture_time(&capture.join("images/v003.jpg")).unwrap().unwrap();
    assert!((photo.seconds - (CAPTURE_START_S + 3.0 * VIEW_INTERVAL_S)).abs() < 1e-6, "{photo:?}");
    assert_eq!(photo.text, "2026:03:02 10:00:06.00");
    let ir = capture_time(&capture.join("thermal/v003.png")).unwrap().unwrap();
    assert!((ir.seconds - photo.seconds - THERMAL_LAG_S).abs() < 1e-6, "{ir:?}");
    // Thermal images named by the camera's own counter, in another order, with a clock an
    // hour ahead; one of them has no capture time.
    let thermal = t.path().join("ir");
    std::fs::create_dir_all(&thermal).unwrap();
    for k in 0..16 {
        let taken = (k != 9).then_some(CAPTURE_START_S + 3600.0 + k as f64 * VIEW_INTERVAL_S + THERMAL_LAG_S);
        thermal_taken_at(&capture.join(format!("thermal/v{k:03}.png")), &thermal.join(format!("IR_{:04}.png", 500 - k)), taken);
    }
    let import = |campaign: &Path, extra: &[&str]| {
        let mut args = vec!["import", "colmap", capture.to_str().unwrap(), "--campaign", campaign.to_str().unwrap(), "--room", "r"];
        args.extend(["--thermal", thermal.to_str().unwrap(), "--pair-by", "time"]);
        args.extend_from_slice(extra);
        thermoflow(&args)
    };
    // Without the offset nothing pairs: one line that names the offset to try.
    let o = import(&t.path().join("a"), &[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.lines().count() == 1 && err.contains("--thermal-clock-offset-s 3600.200"), "{err}");
    assert!(!t.path().join("a").exists());
    let b = t.path().join("b");
    let o = import(&b, &["--thermal-clock-offset-s", "3600"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("15 views") && text.contains("largest time difference 0.200 s"), "{text}");
    assert!(text.contains("IR_0491.png: no capture time") && text.contains("image v009.jpg: no thermal image taken within 1 s"), "{text}");
    // Each view got the thermal image taken with it: the same pixels as its namesake.
    for k in (0..16).filter(|k| *k != 9) {
        let got = image::open(b.join(format!("rooms/r/scans/v{k:03}/tir.png"))).unwrap().into_luma16();
        let want = image::open(capture.join(format!("thermal/v{k:03}.png"))).unwrap().into_luma16();
        assert!(got == want, "view {k}");
    }
    // A tolerance below the lag pairs nothing.
    let o = import(&t.path().join("c2"), &["--thermal-clock-offset-s", "3600", "--max-pair-dt-s", "0.1"]);
    assert!(!o.status.success());
}
