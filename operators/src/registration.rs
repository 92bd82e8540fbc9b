//! Absolute orientation (seed 001: models brought into site coordinates from ≥ 3 control
//! points): the similarity or rigid transform `dst ≈ s·R·src + t` minimising the squared
//! distances, by Umeyama's closed form (1991) — the SVD of the cross-covariance with the
//! reflection guard.
use nalgebra::{Matrix3, Vector3};

/// A similarity transform `x ↦ scale·R·x + t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    /// Scale (1 for a rigid fit).
    pub scale: f64,
    /// Rotation, row-major.
    pub rotation: [[f64; 3]; 3],
    /// Translation.
    pub translation: [f64; 3],
}

impl Similarity {
    /// Applies the transform.
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let r = &self.rotation;
        [0, 1, 2].map(|i| self.scale * (r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2]) + self.translation[i])
    }

    /// Distances |s·R·src + t − dst| per pair.
    pub fn residuals(&self, src: &[[f64; 3]], dst: &[[f64; 3]]) -> Vec<f64> {
        src.iter()
            .zip(dst)
            .map(|(a, b)| {
                let q = self.apply(*a);
                ((q[0] - b[0]).powi(2) + (q[1] - b[1]).powi(2) + (q[2] - b[2]).powi(2)).sqrt()
            })
            .collect()
    }
}

/// Why no transform was found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OrientationError {
    /// Fewer than 3 pairs, or the lists differ in length.
    #[error("need at least 3 point pairs with both lists of equal length, got {0} and {1}")]
    TooFew(usize, usize),
    /// The points are (nearly) collinear or coincident: the rotation about their line is free.
    #[error("the control points are collinear or coincident: rotation undetermined")]
    Degenerate,
    /// A coordinate is not finite.
    #[error("a coordinate is not finite")]
    NotFinite,
}

/// Umeyama's least-squares `dst ≈ s·R·src + t` (`with_scale = false`: s = 1, a rigid fit).
pub fn absolute_orientation(src: &[[f64; 3]], dst: &[[f64; 3]], with_scale: bool) -> Result<Similarity, OrientationError> {
    if src.len() != dst.len() || src.len() < 3 {
        return Err(OrientationError::TooFew(src.len(), dst.len()));
    }
    if src.iter().chain(dst).any(|p| p.iter().any(|v| !v.is_finite())) {
        return Err(OrientationError::NotFinite);
    }
    let n = src.len() as f64;
    let v = |p: &[f64; 3]| Vector3::new(p[0], p[1], p[2]);
    let mu_s = src.iter().map(v).sum::<Vector3<f64>>() / n;
    let mu_d = dst.iter().map(v).sum::<Vector3<f64>>() / n;
    let mut cov = Matrix3::zeros();
    let mut var_s = 0.0;
    for (a, b) in src.iter().zip(dst) {
        let (a, b) = (v(a) - mu_s, v(b) - mu_d);
        cov += b * a.transpose();
        var_s += a.norm_squared();
    }
    cov /= n;
    var_s /= n;
    // The dynamic-size SVD (bidiagonalisation and QR): nalgebra's 3×3 fast path goes through
    // the eigenvectors of AᵀA, which squares the condition number and loses the small singular
    // directions of near-collinear control points.
    let svd = nalgebra::DMatrix::from_fn(3, 3, |i, j| cov[(i, j)]).svd(true, true);
    let (u, vt) = (svd.u.expect("u requested"), svd.v_t.expect("v_t requested"));
    let u = Matrix3::from_fn(|i, j| u[(i, j)]);
    let vt = Matrix3::from_fn(|i, j| vt[(i, j)]);
    let d = Vector3::new(svd.singular_values[0], svd.singular_values[1], svd.singular_values[2]);
    // Rank < 2: collinear (or coincident) points.
    let (mut sv, scale_ref) = ([d[0], d[1], d[2]], d.max());
    sv.sort_by(|a, b| b.total_cmp(a));
    if var_s <= 0.0 || scale_ref <= 0.0 || sv[1] <= 1e-12 * scale_ref {
        return Err(OrientationError::Degenerate);
    }
    let mut s = Matrix3::identity();
    if u.determinant() * vt.determinant() < 0.0 {
        // The singular value to flip is the smallest one.
        let k = (0..3).min_by(|&i, &j| d[i].total_cmp(&d[j])).expect("3 values");
        s[(k, k)] = -1.0;
    }
    let r = u * s * vt;
    let scale = if with_scale { (Matrix3::from_diagonal(&d) * s).trace() / var_s } else { 1.0 };
    let t = mu_d - scale * r * mu_s;
    Ok(Similarity { scale, rotation: [0, 1, 2].map(|i| [r[(i, 0)], r[(i, 1)], r[(i, 2)]]), translation: [t[0], t[1], t[2]] })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    fn apply(r: &Rotation3<f64>, s: f64, t: [f64; 3], p: [f64; 3]) -> [f64; 3] {
        let q = r * Vector3::new(p[0], p[1], p[2]) * s;
        [q[0] + t[0], q[1] + t[1], q[2] + t[2]]
    }

    #[test]
    fn recovers_a_similarity_exactly_and_rejects_collinear_points() {
        let r = Rotation3::from_euler_angles(0.3, -1.1, 2.0);
        let src: Vec<[f64; 3]> = (0..7).map(|i| [i as f64 * 0.7, (i * i) as f64 * 0.13 - 1.0, (i as f64 * 1.3).sin() * 2.0]).collect();
        let dst: Vec<[f64; 3]> = src.iter().map(|p| apply(&r, 1.7, [10.0, -4.0, 2.5], *p)).collect();
        let sim = absolute_orientation(&src, &dst, true).unwrap();
        assert!((sim.scale - 1.7).abs() < 1e-12);
        assert!(sim.residuals(&src, &dst).iter().all(|e| *e < 1e-10));
        let rigid =
            absolute_orientation(&src, &src.iter().map(|p| apply(&r, 1.0, [1.0, 2.0, 3.0], *p)).collect::<Vec<_>>(), false).unwrap();
        assert_eq!(rigid.scale, 1.0);
        // A mirror image is not a rotation: the best rotation has a positive determinant.
        let mirrored: Vec<[f64; 3]> = src.iter().map(|p| [-p[0], p[1], p[2]]).collect();
        let m = absolute_orientation(&src, &mirrored, false).unwrap();
        let det = Matrix3::from_fn(|i, j| m.rotation[i][j]).determinant();
        assert!((det - 1.0).abs() < 1e-12);
        let line: Vec<[f64; 3]> = (0..5).map(|i| [i as f64, 2.0 * i as f64, 0.5]).collect();
        assert_eq!(absolute_orientation(&line, &line, false), Err(OrientationError::Degenerate));
        assert!(matches!(absolute_orientation(&line[..2], &line[..2], false), Err(OrientationError::TooFew(2, 2))));
    }
}
