//! Hot/cold selection (DESIGN §5, seed 002 §3.3): a point is *hot* (a thermal peak) or
//! *cold* (a valley) by absolute thresholds and by its difference to the median temperature
//! of its neighbourhood, optionally only inside a height band of the room frame.
//!
//! A hot point must also be warmer than the room's typical surface (the median of all its
//! cells' medians, below) by `room_delta_k`, and a cold one colder: an element stands out
//! from the room, not only from its neighbourhood. Without that test a stretch of ceiling
//! beside a large cooling panel is "hot": the panel fills most of the ceiling's neighbourhood
//! and pulls its median down by several kelvin.
//!
//! The neighbourhood median is taken over cells, not raw points, so that the dense patch
//! in front of the rig does not outvote the rest of the neighbourhood: the points are binned
//! into cubes of side `radius / 4`, each cube contributes the median of its points, and the
//! reference of a point is the median of those cube medians over the cubes whose centres lie
//! within `radius` of its own cube's centre.
//!
//! ```
//! use thermoflow_operators::selection::{select, Kind, SelectionParams};
//! // A 3 m × 3 m wall at 20 °C with a 0.4 m × 0.4 m hot patch at 35 °C.
//! let mut points = Vec::new();
//! let mut temps = Vec::new();
//! for i in 0..150 {
//!     for j in 0..150 {
//!         let (x, y) = (i as f64 * 0.02, j as f64 * 0.02);
//!         points.push([x, y, 0.0]);
//!         let hot = (1.3..1.7).contains(&x) && (1.3..1.7).contains(&y);
//!         temps.push(Some(if hot { 35.0 } else { 20.0 }));
//!     }
//! }
//! let kinds = select(&points, &temps, &SelectionParams::default());
//! let hot = kinds.iter().filter(|k| **k == Some(Kind::Hot)).count();
//! assert_eq!(hot, 20 * 20);
//! ```
use serde::{Deserialize, Serialize};
// foldhash: these maps are keyed by grid cells and point indices, hashed millions of times
// per room; SipHash showed in the profiles. No output depends on their order.
use foldhash::HashMap;

/// Default hot threshold relative to the neighbourhood median, kelvin. Lights, radiators
/// and supply pipes stand 5–30 K above their surroundings; walls vary by < 1.5 K over a metre.
pub const DEFAULT_HOT_DELTA_K: f64 = 2.5;
/// Default cold threshold below the neighbourhood median, kelvin (cooling panels and
/// chilled-water pipes: 4–12 K below).
pub const DEFAULT_COLD_DELTA_K: f64 = 2.5;
/// Default neighbourhood radius, metres: larger than the elements (0.6–1.2 m panels), so the
/// median is the background's.
pub const DEFAULT_NEIGHBOURHOOD_RADIUS_M: f64 = 1.0;
/// Default threshold against the room's typical surface temperature, kelvin (the same
/// margin as the neighbourhood's).
pub const DEFAULT_ROOM_DELTA_K: f64 = 2.5;
/// Cells per neighbourhood radius.
const CELLS_PER_RADIUS: f64 = 4.0;

/// Hot (peak) or cold (valley).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum Kind {
    /// Warmer than its neighbourhood (lights, radiators).
    Hot,
    /// Colder than its neighbourhood (cooling panels, chilled-water pipes).
    Cold,
}

impl Kind {
    /// "hot" or "cold", as in the elements table.
    pub fn as_str(self) -> &'static str {
        match self {
            Kind::Hot => "hot",
            Kind::Cold => "cold",
        }
    }
}

/// Parameters of the selection. A kind is selected when all its enabled tests pass; with
/// none enabled, nothing of that kind is selected.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SelectionParams {
    /// Hot when T − median ≥ this (K); None: no relative test.
    pub hot_delta_k: Option<f64>,
    /// Cold when median − T ≥ this (K); None: no relative test.
    pub cold_delta_k: Option<f64>,
    /// And a kind only when T is this far (K) from the room's median (hotter for hot, colder
    /// for cold); None: no room test.
    pub room_delta_k: Option<f64>,
    /// Hot only when T ≥ this (°C); None: no absolute test.
    pub hot_min_c: Option<f64>,
    /// Cold only when T ≤ this (°C); None: no absolute test.
    pub cold_max_c: Option<f64>,
    /// Neighbourhood radius of the median, metres.
    pub neighbourhood_radius_m: f64,
    /// Only points with z ≥ this (room frame, metres).
    pub z_min_m: Option<f64>,
    /// Only points with z ≤ this.
    pub z_max_m: Option<f64>,
}

impl Default for SelectionParams {
    fn default() -> Self {
        SelectionParams {
            hot_delta_k: Some(DEFAULT_HOT_DELTA_K),
            cold_delta_k: Some(DEFAULT_COLD_DELTA_K),
            room_delta_k: Some(DEFAULT_ROOM_DELTA_K),
            hot_min_c: None,
            cold_max_c: None,
            neighbourhood_radius_m: DEFAULT_NEIGHBOURHOOD_RADIUS_M,
            z_min_m: None,
            z_max_m: None,
        }
    }
}

impl SelectionParams {
    /// Whether the relative tests need the cells' medians.
    fn relative(&self) -> bool {
        self.hot_delta_k.is_some() || self.cold_delta_k.is_some() || self.room_delta_k.is_some()
    }

    /// The kind of a point of temperature `t` (°C) whose neighbourhood median is `median`, in
    /// a room whose median is `room` (°C).
    pub fn classify(&self, t: f64, median: f64, room: f64) -> Option<Kind> {
        let hot_enabled = self.hot_delta_k.is_some() || self.hot_min_c.is_some();
        let cold_enabled = self.cold_delta_k.is_some() || self.cold_max_c.is_some();
        let beyond_room = |d: f64| self.room_delta_k.is_none_or(|r| d >= r);
        let hot = hot_enabled
            && self.hot_delta_k.is_none_or(|d| t - median >= d)
            && beyond_room(t - room)
            && self.hot_min_c.is_none_or(|m| t >= m);
        let cold = cold_enabled
            && self.cold_delta_k.is_none_or(|d| median - t >= d)
            && beyond_room(room - t)
            && self.cold_max_c.is_none_or(|m| t <= m);
        match (hot, cold) {
            (true, false) => Some(Kind::Hot),
            (false, true) => Some(Kind::Cold),
            _ => None,
        }
    }

    fn in_band(&self, z: f64) -> bool {
        self.z_min_m.is_none_or(|lo| z >= lo) && self.z_max_m.is_none_or(|hi| z <= hi)
    }
}

/// The median of `v` (reorders it; the mean of the two middle values for an even count);
/// None when empty.
pub fn median(v: &mut [f32]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let mid = v.len() / 2;
    let odd = v.len() % 2 == 1;
    let (lo, m, _) = v.select_nth_unstable_by(mid, f32::total_cmp);
    let m = *m as f64;
    if odd {
        Some(m)
    } else {
        let below = lo.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64;
        Some((below + m) / 2.0)
    }
}

/// The neighbourhood median (module doc) of every point with a temperature, °C.
pub fn neighbourhood_median(points: &[[f64; 3]], temps: &[Option<f32>], radius_m: f64) -> Vec<Option<f64>> {
    let (cell_ids, reference, _) = cell_references(points.iter().copied().zip(temps.iter().copied()), radius_m);
    cell_ids.iter().map(|&c| if c == NO_CELL { None } else { reference[c as usize] }).collect()
}

/// Cell id of a point without a temperature.
const NO_CELL: u32 = u32::MAX;

/// Each point's cell id ([`NO_CELL`] without a temperature), each cell's reference (the
/// median of the cell medians around it, module doc) and the room's: the median of all the
/// cell medians. `points` is walked twice and never collected, so a room's points are read
/// where they are held: 4 bytes per point and a few per cell on top of them.
fn cell_references<I>(points: I, radius_m: f64) -> (Vec<u32>, Vec<Option<f64>>, Option<f64>)
where
    I: Iterator<Item = ([f64; 3], Option<f32>)> + Clone,
{
    let side = radius_m / CELLS_PER_RADIUS;
    let cell_of = |p: &[f64; 3]| p.map(|c| crate::floor_i64(c / side));
    // Each point's cell looked up once; the temperatures grouped by cell in one array (a
    // counting sort), not one growing vector per cell. Points come in scan order, and
    // neighbours in a scan mostly share a cell: the last point's cell is checked before the
    // map (the ids are those of the map alone).
    let mut index: HashMap<[i64; 3], u32> = HashMap::default();
    let mut keys: Vec<[i64; 3]> = Vec::new();
    let mut last: Option<([i64; 3], u32)> = None;
    let cell_ids: Vec<u32> = points
        .clone()
        .map(|(p, t)| match t {
            Some(_) => {
                let cell = cell_of(&p);
                match last {
                    Some((c, id)) if c == cell => id,
                    _ => {
                        let id = *index.entry(cell).or_insert_with_key(|k| {
                            keys.push(*k);
                            (keys.len() - 1) as u32
                        });
                        last = Some((cell, id));
                        id
                    }
                }
            }
            None => NO_CELL,
        })
        .collect();
    drop(index);
    let mut start = vec![0usize; keys.len() + 1];
    for &c in cell_ids.iter().filter(|c| **c != NO_CELL) {
        start[c as usize + 1] += 1;
    }
    for c in 0..keys.len() {
        start[c + 1] += start[c];
    }
    let mut grouped = vec![0f32; start[keys.len()]];
    let mut next = start.clone();
    for (&c, (_, t)) in cell_ids.iter().zip(points) {
        if let Some(t) = t {
            grouped[next[c as usize]] = t;
            next[c as usize] += 1;
        }
    }
    drop(next);
    let medians: Vec<f32> = (0..keys.len()).map(|c| median(&mut grouped[start[c]..start[c + 1]]).map_or(f32::NAN, |m| m as f32)).collect();
    drop(grouped);
    let room = median(&mut medians.iter().copied().filter(|m| !m.is_nan()).collect::<Vec<f32>>());
    let reach = CELLS_PER_RADIUS as i64;
    let cell_median = CellMedians::new(&keys, &medians, reach);
    let offsets: Vec<[i64; 3]> = (-reach..=reach)
        .flat_map(|i| (-reach..=reach).flat_map(move |j| (-reach..=reach).map(move |k| [i, j, k])))
        .filter(|o| ((o[0] * o[0] + o[1] * o[1] + o[2] * o[2]) as f64) <= CELLS_PER_RADIUS * CELLS_PER_RADIUS)
        .collect();
    let mut around = Vec::with_capacity(offsets.len());
    let reference: Vec<Option<f64>> = keys
        .iter()
        .map(|c| {
            around.clear();
            around.extend(offsets.iter().filter_map(|o| cell_median.get([c[0] + o[0], c[1] + o[1], c[2] + o[2]])));
            median(&mut around)
        })
        .collect();
    (cell_ids, reference, room)
}

/// The cells' medians by cell: a dense box of cells where the cells (widened by the
/// neighbourhood's reach) fit in [`CellMedians::DENSE_CELLS`], else a map. A median is
/// finite (the temperatures are), so NaN marks a cell without one.
enum CellMedians {
    Dense { low: [i64; 3], size: [i64; 3], medians: Vec<f32> },
    Sparse(HashMap<[i64; 3], f32>),
}

impl CellMedians {
    /// Cells in a dense box, at most (16 MB).
    const DENSE_CELLS: i64 = 1 << 22;

    fn new(keys: &[[i64; 3]], medians: &[f32], reach: i64) -> CellMedians {
        let mut low = [i64::MAX; 3];
        let mut high = [i64::MIN; 3];
        for k in keys {
            for a in 0..3 {
                low[a] = low[a].min(k[a].saturating_sub(reach));
                high[a] = high[a].max(k[a].saturating_add(reach));
            }
        }
        let size = [0, 1, 2].map(|a| high[a].saturating_sub(low[a]).saturating_add(1).max(0));
        let cells = size.iter().try_fold(1i64, |n, s| n.checked_mul(*s));
        match cells {
            Some(n) if !keys.is_empty() && n <= Self::DENSE_CELLS => {
                let mut dense = vec![f32::NAN; n as usize];
                for (k, m) in keys.iter().zip(medians) {
                    dense[Self::flat(low, size, *k)] = *m;
                }
                CellMedians::Dense { low, size, medians: dense }
            }
            _ => CellMedians::Sparse(keys.iter().zip(medians).filter(|(_, m)| !m.is_nan()).map(|(k, m)| (*k, *m)).collect()),
        }
    }

    /// Cell `c`'s place in a dense box from `low` of `size` cells (`c` inside it).
    fn flat(low: [i64; 3], size: [i64; 3], c: [i64; 3]) -> usize {
        ((c[0] - low[0]) * size[1] + (c[1] - low[1])) as usize * size[2] as usize + (c[2] - low[2]) as usize
    }

    /// The median of cell `c`, if it has one (`c` within the keys' cells widened by the reach).
    fn get(&self, c: [i64; 3]) -> Option<&f32> {
        match self {
            CellMedians::Dense { low, size, medians } => medians.get(Self::flat(*low, *size, c)).filter(|m| !m.is_nan()),
            CellMedians::Sparse(map) => map.get(&c),
        }
    }
}

/// Selects the hot and cold points of a scan or room: `points` in the room frame, `temps`
/// in °C (None: no temperature, never selected).
pub fn select(points: &[[f64; 3]], temps: &[Option<f32>], params: &SelectionParams) -> Vec<Option<Kind>> {
    select_points(points.iter().copied().zip(temps.iter().copied()), params)
}

/// [`select`] over (position, temperature) pairs, walked three times and never collected:
/// the room's points stay where they are held (per scan), and the selection needs 9 bytes
/// per point beside them instead of a copy of them all.
pub fn select_points<I>(points: I, params: &SelectionParams) -> Vec<Option<Kind>>
where
    I: Iterator<Item = ([f64; 3], Option<f32>)> + Clone,
{
    let classify = |(p, t): ([f64; 3], Option<f32>), median: Option<f64>, room: Option<f64>| match (t, median, room) {
        (Some(t), Some(m), Some(r)) if params.in_band(p[2]) => params.classify(t as f64, m, r),
        _ => None,
    };
    if !params.relative() {
        return points.map(|pt| classify(pt, Some(0.0), Some(0.0))).collect();
    }
    let (cell_ids, reference, room) = cell_references(points.clone(), params.neighbourhood_radius_m);
    points.zip(cell_ids).map(|(pt, c)| classify(pt, if c == NO_CELL { None } else { reference[c as usize] }, room)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wall_with_patch(patch_t: f32) -> (Vec<[f64; 3]>, Vec<Option<f32>>) {
        let mut points = Vec::new();
        let mut temps = Vec::new();
        for i in 0..200 {
            for j in 0..150 {
                let (x, z) = (i as f64 * 0.02, j as f64 * 0.02);
                points.push([x, 0.0, z]);
                let patch = (1.0..1.6).contains(&x) && (1.0..1.6).contains(&z);
                // A wall with a vertical gradient of 0.45 K/m, like a real room.
                temps.push(Some(if patch { patch_t } else { 20.0 + 0.45 * z as f32 }));
            }
        }
        (points, temps)
    }

    #[test]
    fn cold_patch_on_a_gradient_wall() {
        let (p, t) = wall_with_patch(15.0);
        let k = select(&p, &t, &SelectionParams::default());
        assert_eq!(k.iter().filter(|k| **k == Some(Kind::Cold)).count(), 30 * 30);
        assert_eq!(k.iter().filter(|k| **k == Some(Kind::Hot)).count(), 0);
    }

    #[test]
    fn absolute_threshold_and_band() {
        let (p, t) = wall_with_patch(35.0);
        let params = SelectionParams { hot_min_c: Some(40.0), ..Default::default() };
        assert!(select(&p, &t, &params).iter().all(|k| k.is_none()));
        let params = SelectionParams { z_min_m: Some(1.3), ..Default::default() };
        let hot = select(&p, &t, &params).iter().filter(|k| **k == Some(Kind::Hot)).count();
        assert_eq!(hot, 30 * 15);
        let absolute_only = SelectionParams { hot_delta_k: None, cold_delta_k: None, hot_min_c: Some(30.0), ..Default::default() };
        assert_eq!(select(&p, &t, &absolute_only).iter().filter(|k| k.is_some()).count(), 900);
    }

    /// A stretch of ceiling beside a large cooling panel, seen by little else: the panel fills
    /// the stretch's neighbourhood, whose median is the panel's. Only the room test tells that
    /// the stretch is as warm as the room's other surfaces (a far wall), not hot.
    #[test]
    fn ceiling_beside_a_cooling_panel_is_not_hot() {
        let (mut p, mut t) = (Vec::new(), Vec::new());
        let grid = |x0: f64, y0: f64, nx: usize, ny: usize| {
            (0..nx).flat_map(move |i| (0..ny).map(move |j| (x0 + i as f64 * 0.02, y0 + j as f64 * 0.02)))
        };
        // The panel, 1.2 m × 0.8 m at 14.7 °C, and the stretch beside it, 0.2 m × 0.6 m at 21.8 °C.
        for (x, y) in grid(0.0, 0.0, 60, 40) {
            p.push([x, y, 3.0]);
            t.push(Some(14.7));
        }
        for (x, y) in grid(1.22, 0.1, 10, 30) {
            p.push([x, y, 3.0]);
            t.push(Some(21.8));
        }
        // A wall 4 m × 3 m at 20 °C, 5 m away.
        for (y, z) in grid(-1.0, 0.0, 200, 150) {
            p.push([6.0, y, z]);
            t.push(Some(20.0));
        }
        let hot = |t: &[Option<f32>], params: &SelectionParams| select(&p, t, params).iter().filter(|k| **k == Some(Kind::Hot)).count();
        assert_eq!(hot(&t, &SelectionParams { room_delta_k: None, ..Default::default() }), 300);
        assert_eq!(hot(&t, &SelectionParams::default()), 0);
        // A light there (35 °C) stays hot.
        for v in t.iter_mut().filter(|v| **v == Some(21.8)) {
            *v = Some(35.0);
        }
        assert_eq!(hot(&t, &SelectionParams::default()), 300);
    }

    #[test]
    fn missing_temperatures_are_never_selected() {
        let p = vec![[0.0, 0.0, 0.0], [0.01, 0.0, 0.0]];
        let t = vec![None, Some(50.0)];
        assert_eq!(select(&p, &t, &SelectionParams::default()), vec![None, None]);
    }

    /// The neighbourhood median as the module doc defines it, written plainly.
    fn reference_median(points: &[[f64; 3]], temps: &[Option<f32>], radius_m: f64) -> Vec<Option<f64>> {
        let side = radius_m / CELLS_PER_RADIUS;
        let cell = |p: &[f64; 3]| p.map(|c| (c / side).floor() as i64);
        let mut cells: std::collections::BTreeMap<[i64; 3], Vec<f32>> = Default::default();
        for (p, t) in points.iter().zip(temps) {
            if let Some(t) = t {
                cells.entry(cell(p)).or_default().push(*t);
            }
        }
        let medians: std::collections::BTreeMap<[i64; 3], f32> =
            cells.iter().map(|(k, v)| (*k, median(&mut v.clone()).unwrap() as f32)).collect();
        let r = CELLS_PER_RADIUS as i64;
        points
            .iter()
            .zip(temps)
            .map(|(p, t)| {
                t.as_ref()?;
                let c = cell(p);
                let mut around: Vec<f32> = medians
                    .iter()
                    .filter(|(k, _)| {
                        let d = [k[0] - c[0], k[1] - c[1], k[2] - c[2]];
                        d.iter().all(|x| x.abs() <= r) && ((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) as f64) <= CELLS_PER_RADIUS.powi(2)
                    })
                    .map(|(_, m)| *m)
                    .collect();
                median(&mut around)
            })
            .collect()
    }

    #[test]
    fn neighbourhood_median_matches_its_definition() {
        let mut rng = crate::rng::XorShift::new(0x2545_f491_4f6c_dd1d);
        let mut next = || rng.unit();
        let points: Vec<[f64; 3]> = (0..3000).map(|_| [next() * 3.0 - 1.0, next() * 2.0, next() * 0.6]).collect();
        let temps: Vec<Option<f32>> = (0..3000).map(|i| (i % 11 != 0).then(|| 15.0 + 10.0 * next() as f32)).collect();
        assert_eq!(neighbourhood_median(&points, &temps, 0.8), reference_median(&points, &temps, 0.8));
        // In scan-like order (runs of points in one cell) and with a second group 10 km away
        // (too many cells between them for the dense box: the map).
        let mut ordered: Vec<([f64; 3], Option<f32>)> = points.iter().copied().zip(temps.iter().copied()).collect();
        ordered.sort_by(|a, b| a.0.partial_cmp(&b.0).expect("finite"));
        let far = ordered.iter().map(|(p, t)| ([p[0] + 1e4, p[1] - 1e4, p[2] + 1e4], t.map(|t| t + 3.0)));
        let (points, temps): (Vec<[f64; 3]>, Vec<Option<f32>>) = ordered.iter().copied().chain(far).unzip();
        assert_eq!(neighbourhood_median(&points, &temps, 0.8), reference_median(&points, &temps, 0.8));
        assert_eq!(neighbourhood_median(&points[..3000], &temps[..3000], 0.8), reference_median(&points[..3000], &temps[..3000], 0.8));
    }

    #[test]
    fn median_of_even_and_odd() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), Some(2.5));
        assert_eq!(median(&mut []), None);
    }
}
