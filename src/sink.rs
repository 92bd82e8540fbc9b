//! Parquet sinks: every file is written aside and renamed into place, so a reader never
//! sees a partial file and a crash leaves the previous complete file.
use crate::error::{Error, Result};
use arrow_array::RecordBatch;
use arrow_schema::{DataType, SchemaRef};
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, Encoding, ZstdLevel};
use parquet::file::properties::WriterProperties;
use parquet::schema::types::ColumnPath;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Rows per Parquet row group.
pub const ROW_GROUP_ROWS: usize = 1 << 20;

fn properties(schema: &SchemaRef) -> WriterProperties {
    let mut b = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::try_new(1).expect("level 1 is valid")))
        .set_dictionary_enabled(false)
        .set_max_row_group_row_count(Some(ROW_GROUP_ROWS))
        .set_created_by(format!("thermoflow {}", env!("CARGO_PKG_VERSION")));
    for field in schema.fields() {
        if matches!(field.data_type(), DataType::Float32 | DataType::Float64) {
            b = b.set_column_encoding(ColumnPath::from(field.name().as_str()), Encoding::BYTE_STREAM_SPLIT);
        }
        if matches!(field.data_type(), DataType::Utf8) {
            b = b.set_column_dictionary_enabled(ColumnPath::from(field.name().as_str()), true);
        }
    }
    b.build()
}

/// The temporary name a file is written under before it is renamed to `path`.
pub fn temp_path(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}.{}.tmp", std::process::id()))
}

/// Writes `bytes` to `path` atomically (write aside, fsync, rename).
pub fn write_atomic(path: &Path, write: impl FnOnce(&mut std::fs::File) -> Result<()>) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| Error::output(dir, e))?;
    }
    let tmp = temp_path(path);
    let result = (|| {
        let mut file = std::fs::File::create(&tmp).map_err(|e| Error::output(&tmp, e))?;
        write(&mut file)?;
        file.flush().map_err(|e| Error::output(&tmp, e))?;
        file.sync_all().map_err(|e| Error::output(&tmp, e))?;
        std::fs::rename(&tmp, path).map_err(|e| Error::output(path, e))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Writes `bytes` to `path` atomically.
pub fn write_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, |f| f.write_all(bytes).map_err(|e| Error::output(path, e)))
}

/// Writes one Parquet file (all batches must have `schema`) atomically.
pub fn write_parquet(path: &Path, schema: &SchemaRef, batches: &[RecordBatch]) -> Result<()> {
    write_atomic(path, |file| {
        let mut w = ArrowWriter::try_new(file, schema.clone(), Some(properties(schema))).map_err(|e| Error::output(path, e))?;
        for b in batches {
            w.write(b).map_err(|e| Error::output(path, e))?;
        }
        w.close().map_err(|e| Error::output(path, e))?;
        Ok(())
    })
}
