//! `thermoflow export --format ifc`: the elements a run found, for BIM tools (IFC4, STEP
//! physical file, metres): a project, site, building and storey, one `IfcSpace` per room, and
//! each element as the entity of its class ([`classify`]: from its heat signature and shape,
//! against the room's floor and ceiling heights read off its points): `IfcLightFixture`,
//! `IfcSpaceHeater`, `IfcPipeSegment`, a cooling panel as an `IfcBuildingElementProxy` of
//! user-defined type "cooling panel", and an `IfcBuildingElementProxy` for what fits no
//! class. Each is placed at its centroid with its bounding box as an extruded rectangle and a
//! property set `Pset_ThermoflowElement`: kind, class, mean/min/max temperature, points,
//! scans, room, element number, thermoflow version, campaign. Each room's elements are in
//! that room's frame, its space at the origin.
use crate::error::{Error, Result};
use crate::output::read::{column, partitions, read_batches};
use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Float64Type, UInt32Type};
use std::fmt::Write as _;
use std::path::Path;
use thermoflow_operators::elements::{classify, ElementClass};

/// One row of an elements table.
pub(crate) struct Element {
    pub room: String,
    pub element: u32,
    pub kind: String,
    pub n_points: u32,
    pub n_scans: u32,
    pub centroid: [f64; 3],
    pub lo: [f64; 3],
    pub hi: [f64; 3],
    /// Mean, min, max °C.
    pub t: [f32; 3],
}

pub(crate) fn read_elements(out: &Path, rooms: &[String]) -> Result<(Vec<String>, Vec<Element>)> {
    let dir = out.join("elements");
    if !dir.is_dir() {
        return Err(Error::input(&dir, "no elements table here (did the run's pipeline recognise elements?)"));
    }
    let (mut names, mut rows) = (Vec::new(), Vec::new());
    for (room, rdir) in partitions(&dir, "room=")? {
        if !rooms.is_empty() && !rooms.contains(&room) {
            continue;
        }
        names.push(room.clone());
        let path = rdir.join("part-0.parquet");
        for b in read_batches(&path)? {
            let f64s = |n: &str| -> Result<Vec<f64>> {
                let c = column(&path, &b, n)?
                    .as_primitive_opt::<Float64Type>()
                    .ok_or_else(|| Error::input(&path, format!("column {n} is not float64")))?;
                Ok(c.values().to_vec())
            };
            let f32s = |n: &str| -> Result<Vec<f32>> {
                let c = column(&path, &b, n)?
                    .as_primitive_opt::<Float32Type>()
                    .ok_or_else(|| Error::input(&path, format!("column {n} is not float32")))?;
                Ok(c.values().to_vec())
            };
            let u32s = |n: &str| -> Result<Vec<u32>> {
                let c = column(&path, &b, n)?
                    .as_primitive_opt::<UInt32Type>()
                    .ok_or_else(|| Error::input(&path, format!("column {n} is not uint32")))?;
                Ok(c.values().to_vec())
            };
            let kind = column(&path, &b, "kind")?.as_string_opt::<i32>().ok_or_else(|| Error::input(&path, "column kind is not utf8"))?;
            let (element, n_points, n_scans) = (u32s("element")?, u32s("n_points")?, u32s("n_scans")?);
            let c = [f64s("cx")?, f64s("cy")?, f64s("cz")?];
            let lo = [f64s("x_min")?, f64s("y_min")?, f64s("z_min")?];
            let hi = [f64s("x_max")?, f64s("y_max")?, f64s("z_max")?];
            let t = [f32s("t_mean_c")?, f32s("t_min_c")?, f32s("t_max_c")?];
            for i in 0..b.num_rows() {
                rows.push(Element {
                    room: room.clone(),
                    element: element[i],
                    kind: kind.value(i).to_string(),
                    n_points: n_points[i],
                    n_scans: n_scans[i],
                    centroid: [c[0][i], c[1][i], c[2][i]],
                    lo: [lo[0][i], lo[1][i], lo[2][i]],
                    hi: [hi[0][i], hi[1][i], hi[2][i]],
                    t: [t[0][i], t[1][i], t[2][i]],
                });
            }
        }
    }
    for r in rooms {
        if !names.contains(r) {
            return Err(Error::input(&dir, format!("no room '{r}' in the elements table")));
        }
    }
    Ok((names, rows))
}

/// A room's floor and ceiling heights: the 1st and 99th percentiles of its points' z (a
/// percentile, so that a few points below the floor or through a ceiling opening do not move
/// them).
pub(crate) fn room_heights(out: &Path, room: &str) -> Result<(f64, f64)> {
    use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
    use parquet::arrow::ProjectionMask;
    let dir = out.join("points").join(format!("room={room}"));
    let mut z = Vec::new();
    for (_, sdir) in partitions(&dir, "scan=")? {
        let path = sdir.join("part-0.parquet");
        let bad = |e: parquet::errors::ParquetError| Error::input(&path, e);
        let b = ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(&path).map_err(|e| Error::input(&path, e))?).map_err(bad)?;
        let at = b.schema().index_of("z").map_err(|_| Error::input(&path, "missing column z"))?;
        let mask = ProjectionMask::roots(b.parquet_schema(), [at]);
        for batch in b.with_projection(mask).build().map_err(bad)? {
            let batch = batch.map_err(|e| Error::input(&path, e))?;
            let c = batch.column(0).as_primitive_opt::<Float64Type>().ok_or_else(|| Error::input(&path, "column z is not float64"))?;
            z.extend(c.values().iter().copied().filter(|v| v.is_finite()));
        }
    }
    heights(&mut z).ok_or_else(|| Error::input(&dir, "the room has no points to tell its floor and ceiling from"))
}

/// Floor and ceiling heights from a room's points' z (the 1st and 99th percentiles), None
/// without points.
pub(crate) fn heights(z: &mut [f64]) -> Option<(f64, f64)> {
    let n = z.len();
    if n == 0 {
        return None;
    }
    let lo = *z.select_nth_unstable_by(n / 100, f64::total_cmp).1;
    let hi = *z.select_nth_unstable_by(n - 1 - n / 100, f64::total_cmp).1;
    Some((lo, hi))
}

/// The IFC entity of a class: its name and `PredefinedType` (and the `ObjectType` that a
/// user-defined type needs).
fn entity(class: ElementClass) -> (&'static str, &'static str, Option<&'static str>) {
    match class {
        ElementClass::LightFixture => ("IFCLIGHTFIXTURE", ".NOTDEFINED.", None),
        ElementClass::SpaceHeater => ("IFCSPACEHEATER", ".NOTDEFINED.", None),
        ElementClass::PipeSegment => ("IFCPIPESEGMENT", ".NOTDEFINED.", None),
        ElementClass::CoolingPanel => ("IFCBUILDINGELEMENTPROXY", ".USERDEFINED.", Some("cooling panel")),
        ElementClass::Unclassified => ("IFCBUILDINGELEMENTPROXY", ".ELEMENT.", None),
    }
}

/// An IFC GlobalId: 128 bits in IFC's 22-character base-64, from a stable name.
fn guid(name: &str) -> String {
    const CHARS: &[u8; 64] = b"0123456789ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz_$";
    let v = twox_hash::XxHash3_128::oneshot(name.as_bytes());
    // The first character carries the top 2 bits, the other 21 six bits each.
    let mut out = String::with_capacity(22);
    out.push(CHARS[(v >> 126) as usize] as char);
    for k in 1..22 {
        out.push(CHARS[((v >> (126 - 6 * k)) & 0x3f) as usize] as char);
    }
    out
}

/// STEP text for a string (apostrophes doubled, non-ASCII as IFC's \X2\ escapes).
fn text(s: &str) -> String {
    let mut out = String::from("'");
    for c in s.chars() {
        match c {
            '\'' => out.push_str("''"),
            '\\' => out.push_str("\\\\"),
            c if c.is_ascii() && !c.is_ascii_control() => out.push(c),
            c => {
                let mut buf = [0u16; 2];
                out.push_str("\\X2\\");
                for u in c.encode_utf16(&mut buf) {
                    let _ = write!(out, "{u:04X}");
                }
                out.push_str("\\X0\\");
            }
        }
    }
    out.push('\'');
    out
}

fn real(v: f64) -> String {
    let s = format!("{v:?}");
    if s.contains('.') || s.contains('e') || s.contains("inf") || s.contains("NaN") {
        s
    } else {
        s + "."
    }
}

/// The entities of a STEP file, numbered as added.
#[derive(Default)]
struct Step {
    lines: Vec<String>,
}

impl Step {
    fn add(&mut self, entity: String) -> String {
        self.lines.push(entity);
        format!("#{}", self.lines.len())
    }
}

/// What the IFC export wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ExportedIfc {
    /// The file.
    pub file: String,
    /// Elements written.
    pub elements: usize,
    /// Spaces (rooms) written.
    pub spaces: usize,
    /// Elements per class.
    pub classes: std::collections::BTreeMap<&'static str, usize>,
}

/// Writes the elements of run output `out` (rooms `rooms`, all when empty) to `file`.
pub fn export_ifc(out: &Path, file: &Path, rooms: &[String], campaign: &str) -> Result<ExportedIfc> {
    let (names, elements) = read_elements(out, rooms)?;
    let mut s = Step::default();
    let origin = s.add("IFCCARTESIANPOINT((0.,0.,0.))".into());
    let z = s.add("IFCDIRECTION((0.,0.,1.))".into());
    let x = s.add("IFCDIRECTION((1.,0.,0.))".into());
    let axis = s.add(format!("IFCAXIS2PLACEMENT3D({origin},{z},{x})"));
    let context = s.add(format!("IFCGEOMETRICREPRESENTATIONCONTEXT($,'Model',3,1.E-05,{axis},$)"));
    let body = s.add(format!("IFCGEOMETRICREPRESENTATIONSUBCONTEXT('Body','Model',*,*,*,*,{context},$,.MODEL_VIEW.,$)"));
    let metre = s.add("IFCSIUNIT(*,.LENGTHUNIT.,$,.METRE.)".into());
    let celsius = s.add("IFCSIUNIT(*,.THERMODYNAMICTEMPERATUREUNIT.,$,.DEGREE_CELSIUS.)".into());
    let units = s.add(format!("IFCUNITASSIGNMENT(({metre},{celsius}))"));
    let project = s.add(format!("IFCPROJECT({},$,{},$,$,$,$,({context}),{units})", text(&guid("project")), text(campaign)));
    let place = |s: &mut Step, parent: Option<&str>, at: [f64; 3]| {
        let p = s.add(format!("IFCCARTESIANPOINT(({},{},{}))", real(at[0]), real(at[1]), real(at[2])));
        let a = s.add(format!("IFCAXIS2PLACEMENT3D({p},{z},{x})"));
        s.add(format!("IFCLOCALPLACEMENT({},{a})", parent.unwrap_or("$")))
    };
    let site_place = place(&mut s, None, [0.0; 3]);
    let site = s.add(format!("IFCSITE({},$,'Site',$,$,{site_place},$,$,.ELEMENT.,$,$,$,$,$)", text(&guid("site"))));
    let building_place = place(&mut s, Some(&site_place), [0.0; 3]);
    let building = s.add(format!("IFCBUILDING({},$,'Building',$,$,{building_place},$,$,.ELEMENT.,$,$,$)", text(&guid("building"))));
    let storey_place = place(&mut s, Some(&building_place), [0.0; 3]);
    let storey = s.add(format!("IFCBUILDINGSTOREY({},$,'Storey',$,$,{storey_place},$,$,.ELEMENT.,0.)", text(&guid("storey"))));
    s.add(format!("IFCRELAGGREGATES({},$,$,$,{project},({site}))", text(&guid("project-site"))));
    s.add(format!("IFCRELAGGREGATES({},$,$,$,{site},({building}))", text(&guid("site-building"))));
    s.add(format!("IFCRELAGGREGATES({},$,$,$,{building},({storey}))", text(&guid("building-storey"))));
    let mut spaces = Vec::new();
    for room in &names {
        let sp = place(&mut s, Some(&storey_place), [0.0; 3]);
        let space =
            s.add(format!("IFCSPACE({},$,{},$,$,{sp},$,$,.ELEMENT.,.INTERNAL.,$)", text(&guid(&format!("space {room}"))), text(room)));
        spaces.push((room.clone(), space, sp));
    }
    if !spaces.is_empty() {
        let list: Vec<&str> = spaces.iter().map(|(_, id, _)| id.as_str()).collect();
        s.add(format!("IFCRELAGGREGATES({},$,$,$,{storey},({}))", text(&guid("storey-spaces")), list.join(",")));
    }
    let version = env!("CARGO_PKG_VERSION");
    let mut classes = std::collections::BTreeMap::new();
    for (room, space, space_place) in &spaces {
        let mut contained = Vec::new();
        let (floor, ceiling) = if elements.iter().any(|e| &e.room == room) { room_heights(out, room)? } else { (0.0, 0.0) };
        for e in elements.iter().filter(|e| &e.room == room) {
            let class = classify(e.kind == "hot", e.lo, e.hi, e.centroid, floor, ceiling);
            *classes.entry(class.name()).or_insert(0usize) += 1;
            let (ifc_entity, predefined, user_type) = entity(class);
            let name = format!("{room} {} element {}", e.kind, e.element);
            let ep = place(&mut s, Some(space_place), e.centroid);
            // The box, extruded upwards from its bottom face, centred on the centroid.
            let size: Vec<f64> = (0..3).map(|k| (e.hi[k] - e.lo[k]).max(0.01)).collect();
            let centre = [(e.lo[0] + e.hi[0]) / 2.0 - e.centroid[0], (e.lo[1] + e.hi[1]) / 2.0 - e.centroid[1]];
            let p2 = s.add(format!("IFCCARTESIANPOINT(({},{}))", real(centre[0]), real(centre[1])));
            let a2 = s.add(format!("IFCAXIS2PLACEMENT2D({p2},$)"));
            let profile = s.add(format!("IFCRECTANGLEPROFILEDEF(.AREA.,$,{a2},{},{})", real(size[0]), real(size[1])));
            let bottom = s.add(format!("IFCCARTESIANPOINT((0.,0.,{}))", real(e.lo[2].min(e.hi[2]) - e.centroid[2])));
            let solid_at = s.add(format!("IFCAXIS2PLACEMENT3D({bottom},{z},{x})"));
            let solid = s.add(format!("IFCEXTRUDEDAREASOLID({profile},{solid_at},{z},{})", real(size[2])));
            let rep = s.add(format!("IFCSHAPEREPRESENTATION({body},'Body','SweptSolid',({solid}))"));
            let shape = s.add(format!("IFCPRODUCTDEFINITIONSHAPE($,$,({rep}))"));
            let object_type = user_type.map(str::to_string).unwrap_or_else(|| format!("{} element", e.kind));
            let proxy = s.add(format!(
                "{ifc_entity}({},$,{},{},{},{ep},{shape},$,{predefined})",
                text(&guid(&format!("element {room} {}", e.element))),
                text(&name),
                text(&format!("found by its heat signature ({}) and shape ({}) in the thermal point cloud", e.kind, class.name())),
                text(&object_type)
            ));
            let prop = |s: &mut Step, n: &str, v: String| s.add(format!("IFCPROPERTYSINGLEVALUE({},$,{v},$)", text(n)));
            let props = [
                prop(&mut s, "Kind", format!("IFCLABEL({})", text(&e.kind))),
                prop(&mut s, "Class", format!("IFCLABEL({})", text(class.name()))),
                prop(&mut s, "MeanTemperature", format!("IFCTHERMODYNAMICTEMPERATUREMEASURE({})", real(e.t[0] as f64))),
                prop(&mut s, "MinTemperature", format!("IFCTHERMODYNAMICTEMPERATUREMEASURE({})", real(e.t[1] as f64))),
                prop(&mut s, "MaxTemperature", format!("IFCTHERMODYNAMICTEMPERATUREMEASURE({})", real(e.t[2] as f64))),
                prop(&mut s, "Points", format!("IFCINTEGER({})", e.n_points)),
                prop(&mut s, "Scans", format!("IFCINTEGER({})", e.n_scans)),
                prop(&mut s, "Room", format!("IFCLABEL({})", text(room))),
                prop(&mut s, "Element", format!("IFCINTEGER({})", e.element)),
                prop(&mut s, "ThermoflowVersion", format!("IFCLABEL({})", text(version))),
                prop(&mut s, "Campaign", format!("IFCLABEL({})", text(campaign))),
            ];
            let pset = s.add(format!(
                "IFCPROPERTYSET({},$,'Pset_ThermoflowElement',$,({}))",
                text(&guid(&format!("pset {room} {}", e.element))),
                props.join(",")
            ));
            s.add(format!("IFCRELDEFINESBYPROPERTIES({},$,$,$,({proxy}),{pset})", text(&guid(&format!("rel pset {room} {}", e.element)))));
            contained.push(proxy);
        }
        if !contained.is_empty() {
            s.add(format!(
                "IFCRELCONTAINEDINSPATIALSTRUCTURE({},$,$,$,({}),{space})",
                text(&guid(&format!("contained {room}"))),
                contained.join(",")
            ));
        }
    }
    let mut doc = String::from("ISO-10303-21;\nHEADER;\n");
    doc += "FILE_DESCRIPTION(('ViewDefinition [ReferenceView]'),'2;1');\n";
    let _ = writeln!(
        doc,
        "FILE_NAME({},'',(''),(''),{},{},'');",
        text(&file.display().to_string()),
        text(&format!("thermoflow {version}")),
        text("thermoflow")
    );
    doc += "FILE_SCHEMA(('IFC4'));\nENDSEC;\nDATA;\n";
    for (k, l) in s.lines.iter().enumerate() {
        let _ = writeln!(doc, "#{}={l};", k + 1);
    }
    doc += "ENDSEC;\nEND-ISO-10303-21;\n";
    crate::output::sink::write_bytes(file, doc.as_bytes())?;
    Ok(ExportedIfc { file: file.display().to_string(), elements: elements.len(), spaces: spaces.len(), classes })
}
