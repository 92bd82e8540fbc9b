//! Camera intrinsics from views of a planar target (Zhang 2000): per-view homographies,
//! the closed-form K from the image of the absolute conic, per-view extrinsics, then
//! Levenberg–Marquardt over fx, fy, cx, cy, Brown–Conrady k1 k2 p1 p2 k3 and every view's
//! pose on the pixel reprojection error — OpenCV `calibrateCamera` with its default flags.
use crate::camera::{BrownConrady, Camera, Intrinsics, LensModel, Pixel};
use nalgebra::{DMatrix, DVector, Matrix3, Rotation3, Vector3};

/// One view: board points (metres, z = 0 plane) and their observed pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct View {
    /// Board coordinates (x, y) of each corner, metres.
    pub board: Vec<[f64; 2]>,
    /// Observed pixel of each corner.
    pub pixels: Vec<Pixel>,
}

/// A calibration result.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// fx, fy, cx, cy.
    pub intrinsics: Intrinsics,
    /// k1, k2, p1, p2, k3 (OpenCV order).
    pub distortion: [f64; 5],
    /// RMS reprojection error over all corners, pixels (OpenCV's definition).
    pub rms_px: f64,
    /// RMS per view.
    pub view_rms_px: Vec<f64>,
    /// Per view: rotation vector (axis·angle, rad) and translation (m), board → camera.
    pub poses: Vec<([f64; 3], [f64; 3])>,
    /// LM iterations.
    pub iterations: usize,
}

/// Why a calibration failed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CalibrationError {
    /// Fewer than 3 views or a view with fewer than 4 corners.
    TooFewViews,
    /// The closed-form solution is degenerate (e.g. all views parallel).
    Degenerate,
}

impl std::fmt::Display for CalibrationError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CalibrationError::TooFewViews => write!(f, "need at least 3 views of at least 4 corners each"),
            CalibrationError::Degenerate => write!(f, "degenerate views (the board must be seen from different orientations)"),
        }
    }
}

/// Normalised DLT homography board → pixel.
fn homography(v: &View) -> Option<Matrix3<f64>> {
    let norm = |pts: &[[f64; 2]]| {
        let n = pts.len() as f64;
        let (mx, my) = pts.iter().fold((0.0, 0.0), |a, p| (a.0 + p[0] / n, a.1 + p[1] / n));
        let d = pts.iter().map(|p| ((p[0] - mx).powi(2) + (p[1] - my).powi(2)).sqrt()).sum::<f64>() / n;
        let s = std::f64::consts::SQRT_2 / d.max(1e-12);
        Matrix3::new(s, 0.0, -s * mx, 0.0, s, -s * my, 0.0, 0.0, 1.0)
    };
    let px: Vec<[f64; 2]> = v.pixels.iter().map(|p| [p.u, p.v]).collect();
    let (tb, tp) = (norm(&v.board), norm(&px));
    let mut a = DMatrix::<f64>::zeros(2 * v.board.len(), 9);
    for (k, (b, p)) in v.board.iter().zip(&px).enumerate() {
        let bb = tb * Vector3::new(b[0], b[1], 1.0);
        let pp = tp * Vector3::new(p[0], p[1], 1.0);
        let (x, y, u, w) = (bb[0] / bb[2], bb[1] / bb[2], pp[0] / pp[2], pp[1] / pp[2]);
        let r1 = [-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u];
        let r2 = [0.0, 0.0, 0.0, -x, -y, -1.0, w * x, w * y, w];
        for j in 0..9 {
            a[(2 * k, j)] = r1[j];
            a[(2 * k + 1, j)] = r2[j];
        }
    }
    // Null vector of A: eigenvector of AᵀA with the smallest eigenvalue.
    let ata = a.transpose() * &a;
    let eig = ata.symmetric_eigen();
    let (i, _) = eig.eigenvalues.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1))?;
    let h = eig.eigenvectors.column(i);
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let hm = tp.try_inverse()? * hn * tb;
    Some(hm / hm[(2, 2)])
}

/// Zhang's closed form: K from ≥ 3 homographies (zero skew imposed afterwards).
fn closed_form_k(hs: &[Matrix3<f64>]) -> Option<Matrix3<f64>> {
    let vij = |h: &Matrix3<f64>, i: usize, j: usize| {
        let (a, b) = (h.column(i), h.column(j));
        [a[0] * b[0], a[0] * b[1] + a[1] * b[0], a[1] * b[1], a[2] * b[0] + a[0] * b[2], a[2] * b[1] + a[1] * b[2], a[2] * b[2]]
    };
    let mut m = DMatrix::<f64>::zeros(2 * hs.len() + 1, 6);
    for (k, h) in hs.iter().enumerate() {
        let (v12, v11, v22) = (vij(h, 0, 1), vij(h, 0, 0), vij(h, 1, 1));
        for j in 0..6 {
            m[(2 * k, j)] = v12[j];
            m[(2 * k + 1, j)] = v11[j] - v22[j];
        }
    }
    // Zero skew: B12 = 0.
    m[(2 * hs.len(), 1)] = 1.0;
    let mtm = m.transpose() * &m;
    let eig = mtm.symmetric_eigen();
    let (i, _) = eig.eigenvalues.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1))?;
    let b = eig.eigenvectors.column(i);
    let (b11, b12, b22, b13, b23, b33) = (b[0], b[1], b[2], b[3], b[4], b[5]);
    let v0 = (b12 * b13 - b11 * b23) / (b11 * b22 - b12 * b12);
    let lambda = b33 - (b13 * b13 + v0 * (b12 * b13 - b11 * b23)) / b11;
    let alpha = (lambda / b11).sqrt();
    let beta = (lambda * b11 / (b11 * b22 - b12 * b12)).sqrt();
    let u0 = -b13 * alpha * alpha / lambda;
    (alpha.is_finite() && beta.is_finite() && u0.is_finite() && v0.is_finite())
        .then(|| Matrix3::new(alpha, 0.0, u0, 0.0, beta, v0, 0.0, 0.0, 1.0))
}

fn extrinsics(k: &Matrix3<f64>, h: &Matrix3<f64>) -> Option<([f64; 3], [f64; 3])> {
    let ki = k.try_inverse()?;
    let (h1, h2, h3) = (h.column(0), h.column(1), h.column(2));
    let l = 1.0 / (ki * h1).norm();
    let (mut r1, mut r2, mut t) = (ki * h1 * l, ki * h2 * l, ki * h3 * l);
    if t[2] < 0.0 {
        (r1, r2, t) = (-r1, -r2, -t);
    }
    let r3 = r1.cross(&r2);
    let r = Matrix3::from_columns(&[r1, r2, r3]);
    let svd = r.svd(true, true);
    let rot = svd.u? * svd.v_t?;
    let w = Rotation3::from_matrix_unchecked(rot).scaled_axis();
    Some(([w[0], w[1], w[2]], [t[0], t[1], t[2]]))
}

/// Number of camera parameters in the LM state (fx fy cx cy k1 k2 p1 p2 k3).
const NC: usize = 9;

fn residuals(views: &[View], x: &DVector<f64>, width: u32, height: u32) -> Option<DVector<f64>> {
    let cam = Camera::new(
        Intrinsics { width, height, fx: x[0], fy: x[1], cx: x[2], cy: x[3] },
        LensModel::BrownConrady(BrownConrady::from_slice(&[x[4], x[5], x[6], x[7], x[8]]).ok()?),
    )
    .ok()?;
    let n: usize = views.iter().map(|v| v.board.len()).sum();
    let mut r = DVector::zeros(2 * n);
    let mut k = 0;
    for (vi, v) in views.iter().enumerate() {
        let o = NC + 6 * vi;
        let rot = Rotation3::from_scaled_axis(Vector3::new(x[o], x[o + 1], x[o + 2]));
        let t = Vector3::new(x[o + 3], x[o + 4], x[o + 5]);
        for (b, px) in v.board.iter().zip(&v.pixels) {
            let c = rot * Vector3::new(b[0], b[1], 0.0) + t;
            let q = cam.project_unbounded([c[0], c[1], c[2]]).ok()?;
            r[k] = q.u - px.u;
            r[k + 1] = q.v - px.v;
            k += 2;
        }
    }
    Some(r)
}

/// Calibrates a camera of `width`×`height` pixels from views of a planar board.
pub fn calibrate(views: &[View], width: u32, height: u32) -> Result<Calibration, CalibrationError> {
    if views.len() < 3 || views.iter().any(|v| v.board.len() < 4 || v.board.len() != v.pixels.len()) {
        return Err(CalibrationError::TooFewViews);
    }
    let hs: Vec<Matrix3<f64>> = views.iter().map(homography).collect::<Option<_>>().ok_or(CalibrationError::Degenerate)?;
    let k = closed_form_k(&hs).ok_or(CalibrationError::Degenerate)?;
    let mut x = DVector::<f64>::zeros(NC + 6 * views.len());
    x[0] = k[(0, 0)];
    x[1] = k[(1, 1)];
    x[2] = k[(0, 2)];
    x[3] = k[(1, 2)];
    for (i, h) in hs.iter().enumerate() {
        let (w, t) = extrinsics(&k, h).ok_or(CalibrationError::Degenerate)?;
        x.rows_mut(NC + 6 * i, 6).copy_from_slice(&[w[0], w[1], w[2], t[0], t[1], t[2]]);
    }
    let mut r = residuals(views, &x, width, height).ok_or(CalibrationError::Degenerate)?;
    let mut cost = r.norm_squared();
    let mut lambda = 1e-3;
    let mut iterations = 0;
    for _ in 0..200 {
        iterations += 1;
        // Central-difference Jacobian.
        let mut jac = DMatrix::<f64>::zeros(r.len(), x.len());
        for j in 0..x.len() {
            let h = 1e-6 * x[j].abs().max(1e-3);
            let (mut xp, mut xm) = (x.clone(), x.clone());
            xp[j] += h;
            xm[j] -= h;
            let (Some(rp), Some(rm)) = (residuals(views, &xp, width, height), residuals(views, &xm, width, height)) else {
                return Err(CalibrationError::Degenerate);
            };
            jac.set_column(j, &((rp - rm) / (2.0 * h)));
        }
        let jtj = jac.transpose() * &jac;
        let jtr = jac.transpose() * &r;
        let mut stepped = false;
        for _ in 0..12 {
            let mut a = jtj.clone();
            for d in 0..x.len() {
                a[(d, d)] += lambda * jtj[(d, d)].max(1e-12);
            }
            let Some(chol) = a.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let step = chol.solve(&(-&jtr));
            let xn = &x + &step;
            if let Some(rn) = residuals(views, &xn, width, height) {
                let cn = rn.norm_squared();
                if cn < cost {
                    let converged = (cost - cn) < 1e-12 * cost;
                    (x, r, cost) = (xn, rn, cn);
                    lambda = (lambda * 0.2).max(1e-15);
                    stepped = true;
                    if converged {
                        return Ok(finish(views, &x, &r, width, height, iterations));
                    }
                    break;
                }
            }
            lambda *= 10.0;
        }
        if !stepped {
            break;
        }
    }
    Ok(finish(views, &x, &r, width, height, iterations))
}

fn finish(views: &[View], x: &DVector<f64>, r: &DVector<f64>, width: u32, height: u32, iterations: usize) -> Calibration {
    let n = r.len() / 2;
    let mut view_rms_px = Vec::new();
    let mut k = 0;
    for v in views {
        let m = v.board.len();
        let s: f64 = (0..2 * m).map(|i| r[k + i] * r[k + i]).sum();
        view_rms_px.push((s / m as f64).sqrt());
        k += 2 * m;
    }
    Calibration {
        intrinsics: Intrinsics { width, height, fx: x[0], fy: x[1], cx: x[2], cy: x[3] },
        distortion: [x[4], x[5], x[6], x[7], x[8]],
        rms_px: (r.norm_squared() / n as f64).sqrt(),
        view_rms_px,
        poses: (0..views.len())
            .map(|i| {
                let o = NC + 6 * i;
                ([x[o], x[o + 1], x[o + 2]], [x[o + 3], x[o + 4], x[o + 5]])
            })
            .collect(),
        iterations,
    }
}

/// Board corners of a `cols`×`rows` inner-corner chessboard in OpenCV's order (row by row,
/// x along a row), `square` metres apart.
pub fn chessboard(cols: usize, rows: usize, square: f64) -> Vec<[f64; 2]> {
    (0..rows).flat_map(|i| (0..cols).map(move |j| [j as f64 * square, i as f64 * square])).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn synthetic_views_give_the_camera_back() {
        let truth = Camera::new(
            Intrinsics { width: 640, height: 480, fx: 530.0, fy: 528.0, cx: 330.0, cy: 245.0 },
            LensModel::BrownConrady(BrownConrady::from_slice(&[-0.25, 0.08, 0.001, -0.0005, -0.01]).unwrap()),
        )
        .unwrap();
        let board = chessboard(9, 6, 0.025);
        let views: Vec<View> = [[0.3, -0.2, 0.1], [-0.4, 0.1, 0.2], [0.1, 0.45, -0.1], [-0.2, -0.35, 0.3], [0.5, 0.3, 0.0]]
            .iter()
            .enumerate()
            .map(|(i, w)| {
                let rot = Rotation3::from_scaled_axis(Vector3::new(w[0], w[1], w[2]));
                let t = Vector3::new(-0.1 + 0.01 * i as f64, -0.06, 0.45 + 0.03 * i as f64);
                let pixels = board
                    .iter()
                    .map(|b| {
                        let c = rot * Vector3::new(b[0], b[1], 0.0) + t;
                        truth.project([c[0], c[1], c[2]]).unwrap()
                    })
                    .collect();
                View { board: board.clone(), pixels }
            })
            .collect();
        let c = calibrate(&views, 640, 480).unwrap();
        assert!(c.rms_px < 1e-6, "{c:?}");
        assert!((c.intrinsics.fx - 530.0).abs() < 1e-4 && (c.intrinsics.cy - 245.0).abs() < 1e-4, "{c:?}");
        assert!((c.distortion[0] + 0.25).abs() < 1e-5, "{c:?}");
    }
}
