//! OpenCV's own numbers for its chessboard samples (`../shared/reference/calib_opencv_chessboard`,
//! computed with OpenCV 4.10 / 5.1, see its PROVENANCE.md): projectPoints of board corners
//! through R|t and the radial-tangential model, and undistortPoints of pixels.
use serde_json::Value;
use std::path::PathBuf;
use thermoflow_operators::camera::{Camera, Intrinsics, LensModel, Pixel};
use thermoflow_operators::frames::{Camera as CameraFrame, Transform};

fn reference() -> Option<Value> {
    let p =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/reference/calib_opencv_chessboard/reference_opencv4_calibration.json");
    let text = std::fs::read_to_string(&p).ok()?;
    Some(serde_json::from_str(&text).unwrap())
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

#[test]
fn opencv_chessboard_test_vectors() {
    let Some(r) = reference() else {
        eprintln!("shared reference data not present; skipped");
        return;
    };
    let run = &r["runs"]["default_flags_0"];
    let k = &run["K"];
    let dist: Vec<f64> = run["dist_k1k2p1p2k3"].as_array().unwrap().iter().map(f).collect();
    let intr = Intrinsics { width: 640, height: 480, fx: f(&k[0][0]), fy: f(&k[1][1]), cx: f(&k[0][2]), cy: f(&k[1][2]) };
    let cam = Camera::new(intr, LensModel::from_name("brown-conrady", &dist).unwrap()).unwrap();
    let tv = &r["test_vectors_default_model"];
    let rot: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| f(&tv["R_from_rvec"][i][j])));
    let t: [f64; 3] = std::array::from_fn(|i| f(&tv["t"][i]));
    struct Board;
    let camera_from_board = Transform::<CameraFrame, Board>::from_rotation_translation(rot, t).unwrap();
    let mut worst = 0.0f64;
    for (o, px) in tv["object_points_m(board frame, z=0)"].as_array().unwrap().iter().zip(tv["projectPoints_px"].as_array().unwrap()) {
        let p = camera_from_board.apply([f(&o[0]), f(&o[1]), f(&o[2])]);
        let q = cam.project(p).unwrap();
        worst = worst.max((q.u - f(&px[0])).abs()).max((q.v - f(&px[1])).abs());
    }
    // The recorded R comes from an rvec via Rodrigues, printed to 16 digits: 1e-6 px holds.
    assert!(worst <= 1e-6, "projectPoints max |Δ| = {worst:e} px");
    // undistortPoints with OpenCV's default criterion (5 fixed-point iterations) is not the exact
    // inverse: ours is (it re-projects to the pixel to 1e-9 px), and both agree to OpenCV's own
    // residual, which is largest in the strongly distorted corners.
    let mut worst_u = 0.0f64;
    for (px, n) in tv["distorted_pixels"].as_array().unwrap().iter().zip(tv["undistortPoints_normalized"].as_array().unwrap()) {
        let pixel = Pixel { u: f(&px[0]), v: f(&px[1]) };
        let ours = cam.undistort(pixel).unwrap();
        let back = cam.project_unbounded([ours.x, ours.y, 1.0]).unwrap();
        assert!((back.u - pixel.u).abs() < 1e-9 && (back.v - pixel.v).abs() < 1e-9);
        let theirs = [f(&n[0]), f(&n[1])];
        let their_back = cam.project_unbounded([theirs[0], theirs[1], 1.0]).unwrap();
        let their_residual_px = (their_back.u - pixel.u).hypot(their_back.v - pixel.v);
        let diff = (ours.x - theirs[0]).hypot(ours.y - theirs[1]);
        worst_u = worst_u.max(diff);
        // Agreement within what OpenCV's own residual allows (in normalised units), plus 1e-9.
        assert!(
            diff <= their_residual_px / intr.fx * 2.0 + 1e-9,
            "pixel {pixel:?}: Δ = {diff:e}, OpenCV residual {their_residual_px:e} px"
        );
    }
    eprintln!("projectPoints max |Δ| = {worst:e} px; undistortPoints max |Δ| = {worst_u:e} (normalised, OpenCV default criteria)");
}

/// Zhang's calibration from OpenCV's own detected corners of its 13 chessboard samples
/// reproduces OpenCV's calibrateCamera (default flags): K within 0.5 % (we reach ~1e-7) and
/// RMS within 5 % (~1e-6).
#[test]
fn intrinsics_from_opencv_corners() {
    let Some(r) = reference() else {
        eprintln!("shared reference data not present; skipped");
        return;
    };
    let corners =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/reference/calib_opencv_chessboard/detected_corners_subpix_opencv4.json");
    let ours = thermoflow::calibrate::intrinsics(&corners, (9, 6), 0.025, (640, 480)).unwrap();
    let run = &r["runs"]["default_flags_0"];
    let k = &run["K"];
    let rel = |a: f64, b: f64| ((a - b) / b).abs();
    let dk = [rel(ours.fx, f(&k[0][0])), rel(ours.fy, f(&k[1][1])), rel(ours.cx, f(&k[0][2])), rel(ours.cy, f(&k[1][2]))];
    let drms = rel(ours.rms_px, f(&run["rms"]));
    eprintln!(
        "intrinsics vs OpenCV: max relative ΔK {:.2e}, relative ΔRMS {drms:.2e} (RMS {:.6} px)",
        dk.iter().cloned().fold(0.0, f64::max),
        ours.rms_px
    );
    assert!(dk.iter().all(|d| *d < 0.005), "{dk:?}");
    assert!(drms < 0.05, "{drms}");
    let dist: Vec<f64> = run["dist_k1k2p1p2k3"].as_array().unwrap().iter().map(f).collect();
    for (a, b) in ours.distortion.iter().zip(&dist) {
        assert!((a - b).abs() < 1e-3, "{:?} vs {dist:?}", ours.distortion);
    }
}

/// OpenCV's committed left_intrinsics.yml (FileStorage YAML with !!opencv-matrix) imports
/// with its values (PROVENANCE.md), and writes into a calibration.toml that reads back.
#[test]
#[allow(clippy::excessive_precision)] // the digits as the YAML file writes them
fn import_opencv_yaml() {
    let yml = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/reference/calib_opencv_chessboard/left_intrinsics.yml");
    if !yml.exists() {
        eprintln!("shared reference data not present; skipped");
        return;
    }
    let c = thermoflow::calibrate::read_opencv(&yml, false).unwrap();
    assert_eq!((c.model.as_str(), c.width, c.height), ("brown-conrady", 640, 480));
    assert_eq!((c.fx, c.fy, c.cx, c.cy), (535.91573396163199, 535.91573396163199, 342.28315473308373, 235.57082909788173));
    assert_eq!(
        c.distortion,
        vec![-0.26637260909660682, -0.038588898922304653, 0.0017831947042852964, -0.00028122100441115472, 0.23839153080878486]
    );
    let d = tempfile::tempdir().unwrap();
    let cal = d.path().join("calibration.toml");
    let src = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/sample-campaign/calibration.toml");
    std::fs::copy(src, &cal).unwrap();
    c.write(&cal, "rgb").unwrap();
    let rgb = thermoflow::campaign::read_calibration(&cal).unwrap().rgb;
    assert_eq!((rgb.camera.intrinsics.fx, rgb.camera.intrinsics.width), (535.91573396163199, 640));
}
