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

/// The rotation that takes the true orientation to the estimated one, in the world frame
/// (`R_est · R_truthᵀ`) as a rotation vector (axis × angle, radians), of two 4×4 row-major
/// rigid transforms (LiDAR → world).
pub fn world_rotation_error(estimate: &[f64; 16], truth: &[f64; 16]) -> [f64; 3] {
    let part = |m: &[f64; 16]| nalgebra::Matrix3::new(m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]);
    let d = part(estimate) * part(truth).transpose();
    // A product of two rotations is one: no re-orthonormalisation needed.
    let v = nalgebra::Rotation3::from_matrix_unchecked(d).scaled_axis();
    [v[0], v[1], v[2]]
}

/// What scans' rotation errors (world rotation vectors, as [`world_rotation_error`]) share and
/// what is their own: the mean rotation vector and the RMS distance of each from it (radians).
/// Errors of a fraction of a degree compose to first order, so the mean is a rotation the
/// scans' whole set could be turned back by and the rest is each scan's error against the
/// others.
pub fn common_rotation(errors: &[[f64; 3]]) -> Option<([f64; 3], f64)> {
    if errors.is_empty() {
        return None;
    }
    let n = errors.len() as f64;
    let mean = [0, 1, 2].map(|k| errors.iter().map(|e| e[k]).sum::<f64>() / n);
    let scatter = (errors.iter().map(|e| (0..3).map(|k| (e[k] - mean[k]).powi(2)).sum::<f64>()).sum::<f64>() / n).sqrt();
    Some((mean, scatter))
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

    /// Scans turned together about the vertical, each by a little more of its own, split into
    /// the common turn and the scatter about it; the world error is not the LiDAR-frame one.
    #[test]
    fn common_rotation_splits_a_shared_turn_from_each_scans_own() {
        let rot = |axis: nalgebra::Vector3<f64>, deg: f64, base: &nalgebra::Rotation3<f64>| {
            let r = nalgebra::Rotation3::from_scaled_axis(axis * deg.to_radians()) * base;
            let m = r.matrix();
            [
                m[(0, 0)],
                m[(0, 1)],
                m[(0, 2)],
                1.0,
                m[(1, 0)],
                m[(1, 1)],
                m[(1, 2)],
                2.0,
                m[(2, 0)],
                m[(2, 1)],
                m[(2, 2)],
                3.0,
                0.0,
                0.0,
                0.0,
                1.0,
            ]
        };
        let z = nalgebra::Vector3::z();
        let x = nalgebra::Vector3::x();
        let mut errors = Vec::new();
        for (k, own) in [0.01, -0.01, 0.01, -0.01].into_iter().enumerate() {
            // A scan pitched 50° and turned k·90°: a LiDAR-frame error would not be about z.
            let base = nalgebra::Rotation3::from_scaled_axis(z * (k as f64 * 90f64).to_radians())
                * nalgebra::Rotation3::from_scaled_axis(x * 50f64.to_radians());
            let truth = rot(z, 0.0, &base);
            let estimate = rot(z, 0.3 + own, &base);
            errors.push(world_rotation_error(&estimate, &truth));
        }
        let (mean, scatter) = common_rotation(&errors).unwrap();
        assert!((mean[2].to_degrees() - 0.3).abs() < 1e-9 && mean[0].abs() < 1e-12 && mean[1].abs() < 1e-12, "{mean:?}");
        assert!((scatter.to_degrees() - 0.01).abs() < 1e-9, "{}", scatter.to_degrees());
        assert!(common_rotation(&[]).is_none());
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
