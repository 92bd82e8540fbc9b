//! Pipeline specs (`pipelines/*.toml`): a graph of named operators, each with an `op` (its
//! kind), an `input` (the operator it reads from) and parameters. A spec is validated into a
//! plan before any dataflow is built: unknown operators, missing inputs, inputs of the wrong
//! type, unknown or out-of-range parameters give one error naming the file and the dotted key.
//!
//! ```toml
//! [operators.tir]
//! op = "project"      # kind: read_scans, register, surface, project, planck, elements, write_points
//! input = "rgb"       # the operator whose records it takes
//! camera = "tir"
//! abs_tolerance_m = 0.02
//! ```
//!
//! Records have types along the chain: `scans` (read_scans) → `registered` (register) →
//! `surfaced` (surface) → `projected[rgb|tir]` (project, once per camera) → `thermal`
//! (planck, needs TIR) ; `write_points` writes the last of them, `elements` needs `thermal`.
//! The parameter table of each kind ([`params_of`]) is the one source of names, defaults,
//! ranges and docs: validation and `thermoflow pipeline show` both read it.
use crate::config::params::{CameraName, CameraParams, OccluderScope, Sampling, StageParams, Word};
use crate::error::{Error, Result};
use std::collections::BTreeMap;
use std::path::Path;
use thermoflow_operators::clustering::{ClusterParams, MergeParams};
use thermoflow_operators::fusion::Fusion;
use thermoflow_operators::selection::SelectionParams;
use thermoflow_operators::visibility::{Occluders, VisibilityParams};

/// The default pipeline's name.
pub const DEFAULT_PIPELINE: &str = "trimodal-360";

/// The default pipeline's spec, built in (the same text as pipelines/trimodal-360.toml).
pub const DEFAULT_SPEC: &str = include_str!("../../pipelines/trimodal-360.toml");

/// A parameter value.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// A number.
    Number(f64),
    /// A whole number.
    Integer(i64),
    /// A switch.
    Bool(bool),
    /// One of a set of words.
    Word(String),
    /// A threshold that is turned off.
    Off,
}

impl std::fmt::Display for Value {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Value::Number(v) => write!(f, "{v:?}"),
            Value::Integer(v) => write!(f, "{v}"),
            Value::Bool(v) => write!(f, "{v}"),
            Value::Word(w) => write!(f, "\"{w}\""),
            Value::Off => write!(f, "\"off\""),
        }
    }
}

/// What values a parameter takes.
#[derive(Debug, Clone, PartialEq)]
pub enum Domain {
    /// A number in [lo, hi].
    Range(f64, f64),
    /// A number in [lo, hi] or "off".
    Threshold(f64, f64),
    /// A whole number in [lo, hi].
    Count(i64, i64),
    /// true or false.
    Switch,
    /// One of these words.
    Words(&'static [&'static str]),
}

impl std::fmt::Display for Domain {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Domain::Range(lo, hi) => write!(f, "[{lo}, {hi}]"),
            Domain::Threshold(lo, hi) => write!(f, "[{lo}, {hi}] or \"off\""),
            Domain::Count(lo, hi) => write!(f, "integer [{lo}, {hi}]"),
            Domain::Switch => write!(f, "true | false"),
            Domain::Words(w) => write!(f, "{}", w.iter().map(|w| format!("\"{w}\"")).collect::<Vec<_>>().join(" | ")),
        }
    }
}

/// A parameter of an operator kind: name, domain, default and what it does.
#[derive(Debug, Clone)]
pub struct Param {
    /// Key in the operator's table.
    pub name: &'static str,
    /// Accepted values.
    pub domain: Domain,
    /// Default value.
    pub default: Value,
    /// One-line documentation.
    pub doc: &'static str,
}

/// The operator kinds of a spec (`op = "…"`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum OperatorKind {
    /// The source: each scan read and decoded.
    ReadScans,
    /// LiDAR → room frame.
    Register,
    /// Point spacing and the scan's surface.
    Surface,
    /// Projection into one camera.
    Project,
    /// Raw counts → temperatures.
    Planck,
    /// The elements tables.
    Elements,
    /// The points table.
    WritePoints,
}

impl Word for OperatorKind {
    const NAMES: &'static [&'static str] = &["read_scans", "register", "surface", "project", "planck", "elements", "write_points"];
    const VALUES: &'static [Self] =
        &[Self::ReadScans, Self::Register, Self::Surface, Self::Project, Self::Planck, Self::Elements, Self::WritePoints];
}

impl std::fmt::Display for OperatorKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.word())
    }
}

/// The `head` parameter of `register`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Head {
    /// calibration.toml's axes.
    Design,
    /// Self-calibrated per room from its scans.
    SelfCalibrate,
}

impl Word for Head {
    const NAMES: &'static [&'static str] = &["design", "self-calibrate"];
    const VALUES: &'static [Self] = &[Self::Design, Self::SelfCalibrate];
}

/// The `refine` parameter of `register`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refine {
    /// The head's poses.
    None,
    /// Multi-view point-to-plane ICP per room.
    Icp,
    /// Each scan's encoder errors (a yaw and a pitch correction) estimated per room, with the
    /// head's axes when `head = "self-calibrate"`.
    Encoders,
}

impl Word for Refine {
    const NAMES: &'static [&'static str] = &["none", "icp", "encoders"];
    const VALUES: &'static [Self] = &[Self::None, Self::Icp, Self::Encoders];
}

impl Word for Occluders {
    const NAMES: &'static [&'static str] = &["mesh", "splat"];
    const VALUES: &'static [Self] = &[Occluders::Mesh, Occluders::Splat];
}

impl Word for Fusion {
    const NAMES: &'static [&'static str] = &["off", "best", "median"];
    const VALUES: &'static [Self] = &[Fusion::Off, Fusion::Best, Fusion::Median];
}

fn p(name: &'static str, domain: Domain, default: Value, doc: &'static str) -> Param {
    Param { name, domain, default, doc }
}

fn threshold(v: Option<f64>) -> Value {
    v.map_or(Value::Off, Value::Number)
}

/// The parameters of an operator kind (for `project`, of either camera).
pub fn params_of(kind: OperatorKind) -> Vec<Param> {
    use Domain::*;
    use Value::*;
    let words = |w: &'static [&'static str]| Words(w);
    match kind {
        OperatorKind::Register => vec![
            p(
                "head",
                words(Head::NAMES),
                Word(Head::Design.word().into()),
                "the head's axes: calibration.toml's, or self-calibrated per room from its scans' overlaps (calibration.toml untouched)",
            ),
            p(
                "refine",
                words(Refine::NAMES),
                Word(Refine::None.word().into()),
                "per-scan poses: the head's (none), refined per room by free multi-view point-to-plane ICP (icp), or the head's at each scan's angles corrected for its encoder errors, estimated per room together with the head when self-calibrated (encoders)",
            ),
        ],
        OperatorKind::Project => {
            let d = VisibilityParams::default();
            vec![
                p("camera", words(CameraName::NAMES), Word(CameraName::Rgb.word().into()), "which camera of calibration.toml"),
                p("occlusion", Switch, Bool(d.occlusion), "test occlusion (false: every point inside the image is visible)"),
                p("scope", words(OccluderScope::NAMES), Word(OccluderScope::default().word().into()), "occluders: the scan's own points; \"unseen\": those and the room's other scans where this scan's LiDAR took no sample (beyond its field of view); \"room\": every registered scan of the room (both hold a room's scans on one worker)"),
                p("occluders", words(Occluders::NAMES), Word(d.occluders.word().into()), "occluding surface: the scan triangulated in the LiDAR's angular domain, or discs around points"),
                p("max_edge_spacings", Range(1.0, 1000.0), Number(d.max_edge_spacings), "mesh: triangle edges longer than this many point spacings are depth discontinuities"),
                p("silhouette_spacings", Range(0.0, 10.0), Number(d.silhouette_spacings), "mesh: silhouettes extended by this many point spacings"),
                p("abs_tolerance_m", Range(0.0, 10.0), Number(d.abs_tolerance_m), "depth tolerance, constant part (m); raise to ~3σ of the LiDAR's range noise"),
                p("rel_tolerance", Range(0.0, 1.0), Number(d.rel_tolerance), "depth tolerance, share of the depth"),
                p("gradient_tolerance", Range(0.0, 100.0), Number(d.gradient_tolerance), "mesh: tolerance in multiples of the surface's depth change per buffer pixel"),
                p("normal_tolerance", Range(0.0, 100.0), Number(d.normal_tolerance), "mesh: tolerance in multiples of the point's own depth change per pixel (grazing views)"),
                p("skirts", Switch, Bool(d.skirts), "mesh: dropped triangles between angular neighbours occlude too (rays behind silhouettes are stopped)"),
                p("backface_sin", Threshold(-1.0, 1.0), threshold(d.backface_sin), "mesh: a surface facing away from the camera by more than this sine is hidden by its own solid"),
                p("splat_scale", Range(0.0, 10.0), Number(d.splat_scale), "splat: disc radius in point spacings"),
                p("max_splat_px", Range(0.5, 64.0), Number(d.max_splat_px), "splat: largest disc radius, pixels"),
                p("spacing_tolerance", Range(0.0, 100.0), Number(d.spacing_tolerance), "splat: tolerance in multiples of the local point spacing"),
                p("sampling", words(Sampling::NAMES), Word(Sampling::default().word().into()), "pixel (floor(u + 0.5), floor(v + 0.5)), or bilinear over the neighbours on the point's own surface"),
                p("fusion", words(Fusion::NAMES), Word(Fusion::default().word().into()), "take the sample from another scan's camera of the room: most head-on view, or median sample (holds a room on one worker)"),
                p("trust_observations", Switch, Bool(false), "image-based rooms whose every point's reference view observed it (room.toml [sfm] observed: a sparse point's track, fused.ply.vis): that view's camera sees its points without an occlusion test (scope \"scan\", no fusion)"),
            ]
        }
        OperatorKind::Elements => {
            let (s, c, m) = (SelectionParams::default(), ClusterParams::default(), MergeParams::default());
            vec![
                p("hot_delta_k", Threshold(0.01, 1000.0), threshold(s.hot_delta_k), "hot when T − median of the neighbourhood ≥ this (K)"),
                p("cold_delta_k", Threshold(0.01, 1000.0), threshold(s.cold_delta_k), "cold when median − T ≥ this (K)"),
                p(
                    "room_delta_k",
                    Threshold(0.01, 1000.0),
                    threshold(s.room_delta_k),
                    "and hot only when T − the room's median ≥ this (K), cold only when the room's median − T ≥ this (the median of all the room's cells)",
                ),
                p("hot_min_c", Threshold(-273.15, 2000.0), threshold(s.hot_min_c), "and, if set, hot only when T ≥ this (°C)"),
                p("cold_max_c", Threshold(-273.15, 2000.0), threshold(s.cold_max_c), "and, if set, cold only when T ≤ this (°C)"),
                p(
                    "neighbourhood_radius_m",
                    Range(0.05, 50.0),
                    Number(s.neighbourhood_radius_m),
                    "radius of the neighbourhood median (m); cells of radius/4 count once",
                ),
                p(
                    "z_min_m",
                    Threshold(-1e4, 1e4),
                    threshold(s.z_min_m),
                    "select only above this height of the room frame (the element recognition paper's ceiling slice)",
                ),
                p("z_max_m", Threshold(-1e4, 1e4), threshold(s.z_max_m), "select only below this height"),
                p(
                    "radius_m",
                    Range(0.001, 10.0),
                    Number(c.radius_m),
                    "link distance of the connected components (below the gap between distinct elements)",
                ),
                p("min_points", Count(1, 1_000_000_000), Integer(c.min_points as i64), "components with fewer points are dropped"),
                p(
                    "gap_m",
                    Threshold(0.001, 10.0),
                    threshold(m.gap_m),
                    "clusters of one kind this close with similar temperatures are fragments of one element",
                ),
                p("max_dt_k", Range(0.0, 1000.0), Number(m.max_dt_k), "largest median temperature difference of merged fragments (K)"),
                p(
                    "absorb_m",
                    Threshold(0.001, 10.0),
                    threshold(m.absorb_m),
                    "small groups join the nearest larger group of their kind within this distance",
                ),
                p(
                    "line_gap_m",
                    Threshold(0.001, 100.0),
                    threshold(m.line_gap_m),
                    "groups that are each a thin line and together one (a pipe's two ends) join across a gap along it up to this",
                ),
                p(
                    "unmeasured",
                    Switch,
                    Bool(m.unmeasured),
                    "the points the TIR camera sees without a temperature (a thermal or occluder edge) within radius_m of an element's points join it: they count towards min_points, the centroid and the box, not the temperatures",
                ),
            ]
        }
        OperatorKind::Planck => vec![
            p(
                "edge_k",
                Threshold(0.01, 1000.0),
                threshold(Some(crate::config::params::DEFAULT_THERMAL_EDGE_K)),
                "no temperature (null, counted as thermal_edge) where the point's four nearest TIR pixels span more than this (K): its pixel may see the surface across an edge",
            ),
            p(
                "occluder_k",
                Threshold(0.01, 1000.0),
                threshold(Some(crate::config::params::DEFAULT_OCCLUDER_EDGE_K)),
                "no temperature (null, counted as occluder_edge) where the point's temperature matches the nearer surface beside it in the TIR image (within 3 px) rather than its own surface's (within 4 px), the two medians more than this apart (K); not with TIR fusion",
            ),
        ],
        OperatorKind::ReadScans | OperatorKind::Surface | OperatorKind::WritePoints => Vec::new(),
    }
}

/// Docs of the operator kinds.
pub fn doc_of(kind: OperatorKind) -> &'static str {
    match kind {
        OperatorKind::ReadScans => "reads and decodes each scan: pose.toml, the LiDAR file and the images the pipeline uses",
        OperatorKind::Register => "the head's kinematics and the room's station transform: LiDAR → room frame",
        OperatorKind::Surface => "the LiDAR's angular point spacing and the scan's surface mesh (occluders)",
        OperatorKind::Project => "projection into a camera with the occlusion test; colour or raw count sampled at visible points",
        OperatorKind::Planck => "raw counts → object temperature (two-path or single-path atmosphere), per-point emissivity",
        OperatorKind::Elements => "hot/cold selection and Euclidean clusters of each room: the elements tables",
        OperatorKind::WritePoints => "the points table, one Parquet partition per scan",
    }
}

/// One operator of a validated plan.
#[derive(Debug, Clone, PartialEq)]
pub struct Node {
    /// Its name in the spec.
    pub name: String,
    /// Its kind.
    pub kind: OperatorKind,
    /// The operator it reads from.
    pub input: Option<String>,
    /// Every parameter of its kind with the value in force and whether the spec set it.
    pub values: Vec<(Param, Value, bool)>,
}

impl PartialEq for Param {
    fn eq(&self, other: &Self) -> bool {
        self.name == other.name
    }
}

/// A validated pipeline.
#[derive(Debug, Clone, PartialEq)]
pub struct Pipeline {
    /// Name recorded in run.json.
    pub name: String,
    /// Stage parameters.
    pub params: StageParams,
    /// The operators in dataflow order.
    pub nodes: Vec<Node>,
}

impl Default for Pipeline {
    fn default() -> Self {
        parse(Path::new("pipelines/trimodal-360.toml"), DEFAULT_SPEC).expect("the built-in spec is valid")
    }
}

/// Reads and validates a pipeline spec.
pub fn read_pipeline(path: &Path) -> Result<Pipeline> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::input(path, e))?;
    parse(path, &text)
}

/// The record type an operator's output has.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Record {
    stage: u8, // 0 scans, 1 registered, 2 surfaced, 3 projected, 4 thermal
    rgb: bool,
    tir: bool,
}

fn describe(r: Record) -> String {
    match r.stage {
        0 => "scans".into(),
        1 => "registered scans".into(),
        2 => "surfaced scans".into(),
        3 | 4 => {
            let cams: Vec<&str> = [("rgb", r.rgb), ("tir", r.tir)].iter().filter(|c| c.1).map(|c| c.0).collect();
            format!("{} projected into {}", if r.stage == 4 { "thermal points" } else { "points" }, cams.join("+"))
        }
        _ => "records".into(),
    }
}

/// Parses and validates spec text (`path` names it in errors).
pub fn parse(path: &Path, text: &str) -> Result<Pipeline> {
    let err = |msg: String| Error::input(path, msg);
    let doc: toml::Table = toml::from_str(text).map_err(|e| err(format!("invalid pipeline spec: {}", e.message())))?;
    let mut name = None;
    let mut ops: Option<toml::Table> = None;
    for (k, v) in doc {
        match (k.as_str(), v) {
            ("name", toml::Value::String(s)) => name = Some(s),
            ("name", _) => return Err(err("name: expected a string".into())),
            ("operators", toml::Value::Table(t)) => ops = Some(t),
            ("operators", _) => return Err(err("operators: expected a table of operators".into())),
            (other, _) => return Err(err(format!("{other}: unknown key (a spec has name and [operators.NAME] tables)"))),
        }
    }
    let ops = ops.ok_or_else(|| err("operators: missing (a spec is a graph of [operators.NAME] tables)".into()))?;
    // Parse every operator: kind, input, parameter values.
    let mut nodes: BTreeMap<String, Node> = BTreeMap::new();
    for (oname, v) in ops {
        let key = format!("operators.{oname}");
        let toml::Value::Table(t) = v else { return Err(err(format!("{key}: expected a table"))) };
        let kinds = OperatorKind::NAMES.join(", ");
        let kind = match t.get("op") {
            Some(toml::Value::String(s)) => match OperatorKind::from_word(s) {
                Some(k) => k,
                None => return Err(err(format!("{key}.op = \"{s}\": unknown operator (one of {kinds})"))),
            },
            Some(_) => return Err(err(format!("{key}.op: expected a string"))),
            None => return Err(err(format!("{key}.op: missing (one of {kinds})"))),
        };
        let input = match t.get("input") {
            None => None,
            Some(toml::Value::String(s)) => Some(s.clone()),
            Some(_) => return Err(err(format!("{key}.input: expected the name of an operator"))),
        };
        let params = params_of(kind);
        let mut values: Vec<(Param, Value, bool)> = params.iter().map(|p| (p.clone(), p.default.clone(), false)).collect();
        for (pk, pv) in &t {
            if pk == "op" || pk == "input" {
                continue;
            }
            let Some(slot) = values.iter_mut().find(|(p, _, _)| p.name == pk) else {
                let known: Vec<&str> = params.iter().map(|p| p.name).collect();
                return Err(err(format!(
                    "{key}.{pk}: unknown parameter of {kind} ({})",
                    if known.is_empty() { "it has none".to_string() } else { format!("known: {}", known.join(", ")) }
                )));
            };
            slot.1 = check_value(&format!("{key}.{pk}"), &slot.0.domain, pv).map_err(err)?;
            slot.2 = true;
        }
        if kind == OperatorKind::Project && !t.contains_key("camera") {
            return Err(err(format!("{key}.camera: missing (\"rgb\" or \"tir\")")));
        }
        nodes.insert(oname.clone(), Node { name: oname, kind, input, values });
    }
    // The graph: inputs exist, sources have none, the types line up.
    for n in nodes.values() {
        let key = format!("operators.{}.input", n.name);
        match (&n.input, n.kind == OperatorKind::ReadScans) {
            (Some(_), true) => return Err(err(format!("{key}: read_scans is a source and takes no input"))),
            (None, false) => return Err(err(format!("{key}: missing (the operator whose records {} takes)", n.kind))),
            (Some(i), false) if !nodes.contains_key(i) => {
                return Err(err(format!(
                    "{key} = \"{i}\": no such operator (have {})",
                    nodes.keys().cloned().collect::<Vec<_>>().join(", ")
                )))
            }
            _ => {}
        }
        if let Some(i) = &n.input {
            if let Some(up) = nodes.get(i) {
                if matches!(up.kind, OperatorKind::WritePoints | OperatorKind::Elements) {
                    return Err(err(format!("{key} = \"{i}\": {} is a sink; its output cannot be read", up.kind)));
                }
            }
        }
    }
    let sources: Vec<&Node> = nodes.values().filter(|n| n.kind == OperatorKind::ReadScans).collect();
    if sources.len() != 1 {
        return Err(err(format!("operators: a pipeline has exactly one read_scans operator (found {})", sources.len())));
    }
    // Types, walking from the source (each operator has one input, so the graph is a tree).
    let mut types: BTreeMap<String, Record> = BTreeMap::new();
    types.insert(sources[0].name.clone(), Record { stage: 0, rgb: false, tir: false });
    let mut order: Vec<String> = vec![sources[0].name.clone()];
    loop {
        let mut grew = false;
        for n in nodes.values() {
            if types.contains_key(&n.name) {
                continue;
            }
            let Some(up) = n.input.as_ref().and_then(|i| types.get(i)).copied() else { continue };
            let key = format!("operators.{}.input = \"{}\"", n.name, n.input.as_deref().unwrap_or(""));
            let mismatch = |needs: &str| {
                err(format!(
                    "{key}: type mismatch: {} needs {needs}, but {} gives {}",
                    n.kind,
                    n.input.as_deref().unwrap_or(""),
                    describe(up)
                ))
            };
            let out = match n.kind {
                OperatorKind::Register if up.stage == 0 => Record { stage: 1, ..up },
                OperatorKind::Register => return Err(mismatch("scans (read_scans)")),
                OperatorKind::Surface if up.stage == 1 => Record { stage: 2, ..up },
                OperatorKind::Surface => return Err(mismatch("registered scans (register)")),
                OperatorKind::ReadScans => unreachable!("read_scans is the only source, typed before the walk"),
                OperatorKind::Project => {
                    let camera: CameraName = word(n, "camera");
                    let tir = camera == CameraName::Tir;
                    if !(2..=3).contains(&up.stage) {
                        return Err(mismatch("surfaced scans (surface) or points projected into the other camera"));
                    }
                    if (tir && up.tir) || (!tir && up.rgb) {
                        return Err(err(format!("operators.{}.camera: {camera} is projected twice", n.name)));
                    }
                    Record { stage: 3, rgb: up.rgb || !tir, tir: up.tir || tir }
                }
                OperatorKind::Planck if up.stage == 3 && up.tir => Record { stage: 4, ..up },
                OperatorKind::Planck => return Err(mismatch("points projected into the TIR camera (project with camera = \"tir\")")),
                OperatorKind::Elements if up.stage == 4 => up,
                OperatorKind::Elements => return Err(mismatch("thermal points (planck)")),
                OperatorKind::WritePoints if up.stage >= 1 => up,
                OperatorKind::WritePoints => return Err(mismatch("registered scans or later")),
            };
            types.insert(n.name.clone(), out);
            order.push(n.name.clone());
            grew = true;
        }
        if !grew {
            break;
        }
    }
    if let Some(n) = nodes.values().find(|n| !types.contains_key(&n.name)) {
        return Err(err(format!("operators.{}.input: not connected to read_scans (a cycle?)", n.name)));
    }
    let count = |kind: OperatorKind| nodes.values().filter(|n| n.kind == kind).count();
    for kind in [OperatorKind::Register, OperatorKind::Surface, OperatorKind::Planck, OperatorKind::Elements, OperatorKind::WritePoints] {
        let most = 1;
        if count(kind) > most {
            return Err(err(format!("operators: more than one {kind} operator")));
        }
    }
    let writer = nodes
        .values()
        .find(|n| n.kind == OperatorKind::WritePoints)
        .ok_or_else(|| err("operators: no write_points operator (the points table is every pipeline's output)".into()))?;
    // The table holds every column computed: write_points reads the end of the point chain.
    let last = order
        .iter()
        .filter(|o| matches!(nodes[*o].kind, OperatorKind::Register | OperatorKind::Surface | OperatorKind::Project | OperatorKind::Planck))
        .max_by_key(|o| (types[*o].stage, types[*o].rgb as u8 + types[*o].tir as u8))
        .cloned()
        .unwrap_or_default();
    if writer.input.as_deref() != Some(last.as_str()) {
        return Err(err(format!(
            "operators.{}.input = \"{}\": write_points must take the last operator of the chain (\"{last}\") so the table holds every computed column",
            writer.name,
            writer.input.as_deref().unwrap_or("")
        )));
    }
    if count(OperatorKind::Surface) == 0 || count(OperatorKind::Register) == 0 {
        return Err(err("operators: register and surface are required".into()));
    }
    let nodes: Vec<Node> = order.into_iter().map(|o| nodes[&o].clone()).collect();
    let params = stage_params(&nodes);
    for (n, c) in nodes.iter().filter(|n| n.kind == OperatorKind::Project).map(|n| (n, params.camera(word(n, "camera")))) {
        if c.trust_observations && (c.scope != OccluderScope::Scan || c.fusion != Fusion::Off) {
            return Err(err(format!(
                "operators.{}.trust_observations: needs scope = \"scan\" and fusion = \"off\" (the observations say what the point's own view sees, not the room's other views)",
                n.name
            )));
        }
    }
    let name = name.unwrap_or_else(|| path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default());
    Ok(Pipeline { name, params, nodes })
}

fn check_value(key: &str, domain: &Domain, v: &toml::Value) -> std::result::Result<Value, String> {
    let number = |v: &toml::Value| match v {
        toml::Value::Float(f) => Some(*f),
        toml::Value::Integer(i) => Some(*i as f64),
        _ => None,
    };
    let bad = || format!("{key} = {v}: expected {domain}");
    match domain {
        Domain::Range(lo, hi) => match number(v) {
            Some(x) if x.is_finite() && x >= *lo && x <= *hi => Ok(Value::Number(x)),
            Some(x) => Err(format!("{key} = {x} is out of range [{lo}, {hi}]")),
            None => Err(bad()),
        },
        Domain::Threshold(lo, hi) => match (number(v), v.as_str()) {
            (_, Some("off")) => Ok(Value::Off),
            (Some(x), _) if x.is_finite() && x >= *lo && x <= *hi => Ok(Value::Number(x)),
            (Some(x), _) => Err(format!("{key} = {x} is out of range [{lo}, {hi}]")),
            _ => Err(bad()),
        },
        Domain::Count(lo, hi) => match v {
            toml::Value::Integer(i) if i >= lo && i <= hi => Ok(Value::Integer(*i)),
            toml::Value::Integer(i) => Err(format!("{key} = {i} is out of range [{lo}, {hi}]")),
            _ => Err(bad()),
        },
        Domain::Switch => v.as_bool().map(Value::Bool).ok_or_else(bad),
        Domain::Words(words) => match v.as_str() {
            Some(s) if words.contains(&s) => Ok(Value::Word(s.into())),
            _ => Err(bad()),
        },
    }
}

fn value_of(n: &Node, name: &str) -> Value {
    n.values.iter().find(|(p, _, _)| p.name == name).map(|v| v.1.clone()).unwrap_or(Value::Off)
}

fn num(n: &Node, name: &str) -> f64 {
    match value_of(n, name) {
        Value::Number(x) => x,
        Value::Integer(i) => i as f64,
        _ => f64::NAN,
    }
}

fn opt(n: &Node, name: &str) -> Option<f64> {
    match value_of(n, name) {
        Value::Number(x) => Some(x),
        _ => None,
    }
}

/// A word parameter as its enum (validated against the same word list when parsed).
fn word<T: Word>(n: &Node, name: &str) -> T {
    match value_of(n, name) {
        Value::Word(w) => T::from_word(&w).unwrap_or_else(|| unreachable!("{}.{name} = {w} was validated against {:?}", n.name, T::NAMES)),
        other => unreachable!("{}.{name} = {other} is not a word parameter", n.name),
    }
}

fn flag(n: &Node, name: &str) -> bool {
    value_of(n, name) == Value::Bool(true)
}

/// The stage parameters of a validated plan.
fn stage_params(nodes: &[Node]) -> StageParams {
    let mut sp = StageParams {
        rgb: CameraParams { on: false, ..CameraParams::enabled() },
        tir: CameraParams { on: false, ..CameraParams::enabled() },
        elements: false,
        ..StageParams::default()
    };
    for n in nodes {
        match n.kind {
            OperatorKind::Register => {
                sp.register_head = word::<Head>(n, "head") == Head::SelfCalibrate;
                sp.register_icp = word::<Refine>(n, "refine") == Refine::Icp;
                sp.register_encoders = word::<Refine>(n, "refine") == Refine::Encoders;
            }
            OperatorKind::Project => {
                let vis = VisibilityParams {
                    occlusion: flag(n, "occlusion"),
                    occluders: word(n, "occluders"),
                    splat_scale: num(n, "splat_scale"),
                    max_splat_px: num(n, "max_splat_px"),
                    abs_tolerance_m: num(n, "abs_tolerance_m"),
                    rel_tolerance: num(n, "rel_tolerance"),
                    spacing_tolerance: num(n, "spacing_tolerance"),
                    gradient_tolerance: num(n, "gradient_tolerance"),
                    max_edge_spacings: num(n, "max_edge_spacings"),
                    silhouette_spacings: num(n, "silhouette_spacings"),
                    skirts: flag(n, "skirts"),
                    backface_sin: opt(n, "backface_sin"),
                    normal_tolerance: num(n, "normal_tolerance"),
                    surface_taps: true,
                };
                let camera = CameraParams {
                    on: true,
                    visibility: vis,
                    scope: word(n, "scope"),
                    sampling: word(n, "sampling"),
                    fusion: word(n, "fusion"),
                    trust_observations: flag(n, "trust_observations"),
                };
                if word::<CameraName>(n, "camera") == CameraName::Tir {
                    sp.tir = camera;
                } else {
                    sp.rgb = camera;
                }
            }
            OperatorKind::Elements => {
                sp.elements = true;
                sp.selection = SelectionParams {
                    hot_delta_k: opt(n, "hot_delta_k"),
                    cold_delta_k: opt(n, "cold_delta_k"),
                    room_delta_k: opt(n, "room_delta_k"),
                    hot_min_c: opt(n, "hot_min_c"),
                    cold_max_c: opt(n, "cold_max_c"),
                    neighbourhood_radius_m: num(n, "neighbourhood_radius_m"),
                    z_min_m: opt(n, "z_min_m"),
                    z_max_m: opt(n, "z_max_m"),
                };
                sp.clustering = ClusterParams { radius_m: num(n, "radius_m"), min_points: num(n, "min_points") as usize };
                sp.merge = MergeParams {
                    gap_m: opt(n, "gap_m"),
                    max_dt_k: num(n, "max_dt_k"),
                    absorb_m: opt(n, "absorb_m"),
                    small_points: sp.clustering.min_points,
                    line_gap_m: opt(n, "line_gap_m"),
                    unmeasured: flag(n, "unmeasured"),
                };
            }
            OperatorKind::Planck => {
                sp.thermal_edge_k = opt(n, "edge_k");
                sp.occluder_edge_k = opt(n, "occluder_k");
            }
            OperatorKind::ReadScans | OperatorKind::Surface | OperatorKind::WritePoints => {}
        }
    }
    sp
}

impl Pipeline {
    /// The plan as `thermoflow pipeline show` prints it: the graph, then every parameter of
    /// every operator with its value, default, range and doc.
    pub fn show(&self, source: &str) -> String {
        let mut s = format!("pipeline {} ({source})\n\ngraph (dataflow order):\n", self.name);
        for n in &self.nodes {
            let input = n.input.as_deref().map(|i| format!(" ← {i}")).unwrap_or_default();
            s += &format!("  {:<14} {:<13}{input}\n", n.name, n.kind.word());
        }
        s += "\noperators:\n";
        for n in &self.nodes {
            s += &format!("\n  [{}] op = \"{}\": {}\n", n.name, n.kind, doc_of(n.kind));
            for (p, v, set) in &n.values {
                let mark = if *set && *v != p.default && p.name != "camera" { format!("  (default {})", p.default) } else { String::new() };
                s += &format!("    {:<24} = {:<10}{mark}  {}; {}\n", p.name, v.to_string(), p.domain, p.doc);
            }
        }
        let p = &self.params;
        s += &format!(
            "\nruns: rgb columns {}, tir columns and temperatures {}, elements {}, room-level state {}\n",
            if p.rgb.on { "computed" } else { "null" },
            if p.tir.on { "computed" } else { "null" },
            if p.elements { "found" } else { "not computed" },
            if p.needs_room() { "yes (a room's scans held on one worker)" } else { "no (scans stream one by one)" }
        );
        s
    }
}

/// The pipeline reference page (`docs/pipelines.md`, printed by `thermoflow pipeline
/// reference`): the spec format, the default pipeline, and every operator kind with each
/// parameter's values, default and doc, all from the parameter table above.
pub fn reference_markdown() -> String {
    let mut s = String::from(
        "# Pipelines\n\n\
         <!-- Generated by `thermoflow pipeline reference` from the parameter table; do not edit. -->\n\n\
         A pipeline spec is a TOML file with a `name` and one `[operators.NAME]` table per\n\
         operator: `op` names its kind, `input` the operator whose records it takes, and every\n\
         other key is a parameter of that kind. Records are typed along the chain: scans\n\
         (`read_scans`) → registered (`register`) → surfaced (`surface`) → projected into one or\n\
         both cameras (`project`, once per camera) → thermal (`planck`, after the TIR\n\
         projection); `write_points` takes the last of them and `elements` needs thermal\n\
         records. A spec is checked before anything runs: an unknown operator, key or word, a\n\
         missing input, a type mismatch or a value out of range is one error naming the file and\n\
         the dotted key. `thermoflow pipeline show FILE` prints a spec's graph and every\n\
         parameter in force.\n\n",
    );
    s += "## The default pipeline (`trimodal-360`, built in)\n\n```toml\n";
    s += DEFAULT_SPEC.trim_end();
    s += "\n```\n\n## Operator kinds\n";
    for kind in OperatorKind::VALUES {
        s += &format!("\n### `{kind}`\n\n{}.\n", doc_of(*kind));
        let params = params_of(*kind);
        if params.is_empty() {
            s += "\nNo parameters.\n";
            continue;
        }
        s += "\n| parameter | values | default | what |\n|---|---|---|---|\n";
        for p in params {
            s += &format!(
                "| `{}` | {} | `{}` | {} |\n",
                p.name,
                p.domain.to_string().replace('|', "\\|"),
                p.default,
                p.doc.replace('|', "\\|")
            );
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec_dir() -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines")
    }

    #[test]
    fn every_shipped_spec_is_valid() {
        let mut n = 0;
        for e in std::fs::read_dir(spec_dir()).unwrap() {
            let path = e.unwrap().path();
            if path.extension().is_some_and(|x| x == "toml") {
                let p = read_pipeline(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                assert_eq!(p.name, path.file_stem().unwrap().to_string_lossy());
                assert!(p.show("x").contains("write_points"));
                n += 1;
            }
        }
        assert!(n >= 5);
    }

    #[test]
    fn docs_pipelines_md_is_the_generated_reference() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/pipelines.md");
        let stored = std::fs::read_to_string(&path).unwrap_or_default();
        assert!(
            stored == reference_markdown(),
            "{} is not the generated reference: run `cargo run -- pipeline reference > docs/pipelines.md`",
            path.display()
        );
    }

    #[test]
    fn default_spec_is_the_operators_defaults() {
        let p = Pipeline::default();
        let d = StageParams::default();
        assert_eq!(p.params, d);
        for n in &p.nodes {
            for (param, v, _) in &n.values {
                if param.name != "camera" {
                    assert_eq!(*v, param.default, "{}.{}", n.name, param.name);
                }
            }
        }
    }

    #[test]
    fn subsets_compute_only_their_columns() {
        let lt = read_pipeline(&spec_dir().join("lidar-thermal.toml")).unwrap();
        assert!(!lt.params.rgb.on && lt.params.tir.on && lt.params.elements);
        let rgb = read_pipeline(&spec_dir().join("rgb-only.toml")).unwrap();
        assert!(rgb.params.rgb.on && !rgb.params.tir.on && !rgb.params.elements);
        let lidar = read_pipeline(&spec_dir().join("lidar-only.toml")).unwrap();
        assert!(!lidar.params.rgb.on && !lidar.params.tir.on && !lidar.params.elements);
    }

    fn error_of(text: &str) -> String {
        parse(Path::new("p.toml"), text).unwrap_err().to_string()
    }

    #[test]
    fn errors_name_file_and_key() {
        let base = DEFAULT_SPEC;
        let cases = [
            (base.replace("rel_tolerance = 0.005", "rel_tolerance = 3.0"), "operators.rgb.rel_tolerance = 3 is out of range"),
            (base.replace("rel_tolerance = 0.005", "splat = 1.0"), "operators.rgb.splat: unknown parameter of project"),
            (base.replace("op = \"planck\"", "op = \"plank\""), "operators.temperature.op = \"plank\": unknown operator"),
            (base.replace("input = \"tir\"", "input = \"tirr\""), "= \"tirr\": no such operator"),
            (
                base.replace("op = \"planck\"\ninput = \"tir\"", "op = \"planck\"\ninput = \"rgb\""),
                "type mismatch: planck needs points projected into the TIR camera",
            ),
            (
                base.replace("sampling = \"nearest\"", "sampling = \"cubic\""),
                "operators.rgb.sampling = \"cubic\": expected \"nearest\" | \"bilinear\"",
            ),
            (base.replace("min_points = 50", "min_points = 0"), "operators.elements.min_points = 0 is out of range"),
            (
                base.replacen("fusion = \"off\"", "fusion = \"median\"\ntrust_observations = true", 1),
                "operators.rgb.trust_observations: needs scope = \"scan\" and fusion = \"off\"",
            ),
            (format!("{base}\n[visibility.rgb]\nscope = \"room\"\n"), "visibility: unknown key"),
        ];
        for (text, expect) in cases {
            let e = error_of(&text);
            assert!(e.contains("p.toml") && e.contains(expect), "{e}\n  expected: {expect}");
        }
    }
}
