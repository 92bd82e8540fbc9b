//! Camera pose from 3D–2D correspondences (extrinsics from targets, seed 000 §3.2.2):
//! SQPnP (Terzakis & Lourakis, ECCV 2020), RANSAC against outliers, and Levenberg–Marquardt
//! refinement of the reprojection error through the camera's lens model.
//!
//! SQPnP minimises the squared object-space error Σ‖(I − m̂ m̂ᵀ-like) (R·X + t)‖ written as
//! rᵀ·Ω·r over the row-major rotation r, with t eliminated in closed form (t = P·r): for a
//! normalised image point m = (x, y), Q = [[1, 0, −x], [0, 1, −y], [−x, −y, x² + y²]] so that
//! (R·X + t)ᵀ·Q·(R·X + t) = (X_c − x·Z_c)² + (Y_c − y·Z_c)². Sequential quadratic programming
//! on the six orthogonality constraints runs from the nearest rotations of ± every
//! eigenvector of Ω; the best solution with the points in front of the camera wins.
//!
//! ```
//! use thermoflow_operators::pnp::sqpnp;
//! // Four points seen by a camera at the origin looking along +z.
//! let x = [[0.0, 0.0, 4.0], [1.0, 0.0, 5.0], [0.0, 1.0, 6.0], [1.0, 1.0, 4.5]];
//! let m: Vec<[f64; 2]> = x.iter().map(|p| [p[0] / p[2], p[1] / p[2]]).collect();
//! let s = sqpnp(&x, &m).unwrap();
//! assert!((s.rotation[0][0] - 1.0).abs() < 1e-9 && s.translation[2].abs() < 1e-9);
//! ```
use crate::camera::{Camera, Pixel};
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

/// A camera pose: X_C = rotation · X + translation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PnpSolution {
    /// Rotation (row-major).
    pub rotation: [[f64; 3]; 3],
    /// Translation, metres.
    pub translation: [f64; 3],
}

type M9 = SMatrix<f64, 9, 9>;
type V9 = SVector<f64, 9>;

fn nearest_rotation(e: &V9) -> Matrix3<f64> {
    let m = Matrix3::new(e[0], e[1], e[2], e[3], e[4], e[5], e[6], e[7], e[8]);
    let svd = m.svd(true, true);
    let (u, vt) = (svd.u.expect("computed"), svd.v_t.expect("computed"));
    let d = (u * vt).determinant().signum();
    u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * vt
}

fn to_v9(r: &Matrix3<f64>) -> V9 {
    V9::from_row_slice(&[r[(0, 0)], r[(0, 1)], r[(0, 2)], r[(1, 0)], r[(1, 1)], r[(1, 2)], r[(2, 0)], r[(2, 1)], r[(2, 2)]])
}

/// SQPnP on normalised image points (x/z, y/z): the pose of least object-space error with
/// the points in front of the camera. Needs ≥ 3 points; None when degenerate.
pub fn sqpnp(points: &[[f64; 3]], normalized: &[[f64; 2]]) -> Option<PnpSolution> {
    if points.len() < 3 || points.len() != normalized.len() {
        return None;
    }
    let mut omega = M9::zeros();
    let mut qa = SMatrix::<f64, 3, 9>::zeros();
    let mut qsum = Matrix3::<f64>::zeros();
    for (p, m) in points.iter().zip(normalized) {
        let (x, y) = (m[0], m[1]);
        let q = Matrix3::new(1.0, 0.0, -x, 0.0, 1.0, -y, -x, -y, x * x + y * y);
        // A maps r (row-major) to R·X: A = blockdiag(Xᵀ, Xᵀ, Xᵀ).
        let mut a = SMatrix::<f64, 3, 9>::zeros();
        for k in 0..3 {
            for j in 0..3 {
                a[(k, 3 * k + j)] = p[j];
            }
        }
        let qa_i = q * a;
        omega += a.transpose() * qa_i;
        qa += qa_i;
        qsum += q;
    }
    let qinv = qsum.try_inverse()?;
    let p_mat = -qinv * qa; // t = P·r
    omega += qa.transpose() * p_mat;
    let omega = (omega + omega.transpose()) * 0.5;
    let eig = omega.symmetric_eigen();
    let mean = points.iter().fold([0.0; 3], |a, p| [a[0] + p[0], a[1] + p[1], a[2] + p[2]]).map(|c| c / points.len() as f64);
    let mut best: Option<(f64, V9)> = None;
    for k in 0..9 {
        for sign in [1.0, -1.0] {
            let e: V9 = eig.eigenvectors.column(k) * sign;
            let r0 = to_v9(&nearest_rotation(&e));
            let r = to_v9(&nearest_rotation(&run_sqp(r0, &omega)));
            let t = p_mat * r;
            // Cheirality: the mean point and most points in front.
            let depth = |x: &[f64; 3]| r[6] * x[0] + r[7] * x[1] + r[8] * x[2] + t[2];
            let ahead = points.iter().filter(|x| depth(x) > 0.0).count();
            if depth(&mean) <= 0.0 || 2 * ahead < points.len() {
                continue;
            }
            let cost = (r.transpose() * omega * r)[0];
            if best.as_ref().is_none_or(|(c, _)| cost < *c - 1e-15) {
                best = Some((cost, r));
            }
        }
    }
    let (_, r) = best?;
    let t = p_mat * r;
    Some(PnpSolution { rotation: [[r[0], r[1], r[2]], [r[3], r[4], r[5]], [r[6], r[7], r[8]]], translation: [t[0], t[1], t[2]] })
}

/// SQP iterations on rᵀΩr subject to the rows of r being orthonormal.
fn run_sqp(mut r: V9, omega: &M9) -> V9 {
    for _ in 0..30 {
        let (r1, r2, r3) = (r.fixed_rows::<3>(0).into_owned(), r.fixed_rows::<3>(3).into_owned(), r.fixed_rows::<3>(6).into_owned());
        let h = SVector::<f64, 6>::from_row_slice(&[
            r1.norm_squared() - 1.0,
            r2.norm_squared() - 1.0,
            r3.norm_squared() - 1.0,
            r1.dot(&r2),
            r1.dot(&r3),
            r2.dot(&r3),
        ]);
        let mut jac = SMatrix::<f64, 6, 9>::zeros();
        for k in 0..3 {
            jac[(0, k)] = 2.0 * r1[k];
            jac[(1, 3 + k)] = 2.0 * r2[k];
            jac[(2, 6 + k)] = 2.0 * r3[k];
            jac[(3, k)] = r2[k];
            jac[(3, 3 + k)] = r1[k];
            jac[(4, k)] = r3[k];
            jac[(4, 6 + k)] = r1[k];
            jac[(5, 3 + k)] = r3[k];
            jac[(5, 6 + k)] = r2[k];
        }
        // KKT: [2Ω Jᵀ; J 0]·[δ; λ] = [−2Ω·r; −h].
        let mut kkt = SMatrix::<f64, 15, 15>::zeros();
        kkt.fixed_view_mut::<9, 9>(0, 0).copy_from(&(omega * 2.0));
        kkt.fixed_view_mut::<9, 6>(0, 9).copy_from(&jac.transpose());
        kkt.fixed_view_mut::<6, 9>(9, 0).copy_from(&jac);
        let mut rhs = SVector::<f64, 15>::zeros();
        rhs.fixed_rows_mut::<9>(0).copy_from(&(-(omega * r) * 2.0));
        rhs.fixed_rows_mut::<6>(9).copy_from(&(-h));
        let Some(sol) = kkt.lu().solve(&rhs) else { break };
        let delta = sol.fixed_rows::<9>(0).into_owned();
        r += delta;
        if delta.norm_squared() < 1e-20 {
            break;
        }
    }
    r
}

/// Reprojection error (pixels) of each correspondence; None where the point does not
/// project (behind the camera, beyond the lens model's turning point).
pub fn reprojection_errors(camera: &Camera, pose: &PnpSolution, points: &[[f64; 3]], pixels: &[Pixel]) -> Vec<Option<f64>> {
    points
        .iter()
        .zip(pixels)
        .map(|(p, px)| {
            let c = crate::frames::apply_parts(&pose.rotation, &pose.translation, *p);
            camera.project_unbounded(c).ok().map(|q| (q.u - px.u).hypot(q.v - px.v))
        })
        .collect()
}

/// Root mean square of the reprojection errors (pixels); infinite if any point fails.
pub fn rms(errors: &[Option<f64>]) -> f64 {
    if errors.is_empty() || errors.iter().any(Option::is_none) {
        return f64::INFINITY;
    }
    (errors.iter().flatten().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt()
}

fn rodrigues(w: Vector3<f64>) -> Matrix3<f64> {
    nalgebra::Rotation3::from_scaled_axis(w).into_inner()
}

/// Levenberg–Marquardt on the pixel reprojection error through the full lens model, from
/// `init` (rotation updated on the left by exp(ω), translation additively).
pub fn refine(camera: &Camera, init: &PnpSolution, points: &[[f64; 3]], pixels: &[Pixel]) -> PnpSolution {
    let mut rot = Matrix3::from_row_slice(&init.rotation.concat());
    let mut t = Vector3::from_row_slice(&init.translation);
    let residuals = |rot: &Matrix3<f64>, t: &Vector3<f64>| -> Option<(Vec<f64>, Vec<[f64; 6]>)> {
        let mut r = Vec::with_capacity(points.len() * 2);
        let mut j = Vec::with_capacity(points.len() * 2);
        for (p, px) in points.iter().zip(pixels) {
            let rx = rot * Vector3::from_row_slice(p);
            let c = rx + t;
            let (q, d) = camera.project_with_jacobian([c[0], c[1], c[2]]).ok()?;
            r.push(q.u - px.u);
            r.push(q.v - px.v);
            // ∂c/∂ω = −[R·X]×, ∂c/∂t = I.
            let skew = Matrix3::new(0.0, -rx[2], rx[1], rx[2], 0.0, -rx[0], -rx[1], rx[0], 0.0);
            for row in d {
                let dr = Vector3::from_row_slice(&row);
                let dw = -(skew.transpose() * dr);
                j.push([dw[0], dw[1], dw[2], row[0], row[1], row[2]]);
            }
        }
        Some((r, j))
    };
    let sq = |r: &[f64]| r.iter().map(|v| v * v).sum::<f64>();
    let Some((mut r, mut jac)) = residuals(&rot, &t) else { return *init };
    let mut cost = sq(&r);
    let mut lambda = 1e-3;
    for _ in 0..100 {
        let mut jtj = SMatrix::<f64, 6, 6>::zeros();
        let mut jtr = SVector::<f64, 6>::zeros();
        for (row, res) in jac.iter().zip(&r) {
            let v = SVector::<f64, 6>::from_row_slice(row);
            jtj += v * v.transpose();
            jtr += v * *res;
        }
        let mut improved = false;
        for _ in 0..10 {
            let mut a = jtj;
            for k in 0..6 {
                a[(k, k)] += lambda * jtj[(k, k)].max(1e-12);
            }
            let Some(step) = a.cholesky().map(|c| c.solve(&(-jtr))) else {
                lambda *= 10.0;
                continue;
            };
            let rot_new = rodrigues(Vector3::new(step[0], step[1], step[2])) * rot;
            let t_new = t + Vector3::new(step[3], step[4], step[5]);
            if let Some((r_new, j_new)) = residuals(&rot_new, &t_new) {
                let c_new = sq(&r_new);
                if c_new < cost {
                    let done = (cost - c_new) <= 1e-14 * cost.max(1e-300) || step.norm() < 1e-13;
                    (rot, t, r, jac, cost) = (rot_new, t_new, r_new, j_new, c_new);
                    lambda = (lambda * 0.3).max(1e-12);
                    improved = true;
                    if done {
                        return pose_of(&rot, &t);
                    }
                    break;
                }
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    pose_of(&rot, &t)
}

fn pose_of(rot: &Matrix3<f64>, t: &Vector3<f64>) -> PnpSolution {
    let n = nearest_rotation(&to_v9(rot));
    PnpSolution {
        rotation: [[n[(0, 0)], n[(0, 1)], n[(0, 2)]], [n[(1, 0)], n[(1, 1)], n[(1, 2)]], [n[(2, 0)], n[(2, 1)], n[(2, 2)]]],
        translation: [t[0], t[1], t[2]],
    }
}

/// A robust pose: the solution, which correspondences are inliers, and the RANSAC rounds.
#[derive(Debug, Clone, PartialEq)]
pub struct RobustPose {
    /// SQPnP on the inliers, refined by LM.
    pub pose: PnpSolution,
    /// Per correspondence: within the threshold of the final pose.
    pub inliers: Vec<bool>,
    /// RANSAC rounds run.
    pub iterations: usize,
}

/// RANSAC over minimal sets of 4 correspondences (SQPnP hypotheses, inliers within
/// `threshold_px`), up to `max_iterations` or until 99.9 % confident; then SQPnP (and, with
/// `lm`, Levenberg–Marquardt) on the largest inlier set. Seeded, deterministic. A pixel the lens model cannot undistort
/// (far outside the image) is never drawn for a hypothesis and ends up an outlier. None with
/// fewer than 4 usable correspondences.
pub fn ransac(
    camera: &Camera,
    points: &[[f64; 3]],
    pixels: &[Pixel],
    threshold_px: f64,
    max_iterations: usize,
    seed: u64,
    lm: bool,
) -> Option<RobustPose> {
    let n = points.len();
    if n < 4 || pixels.len() != n {
        return None;
    }
    let normalized: Vec<Option<[f64; 2]>> = pixels.iter().map(|px| camera.undistort(*px).ok().map(|m| [m.x, m.y])).collect();
    let usable: Vec<usize> = (0..n).filter(|&i| normalized[i].is_some()).collect();
    if usable.len() < 4 {
        return None;
    }
    let fit = |idx: &[usize]| {
        let (p, m): (Vec<[f64; 3]>, Vec<[f64; 2]>) = idx.iter().filter_map(|&i| Some((points[i], normalized[i]?))).unzip();
        sqpnp(&p, &m)
    };
    let inliers_of = |pose: &PnpSolution| -> Vec<bool> {
        reprojection_errors(camera, pose, points, pixels).iter().map(|e| e.is_some_and(|e| e <= threshold_px)).collect()
    };
    let mut rng = crate::rng::XorShift::new(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1);
    let mut next = |m: usize| rng.below(m);
    let mut best: Option<(usize, Vec<bool>)> = None;
    let mut needed = max_iterations;
    let mut iterations = 0;
    while iterations < needed.min(max_iterations) {
        iterations += 1;
        let mut idx: Vec<usize> = Vec::with_capacity(4);
        while idx.len() < 4 {
            let k = usable[next(usable.len())];
            if !idx.contains(&k) {
                idx.push(k);
            }
        }
        let Some(pose) = fit(&idx) else { continue };
        let inl = inliers_of(&pose);
        let count = inl.iter().filter(|b| **b).count();
        if best.as_ref().is_none_or(|(c, _)| count > *c) {
            let w = count as f64 / n as f64;
            needed = if w >= 1.0 {
                iterations
            } else if count < 4 {
                max_iterations
            } else {
                ((1.0 - 0.999f64).ln() / (1.0 - w.powi(4)).ln()).ceil().max(1.0) as usize
            };
            best = Some((count, inl));
        }
    }
    let (_, mut inl) = best?;
    let mut pose = None;
    // Refit on the inliers until the set is stable.
    for _ in 0..5 {
        let idx: Vec<usize> = (0..n).filter(|&i| inl[i]).collect();
        let p0 = fit(&idx)?;
        let (p, px): (Vec<[f64; 3]>, Vec<Pixel>) = idx.iter().map(|&i| (points[i], pixels[i])).unzip();
        let refined = if lm { refine(camera, &p0, &p, &px) } else { p0 };
        let next_inl = inliers_of(&refined);
        pose = Some(refined);
        if next_inl == inl || next_inl.iter().filter(|b| **b).count() < 4 {
            break;
        }
        inl = next_inl;
    }
    Some(RobustPose { pose: pose?, inliers: inl, iterations })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{BrownConrady, Intrinsics, LensModel};

    fn camera() -> Camera {
        Camera::new(
            Intrinsics { width: 640, height: 480, fx: 500.0, fy: 505.0, cx: 319.5, cy: 239.5 },
            LensModel::BrownConrady(BrownConrady::from_slice(&[-0.2, 0.05, 0.001, -0.0005, 0.0]).unwrap()),
        )
        .unwrap()
    }

    fn scene(seed: u64, n: usize, planar: bool) -> (PnpSolution, Vec<[f64; 3]>, Vec<Pixel>) {
        let mut s = seed * 7919 + 1;
        let mut u = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let w = Vector3::new(u(), u(), u()) * 1.5;
        let truth = pose_of(&rodrigues(w), &Vector3::new(u() * 0.4, u() * 0.4, u() * 0.2));
        let cam = camera();
        let inv = Matrix3::from_row_slice(&truth.rotation.concat()).transpose();
        let (mut pts, mut px) = (Vec::new(), Vec::new());
        while pts.len() < n {
            let c = Vector3::new(u() * 3.0, u() * 2.2, 4.0 + if planar { 0.0 } else { u() * 3.0 });
            let x = inv * (c - Vector3::from_row_slice(&truth.translation));
            if let Ok(q) = cam.project(c.into()) {
                pts.push([x[0], x[1], x[2]]);
                px.push(q);
            }
        }
        (truth, pts, px)
    }

    fn angle_deg(a: &PnpSolution, b: &PnpSolution) -> f64 {
        let ra = Matrix3::from_row_slice(&a.rotation.concat());
        let rb = Matrix3::from_row_slice(&b.rotation.concat());
        (((ra * rb.transpose()).trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
    }

    #[test]
    fn exact_data_gives_the_true_pose() {
        for (seed, planar) in [(1, false), (2, true), (3, false), (4, true)] {
            let (truth, pts, px) = scene(seed, 12, planar);
            let m: Vec<[f64; 2]> = px.iter().map(|p| camera().undistort(*p).map(|m| [m.x, m.y]).unwrap()).collect();
            let s = sqpnp(&pts, &m).unwrap();
            assert!(angle_deg(&s, &truth) < 1e-6, "seed {seed}: {}", angle_deg(&s, &truth));
            let r = refine(&camera(), &s, &pts, &px);
            assert!(rms(&reprojection_errors(&camera(), &r, &pts, &px)) < 1e-8);
        }
    }

    #[test]
    fn ransac_recovers_the_inlier_solution() {
        let (truth, pts, mut px) = scene(5, 40, false);
        for p in px.iter_mut().step_by(5) {
            p.u += 80.0;
            p.v -= 55.0;
        }
        let r = ransac(&camera(), &pts, &px, 2.0, 2000, 1, true).unwrap();
        assert_eq!(r.inliers.iter().filter(|b| !**b).count(), 8);
        assert!(angle_deg(&r.pose, &truth) < 1e-6);
    }
}
