//! Parquet sinks: every file is written aside and renamed into place, so a reader never
//! sees a partial file and a crash leaves the previous complete file.
use crate::error::{Error, Result};
use arrow_array::RecordBatch;
use arrow_schema::{DataType, SchemaRef};
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, Encoding};
use parquet::file::properties::WriterProperties;
use parquet::schema::types::ColumnPath;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Rows per Parquet row group.
pub const ROW_GROUP_ROWS: usize = 1 << 20;

fn properties(schema: &SchemaRef) -> WriterProperties {
    let mut b = WriterProperties::builder()
        // LZ4 (raw blocks): a third faster to write than zstd level 1 for files an eighth
        // larger, and faster to read (docs/engine.md, "Parquet codecs").
        .set_compression(Compression::LZ4_RAW)
        .set_dictionary_enabled(false)
        .set_max_row_group_row_count(Some(ROW_GROUP_ROWS))
        .set_created_by(format!("thermoflow {}", env!("CARGO_PKG_VERSION")));
    for field in schema.fields() {
        if matches!(field.data_type(), DataType::Float32 | DataType::Float64) {
            b = b.set_column_encoding(ColumnPath::from(field.name().as_str()), Encoding::BYTE_STREAM_SPLIT);
        }
        // Row numbers and element ids run in order: deltas store them in a few bits each
        // (the points table's `point` column: 520 KB → 0.5 KB per 200 k-point scan).
        if matches!(field.data_type(), DataType::UInt32) {
            b = b.set_column_encoding(ColumnPath::from(field.name().as_str()), Encoding::DELTA_BINARY_PACKED);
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

/// Buffer of [`write_atomic`]'s writer. The Parquet writer copies kept column chunks in
/// 8 KiB pieces, which went to the file as one write call each (700 per partition rewrite).
const WRITE_BUFFER: usize = 1 << 20;

/// The writer [`write_atomic`] hands out: buffered, so callers need no buffer of their own.
pub type AtomicFile = std::io::BufWriter<std::fs::File>;

/// Writes `bytes` to `path` atomically (write aside, fsync, rename).
pub fn write_atomic(path: &Path, write: impl FnOnce(&mut AtomicFile) -> Result<()>) -> Result<()> {
    write_atomic_via(path, write, None)
}

/// [`write_atomic`], with the fsync and the rename left to `committer` when given: the
/// caller goes on while the file reaches the disk, and the file appears at `path` (whole)
/// once it has.
pub fn write_atomic_via(path: &Path, write: impl FnOnce(&mut AtomicFile) -> Result<()>, committer: Option<&Committer>) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| Error::output(dir, e))?;
    }
    let tmp = temp_path(path);
    let written = (|| {
        let file = std::fs::File::create(&tmp).map_err(|e| Error::output(&tmp, e))?;
        let mut buffered = std::io::BufWriter::with_capacity(WRITE_BUFFER, file);
        write(&mut buffered)?;
        buffered.into_inner().map_err(|e| Error::output(&tmp, e.into_error()))
    })();
    match (written, committer) {
        (Ok(file), Some(c)) => c.submit(Pending { file, tmp, path: path.to_path_buf() }),
        (Ok(file), None) => Pending { file, tmp, path: path.to_path_buf() }.commit(),
        (Err(e), _) => {
            let _ = std::fs::remove_file(&tmp);
            Err(e)
        }
    }
}

/// A file written aside, to be synced and renamed into place.
struct Pending {
    file: std::fs::File,
    tmp: PathBuf,
    path: PathBuf,
}

impl Pending {
    fn commit(self) -> Result<()> {
        let result = self
            .file
            .sync_all()
            .map_err(|e| Error::output(&self.tmp, e))
            .and_then(|_| std::fs::rename(&self.tmp, &self.path).map_err(|e| Error::output(&self.path, e)));
        if result.is_err() {
            let _ = std::fs::remove_file(&self.tmp);
        }
        result
    }
}

/// Finishes atomic writes on a thread of its own (fsync, then rename), in the order they
/// were written. An fsync waits for the disk, not for a core: a worker that handed its
/// partition over goes on computing (on big4, 100 fsyncs and renames were 0.6 s of a 5 s
/// rerun with 1 worker). A few files wait at most; a writer that would add one more
/// waits for the oldest (back-pressure). [`Committer::finish`] waits for all.
pub struct Committer {
    tx: std::sync::Mutex<Option<crossbeam::channel::Sender<Pending>>>,
    thread: std::sync::Mutex<Option<std::thread::JoinHandle<Failures>>>,
}

/// Files that could not be put in place, and why.
pub type Failures = Vec<(PathBuf, Error)>;

impl Committer {
    /// Files waiting for the commit thread, at most (one more may be in its hands).
    const QUEUE: usize = 4;

    /// A committer and its thread.
    pub fn new() -> Result<Committer> {
        let (tx, rx) = crossbeam::channel::bounded::<Pending>(Self::QUEUE);
        let thread = std::thread::Builder::new()
            .name("thermoflow-commit".into())
            .spawn(move || {
                let mut failed = Vec::new();
                for p in rx {
                    let path = p.path.clone();
                    if let Err(e) = p.commit() {
                        failed.push((path, e));
                    }
                }
                failed
            })
            .map_err(|e| Error::Internal(format!("commit thread: {e}")))?;
        Ok(Committer { tx: std::sync::Mutex::new(Some(tx)), thread: std::sync::Mutex::new(Some(thread)) })
    }

    /// Queues `p`; after [`Committer::finish`] (or if its thread is gone) commits it here.
    fn submit(&self, p: Pending) -> Result<()> {
        let tx = self.tx.lock().expect("commit queue lock").clone();
        let Some(tx) = tx else { return p.commit() };
        tx.send(p).or_else(|crossbeam::channel::SendError(p)| p.commit())
    }

    /// Waits until every submitted file is in place; the files that could not be (path, error).
    pub fn finish(&self) -> Failures {
        drop(self.tx.lock().expect("commit queue lock").take());
        let thread = self.thread.lock().expect("commit thread lock").take();
        thread.map(|t| t.join().unwrap_or_default()).unwrap_or_default()
    }
}

impl Drop for Committer {
    fn drop(&mut self) {
        let _ = self.finish();
    }
}

/// Writes `bytes` to `path` atomically.
pub fn write_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, |f| f.write_all(bytes).map_err(|e| Error::output(path, e)))
}

/// Writes one Parquet file (all batches must have `schema`) atomically.
pub fn write_parquet(path: &Path, schema: &SchemaRef, batches: &[RecordBatch]) -> Result<()> {
    write_parquet_with(path, schema, batches, None, None)
}

/// Writes one Parquet file atomically with a key-value metadata entry (the file's lineage):
/// file and metadata appear together.
pub fn write_parquet_with(
    path: &Path,
    schema: &SchemaRef,
    batches: &[RecordBatch],
    metadata: Option<(&str, String)>,
    committer: Option<&Committer>,
) -> Result<()> {
    write_atomic_via(
        path,
        |file| {
            let mut w = ArrowWriter::try_new(file, schema.clone(), Some(properties(schema))).map_err(|e| Error::output(path, e))?;
            if let Some((k, v)) = metadata.clone() {
                w.append_key_value_metadata(parquet::file::metadata::KeyValue::new(k.to_string(), v));
            }
            for b in batches {
                w.write(b).map_err(|e| Error::output(path, e))?;
            }
            w.close().map_err(|e| Error::output(path, e))?;
            Ok(())
        },
        committer,
    )
}

/// One Parquet file's bytes, encoded as [`write_parquet_with`] encodes them (the floor bench
/// measures this encoding alone).
pub fn parquet_bytes(schema: &SchemaRef, batches: &[RecordBatch]) -> Result<Vec<u8>> {
    let internal = |e: parquet::errors::ParquetError| Error::Internal(format!("parquet encoding: {e}"));
    let mut out = Vec::new();
    let mut w = ArrowWriter::try_new(&mut out, schema.clone(), Some(properties(schema))).map_err(internal)?;
    for b in batches {
        w.write(b).map_err(internal)?;
    }
    w.close().map_err(internal)?;
    Ok(out)
}

/// Writes `path` atomically as a copy of the Parquet file `old` (its path and bytes; written
/// by [`write_parquet_with`] with the same schema) whose columns listed in `replace` (column
/// index → the new values, all rows) are encoded anew. The other column chunks are copied as
/// they are stored, without decoding: the result is the file a full write of the same values
/// would give, for a fraction of the encoding.
pub fn rewrite_parquet(
    path: &Path,
    (old, source): (&Path, bytes::Bytes),
    schema: &SchemaRef,
    replace: &std::collections::BTreeMap<usize, arrow_array::ArrayRef>,
    metadata: Option<(&str, String)>,
    committer: Option<&Committer>,
) -> Result<()> {
    use parquet::arrow::arrow_writer::compute_leaves;
    use parquet::column::writer::ColumnCloseResult;
    use parquet::file::metadata::{PageIndexPolicy, ParquetMetaDataOptions, ParquetMetaDataReader};
    // Page encoding statistics in full (not as a mask), as a fresh write stores them.
    let options = ParquetMetaDataOptions::new().with_encoding_stats_as_mask(false);
    let meta = ParquetMetaDataReader::new()
        .with_metadata_options(Some(options))
        .with_page_index_policy(PageIndexPolicy::Optional)
        .parse_and_finish(&source)
        .map_err(|e| Error::input(old, e))?;
    let columns = schema.fields().len();
    if meta.row_groups().iter().any(|rg| rg.num_columns() != columns) {
        return Err(Error::input(old, "its columns do not match the table's schema"));
    }
    let rows: usize = meta.row_groups().iter().map(|rg| rg.num_rows() as usize).sum();
    if let Some((c, a)) = replace.iter().find(|(_, a)| a.len() != rows) {
        return Err(Error::Internal(format!("column {c} has {} rows for a file of {rows}", a.len())));
    }
    write_atomic_via(
        path,
        |file| {
            let err = |e: parquet::errors::ParquetError| Error::output(path, e);
            let mut w = ArrowWriter::try_new(file, schema.clone(), Some(properties(schema))).map_err(err)?;
            if let Some((k, v)) = metadata {
                w.append_key_value_metadata(parquet::file::metadata::KeyValue::new(k.to_string(), v));
            }
            let (mut fw, factory) = w.into_serialized_writer().map_err(err)?;
            let mut start = 0;
            for (g, rg) in meta.row_groups().iter().enumerate() {
                let n = rg.num_rows() as usize;
                let writers = factory.create_column_writers(g).map_err(err)?;
                let mut out = fw.next_row_group().map_err(err)?;
                for (c, mut writer) in writers.into_iter().enumerate() {
                    match replace.get(&c) {
                        Some(values) => {
                            for leaf in compute_leaves(schema.field(c), &values.slice(start, n)).map_err(err)? {
                                writer.write(&leaf).map_err(err)?;
                            }
                            writer.close().map_err(err)?.append_to_row_group(&mut out).map_err(err)?;
                        }
                        None => {
                            let chunk = rg.column(c);
                            let index = meta.page_index();
                            let close = ColumnCloseResult {
                                bytes_written: chunk.compressed_size() as u64,
                                rows_written: n as u64,
                                metadata: as_written(chunk).map_err(err)?,
                                bloom_filter: None,
                                column_index: index.and_then(|i| i.column_index(g, c)).cloned(),
                                offset_index: index.and_then(|i| i.offset_index(g, c)).cloned(),
                            };
                            out.append_column(&source, close).map_err(err)?;
                        }
                    }
                }
                out.close().map_err(err)?;
                start += n;
            }
            fw.close().map_err(err)?;
            Ok(())
        },
        committer,
    )
}

/// A column chunk's metadata as read, made what the writer stored: reading drops the flag
/// that makes a writer repeat min/max in the deprecated statistics fields (done for columns
/// with a signed sort order).
fn as_written(
    chunk: &parquet::file::metadata::ColumnChunkMetaData,
) -> parquet::errors::Result<parquet::file::metadata::ColumnChunkMetaData> {
    use parquet::file::statistics::Statistics as S;
    let Some(stats) = chunk.statistics().cloned() else { return Ok(chunk.clone()) };
    let signed = chunk.column_descr().sort_order().is_signed();
    let stats = match stats {
        S::Boolean(v) => S::Boolean(v.with_backwards_compatible_min_max(signed)),
        S::Int32(v) => S::Int32(v.with_backwards_compatible_min_max(signed)),
        S::Int64(v) => S::Int64(v.with_backwards_compatible_min_max(signed)),
        S::Int96(v) => S::Int96(v.with_backwards_compatible_min_max(signed)),
        S::Float(v) => S::Float(v.with_backwards_compatible_min_max(signed)),
        S::Double(v) => S::Double(v.with_backwards_compatible_min_max(signed)),
        S::ByteArray(v) => S::ByteArray(v.with_backwards_compatible_min_max(signed)),
        S::FixedLenByteArray(v) => S::FixedLenByteArray(v.with_backwards_compatible_min_max(signed)),
    };
    chunk.clone().into_builder().set_statistics(stats).build()
}

/// Sets `keys` of `[table]` in calibration.toml (see [`replace_keys`]), writes it atomically,
/// and checks that the file still reads as a calibration.
pub fn rewrite_calibration(calibration: &Path, table: &str, keys: &[(&str, String)]) -> Result<()> {
    let text = std::fs::read_to_string(calibration).map_err(|e| Error::input(calibration, e))?;
    let new =
        crate::config::edit::replace_keys(&text, table, keys).ok_or_else(|| Error::input(calibration, format!("no [{table}] table")))?;
    write_bytes(calibration, new.as_bytes())?;
    crate::config::campaign::read_calibration(calibration).map(|_| ())
}

#[cfg(test)]
mod tests {
    /// Files handed to a committer are in place, whole, after `finish`; one that cannot be
    /// renamed is reported with its path and leaves no temporary file.
    #[test]
    fn committed_files_appear_whole_and_failures_are_reported() {
        let dir = tempfile::tempdir().unwrap();
        let c = Committer::new().unwrap();
        let paths: Vec<PathBuf> = (0..10).map(|i| dir.path().join("d").join(format!("f{i}.bin"))).collect();
        let blocked = dir.path().join("blocked");
        std::fs::create_dir_all(blocked.join("inside")).unwrap(); // a rename onto it fails
        for (i, p) in paths.iter().enumerate() {
            write_atomic_via(p, |f| f.write_all(&vec![i as u8; 100_000]).map_err(|e| Error::output(p, e)), Some(&c)).unwrap();
        }
        write_atomic_via(&blocked, |f| f.write_all(b"x").map_err(|e| Error::output(&blocked, e)), Some(&c)).unwrap();
        let failed = c.finish();
        assert_eq!(failed.len(), 1);
        assert_eq!(failed[0].0, blocked);
        for (i, p) in paths.iter().enumerate() {
            assert_eq!(std::fs::read(p).unwrap(), vec![i as u8; 100_000]);
        }
        let left: Vec<_> =
            std::fs::read_dir(dir.path()).unwrap().flatten().filter(|e| e.file_name().to_string_lossy().ends_with(".tmp")).collect();
        assert!(left.is_empty(), "{left:?}");
        // After finish, writes commit in place.
        write_atomic_via(&paths[0], |f| f.write_all(b"late").map_err(|e| Error::output(&paths[0], e)), Some(&c)).unwrap();
        assert_eq!(std::fs::read(&paths[0]).unwrap(), b"late");
    }

    use super::*;
    use arrow_array::{ArrayRef, Float32Array, UInt32Array};
    use arrow_schema::{Field, Schema};
    use std::sync::Arc;

    #[test]
    fn rewrite_gives_the_bytes_of_a_fresh_write() {
        let dir = tempfile::tempdir().unwrap();
        let schema: SchemaRef = Arc::new(Schema::new(vec![
            Field::new("point", DataType::UInt32, false),
            Field::new("x", DataType::Float32, false),
            Field::new("t", DataType::Float32, true),
            Field::new("label", DataType::Int32, true),
        ]));
        let n = 50_000u32;
        let point: ArrayRef = Arc::new(UInt32Array::from_iter_values(0..n));
        let x: ArrayRef = Arc::new(Float32Array::from_iter_values((0..n).map(|i| (i as f32).sin())));
        let t = |k: f32| -> ArrayRef { Arc::new((0..n).map(|i| (i % 7 != 0).then_some(i as f32 * k)).collect::<Float32Array>()) };
        let label: ArrayRef = Arc::new((0..n).map(|i| (i % 3 != 0).then_some(i as i32 - 7)).collect::<arrow_array::Int32Array>());
        let batch = |t: ArrayRef| RecordBatch::try_new(schema.clone(), vec![point.clone(), x.clone(), t, label.clone()]).unwrap();
        let (old, fresh, rewritten) = (dir.path().join("old.parquet"), dir.path().join("fresh.parquet"), dir.path().join("re.parquet"));
        write_parquet_with(&old, &schema, &[batch(t(1.0))], Some(("k", "old".into())), None).unwrap();
        write_parquet_with(&fresh, &schema, &[batch(t(2.0))], Some(("k", "new".into())), None).unwrap();
        let replace = std::collections::BTreeMap::from([(2usize, t(2.0))]);
        let bytes = |p: &Path| bytes::Bytes::from(std::fs::read(p).unwrap());
        rewrite_parquet(&rewritten, (&old, bytes(&old)), &schema, &replace, Some(("k", "new".into())), None).unwrap();
        assert_eq!(std::fs::read(&fresh).unwrap(), std::fs::read(&rewritten).unwrap());
        // In place, as a rerun does it, and again from a rewritten file.
        rewrite_parquet(&old, (&old, bytes(&old)), &schema, &replace, Some(("k", "new".into())), None).unwrap();
        assert_eq!(std::fs::read(&fresh).unwrap(), std::fs::read(&old).unwrap());
        rewrite_parquet(&old, (&old, bytes(&old)), &schema, &replace, Some(("k", "new".into())), None).unwrap();
        assert_eq!(std::fs::read(&fresh).unwrap(), std::fs::read(&old).unwrap());
    }
}
