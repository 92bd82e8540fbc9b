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

/// Unit normals of `points` from the covariance of their `k` nearest neighbours (the
/// eigenvector of the smallest eigenvalue), oriented towards `viewpoint`; None where the
/// neighbourhood is not a plane (its two smallest spreads within a factor 0.3).
pub fn estimate_normals(points: &[[f64; 3]], k: usize, viewpoint: [f64; 3]) -> Vec<Option<[f64; 3]>> {
    use kiddo::SquaredEuclidean;
    use rayon::prelude::*;
    if points.len() < 3 {
        return vec![None; points.len()];
    }
    let tree: kiddo::ImmutableKdTree<f64, 3> = kiddo::ImmutableKdTree::new_from_slice(points).expect("non-empty");
    let k = k.clamp(3, points.len());
    points
        .par_iter()
        .map(|p| {
            let nn = tree.query(p).nearest_n::<SquaredEuclidean<f64>>(std::num::NonZero::new(k).expect("k ≥ 3")).execute();
            let mu = nn.iter().map(|n| Vector3::from(points[n.item as usize])).sum::<Vector3<f64>>() / nn.len() as f64;
            let mut c = Matrix3::zeros();
            for n in &nn {
                let d = Vector3::from(points[n.item as usize]) - mu;
                c += d * d.transpose();
            }
            let e = c.symmetric_eigen();
            let mut idx = [0usize, 1, 2];
            idx.sort_by(|&a, &b| e.eigenvalues[a].total_cmp(&e.eigenvalues[b]));
            let (l0, l1) = (e.eigenvalues[idx[0]], e.eigenvalues[idx[1]]);
            if l1 <= 0.0 || l0 > 0.3 * l1 {
                return None;
            }
            let mut n = e.eigenvectors.column(idx[0]).into_owned();
            if n.dot(&(Vector3::from(viewpoint) - Vector3::from(*p))) < 0.0 {
                n = -n;
            }
            Some([n[0], n[1], n[2]])
        })
        .collect()
}

/// A scan's points and their normals (None where not planar), in its LiDAR frame.
pub type ScanSurface = (Vec<[f64; 3]>, Vec<Option<[f64; 3]>>);

/// Head geometry (DESIGN §3): yaw axis, a point on it, pitch axis, a point on it (LiDAR frame
/// at the reference pose, metres).
pub type HeadAxes = [[f64; 3]; 4];

/// Settings of the head self-calibration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeadCalibrationParams {
    /// Pairs farther apart are ignored: from this distance…
    pub max_distance_m: f64,
    /// …shrinking to this over the rounds.
    pub min_distance_m: f64,
    /// Huber threshold of the point-to-plane residual, metres.
    pub huber_m: f64,
    /// Rounds of (pairing, Gauss-Newton).
    pub rounds: usize,
    /// Points per scan paired each round.
    pub samples: usize,
}

impl Default for HeadCalibrationParams {
    fn default() -> Self {
        HeadCalibrationParams { max_distance_m: 0.3, min_distance_m: 0.04, huber_m: 0.02, rounds: 10, samples: 3000 }
    }
}

/// The outcome of the head self-calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct HeadCalibration {
    /// The estimated axes (points moved to the foot of the perpendicular from the design
    /// point, so they compare with the design values).
    pub axes: HeadAxes,
    /// RMS point-to-plane residual between overlapping scans, design values, metres.
    pub rms_before_m: f64,
    /// The same with the estimated axes.
    pub rms_after_m: f64,
    /// Pairs in the last round.
    pub pairs: usize,
}

/// Angle between two axis directions, degrees.
pub fn axis_angle_deg(a: [f64; 3], b: [f64; 3]) -> f64 {
    Vector3::from(a).normalize().dot(&Vector3::from(b).normalize()).clamp(-1.0, 1.0).acos().to_degrees()
}

/// Distance of `p` from the line through `q` along `axis`, metres.
pub fn distance_to_axis_m(axis: [f64; 3], q: [f64; 3], p: [f64; 3]) -> f64 {
    let a = Vector3::from(axis).normalize();
    let d = Vector3::from(p) - Vector3::from(q);
    (d - a * a.dot(&d)).norm()
}

fn orthonormal_pair(a: Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let h = if a.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let e1 = a.cross(&h).normalize();
    (e1, a.cross(&e1).normalize())
}

/// The 8 observable head parameters (each axis: 2 tilts, 2 shifts across it; a shift along an
/// axis changes nothing) applied to `design`.
fn head_from(design: &HeadAxes, x: &[f64; 8]) -> HeadAxes {
    let mut out = *design;
    for (k, (ai, pi)) in [(0usize, 1usize), (2, 3)].into_iter().enumerate() {
        let a = Vector3::from(design[ai]).normalize();
        let (e1, e2) = orthonormal_pair(a);
        let a2 = (a + e1 * x[4 * k] + e2 * x[4 * k + 1]).normalize();
        let p2 = Vector3::from(design[pi]) + e1 * x[4 * k + 2] + e2 * x[4 * k + 3];
        out[ai] = [a2[0], a2[1], a2[2]];
        out[pi] = [p2[0], p2[1], p2[2]];
    }
    out
}

fn poses_of(axes: &HeadAxes, angles: &[(f64, f64)]) -> Vec<RigidPose> {
    let rig = crate::rig::RigAxes::new(axes[0], axes[1], axes[2], axes[3]).expect("finite, non-zero axes");
    angles.iter().map(|(y, p)| rig.world_from_lidar(*y, *p).matrix_parts()).collect()
}

/// A rigid pose `x ↦ R·x + t` (row-major rotation).
pub type RigidPose = ([[f64; 3]; 3], [f64; 3]);

fn apply_pose(pose: &RigidPose, p: [f64; 3]) -> Vector3<f64> {
    let (r, t) = pose;
    Vector3::from([0, 1, 2].map(|i| r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2] + t[i]))
}

fn rotate(pose: &RigidPose, n: [f64; 3]) -> Vector3<f64> {
    let r = &pose.0;
    Vector3::from([0, 1, 2].map(|i| r[i][0] * n[0] + r[i][1] * n[1] + r[i][2] * n[2]))
}

/// Self-calibration of the head from one station's scans (each: LiDAR-frame points and their
/// normals, and its yaw and pitch in radians): the axes minimising the point-to-plane distances
/// between overlapping scans, the poses following from the axes (seed 000's rig model, so
/// 12–25 scans constrain 8 parameters — unlike free per-scan poses, which slide along planes).
/// Each round pairs sampled points of every scan with the nearest point of every other scan
/// (within the round's distance, normals within 30°), then takes Gauss-Newton steps on the 8
/// parameters (Huber-weighted, numeric Jacobian).
pub fn calibrate_head(
    scans: &[ScanSurface],
    angles: &[(f64, f64)],
    design: &HeadAxes,
    p: &HeadCalibrationParams,
) -> Option<HeadCalibration> {
    use kiddo::SquaredEuclidean;
    use nalgebra::{SMatrix, SVector};
    use rayon::prelude::*;
    if scans.len() < 2 || scans.len() != angles.len() {
        return None;
    }
    let trees: Vec<kiddo::ImmutableKdTree<f64, 3>> =
        scans.iter().map(|s| kiddo::ImmutableKdTree::new_from_slice(&s.0).expect("scans have points")).collect();
    // (scan i, point, scan j, point, normal) — both in their own LiDAR frames.
    type Pair = (usize, [f64; 3], usize, [f64; 3], [f64; 3]);
    let residuals = |x: &[f64; 8], pairs: &[Pair]| -> Vec<f64> {
        let poses = poses_of(&head_from(design, x), angles);
        pairs
            .par_iter()
            .map(|(i, m, j, q, n)| rotate(&poses[*j], *n).dot(&(apply_pose(&poses[*i], *m) - apply_pose(&poses[*j], *q))))
            .collect()
    };
    let rms = |r: &[f64]| (r.iter().map(|v| v * v).sum::<f64>() / r.len().max(1) as f64).sqrt();
    let mut x = [0.0f64; 8];
    let mut rms_before = None;
    let mut last = (0.0, 0usize);
    let rounds = p.rounds.max(1);
    for round in 0..rounds {
        let f = if rounds > 1 { round as f64 / (rounds - 1) as f64 } else { 1.0 };
        let dmax = p.max_distance_m * (p.min_distance_m / p.max_distance_m).powf(f);
        let poses = poses_of(&head_from(design, &x), angles);
        let pairs: Vec<Pair> = (0..scans.len())
            .into_par_iter()
            .flat_map_iter(|i| {
                let step = scans[i].0.len().div_ceil(p.samples.max(1)).max(1);
                let (trees, poses) = (&trees, &poses);
                scans[i].0.iter().zip(&scans[i].1).step_by(step).filter_map(move |(m, mn)| {
                    let mn = (*mn)?;
                    let w = apply_pose(&poses[i], *m);
                    let wn = rotate(&poses[i], mn);
                    let mut best: Option<(f64, usize, u32)> = None;
                    for j in (0..scans.len()).filter(|&j| j != i) {
                        // The world point in scan j's frame.
                        let (r, t) = &poses[j];
                        let d = w - Vector3::from(*t);
                        let local = [0, 1, 2].map(|c| r[0][c] * d[0] + r[1][c] * d[1] + r[2][c] * d[2]);
                        let nn = trees[j].query(&local).nearest_one::<SquaredEuclidean<f64>>().execute();
                        if nn.distance <= dmax * dmax && best.is_none_or(|b| nn.distance < b.0) {
                            best = Some((nn.distance, j, nn.item));
                        }
                    }
                    let (_, j, item) = best?;
                    let n = scans[j].1[item as usize]?;
                    (rotate(&poses[j], n).dot(&wn) > 0.866).then_some((i, *m, j, scans[j].0[item as usize], n))
                })
            })
            .collect();
        if pairs.len() < 50 {
            return None;
        }
        let r0 = residuals(&x, &pairs);
        if rms_before.is_none() {
            rms_before = Some(rms(&r0));
        }
        for _ in 0..3 {
            let r = residuals(&x, &pairs);
            let w: Vec<f64> = r.iter().map(|v| if v.abs() <= p.huber_m { 1.0 } else { p.huber_m / v.abs() }).collect();
            let h = 1e-7;
            let cols: Vec<Vec<f64>> = (0..8)
                .map(|k| {
                    let (mut a, mut b) = (x, x);
                    a[k] += h;
                    b[k] -= h;
                    let (ra, rb) = (residuals(&a, &pairs), residuals(&b, &pairs));
                    ra.iter().zip(&rb).map(|(u, v)| (u - v) / (2.0 * h)).collect()
                })
                .collect();
            let mut jtj = SMatrix::<f64, 8, 8>::zeros();
            let mut jtr = SVector::<f64, 8>::zeros();
            for n in 0..r.len() {
                for a in 0..8 {
                    jtr[a] += w[n] * cols[a][n] * r[n];
                    for b in a..8 {
                        jtj[(a, b)] += w[n] * cols[a][n] * cols[b][n];
                    }
                }
            }
            for a in 0..8 {
                for b in 0..a {
                    jtj[(a, b)] = jtj[(b, a)];
                }
            }
            let damping = 1e-9 * jtj.trace();
            let Some(step) = (jtj + SMatrix::<f64, 8, 8>::identity() * damping).cholesky().map(|c| c.solve(&(-jtr))) else { break };
            for k in 0..8 {
                x[k] += step[k];
            }
            if step.norm() < 1e-9 {
                break;
            }
        }
        last = (rms(&residuals(&x, &pairs)), pairs.len());
    }
    let mut axes = head_from(design, &x);
    // Report each axis point as the foot of the perpendicular from its design point.
    for (ai, pi) in [(0usize, 1usize), (2, 3)] {
        let a = Vector3::from(axes[ai]);
        let (pt, d0) = (Vector3::from(axes[pi]), Vector3::from(design[pi]));
        let foot = pt + a * a.dot(&(d0 - pt));
        axes[pi] = [foot[0], foot[1], foot[2]];
    }
    Some(HeadCalibration { axes, rms_before_m: rms_before.unwrap_or(0.0), rms_after_m: last.0, pairs: last.1 })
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
