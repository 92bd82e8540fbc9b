//! The surface-weight cache: the area weights of every element's points
//! ([`surface_weights`]), a function of the points' geometry alone (positions, scans, scan
//! origins and spacings), kept beside the output in `DIR/.thermoflow/weights/<room>.bin`. A
//! rerun takes a point's weight from there when nothing it depends on changed, and computes
//! the others: those were the costliest part of the element statistics (kd-tree queries and
//! a normal per point). A rerun that changes only temperatures keeps every weight; one that
//! moves a camera (its extrinsics) changes a few points of each element (what the camera sees,
//! which points are selected), and only the weights near those are computed again.
//!
//! A point's weight depends on the element's samples within its reach
//! ([`SurfaceWeight::reach_m2`]: 1.5 footprints, or its 10 nearest neighbours where fewer lie
//! that close), so it is taken over when the point was in an element of the last run at the
//! same place and none of the samples by which that element and the new one differ lies
//! within the reach ([`surface_weights_reusing`]), whatever the samples' order (a weight
//! whose neighbours tie in distance has no reach); the taken weights are the bits a fresh
//! computation gives (`cargo test -p thermoflow-operators reused_weights`). Samples match by
//! an XXH3-128 hash of thermoflow's version, the lineage version and the sample (position,
//! origin and spacing bits, scan). Image-based rooms' cell weights ([`density_weights`])
//! depend on the whole element and are kept by element, under the hash of all its samples.
//! The file holds the elements of the room's last run; a missing, truncated or foreign file
//! is an empty cache.
//!
//! Format: `TFWGT2\n`, the number of elements (u64 LE), then per element a kind byte and
//! - 1 (surface weights): the number of samples (u64 LE), then per sample its key (16 bytes
//!   LE), position (3 × f64 LE), weight and reach (f64 LE);
//! - 0 (cell weights): the element's key (16 bytes LE), the number of weights (u64 LE) and
//!   the weights (f64 LE).
use crate::error::Result;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use thermoflow_operators::elements::{density_weights, surface_weights_reusing, Sample, SurfaceWeight};

const MAGIC: &[u8] = b"TFWGT2\n";

/// Earlier elements a new element may take weights from at most (each adds a pass over its
/// samples); beyond that its weights are computed.
const MAX_SOURCES: usize = 8;

/// The cache file of a room.
pub fn path(out: &Path, room: &str) -> PathBuf {
    out.join(".thermoflow").join("weights").join(format!("{room}.bin"))
}

fn hasher() -> twox_hash::XxHash3_128 {
    static VERSION: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    let version = VERSION.get_or_init(|| format!("{} {}", env!("CARGO_PKG_VERSION"), crate::incremental::lineage::LINEAGE_VERSION));
    let mut h = twox_hash::XxHash3_128::new();
    h.write(version.as_bytes());
    h
}

/// The key of an element's samples in order, from their keys.
fn element_key(keys: &[u128]) -> u128 {
    let mut h = twox_hash::XxHash3_128::new();
    for k in keys {
        h.write(&k.to_le_bytes());
    }
    h.finish_128()
}

/// Hashes the cache's keys, themselves hashes, by their low 64 bits.
#[derive(Default)]
struct KeyHasher(u64);

impl std::hash::Hasher for KeyHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for b in bytes {
            self.0 = self.0.rotate_left(8) ^ u64::from(*b);
        }
    }
    fn write_u128(&mut self, k: u128) {
        self.0 = k as u64;
    }
}

type KeyMap<V> = HashMap<u128, V, std::hash::BuildHasherDefault<KeyHasher>>;

fn write_sample(h: &mut twox_hash::XxHash3_128, s: &Sample, buf: &mut Vec<u8>) {
    buf.clear();
    for v in s.position.iter().chain(&s.origin).chain(std::iter::once(&s.spacing_rad)) {
        buf.extend(v.to_bits().to_le_bytes());
    }
    buf.extend(s.scan.to_le_bytes());
    h.write(buf);
}

/// The key of an element's samples (cell weights).
pub fn key(samples: &[Sample]) -> u128 {
    let mut h = hasher();
    h.write(&(samples.len() as u64).to_le_bytes());
    let mut buf = Vec::with_capacity(64);
    for s in samples {
        write_sample(&mut h, s, &mut buf);
    }
    h.finish_128()
}

/// The key of one sample (surface weights): one pass over its 60 bytes, seeded by the
/// versions (a hasher set up per sample was a third of a temperature rerun's cache time).
pub fn sample_key(s: &Sample) -> u128 {
    static SEED: std::sync::OnceLock<u64> = std::sync::OnceLock::new();
    let seed = *SEED.get_or_init(|| hasher().finish_128() as u64);
    let mut buf = [0u8; 60];
    for (o, v) in buf.chunks_exact_mut(8).zip(s.position.iter().chain(&s.origin).chain(std::iter::once(&s.spacing_rad))) {
        o.copy_from_slice(&v.to_bits().to_le_bytes());
    }
    buf[56..].copy_from_slice(&s.scan.to_le_bytes());
    twox_hash::XxHash3_128::oneshot_with_seed(seed, &buf)
}

/// An element's samples and surface weights, as a run used them.
#[derive(Debug, Clone, Default, PartialEq)]
struct Element {
    keys: Vec<u128>,
    positions: Vec<[f64; 3]>,
    weights: Vec<SurfaceWeight>,
}

#[derive(Debug, Clone, PartialEq)]
enum Entry {
    Surface(Element),
    Cells(u128, Vec<f64>),
}

/// A room's weights: those of its last run, and those this run used (to be stored).
#[derive(Debug, Default)]
pub struct Weights {
    /// The last run's elements with surface weights.
    old: Vec<Element>,
    /// Their keys ([`element_key`]) → their place in `old`.
    whole: KeyMap<u32>,
    /// A sample's key → its element in `old` and its place there; made when an element is
    /// not one of the last run's whole.
    index: Option<KeyMap<(u32, u32)>>,
    /// The last run's cell weights by element key.
    old_cells: HashMap<u128, Vec<f64>>,
    used: Vec<Entry>,
    /// Points whose weights came from the cache.
    pub hits: usize,
    /// Weights from the cells the points occupy ([`density_weights`] with cells of this
    /// side, metres: image-based rooms) instead of the LiDAR footprints ([`surface_weights`]).
    pub density_cell_m: Option<f64>,
}

impl Weights {
    /// The room's cache as its last run left it (empty when there is none or it is unreadable).
    pub fn load(out: &Path, room: &str) -> Weights {
        let entries = std::fs::read(path(out, room)).ok().and_then(|b| parse(&b)).unwrap_or_default();
        let mut w = Weights::default();
        for e in entries {
            match e {
                Entry::Surface(el) => {
                    w.whole.insert(element_key(&el.keys), w.old.len() as u32);
                    w.old.push(el);
                }
                Entry::Cells(k, v) => {
                    w.old_cells.insert(k, v);
                }
            }
        }
        w
    }

    /// An empty cache (nothing is read or kept).
    pub fn none() -> Weights {
        Weights::default()
    }

    /// The weights of an element's `samples`: taken from the cache where nothing they depend
    /// on changed, else computed.
    pub fn of(&mut self, samples: &[Sample]) -> Vec<f64> {
        if let Some(cell) = self.density_cell_m {
            let k = key(samples) ^ (u128::from(cell.to_bits()) << 1 | 1);
            let w = match self.old_cells.remove(&k) {
                Some(w) if w.len() == samples.len() => {
                    self.hits += w.len();
                    w
                }
                _ => density_weights(samples, cell),
            };
            self.used.push(Entry::Cells(k, w.clone()));
            return w;
        }
        let keys: Vec<u128> = samples.iter().map(sample_key).collect();
        // The same samples in the same order as an element of the last run: its weights.
        if let Some(old) = self.whole.get(&element_key(&keys)).map(|&e| &self.old[e as usize]).filter(|o| o.keys == keys) {
            self.hits += keys.len();
            let weights = old.weights.clone();
            let out = weights.iter().map(|w| w.weight).collect();
            self.used.push(Entry::Surface(Element { keys, positions: old.positions.clone(), weights }));
            return out;
        }
        let old = &self.old;
        let index = self.index.get_or_insert_with(|| {
            let mut index = KeyMap::default();
            for (e, el) in old.iter().enumerate() {
                for (j, k) in el.keys.iter().enumerate() {
                    index.insert(*k, (e as u32, j as u32));
                }
            }
            index
        });
        let at: Vec<Option<(u32, u32)>> = keys.iter().map(|k| index.get(k).copied()).collect();
        // The earlier elements the samples were in, in order of first appearance.
        let mut sources: Vec<u32> = Vec::new();
        let mut source_of: HashMap<u32, usize> = HashMap::new();
        for &(e, _) in at.iter().flatten() {
            source_of.entry(e).or_insert_with(|| {
                sources.push(e);
                sources.len() - 1
            });
        }
        if sources.len() > MAX_SOURCES {
            sources.clear();
            source_of.clear();
        }
        let source = |a: &Option<(u32, u32)>| a.and_then(|(e, j)| source_of.get(&e).map(|g| (*g, j)));
        // Per source, the samples only one of it and this element holds (a sample listed
        // twice here counts as new the second time).
        let mut changed: Vec<Vec<[f64; 3]>> = vec![Vec::new(); sources.len()];
        let mut held: Vec<Vec<bool>> = sources.iter().map(|&e| vec![false; self.old[e as usize].keys.len()]).collect();
        for (s, a) in samples.iter().zip(&at) {
            let mine = source(a);
            for g in 0..sources.len() {
                match mine {
                    Some((h, j)) if h == g && !held[g][j as usize] => held[g][j as usize] = true,
                    _ => changed[g].push(s.position),
                }
            }
        }
        for (g, &e) in sources.iter().enumerate() {
            let old = &self.old[e as usize];
            changed[g].extend(held[g].iter().zip(&old.positions).filter(|(h, _)| !**h).map(|(_, p)| *p));
        }
        let previous: Vec<Option<(SurfaceWeight, usize)>> =
            at.iter().map(|a| source(a).map(|(g, j)| (self.old[sources[g] as usize].weights[j as usize], g))).collect();
        let (weights, reused) = surface_weights_reusing(samples, &previous, &changed);
        self.hits += reused;
        let out = weights.iter().map(|w| w.weight).collect();
        self.used.push(Entry::Surface(Element { keys, positions: samples.iter().map(|s| s.position).collect(), weights }));
        out
    }

    /// Writes the weights this run used as the room's cache (aside, then renamed).
    pub fn store(&self, out: &Path, room: &str) -> Result<()> {
        let n: usize = self
            .used
            .iter()
            .map(|e| match e {
                Entry::Surface(el) => 9 + 56 * el.keys.len(),
                Entry::Cells(_, w) => 25 + 8 * w.len(),
            })
            .sum();
        let mut bytes = Vec::with_capacity(MAGIC.len() + 8 + n);
        bytes.extend(MAGIC);
        bytes.extend((self.used.len() as u64).to_le_bytes());
        for e in &self.used {
            match e {
                Entry::Surface(el) => {
                    bytes.push(1);
                    bytes.extend((el.keys.len() as u64).to_le_bytes());
                    let start = bytes.len();
                    bytes.resize(start + 56 * el.keys.len(), 0);
                    for (((out, k), p), w) in bytes[start..].chunks_exact_mut(56).zip(&el.keys).zip(&el.positions).zip(&el.weights) {
                        out[..16].copy_from_slice(&k.to_le_bytes());
                        for (o, v) in out[16..].chunks_exact_mut(8).zip(p.iter().chain([&w.weight, &w.reach_m2])) {
                            o.copy_from_slice(&v.to_le_bytes());
                        }
                    }
                }
                Entry::Cells(k, w) => {
                    bytes.push(0);
                    bytes.extend(k.to_le_bytes());
                    bytes.extend((w.len() as u64).to_le_bytes());
                    for v in w {
                        bytes.extend(v.to_le_bytes());
                    }
                }
            }
        }
        crate::output::sink::write_bytes(&path(out, room), &bytes)
    }
}

fn parse(bytes: &[u8]) -> Option<Vec<Entry>> {
    let mut rest = bytes.strip_prefix(MAGIC)?;
    let mut take = |n: usize| -> Option<&[u8]> {
        let (head, tail) = (rest.get(..n)?, rest.get(n..)?);
        rest = tail;
        Some(head)
    };
    let f64_at = |b: &[u8], i: usize| f64::from_le_bytes(b[8 * i..8 * i + 8].try_into().expect("8 bytes"));
    let count = u64::from_le_bytes(take(8)?.try_into().ok()?);
    let mut out = Vec::new();
    for _ in 0..count {
        match take(1)?[0] {
            1 => {
                let n = usize::try_from(u64::from_le_bytes(take(8)?.try_into().ok()?)).ok()?;
                let raw = take(n.checked_mul(56)?)?;
                let mut el = Element::default();
                for r in raw.chunks_exact(56) {
                    el.keys.push(u128::from_le_bytes(r[..16].try_into().ok()?));
                    let v = &r[16..];
                    el.positions.push([f64_at(v, 0), f64_at(v, 1), f64_at(v, 2)]);
                    el.weights.push(SurfaceWeight { weight: f64_at(v, 3), reach_m2: f64_at(v, 4) });
                }
                out.push(Entry::Surface(el));
            }
            0 => {
                let k = u128::from_le_bytes(take(16)?.try_into().ok()?);
                let len = usize::try_from(u64::from_le_bytes(take(8)?.try_into().ok()?)).ok()?;
                let raw = take(len.checked_mul(8)?)?;
                out.push(Entry::Cells(k, raw.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes"))).collect()));
            }
            _ => return None,
        }
    }
    rest.is_empty().then_some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use thermoflow_operators::elements::surface_weights;

    /// A patch of `n` samples 1 cm apart, each moved off the grid a little (no two neighbours
    /// of a sample at the same distance).
    fn patch(n: usize, scan: u32) -> Vec<Sample> {
        let mut rng = thermoflow_operators::rng::XorShift::new(u64::from(scan) + 3);
        (0..n)
            .map(|i| Sample {
                position: [(i % 20) as f64 * 0.01 + 0.002 * rng.unit(), (i / 20) as f64 * 0.01 + 0.002 * rng.unit(), 2.5],
                temperature_c: Some(30.0),
                scan,
                origin: [0.0, 0.0, 1.4],
                spacing_rad: 0.004,
            })
            .collect()
    }

    fn bits(w: &[f64]) -> Vec<u64> {
        w.iter().map(|v| v.to_bits()).collect()
    }

    #[test]
    fn round_trip_reuses_what_did_not_change() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (patch(400, 0), patch(300, 1));
        let mut first = Weights::load(dir.path(), "r");
        let (wa, wb) = (first.of(&a), first.of(&b));
        assert_eq!(first.hits, 0);
        assert_eq!(bits(&wa), bits(&surface_weights(&a)));
        first.store(dir.path(), "r").unwrap();

        // Same samples: all taken over, bit for bit what a computation gives.
        let mut second = Weights::load(dir.path(), "r");
        assert_eq!(bits(&second.of(&a)), bits(&wa));
        assert_eq!(second.hits, 400);
        // A temperature is not part of the key.
        let mut warmer = b.clone();
        warmer[7].temperature_c = Some(41.0);
        assert_eq!(bits(&second.of(&warmer)), bits(&wb));
        assert_eq!(second.hits, 700);
        // A moved point: its neighbours' weights are computed again, the rest taken over.
        let mut moved = b.clone();
        moved[7].position[2] += 1e-3;
        assert_ne!(sample_key(&moved[7]), sample_key(&b[7]));
        let before = second.hits;
        assert_eq!(bits(&second.of(&moved)), bits(&surface_weights(&moved)));
        let taken = second.hits - before;
        assert!(taken > 200 && taken < 300, "{taken} of 300 taken over");
        // Another scan, and the samples of both elements together.
        let mut other_scan = b.clone();
        other_scan[0].scan = 5;
        assert_eq!(bits(&second.of(&other_scan)), bits(&surface_weights(&other_scan)));
        let both: Vec<Sample> = a.iter().chain(&b).copied().collect();
        assert_eq!(bits(&second.of(&both)), bits(&surface_weights(&both)));
        // In another order: the same weights (no two neighbours of this jittered grid tie).
        let reversed: Vec<Sample> = a.iter().rev().copied().collect();
        let before = second.hits;
        let w_reversed = second.of(&reversed);
        assert_eq!(bits(&w_reversed), bits(&surface_weights(&reversed)));
        assert_eq!(bits(&w_reversed.into_iter().rev().collect::<Vec<_>>()), bits(&wa));
        assert!(second.hits > before);
        second.store(dir.path(), "r").unwrap();

        // The file holds what the last run used.
        let third = Weights::load(dir.path(), "r");
        assert_eq!(third.old.len(), 6);
        // Cell weights are kept by element.
        let mut cells = Weights::load(dir.path(), "r");
        cells.density_cell_m = Some(0.05);
        let wc = cells.of(&a);
        cells.store(dir.path(), "r").unwrap();
        let mut again = Weights::load(dir.path(), "r");
        again.density_cell_m = Some(0.05);
        assert_eq!(bits(&again.of(&a)), bits(&wc));
        assert_eq!(again.hits, 400);
        // Truncated or foreign files are empty caches.
        let p = path(dir.path(), "r");
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() - 3]).unwrap();
        assert!(Weights::load(dir.path(), "r").old_cells.is_empty());
        std::fs::write(&p, b"TFMESH1\n").unwrap();
        let w = Weights::load(dir.path(), "r");
        assert!(w.old.is_empty() && w.old_cells.is_empty());
    }
}
