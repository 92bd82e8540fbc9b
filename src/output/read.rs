//! Reading our own Parquet tables back: batches, typed columns, hive partitions.
use crate::error::{Error, Result};
use arrow_array::{Array, RecordBatch};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use std::path::Path;

/// All record batches of a Parquet file, errors naming the file.
pub fn read_batches(path: &Path) -> Result<Vec<RecordBatch>> {
    // One read of the whole file: parquet's reader over a `File` clones the handle and seeks
    // for every column chunk (a partition of 17 columns is ~100 system calls).
    let bytes = bytes::Bytes::from(std::fs::read(path).map_err(|e| Error::input(path, e))?);
    let r = ParquetRecordBatchReaderBuilder::try_new(bytes).and_then(|b| b.build()).map_err(|e| Error::input(path, e))?;
    r.collect::<std::result::Result<Vec<_>, _>>().map_err(|e| Error::input(path, e))
}

/// The column `name` of a batch, or an error naming the file and the column.
pub fn column<'a>(path: &Path, b: &'a RecordBatch, name: &str) -> Result<&'a dyn Array> {
    b.column_by_name(name).map(|c| c.as_ref()).ok_or_else(|| Error::input(path, format!("missing column {name}")))
}

/// The hive partitions `prefix=VALUE/part-0.parquet` directly under `dir`, sorted by value.
pub fn partitions(dir: &Path, prefix: &str) -> Result<Vec<(String, std::path::PathBuf)>> {
    let mut out = Vec::new();
    let rd = std::fs::read_dir(dir).map_err(|e| Error::input(dir, e))?;
    for e in rd.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if let Some(v) = name.strip_prefix(prefix) {
            out.push((v.to_string(), e.path()));
        }
    }
    out.sort();
    Ok(out)
}

/// A run's `run.json`, errors naming the file.
pub fn run_json(out: &Path) -> Result<serde_json::Value> {
    let p = out.join("run.json");
    let b = std::fs::read(&p).map_err(|e| Error::input(&p, format!("{e} (is this the output directory of a run?)")))?;
    serde_json::from_slice(&b).map_err(|e| Error::input(&p, format!("not JSON: {e}")))
}
