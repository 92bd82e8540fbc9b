//! OpenCV's Brown-Conrady model: radial (k1 k2 k3, rational k4 k5 k6) and tangential (p1 p2).
use super::{first_turning_point, CameraError, Normalized, NotConverged, UNDISTORT_MAX_ITERATIONS, UNDISTORT_STOP, UNDISTORT_TOLERANCE};

/// Radial search bound for the turning point (normalised radius; ≈ 84° off axis).
const MAX_SEARCH_RADIUS: f64 = 10.0;

/// Coefficients in OpenCV order.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BrownConrady {
    /// k1 k2 k3 (numerator) and k4 k5 k6 (denominator) radial terms.
    pub k: [f64; 6],
    /// p1 p2 tangential terms.
    pub p: [f64; 2],
}

impl BrownConrady {
    /// From OpenCV's coefficient vector: 4 (k1 k2 p1 p2), 5 (+k3) or 8 (+k4 k5 k6) values.
    pub fn from_slice(c: &[f64]) -> Result<Self, CameraError> {
        if !matches!(c.len(), 4 | 5 | 8) {
            return Err(CameraError::Distortion(format!("brown-conrady takes 4, 5 or 8 coefficients, got {}", c.len())));
        }
        if !c.iter().all(|v| v.is_finite()) {
            return Err(CameraError::Distortion("non-finite coefficient".into()));
        }
        let g = |i: usize| c.get(i).copied().unwrap_or(0.0);
        Ok(Self { k: [g(0), g(1), g(4), g(5), g(6), g(7)], p: [g(2), g(3)] })
    }

    #[inline]
    fn radial(&self, r2: f64) -> f64 {
        let k = &self.k;
        let num = 1.0 + r2 * (k[0] + r2 * (k[1] + r2 * k[2]));
        let den = 1.0 + r2 * (k[3] + r2 * (k[4] + r2 * k[5]));
        num / den
    }

    /// d(radial)/d(r²).
    #[inline]
    fn radial_derivative(&self, r2: f64) -> f64 {
        let k = &self.k;
        let num = 1.0 + r2 * (k[0] + r2 * (k[1] + r2 * k[2]));
        let den = 1.0 + r2 * (k[3] + r2 * (k[4] + r2 * k[5]));
        let dnum = k[0] + r2 * (2.0 * k[1] + 3.0 * r2 * k[2]);
        let dden = k[3] + r2 * (2.0 * k[4] + 3.0 * r2 * k[5]);
        (dnum * den - num * dden) / (den * den)
    }

    /// Radius before the first turning point of r·radial(r²) (or a pole of the denominator).
    pub fn max_radius(&self) -> f64 {
        let dg = |r: f64| {
            let r2 = r * r;
            let k = &self.k;
            let den = 1.0 + r2 * (k[3] + r2 * (k[4] + r2 * k[5]));
            if den <= 1e-9 {
                return -1.0;
            }
            // d/dr [r f(r²)] = f + 2 r² f'
            self.radial(r2) + 2.0 * r2 * self.radial_derivative(r2)
        };
        first_turning_point(dg, MAX_SEARCH_RADIUS)
    }

    /// Forward distortion of normalised coordinates.
    #[inline]
    pub fn distort(&self, n: Normalized) -> Normalized {
        let (x, y) = (n.x, n.y);
        let r2 = x * x + y * y;
        let radial = self.radial(r2);
        let [p1, p2] = self.p;
        Normalized {
            x: x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y: y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        }
    }

    /// Jacobian of [`Self::distort`] with respect to (x, y), row-major.
    #[inline]
    pub fn distort_jacobian(&self, n: Normalized) -> [[f64; 2]; 2] {
        let (x, y) = (n.x, n.y);
        let r2 = x * x + y * y;
        let f = self.radial(r2);
        let df = self.radial_derivative(r2);
        let [p1, p2] = self.p;
        [
            [f + 2.0 * x * x * df + 2.0 * p1 * y + 6.0 * p2 * x, 2.0 * x * y * df + 2.0 * p1 * x + 2.0 * p2 * y],
            [2.0 * x * y * df + 2.0 * p1 * x + 2.0 * p2 * y, f + 2.0 * y * y * df + 6.0 * p1 * y + 2.0 * p2 * x],
        ]
    }

    /// Newton iteration: finds n with distort(n) = d, within the turning-point radius.
    pub fn undistort(&self, d: Normalized, max_radius: f64) -> Result<Normalized, NotConverged> {
        let mut n = d;
        let mut residual = f64::INFINITY;
        for _ in 0..UNDISTORT_MAX_ITERATIONS {
            let f = self.distort(n);
            let (ex, ey) = (f.x - d.x, f.y - d.y);
            residual = ex.hypot(ey);
            if residual < UNDISTORT_STOP {
                break;
            }
            let j = self.distort_jacobian(n);
            let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
            if !det.is_finite() || det.abs() < 1e-15 {
                return Err(NotConverged { residual });
            }
            let dx = (j[1][1] * ex - j[0][1] * ey) / det;
            let dy = (-j[1][0] * ex + j[0][0] * ey) / det;
            n = Normalized { x: n.x - dx, y: n.y - dy };
            // Keep inside the monotone region: step back towards the start if Newton overshoots.
            let r = n.x.hypot(n.y);
            if r > max_radius {
                let s = 0.999 * max_radius / r;
                n = Normalized { x: n.x * s, y: n.y * s };
            }
        }
        let f = self.distort(n);
        residual = residual.min((f.x - d.x).hypot(f.y - d.y));
        if residual < UNDISTORT_TOLERANCE * 10.0 && n.x.hypot(n.y) <= max_radius {
            Ok(n)
        } else {
            Err(NotConverged { residual })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jacobian_matches_finite_differences() {
        let bc = BrownConrady::from_slice(&[-0.3, 0.12, 0.001, -0.002, -0.02, 0.01, 0.002, 0.001]).unwrap();
        let n = Normalized { x: 0.31, y: -0.22 };
        let j = bc.distort_jacobian(n);
        let h = 1e-7;
        let fx1 = bc.distort(Normalized { x: n.x + h, ..n });
        let fx0 = bc.distort(Normalized { x: n.x - h, ..n });
        let fy1 = bc.distort(Normalized { y: n.y + h, ..n });
        let fy0 = bc.distort(Normalized { y: n.y - h, ..n });
        let num = [[(fx1.x - fx0.x) / (2.0 * h), (fy1.x - fy0.x) / (2.0 * h)], [(fx1.y - fx0.y) / (2.0 * h), (fy1.y - fy0.y) / (2.0 * h)]];
        for a in 0..2 {
            for b in 0..2 {
                assert!((j[a][b] - num[a][b]).abs() < 1e-6, "{a}{b}: {} vs {}", j[a][b], num[a][b]);
            }
        }
    }

    #[test]
    fn coefficient_counts() {
        assert!(BrownConrady::from_slice(&[0.0; 3]).is_err());
        assert!(BrownConrady::from_slice(&[0.0; 6]).is_err());
        let bc = BrownConrady::from_slice(&[1.0, 2.0, 3.0, 4.0, 5.0]).unwrap();
        assert_eq!(bc.k, [1.0, 2.0, 5.0, 0.0, 0.0, 0.0]);
        assert_eq!(bc.p, [3.0, 4.0]);
    }
}
