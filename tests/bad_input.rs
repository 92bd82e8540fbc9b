//! Bad inputs: each gives a one-line error naming the file; the run either stops with a
//! non-zero exit or skips that scan and lists it in run.json; never a panic or a partial file.
mod common;
use common::*;
use std::path::Path;

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Asserts a fatal one-line error naming `file`.
fn assert_fatal(o: &std::process::Output, file: &Path) {
    assert!(!o.status.success(), "expected failure");
    let err = stderr(o);
    let lines: Vec<&str> = err.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(lines.len(), 1, "one error line expected:\n{err}");
    assert!(lines[0].contains(&file.display().to_string()), "error does not name {}: {}", file.display(), lines[0]);
    assert!(!err.contains("panicked"), "{err}");
}

/// Asserts the run succeeded, skipped exactly `room/scan` naming `file`, and wrote no partition
/// for it and no temporary files.
fn assert_skipped(o: &std::process::Output, out: &Path, room: &str, scan: &str, file: &Path, cause: &str) {
    assert!(o.status.success(), "run failed: {}", stderr(o));
    assert!(!stderr(o).contains("panicked"));
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("run.json")).unwrap()).unwrap();
    let skipped = report["skipped"].as_array().unwrap();
    assert_eq!(skipped.len(), 1, "{skipped:?}");
    assert_eq!(skipped[0]["room"], room);
    assert_eq!(skipped[0]["scan"], scan);
    let err = skipped[0]["error"].as_str().unwrap();
    assert!(!err.contains('\n'), "{err}");
    assert!(err.contains(&file.display().to_string()), "error does not name {}: {err}", file.display());
    assert!(err.contains(cause), "error lacks '{cause}': {err}");
    assert!(!out.join(format!("points/room={room}/scan={scan}")).exists());
    let all = files(out);
    assert!(all.iter().all(|f| !f.to_string_lossy().ends_with(".tmp")), "{all:?}");
    // The other scans were processed.
    assert_eq!(report["counts"]["scans_processed"].as_u64().unwrap(), report["counts"]["scans"].as_u64().unwrap() - 1);
}

fn scan_dir(c: &Path, room: &str, scan: &str) -> std::path::PathBuf {
    c.join("rooms").join(room).join("scans").join(scan)
}

#[test]
fn truncated_ply_is_skipped() {
    let t = tempfile::tempdir().unwrap();
    let c = copy_campaign(t.path());
    let f = scan_dir(&c, "room00", "s001").join("lidar.ply");
    let bytes = std::fs::read(&f).unwrap();
    std::fs::write(&f, &bytes[..bytes.len() / 2]).unwrap();
    let out = t.path().join("out");
    assert_skipped(&run(&c, &out, &[]), &out, "room00", "s001", &f, "truncated");
}

#[test]
fn lying_vertex_count_is_skipped() {
    let t = tempfile::tempdir().unwrap();
    let c = copy_campaign(t.path());
    let f = scan_dir(&c, "room01", "s000").join("lidar.ply");
    let bytes = std::fs::read(&f).unwrap();
    let n = small_config().points_per_scan;
    // Same digit count, so the body stays where it was: the header now claims fewer vertices.
    let (from, to) = (format!("element vertex {n}\n"), format!("element vertex {}\n", n - 10));
    let at = bytes.windows(from.len()).position(|w| w == from.as_bytes()).unwrap();
    let mut patched = bytes.clone();
    patched[at..at + to.len()].copy_from_slice(to.as_bytes());
    std::fs::write(&f, patched).unwrap();
    let out = t.path().join("out");
    assert_skipped(&run(&c, &out, &[]), &out, "room01", "s000", &f, "declares 3990 vertices");
}

#[test]
fn eight_bit_tir_is_skipped() {
    let t = tempfile::tempdir().unwrap();
    let c = copy_campaign(t.path());
    let f = scan_dir(&c, "room00", "s002").join("tir.png");
    let img = image::open(&f).unwrap().to_luma8();
    img.save(&f).unwrap();
    let out = t.path().join("out");
    assert_skipped(&run(&c, &out, &[]), &out, "room00", "s002", &f, "16-bit");
}

#[test]
fn wrong_image_size_is_skipped() {
    let t = tempfile::tempdir().unwrap();
    let c = copy_campaign(t.path());
    let f = scan_dir(&c, "room00", "s000").join("rgb.png");
    let img = image::open(&f).unwrap().to_rgb8();
    image::imageops::resize(&img, 100, 50, image::imageops::FilterType::Nearest).save(&f).unwrap();
    let out = t.path().join("out");
    assert_skipped(&run(&c, &out, &[]), &out, "room00", "s000", &f, "calibration says 320×180");
}

#[test]
fn nan_coordinates_are_skipped() {
    let t = tempfile::tempdir().unwrap();
    let c = copy_campaign(t.path());
    let f = scan_dir(&c, "room01", "s002").join("lidar.ply");
    let mut bytes = std::fs::read(&f).unwrap();
    let body = bytes.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    bytes[body + 20 * 7 + 4..body + 20 * 7 + 8].copy_from_slice(&f32::NAN.to_le_bytes());
    std::fs::write(&f, bytes).unwrap();
    let out = t.path().join("out");
    assert_skipped(&run(&c, &out, &[]), &out, "room01", "s002", &f, "vertex 7 has a non-finite coordinate");
}

#[test]
fn malformed_pose_toml_is_skipped() {
    let t = tempfile::tempdir().unwrap();
    let c = copy_campaign(t.path());
    let f = scan_dir(&c, "room00", "s001").join("pose.toml");
    std::fs::write(&f, "yaw_deg = = 3\n").unwrap();
    let out = t.path().join("out");
    assert_skipped(&run(&c, &out, &[]), &out, "room00", "s001", &f, "invalid TOML");
}

#[test]
fn malformed_campaign_toml_is_fatal() {
    let t = tempfile::tempdir().unwrap();
    let c = copy_campaign(t.path());
    let f = c.join("campaign.toml");
    std::fs::write(&f, "name = \"x\nformat_version = 1\n").unwrap();
    let out = t.path().join("out");
    assert_fatal(&run(&c, &out, &[]), &f);
    assert!(!out.join("run.json").exists());
}

#[test]
fn malformed_calibration_is_fatal() {
    let t = tempfile::tempdir().unwrap();
    let c = copy_campaign(t.path());
    let f = c.join("calibration.toml");
    let text = std::fs::read_to_string(&f).unwrap();
    // A rotation that is not orthonormal.
    let bad = text.replacen("rotation = [[", "rotation = [[1.5, 0.0, 0.0], [", 1);
    std::fs::write(&f, bad).unwrap();
    let out = t.path().join("out");
    let o = run(&c, &out, &[]);
    assert_fatal(&o, &f);
}

#[test]
fn invalid_room_names_are_fatal() {
    for bad in ["9room", "bad room", "..x", "-x"] {
        let t = tempfile::tempdir().unwrap();
        let c = copy_campaign(t.path());
        let d = c.join("rooms").join(bad);
        std::fs::rename(c.join("rooms").join("room01"), &d).unwrap();
        let out = t.path().join("out");
        let o = run(&c, &out, &[]);
        assert_fatal(&o, &d);
        assert!(stderr(&o).contains("invalid name"), "{}", stderr(&o));
    }
}

#[test]
fn previous_output_survives_a_failed_run() {
    let t = tempfile::tempdir().unwrap();
    let c = copy_campaign(t.path());
    let out = t.path().join("out");
    assert!(run(&c, &out, &[]).status.success());
    let before = std::fs::read(out.join("scans/part-0.parquet")).unwrap();
    std::fs::write(c.join("calibration.toml"), "format_version = 1\n[rig\n").unwrap();
    assert!(!run(&c, &out, &[]).status.success());
    assert_eq!(std::fs::read(out.join("scans/part-0.parquet")).unwrap(), before);
}
