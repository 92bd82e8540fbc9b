//! Occlusion-aware projection (DESIGN §3: visible = inside and not occluded).
//!
//! A depth buffer is splatted from the scan's own points, each with a disc whose radius
//! follows the LiDAR's angular point spacing at that point, so a sparse surface still
//! hides what lies behind it. A point is occluded when the buffer at its pixel holds a
//! surface nearer than its own depth minus a tolerance that grows with range.
//!
//! ```
//! use thermoflow_operators::camera::{Camera, Intrinsics, LensModel};
//! use thermoflow_operators::visibility::{project_visible, Visibility, VisibilityParams};
//! let cam = Camera::new(Intrinsics { width: 64, height: 48, fx: 50.0, fy: 50.0, cx: 31.5, cy: 23.5 }, LensModel::Pinhole).unwrap();
//! // A wall at 2 m and one point behind it at 4 m on the optical axis.
//! let mut pts: Vec<[f64; 3]> = (-20..=20).flat_map(|i| (-20..=20).map(move |j| [i as f64 * 0.05, j as f64 * 0.05, 2.0])).collect();
//! pts.push([0.0, 0.0, 4.0]);
//! let identity = ([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], [0.0; 3]);
//! let out = project_visible(&cam, identity, &pts, 0.025, &VisibilityParams::default());
//! assert_eq!(out.last().unwrap().visibility, Visibility::Occluded);
//! assert_eq!(out[20 * 41 + 20].visibility, Visibility::Visible); // the wall point on the axis
//! ```
use crate::camera::{Camera, Pixel, ProjectionReject};
use crate::frames::apply_parts;
use rayon::prelude::*;

/// Per-point outcome of a visibility-checked projection.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Visibility {
    /// Inside the image and not occluded.
    Visible,
    /// z_C ≤ the minimum depth.
    Behind,
    /// Beyond the distortion's turning point (would fold back into the image).
    BeyondTurningPoint,
    /// Projects outside the image.
    OutOfImage,
    /// Inside, but a nearer surface covers its pixel.
    Occluded,
}

impl Visibility {
    /// True when the point has a pixel inside the image (visible or occluded).
    pub fn inside(self) -> bool {
        matches!(self, Visibility::Visible | Visibility::Occluded)
    }
}

/// Parameters of the occlusion test.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VisibilityParams {
    /// Splat radius as a multiple of the local point spacing (projected).
    pub splat_scale: f64,
    /// Largest splat radius, pixels of the depth buffer.
    pub max_splat_px: f64,
    /// Depth tolerance: constant part, metres.
    pub abs_tolerance_m: f64,
    /// Depth tolerance: share of the point's depth.
    pub rel_tolerance: f64,
    /// Depth tolerance: multiple of the local point spacing (surfaces seen at a slant).
    pub spacing_tolerance: f64,
}

/// Default splat radius, in point spacings.
pub const DEFAULT_SPLAT_SCALE: f64 = 0.8;
/// Default largest splat radius in depth-buffer pixels.
pub const DEFAULT_MAX_SPLAT_PX: f64 = 6.0;
/// Default constant depth tolerance (m).
pub const DEFAULT_ABS_TOLERANCE_M: f64 = 0.03;
/// Default relative depth tolerance.
pub const DEFAULT_REL_TOLERANCE: f64 = 0.01;
/// Default spacing multiple in the depth tolerance.
pub const DEFAULT_SPACING_TOLERANCE: f64 = 2.0;

impl Default for VisibilityParams {
    fn default() -> Self {
        Self {
            splat_scale: DEFAULT_SPLAT_SCALE,
            max_splat_px: DEFAULT_MAX_SPLAT_PX,
            abs_tolerance_m: DEFAULT_ABS_TOLERANCE_M,
            rel_tolerance: DEFAULT_REL_TOLERANCE,
            spacing_tolerance: DEFAULT_SPACING_TOLERANCE,
        }
    }
}

/// One point's projection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projected {
    /// Pixel when inside the image.
    pub pixel: Option<Pixel>,
    /// Outcome.
    pub visibility: Visibility,
    /// The point in the camera frame.
    pub point_in_camera: [f64; 3],
}

/// Mean angular spacing (radians) of points seen from the origin of their frame, from the
/// solid angle the directions cover (occupied cells of a polar grid) and the point count.
pub fn angular_spacing(points: &[[f64; 3]]) -> f64 {
    let n = points.len();
    if n < 2 {
        return 0.01;
    }
    let dirs: Vec<(f64, f64)> = points
        .iter()
        .filter_map(|p| {
            let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            (r > 1e-9).then(|| ((p[2] / r).clamp(-1.0, 1.0).acos(), p[1].atan2(p[0])))
        })
        .collect();
    let mut cell = 1.0_f64.to_radians();
    loop {
        let rows = (std::f64::consts::PI / cell).ceil() as usize;
        let cols = (2.0 * std::f64::consts::PI / cell).ceil() as usize;
        let mut occupied = vec![false; rows * cols];
        for &(theta, phi) in &dirs {
            let r = ((theta / cell) as usize).min(rows - 1);
            let c = (((phi + std::f64::consts::PI) / cell) as usize).min(cols - 1);
            occupied[r * cols + c] = true;
        }
        let count = occupied.iter().filter(|o| **o).count().max(1);
        if (dirs.len() as f64 / count as f64) >= 8.0 || cell > 0.5 {
            let mut omega = 0.0;
            for r in 0..rows {
                let (t0, t1) = (r as f64 * cell, ((r + 1) as f64 * cell).min(std::f64::consts::PI));
                let cell_omega = cell * (t0.cos() - t1.cos());
                omega += cell_omega * occupied[r * cols..(r + 1) * cols].iter().filter(|o| **o).count() as f64;
            }
            return (omega / dirs.len().max(1) as f64).sqrt();
        }
        cell *= 2.0;
    }
}

/// Projects `points_in_lidar` into `camera` (`X_C = R·X_L + t`) and tests occlusion against a
/// depth buffer splatted from the same points. `angular_spacing_rad` is the LiDAR's point
/// spacing (see [`angular_spacing`]); the LiDAR origin is the frame origin.
pub fn project_visible(
    camera: &Camera,
    camera_from_lidar: ([[f64; 3]; 3], [f64; 3]),
    points_in_lidar: &[[f64; 3]],
    angular_spacing_rad: f64,
    params: &VisibilityParams,
) -> Vec<Projected> {
    let (rot, trans) = camera_from_lidar;
    let fx = camera.intrinsics.fx;
    // Stage 1: project every point, unbounded, with its local spacing.
    let stage: Vec<(Result<Pixel, ProjectionReject>, [f64; 3], f64)> = points_in_lidar
        .par_iter()
        .map(|p| {
            let pc = apply_parts(&rot, &trans, *p);
            let range = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            (camera.project_unbounded(pc), pc, range * angular_spacing_rad)
        })
        .collect();
    // Depth-buffer resolution: coarse enough that a typical splat is ~1.5 px.
    let mut radii: Vec<f64> = stage
        .iter()
        .filter_map(|(px, pc, s)| px.ok().filter(|p| camera.contains(*p)).map(|_| params.splat_scale * fx * s / pc[2]))
        .collect();
    let scale = if radii.is_empty() {
        1.0
    } else {
        let mid = radii.len() / 2;
        let (_, m, _) = radii.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
        (*m / 1.5).floor().max(1.0)
    };
    let bw = ((camera.intrinsics.width as f64) / scale).ceil() as i64;
    let bh = ((camera.intrinsics.height as f64) / scale).ceil() as i64;
    let mut depth = vec![f32::INFINITY; (bw * bh) as usize];
    let to_buf = |px: Pixel| ((px.u + 0.5) / scale, (px.v + 0.5) / scale);
    for (px, pc, s) in &stage {
        let Ok(px) = px else { continue };
        let (bu, bv) = to_buf(*px);
        let r = (params.splat_scale * fx * s / pc[2] / scale).clamp(0.5, params.max_splat_px);
        let (u0, u1) = ((bu - r).floor() as i64, (bu + r).floor() as i64);
        let (v0, v1) = ((bv - r).floor() as i64, (bv + r).floor() as i64);
        if u1 < 0 || v1 < 0 || u0 >= bw || v0 >= bh {
            continue;
        }
        let z = pc[2] as f32;
        let r2 = r * r;
        for y in v0.max(0)..=v1.min(bh - 1) {
            let dy = y as f64 + 0.5 - bv;
            for x in u0.max(0)..=u1.min(bw - 1) {
                let dx = x as f64 + 0.5 - bu;
                if dx * dx + dy * dy <= r2 {
                    let cell = &mut depth[(y * bw + x) as usize];
                    if z < *cell {
                        *cell = z;
                    }
                }
            }
        }
    }
    stage
        .par_iter()
        .map(|(px, pc, s)| {
            let (pixel, visibility) = match px {
                Err(ProjectionReject::Behind) => (None, Visibility::Behind),
                Err(ProjectionReject::BeyondTurningPoint) => (None, Visibility::BeyondTurningPoint),
                Err(ProjectionReject::OutOfImage) => (None, Visibility::OutOfImage),
                Ok(p) if !camera.contains(*p) => (None, Visibility::OutOfImage),
                Ok(p) => {
                    let (bu, bv) = to_buf(*p);
                    let (x, y) = ((bu.floor() as i64).clamp(0, bw - 1), (bv.floor() as i64).clamp(0, bh - 1));
                    let nearest = depth[(y * bw + x) as usize] as f64;
                    let tol = params.abs_tolerance_m + params.rel_tolerance * pc[2] + params.spacing_tolerance * s;
                    let vis = if pc[2] <= nearest + tol { Visibility::Visible } else { Visibility::Occluded };
                    (Some(*p), vis)
                }
            };
            Projected { pixel, visibility, point_in_camera: *pc }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spacing_of_a_regular_grid() {
        // 0.5° grid over a 40°×40° patch around +z: spacing ≈ 0.5° (poles distort little here).
        let step = 0.5_f64.to_radians();
        let mut pts = Vec::new();
        for i in -40..40 {
            for j in -40..40 {
                let (a, b) = (i as f64 * step, j as f64 * step);
                pts.push([a.tan(), b.tan(), 1.0]);
            }
        }
        let s = angular_spacing(&pts);
        assert!((s / step - 1.0).abs() < 0.15, "spacing {} vs {}", s.to_degrees(), step.to_degrees());
    }
}
