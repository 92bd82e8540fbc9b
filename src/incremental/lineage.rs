//! Lineage: what every output partition was computed from, and what a rerun must recompute.
//!
//! A points partition depends on four groups of columns, each with a key that hashes exactly
//! the inputs, calibration sections and pipeline parameters it depends on:
//!
//! | group | columns | parts |
//! |---|---|---|
//! | geometry | point, x, y, z, range_m, intensity, label | LiDAR file, pose.toml, calibration.toml [rig], room.toml [station] |
//! | rgb | rgb_u, rgb_v, rgb_visible, r, g, b | geometry, the RGB image, [cameras.rgb], the RGB operators |
//! | tir | tir_u, tir_v, tir_visible, tir_raw | geometry, the TIR image, [cameras.tir], the TIR operators |
//! | thermal | emissivity, temperature_c | tir, [cameras.tir.radiometric], [thermal] (campaign.toml and room.toml) |
//!
//! A room's elements tables depend on the geometry and thermal keys of its scans and on the
//! element operators' parameters. Keys are stored with the output they describe, in the
//! Parquet file's key-value metadata (`thermoflow.lineage`, JSON), so a partition and its
//! lineage are renamed into place together: after a crash every partition is either the old
//! one with the old lineage or the new one with the new lineage. Values are hashed as parsed
//! (xxh3-128), so reformatting a TOML file or editing a comment recomputes nothing; every key
//! also holds thermoflow's version.
use crate::config::campaign::{find_file, read_pose, Campaign, ScanRef};
use crate::config::params::{CameraName, StageParams};
use crate::error::{Error, Result};
use crate::input::images::{RGB_EXTENSIONS, TIR_EXTENSIONS};
use crate::output::layout::elements_path;
use crate::output::records::ScanSummary;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::path::Path;
use thermoflow_operators::fusion::Fusion;
use thermoflow_operators::visibility::{Occluders, VisibilityParams};

/// The key-value metadata key of a partition's lineage.
pub const METADATA_KEY: &str = "thermoflow.lineage";

/// Version of the lineage record (a different one recomputes everything). Raised whenever a
/// build writes other bytes for the same inputs, so that no partition of an earlier build
/// counts as current, or when keys are derived anew: 2 — ids delta-encoded, mesh triangles in
/// first-vertex order, surface weights from one neighbour query; 3 — keys hash the canonical
/// JSON of the key records below instead of `Debug` text.
pub const LINEAGE_VERSION: u32 = 3;

fn hex(h: u128) -> String {
    format!("{h:032x}")
}

/// xxh3-128 of a string, hex.
pub fn hash_str(s: &str) -> String {
    hex(twox_hash::XxHash3_128::oneshot(s.as_bytes()))
}

/// xxh3-128 of a file's name extension and contents, hex.
pub fn hash_file(path: &Path) -> Result<String> {
    let mut f = std::fs::File::open(path).map_err(|e| Error::input(path, e))?;
    let mut h = twox_hash::XxHash3_128::new();
    h.write(path.extension().map(|e| e.to_string_lossy().into_owned()).unwrap_or_default().as_bytes());
    h.write(b"\0");
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f.read(&mut buf).map_err(|e| Error::input(path, e))?;
        if n == 0 {
            break;
        }
        h.write(&buf[..n]);
    }
    Ok(hex(h.finish_128()))
}

/// A key and the named parts it hashes (part name → hash).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Group {
    /// Hash of the parts.
    pub key: String,
    /// Part name → hash.
    pub parts: BTreeMap<String, String>,
}

impl Group {
    fn new(parts: BTreeMap<String, String>) -> Self {
        let text: String = parts.iter().map(|(k, v)| format!("{k}={v}\n")).collect();
        Self { key: hash_str(&text), parts }
    }

    /// Names of the parts that differ from `old`'s (added or removed parts included).
    pub fn changed(&self, old: &Group) -> Vec<String> {
        let mut names: Vec<String> = self.parts.iter().filter(|(k, v)| old.parts.get(*k) != Some(v)).map(|(k, _)| k.clone()).collect();
        names.extend(old.parts.keys().filter(|k| !self.parts.contains_key(*k)).cloned());
        names
    }
}

/// The keys of a scan's four column groups.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ScanKeys {
    /// Positions, range, intensity, label.
    pub geometry: Group,
    /// RGB columns.
    pub rgb: Group,
    /// TIR columns.
    pub tir: Group,
    /// Emissivity and temperature.
    pub thermal: Group,
}

/// A points partition's lineage: its keys and its scan's summary (timings zeroed).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScanLineage {
    /// [`LINEAGE_VERSION`].
    pub version: u32,
    /// Keys of the column groups.
    pub keys: ScanKeys,
    /// The scan's summary as the run reports it.
    pub summary: ScanSummary,
}

/// A room's elements lineage: its key and what the element recognition counted.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RoomLineage {
    /// [`LINEAGE_VERSION`].
    pub version: u32,
    /// The key.
    pub key: Group,
    /// Hot elements.
    pub hot: u64,
    /// Cold elements.
    pub cold: u64,
    /// Points selected as hot.
    pub hot_points: u64,
    /// Points selected as cold.
    pub cold_points: u64,
}

/// Reads the lineage stored in a Parquet file's metadata (None: no file, not Parquet, or no
/// lineage of this version).
pub fn read_stored<T: for<'de> Deserialize<'de>>(path: &Path) -> Option<T> {
    use parquet::file::reader::{FileReader, SerializedFileReader};
    let file = std::fs::File::open(path).ok()?;
    let reader = SerializedFileReader::new(file).ok()?;
    let kv = reader.metadata().file_metadata().key_value_metadata()?;
    let text = kv.iter().find(|kv| kv.key == METADATA_KEY)?.value.as_deref()?;
    let v: serde_json::Value = serde_json::from_str(text).ok()?;
    if v.get("version")?.as_u64()? != u64::from(LINEAGE_VERSION) {
        return None;
    }
    serde_json::from_value(v).ok()
}

/// The inputs of one scan, hashed (an input that cannot be read hashes as its error: the
/// scan is then recomputed, and skipped with that error as any bad scan).
#[derive(Debug, Clone)]
struct ScanInputs {
    lidar: String,
    pose: String,
    rgb: String,
    tir: String,
}

/// What stands for an input the pipeline does not read (or, with `only`, was not asked for).
const NOT_READ: &str = "not read";
/// The prefix of an input that could not be read, before its error.
const UNREADABLE: &str = "unreadable: ";

fn hash_or_error(r: Result<String>) -> String {
    r.unwrap_or_else(|e| format!("{UNREADABLE}{e}"))
}

fn scan_inputs(scan: &ScanRef, params: &StageParams) -> ScanInputs {
    let file = |stem: &str, exts: &[&str]| hash_or_error(find_file(&scan.dir, stem, exts).and_then(|p| hash_file(&p)));
    ScanInputs {
        lidar: file("lidar", &crate::input::lidar::LIDAR_EXTENSIONS),
        pose: hash_or_error(
            read_pose(&scan.dir.join("pose.toml"))
                .map(|p| key_hash(&keys::Pose { yaw_deg: p.yaw_deg, pitch_deg: p.pitch_deg, lidar_to_world: p.lidar_to_world })),
        ),
        rgb: if params.rgb.on { file("rgb", &RGB_EXTENSIONS) } else { NOT_READ.into() },
        tir: if params.tir.on { file("tir", &TIR_EXTENSIONS) } else { NOT_READ.into() },
    }
}

/// xxh3-128 of a key record's canonical JSON: serde_json writes a struct's fields in their
/// declaration order and floats in their shortest round-trip form, so the text depends only
/// on the values and on the key records below, never on a dependency's `Debug` output.
pub fn key_hash(v: &impl Serialize) -> String {
    hash_str(&serde_json::to_string(v).expect("key records serialise (no maps with non-string keys)"))
}

/// The key records: what each part of a key hashes, written out field by field.
mod keys {
    use crate::config::campaign::CameraSetup;
    use crate::config::params::{CameraParams, OccluderScope, Sampling, StageParams};
    use serde::Serialize;
    use thermoflow_operators::clustering::{ClusterParams, MergeParams};
    use thermoflow_operators::fusion::Fusion;
    use thermoflow_operators::rig::RigAxes;
    use thermoflow_operators::selection::SelectionParams;
    use thermoflow_operators::visibility::{Occluders, VisibilityParams};

    /// A scan's recorded angles (pose.toml).
    #[derive(Serialize)]
    pub struct Pose {
        pub yaw_deg: f64,
        pub pitch_deg: f64,
        /// Absent from the record (so from the hash) unless pose.toml gives one.
        #[serde(skip_serializing_if = "Option::is_none")]
        pub lidar_to_world: Option<([[f64; 3]; 3], [f64; 3])>,
    }

    /// calibration.toml's `[rig]`.
    #[derive(Serialize)]
    pub struct Rig {
        pub yaw_axis: [f64; 3],
        pub yaw_axis_point_m: [f64; 3],
        pub pitch_axis: [f64; 3],
        pub pitch_axis_point_m: [f64; 3],
    }

    impl Rig {
        pub fn of(r: &RigAxes) -> Self {
            let [yaw_axis, yaw_axis_point_m, pitch_axis, pitch_axis_point_m] = r.to_arrays();
            Rig { yaw_axis, yaw_axis_point_m, pitch_axis, pitch_axis_point_m }
        }
    }

    /// The registration of a room's scans estimated from those scans (stages Head, ICP).
    #[derive(Serialize)]
    pub struct RoomRegistration<'a> {
        pub design: Rig,
        pub head_self_calibrated: bool,
        pub refined_by_icp: bool,
        pub encoder_corrections: bool,
        /// Hash of every scan's LiDAR file and pose, in scan order.
        pub scans: &'a str,
        /// With the head and the encoder corrections estimated together, the rule that keeps
        /// the design head where the estimate fits no better ("rms_1pct", docs/registration.md),
        /// so that such registrations of earlier builds are redone. Left out elsewhere.
        #[serde(skip_serializing_if = "Option::is_none")]
        pub design_test: Option<&'static str>,
    }

    impl<'a> RoomRegistration<'a> {
        /// The key record of a registration that estimates what the flags say; the design test
        /// follows from them.
        pub fn new(design: Rig, head_self_calibrated: bool, refined_by_icp: bool, encoder_corrections: bool, scans: &'a str) -> Self {
            let design_test = (head_self_calibrated && encoder_corrections).then_some("rms_1pct");
            RoomRegistration { design, head_self_calibrated, refined_by_icp, encoder_corrections, scans, design_test }
        }
    }

    /// One camera of calibration.toml.
    #[derive(Serialize)]
    pub struct Camera {
        pub model: &'static str,
        pub width: u32,
        pub height: u32,
        pub fx: f64,
        pub fy: f64,
        pub cx: f64,
        pub cy: f64,
        /// OpenCV order.
        pub distortion: Vec<f64>,
        /// Row-major 4×4, LiDAR → camera.
        pub camera_from_lidar: [f64; 16],
    }

    impl Camera {
        pub fn of(c: &CameraSetup) -> Self {
            let i = &c.camera.intrinsics;
            Camera {
                model: c.camera.lens.name(),
                width: i.width,
                height: i.height,
                fx: i.fx,
                fy: i.fy,
                cx: i.cx,
                cy: i.cy,
                distortion: c.camera.lens.coefficients(),
                camera_from_lidar: c.camera_from_lidar.to_row_major(),
            }
        }
    }

    /// The operators of one camera's projection.
    #[derive(Serialize)]
    pub struct CameraOperators<'a> {
        pub visibility: &'a VisibilityParams,
        pub scope: OccluderScope,
        pub sampling: Sampling,
        pub fusion: Fusion,
        /// The longest mesh edge of the scan's surface, which both cameras share.
        pub mesh_max_edge_spacings: Option<f64>,
        /// Left out when off, so that the keys of pipelines without it stay as they were.
        #[serde(skip_serializing_if = "std::ops::Not::not")]
        pub trust_observations: bool,
        /// With splat occluders, the rule of the depth buffer's pixel: "half_spacing" (half the
        /// median point spacing, unrounded) since the splat buffers stopped rounding it down to
        /// whole image pixels, so that splat outputs of earlier builds are recomputed. Left out
        /// for a mesh (whose rule did not change) and without the occlusion test.
        #[serde(skip_serializing_if = "Option::is_none")]
        pub splat_buffer: Option<&'static str>,
    }

    impl<'a> CameraOperators<'a> {
        pub fn of(c: &'a CameraParams, mesh_max_edge_spacings: Option<f64>) -> Self {
            CameraOperators {
                visibility: &c.visibility,
                scope: c.scope,
                sampling: c.sampling,
                fusion: c.fusion,
                mesh_max_edge_spacings,
                trust_observations: c.trust_observations,
                splat_buffer: (c.visibility.occlusion && c.visibility.occluders == Occluders::Splat).then_some("half_spacing"),
            }
        }
    }

    /// The element operators.
    #[derive(Serialize)]
    pub struct ElementOperators<'a> {
        pub selection: &'a SelectionParams,
        pub clustering: &'a ClusterParams,
        pub merge: &'a MergeParams,
    }

    impl<'a> ElementOperators<'a> {
        pub fn of(p: &'a StageParams) -> Self {
            ElementOperators { selection: &p.selection, clustering: &p.clustering, merge: &p.merge }
        }
    }
}

/// The mesh the Surface stage builds and the edge length it uses (one mesh serves both
/// cameras, so each camera's columns depend on the other's mesh parameter).
pub fn mesh_edge(p: &StageParams) -> Option<f64> {
    let uses_mesh = |v: &VisibilityParams| v.occlusion && v.occluders == Occluders::Mesh;
    let (rgb, tir) = (&p.rgb.visibility, &p.tir.visibility);
    match (p.rgb.on && uses_mesh(rgb), p.tir.on && uses_mesh(tir)) {
        (true, true) => Some(tir.max_edge_spacings.max(rgb.max_edge_spacings)),
        (true, false) => Some(rgb.max_edge_spacings),
        (false, true) => Some(tir.max_edge_spacings),
        (false, false) => None,
    }
}

/// Keys of every scan and room of a campaign under a pipeline.
#[derive(Debug, Clone, Default)]
pub struct CampaignKeys {
    /// Per (room, scan).
    pub scans: HashMap<(String, String), ScanKeys>,
    /// Per room: the key of its elements tables.
    pub rooms: HashMap<String, Group>,
}

/// The name of the geometry part that holds a scan's LiDAR file hash.
fn lidar_part(scan: &str) -> String {
    format!("{scan}/lidar")
}

impl ScanKeys {
    /// The content hash of the scan's LiDAR file (a part of its geometry key).
    pub fn lidar_hash(&self, scan: &str) -> Option<&str> {
        self.geometry.parts.get(&lidar_part(scan)).map(String::as_str).filter(|h| !h.starts_with(UNREADABLE) && *h != NOT_READ)
    }
}

impl CampaignKeys {
    /// The keys of a scan.
    pub fn scan(&self, room: &str, scan: &str) -> Option<&ScanKeys> {
        self.scans.get(&(room.to_string(), scan.to_string()))
    }
}

/// A set of scans by (room, scan).
pub type ScanSet = std::collections::HashSet<(String, String)>;

/// Hashes the campaign's inputs (in parallel) and derives every key; with `only`, the inputs
/// of the other scans are not read (the keys of those scans and of the rooms are then not
/// meaningful).
pub fn campaign_keys(campaign: &Campaign, params: &StageParams, only: Option<&ScanSet>) -> CampaignKeys {
    let scans: Vec<&ScanRef> = campaign.scans().collect();
    let wanted = |s: &ScanRef| only.is_none_or(|o| o.contains(&(s.room.clone(), s.scan.clone())));
    let not_read = || ScanInputs { lidar: NOT_READ.into(), pose: NOT_READ.into(), rgb: NOT_READ.into(), tir: NOT_READ.into() };
    let inputs: Vec<ScanInputs> = scans.par_iter().map(|s| if wanted(s) { scan_inputs(s, params) } else { not_read() }).collect();
    let inputs: HashMap<(&str, &str), &ScanInputs> = scans.iter().map(|s| (s.room.as_str(), s.scan.as_str())).zip(&inputs).collect();
    let cal = &campaign.calibration;
    let version = format!("{} lineage {LINEAGE_VERSION}", env!("CARGO_PKG_VERSION"));
    let room_level = params.needs_room();
    let mut out = CampaignKeys::default();
    for room in &campaign.rooms {
        let of = |s: &ScanRef| inputs[&(s.room.as_str(), s.scan.as_str())];
        // Inputs shared by a room's scans: a head self-calibrated from the room's scans
        // depends on all of them; room-level visibility and fusion on all of their images.
        let all = |f: &dyn Fn(&ScanInputs) -> String| {
            hash_str(&room.scans.iter().map(|s| format!("{}:{}\n", s.scan, f(of(s)))).collect::<String>())
        };
        let rig = if params.registers_from_room() {
            key_hash(&keys::RoomRegistration::new(
                keys::Rig::of(&cal.rig),
                params.register_head,
                params.register_icp,
                params.register_encoders,
                &all(&|i| format!("{} {}", i.lidar, i.pose)),
            ))
        } else {
            key_hash(&keys::Rig::of(&cal.rig))
        };
        let mesh = mesh_edge(params);
        for s in &room.scans {
            let i = of(s);
            let mut geometry = BTreeMap::new();
            geometry.insert("thermoflow version".to_string(), hash_str(&version));
            geometry.insert(lidar_part(&s.scan), i.lidar.clone());
            geometry.insert(format!("{}/pose.toml", s.scan), i.pose.clone());
            geometry.insert(
                match (params.register_head, params.register_icp, params.register_encoders) {
                    (_, _, true) => "[rig] and the room's scans (encoder corrections)",
                    (true, false, false) => "[rig] and the room's scans (head self-calibration)",
                    (_, true, false) => "[rig] and the room's scans (head and ICP)",
                    (false, false, false) => "calibration.toml [rig]",
                }
                .into(),
                rig.clone(),
            );
            geometry.insert("room.toml [station]".into(), key_hash(&room.room_from_world.to_row_major()));
            let geometry = Group::new(geometry);
            let camera = |name: CameraName, image: &str, room_images: &dyn Fn(&ScanInputs) -> String| {
                let ops = params.camera(name);
                let (on, setup) = (ops.on, key_hash(&keys::Camera::of(cal.camera(name))));
                let ops = key_hash(&keys::CameraOperators::of(ops, mesh));
                let mut parts = BTreeMap::new();
                parts.insert("geometry".to_string(), geometry.key.clone());
                if on {
                    parts.insert(format!("{}/{name} image", s.scan), image.to_string());
                    parts.insert(format!("calibration.toml [cameras.{name}]"), setup);
                    parts.insert(format!("pipeline ({name} operators)"), ops);
                    if params.camera(name).trust_observations {
                        let observed = room.sfm.as_ref().is_some_and(|s| s.observed);
                        parts.insert("room.toml [sfm] observed".into(), hash_str(&observed.to_string()));
                    }
                    if room_level {
                        parts.insert("the room's scans (room-level visibility or fusion)".into(), all(room_images));
                    }
                } else {
                    parts.insert(format!("pipeline ({name} operators)"), hash_str("off"));
                }
                Group::new(parts)
            };
            let rgb = camera(CameraName::Rgb, &i.rgb, &|i| format!("{} {} {}", i.lidar, i.pose, i.rgb));
            let tir = camera(CameraName::Tir, &i.tir, &|i| format!("{} {} {}", i.lidar, i.pose, i.tir));
            let p = params;
            let mut thermal = BTreeMap::new();
            thermal.insert("tir".to_string(), tir.key.clone());
            if p.tir.on {
                thermal.insert(
                    "calibration.toml [cameras.tir.radiometric]".into(),
                    key_hash(&(&cal.radiometry.planck, &cal.radiometry.atmosphere)),
                );
                thermal.insert("[thermal] (campaign.toml, room.toml)".into(), key_hash(&room.thermal));
                thermal.insert("pipeline (planck operator: edge_k, occluder_k)".into(), key_hash(&(&p.thermal_edge_k, &p.occluder_edge_k)));
            }
            let keys = ScanKeys { geometry, rgb, tir, thermal: Group::new(thermal) };
            out.scans.insert((s.room.clone(), s.scan.clone()), keys);
        }
        let mut parts = BTreeMap::new();
        parts.insert("pipeline (element operators)".to_string(), key_hash(&keys::ElementOperators::of(params)));
        let scans_text: String = room
            .scans
            .iter()
            .map(|s| {
                let k = &out.scans[&(s.room.clone(), s.scan.clone())];
                format!("{} {} {}\n", s.scan, k.geometry.key, k.thermal.key)
            })
            .collect();
        parts.insert("the room's scans (positions and temperatures)".into(), hash_str(&scans_text));
        out.rooms.insert(room.name.clone(), Group::new(parts));
    }
    out
}

/// Which column groups of a scan a rerun recomputes (the others are read from its partition).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Recompute {
    /// The RGB columns.
    pub rgb: bool,
    /// The TIR columns (and with them the thermal ones).
    pub tir: bool,
    /// Emissivity and temperature.
    pub thermal: bool,
}

impl Recompute {
    /// The group names, for `--explain`.
    pub fn names(&self) -> Vec<&'static str> {
        [(self.rgb, "rgb"), (self.tir, "tir"), (self.thermal, "thermal")].into_iter().filter(|x| x.0).map(|x| x.1).collect()
    }
}

/// What a run does with one scan.
#[derive(Debug, Clone, PartialEq)]
pub enum ScanAction {
    /// Its partition is current: nothing to compute.
    Keep(Box<ScanSummary>),
    /// Some column groups change: recompute those, read the others from its partition.
    Partial(Recompute, Box<ScanSummary>),
    /// Everything from its files.
    Fresh,
}

/// A scan's action and why.
#[derive(Debug, Clone)]
pub struct ScanPlan {
    /// Which scan.
    pub scan: ScanRef,
    /// What to do.
    pub action: ScanAction,
    /// What changed (empty when kept).
    pub reasons: Vec<String>,
}

/// A room's elements tables: current (with what they counted) or to be recomputed, and why.
#[derive(Debug, Clone)]
pub struct RoomPlan {
    /// Room name.
    pub room: String,
    /// The stored lineage when the tables are current.
    pub current: Option<RoomLineage>,
    /// What changed.
    pub reasons: Vec<String>,
}

/// What a run on an existing output recomputes.
#[derive(Debug, Clone)]
pub struct Plan {
    /// Per scan, in campaign order.
    pub scans: Vec<ScanPlan>,
    /// Per room (element recognition on), in campaign order.
    pub rooms: Vec<RoomPlan>,
    /// The keys everything is written with.
    pub keys: CampaignKeys,
}

/// Compares the campaign's keys with the lineage stored in `out`; with `only`, for those
/// scans alone (and no rooms).
pub fn plan(campaign: &Campaign, params: &StageParams, out: &Path, only: Option<&ScanSet>) -> Plan {
    let keys = campaign_keys(campaign, params, only);
    let scans: Vec<&ScanRef> = campaign.scans().filter(|s| only.is_none_or(|o| o.contains(&(s.room.clone(), s.scan.clone())))).collect();
    let stored: Vec<Option<ScanLineage>> =
        scans.par_iter().map(|s| read_stored::<ScanLineage>(&crate::output::layout::points_path(out, &s.room, &s.scan))).collect();
    // Recomputing the thermal columns alone takes the raw counts from the stored tir_raw:
    // exact only for nearest-pixel sampling without fusion (else the TIR columns are redone).
    let raw_exact = params.tir.sampling == crate::config::params::Sampling::Nearest && params.tir.fusion == Fusion::Off;
    let mut plans: Vec<ScanPlan> = scans
        .iter()
        .zip(stored)
        .map(|(s, old)| {
            let new = keys.scan(&s.room, &s.scan).expect("keys of every scan");
            let Some(old) = old else {
                let path = crate::output::layout::points_path(out, &s.room, &s.scan);
                let why = if path.exists() { "its partition has no lineage of this version" } else { "not in the output yet" };
                return ScanPlan { scan: (*s).clone(), action: ScanAction::Fresh, reasons: vec![why.into()] };
            };
            let mut reasons = Vec::new();
            let mut note = |group: &str, n: &Group, o: &Group| {
                let changed = n.changed(o);
                if !changed.is_empty() {
                    reasons.push(format!("{group}: {}", changed.join(", ")));
                }
                !changed.is_empty()
            };
            let geometry = note("geometry", &new.geometry, &old.keys.geometry);
            let rgb = note("rgb", &new.rgb, &old.keys.rgb);
            let tir = note("tir", &new.tir, &old.keys.tir);
            let thermal = note("thermal", &new.thermal, &old.keys.thermal);
            let action = if geometry {
                ScanAction::Fresh
            } else if !(rgb || tir || thermal) {
                ScanAction::Keep(Box::new(old.summary))
            } else {
                let tir = tir || (thermal && !raw_exact);
                ScanAction::Partial(Recompute { rgb, tir, thermal: thermal || tir }, Box::new(old.summary))
            };
            ScanPlan { scan: (*s).clone(), action, reasons }
        })
        .collect();
    // Room-level visibility or fusion, and poses estimated from the room's scans, tie a room's
    // scans together: a room with any change is recomputed whole.
    if params.ties_room() {
        for room in &campaign.rooms {
            let members = |p: &ScanPlan| p.scan.room == room.name;
            if plans.iter().filter(|p| members(p)).any(|p| !matches!(p.action, ScanAction::Keep(_))) {
                for p in plans.iter_mut().filter(|p| members(p)) {
                    if !matches!(p.action, ScanAction::Fresh) {
                        p.action = ScanAction::Fresh;
                        if p.reasons.is_empty() {
                            p.reasons.push("another scan of its room changed (room-level stages)".into());
                        }
                    }
                }
            }
        }
    }
    let rooms = if params.elements && only.is_none() {
        campaign
            .rooms
            .iter()
            .map(|room| {
                let new = &keys.rooms[&room.name];
                let stored = read_stored::<RoomLineage>(&elements_path(out, "elements", &room.name));
                let points = read_stored::<RoomLineage>(&elements_path(out, "element_points", &room.name));
                match (stored, points) {
                    (Some(s), Some(p)) if s == p && s.key == *new => {
                        RoomPlan { room: room.name.clone(), current: Some(s), reasons: vec![] }
                    }
                    (Some(s), Some(p)) if s == p => RoomPlan {
                        room: room.name.clone(),
                        current: None,
                        reasons: vec![format!("elements: {}", new.changed(&s.key).join(", "))],
                    },
                    _ => RoomPlan { room: room.name.clone(), current: None, reasons: vec!["elements: not in the output yet".into()] },
                }
            })
            .collect()
    } else {
        Vec::new()
    };
    Plan { scans: plans, rooms, keys }
}

impl Plan {
    /// What `--explain` prints: one line per scan or room that a run recomputes, then a count
    /// of what stays.
    pub fn explain(&self) -> String {
        let mut s = String::new();
        let mut kept = 0;
        for p in &self.scans {
            match &p.action {
                ScanAction::Keep(_) => kept += 1,
                ScanAction::Fresh => s += &format!("{}/{}: recompute all columns — {}\n", p.scan.room, p.scan.scan, p.reasons.join("; ")),
                ScanAction::Partial(r, _) => {
                    s +=
                        &format!("{}/{}: recompute {} columns — {}\n", p.scan.room, p.scan.scan, r.names().join(", "), p.reasons.join("; "))
                }
            }
        }
        let mut rooms_kept = 0;
        for r in &self.rooms {
            if r.current.is_some() {
                rooms_kept += 1;
            } else {
                s += &format!("{}: recompute elements — {}\n", r.room, r.reasons.join("; ").trim_start_matches("elements: "));
            }
        }
        s += &format!(
            "current: {kept} of {} scans{}",
            self.scans.len(),
            if self.rooms.is_empty() { String::new() } else { format!(", elements of {rooms_kept} of {} rooms", self.rooms.len()) }
        );
        s
    }

    /// The plan as JSON: per scan and room what is recomputed and why.
    pub fn to_json(&self) -> serde_json::Value {
        let scans: Vec<serde_json::Value> = self
            .scans
            .iter()
            .map(|p| {
                let recompute: Vec<&str> = match &p.action {
                    ScanAction::Keep(_) => vec![],
                    ScanAction::Partial(r, _) => r.names(),
                    ScanAction::Fresh => vec!["geometry", "rgb", "tir", "thermal"],
                };
                serde_json::json!({"room": p.scan.room, "scan": p.scan.scan, "recompute": recompute, "reasons": p.reasons})
            })
            .collect();
        let rooms: Vec<serde_json::Value> = self
            .rooms
            .iter()
            .map(|r| serde_json::json!({"room": r.room, "recompute_elements": r.current.is_none(), "reasons": r.reasons}))
            .collect();
        serde_json::json!({"scans": scans, "rooms": rooms, "current": self.is_current()})
    }

    /// True when nothing is recomputed.
    pub fn is_current(&self) -> bool {
        self.scans.iter().all(|p| matches!(p.action, ScanAction::Keep(_))) && self.rooms.iter().all(|r| r.current.is_some())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::params::StageParams;

    const CALIBRATION: &str = r#"format_version = 1
[rig]
yaw_axis = [0.0, 0.0, 1.0]
yaw_axis_point_m = [0.0, 0.0, -0.125]
pitch_axis = [1.0, 0.0, 0.0]
pitch_axis_point_m = [0.0, 0.0, -0.048]

[cameras.rgb]
model = "brown-conrady"
width = 64
height = 36
fx = 49.5
fy = 49.25
cx = 31.5
cy = 17.5
distortion = [-0.11, 0.045, 0.0007, -0.0005, -0.008]
rotation = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
translation = [0.06, -0.03, 0.02]

[cameras.tir]
model = "kannala-brandt"
width = 46
height = 34
fx = 48.5
fy = 48.5
cx = 22.5
cy = 16.5
distortion = [0.01, -0.002, 0.0, 0.0]
rotation = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
translation = [-0.06, -0.03, 0.02]

[cameras.tir.radiometric]
planck_r1 = 21106.77
planck_r2 = 0.012545258
planck_b = 1501.0
planck_f = 1.0
planck_o = -7340.0
atm_alpha1 = 0.006569
atm_alpha2 = 0.01262
atm_beta1 = -0.002276
atm_beta2 = -0.00667
atm_x = 1.9
"#;

    /// A campaign of one room and one scan whose files are fixed bytes (the images are not
    /// decoded to be hashed).
    fn campaign(dir: &Path) -> Campaign {
        let scan = dir.join("rooms/room00/scans/s000");
        std::fs::create_dir_all(&scan).unwrap();
        std::fs::write(dir.join("campaign.toml"), "name = \"golden\"\nformat_version = 1\n[thermal]\nemissivity = 0.93\n").unwrap();
        std::fs::write(dir.join("calibration.toml"), CALIBRATION).unwrap();
        std::fs::write(dir.join("rooms/room00/room.toml"), "[thermal]\nrelative_humidity = 0.5\n").unwrap();
        std::fs::write(scan.join("pose.toml"), "yaw_deg = 30.0\npitch_deg = -15.5\n").unwrap();
        let ply = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 0 2\n0 1 2\n1 1 2\n";
        std::fs::write(scan.join("lidar.ply"), ply).unwrap();
        std::fs::write(scan.join("rgb.png"), b"rgb bytes").unwrap();
        std::fs::write(scan.join("tir.png"), b"tir bytes").unwrap();
        Campaign::open(dir).unwrap()
    }

    #[test]
    fn key_records_are_canonical_json() {
        let pose = keys::Pose { yaw_deg: 30.0, pitch_deg: -15.5, lidar_to_world: None };
        assert_eq!(serde_json::to_string(&pose).unwrap(), r#"{"yaw_deg":30.0,"pitch_deg":-15.5}"#);
        let p = StageParams::default();
        let ops = serde_json::to_string(&keys::ElementOperators::of(&p)).unwrap();
        assert!(ops.starts_with(r#"{"selection":{"hot_delta_k":"#), "{ops}");
    }

    /// Only a projection with splat occluders names the splat buffer's rule, so a mesh
    /// pipeline's keys stay as they were and a splat pipeline's earlier outputs recompute.
    #[test]
    fn only_splat_projections_name_the_splat_buffer() {
        let p = StageParams::default();
        let mesh = serde_json::to_string(&keys::CameraOperators::of(&p.tir, None)).unwrap();
        assert!(!mesh.contains("splat_buffer"), "{mesh}");
        let mut splat = p.tir;
        splat.visibility.occluders = Occluders::Splat;
        let with = serde_json::to_string(&keys::CameraOperators::of(&splat, None)).unwrap();
        assert!(with.ends_with(r#","splat_buffer":"half_spacing"}"#), "{with}");
        splat.visibility.occlusion = false;
        assert!(!serde_json::to_string(&keys::CameraOperators::of(&splat, None)).unwrap().contains("splat_buffer"));
    }

    /// Only a registration that estimates the head and the encoder corrections together names
    /// the design test, so the other pipelines' keys stay as they were.
    #[test]
    fn only_encoder_registrations_with_a_head_name_the_design_test() {
        let key = |head: bool, icp: bool, encoders: bool| {
            let rig = keys::Rig { yaw_axis: [0.0; 3], yaw_axis_point_m: [0.0; 3], pitch_axis: [0.0; 3], pitch_axis_point_m: [0.0; 3] };
            serde_json::to_string(&keys::RoomRegistration::new(rig, head, icp, encoders, "h")).unwrap()
        };
        assert!(key(true, false, true).ends_with(r#","design_test":"rms_1pct"}"#), "{}", key(true, false, true));
        for (h, i, e) in [(true, false, false), (true, true, false), (false, false, true), (false, false, false)] {
            assert!(!key(h, i, e).contains("design_test"), "{}", key(h, i, e));
        }
    }

    /// The keys of a fixed campaign under the default pipeline. A change here means every
    /// stored partition is recomputed by the next run: it must come with a raise of
    /// LINEAGE_VERSION or of the package version (both are part of every key), or be a
    /// deliberate change of what a key covers (the thermal key took in the planck operator's
    /// edge_k, later its occluder_k, so that an output made before recomputes its temperatures
    /// and elements; the room key the elements' line_gap_m, on by default, later their
    /// `unmeasured`, then the selection's `room_delta_k`, so that an output made before
    /// recomputes its elements and nothing else).
    #[test]
    fn golden_keys_of_a_fixed_campaign() {
        let t = tempfile::tempdir().unwrap();
        let c = campaign(t.path());
        let keys = campaign_keys(&c, &StageParams::default(), None);
        let s = keys.scan("room00", "s000").unwrap();
        let got =
            [s.geometry.key.as_str(), s.rgb.key.as_str(), s.tir.key.as_str(), s.thermal.key.as_str(), keys.rooms["room00"].key.as_str()];
        let want = [
            "e99215c1352ebecd25e99ddfa1d66c8d",
            "772417c488a6537ef92189ac28221199",
            "1101d0734321fb57a56f3769311f0adb",
            "ef198e14b804bb5c04f238d40fdaff3f",
            "8b93986e045ed5639e08d219eda28826",
        ];
        assert_eq!(got, want, "parts: {:#?}", s);
    }
}
