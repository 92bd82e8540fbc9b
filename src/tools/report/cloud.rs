//! The report's point cloud: a uniform subsample of a run's points, quantised, one binary
//! chunk per room (docs/report.md, "The cloud files").
//!
//! Each point gets a 64-bit key from (room, scan, point) alone; a run keeps the points whose
//! key falls below a threshold and orders each room's by key, so any prefix of a room's chunk
//! is a uniform subsample of it (the viewer's levels of detail are prefixes) and the same run
//! always gives the same bytes. Columns, one after the other, each little-endian:
//!
//! | column | type | count | meaning |
//! |---|---|---|---|
//! | `point` | u32 | n | row of the point in its scan's partition |
//! | `position` | u16 | 3n | x, y, z: `lo + q / 65535 · span` (the room's box, in `meta.js`) |
//! | `temperature` | u16 | n | 0: null; else `t_lo + (q − 1) / 65534 · (t_hi − t_lo)` °C |
//! | `scan` | u16 | n | index into the room's scan names |
//! | `emissivity` | u16 | n | `q / 10000` |
//! | `range` | u16 | n | distance from the LiDAR, `q` mm (65535: 65.535 m or more) |
//! | `rgb` | u8 | 3n | colour (0 where the RGB camera does not see the point) |
//! | `flags` | u8 | n | bit 0: RGB visible, bit 1: TIR visible |
/// Bytes per point of a chunk.
pub const BYTES_PER_POINT: usize = 4 + 6 + 2 + 2 + 2 + 2 + 3 + 1;

/// A point kept for the report, before quantisation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kept {
    /// Sampling key (the chunk's order).
    pub key: u64,
    /// Index of the scan in the room's scan list.
    pub scan: u16,
    /// Row in the scan's partition.
    pub point: u32,
    /// Room-frame position, metres.
    pub xyz: [f64; 3],
    /// Temperature, °C.
    pub temperature_c: Option<f32>,
    /// Colour (zeros when not RGB-visible).
    pub rgb: [u8; 3],
    /// Bit 0 RGB visible, bit 1 TIR visible.
    pub flags: u8,
    /// Emissivity.
    pub emissivity: f32,
    /// Range from the LiDAR, metres.
    pub range_m: f32,
}

/// SplitMix64's finaliser: a bijection of u64 whose output bits all depend on every input bit.
pub fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The sampling key of a point: depends on the names of its room and scan and on its row,
/// not on the order the scans are read in.
pub fn key(room: &str, scan: &str, point: u32) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for b in room.bytes().chain([0u8]).chain(scan.bytes()) {
        h = (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3);
    }
    mix(h ^ mix(point as u64))
}

/// The key threshold that keeps about `max` of `total` points (all of them when `max ≥ total`).
pub fn threshold(max: u64, total: u64) -> u64 {
    if max >= total || total == 0 {
        return u64::MAX;
    }
    ((max as f64 / total as f64) * u64::MAX as f64) as u64
}

/// Quantisation of a temperature over `[lo, hi]` (0 is null).
pub fn quantise_temperature(t: Option<f32>, lo: f64, hi: f64) -> u16 {
    match t {
        Some(t) if t.is_finite() => (1.0 + ((t as f64 - lo) / (hi - lo).max(1e-9) * 65534.0).round().clamp(0.0, 65534.0)) as u16,
        _ => 0,
    }
}

/// The temperature a quantised value stands for.
pub fn temperature(q: u16, lo: f64, hi: f64) -> Option<f64> {
    (q != 0).then(|| lo + (q as f64 - 1.0) / 65534.0 * (hi - lo))
}

/// The room's box: lower corner and span (each side at least 1 mm).
pub fn bounds(points: &[Kept]) -> ([f64; 3], [f64; 3]) {
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for p in points {
        for k in 0..3 {
            lo[k] = lo[k].min(p.xyz[k]);
            hi[k] = hi[k].max(p.xyz[k]);
        }
    }
    if points.is_empty() {
        return ([0.0; 3], [1.0; 3]);
    }
    (lo, [0, 1, 2].map(|k| (hi[k] - lo[k]).max(1e-3)))
}

/// Encodes a room's kept points (sorted by key) into a chunk (module doc).
pub fn encode(points: &[Kept], lo: [f64; 3], span: [f64; 3], t_range: [f64; 2]) -> Vec<u8> {
    let n = points.len();
    let mut out = Vec::with_capacity(n * BYTES_PER_POINT);
    out.extend(points.iter().flat_map(|p| p.point.to_le_bytes()));
    for p in points {
        for k in 0..3 {
            let q = ((p.xyz[k] - lo[k]) / span[k] * 65535.0).round().clamp(0.0, 65535.0) as u16;
            out.extend(q.to_le_bytes());
        }
    }
    out.extend(points.iter().flat_map(|p| quantise_temperature(p.temperature_c, t_range[0], t_range[1]).to_le_bytes()));
    out.extend(points.iter().flat_map(|p| p.scan.to_le_bytes()));
    out.extend(points.iter().flat_map(|p| ((p.emissivity as f64 * 10000.0).round().clamp(0.0, 65535.0) as u16).to_le_bytes()));
    out.extend(points.iter().flat_map(|p| ((p.range_m as f64 * 1000.0).round().clamp(0.0, 65535.0) as u16).to_le_bytes()));
    out.extend(points.iter().flat_map(|p| p.rgb));
    out.extend(points.iter().map(|p| p.flags));
    debug_assert_eq!(out.len(), n * BYTES_PER_POINT);
    out
}

/// A temperature histogram over fixed bins.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Histogram {
    /// Lower edge of the first bin, °C.
    pub lo_c: f64,
    /// Bin width, K.
    pub step_k: f64,
    /// Points per bin.
    pub counts: Vec<u64>,
}

impl Histogram {
    /// `bins` empty bins over `[lo, hi]`.
    pub fn new(lo: f64, hi: f64, bins: usize) -> Self {
        Self { lo_c: lo, step_k: (hi - lo).max(1e-6) / bins as f64, counts: vec![0; bins] }
    }

    /// Counts a temperature (values outside go to the end bins).
    pub fn add(&mut self, t: f64) {
        let i = ((t - self.lo_c) / self.step_k).floor().clamp(0.0, (self.counts.len() - 1) as f64) as usize;
        self.counts[i] += 1;
    }

    /// The `q` quantile (0…1), linear within its bin; None when empty.
    pub fn quantile(&self, q: f64) -> Option<f64> {
        let n: u64 = self.counts.iter().sum();
        if n == 0 {
            return None;
        }
        let want = q.clamp(0.0, 1.0) * n as f64;
        let mut below = 0.0;
        for (i, &c) in self.counts.iter().enumerate() {
            let c = c as f64;
            if c > 0.0 && below + c >= want {
                return Some(self.lo_c + self.step_k * (i as f64 + ((want - below) / c).clamp(0.0, 1.0)));
            }
            below += c;
        }
        Some(self.lo_c + self.step_k * self.counts.len() as f64)
    }

    /// Adds another histogram of the same bins.
    pub fn merge(&mut self, o: &Histogram) {
        for (a, b) in self.counts.iter_mut().zip(&o.counts) {
            *a += b;
        }
    }
}

/// Percentiles `qs` of a sample (nearest rank), or None when empty.
pub fn percentiles(values: &mut [f32], qs: &[f64]) -> Option<Vec<f32>> {
    if values.is_empty() {
        return None;
    }
    values.sort_unstable_by(f32::total_cmp);
    Some(qs.iter().map(|q| values[((values.len() - 1) as f64 * q).round() as usize]).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kept(i: u32) -> Kept {
        Kept {
            key: key("r", "s", i),
            scan: (i % 3) as u16,
            point: i,
            xyz: [i as f64 * 0.01, -2.0 + i as f64 * 0.003, 1.5],
            temperature_c: if i.is_multiple_of(4) { None } else { Some(18.0 + i as f32 * 0.01) },
            rgb: [i as u8, 2, 3],
            flags: (i % 4) as u8,
            emissivity: 0.93,
            range_m: 3.25,
        }
    }

    #[test]
    fn chunks_decode_to_their_points_within_a_quantisation_step() {
        let pts: Vec<Kept> = (0..500).map(kept).collect();
        let (lo, span) = bounds(&pts);
        let t = [10.0, 40.0];
        let bytes = encode(&pts, lo, span, t);
        let n = pts.len();
        assert_eq!(bytes.len(), n * BYTES_PER_POINT);
        let u16_at = |off: usize, i: usize| u16::from_le_bytes([bytes[off + 2 * i], bytes[off + 2 * i + 1]]);
        let (pos, temp) = (4 * n, 10 * n);
        for (i, p) in pts.iter().enumerate() {
            assert_eq!(u32::from_le_bytes(bytes[4 * i..4 * i + 4].try_into().unwrap()), p.point);
            for k in 0..3 {
                let x = lo[k] + u16_at(pos, 3 * i + k) as f64 / 65535.0 * span[k];
                assert!((x - p.xyz[k]).abs() <= span[k] / 65535.0, "axis {k} of point {i}");
            }
            match (temperature(u16_at(temp, i), t[0], t[1]), p.temperature_c) {
                (Some(a), Some(b)) => assert!((a - b as f64).abs() <= 30.0 / 65534.0),
                (None, None) => {}
                other => panic!("point {i}: {other:?}"),
            }
            assert_eq!(u16_at(12 * n, i), p.scan);
            assert_eq!(u16_at(14 * n, i), 9300);
            assert_eq!(u16_at(16 * n, i), 3250);
            assert_eq!(bytes[18 * n + 3 * i], p.rgb[0]);
            assert_eq!(bytes[21 * n + i], p.flags);
        }
    }

    #[test]
    fn the_threshold_keeps_a_uniform_share_and_prefixes_stay_uniform() {
        let total = 200_000u32;
        let thr = threshold(20_000, total as u64);
        let kept: Vec<u32> = (0..total).filter(|&i| key("room00", "s001", i) < thr).collect();
        assert!((kept.len() as f64 - 20_000.0).abs() < 600.0, "{}", kept.len());
        // The kept rows are spread over the scan: each tenth of it holds about a tenth.
        for d in 0..10 {
            let inside = kept.iter().filter(|&&i| i / (total / 10) == d).count();
            assert!((inside as f64 - kept.len() as f64 / 10.0).abs() < 250.0, "decile {d}: {inside}");
        }
        assert_eq!(threshold(10, 5), u64::MAX);
        assert_ne!(key("a", "bc", 1), key("ab", "c", 1));
    }

    #[test]
    fn histogram_bins_clamp_at_the_ends() {
        let mut h = Histogram::new(0.0, 10.0, 10);
        for t in [-5.0, 0.0, 0.99, 5.5, 10.0, 99.0] {
            h.add(t);
        }
        assert_eq!(h.counts, vec![3, 0, 0, 0, 0, 1, 0, 0, 0, 2]);
    }

    #[test]
    fn quantiles_of_a_histogram_are_within_a_bin_of_the_sample() {
        let t: Vec<f64> = (0..10_000).map(|i| 12.0 + 30.0 * ((i as f64 * 0.618_034) % 1.0).powi(2)).collect();
        let mut h = Histogram::new(10.0, 45.0, 80);
        for &v in &t {
            h.add(v);
        }
        let mut s = t.clone();
        s.sort_by(f64::total_cmp);
        for q in [0.01, 0.25, 0.5, 0.9, 0.99] {
            let exact = s[((s.len() - 1) as f64 * q).round() as usize];
            assert!((h.quantile(q).unwrap() - exact).abs() <= h.step_k, "q {q}: {} vs {exact}", h.quantile(q).unwrap());
        }
        assert_eq!(Histogram::new(0.0, 1.0, 4).quantile(0.5), None);
    }
}
