//! `thermoflow colmap align`: a COLMAP model brought to metres and to a site (or room) frame
//! by absolute orientation with scale (Umeyama) from control points, with residuals, and
//! written as a COLMAP text model, the way COLMAP's own `model_aligner` transforms one.
//!
//! With `X_site = s·R·X_model + t`, a point moves to `s·R·X + t`, and an image's
//! `cam_from_world` (R_c, t_c) becomes (R_c·Rᵀ, s·t_c − R_c·Rᵀ·t): the camera frame is scaled
//! with the model, so poses stay rigid. Keypoints, tracks, colours and errors are kept.
use crate::error::{Error, Result};
use crate::input::colmap::{Model, Point3D};
use crate::tools::register::{fit_pairs, read_pairs, residuals_text, ControlPoint};
use serde::Serialize;
use std::fmt::Write as _;
use std::path::Path;
use thermoflow_operators::registration::Similarity;

/// Reads `name,model_x,model_y,model_z,site_x,site_y,site_z` (columns found by name, `name`
/// optional, `#` lines skipped).
pub fn read_control(path: &Path) -> Result<Vec<ControlPoint>> {
    read_pairs(path, "model", "site")
}

/// The fit of a model to its control points.
#[derive(Debug, Clone, Serialize)]
pub struct Alignment {
    /// Scale: site metres per model unit.
    pub scale: f64,
    /// `X_site = scale · rotation · X_model + translation`, row-major.
    pub rotation: [[f64; 3]; 3],
    /// See rotation, metres.
    pub translation: [f64; 3],
    /// RMS of the control points' residuals, metres.
    pub rms_m: f64,
    /// Per control point: name and residual, metres.
    pub residuals: Vec<(String, f64)>,
}

impl Alignment {
    fn similarity(&self) -> Similarity {
        Similarity { scale: self.scale, rotation: self.rotation, translation: self.translation }
    }
}

/// Fits the similarity from the control points (at least 3, not collinear).
pub fn fit(control: &Path) -> Result<Alignment> {
    let (sim, rms_m, residuals) = fit_pairs(control, &read_control(control)?, true)?;
    if !(sim.scale.is_finite() && sim.scale > 0.0) {
        return Err(Error::input(
            control,
            format!("the fitted scale {} is not positive: are model and site columns swapped or mirrored?", sim.scale),
        ));
    }
    Ok(Alignment { scale: sim.scale, rotation: sim.rotation, translation: sim.translation, rms_m, residuals })
}

fn mat_mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    [0, 1, 2].map(|i| [0, 1, 2].map(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
}

fn transpose(a: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    [0, 1, 2].map(|i| [0, 1, 2].map(|j| a[j][i]))
}

/// The model in the site frame (module doc).
pub fn transform(model: &Model, a: &Alignment) -> Model {
    let sim = a.similarity();
    let mut m = model.clone();
    let rt = transpose(&a.rotation);
    for im in m.images.values_mut() {
        let (rc, tc) = im.cam_from_world();
        let r = mat_mul(&rc, &rt);
        let rt_t = [0, 1, 2].map(|i| (0..3).map(|k| r[i][k] * a.translation[k]).sum::<f64>());
        im.t = [0, 1, 2].map(|i| a.scale * tc[i] - rt_t[i]);
        let q = nalgebra::UnitQuaternion::from_matrix(&nalgebra::Matrix3::from_fn(|i, j| r[i][j]));
        im.q_wxyz = [q.w, q.i, q.j, q.k];
    }
    for p in &mut m.points {
        p.xyz = sim.apply(p.xyz);
    }
    m
}

/// Writes a model as COLMAP text files (`cameras.txt`, `images.txt`, `points3D.txt`) into
/// `dir`, each written aside and renamed into place.
pub fn write_text(model: &Model, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::output(dir, e))?;
    let mut cams = String::from("# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n");
    for c in model.cameras.values() {
        let _ = write!(cams, "{} {} {} {}", c.id, c.model, c.width, c.height);
        for p in &c.params {
            let _ = write!(cams, " {p:?}");
        }
        cams.push('\n');
    }
    let mut imgs = String::from("# Image list with two lines of data per image:\n#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n#   POINTS2D[] as (X, Y, POINT3D_ID)\n");
    for im in model.images.values() {
        let [w, x, y, z] = im.q_wxyz;
        let [tx, ty, tz] = im.t;
        let _ = writeln!(imgs, "{} {w:?} {x:?} {y:?} {z:?} {tx:?} {ty:?} {tz:?} {} {}", im.id, im.camera_id, im.name);
        let kp: Vec<String> = im.points2d.iter().map(|(xy, p)| format!("{:?} {:?} {}", xy[0], xy[1], p.map_or(-1, |v| v as i64))).collect();
        imgs += &kp.join(" ");
        imgs.push('\n');
    }
    let mut pts = String::from(
        "# 3D point list with one line of data per point:\n#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n",
    );
    for Point3D { id, xyz, rgb, error, track } in &model.points {
        let _ = write!(pts, "{id} {:?} {:?} {:?} {} {} {} {error:?}", xyz[0], xyz[1], xyz[2], rgb[0], rgb[1], rgb[2]);
        for (i, k) in track {
            let _ = write!(pts, " {i} {k}");
        }
        pts.push('\n');
    }
    for (name, text) in [("cameras.txt", cams), ("images.txt", imgs), ("points3D.txt", pts)] {
        crate::output::sink::write_bytes(&dir.join(name), text.as_bytes())?;
    }
    Ok(())
}

impl Alignment {
    /// A table for the terminal.
    pub fn text(&self) -> String {
        format!("{}, scale {:?} (site metres per model unit)\n", residuals_text(&self.residuals, self.rms_m), self.scale)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::input::colmap::{read_model, Camera, Encoding, Image};
    use std::collections::BTreeMap;

    #[test]
    fn an_aligned_model_projects_its_points_where_the_original_did() {
        // A camera at the origin looking down +z and one turned; points in front.
        let q = nalgebra::UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1);
        let images: BTreeMap<u32, Image> = [(1, [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0]), (2, [q.w, q.i, q.j, q.k], [0.4, -0.1, 2.0])]
            .into_iter()
            .map(|(id, q_wxyz, t)| {
                (id, Image { id, q_wxyz, t, camera_id: 1, name: format!("{id}.jpg"), points2d: vec![([1.5, 2.5], Some(1))] })
            })
            .collect();
        let points = vec![Point3D { id: 1, xyz: [0.3, -0.2, 4.0], rgb: [1, 2, 3], error: 0.5, track: vec![(1, 0), (2, 0)] }];
        let cameras = [(1, Camera { id: 1, model: "PINHOLE", width: 10, height: 10, params: vec![5.0, 5.0, 5.0, 5.0] })].into();
        let model = Model { dir: "m".into(), encoding: Encoding::Text, cameras, images, points };
        let r = nalgebra::Rotation3::from_euler_angles(0.7, 0.1, -0.4);
        let a = Alignment {
            scale: 2.5,
            rotation: [0, 1, 2].map(|i| [0, 1, 2].map(|j| r[(i, j)])),
            translation: [10.0, -3.0, 1.5],
            rms_m: 0.0,
            residuals: vec![],
        };
        let site = transform(&model, &a);
        let in_camera = |m: &Model, id: u32, x: [f64; 3]| {
            let (r, t) = m.images[&id].cam_from_world();
            [0, 1, 2].map(|i| (0..3).map(|k| r[i][k] * x[k]).sum::<f64>() + t[i])
        };
        for id in [1, 2] {
            let before = in_camera(&model, id, model.points[0].xyz);
            let after = in_camera(&site, id, site.points[0].xyz);
            // The same ray, s times as far.
            for k in 0..3 {
                assert!((after[k] - a.scale * before[k]).abs() < 1e-12, "image {id} axis {k}: {after:?} vs {before:?}");
            }
        }
        let d = tempfile::tempdir().unwrap();
        write_text(&site, d.path()).unwrap();
        let back = read_model(d.path()).unwrap();
        assert_eq!(back.points, site.points);
        for (id, im) in &site.images {
            let b = &back.images[id];
            assert_eq!((b.t, b.name.as_str(), b.points2d.clone()), (im.t, im.name.as_str(), im.points2d.clone()));
            assert!(b.q_wxyz.iter().zip(&im.q_wxyz).all(|(x, y)| (x - y).abs() < 1e-15));
        }
    }
}
