//! The surface-weight cache: the area weights of every element's points
//! ([`surface_weights`]), a function of the points' geometry alone (positions, scans, scan
//! origins and spacings), kept beside the output in `DIR/.thermoflow/weights/<room>.bin`. A
//! rerun that changes only temperatures (emissivity, reflected temperature, radiometry) or
//! only some elements then takes the unchanged elements' weights from there; those were the
//! costliest part of the element statistics (kd-tree queries and a normal per point).
//!
//! An entry's key is an XXH3-128 hash of thermoflow's version, the lineage version and the
//! element's samples in order (position, scan, origin and spacing bits), so an entry is used
//! only for exactly the samples it was computed from, and the cached weights are the bits a
//! fresh computation gives. The file holds the entries of the room's last run (stale ones go
//! when the room is written again); a missing, truncated or foreign file is an empty cache.
//!
//! Format: `TFWGT1\n`, the number of entries (u64 LE), then per entry the key (16 bytes LE),
//! the number of weights (u64 LE) and the weights (f64 LE).
use crate::error::Result;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use thermoflow_operators::elements::{density_weights, surface_weights, Sample};

const MAGIC: &[u8] = b"TFWGT1\n";

/// The cache file of a room.
pub fn path(out: &Path, room: &str) -> PathBuf {
    out.join(".thermoflow").join("weights").join(format!("{room}.bin"))
}

/// The key of an element's samples.
pub fn key(samples: &[Sample]) -> u128 {
    let mut h = twox_hash::XxHash3_128::new();
    h.write(format!("{} {}", env!("CARGO_PKG_VERSION"), crate::incremental::lineage::LINEAGE_VERSION).as_bytes());
    h.write(&(samples.len() as u64).to_le_bytes());
    let mut buf = Vec::with_capacity(64);
    for s in samples {
        buf.clear();
        for v in s.position.iter().chain(&s.origin).chain(std::iter::once(&s.spacing_rad)) {
            buf.extend(v.to_bits().to_le_bytes());
        }
        buf.extend(s.scan.to_le_bytes());
        h.write(&buf);
    }
    h.finish_128()
}

/// A room's weights: those of its last run, and those this run used (to be stored).
#[derive(Debug, Default)]
pub struct Weights {
    old: HashMap<u128, Vec<f64>>,
    used: Vec<(u128, Vec<f64>)>,
    /// Elements whose weights came from the cache.
    pub hits: usize,
    /// Weights from the cells the points occupy ([`density_weights`] with cells of this
    /// side, metres: image-based rooms) instead of the LiDAR footprints ([`surface_weights`]).
    pub density_cell_m: Option<f64>,
}

impl Weights {
    /// The room's cache as its last run left it (empty when there is none or it is unreadable).
    pub fn load(out: &Path, room: &str) -> Weights {
        let old = std::fs::read(path(out, room)).ok().and_then(|b| parse(&b)).unwrap_or_default();
        Weights { old, used: Vec::new(), hits: 0, density_cell_m: None }
    }

    /// An empty cache (nothing is read or kept).
    pub fn none() -> Weights {
        Weights::default()
    }

    /// The surface weights of `samples`: cached when their key is, else computed.
    pub fn of(&mut self, samples: &[Sample]) -> Vec<f64> {
        let k = key(samples) ^ self.density_cell_m.map_or(0, |c| u128::from(c.to_bits()) << 1 | 1);
        let w = match self.old.remove(&k) {
            Some(w) if w.len() == samples.len() => {
                self.hits += 1;
                w
            }
            _ if self.density_cell_m.is_some() => density_weights(samples, self.density_cell_m.unwrap_or_default()),
            _ => surface_weights(samples),
        };
        self.used.push((k, w.clone()));
        w
    }

    /// Writes the weights this run used as the room's cache (aside, then renamed).
    pub fn store(&self, out: &Path, room: &str) -> Result<()> {
        let n: usize = self.used.iter().map(|(_, w)| 24 + 8 * w.len()).sum();
        let mut bytes = Vec::with_capacity(MAGIC.len() + 8 + n);
        bytes.extend(MAGIC);
        bytes.extend((self.used.len() as u64).to_le_bytes());
        for (k, w) in &self.used {
            bytes.extend(k.to_le_bytes());
            bytes.extend((w.len() as u64).to_le_bytes());
            for v in w {
                bytes.extend(v.to_le_bytes());
            }
        }
        crate::output::sink::write_bytes(&path(out, room), &bytes)
    }
}

fn parse(bytes: &[u8]) -> Option<HashMap<u128, Vec<f64>>> {
    let mut rest = bytes.strip_prefix(MAGIC)?;
    let mut take = |n: usize| -> Option<&[u8]> {
        let (head, tail) = (rest.get(..n)?, rest.get(n..)?);
        rest = tail;
        Some(head)
    };
    let count = u64::from_le_bytes(take(8)?.try_into().ok()?);
    let mut out = HashMap::new();
    for _ in 0..count {
        let k = u128::from_le_bytes(take(16)?.try_into().ok()?);
        let len = usize::try_from(u64::from_le_bytes(take(8)?.try_into().ok()?)).ok()?;
        let raw = take(len.checked_mul(8)?)?;
        out.insert(k, raw.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes"))).collect());
    }
    rest.is_empty().then_some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn patch(n: usize, scan: u32) -> Vec<Sample> {
        (0..n)
            .map(|i| Sample {
                position: [(i % 20) as f64 * 0.01, (i / 20) as f64 * 0.01 + 0.001 * (i % 3) as f64, 2.5],
                temperature_c: Some(30.0),
                scan,
                origin: [0.0, 0.0, 1.4],
                spacing_rad: 0.004,
            })
            .collect()
    }

    #[test]
    fn round_trip_reuses_exactly_the_same_samples() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (patch(400, 0), patch(300, 1));
        let mut first = Weights::load(dir.path(), "r");
        let (wa, wb) = (first.of(&a), first.of(&b));
        assert_eq!(first.hits, 0);
        first.store(dir.path(), "r").unwrap();

        // Same samples: cached, bit for bit what a computation gives.
        let mut second = Weights::load(dir.path(), "r");
        assert_eq!(second.of(&a), wa);
        assert_eq!(second.hits, 1);
        assert_eq!(wa, surface_weights(&a));
        // A temperature is not part of the key; a moved point or another scan is.
        let mut warmer = b.clone();
        warmer[7].temperature_c = Some(41.0);
        assert_eq!(second.of(&warmer), wb);
        assert_eq!(second.hits, 2);
        let mut moved = b.clone();
        moved[7].position[2] += 1e-9;
        let mut other_scan = b.clone();
        other_scan[0].scan = 5;
        assert_ne!(key(&moved), key(&b));
        assert_ne!(key(&other_scan), key(&b));
        assert_eq!(second.of(&moved), surface_weights(&moved));
        assert_eq!(second.hits, 2);
        second.store(dir.path(), "r").unwrap();

        // The file holds what the last run used.
        let third = Weights::load(dir.path(), "r");
        assert_eq!(third.old.len(), 3);
        // Truncated or foreign files are empty caches.
        let p = path(dir.path(), "r");
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() - 3]).unwrap();
        assert!(Weights::load(dir.path(), "r").old.is_empty());
        std::fs::write(&p, b"TFMESH1\n").unwrap();
        assert!(Weights::load(dir.path(), "r").old.is_empty());
    }
}
