//! `thermoflow calibrate pnp`: a camera's extrinsics (X_C = R·X_L + t) from targets measured
//! in the LiDAR frame and seen in the camera's image (the tri-modal scanning paper's rig: 15 heated/cooled targets,
//! SQPnP). Kernels in `thermoflow_operators::pnp`; this module reads the targets, reports
//! per-target errors and rewrites the two extrinsics keys of calibration.toml in place.
use crate::config::edit::{fmt_matrix, fmt_vec, replace_keys};
use crate::config::params::CameraName;
use crate::error::{Error, Result};
use crate::output::sink::rewrite_calibration;
use serde::Serialize;
use std::path::{Path, PathBuf};
use thermoflow_operators::camera::Pixel;
use thermoflow_operators::pnp::{ransac, reprojection_errors, rms};

/// One target correspondence.
#[derive(Debug, Clone, PartialEq)]
pub struct Target {
    /// Its name in the CSV.
    pub name: String,
    /// Position, LiDAR frame, metres.
    pub lidar: [f64; 3],
    /// Observed pixel (u, v) = (column, row), top-left pixel centre (0, 0).
    pub pixel: Pixel,
}

/// Rows of a CSV with a header: per row, the text of the optional `name_column` (else the row
/// index) and the finite numbers of `columns`, found by name (extra columns ignored; blank
/// lines and lines starting with `#` skipped). Errors name the file, line and column.
pub fn read_csv_columns(path: &Path, columns: &[&str], name_column: &str) -> Result<Vec<(String, Vec<f64>)>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::input(path, e))?;
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty() && !l.starts_with('#'));
    let (_, header) = lines.next().ok_or_else(|| Error::input(path, "empty file"))?;
    let header: Vec<&str> = header.split(',').map(str::trim).collect();
    let col = |name: &str| header.iter().position(|h| *h == name).ok_or_else(|| Error::input(path, format!("no column '{name}'")));
    let cols = columns.iter().map(|c| col(c)).collect::<Result<Vec<usize>>>()?;
    let name_col = col(name_column).ok();
    let mut out = Vec::new();
    for (line, l) in lines {
        let f: Vec<&str> = l.split(',').map(str::trim).collect();
        let v = cols
            .iter()
            .map(|&c| {
                f.get(c).and_then(|s| s.parse::<f64>().ok()).filter(|x| x.is_finite()).ok_or_else(|| {
                    Error::input(
                        path,
                        format!("line {}: '{}' in column {} is not a finite number", line + 1, f.get(c).unwrap_or(&""), header[c]),
                    )
                })
            })
            .collect::<Result<Vec<f64>>>()?;
        let name = name_col.and_then(|c| f.get(c)).map_or_else(|| format!("{}", out.len()), |s| s.to_string());
        out.push((name, v));
    }
    Ok(out)
}

/// Reads `target,x,y,z,u,v` (header required; extra columns ignored).
pub fn read_targets(path: &Path) -> Result<Vec<Target>> {
    let out: Vec<Target> = read_csv_columns(path, &["x", "y", "z", "u", "v"], "target")?
        .into_iter()
        .map(|(name, v)| Target { name, lidar: [v[0], v[1], v[2]], pixel: Pixel { u: v[3], v: v[4] } })
        .collect();
    if out.len() < 4 {
        return Err(Error::input(path, format!("{} targets: PnP with outlier rejection needs at least 4", out.len())));
    }
    Ok(out)
}

/// The result of a PnP calibration.
#[derive(Debug, Clone, Serialize)]
pub struct PnpReport {
    /// Camera (rgb or tir).
    pub camera: CameraName,
    /// Rotation, row-major (X_C = R·X_L + t).
    pub rotation: [[f64; 3]; 3],
    /// Translation, metres.
    pub translation: [f64; 3],
    /// RMS reprojection error over the inliers, pixels.
    pub rms_px: f64,
    /// Mean squared reprojection error over the inliers, px² (the seed reports MSE).
    pub mse_px2: f64,
    /// RANSAC inlier threshold, pixels.
    pub threshold_px: f64,
    /// RANSAC rounds.
    pub iterations: usize,
    /// Per target.
    pub targets: Vec<TargetReport>,
}

/// One target's outcome.
#[derive(Debug, Clone, Serialize)]
pub struct TargetReport {
    /// Name from the CSV.
    pub target: String,
    /// Reprojection error, pixels (None: does not project).
    pub error_px: Option<f64>,
    /// Rejected by RANSAC.
    pub outlier: bool,
}

/// SQPnP + RANSAC (+ LM when `lm`) for `which` camera of `calibration` from `targets`.
pub fn pnp(calibration: &Path, which: CameraName, targets_path: &Path, threshold_px: f64, lm: bool) -> Result<PnpReport> {
    let cal = crate::config::campaign::read_calibration(calibration)?;
    let setup = *cal.camera(which);
    let targets = read_targets(targets_path)?;
    let points: Vec<[f64; 3]> = targets.iter().map(|t| t.lidar).collect();
    let pixels: Vec<Pixel> = targets.iter().map(|t| t.pixel).collect();
    let robust = ransac(&setup.camera, &points, &pixels, threshold_px, 10_000, 1, lm)
        .ok_or_else(|| Error::input(targets_path, "no pose: degenerate targets, or pixels the lens model cannot undistort"))?;
    let errors = reprojection_errors(&setup.camera, &robust.pose, &points, &pixels);
    let inlier_errors: Vec<Option<f64>> = errors.iter().zip(&robust.inliers).filter(|(_, i)| **i).map(|(e, _)| *e).collect();
    let rms_px = rms(&inlier_errors);
    Ok(PnpReport {
        camera: which,
        rotation: robust.pose.rotation,
        translation: robust.pose.translation,
        rms_px,
        mse_px2: rms_px * rms_px,
        threshold_px,
        iterations: robust.iterations,
        targets: targets
            .iter()
            .zip(&errors)
            .zip(&robust.inliers)
            .map(|((t, e), i)| TargetReport { target: t.name.clone(), error_px: *e, outlier: !i })
            .collect(),
    })
}

impl PnpReport {
    /// A table for the terminal.
    pub fn text(&self) -> String {
        let mut s = String::from("target         error_px  outlier\n");
        for t in &self.targets {
            let e = t.error_px.map_or("-".to_string(), |e| format!("{e:.3}"));
            s += &format!("{:<14} {:>8}  {}\n", t.target, e, if t.outlier { "yes" } else { "" });
        }
        let n_out = self.targets.iter().filter(|t| t.outlier).count();
        s += &format!(
            "{}: RMS {:.3} px (MSE {:.3} px²) over {} inliers, {} outliers (> {} px), {} RANSAC rounds\n",
            self.camera,
            self.rms_px,
            self.mse_px2,
            self.targets.len() - n_out,
            n_out,
            self.threshold_px,
            self.iterations
        );
        s += &format!("rotation = {}\ntranslation = {}\n", fmt_matrix(&self.rotation), fmt_vec(&self.translation));
        s
    }
}

/// Rewrites `rotation` and `translation` of `[cameras.<camera>]` in calibration.toml text,
/// keeping every other line (comments included); see [`replace_keys`].
pub fn replace_extrinsics(text: &str, camera: &str, rotation: &[[f64; 3]; 3], translation: &[f64; 3]) -> Option<String> {
    replace_keys(text, &format!("cameras.{camera}"), &extrinsic_keys(rotation, translation))
}

fn extrinsic_keys(rotation: &[[f64; 3]; 3], translation: &[f64; 3]) -> [(&'static str, String); 2] {
    [("rotation", fmt_matrix(rotation)), ("translation", fmt_vec(translation))]
}

/// Writes the report's extrinsics into calibration.toml (atomically), then checks that the
/// file still reads and carries them.
pub fn write_extrinsics(calibration: &Path, report: &PnpReport) -> Result<()> {
    rewrite_calibration(calibration, &format!("cameras.{}", report.camera), &extrinsic_keys(&report.rotation, &report.translation))
}

/// The result of an intrinsics calibration.
#[derive(Debug, Clone, Serialize)]
pub struct IntrinsicsReport {
    /// Image size.
    pub width: u32,
    /// Image size.
    pub height: u32,
    /// Focal lengths and principal point, pixels.
    pub fx: f64,
    /// See fx.
    pub fy: f64,
    /// See fx.
    pub cx: f64,
    /// See fx.
    pub cy: f64,
    /// k1, k2, p1, p2, k3 (OpenCV order; `distortion` of calibration.toml).
    pub distortion: [f64; 5],
    /// RMS reprojection error over all corners, pixels.
    pub rms_px: f64,
    /// Per view the calibration kept (file order): name and RMS.
    pub views: Vec<(String, f64)>,
    /// Views refused as outliers (see [`Views::RefuseOutliers`]): name and RMS in the fit with
    /// every view.
    pub refused: Vec<(String, f64)>,
    /// LM iterations.
    pub iterations: usize,
}

/// Which views a calibration keeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Views {
    /// Every view.
    All,
    /// The views whose RMS, in a fit with every view, exceeds both 3× the median view's and
    /// [`OUTLIER_FLOOR_PX`] are refused and the calibration fitted again without them (while 3
    /// views remain): a mis-detected or blurred board, a moved camera.
    RefuseOutliers,
}

/// A view's RMS at or under this (pixels) is never called an outlier, however small the
/// median: sub-pixel differences between views are the lens model's, not the corners'.
pub const OUTLIER_FLOOR_PX: f64 = 0.5;

/// Reads detected corners: a JSON object `{ "<image>": [[u, v], …], … }`, each list the
/// board's `cols`×`rows` inner corners row by row (rows of `cols`), as OpenCV's
/// `findChessboardCorners` lists them (`--save-corners` writes them in
/// [`thermoflow_operators::chessboard::canonical_order`]); `null` for a corner that was not
/// found (a coded target's marker hides some).
pub fn read_corners(path: &Path, cols: usize, rows: usize) -> Result<Vec<(String, Vec<Option<Pixel>>)>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::input(path, e))?;
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| Error::input(path, format!("invalid JSON: {e}")))?;
    let obj = v.as_object().ok_or_else(|| Error::input(path, "expected an object of image name → [[u, v], …]"))?;
    let mut views = Vec::new();
    for (name, list) in obj {
        let pts = list.as_array().ok_or_else(|| Error::input(path, format!("{name}: expected a list of [u, v]")))?;
        if pts.len() != cols * rows {
            return Err(Error::input(path, format!("{name}: {} corners, the {cols}x{rows} board has {}", pts.len(), cols * rows)));
        }
        let mut px = Vec::with_capacity(pts.len());
        for (k, p) in pts.iter().enumerate() {
            if p.is_null() {
                px.push(None);
                continue;
            }
            let uv = p.as_array().filter(|a| a.len() == 2).and_then(|a| Some((a[0].as_f64()?, a[1].as_f64()?)));
            let (u, v) = uv
                .filter(|(u, v)| u.is_finite() && v.is_finite())
                .ok_or_else(|| Error::input(path, format!("{name}: corner {k} is not [u, v] or null")))?;
            px.push(Some(Pixel { u, v }));
        }
        views.push((name.clone(), px));
    }
    Ok(views)
}

/// Corners as [`read_corners`] reads them.
pub fn corners_json(views: &[(String, Vec<Option<Pixel>>)]) -> serde_json::Value {
    let obj = views
        .iter()
        .map(|(n, px)| (n.clone(), serde_json::Value::from(px.iter().map(|p| p.map(|p| vec![p.u, p.v])).collect::<Vec<_>>())))
        .collect();
    serde_json::Value::Object(obj)
}

/// Zhang's calibration (Brown–Conrady k1 k2 p1 p2 k3) from a corners file.
pub fn intrinsics(corners: &Path, board: (usize, usize), square_m: f64, size: (u32, u32), keep: Views) -> Result<IntrinsicsReport> {
    let detected = read_corners(corners, board.0, board.1)?;
    intrinsics_from_views(&detected, board, square_m, size, keep).map_err(|e| Error::input(corners, e))
}

/// Zhang's calibration from detected corners per view (None where a corner was not found).
pub fn intrinsics_from_views(
    detected: &[(String, Vec<Option<Pixel>>)],
    board: (usize, usize),
    square_m: f64,
    size: (u32, u32),
    keep: Views,
) -> std::result::Result<IntrinsicsReport, String> {
    use thermoflow_operators::intrinsics::{calibrate, chessboard, View};
    let b = chessboard(board.0, board.1, square_m);
    let views: Vec<View> = detected
        .iter()
        .map(|(_, px)| {
            let (board, pixels) = b.iter().zip(px).filter_map(|(q, p)| Some((*q, (*p)?))).unzip();
            View { board, pixels }
        })
        .collect();
    let mut c = calibrate(&views, size.0, size.1).map_err(|e| e.to_string())?;
    let mut kept: Vec<usize> = (0..views.len()).collect();
    let mut refused = Vec::new();
    if keep == Views::RefuseOutliers {
        let mut sorted = c.view_rms_px.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted[sorted.len() / 2];
        let bar = (3.0 * median).max(OUTLIER_FLOOR_PX);
        let good: Vec<usize> = (0..views.len()).filter(|&k| c.view_rms_px[k] <= bar).collect();
        if good.len() < views.len() && good.len() >= 3 {
            refused = (0..views.len()).filter(|&k| c.view_rms_px[k] > bar).map(|k| (detected[k].0.clone(), c.view_rms_px[k])).collect();
            let subset: Vec<View> = good.iter().map(|&k| views[k].clone()).collect();
            c = calibrate(&subset, size.0, size.1).map_err(|e| e.to_string())?;
            kept = good;
        }
    }
    Ok(IntrinsicsReport {
        width: size.0,
        height: size.1,
        fx: c.intrinsics.fx,
        fy: c.intrinsics.fy,
        cx: c.intrinsics.cx,
        cy: c.intrinsics.cy,
        distortion: c.distortion,
        rms_px: c.rms_px,
        views: kept.iter().map(|&k| detected[k].0.clone()).zip(c.view_rms_px).collect(),
        refused,
        iterations: c.iterations,
    })
}

/// One view's board corners row by row, None where not found.
pub type BoardCorners = Vec<Option<Pixel>>;

/// Chessboard corners detected in image files, and the image size.
#[derive(Debug, Clone)]
pub struct Detections {
    /// Per image with a board: file name and corners (None where not found).
    pub views: Vec<(String, BoardCorners)>,
    /// Images where no board was found.
    pub missed: Vec<PathBuf>,
    /// Images whose board continues beyond the one asked for (a sub-grid of a larger
    /// board was found): file name and the extent of the corners found, columns × rows.
    pub sub_grids: Vec<(String, (usize, usize))>,
    /// Width and height shared by all images.
    pub size: (u32, u32),
}

/// Detects the board in every image (files, or the images of a directory in name order),
/// at least `min_corners` of its corners (all of them for a plain chessboard), sub-pixel
/// half-window at most `max_half`, `half_outer` where the outer squares are cut to half (see
/// [`thermoflow_operators::chessboard::find_partial_chessboard`]). All images must have one size. Progress on stderr.
pub fn detect_corners(
    inputs: &[PathBuf],
    board: (usize, usize),
    max_half: i64,
    min_corners: usize,
    half_outer: bool,
) -> Result<Detections> {
    use rayon::prelude::*;
    let mut files = Vec::new();
    for p in inputs {
        if p.is_dir() {
            let mut v: Vec<PathBuf> = std::fs::read_dir(p)
                .map_err(|e| Error::input(p, e))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| {
                    f.extension()
                        .and_then(|x| x.to_str())
                        .is_some_and(|x| matches!(x.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg" | "tif" | "tiff" | "bmp" | "pgm"))
                })
                .collect();
            v.sort();
            files.extend(v);
        } else {
            files.push(p.clone());
        }
    }
    if files.is_empty() {
        let p = inputs.first().cloned().unwrap_or_default();
        return Err(Error::input(p, "no images (png, jpg, tif, bmp, pgm) found"));
    }
    let done = std::sync::atomic::AtomicUsize::new(0);
    let found: Vec<_> = files
        .par_iter()
        .map(|f| {
            let r = detect_partial(f, board, max_half, min_corners, half_outer);
            let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            if n.is_multiple_of(10) || n == files.len() {
                eprintln!("detecting corners: {n}/{} images", files.len());
            }
            r
        })
        .collect();
    let mut out = Detections { views: Vec::new(), missed: Vec::new(), sub_grids: Vec::new(), size: (0, 0) };
    for (f, r) in files.iter().zip(found) {
        let (size, corners) = r?;
        if out.size == (0, 0) {
            out.size = size;
        } else if out.size != size {
            return Err(Error::input(f, format!("{}x{} image, the others are {}x{}", size.0, size.1, out.size.0, out.size.1)));
        }
        let name = f.file_name().map_or_else(|| f.display().to_string(), |n| n.to_string_lossy().into_owned());
        match corners {
            Some(b) => {
                if b.is_sub_grid(board.0, board.1) {
                    out.sub_grids.push((name.clone(), b.extent));
                }
                out.views.push((name, b.corners.into_iter().map(|p| p.map(|(u, v)| Pixel { u, v })).collect()));
            }
            None => out.missed.push(f.clone()),
        }
    }
    Ok(out)
}

fn detect_partial(
    path: &Path,
    board: (usize, usize),
    max_half: i64,
    min_corners: usize,
    half_outer: bool,
) -> Result<((u32, u32), Option<thermoflow_operators::chessboard::FoundBoard>)> {
    use thermoflow_operators::chessboard::{find_partial_chessboard, GrayImage};
    let img = image::open(path).map_err(|e| Error::input(path, e))?;
    let g = img.to_luma32f();
    let size = (g.width(), g.height());
    let gray = GrayImage { width: g.width() as usize, height: g.height() as usize, data: g.into_raw() };
    Ok((size, find_partial_chessboard(&gray, board.0, board.1, max_half, min_corners, half_outer)))
}

impl IntrinsicsReport {
    /// A summary for the terminal.
    pub fn text(&self) -> String {
        let mut s = String::new();
        for (n, r) in &self.views {
            s += &format!("{n:<24} RMS {r:.4} px\n");
        }
        for (n, r) in &self.refused {
            s += &format!("{n:<24} RMS {r:.4} px: refused (an outlier), not in the calibration\n");
        }
        s += &format!(
            "{} views: RMS {:.6} px ({} LM iterations)\nfx = {:?}\nfy = {:?}\ncx = {:?}\ncy = {:?}\ndistortion = [{:?}, {:?}, {:?}, {:?}, {:?}]\n",
            self.views.len(),
            self.rms_px,
            self.iterations,
            self.fx,
            self.fy,
            self.cx,
            self.cy,
            self.distortion[0],
            self.distortion[1],
            self.distortion[2],
            self.distortion[3],
            self.distortion[4]
        );
        s
    }

    /// Writes model, size, focal lengths, principal point and distortion of `[cameras.<camera>]`.
    pub fn write(&self, calibration: &Path, camera: CameraName) -> Result<()> {
        let d = self.distortion;
        let keys = [
            ("model", "\"brown-conrady\"".to_string()),
            ("width", self.width.to_string()),
            ("height", self.height.to_string()),
            ("fx", format!("{:?}", self.fx)),
            ("fy", format!("{:?}", self.fy)),
            ("cx", format!("{:?}", self.cx)),
            ("cy", format!("{:?}", self.cy)),
            ("distortion", format!("[{:?}, {:?}, {:?}, {:?}, {:?}]", d[0], d[1], d[2], d[3], d[4])),
        ];
        rewrite_calibration(calibration, &format!("cameras.{camera}"), &keys)
    }
}

/// A camera's intrinsics imported from another tool, in docs/campaign-format.md's conventions.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ImportedCamera {
    /// "pinhole" | "brown-conrady" | "kannala-brandt".
    pub model: String,
    /// Image size.
    pub width: u32,
    /// Image size.
    pub height: u32,
    /// Focal lengths and principal point (top-left pixel centre at (0, 0)).
    pub fx: f64,
    /// See fx.
    pub fy: f64,
    /// See fx.
    pub cx: f64,
    /// See fx.
    pub cy: f64,
    /// Coefficients in OpenCV order.
    pub distortion: Vec<f64>,
}

/// Reads an OpenCV FileStorage calibration, YAML (`%YAML:1.0`, `!!opencv-matrix`) or JSON:
/// `camera_matrix` (or `cameraMatrix`, `K`), `distortion_coefficients` (or `dist_coeffs`,
/// `distCoeffs`, `D`), `image_width` / `image_height`. 4, 5 or 8 coefficients: Brown–Conrady;
/// none or all zero: pinhole. Set `fisheye` for cv::fisheye's 4 coefficients.
pub fn read_opencv(path: &Path, fisheye: bool) -> Result<ImportedCamera> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::input(path, e))?;
    let bad = |m: String| Error::input(path, m);
    // Every `name: … data: [ … ]` matrix and every `name: number` scalar, YAML or JSON.
    let mut matrices: std::collections::HashMap<String, Vec<f64>> = Default::default();
    let mut scalars: std::collections::HashMap<String, f64> = Default::default();
    if text.trim_start().starts_with('{') {
        let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad(format!("invalid JSON: {e}")))?;
        for (k, val) in v.as_object().ok_or_else(|| bad("expected a JSON object".into()))? {
            if let Some(d) = val.get("data").and_then(|d| d.as_array()) {
                matrices.insert(k.clone(), d.iter().filter_map(|x| x.as_f64()).collect());
            } else if let Some(x) = val.as_f64() {
                scalars.insert(k.clone(), x);
            }
        }
    } else {
        let mut current: Option<String> = None;
        let mut collecting: Option<String> = None;
        for line in text.lines() {
            if let Some(key) = &collecting {
                let body = line.split(']').next().unwrap_or("");
                matrices.entry(key.clone()).or_default().extend(body.split(',').filter_map(|x| x.trim().parse::<f64>().ok()));
                if line.contains(']') {
                    collecting = None;
                }
                continue;
            }
            let Some((k, v)) = line.split_once(':') else { continue };
            let (k, v) = (k.trim(), v.trim());
            if !line.starts_with(' ') {
                current = Some(k.to_string());
                if let Ok(x) = v.parse::<f64>() {
                    scalars.insert(k.to_string(), x);
                }
            } else if k == "data" {
                let name = current.clone().ok_or_else(|| bad("'data' outside a matrix".into()))?;
                let body = v.trim_start_matches('[');
                let part = body.split(']').next().unwrap_or("");
                matrices.entry(name.clone()).or_default().extend(part.split(',').filter_map(|x| x.trim().parse::<f64>().ok()));
                if !body.contains(']') {
                    collecting = Some(name);
                }
            }
        }
    }
    let find = |names: &[&str]| names.iter().find_map(|n| matrices.get(*n)).cloned();
    let k = find(&["camera_matrix", "cameraMatrix", "K"]).ok_or_else(|| bad("no camera_matrix".into()))?;
    if k.len() != 9 {
        return Err(bad(format!("camera_matrix has {} values, expected 9", k.len())));
    }
    let dist = find(&["distortion_coefficients", "dist_coeffs", "distCoeffs", "D"]).unwrap_or_default();
    let size = |names: &[&str]| names.iter().find_map(|n| scalars.get(*n)).map(|v| *v as u32);
    let width = size(&["image_width", "width"]).ok_or_else(|| bad("no image_width".into()))?;
    let height = size(&["image_height", "height"]).ok_or_else(|| bad("no image_height".into()))?;
    let model = match (fisheye, dist.len()) {
        (true, 4) => "kannala-brandt",
        (true, n) => return Err(bad(format!("fisheye needs 4 coefficients, found {n}"))),
        (false, 0) => "pinhole",
        (false, _) if dist.iter().all(|d| *d == 0.0) => "pinhole",
        (false, 4 | 5 | 8) => "brown-conrady",
        (false, n) => return Err(bad(format!("{n} distortion coefficients (expected 4, 5 or 8)"))),
    };
    Ok(ImportedCamera {
        model: model.into(),
        width,
        height,
        fx: k[0],
        fy: k[4],
        cx: k[2],
        cy: k[5],
        distortion: if model == "pinhole" { Vec::new() } else { dist },
    })
}

/// Reads one camera of a COLMAP `cameras.txt` or `cameras.bin` (the first, or `camera_id`;
/// [`crate::input::colmap`] reads the file). COLMAP puts (0, 0) at the top-left pixel's corner,
/// docs/campaign-format.md at its centre: cx, cy are shifted by −0.5. Models with a
/// counterpart here: SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, FULL_OPENCV,
/// OPENCV_FISHEYE.
pub fn read_colmap(path: &Path, camera_id: Option<u32>) -> Result<ImportedCamera> {
    let cameras = crate::input::colmap::read_cameras(path)?;
    let c = match camera_id {
        Some(id) => cameras.get(&id).ok_or_else(|| Error::input(path, format!("no camera {id}")))?,
        None => cameras.values().next().ok_or_else(|| Error::input(path, "no camera"))?,
    };
    ImportedCamera::from_colmap(c, path)
}

impl ImportedCamera {
    /// The camera of a COLMAP model in thermoflow's terms (cx, cy shifted by −0.5); `path`
    /// names the file in errors.
    pub fn from_colmap(c: &crate::input::colmap::Camera, path: &Path) -> Result<Self> {
        let p = &c.params;
        let (fx, fy, cx, cy, distortion, name) = match c.model {
            "SIMPLE_PINHOLE" => (p[0], p[0], p[1], p[2], vec![], "pinhole"),
            "PINHOLE" => (p[0], p[1], p[2], p[3], vec![], "pinhole"),
            "SIMPLE_RADIAL" => (p[0], p[0], p[1], p[2], vec![p[3], 0.0, 0.0, 0.0], "brown-conrady"),
            "RADIAL" => (p[0], p[0], p[1], p[2], vec![p[3], p[4], 0.0, 0.0], "brown-conrady"),
            "OPENCV" | "FULL_OPENCV" => (p[0], p[1], p[2], p[3], p[4..].to_vec(), "brown-conrady"),
            "OPENCV_FISHEYE" => (p[0], p[1], p[2], p[3], p[4..].to_vec(), "kannala-brandt"),
            other => {
                return Err(Error::input(
                    path,
                    format!(
                        "camera {}: model {other} has no counterpart among thermoflow's lenses (pinhole, brown-conrady, kannala-brandt)",
                        c.id
                    ),
                ))
            }
        };
        let size = |v: u64| u32::try_from(v).map_err(|_| Error::input(path, format!("camera {}: image size {v} too large", c.id)));
        Ok(ImportedCamera {
            model: name.into(),
            width: size(c.width)?,
            height: size(c.height)?,
            fx,
            fy,
            cx: cx - 0.5,
            cy: cy - 0.5,
            distortion,
        })
    }
}

impl ImportedCamera {
    /// Writes model, size, focal lengths, principal point and distortion of
    /// `[cameras.<camera>]` (other lines kept), then re-reads the calibration.
    pub fn write(&self, calibration: &Path, camera: CameraName) -> Result<()> {
        let list = self.distortion.iter().map(|d| format!("{d:?}")).collect::<Vec<_>>().join(", ");
        let mut keys = vec![
            ("model", format!("\"{}\"", self.model)),
            ("width", self.width.to_string()),
            ("height", self.height.to_string()),
            ("fx", format!("{:?}", self.fx)),
            ("fy", format!("{:?}", self.fy)),
            ("cx", format!("{:?}", self.cx)),
            ("cy", format!("{:?}", self.cy)),
        ];
        keys.push(("distortion", format!("[{list}]")));
        rewrite_calibration(calibration, &format!("cameras.{camera}"), &keys)
    }
}

#[cfg(test)]
mod import_tests {
    use super::*;

    #[test]
    fn colmap_and_opencv_json() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("cameras.txt");
        std::fs::write(
            &p,
            "# Camera list\n1 PINHOLE 640 480 500 501 320 240\n2 OPENCV 3840 2160 2900 2901 1920 1080 -0.1 0.02 0.001 -0.002\n3 FOV 640 480 500 500 320 240 0.9\n",
        )
        .unwrap();
        let c = read_colmap(&p, None).unwrap();
        assert_eq!((c.model.as_str(), c.fx, c.fy, c.cx, c.cy), ("pinhole", 500.0, 501.0, 319.5, 239.5));
        let c = read_colmap(&p, Some(2)).unwrap();
        assert_eq!(
            (c.model.as_str(), c.cx, c.cy, c.distortion.clone()),
            ("brown-conrady", 1919.5, 1079.5, vec![-0.1, 0.02, 0.001, -0.002])
        );
        let e = read_colmap(&p, Some(3)).unwrap_err().to_string();
        assert!(e.contains("cameras.txt") && e.contains("model FOV has no counterpart"), "{e}");
        assert!(read_colmap(&p, Some(9)).is_err());
        std::fs::write(&p, "1 PINHOLE 640 480 500 501 320 240\n3 PINHOLE 640 480 500\n").unwrap();
        let e = read_colmap(&p, Some(1)).unwrap_err().to_string();
        assert!(e.contains("cameras.txt") && e.contains("PINHOLE takes 4 parameters, found 1"), "{e}");
        let j = d.path().join("cam.json");
        std::fs::write(&j, r#"{"image_width": 464, "image_height": 348, "camera_matrix": {"type_id": "opencv-matrix", "rows": 3, "cols": 3, "dt": "d", "data": [400.0, 0.0, 231.5, 0.0, 401.0, 173.5, 0.0, 0.0, 1.0]}, "distortion_coefficients": {"type_id": "opencv-matrix", "rows": 1, "cols": 5, "dt": "d", "data": [-0.2, 0.1, 0.0, 0.0, 0.0]}}"#).unwrap();
        let c = read_opencv(&j, false).unwrap();
        assert_eq!((c.width, c.fy, c.cy, c.distortion.len()), (464, 401.0, 173.5, 5));
    }
}

/// Settings of `calibrate targets`.
#[derive(Debug, Clone)]
pub struct TargetSearch {
    /// rgb or tir.
    pub camera: CameraName,
    /// Only these rooms (all when empty).
    pub rooms: Vec<String>,
    /// Only these scans (all when empty).
    pub scans: Vec<String>,
    /// LiDAR intensity of retro-reflective points; None: automatic (see
    /// [`thermoflow_operators::targets::auto_intensity_threshold`]).
    pub min_intensity: Option<f64>,
    /// Hot (above the background) or cold targets; RGB: bright or dark.
    pub polarity: thermoflow_operators::targets::Polarity,
    /// Largest distance between a projected LiDAR target and its blob, pixels.
    pub max_px: f64,
}

/// One proposed correspondence.
#[derive(Debug, Clone, Serialize)]
pub struct ProposedTarget {
    /// `room/scan/k`.
    pub target: String,
    /// Room.
    pub room: String,
    /// Scan.
    pub scan: String,
    /// LiDAR-frame centre, metres.
    pub lidar: [f64; 3],
    /// Blob centroid in the image.
    pub pixel: [f64; 2],
    /// Where the current calibration projects the LiDAR centre.
    pub projected: [f64; 2],
    /// Distance between the two, pixels.
    pub offset_px: f64,
    /// LiDAR points of the target.
    pub lidar_points: usize,
    /// Blob area, pixels.
    pub blob_area: usize,
}

/// What `calibrate targets` found.
#[derive(Debug, Clone, Serialize)]
pub struct TargetsReport {
    /// Proposed correspondences, for the user to confirm (the `calibrate pnp` CSV).
    pub proposed: Vec<ProposedTarget>,
    /// Per scan: room/scan, LiDAR targets, blobs, correspondences.
    pub scans: Vec<(String, usize, usize, usize)>,
}

impl TargetsReport {
    /// The `calibrate pnp` input: `target,x,y,z,u,v` and the evidence.
    pub fn csv(&self) -> String {
        let mut s = String::from("target,x,y,z,u,v,offset_px,lidar_points,blob_area\n");
        for t in &self.proposed {
            s += &format!(
                "{},{:?},{:?},{:?},{:?},{:?},{:.3},{},{}\n",
                t.target, t.lidar[0], t.lidar[1], t.lidar[2], t.pixel[0], t.pixel[1], t.offset_px, t.lidar_points, t.blob_area
            );
        }
        s
    }

    /// A summary for the terminal.
    pub fn text(&self) -> String {
        let mut s = String::from("scan                 lidar_targets  blobs  proposed\n");
        for (n, l, b, p) in &self.scans {
            s += &format!("{n:<20} {l:>13}  {b:>5}  {p:>8}\n");
        }
        s += &format!("{} proposed correspondences\n", self.proposed.len());
        s
    }
}

/// Finds retro-reflective targets in each scan's LiDAR points and hot/cold (TIR) or bright/dark
/// (RGB) blobs in its image, projects the LiDAR targets with the campaign's current
/// calibration and pairs them with blobs by mutual nearest neighbours. Correspondences of all
/// the scans constrain the one camera-from-LiDAR transform (each in its own scan's LiDAR frame).
pub fn extract_targets(campaign: &Path, search: &TargetSearch) -> Result<TargetsReport> {
    use crate::config::campaign::{find_file, Campaign};
    use thermoflow_operators::targets::{auto_intensity_threshold, find_blobs, lidar_targets, propose_correspondences, BlobParams};
    let c = Campaign::open(campaign)?;
    let setup = c.calibration.camera(search.camera);
    let size = (setup.camera.intrinsics.width, setup.camera.intrinsics.height);
    let mut report = TargetsReport { proposed: Vec::new(), scans: Vec::new() };
    let wanted = |list: &[String], name: &str| list.is_empty() || list.iter().any(|n| n == name);
    for scan in c.scans().filter(|s| wanted(&search.rooms, &s.room) && wanted(&search.scans, &s.scan)) {
        let lidar_path = find_file(&scan.dir, "lidar", &crate::input::lidar::LIDAR_EXTENSIONS)?;
        let lidar = crate::input::lidar::read_lidar(&lidar_path)?;
        let Some(intensity) = &lidar.intensity else {
            return Err(Error::input(lidar_path, "no intensity: retro-reflective targets cannot be told apart"));
        };
        let thr = search.min_intensity.or_else(|| auto_intensity_threshold(intensity)).unwrap_or(f64::INFINITY);
        let found = lidar_targets(&lidar.xyz, intensity, thr, 0.05, 10, 0.5);
        let (values, width, height) = if search.camera == CameraName::Tir {
            let img = crate::input::images::read_raw16(&find_file(&scan.dir, "tir", &["png", "tiff", "tif"])?, size)?;
            (img.data.iter().map(|&v| v as f32).collect::<Vec<f32>>(), img.width, img.height)
        } else {
            let img = crate::input::images::read_rgb(&find_file(&scan.dir, "rgb", &crate::input::images::RGB_EXTENSIONS)?, size)?;
            let luma = img.data.chunks_exact(3).map(|p| 0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32).collect();
            (luma, img.width, img.height)
        };
        let blobs = find_blobs(&values, width as usize, height as usize, search.polarity, &BlobParams::default());
        let projected: Vec<Option<Pixel>> =
            found.iter().map(|t| setup.camera.project(setup.camera_from_lidar.apply(t.centre)).ok()).collect();
        let pairs = propose_correspondences(&projected, &blobs, search.max_px);
        for (k, (t, b, dist)) in pairs.iter().enumerate() {
            let (tg, bl, pr) = (&found[*t], &blobs[*b], projected[*t].expect("paired targets project"));
            report.proposed.push(ProposedTarget {
                target: format!("{}/{}/{k}", scan.room, scan.scan),
                room: scan.room.clone(),
                scan: scan.scan.clone(),
                lidar: tg.centre,
                pixel: [bl.pixel.u, bl.pixel.v],
                projected: [pr.u, pr.v],
                offset_px: *dist,
                lidar_points: tg.points,
                blob_area: bl.area,
            });
        }
        report.scans.push((format!("{}/{}", scan.room, scan.scan), found.len(), blobs.len(), pairs.len()));
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn extrinsics_are_replaced_and_the_rest_kept() {
        let text = "format_version = 1\n# rig\n[cameras.rgb]\nfx = 1.0 # focal\nrotation = [[1, 0, 0],\n  [0, 1, 0],\n  [0, 0, 1]]\ntranslation = [0.0, -0.06, 0.0]\n\n[cameras.tir]\nrotation = [[1,0,0],[0,1,0],[0,0,1]]\n";
        let r = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]];
        let out = replace_extrinsics(text, "rgb", &r, &[0.1, 0.2, 0.3]).unwrap();
        assert_eq!(
            out,
            "format_version = 1\n# rig\n[cameras.rgb]\nfx = 1.0 # focal\nrotation = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]\ntranslation = [0.1, 0.2, 0.3]\n\n[cameras.tir]\nrotation = [[1,0,0],[0,1,0],[0,0,1]]\n"
        );
        // Missing keys are added to their table; another table is untouched.
        let out = replace_extrinsics("[cameras.tir]\nfx = 2.0 # focal\n\n[rig]\nyaw_axis = [0, 0, 1]\n", "tir", &r, &[0.0; 3]).unwrap();
        assert!(out.starts_with("[cameras.tir]\nfx = 2.0 # focal\nrotation = [[0.0, -1.0"), "{out}");
        assert!(out.ends_with("translation = [0.0, 0.0, 0.0]\n\n[rig]\nyaw_axis = [0, 0, 1]\n"), "{out}");
        let v: toml::Table = toml::from_str(&out).unwrap();
        assert_eq!(v["cameras"]["tir"]["rotation"][0][1].as_float(), Some(-1.0));
        assert!(replace_extrinsics(text, "nir", &r, &[0.0; 3]).is_none());
        assert!(replace_extrinsics("[cameras.rgb\n", "rgb", &r, &[0.0; 3]).is_none(), "not TOML");
    }
}
