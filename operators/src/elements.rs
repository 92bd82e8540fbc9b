//! Statistics of a detected element (DESIGN §4 `elements`): the centroid of its visible
//! surface, area-weighted, its bounding box, temperatures and contributing scans.
//!
//! Area weighting ([`surface_weights`]): a point stands for its LiDAR footprint,
//! (range · angular spacing)², divided by the cosine of the incidence angle and shared among
//! the scans that sampled the same spot. Points where the rig sampled densely (close range,
//! two scans overlapping) stand for small patches and do not pull the centroid.
//!
//! ```
//! use thermoflow_operators::elements::{summarise, Sample};
//! // A 1 m × 1 m ceiling patch 1.5 m above the rig, its left half sampled by two scans.
//! let mut samples = Vec::new();
//! for scan in 0..2u32 {
//!     for i in 0..100 {
//!         for j in 0..100 {
//!             let p = [i as f64 * 0.01 - 0.2, j as f64 * 0.01 - 0.5, 1.5];
//!             if scan == 0 || p[0] < 0.3 {
//!                 samples.push(Sample { position: p, temperature_c: Some(30.0), scan, origin: [0.0; 3], spacing_rad: 0.0067 });
//!             }
//!         }
//!     }
//! }
//! let s = summarise(&samples);
//! let plain = samples.iter().map(|q| q.position[0]).sum::<f64>() / samples.len() as f64;
//! assert!((s.centroid[0] - 0.295).abs() < 0.03, "{}", s.centroid[0]);
//! assert!((plain - 0.295).abs() > 0.08); // the plain mean is pulled to the twice-sampled half
//! ```
use crate::cells::CellIndex;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;
use std::num::NonZeroUsize;

/// Summary of one element.
#[derive(Debug, Clone, PartialEq)]
pub struct ElementStats {
    /// Points.
    pub n_points: u32,
    /// Area-weighted centroid, room frame.
    pub centroid: [f64; 3],
    /// Bounding box corner (minimum).
    pub min: [f64; 3],
    /// Bounding box corner (maximum).
    pub max: [f64; 3],
    /// Mean temperature, °C.
    pub t_mean_c: f32,
    /// Lowest temperature, °C.
    pub t_min_c: f32,
    /// Highest temperature, °C.
    pub t_max_c: f32,
    /// Distinct scans contributing points.
    pub n_scans: u32,
}

/// One point of an element as the LiDAR saw it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Position, room frame.
    pub position: [f64; 3],
    /// Temperature, °C; None for a point the TIR camera sees without a temperature (its pixels
    /// straddle a thermal edge, or it took an occluder's): it is part of the element's surface
    /// (centroid, box, points) but not of its temperatures.
    pub temperature_c: Option<f32>,
    /// Scan that measured it.
    pub scan: u32,
    /// That scan's LiDAR origin, room frame.
    pub origin: [f64; 3],
    /// The scan's angular point spacing, radians.
    pub spacing_rad: f64,
}

/// Neighbours for the local normal of [`surface_weights`].
pub const NORMAL_NEIGHBOURS: usize = 10;
/// Smallest |cos(incidence)| of [`surface_weights`] (≈ 76°): grazing points are capped.
pub const MIN_COS_INCIDENCE: f64 = 0.25;

/// Surface area each sample stands for: its LiDAR footprint (range · spacing)² divided by
/// the cosine of the incidence angle (normal from the local neighbourhood), shared among the
/// scans that sampled the same spot (distinct scans within 1.5 footprints), so that neither
/// the dense patch near the rig, nor grazing views, nor two overlapping scans pull the
/// centroid. Elements of ≤ NORMAL_NEIGHBOURS points have no normals: equal weights.
pub fn surface_weights(samples: &[Sample]) -> Vec<f64> {
    let all: Vec<usize> = (0..samples.len()).collect();
    surface_weights_at(samples, &all).into_iter().map(|w| w.weight).collect()
}

/// A sample's [`surface_weights`] weight, with how far from the sample the element's other
/// samples decide it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceWeight {
    /// The weight.
    pub weight: f64,
    /// Squared distance (m²) within which the element's samples are all the weight depends
    /// on: the 1.5 footprints whose samples give the scans and, where they are at least
    /// NORMAL_NEIGHBOURS, the normal; else the farthest of the NORMAL_NEIGHBOURS nearest.
    /// Within it the samples' order does not matter either, except where two neighbours lie
    /// at the same distance: then, and in an element too small for normals (its weights
    /// depend on its size), it is infinite.
    pub reach_m2: f64,
}

/// The [`surface_weights`] of the samples at indices `at` (the same bits as over all of
/// them), with their reach.
pub fn surface_weights_at(samples: &[Sample], at: &[usize]) -> Vec<SurfaceWeight> {
    if samples.len() <= NORMAL_NEIGHBOURS {
        return vec![SurfaceWeight { weight: 1.0, reach_m2: f64::INFINITY }; at.len()];
    }
    let points: Vec<[f64; 3]> = samples.iter().map(|s| s.position).collect();
    // The tree only for the queries the cells do not answer (built once, when first needed).
    let kd = std::sync::OnceLock::new();
    let tree = || -> &ImmutableKdTree<f64, 3> { kd.get_or_init(|| ImmutableKdTree::new_from_slice(&points).expect("non-empty")) };
    let k = NonZeroUsize::new(NORMAL_NEIGHBOURS).expect("non-zero");
    let footprints: Vec<_> = at.iter().map(|&i| footprint(&samples[i])).collect();
    // The scans' reach (1.5 footprints) of a typical sample as the cells' side.
    let mut sides: Vec<f64> = footprints.iter().map(|f| 1.5 * f.2).filter(|r| *r > 0.0 && r.is_finite()).collect();
    let cells = (!sides.is_empty()).then(|| {
        let mid = sides.len() / 2;
        CellIndex::new(&points, *sides.select_nth_unstable_by(mid, f64::total_cmp).1)
    });
    // Each sample on its own: in parallel (a room's last step, often with cores idle).
    at.par_iter()
        .zip(&footprints)
        .map_init(
            || (Vec::new(), Vec::new()),
            |(around, scans): &mut (Vec<(f64, u32)>, Vec<u32>), (&i, &(v, range, side))| {
                let p = samples[i].position;
                let reach = (1.5 * side).powi(2);
                // Unordered: what is taken of them below does not depend on their order.
                around.clear();
                if !cells.as_ref().is_some_and(|c| c.within(p, reach, around)) {
                    around.extend(
                        tree().query(&p).within::<SquaredEuclidean<f64>>(reach).unsorted().execute().iter().map(|n| (n.distance, n.item)),
                    );
                }
                scans.clear();
                scans.extend(around.iter().map(|(_, i)| samples[*i as usize].scan));
                scans.sort_unstable();
                scans.dedup();
                // The normal's neighbours: the nearest of those within reach when there are
                // enough (they are then the nearest of all), else a query of its own (one more,
                // to see a tie at the last place). Where two of them, or the last and the next,
                // lie at the same distance, which is taken, and the order of the sums, follow the
                // samples' order: such a weight has no reach.
                let k = k.get();
                let ties = |a: &[(f64, u32)]| a.windows(2).any(|w| w[0].0 == w[1].0);
                let reach_m2 = if around.len() >= k {
                    let nearest = |a: &(f64, u32), b: &(f64, u32)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
                    around.select_nth_unstable_by(k - 1, nearest);
                    let last = around[k - 1].0;
                    let tie = around[k..].iter().any(|(d, _)| *d == last);
                    around[..k].sort_unstable_by(nearest);
                    if tie || ties(&around[..k]) {
                        f64::INFINITY
                    } else {
                        reach
                    }
                } else {
                    // The k + 1 nearest from the cells; where two of them tie, which the tree
                    // takes decides, so the tree is asked.
                    around.clear();
                    if !cells.as_ref().is_some_and(|c| c.nearest(p, k + 1, around)) || ties(around) {
                        around.clear();
                        let n = NonZeroUsize::new(k + 1).expect("non-zero");
                        around
                            .extend(tree().query(&p).nearest_n::<SquaredEuclidean<f64>>(n).execute().iter().map(|n| (n.distance, n.item)));
                    }
                    // Those are all within the farthest of them (and the scans' reach is nearer).
                    if ties(around) {
                        f64::INFINITY
                    } else {
                        around[..k].iter().map(|n| n.0).fold(reach, f64::max)
                    }
                };
                // Either way the k nearest lead `around`, nearest first.
                let nb: [[f64; 3]; NORMAL_NEIGHBOURS] = std::array::from_fn(|j| points[around[j].1 as usize]);
                SurfaceWeight { weight: side * side / incidence_cos(&nb, v, range) / scans.len().max(1) as f64, reach_m2 }
            },
        )
        .collect()
}

/// Relative slack of the reuse test of [`surface_weights_reusing`]: a changed sample this
/// close to a weight's reach counts as within it.
const REUSE_SLACK: f64 = 1e-9;

/// The [`surface_weights`] of `samples`, taking over weights computed before where nothing
/// they depend on changed. `previous[i]`: sample `i`'s weight in an earlier element (its
/// group `g`) with the same sample at the same place; `changed[g]`: the samples by which that
/// element and this one differ (positions of those only one of them holds). A weight is
/// taken over when no changed sample lies within its (finite) reach; the others are
/// computed. The result is the bits [`surface_weights_at`] gives over all, with the number
/// of weights taken over.
pub fn surface_weights_reusing(
    samples: &[Sample],
    previous: &[Option<(SurfaceWeight, usize)>],
    changed: &[Vec<[f64; 3]>],
) -> (Vec<SurfaceWeight>, usize) {
    assert_eq!(previous.len(), samples.len(), "one previous weight (or none) per sample");
    let trees: Vec<Option<ImmutableKdTree<f64, 3>>> =
        changed.iter().map(|c| (!c.is_empty()).then(|| ImmutableKdTree::new_from_slice(c).expect("non-empty"))).collect();
    let kept: Vec<Option<SurfaceWeight>> = samples
        .par_iter()
        .zip(previous)
        .map(|(s, prev)| {
            let (w, g) = (*prev)?;
            match trees.get(g)? {
                _ if !w.reach_m2.is_finite() => None,
                None => Some(w),
                Some(t) => {
                    let nearest = t.query(&s.position).nearest_one::<SquaredEuclidean<f64>>().execute().distance;
                    (nearest > w.reach_m2 * (1.0 + REUSE_SLACK)).then_some(w)
                }
            }
        })
        .collect();
    let redo: Vec<usize> = (0..samples.len()).filter(|&i| kept[i].is_none()).collect();
    let reused = samples.len() - redo.len();
    let mut fresh = if redo.is_empty() { Vec::new() } else { surface_weights_at(samples, &redo) }.into_iter();
    (kept.into_iter().map(|k| k.unwrap_or_else(|| fresh.next().expect("one fresh weight per sample redone"))).collect(), reused)
}

/// Area weights from the points themselves, for points no scanner footprint describes (an
/// image-based reconstruction's, sampled as densely as its views happened to overlap): the
/// element's occupied cells of side `cell_m` each count once, shared among their points.
/// With cells no smaller than the largest gap between neighbouring points (the clustering
/// radius), a thin pipe and a panel alike are weighted by the extent they cover, not by how
/// often they were sampled.
///
/// ```
/// use thermoflow_operators::elements::{density_weights, Sample};
/// // A 1 m × 0.1 m strip along x, its first half sampled four times as densely each way.
/// let mut samples = Vec::new();
/// for i in 0..1000 {
///     let x = i as f64 * 0.001;
///     let (every, rows) = if x < 0.5 { (1, 40) } else { (4, 10) };
///     if i % every == 0 {
///         for j in 0..rows {
///             let y = j as f64 * 0.1 / rows as f64;
///             samples.push(Sample { position: [x, y, 0.0], temperature_c: Some(20.0), scan: 0, origin: [0.0; 3], spacing_rad: 0.0 });
///         }
///     }
/// }
/// let w = density_weights(&samples, 0.04);
/// let cx = samples.iter().zip(&w).map(|(s, w)| s.position[0] * w).sum::<f64>() / w.iter().sum::<f64>();
/// let plain = samples.iter().map(|s| s.position[0]).sum::<f64>() / samples.len() as f64;
/// assert!(plain < 0.4 && (cx - 0.5).abs() < 0.02, "{cx} {plain}");
/// ```
pub fn density_weights(samples: &[Sample], cell_m: f64) -> Vec<f64> {
    let cell = |p: &[f64; 3]| p.map(|c| crate::floor_f64(c / cell_m) as i64);
    let mut counts: std::collections::HashMap<[i64; 3], u32> = std::collections::HashMap::new();
    for s in samples {
        *counts.entry(cell(&s.position)).or_default() += 1;
    }
    samples.iter().map(|s| 1.0 / counts[&cell(&s.position)] as f64).collect()
}

/// A sample's ray from its scan's origin, its range and its footprint side (range × spacing).
fn footprint(s: &Sample) -> ([f64; 3], f64, f64) {
    let p = s.position;
    let v = [p[0] - s.origin[0], p[1] - s.origin[1], p[2] - s.origin[2]];
    let range = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt().max(1e-6);
    (v, range, range * s.spacing_rad)
}

/// |cos| of the incidence of ray `v` (length `range`) on the surface of `neighbours`
/// (1 without a normal), at least [`MIN_COS_INCIDENCE`].
fn incidence_cos(neighbours: &[[f64; 3]], v: [f64; 3], range: f64) -> f64 {
    normal(neighbours).map_or(1.0, |n| ((n[0] * v[0] + n[1] * v[1] + n[2] * v[2]) / range).abs()).max(MIN_COS_INCIDENCE)
}

/// Unit normal of a neighbourhood (smallest principal axis); None when degenerate.
fn normal(points: &[[f64; 3]]) -> Option<[f64; 3]> {
    let n = points.len() as f64;
    let mut c = [0.0; 3];
    for p in points {
        for k in 0..3 {
            c[k] += p[k] / n;
        }
    }
    let mut m = nalgebra::Matrix3::<f64>::zeros();
    for p in points {
        let d = nalgebra::Vector3::new(p[0] - c[0], p[1] - c[1], p[2] - c[2]);
        m += d * d.transpose();
    }
    let e = m.symmetric_eigen();
    let (i, _) = e.eigenvalues.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1))?;
    let v = e.eigenvectors.column(i);
    v.iter().all(|x| x.is_finite()).then(|| [v[0], v[1], v[2]])
}

/// Summarises an element from its samples, area-weighted by [`surface_weights`].
pub fn summarise(samples: &[Sample]) -> ElementStats {
    summarise_weighted(samples, &surface_weights(samples))
}

/// Summarises an element from its samples and their [`surface_weights`] `w` (computed
/// earlier: they depend on the samples' geometry, not on their temperatures). Centroid, box,
/// points and scans are of all samples; the temperatures of those that have one.
pub fn summarise_weighted(samples: &[Sample], w: &[f64]) -> ElementStats {
    assert_eq!(w.len(), samples.len(), "one weight per sample");
    let total: f64 = w.iter().sum();
    let mut centroid = [0.0; 3];
    let mut min = [f64::INFINITY; 3];
    let mut max = [f64::NEG_INFINITY; 3];
    for (s, wi) in samples.iter().zip(w) {
        for k in 0..3 {
            centroid[k] += wi * s.position[k] / total;
            min[k] = min[k].min(s.position[k]);
            max[k] = max[k].max(s.position[k]);
        }
    }
    let temps = || samples.iter().filter_map(|s| s.temperature_c);
    let t_sum: f64 = temps().map(f64::from).sum();
    let mut distinct: Vec<u32> = samples.iter().map(|s| s.scan).collect();
    distinct.sort_unstable();
    distinct.dedup();
    ElementStats {
        n_points: samples.len() as u32,
        centroid,
        min,
        max,
        t_mean_c: (t_sum / temps().count().max(1) as f64) as f32,
        t_min_c: temps().fold(f32::INFINITY, f32::min),
        t_max_c: temps().fold(f32::NEG_INFINITY, f32::max),
        n_scans: distinct.len() as u32,
    }
}

/// What a building element is, told from its heat signature and its shape: the classes the
/// IFC export writes (IfcLightFixture, IfcSpaceHeater, IfcPipeSegment, a cooling panel as a
/// proxy of that type, and a plain proxy for the rest).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ElementClass {
    /// A hot, flat, horizontal element under the ceiling.
    LightFixture,
    /// A cold, flat, horizontal element under the ceiling (a radiant cooling panel).
    CoolingPanel,
    /// A hot element in the lower half of the room, standing at least 15 cm tall (a
    /// radiator or convector).
    SpaceHeater,
    /// A long thin element: its longest side at least 5 times its second, and that second
    /// side at most 30 cm (a pipe, hot or cold).
    PipeSegment,
    /// None of the above.
    Unclassified,
}

impl ElementClass {
    /// Its name in tables and property sets.
    pub fn name(self) -> &'static str {
        match self {
            ElementClass::LightFixture => "light_fixture",
            ElementClass::CoolingPanel => "cooling_panel",
            ElementClass::SpaceHeater => "space_heater",
            ElementClass::PipeSegment => "pipe_segment",
            ElementClass::Unclassified => "unclassified",
        }
    }
}

/// The class of an element with bounding box `min`..`max` and centroid `centroid` (room
/// frame, z up), `hot` or cold, in a room whose floor and ceiling are at `floor_z` and
/// `ceiling_z` (metres). The rules, in order: long and thin → pipe; flat (height at most a
/// quarter of its shorter horizontal side, or at most 8 cm and half that side) with its centroid in the top quarter of the room →
/// light fixture if hot, cooling panel if cold; hot, 15 cm tall or more, centroid in the lower
/// half → space heater; anything else unclassified. The box is the room's axes': an element
/// that runs diagonally to them looks wider than it is (a diagonal pipe may be unclassified).
pub fn classify(hot: bool, min: [f64; 3], max: [f64; 3], centroid: [f64; 3], floor_z: f64, ceiling_z: f64) -> ElementClass {
    let size = [max[0] - min[0], max[1] - min[1], max[2] - min[2]].map(|v| v.max(0.0));
    let mut sorted = size;
    sorted.sort_by(|a, b| b.total_cmp(a));
    if sorted[0] >= 5.0 * sorted[1] && sorted[1] <= 0.30 {
        return ElementClass::PipeSegment;
    }
    let height = (ceiling_z - floor_z).max(1e-6);
    let at = (centroid[2] - floor_z) / height;
    // Flat: thin against its smaller side, or, for the part of a fixture a sparse scan saw,
    // at most 8 cm thick and still twice as wide as thick (a piece of pipe is not).
    let narrow = size[0].min(size[1]);
    let flat = size[2] <= 0.25 * narrow || (size[2] <= 0.08 && narrow >= 2.0 * size[2]);
    if flat && at >= 0.75 {
        return if hot { ElementClass::LightFixture } else { ElementClass::CoolingPanel };
    }
    if hot && at <= 0.5 && size[2] >= 0.15 {
        return ElementClass::SpaceHeater;
    }
    ElementClass::Unclassified
}

#[cfg(test)]
mod tests {
    #[test]
    fn classes_of_the_synthetic_room_elements() {
        use super::{classify, ElementClass::*};
        let (floor, ceiling) = (0.0, 3.0);
        // A 60 cm ceiling light and a 1.2 m × 0.6 m cooling panel, 5 cm and 4 cm thick.
        assert_eq!(classify(true, [1.0, 1.0, 2.94], [1.6, 1.6, 2.99], [1.3, 1.3, 2.97], floor, ceiling), LightFixture);
        assert_eq!(classify(false, [1.0, 1.0, 2.95], [2.2, 1.6, 2.99], [1.6, 1.3, 2.95], floor, ceiling), CoolingPanel);
        // Two 6 cm pipes 11 cm apart along a wall (one element), hot or cold.
        for hot in [false, true] {
            assert_eq!(classify(hot, [4.8, 0.6, 2.61], [4.9, 5.4, 2.78], [4.85, 3.0, 2.7], floor, ceiling), PipeSegment);
        }
        // A radiator 1 m wide, 10 cm deep, 60 cm tall; the same box cold is no heater.
        assert_eq!(classify(true, [2.0, 0.05, 0.15], [3.0, 0.15, 0.75], [2.5, 0.15, 0.45], floor, ceiling), SpaceHeater);
        assert_eq!(classify(false, [2.0, 0.05, 0.15], [3.0, 0.15, 0.75], [2.5, 0.15, 0.45], floor, ceiling), Unclassified);
        // A warm patch of floor, a light box hanging at mid height.
        assert_eq!(classify(true, [1.0, 1.0, 0.0], [2.0, 2.0, 0.02], [1.5, 1.5, 0.01], floor, ceiling), Unclassified);
        assert_eq!(classify(true, [1.0, 1.0, 1.5], [1.6, 1.6, 1.55], [1.3, 1.3, 1.52], floor, ceiling), Unclassified);
        // The part of a light a sparse scan saw (17 × 31 cm, 4.7 cm thick); a 20 cm piece of
        // pipe under the ceiling is no light.
        assert_eq!(classify(true, [1.0, 1.0, 3.2], [1.175, 1.313, 3.247], [1.1, 1.1, 3.25], floor, 3.31), LightFixture);
        assert_eq!(classify(true, [4.8, 1.0, 2.72], [4.86, 1.2, 2.78], [4.83, 1.1, 2.75], floor, ceiling), Unclassified);
        // A room whose floor is not at z = 0.
        assert_eq!(classify(true, [1.0, 1.0, 12.94], [1.6, 1.6, 12.99], [1.3, 1.3, 12.97], 10.0, 13.0), LightFixture);
    }

    use super::*;

    /// Surface weights by brute force: the normal from the NORMAL_NEIGHBOURS nearest (ties by
    /// index), the scans within 1.5 footprints.
    fn reference_weights(samples: &[Sample]) -> Vec<f64> {
        let d2 = |a: &[f64; 3], b: &[f64; 3]| (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>();
        samples
            .iter()
            .map(|s| {
                let p = s.position;
                let (v, range, side) = footprint(s);
                let mut order: Vec<(f64, usize)> = samples.iter().enumerate().map(|(i, q)| (d2(&p, &q.position), i)).collect();
                order.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                let nb: Vec<[f64; 3]> = order[..NORMAL_NEIGHBOURS].iter().map(|(_, i)| samples[*i].position).collect();
                let mut scans: Vec<u32> = order.iter().filter(|(d, _)| *d <= (1.5 * side).powi(2)).map(|(_, i)| samples[*i].scan).collect();
                scans.sort_unstable();
                scans.dedup();
                side * side / incidence_cos(&nb, v, range) / scans.len().max(1) as f64
            })
            .collect()
    }

    /// Weights taken over from an earlier element are the bits a fresh computation gives:
    /// elements that lost samples, gained samples (some between the old ones, some farther
    /// away), and one made of two earlier elements, each against [`surface_weights`] of the
    /// new samples; and most weights are taken over when little changed.
    #[test]
    fn reused_weights_are_the_fresh_ones() {
        let mut rng = crate::rng::XorShift::new(0x77e1_9c3b);
        let patch = |n: usize, x0: f64, scan: u32, rng: &mut crate::rng::XorShift| -> Vec<Sample> {
            (0..n)
                .map(|_| {
                    let (x, y) = (x0 + rng.unit() * 0.3, rng.unit() * 0.3);
                    Sample {
                        position: [x, y, 2.5 + 0.05 * x * y],
                        temperature_c: Some(30.0),
                        scan,
                        origin: [0.2, 0.1, 0.0],
                        spacing_rad: 0.003,
                    }
                })
                .collect()
        };
        for trial in 0..12 {
            let mut old: Vec<Sample> = patch(700, 0.0, 0, &mut rng);
            old.extend(patch(500, 0.1, 1, &mut rng));
            let other = patch(400, 0.25, 2, &mut rng);
            let all: Vec<usize> = (0..old.len()).collect();
            let (w_old, w_other) = (surface_weights_at(&old, &all), surface_weights_at(&other, &(0..other.len()).collect::<Vec<_>>()));
            // The new element: the old one with every 50th sample dropped, new samples spliced
            // in, and (every third trial) the other element appended.
            let mut new = Vec::new();
            let mut previous = Vec::new();
            let mut changed = vec![Vec::new(), Vec::new()];
            let extra = patch(if trial % 2 == 0 { 3 } else { 30 }, if trial % 4 < 2 { 0.0 } else { 0.5 }, 1, &mut rng);
            for (i, s) in old.iter().enumerate() {
                if i % 50 == 7 {
                    changed[0].push(s.position);
                    continue;
                }
                new.push(*s);
                previous.push(Some((w_old[i], 0)));
                if i % 97 == 3 && !extra.is_empty() {
                    let e = extra[i % extra.len()];
                    new.push(e);
                    previous.push(None);
                }
            }
            let merged = trial % 3 == 0;
            if merged {
                for (s, w) in other.iter().zip(&w_other) {
                    new.push(*s);
                    previous.push(Some((*w, 1)));
                }
            }
            // What each earlier element lacks of the new one.
            for (s, p) in new.iter().zip(&previous) {
                match p {
                    Some((_, 0)) => changed[1].push(s.position),
                    Some((_, _)) => changed[0].push(s.position),
                    None => changed.iter_mut().for_each(|c| c.push(s.position)),
                }
            }
            if !merged {
                changed[1].clear();
            }
            let (got, reused) = surface_weights_reusing(&new, &previous, &changed);
            let fresh = surface_weights(&new);
            for (i, (a, b)) in got.iter().zip(&fresh).enumerate() {
                assert_eq!(a.weight.to_bits(), b.to_bits(), "trial {trial}, sample {i}: {} against {b}", a.weight);
            }
            assert!(reused > new.len() / 2 && reused < new.len(), "trial {trial}: {reused} of {} taken over", new.len());
        }
    }

    /// Two scans over a jittered, gently curved patch: spots with more than NORMAL_NEIGHBOURS
    /// samples within reach (the normal from those) and spots with fewer (a query of its own).
    #[test]
    fn surface_weights_match_brute_force() {
        let mut rng = crate::rng::XorShift::new(0x9e37_79b9_7f4a_7c15);
        let mut next = || rng.unit();
        let mut samples = Vec::new();
        for scan in 0..2u32 {
            for _ in 0..600 {
                let (x, y) = (next() * 0.1, next() * 0.1);
                let spacing = if scan == 0 { 0.004 } else { 0.0015 };
                samples.push(Sample {
                    position: [x, y, 2.0 + 0.1 * x * x],
                    temperature_c: Some(30.0),
                    scan,
                    origin: [0.1, 0.1, 0.0],
                    spacing_rad: spacing,
                });
            }
        }
        let fast = surface_weights(&samples);
        let slow = reference_weights(&samples);
        for (a, b) in fast.iter().zip(&slow) {
            assert!((a - b).abs() <= 1e-12 * b.abs(), "{a} vs {b}");
        }
    }

    #[test]
    fn uniform_patch_centroid_and_box() {
        let samples: Vec<Sample> = (0..400)
            .map(|i| Sample {
                position: [(i % 20) as f64 * 0.05, (i / 20) as f64 * 0.05, 2.0],
                temperature_c: Some(30.0 + (i % 2) as f32),
                scan: (i % 3) as u32,
                origin: [0.475, 0.475, 0.0],
                spacing_rad: 0.025,
            })
            .collect();
        let s = summarise(&samples);
        assert!((s.centroid[0] - 0.475).abs() < 1e-3 && (s.centroid[1] - 0.475).abs() < 1e-3, "{:?}", s.centroid);
        assert_eq!(s.min, [0.0, 0.0, 2.0]);
        assert!((s.max[0] - 0.95).abs() < 1e-12);
        assert_eq!((s.t_min_c, s.t_max_c, s.t_mean_c, s.n_scans, s.n_points), (30.0, 31.0, 30.5, 3, 400));
    }

    /// Samples without a temperature shape the centroid and the box but not the temperatures.
    #[test]
    fn samples_without_a_temperature_count_for_the_surface_only() {
        let samples: Vec<Sample> = (0..4)
            .map(|i| Sample {
                position: [i as f64, 0.0, 2.0],
                temperature_c: (i < 2).then_some(10.0 + i as f32),
                scan: i,
                origin: [0.0; 3],
                spacing_rad: 0.01,
            })
            .collect();
        let s = summarise_weighted(&samples, &[1.0; 4]);
        assert_eq!((s.n_points, s.n_scans, s.centroid, s.max[0]), (4, 4, [1.5, 0.0, 2.0], 3.0));
        assert_eq!((s.t_min_c, s.t_max_c, s.t_mean_c), (10.0, 11.0, 10.5));
    }

    /// A 2 m pipe (radius 3 cm) seen from a rig 2 m to its side, sampled at a fixed angular
    /// spacing: the near part is dense, the far end sparse and grazing. The weighted centroid
    /// is the middle of the pipe; the plain mean is pulled towards the rig.
    #[test]
    fn pipe_seen_obliquely() {
        let origin = [0.0, 0.0, 0.0];
        let spacing = 0.004;
        let mut samples = Vec::new();
        // Rays in a fan; intersect the cylinder x = 2, z = 0 (axis along y from 0 to 2).
        let mut a = -0.3f64;
        while a < 1.2 {
            let mut e = -0.03f64;
            while e < 0.03 {
                let d = [a.cos() * e.cos(), a.sin() * e.cos(), e.sin()];
                // |(o + t d) − axis|² = r² in the xz plane.
                let (dx, dz) = (d[0], d[2]);
                let (b, c) = (-2.0 * 2.0 * dx, 4.0 - 0.03f64 * 0.03);
                let qa = dx * dx + dz * dz;
                let disc = b * b - 4.0 * qa * c;
                if disc >= 0.0 {
                    let t = (-b - disc.sqrt()) / (2.0 * qa);
                    let p = [t * d[0], t * d[1], t * d[2]];
                    if (0.0..=2.0).contains(&p[1]) {
                        samples.push(Sample { position: p, temperature_c: Some(10.0), scan: 0, origin, spacing_rad: spacing });
                    }
                }
                e += spacing;
            }
            a += spacing;
        }
        let s = summarise(&samples);
        let plain = samples.iter().map(|s| s.position[1]).sum::<f64>() / samples.len() as f64;
        assert!((s.centroid[1] - 1.0).abs() < 0.05, "weighted {} plain {plain}", s.centroid[1]);
        assert!((plain - 1.0).abs() > 0.15, "{plain}");
    }
}
