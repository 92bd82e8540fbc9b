//! `thermoflow export`: a run's points as one file for the programs people look at clouds
//! with: binary PLY (CloudCompare, MeshLab, Open3D, plyfile), LAS 1.4 or LAZ (PDAL, QGIS,
//! laspy, ReCap) and E57 (scanner software, libE57Format), every attribute as a named
//! property, a described extra-bytes field or an E57 extension field.
//!
//! Points are streamed a scan partition at a time (memory: one partition), first counted (the
//! formats' headers need the count), then written aside and renamed into place whole.
//! Coordinates are those of the points table: each room's own frame (see the tables docs);
//! pass `--room` to export one frame. A value the table holds as null is written as the
//! format's documented stand-in (below), never dropped silently.
use crate::error::{Error, Result};
use crate::output::read::{column, partitions, read_batches};
use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Float64Type, Int32Type, UInt16Type, UInt8Type};
use arrow_array::{Array, BooleanArray, RecordBatch};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The file formats `export` writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// Binary little-endian PLY with named properties.
    Ply,
    /// LAS 1.4, point format 7 (RGB), the thermal attributes as extra bytes.
    Las,
    /// The same, LAZ-compressed.
    Laz,
    /// E57: one point cloud per scan, in its scanner's frame with its pose; the thermal
    /// attributes as fields of the `thermoflow` extension.
    E57,
    /// IFC4: the elements, not the points (see [`crate::tools::ifc`]).
    Ifc,
}

impl std::str::FromStr for Format {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "ply" => Ok(Format::Ply),
            "las" => Ok(Format::Las),
            "laz" => Ok(Format::Laz),
            "e57" => Ok(Format::E57),
            "ifc" => Ok(Format::Ifc),
            _ => Err(format!("'{s}' is not a format this build writes (ply, las, laz, e57, ifc)")),
        }
    }
}

/// What to export.
#[derive(Debug, Clone, Default)]
pub struct Selection {
    /// Only these rooms (all when empty).
    pub rooms: Vec<String>,
    /// Only these scans (all when empty).
    pub scans: Vec<String>,
    /// Only the points the thermal camera sees (`tir_visible`).
    pub tir_visible_only: bool,
    /// PLY: name the attributes CloudCompare has no name of its own for `scalar_NAME`, its
    /// convention, which it loads as scalar fields without asking (shown as NAME).
    pub cloudcompare_names: bool,
}

/// The PLY property names CloudCompare knows by itself (position, colour, intensity).
const PLY_STANDARD: [&str; 7] = ["x", "y", "z", "red", "green", "blue", "intensity"];

/// What an export wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Exported {
    /// The file.
    pub file: String,
    /// Points written.
    pub points: u64,
    /// Scan partitions read.
    pub scans: usize,
}

/// The PLY properties, in file order: name, PLY type.
pub const PLY_PROPERTIES: [(&str, &str); 14] = [
    ("x", "double"),
    ("y", "double"),
    ("z", "double"),
    ("red", "uchar"),
    ("green", "uchar"),
    ("blue", "uchar"),
    ("temperature_c", "float"),
    ("tir_raw", "ushort"),
    ("emissivity", "float"),
    ("rgb_visible", "uchar"),
    ("tir_visible", "uchar"),
    ("intensity", "float"),
    ("label", "int"),
    ("range_m", "float"),
];

/// One scan's columns, nulls resolved to the export's stand-ins.
struct Columns {
    xyz: Vec<[f64; 3]>,
    rgb: Vec<[u8; 3]>,
    temperature_c: Vec<f32>,
    tir_raw: Vec<u16>,
    emissivity: Vec<f32>,
    rgb_visible: Vec<bool>,
    tir_visible: Vec<bool>,
    intensity: Vec<f32>,
    label: Vec<i32>,
    range_m: Vec<f32>,
}

fn columns(path: &Path, b: &RecordBatch, keep: &BooleanArray) -> Result<Columns> {
    let get = |name: &str| column(path, b, name);
    let f64s = |name: &str| -> Result<Vec<f64>> {
        let c = get(name)?.as_primitive_opt::<Float64Type>().ok_or_else(|| Error::input(path, format!("column {name} is not float64")))?;
        Ok(c.iter().zip(keep.values().iter()).filter(|(_, k)| *k).map(|(v, _)| v.unwrap_or(f64::NAN)).collect())
    };
    let f32s = |name: &str, null: f32| -> Result<Vec<f32>> {
        let c = get(name)?.as_primitive_opt::<Float32Type>().ok_or_else(|| Error::input(path, format!("column {name} is not float32")))?;
        Ok(c.iter().zip(keep.values().iter()).filter(|(_, k)| *k).map(|(v, _)| v.unwrap_or(null)).collect())
    };
    let u8s = |name: &str| -> Result<Vec<u8>> {
        let c = get(name)?.as_primitive_opt::<UInt8Type>().ok_or_else(|| Error::input(path, format!("column {name} is not uint8")))?;
        Ok(c.iter().zip(keep.values().iter()).filter(|(_, k)| *k).map(|(v, _)| v.unwrap_or(0)).collect())
    };
    let bools = |name: &str| -> Result<Vec<bool>> {
        let c = get(name)?.as_boolean_opt().ok_or_else(|| Error::input(path, format!("column {name} is not boolean")))?;
        Ok(c.iter().zip(keep.values().iter()).filter(|(_, k)| *k).map(|(v, _)| v.unwrap_or(false)).collect())
    };
    let (x, y, z) = (f64s("x")?, f64s("y")?, f64s("z")?);
    let (r, g, bl) = (u8s("r")?, u8s("g")?, u8s("b")?);
    let raw = get("tir_raw")?.as_primitive_opt::<UInt16Type>().ok_or_else(|| Error::input(path, "column tir_raw is not uint16"))?;
    let label = get("label")?.as_primitive_opt::<Int32Type>().ok_or_else(|| Error::input(path, "column label is not int32"))?;
    Ok(Columns {
        xyz: x.iter().zip(&y).zip(&z).map(|((x, y), z)| [*x, *y, *z]).collect(),
        rgb: r.iter().zip(&g).zip(&bl).map(|((r, g), b)| [*r, *g, *b]).collect(),
        temperature_c: f32s("temperature_c", f32::NAN)?,
        tir_raw: raw.iter().zip(keep.values().iter()).filter(|(_, k)| *k).map(|(v, _)| v.unwrap_or(0)).collect(),
        emissivity: f32s("emissivity", f32::NAN)?,
        rgb_visible: bools("rgb_visible")?,
        tir_visible: bools("tir_visible")?,
        intensity: f32s("intensity", f32::NAN)?,
        label: label.iter().zip(keep.values().iter()).filter(|(_, k)| *k).map(|(v, _)| v.unwrap_or(-1)).collect(),
        range_m: f32s("range_m", f32::NAN)?,
    })
}

/// The rows of a batch that the selection keeps.
fn kept_rows(path: &Path, b: &RecordBatch, sel: &Selection) -> Result<BooleanArray> {
    if !sel.tir_visible_only {
        return Ok(BooleanArray::from(vec![true; b.num_rows()]));
    }
    let v = column(path, b, "tir_visible")?.as_boolean_opt().ok_or_else(|| Error::input(path, "column tir_visible is not boolean"))?;
    Ok(BooleanArray::from((0..b.num_rows()).map(|i| v.is_valid(i) && v.value(i)).collect::<Vec<bool>>()))
}

/// How many rows of a partition the selection keeps: the footer's count, or with
/// `tir_visible_only` the true values of that one column.
fn count_kept(path: &Path, sel: &Selection) -> Result<u64> {
    use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
    use parquet::arrow::ProjectionMask;
    let bad = |e: parquet::errors::ParquetError| Error::input(path, e);
    let builder = ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(path).map_err(|e| Error::input(path, e))?).map_err(bad)?;
    if !sel.tir_visible_only {
        return Ok(builder.metadata().file_metadata().num_rows().max(0) as u64);
    }
    let at = builder.schema().index_of("tir_visible").map_err(|_| Error::input(path, "missing column tir_visible"))?;
    let mask = ProjectionMask::roots(builder.parquet_schema(), [at]);
    let mut n = 0;
    for b in builder.with_projection(mask).build().map_err(bad)? {
        let b = b.map_err(|e| Error::input(path, e))?;
        n += kept_rows(path, &b, sel)?.true_count() as u64;
    }
    Ok(n)
}

/// The scan partitions of `out` the selection names, in room and scan order.
fn selected(out: &Path, sel: &Selection) -> Result<Vec<(String, String, PathBuf)>> {
    let points = out.join("points");
    if !points.is_dir() {
        return Err(Error::input(&points, "no points table here (is this the output directory of a run?)"));
    }
    let mut files = Vec::new();
    for (room, rdir) in partitions(&points, "room=")? {
        if !sel.rooms.is_empty() && !sel.rooms.contains(&room) {
            continue;
        }
        for (scan, sdir) in partitions(&rdir, "scan=")? {
            if sel.scans.is_empty() || sel.scans.contains(&scan) {
                files.push((room.clone(), scan, sdir.join("part-0.parquet")));
            }
        }
    }
    for r in &sel.rooms {
        if !files.iter().any(|(room, _, _)| room == r) {
            return Err(Error::input(&points, format!("no room '{r}' in the points table")));
        }
    }
    for s in &sel.scans {
        if !files.iter().any(|(_, scan, _)| scan == s) {
            return Err(Error::input(&points, format!("no scan '{s}' in the points table (of the rooms selected)")));
        }
    }
    Ok(files)
}

/// Writes the selected points of run output `out` to `file` in `format`; `progress` gets
/// (scans done, scans) as partitions are written.
pub fn export(out: &Path, format: Format, file: &Path, sel: &Selection, progress: &dyn Fn(usize, usize)) -> Result<Exported> {
    if format == Format::Ifc {
        return Err(Error::Internal("the IFC export writes elements: tools::ifc::export_ifc".into()));
    }
    let parts = selected(out, sel)?;
    // Pass 1: how many points (PLY's header needs the count), from the footers, or from the
    // `tir_visible` column alone.
    let mut n = 0u64;
    for (_, _, path) in &parts {
        n += count_kept(path, sel)?;
    }
    match format {
        Format::Ply => crate::output::sink::write_atomic(file, |w| write_ply(w, file, &parts, sel, n, progress))?,
        Format::Ifc => unreachable!("returned above"),
        Format::Las | Format::Laz | Format::E57 => {
            // The LAS and E57 writers own their file (they seek back to headers at the end):
            // written aside and renamed here as the sink does.
            let tmp = crate::output::sink::temp_path(file);
            let written = if format == Format::E57 {
                write_e57(&tmp, out, file, &parts, sel, progress)
            } else {
                write_las(&tmp, file, &parts, sel, format == Format::Laz, progress)
            }
            .and_then(|()| std::fs::rename(&tmp, file).map_err(|e| Error::output(file, e)));
            if written.is_err() {
                let _ = std::fs::remove_file(&tmp);
            }
            written?
        }
    }
    Ok(Exported { file: file.display().to_string(), points: n, scans: parts.len() })
}

fn write_ply(
    w: &mut impl Write,
    file: &Path,
    parts: &[(String, String, PathBuf)],
    sel: &Selection,
    n: u64,
    progress: &dyn Fn(usize, usize),
) -> Result<()> {
    let e = |e: std::io::Error| Error::output(file, e);
    let mut header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment thermoflow {} export: {} scans; coordinates in each room's frame (metres)\n\
         comment nulls: temperature_c, emissivity, intensity, range_m NaN; tir_raw 0; red green blue 0; label -1\n\
         element vertex {n}\n",
        env!("CARGO_PKG_VERSION"),
        parts.len()
    );
    for (name, ty) in PLY_PROPERTIES {
        let prefix = if sel.cloudcompare_names && !PLY_STANDARD.contains(&name) { "scalar_" } else { "" };
        header += &format!("property {ty} {prefix}{name}\n");
    }
    header += "end_header\n";
    w.write_all(header.as_bytes()).map_err(&e)?;
    let mut row = Vec::with_capacity(64);
    for (k, (_, _, path)) in parts.iter().enumerate() {
        for b in read_batches(path)? {
            let keep = kept_rows(path, &b, sel)?;
            let c = columns(path, &b, &keep)?;
            for i in 0..c.xyz.len() {
                row.clear();
                for v in c.xyz[i] {
                    row.extend_from_slice(&v.to_le_bytes());
                }
                row.extend_from_slice(&c.rgb[i]);
                row.extend_from_slice(&c.temperature_c[i].to_le_bytes());
                row.extend_from_slice(&c.tir_raw[i].to_le_bytes());
                row.extend_from_slice(&c.emissivity[i].to_le_bytes());
                row.push(u8::from(c.rgb_visible[i]));
                row.push(u8::from(c.tir_visible[i]));
                row.extend_from_slice(&c.intensity[i].to_le_bytes());
                row.extend_from_slice(&c.label[i].to_le_bytes());
                row.extend_from_slice(&c.range_m[i].to_le_bytes());
                w.write_all(&row).map_err(&e)?;
            }
        }
        progress(k + 1, parts.len());
    }
    Ok(())
}

/// The extra-bytes fields of the LAS export: name, LAS data type (3 ushort, 4 short, 6 long,
/// 9 float), size, description.
pub const LAS_EXTRA: [(&str, u8, usize, &str); 6] = [
    ("temperature_c", 9, 4, "object temperature, degrees C (NaN: none)"),
    ("tir_raw", 3, 2, "TIR raw count (0: not TIR-visible)"),
    ("emissivity", 9, 4, "emissivity applied"),
    ("rgb_visible", 1, 1, "1: the RGB camera sees it"),
    ("tir_visible", 1, 1, "1: the TIR camera sees it"),
    ("label", 6, 4, "input semantic label (-1: none)"),
];

/// One Extra Bytes descriptor (LAS 1.4 R15, 192 bytes): no options, so readers take the
/// stored value as it is.
fn extra_bytes_descriptor(name: &str, data_type: u8, description: &str) -> Vec<u8> {
    let mut d = vec![0u8; 192];
    d[2] = data_type;
    let n = name.as_bytes();
    d[4..4 + n.len().min(32)].copy_from_slice(&n[..n.len().min(32)]);
    let t = description.as_bytes();
    d[160..160 + t.len().min(32)].copy_from_slice(&t[..t.len().min(32)]);
    d
}

fn write_las(
    tmp: &Path,
    file: &Path,
    parts: &[(String, String, PathBuf)],
    sel: &Selection,
    compress: bool,
    progress: &dyn Fn(usize, usize),
) -> Result<()> {
    let bad = |e: las::Error| Error::output(file, e);
    let mut b = las::Builder::default();
    b.version = las::Version::new(1, 4);
    b.point_format = las::point::Format::new(7).map_err(bad)?;
    b.point_format.extra_bytes = LAS_EXTRA.iter().map(|f| f.2 as u16).sum();
    b.point_format.is_compressed = compress;
    b.generating_software = format!("thermoflow {}", env!("CARGO_PKG_VERSION"));
    b.system_identifier = "thermoflow export (room frame)".into();
    // 0.1 mm steps from the room's origin: ±214 km fit, rooms with room to spare.
    let step = las::Transform { scale: 1e-4, offset: 0.0 };
    b.transforms = las::Vector { x: step, y: step, z: step };
    b.vlrs.push(las::Vlr {
        user_id: "LASF_Spec".into(),
        record_id: 4,
        description: "thermoflow attributes".into(),
        data: LAS_EXTRA.iter().flat_map(|(name, ty, _, text)| extra_bytes_descriptor(name, *ty, text)).collect(),
    });
    let header = b.into_header().map_err(bad)?;
    let f = std::fs::File::create(tmp).map_err(|e| Error::output(file, e))?;
    let mut writer = las::Writer::new(std::io::BufWriter::with_capacity(1 << 20, f), header).map_err(bad)?;
    for (k, (_, _, path)) in parts.iter().enumerate() {
        for batch in read_batches(path)? {
            let keep = kept_rows(path, &batch, sel)?;
            let c = columns(path, &batch, &keep)?;
            for i in 0..c.xyz.len() {
                let mut extra = Vec::with_capacity(16);
                extra.extend_from_slice(&c.temperature_c[i].to_le_bytes());
                extra.extend_from_slice(&c.tir_raw[i].to_le_bytes());
                extra.extend_from_slice(&c.emissivity[i].to_le_bytes());
                extra.push(u8::from(c.rgb_visible[i]));
                extra.push(u8::from(c.tir_visible[i]));
                extra.extend_from_slice(&c.label[i].to_le_bytes());
                let [r, g, bl] = c.rgb[i].map(|v| v as u16 * 257);
                let intensity = c.intensity[i];
                let p = las::Point {
                    x: c.xyz[i][0],
                    y: c.xyz[i][1],
                    z: c.xyz[i][2],
                    intensity: if intensity.is_finite() { intensity.round().clamp(0.0, 65535.0) as u16 } else { 0 },
                    color: Some(las::Color { red: r, green: g, blue: bl }),
                    gps_time: Some(0.0),
                    extra_bytes: extra,
                    ..Default::default()
                };
                writer.write_point(p).map_err(bad)?;
            }
        }
        progress(k + 1, parts.len());
    }
    writer.close().map_err(bad)?;
    let f = writer.into_inner().map_err(bad)?.into_inner().map_err(|e| Error::output(file, e.into_error()))?;
    f.sync_all().map_err(|e| Error::output(file, e))
}

/// The XML namespace of the E57 export's own fields.
pub const E57_NAMESPACE: (&str, &str) = ("thermoflow", "urn:thermoflow:e57:points:1");

/// Each scan's LiDAR → room transform (row-major 4×4), from the scans table.
fn scan_poses(out: &Path) -> Result<std::collections::HashMap<(String, String), [f64; 16]>> {
    let path = out.join("scans").join("part-0.parquet");
    let mut poses = std::collections::HashMap::new();
    for b in read_batches(&path)? {
        let room = column(&path, &b, "room")?.as_string_opt::<i32>().ok_or_else(|| Error::input(&path, "column room is not utf8"))?;
        let scan = column(&path, &b, "scan")?.as_string_opt::<i32>().ok_or_else(|| Error::input(&path, "column scan is not utf8"))?;
        let m = column(&path, &b, "lidar_to_world")?
            .as_list_opt::<i32>()
            .ok_or_else(|| Error::input(&path, "column lidar_to_world is not a list"))?;
        for i in 0..b.num_rows() {
            let v = m.value(i);
            let v = v.as_primitive_opt::<Float64Type>().ok_or_else(|| Error::input(&path, "lidar_to_world is not float64"))?;
            let mut t = [0.0; 16];
            if v.len() != 16 {
                return Err(Error::input(&path, format!("row {i}: lidar_to_world has {} values, not 16", v.len())));
            }
            for (k, x) in t.iter_mut().enumerate() {
                *x = v.value(k);
            }
            poses.insert((room.value(i).to_string(), scan.value(i).to_string()), t);
        }
    }
    Ok(poses)
}

/// A rotation matrix's unit quaternion (w ≥ 0).
fn quaternion(r: &nalgebra::Matrix3<f64>) -> e57::Quaternion {
    let q = nalgebra::UnitQuaternion::from_matrix(r);
    let q = if q.w < 0.0 { -q.into_inner() } else { q.into_inner() };
    e57::Quaternion { w: q.w, x: q.i, y: q.j, z: q.k }
}

fn write_e57(
    tmp: &Path,
    out: &Path,
    file: &Path,
    parts: &[(String, String, PathBuf)],
    sel: &Selection,
    progress: &dyn Fn(usize, usize),
) -> Result<()> {
    use e57::{Record, RecordDataType, RecordName, RecordValue};
    let bad = |e: e57::Error| Error::output(file, e);
    let poses = scan_poses(out)?;
    let mut w = e57::E57Writer::from_file(tmp, "thermoflow-export").map_err(bad)?;
    w.register_extension(e57::Extension { namespace: E57_NAMESPACE.0.into(), url: E57_NAMESPACE.1.into() }).map_err(bad)?;
    let own = |name: &str| RecordName::Unknown { namespace: E57_NAMESPACE.0.into(), name: name.into() };
    let int = |max: i64| RecordDataType::Integer { min: 0, max };
    let single = RecordDataType::Single { min: None, max: None };
    let prototype = vec![
        Record { name: RecordName::CartesianX, data_type: RecordDataType::Double { min: None, max: None } },
        Record { name: RecordName::CartesianY, data_type: RecordDataType::Double { min: None, max: None } },
        Record { name: RecordName::CartesianZ, data_type: RecordDataType::Double { min: None, max: None } },
        Record { name: RecordName::ColorRed, data_type: int(255) },
        Record { name: RecordName::ColorGreen, data_type: int(255) },
        Record { name: RecordName::ColorBlue, data_type: int(255) },
        Record { name: RecordName::IsColorInvalid, data_type: int(1) },
        Record { name: RecordName::Intensity, data_type: single.clone() },
        Record { name: RecordName::IsIntensityInvalid, data_type: int(1) },
        Record { name: own("temperatureC"), data_type: single.clone() },
        Record { name: own("tirRaw"), data_type: int(65535) },
        Record { name: own("emissivity"), data_type: single.clone() },
        Record { name: own("rgbVisible"), data_type: int(1) },
        Record { name: own("tirVisible"), data_type: int(1) },
    ];
    for (k, (room, scan, path)) in parts.iter().enumerate() {
        let pose = poses.get(&(room.clone(), scan.clone())).ok_or_else(|| {
            Error::input(out.join("scans"), format!("no pose for {room}/{scan} in the scans table (a partition of an earlier run?)"))
        })?;
        let m = nalgebra::Matrix4::from_row_slice(pose);
        let r: nalgebra::Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into();
        let t = nalgebra::Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
        let mut pc = w.add_pointcloud(&format!("thermoflow:{room}/{scan}"), prototype.clone()).map_err(bad)?;
        pc.set_name(Some(format!("{room}/{scan}")));
        pc.set_transform(Some(e57::Transform { rotation: quaternion(&r), translation: e57::Translation { x: t.x, y: t.y, z: t.z } }));
        for batch in read_batches(path)? {
            let keep = kept_rows(path, &batch, sel)?;
            let c = columns(path, &batch, &keep)?;
            for i in 0..c.xyz.len() {
                // Back into the scanner's frame: the pose puts it where the table has it.
                let p = r.transpose() * (nalgebra::Vector3::from(c.xyz[i]) - t);
                let [red, green, blue] = c.rgb[i].map(|v| RecordValue::Integer(v as i64));
                let intensity = c.intensity[i];
                pc.add_point(vec![
                    RecordValue::Double(p.x),
                    RecordValue::Double(p.y),
                    RecordValue::Double(p.z),
                    red,
                    green,
                    blue,
                    RecordValue::Integer(i64::from(!c.rgb_visible[i])),
                    RecordValue::Single(if intensity.is_finite() { intensity } else { 0.0 }),
                    RecordValue::Integer(i64::from(!intensity.is_finite())),
                    RecordValue::Single(c.temperature_c[i]),
                    RecordValue::Integer(c.tir_raw[i] as i64),
                    RecordValue::Single(c.emissivity[i]),
                    RecordValue::Integer(i64::from(c.rgb_visible[i])),
                    RecordValue::Integer(i64::from(c.tir_visible[i])),
                ])
                .map_err(bad)?;
            }
        }
        pc.finalize().map_err(bad)?;
        progress(k + 1, parts.len());
    }
    w.finalize().map_err(bad)?;
    drop(w);
    std::fs::File::open(tmp).and_then(|f| f.sync_all()).map_err(|e| Error::output(file, e))
}
