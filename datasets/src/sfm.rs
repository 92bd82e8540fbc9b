//! `thermoflow synth --views N`: image-based captures (the Ham & Golparvar-Fard workflow) with
//! ground truth. A handheld pair — a digital camera and a radiometric thermal camera fixed a
//! few centimetres apart — walks a loop through each room ([`view_path`]); for every view the
//! pair's two images are ray cast from the same [`Scene`]s as the scan campaigns, and what a
//! COLMAP reconstruction of the digital images would hold is written in COLMAP's own formats:
//!
//! ```text
//! CAPTURE/sparse/cameras.txt, images.txt, points3D.txt   the sparse model (COLMAP text)
//! CAPTURE/fused.ply, fused.ply.vis                       the dense points and their views
//! CAPTURE/images/vNNN.jpg                                digital photos
//! CAPTURE/thermal/vNNN.png                               16-bit raw counts, paired by name
//! CAPTURE/calibration.toml                               the pair (TIR relative to the digital camera)
//! CAPTURE/control.csv                                    4 control points, model and site (room) frame
//! CAPTURE/room.toml                                      the room's [thermal] scene settings
//! CAPTURE/model_frame.toml                               synthetic only: the model frame's similarity
//! ```
//!
//! The model is in an arbitrary frame and scale (as structure from motion leaves it):
//! `X_model = s·R·X_room + t` with s in [0.3, 0.7]. Dense points are each view's pixels ray
//! cast on a jittered grid with 3 mm of depth noise (a multi-view stereo depth map), their
//! `fused.ply.vis` the views whose digital camera truly sees them; every tenth one is also a
//! sparse point with that track. Poses may be written with a known error (`pose_noise_*`):
//! each view's rotation turned by that angle about a random axis, its centre moved by that
//! distance in a random direction.
//!
//! The truth ([`CaptureTruth`]) stays in memory: the campaign's ground truth depends on which
//! view the import gives each point, so [`write_truth`] writes it after the import.
use crate::rng::{hash_normal, hash_unit, mix, Rng};
use crate::scene::Scene;
use crate::synth::{cast_pixels, shade_rgb, tir_counts, ScanGeometry, SynthCamera, SynthRig, ELEMENT_SAMPLE_STEP_M};
use arrow_array::{ArrayRef, BooleanArray, Float32Array, RecordBatch, UInt32Array};
use arrow_schema::{DataType, Field, Schema};
use rayon::prelude::*;
use std::fmt::Write as _;
use std::io;
use std::path::Path;
use std::sync::Arc;
use thermoflow_operators::camera::{BrownConrady, Camera, LensModel, Pixel};
use thermoflow_operators::frames::{Lidar, Room, Transform};

/// Depth noise of the dense points (multi-view stereo), standard deviation in metres.
pub const DEPTH_NOISE_M: f64 = 0.003;
/// Noise of the control points' model coordinates (as triangulated), metres.
pub const CONTROL_NOISE_M: f64 = 0.002;
/// Every this many dense points is also a sparse (`points3D`) point.
pub const SPARSE_EVERY: usize = 10;
/// Distance of the thermal camera's centre from the digital camera's, metres.
pub const PAIR_OFFSET_M: f64 = 0.04;
/// When the first view of room00 is taken (2026-03-02 10:00:00, seconds since 1970); each
/// room an hour later, each view [`VIEW_INTERVAL_S`] after the one before.
pub const CAPTURE_START_S: f64 = 1_772_445_600.0;
/// Seconds between views.
pub const VIEW_INTERVAL_S: f64 = 2.0;
/// How much later than the photo the thermal camera's clock stamps its image.
pub const THERMAL_LAG_S: f64 = 0.2;

/// Settings of an image-based capture.
#[derive(Debug, Clone, PartialEq)]
pub struct SfmConfig {
    /// Seed of everything random (the rooms are those of a scan campaign with this seed).
    pub seed: u64,
    /// View pairs per room.
    pub views: usize,
    /// Dense points per view.
    pub points_per_view: usize,
    /// Digital image size.
    pub rgb_size: (u32, u32),
    /// Thermal image size.
    pub tir_size: (u32, u32),
    /// TIR noise (NETD), millikelvin.
    pub netd_mk: f64,
    /// Error of the written poses: rotation, degrees…
    pub pose_noise_deg: f64,
    /// …and camera centre, metres.
    pub pose_noise_m: f64,
}

impl Default for SfmConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            views: 40,
            points_per_view: 4000,
            rgb_size: (640, 480),
            tir_size: (320, 240),
            netd_mk: crate::synth::DEFAULT_NETD_MK,
            pose_noise_deg: 0.0,
            pose_noise_m: 0.0,
        }
    }
}

/// What a capture's truth holds, per dense point (in `fused.ply` order) and per view.
#[derive(Debug, Clone)]
pub struct CaptureTruth {
    /// Room name.
    pub room: String,
    /// True surface temperature of each dense point, °C.
    pub temperature_c: Vec<f32>,
    /// Views (image ids) whose digital camera truly sees each point.
    pub rgb_views: Vec<Vec<u32>>,
    /// Views whose thermal camera truly sees each point.
    pub tir_views: Vec<Vec<u32>>,
    /// View names (= image file stems) by image id (id k + 1 at index k).
    pub names: Vec<String>,
    /// True room_from_camera of each view's digital camera, row-major 4×4.
    pub poses: Vec<[f64; 16]>,
    /// Elements with ≥ 50 truly TIR-visible dense points: kind and centroid of the surface a
    /// thermal view sees, area-weighted (room frame).
    pub elements: Vec<(&'static str, [f64; 3])>,
}

fn rot_about(axis: [f64; 3], angle: f64) -> nalgebra::Rotation3<f64> {
    nalgebra::Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(nalgebra::Vector3::from(axis)), angle)
}

fn unit_vector(rng: &mut Rng) -> [f64; 3] {
    loop {
        let v = [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)];
        let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        if n > 0.1 && n <= 1.0 {
            return v.map(|c| c / n);
        }
    }
}

/// The pair: a digital camera (its frame is the "LiDAR" frame of the imported campaign, so
/// its extrinsics are the identity) and a thermal camera [`PAIR_OFFSET_M`] beside it.
pub fn pair(rng: &mut Rng, cfg: &SfmConfig) -> SynthRig {
    let mut cam = |size: (u32, u32), half_hfov_deg: f64, dist: Vec<f64>| {
        let intr = crate::synth::intrinsics(rng, size, half_hfov_deg);
        let lens = LensModel::BrownConrady(BrownConrady::from_slice(&dist).expect("4 or 5 coefficients"));
        (Camera::new(intr, lens).expect("valid synthetic camera"), dist)
    };
    // Digital: OPENCV in COLMAP's terms (k1 k2 p1 p2); thermal: 45° wide, stronger distortion.
    let (rgb_cam, rgb_dist) = cam(cfg.rgb_size, 32.0, vec![-0.08, 0.03, 0.0006, -0.0004]);
    let (tir_cam, tir_dist) = cam(cfg.tir_size, 22.5, vec![-0.19, 0.09, 0.0010, 0.0007, -0.015]);
    let tilt = rot_about(unit_vector(rng), rng.range(0.3, 0.8).to_radians());
    let m = tilt.matrix();
    let r = [[m[(0, 0)], m[(0, 1)], m[(0, 2)]], [m[(1, 0)], m[(1, 1)], m[(1, 2)]], [m[(2, 0)], m[(2, 1)], m[(2, 2)]]];
    // The thermal camera below the digital one and a little to the side (camera frame: y down).
    let c = [0.35 * PAIR_OFFSET_M, 0.94 * PAIR_OFFSET_M, 0.0];
    let t = [0, 1, 2].map(|i| -(r[i][0] * c[0] + r[i][1] * c[1] + r[i][2] * c[2]));
    let base = SynthRig::generate(&mut Rng::new(mix(cfg.seed ^ 0x7061_6972)), &crate::synth::SynthConfig::default());
    SynthRig {
        rgb: SynthCamera { camera: rgb_cam, distortion: rgb_dist, camera_from_lidar: Transform::identity() },
        tir: SynthCamera {
            camera: tir_cam,
            distortion: tir_dist,
            camera_from_lidar: Transform::from_rotation_translation(r, t).expect("rotation"),
        },
        ..base
    }
}

/// The views of a room: a loop around its centre at eye height, each view looking across the
/// room (away from the loop's centre by at most 35°), pitched level, up 30°, up 60° (the
/// ceiling) and down 20° in turn. Returns room_from_camera of each digital camera.
pub fn view_path(scene: &Scene, n: usize, seed: u64) -> Vec<Transform<Room, Lidar>> {
    let [w, d, h] = scene.dims;
    let centre = [w / 2.0, d / 2.0];
    let pitches = [0.0f64, 30.0, 60.0, -20.0];
    (0..n)
        .map(|k| {
            let a = std::f64::consts::TAU * k as f64 / n as f64;
            let mut shrink = 1.0;
            let pos = loop {
                let p = [
                    centre[0] + 0.3 * w * shrink * a.cos(),
                    centre[1] + 0.3 * d * shrink * a.sin(),
                    (1.5 + 0.15 * (3.0 * a).sin()).min(h - 0.5),
                ];
                let clear = !scene.inside_solid(p)
                    && [[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]
                        .iter()
                        .all(|dir| scene.cast(p, *dir).is_none_or(|hit| hit.t > 0.4));
                if clear || shrink < 0.2 {
                    break p;
                }
                shrink *= 0.8;
            };
            // Looking outwards from the loop's centre, across the room's far side.
            let yaw = a + std::f64::consts::PI + (hash_unit(&[seed, k as u64, 1]) - 0.5).to_radians() * 70.0;
            let pitch = (pitches[k % pitches.len()] + 6.0 * (hash_unit(&[seed, k as u64, 2]) - 0.5)).to_radians();
            let f = [yaw.cos() * pitch.cos(), yaw.sin() * pitch.cos(), pitch.sin()];
            // OpenCV camera axes in the room frame: x right, y down, z forward.
            let up = [0.0, 0.0, 1.0];
            let cross = |a: [f64; 3], b: [f64; 3]| [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
            let right = cross(f, up);
            let rn = (right[0] * right[0] + right[1] * right[1] + right[2] * right[2]).sqrt();
            let right = right.map(|c| c / rn);
            let down = cross(f, right);
            let roll = (hash_unit(&[seed, k as u64, 3]) - 0.5) * 6f64.to_radians();
            let (cr, sr) = (roll.cos(), roll.sin());
            let x = [0, 1, 2].map(|i| cr * right[i] + sr * down[i]);
            let y = [0, 1, 2].map(|i| -sr * right[i] + cr * down[i]);
            let r = [[x[0], y[0], f[0]], [x[1], y[1], f[1]], [x[2], y[2], f[2]]];
            Transform::from_rotation_translation(r, pos).expect("orthonormal camera axes")
        })
        .collect()
}

fn write_file(path: &Path, bytes: &[u8]) -> io::Result<()> {
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d)?;
    }
    std::fs::write(path, bytes)
}

/// A dense point of the capture.
struct Dense {
    room: [f64; 3],
    true_room: [f64; 3],
    rgb: [u8; 3],
    label: i32,
    normal: [f64; 3],
    temperature_c: f32,
    element: Option<usize>,
    rgb_views: Vec<u32>,
    tir_views: Vec<u32>,
}

/// Writes the capture of room `room_index` (the scene of `thermoflow synth --seed S`'s room of
/// that index) to `dir` and returns its truth.
pub fn write_capture(dir: &Path, cfg: &SfmConfig, room_index: usize) -> io::Result<CaptureTruth> {
    if cfg.views < 2 || cfg.points_per_view == 0 {
        return Err(io::Error::other("an image-based capture needs at least 2 views and 1 point per view"));
    }
    let room = format!("room{room_index:02}");
    let mut rng = Rng::new(mix(cfg.seed ^ 0x0073_666d));
    let rig = pair(&mut rng, cfg);
    let mut room_rng = Rng::new(mix(cfg.seed ^ mix(room_index as u64 + 1)));
    let scene = Scene::generate(&mut room_rng, crate::synth::SURFACE_EMISSIVITY, crate::synth::BOARD_EMISSIVITY);
    let room_seed = mix(cfg.seed ^ mix(room_index as u64 + 1) ^ 0x0076_6965);
    let truth_poses = view_path(&scene, cfg.views, room_seed);
    let geos: Vec<ScanGeometry> = truth_poses.iter().map(|p| ScanGeometry { room_from_lidar: *p }).collect();
    let names: Vec<String> = (0..cfg.views).map(|k| format!("v{k:03}")).collect();
    // Images and dense points, view by view.
    let mut dense: Vec<Dense> = Vec::new();
    let (rw, rh) = cfg.rgb_size;
    for (k, geo) in geos.iter().enumerate() {
        let seed = mix(room_seed ^ mix(k as u64 + 1));
        let rgb_hits = cast_pixels(&scene, geo, &rig.rgb);
        let rgb = shade_rgb(&scene, geo, &rig.rgb, &rgb_hits, seed);
        let tir_hits = cast_pixels(&scene, geo, &rig.tir);
        let tir = tir_counts(&scene, &rig.radiometry, geo, &rig.tir, &tir_hits, seed, cfg.netd_mk);
        // Both images carry their capture time (EXIF), as cameras write it.
        let taken = CAPTURE_START_S + room_index as f64 * 3600.0 + k as f64 * VIEW_INTERVAL_S;
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 92)
            .encode(&rgb, rw, rh, image::ExtendedColorType::Rgb8)
            .map_err(io::Error::other)?;
        let jpeg = crate::exif_time::jpeg_with_exif(&jpeg, &crate::exif_time::exif_block(taken)?)?;
        write_file(&dir.join("images").join(format!("{}.jpg", names[k])), &jpeg)?;
        let png = crate::exif_time::png16(cfg.tir_size.0, cfg.tir_size.1, &tir, Some(taken + THERMAL_LAG_S))?;
        write_file(&dir.join("thermal").join(format!("{}.png", names[k])), &png)?;
        // A jittered grid of the digital image's pixels, cast into the scene.
        let n = cfg.points_per_view;
        let nx = ((n as f64 * rw as f64 / rh as f64).sqrt().round() as usize).max(1);
        let ny = n.div_ceil(nx);
        let centre = geo.camera_centre(&rig.rgb);
        let pts: Vec<Dense> = (0..nx * ny)
            .into_par_iter()
            .filter_map(|i| {
                let (gx, gy) = (i % nx, i / nx);
                let ju = hash_unit(&[seed, i as u64, 4]) - 0.5;
                let jv = hash_unit(&[seed, i as u64, 5]) - 0.5;
                let px = Pixel {
                    u: ((gx as f64 + 0.5 + 0.8 * ju) * rw as f64 / nx as f64 - 0.5).clamp(0.0, rw as f64 - 1.0),
                    v: ((gy as f64 + 0.5 + 0.8 * jv) * rh as f64 / ny as f64 - 0.5).clamp(0.0, rh as f64 - 1.0),
                };
                let ray = rig.rgb.camera.ray(px).ok()?;
                let d = geo.ray_to_room(&rig.rgb, ray);
                let dn = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                let d = d.map(|c| c / dn);
                let hit = scene.cast(centre, d)?;
                let obj = &scene.objects[hit.object];
                let p_true = [0, 1, 2].map(|c| centre[c] + d[c] * hit.t);
                let depth = hit.t + DEPTH_NOISE_M * hash_normal(&[seed, i as u64, 6]);
                let at =
                    |x: f64, y: f64| (y.round() as usize).min(rh as usize - 1) * rw as usize + (x.round() as usize).min(rw as usize - 1);
                let j = at(px.u, px.v) * 3;
                Some(Dense {
                    room: [0, 1, 2].map(|c| centre[c] + d[c] * depth),
                    true_room: p_true,
                    rgb: [rgb[j], rgb[j + 1], rgb[j + 2]],
                    label: obj.material.label,
                    normal: hit.normal,
                    temperature_c: obj.material.temperature.at(p_true) as f32,
                    element: obj.element,
                    rgb_views: Vec::new(),
                    tir_views: Vec::new(),
                })
            })
            .collect();
        dense.extend(pts);
    }
    // Which views truly see each point (DESIGN's truth: inside, first hit within 2 cm).
    dense.par_iter_mut().for_each(|p| {
        for (v, g) in geos.iter().enumerate() {
            if g.truly_visible(&scene, &rig.rgb, p.true_room) {
                p.rgb_views.push(v as u32 + 1);
            }
            if g.truly_visible(&scene, &rig.tir, p.true_room) {
                p.tir_views.push(v as u32 + 1);
            }
        }
    });
    // The model frame: an arbitrary similarity of the room frame.
    let mut frng = Rng::new(mix(room_seed ^ 0x6672_616d));
    let scale = frng.range(0.3, 0.7);
    let frame_rot = rot_about(unit_vector(&mut frng), frng.range(0.0, std::f64::consts::TAU));
    let frame_t = nalgebra::Vector3::new(frng.range(-5.0, 5.0), frng.range(-5.0, 5.0), frng.range(-5.0, 5.0));
    let to_model = |p: [f64; 3]| {
        let v = scale * (frame_rot * nalgebra::Vector3::from(p)) + frame_t;
        [v.x, v.y, v.z]
    };
    write_model(dir, cfg, &rig, &geos, &names, &dense, &to_model, scale, &frame_rot, &frame_t, room_seed)?;
    // The model frame, for checks of the control-point fit (a real capture has no such file).
    let m = frame_rot.matrix();
    write_file(
        &dir.join("model_frame.toml"),
        format!(
            "# synthetic only: X_model = scale · rotation · X_room + translation\nscale = {scale:?}\nrotation = [[{:?}, {:?}, {:?}], [{:?}, {:?}, {:?}], [{:?}, {:?}, {:?}]]\ntranslation = [{:?}, {:?}, {:?}]\n",
            m[(0, 0)], m[(0, 1)], m[(0, 2)], m[(1, 0)], m[(1, 1)], m[(1, 2)], m[(2, 0)], m[(2, 1)], m[(2, 2)], frame_t.x, frame_t.y, frame_t.z
        )
        .as_bytes(),
    )?;
    write_dense(dir, &dense, &to_model)?;
    // Control points: dense points near the room's four vertical edges, at four heights, the
    // site coordinates exact (a total station), the model ones as triangulated (with noise).
    let [w, dd, h] = scene.dims;
    let mut control = String::from("name,model_x,model_y,model_z,site_x,site_y,site_z\n");
    let mut crng = Rng::new(mix(room_seed ^ 0x6370_7473));
    for (c, (x, y, z)) in [(0.0, 0.0, 0.3), (w, 0.0, 0.8), (w, dd, 0.5), (0.0, dd, 0.2)].into_iter().enumerate() {
        let goal = [x, y, z * h];
        let best = dense
            .iter()
            .min_by(|a, b| dist2(a.true_room, goal).total_cmp(&dist2(b.true_room, goal)))
            .ok_or_else(|| io::Error::other("no dense points"))?;
        let noisy = [0, 1, 2].map(|k| best.true_room[k] + CONTROL_NOISE_M * crng.normal());
        let m = to_model(noisy);
        let s = best.true_room;
        let _ = writeln!(control, "cp{c},{:?},{:?},{:?},{:?},{:?},{:?}", m[0], m[1], m[2], s[0], s[1], s[2]);
    }
    write_file(&dir.join("control.csv"), control.as_bytes())?;
    write_file(&dir.join("calibration.toml"), crate::synth::calibration_toml(&rig).as_bytes())?;
    write_file(
        &dir.join("room.toml"),
        format!(
            "# the scene settings of synthetic {room}\n[thermal]\nreflected_temp_c = {:?}\natmosphere_temp_c = {:?}\nrelative_humidity = {:?}\n",
            scene.reflected_temp_c, scene.reflected_temp_c, scene.relative_humidity
        )
        .as_bytes(),
    )?;
    // Elements: ≥ 50 truly TIR-visible points; centroid of the surface some thermal view sees.
    let mut counts = vec![0usize; scene.elements.len()];
    for p in &dense {
        if let (Some(e), false) = (p.element, p.tir_views.is_empty()) {
            counts[e] += 1;
        }
    }
    let mut elements = Vec::new();
    for (oi, obj) in scene.objects.iter().enumerate() {
        let Some(e) = obj.element else { continue };
        if counts[e] < 50 {
            continue;
        }
        let seen: Vec<([f64; 3], f64)> = obj
            .shape
            .surface_samples(ELEMENT_SAMPLE_STEP_M)
            .into_par_iter()
            .filter(|(p, _)| scene.cast_hits_object(p, oi) && geos.iter().any(|g| g.truly_visible(&scene, &rig.tir, *p)))
            .collect();
        let area: f64 = seen.iter().map(|s| s.1).sum();
        if area > 0.0 {
            let c = [0, 1, 2].map(|k| seen.iter().map(|s| s.0[k] * s.1).sum::<f64>() / area);
            elements.push((scene.elements[e].kind, c));
        }
    }
    Ok(CaptureTruth {
        room,
        temperature_c: dense.iter().map(|p| p.temperature_c).collect(),
        rgb_views: dense.iter().map(|p| p.rgb_views.clone()).collect(),
        tir_views: dense.iter().map(|p| p.tir_views.clone()).collect(),
        names,
        poses: geos.iter().map(|g| g.room_from_lidar.to_row_major()).collect(),
        elements,
    })
}

fn dist2(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum()
}

/// The sparse model, COLMAP text: one OPENCV camera, the views' (noisy) `cam_from_world`
/// poses in the model frame with their 2D points, and every [`SPARSE_EVERY`]th dense point
/// with its track.
#[allow(clippy::too_many_arguments)]
fn write_model(
    dir: &Path,
    cfg: &SfmConfig,
    rig: &SynthRig,
    geos: &[ScanGeometry],
    names: &[String],
    dense: &[Dense],
    to_model: &dyn Fn([f64; 3]) -> [f64; 3],
    scale: f64,
    frame_rot: &nalgebra::Rotation3<f64>,
    frame_t: &nalgebra::Vector3<f64>,
    seed: u64,
) -> io::Result<()> {
    let i = &rig.rgb.camera.intrinsics;
    let dist = &rig.rgb.distortion;
    let cameras = format!(
        "# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n1 OPENCV {} {} {:?} {:?} {:?} {:?} {:?} {:?} {:?} {:?}\n",
        i.width,
        i.height,
        i.fx,
        i.fy,
        i.cx + 0.5,
        i.cy + 0.5,
        dist[0],
        dist[1],
        dist[2],
        dist[3]
    );
    // Sparse points and their observations.
    let mut points2d: Vec<Vec<([f64; 2], u64)>> = vec![Vec::new(); geos.len()];
    let mut points3d = String::from(
        "# 3D point list with one line of data per point:\n#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n",
    );
    for (k, p) in dense.iter().enumerate().filter(|(k, p)| k % SPARSE_EVERY == 0 && !p.rgb_views.is_empty()) {
        let id = (k / SPARSE_EVERY + 1) as u64;
        let m = to_model(p.room);
        let _ = write!(points3d, "{id} {:?} {:?} {:?} {} {} {} 0.5", m[0], m[1], m[2], p.rgb[0], p.rgb[1], p.rgb[2]);
        for &v in &p.rgb_views {
            let g = &geos[v as usize - 1];
            let Ok(px) = rig.rgb.camera.project(g.room_from_lidar.inverse().apply(p.room)) else { continue };
            let list = &mut points2d[v as usize - 1];
            let noise = |a: u64| 0.3 * hash_normal(&[seed, id, v as u64, a]);
            list.push(([px.u + 0.5 + noise(1), px.v + 0.5 + noise(2)], id));
            let _ = write!(points3d, " {v} {}", list.len() - 1);
        }
        points3d.push('\n');
    }
    let mut images = String::from("# Image list with two lines of data per image:\n#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n#   POINTS2D[] as (X, Y, POINT3D_ID)\n");
    let mut nrng = Rng::new(mix(seed ^ 0x6e6f_6973));
    for (v, g) in geos.iter().enumerate() {
        // The written pose: the true one, turned and moved by the configured error.
        let room_from_cam = g.room_from_lidar.isometry();
        let turn = rot_about(unit_vector(&mut nrng), cfg.pose_noise_deg.to_radians());
        let shift = nalgebra::Vector3::from(unit_vector(&mut nrng)) * cfg.pose_noise_m;
        let r_room_from_cam = room_from_cam.rotation.to_rotation_matrix() * turn;
        let centre = room_from_cam.translation.vector + shift;
        // cam_from_model: R = R_cr·R_mᵀ, t = s·t_cr − R·t_m with t_cr = −R_cr·c.
        let r_cr = r_room_from_cam.inverse();
        let t_cr = -(r_cr * centre);
        let r = r_cr * frame_rot.inverse();
        let t = scale * t_cr - r * frame_t;
        let q = nalgebra::UnitQuaternion::from_rotation_matrix(&r);
        let _ = writeln!(images, "{} {:?} {:?} {:?} {:?} {:?} {:?} {:?} 1 {}.jpg", v + 1, q.w, q.i, q.j, q.k, t.x, t.y, t.z, names[v]);
        let kp: Vec<String> = points2d[v].iter().map(|(xy, id)| format!("{:?} {:?} {id}", xy[0], xy[1])).collect();
        images += &kp.join(" ");
        images.push('\n');
    }
    let sparse = dir.join("sparse");
    write_file(&sparse.join("cameras.txt"), cameras.as_bytes())?;
    write_file(&sparse.join("images.txt"), images.as_bytes())?;
    write_file(&sparse.join("points3D.txt"), points3d.as_bytes())
}

/// `fused.ply` (binary little endian: float x y z nx ny nz, uchar red green blue, and the
/// synthetic `label` as int) in the model frame, and `fused.ply.vis`: COLMAP's layout, a
/// u64 count then per point a u32 count and the u32 indices of the images that see it (the
/// model's images in id order, from 0).
fn write_dense(dir: &Path, dense: &[Dense], to_model: &dyn Fn([f64; 3]) -> [f64; 3]) -> io::Result<()> {
    let mut b = format!(
        "ply\nformat binary_little_endian 1.0\ncomment thermoflow synth (image-based)\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty float nx\nproperty float ny\nproperty float nz\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nproperty int label\nend_header\n",
        dense.len()
    )
    .into_bytes();
    let mut vis = (dense.len() as u64).to_le_bytes().to_vec();
    for p in dense {
        for v in to_model(p.room) {
            b.extend((v as f32).to_le_bytes());
        }
        for v in p.normal {
            b.extend((v as f32).to_le_bytes());
        }
        b.extend(p.rgb);
        b.extend(p.label.to_le_bytes());
        vis.extend((p.rgb_views.len() as u32).to_le_bytes());
        for v in &p.rgb_views {
            vis.extend((v - 1).to_le_bytes());
        }
    }
    write_file(&dir.join("fused.ply"), &b)?;
    write_file(&dir.join("fused.ply.vis"), &vis)
}

/// Per scan (view name), the dense point index of each of its rows.
pub type Assignment = Vec<(String, Vec<u32>)>;

/// Writes the campaign's ground truth of imported captures (docs/campaign-format.md's
/// `ground_truth/` layout): for each room, `assignment` gives per scan (= view name) the dense
/// point index of each of its rows. RGB visibility is the scan's own view's; TIR visibility is
/// an image-based room's: some thermal view truly sees the point (the pipeline fuses them
/// all); the extra column `tir_views` counts those views.
pub fn write_truth(campaign: &Path, rooms: &[(CaptureTruth, Assignment)]) -> io::Result<()> {
    let gt = campaign.join("ground_truth");
    let mut elements = String::from("room,element,kind,cx,cy,cz\n");
    let mut poses = String::from("room,scan,m00,m01,m02,m03,m10,m11,m12,m13,m20,m21,m22,m23,m30,m31,m32,m33\n");
    for (t, assignment) in rooms {
        for (k, (kind, c)) in t.elements.iter().enumerate() {
            let _ = writeln!(elements, "{},{k},{kind},{:?},{:?},{:?}", t.room, c[0], c[1], c[2]);
        }
        for (scan, rows) in assignment {
            let Some(v) = t.names.iter().position(|n| n == scan) else { continue };
            let id = v as u32 + 1;
            let m = t.poses[v];
            let _ = writeln!(poses, "{},{scan},{}", t.room, m.iter().map(|x| format!("{x:?}")).collect::<Vec<_>>().join(","));
            let pick = |f: &dyn Fn(usize) -> bool| BooleanArray::from(rows.iter().map(|&i| f(i as usize)).collect::<Vec<_>>());
            let schema = Arc::new(Schema::new(vec![
                Field::new("point", DataType::UInt32, false),
                Field::new("temperature_c", DataType::Float32, false),
                Field::new("rgb_visible", DataType::Boolean, false),
                Field::new("tir_visible", DataType::Boolean, false),
                Field::new("tir_views", DataType::UInt32, false),
            ]));
            let cols: Vec<ArrayRef> = vec![
                Arc::new(UInt32Array::from_iter_values(0..rows.len() as u32)),
                Arc::new(Float32Array::from_iter_values(rows.iter().map(|&i| t.temperature_c[i as usize]))),
                Arc::new(pick(&|i| t.rgb_views[i].contains(&id))),
                Arc::new(pick(&|i| !t.tir_views[i].is_empty())),
                Arc::new(UInt32Array::from_iter_values(rows.iter().map(|&i| t.tir_views[i as usize].len() as u32))),
            ];
            let batch = RecordBatch::try_new(schema, cols).map_err(io::Error::other)?;
            crate::synth::write_parquet(
                &gt.join("points").join(format!("room={}", t.room)).join(format!("scan={scan}")).join("part-0.parquet"),
                batch,
            )?;
        }
    }
    write_file(&gt.join("elements.csv"), elements.as_bytes())?;
    write_file(&gt.join("poses.csv"), poses.as_bytes())
}
