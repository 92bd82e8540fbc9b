//! Camera models exactly as OpenCV: `projectPoints` (pinhole and Brown-Conrady with
//! k1 k2 p1 p2 k3 [k4 k5 k6]) and `cv::fisheye::projectPoints` (Kannala-Brandt). Zero skew.
//!
//! Pixels are (u, v) = (column, row) with the centre of the top-left pixel at (0, 0).
//!
//! ```
//! use thermoflow_operators::camera::{Camera, Intrinsics, LensModel};
//! let cam = Camera::new(Intrinsics { width: 640, height: 480, fx: 500.0, fy: 500.0, cx: 319.5, cy: 239.5 },
//!                       LensModel::Pinhole).unwrap();
//! let px = cam.project([0.0, 0.0, 2.0]).unwrap();
//! assert_eq!((px.u, px.v), (319.5, 239.5));
//! ```
pub mod brown_conrady;
pub mod kannala_brandt;

pub use brown_conrady::BrownConrady;
pub use kannala_brandt::KannalaBrandt;

/// Points closer than this along the optical axis are "behind" (DESIGN §3).
pub const MIN_DEPTH_M: f64 = 0.05;
/// The inverse models accept a solution whose residual is below this (normalised image units).
pub const UNDISTORT_TOLERANCE: f64 = 1e-12;
/// The inverse models iterate until the residual is below this (machine precision of
/// normalised coordinates), so a 3000 px focal length still round-trips to ≪ 1e-9 px.
pub const UNDISTORT_STOP: f64 = 1e-15;
/// Iteration limit of the inverse models.
pub const UNDISTORT_MAX_ITERATIONS: usize = 50;

/// Pinhole intrinsics; sizes in pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length along u, pixels.
    pub fx: f64,
    /// Focal length along v, pixels.
    pub fy: f64,
    /// Principal point u, pixels.
    pub cx: f64,
    /// Principal point v, pixels.
    pub cy: f64,
}

/// A pixel position (u = column, v = row).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pixel {
    /// Column coordinate.
    pub u: f64,
    /// Row coordinate.
    pub v: f64,
}

/// Normalised image coordinates (x/z, y/z) of an undistorted ray.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Normalized {
    /// x / z.
    pub x: f64,
    /// y / z.
    pub y: f64,
}

/// Why a point has no pixel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ProjectionReject {
    /// z_C ≤ [`MIN_DEPTH_M`].
    Behind,
    /// Beyond the first turning point of the distortion polynomial (it would fold back).
    BeyondTurningPoint,
    /// The projected pixel lies outside the image.
    OutOfImage,
}

/// The lens model of a camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LensModel {
    /// No distortion.
    Pinhole,
    /// OpenCV's rational radial-tangential model.
    BrownConrady(BrownConrady),
    /// OpenCV's fisheye (equidistant polynomial) model.
    KannalaBrandt(KannalaBrandt),
}

impl LensModel {
    /// From a model name as written in calibration files (`pinhole`, `brown-conrady`,
    /// `kannala-brandt`) and its coefficients in OpenCV order.
    pub fn from_name(model: &str, distortion: &[f64]) -> Result<Self, CameraError> {
        match model {
            "pinhole" if distortion.iter().all(|v| *v == 0.0) => Ok(LensModel::Pinhole),
            "pinhole" => Err(CameraError::Distortion("a pinhole camera takes no distortion coefficients".into())),
            "brown-conrady" => Ok(LensModel::BrownConrady(BrownConrady::from_slice(distortion)?)),
            "kannala-brandt" => Ok(LensModel::KannalaBrandt(KannalaBrandt::from_slice(distortion)?)),
            m => Err(CameraError::Distortion(format!("unknown model \"{m}\" (pinhole, brown-conrady, kannala-brandt)"))),
        }
    }

    /// The model's name as [`LensModel::from_name`] reads it.
    pub fn name(&self) -> &'static str {
        match self {
            LensModel::Pinhole => "pinhole",
            LensModel::BrownConrady(_) => "brown-conrady",
            LensModel::KannalaBrandt(_) => "kannala-brandt",
        }
    }

    /// The coefficients in OpenCV order (Brown–Conrady all eight), as
    /// [`LensModel::from_name`] reads them: `from_name(m.name(), &m.coefficients())` is `m`.
    pub fn coefficients(&self) -> Vec<f64> {
        match self {
            LensModel::Pinhole => Vec::new(),
            LensModel::BrownConrady(b) => vec![b.k[0], b.k[1], b.p[0], b.p[1], b.k[2], b.k[3], b.k[4], b.k[5]],
            LensModel::KannalaBrandt(k) => k.k.to_vec(),
        }
    }
}

/// The inverse model did not converge.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NotConverged {
    /// The residual (normalised units) when the iteration stopped.
    pub residual: f64,
}

/// Invalid camera parameters.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CameraError {
    /// Non-finite or non-positive intrinsics, or zero-sized image.
    #[error("invalid intrinsics: {0}")]
    Intrinsics(String),
    /// Wrong number or non-finite distortion coefficients.
    #[error("invalid distortion: {0}")]
    Distortion(String),
}

/// A camera: intrinsics plus lens model, with its precomputed validity limit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Intrinsics.
    pub intrinsics: Intrinsics,
    /// Lens model.
    pub lens: LensModel,
    /// Largest undistorted radius (pinhole/BC: r = ‖(x/z, y/z)‖; KB: angle θ) before the
    /// distortion's first turning point.
    max_radius: f64,
}

impl Camera {
    /// Validates parameters and precomputes the turning point of the distortion.
    pub fn new(intrinsics: Intrinsics, lens: LensModel) -> Result<Self, CameraError> {
        let i = &intrinsics;
        if i.width == 0 || i.height == 0 {
            return Err(CameraError::Intrinsics("width and height must be > 0".into()));
        }
        if ![i.fx, i.fy, i.cx, i.cy].iter().all(|v| v.is_finite()) || i.fx <= 0.0 || i.fy <= 0.0 {
            return Err(CameraError::Intrinsics("fx, fy must be finite and > 0, cx, cy finite".into()));
        }
        let max_radius = match &lens {
            LensModel::Pinhole => f64::INFINITY,
            LensModel::BrownConrady(bc) => bc.max_radius(),
            LensModel::KannalaBrandt(kb) => kb.max_theta(),
        };
        Ok(Self { intrinsics, lens, max_radius })
    }

    /// The validity limit of the distortion (see the field doc).
    pub fn max_radius(&self) -> f64 {
        self.max_radius
    }

    /// Distorts normalised coordinates, without the turning-point check.
    #[inline]
    pub fn distort(&self, n: Normalized) -> Normalized {
        match &self.lens {
            LensModel::Pinhole => n,
            LensModel::BrownConrady(bc) => bc.distort(n),
            LensModel::KannalaBrandt(kb) => kb.distort(n),
        }
    }

    /// Projects a point of the camera frame to a pixel, whether inside the image or not.
    /// Rejects points behind the camera and beyond the distortion's turning point.
    #[inline]
    pub fn project_unbounded(&self, p: [f64; 3]) -> Result<Pixel, ProjectionReject> {
        if !(p[2] > MIN_DEPTH_M) {
            return Err(ProjectionReject::Behind);
        }
        let n = Normalized { x: p[0] / p[2], y: p[1] / p[2] };
        let radius = match &self.lens {
            LensModel::KannalaBrandt(_) => (n.x * n.x + n.y * n.y).sqrt().atan(),
            _ => (n.x * n.x + n.y * n.y).sqrt(),
        };
        if radius > self.max_radius {
            return Err(ProjectionReject::BeyondTurningPoint);
        }
        let d = self.distort(n);
        let i = &self.intrinsics;
        Ok(Pixel { u: i.fx * d.x + i.cx, v: i.fy * d.y + i.cy })
    }

    /// Jacobian ∂(distorted)/∂(normalised) of the lens model, row-major.
    #[inline]
    pub fn distort_jacobian(&self, n: Normalized) -> [[f64; 2]; 2] {
        match &self.lens {
            LensModel::Pinhole => [[1.0, 0.0], [0.0, 1.0]],
            LensModel::BrownConrady(bc) => bc.distort_jacobian(n),
            LensModel::KannalaBrandt(kb) => kb.distort_jacobian(n),
        }
    }

    /// [`Self::project_unbounded`] with the analytic Jacobian ∂(u, v)/∂X_C (2×3, row-major).
    pub fn project_with_jacobian(&self, p: [f64; 3]) -> Result<(Pixel, [[f64; 3]; 2]), ProjectionReject> {
        let px = self.project_unbounded(p)?;
        let (x, y, z) = (p[0], p[1], p[2]);
        let n = Normalized { x: x / z, y: y / z };
        // ∂n/∂X = [[1/z, 0, −x/z²], [0, 1/z, −y/z²]]
        let dn = [[1.0 / z, 0.0, -x / (z * z)], [0.0, 1.0 / z, -y / (z * z)]];
        let jd = self.distort_jacobian(n);
        let f = [self.intrinsics.fx, self.intrinsics.fy];
        let mut j = [[0.0; 3]; 2];
        for r in 0..2 {
            for c in 0..3 {
                j[r][c] = f[r] * (jd[r][0] * dn[0][c] + jd[r][1] * dn[1][c]);
            }
        }
        Ok((px, j))
    }

    /// True when the pixel lies inside the image: −0.5 ≤ u < width − 0.5, same for v.
    #[inline]
    pub fn contains(&self, px: Pixel) -> bool {
        let i = &self.intrinsics;
        px.u >= -0.5 && px.u < i.width as f64 - 0.5 && px.v >= -0.5 && px.v < i.height as f64 - 0.5
    }

    /// Projects a point of the camera frame to a pixel inside the image.
    #[inline]
    pub fn project(&self, p: [f64; 3]) -> Result<Pixel, ProjectionReject> {
        let px = self.project_unbounded(p)?;
        if self.contains(px) {
            Ok(px)
        } else {
            Err(ProjectionReject::OutOfImage)
        }
    }

    /// Inverse model: pixel → normalised undistorted coordinates, iterated to
    /// [`UNDISTORT_TOLERANCE`]; reports non-convergence.
    pub fn undistort(&self, px: Pixel) -> Result<Normalized, NotConverged> {
        let i = &self.intrinsics;
        let d = Normalized { x: (px.u - i.cx) / i.fx, y: (px.v - i.cy) / i.fy };
        match &self.lens {
            LensModel::Pinhole => Ok(d),
            LensModel::BrownConrady(bc) => bc.undistort(d, self.max_radius),
            LensModel::KannalaBrandt(kb) => kb.undistort(d, self.max_radius),
        }
    }

    /// The unit ray direction (camera frame) through a pixel.
    pub fn ray(&self, px: Pixel) -> Result<[f64; 3], NotConverged> {
        let n = self.undistort(px)?;
        let norm = (n.x * n.x + n.y * n.y + 1.0).sqrt();
        Ok([n.x / norm, n.y / norm, 1.0 / norm])
    }
}

/// Rectification map: for every pixel of the undistorted (pinhole, same intrinsics) image,
/// the pixel of this camera's image it shows, or `None` beyond the distortion's validity.
/// Row-major, `width·height` entries; sample the source bilinearly (see `sampling::remap`).
pub fn rectification_map(camera: &Camera) -> Vec<Option<Pixel>> {
    let i = camera.intrinsics;
    (0..i.height as usize * i.width as usize)
        .map(|k| {
            let (u, v) = ((k % i.width as usize) as f64, (k / i.width as usize) as f64);
            let n = [(u - i.cx) / i.fx, (v - i.cy) / i.fy, 1.0];
            camera.project_unbounded(n).ok().filter(|p| camera.contains(*p))
        })
        .collect()
}

/// First turning point of `g(r) = r·f(r)` on (0, r_hi]: the smallest r with g'(r) = 0,
/// found by scanning and bisection; `r_hi` when g is monotone there.
pub(crate) fn first_turning_point(dg: impl Fn(f64) -> f64, r_hi: f64) -> f64 {
    const STEPS: usize = 20_000;
    let mut prev = 0.0;
    for s in 1..=STEPS {
        let r = r_hi * s as f64 / STEPS as f64;
        if !(dg(r) > 0.0) {
            let (mut lo, mut hi) = (prev, r);
            for _ in 0..80 {
                let mid = 0.5 * (lo + hi);
                if dg(mid) > 0.0 {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            return lo;
        }
        prev = r;
    }
    f64::INFINITY
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bc_camera() -> Camera {
        Camera::new(
            Intrinsics { width: 464, height: 348, fx: 484.5, fy: 485.3, cx: 230.8, cy: 173.1 },
            LensModel::BrownConrady(BrownConrady::from_slice(&[-0.21, 0.11, 0.0011, 0.0008, -0.02]).unwrap()),
        )
        .unwrap()
    }

    #[test]
    fn name_and_coefficients_read_back_as_the_model() {
        for m in [
            LensModel::Pinhole,
            LensModel::BrownConrady(BrownConrady::from_slice(&[-0.21, 0.11, 0.0011, 0.0008, -0.02, 0.01, -0.003, 0.002]).unwrap()),
            LensModel::KannalaBrandt(KannalaBrandt { k: [0.1, -0.02, 0.003, -0.0004] }),
        ] {
            assert_eq!(LensModel::from_name(m.name(), &m.coefficients()), Ok(m));
        }
    }

    #[test]
    fn pixel_convention_edges() {
        let cam = Camera::new(Intrinsics { width: 4, height: 3, fx: 1.0, fy: 1.0, cx: 1.5, cy: 1.0 }, LensModel::Pinhole).unwrap();
        assert!(cam.contains(Pixel { u: -0.5, v: -0.5 }));
        assert!(!cam.contains(Pixel { u: 3.5, v: 0.0 }));
        assert!(cam.contains(Pixel { u: 3.4999, v: 2.4999 }));
        assert!(!cam.contains(Pixel { u: 0.0, v: 2.5 }));
        assert_eq!(cam.project([0.0, 0.0, 0.04]), Err(ProjectionReject::Behind));
    }

    #[test]
    fn undistort_inverts_project() {
        let cam = bc_camera();
        for iu in 0..20 {
            for iv in 0..15 {
                let px = Pixel { u: iu as f64 * 24.0, v: iv as f64 * 24.0 };
                let n = cam.undistort(px).unwrap();
                let back = cam.project_unbounded([n.x, n.y, 1.0]).unwrap();
                assert!((back.u - px.u).abs() < 1e-9 && (back.v - px.v).abs() < 1e-9, "{px:?} → {back:?}");
            }
        }
    }

    #[test]
    fn folded_points_are_rejected() {
        let cam = bc_camera();
        let r = cam.max_radius();
        assert!(r.is_finite() && r > 0.5, "turning point {r}");
        assert_eq!(cam.project_unbounded([r * 1.01, 0.0, 1.0]), Err(ProjectionReject::BeyondTurningPoint));
        assert!(cam.project_unbounded([r * 0.99, 0.0, 1.0]).is_ok());
    }
}

#[cfg(test)]
mod properties {
    use super::*;
    use proptest::prelude::*;

    fn camera_strategy() -> impl Strategy<Value = Camera> {
        (200.0..3000.0f64, 0.95..1.05f64, prop::array::uniform8(-0.3..0.3f64), prop::array::uniform4(-0.05..0.05f64), 0..3usize).prop_map(
            |(fx, aspect, k, kb, which)| {
                let intr = Intrinsics { width: 1280, height: 960, fx, fy: fx * aspect, cx: 639.5 + k[7] * 10.0, cy: 479.5 - k[6] * 10.0 };
                let lens = match which {
                    0 => LensModel::Pinhole,
                    1 => LensModel::BrownConrady(
                        BrownConrady::from_slice(&[k[0], k[1] * 0.3, k[2] * 0.01, k[3] * 0.01, k[4] * 0.1, k[5] * 0.1, 0.0, 0.0]).unwrap(),
                    ),
                    _ => LensModel::KannalaBrandt(KannalaBrandt::from_slice(&kb).unwrap()),
                };
                Camera::new(intr, lens).unwrap()
            },
        )
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(512))]

        /// pixel → ray → pixel returns the pixel (≤ 1e-9 px) wherever the inverse converges
        /// inside the monotone part of the distortion.
        #[test]
        fn unproject_project_round_trip(cam in camera_strategy(), u in 0.0..1280.0f64, v in 0.0..960.0f64) {
            let px = Pixel { u, v };
            if let Ok(n) = cam.undistort(px) {
                let back = cam.project_unbounded([n.x, n.y, 1.0]);
                prop_assert!(back.is_ok(), "ray {n:?} rejected: {back:?}");
                let back = back.unwrap();
                prop_assert!((back.u - u).abs() <= 1e-9 && (back.v - v).abs() <= 1e-9, "{px:?} -> {back:?}");
            }
        }

        /// The analytic Jacobian matches central finite differences.
        #[test]
        fn jacobian_matches_finite_differences(cam in camera_strategy(), x in -0.8..0.8f64, y in -0.6..0.6f64, z in 0.5..20.0f64) {
            let p = [x * z, y * z, z];
            let Ok((_, j)) = cam.project_with_jacobian(p) else { return Ok(()) };
            for c in 0..3 {
                let h = 1e-6 * z;
                let (mut a, mut b) = (p, p);
                a[c] += h;
                b[c] -= h;
                let (Ok(pa), Ok(pb)) = (cam.project_unbounded(a), cam.project_unbounded(b)) else { continue };
                let num = [(pa.u - pb.u) / (2.0 * h), (pa.v - pb.v) / (2.0 * h)];
                for r in 0..2 {
                    let scale = j[r][c].abs().max(1.0);
                    prop_assert!((num[r] - j[r][c]).abs() / scale < 1e-5, "d{r}/d{c}: {} vs {}", j[r][c], num[r]);
                }
            }
        }
    }
}
