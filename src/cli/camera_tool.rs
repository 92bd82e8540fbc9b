//! `thermoflow camera batch`: projects points and undistorts pixels through camera models
//! given as JSON, for checking our lens models against other tools (OpenCV in the tests).
//!
//! Input: `{"cases": [{"camera": {"model", "width", "height", "fx", "fy", "cx", "cy",
//! "distortion"}, "points": [[x, y, z], …], "pixels": [[u, v], …]}]}` (points in the camera
//! frame). Output: per case `projected` ([u, v] or null), `reject` (null, "behind",
//! "beyond-turning-point"), `undistorted` ([x/z, y/z] or null when the inverse does not converge).
use serde::{Deserialize, Serialize};
use std::path::Path;
use thermoflow::config::params::CameraName;
use thermoflow::error::{Error, Result};
use thermoflow_operators::camera::{Camera, Intrinsics, LensModel, Pixel, ProjectionReject};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraJson {
    model: String,
    width: u32,
    height: u32,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    #[serde(default)]
    distortion: Vec<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CaseJson {
    camera: CameraJson,
    #[serde(default)]
    points: Vec<[f64; 3]>,
    #[serde(default)]
    pixels: Vec<[f64; 2]>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct BatchJson {
    cases: Vec<CaseJson>,
}

/// Results of one case.
#[derive(Debug, Serialize)]
pub struct CaseResult {
    /// Projected pixels (unbounded: also outside the image), null when rejected.
    pub projected: Vec<Option<[f64; 2]>>,
    /// Why a point has no pixel.
    pub reject: Vec<Option<&'static str>>,
    /// Undistorted normalised coordinates, null when the inverse did not converge.
    pub undistorted: Vec<Option<[f64; 2]>>,
    /// The distortion's validity limit (radius, or angle for kannala-brandt); null if none.
    pub max_radius: Option<f64>,
}

/// Runs a batch file.
pub fn batch(input: &Path) -> Result<Vec<CaseResult>> {
    let text = std::fs::read_to_string(input).map_err(|e| Error::input(input, e))?;
    let b: BatchJson = serde_json::from_str(&text).map_err(|e| Error::input(input, format!("invalid batch JSON: {e}")))?;
    b.cases
        .into_iter()
        .enumerate()
        .map(|(i, c)| {
            let j = &c.camera;
            let lens = LensModel::from_name(&j.model, &j.distortion).map_err(|e| Error::input(input, format!("case {i}: {e}")))?;
            let intr = Intrinsics { width: j.width, height: j.height, fx: j.fx, fy: j.fy, cx: j.cx, cy: j.cy };
            let cam = Camera::new(intr, lens).map_err(|e| Error::input(input, format!("case {i}: {e}")))?;
            let max_radius = Some(cam.max_radius()).filter(|r| r.is_finite());
            let mut r = CaseResult { projected: Vec::new(), reject: Vec::new(), undistorted: Vec::new(), max_radius };
            for p in &c.points {
                match cam.project_unbounded(*p) {
                    Ok(px) => {
                        r.projected.push(Some([px.u, px.v]));
                        r.reject.push(None);
                    }
                    Err(e) => {
                        r.projected.push(None);
                        r.reject.push(Some(match e {
                            ProjectionReject::Behind => "behind",
                            ProjectionReject::BeyondTurningPoint => "beyond-turning-point",
                            ProjectionReject::OutOfImage => "outside",
                        }));
                    }
                }
            }
            for px in &c.pixels {
                r.undistorted.push(cam.undistort(Pixel { u: px[0], v: px[1] }).ok().map(|n| [n.x, n.y]));
            }
            Ok(r)
        })
        .collect()
}

/// Writes an undistorted copy of `input` (a camera image of the rig in `calibration`).
pub fn rectify(calibration: &Path, which: CameraName, input: &Path, output: &Path) -> Result<()> {
    use thermoflow_operators::camera::rectification_map;
    use thermoflow_operators::sampling::remap;
    let cal = thermoflow::config::campaign::read_calibration(calibration)?;
    let setup = *cal.camera(which);
    let i = setup.camera.intrinsics;
    let map = rectification_map(&setup.camera);
    let png = |e: image::ImageError| Error::output(output, e);
    if which == CameraName::Rgb {
        let img = thermoflow::input::images::read_rgb(input, (i.width, i.height))?;
        let out = remap(&img.data, i.width, i.height, 3, &map, |v| v.round().clamp(0.0, 255.0) as u8);
        let buf = image::RgbImage::from_raw(i.width, i.height, out).ok_or_else(|| Error::Internal("rectified buffer size".into()))?;
        thermoflow::output::sink::write_atomic(output, |f| buf.write_to(f, image::ImageFormat::Png).map_err(png))
    } else {
        let img = thermoflow::input::images::read_raw16(input, (i.width, i.height))?;
        let out = remap(&img.data, i.width, i.height, 1, &map, |v| v.round().clamp(0.0, 65535.0) as u16);
        let buf = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(i.width, i.height, out)
            .ok_or_else(|| Error::Internal("rectified buffer size".into()))?;
        thermoflow::output::sink::write_atomic(output, |f| buf.write_to(f, image::ImageFormat::Png).map_err(png))
    }
}
