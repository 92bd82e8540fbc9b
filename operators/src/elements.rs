//! Statistics of a detected element (DESIGN §4 `elements`): the centroid of its visible
//! surface, area-weighted, its bounding box, temperatures and contributing scans.
//!
//! Area weighting: a point stands for the patch of surface around it, whose area is
//! proportional to the squared distance to its k-th nearest neighbour within the element
//! (k = [`AREA_NEIGHBOURS`]). Points where the rig sampled densely (close range, two scans
//! overlapping) get small patches, so they do not pull the centroid. Weights are clipped to
//! [1/16, 16] × their median so that a few isolated points cannot dominate either.
//!
//! ```
//! use thermoflow_operators::elements::summarise;
//! // A 1 m × 1 m patch sampled at 1 cm on its left half and 4 cm on its right half.
//! let mut p = Vec::new();
//! for i in 0..50 { for j in 0..100 { p.push([i as f64 * 0.01, j as f64 * 0.01, 0.0]); } }
//! for i in 0..13 { for j in 0..25 { p.push([0.5 + i as f64 * 0.04, j as f64 * 0.04, 0.0]); } }
//! let t = vec![30.0f32; p.len()];
//! let s = summarise(&p, &t, &vec![0; p.len()]);
//! let plain = p.iter().map(|q| q[0]).sum::<f64>() / p.len() as f64;
//! assert!((s.centroid[0] - 0.5).abs() < 0.03, "{}", s.centroid[0]);
//! assert!((plain - 0.5).abs() > 0.15); // the plain mean is pulled to the dense half
//! ```
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use std::num::NonZeroUsize;

/// Neighbour rank whose distance sets a point's area weight.
pub const AREA_NEIGHBOURS: usize = 6;
/// Area weights are clipped to this factor of their median either way.
pub const WEIGHT_CLIP: f64 = 16.0;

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

/// Area weights of the points (module doc).
pub fn area_weights(points: &[[f64; 3]]) -> Vec<f64> {
    if points.len() <= AREA_NEIGHBOURS {
        return vec![1.0; points.len()];
    }
    let tree: ImmutableKdTree<f64, 3> = ImmutableKdTree::new_from_slice(points).expect("non-empty");
    let k = NonZeroUsize::new(AREA_NEIGHBOURS + 1).expect("non-zero");
    let mut w: Vec<f64> = points
        .iter()
        .map(|p| tree.query(p).nearest_n::<SquaredEuclidean<f64>>(k).execute().iter().map(|n| n.distance).fold(0.0, f64::max))
        .collect();
    let mut sorted = w.clone();
    sorted.sort_unstable_by(f64::total_cmp);
    let med = sorted[sorted.len() / 2];
    if med > 0.0 {
        for x in &mut w {
            *x = x.clamp(med / WEIGHT_CLIP, med * WEIGHT_CLIP);
        }
    } else {
        w.iter_mut().for_each(|x| *x = 1.0);
    }
    w
}

/// Summarises an element from its points (room frame), temperatures (°C) and scan ids.
pub fn summarise(points: &[[f64; 3]], temps_c: &[f32], scans: &[u32]) -> ElementStats {
    let w = area_weights(points);
    let total: f64 = w.iter().sum();
    let mut centroid = [0.0; 3];
    let mut min = [f64::INFINITY; 3];
    let mut max = [f64::NEG_INFINITY; 3];
    for (p, wi) in points.iter().zip(&w) {
        for k in 0..3 {
            centroid[k] += wi * p[k] / total;
            min[k] = min[k].min(p[k]);
            max[k] = max[k].max(p[k]);
        }
    }
    let t_sum: f64 = temps_c.iter().map(|t| *t as f64).sum();
    let mut distinct: Vec<u32> = scans.to_vec();
    distinct.sort_unstable();
    distinct.dedup();
    ElementStats {
        n_points: points.len() as u32,
        centroid,
        min,
        max,
        t_mean_c: (t_sum / temps_c.len().max(1) as f64) as f32,
        t_min_c: temps_c.iter().copied().fold(f32::INFINITY, f32::min),
        t_max_c: temps_c.iter().copied().fold(f32::NEG_INFINITY, f32::max),
        n_scans: distinct.len() as u32,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_patch_centroid_and_box() {
        let p: Vec<[f64; 3]> = (0..400).map(|i| [(i % 20) as f64 * 0.05, (i / 20) as f64 * 0.05, 2.0]).collect();
        let t: Vec<f32> = (0..400).map(|i| 30.0 + (i % 2) as f32).collect();
        let scans: Vec<u32> = (0..400).map(|i| (i % 3) as u32).collect();
        let s = summarise(&p, &t, &scans);
        assert!((s.centroid[0] - 0.475).abs() < 1e-3 && (s.centroid[1] - 0.475).abs() < 1e-3, "{:?}", s.centroid);
        assert_eq!(s.min, [0.0, 0.0, 2.0]);
        assert!((s.max[0] - 0.95).abs() < 1e-12);
        assert_eq!((s.t_min_c, s.t_max_c, s.t_mean_c, s.n_scans, s.n_points), (30.0, 31.0, 30.5, 3, 400));
    }
}
