//! Euclidean connected components (DESIGN §5): two selected points are linked when they are
//! at most `radius` apart; a cluster is a connected component with ≥ `min_points` points.
//!
//! Exact, on a grid instead of a k-d tree: the cube side is `radius / √3`, so any two points
//! of one cube are linked and the graph reduces to cubes. Two cubes are linked when some pair
//! of their points is within `radius`; only cubes up to two apart on each axis can be
//! ([`Grid::neighbour_offsets`]). The same cube graph, with the same predicate
//! ([`Grid::within`]), is what [`crate::incremental`] maintains for the engine as scans come
//! and go, so batch and incremental results are the same partition.
//!
//! ```
//! use thermoflow_operators::clustering::{components, ClusterParams};
//! // Two rows of 60 points, 1 cm apart within a row, 0.5 m between the rows.
//! let mut points: Vec<[f64; 3]> = (0..60).map(|i| [i as f64 * 0.01, 0.0, 0.0]).collect();
//! points.extend((0..60).map(|i| [i as f64 * 0.01, 0.5, 0.0]));
//! points.push([5.0, 5.0, 5.0]); // a lone point: its component is below min_points
//! let labels = components(&points, &ClusterParams { radius_m: 0.05, min_points: 50 });
//! assert_eq!(labels[0], Some(0));
//! assert_eq!(labels[60], Some(1));
//! assert_eq!(labels[120], None);
//! ```
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
// foldhash: these maps are keyed by grid cells and point indices, hashed millions of times
// per room; SipHash showed in the profiles. No output depends on their order.
use foldhash::HashMap;

/// Default link radius, metres. Below the 5 cm gap between a supply and a return pipe, above
/// the 1–2 cm point spacing of a 40 k-point scan at 3–5 m.
pub const DEFAULT_RADIUS_M: f64 = 0.04;
/// Default smallest cluster (seed 002: 50 points).
pub const DEFAULT_MIN_POINTS: usize = 50;

/// Parameters of the clustering.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ClusterParams {
    /// Link radius, metres.
    pub radius_m: f64,
    /// Components with fewer points are dropped.
    pub min_points: usize,
}

impl Default for ClusterParams {
    fn default() -> Self {
        ClusterParams { radius_m: DEFAULT_RADIUS_M, min_points: DEFAULT_MIN_POINTS }
    }
}

/// A cube index.
pub type Cell = [i32; 3];

/// The cube grid of a link radius.
#[derive(Debug, Clone)]
pub struct Grid {
    side: f64,
    radius2: f64,
    offsets: Vec<Cell>,
}

impl Grid {
    /// The grid of `radius_m` (> 0).
    pub fn new(radius_m: f64) -> Grid {
        // A hair under r/√3 so that the cube diagonal is ≤ r despite rounding.
        let side = radius_m / 3f64.sqrt() * (1.0 - 1e-12);
        let gap = |d: i32| ((d.abs() - 1).max(0) as f64) * side;
        let mut offsets = Vec::new();
        for i in -2..=2 {
            for j in -2..=2 {
                for k in -2..=2 {
                    if (i, j, k) != (0, 0, 0) && gap(i).powi(2) + gap(j).powi(2) + gap(k).powi(2) <= radius_m * radius_m {
                        offsets.push([i, j, k]);
                    }
                }
            }
        }
        Grid { side, radius2: radius_m * radius_m, offsets }
    }

    /// The cube of a point.
    #[inline]
    pub fn cell(&self, p: &[f64; 3]) -> Cell {
        p.map(|c| crate::floor_i64(c / self.side).clamp(i32::MIN.into(), i32::MAX.into()) as i32)
    }

    /// Offsets of the cubes that can hold a point within the radius of a point of the cube.
    pub fn neighbour_offsets(&self) -> &[Cell] {
        &self.offsets
    }

    /// A cube's rank in the order that picks a component's representative: a hash of its
    /// coordinates, so a scan that adds cubes rarely displaces the representative (a
    /// coordinate order would whenever it extends an element towards smaller coordinates).
    #[inline]
    pub fn rank(c: &Cell) -> u64 {
        let mut x = (c[0] as u32 as u64) | ((c[1] as u32 as u64) << 32);
        x ^= (c[2] as u32 as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        x ^ (x >> 31)
    }

    /// Whether two points are within the radius (the one link predicate of every kernel).
    #[inline]
    pub fn within(&self, p: &[f64; 3], q: &[f64; 3]) -> bool {
        (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2) <= self.radius2
    }

    /// Whether some point of `a` is within the radius of some point of `b`.
    pub fn linked(&self, a: &[[f64; 3]], b: &[[f64; 3]]) -> bool {
        a.iter().any(|p| b.iter().any(|q| self.within(p, q)))
    }
}

/// For each of `points`, the group holding the member nearest to it if that member is within
/// `radius_m` (ties: the first group), else None. How the points a TIR camera sees without a
/// temperature join the element whose selected points they lie among.
pub fn nearest_group(groups: &[&[[f64; 3]]], points: &[[f64; 3]], radius_m: f64) -> Vec<Option<usize>> {
    let grid = Grid::new(radius_m);
    let mut cells: HashMap<Cell, Vec<(usize, [f64; 3])>> = HashMap::default();
    for (g, members) in groups.iter().enumerate() {
        for p in members.iter() {
            cells.entry(grid.cell(p)).or_default().push((g, *p));
        }
    }
    let d2 = |p: &[f64; 3], q: &[f64; 3]| (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2);
    points
        .iter()
        .map(|p| {
            let c = grid.cell(p);
            let mut best: Option<(f64, usize)> = None;
            for o in std::iter::once(&[0, 0, 0]).chain(grid.neighbour_offsets()) {
                let Some(here) = cells.get(&[c[0] + o[0], c[1] + o[1], c[2] + o[2]]) else { continue };
                for (g, q) in here.iter().filter(|(_, q)| grid.within(p, q)) {
                    let d = d2(p, q);
                    if best.is_none_or(|(bd, bg)| (d, *g) < (bd, bg)) {
                        best = Some((d, *g));
                    }
                }
            }
            best.map(|(_, g)| g)
        })
        .collect()
}

fn find(parent: &mut [usize], mut i: usize) -> usize {
    while parent[i] != i {
        parent[i] = parent[parent[i]];
        i = parent[i];
    }
    i
}

/// Batch clustering: the cluster of every point (None: in a component below min_points).
/// Clusters are numbered from 0 in the order of their first point.
pub fn components(points: &[[f64; 3]], params: &ClusterParams) -> Vec<Option<u32>> {
    let grid = Grid::new(params.radius_m);
    let mut cubes: HashMap<Cell, Vec<usize>> = HashMap::default();
    for (i, p) in points.iter().enumerate() {
        cubes.entry(grid.cell(p)).or_default().push(i);
    }
    let keys: Vec<Cell> = cubes.keys().copied().collect();
    let index: HashMap<Cell, usize> = keys.iter().enumerate().map(|(i, c)| (*c, i)).collect();
    let coords: Vec<Vec<[f64; 3]>> = keys.iter().map(|c| cubes[c].iter().map(|&i| points[i]).collect()).collect();
    // Links from each cube to its neighbours with a larger key, in parallel.
    let links: Vec<(usize, usize)> = keys
        .par_iter()
        .enumerate()
        .flat_map_iter(|(a, c)| {
            let (grid, index, coords) = (&grid, &index, &coords);
            grid.neighbour_offsets().iter().filter_map(move |o| {
                let n = [c[0] + o[0], c[1] + o[1], c[2] + o[2]];
                let b = *index.get(&n)?;
                (n > *c && grid.linked(&coords[a], &coords[b])).then_some((a, b))
            })
        })
        .collect();
    let mut parent: Vec<usize> = (0..keys.len()).collect();
    for (a, b) in links {
        let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
        if ra != rb {
            parent[ra.max(rb)] = ra.min(rb);
        }
    }
    let mut size: HashMap<usize, usize> = HashMap::default();
    let root_of: Vec<usize> = (0..keys.len()).map(|i| find(&mut parent, i)).collect();
    let mut point_root = vec![0usize; points.len()];
    for (ci, c) in keys.iter().enumerate() {
        for &i in &cubes[c] {
            point_root[i] = root_of[ci];
        }
        *size.entry(root_of[ci]).or_default() += cubes[c].len();
    }
    let mut number: HashMap<usize, u32> = HashMap::default();
    point_root
        .iter()
        .map(|r| {
            if size[r] < params.min_points {
                return None;
            }
            let next = number.len() as u32;
            Some(*number.entry(*r).or_insert(next))
        })
        .collect()
}

/// Parameters of [`merge_fragments`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MergeParams {
    /// Largest gap between two fragments of one element, metres (None: no merging).
    pub gap_m: Option<f64>,
    /// Largest difference of their median temperatures, kelvin.
    pub max_dt_k: f64,
    /// Groups smaller than `small_points` after the gap merge join the nearest larger group
    /// of their kind within this distance (same temperature test): the scattered visible
    /// bits of a mostly occluded pipe. None: no absorption.
    pub absorb_m: Option<f64>,
    /// What counts as small for `absorb_m` (the engine passes min_points).
    pub small_points: usize,
    /// Groups that are each a line (a pipe), or a line and a short piece lying on it, and
    /// together are one line, as thin as its parts, join when the gap between them along it is
    /// at most this, metres: the two ends of a pipe whose middle no camera sees. None: no line
    /// merging (and left out of the serialised parameters).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub line_gap_m: Option<f64>,
    /// After the merge, the points the TIR camera sees without a temperature join the group
    /// with a point within the link radius ([`nearest_group`]): they are the element's visible
    /// surface and count towards its size and centroid, not its temperatures. Not a step of
    /// [`merge_fragments`] itself (the engine holds those points); false: left out of the
    /// serialised parameters.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub unmeasured: bool,
}

/// Default absorption distance: below the 1.2 m between neighbouring ceiling slots' elements
/// of one kind in a room, enough for pipe pieces seen between occluders.
pub const DEFAULT_ABSORB_M: f64 = 1.0;

/// Default line gap: a pipe's visible pieces on either side of an occluder or of the stretch
/// no TIR frame covers (a pair of neighbouring camera frames leaves up to about 2.5 m of a pipe
/// under the ceiling unseen), below the room's width.
pub const DEFAULT_LINE_GAP_M: f64 = 3.0;

/// Default merge gap: bridges the strips between camera frames that no TIR image covers.
pub const DEFAULT_MERGE_GAP_M: f64 = 0.3;
/// Default merge temperature difference: below the 4 K between a supply and a return pipe.
pub const DEFAULT_MERGE_DT_K: f64 = 1.5;

impl Default for MergeParams {
    fn default() -> Self {
        MergeParams {
            gap_m: Some(DEFAULT_MERGE_GAP_M),
            max_dt_k: DEFAULT_MERGE_DT_K,
            absorb_m: Some(DEFAULT_ABSORB_M),
            small_points: DEFAULT_MIN_POINTS,
            line_gap_m: Some(DEFAULT_LINE_GAP_M),
            unmeasured: true,
        }
    }
}

/// A connected component handed to [`merge_fragments`].
#[derive(Debug, Clone)]
pub struct Fragment<'a, K> {
    /// Kind (only fragments of one kind merge).
    pub kind: K,
    /// Points.
    pub points: &'a [[f64; 3]],
    /// Median temperature, °C.
    pub median_c: f64,
}

/// Merges connected components of one kind that are fragments of one element: their closest
/// points are within `gap_m` and their median temperatures within `max_dt_k`. An element seen
/// through two camera frames with an uncovered strip between them, or a pipe whose far end
/// breaks into pieces, becomes one; two parallel pipes 5 cm apart but 4 K apart stay two.
/// Returns a group id per fragment (the smallest fragment index of its group).
pub fn merge_fragments<K: PartialEq>(fragments: &[Fragment<'_, K>], params: &MergeParams) -> Vec<usize> {
    let mut parent: Vec<usize> = (0..fragments.len()).collect();
    let Some(gap) = params.gap_m else { return parent };
    // Candidate pairs: fragments sharing a cube of side `gap` or touching neighbouring cubes.
    let cube = |p: &[f64; 3]| p.map(|c| crate::floor_i64(c / gap));
    let mut cubes: HashMap<[i64; 3], Vec<usize>> = HashMap::default();
    for (i, f) in fragments.iter().enumerate() {
        let mut mine: Vec<[i64; 3]> = f.points.iter().map(cube).collect();
        mine.sort_unstable();
        mine.dedup();
        for c in mine {
            cubes.entry(c).or_default().push(i);
        }
    }
    let mut candidates: Vec<(usize, usize)> = Vec::new();
    for (c, here) in &cubes {
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    let Some(there) = cubes.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) else { continue };
                    for &a in here {
                        for &b in there {
                            if a < b && fragments[a].kind == fragments[b].kind {
                                candidates.push((a, b));
                            }
                        }
                    }
                }
            }
        }
    }
    candidates.sort_unstable();
    candidates.dedup();
    let g2 = gap * gap;
    // A fragment's tree is built once, however many candidates it has.
    let mut trees: HashMap<usize, kiddo::ImmutableKdTree<f64, 3>> = HashMap::default();
    for (a, b) in candidates {
        let (fa, fb) = (&fragments[a], &fragments[b]);
        // Pairs already in one group change nothing.
        if (fa.median_c - fb.median_c).abs() > params.max_dt_k || find(&mut parent, a) == find(&mut parent, b) {
            continue;
        }
        let (small, large) = if fa.points.len() <= fb.points.len() { (a, b) } else { (b, a) };
        let tree = trees
            .entry(large)
            .or_insert_with(|| kiddo::ImmutableKdTree::new_from_slice(fragments[large].points).expect("fragments have points"));
        let near =
            fragments[small].points.iter().any(|p| tree.query(p).nearest_one::<kiddo::SquaredEuclidean<f64>>().execute().distance <= g2);
        if near {
            let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
            parent[ra.max(rb)] = ra.min(rb);
        }
    }
    let mut group: Vec<usize> = (0..fragments.len()).map(|i| find(&mut parent, i)).collect();
    if let Some(reach) = params.absorb_m {
        absorb_small(fragments, &mut group, reach, params);
    }
    if let Some(gap) = params.line_gap_m {
        join_lines(fragments, &mut group, gap, params);
    }
    group
}

/// Points a group needs before it has a direction for [`join_lines`].
pub const LINE_MIN_POINTS: usize = 10;
/// Points a piece needs to join a line in [`join_lines`] (its centre and spread across the
/// line are then defined; the few visible points of a pipe's far end past an occluder).
pub const PIECE_MIN_POINTS: usize = 3;
/// A line's spread across it (RMS) is at most this share of its spread along it (a 1 m piece
/// of pipe up to 6 cm across; a 1.2 m × 0.6 m panel is 0.5).
const LINE_THINNESS: f64 = 0.2;
/// A union is one line when its spread across is at most this multiple of its thicker part's
/// (plus [`LINE_SLACK_M`]): two parallel pipes side by side are twice as wide as either.
const LINE_WIDEN: f64 = 1.25;
/// Absolute slack of the width test, metres (noise of a few millimetres).
const LINE_SLACK_M: f64 = 0.005;
/// A line's direction is known to about (spread across) / (spread along · √points) radians;
/// a union whose direction is within this many of those of each line part's is one line.
const LINE_DIRECTION_SIGMAS: f64 = 3.0;

/// Point count, sum and sum of outer products of a set of points: the moments a line fit needs.
#[derive(Debug, Clone, Copy, Default)]
struct Moments {
    n: f64,
    sum: [f64; 3],
    outer: [[f64; 3]; 3],
}

impl Moments {
    fn of(points: &[[f64; 3]]) -> Self {
        let mut m = Moments::default();
        for p in points {
            m.n += 1.0;
            for a in 0..3 {
                m.sum[a] += p[a];
                for b in 0..3 {
                    m.outer[a][b] += p[a] * p[b];
                }
            }
        }
        m
    }

    fn plus(&self, o: &Moments) -> Moments {
        let mut m = *self;
        m.n += o.n;
        for a in 0..3 {
            m.sum[a] += o.sum[a];
            for b in 0..3 {
                m.outer[a][b] += o.outer[a][b];
            }
        }
        m
    }

    /// RMS spread across the direction `d` (a unit vector) through the centre.
    fn across(&self, d: [f64; 3]) -> f64 {
        let c = self.sum.map(|s| s / self.n);
        let cov = |a: usize, b: usize| self.outer[a][b] / self.n - c[a] * c[b];
        let trace = cov(0, 0) + cov(1, 1) + cov(2, 2);
        let along: f64 = (0..3).flat_map(|a| (0..3).map(move |b| (a, b))).map(|(a, b)| d[a] * cov(a, b) * d[b]).sum();
        (trace - along).max(0.0).sqrt()
    }

    /// Centre, unit direction, RMS spread along and across the best-fitting line.
    fn line(&self) -> Option<([f64; 3], [f64; 3], f64, f64)> {
        if self.n < 2.0 {
            return None;
        }
        let c = self.sum.map(|s| s / self.n);
        let cov = nalgebra::Matrix3::from_fn(|a, b| self.outer[a][b] / self.n - c[a] * c[b]);
        let e = cov.symmetric_eigen();
        let mut order = [0usize, 1, 2];
        order.sort_by(|&a, &b| e.eigenvalues[b].total_cmp(&e.eigenvalues[a]));
        let along = e.eigenvalues[order[0]].max(0.0);
        let across = (e.eigenvalues[order[1]] + e.eigenvalues[order[2]]).max(0.0);
        let d = e.eigenvectors.column(order[0]);
        let d = [d[0], d[1], d[2]];
        d.iter().all(|x| x.is_finite()).then_some((c, d, along.sqrt(), across.sqrt()))
    }
}

/// Distance of `p` from the line through `line`'s centre along its direction.
fn off_line(p: [f64; 3], line: &([f64; 3], [f64; 3], f64, f64)) -> f64 {
    let (c, d) = (line.0, line.1);
    let v = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
    let t = v[0] * d[0] + v[1] * d[1] + v[2] * d[2];
    ((v[0] - t * d[0]).powi(2) + (v[1] - t * d[1]).powi(2) + (v[2] - t * d[2]).powi(2)).sqrt()
}

/// The line pass of [`merge_fragments`]: groups of one kind and temperature (within
/// `max_dt_k`) join when one of them is a thin line of at least [`LINE_MIN_POINTS`] points,
/// the other is a line too or a piece of at least [`PIECE_MIN_POINTS`] lying on it (its
/// centre on the line, and no wider across the line's direction than the line itself: a few
/// visible centimetres of the pipe whose own direction says nothing), their union is a line
/// no wider than [`LINE_WIDEN`] × the wider line (plus [`LINE_SLACK_M`]) and the gap between
/// their extents along it is at most `max_gap`; closest pairs first, until no pair qualifies.
fn join_lines<K: PartialEq>(fragments: &[Fragment<'_, K>], group: &mut [usize], max_gap: f64, params: &MergeParams) {
    let mut members: std::collections::BTreeMap<usize, Vec<usize>> = Default::default();
    for (i, g) in group.iter().enumerate() {
        members.entry(*g).or_default().push(i);
    }
    let moments = |ids: &[usize]| ids.iter().fold(Moments::default(), |m, &i| m.plus(&Moments::of(fragments[i].points)));
    let is_line = |m: &Moments| m.n >= LINE_MIN_POINTS as f64 && m.line().is_some_and(|(_, _, al, ac)| ac <= LINE_THINNESS * al);
    // Every group large enough to have a centre and a spread; only the lines among them reach out.
    let mut lines: Vec<(usize, Vec<usize>, Moments)> =
        members.into_iter().map(|(g, ids)| (g, ids.clone(), moments(&ids))).filter(|(_, _, m)| m.n >= PIECE_MIN_POINTS as f64).collect();
    let extent = |ids: &[usize], c: [f64; 3], d: [f64; 3]| {
        ids.iter().flat_map(|&i| fragments[i].points.iter()).fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            let t = (p[0] - c[0]) * d[0] + (p[1] - c[1]) * d[1] + (p[2] - c[2]) * d[2];
            (lo.min(t), hi.max(t))
        })
    };
    // The gap of a pair that makes one line (None: it does not), made once per pair and again
    // only for the pairs of a merged line.
    let joinable = |x: &(usize, Vec<usize>, Moments), y: &(usize, Vec<usize>, Moments)| -> Option<f64> {
        let (fa, fb) = (&fragments[x.1[0]], &fragments[y.1[0]]);
        if fa.kind != fb.kind || (fa.median_c - fb.median_c).abs() > params.max_dt_k {
            return None;
        }
        let (c, d, along, across) = x.2.plus(&y.2).line()?;
        let (la, lb) = (x.2.line()?, y.2.line()?);
        // A part's centre off the other's line passes when the union's direction lies within
        // the scatter of each line part's own (a 30 cm piece of pipe has a direction only to a
        // few degrees, which misses its other end 3 m on by more than the pipe's width). Two
        // long parts side by side fit a slanted line between them, but not within their
        // scatter; two short ones may (docs/elements.md).
        let aligned = || {
            [(&x.2, &la), (&y.2, &lb)].into_iter().filter(|(m, _)| is_line(m)).all(|(m, l)| {
                let cos = (l.1[0] * d[0] + l.1[1] * d[1] + l.1[2] * d[2]).abs().min(1.0);
                (1.0 - cos * cos).sqrt() <= LINE_DIRECTION_SIGMAS * l.3 / (l.2 * m.n.sqrt())
            })
        };
        let width = match (is_line(&x.2), is_line(&y.2)) {
            (true, true) => LINE_WIDEN * la.3.max(lb.3) + LINE_SLACK_M,
            // A piece on a line: no wider across the line's direction than the line.
            (true, false) | (false, true) => {
                let (line, piece, m) = if is_line(&x.2) { (&la, &lb, &y.2) } else { (&lb, &la, &x.2) };
                let width = LINE_WIDEN * line.3 + LINE_SLACK_M;
                if m.across(line.1) > width || (off_line(piece.0, line) > width && !aligned()) {
                    return None;
                }
                width
            }
            (false, false) => return None,
        };
        // One line: the union no wider than its parts, and the shorter part's centre on the
        // longer's line, or aligned as above.
        let (short, long) = if la.2 <= lb.2 { (&la, &lb) } else { (&lb, &la) };
        if across > width || across > LINE_THINNESS * along || (off_line(short.0, long) > width && !aligned()) {
            return None;
        }
        let (ea, eb) = (extent(&x.1, c, d), extent(&y.1, c, d));
        Some((ea.0.max(eb.0) - ea.1.min(eb.1)).max(0.0)).filter(|gap| *gap <= max_gap)
    };
    let n = lines.len();
    let mut gaps: Vec<Vec<Option<f64>>> =
        (0..n).map(|a| (0..n).map(|b| if b > a { joinable(&lines[a], &lines[b]) } else { None }).collect()).collect();
    let mut alive = vec![true; n];
    loop {
        // Closest pair first (ties: the first in order).
        let mut best: Option<(f64, usize, usize)> = None;
        for a in (0..n).filter(|&a| alive[a]) {
            for b in (a + 1..n).filter(|&b| alive[b]) {
                if let Some(g) = gaps[a][b] {
                    if best.is_none_or(|x| g < x.0) {
                        best = Some((g, a, b));
                    }
                }
            }
        }
        let Some((_, a, b)) = best else { break };
        alive[b] = false;
        let (ids_b, mb) = (std::mem::take(&mut lines[b].1), lines[b].2);
        lines[a].1.extend(ids_b);
        lines[a].2 = lines[a].2.plus(&mb);
        for o in (0..n).filter(|&o| alive[o] && o != a) {
            let (lo, hi) = (a.min(o), a.max(o));
            gaps[lo][hi] = joinable(&lines[lo], &lines[hi]);
        }
    }
    let lines: Vec<_> = lines.into_iter().zip(alive).filter_map(|(l, keep)| keep.then_some(l)).collect();
    for (g, ids, _) in &lines {
        for &i in ids {
            group[i] = *g;
        }
    }
}

/// The absorption pass of [`merge_fragments`]: every small group joins the nearest large group
/// (of its kind, temperature within `max_dt_k`, closest points within `reach`).
fn absorb_small<K: PartialEq>(fragments: &[Fragment<'_, K>], group: &mut [usize], reach: f64, params: &MergeParams) {
    let mut members: HashMap<usize, Vec<usize>> = HashMap::default();
    for (i, g) in group.iter().enumerate() {
        members.entry(*g).or_default().push(i);
    }
    let size = |g: &usize| members[g].iter().map(|&i| fragments[i].points.len()).sum::<usize>();
    let mut large: Vec<usize> = members.keys().copied().filter(|g| size(g) >= params.small_points).collect();
    large.sort_unstable();
    let trees: Vec<(usize, kiddo::ImmutableKdTree<f64, 3>)> = large
        .iter()
        .map(|g| {
            let pts: Vec<[f64; 3]> = members[g].iter().flat_map(|&i| fragments[i].points.iter().copied()).collect();
            (*g, kiddo::ImmutableKdTree::new_from_slice(&pts).expect("large groups have points"))
        })
        .collect();
    let mut small: Vec<usize> = members.keys().copied().filter(|g| size(g) < params.small_points).collect();
    small.sort_unstable();
    for g in small {
        let first = &fragments[members[&g][0]];
        let mut best: Option<(f64, usize)> = None;
        for (lg, tree) in &trees {
            let head = &fragments[*lg];
            if head.kind != first.kind || (head.median_c - first.median_c).abs() > params.max_dt_k {
                continue;
            }
            let d2 = members[&g]
                .iter()
                .flat_map(|&i| fragments[i].points.iter())
                .map(|p| tree.query(p).nearest_one::<kiddo::SquaredEuclidean<f64>>().execute().distance)
                .fold(f64::INFINITY, f64::min);
            if d2 <= reach * reach && best.is_none_or(|b| d2 < b.0) {
                best = Some((d2, *lg));
            }
        }
        if let Some((_, lg)) = best {
            for &i in &members[&g] {
                group[i] = lg;
            }
        }
    }
}

/// Whether two labelings are the same partition (same groups, any numbering).
pub fn same_partition(a: &[Option<u32>], b: &[Option<u32>]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    let mut ab: HashMap<u32, u32> = HashMap::default();
    let mut ba: HashMap<u32, u32> = HashMap::default();
    a.iter().zip(b).all(|(x, y)| match (x, y) {
        (None, None) => true,
        (Some(x), Some(y)) => *ab.entry(*x).or_insert(*y) == *y && *ba.entry(*y).or_insert(*x) == *x,
        _ => false,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brute force: O(n²) links and union-find.
    fn brute(points: &[[f64; 3]], params: &ClusterParams) -> Vec<Option<u32>> {
        let n = points.len();
        let mut parent: Vec<usize> = (0..n).collect();
        let r2 = params.radius_m * params.radius_m;
        for i in 0..n {
            for j in i + 1..n {
                let d2: f64 = (0..3).map(|k| (points[i][k] - points[j][k]).powi(2)).sum();
                if d2 <= r2 {
                    let (a, b) = (find(&mut parent, i), find(&mut parent, j));
                    parent[a.max(b)] = a.min(b);
                }
            }
        }
        let roots: Vec<usize> = (0..n).map(|i| find(&mut parent, i)).collect();
        let mut size: HashMap<usize, usize> = HashMap::default();
        for r in &roots {
            *size.entry(*r).or_default() += 1;
        }
        roots.iter().map(|r| (size[r] >= params.min_points).then_some(*r as u32)).collect()
    }

    fn lcg(seed: &mut u64) -> f64 {
        *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (*seed >> 11) as f64 / (1u64 << 53) as f64
    }

    /// The grid's nearest group equals a scan of every member, on random groups whose points
    /// lie among each other's (ties of equal distance: the first group).
    #[test]
    fn nearest_group_equals_brute_force() {
        let (mut hits, mut misses) = (0, 0);
        for trial in 0..20u64 {
            let mut s = trial + 100;
            let groups: Vec<Vec<[f64; 3]>> = (0..4)
                .map(|_| {
                    let c = [lcg(&mut s) * 0.3, lcg(&mut s) * 0.3, lcg(&mut s) * 0.1];
                    let n = 1 + (lcg(&mut s) * 40.0) as usize;
                    // On a 1 cm lattice now and then, so that equal distances occur.
                    let snap = |x: f64| if trial % 3 == 0 { (x * 100.0).round() / 100.0 } else { x };
                    (0..n).map(|_| [0, 1, 2].map(|k| snap(c[k] + lcg(&mut s) * 0.1))).collect()
                })
                .collect();
            let refs: Vec<&[[f64; 3]]> = groups.iter().map(|g| g.as_slice()).collect();
            let points: Vec<[f64; 3]> = (0..200).map(|_| [lcg(&mut s) * 0.45, lcg(&mut s) * 0.45, lcg(&mut s) * 0.2]).collect();
            let radius = 0.01 + lcg(&mut s) * 0.05;
            let got = nearest_group(&refs, &points, radius);
            for (p, g) in points.iter().zip(&got) {
                let mut best: Option<(f64, usize)> = None;
                for (k, members) in groups.iter().enumerate() {
                    for q in members {
                        let d: f64 = (0..3).map(|a| (p[a] - q[a]).powi(2)).sum();
                        if d <= radius * radius && best.is_none_or(|b| (d, k) < b) {
                            best = Some((d, k));
                        }
                    }
                }
                assert_eq!(*g, best.map(|b| b.1), "trial {trial}: {p:?}");
                if g.is_some() {
                    hits += 1;
                } else {
                    misses += 1;
                }
            }
        }
        assert!(hits > 500 && misses > 500, "{hits} points near a group, {misses} not");
    }

    #[test]
    fn grid_equals_brute_force_on_random_clouds() {
        for trial in 0..20u64 {
            let mut s = trial + 1;
            // Clumps of points around random centres, some close enough to merge.
            let mut pts = Vec::new();
            for _ in 0..12 {
                let c = [lcg(&mut s) * 1.5 - 0.5, lcg(&mut s) * 1.5, lcg(&mut s) * 0.3];
                let n = 5 + (lcg(&mut s) * 60.0) as usize;
                for _ in 0..n {
                    pts.push([c[0] + lcg(&mut s) * 0.15, c[1] + lcg(&mut s) * 0.15, c[2] + lcg(&mut s) * 0.15]);
                }
            }
            let params = ClusterParams { radius_m: 0.02 + lcg(&mut s) * 0.06, min_points: 1 + (lcg(&mut s) * 40.0) as usize };
            assert!(same_partition(&components(&pts, &params), &brute(&pts, &params)), "trial {trial}");
        }
    }

    #[test]
    fn fragments_merge_by_gap_and_temperature() {
        let line = |x0: f64, y: f64| (0..60).map(|i| [x0 + i as f64 * 0.01, y, 0.0]).collect::<Vec<_>>();
        let (a, b, c, d) = (line(0.0, 0.0), line(0.8, 0.0), line(0.0, 0.1), line(3.0, 0.0));
        fn f(p: &[[f64; 3]], t: f64) -> Fragment<'_, u8> {
            Fragment { kind: 0, points: p, median_c: t }
        }
        // The gap and absorption passes alone (these straight pieces are lines too).
        let plain = MergeParams { line_gap_m: None, ..Default::default() };
        // a and b: 0.21 m apart, same temperature → one; c: 0.1 m from a but 4 K colder; d: far.
        let frags = [f(&a, 10.0), f(&b, 10.5), f(&c, 14.0), f(&d, 10.0)];
        assert_eq!(merge_fragments(&frags, &plain), vec![0, 0, 2, 3]);
        assert_eq!(merge_fragments(&frags, &MergeParams { gap_m: None, ..plain }), vec![0, 1, 2, 3]);
        // A 10-point piece 0.8 m beyond d joins it (small, same temperature); 14 °C does not.
        let (e, g) = (line(4.4, 0.0)[..10].to_vec(), line(4.4, 0.2)[..10].to_vec());
        let frags = [f(&a, 10.0), f(&d, 10.0), f(&e, 10.2), f(&g, 14.0)];
        assert_eq!(merge_fragments(&frags, &plain), vec![0, 1, 1, 3]);
        assert_eq!(merge_fragments(&frags, &MergeParams { absorb_m: None, ..plain }), vec![0, 1, 2, 3]);
    }

    #[test]
    fn the_two_ends_of_a_pipe_join_and_parallel_pipes_do_not() {
        // A pipe of 2.5 cm radius along x, its visible half sampled, between x0 and x1.
        let pipe = |x0: f64, x1: f64, y: f64, seed: u64| {
            let mut s = seed;
            (0..400)
                .map(|_| {
                    let (x, a) = (x0 + (x1 - x0) * lcg(&mut s), std::f64::consts::PI * lcg(&mut s));
                    [x, y + 0.025 * a.cos(), 3.0 - 0.025 * a.sin()]
                })
                .collect::<Vec<_>>()
        };
        fn f(p: &[[f64; 3]], t: f64) -> Fragment<'_, u8> {
            Fragment { kind: 0, points: p, median_c: t }
        }
        let on = MergeParams { line_gap_m: Some(3.0), ..Default::default() };
        // Two ends of one pipe 2.5 m apart; in the gap a piece of a pipe 6 cm beside it at the
        // same temperature, and a panel (not a line); the far end of another pipe beyond the limit.
        let (a, b, c, e) = (pipe(0.0, 1.5, 0.0, 1), pipe(4.0, 5.5, 0.0, 2), pipe(3.0, 3.5, 0.06, 3), pipe(9.0, 10.0, 0.0, 4));
        let panel: Vec<[f64; 3]> = (0..400).map(|i| [2.0 + (i % 20) as f64 * 0.03, (i / 20) as f64 * 0.03 - 0.3, 3.0]).collect();
        let frags = [f(&a, 10.0), f(&b, 10.3), f(&c, 10.0), f(&panel, 10.0), f(&e, 10.0)];
        assert_eq!(merge_fragments(&frags, &on), vec![0, 0, 2, 3, 4]);
        // On by default; "off" keeps them apart.
        assert_eq!(merge_fragments(&frags, &MergeParams::default()), vec![0, 0, 2, 3, 4]);
        assert_eq!(merge_fragments(&frags, &MergeParams { line_gap_m: None, ..Default::default() }), vec![0, 1, 2, 3, 4]);
        // A short piece 2.4 m beyond an end, on its line: too short to be a line of its own
        // (16 points over 0.3 m of a pipe 5 cm across), it joins. The same piece 6 cm beside
        // the line does not, nor does a blob as wide as a fixture centred on the line.
        let piece = |y: f64| pipe(3.9, 4.2, y, 6)[..16].to_vec();
        let (on_line, beside) = (piece(0.0), piece(0.06));
        let blob: Vec<[f64; 3]> = (0..16).map(|i| [3.9 + (i % 4) as f64 * 0.1, (i / 4) as f64 * 0.1 - 0.15, 3.0]).collect();
        for (p, joins) in [(&on_line, true), (&beside, false), (&blob, false)] {
            let frags = [f(&a, 10.0), f(p, 10.2)];
            assert_eq!(merge_fragments(&frags, &on), if joins { vec![0, 0] } else { vec![0, 1] });
        }
        // One end and, 2.5 m on, a piece 6 cm beside the line: a slanted line fits them as
        // thinly, but neither lies on the other's line.
        let beside = pipe(4.0, 5.5, 0.06, 5);
        let frags = [f(&a, 10.0), f(&beside, 10.0)];
        assert_eq!(merge_fragments(&frags, &on), vec![0, 1]);
        // The few visible points of a far end, on the line: four join, two do not (no spread
        // to test them by).
        for (n, joins) in [(4, true), (2, false)] {
            let far = pipe(3.6, 3.7, 0.0, 7)[..n].to_vec();
            let frags = [f(&a, 10.0), f(&far, 10.0)];
            assert_eq!(merge_fragments(&frags, &on), if joins { vec![0, 0] } else { vec![0, 1] }, "{n} points");
        }
        // A 40 cm piece (50 points) and, 2.3 m on, a 50 cm piece of the same pipe: the first's
        // fitted direction (tilted by how its half circumference happens to be sampled) misses
        // the second by more than the pipe's width, but it is known only to a degree or two,
        // and the union is as thin as its parts. (Pieces this short cannot tell a pipe 15 cm
        // beside from a slanted one; the long ends 6 cm apart above stay apart.)
        let (first, second) = (pipe(0.0, 0.4, 0.0, 8)[..50].to_vec(), pipe(2.7, 3.2, 0.0, 9)[..60].to_vec());
        let miss = off_line(Moments::of(&second).line().expect("a line").0, &Moments::of(&first).line().expect("a line"));
        assert!(miss > 0.04, "{miss}");
        assert_eq!(merge_fragments(&[f(&first, 10.0), f(&second, 10.0)], &on), vec![0, 0]);
        // Another temperature stays apart; a gap beyond the limit too.
        let frags = [f(&a, 10.0), f(&b, 14.0)];
        assert_eq!(merge_fragments(&frags, &on), vec![0, 1]);
        let frags = [f(&a, 10.0), f(&b, 10.0)];
        assert_eq!(merge_fragments(&frags, &MergeParams { line_gap_m: Some(2.0), ..Default::default() }), vec![0, 1]);
    }

    #[test]
    fn pairs_exactly_at_the_radius_are_linked() {
        let pts = vec![[0.0, 0.0, 0.0], [0.25, 0.0, 0.0], [0.5, 0.0, 0.0], [0.75, 0.0, 0.0]];
        let labels = components(&pts, &ClusterParams { radius_m: 0.25, min_points: 1 });
        assert!(labels.iter().all(|l| *l == Some(0)));
    }

    #[test]
    fn offsets_cover_every_cube_within_reach() {
        let g = Grid::new(0.1);
        assert_eq!(g.neighbour_offsets().len(), 124);
        // Every point pair within the radius falls in the same cube or an offset cube.
        let mut s = 7;
        for _ in 0..20_000 {
            let p = [lcg(&mut s), lcg(&mut s), lcg(&mut s)];
            let d = [lcg(&mut s) - 0.5, lcg(&mut s) - 0.5, lcg(&mut s) - 0.5];
            let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            let q = [p[0] + d[0] / n * 0.0999, p[1] + d[1] / n * 0.0999, p[2] + d[2] / n * 0.0999];
            let (a, b) = (g.cell(&p), g.cell(&q));
            let o = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
            assert!(o == [0, 0, 0] || g.neighbour_offsets().contains(&o), "{o:?}");
        }
    }
}
