//! `thermoflow synth`: writes a campaign (DESIGN §2) rendered from [`Scene`]s by ray casting
//! through the same camera models the pipeline uses, with the ground truth of DESIGN §7.
//!
//! Sensors: a LiDAR with a rectangular ±35°×±28° pattern (jittered grid, Gaussian range noise),
//! an RGB and a TIR camera offset a few centimetres from it (parallax) with Brown-Conrady
//! distortion. TIR counts come from the inverse two-path Planck model with the true distance
//! camera→surface, the surface emissivity and the room's reflected temperature.
use crate::rng::{hash_normal, mix, Rng};
use crate::scene::{label, Hit, Scene};
use arrow_array::{ArrayRef, BooleanArray, Float32Array, Float64Array, RecordBatch, UInt32Array};
use arrow_schema::{DataType, Field, Schema};
use rayon::prelude::*;
use std::fmt::Write as _;
use std::io::{self, Write};
use std::path::Path;
use std::sync::Arc;
use thermoflow_operators::camera::{BrownConrady, Camera, Intrinsics, LensModel, Pixel};
use thermoflow_operators::frames::{Camera as CameraFrame, Lidar, Room, Transform, World};
use thermoflow_operators::radiometry::{
    AtmosphereConstants, AtmosphereModel, Celsius, Kelvin, PlanckConstants, Radiometry, Scene as ThermalScene,
};
use thermoflow_operators::rig::RigAxes;
use thermoflow_operators::sampling::nearest_index;

/// Bumped whenever the generator's output for a given config changes (demo cache key).
pub const GENERATOR_VERSION: u32 = 3;
/// Default emissivity of every surface but the board (written as the campaign default).
pub const SURFACE_EMISSIVITY: f64 = 0.93;
/// Emissivity of the low-emissivity board (label 7, written as `emissivity_by_label`).
pub const BOARD_EMISSIVITY: f64 = 0.55;
/// Default camera centre distance from the LiDAR origin, metres.
pub const DEFAULT_CAMERA_OFFSET_M: f64 = 0.08;
/// LiDAR range noise, standard deviation in metres.
pub const RANGE_NOISE_M: f64 = 0.004;
/// Default TIR noise-equivalent temperature difference, mK (the seed's FLIR A50: 35 mK).
pub const DEFAULT_NETD_MK: f64 = 35.0;
/// Side of a synthetic calibration target, metres.
pub const TARGET_SIDE_M: f64 = 0.2;
/// LiDAR intensity of a retro-reflective target (diffuse surfaces: 255 × albedo).
pub const RETROREFLECTIVE_INTENSITY: f32 = 2000.0;
/// RGB noise, standard deviation in 8-bit levels.
pub const RGB_NOISE: f64 = 2.0;
/// LiDAR half field of view across x and y of its frame, degrees.
pub const LIDAR_HALF_FOV_DEG: [f64; 2] = [35.0, 28.0];
/// Truth visibility tolerance (DESIGN §7), metres.
pub const TRUTH_TOLERANCE_M: f64 = 0.02;
/// Band around occlusion edges in the truth's `*_near_edge` flags, pixels.
pub const EDGE_BAND_PX: f64 = 10.0;
/// Depth jump that makes an occlusion edge: constant part, metres.
pub const EDGE_JUMP_M: f64 = 0.10;
/// Depth jump that makes an occlusion edge: share of the nearer depth.
pub const EDGE_JUMP_REL: f64 = 0.05;
/// Surface sampling step of the element truth, metres.
pub const ELEMENT_SAMPLE_STEP_M: f64 = 0.01;
/// Sampling step of the reference ("TLS") cloud, metres.
pub const REFERENCE_STEP_M: f64 = 0.02;

/// Generator settings.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthConfig {
    /// Number of rooms.
    pub rooms: usize,
    /// Seed of everything random.
    pub seed: u64,
    /// Scan poses per room.
    pub poses: usize,
    /// LiDAR points per scan.
    pub points_per_scan: usize,
    /// RGB image size.
    pub rgb_size: (u32, u32),
    /// TIR image size.
    pub tir_size: (u32, u32),
    /// Distance of each camera centre from the LiDAR origin, metres (parallax).
    pub camera_offset_m: f64,
    /// TIR noise (NETD), millikelvin; 0 for noise-free counts.
    pub netd_mk: f64,
    /// Calibration targets per room (0: none): 20 cm squares on the walls, retro-reflective
    /// (LiDAR intensity 2000, other surfaces ≤ 255), heated 15 K, white; their centres in
    /// `ground_truth/targets.csv`.
    pub targets: usize,
    /// The true head geometry differs from the design values written to calibration.toml
    /// (as the seed's hardware did): each axis point moved by this much in a random
    /// direction, metres…
    pub head_offset_m: f64,
    /// …and each axis tilted by this much, degrees. The true axes are in ground_truth/rig.toml.
    pub head_tilt_deg: f64,
    /// Angle encoder error, degrees (standard deviation): each scan's true yaw and pitch
    /// differ from the ones pose.toml records by Gaussian noise of this size, so no head model
    /// reproduces the poses exactly (the truth is in ground_truth/poses.csv).
    pub angle_noise_deg: f64,
    /// Write the RGB images as `rgb.jpg` (quality 90, as a camera writes them) instead of
    /// lossless `rgb.png`; the truth is the same (colours are not part of it).
    pub rgb_jpeg: bool,
}

impl Default for SynthConfig {
    fn default() -> Self {
        Self {
            rooms: 1,
            seed: 1,
            poses: 12,
            points_per_scan: 20_000,
            rgb_size: (640, 360),
            tir_size: (464, 348),
            camera_offset_m: DEFAULT_CAMERA_OFFSET_M,
            netd_mk: DEFAULT_NETD_MK,
            targets: 0,
            head_offset_m: 0.0,
            head_tilt_deg: 0.0,
            angle_noise_deg: 0.0,
            rgb_jpeg: false,
        }
    }
}

impl SynthConfig {
    /// A stable hash of the settings.
    pub fn fingerprint(&self) -> u64 {
        let parts = [
            self.rooms as u64,
            self.seed,
            self.poses as u64,
            self.points_per_scan as u64,
            self.rgb_size.0 as u64,
            self.rgb_size.1 as u64,
            self.tir_size.0 as u64,
            self.tir_size.1 as u64,
            self.camera_offset_m.to_bits(),
            self.netd_mk.to_bits(),
        ];
        let h = parts.iter().fold(GENERATOR_VERSION as u64, |h, p| mix(h ^ p));
        let h = if self.targets > 0 { mix(h ^ mix(self.targets as u64 ^ 0x7461_7267)) } else { h };
        let h = if self.head_offset_m != 0.0 || self.head_tilt_deg != 0.0 {
            mix(h ^ mix(self.head_offset_m.to_bits() ^ mix(self.head_tilt_deg.to_bits())))
        } else {
            h
        };
        // (0x0065_6e64: the reference pose without encoder error; 0x…63 had it.)
        let h = if self.angle_noise_deg != 0.0 { mix(h ^ mix(self.angle_noise_deg.to_bits() ^ 0x0065_6e64)) } else { h };
        if self.rgb_jpeg {
            mix(h ^ 0x6a70_6567)
        } else {
            h
        }
    }
}

/// One camera of the synthetic rig, as written to calibration.toml.
#[derive(Debug, Clone)]
pub struct SynthCamera {
    /// The model.
    pub camera: Camera,
    /// Distortion coefficients as written.
    pub distortion: Vec<f64>,
    /// `X_C = R·X_L + t`.
    pub camera_from_lidar: Transform<CameraFrame, Lidar>,
}

/// The synthetic rig.
#[derive(Debug, Clone)]
pub struct SynthRig {
    /// Axis directions and points as written.
    pub axes_raw: [[f64; 3]; 4],
    /// Head kinematics.
    pub axes: RigAxes,
    /// RGB camera.
    pub rgb: SynthCamera,
    /// TIR camera.
    pub tir: SynthCamera,
    /// TIR radiometry (two-path).
    pub radiometry: Radiometry,
}

/// A camera of `size` whose horizontal half field of view is `half_hfov_deg`, with fy and
/// the principal point a little off the ideal (random).
pub(crate) fn intrinsics(rng: &mut Rng, size: (u32, u32), half_hfov_deg: f64) -> Intrinsics {
    let fx = (size.0 as f64 / 2.0) / half_hfov_deg.to_radians().tan();
    Intrinsics {
        width: size.0,
        height: size.1,
        fx,
        fy: fx * rng.range(0.998, 1.002),
        cx: (size.0 as f64 - 1.0) / 2.0 + rng.range(-2.0, 2.0),
        cy: (size.1 as f64 - 1.0) / 2.0 + rng.range(-2.0, 2.0),
    }
}

fn small_rotation(rng: &mut Rng, max_deg: f64) -> [[f64; 3]; 3] {
    let r = nalgebra::Rotation3::from_euler_angles(
        rng.range(-max_deg, max_deg).to_radians(),
        rng.range(-max_deg, max_deg).to_radians(),
        rng.range(-max_deg, max_deg).to_radians(),
    );
    let m = r.matrix();
    [[m[(0, 0)], m[(0, 1)], m[(0, 2)]], [m[(1, 0)], m[(1, 1)], m[(1, 2)]], [m[(2, 0)], m[(2, 1)], m[(2, 2)]]]
}

impl SynthRig {
    /// A rig with slightly random axes, extrinsics and intrinsics.
    pub fn generate(rng: &mut Rng, cfg: &SynthConfig) -> Self {
        let axes_raw = [
            [0.0, 0.0, 1.0],
            [rng.range(-0.006, 0.006), rng.range(-0.006, 0.006), -0.125],
            [1.0, 0.0, 0.0],
            [0.0, rng.range(-0.005, 0.005), -0.048],
        ];
        let axes = RigAxes::new(axes_raw[0], axes_raw[1], axes_raw[2], axes_raw[3]).expect("valid synthetic axes");
        let mut cam = |size: (u32, u32), half_hfov_deg: f64, dist: Vec<f64>, t: [f64; 3]| {
            let intr = intrinsics(rng, size, half_hfov_deg);
            let lens = LensModel::BrownConrady(BrownConrady::from_slice(&dist).expect("5 coefficients"));
            let r = small_rotation(rng, 0.8);
            SynthCamera {
                camera: Camera::new(intr, lens).expect("valid synthetic camera"),
                distortion: dist,
                camera_from_lidar: Transform::from_rotation_translation(r, t).expect("rotation"),
            }
        };
        let at = |d: [f64; 3]| {
            let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            d.map(|v| v / n * cfg.camera_offset_m)
        };
        let rgb = cam(cfg.rgb_size, 33.0, vec![-0.11, 0.045, 0.0007, -0.0005, -0.008], at([0.065, -0.035, 0.022]));
        let tir = cam(cfg.tir_size, 25.5, vec![-0.21, 0.11, 0.0011, 0.0008, -0.02], at([-0.063, -0.032, 0.027]));
        let radiometry = Radiometry {
            planck: PlanckConstants { r1: 21106.77, r2: 0.012545258, b: 1501.0, f: 1.0, o: -7340.0 },
            atmosphere: AtmosphereConstants { alpha1: 0.006569, alpha2: 0.01262, beta1: -0.002276, beta2: -0.00667, x: 1.9 },
            model: AtmosphereModel::TwoPath,
        };
        SynthRig { axes_raw, axes, rgb, tir, radiometry }
    }
}

/// The poses of a room: the up pose, then a ring at 50° and a ring at 100° pitch.
pub fn poses(n: usize) -> Vec<(f64, f64)> {
    let mut out = vec![(0.0, 0.0)];
    if n <= 1 {
        return out;
    }
    let ring1 = ((n - 1) as f64 * 0.4).round().max(1.0) as usize;
    let ring2 = n - 1 - ring1;
    for k in 0..ring1 {
        out.push((360.0 * k as f64 / ring1 as f64, 50.0));
    }
    for k in 0..ring2 {
        out.push((360.0 * (k as f64 + 0.5) / ring2 as f64, 100.0));
    }
    out
}

fn rot_rows(t: &Transform<CameraFrame, Lidar>) -> ([[f64; 3]; 3], [f64; 3]) {
    t.matrix_parts()
}

fn fmt_mat(r: &[[f64; 3]; 3]) -> String {
    format!(
        "[[{:?}, {:?}, {:?}], [{:?}, {:?}, {:?}], [{:?}, {:?}, {:?}]]",
        r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2]
    )
}

fn fmt_vec(v: &[f64]) -> String {
    format!("[{}]", v.iter().map(|x| format!("{x:?}")).collect::<Vec<_>>().join(", "))
}

pub(crate) fn calibration_toml(rig: &SynthRig) -> String {
    let mut s = String::from("# Synthetic rig written by thermoflow synth\nformat_version = 1\n\n[rig]\n");
    let a = &rig.axes_raw;
    let _ = writeln!(
        s,
        "yaw_axis = {}\nyaw_axis_point_m = {}\npitch_axis = {}\npitch_axis_point_m = {}",
        fmt_vec(&a[0]),
        fmt_vec(&a[1]),
        fmt_vec(&a[2]),
        fmt_vec(&a[3])
    );
    for (name, c) in [("rgb", &rig.rgb), ("tir", &rig.tir)] {
        let i = &c.camera.intrinsics;
        let (r, t) = rot_rows(&c.camera_from_lidar);
        let _ = writeln!(
            s,
            "\n[cameras.{name}]\nmodel = \"brown-conrady\"\nwidth = {}\nheight = {}\nfx = {:?}\nfy = {:?}\ncx = {:?}\ncy = {:?}\ndistortion = {}\nrotation = {}\ntranslation = {}",
            i.width, i.height, i.fx, i.fy, i.cx, i.cy, fmt_vec(&c.distortion), fmt_mat(&r), fmt_vec(&t)
        );
    }
    let p = &rig.radiometry.planck;
    let at = &rig.radiometry.atmosphere;
    let _ = writeln!(
        s,
        "\n[cameras.tir.radiometric]\nplanck_r1 = {:?}\nplanck_r2 = {:?}\nplanck_b = {:?}\nplanck_f = {:?}\nplanck_o = {:?}\natm_alpha1 = {:?}\natm_alpha2 = {:?}\natm_beta1 = {:?}\natm_beta2 = {:?}\natm_x = {:?}",
        p.r1, p.r2, p.b, p.f, p.o, at.alpha1, at.alpha2, at.beta1, at.beta2, at.x
    );
    s
}

fn write_file(path: &Path, bytes: &[u8]) -> io::Result<()> {
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d)?;
    }
    std::fs::write(path, bytes)
}

fn write_ply(path: &Path, xyz: &[[f32; 3]], intensity: &[f32], labels: &[i32]) -> io::Result<()> {
    let mut b = format!(
        "ply\nformat binary_little_endian 1.0\ncomment thermoflow synth\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty float intensity\nproperty int label\nend_header\n",
        xyz.len()
    )
    .into_bytes();
    b.reserve(xyz.len() * 20);
    for i in 0..xyz.len() {
        for v in xyz[i] {
            b.extend(v.to_le_bytes());
        }
        b.extend(intensity[i].to_le_bytes());
        b.extend(labels[i].to_le_bytes());
    }
    write_file(path, &b)
}

pub(crate) fn write_parquet(path: &Path, batch: RecordBatch) -> io::Result<()> {
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d)?;
    }
    let file = std::fs::File::create(path)?;
    let mut w = parquet::arrow::ArrowWriter::try_new(file, batch.schema(), None).map_err(io::Error::other)?;
    w.write(&batch).map_err(io::Error::other)?;
    w.close().map_err(io::Error::other)?;
    Ok(())
}

/// A scan rendered from a scene.
struct RenderedScan {
    xyz_lidar: Vec<[f32; 3]>,
    intensity: Vec<f32>,
    labels: Vec<i32>,
    truth_temp: Vec<f32>,
    truth_rgb: Vec<bool>,
    truth_tir: Vec<bool>,
    /// Element of each point, when on one.
    element: Vec<Option<usize>>,
    /// The point's true pixel lies within [`EDGE_BAND_PX`] of an occlusion edge.
    truth_rgb_edge: Vec<bool>,
    truth_tir_edge: Vec<bool>,
    rgb: Vec<u8>,
    tir: Vec<u16>,
}

pub(crate) struct ScanGeometry {
    pub(crate) room_from_lidar: Transform<Room, Lidar>,
}

impl ScanGeometry {
    pub(crate) fn camera_centre(&self, c: &SynthCamera) -> [f64; 3] {
        self.room_from_lidar.apply(c.camera_from_lidar.inverse().apply([0.0; 3]))
    }
    pub(crate) fn ray_to_room(&self, c: &SynthCamera, ray_c: [f64; 3]) -> [f64; 3] {
        self.room_from_lidar.apply_vector(c.camera_from_lidar.inverse().apply_vector(ray_c))
    }
    /// True when the room point is inside the camera image and the camera sees it.
    pub(crate) fn truly_visible(&self, scene: &Scene, c: &SynthCamera, p_room: [f64; 3]) -> bool {
        let p_cam = c.camera_from_lidar.apply(self.room_from_lidar.inverse().apply(p_room));
        c.camera.project(p_cam).is_ok() && scene.sees(self.camera_centre(c), p_room, TRUTH_TOLERANCE_M)
    }
}

fn lidar_directions(n: usize, seed: u64) -> Vec<[f64; 3]> {
    let [hx, hy] = LIDAR_HALF_FOV_DEG;
    let nx = ((n as f64 * hx / hy).sqrt().round() as usize).max(1);
    let ny = n.div_ceil(nx);
    (0..n)
        .map(|k| {
            let (i, j) = (k % nx, k / nx);
            let ja = crate::rng::hash_unit(&[seed, k as u64, 1]) - 0.5;
            let jb = crate::rng::hash_unit(&[seed, k as u64, 2]) - 0.5;
            let a = (-hx + (i as f64 + 0.5 + 0.8 * ja) * 2.0 * hx / nx as f64).to_radians();
            let b = (-hy + (j as f64 + 0.5 + 0.8 * jb) * 2.0 * hy / ny as f64).to_radians();
            let v = [a.tan(), b.tan(), 1.0];
            let norm = (v[0] * v[0] + v[1] * v[1] + 1.0).sqrt();
            [v[0] / norm, v[1] / norm, v[2] / norm]
        })
        .collect()
}

/// Ray casts every pixel of a camera: the hit and the unit ray direction (room frame).
pub(crate) fn cast_pixels(scene: &Scene, geo: &ScanGeometry, cam: &SynthCamera) -> Vec<Option<(Hit, [f64; 3])>> {
    let (w, h) = (cam.camera.intrinsics.width as usize, cam.camera.intrinsics.height as usize);
    let centre = geo.camera_centre(cam);
    (0..w * h)
        .into_par_iter()
        .map(|i| {
            let px = Pixel { u: (i % w) as f64, v: (i / w) as f64 };
            let ray = cam.camera.ray(px).ok()?;
            let d = geo.ray_to_room(cam, ray);
            scene.cast(centre, d).map(|hit| (hit, d))
        })
        .collect()
}

/// Pixels within [`EDGE_BAND_PX`] of an occlusion edge: a depth jump between 4-neighbours of
/// more than [`EDGE_JUMP_M`] plus [`EDGE_JUMP_REL`] of the depth.
fn near_edge_mask(hits: &[Option<(Hit, [f64; 3])>], cam: &SynthCamera) -> Vec<bool> {
    let (w, h) = (cam.camera.intrinsics.width as i64, cam.camera.intrinsics.height as i64);
    let depth = |x: i64, y: i64| hits[(y * w + x) as usize].as_ref().map(|(hit, _)| hit.t).unwrap_or(f64::INFINITY);
    let mut edge = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let d = depth(x, y);
            let jump = |e: f64| (e - d).abs() > EDGE_JUMP_M + EDGE_JUMP_REL * d.min(e);
            if (x + 1 < w && jump(depth(x + 1, y))) || (y + 1 < h && jump(depth(x, y + 1))) {
                edge.push((x, y));
            }
        }
    }
    let mut mask = vec![false; (w * h) as usize];
    let r = EDGE_BAND_PX as i64;
    for (ex, ey) in edge {
        for y in (ey - r).max(0)..=(ey + r).min(h - 1) {
            for x in (ex - r).max(0)..=(ex + r).min(w - 1) {
                if (x - ex).pow(2) + (y - ey).pow(2) <= r * r {
                    mask[(y * w + x) as usize] = true;
                }
            }
        }
    }
    mask
}

/// The RGB image of ray-cast pixels: albedo under a lamp at the ceiling's centre, with noise.
pub(crate) fn shade_rgb(
    scene: &Scene,
    geo: &ScanGeometry,
    rgb_cam: &SynthCamera,
    rgb_hits: &[Option<(Hit, [f64; 3])>],
    seed: u64,
) -> Vec<u8> {
    let lamp = [scene.dims[0] / 2.0, scene.dims[1] / 2.0, scene.dims[2] - 0.1];
    let centre = geo.camera_centre(rgb_cam);
    rgb_hits
        .par_iter()
        .enumerate()
        .flat_map_iter(|(i, hit)| {
            let mut out = [0u8; 3];
            if let Some((h, d)) = hit {
                let p = [centre[0] + d[0] * h.t, centre[1] + d[1] * h.t, centre[2] + d[2] * h.t];
                let l = [lamp[0] - p[0], lamp[1] - p[1], lamp[2] - p[2]];
                let ln = (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt().max(1e-9);
                let shade = 0.35 + 0.65 * ((h.normal[0] * l[0] + h.normal[1] * l[1] + h.normal[2] * l[2]) / ln).abs();
                let c = scene.objects[h.object].material.colour;
                for k in 0..3 {
                    let v = 255.0 * c[k] * shade + RGB_NOISE * hash_normal(&[seed, i as u64, 10 + k as u64]);
                    out[k] = v.round().clamp(0.0, 255.0) as u8;
                }
            }
            out
        })
        .collect()
}

/// The TIR raw counts of ray-cast pixels: inverse two-path Planck at the true distance, the
/// surface's emissivity and the room's reflected temperature, plus noise of `netd_mk`.
pub(crate) fn tir_counts(
    scene: &Scene,
    radiometry: &Radiometry,
    geo: &ScanGeometry,
    tir_cam: &SynthCamera,
    tir_hits: &[Option<(Hit, [f64; 3])>],
    seed: u64,
    netd_mk: f64,
) -> Vec<u16> {
    let centre = geo.camera_centre(tir_cam);
    let thermal = |emissivity: f64| ThermalScene {
        emissivity,
        reflected: Celsius(scene.reflected_temp_c).into(),
        atmosphere: Celsius(scene.reflected_temp_c).into(),
        relative_humidity: scene.relative_humidity,
    };
    tir_hits
        .par_iter()
        .enumerate()
        .map(|(i, hit)| {
            let Some((h, d)) = hit else { return 0 };
            let p = [centre[0] + d[0] * h.t, centre[1] + d[1] * h.t, centre[2] + d[2] * h.t];
            let m = &scene.objects[h.object].material;
            let t: Kelvin = Celsius(m.temperature.at(p)).into();
            let sc = thermal(m.emissivity);
            let raw = radiometry.temperature_to_raw(t, h.t, &sc).unwrap_or(0.0);
            // Noise of `netd_mk` expressed in counts at this pixel's temperature.
            let counts_per_k = radiometry.temperature_to_raw(Kelvin(t.0 + 0.5), h.t, &sc).unwrap_or(raw)
                - radiometry.temperature_to_raw(Kelvin(t.0 - 0.5), h.t, &sc).unwrap_or(raw);
            let noise = netd_mk * 1e-3 * counts_per_k * hash_normal(&[seed, i as u64, 20]);
            (raw + noise).round().clamp(0.0, 65535.0) as u16
        })
        .collect()
}

fn render_scan(scene: &Scene, rig: &SynthRig, geo: &ScanGeometry, n_points: usize, seed: u64, netd_mk: f64) -> RenderedScan {
    let origin = geo.room_from_lidar.apply([0.0; 3]);
    let dirs = lidar_directions(n_points, seed);
    struct P {
        xyz: [f32; 3],
        intensity: f32,
        label: i32,
        temp: f32,
        rgb_vis: bool,
        tir_vis: bool,
        element: Option<usize>,
        true_room: [f64; 3],
    }
    let pts: Vec<P> = dirs
        .par_iter()
        .enumerate()
        .map(|(k, d)| {
            let d_room = geo.room_from_lidar.apply_vector(*d);
            let hit = scene.cast(origin, d_room).expect("synthetic rooms are closed");
            let obj = &scene.objects[hit.object];
            let p_true = [origin[0] + d_room[0] * hit.t, origin[1] + d_room[1] * hit.t, origin[2] + d_room[2] * hit.t];
            let range = hit.t + RANGE_NOISE_M * hash_normal(&[seed, k as u64, 3]);
            let c = obj.material.colour;
            P {
                xyz: [(d[0] * range) as f32, (d[1] * range) as f32, (d[2] * range) as f32],
                intensity: if obj.material.label == label::TARGET {
                    RETROREFLECTIVE_INTENSITY
                } else {
                    (255.0 * (0.3 * c[0] + 0.59 * c[1] + 0.11 * c[2])) as f32
                },
                label: obj.material.label,
                temp: obj.material.temperature.at(p_true) as f32,
                rgb_vis: geo.truly_visible(scene, &rig.rgb, p_true),
                tir_vis: geo.truly_visible(scene, &rig.tir, p_true),
                element: obj.element,
                true_room: p_true,
            }
        })
        .collect();
    let rgb_cam = &rig.rgb;
    let rgb_hits = cast_pixels(scene, geo, rgb_cam);
    let rgb = shade_rgb(scene, geo, rgb_cam, &rgb_hits, seed);
    let tir_cam = &rig.tir;
    let tir_hits = cast_pixels(scene, geo, tir_cam);
    let tir = tir_counts(scene, &rig.radiometry, geo, tir_cam, &tir_hits, seed, netd_mk);
    let rgb_edges = near_edge_mask(&rgb_hits, rgb_cam);
    let tir_edges = near_edge_mask(&tir_hits, tir_cam);
    let near = |mask: &[bool], c: &SynthCamera, p_room: [f64; 3]| {
        let p_cam = c.camera_from_lidar.apply(geo.room_from_lidar.inverse().apply(p_room));
        c.camera
            .project(p_cam)
            .ok()
            .and_then(|px| nearest_index(px, c.camera.intrinsics.width, c.camera.intrinsics.height))
            .is_some_and(|i| mask[i])
    };
    let truth_rgb_edge = pts.iter().map(|p| near(&rgb_edges, rgb_cam, p.true_room)).collect();
    let truth_tir_edge = pts.iter().map(|p| near(&tir_edges, tir_cam, p.true_room)).collect();
    RenderedScan {
        xyz_lidar: pts.iter().map(|p| p.xyz).collect(),
        intensity: pts.iter().map(|p| p.intensity).collect(),
        labels: pts.iter().map(|p| p.label).collect(),
        truth_temp: pts.iter().map(|p| p.temp).collect(),
        truth_rgb: pts.iter().map(|p| p.rgb_vis).collect(),
        truth_tir: pts.iter().map(|p| p.tir_vis).collect(),
        element: pts.iter().map(|p| p.element).collect(),
        truth_rgb_edge,
        truth_tir_edge,
        rgb,
        tir,
    }
}

/// Writes a whole synthetic campaign with its ground truth to `dir` (created; must be empty).
pub fn write_campaign(dir: &Path, cfg: &SynthConfig) -> io::Result<()> {
    if cfg.rooms == 0 || cfg.poses == 0 || cfg.points_per_scan == 0 {
        return Err(io::Error::other("rooms, poses and points must be > 0"));
    }
    if dir.exists() && std::fs::read_dir(dir)?.next().is_some() {
        return Err(io::Error::other(format!("{} exists and is not empty", dir.display())));
    }
    let mut rng = Rng::new(cfg.seed);
    let rig = SynthRig::generate(&mut rng, cfg);
    // The head as built: the design axes moved and tilted (rendering and poses.csv use it).
    let true_axes_raw = if cfg.head_offset_m != 0.0 || cfg.head_tilt_deg != 0.0 {
        let mut hrng = Rng::new(mix(cfg.seed ^ 0x6865_6164));
        let mut unit = || {
            let v = nalgebra::Vector3::new(hrng.range(-1.0, 1.0), hrng.range(-1.0, 1.0), hrng.range(-1.0, 1.0));
            v / v.norm().max(1e-12)
        };
        let a = rig.axes_raw;
        let tilt = |axis: [f64; 3], dir: nalgebra::Vector3<f64>| {
            let ax = nalgebra::Vector3::from(axis).normalize();
            let about = ax.cross(&dir).normalize();
            let r = nalgebra::Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(about), cfg.head_tilt_deg.to_radians());
            let t = r * ax;
            [t[0], t[1], t[2]]
        };
        let shift = |p: [f64; 3], dir: nalgebra::Vector3<f64>| [0, 1, 2].map(|k| p[k] + cfg.head_offset_m * dir[k]);
        let (d0, d1, d2, d3) = (unit(), unit(), unit(), unit());
        [tilt(a[0], d0), shift(a[1], d1), tilt(a[2], d2), shift(a[3], d3)]
    } else {
        rig.axes_raw
    };
    let true_axes = RigAxes::new(true_axes_raw[0], true_axes_raw[1], true_axes_raw[2], true_axes_raw[3]).expect("valid synthetic axes");
    write_file(
        &dir.join("campaign.toml"),
        format!(
            "name = \"synthetic-seed{}\"\nformat_version = 1\n\n[thermal]\nemissivity = {SURFACE_EMISSIVITY:?}\nreflected_temp_c = 20.0\natmosphere_temp_c = 20.0\nrelative_humidity = 0.5\ndistance = \"range\"\nmodel = \"two-path\"\n\n[thermal.emissivity_by_label]\n\"{}\" = {BOARD_EMISSIVITY:?}\n",
            cfg.seed,
            label::BOARD
        )
        .as_bytes(),
    )?;
    write_file(&dir.join("calibration.toml"), calibration_toml(&rig).as_bytes())?;
    let gt = dir.join("ground_truth");
    let mut elements_csv = String::from("room,element,kind,cx,cy,cz\n");
    let mut targets_csv = String::from("room,target,x,y,z\n");
    let mut poses_csv = String::from("room,scan,m00,m01,m02,m03,m10,m11,m12,m13,m20,m21,m22,m23,m30,m31,m32,m33\n");
    for r in 0..cfg.rooms {
        let room = format!("room{r:02}");
        let mut room_rng = Rng::new(mix(cfg.seed ^ mix(r as u64 + 1)));
        let mut scene = Scene::generate(&mut room_rng, SURFACE_EMISSIVITY, BOARD_EMISSIVITY);
        if cfg.targets > 0 {
            let mut target_rng = Rng::new(mix(cfg.seed ^ mix(r as u64 + 1) ^ 0x7461_7267));
            for (k, c) in scene.add_targets(cfg.targets, TARGET_SIDE_M, 15.0, SURFACE_EMISSIVITY, &mut target_rng).iter().enumerate() {
                let _ = writeln!(targets_csv, "{room},t{k:02},{:?},{:?},{:?}", c[0], c[1], c[2]);
            }
        }
        let (c, s) = (scene.heading.cos(), scene.heading.sin());
        let station = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]];
        let room_from_world = Transform::<Room, World>::from_rotation_translation(station, scene.tripod).expect("rotation about z");
        let room_dir = dir.join("rooms").join(&room);
        write_file(
            &room_dir.join("room.toml"),
            format!(
                "# synthetic room {room}\n[thermal]\nreflected_temp_c = {:?}\natmosphere_temp_c = {:?}\nrelative_humidity = {:?}\n\n[station]\nrotation = {}\ntranslation = {}\n",
                scene.reflected_temp_c,
                scene.reflected_temp_c,
                scene.relative_humidity,
                fmt_mat(&station),
                fmt_vec(&scene.tripod)
            )
            .as_bytes(),
        )?;
        let mut geos = Vec::new();
        let mut element_points = vec![0usize; scene.elements.len()];
        let mut encoder = Rng::new(mix(cfg.seed ^ mix(r as u64 + 1) ^ 0x656e_636f));
        for (k, (yaw, pitch)) in poses(cfg.poses).into_iter().enumerate() {
            let scan = format!("s{k:03}");
            // The head turns to the true angles; pose.toml records them with the encoder's error.
            // The encoders are zeroed at the reference pose (yaw 0, pitch 0), whose scan defines
            // the station frame: no error there (the draws are made all the same, so the other
            // scans' errors do not depend on it).
            let (true_yaw, true_pitch) = if cfg.angle_noise_deg != 0.0 {
                let (dy, dp) = (cfg.angle_noise_deg * encoder.normal(), cfg.angle_noise_deg * encoder.normal());
                if yaw == 0.0 && pitch == 0.0 {
                    (yaw, pitch)
                } else {
                    (yaw + dy, pitch + dp)
                }
            } else {
                (yaw, pitch)
            };
            let geo = ScanGeometry {
                room_from_lidar: room_from_world * true_axes.world_from_lidar(true_yaw.to_radians(), true_pitch.to_radians()),
            };
            let seed = mix(cfg.seed ^ mix((r as u64) << 32 | k as u64));
            let rs = render_scan(&scene, &rig, &geo, cfg.points_per_scan, seed, cfg.netd_mk);
            let sdir = room_dir.join("scans").join(&scan);
            write_file(&sdir.join("pose.toml"), format!("yaw_deg = {yaw:?}\npitch_deg = {pitch:?}\n").as_bytes())?;
            write_ply(&sdir.join("lidar.ply"), &rs.xyz_lidar, &rs.intensity, &rs.labels)?;
            if cfg.rgb_jpeg {
                let mut f = io::BufWriter::new(std::fs::File::create(sdir.join("rgb.jpg"))?);
                image::codecs::jpeg::JpegEncoder::new_with_quality(&mut f, 90)
                    .encode(&rs.rgb, cfg.rgb_size.0, cfg.rgb_size.1, image::ExtendedColorType::Rgb8)
                    .map_err(io::Error::other)?;
                io::Write::flush(&mut f)?;
            } else {
                image::save_buffer(sdir.join("rgb.png"), &rs.rgb, cfg.rgb_size.0, cfg.rgb_size.1, image::ExtendedColorType::Rgb8)
                    .map_err(io::Error::other)?;
            }
            let tir =
                image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(cfg.tir_size.0, cfg.tir_size.1, rs.tir).expect("buffer size");
            tir.save(sdir.join("tir.png")).map_err(io::Error::other)?;
            for (i, e) in rs.element.iter().enumerate() {
                if let (Some(e), true) = (e, rs.truth_tir[i]) {
                    element_points[*e] += 1;
                }
            }
            let n = rs.truth_temp.len();
            let schema = Arc::new(Schema::new(vec![
                Field::new("point", DataType::UInt32, false),
                Field::new("temperature_c", DataType::Float32, false),
                Field::new("rgb_visible", DataType::Boolean, false),
                Field::new("tir_visible", DataType::Boolean, false),
                Field::new("rgb_near_edge", DataType::Boolean, false),
                Field::new("tir_near_edge", DataType::Boolean, false),
            ]));
            let cols: Vec<ArrayRef> = vec![
                Arc::new(UInt32Array::from_iter_values(0..n as u32)),
                Arc::new(Float32Array::from(rs.truth_temp)),
                Arc::new(BooleanArray::from(rs.truth_rgb)),
                Arc::new(BooleanArray::from(rs.truth_tir)),
                Arc::new(BooleanArray::from(rs.truth_rgb_edge)),
                Arc::new(BooleanArray::from(rs.truth_tir_edge)),
            ];
            let batch = RecordBatch::try_new(schema, cols).map_err(io::Error::other)?;
            write_parquet(&gt.join("points").join(format!("room={room}")).join(format!("scan={scan}")).join("part-0.parquet"), batch)?;
            let m = geo.room_from_lidar.to_row_major();
            let _ = writeln!(poses_csv, "{room},{scan},{}", m.iter().map(|v| format!("{v:?}")).collect::<Vec<_>>().join(","));
            geos.push(geo);
        }
        // Elements: listed with ≥ 50 truly TIR-visible LiDAR points; centroid of the surface
        // visible to the TIR camera in at least one scan, area-weighted.
        let mut listed = 0;
        for (oi, obj) in scene.objects.iter().enumerate() {
            let Some(e) = obj.element else { continue };
            if element_points[e] < 50 {
                continue;
            }
            let samples = obj.shape.surface_samples(ELEMENT_SAMPLE_STEP_M);
            let seen: Vec<([f64; 3], f64)> = samples
                .into_par_iter()
                .filter(|(p, _)| scene.cast_hits_object(p, oi) && geos.iter().any(|g| g.truly_visible(&scene, &rig.tir, *p)))
                .collect();
            let area: f64 = seen.iter().map(|s| s.1).sum();
            if area <= 0.0 {
                continue;
            }
            let c: Vec<f64> = (0..3).map(|k| seen.iter().map(|s| s.0[k] * s.1).sum::<f64>() / area).collect();
            let _ = writeln!(elements_csv, "{room},{listed},{},{:?},{:?},{:?}", scene.elements[e].kind, c[0], c[1], c[2]);
            listed += 1;
        }
        // Reference cloud: every surface in line of sight of the tripod's LiDAR origin.
        let refs: Vec<[f64; 3]> = scene
            .objects
            .par_iter()
            .enumerate()
            .flat_map_iter(|(oi, o)| o.shape.surface_samples(REFERENCE_STEP_M).into_iter().map(move |s| (oi, s.0)))
            .filter(|(oi, p)| scene.cast_hits_object(p, *oi) && scene.sees(scene.tripod, *p, TRUTH_TOLERANCE_M))
            .map(|(_, p)| p)
            .collect();
        let schema = Arc::new(Schema::new(vec![
            Field::new("x", DataType::Float64, false),
            Field::new("y", DataType::Float64, false),
            Field::new("z", DataType::Float64, false),
        ]));
        let cols: Vec<ArrayRef> = (0..3).map(|k| Arc::new(Float64Array::from_iter_values(refs.iter().map(|p| p[k]))) as ArrayRef).collect();
        write_parquet(
            &gt.join("reference").join(format!("room={room}")).join("part-0.parquet"),
            RecordBatch::try_new(schema, cols).map_err(io::Error::other)?,
        )?;
    }
    write_file(&gt.join("elements.csv"), elements_csv.as_bytes())?;
    if cfg.targets > 0 {
        write_file(&gt.join("targets.csv"), targets_csv.as_bytes())?;
    }
    write_file(&gt.join("poses.csv"), poses_csv.as_bytes())?;
    let a = &true_axes_raw;
    write_file(
        &gt.join("rig.toml"),
        format!(
            "# the head as built (calibration.toml holds the design values)\nyaw_axis = {}\nyaw_axis_point_m = {}\npitch_axis = {}\npitch_axis_point_m = {}\n",
            fmt_vec(&a[0]),
            fmt_vec(&a[1]),
            fmt_vec(&a[2]),
            fmt_vec(&a[3])
        )
        .as_bytes(),
    )?;
    io::stdout().flush()
}

impl Scene {
    /// False for surface samples buried inside another solid (e.g. a light's top face
    /// against the ceiling): a short ray along no direction can tell, so test the nearest
    /// surface from just in front of the sample along each axis.
    pub(crate) fn cast_hits_object(&self, p: &[f64; 3], object: usize) -> bool {
        // A sample is exposed when some axis direction leaves it into free space.
        for k in 0..3 {
            for s in [-1.0, 1.0] {
                let mut o = *p;
                o[k] += s * 2e-3;
                let mut d = [0.0; 3];
                d[k] = -s;
                if let Some(h) = self.cast(o, d) {
                    if h.object == object && h.t < 4e-3 && !self.inside_solid(o) {
                        return true;
                    }
                }
            }
        }
        false
    }

    pub(crate) fn inside_solid(&self, p: [f64; 3]) -> bool {
        use crate::scene::Shape;
        let [w, d, h] = self.dims;
        if p[0] < 0.0 || p[1] < 0.0 || p[2] < 0.0 || p[0] > w || p[1] > d || p[2] > h {
            return true;
        }
        self.objects.iter().any(|o| match o.shape {
            Shape::Cuboid { min, max } => (0..3).all(|k| p[k] > min[k] && p[k] < max[k]),
            Shape::Cylinder { axis, centre, radius, span } => {
                let (a, b) = match axis {
                    0 => (1, 2),
                    1 => (0, 2),
                    _ => (0, 1),
                };
                p[axis] > span[0] && p[axis] < span[1] && (p[a] - centre[0]).powi(2) + (p[b] - centre[1]).powi(2) < radius * radius
            }
            Shape::Rect { .. } => false,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_plan_starts_up() {
        let p = poses(12);
        assert_eq!(p.len(), 12);
        assert_eq!(p[0], (0.0, 0.0));
        assert!(p.iter().any(|x| x.1 == 100.0));
    }
}
