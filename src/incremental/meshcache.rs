//! The mesh cache: a scan's Delaunay triangulation (the costly half of its surface mesh, a
//! function of its LiDAR points alone, made when the points come in no scan-line order) and
//! the mesh derived from it, kept beside the output in
//! `DIR/.thermoflow/mesh/<room>/<scan>.tri`, so a rerun that projects again (a camera's
//! calibration or visibility parameters changed) neither triangulates nor derives the mesh
//! again. The loader reads an entry with the scan's files; a rerun's workers then start at
//! the projection. An entry names the content hash of the LiDAR file it was made from and
//! thermoflow's version; any other entry is ignored and rewritten. The derived mesh also
//! depends on the longest edge and the point spacing: with other values only the
//! triangulation is used. Entries are written aside and renamed, as every output.
//!
//! Format: `TFMESH4\n`, the key's length (u32 LE) and bytes, how the triangulation was made
//! (one byte: 0 Delaunay, 1 scan lines), its length (u64 LE), then for Delaunay the length of
//! its packed bytes (u64 LE) and zstd of the index deltas (zigzag, u32 LE: neighbouring
//! triangles share vertices, so the deltas are small), for scan lines the lines and the
//! zipper's choices ([`ZipSteps::to_bytes`], about a bit per triangle), from which the loader
//! makes the triangulation again without testing a triangle (an entry whose count differs is
//! ignored). Then the mesh:
//! the longest edge and the spacing (f64 bits, u64 LE), the point count (u64 LE), zstd of one
//! bit per triangle (kept) and one bit per triangle (skirt), and the normals as they are (f32
//! LE, x y z per point): zstd packed them by a fifth only, for 1.7 ms of a scan's 120 k points.
//! About 1.5 MB per 120 k-point scan. An entry is written aside and renamed without an fsync:
//! it is a cache, and one torn by a crash fails the length checks and is made again.
use crate::error::{Error, Result};
use std::path::{Path, PathBuf};
use thermoflow_operators::triangulation::{Method, Triangulation, ZipSteps};
use thermoflow_operators::visibility::ScanMesh;

const MAGIC: &[u8] = b"TFMESH4\n";

/// The cache entry of a scan.
pub fn path(out: &Path, room: &str, scan: &str) -> PathBuf {
    out.join(".thermoflow").join("mesh").join(room).join(format!("{scan}.tri"))
}

fn key_of(lidar_hash: &str) -> String {
    format!("{} {lidar_hash}", env!("CARGO_PKG_VERSION"))
}

/// A scan's cached surface.
#[derive(Debug, Clone, PartialEq)]
pub struct Entry {
    /// The triangulation.
    pub triangulation: Triangulation,
    /// The mesh derived from it, with the longest edge (spacings) and point spacing (radians)
    /// it was derived with.
    pub mesh: Option<(f64, f64, ScanMesh)>,
}

impl Entry {
    /// The mesh for this longest edge and spacing, or the triangulation to derive it from.
    pub fn mesh_for(self, max_edge_spacings: f64, spacing_rad: f64) -> std::result::Result<ScanMesh, Triangulation> {
        match self.mesh {
            Some((e, s, m)) if e.to_bits() == max_edge_spacings.to_bits() && s.to_bits() == spacing_rad.to_bits() => Ok(m),
            _ => Err(self.triangulation),
        }
    }
}

/// Splits the first `n` bytes of `rest`.
fn take(rest: &mut &[u8], n: usize) -> Option<Vec<u8>> {
    let (head, tail) = (rest.get(..n)?, rest.get(n..)?);
    *rest = tail;
    Some(head.to_vec())
}

fn take_u64(rest: &mut &[u8]) -> Option<u64> {
    take(rest, 8).map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")))
}

fn unpack(rest: &mut &[u8], raw_len: usize) -> Option<Vec<u8>> {
    let packed = take_u64(rest)? as usize;
    let raw = zstd::bulk::decompress(&take(rest, packed)?, raw_len).ok()?;
    (raw.len() == raw_len).then_some(raw)
}

fn pack(out: &mut Vec<u8>, raw: &[u8]) -> Result<()> {
    let packed = zstd::bulk::compress(raw, 1).map_err(|e| Error::Internal(format!("zstd: {e}")))?;
    out.extend_from_slice(&(packed.len() as u64).to_le_bytes());
    out.extend_from_slice(&packed);
    Ok(())
}

/// The cached surface of a scan whose LiDAR file hashes to `lidar_hash`, if any; `xyz` are
/// the scan's LiDAR points.
pub fn load(out: &Path, room: &str, scan: &str, lidar_hash: &str, xyz: &[[f64; 3]]) -> Option<Entry> {
    let bytes = std::fs::read(path(out, room, scan)).ok()?;
    let mut rest = bytes.strip_prefix(MAGIC)?;
    let len = u32::from_le_bytes(take(&mut rest, 4)?.try_into().ok()?) as usize;
    if take(&mut rest, len)? != key_of(lidar_hash).as_bytes() {
        return None;
    }
    let method = take(&mut rest, 1)?[0];
    let n = take_u64(&mut rest)? as usize;
    // A scan-line triangulation is made again only once the entry has proved whole.
    enum Stored {
        Indices(Vec<usize>),
        Steps(ZipSteps),
    }
    let stored = match method {
        0 => {
            let raw = unpack(&mut rest, n.checked_mul(4)?)?;
            let mut prev = 0i64;
            let indices = raw
                .chunks_exact(4)
                .map(|c| {
                    let z = u32::from_le_bytes([c[0], c[1], c[2], c[3]]);
                    prev += i64::from((z >> 1) as i32 ^ -((z & 1) as i32));
                    prev as usize
                })
                .collect();
            Stored::Indices(indices)
        }
        1 => {
            let (z, tail) = ZipSteps::from_bytes(rest)?;
            rest = tail;
            Stored::Steps(z)
        }
        _ => return None,
    };
    let edge = f64::from_bits(take_u64(&mut rest)?);
    let spacing = f64::from_bits(take_u64(&mut rest)?);
    let points = take_u64(&mut rest)? as usize;
    let tris = n / 3;
    let bits = tris.div_ceil(8);
    let raw = unpack(&mut rest, 2 * bits)?;
    let normals = take(&mut rest, points.checked_mul(12)?)?;
    if points != xyz.len() || !rest.is_empty() {
        return None;
    }
    let triangulation = match stored {
        Stored::Indices(indices) => Triangulation { indices, steps: None },
        Stored::Steps(z) => z.replay(points).filter(|t| t.indices.len() == n)?,
    };
    if triangulation.indices.iter().any(|&i| i >= points) {
        return None;
    }
    let bit = |b: &[u8], i: usize| b[i / 8] >> (i % 8) & 1 == 1;
    let (keep, skirt) = (&raw[..bits], &raw[bits..]);
    let mut mesh = ScanMesh { silhouette: vec![false; points], ..Default::default() };
    for (i, t) in triangulation.indices.chunks_exact(3).enumerate() {
        let t3 = [t[0] as u32, t[1] as u32, t[2] as u32];
        if bit(keep, i) {
            mesh.triangles.push(t3);
        } else {
            t.iter().for_each(|&v| mesh.silhouette[v] = true);
            if bit(skirt, i) {
                mesh.skirts.push(t3);
            }
        }
    }
    let f = |b: &[u8]| f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
    mesh.normals = normals.chunks_exact(12).map(|n| [f(&n[..4]), f(&n[4..8]), f(&n[8..])]).collect();
    Some(Entry { triangulation, mesh: Some((edge, spacing, mesh)) })
}

/// Stores a scan's triangulation (a Delaunay one's indices, a scan-line one's steps) and the
/// mesh derived from it (`mesh_from_triangulation` of it with this longest edge and
/// spacing). A failure to write only costs a later rerun the time.
pub fn store(
    out: &Path,
    room: &str,
    scan: &str,
    lidar_hash: &str,
    triangulation: &Triangulation,
    mesh: (f64, f64, &ScanMesh),
) -> Result<()> {
    let tri = &triangulation.indices;
    let key = key_of(lidar_hash);
    let mut bytes = Vec::with_capacity(tri.len() * 2 + 64);
    bytes.extend_from_slice(MAGIC);
    bytes.extend_from_slice(&(key.len() as u32).to_le_bytes());
    bytes.extend_from_slice(key.as_bytes());
    bytes.push(match triangulation.method() {
        Method::Delaunay => 0,
        Method::ScanLines => 1,
    });
    bytes.extend_from_slice(&(tri.len() as u64).to_le_bytes());
    if let Some(steps) = &triangulation.steps {
        bytes.extend_from_slice(&steps.to_bytes());
    } else {
        let mut raw = Vec::with_capacity(tri.len() * 4);
        let mut prev = 0i64;
        for &i in tri {
            let d = i as i64 - prev;
            prev = i as i64;
            let d = i32::try_from(d).map_err(|_| Error::Internal("triangulation index out of range".into()))?;
            raw.extend_from_slice(&(((d << 1) ^ (d >> 31)) as u32).to_le_bytes());
        }
        pack(&mut bytes, &raw)?;
    }
    // The kept triangles and the skirts appear in the triangulation's order.
    let (edge, spacing, mesh) = mesh;
    let tris = tri.len() / 3;
    let bits = tris.div_ceil(8);
    let points = mesh.normals.len();
    let mut raw = vec![0u8; 2 * bits];
    let (mut kept, mut skirts) = (mesh.triangles.iter().peekable(), mesh.skirts.iter().peekable());
    for (i, t) in tri.chunks_exact(3).enumerate() {
        let t3 = [t[0] as u32, t[1] as u32, t[2] as u32];
        if kept.next_if(|k| **k == t3).is_some() {
            raw[i / 8] |= 1 << (i % 8);
        } else if skirts.next_if(|s| **s == t3).is_some() {
            raw[bits + i / 8] |= 1 << (i % 8);
        }
    }
    if kept.next().is_some() || skirts.next().is_some() || mesh.silhouette.len() != points {
        return Err(Error::Internal("the mesh is not derived from this triangulation".into()));
    }
    bytes.extend_from_slice(&edge.to_bits().to_le_bytes());
    bytes.extend_from_slice(&spacing.to_bits().to_le_bytes());
    bytes.extend_from_slice(&(points as u64).to_le_bytes());
    pack(&mut bytes, &raw)?;
    // The normals as little-endian f32 triples, written in place (a 4-byte append per value
    // was most of storing a mesh).
    let start = bytes.len();
    bytes.resize(start + 12 * points, 0);
    for (out, n) in bytes[start..].chunks_exact_mut(12).zip(&mesh.normals) {
        for (o, v) in out.chunks_exact_mut(4).zip(n) {
            o.copy_from_slice(&v.to_le_bytes());
        }
    }
    write_unsynced(&path(out, room, scan), &bytes)
}

/// Writes `bytes` aside and renames them to `path`, without an fsync (see the module's doc).
fn write_unsynced(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| Error::output(dir, e))?;
    }
    let tmp = crate::output::sink::temp_path(path);
    let written = std::fs::write(&tmp, bytes).and_then(|()| std::fs::rename(&tmp, path));
    written.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        Error::output(path, e)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use thermoflow_operators::triangulation::triangulate;
    use thermoflow_operators::visibility::{angular_spacing, mesh_from_triangulation};

    #[test]
    fn round_trip_and_key_check() {
        // A wall at 2 m with a box 1 m in front of part of it: kept triangles, skirts and
        // silhouettes; in scan order (scan lines) and shuffled (Delaunay).
        let mut pts = Vec::new();
        for i in -30..30 {
            for j in -20..20 {
                let (a, b) = (i as f64 * 0.01, j as f64 * 0.01);
                let d = if (0..10).contains(&i) && (0..10).contains(&j) { 1.0 } else { 2.0 };
                pts.push([a * d, b * d, d]);
            }
        }
        let mut shuffled = pts.clone();
        let mut rng = thermoflow_operators::rng::XorShift::new(5);
        for i in (1..shuffled.len()).rev() {
            shuffled.swap(i, (rng.unit() * (i + 1) as f64) as usize % (i + 1));
        }
        for (pts, method) in [(pts, Method::ScanLines), (shuffled, Method::Delaunay)] {
            let dir = tempfile::tempdir().unwrap();
            let tri = triangulate(&pts);
            assert_eq!(tri.method(), method);
            let spacing = angular_spacing(&pts);
            let mesh = mesh_from_triangulation(&pts, spacing, 8.0, &tri.indices);
            assert!(!mesh.skirts.is_empty() && mesh.silhouette.iter().any(|s| *s) && mesh.triangles.len() < tri.indices.len() / 3);
            store(dir.path(), "room00", "s000", "abc", &tri, (8.0, spacing, &mesh)).unwrap();
            let entry = load(dir.path(), "room00", "s000", "abc", &pts).unwrap();
            assert_eq!(entry.triangulation, tri);
            assert_eq!(entry.clone().mesh_for(8.0, spacing), Ok(mesh));
            assert_eq!(entry.mesh_for(6.0, spacing), Err(tri), "another longest edge: the triangulation only");
            assert_eq!(load(dir.path(), "room00", "s000", "abd", &pts), None, "another LiDAR file");
            assert_eq!(load(dir.path(), "room00", "s001", "abc", &pts), None, "no entry");
            assert_eq!(load(dir.path(), "room00", "s000", "abc", &pts[1..]), None, "other points");
            let bytes = std::fs::read(path(dir.path(), "room00", "s000")).unwrap();
            std::fs::write(path(dir.path(), "room00", "s000"), &bytes[..bytes.len() - 9]).unwrap();
            assert_eq!(load(dir.path(), "room00", "s000", "abc", &pts), None, "a truncated entry");
            std::fs::write(path(dir.path(), "room00", "s000"), b"TFMESH1\ngarbage").unwrap();
            assert_eq!(load(dir.path(), "room00", "s000", "abc", &pts), None, "an entry of an older format");
        }
    }
}
