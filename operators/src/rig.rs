//! Rig kinematics of the two-axis head (DESIGN §3, seed 000 Eq. 1 written with axis points):
//! `P_W = R_yaw(φ)·(R_pitch(θ)·(P − o_p) + o_p − o_y) + o_y`; pitch is the inner axis.
//!
//! ```
//! use thermoflow_operators::rig::RigAxes;
//! let rig = RigAxes::new([0.0, 0.0, 1.0], [0.0, 0.0, -0.12], [1.0, 0.0, 0.0], [0.0, 0.0, -0.05]).unwrap();
//! let w = rig.world_from_lidar(0.0, 0.0);
//! assert_eq!(w.apply([1.0, 2.0, 3.0]), [1.0, 2.0, 3.0]);
//! ```
use crate::frames::{Lidar, Transform, World};
use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};

/// The head's two rotation axes, in the LiDAR frame at the reference pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigAxes {
    yaw_axis: Unit<Vector3<f64>>,
    yaw_point: Point3<f64>,
    pitch_axis: Unit<Vector3<f64>>,
    pitch_point: Point3<f64>,
}

impl RigAxes {
    /// The axes as written in calibration.toml's `[rig]`: yaw axis (unit), a point on it,
    /// pitch axis (unit), a point on it; LiDAR frame at the reference pose, metres.
    pub fn to_arrays(&self) -> [[f64; 3]; 4] {
        let a = |v: &Vector3<f64>| [v.x, v.y, v.z];
        [a(&self.yaw_axis), a(&self.yaw_point.coords), a(&self.pitch_axis), a(&self.pitch_point.coords)]
    }

    /// Axis directions are normalised; `None` for a zero-length or non-finite axis.
    pub fn new(yaw_axis: [f64; 3], yaw_point_m: [f64; 3], pitch_axis: [f64; 3], pitch_point_m: [f64; 3]) -> Option<Self> {
        let all = yaw_axis.iter().chain(&yaw_point_m).chain(&pitch_axis).chain(&pitch_point_m);
        if !all.into_iter().all(|v| v.is_finite()) {
            return None;
        }
        let ya = Vector3::from(yaw_axis);
        let pa = Vector3::from(pitch_axis);
        if ya.norm() < 1e-9 || pa.norm() < 1e-9 {
            return None;
        }
        Some(Self {
            yaw_axis: Unit::new_normalize(ya),
            yaw_point: Point3::from(yaw_point_m),
            pitch_axis: Unit::new_normalize(pa),
            pitch_point: Point3::from(pitch_point_m),
        })
    }

    /// The transform of a scan captured at (yaw, pitch), angles in radians.
    pub fn world_from_lidar(&self, yaw_rad: f64, pitch_rad: f64) -> Transform<World, Lidar> {
        let about = |axis: &Unit<Vector3<f64>>, point: &Point3<f64>, angle: f64| {
            let rot = UnitQuaternion::from_axis_angle(axis, angle);
            // x ↦ R(x − o) + o = R x + (o − R o)
            let t = point.coords - rot * point.coords;
            Isometry3::from_parts(Translation3::from(t), rot)
        };
        let pitch = about(&self.pitch_axis, &self.pitch_point, pitch_rad);
        let yaw = about(&self.yaw_axis, &self.yaw_point, yaw_rad);
        Transform::from_isometry(yaw * pitch)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: [f64; 3], b: [f64; 3]) -> bool {
        (0..3).all(|k| (a[k] - b[k]).abs() < 1e-12)
    }

    #[test]
    fn matches_equation_one() {
        let rig = RigAxes::new([0.0, 0.0, 1.0], [0.01, -0.02, -0.12], [1.0, 0.0, 0.0], [0.0, 0.003, -0.05]).unwrap();
        let (phi, theta) = (0.7_f64, -0.4_f64);
        let p = Vector3::new(0.3, -1.2, 2.0);
        let op = Vector3::new(0.0, 0.003, -0.05);
        let oy = Vector3::new(0.01, -0.02, -0.12);
        let rp = nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), theta);
        let ry = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), phi);
        let expect = ry * (rp * (p - op) + op - oy) + oy;
        let got = rig.world_from_lidar(phi, theta).apply([p.x, p.y, p.z]);
        assert!(close(got, [expect.x, expect.y, expect.z]));
    }

    #[test]
    fn pitch_tilts_boresight_right_handed() {
        // +90° about +x turns +z into −y.
        let rig = RigAxes::new([0.0, 0.0, 1.0], [0.0; 3], [1.0, 0.0, 0.0], [0.0; 3]).unwrap();
        let d = rig.world_from_lidar(0.0, std::f64::consts::FRAC_PI_2).apply_vector([0.0, 0.0, 1.0]);
        assert!(close(d, [0.0, -1.0, 0.0]));
    }

    #[test]
    fn rejects_degenerate_axis() {
        assert!(RigAxes::new([0.0; 3], [0.0; 3], [1.0, 0.0, 0.0], [0.0; 3]).is_none());
    }
}
