//! `thermoflow import e57`: a campaign from an E57 file (ASTM E2807), the format terrestrial
//! scanners deliver.
//!
//! Each point cloud of the file becomes a scan: its points in the scanner's own frame go to
//! `lidar.ply` (doubles, with the intensity when the file has one, and the label when it is a
//! thermoflow export; points flagged invalid or with a direction only are left out), and its pose goes to `pose.toml` as an explicit
//! `[lidar_to_world]`, which places the scan instead of the head's kinematics. A cloud named
//! `ROOM/SCAN` (as `thermoflow export --format e57` names them) keeps those names; others
//! go to `--room` (default `imported`) under their own name made safe for a partition
//! directory, or `scanNNN`.
//!
//! A pinhole image associated with a cloud (or any pinhole image when the file has one
//! cloud) becomes the scan's `rgb.jpg`/`rgb.png`, and the camera it was taken with becomes
//! calibration.toml's `[cameras.rgb]`: fx = focalLength / pixelWidth, fy = focalLength /
//! pixelHeight, (cx, cy) = the principal point, read in our pixel convention (the centre of
//! the top-left pixel is (0, 0)); the Leica distortion extension (`dist:CV_*`, OpenCV's
//! order) gives fx, fy, cx, cy and k1 k2 p1 p2 k3 [k4 k5 k6] where present. An E57 camera
//! frame has x to the right, y up and looks along −z; the OpenCV frame is that one turned
//! half a turn about x. The RGB extrinsics are the image's pose relative to its scan's,
//! which a campaign holds once: images whose camera differs from the first one's, images of
//! other projections (spherical, cylindrical), second images of a scan and images that
//! belong to no cloud are left out and reported. The rig and the thermal camera come from
//! `--calibration` (an E57 file holds neither).
//!
//! The campaign is written beside `--out` and renamed into place when whole.
use crate::config::campaign::{read_calibration, valid_name};
use crate::config::edit::{fmt_matrix, fmt_vec};
use crate::error::{Error, Result};
use crate::input::points::LidarPoints;
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};
use serde::Serialize;
use std::collections::BTreeSet;
use std::io::Write;
use std::path::{Path, PathBuf};

/// What to import.
pub struct ImportOptions<'a> {
    /// The E57 file.
    pub file: &'a Path,
    /// The campaign directory to create (must not exist, or be empty).
    pub out: &'a Path,
    /// The room of clouds whose names do not give one.
    pub room: Option<&'a str>,
    /// A calibration.toml for the rig and the thermal camera.
    pub calibration: &'a Path,
}

/// One imported scan.
#[derive(Debug, Clone, Serialize)]
pub struct ImportedScan {
    /// Room.
    pub room: String,
    /// Scan.
    pub scan: String,
    /// The cloud's name in the file, when it has one.
    pub e57_name: Option<String>,
    /// Points written (valid Cartesian or spherical points).
    pub points: usize,
    /// The image that became the scan's RGB view.
    pub rgb: Option<String>,
}

/// An RGB camera read from a pinhole image: its intrinsics (Brown-Conrady, zeros where the
/// file gives no distortion) and its extrinsics (OpenCV frame, `X_C = rotation · X_L +
/// translation`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ImportedCamera {
    /// Model, size, focal lengths, principal point, distortion.
    #[serde(flatten)]
    pub intrinsics: crate::tools::calibrate::ImportedCamera,
    /// Camera from LiDAR.
    pub rotation: [[f64; 3]; 3],
    /// Camera from LiDAR, metres.
    pub translation: [f64; 3],
}

/// What an import wrote.
#[derive(Debug, Serialize)]
pub struct ImportReport {
    /// The E57 file.
    pub file: PathBuf,
    /// The campaign written.
    pub out: PathBuf,
    /// The scans, in the file's order.
    pub scans: Vec<ImportedScan>,
    /// Points over all scans.
    pub points: usize,
    /// The RGB camera taken from the images, if any.
    pub rgb_camera: Option<ImportedCamera>,
    /// Images left out, each with its reason.
    pub skipped_images: Vec<String>,
    /// Wall time, seconds.
    pub seconds: f64,
}

/// The Leica pinhole distortion extension of one image (`dist:CV_*`; zeros where omitted).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LeicaDistortion {
    /// k1 k2 p1 p2 k3 k4 k5 k6 (OpenCV's order).
    pub coefficients: [f64; 8],
    /// fx, fy, cx, cy in pixels (zeros when the file leaves them out).
    pub fx: f64,
    /// See `fx`.
    pub fy: f64,
    /// See `fx`.
    pub cx: f64,
    /// See `fx`.
    pub cy: f64,
}

/// The distortion extension of the image with `guid`, from an E57 file's XML section.
pub fn leica_distortion(xml: &str, guid: &str) -> Option<LeicaDistortion> {
    let doc = roxmltree::Document::parse(xml).ok()?;
    let image = doc
        .descendants()
        .filter(|n| n.tag_name().name() == "guid" && n.text().map(str::trim) == Some(guid))
        .find_map(|n| n.parent().filter(|p| p.children().any(|c| c.tag_name().name() == "pinholeRepresentation")))?;
    let dist = image.children().find(|c| c.tag_name().name() == "distortion")?;
    let value = |name: &str| -> f64 {
        dist.children()
            .find(|c| c.tag_name().name() == name)
            .and_then(|c| c.text())
            .and_then(|t| t.trim().parse().ok())
            .filter(|v: &f64| v.is_finite())
            .unwrap_or(0.0)
    };
    let coefficients = ["CV_K1", "CV_K2", "CV_P1", "CV_P2", "CV_K3", "CV_K4", "CV_K5", "CV_K6"].map(value);
    Some(LeicaDistortion { coefficients, fx: value("CV_FX"), fy: value("CV_FY"), cx: value("CV_CX"), cy: value("CV_CY") })
}

/// A name that may become a partition directory, from any string (None when nothing is left).
fn safe_name(s: &str) -> Option<String> {
    let mut n: String = s.trim().chars().map(|c| if c.is_ascii_alphanumeric() || "._-".contains(c) { c } else { '_' }).collect();
    if !n.starts_with(|c: char| c.is_ascii_alphabetic()) {
        n.insert(0, 's');
    }
    n.truncate(64);
    valid_name(&n).then_some(n)
}

/// An E57 pose as (R, t), `X_dst = R·X_src + t`; identity when absent.
fn rigid(t: Option<&e57::Transform>) -> Option<(Matrix3<f64>, Vector3<f64>)> {
    let Some(t) = t else { return Some((Matrix3::identity(), Vector3::zeros())) };
    let q = Quaternion::new(t.rotation.w, t.rotation.x, t.rotation.y, t.rotation.z);
    let v = Vector3::new(t.translation.x, t.translation.y, t.translation.z);
    if !(q.norm().is_finite() && q.norm() > 1e-9 && v.iter().all(|x| x.is_finite())) {
        return None;
    }
    Some((UnitQuaternion::from_quaternion(q).to_rotation_matrix().into_inner(), v))
}

fn rows(m: &Matrix3<f64>) -> [[f64; 3]; 3] {
    [[m[(0, 0)], m[(0, 1)], m[(0, 2)]], [m[(1, 0)], m[(1, 1)], m[(1, 2)]], [m[(2, 0)], m[(2, 1)], m[(2, 2)]]]
}

/// OpenCV camera from LiDAR, from an E57 image pose (camera → world) and a scan pose (LiDAR →
/// world). The E57 camera frame (x right, y up, looking along −z) is OpenCV's (x right, y
/// down, looking along +z) turned half a turn about x.
fn camera_from_lidar(
    world_from_image: &(Matrix3<f64>, Vector3<f64>),
    world_from_lidar: &(Matrix3<f64>, Vector3<f64>),
) -> (Matrix3<f64>, Vector3<f64>) {
    let world_from_camera = world_from_image.0 * Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
    (world_from_camera.transpose() * world_from_lidar.0, world_from_camera.transpose() * (world_from_lidar.1 - world_from_image.1))
}

/// The camera a pinhole image was taken with, relative to its scan's LiDAR frame.
fn camera_of(
    img: &e57::Image,
    pin: &e57::PinholeImage,
    xml: &str,
    world_from_lidar: &(Matrix3<f64>, Vector3<f64>),
) -> std::result::Result<ImportedCamera, String> {
    let p = &pin.properties;
    let positive = |v: f64| v.is_finite() && v > 0.0;
    let dist = img.guid.as_deref().and_then(|g| leica_distortion(xml, g));
    let (mut fx, mut fy, mut cx, mut cy) = (0.0, 0.0, p.principal_x, p.principal_y);
    if positive(p.focal_length) && positive(p.pixel_width) && positive(p.pixel_height) {
        (fx, fy) = (p.focal_length / p.pixel_width, p.focal_length / p.pixel_height);
    }
    let mut distortion = Vec::new();
    if let Some(d) = &dist {
        if positive(d.fx) && positive(d.fy) {
            (fx, fy, cx, cy) = (d.fx, d.fy, d.cx, d.cy);
        }
        let n = if d.coefficients[5..].iter().all(|v| *v == 0.0) { 5 } else { 8 };
        distortion = d.coefficients[..n].to_vec();
    }
    if !(positive(fx) && positive(fy)) {
        return Err(format!(
            "no usable focal length (focalLength {} m, pixel {} × {} m, and no distortion extension with CV_FX, CV_FY)",
            p.focal_length, p.pixel_width, p.pixel_height
        ));
    }
    if p.width < 2 || p.height < 2 || !(cx.is_finite() && cy.is_finite()) {
        return Err(format!("a {}×{} image with principal point ({cx}, {cy}) is not a camera", p.width, p.height));
    }
    let image_pose = rigid(img.transform.as_ref()).ok_or("its pose is not a rotation and a translation")?;
    let (rotation, translation) = camera_from_lidar(&image_pose, world_from_lidar);
    Ok(ImportedCamera {
        intrinsics: crate::tools::calibrate::ImportedCamera {
            model: "brown-conrady".into(),
            width: p.width,
            height: p.height,
            fx,
            fy,
            cx,
            cy,
            distortion: if distortion.is_empty() { vec![0.0; 5] } else { distortion },
        },
        rotation: rows(&rotation),
        translation: [translation.x, translation.y, translation.z],
    })
}

/// The same camera within a micro-radian and a tenth of a millimetre.
fn same_camera(a: &ImportedCamera, b: &ImportedCamera) -> bool {
    let close = |x: &[f64], y: &[f64], tol: f64| x.len() == y.len() && x.iter().zip(y).all(|(p, q)| (p - q).abs() <= tol);
    let (i, j) = (&a.intrinsics, &b.intrinsics);
    (i.width, i.height) == (j.width, j.height)
        && close(&[i.fx, i.fy, i.cx, i.cy], &[j.fx, j.fy, j.cx, j.cy], 1e-9 * i.fx.max(1.0))
        && close(&i.distortion, &j.distortion, 1e-12)
        && close(a.rotation.as_flattened(), b.rotation.as_flattened(), 1e-6)
        && close(&a.translation, &b.translation, 1e-4)
}

/// Writes points as binary little-endian PLY: doubles x y z, float intensity and int label
/// when present.
pub(crate) fn write_lidar_ply(path: &Path, points: &LidarPoints, source: &str) -> Result<()> {
    let f = std::fs::File::create(path).map_err(|e| Error::output(path, e))?;
    let mut w = std::io::BufWriter::with_capacity(1 << 20, f);
    let mut header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment {source}\nelement vertex {}\nproperty double x\nproperty double y\nproperty double z\n",
        points.xyz.len()
    );
    if points.intensity.is_some() {
        header.push_str("property float intensity\n");
    }
    if points.label.is_some() {
        header.push_str("property int label\n");
    }
    header.push_str("end_header\n");
    let record = 24 + 4 * (usize::from(points.intensity.is_some()) + usize::from(points.label.is_some()));
    let mut buf = Vec::with_capacity(header.len() + points.xyz.len() * record);
    buf.extend_from_slice(header.as_bytes());
    for (i, p) in points.xyz.iter().enumerate() {
        for v in p {
            buf.extend_from_slice(&v.to_le_bytes());
        }
        if let Some(v) = &points.intensity {
            buf.extend_from_slice(&v[i].to_le_bytes());
        }
        if let Some(v) = &points.label {
            buf.extend_from_slice(&v[i].to_le_bytes());
        }
    }
    w.write_all(&buf).and_then(|_| w.flush()).map_err(|e| Error::output(path, e))
}

pub(crate) fn write_text(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).map_err(|e| Error::output(path, e))
}

/// Imports an E57 file as a new campaign; `progress(done, total)` after each cloud.
pub fn import_e57(opts: &ImportOptions, progress: &dyn Fn(usize, usize)) -> Result<ImportReport> {
    let t0 = std::time::Instant::now();
    let (file, out) = (opts.file, opts.out);
    if out.exists() && std::fs::read_dir(out).map(|mut d| d.next().is_some()).unwrap_or(true) {
        return Err(Error::output(out, "exists and is not an empty directory: import writes a new campaign"));
    }
    let calibration_text = std::fs::read_to_string(opts.calibration).map_err(|e| Error::input(opts.calibration, e))?;
    read_calibration(opts.calibration)?;
    let bad = |e: e57::Error| Error::input(file, format!("not a readable E57 file: {e}"));
    let mut reader = e57::E57Reader::from_file(file).map_err(bad)?;
    let clouds = reader.pointclouds();
    if clouds.is_empty() {
        return Err(Error::input(file, "holds no point cloud (an E57 file of images alone is not a campaign)"));
    }
    let default_room = match opts.room {
        Some(r) if valid_name(r) => r.to_string(),
        Some(r) => return Err(Error::input(file, format!("--room '{r}' is not a valid name (^[A-Za-z][A-Za-z0-9._-]{{0,63}}$)"))),
        None => "imported".to_string(),
    };
    // Names and poses first: a bad pose stops the import before anything is written.
    let mut taken = BTreeSet::new();
    let mut plan = Vec::with_capacity(clouds.len());
    for (k, pc) in clouds.iter().enumerate() {
        let own = pc.name.as_deref().and_then(|n| n.split_once('/')).filter(|(r, s)| valid_name(r) && valid_name(s));
        let (room, mut scan) = match (own, opts.room) {
            (Some((r, s)), None) => (r.to_string(), s.to_string()),
            _ => (default_room.clone(), pc.name.as_deref().and_then(safe_name).unwrap_or_else(|| format!("scan{:03}", k + 1))),
        };
        if taken.contains(&(room.clone(), scan.clone())) {
            scan = format!("{}_{}", &scan[..scan.len().min(58)], k + 1);
        }
        taken.insert((room.clone(), scan.clone()));
        let pose = rigid(pc.transform.as_ref())
            .ok_or_else(|| Error::input(file, format!("point cloud {k}: its pose is not a rotation and a translation")))?;
        plan.push((room, scan, pose));
    }
    // Images: each pinhole image to its cloud (any cloud when the file has one).
    let xml = reader.xml().to_string();
    let mut skipped_images = Vec::new();
    let mut image_of: Vec<Option<(e57::Image, e57::PinholeImage)>> = vec![None; clouds.len()];
    for (i, img) in reader.images().into_iter().enumerate() {
        let label = img.name.clone().or_else(|| img.guid.clone()).unwrap_or_else(|| format!("image {i}"));
        let Some(e57::Projection::Pinhole(pin)) = img.projection.clone() else {
            skipped_images.push(format!("{label}: not a pinhole image (spherical, cylindrical or a preview only)"));
            continue;
        };
        let owner = match &img.pointcloud_guid {
            Some(g) => clouds.iter().position(|pc| pc.guid.as_deref() == Some(g.as_str())),
            None if clouds.len() == 1 => Some(0),
            None => None,
        };
        match owner {
            None => skipped_images.push(format!("{label}: belongs to no point cloud of the file")),
            Some(k) if image_of[k].is_some() => {
                skipped_images.push(format!("{label}: a second image of {}/{} (a scan takes one RGB view)", plan[k].0, plan[k].1))
            }
            Some(k) => image_of[k] = Some((img, pin)),
        }
    }
    let parent = out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).map_err(|e| Error::output(parent, e))?;
    let stem = out.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "campaign".into());
    let tmp = parent.join(format!(".{stem}.import-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let result = std::thread::scope(|threads| -> Result<(Vec<ImportedScan>, Option<ImportedCamera>)> {
        let mut scans = Vec::with_capacity(clouds.len());
        let mut camera: Option<ImportedCamera> = None;
        // A cloud's PLY is written on its own thread while the next cloud is decoded.
        let mut writing: Option<std::thread::ScopedJoinHandle<'_, Result<()>>> = None;
        let joined = |w: Option<std::thread::ScopedJoinHandle<'_, Result<()>>>| -> Result<()> {
            w.map_or(Ok(()), |h| h.join().unwrap_or_else(|_| Err(Error::Internal("the PLY writer panicked".into()))))
        };
        for (k, (pc, (room, scan, pose))) in clouds.iter().zip(&plan).enumerate() {
            let dir = tmp.join("rooms").join(room).join("scans").join(scan);
            std::fs::create_dir_all(&dir).map_err(|e| Error::output(&dir, e))?;
            let points = crate::input::e57::read_cloud(&mut reader, pc, file)
                .map_err(|e| Error::input(file, format!("point cloud {k} ({room}/{scan}): {e}")))?;
            let n_points = points.xyz.len();
            let source = format!("imported from {} (point cloud {k})", file.file_name().unwrap_or_default().to_string_lossy());
            joined(writing.take())?;
            let (ply, what) = (dir.join("lidar.ply"), source.clone());
            writing = Some(threads.spawn(move || write_lidar_ply(&ply, &points, &what)));
            write_text(
                &dir.join("pose.toml"),
                &format!(
                    "# {source}: placed by the scanner's own registration, not by head angles\nyaw_deg = 0.0\npitch_deg = 0.0\n\n[lidar_to_world]\nrotation = {}\ntranslation = {}\n",
                    fmt_matrix(&rows(&pose.0)),
                    fmt_vec(&[pose.1.x, pose.1.y, pose.1.z])
                ),
            )?;
            let mut rgb = None;
            if let Some((img, pin)) = &image_of[k] {
                let label = img.name.clone().or_else(|| img.guid.clone()).unwrap_or_else(|| format!("the image of {room}/{scan}"));
                match camera_of(img, pin, &xml, pose) {
                    Err(why) => skipped_images.push(format!("{label}: {why}")),
                    Ok(c) if camera.as_ref().is_some_and(|first| !same_camera(first, &c)) => skipped_images.push(format!(
                        "{label}: its camera (intrinsics or pose relative to the scan) differs from the first image's, and a campaign has one RGB camera"
                    )),
                    Ok(c) => {
                        let name = match pin.blob.format {
                            e57::ImageFormat::Jpeg => "rgb.jpg",
                            e57::ImageFormat::Png => "rgb.png",
                        };
                        let path = dir.join(name);
                        let mut f = std::io::BufWriter::new(std::fs::File::create(&path).map_err(|e| Error::output(&path, e))?);
                        reader.blob(&pin.blob.data, &mut f).map_err(|e| Error::input(file, format!("image {label}: {e}")))?;
                        f.flush().map_err(|e| Error::output(&path, e))?;
                        drop(f);
                        let dims = image::ImageReader::open(&path)
                            .and_then(|r| r.with_guessed_format())
                            .map_err(|e| e.to_string())
                            .and_then(|r| r.into_dimensions().map_err(|e| e.to_string()));
                        match dims {
                            Ok((w, h)) if (w, h) == (c.intrinsics.width, c.intrinsics.height) => {
                                camera.get_or_insert(c);
                                rgb = Some(label);
                            }
                            Ok((w, h)) => {
                                let _ = std::fs::remove_file(&path);
                                skipped_images.push(format!("{label}: the picture is {w}×{h} but its pinhole model says {}×{}", c.intrinsics.width, c.intrinsics.height));
                            }
                            Err(e) => {
                                let _ = std::fs::remove_file(&path);
                                skipped_images.push(format!("{label}: the embedded picture does not decode: {e}"));
                            }
                        }
                    }
                }
            }
            scans.push(ImportedScan { room: room.clone(), scan: scan.clone(), e57_name: pc.name.clone(), points: n_points, rgb });
            progress(k + 1, clouds.len());
        }
        joined(writing.take())?;
        let name = file.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "imported".into());
        write_text(
            &tmp.join("campaign.toml"),
            &format!("# imported from {} by thermoflow import e57\nname = {:?}\nformat_version = 1\n", file.display(), name),
        )?;
        let cal = tmp.join("calibration.toml");
        write_text(&cal, &calibration_text)?;
        if let Some(c) = &camera {
            c.intrinsics.write(&cal, crate::config::params::CameraName::Rgb)?;
            crate::output::sink::rewrite_calibration(
                &cal,
                "cameras.rgb",
                &[("rotation", fmt_matrix(&c.rotation)), ("translation", fmt_vec(&c.translation))],
            )?;
        }
        Ok((scans, camera))
    });
    let (scans, rgb_camera) = match result {
        Ok(v) => v,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e);
        }
    };
    if out.exists() {
        std::fs::remove_dir(out).map_err(|e| Error::output(out, e))?;
    }
    std::fs::rename(&tmp, out).map_err(|e| Error::output(out, e))?;
    let points = scans.iter().map(|s| s.points).sum();
    Ok(ImportReport {
        file: file.to_path_buf(),
        out: out.to_path_buf(),
        scans,
        points,
        rgb_camera,
        skipped_images,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_made_safe_for_partitions() {
        assert_eq!(safe_name("Scan 001").as_deref(), Some("Scan_001"));
        assert_eq!(safe_name("001").as_deref(), Some("s001"));
        assert_eq!(safe_name("Stn/Ä").as_deref(), Some("Stn__"));
        assert_eq!(safe_name(&"x".repeat(80)).map(|s| s.len()), Some(64));
    }

    /// An image pose 10 cm beside the scanner's, looking along the scanner's +x: the camera
    /// sees the point 2 m along +x on its optical axis, 10 cm to the side.
    #[test]
    fn image_poses_become_opencv_extrinsics() {
        let lidar = (Matrix3::identity(), Vector3::new(5.0, 0.0, 1.0));
        // E57 camera looking along +x (its −z), y up = world z: columns x_c, y_c, z_c in world.
        let r = Matrix3::from_columns(&[Vector3::new(0.0, -1.0, 0.0), Vector3::new(0.0, 0.0, 1.0), Vector3::new(-1.0, 0.0, 0.0)]);
        let q = UnitQuaternion::from_matrix(&r);
        let t = e57::Transform {
            rotation: e57::Quaternion { w: q.w, x: q.i, y: q.j, z: q.k },
            translation: e57::Translation { x: 5.0, y: 0.1, z: 1.0 },
        };
        let (rot, tr) = camera_from_lidar(&rigid(Some(&t)).unwrap(), &lidar);
        let xc = rot * Vector3::new(2.0, 0.1, 0.0) + tr;
        assert!((xc - Vector3::new(0.0, 0.0, 2.0)).norm() < 1e-12, "{xc}");
        // Above the scanner is up in the picture (−y in OpenCV).
        let up = rot * Vector3::new(2.0, 0.1, 0.5) + tr;
        assert!(up.y < 0.0 && up.x.abs() < 1e-12, "{up}");
    }
}
