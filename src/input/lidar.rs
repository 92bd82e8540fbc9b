//! LiDAR scan input: `lidar.ply`, `lidar.pcd`, `lidar.e57`, `lidar.parquet` (columns x, y, z, optional intensity, label)
//! or `lidar.las` / `lidar.laz` (classification as label).
use crate::error::{Error, Result};
use crate::input::points::LidarPoints;
use arrow_array::{cast::AsArray, types::*, Array, ArrayRef};
use arrow_schema::DataType;
use std::path::Path;

/// The row limit of a scan (the `point` column is uint32).
pub const MAX_POINTS_PER_SCAN: usize = u32::MAX as usize;

/// Extensions of the LiDAR file, in the order looked for.
pub const LIDAR_EXTENSIONS: [&str; 6] = ["ply", "pcd", "e57", "parquet", "las", "laz"];

/// Reads a scan file, by extension.
pub fn read_lidar(path: &Path) -> Result<LidarPoints> {
    let pts = match path.extension().and_then(|e| e.to_str()) {
        Some("ply") => crate::input::ply::read_ply(path)?,
        Some("pcd") => crate::input::pcd::read_pcd(path)?,
        Some("e57") => crate::input::guard::guarded(path, "the E57 reader", || crate::input::e57::read_e57(path))?,
        Some("parquet") => crate::input::guard::guarded(path, "the Parquet reader", || read_parquet(path))?,
        Some("las" | "laz") => crate::input::guard::guarded(path, "the LAS reader", || read_las(path))?,
        _ => return Err(Error::input(path, "unsupported LiDAR format (expected .ply, .pcd, .e57, .parquet, .las or .laz)")),
    };
    if pts.is_empty() {
        return Err(Error::input(path, "holds no valid point"));
    }
    if pts.len() > MAX_POINTS_PER_SCAN {
        return Err(Error::input(path, format!("{} points exceed the uint32 row limit", pts.len())));
    }
    Ok(pts)
}

fn numeric_f64(path: &Path, name: &str, a: &ArrayRef) -> Result<Vec<f64>> {
    if a.null_count() > 0 {
        return Err(Error::input(path, format!("column {name} has nulls")));
    }
    macro_rules! prim {
        ($t:ty) => {
            a.as_primitive::<$t>().values().iter().map(|v| *v as f64).collect()
        };
    }
    Ok(match a.data_type() {
        DataType::Float32 => prim!(Float32Type),
        DataType::Float64 => prim!(Float64Type),
        DataType::Int8 => prim!(Int8Type),
        DataType::Int16 => prim!(Int16Type),
        DataType::Int32 => prim!(Int32Type),
        DataType::Int64 => prim!(Int64Type),
        DataType::UInt8 => prim!(UInt8Type),
        DataType::UInt16 => prim!(UInt16Type),
        DataType::UInt32 => prim!(UInt32Type),
        DataType::UInt64 => prim!(UInt64Type),
        other => return Err(Error::input(path, format!("column {name} has non-numeric type {other}"))),
    })
}

/// LAS (1.0–1.4) or LAZ: x y z, intensity, and the classification as `label` when any point has one.
fn read_las(path: &Path) -> Result<LidarPoints> {
    // The public header block of LAS 1.0 is 227 bytes: anything shorter is cut off.
    let size = std::fs::metadata(path).map_err(|e| Error::input(path, e))?.len();
    if size < 227 {
        return Err(Error::input(path, format!("truncated: {size} bytes, shorter than a LAS header (227)")));
    }
    if path.extension().is_some_and(|e| e == "laz") {
        check_laz_chunk_table(path, size)?;
    }
    let mut reader = las::Reader::from_path(path).map_err(|e| Error::input(path, format!("not a readable LAS file: {e}")))?;
    // Points are read in one batch of the header's count: a count the file cannot hold is
    // refused before anything is allocated for it.
    let (n, record) = (reader.header().number_of_points(), reader.header().point_format().len() as u64);
    if !reader.header().point_format().is_compressed && n.saturating_mul(record) > size {
        return Err(Error::input(
            path,
            format!("truncated: the header declares {n} points of {record} bytes, the file holds {size} bytes"),
        ));
    }
    // In batches: a compressed file's count cannot be checked against its size, and the
    // reader sizes its buffer by the points asked for.
    let mut out = LidarPoints::with_capacity(n.min(size / record.max(1)) as usize, true, true);
    let mut k = 0usize;
    while (k as u64) < n {
        // At most 64 MiB of records at a time (a record may be up to 64 KiB long).
        let batch = ((1u64 << 26) / record.max(1)).max(1);
        let data = reader.read_points((n - k as u64).min(batch)).map_err(|e| Error::input(path, format!("cannot read points: {e}")))?;
        if data.is_empty() {
            return Err(Error::input(path, format!("truncated: the header declares {n} points, the data ends at point {k}")));
        }
        for p in data.points() {
            let p = p.map_err(|e| Error::input(path, format!("point {k}: {e}")))?;
            if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) {
                return Err(Error::input(path, format!("point {k} has a non-finite coordinate")));
            }
            out.xyz.push([p.x, p.y, p.z]);
            out.intensity.as_mut().expect("allocated").push(p.intensity as f32);
            out.label.as_mut().expect("allocated").push(u8::from(p.classification) as i32);
            k += 1;
        }
    }
    if out.label.as_ref().is_some_and(|l| l.iter().all(|c| *c == 0)) {
        out.label = None; // "created, never classified"
    }
    Ok(out)
}

/// Checks that no dictionary page of a Parquet file claims more values than its bytes hold:
/// the Parquet reader reserves memory for the claimed count before it decodes (fuzzing found
/// a 1.7 KB file that asked for 7.8 GB).
fn check_dictionary_pages(path: &Path) -> Result<()> {
    use parquet::basic::Type;
    use parquet::column::page::Page;
    use parquet::file::reader::{FileReader, SerializedFileReader};
    let bad = |e: parquet::errors::ParquetError| Error::input(path, format!("not a readable Parquet file: {e}"));
    let reader = SerializedFileReader::new(std::fs::File::open(path).map_err(|e| Error::input(path, e))?).map_err(bad)?;
    for i in 0..reader.num_row_groups() {
        let group = reader.get_row_group(i).map_err(bad)?;
        for j in 0..group.num_columns() {
            let column = group.metadata().column(j);
            // Bytes a value takes at least in a plain dictionary (a byte array: its length).
            let width = match column.column_type() {
                Type::BOOLEAN => 0,
                Type::INT32 | Type::FLOAT | Type::BYTE_ARRAY => 4,
                Type::INT64 | Type::DOUBLE => 8,
                Type::INT96 => 12,
                Type::FIXED_LEN_BYTE_ARRAY => column.column_descr().type_length().max(0) as usize,
            };
            for page in group.get_column_page_reader(j).map_err(bad)? {
                if let Page::DictionaryPage { buf, num_values, .. } = page.map_err(bad)? {
                    if (num_values as usize).saturating_mul(width) > buf.len() {
                        return Err(Error::input(
                            path,
                            format!("column {}: a dictionary page claims {num_values} values in {} bytes", column.column_path(), buf.len()),
                        ));
                    }
                }
            }
        }
    }
    Ok(())
}

/// Checks that a LAZ file's chunk table does not claim more chunks than the file has bytes:
/// the LAZ decoder reserves room for the claimed count first (fuzzing found a 1 KB file that
/// asked for 51 GB). The table's offset is the first word of the point data (or, written as
/// -1 by streaming writers, the file's last eight bytes); the table starts with its version
/// and the count (u32 each).
fn check_laz_chunk_table(path: &Path, size: u64) -> Result<()> {
    use std::io::{Read, Seek, SeekFrom};
    let mut f = std::fs::File::open(path).map_err(|e| Error::input(path, e))?;
    let mut word = |at: SeekFrom, n: usize| -> Option<u64> {
        let mut b = [0u8; 8];
        f.seek(at).ok()?;
        f.read_exact(&mut b[..n]).ok()?;
        Some(u64::from_le_bytes(b))
    };
    let truncated = || Error::input(path, "truncated: the LAZ chunk table is missing");
    let point_data = word(SeekFrom::Start(96), 4).ok_or_else(truncated)?;
    let mut table = word(SeekFrom::Start(point_data), 8).ok_or_else(truncated)?;
    if table as i64 == -1 {
        table = word(SeekFrom::End(-8), 8).ok_or_else(truncated)?;
    }
    let chunks = word(SeekFrom::Start(table.saturating_add(4)), 4).ok_or_else(truncated)?;
    if chunks > size {
        return Err(Error::input(path, format!("corrupt LAZ chunk table: {chunks} chunks in a file of {size} bytes")));
    }
    Ok(())
}

fn read_parquet(path: &Path) -> Result<LidarPoints> {
    use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
    check_dictionary_pages(path)?;
    let file = std::fs::File::open(path).map_err(|e| Error::input(path, e))?;
    let reader = ParquetRecordBatchReaderBuilder::try_new(file)
        .and_then(|b| b.build())
        .map_err(|e| Error::input(path, format!("not a readable Parquet file: {e}")))?;
    let mut out = LidarPoints::default();
    let mut first = true;
    for batch in reader {
        let batch = batch.map_err(|e| Error::input(path, e))?;
        let col = |n: &str| batch.column_by_name(n).cloned();
        let (Some(x), Some(y), Some(z)) = (col("x"), col("y"), col("z")) else {
            return Err(Error::input(path, "parquet scan lacks one of the columns x, y, z"));
        };
        for (n, c) in [("x", &x), ("y", &y), ("z", &z)] {
            if !matches!(c.data_type(), DataType::Float32 | DataType::Float64) {
                return Err(Error::input(path, format!("column {n} must be float or double, is {}", c.data_type())));
            }
        }
        let (x, y, z) = (numeric_f64(path, "x", &x)?, numeric_f64(path, "y", &y)?, numeric_f64(path, "z", &z)?);
        if first {
            out.intensity = col("intensity").map(|_| Vec::new());
            out.label = col("label").map(|_| Vec::new());
            first = false;
        }
        let base = out.xyz.len();
        for i in 0..x.len() {
            let p = [x[i], y[i], z[i]];
            if !p.iter().all(|c| c.is_finite()) {
                return Err(Error::input(path, format!("row {} has a non-finite coordinate", base + i)));
            }
            out.xyz.push(p);
        }
        if let (Some(v), Some(c)) = (out.intensity.as_mut(), col("intensity")) {
            v.extend(numeric_f64(path, "intensity", &c)?.into_iter().map(|f| f as f32));
        }
        if let (Some(v), Some(c)) = (out.label.as_mut(), col("label")) {
            for (i, f) in numeric_f64(path, "label", &c)?.into_iter().enumerate() {
                if f.fract() != 0.0 || f.abs() > i32::MAX as f64 {
                    return Err(Error::input(path, format!("row {} has a non-integer label {f}", base + i)));
                }
                v.push(f as i32);
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn las_and_laz_round_trip() {
        for name in ["lidar.las", "lidar.laz"] {
            las_round_trip(name);
        }
    }

    /// What fuzzing found the LAZ decoder reserving memory for: a chunk table claiming 4
    /// billion chunks (51 GB), and a header's point count far beyond the data.
    #[test]
    fn a_lying_laz_is_refused_before_it_reserves_memory() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("lidar.laz");
        let mut header = las::Builder::default();
        header.point_format.is_compressed = true;
        let mut w = las::Writer::from_path(&path, header.into_header().unwrap()).unwrap();
        for i in 0..10 {
            w.write_point(las::Point { x: i as f64, y: 1.0, z: 2.0, ..Default::default() }).unwrap();
        }
        w.close().unwrap();
        drop(w);
        let good = std::fs::read(&path).unwrap();
        let word = |b: &[u8], at: usize, n: usize| b[at..at + n].iter().rev().fold(0u64, |v, x| v << 8 | *x as u64);
        let point_data = word(&good, 96, 4) as usize;
        let table = word(&good, point_data, 8) as usize;
        let mut chunks = good.clone();
        chunks[table + 4..table + 8].copy_from_slice(&u32::MAX.to_le_bytes());
        std::fs::write(&path, &chunks).unwrap();
        let e = read_lidar(&path).unwrap_err().to_string();
        assert!(e.contains("corrupt LAZ chunk table: 4294967295 chunks"), "{e}");
        // The legacy point count (offset 107) and LAS 1.4's (offset 247, when present).
        let mut count = good.clone();
        count[107..111].copy_from_slice(&u32::MAX.to_le_bytes());
        if count.len() > 255 && word(&good, 94, 2) >= 375 {
            count[247..255].copy_from_slice(&(u32::MAX as u64).to_le_bytes());
        }
        std::fs::write(&path, &count).unwrap();
        let e = read_lidar(&path).unwrap_err().to_string();
        assert!(e.contains("lidar.laz"), "{e}");
    }

    fn las_round_trip(name: &str) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(name);
        let mut header = las::Builder::default();
        header.point_format.is_compressed = name.ends_with(".laz");
        header.transforms = las::Vector {
            x: las::Transform { scale: 0.001, offset: 0.0 },
            y: las::Transform { scale: 0.001, offset: 0.0 },
            z: las::Transform { scale: 0.001, offset: 0.0 },
        };
        let mut w = las::Writer::from_path(&path, header.into_header().unwrap()).unwrap();
        for i in 0..10 {
            let p = las::Point {
                x: i as f64 * 0.5,
                y: -1.25,
                z: 2.0,
                intensity: 100 + i,
                classification: las::point::Classification::new(7).unwrap(),
                ..Default::default()
            };
            w.write_point(p).unwrap();
        }
        w.close().unwrap();
        let pts = read_lidar(&path).unwrap();
        assert_eq!(pts.len(), 10);
        assert_eq!(pts.xyz[3], [1.5, -1.25, 2.0]);
        assert_eq!(pts.intensity.as_ref().unwrap()[3], 103.0);
        assert_eq!(pts.label.as_ref().unwrap()[3], 7);
        std::fs::write(&path, b"LASF but not really").unwrap();
        let e = read_lidar(&path).unwrap_err().to_string();
        assert!(e.contains(name), "{e}");
    }
}
