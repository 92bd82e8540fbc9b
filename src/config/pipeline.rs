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
use crate::config::params::{OccluderScope, Sampling, StageParams};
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

/// The operator kinds.
pub const KINDS: [&str; 7] = ["read_scans", "register", "surface", "project", "planck", "elements", "write_points"];

fn p(name: &'static str, domain: Domain, default: Value, doc: &'static str) -> Param {
    Param { name, domain, default, doc }
}

fn threshold(v: Option<f64>) -> Value {
    v.map_or(Value::Off, Value::Number)
}

/// The parameters of an operator kind (for `project`, of either camera).
pub fn params_of(kind: &str) -> Vec<Param> {
    use Domain::*;
    use Value::*;
    match kind {
        "register" => vec![
            p(
                "head",
                Words(&["design", "self-calibrate"]),
                Word("design".into()),
                "the head's axes: calibration.toml's, or self-calibrated per room from its scans' overlaps (calibration.toml untouched)",
            ),
            p(
                "refine",
                Words(&["none", "icp"]),
                Word("none".into()),
                "per-scan poses: the head's, or refined per room by multi-view point-to-plane ICP from them (for angle encoder errors)",
            ),
        ],
        "project" => {
            let d = VisibilityParams::default();
            vec![
                p("camera", Words(&["rgb", "tir"]), Word("rgb".into()), "which camera of calibration.toml"),
                p("occlusion", Switch, Bool(d.occlusion), "test occlusion (false: every point inside the image is visible)"),
                p("scope", Words(&["scan", "room"]), Word("scan".into()), "occluders: the scan's own points, or every registered scan of the room (holds a room's scans on one worker)"),
                p("occluders", Words(&["mesh", "splat"]), Word("mesh".into()), "occluding surface: the scan triangulated in the LiDAR's angular domain, or discs around points"),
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
                p("sampling", Words(&["nearest", "bilinear"]), Word("nearest".into()), "pixel (floor(u + 0.5), floor(v + 0.5)), or bilinear over the neighbours on the point's own surface"),
                p("fusion", Words(&["off", "best", "median"]), Word("off".into()), "take the sample from another scan's camera of the room: most head-on view, or median sample (holds a room on one worker)"),
            ]
        }
        "elements" => {
            let (s, c, m) = (SelectionParams::default(), ClusterParams::default(), MergeParams::default());
            vec![
                p("hot_delta_k", Threshold(0.01, 1000.0), threshold(s.hot_delta_k), "hot when T − median of the neighbourhood ≥ this (K)"),
                p("cold_delta_k", Threshold(0.01, 1000.0), threshold(s.cold_delta_k), "cold when median − T ≥ this (K)"),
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
                    "select only above this height of the room frame (the seed's ceiling slice)",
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
            ]
        }
        _ => Vec::new(),
    }
}

/// Docs of the operator kinds.
pub fn doc_of(kind: &str) -> &'static str {
    match kind {
        "read_scans" => "reads and decodes each scan: pose.toml, the LiDAR file and the images the pipeline uses",
        "register" => "rig kinematics (DESIGN §3) and the room's station transform: LiDAR → room frame",
        "surface" => "the LiDAR's angular point spacing and the scan's surface mesh (occluders)",
        "project" => "projection into a camera with the occlusion test; colour or raw count sampled at visible points",
        "planck" => "raw counts → object temperature (two-path or single-path, DESIGN §5), per-point emissivity",
        "elements" => "hot/cold selection and Euclidean clusters of each room: the elements tables",
        "write_points" => "the points table, one Parquet partition per scan",
        _ => "",
    }
}

/// One operator of a validated plan.
#[derive(Debug, Clone, PartialEq)]
pub struct Node {
    /// Its name in the spec.
    pub name: String,
    /// Its kind.
    pub kind: String,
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
        let kind = match t.get("op") {
            Some(toml::Value::String(s)) if KINDS.contains(&s.as_str()) => s.clone(),
            Some(toml::Value::String(s)) => return Err(err(format!("{key}.op = \"{s}\": unknown operator (one of {})", KINDS.join(", ")))),
            Some(_) => return Err(err(format!("{key}.op: expected a string"))),
            None => return Err(err(format!("{key}.op: missing (one of {})", KINDS.join(", ")))),
        };
        let input = match t.get("input") {
            None => None,
            Some(toml::Value::String(s)) => Some(s.clone()),
            Some(_) => return Err(err(format!("{key}.input: expected the name of an operator"))),
        };
        let params = params_of(&kind);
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
        if kind == "project" && !t.contains_key("camera") {
            return Err(err(format!("{key}.camera: missing (\"rgb\" or \"tir\")")));
        }
        nodes.insert(oname.clone(), Node { name: oname, kind, input, values });
    }
    // The graph: inputs exist, sources have none, the types line up.
    for n in nodes.values() {
        let key = format!("operators.{}.input", n.name);
        match (&n.input, n.kind == "read_scans") {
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
                if up.kind == "write_points" || up.kind == "elements" {
                    return Err(err(format!("{key} = \"{i}\": {} is a sink; its output cannot be read", up.kind)));
                }
            }
        }
    }
    let sources: Vec<&Node> = nodes.values().filter(|n| n.kind == "read_scans").collect();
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
            let out = match n.kind.as_str() {
                "register" if up.stage == 0 => Record { stage: 1, ..up },
                "register" => return Err(mismatch("scans (read_scans)")),
                "surface" if up.stage == 1 => Record { stage: 2, ..up },
                "surface" => return Err(mismatch("registered scans (register)")),
                "project" => {
                    let camera = value_of(n, "camera");
                    let tir = camera == Value::Word("tir".into());
                    if !(2..=3).contains(&up.stage) {
                        return Err(mismatch("surfaced scans (surface) or points projected into the other camera"));
                    }
                    if (tir && up.tir) || (!tir && up.rgb) {
                        return Err(err(format!("operators.{}.camera: {camera} is projected twice", n.name)));
                    }
                    Record { stage: 3, rgb: up.rgb || !tir, tir: up.tir || tir }
                }
                "planck" if up.stage == 3 && up.tir => Record { stage: 4, ..up },
                "planck" => return Err(mismatch("points projected into the TIR camera (project with camera = \"tir\")")),
                "elements" if up.stage == 4 => up,
                "elements" => return Err(mismatch("thermal points (planck)")),
                "write_points" if up.stage >= 1 => up,
                "write_points" => return Err(mismatch("registered scans or later")),
                _ => unreachable!("kinds are checked"),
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
    let count = |kind: &str| nodes.values().filter(|n| n.kind == kind).count();
    for (kind, most) in [("register", 1), ("surface", 1), ("planck", 1), ("elements", 1), ("write_points", 1)] {
        if count(kind) > most {
            return Err(err(format!("operators: more than one {kind} operator")));
        }
    }
    let writer = nodes
        .values()
        .find(|n| n.kind == "write_points")
        .ok_or_else(|| err("operators: no write_points operator (the points table is every pipeline's output)".into()))?;
    // The table holds every column computed: write_points reads the end of the point chain.
    let last = order
        .iter()
        .filter(|o| matches!(nodes[*o].kind.as_str(), "register" | "surface" | "project" | "planck"))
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
    if count("surface") == 0 || count("register") == 0 {
        return Err(err("operators: register and surface are required".into()));
    }
    let nodes: Vec<Node> = order.into_iter().map(|o| nodes[&o].clone()).collect();
    let params = stage_params(&nodes);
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

fn word(n: &Node, name: &str) -> String {
    match value_of(n, name) {
        Value::Word(w) => w,
        _ => String::new(),
    }
}

fn flag(n: &Node, name: &str) -> bool {
    value_of(n, name) == Value::Bool(true)
}

/// The stage parameters of a validated plan.
fn stage_params(nodes: &[Node]) -> StageParams {
    let mut sp = StageParams { rgb: false, tir: false, elements: false, ..StageParams::default() };
    for n in nodes {
        match n.kind.as_str() {
            "register" => {
                sp.register_head = word(n, "head") == "self-calibrate";
                sp.register_icp = word(n, "refine") == "icp";
            }
            "project" => {
                let vis = VisibilityParams {
                    occlusion: flag(n, "occlusion"),
                    occluders: if word(n, "occluders") == "splat" { Occluders::Splat } else { Occluders::Mesh },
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
                let scope = if word(n, "scope") == "room" { OccluderScope::Room } else { OccluderScope::Scan };
                let sampling = if word(n, "sampling") == "bilinear" { Sampling::Bilinear } else { Sampling::Nearest };
                let fusion = match word(n, "fusion").as_str() {
                    "best" => Fusion::Best,
                    "median" => Fusion::Median,
                    _ => Fusion::Off,
                };
                if word(n, "camera") == "tir" {
                    (sp.tir, sp.tir_visibility, sp.tir_scope, sp.tir_sampling, sp.tir_fusion) = (true, vis, scope, sampling, fusion);
                } else {
                    (sp.rgb, sp.rgb_visibility, sp.rgb_scope, sp.rgb_sampling, sp.rgb_fusion) = (true, vis, scope, sampling, fusion);
                }
            }
            "elements" => {
                sp.elements = true;
                sp.selection = SelectionParams {
                    hot_delta_k: opt(n, "hot_delta_k"),
                    cold_delta_k: opt(n, "cold_delta_k"),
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
                };
            }
            _ => {}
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
            s += &format!("  {:<14} {:<13}{input}\n", n.name, n.kind);
        }
        s += "\noperators:\n";
        for n in &self.nodes {
            s += &format!("\n  [{}] op = \"{}\": {}\n", n.name, n.kind, doc_of(&n.kind));
            for (p, v, set) in &n.values {
                let mark = if *set && *v != p.default && p.name != "camera" { format!("  (default {})", p.default) } else { String::new() };
                s += &format!("    {:<24} = {:<10}{mark}  {}; {}\n", p.name, v.to_string(), p.domain, p.doc);
            }
        }
        let p = &self.params;
        s += &format!(
            "\nruns: rgb columns {}, tir columns and temperatures {}, elements {}, room-level state {}\n",
            if p.rgb { "computed" } else { "null" },
            if p.tir { "computed" } else { "null" },
            if p.elements { "found" } else { "not computed" },
            if p.needs_room() { "yes (a room's scans held on one worker)" } else { "no (scans stream one by one)" }
        );
        s
    }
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
        assert!(!lt.params.rgb && lt.params.tir && lt.params.elements);
        let rgb = read_pipeline(&spec_dir().join("rgb-only.toml")).unwrap();
        assert!(rgb.params.rgb && !rgb.params.tir && !rgb.params.elements);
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
            (format!("{base}\n[visibility.rgb]\nscope = \"room\"\n"), "visibility: unknown key"),
        ];
        for (text, expect) in cases {
            let e = error_of(&text);
            assert!(e.contains("p.toml") && e.contains(expect), "{e}\n  expected: {expect}");
        }
    }
}
