//! Frame-tagged rigid transforms: `Transform<Dst, Src>` maps points of frame
//! `Src` into frame `Dst`, and composes only when the middle frames match.
//!
//! ```
//! use thermoflow_operators::frames::{Transform, Lidar, World, Room};
//! let world_from_lidar = Transform::<World, Lidar>::from_translation([0.0, 0.0, 1.0]);
//! let room_from_world = Transform::<Room, World>::identity();
//! let room_from_lidar = room_from_world * world_from_lidar;
//! let p = room_from_lidar.apply([1.0, 0.0, 0.0]);
//! assert_eq!(p, [1.0, 0.0, 1.0]);
//! ```
use nalgebra::{Isometry3, Matrix3, Matrix4, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use std::fmt;
use std::marker::PhantomData;

/// The frame a scan's LiDAR reports its points in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Lidar;
/// A station's world frame: the LiDAR frame at the reference pose (yaw = pitch = 0).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct World;
/// The room frame: the world frame mapped by the room's optional station transform.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Room;
/// A camera frame (OpenCV: x right, y down, z along the optical axis).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Camera;

/// A rigid transform `Dst ← Src`.
pub struct Transform<Dst, Src> {
    iso: Isometry3<f64>,
    _frames: PhantomData<(Dst, Src)>,
}

impl<Dst, Src> Clone for Transform<Dst, Src> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<Dst, Src> Copy for Transform<Dst, Src> {}
impl<Dst, Src> fmt::Debug for Transform<Dst, Src> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Transform({:?})", self.iso)
    }
}

/// Tolerance on ‖RᵀR − I‖ (max abs entry) and |det R − 1| for a rotation read from a file.
pub const ROTATION_TOLERANCE: f64 = 1e-6;

impl<Dst, Src> Transform<Dst, Src> {
    /// The identity (only meaningful when the frames coincide numerically).
    pub fn identity() -> Self {
        Self::from_isometry(Isometry3::identity())
    }
    /// Wraps an isometry.
    pub fn from_isometry(iso: Isometry3<f64>) -> Self {
        Self { iso, _frames: PhantomData }
    }
    /// A pure translation.
    pub fn from_translation(t: [f64; 3]) -> Self {
        Self::from_isometry(Isometry3::from_parts(Translation3::new(t[0], t[1], t[2]), UnitQuaternion::identity()))
    }
    /// From a rotation matrix and translation (`X_dst = R·X_src + t`); `None` unless `R` is a
    /// proper rotation within [`ROTATION_TOLERANCE`].
    pub fn from_rotation_translation(r: [[f64; 3]; 3], t: [f64; 3]) -> Option<Self> {
        let m = Matrix3::from_fn(|i, j| r[i][j]);
        if !m.iter().all(|v| v.is_finite()) || !t.iter().all(|v| v.is_finite()) {
            return None;
        }
        let err = (m.transpose() * m - Matrix3::identity()).abs().max();
        if err > ROTATION_TOLERANCE || (m.determinant() - 1.0).abs() > ROTATION_TOLERANCE {
            return None;
        }
        let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
        Some(Self::from_isometry(Isometry3::from_parts(Translation3::new(t[0], t[1], t[2]), rot)))
    }
    /// The underlying isometry.
    pub fn isometry(&self) -> &Isometry3<f64> {
        &self.iso
    }
    /// Maps a point of `Src` into `Dst`.
    #[inline]
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let q = self.iso.transform_point(&Point3::new(p[0], p[1], p[2]));
        [q.x, q.y, q.z]
    }
    /// Maps a direction (no translation).
    pub fn apply_vector(&self, v: [f64; 3]) -> [f64; 3] {
        let q = self.iso.transform_vector(&Vector3::new(v[0], v[1], v[2]));
        [q.x, q.y, q.z]
    }
    /// The inverse transform `Src ← Dst`.
    pub fn inverse(&self) -> Transform<Src, Dst> {
        Transform::from_isometry(self.iso.inverse())
    }
    /// Homogeneous 4×4 matrix, row-major.
    pub fn to_row_major(&self) -> [f64; 16] {
        let m: Matrix4<f64> = self.iso.to_homogeneous();
        let mut out = [0.0; 16];
        for i in 0..4 {
            for j in 0..4 {
                out[i * 4 + j] = m[(i, j)];
            }
        }
        out
    }
    /// Rotation as a row-major 3×3 matrix and translation, for hot loops.
    pub fn matrix_parts(&self) -> ([[f64; 3]; 3], [f64; 3]) {
        let r = self.iso.rotation.to_rotation_matrix();
        let m = r.matrix();
        let t = self.iso.translation.vector;
        ([[m[(0, 0)], m[(0, 1)], m[(0, 2)]], [m[(1, 0)], m[(1, 1)], m[(1, 2)]], [m[(2, 0)], m[(2, 1)], m[(2, 2)]]], [t.x, t.y, t.z])
    }
}

impl<A, B, C> std::ops::Mul<Transform<B, C>> for Transform<A, B> {
    type Output = Transform<A, C>;
    fn mul(self, rhs: Transform<B, C>) -> Transform<A, C> {
        Transform::from_isometry(self.iso * rhs.iso)
    }
}

/// Applies a row-major rotation and translation: `R·p + t`.
#[inline]
pub fn apply_parts(r: &[[f64; 3]; 3], t: &[f64; 3], p: [f64; 3]) -> [f64; 3] {
    [
        r[0][0] * p[0] + r[0][1] * p[1] + r[0][2] * p[2] + t[0],
        r[1][0] * p[0] + r[1][1] * p[1] + r[1][2] * p[2] + t[1],
        r[2][0] * p[0] + r[2][1] * p[1] + r[2][2] * p[2] + t[2],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_non_orthonormal() {
        assert!(
            Transform::<World, Lidar>::from_rotation_translation([[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], [0.0; 3]).is_none()
        );
        // A reflection has orthonormal columns but det = -1.
        assert!(
            Transform::<World, Lidar>::from_rotation_translation([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], [0.0; 3]).is_none()
        );
        assert!(Transform::<World, Lidar>::from_rotation_translation(
            [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            [f64::NAN, 0.0, 0.0]
        )
        .is_none());
    }

    #[test]
    fn inverse_round_trips() {
        let r = Rotation3::from_euler_angles(0.3, -0.2, 1.1);
        let m = r.matrix();
        let rr = [[m[(0, 0)], m[(0, 1)], m[(0, 2)]], [m[(1, 0)], m[(1, 1)], m[(1, 2)]], [m[(2, 0)], m[(2, 1)], m[(2, 2)]]];
        let a = Transform::<Camera, Lidar>::from_rotation_translation(rr, [0.1, -0.2, 0.3]).unwrap();
        let p = [1.0, 2.0, 3.0];
        let q = a.inverse().apply(a.apply(p));
        for k in 0..3 {
            assert!((p[k] - q[k]).abs() < 1e-12);
        }
        let (r2, t2) = a.matrix_parts();
        let q2 = apply_parts(&r2, &t2, p);
        let q1 = a.apply(p);
        for k in 0..3 {
            assert!((q1[k] - q2[k]).abs() < 1e-12);
        }
    }
}
