//! The triangulation cache: a scan's Delaunay triangulation (the costly half of its surface
//! mesh, a function of its LiDAR points alone) kept beside the output in
//! `DIR/.thermoflow/mesh/<room>/<scan>.tri`, so a rerun that projects again (a camera's
//! calibration or visibility parameters changed) does not triangulate again. An entry names
//! the content hash of the LiDAR file it was made from and thermoflow's version; any other
//! entry is ignored and rewritten. Entries are written aside and renamed, as every output.
//!
//! Format: `TFTRI1\n`, the key's length (u32 LE) and bytes, the triangulation's length (u64
//! LE), then zstd of the index deltas (zigzag, u32 LE): neighbouring triangles share vertices,
//! so the deltas are small.
use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

const MAGIC: &[u8] = b"TFTRI1\n";

/// The cache entry of a scan.
pub fn path(out: &Path, room: &str, scan: &str) -> PathBuf {
    out.join(".thermoflow").join("mesh").join(room).join(format!("{scan}.tri"))
}

fn key_of(lidar_hash: &str) -> String {
    format!("{} {lidar_hash}", env!("CARGO_PKG_VERSION"))
}

/// The cached triangulation of a scan whose LiDAR file hashes to `lidar_hash`, if any.
pub fn load(out: &Path, room: &str, scan: &str, lidar_hash: &str) -> Option<Vec<usize>> {
    let bytes = std::fs::read(path(out, room, scan)).ok()?;
    let rest = bytes.strip_prefix(MAGIC)?;
    let (len, rest) = rest.split_first_chunk::<4>()?;
    let len = u32::from_le_bytes(*len) as usize;
    let (key, rest) = (rest.get(..len)?, rest.get(len..)?);
    if key != key_of(lidar_hash).as_bytes() {
        return None;
    }
    let (n, rest) = rest.split_first_chunk::<8>()?;
    let n = u64::from_le_bytes(*n) as usize;
    let raw = zstd::bulk::decompress(rest, n.checked_mul(4)?).ok()?;
    if raw.len() != n * 4 {
        return None;
    }
    let mut prev = 0i64;
    let tri: Vec<usize> = raw
        .chunks_exact(4)
        .map(|c| {
            let z = u32::from_le_bytes([c[0], c[1], c[2], c[3]]);
            prev += i64::from((z >> 1) as i32 ^ -((z & 1) as i32));
            prev as usize
        })
        .collect();
    Some(tri)
}

/// Stores a scan's triangulation (a failure to write only costs a later rerun the time).
pub fn store(out: &Path, room: &str, scan: &str, lidar_hash: &str, tri: &[usize]) -> Result<()> {
    let mut raw = Vec::with_capacity(tri.len() * 4);
    let mut prev = 0i64;
    for &i in tri {
        let d = i as i64 - prev;
        prev = i as i64;
        let d = i32::try_from(d).map_err(|_| Error::Internal("triangulation index out of range".into()))?;
        raw.extend_from_slice(&(((d << 1) ^ (d >> 31)) as u32).to_le_bytes());
    }
    let packed = zstd::bulk::compress(&raw, 1).map_err(|e| Error::Internal(format!("zstd: {e}")))?;
    let key = key_of(lidar_hash);
    let mut bytes = Vec::with_capacity(packed.len() + 64);
    bytes.extend_from_slice(MAGIC);
    bytes.extend_from_slice(&(key.len() as u32).to_le_bytes());
    bytes.extend_from_slice(key.as_bytes());
    bytes.extend_from_slice(&(tri.len() as u64).to_le_bytes());
    bytes.extend_from_slice(&packed);
    crate::sink::write_bytes(&path(out, room, scan), &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_key_check() {
        let dir = tempfile::tempdir().unwrap();
        let tri: Vec<usize> = vec![0, 1, 2, 2, 1, 3, 100_000, 5, 99_999, 7, 7, 0];
        store(dir.path(), "room00", "s000", "abc", &tri).unwrap();
        assert_eq!(load(dir.path(), "room00", "s000", "abc"), Some(tri));
        assert_eq!(load(dir.path(), "room00", "s000", "abd"), None, "another LiDAR file");
        assert_eq!(load(dir.path(), "room00", "s001", "abc"), None, "no entry");
        std::fs::write(path(dir.path(), "room00", "s000"), b"TFTRI1\ngarbage").unwrap();
        assert_eq!(load(dir.path(), "room00", "s000", "abc"), None, "a damaged entry");
    }
}
