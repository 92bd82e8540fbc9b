//! OpenCV's fisheye model: θ_d = θ(1 + k1θ² + k2θ⁴ + k3θ⁶ + k4θ⁸), θ = atan(r).
use super::{first_turning_point, CameraError, Normalized, NotConverged, UNDISTORT_MAX_ITERATIONS, UNDISTORT_STOP, UNDISTORT_TOLERANCE};

/// Coefficients k1..k4.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct KannalaBrandt {
    /// k1 k2 k3 k4.
    pub k: [f64; 4],
}

impl KannalaBrandt {
    /// From exactly four coefficients.
    pub fn from_slice(c: &[f64]) -> Result<Self, CameraError> {
        if c.len() != 4 {
            return Err(CameraError::Distortion(format!("kannala-brandt takes 4 coefficients, got {}", c.len())));
        }
        if !c.iter().all(|v| v.is_finite()) {
            return Err(CameraError::Distortion("non-finite coefficient".into()));
        }
        Ok(Self { k: [c[0], c[1], c[2], c[3]] })
    }

    #[inline]
    fn theta_d(&self, t: f64) -> f64 {
        let t2 = t * t;
        let k = &self.k;
        t * (1.0 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3]))))
    }

    #[inline]
    fn theta_d_derivative(&self, t: f64) -> f64 {
        let t2 = t * t;
        let k = &self.k;
        1.0 + t2 * (3.0 * k[0] + t2 * (5.0 * k[1] + t2 * (7.0 * k[2] + t2 * 9.0 * k[3])))
    }

    /// Angle θ before the first turning point of θ_d(θ), at most π/2.
    pub fn max_theta(&self) -> f64 {
        first_turning_point(|t| self.theta_d_derivative(t), std::f64::consts::FRAC_PI_2).min(std::f64::consts::FRAC_PI_2)
    }

    /// Forward distortion of normalised coordinates (x/z, y/z).
    #[inline]
    pub fn distort(&self, n: Normalized) -> Normalized {
        let r = n.x.hypot(n.y);
        if r < 1e-15 {
            return n;
        }
        let s = self.theta_d(r.atan()) / r;
        Normalized { x: n.x * s, y: n.y * s }
    }

    /// Jacobian of [`Self::distort`] with respect to (x, y), row-major.
    pub fn distort_jacobian(&self, n: Normalized) -> [[f64; 2]; 2] {
        let r = n.x.hypot(n.y);
        if r < 1e-9 {
            // s(r) = θ_d(atan r)/r → 1 + (k1 − 1/3)·r² + …: the Jacobian tends to the identity.
            return [[1.0, 0.0], [0.0, 1.0]];
        }
        let t = r.atan();
        let s = self.theta_d(t) / r;
        // ds/dr = (θ_d'(θ)·dθ/dr·r − θ_d) / r², dθ/dr = 1/(1 + r²)
        let ds = (self.theta_d_derivative(t) / (1.0 + r * r) * r - self.theta_d(t)) / (r * r);
        let (ux, uy) = (n.x / r, n.y / r);
        [[s + ds * n.x * ux, ds * n.x * uy], [ds * n.y * ux, s + ds * n.y * uy]]
    }

    /// Inverse: solve θ_d(θ) = ‖d‖ by Newton, then scale by tan θ / θ_d.
    pub fn undistort(&self, d: Normalized, max_theta: f64) -> Result<Normalized, NotConverged> {
        let rd = d.x.hypot(d.y);
        if rd < 1e-15 {
            return Ok(d);
        }
        let mut t = rd.min(max_theta);
        let mut residual = f64::INFINITY;
        for _ in 0..UNDISTORT_MAX_ITERATIONS {
            let e = self.theta_d(t) - rd;
            residual = e.abs();
            if residual < UNDISTORT_STOP {
                break;
            }
            let der = self.theta_d_derivative(t);
            if !(der > 1e-12) {
                return Err(NotConverged { residual });
            }
            t = (t - e / der).clamp(0.0, max_theta);
        }
        if residual >= UNDISTORT_TOLERANCE * 10.0 || t >= std::f64::consts::FRAC_PI_2 {
            return Err(NotConverged { residual });
        }
        let s = t.tan() / rd;
        Ok(Normalized { x: d.x * s, y: d.y * s })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip() {
        let kb = KannalaBrandt::from_slice(&[-0.01, 0.003, -0.001, 0.0002]).unwrap();
        let mt = kb.max_theta();
        for i in 0..50 {
            let n = Normalized { x: 0.05 * i as f64, y: -0.03 * i as f64 };
            if n.x.hypot(n.y).atan() >= mt {
                continue;
            }
            let back = kb.undistort(kb.distort(n), mt).unwrap();
            assert!((back.x - n.x).abs() < 1e-9 && (back.y - n.y).abs() < 1e-9);
        }
    }
}
