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

/// Asserts the run finished with exit code 3 (some scans skipped), skipped exactly `room/scan`
/// naming `file`, and wrote no partition for it and no temporary files.
fn assert_skipped(o: &std::process::Output, out: &Path, room: &str, scan: &str, file: &Path, cause: &str) {
    assert_eq!(o.status.code(), Some(3), "run failed or did not say it skipped: {}", stderr(o));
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

/// With the head self-calibrated and the poses refined by ICP, a scan that cannot be read is
/// left out of the room's estimates (said on the terminal) and skipped like any bad scan.
#[test]
fn a_bad_scan_is_left_out_of_the_head_and_icp_estimates() {
    let t = tempfile::tempdir().unwrap();
    let c = copy_campaign(t.path());
    let f = scan_dir(&c, "room00", "s001").join("lidar.ply");
    std::fs::write(&f, b"garbage").unwrap();
    let out = t.path().join("out");
    let spec = Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines/trimodal-360-icp.toml");
    let o = run(&c, &out, &["--pipeline", spec.to_str().unwrap()]);
    assert_skipped(&o, &out, "room00", "s001", &f, "not a PLY file");
    let err = stderr(&o);
    assert!(err.contains("room00: left out of the head and ICP estimates") && err.contains(&f.display().to_string()), "{err}");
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
    // Exit code 2: a bad campaign.
    assert_eq!(run(&c, &out, &[]).status.code(), Some(2));
    assert_eq!(std::fs::read(out.join("scans/part-0.parquet")).unwrap(), before);
}

/// A run in which every scan was skipped says so in its exit code (4), not as a success.
#[test]
fn a_run_with_every_scan_skipped_exits_4() {
    let t = tempfile::tempdir().unwrap();
    let c = copy_campaign(t.path());
    for room in ["room00", "room01"] {
        for e in std::fs::read_dir(c.join("rooms").join(room).join("scans")).unwrap() {
            std::fs::remove_file(e.unwrap().path().join("lidar.ply")).unwrap();
        }
    }
    let out = t.path().join("out");
    let o = run(&c, &out, &[]);
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
    assert!(!stderr(&o).contains("panicked"), "{}", stderr(&o));
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("run.json")).unwrap()).unwrap();
    assert_eq!(report["counts"]["scans_processed"], 0);
    assert_eq!(report["skipped"].as_array().unwrap().len() as u64, report["counts"]["scans"].as_u64().unwrap());
}

/// One run per output directory: while another holds DIR's lock a run refuses with one line
/// naming the holder (exit code 5) and changes nothing; once the holder is gone the next run
/// takes the lock over, and `--wait` waits for it.
#[test]
fn a_locked_output_directory_refuses_a_second_run() {
    use thermoflow::output::lock::{OutputLock, Wait, LOCK_FILE};
    let t = tempfile::tempdir().unwrap();
    let out = t.path().join("out");
    assert!(run(campaign(), &out, &[]).status.success());
    // This test process holds it, as another run would.
    let held = OutputLock::acquire(&out, Wait::No).unwrap();
    let before = files(&out).into_iter().map(|f| (std::fs::read(out.join(&f)).unwrap(), f)).collect::<Vec<_>>();
    let o = run(campaign(), &out, &[]);
    assert_eq!(o.status.code(), Some(5), "{}", stderr(&o));
    let err = stderr(&o);
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 1, "{err}");
    assert!(lines[0].contains(LOCK_FILE) && lines[0].contains(&format!("pid {}", std::process::id())), "{err}");
    let after = files(&out).into_iter().map(|f| (std::fs::read(out.join(&f)).unwrap(), f)).collect::<Vec<_>>();
    assert!(before == after, "a refused run changed the output");
    // --wait: blocks until the holder lets go, then runs.
    let waiting = std::process::Command::new(env!("CARGO_BIN_EXE_thermoflow"))
        .args(["run", campaign().to_str().unwrap(), "--out", out.to_str().unwrap(), "--quiet", "--wait"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(300));
    drop(held);
    let o = waiting.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    // The lock file stays behind, held by no one: taken over.
    assert!(out.join(LOCK_FILE).exists());
    assert!(run(campaign(), &out, &[]).status.success());
}

/// `calibrate pnp` and `plan` inputs: one line naming the file, calibration.toml untouched;
/// with --write only the camera's two extrinsics keys change.
#[test]
fn calibration_and_plan_inputs() {
    let t = tempfile::tempdir().unwrap();
    let c = copy_campaign(t.path());
    let cal = c.join("calibration.toml");
    let before = std::fs::read_to_string(&cal).unwrap();
    let targets = t.path().join("targets.csv");
    std::fs::write(&targets, "target,x,y,z,u,v\na,1,2,3,10,20\nb,1,2,nan,10,20\nc,0,0,4,5,5\nd,1,1,4,6,6\n").unwrap();
    let pnp = |extra: &[&str]| {
        let mut args = vec!["calibrate", "pnp", "--calibration", cal.to_str().unwrap(), "--camera", "rgb", "--targets"];
        args.extend(extra);
        thermoflow(&args)
    };
    assert_fatal(&pnp(&[targets.to_str().unwrap(), "--write"]), &targets);
    std::fs::write(&targets, "target,x,y,u,v\na,1,2,10,20\n").unwrap();
    assert_fatal(&pnp(&[targets.to_str().unwrap()]), &targets);
    std::fs::write(&targets, "target,x,y,z,u,v\na,1,2,3,10,20\n").unwrap();
    assert_fatal(&pnp(&[targets.to_str().unwrap()]), &targets);
    assert_eq!(std::fs::read_to_string(&cal).unwrap(), before);
    // Exact targets from the campaign's own extrinsics: --write keeps every other line.
    let setup = thermoflow::config::campaign::read_calibration(&cal).unwrap().rgb;
    let mut csv = String::from("target,x,y,z,u,v\n");
    for (i, p) in
        [[0.3, 0.2, 3.0], [-0.5, 0.1, 4.0], [0.1, -0.4, 2.5], [0.6, 0.5, 5.0], [-0.2, -0.3, 3.5], [0.0, 0.1, 6.0]].iter().enumerate()
    {
        let (r, tr) = setup.camera_from_lidar.inverse().matrix_parts();
        let x = thermoflow_operators::frames::apply_parts(&r, &tr, *p);
        let px = setup.camera.project(*p).unwrap();
        csv += &format!("t{i},{},{},{},{},{}\n", x[0], x[1], x[2], px.u, px.v);
    }
    std::fs::write(&targets, csv).unwrap();
    let o = pnp(&[targets.to_str().unwrap(), "--write"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let after = std::fs::read_to_string(&cal).unwrap();
    let changed: Vec<(&str, &str)> = before.lines().zip(after.lines()).filter(|(a, b)| a != b).collect();
    assert_eq!(before.lines().count(), after.lines().count());
    assert!(changed.iter().all(|(a, _)| a.starts_with("rotation") || a.starts_with("translation")), "{changed:?}");
    let again = thermoflow::config::campaign::read_calibration(&cal).unwrap().rgb.camera_from_lidar.matrix_parts();
    let (r0, t0) = setup.camera_from_lidar.matrix_parts();
    for k in 0..3 {
        assert!((again.1[k] - t0[k]).abs() < 1e-9);
        assert!(again.0[k].iter().zip(&r0[k]).all(|(a, b)| (a - b).abs() < 1e-9), "{again:?}");
    }
    // plan --poses with a bad row.
    let poses = t.path().join("poses.csv");
    std::fs::write(&poses, "yaw_deg,pitch_deg\n0,0\n45,x\n").unwrap();
    assert_fatal(&thermoflow(&["plan", "--poses", poses.to_str().unwrap()]), &poses);
}
