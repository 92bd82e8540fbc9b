//! Registration by the head's self-calibration: a station's scans loaded for it, the
//! estimated axes against the design values.
use crate::config::edit::fmt_vec;
use crate::error::{Error, Result};
use crate::output::sink::rewrite_calibration;
use serde::Serialize;
use std::path::Path;
use thermoflow_operators::frames::{Lidar, World};

/// The result of `calibrate head`.
#[derive(Debug, Clone, Serialize)]
pub struct HeadReport {
    /// Rooms (stations) used.
    pub rooms: Vec<String>,
    /// calibration.toml's axes: yaw axis, yaw axis point, pitch axis, pitch axis point.
    pub design: [[f64; 3]; 4],
    /// The estimated axes, same order.
    pub estimated: [[f64; 3]; 4],
    /// Tilt of each estimated axis from the design one, degrees (yaw, pitch).
    pub tilt_deg: [f64; 2],
    /// Shift of each axis line across itself, metres (yaw, pitch).
    pub shift_m: [f64; 2],
    /// RMS point-to-plane distance between overlapping scans before and after, metres.
    pub rms_before_m: f64,
    /// See rms_before_m.
    pub rms_after_m: f64,
    /// Point pairs in the last round.
    pub pairs: usize,
}

/// The `[rig]` values of a calibration.toml as written.
pub fn read_head(calibration: &Path) -> Result<[[f64; 3]; 4]> {
    let text = std::fs::read_to_string(calibration).map_err(|e| Error::input(calibration, e))?;
    let v: toml::Table = toml::from_str(&text).map_err(|e| Error::input(calibration, e.message()))?;
    let rig = v.get("rig").and_then(|r| r.as_table()).ok_or_else(|| Error::input(calibration, "no [rig] table"))?;
    let mut out = [[0.0; 3]; 4];
    for (k, key) in ["yaw_axis", "yaw_axis_point_m", "pitch_axis", "pitch_axis_point_m"].iter().enumerate() {
        let a = rig
            .get(*key)
            .and_then(|a| a.as_array())
            .filter(|a| a.len() == 3)
            .ok_or_else(|| Error::input(calibration, format!("rig.{key}: expected 3 numbers")))?;
        for (c, x) in a.iter().enumerate() {
            out[k][c] = x
                .as_float()
                .or_else(|| x.as_integer().map(|i| i as f64))
                .ok_or_else(|| Error::input(calibration, format!("rig.{key}: not a number")))?;
        }
    }
    Ok(out)
}

/// Head self-calibration from one station's scans: the first room of `rooms` (all rooms when
/// empty) with at least 3 scans whose overlaps give an estimate.
pub fn calibrate_head(campaign: &Path, rooms: &[String]) -> Result<HeadReport> {
    calibrate_head_of(&crate::config::campaign::Campaign::open(campaign)?, rooms)
}

/// A station's scans prepared for registration: up to 30 k points of each (every k-th), their
/// normals (12 neighbours), and the recorded yaw and pitch, radians.
pub struct Station {
    /// Scan names, in the room's order.
    pub scans: Vec<String>,
    /// Points and normals per scan, LiDAR frame.
    pub surfaces: Vec<thermoflow_operators::registration::ScanSurface>,
    /// (yaw, pitch) per scan.
    pub angles: Vec<(f64, f64)>,
}

/// Reads a room's scans for registration: the station of the scans that could be read, and
/// the errors of those that could not.
pub fn load_station(room: &crate::config::campaign::RoomInfo) -> (Station, Vec<Error>) {
    use rayon::prelude::*;
    use thermoflow_operators::registration::Normals;
    let mut st = Station { scans: Vec::new(), surfaces: Vec::new(), angles: Vec::new() };
    let mut errors = Vec::new();
    // Each scan read and its normals estimated on its own (in parallel), kept in room order.
    let read = |scan: &crate::config::campaign::ScanRef| -> Result<_> {
        let pose_path = scan.dir.join("pose.toml");
        let pose = crate::config::campaign::read_pose(&pose_path)?;
        if pose.lidar_to_world.is_some() {
            return Err(Error::input(
                &pose_path,
                "gives an explicit lidar_to_world: the scan was not placed by the head's angles, so registering the room's head does not apply to it",
            ));
        }
        let lidar = crate::input::lidar::read_lidar(&crate::config::campaign::find_file(
            &scan.dir,
            "lidar",
            &crate::input::lidar::LIDAR_EXTENSIONS,
        )?)?;
        if lidar.xyz.is_empty() {
            return Ok(None);
        }
        let step = lidar.xyz.len().div_ceil(30_000).max(1);
        let pts: Vec<[f64; 3]> = lidar.xyz.iter().step_by(step).copied().collect();
        let normals = Normals::lazy(&pts, 12, [0.0; 3]);
        Ok(Some((pose, pts, normals)))
    };
    let loaded: Vec<Result<_>> = room.scans.par_iter().map(read).collect();
    for (scan, r) in room.scans.iter().zip(loaded) {
        match r {
            Ok(Some((pose, pts, normals))) => {
                st.scans.push(scan.scan.clone());
                st.surfaces.push((pts, normals));
                st.angles.push((pose.yaw_rad, pose.pitch_rad));
            }
            Ok(None) => {}
            Err(e) => errors.push(e),
        }
    }
    (st, errors)
}

/// The head estimated from a station (None: too few overlaps).
pub fn head_of(st: &Station, design: &[[f64; 3]; 4]) -> Option<thermoflow_operators::registration::HeadCalibration> {
    use thermoflow_operators::registration::{calibrate_head as solve, HeadCalibrationParams};
    solve(&st.surfaces, &st.angles, design, &HeadCalibrationParams::default())
}

/// [`calibrate_head`] on an opened campaign.
pub fn calibrate_head_of(c: &crate::config::campaign::Campaign, rooms: &[String]) -> Result<HeadReport> {
    let campaign = c.root.as_path();
    let design = read_head(&campaign.join("calibration.toml"))?;
    let mut used = Vec::new();
    let mut estimate: Option<thermoflow_operators::registration::HeadCalibration> = None;
    // One station: the first of `rooms` (all rooms when empty) with at least 3 scans.
    for room in c.rooms.iter().filter(|r| (rooms.is_empty() || rooms.contains(&r.name)) && r.scans.len() >= 3) {
        let (st, mut errors) = load_station(room);
        if !errors.is_empty() {
            return Err(errors.remove(0));
        }
        estimate = head_of(&st, &design);
        if estimate.is_some() {
            used.push(room.name.clone());
            break;
        }
    }
    let e = estimate.ok_or_else(|| Error::input(campaign, "no room with ≥ 3 overlapping scans to calibrate the head from"))?;
    Ok(HeadReport::new(used, design, &e))
}

impl HeadReport {
    /// The report of an estimate against the design values.
    pub fn new(rooms: Vec<String>, design: [[f64; 3]; 4], e: &thermoflow_operators::registration::HeadCalibration) -> HeadReport {
        use thermoflow_operators::registration::{axis_angle_deg as ang, distance_to_axis_m};
        let shift = |axis: [f64; 3], p: [f64; 3], q: [f64; 3]| distance_to_axis_m(axis, q, p);
        HeadReport {
            rooms,
            design,
            estimated: e.axes,
            tilt_deg: [ang(design[0], e.axes[0]), ang(design[2], e.axes[2])],
            shift_m: [shift(e.axes[0], e.axes[1], design[1]), shift(e.axes[2], e.axes[3], design[3])],
            rms_before_m: e.rms_before_m,
            rms_after_m: e.rms_after_m,
            pairs: e.pairs,
        }
    }

    /// Writes the estimated axes into `[rig]` of calibration.toml, other lines kept.
    pub fn write(&self, calibration: &Path) -> Result<()> {
        let e = &self.estimated;
        let keys = [
            ("yaw_axis", fmt_vec(&e[0])),
            ("yaw_axis_point_m", fmt_vec(&e[1])),
            ("pitch_axis", fmt_vec(&e[2])),
            ("pitch_axis_point_m", fmt_vec(&e[3])),
        ];
        rewrite_calibration(calibration, "rig", &keys)
    }
}

/// What the registration from a room's own scans found (stages "Head" and "ICP").
#[derive(Debug, Default)]
pub struct RoomRegistration {
    /// The head's axes self-calibrated from the room's scans (None: too few overlaps, or the
    /// pipeline keeps the calibration's).
    pub head: Option<thermoflow_operators::rig::RigAxes>,
    /// Each scan's pose refined by multi-view ICP (None: not asked, or too few overlaps).
    pub poses: Option<std::collections::HashMap<String, thermoflow_operators::frames::Transform<World, Lidar>>>,
    /// What was estimated, one line each, for the run's progress output.
    pub notes: Vec<String>,
    /// Scans that could not be read and were left out of the estimates (they are skipped
    /// with their error by the per-scan stages).
    pub left_out: Vec<Error>,
    /// Warnings: scans that keep the head's pose, a solve that did not converge.
    pub warnings: Vec<String>,
    /// What the encoder registration found, for run.json (stage "Encoders").
    pub report: Option<RegistrationReport>,
}

/// A room's encoder registration in run.json (`registration`).
#[derive(Debug, Clone, Serialize)]
pub struct RegistrationReport {
    /// Room.
    pub room: String,
    /// Seconds the stage took (loading the station included).
    pub seconds: f64,
    /// The head's axes were estimated with the encoder errors.
    pub head_estimated: bool,
    /// Tilt of the estimated yaw and pitch axes from the design, degrees.
    pub head_tilt_deg: [f64; 2],
    /// Shift of the estimated yaw and pitch axes from the design, metres.
    pub head_shift_m: [f64; 2],
    /// RMS point-to-plane distance between overlapping scans at the head's design poses and at
    /// the registered ones, metres.
    pub rms_before_m: f64,
    /// See rms_before_m.
    pub rms_after_m: f64,
    /// Point pairs of the last round.
    pub pairs: usize,
    /// Gauss-Newton steps.
    pub iterations: usize,
    /// The last step moved no parameter by more than 1e-5 (radians or metres).
    pub converged: bool,
    /// Per scan.
    pub scans: Vec<crate::output::records::ScanRegistration>,
}

/// Registers a room from its scans as `params` asks: the head's axes self-calibrated against
/// the design values `design_axes` (calibration.toml's `[rig]` as written; stage "Head",
/// with at least 3 readable scans), then each scan's pose refined from the head's by
/// multi-view point-to-plane ICP (stage "ICP"). `design` is the calibration's head.
pub fn register_room(
    room: &crate::config::campaign::RoomInfo,
    design: &thermoflow_operators::rig::RigAxes,
    design_axes: Option<[[f64; 3]; 4]>,
    params: &crate::config::params::StageParams,
) -> RoomRegistration {
    use thermoflow_operators::frames::Transform;
    use thermoflow_operators::registration::{refine_poses, PoseRefinementParams};
    let t = std::time::Instant::now();
    let (st, left_out) = load_station(room);
    let mut out = RoomRegistration { left_out, ..Default::default() };
    if st.scans.len() < 2 {
        return out;
    }
    if params.register_encoders {
        register_encoders(room, &st, design, design_axes, params.register_head, t, &mut out);
        return out;
    }
    let mut rig = *design;
    if let (true, Some(d), true) = (params.register_head, design_axes, st.scans.len() >= 3) {
        if let Some(e) = head_of(&st, &d) {
            if let Some(axes) = thermoflow_operators::rig::RigAxes::new(e.axes[0], e.axes[1], e.axes[2], e.axes[3]) {
                let h = HeadReport::new(vec![room.name.clone()], d, &e);
                out.notes.push(format!(
                    "head of {}: yaw axis {:.3}° / {:.4} m, pitch axis {:.3}° / {:.4} m from the design; scan-to-scan RMS {:.4} → {:.4} m ({:.1} s)",
                    room.name,
                    h.tilt_deg[0],
                    h.shift_m[0],
                    h.tilt_deg[1],
                    h.shift_m[1],
                    h.rms_before_m,
                    h.rms_after_m,
                    t.elapsed().as_secs_f64()
                ));
                out.head = Some(axes);
                rig = axes;
            }
        }
    }
    if params.register_icp {
        let t = std::time::Instant::now();
        let init: Vec<_> = st.angles.iter().map(|(y, p)| rig.world_from_lidar(*y, *p).matrix_parts()).collect();
        let Some(r) = refine_poses(&st.surfaces, &init, &PoseRefinementParams::default()) else {
            out.notes.push(format!("{}: too few overlaps between its scans for ICP; the head's poses are used", room.name));
            return out;
        };
        let refined = st
            .scans
            .iter()
            .zip(&r.poses)
            .filter_map(|(scan, (rot, tr))| Some((scan.clone(), Transform::<World, Lidar>::from_rotation_translation(*rot, *tr)?)));
        out.poses = Some(refined.collect());
        out.notes.push(format!(
            "poses of {} refined by ICP: scan-to-scan RMS {:.4} → {:.4} m over {} pairs ({:.1} s)",
            room.name,
            r.rms_before_m,
            r.rms_after_m,
            r.pairs,
            t.elapsed().as_secs_f64()
        ));
    }
    out
}

/// A head estimated within this of its design (each axis's tilt, degrees)…
pub const DESIGN_TEST_TILT_DEG: f64 = 0.25;
/// …and this (each axis's shift, metres) is tested against the design: at the scans' ranges it
/// moves their points by about the closest pairing distance or less, so the design's solve
/// starts where the estimated head's ended.
pub const DESIGN_TEST_SHIFT_M: f64 = 0.01;
/// The estimated head is kept where it brings the last round's RMS more than this share below
/// the design head's. On the synthetic campaigns the two differ by −0.08…+0.05 % where the head
/// is exact, and the design's is 5–11 times the estimated one's where the head is 2° / 4 cm off.
/// The lineage key names this rule "rms_1pct" (`incremental::lineage`): a new value needs a new
/// name there, so that registrations of the old rule are redone.
pub const DESIGN_RMS_SHARE: f64 = 0.01;
/// Rounds of the design's solve (each pairs the points anew), before the priors' round.
pub const DESIGN_TEST_ROUNDS: usize = 1;

/// The head of a station fit against the design `axes` (its tilt and shift per axis).
fn fit_report(rooms: Vec<String>, axes: [[f64; 3]; 4], fit: &thermoflow_operators::station::StationFit) -> HeadReport {
    let calibration = thermoflow_operators::registration::HeadCalibration {
        axes: fit.axes,
        rms_before_m: fit.rms_before_m,
        rms_after_m: fit.rms_after_m,
        pairs: fit.pairs,
    };
    HeadReport::new(rooms, axes, &calibration)
}

/// The station registered with the design head, when the head estimated in `fit` lies near the
/// design and fits the scans no better than it (see [`DESIGN_RMS_SHARE`]): an estimated head
/// brings its own error where the true one is the design (exact-head campaigns: mRRE 0.013 /
/// 0.009 / 0.024° with it, 0.004–0.007° without). The design's solve starts from `fit`'s
/// corrections at the closest pairing distance: [`DESIGN_TEST_ROUNDS`], then the priors' round.
fn design_as_good(
    st: &Station,
    axes: &[[f64; 3]; 4],
    fit: &thermoflow_operators::station::StationFit,
    params: &thermoflow_operators::station::StationParams,
) -> Option<thermoflow_operators::station::StationFit> {
    use thermoflow_operators::station::{register_station_from, StationParams};
    let h = fit_report(Vec::new(), *axes, fit);
    if h.tilt_deg.iter().any(|t| !(t.abs() <= DESIGN_TEST_TILT_DEG)) || h.shift_m.iter().any(|s| !(s.abs() <= DESIGN_TEST_SHIFT_M)) {
        return None;
    }
    let start: Vec<(f64, f64)> = fit.scans.iter().map(|s| s.correction_rad).collect();
    let p = StationParams { estimate_head: false, max_distance_m: params.min_distance_m, rounds: DESIGN_TEST_ROUNDS, ..*params };
    let design = register_station_from(&st.surfaces, &st.angles, axes, &p, Some(&start))?;
    (design.rms_after_m <= fit.rms_after_m * (1.0 + DESIGN_RMS_SHARE)).then(|| thermoflow_operators::station::StationFit {
        // From the head's poses, as the estimated head's solve was.
        rms_before_m: fit.rms_before_m,
        iterations: fit.iterations + design.iterations,
        ..design
    })
}

/// Stage "Encoders": the room's scans registered by their encoder errors, with the head's axes
/// when `with_head` (thermoflow_operators::station). A scan the surfaces do not hold keeps the
/// head's pose with a warning; a solve that leaves the scans farther apart than the head's
/// poses is not used.
fn register_encoders(
    room: &crate::config::campaign::RoomInfo,
    st: &Station,
    design: &thermoflow_operators::rig::RigAxes,
    design_axes: Option<[[f64; 3]; 4]>,
    with_head: bool,
    t: std::time::Instant,
    out: &mut RoomRegistration,
) {
    use thermoflow_operators::frames::Transform;
    use thermoflow_operators::station::{register_station, StationParams};
    let axes = design_axes.unwrap_or_else(|| design.to_arrays());
    let params = StationParams { estimate_head: with_head, ..Default::default() };
    let Some(fit) = register_station(&st.surfaces, &st.angles, &axes, &params) else {
        out.warnings.push(format!("{}: too few overlaps between its scans to register them; the head's poses are used", room.name));
        return;
    };
    if !(fit.rms_after_m <= fit.rms_before_m) {
        out.warnings.push(format!(
            "{}: registration left the scans farther apart ({:.4} → {:.4} m); the head's poses are used",
            room.name, fit.rms_before_m, fit.rms_after_m
        ));
        return;
    }
    let (fit, with_head) = match with_head.then(|| design_as_good(st, &axes, &fit, &params)).flatten() {
        Some(design) => {
            out.notes.push(format!(
                "{}: the head estimated from its scans (axes within {DESIGN_TEST_TILT_DEG}° and {DESIGN_TEST_SHIFT_M} m of the design) fits them no better than the design (RMS {:.5} m against {:.5} m): the design head is kept",
                room.name, fit.rms_after_m, design.rms_after_m
            ));
            (design, false)
        }
        None => (fit, with_head),
    };
    if !fit.converged {
        out.warnings.push(format!("{}: registration still moving after {} steps; its last poses are used", room.name, fit.iterations));
    }
    let mut scans = Vec::new();
    for (name, s) in st.scans.iter().zip(&fit.scans) {
        if s.held {
            out.warnings.push(format!(
                "{}/{name}: registration {} — the scan keeps the head's pose",
                room.name,
                if s.pairs < params.min_pairs {
                    format!("found {} point pairs (< {})", s.pairs, params.min_pairs)
                } else {
                    format!("would turn it by more than {:.1}°", params.max_correction_rad.to_degrees())
                }
            ));
        }
        scans.push(crate::output::records::ScanRegistration {
            scan: name.clone(),
            iterations: fit.iterations,
            converged: fit.converged,
            yaw_correction_deg: s.correction_rad.0.to_degrees(),
            pitch_correction_deg: s.correction_rad.1.to_degrees(),
            rms_m: s.rms_m,
            pairs: s.pairs,
            held: s.held,
            reference: s.reference,
        });
    }
    let e = &fit.axes;
    if with_head {
        if let Some(h) = thermoflow_operators::rig::RigAxes::new(e[0], e[1], e[2], e[3]) {
            out.head = Some(h);
        }
    }
    let poses = st
        .scans
        .iter()
        .zip(&fit.poses)
        .filter_map(|(scan, (rot, tr))| Some((scan.clone(), Transform::<World, Lidar>::from_rotation_translation(*rot, *tr)?)));
    out.poses = Some(poses.collect());
    let h = fit_report(vec![room.name.clone()], axes, &fit);
    let worst = scans.iter().map(|s| s.yaw_correction_deg.hypot(s.pitch_correction_deg)).fold(0.0, f64::max);
    let seconds = t.elapsed().as_secs_f64();
    out.notes.push(format!(
        "{} registered by its encoder errors{}: scan-to-scan RMS {:.4} → {:.4} m over {} pairs, {} steps, corrections up to {:.3}° ({:.1} s)",
        room.name,
        if with_head { format!(" and head (yaw axis {:.3}° / {:.4} m, pitch axis {:.3}° / {:.4} m)", h.tilt_deg[0], h.shift_m[0], h.tilt_deg[1], h.shift_m[1]) } else { String::new() },
        fit.rms_before_m,
        fit.rms_after_m,
        fit.pairs,
        fit.iterations,
        worst,
        seconds
    ));
    out.report = Some(RegistrationReport {
        room: room.name.clone(),
        seconds,
        head_estimated: with_head,
        head_tilt_deg: h.tilt_deg,
        head_shift_m: h.shift_m,
        rms_before_m: fit.rms_before_m,
        rms_after_m: fit.rms_after_m,
        pairs: fit.pairs,
        iterations: fit.iterations,
        converged: fit.converged,
        scans,
    });
}
