//! Evaluation metrics against ground truth (DESIGN §7): pose errors, overlap ratio, binary
//! classification counts, mean absolute error.
//!
//! ```
//! use thermoflow_operators::metrics::overlap_ratio;
//! let reference = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]];
//! let cloud = [[0.0, 0.0, 0.04]];
//! assert_eq!(overlap_ratio(&reference, &cloud, &[0.05]), vec![0.5]);
//! ```
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::Matrix4;

/// Rotation angle (degrees) and translation norm (metres) of `truth⁻¹ · estimate`, both 4×4
/// row-major rigid transforms.
pub fn pose_error(estimate: &[f64; 16], truth: &[f64; 16]) -> (f64, f64) {
    let e = Matrix4::from_row_slice(estimate);
    let t = Matrix4::from_row_slice(truth);
    let rel = t.try_inverse().unwrap_or_else(Matrix4::identity) * e;
    let trace = rel[(0, 0)] + rel[(1, 1)] + rel[(2, 2)];
    let angle = ((trace - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees();
    let trans = (rel[(0, 3)].powi(2) + rel[(1, 3)].powi(2) + rel[(2, 3)].powi(2)).sqrt();
    (angle, trans)
}

/// Share of `reference` points with a `cloud` point within each λ (metres).
pub fn overlap_ratio(reference: &[[f64; 3]], cloud: &[[f64; 3]], lambdas: &[f64]) -> Vec<f64> {
    if reference.is_empty() {
        return vec![0.0; lambdas.len()];
    }
    if cloud.is_empty() {
        return vec![0.0; lambdas.len()];
    }
    let tree: ImmutableKdTree<f64, 3> = ImmutableKdTree::new_from_slice(cloud).expect("non-empty cloud");
    let nearest = tree.query_batch(reference).nearest_one::<SquaredEuclidean<f64>>().execute();
    lambdas.iter().map(|l| nearest.iter().filter(|n| n.distance <= l * l).count() as f64 / reference.len() as f64).collect()
}

/// Counts of a binary prediction against truth.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BinaryCounts {
    /// Predicted true, truly true.
    pub tp: u64,
    /// Predicted true, truly false.
    pub fp: u64,
    /// Predicted false, truly false.
    pub tn: u64,
    /// Predicted false, truly true.
    pub fn_: u64,
}

impl BinaryCounts {
    /// Adds one prediction.
    #[inline]
    pub fn add(&mut self, predicted: bool, truth: bool) {
        match (predicted, truth) {
            (true, true) => self.tp += 1,
            (true, false) => self.fp += 1,
            (false, false) => self.tn += 1,
            (false, true) => self.fn_ += 1,
        }
    }
    /// Adds all counts of `o`.
    pub fn merge(&mut self, o: &BinaryCounts) {
        self.tp += o.tp;
        self.fp += o.fp;
        self.tn += o.tn;
        self.fn_ += o.fn_;
    }
    /// Share of correct predictions.
    pub fn accuracy(&self) -> f64 {
        (self.tp + self.tn) as f64 / (self.tp + self.fp + self.tn + self.fn_).max(1) as f64
    }
    /// tp / (tp + fp).
    pub fn precision(&self) -> f64 {
        self.tp as f64 / (self.tp + self.fp).max(1) as f64
    }
    /// tp / (tp + fn).
    pub fn recall(&self) -> f64 {
        self.tp as f64 / (self.tp + self.fn_).max(1) as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_error_of_a_known_offset() {
        let id = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        let a = 10f64.to_radians();
        let rz = [a.cos(), -a.sin(), 0.0, 0.3, a.sin(), a.cos(), 0.0, 0.0, 0.0, 0.0, 1.0, 0.4, 0.0, 0.0, 0.0, 1.0];
        let (r, t) = pose_error(&rz, &id);
        assert!((r - 10.0).abs() < 1e-9 && (t - 0.5).abs() < 1e-12);
        assert_eq!(pose_error(&id, &id), (0.0, 0.0));
    }

    #[test]
    fn counts() {
        let mut c = BinaryCounts::default();
        for (p, t) in [(true, true), (true, false), (false, false), (false, true), (true, true)] {
            c.add(p, t);
        }
        assert_eq!(c.accuracy(), 0.6);
        assert!((c.precision() - 2.0 / 3.0).abs() < 1e-12);
        assert!((c.recall() - 2.0 / 3.0).abs() < 1e-12);
    }
}
