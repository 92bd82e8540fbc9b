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
}

/// Default absorption distance: below the 1.2 m between neighbouring ceiling slots' elements
/// of one kind in a room, enough for pipe pieces seen between occluders.
pub const DEFAULT_ABSORB_M: f64 = 1.0;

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
    group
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
        // a and b: 0.21 m apart, same temperature → one; c: 0.1 m from a but 4 K colder; d: far.
        let frags = [f(&a, 10.0), f(&b, 10.5), f(&c, 14.0), f(&d, 10.0)];
        assert_eq!(merge_fragments(&frags, &MergeParams::default()), vec![0, 0, 2, 3]);
        assert_eq!(merge_fragments(&frags, &MergeParams { gap_m: None, ..Default::default() }), vec![0, 1, 2, 3]);
        // A 10-point piece 0.8 m beyond d joins it (small, same temperature); 14 °C does not.
        let (e, g) = (line(4.4, 0.0)[..10].to_vec(), line(4.4, 0.2)[..10].to_vec());
        let frags = [f(&a, 10.0), f(&d, 10.0), f(&e, 10.2), f(&g, 14.0)];
        assert_eq!(merge_fragments(&frags, &MergeParams::default()), vec![0, 1, 1, 3]);
        assert_eq!(merge_fragments(&frags, &MergeParams { absorb_m: None, ..Default::default() }), vec![0, 1, 2, 3]);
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
