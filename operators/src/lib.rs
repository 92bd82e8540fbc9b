//! Pure kernels of thermoflow: camera models, rig kinematics, visibility,
//! sampling and radiometry. Nothing here touches the file system or timely.
//!
//! Frames (DESIGN §3):
//!
//! ```text
//!   Lidar ──world_from_lidar (rig kinematics, per scan)──► World ──room_from_world (station)──► Room
//!     │
//!     └──camera_from_lidar (extrinsics: X_C = R·X_L + t)──► RgbCam / TirCam   (OpenCV: x right, y down, z forward)
//! ```
#![warn(missing_docs)]

pub mod borrowed;
pub mod camera;
mod cells;
pub mod chessboard;
pub mod clustering;
pub mod elements;
pub mod frames;
pub mod fusion;
pub mod incremental;
pub mod intrinsics;
pub mod metrics;
pub mod planning;
pub mod pnp;
pub mod radiometry;
pub mod registration;
pub mod rig;
pub mod rng;
pub mod sampling;
pub mod selection;
pub mod station;
pub mod targets;
pub mod triangulation;
pub mod visibility;

/// ⌊x⌋ as an integer, exactly `x.floor() as i64` (saturating; NaN → 0) without the call to
/// libm's `floor` that the baseline x86-64 target makes (it showed in the selection's and the
/// clustering's profiles: three per point).
#[inline]
pub fn floor_i64(x: f64) -> i64 {
    let t = x as i64;
    if (t as f64) > x {
        t.saturating_sub(1)
    } else {
        t
    }
}

/// ⌊x⌋, exactly `x.floor()` (signs of zero, NaN and infinities included), without libm's call
/// (five per point and camera in the occlusion test).
#[inline]
pub fn floor_f64(x: f64) -> f64 {
    // From 2⁵² on every f64 is a whole number.
    if x.abs() < 4_503_599_627_370_496.0 && x != 0.0 {
        floor_i64(x) as f64
    } else {
        x
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn floor_i64_is_floor() {
        let mut v = vec![0.0, -0.0, 0.5, -0.5, 1.0, -1.0, 2.9999999999999996, -2.0000000000000004, 1e18, -1e18, 9.3e18, -9.3e18];
        v.extend([1e300, -1e300, f64::INFINITY, f64::NEG_INFINITY, f64::NAN, f64::MIN_POSITIVE, -f64::MIN_POSITIVE, 4503599627370497.0]);
        let mut rng = crate::rng::XorShift::new(0x2545_f491_4f6c_dd1d);
        v.extend((0..100_000).map(|_| (rng.unit() - 0.5) * 1e3));
        for x in v {
            assert_eq!(super::floor_i64(x), x.floor() as i64, "{x}");
            assert_eq!(super::floor_f64(x).to_bits(), x.floor().to_bits(), "{x}");
        }
    }
}
