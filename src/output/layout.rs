//! Where every output file lives under the output directory (hive-partitioned paths).
use std::path::{Path, PathBuf};

/// The partition file of a scan's points.
pub fn points_path(out: &Path, room: &str, scan: &str) -> PathBuf {
    out.join("points").join(format!("room={room}")).join(format!("scan={scan}")).join("part-0.parquet")
}

/// The elements partition of a room.
pub fn elements_path(out: &Path, table: &str, room: &str) -> std::path::PathBuf {
    out.join(table).join(format!("room={room}")).join("part-0.parquet")
}
