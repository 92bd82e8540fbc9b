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
    use rayon::prelude::*;
    if points.len() < 3 {
        return vec![None; points.len()];
    }
    let tree: kiddo::ImmutableKdTree<f64, 3> = kiddo::ImmutableKdTree::new_from_slice(points).expect("non-empty");
    (0..points.len()).into_par_iter().map(|i| normal_at(&tree, points, i, k, viewpoint)).collect()
}

/// The normal of [`estimate_normals`] at point `i`, from `tree` (of `points`).
fn normal_at(tree: &kiddo::ImmutableKdTree<f64, 3>, points: &[[f64; 3]], i: usize, k: usize, viewpoint: [f64; 3]) -> Option<[f64; 3]> {
    use kiddo::SquaredEuclidean;
    let p = &points[i];
    let k = k.clamp(3, points.len());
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
}

/// A scan's normals: given, or those of [`estimate_normals`] computed where first asked for.
/// A station's registration reads the normals of its probes (a tenth of a scan's points) and
/// of the points they pair with, not of every point: computed on demand, the normals that
/// were most of reading a station are mostly never computed, and each is the same bits
/// whenever (and on whichever thread) it is.
#[derive(Debug)]
pub struct Normals(NormalsOf);

#[derive(Debug)]
enum NormalsOf {
    /// One per point (None where not planar).
    Given(Vec<Option<[f64; 3]>>),
    /// [`estimate_normals`] with `k` neighbours towards `viewpoint`, point by point.
    Lazy { tree: Box<kiddo::ImmutableKdTree<f64, 3>>, k: usize, viewpoint: [f64; 3], values: Vec<std::sync::OnceLock<Option<[f64; 3]>>> },
}

impl From<Vec<Option<[f64; 3]>>> for Normals {
    fn from(v: Vec<Option<[f64; 3]>>) -> Self {
        Normals(NormalsOf::Given(v))
    }
}

impl Normals {
    /// The normals of `points` ([`estimate_normals`]), each computed when first asked for.
    pub fn lazy(points: &[[f64; 3]], k: usize, viewpoint: [f64; 3]) -> Normals {
        if points.len() < 3 {
            return Normals(NormalsOf::Given(vec![None; points.len()]));
        }
        let tree = Box::new(kiddo::ImmutableKdTree::new_from_slice(points).expect("non-empty"));
        Normals(NormalsOf::Lazy { tree, k, viewpoint, values: (0..points.len()).map(|_| std::sync::OnceLock::new()).collect() })
    }

    /// The k-d tree of the points, when the normals are computed from one.
    fn tree(&self) -> Option<&kiddo::ImmutableKdTree<f64, 3>> {
        match &self.0 {
            NormalsOf::Given(_) => None,
            NormalsOf::Lazy { tree, .. } => Some(tree),
        }
    }

    /// The normal of point `i` of `points` (the points these normals are of).
    pub fn get(&self, points: &[[f64; 3]], i: usize) -> Option<[f64; 3]> {
        match &self.0 {
            NormalsOf::Given(v) => v[i],
            NormalsOf::Lazy { tree, k, viewpoint, values } => *values[i].get_or_init(|| normal_at(tree, points, i, *k, *viewpoint)),
        }
    }
}

/// A scan's points and their normals (None where not planar), in its LiDAR frame.
pub type ScanSurface = (Vec<[f64; 3]>, Normals);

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

pub(crate) fn orthonormal_pair(a: Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let h = if a.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let e1 = a.cross(&h).normalize();
    (e1, a.cross(&e1).normalize())
}

/// The 8 observable head parameters (each axis: 2 tilts, 2 shifts across it; a shift along an
/// axis changes nothing) applied to `design`.
pub(crate) fn head_from(design: &HeadAxes, x: &[f64; 8]) -> HeadAxes {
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

/// `axes` with each axis point moved along its axis to the foot of the perpendicular from the
/// design's point, so that the points compare with the design values.
pub(crate) fn feet_from_design(mut axes: HeadAxes, design: &HeadAxes) -> HeadAxes {
    for (ai, pi) in [(0usize, 1usize), (2, 3)] {
        let a = Vector3::from(axes[ai]);
        let (pt, d0) = (Vector3::from(axes[pi]), Vector3::from(design[pi]));
        let foot = pt + a * a.dot(&(d0 - pt));
        axes[pi] = [foot[0], foot[1], foot[2]];
    }
    axes
}

pub(crate) fn poses_of(axes: &HeadAxes, angles: &[(f64, f64)]) -> Vec<RigidPose> {
    let rig = crate::rig::RigAxes::new(axes[0], axes[1], axes[2], axes[3]).expect("finite, non-zero axes");
    angles.iter().map(|(y, p)| rig.world_from_lidar(*y, *p).matrix_parts()).collect()
}

/// A rigid pose `x ↦ R·x + t` (row-major rotation).
pub type RigidPose = ([[f64; 3]; 3], [f64; 3]);

pub(crate) fn apply_pose(pose: &RigidPose, p: [f64; 3]) -> Vector3<f64> {
    let (r, t) = pose;
    Vector3::from([0, 1, 2].map(|i| r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2] + t[i]))
}

pub(crate) fn rotate(pose: &RigidPose, n: [f64; 3]) -> Vector3<f64> {
    let r = &pose.0;
    Vector3::from([0, 1, 2].map(|i| r[i][0] * n[0] + r[i][1] * n[1] + r[i][2] * n[2]))
}

/// A rigid pose from a rotation matrix and a translation.
fn pose_from(r: &Matrix3<f64>, t: &Vector3<f64>) -> RigidPose {
    ([0, 1, 2].map(|i| [r[(i, 0)], r[(i, 1)], r[(i, 2)]]), [t[0], t[1], t[2]])
}

/// The pairing distance of round `round` of `rounds`: from `max` down to `min`, geometrically.
pub(crate) fn round_distance(max: f64, min: f64, round: usize, rounds: usize) -> f64 {
    let f = if rounds > 1 { round as f64 / (rounds - 1) as f64 } else { 1.0 };
    max * (min / max).powf(f)
}

/// A point of scan i paired with a point of scan j and j's normal there: (i, point, j, point,
/// normal), each in its own scan's LiDAR frame.
pub(crate) type Pair = (usize, [f64; 3], usize, [f64; 3], [f64; 3]);

/// A scan's k-d tree: the one its lazy normals hold (of the same points), else built.
pub(crate) enum ScanTree<'a> {
    Borrowed(&'a kiddo::ImmutableKdTree<f64, 3>),
    Owned(kiddo::ImmutableKdTree<f64, 3>),
}

impl std::ops::Deref for ScanTree<'_> {
    type Target = kiddo::ImmutableKdTree<f64, 3>;

    fn deref(&self) -> &Self::Target {
        match self {
            ScanTree::Borrowed(t) => t,
            ScanTree::Owned(t) => t,
        }
    }
}

pub(crate) fn scan_trees(scans: &[ScanSurface]) -> Vec<ScanTree<'_>> {
    scans
        .iter()
        .map(|s| match s.1.tree() {
            Some(t) => ScanTree::Borrowed(t),
            None => ScanTree::Owned(kiddo::ImmutableKdTree::new_from_slice(&s.0).expect("scans have points")),
        })
        .collect()
}

/// Pairs about `samples(i)` points of every scan i (those with a normal) with the nearest point of
/// any other scan (of `among[i]` for scan i when given) at the current poses, within `dmax`,
/// where the two normals agree within 30° (a wall point never pairs with the ceiling).
pub(crate) fn pair_scans(
    scans: &[ScanSurface],
    trees: &[ScanTree],
    poses: &[RigidPose],
    samples: &(dyn Fn(usize) -> usize + Sync),
    dmax: f64,
    among: Option<&[Vec<usize>]>,
) -> Vec<Pair> {
    use kiddo::SquaredEuclidean;
    use rayon::prelude::*;
    (0..scans.len())
        .into_par_iter()
        .flat_map_iter(|i| {
            let step = scans[i].0.len().div_ceil(samples(i).max(1)).max(1);
            let others: Vec<usize> = match among {
                Some(a) => a[i].clone(),
                None => (0..scans.len()).filter(|&j| j != i).collect(),
            };
            let (points, normals) = &scans[i];
            (0..points.len()).step_by(step).filter_map(move |k| {
                let (m, mn) = (&points[k], normals.get(points, k)?);
                let w = apply_pose(&poses[i], *m);
                let wn = rotate(&poses[i], mn);
                let mut best: Option<(f64, usize, u32)> = None;
                for &j in &others {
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
                let n = scans[j].1.get(&scans[j].0, item as usize)?;
                (rotate(&poses[j], n).dot(&wn) > 0.866).then_some((i, *m, j, scans[j].0[item as usize], n))
            })
        })
        .collect()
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
    use nalgebra::{SMatrix, SVector};
    use rayon::prelude::*;
    if scans.len() < 2 || scans.len() != angles.len() {
        return None;
    }
    let trees = scan_trees(scans);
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
        let dmax = round_distance(p.max_distance_m, p.min_distance_m, round, rounds);
        let poses = poses_of(&head_from(design, &x), angles);
        let pairs = pair_scans(scans, &trees, &poses, &|_| p.samples, dmax, None);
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
    let axes = feet_from_design(head_from(design, &x), design);
    Some(HeadCalibration { axes, rms_before_m: rms_before.unwrap_or(0.0), rms_after_m: last.0, pairs: last.1 })
}

/// Settings of [`refine_poses`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseRefinementParams {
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
    /// How far a scan may move from its initial pose where the surfaces do not hold it
    /// (a prior on each pose's deviation), radians…
    pub prior_rad: f64,
    /// …and metres. Tight by default: on a head the LiDAR's position follows from the axes
    /// (an angle error of 0.2° moves it by a third of a millimetre), while the scans of one
    /// station, all taken from about one point, constrain each other's positions weakly —
    /// with a 3 cm prior the scans of a synthetic station slid 4–5 cm from the truth (mRTE
    /// 0.048 m started at the true poses, residual RMS 4.9 → 4.3 mm), with 5 mm 2.5 mm.
    pub prior_m: f64,
}

impl Default for PoseRefinementParams {
    fn default() -> Self {
        PoseRefinementParams {
            max_distance_m: 0.1,
            min_distance_m: 0.03,
            huber_m: 0.01,
            rounds: 8,
            samples: 3000,
            prior_rad: 1f64.to_radians(),
            prior_m: 0.005,
        }
    }
}

/// The outcome of [`refine_poses`].
#[derive(Debug, Clone, PartialEq)]
pub struct PoseRefinement {
    /// The refined poses (LiDAR → world), in the order given.
    pub poses: Vec<RigidPose>,
    /// RMS point-to-plane residual between overlapping scans at the initial poses, metres.
    pub rms_before_m: f64,
    /// The same at the refined poses.
    pub rms_after_m: f64,
    /// Pairs in the last round.
    pub pairs: usize,
}

/// How far a pose moved from its initial value: the rotation vector of R·R₀ᵀ (world frame)
/// and the LiDAR origin's displacement.
fn deviation(pose: &RigidPose, init: &RigidPose) -> (Vector3<f64>, Vector3<f64>) {
    let r = Matrix3::from_fn(|i, j| pose.0[i][j]);
    let r0 = Matrix3::from_fn(|i, j| init.0[i][j]);
    let w = nalgebra::Rotation3::from_matrix_unchecked(r * r0.transpose()).scaled_axis();
    (w, Vector3::from(pose.1) - Vector3::from(init.1))
}

/// Multi-view point-to-plane ICP of one station's scans (each: LiDAR-frame points and their
/// normals) from initial poses (LiDAR → world, e.g. the rig kinematics): all poses at once,
/// as a pose graph whose edges are the point pairs between overlapping scans. Each round pairs
/// sampled points of every scan with the nearest point of any other scan (within the round's
/// distance, normals within 30°), then takes Gauss-Newton steps on the 6 parameters of every
/// scan for the Huber-weighted distances nᵀ(Tᵢ·m − Tⱼ·q). A weak prior on each pose's
/// deviation from its initial value (σ `prior_rad`, `prior_m` against the Huber scale) holds
/// what the surfaces do not: the station's overall position and orientation, and a scan that
/// overlaps the others on one or two planes only (which would slide along them). None with
/// fewer than 2 scans or too few pairs.
pub fn refine_poses(scans: &[ScanSurface], init: &[RigidPose], p: &PoseRefinementParams) -> Option<PoseRefinement> {
    use nalgebra::{DMatrix, DVector, Rotation3, Vector6};
    let n = scans.len();
    if n < 2 || init.len() != n {
        return None;
    }
    let trees = scan_trees(scans);
    let mut poses = init.to_vec();
    let residual = |poses: &[RigidPose], (i, m, j, q, nr): &Pair| -> (f64, Vector3<f64>, Vector3<f64>) {
        let x = apply_pose(&poses[*i], *m);
        let nv = rotate(&poses[*j], *nr);
        (nv.dot(&(x - apply_pose(&poses[*j], *q))), x, nv)
    };
    let rms_of = |poses: &[RigidPose], pairs: &[Pair]| {
        (pairs.iter().map(|pr| residual(poses, pr).0.powi(2)).sum::<f64>() / pairs.len().max(1) as f64).sqrt()
    };
    let (lr, lt) = ((p.huber_m / p.prior_rad).powi(2), (p.huber_m / p.prior_m).powi(2));
    let rounds = p.rounds.max(1);
    let (mut rms_before, mut last) = (None, (0.0, 0usize));
    for round in 0..rounds {
        let dmax = round_distance(p.max_distance_m, p.min_distance_m, round, rounds);
        let pairs = pair_scans(scans, &trees, &poses, &|_| p.samples, dmax, None);
        if pairs.len() < 50 {
            return None;
        }
        rms_before.get_or_insert_with(|| rms_of(&poses, &pairs));
        for _ in 0..3 {
            let mut h = DMatrix::<f64>::zeros(6 * n, 6 * n);
            let mut g = DVector::<f64>::zeros(6 * n);
            for pr in &pairs {
                let (r, x, nv) = residual(&poses, pr);
                let w = if r.abs() <= p.huber_m { 1.0 } else { p.huber_m / r.abs() };
                // Each scan turns about its own LiDAR origin (ω) and moves (τ): ∂r/∂(ω, τ) is
                // ((x − tᵢ) × n, n) for scan i and −((x − tⱼ) × n, n) for scan j, whose
                // normal turns with it.
                let jac = |k: usize, sign: f64| {
                    let c = (x - Vector3::from(poses[k].1)).cross(&nv);
                    Vector6::new(c[0], c[1], c[2], nv[0], nv[1], nv[2]) * sign
                };
                let blocks = [(6 * pr.0, jac(pr.0, 1.0)), (6 * pr.2, jac(pr.2, -1.0))];
                for (u, ju) in &blocks {
                    for (v, jv) in &blocks {
                        let mut blk = h.view_mut((*u, *v), (6, 6));
                        blk += ju * jv.transpose() * w;
                    }
                    let mut gu = g.rows_mut(*u, 6);
                    gu += ju * (w * r);
                }
            }
            for k in 0..n {
                let (dw, dt) = deviation(&poses[k], &init[k]);
                for c in 0..3 {
                    h[(6 * k + c, 6 * k + c)] += lr;
                    g[6 * k + c] += lr * dw[c];
                    h[(6 * k + 3 + c, 6 * k + 3 + c)] += lt;
                    g[6 * k + 3 + c] += lt * dt[c];
                }
            }
            let Some(step) = h.cholesky().map(|c| c.solve(&(-g))) else { break };
            for (k, pose) in poses.iter_mut().enumerate() {
                let dr = Rotation3::from_scaled_axis(Vector3::new(step[6 * k], step[6 * k + 1], step[6 * k + 2]));
                let dt = Vector3::new(step[6 * k + 3], step[6 * k + 4], step[6 * k + 5]);
                *pose = pose_from(&(dr.matrix() * Matrix3::from_fn(|i, j| pose.0[i][j])), &(Vector3::from(pose.1) + dt));
            }
            if step.norm() < 1e-9 {
                break;
            }
        }
        last = (rms_of(&poses, &pairs), pairs.len());
    }
    Some(PoseRefinement { poses, rms_before_m: rms_before.unwrap_or(0.0), rms_after_m: last.0, pairs: last.1 })
}

/// Settings of [`icp_point_to_point`]. The defaults are slam6D's (3DTK): pairs within 25 cm,
/// at most 50 iterations, stop when the RMS pair distance changed by less than 1e-7 m
/// (slam6D's 1e-5 in its centimetres) over two iterations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointIcpParams {
    /// Largest distance of a pair, metres.
    pub max_pair_m: f64,
    /// Most iterations.
    pub iterations: usize,
    /// Convergence threshold on the RMS pair distance, metres.
    pub epsilon_m: f64,
}

impl Default for PointIcpParams {
    fn default() -> Self {
        PointIcpParams { max_pair_m: 0.25, iterations: 50, epsilon_m: 1e-7 }
    }
}

/// The outcome of [`icp_point_to_point`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointIcpResult {
    /// The pose of the source in the target's frame.
    pub pose: RigidPose,
    /// Iterations run.
    pub iterations: usize,
    /// Pairs of the last iteration.
    pub pairs: usize,
    /// Their RMS distance before the last step, metres.
    pub rms_m: f64,
}

/// A target point set, searchable.
pub struct PointMap {
    points: Vec<[f64; 3]>,
    tree: kiddo::ImmutableKdTree<f64, 3>,
}

impl PointMap {
    /// None for an empty set.
    pub fn new(points: Vec<[f64; 3]>) -> Option<PointMap> {
        let tree = kiddo::ImmutableKdTree::new_from_slice(&points).ok()?;
        Some(PointMap { points, tree })
    }
}

/// Point-to-point ICP (Besl–McKay with the closed-form rigid step of [`absolute_orientation`],
/// as slam6D's default): each iteration pairs every source point, moved by the current pose,
/// with its nearest target point within `max_pair_m`, and composes the rigid motion that best
/// aligns the pairs. None when an iteration finds fewer than 3 pairs or they are degenerate.
pub fn icp_point_to_point(target: &PointMap, source: &[[f64; 3]], init: RigidPose, p: &PointIcpParams) -> Option<PointIcpResult> {
    use kiddo::SquaredEuclidean;
    use rayon::prelude::*;
    let mut pose = init;
    let (mut prev, mut prev2) = (f64::NAN, f64::NAN);
    let d2 = p.max_pair_m * p.max_pair_m;
    for it in 0..p.iterations.max(1) {
        let (src, dst): (Vec<[f64; 3]>, Vec<[f64; 3]>) = source
            .par_iter()
            .filter_map(|s| {
                let x: [f64; 3] = apply_pose(&pose, *s).into();
                let nn = target.tree.query(&x).nearest_one::<SquaredEuclidean<f64>>().execute();
                (nn.distance <= d2).then(|| (x, target.points[nn.item as usize]))
            })
            .unzip();
        let step = absolute_orientation(&src, &dst, false).ok()?;
        let sq: f64 = src.iter().zip(&dst).map(|(a, b)| (Vector3::from(*a) - Vector3::from(*b)).norm_squared()).sum();
        let rms = (sq / src.len() as f64).sqrt();
        let r = Matrix3::from_fn(|i, j| step.rotation[i][j]);
        pose = pose_from(&(r * Matrix3::from_fn(|i, j| pose.0[i][j])), &(r * Vector3::from(pose.1) + Vector3::from(step.translation)));
        let done = (rms - prev).abs() < p.epsilon_m && (rms - prev2).abs() < p.epsilon_m;
        if done || it + 1 == p.iterations.max(1) {
            return Some(PointIcpResult { pose, iterations: it + 1, pairs: src.len(), rms_m: rms });
        }
        (prev2, prev) = (prev, rms);
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    fn apply(r: &Rotation3<f64>, s: f64, t: [f64; 3], p: [f64; 3]) -> [f64; 3] {
        let q = r * Vector3::new(p[0], p[1], p[2]) * s;
        [q[0] + t[0], q[1] + t[1], q[2] + t[2]]
    }

    /// Normals computed where first asked for, in any order and on many threads at once, are
    /// the bits of all of them computed together.
    #[test]
    fn lazy_normals_are_the_estimated_ones() {
        use rayon::prelude::*;
        let mut rng = crate::rng::XorShift::new(0x6a09_e667_f3bc_c909);
        // A corner of two walls and a floor, with noise, and a few points off every plane.
        let points: Vec<[f64; 3]> = (0..4000)
            .map(|i| {
                let (a, b, e) = (rng.unit() * 2.0, rng.unit() * 2.0, (rng.unit() - 0.5) * 0.004);
                match i % 4 {
                    0 => [a, b, e],
                    1 => [a, e, b],
                    2 => [e, a, b],
                    _ => [a, b, rng.unit()],
                }
            })
            .collect();
        let all = estimate_normals(&points, 12, [1.0, 1.0, 1.0]);
        assert!(all.iter().filter(|n| n.is_some()).count() > 2000);
        let lazy = Normals::lazy(&points, 12, [1.0, 1.0, 1.0]);
        let order: Vec<usize> = (0..points.len()).rev().step_by(3).chain((0..points.len()).step_by(2)).collect();
        let got: Vec<(usize, Option<[f64; 3]>)> = order.par_iter().map(|&i| (i, lazy.get(&points, i))).collect();
        for (i, n) in got {
            assert_eq!(n.map(|v| v.map(f64::to_bits)), all[i].map(|v| v.map(f64::to_bits)), "point {i}");
        }
        for (i, n) in all.iter().enumerate() {
            assert_eq!(lazy.get(&points, i), *n);
        }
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

    /// A corner of a room (floor, two walls, a box on the floor) sampled twice: the second
    /// sample moved by a known pose and started 2° / 5 cm off it; point-to-point ICP finds the
    /// pose again to about the sampling's resolution (1.4 cm spacing: 0.06° / 2 mm measured).
    #[test]
    fn point_to_point_icp_recovers_a_known_pose() {
        let mut rng = crate::rng::XorShift::new(3);
        let mut sample = |n: usize| -> Vec<[f64; 3]> {
            (0..n)
                .map(|i| {
                    let (u, v) = (rng.unit() * 3.0, rng.unit() * 2.5);
                    match i % 4 {
                        0 => [u, v, 0.0],
                        1 => [0.0, v, u * 0.8],
                        2 => [u, 0.0, v],
                        _ => [1.0 + u * 0.2, 1.0 + v * 0.2, u * 0.1],
                    }
                })
                .collect()
        };
        let target = PointMap::new(sample(40_000)).unwrap();
        let truth = Rotation3::from_euler_angles(0.01, -0.02, 0.015);
        let t = [0.03, -0.02, 0.01];
        let local: Vec<[f64; 3]> = sample(8_000)
            .iter()
            .map(|p| {
                // Points of the source in its own frame: truth⁻¹ · (p − t).
                let q = truth.inverse() * (Vector3::from(*p) - Vector3::from(t));
                [q[0], q[1], q[2]]
            })
            .collect();
        let start_r = Rotation3::from_euler_angles(0.02, 0.0, -0.01) * truth;
        let init = pose_from(start_r.matrix(), &Vector3::new(t[0] + 0.05, t[1], t[2] - 0.03));
        let r = icp_point_to_point(&target, &local, init, &PointIcpParams::default()).unwrap();
        let got = Matrix3::from_fn(|i, j| r.pose.0[i][j]);
        let angle = (((got * truth.matrix().transpose()).trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees();
        let dt = (Vector3::from(r.pose.1) - Vector3::from(t)).norm();
        assert!(angle < 0.1 && dt < 0.005, "{angle}° {dt} m after {} iterations", r.iterations);
        assert!(r.pairs > 7_000);
        // No target point within reach: no pairs, no pose.
        let far: Vec<[f64; 3]> = local.iter().map(|p| [p[0] + 100.0, p[1], p[2]]).collect();
        assert!(icp_point_to_point(&target, &far, init, &PointIcpParams::default()).is_none());
    }

    /// A box room (5 × 4 × 3 m, a cabinet in a corner) seen by 8 scans from one station, each a
    /// 100° sector of the walls with the floor and ceiling; their orientations are perturbed by
    /// up to 0.7° and their positions by up to 2 mm (what angle encoder errors do on a head),
    /// and the multi-view ICP brings them back.
    #[test]
    fn multi_view_icp_recovers_perturbed_poses() {
        let mut rng = crate::rng::XorShift::new(11);
        // A point on the room's surfaces along direction d from o, with the surface normal.
        let hit = |o: Vector3<f64>, d: Vector3<f64>| -> Option<(Vector3<f64>, Vector3<f64>)> {
            let mut best: Option<(f64, Vector3<f64>)> = None;
            let (lo, hi) = (Vector3::new(0.0, 0.0, 0.0), Vector3::new(5.0, 4.0, 3.0));
            for k in 0..3 {
                for (plane, n) in [(lo[k], 1.0), (hi[k], -1.0)] {
                    if d[k].abs() > 1e-9 {
                        let t = (plane - o[k]) / d[k];
                        if t > 0.0 && best.is_none_or(|b| t < b.0) {
                            let mut nv = Vector3::zeros();
                            nv[k] = n;
                            best = Some((t, nv));
                        }
                    }
                }
            }
            // The cabinet: the box x ≥ 4.2, y ≥ 3.2, z ≤ 1.8 (its front faces).
            for (k, plane, n) in [(0usize, 4.2, -1.0), (1, 3.2, -1.0), (2, 1.8, 1.0)] {
                if d[k].abs() > 1e-9 {
                    let t = (plane - o[k]) / d[k];
                    let p = o + d * t;
                    let inside = (k == 0 || p.x >= 4.2) && (k == 1 || p.y >= 3.2) && (k == 2 || p.z <= 1.8);
                    if t > 0.0 && inside && best.is_none_or(|b| t < b.0) {
                        let mut nv = Vector3::zeros();
                        nv[k] = n;
                        best = Some((t, nv));
                    }
                }
            }
            best.map(|(t, n)| (o + d * t, n))
        };
        let station = Vector3::new(2.2, 1.8, 1.4);
        let n_scans = 8;
        let mut truth = Vec::new();
        let mut scans = Vec::new();
        for k in 0..n_scans {
            let yaw = k as f64 * std::f64::consts::TAU / n_scans as f64;
            let r = Rotation3::from_euler_angles(0.0, 0.0, yaw);
            let o = station + r * Vector3::new(0.1, 0.0, 0.0);
            let mut pts = Vec::new();
            let mut nrm = Vec::new();
            while pts.len() < 6000 {
                // Directions within ±50° of the scan's heading, −60…+80° elevation.
                let az = (rng.unit() - 0.5) * 100f64.to_radians();
                let el = (rng.unit() * 140.0 - 60.0).to_radians();
                let d = r * Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
                if let Some((p, n)) = hit(o, d) {
                    let local = r.inverse() * (p - o);
                    let ln = r.inverse() * n;
                    pts.push([local[0], local[1], local[2]]);
                    nrm.push(Some([ln[0], ln[1], ln[2]]));
                }
            }
            truth.push(pose_from(r.matrix(), &o));
            scans.push((pts, nrm.into()));
        }
        let init: Vec<RigidPose> = truth
            .iter()
            .map(|(r, t)| {
                let d = Rotation3::from_euler_angles(rng.unit() * 0.014 - 0.007, rng.unit() * 0.014 - 0.007, rng.unit() * 0.014 - 0.007);
                let m = d.matrix() * Matrix3::from_fn(|i, j| r[i][j]);
                pose_from(&m, &Vector3::new(t[0] + rng.unit() * 0.004 - 0.002, t[1] + rng.unit() * 0.004 - 0.002, t[2]))
            })
            .collect();
        // The gauge: the refinement leaves the station's overall pose where the initial poses
        // put it, so the errors are compared after removing the mean motion (relative poses).
        let err = |poses: &[RigidPose]| -> (f64, f64) {
            let mut worst: (f64, f64) = (0.0, 0.0);
            for a in 0..n_scans {
                for b in 0..n_scans {
                    let rel = |p: &[RigidPose]| {
                        let (ra, rb) = (Matrix3::from_fn(|i, j| p[a].0[i][j]), Matrix3::from_fn(|i, j| p[b].0[i][j]));
                        (ra.transpose() * rb, ra.transpose() * (Vector3::from(p[b].1) - Vector3::from(p[a].1)))
                    };
                    let ((r1, t1), (r2, t2)) = (rel(poses), rel(&truth));
                    let ang = (((r1 * r2.transpose()).trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees();
                    worst = (worst.0.max(ang), worst.1.max((t1 - t2).norm()));
                }
            }
            worst
        };
        let before = err(&init);
        let r = refine_poses(&scans, &init, &PoseRefinementParams::default()).unwrap();
        let after = err(&r.poses);
        eprintln!("relative pose errors {before:?} → {after:?}, RMS {:.4} → {:.4} m", r.rms_before_m, r.rms_after_m);
        assert!(before.0 > 0.3 && after.0 < 0.02 && after.1 < 0.003, "{before:?} → {after:?}");
    }
}
