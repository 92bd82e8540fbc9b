//! Campaign layout (docs/campaign-format.md): campaign.toml, calibration.toml, rooms/<room>/room.toml,
//! rooms/<room>/scans/<scan>/{pose.toml, lidar.*, rgb.*, tir.*}. Parsed into typed,
//! validated values before anything runs.
use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use thermoflow_operators::camera::{Camera, Intrinsics, LensModel};
use thermoflow_operators::frames::{Camera as CameraFrame, Lidar, Room, Transform, World};
use thermoflow_operators::radiometry::{AtmosphereConstants, AtmosphereModel, Celsius, IrWindow, Kelvin, PlanckConstants};
use thermoflow_operators::rig::RigAxes;

/// The campaign format version this build reads and writes.
pub const FORMAT_VERSION: u32 = 1;

/// True for names that may become partition directories: `^[A-Za-z][A-Za-z0-9._-]{0,63}$`.
pub fn valid_name(s: &str) -> bool {
    let b = s.as_bytes();
    !b.is_empty()
        && b.len() <= 64
        && b[0].is_ascii_alphabetic()
        && b.iter().all(|c| c.is_ascii_alphanumeric() || matches!(c, b'.' | b'_' | b'-'))
}

fn read_toml<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::input(path, e))?;
    toml::from_str(&text).map_err(|e| Error::input(path, format!("invalid TOML: {}", e.message())).with_toml_span(&text, e.span()))
}

impl Error {
    fn with_toml_span(self, text: &str, span: Option<std::ops::Range<usize>>) -> Self {
        match (self, span) {
            (Error::Input { path, cause }, Some(s)) => {
                let line = text[..s.start.min(text.len())].matches('\n').count() + 1;
                Error::Input { path, cause: format!("{cause} (line {line})") }
            }
            (e, _) => e,
        }
    }
}

// ---------------------------------------------------------------- files as written

#[derive(Debug, Deserialize)]
struct CampaignFile {
    name: String,
    format_version: u32,
    #[serde(default)]
    thermal: ThermalFile,
}

#[derive(Debug, Default, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct ThermalFile {
    emissivity: Option<f64>,
    reflected_temp_c: Option<f64>,
    atmosphere_temp_c: Option<f64>,
    relative_humidity: Option<f64>,
    distance: Option<DistanceFile>,
    model: Option<String>,
    #[serde(default)]
    emissivity_by_label: BTreeMap<String, f64>,
    embedded_constants: Option<bool>,
    ir_window_transmission: Option<f64>,
    ir_window_temp_c: Option<f64>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
enum DistanceFile {
    Metres(f64),
    Mode(String),
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RoomFile {
    #[serde(default)]
    thermal: ThermalFile,
    station: Option<StationFile>,
    sfm: Option<SfmInfo>,
}

/// room.toml's `[sfm]`: the room is an image-based reconstruction (`thermoflow import colmap`).
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct SfmInfo {
    /// The COLMAP model it came from.
    pub model: String,
    /// "metric" (brought to metres by control points) or "arbitrary" (COLMAP's own scale).
    pub scale: String,
    /// Views imported.
    pub views: u64,
    /// Points imported.
    pub points: u64,
    /// RMS of the control points' residuals, metres.
    pub control_rms_m: Option<f64>,
    /// Site metres per model unit.
    pub model_scale: Option<f64>,
    /// Every point's reference view is one that observed it (a sparse point's track, or
    /// `fused.ply.vis`), so that view's photo shows it.
    #[serde(default)]
    pub observed: bool,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct StationFile {
    rotation: [[f64; 3]; 3],
    translation: [f64; 3],
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PoseFile {
    yaw_deg: f64,
    pitch_deg: f64,
    timestamp: Option<toml::value::Datetime>,
    /// An explicit LiDAR → world pose (scans imported from a registered scanner file).
    lidar_to_world: Option<StationFile>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CalibrationFile {
    format_version: u32,
    rig: RigFile,
    cameras: CamerasFile,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RigFile {
    yaw_axis: [f64; 3],
    yaw_axis_point_m: [f64; 3],
    pitch_axis: [f64; 3],
    pitch_axis_point_m: [f64; 3],
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CamerasFile {
    rgb: CameraFile,
    tir: CameraFile,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraFile {
    model: String,
    width: u32,
    height: u32,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    #[serde(default)]
    distortion: Vec<f64>,
    rotation: [[f64; 3]; 3],
    translation: [f64; 3],
    radiometric: Option<RadiometricConstants>,
}

/// A TIR camera's Planck and atmospheric constants as written in files: the
/// `[cameras.tir.radiometric]` keys, the constants of `thermoflow thermal batch`, and those
/// embedded in FLIR JPEGs.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RadiometricConstants {
    /// Planck R1.
    pub planck_r1: f64,
    /// Planck R2.
    pub planck_r2: f64,
    /// Planck B.
    pub planck_b: f64,
    /// Planck F.
    pub planck_f: f64,
    /// Planck O.
    pub planck_o: f64,
    /// Atmospheric α1.
    pub atm_alpha1: f64,
    /// Atmospheric α2.
    pub atm_alpha2: f64,
    /// Atmospheric β1.
    pub atm_beta1: f64,
    /// Atmospheric β2.
    pub atm_beta2: f64,
    /// Atmospheric X.
    pub atm_x: f64,
}

// ---------------------------------------------------------------- validated values

/// How the radiometric distance of a point is found.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum Distance {
    /// ‖X_C‖, TIR camera centre to the point.
    Range,
    /// One fixed distance in metres.
    Fixed(f64),
}

/// The [thermal] parameters that apply to a room.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Thermal {
    /// Default emissivity.
    pub emissivity: f64,
    /// Reflected apparent temperature.
    pub reflected: Kelvin,
    /// Atmosphere temperature.
    pub atmosphere: Kelvin,
    /// Relative humidity, fraction.
    pub relative_humidity: f64,
    /// Distance mode.
    pub distance: Distance,
    /// Transmission formula.
    pub model: AtmosphereModel,
    /// Emissivity per point label.
    pub emissivity_by_label: BTreeMap<i32, f64>,
    /// Use the Planck and atmospheric constants embedded in radiometric `tir.jpg` files (the
    /// camera's factory calibration; key `embedded_constants`, default true); false makes
    /// calibration.toml's constants override them. The camera's embedded *scene* settings
    /// (emissivity, distance, temperatures) are never used: [thermal] gives those.
    pub embedded_constants: bool,
    /// An external IR window (Thermimage's IRT and IRWTemp), two-path model only.
    pub ir_window: Option<IrWindow>,
}

impl Thermal {
    /// Emissivity of a point with `label`.
    #[inline]
    pub fn emissivity_for(&self, label: Option<i32>) -> f64 {
        label.and_then(|l| self.emissivity_by_label.get(&l).copied()).unwrap_or(self.emissivity)
    }
}

fn merge_thermal(base: &ThermalFile, over: &ThermalFile) -> ThermalFile {
    let mut by_label = base.emissivity_by_label.clone();
    by_label.extend(over.emissivity_by_label.iter().map(|(k, v)| (k.clone(), *v)));
    ThermalFile {
        emissivity: over.emissivity.or(base.emissivity),
        reflected_temp_c: over.reflected_temp_c.or(base.reflected_temp_c),
        atmosphere_temp_c: over.atmosphere_temp_c.or(base.atmosphere_temp_c),
        relative_humidity: over.relative_humidity.or(base.relative_humidity),
        distance: over.distance.clone().or(base.distance.clone()),
        model: over.model.clone().or(base.model.clone()),
        emissivity_by_label: by_label,
        embedded_constants: over.embedded_constants.or(base.embedded_constants),
        ir_window_transmission: over.ir_window_transmission.or(base.ir_window_transmission),
        ir_window_temp_c: over.ir_window_temp_c.or(base.ir_window_temp_c),
    }
}

fn resolve_thermal(path: &Path, t: &ThermalFile) -> Result<Thermal> {
    let bad = |key: &str, why: String| Error::input(path, format!("thermal.{key}: {why}"));
    let emissivity = t.emissivity.unwrap_or(0.9);
    let check_e = |key: &str, e: f64| {
        if e > 0.0 && e <= 1.0 {
            Ok(e)
        } else {
            Err(bad(key, format!("emissivity must be in (0, 1], got {e}")))
        }
    };
    check_e("emissivity", emissivity)?;
    let temp = |key: &str, v: Option<f64>| -> Result<Kelvin> {
        let c = v.unwrap_or(20.0);
        if !(c.is_finite() && c > -273.15) {
            return Err(bad(key, format!("not a temperature in °C: {c}")));
        }
        Ok(Celsius(c).into())
    };
    let rh = t.relative_humidity.unwrap_or(0.6);
    if !(0.0..=1.0).contains(&rh) {
        return Err(bad("relative_humidity", format!("a fraction in 0..1 is expected, got {rh}")));
    }
    let distance = match &t.distance {
        None => Distance::Range,
        Some(DistanceFile::Mode(m)) if m == "range" => Distance::Range,
        Some(DistanceFile::Mode(m)) => return Err(bad("distance", format!("expected \"range\" or metres, got \"{m}\""))),
        Some(DistanceFile::Metres(d)) if d.is_finite() && *d > 0.0 => Distance::Fixed(*d),
        Some(DistanceFile::Metres(d)) => return Err(bad("distance", format!("must be > 0 m, got {d}"))),
    };
    let model = match t.model.as_deref() {
        None | Some("two-path") => AtmosphereModel::TwoPath,
        Some("single-path") => AtmosphereModel::SinglePath,
        Some(m) => return Err(bad("model", format!("expected \"two-path\" or \"single-path\", got \"{m}\""))),
    };
    let mut by_label = BTreeMap::new();
    for (k, v) in &t.emissivity_by_label {
        let label: i32 = k.parse().map_err(|_| bad("emissivity_by_label", format!("key \"{k}\" is not a label number")))?;
        by_label.insert(label, check_e(&format!("emissivity_by_label.{k}"), *v)?);
    }
    Ok(Thermal {
        emissivity,
        reflected: temp("reflected_temp_c", t.reflected_temp_c)?,
        atmosphere: temp("atmosphere_temp_c", t.atmosphere_temp_c)?,
        relative_humidity: rh,
        distance,
        model,
        emissivity_by_label: by_label,
        embedded_constants: t.embedded_constants.unwrap_or(true),
        ir_window: match (t.ir_window_transmission, t.ir_window_temp_c) {
            (None, None) => None,
            (Some(irt), tw) if irt > 0.0 && irt <= 1.0 => {
                Some(IrWindow { transmission: irt, temperature: temp("ir_window_temp_c", tw.or(t.atmosphere_temp_c))? })
            }
            (Some(irt), _) => return Err(bad("ir_window_transmission", format!("must be in (0, 1], got {irt}"))),
            (None, Some(_)) => return Err(bad("ir_window_temp_c", "needs ir_window_transmission".into())),
        },
    })
}

/// One camera of the rig.
#[derive(Debug, Clone, Copy)]
pub struct CameraSetup {
    /// Lens and intrinsics.
    pub camera: Camera,
    /// Extrinsics: `X_C = R·X_L + t`.
    pub camera_from_lidar: Transform<CameraFrame, Lidar>,
}

/// Radiometric constants of the TIR camera.
#[derive(Debug, Clone, Copy)]
pub struct TirRadiometry {
    /// Planck constants.
    pub planck: PlanckConstants,
    /// Atmospheric constants.
    pub atmosphere: AtmosphereConstants,
}

/// The validated rig calibration.
#[derive(Debug, Clone, Copy)]
pub struct Calibration {
    /// Head axes.
    pub rig: RigAxes,
    /// RGB camera.
    pub rgb: CameraSetup,
    /// Thermal camera.
    pub tir: CameraSetup,
    /// Thermal camera's radiometry.
    pub radiometry: TirRadiometry,
}

impl Calibration {
    /// One of the two cameras.
    pub fn camera(&self, name: crate::config::params::CameraName) -> &CameraSetup {
        match name {
            crate::config::params::CameraName::Rgb => &self.rgb,
            crate::config::params::CameraName::Tir => &self.tir,
        }
    }
}

fn camera_setup(path: &Path, which: &str, c: &CameraFile) -> Result<CameraSetup> {
    let bad = |why: String| Error::input(path, format!("cameras.{which}: {why}"));
    let lens = LensModel::from_name(&c.model, &c.distortion).map_err(|e| bad(e.to_string()))?;
    let intr = Intrinsics { width: c.width, height: c.height, fx: c.fx, fy: c.fy, cx: c.cx, cy: c.cy };
    let camera = Camera::new(intr, lens).map_err(|e| bad(e.to_string()))?;
    let camera_from_lidar = Transform::from_rotation_translation(c.rotation, c.translation)
        .ok_or_else(|| bad("rotation is not orthonormal with determinant +1 (or translation not finite)".into()))?;
    Ok(CameraSetup { camera, camera_from_lidar })
}

/// Reads and validates calibration.toml.
pub fn read_calibration(path: &Path) -> Result<Calibration> {
    let f: CalibrationFile = read_toml(path)?;
    if f.format_version != FORMAT_VERSION {
        return Err(Error::input(
            path,
            format!("format_version {} is not supported (this build reads {FORMAT_VERSION})", f.format_version),
        ));
    }
    let r = &f.rig;
    let rig = RigAxes::new(r.yaw_axis, r.yaw_axis_point_m, r.pitch_axis, r.pitch_axis_point_m)
        .ok_or_else(|| Error::input(path, "rig: axes must be finite, non-zero directions"))?;
    let rgb = camera_setup(path, "rgb", &f.cameras.rgb)?;
    let tir = camera_setup(path, "tir", &f.cameras.tir)?;
    let rad = f.cameras.tir.radiometric.ok_or_else(|| Error::input(path, "cameras.tir.radiometric is missing"))?;
    let all = [
        rad.planck_r1,
        rad.planck_r2,
        rad.planck_b,
        rad.planck_f,
        rad.planck_o,
        rad.atm_alpha1,
        rad.atm_alpha2,
        rad.atm_beta1,
        rad.atm_beta2,
        rad.atm_x,
    ];
    if !all.iter().all(|v| v.is_finite()) || rad.planck_r1 <= 0.0 || rad.planck_r2 <= 0.0 || rad.planck_b <= 0.0 {
        return Err(Error::input(path, "cameras.tir.radiometric: constants must be finite, R1, R2, B > 0"));
    }
    Ok(Calibration {
        rig,
        rgb,
        tir,
        radiometry: TirRadiometry {
            planck: PlanckConstants { r1: rad.planck_r1, r2: rad.planck_r2, b: rad.planck_b, f: rad.planck_f, o: rad.planck_o },
            atmosphere: AtmosphereConstants {
                alpha1: rad.atm_alpha1,
                alpha2: rad.atm_alpha2,
                beta1: rad.atm_beta1,
                beta2: rad.atm_beta2,
                x: rad.atm_x,
            },
        },
    })
}

impl RadiometricConstants {
    /// The constants as the kernels take them (unchecked).
    pub fn to_kernel(&self) -> TirRadiometry {
        TirRadiometry {
            planck: PlanckConstants { r1: self.planck_r1, r2: self.planck_r2, b: self.planck_b, f: self.planck_f, o: self.planck_o },
            atmosphere: AtmosphereConstants {
                alpha1: self.atm_alpha1,
                alpha2: self.atm_alpha2,
                beta1: self.atm_beta1,
                beta2: self.atm_beta2,
                x: self.atm_x,
            },
        }
    }

    /// Checks the constants: finite, R1, R2, B > 0.
    pub fn validate(&self) -> std::result::Result<TirRadiometry, &'static str> {
        let all = [
            self.planck_r1,
            self.planck_r2,
            self.planck_b,
            self.planck_f,
            self.planck_o,
            self.atm_alpha1,
            self.atm_alpha2,
            self.atm_beta1,
            self.atm_beta2,
            self.atm_x,
        ];
        if !all.iter().all(|v| v.is_finite()) || self.planck_r1 <= 0.0 || self.planck_r2 <= 0.0 || self.planck_b <= 0.0 {
            return Err("constants must be finite, R1, R2, B > 0");
        }
        Ok(self.to_kernel())
    }
}

/// A scan's place in the campaign.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct ScanRef {
    /// Room name.
    pub room: String,
    /// Scan name.
    pub scan: String,
    /// The scan directory.
    pub dir: PathBuf,
}

/// The capture pose of a scan.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Yaw in degrees, as written.
    pub yaw_deg: f64,
    /// Pitch in degrees, as written.
    pub pitch_deg: f64,
    /// Yaw, radians.
    pub yaw_rad: f64,
    /// Pitch, radians.
    pub pitch_rad: f64,
    /// An explicit pose, `X_W = R·X_L + t` as (R row-major, t), that places the scan instead
    /// of the head's kinematics (pose.toml's optional `[lidar_to_world]`, written by `import`
    /// for scans a scanner registered itself).
    pub lidar_to_world: Option<([[f64; 3]; 3], [f64; 3])>,
}

impl Pose {
    /// A pose given by the head's angles alone.
    pub fn from_angles(yaw_deg: f64, pitch_deg: f64) -> Self {
        Pose { yaw_deg, pitch_deg, yaw_rad: yaw_deg.to_radians(), pitch_rad: pitch_deg.to_radians(), lidar_to_world: None }
    }

    /// The explicit LiDAR → world pose, when pose.toml gives one.
    pub fn explicit(&self) -> Option<Transform<World, Lidar>> {
        // Checked to be a rotation when read.
        self.lidar_to_world.and_then(|(r, t)| Transform::from_rotation_translation(r, t))
    }
}

/// Reads pose.toml.
pub fn read_pose(path: &Path) -> Result<Pose> {
    let f: PoseFile = read_toml(path)?;
    if !f.yaw_deg.is_finite() || !f.pitch_deg.is_finite() {
        return Err(Error::input(path, "yaw_deg and pitch_deg must be finite"));
    }
    let _ = f.timestamp;
    let mut pose = Pose::from_angles(f.yaw_deg, f.pitch_deg);
    if let Some(e) = f.lidar_to_world {
        if Transform::<World, Lidar>::from_rotation_translation(e.rotation, e.translation).is_none() {
            return Err(Error::input(path, "lidar_to_world: rotation is not orthonormal with determinant +1, or a value is not finite"));
        }
        pose.lidar_to_world = Some((e.rotation, e.translation));
    }
    Ok(pose)
}

/// A room with its resolved settings and its scans in name order.
#[derive(Debug, Clone)]
pub struct RoomInfo {
    /// Room name.
    pub name: String,
    /// Thermal parameters (campaign defaults with this room's overrides).
    pub thermal: Thermal,
    /// Station transform (identity without one).
    pub room_from_world: Transform<Room, World>,
    /// Scans in lexicographic order.
    pub scans: Vec<ScanRef>,
    /// The image-based reconstruction the room was imported from, if it was.
    pub sfm: Option<SfmInfo>,
}

/// A whole campaign, validated.
#[derive(Debug, Clone)]
pub struct Campaign {
    /// Root directory.
    pub root: PathBuf,
    /// Campaign name.
    pub name: String,
    /// Rig calibration.
    pub calibration: Calibration,
    /// Rooms in name order.
    pub rooms: Vec<RoomInfo>,
}

/// The first existing file among `dir/stem.ext` for `exts`.
pub fn find_file(dir: &Path, stem: &str, exts: &[&str]) -> Result<PathBuf> {
    for e in exts {
        let p = dir.join(format!("{stem}.{e}"));
        if p.is_file() {
            return Ok(p);
        }
    }
    Err(Error::input(dir.join(format!("{stem}.{}", exts[0])), format!("missing (looked for {stem}.{{{}}})", exts.join(","))))
}

fn sorted_dirs(path: &Path) -> Result<Vec<(String, PathBuf)>> {
    let rd = std::fs::read_dir(path).map_err(|e| Error::input(path, e))?;
    let mut out = Vec::new();
    for entry in rd {
        let entry = entry.map_err(|e| Error::input(path, e))?;
        let p = entry.path();
        if !p.is_dir() {
            continue;
        }
        let name = entry.file_name().to_string_lossy().into_owned();
        if !valid_name(&name) {
            return Err(Error::input(&p, format!("invalid name '{name}': names must match ^[A-Za-z][A-Za-z0-9._-]{{0,63}}$")));
        }
        out.push((name, p));
    }
    out.sort();
    Ok(out)
}

impl Campaign {
    /// Reads and validates the campaign's TOML files and its directory layout (not the scan data).
    pub fn open(root: &Path) -> Result<Self> {
        if !root.is_dir() {
            return Err(Error::input(root, "campaign directory not found"));
        }
        let cpath = root.join("campaign.toml");
        let cf: CampaignFile = read_toml(&cpath)?;
        if cf.format_version != FORMAT_VERSION {
            return Err(Error::input(
                &cpath,
                format!("format_version {} is not supported (this build reads {FORMAT_VERSION})", cf.format_version),
            ));
        }
        resolve_thermal(&cpath, &cf.thermal)?;
        let calibration = read_calibration(&root.join("calibration.toml"))?;
        let rooms_dir = root.join("rooms");
        let mut rooms = Vec::new();
        for (name, dir) in sorted_dirs(&rooms_dir)? {
            let rpath = dir.join("room.toml");
            let (thermal_file, station, sfm) = if rpath.is_file() {
                let rf: RoomFile = read_toml(&rpath)?;
                (merge_thermal(&cf.thermal, &rf.thermal), rf.station, rf.sfm)
            } else {
                (cf.thermal.clone(), None, None)
            };
            if let Some(s) = &sfm {
                if s.scale != "metric" && s.scale != "arbitrary" {
                    return Err(Error::input(&rpath, format!("sfm.scale '{}' is neither \"metric\" nor \"arbitrary\"", s.scale)));
                }
            }
            let thermal = resolve_thermal(if rpath.is_file() { &rpath } else { &cpath }, &thermal_file)?;
            let room_from_world = match station {
                None => Transform::identity(),
                Some(s) => Transform::from_rotation_translation(s.rotation, s.translation)
                    .ok_or_else(|| Error::input(&rpath, "station.rotation is not orthonormal with determinant +1"))?,
            };
            let scans_dir = dir.join("scans");
            let scans = if scans_dir.is_dir() {
                sorted_dirs(&scans_dir)?.into_iter().map(|(scan, dir)| ScanRef { room: name.clone(), scan, dir }).collect()
            } else {
                Vec::new()
            };
            rooms.push(RoomInfo { name, thermal, room_from_world, scans, sfm });
        }
        if rooms.is_empty() {
            return Err(Error::input(&rooms_dir, "no rooms found"));
        }
        Ok(Campaign { root: root.to_path_buf(), name: cf.name, calibration, rooms })
    }

    /// All scans in (room, scan) order.
    pub fn scans(&self) -> impl Iterator<Item = &ScanRef> {
        self.rooms.iter().flat_map(|r| r.scans.iter())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names() {
        for ok in ["room00", "a", "A.b-c_d", "s001"] {
            assert!(valid_name(ok), "{ok}");
        }
        for bad in ["", "../x", "0room", "_x", "a b", "a/b", ".hidden", &"a".repeat(65)] {
            assert!(!valid_name(bad), "{bad}");
        }
    }

    #[test]
    fn thermal_overrides_merge_key_by_key() {
        let base: ThermalFile = toml::from_str("emissivity = 0.8\nreflected_temp_c = 21.0\n[emissivity_by_label]\n\"7\" = 0.7\n").unwrap();
        let over: ThermalFile = toml::from_str("reflected_temp_c = 25.0\ndistance = 3.0\n[emissivity_by_label]\n\"6\" = 0.95\n").unwrap();
        let t = resolve_thermal(Path::new("room.toml"), &merge_thermal(&base, &over)).unwrap();
        assert_eq!(t.emissivity, 0.8);
        assert!((Celsius::from(t.reflected).0 - 25.0).abs() < 1e-12);
        assert_eq!(t.distance, Distance::Fixed(3.0));
        assert_eq!(t.emissivity_for(Some(7)), 0.7);
        assert_eq!(t.emissivity_for(Some(6)), 0.95);
        assert_eq!(t.emissivity_for(None), 0.8);
        let bad: ThermalFile = toml::from_str("relative_humidity = 60.0").unwrap();
        let e = resolve_thermal(Path::new("c.toml"), &bad).unwrap_err().to_string();
        assert!(e.starts_with("c.toml: thermal.relative_humidity"), "{e}");
    }
}
