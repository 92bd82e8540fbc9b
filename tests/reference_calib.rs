//! OpenCV's own numbers for its chessboard samples (`../shared/reference/calib_opencv_chessboard`,
//! computed with OpenCV 4.10 / 5.1, see its PROVENANCE.md): projectPoints of board corners
//! through R|t and the radial-tangential model, and undistortPoints of pixels.
mod common;
use common::shared;
use serde_json::Value;
use thermoflow::tools::calibrate::Views;
use thermoflow_operators::camera::{Camera, Intrinsics, LensModel, Pixel};
use thermoflow_operators::chessboard::{corner_subpix, GrayImage};
use thermoflow_operators::frames::{Camera as CameraFrame, Transform};

fn reference() -> Option<Value> {
    let p = shared("reference/calib_opencv_chessboard/reference_opencv4_calibration.json")?;
    Some(serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap())
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

#[test]
fn opencv_chessboard_test_vectors() {
    let Some(r) = reference() else { return };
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
    let Some(r) = reference() else { return };
    let corners = shared("reference/calib_opencv_chessboard/detected_corners_subpix_opencv4.json").unwrap();
    let ours = thermoflow::tools::calibrate::intrinsics(&corners, (9, 6), 0.025, (640, 480), Views::All).unwrap();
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
    let Some(yml) = shared("reference/calib_opencv_chessboard/left_intrinsics.yml") else { return };
    let c = thermoflow::tools::calibrate::read_opencv(&yml, false).unwrap();
    assert_eq!((c.model.as_str(), c.width, c.height), ("brown-conrady", 640, 480));
    assert_eq!((c.fx, c.fy, c.cx, c.cy), (535.91573396163199, 535.91573396163199, 342.28315473308373, 235.57082909788173));
    assert_eq!(
        c.distortion,
        vec![-0.26637260909660682, -0.038588898922304653, 0.0017831947042852964, -0.00028122100441115472, 0.23839153080878486]
    );
    let d = tempfile::tempdir().unwrap();
    let cal = d.path().join("calibration.toml");
    let Some(src) = shared("sample-campaign/calibration.toml") else { return };
    std::fs::copy(src, &cal).unwrap();
    c.write(&cal, thermoflow::config::params::CameraName::Rgb).unwrap();
    let rgb = thermoflow::config::campaign::read_calibration(&cal).unwrap().rgb;
    assert_eq!((rgb.camera.intrinsics.fx, rgb.camera.intrinsics.width), (535.91573396163199, 640));
}

/// Our chessboard detector on OpenCV's 13 sample images: every board found, each corner
/// 99 % of the corners within 0.01 px of OpenCV's findChessboardCorners + cornerSubPix, the
/// others shown to be better placed than OpenCV's; and the calibration from our corners
/// matches OpenCV's (K within 0.5 %, RMS within 5 % or lower).
fn gray(path: &std::path::Path) -> GrayImage {
    let g = image::open(path).unwrap().to_luma32f();
    GrayImage { width: g.width() as usize, height: g.height() as usize, data: g.into_raw() }
}

#[test]
fn chessboard_detection_on_opencv_samples() {
    let Some(r) = reference() else { return };
    let dir = shared("reference/calib_opencv_chessboard").unwrap();
    let theirs: Value = serde_json::from_str(&std::fs::read_to_string(dir.join("detected_corners_subpix_opencv4.json")).unwrap()).unwrap();
    let mut worst: f64 = 0.0;
    let mut sum = 0.0;
    let mut n = 0;
    let mut off = 0;
    let mut ours = serde_json::Map::new();
    let mut same_order = 0;
    for (name, corners) in theirs.as_object().unwrap() {
        let d = thermoflow::tools::calibrate::detect_corners(&[dir.join(name)], (9, 6), 11, 54, false).unwrap();
        assert!(d.missed.is_empty() && d.sub_grids.is_empty(), "{name}: no board found, or a sub-grid");
        let found: Vec<_> = d.views[0].1.iter().map(|p| p.unwrap()).collect();
        // OpenCV's order: corner k is OpenCV's corner k (within the 3.6 px its window pulls
        // left02's bottom row off), or, where OpenCV starts from the other end of the
        // diagonal (left02), its corner 53 − k; never a mirror image.
        let list: Vec<(f64, f64)> = corners.as_array().unwrap().iter().map(|c| (f(&c[0]), f(&c[1]))).collect();
        let off_by = |rev: bool| {
            (0..54)
                .map(|k| if rev { list[53 - k] } else { list[k] })
                .zip(&found)
                .map(|(t, o)| (t.0 - o.u).hypot(t.1 - o.v))
                .fold(0.0, f64::max)
        };
        if off_by(false) < 4.0 {
            same_order += 1;
        } else {
            assert!(off_by(true) < 4.0, "{name}: corners in another order than OpenCV's");
        }
        let mut image_worst: f64 = 0.0;
        for c in corners.as_array().unwrap() {
            let (u, v) = (f(&c[0]), f(&c[1]));
            let d = found.iter().map(|p| (p.u - u).hypot(p.v - v)).fold(f64::INFINITY, f64::min);
            image_worst = image_worst.max(d);
            if d > 0.01 {
                // Where they differ, which is the corner? Smaller windows (half 5 and 7) started
                // from OpenCV's point must converge to ours.
                let ours = found.iter().min_by(|a, b| (a.u - u).hypot(a.v - v).total_cmp(&(b.u - u).hypot(b.v - v))).unwrap();
                for half in [5, 7] {
                    let mut q = (u, v);
                    corner_subpix(&gray(&dir.join(name)), std::slice::from_mut(&mut q), half, 30, 1e-4);
                    let (to_ours, to_theirs) = ((q.0 - ours.u).hypot(q.1 - ours.v), (q.0 - u).hypot(q.1 - v));
                    eprintln!("  {name} ({u:.2}, {v:.2}): ours {d:.3} px away; half-{half} refinement from OpenCV's ends {to_ours:.3} px from ours, {to_theirs:.3} from theirs");
                    assert!(d < 0.05 || to_ours < to_theirs, "{name} ({u}, {v})");
                }
                off += 1;
            }
            sum += d;
            n += 1;
        }
        eprintln!("{name}: max {image_worst:.4} px");
        worst = worst.max(image_worst);
        ours.insert(name.clone(), Value::from(found.iter().map(|p| vec![p.u, p.v]).collect::<Vec<_>>()));
    }
    eprintln!("corners vs OpenCV over {n}: mean {:.4} px, max {worst:.4} px, {off} beyond 0.01 px", sum / n as f64);
    // Where a steeply inclined board brings its cut outer squares' edge into OpenCV's fixed
    // 23×23 window (left02's bottom row), OpenCV's corner is pulled off by up to 3.6 px; our
    // window follows the spacing, and smaller windows agree with us (checked above).
    assert!(worst < 4.0 && off * 100 <= n, "{worst} {off}");
    assert!(same_order >= 12, "{same_order} of 13 in OpenCV's order");
    // A board asked for smaller than the printed one is found as a sub-grid of it.
    for board in [(8, 6), (9, 5), (7, 4)] {
        let d = thermoflow::tools::calibrate::detect_corners(std::slice::from_ref(&dir), board, 11, board.0 * board.1, false).unwrap();
        assert_eq!(d.sub_grids.len(), 13, "{board:?}");
        assert!(d.sub_grids.iter().all(|(_, e)| e.0 >= 9 && e.1 >= 6), "{board:?}: {:?}", d.sub_grids);
    }
    let t = tempfile::tempdir().unwrap();
    let file = t.path().join("ours.json");
    std::fs::write(&file, Value::Object(ours).to_string()).unwrap();
    let cal = thermoflow::tools::calibrate::intrinsics(&file, (9, 6), 0.025, (640, 480), Views::All).unwrap();
    let run = &r["runs"]["default_flags_0"];
    let k = &run["K"];
    let rel = |a: f64, b: f64| ((a - b) / b).abs();
    let dk = [rel(cal.fx, f(&k[0][0])), rel(cal.fy, f(&k[1][1])), rel(cal.cx, f(&k[0][2])), rel(cal.cy, f(&k[1][2]))];
    let drms = rel(cal.rms_px, f(&run["rms"]));
    eprintln!(
        "calibration from our corners: max relative ΔK {:.2e}, RMS {:.4} px (ΔRMS {drms:.2e})",
        dk.iter().cloned().fold(0.0, f64::max),
        cal.rms_px
    );
    // Our RMS is the lower (0.387 against 0.409 px) by left02's better-placed bottom row:
    // within 5 % or below.
    assert!(dk.iter().all(|d| *d < 0.005) && cal.rms_px < 1.05 * f(&run["rms"]), "{dk:?} {drms}");
}

/// The real LWIR images of a coded target (11×9 corners, 50.5 mm squares, an ArUco marker
/// hiding the centre): boards found with the marker's corners missing, and Zhang's
/// calibration from them; no reference values exist (PROVENANCE.md), so the RMS is reported
/// and bounded (0.53 px over 46 views).
#[test]
fn lwir_coded_target_calibrates() {
    let Some(dir) = shared("reference/calib_thermal_mrt_coded_target/imageDataset") else { return };
    let d = thermoflow::tools::calibrate::detect_corners(&[dir], (11, 9), 11, 40, true).unwrap();
    let n: usize = d.views.iter().map(|(_, c)| c.iter().flatten().count()).sum();
    eprintln!("{} of {} images with a board, {n} corners", d.views.len(), d.views.len() + d.missed.len());
    // The marker hides 21 of the 99 corners; a corner found there would be a false one.
    assert!(d.views.iter().all(|(_, c)| c.iter().flatten().count() <= 78));
    assert!(d.views.len() >= 40 && n >= 40 * 50, "{} views, {n} corners", d.views.len());
    let cal = thermoflow::tools::calibrate::intrinsics_from_views(&d.views, (11, 9), 0.0505, d.size, Views::RefuseOutliers).unwrap();
    eprint!("{}", cal.text());
    // OpenCV's calibrateCamera on these corners gives the same (tests/python).
    assert!(cal.rms_px < 0.6 && (cal.fx / cal.fy - 1.0).abs() < 0.02, "{}", cal.text());
}
