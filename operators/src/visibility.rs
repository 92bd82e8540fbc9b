//! Occlusion-aware projection (DESIGN §3: visible = inside and not occluded).
//!
//! A depth buffer is splatted from the scan's own points, each with a disc whose radius
//! follows the LiDAR's angular point spacing at that point, so a sparse surface still
//! hides what lies behind it. A point is occluded when the buffer at its pixel holds a
//! surface nearer than its own depth minus a tolerance that grows with range.
//!
//! ```
//! use thermoflow_operators::camera::{Camera, Intrinsics, LensModel};
//! use thermoflow_operators::visibility::{project_visible, scan_mesh, Visibility, VisibilityParams};
//! let cam = Camera::new(Intrinsics { width: 64, height: 48, fx: 50.0, fy: 50.0, cx: 31.5, cy: 23.5 }, LensModel::Pinhole).unwrap();
//! // A wall at 2 m and one point behind it at 4 m on the optical axis.
//! let mut pts: Vec<[f64; 3]> = (-20..=20).flat_map(|i| (-20..=20).map(move |j| [i as f64 * 0.05, j as f64 * 0.05, 2.0])).collect();
//! pts.push([0.0, 0.0, 4.0]);
//! let identity = ([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], [0.0; 3]);
//! let mesh = scan_mesh(&pts, 0.025, 8.0);
//! let out = project_visible(&cam, identity, &pts, 0.025, Some(&mesh), &[], &VisibilityParams::default());
//! assert_eq!(out.last().unwrap().visibility, Visibility::Occluded);
//! assert_eq!(out[20 * 41 + 20].visibility, Visibility::Visible); // the wall point on the axis
//! ```
use crate::camera::{Camera, Pixel, ProjectionReject};
use crate::frames::{apply_parts, Camera as CameraFrame, Lidar, Transform};
use crate::triangulation::triangulate;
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

/// What the occluding surface is built from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub enum Occluders {
    /// A triangle mesh of the scan in the LiDAR's angular domain (Delaunay), with triangles
    /// across depth discontinuities removed, rasterised with interpolated depth: exact on
    /// slanted surfaces, silhouettes at the last sample.
    #[default]
    Mesh,
    /// Discs around each point, radius following the local point spacing.
    Splat,
}

/// Parameters of the occlusion test.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct VisibilityParams {
    /// Test occlusion at all (false: every point inside the image is visible).
    pub occlusion: bool,
    /// The occluding surface model.
    pub occluders: Occluders,
    /// Splat radius as a multiple of the local point spacing (projected); splat model.
    pub splat_scale: f64,
    /// Largest splat radius, pixels of the depth buffer; splat model.
    pub max_splat_px: f64,
    /// Depth tolerance: constant part, metres.
    pub abs_tolerance_m: f64,
    /// Depth tolerance: share of the point's depth.
    pub rel_tolerance: f64,
    /// Depth tolerance: multiple of the local point spacing (splat model: slanted surfaces).
    pub spacing_tolerance: f64,
    /// Depth tolerance: multiple of the surface's depth change per depth-buffer pixel (mesh).
    pub gradient_tolerance: f64,
    /// Mesh edges longer than this many local point spacings are depth discontinuities.
    pub max_edge_spacings: f64,
    /// Mesh: silhouette points are extended by discs of this many point spacings.
    pub silhouette_spacings: f64,
    /// Mesh: the scan's skirts ([`ScanMesh::skirts`]) occlude too: grazing surfaces
    /// stay opaque and a camera ray that passes behind a foreground silhouette is stopped.
    pub skirts: bool,
    /// Mesh: a point whose surface faces away from the camera (the camera lies behind the
    /// plane of its normal by more than this sine of the angle) is hidden by its own solid;
    /// `None` turns the test off.
    pub backface_sin: Option<f64>,
    /// Mesh: depth tolerance, multiple of the point's own surface depth change per
    /// depth-buffer pixel as the camera sees it (from its normal): a surface the camera sees
    /// at a grazing angle changes depth fast across a pixel, and LiDAR noise folds it.
    pub normal_tolerance: f64,
    /// Test which of a visible point's four neighbouring pixels show its surface
    /// ([`Projected::same_surface`]; bilinear sampling needs it). Off: the mask is 0.
    pub surface_taps: bool,
}

/// Default splat radius, in point spacings.
pub const DEFAULT_SPLAT_SCALE: f64 = 0.8;
/// Default largest splat radius in depth-buffer pixels.
pub const DEFAULT_MAX_SPLAT_PX: f64 = 6.0;
/// Default constant depth tolerance (m).
pub const DEFAULT_ABS_TOLERANCE_M: f64 = 0.02;
/// Default relative depth tolerance.
pub const DEFAULT_REL_TOLERANCE: f64 = 0.005;
/// Default spacing multiple in the depth tolerance (splat model).
pub const DEFAULT_SPACING_TOLERANCE: f64 = 2.0;
/// Default depth-gradient multiple in the depth tolerance (mesh model).
pub const DEFAULT_GRADIENT_TOLERANCE: f64 = 1.0;
/// Default longest mesh edge in local point spacings (≈ surfaces up to 75° incidence).
pub const DEFAULT_MAX_EDGE_SPACINGS: f64 = 8.0;

/// Default silhouette extension, point spacings (measured best on the synthetic truth).
pub const DEFAULT_SILHOUETTE_SPACINGS: f64 = 0.35;
/// Default: skirts occlude.
pub const DEFAULT_SKIRTS: bool = true;
/// Default back-face margin (sine of the angle behind the surface plane).
pub const DEFAULT_BACKFACE_SIN: Option<f64> = Some(0.0);
/// Default multiple of the point's own depth change per pixel in the depth tolerance.
pub const DEFAULT_NORMAL_TOLERANCE: f64 = 2.0;
/// Most grazing view of a surface the normal tolerance follows (tan of ≈ 84°).
#[cfg(test)]
const MAX_GRAZING_TAN: f64 = 10.0;
/// Its cosine, `1 / hypot(MAX_GRAZING_TAN, 1)` (a test checks the digits).
const MIN_GRAZING_COS: f64 = 0.09950371902099892;

impl Default for VisibilityParams {
    fn default() -> Self {
        Self {
            occlusion: true,
            occluders: Occluders::Mesh,
            splat_scale: DEFAULT_SPLAT_SCALE,
            max_splat_px: DEFAULT_MAX_SPLAT_PX,
            abs_tolerance_m: DEFAULT_ABS_TOLERANCE_M,
            rel_tolerance: DEFAULT_REL_TOLERANCE,
            spacing_tolerance: DEFAULT_SPACING_TOLERANCE,
            gradient_tolerance: DEFAULT_GRADIENT_TOLERANCE,
            max_edge_spacings: DEFAULT_MAX_EDGE_SPACINGS,
            silhouette_spacings: DEFAULT_SILHOUETTE_SPACINGS,
            skirts: DEFAULT_SKIRTS,
            backface_sin: DEFAULT_BACKFACE_SIN,
            normal_tolerance: DEFAULT_NORMAL_TOLERANCE,
            surface_taps: true,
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
    /// Of the four pixels a bilinear sample at `pixel` blends (bit 0: top-left, 1: top-right,
    /// 2: bottom-left, 3: bottom-right), those whose nearest surface is the point's own
    /// (within the depth tolerance): blending only these never mixes across an occlusion edge.
    pub same_surface: u8,
}

/// Mean angular spacing (radians) of points seen from the origin of their frame, from the
/// solid angle the directions cover (occupied cells of a polar grid) and the point count.
pub fn angular_spacing(points: &[[f64; 3]]) -> f64 {
    spacing_of(points, EXACT_BAND)
}

/// Where a polynomial angle lies within this share of a cell of a cell's border,
/// [`angular_spacing`] places the point by `acos`/`atan2` instead: the polynomial is within
/// 1e-11 rad of the true angle and `acos` within 2e-14 rad of it away from the pole (whose
/// cell border, 0, is inside the band), both far inside the band at cells of 1° or more.
const EXACT_BAND: f64 = 1e-5;

/// [`angular_spacing`], each point's polar and azimuth angles from [`atan2_poly`], except
/// within `band` of a cell border (share of a cell), where the library's `acos` and `atan2`
/// decide: the cells are those of the exact angles, for a tenth of their cost (the two calls
/// were 3 % of a run). `band` ≥ 0.5 takes the exact angles everywhere.
fn spacing_of(points: &[[f64; 3]], band: f64) -> f64 {
    use std::f64::consts::PI;
    let n = points.len();
    if n < 2 {
        return 0.01;
    }
    let exact = |p: &[f64; 3]| {
        let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        ((p[2] / r).clamp(-1.0, 1.0).acos(), p[1].atan2(p[0]))
    };
    // (polar, azimuth, point) of each point off the origin.
    let dirs: Vec<(f64, f64, u32)> = points
        .iter()
        .enumerate()
        .filter(|(_, p)| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() > 1e-9)
        .map(|(i, p)| (atan2_poly((p[0] * p[0] + p[1] * p[1]).sqrt(), p[2]), atan2_poly(p[1], p[0]), i as u32))
        .collect();
    // Non-negative cell coordinate q near an integer (q may be a hair below 0).
    let near_border = |q: f64| {
        let f = q - (q as usize) as f64;
        f < band || f > 1.0 - band
    };
    let mut cell = 1.0_f64.to_radians();
    loop {
        let rows = (PI / cell).ceil() as usize;
        let cols = (2.0 * PI / cell).ceil() as usize;
        let mut occupied = vec![false; rows * cols];
        for &(theta, phi, i) in &dirs {
            let (mut qr, mut qc) = (theta / cell, (phi + PI) / cell);
            if near_border(qr) || near_border(qc) {
                let (theta, phi) = exact(&points[i as usize]);
                (qr, qc) = (theta / cell, (phi + PI) / cell);
            }
            let r = (qr as usize).min(rows - 1);
            let c = (qc as usize).min(cols - 1);
            occupied[r * cols + c] = true;
        }
        let count = occupied.iter().filter(|o| **o).count().max(1);
        if (dirs.len() as f64 / count as f64) >= 8.0 || cell > 0.5 {
            let mut omega = 0.0;
            for r in 0..rows {
                let (t0, t1) = (r as f64 * cell, ((r + 1) as f64 * cell).min(PI));
                let cell_omega = cell * (t0.cos() - t1.cos());
                omega += cell_omega * occupied[r * cols..(r + 1) * cols].iter().filter(|o| **o).count() as f64;
            }
            return (omega / dirs.len().max(1) as f64).sqrt();
        }
        cell *= 2.0;
    }
}

/// `y.atan2(x)` to within 1e-11 rad, by a polynomial (least squares fit of degree 13 of
/// `atan` on [0, tan π/8], after the octant reduction); signs of zero as `atan2`.
pub fn atan2_poly(y: f64, x: f64) -> f64 {
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};
    const TAN_PI_8: f64 = 0.414_213_562_373_095_03;
    const C: [f64; 7] = [
        0.999_999_999_885_366_4,
        -0.333_333_304_857_839_7,
        0.199_998_067_596_308_86,
        -0.142_800_265_560_858_84,
        0.110_251_824_039_933_74,
        -0.083_844_063_875_456_29,
        0.045_780_772_867_435_69,
    ];
    let (ax, ay) = (x.abs(), y.abs());
    let (lo, hi) = if ay > ax { (ax, ay) } else { (ay, ax) };
    let t = if hi > 0.0 { lo / hi } else { 0.0 };
    let (base, t) = if t > TAN_PI_8 { (FRAC_PI_4, (t - 1.0) / (t + 1.0)) } else { (0.0, t) };
    let u = t * t;
    let poly = C[0] + u * (C[1] + u * (C[2] + u * (C[3] + u * (C[4] + u * (C[5] + u * C[6])))));
    let mut a = base + t * poly;
    if ay > ax {
        a = FRAC_PI_2 - a;
    }
    if x.is_sign_negative() {
        a = PI - a;
    }
    if y.is_sign_negative() {
        -a
    } else {
        a
    }
}

/// A scan's surface as triangles over its points (indices), built once per scan.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ScanMesh {
    /// Triangles, each three point indices.
    pub triangles: Vec<[u32; 3]>,
    /// Points on a silhouette: a vertex of a triangle dropped at a depth discontinuity.
    pub silhouette: Vec<bool>,
    /// Dropped triangles that are small in the angular domain (each edge at most
    /// [`SKIRT_MAX_SPACINGS`] point spacings) — "skirts": a surface seen at a grazing angle
    /// (its triangles are long in metres but join neighbouring samples), or a bridge over a
    /// depth discontinuity. A bridge lies along the LiDAR's rays at the border of the space
    /// behind the foreground that the LiDAR could not see, so from the LiDAR's viewpoint it
    /// hides none of the scan's points, while a camera beside the LiDAR whose ray passes
    /// behind the foreground meets it. Not part of `triangles`: they set no surface slack.
    pub skirts: Vec<[u32; 3]>,
    /// Unit surface normal per point (area-weighted over its kept triangles), turned towards
    /// the LiDAR; zero for a point on no kept triangle.
    pub normals: Vec<[f32; 3]>,
}

/// Longest angular edge of a skirt triangle, point spacings: neighbours across a
/// discontinuity, not the long triangles Delaunay lays over holes and the hull.
pub const SKIRT_MAX_SPACINGS: f64 = 3.0;

/// Triangulates a single-viewpoint scan in its angular domain ([`triangulate`]) and drops
/// triangles with an edge longer than `max_edge_spacings` local point spacings: those span a
/// depth discontinuity.
pub fn scan_mesh(points_in_lidar: &[[f64; 3]], angular_spacing_rad: f64, max_edge_spacings: f64) -> ScanMesh {
    mesh_from_triangulation(points_in_lidar, angular_spacing_rad, max_edge_spacings, &triangulate(points_in_lidar).indices)
}

/// [`scan_mesh`] from a triangulation ([`triangulate`] of the same points): drops the
/// triangles over depth discontinuities and derives silhouettes, skirts and normals.
pub fn mesh_from_triangulation(
    points_in_lidar: &[[f64; 3]],
    angular_spacing_rad: f64,
    max_edge_spacings: f64,
    triangulation: &[usize],
) -> ScanMesh {
    let unit = |p: &[f64; 3]| {
        let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt().max(1e-12);
        [p[0] / r, p[1] / r, p[2] / r]
    };
    let cross = |a: [f64; 3], b: [f64; 3]| [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let ranges: Vec<f64> = points_in_lidar.par_iter().map(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt()).collect();
    // Squared lengths: the square roots were a third of this pass.
    let edge_ok = |a: usize, b: usize| {
        let (p, q) = (&points_in_lidar[a], &points_in_lidar[b]);
        let len2 = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2);
        let longest = max_edge_spacings * angular_spacing_rad * ranges[a].min(ranges[b]);
        len2 <= longest * longest
    };
    let angular_ok = |a: usize, b: usize| {
        let (p, q) = (unit(&points_in_lidar[a]), unit(&points_in_lidar[b]));
        let chord = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
        chord <= SKIRT_MAX_SPACINGS * angular_spacing_rad
    };
    let keep: Vec<bool> = triangulation.par_chunks(3).map(|t| edge_ok(t[0], t[1]) && edge_ok(t[1], t[2]) && edge_ok(t[2], t[0])).collect();
    let mut silhouette = vec![false; points_in_lidar.len()];
    let mut triangles = Vec::with_capacity(triangulation.len() / 3);
    let mut skirts = Vec::new();
    for (t, k) in triangulation.chunks(3).zip(&keep) {
        let t3 = [t[0] as u32, t[1] as u32, t[2] as u32];
        if *k {
            triangles.push(t3);
        } else {
            t.iter().for_each(|&i| silhouette[i] = true);
            if angular_ok(t[0], t[1]) && angular_ok(t[1], t[2]) && angular_ok(t[2], t[0]) {
                skirts.push(t3);
            }
        }
    }
    let mut normals = vec![[0.0f64; 3]; points_in_lidar.len()];
    for t in &triangles {
        let [a, b, c] = t.map(|i| points_in_lidar[i as usize]);
        let n = cross([b[0] - a[0], b[1] - a[1], b[2] - a[2]], [c[0] - a[0], c[1] - a[1], c[2] - a[2]]);
        // Turned towards the LiDAR at the origin; the cross product's length weights by area.
        let s = if dot(n, a) > 0.0 { -1.0 } else { 1.0 };
        for &i in t {
            (0..3).for_each(|k| normals[i as usize][k] += s * n[k]);
        }
    }
    let normals = normals
        .into_iter()
        .map(|n| {
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            if len > 0.0 {
                [(n[0] / len) as f32, (n[1] / len) as f32, (n[2] / len) as f32]
            } else {
                [0.0; 3]
            }
        })
        .collect();
    ScanMesh { triangles, silhouette, skirts, normals }
}

/// Slack of a triangle's pixel bounds (buffer pixels) beyond its vertices, for the inside
/// test's tolerance.
const TRIANGLE_MARGIN: f64 = 1e-6;

/// One depth-buffer pixel: the nearest surface's depth there and its slack, together, as
/// every write and read takes both. Its depth change per buffer pixel is kept beside it
/// ([`DepthBuffer`]).
#[derive(Debug, Clone, Copy)]
struct Texel {
    depth: f32,
    slack: f32,
}

/// A mesh vertex in depth-buffer coordinates with what it alone sets up of the triangles
/// that share it (about two each): its inverse depth, the pixel centres it bounds, and the
/// sides of the buffer it lies beyond.
#[derive(Debug, Clone, Copy)]
struct Corner {
    x: f64,
    y: f64,
    z: f64,
    inv_z: f64,
    /// Of the pixel centres (`i + 0.5`) within the inside test's margin of the vertex: the
    /// first and last column, the first and last row (saturated to i32: only their order
    /// and the buffer's own range matter).
    bounds: [i32; 4],
    /// Bit 0..3: beyond the buffer's left, right, top, bottom; [`Corner::UNPROJECTED`].
    outside: u8,
}

impl Corner {
    /// The vertex did not project (a triangle with it is not drawn).
    const UNPROJECTED: u8 = 0x80;

    /// `at`: buffer coordinates (None: not projected); `z`: camera depth; `width`, `height`:
    /// the buffer's size.
    fn new(at: Option<(f64, f64)>, z: f64, width: i64, height: i64) -> Self {
        let Some((x, y)) = at else {
            return Corner { x: f64::NAN, y: f64::NAN, z: f64::NAN, inv_z: f64::NAN, bounds: [0; 4], outside: Self::UNPROJECTED };
        };
        const MARGIN: f64 = TRIANGLE_MARGIN;
        let ceil = |c: f64| -crate::floor_i64(-c);
        let (w, h) = (width as f64, height as f64);
        let outside = u8::from(x < 0.5 - MARGIN)
            | u8::from(x > w - 0.5 + MARGIN) << 1
            | u8::from(y < 0.5 - MARGIN) << 2
            | u8::from(y > h - 0.5 + MARGIN) << 3;
        let bounds =
            [ceil(x - 0.5 - MARGIN), crate::floor_i64(x - 0.5 + MARGIN), ceil(y - 0.5 - MARGIN), crate::floor_i64(y - 0.5 + MARGIN)]
                .map(|b| b.clamp(i32::MIN as i64, i32::MAX as i64) as i32);
        Corner { x, y, z, inv_z: 1.0 / z, bounds, outside }
    }
}

/// Nearest surface depth per depth-buffer pixel, with the depth change per pixel of the
/// surface that wrote it (along x and y), so depth is evaluated at a point's exact position,
/// not the pixel centre. A disc's is 0, so a buffer only discs write holds none: half the
/// memory, and a TIR camera's buffer of discs (320×240: 600 kB) stays in the core's cache.
#[derive(Debug, Clone)]
struct DepthBuffer {
    width: i64,
    height: i64,
    scale: f64,
    texels: Vec<Texel>,
    /// Per pixel, once a triangle has written one (else empty: all 0).
    gradients: Vec<[f32; 2]>,
}

impl DepthBuffer {
    fn new(camera: &Camera, scale: f64) -> Self {
        let width = ((camera.intrinsics.width as f64) / scale).ceil() as i64;
        let height = ((camera.intrinsics.height as f64) / scale).ceil() as i64;
        let n = (width * height) as usize;
        DepthBuffer { width, height, scale, texels: vec![Texel { depth: f32::INFINITY, slack: 0.0 }; n], gradients: Vec::new() }
    }

    /// The buffer of a projection without the occlusion test, which reads none (the RGB
    /// camera of an image-based room allocated and filled a 4.9 MB buffer per view for it).
    fn unread() -> Self {
        DepthBuffer { width: 0, height: 0, scale: 1.0, texels: Vec::new(), gradients: Vec::new() }
    }

    /// Buffer coordinates (pixel centres at +0.5) of an image pixel.
    #[inline]
    fn to_buf(&self, px: Pixel) -> (f64, f64) {
        ((px.u + 0.5) / self.scale, (px.v + 0.5) / self.scale)
    }

    #[inline]
    fn write(&mut self, x: i64, y: i64, z: f32, slack: f32, gradient: [f32; 2]) {
        let i = (y * self.width + x) as usize;
        if z < self.texels[i].depth {
            self.texels[i] = Texel { depth: z, slack };
            if self.gradients.is_empty() {
                self.gradients = vec![[0.0; 2]; self.texels.len()];
            }
            self.gradients[i] = gradient;
        }
    }

    /// A disc of `radius` buffer pixels at depth `z`, with depth slack `slack` (metres); with
    /// `behind = Some(j)` only over pixels empty or more than `j` metres farther.
    fn splat(&mut self, px: Pixel, z: f64, radius: f64, slack: f64, behind: Option<f64>) {
        let (bu, bv) = self.to_buf(px);
        let (u0, u1) = (crate::floor_i64(bu - radius), crate::floor_i64(bu + radius));
        let (v0, v1) = (crate::floor_i64(bv - radius), crate::floor_i64(bv + radius));
        if u1 < 0 || v1 < 0 || u0 >= self.width || v0 >= self.height {
            return;
        }
        let r2 = radius * radius;
        let texel = Texel { depth: z as f32, slack: slack as f32 };
        let (depth_bits, slack_bits) = (texel.depth.to_bits(), texel.slack.to_bits());
        // Over a triangle's pixel, a disc's plane is flat.
        let flat = !self.gradients.is_empty();
        let (x0, x1) = (u0.max(0), u1.min(self.width - 1));
        // Pixel centres stepped by whole pixels, which is exact (x + 0.5 for any column), so
        // dx and dy are those of each pixel's own centre without an integer conversion per
        // pixel (each one waits on the last).
        let mut row_centre = v0.max(0) as f64 + 0.5;
        for y in v0.max(0)..=v1.min(self.height - 1) {
            let dy = row_centre - bv;
            row_centre += 1.0;
            let dy2 = dy * dy;
            let start = (y * self.width + x0) as usize;
            let row = &mut self.texels[start..=(y * self.width + x1) as usize];
            let mut centre = x0 as f64 + 0.5;
            // No branch per pixel on the disc's edge or the depth: which pixels a disc covers
            // and where it is nearer follow no pattern a predictor learns (in the image-based
            // rooms' views, half the time per disc). A mask, not a select, which the compiler
            // makes a branch of here.
            for (k, t) in row.iter_mut().enumerate() {
                let dx = centre - bu;
                centre += 1.0;
                let hidden = behind.is_some_and(|j| {
                    let current = t.depth as f64;
                    current.is_finite() & (current <= z + j)
                });
                let take = (dx * dx + dy2 <= r2) & !hidden & (texel.depth < t.depth);
                let m = u32::from(take).wrapping_neg();
                t.depth = f32::from_bits((t.depth.to_bits() & !m) | (depth_bits & m));
                t.slack = f32::from_bits((t.slack.to_bits() & !m) | (slack_bits & m));
                if flat && take {
                    self.gradients[start + k] = [0.0; 2];
                }
            }
        }
    }

    /// The buffer pixels whose centre lies in a triangle's bounding box (with a margin for the
    /// inside test's tolerance), as first and last column, first and last row; `None` when
    /// there are none. The floor and ceiling are monotone, so those of the extreme coordinates
    /// are the extremes of the vertices' own.
    #[inline]
    fn pixel_box(&self, c: [&Corner; 3]) -> Option<[i64; 4]> {
        let min_x = (c[0].bounds[0].min(c[1].bounds[0]).min(c[2].bounds[0]) as i64).max(0);
        let max_x = (c[0].bounds[1].max(c[1].bounds[1]).max(c[2].bounds[1]) as i64).min(self.width - 1);
        let min_y = (c[0].bounds[2].min(c[1].bounds[2]).min(c[2].bounds[2]) as i64).max(0);
        let max_y = (c[0].bounds[3].max(c[1].bounds[3]).max(c[2].bounds[3]) as i64).min(self.height - 1);
        (min_x <= max_x && min_y <= max_y).then_some([min_x, max_x, min_y, max_y])
    }

    /// Rasterises a triangle (its corners in buffer coordinates with camera depths); depth
    /// interpolated in 1/z; slack = `gradient_tolerance` × the plane's depth change per
    /// buffer pixel.
    ///
    /// The barycentric weights and the inverse depth are affine in the pixel centre, so each
    /// is set up once per triangle as `a·x + b·y + c` and the pixel loop has no division but
    /// the depth's own; what depends on one vertex only (its inverse depth, the pixel rows and
    /// columns it bounds) was set up once per vertex ([`Corner`]).
    fn triangle(&mut self, c: [&Corner; 3], gradient_tolerance: f64) {
        let v = [(c[0].x, c[0].y), (c[1].x, c[1].y), (c[2].x, c[2].y)];
        let z = [c[0].z, c[1].z, c[2].z];
        let (x0, y0) = v[0];
        let area = (v[1].0 - x0) * (v[2].1 - y0) - (v[2].0 - x0) * (v[1].1 - y0);
        if area.abs() < 1e-12 {
            return;
        }
        let Some([min_x, max_x, min_y, max_y]) = self.pixel_box(c) else { return };
        // Weight k of a pixel centre (px, py): the signed area of the triangle it spans with
        // the edge opposite vertex k, over the triangle's area.
        let inv_area = 1.0 / area;
        let edge = |i: usize, j: usize| {
            let ((xi, yi), (xj, yj)) = (v[i], v[j]);
            [(yi - yj) * inv_area, (xj - xi) * inv_area, (xi * yj - xj * yi) * inv_area]
        };
        let (e0, e1) = (edge(1, 2), edge(2, 0));
        let inv = [c[0].inv_z, c[1].inv_z, c[2].inv_z];
        // 1/z = w0/z0 + w1/z1 + (1 - w0 - w1)/z2.
        let iz = [
            e0[0] * (inv[0] - inv[2]) + e1[0] * (inv[1] - inv[2]),
            e0[1] * (inv[0] - inv[2]) + e1[1] * (inv[1] - inv[2]),
            e0[2] * (inv[0] - inv[2]) + e1[2] * (inv[1] - inv[2]) + inv[2],
        ];
        // Depth gradient of the plane through the three vertices, per buffer pixel: set up at
        // the first pixel inside (a triangle of a dense scan in a small image often covers no
        // pixel centre).
        let setup = || {
            let gx = ((z[1] - z[0]) * (v[2].1 - y0) - (z[2] - z[0]) * (v[1].1 - y0)) * inv_area;
            let gy = ((z[2] - z[0]) * (v[1].0 - x0) - (z[1] - z[0]) * (v[2].0 - x0)) * inv_area;
            ((gradient_tolerance * (gx * gx + gy * gy).sqrt()) as f32, [gx as f32, gy as f32])
        };
        let mut plane: Option<(f32, [f32; 2])> = None;
        for y in min_y..=max_y {
            let py = y as f64 + 0.5;
            let (r0, r1, rz) = (e0[1] * py + e0[2], e1[1] * py + e1[2], iz[1] * py + iz[2]);
            for x in min_x..=max_x {
                let px = x as f64 + 0.5;
                let w0 = e0[0] * px + r0;
                let w1 = e1[0] * px + r1;
                if w0 < -1e-9 || w1 < -1e-9 || 1.0 - w0 - w1 < -1e-9 {
                    continue;
                }
                let (g, grad) = *plane.get_or_insert_with(setup);
                let inv_z = iz[0] * px + rz;
                if inv_z > 0.0 {
                    self.write(x, y, (1.0 / inv_z) as f32, g, grad);
                }
            }
        }
    }

    /// The buffer pixel whose surface a test at image pixel `px` reads.
    #[inline]
    fn texel_of(&self, px: Pixel) -> (i64, i64) {
        let (bu, bv) = self.to_buf(px);
        (crate::floor_i64(bu).clamp(0, self.width - 1), crate::floor_i64(bv).clamp(0, self.height - 1))
    }

    /// Nearest surface depth at the exact position `px` (the pixel's surface plane evaluated
    /// there) and its slack.
    #[inline]
    fn at(&self, px: Pixel) -> (f64, f64) {
        let (bu, bv) = self.to_buf(px);
        let (x, y) = self.texel_of(px);
        let i = (y * self.width + x) as usize;
        let t = self.texels[i];
        let z = match self.gradients.get(i) {
            // A disc's plane is flat: its depth everywhere (what the gradient of 0 gives).
            None => t.depth as f64,
            Some([gx, gy]) => t.depth as f64 + *gx as f64 * (bu - (x as f64 + 0.5)) + *gy as f64 * (bv - (y as f64 + 0.5)),
        };
        (z, t.slack as f64)
    }
}

/// Another scan's surface used as occluders, already in the target scan's LiDAR frame.
#[derive(Debug, Clone, Copy)]
pub struct Surface<'a> {
    /// Points in the target scan's LiDAR frame.
    pub points_in_lidar: &'a [[f64; 3]],
    /// Local point spacing of each point (metres, as sampled by its own scan).
    pub spacing_m: &'a [f64],
    /// Its mesh (over `points_in_lidar` indices), if built.
    pub mesh: Option<&'a ScanMesh>,
}

/// The directions a scan's LiDAR took samples in, as the occupied cells of a cube map around
/// its origin (each face a grid of about two point spacings per cell, every occupied cell
/// widened by its eight neighbours so that no cell inside the sampled region is left empty by
/// the sampling's own jitter). A surface the LiDAR could not see — beyond its field of view,
/// or where it got no return — lies in the empty cells; anything in an occupied cell is the
/// LiDAR's first surface along its ray or behind it.
#[derive(Debug, Clone)]
pub struct FieldOfView {
    /// Cells per face side.
    n: usize,
    occupied: Vec<bool>,
}

/// Cells of a [`FieldOfView`] face side at most (6 × 1024² cells).
const FOV_MAX_CELLS: usize = 1024;

impl FieldOfView {
    /// The field of view of a scan's points (its LiDAR frame, origin at the LiDAR), whose
    /// angular point spacing is `angular_spacing_rad`.
    pub fn of_scan(points_in_lidar: &[[f64; 3]], angular_spacing_rad: f64) -> Self {
        // A face spans 2 units of tan(angle): a cell is 2 spacings wide at its centre and
        // about one at its corners (√2/3 of a unit per unit there); the widening by a cell
        // closes the gaps that leaves between samples.
        let cell = (2.0 * angular_spacing_rad).max(1e-6);
        let n = ((2.0 / cell).ceil() as usize).clamp(8, FOV_MAX_CELLS);
        let mut fov = FieldOfView { n, occupied: vec![false; 6 * n * n] };
        let mut hit = vec![false; 6 * n * n];
        for p in points_in_lidar {
            if let Some((face, u, v)) = fov.cell_of(p) {
                hit[(face * n + v) * n + u] = true;
            }
        }
        for face in 0..6 {
            for v in 0..n {
                for u in 0..n {
                    if hit[(face * n + v) * n + u] {
                        for vv in v.saturating_sub(1)..=(v + 1).min(n - 1) {
                            for uu in u.saturating_sub(1)..=(u + 1).min(n - 1) {
                                fov.occupied[(face * n + vv) * n + uu] = true;
                            }
                        }
                    }
                }
            }
        }
        fov
    }

    /// Face, column and row of the direction of `p` (None: `p` at the origin or not finite).
    #[inline]
    fn cell_of(&self, p: &[f64; 3]) -> Option<(usize, usize, usize)> {
        let (ax, ay, az) = (p[0].abs(), p[1].abs(), p[2].abs());
        let (face, m, a, b) = if ax >= ay && ax >= az {
            (usize::from(p[0] < 0.0), ax, p[1], p[2])
        } else if ay >= az {
            (2 + usize::from(p[1] < 0.0), ay, p[0], p[2])
        } else {
            (4 + usize::from(p[2] < 0.0), az, p[0], p[1])
        };
        if !(m > 0.0 && m.is_finite()) {
            return None;
        }
        let n = self.n as f64;
        // a / m and b / m lie in [-1, 1]; the cast saturates NaN to 0.
        let at = |c: f64| (((c / m + 1.0) * 0.5 * n) as usize).min(self.n - 1);
        Some((face, at(a), at(b)))
    }

    /// True when the LiDAR took samples in the direction of `p` (its frame); a point at the
    /// origin counts as sampled.
    #[inline]
    pub fn sampled(&self, p: &[f64; 3]) -> bool {
        self.cell_of(p).is_none_or(|(face, u, v)| self.occupied[(face * self.n + v) * self.n + u])
    }
}

/// The space a camera sees, as bounds on a camera-frame point's `x / z` and `y / z` (from
/// its image border's rays), for a cheap test of which occluders can matter to it.
#[derive(Debug, Clone, Copy)]
pub struct Frustum {
    camera_from_lidar: ([[f64; 3]; 3], [f64; 3]),
    x: [f64; 2],
    y: [f64; 2],
}

/// Slack of [`Frustum::near`] beyond the image border's rays, in `x / z` and `y / z`.
const FRUSTUM_MARGIN: f64 = 0.05;

/// Slack of [`Frustum::reaches_in_camera`]: what the border's rays, one every 4 pixels, can
/// miss of its extremes (far less than a pixel's share of `x / z`), with room to spare.
const BORDER_MARGIN: f64 = 0.005;

impl Frustum {
    /// The frustum of `camera` placed by `camera_from_lidar`; `None` when a border ray does not
    /// point forward by at least 3° (a lens near 180°: every occluder may matter).
    pub fn of(camera: &Camera, camera_from_lidar: ([[f64; 3]; 3], [f64; 3])) -> Option<Frustum> {
        let (w, h) = (camera.intrinsics.width as f64, camera.intrinsics.height as f64);
        let steps = |len: f64| (0..=((len / 4.0).ceil() as usize)).map(move |k| (k as f64 * 4.0).min(len) - 0.5);
        let border = steps(w).flat_map(|u| [(u, -0.5), (u, h - 0.5)]).chain(steps(h).flat_map(|v| [(-0.5, v), (w - 0.5, v)]));
        let (mut x, mut y) = ([f64::INFINITY, f64::NEG_INFINITY], [f64::INFINITY, f64::NEG_INFINITY]);
        for (u, v) in border {
            let r = camera.ray(Pixel { u, v }).ok()?;
            if !(r[2] > 0.05) {
                return None;
            }
            let (a, b) = (r[0] / r[2], r[1] / r[2]);
            (x[0], x[1], y[0], y[1]) = (x[0].min(a), x[1].max(a), y[0].min(b), y[1].max(b));
        }
        Some(Frustum { camera_from_lidar, x, y })
    }

    /// False only when nothing within `reach_m` of a point inside the ball (`centre`, `radius_m`;
    /// LiDAR frame) passes [`Frustum::near`]: the ball lies behind the camera, or farther
    /// than `reach_m` beyond one of the widened frustum's planes.
    pub fn may_hold(&self, centre: &[f64; 3], radius_m: f64, reach_m: f64) -> bool {
        let (rot, trans) = &self.camera_from_lidar;
        let c = apply_parts(rot, trans, *centre);
        if c[2] + radius_m <= 0.0 {
            return false;
        }
        // A point p = c + d (|d| ≤ radius) passes `near` only if, for each plane
        // s·(a − k·z) ≤ reach (a the x or y coordinate, k the widened bound), which needs
        // s·(c_a − k·c_z) − radius·√(1 + k²) ≤ reach.
        let m = FRUSTUM_MARGIN;
        [(c[0], 1.0, self.x[1] + m), (c[0], -1.0, self.x[0] - m), (c[1], 1.0, self.y[1] + m), (c[1], -1.0, self.y[0] - m)]
            .iter()
            .all(|&(a, side, k)| side * (a - k * c[2]) - radius_m * (1.0 + k * k).sqrt() <= reach_m)
    }

    /// True when something within `reach_m` of `p` (LiDAR frame) can lie in the frustum:
    /// `p` in front of the camera and inside the frustum widened by `reach_m` at its depth.
    #[inline]
    pub fn near(&self, p: &[f64; 3], reach_m: f64) -> bool {
        let (rot, trans) = &self.camera_from_lidar;
        self.near_in_camera(&apply_parts(rot, trans, *p), reach_m)
    }

    /// The same frustum with its bounds on `x / z` and `y / z` widened by `by` on every side.
    pub fn widened(&self, by: f64) -> Frustum {
        Frustum { x: [self.x[0] - by, self.x[1] + by], y: [self.y[0] - by, self.y[1] + by], ..*self }
    }

    /// Whether a camera-frame point whose disc reaches `by` (a share of its depth) beyond it can
    /// reach the image, without a division (`x ≥ k·z` for `x / z ≥ k` where `z > 0`): the
    /// border's own slack ([`BORDER_MARGIN`]) rather than the wide one of [`Frustum::near`]
    /// and the culls of whole runs.
    #[inline]
    fn reaches_in_camera(&self, c: &[f64; 3], by: f64) -> bool {
        let m = BORDER_MARGIN + by;
        c[2] > 0.0
            && c[0] >= (self.x[0] - m) * c[2]
            && c[0] <= (self.x[1] + m) * c[2]
            && c[1] >= (self.y[0] - m) * c[2]
            && c[1] <= (self.y[1] + m) * c[2]
    }

    /// [`Frustum::near`] of a point already in the camera frame.
    pub fn near_in_camera(&self, c: &[f64; 3], reach_m: f64) -> bool {
        if !(c[2] > 0.0) {
            return false;
        }
        let m = FRUSTUM_MARGIN + reach_m / c[2];
        let (a, b) = (c[0] / c[2], c[1] / c[2]);
        a >= self.x[0] - m && a <= self.x[1] + m && b >= self.y[0] - m && b <= self.y[1] + m
    }
}

/// A run of a scan's points, or of its mesh's triangles (consecutive in [`Chunks::order`],
/// so close in space), with a ball holding them and their points' largest spacing, so that a
/// test of the whole run can go first ([`SurfacePart::outside`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Chunk {
    /// First position in [`Chunks::order`].
    pub start: u32,
    /// One past the last.
    pub end: u32,
    /// Centre of a ball holding the points (or the triangles' vertices), their frame.
    pub centre: [f64; 3],
    /// Its radius (metres).
    pub radius_m: f64,
    /// Largest spacing of those points (metres).
    pub max_spacing_m: f64,
}

/// Points or triangles per [`Chunk`].
const CHUNK_LEN: usize = 32;

impl Chunk {
    /// The chunk `start..end` over the points `of(k)` lists for each `k` in it.
    fn of<I: Iterator<Item = usize>>(start: usize, end: usize, points: &[[f64; 3]], spacing_m: &[f64], of: impl Fn(usize) -> I) -> Chunk {
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        let mut max_spacing_m: f64 = 0.0;
        for i in (start..end).flat_map(&of) {
            let p = points[i];
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
            max_spacing_m = max_spacing_m.max(spacing_m.get(i).copied().unwrap_or(0.0));
        }
        let centre = [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), 0.5 * (lo[2] + hi[2])];
        let d2 = |p: [f64; 3]| (p[0] - centre[0]).powi(2) + (p[1] - centre[1]).powi(2) + (p[2] - centre[2]).powi(2);
        let radius = (start..end).flat_map(of).map(|i| d2(points[i])).fold(0.0, f64::max).sqrt();
        Chunk { start: start as u32, end: end as u32, centre, radius_m: radius * (1.0 + 1e-12) + 1e-9, max_spacing_m }
    }
}

/// The [`Chunk`]s of a scan's surface, over its mesh's triangles when it has one (what
/// [`SurfacePart::outside`] walks then), else over its points, in an order that keeps each
/// run small in space.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Chunks {
    /// Triangles (points) in the walking order: runs are ranges of it.
    pub order: Vec<u32>,
    /// The runs over `order`.
    pub runs: Vec<Chunk>,
}

/// Bits per axis of [`morton`].
const MORTON_BITS: u32 = 21;

/// The Morton code of a point quantised to `MORTON_BITS` per axis within the box `lo..lo +
/// 1/inv_size`: points near in the code are near in space, so runs of it are compact.
fn morton(p: &[f64; 3], lo: &[f64; 3], inv_size: &[f64; 3]) -> u64 {
    let max = ((1u64 << MORTON_BITS) - 1) as f64;
    let mut code = 0u64;
    for a in 0..3 {
        let q = ((p[a] - lo[a]) * inv_size[a] * max).clamp(0.0, max) as u64;
        // Spread the axis's bits three apart.
        let mut x = q & 0x1f_ffff;
        x = (x | x << 32) & 0x1f00000000ffff;
        x = (x | x << 16) & 0x1f0000ff0000ff;
        x = (x | x << 8) & 0x100f00f00f00f00f;
        x = (x | x << 4) & 0x10c30c30c30c30c3;
        x = (x | x << 2) & 0x1249249249249249;
        code |= x << a;
    }
    code
}

/// The [`Chunks`] of a scan's surface: triangles (or points) sorted by the Morton code of
/// their first vertex, then cut into runs of [`CHUNK_LEN`]. A triangulation's triangles come
/// in no spatial order: runs of them as they come can each span the room, and a frustum could
/// then reject hardly any.
pub fn chunks(points: &[[f64; 3]], spacing_m: &[f64], mesh: Option<&ScanMesh>) -> Chunks {
    let n = mesh.map_or(points.len(), |m| m.triangles.len());
    let first = |k: usize| -> Option<usize> {
        let i = mesh.map_or(k, |m| m.triangles[k][0] as usize);
        (i < points.len()).then_some(i)
    };
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for p in points.iter().filter(|p| p.iter().all(|c| c.is_finite())) {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let inv_size: [f64; 3] = std::array::from_fn(|a| if hi[a] > lo[a] { 1.0 / (hi[a] - lo[a]) } else { 0.0 });
    let mut keyed: Vec<(u64, u32)> =
        (0..n).into_par_iter().map(|k| (first(k).map_or(u64::MAX, |i| morton(&points[i], &lo, &inv_size)), k as u32)).collect();
    keyed.par_sort_unstable();
    let order: Vec<u32> = keyed.into_iter().map(|(_, k)| k).collect();
    let runs = order
        .par_chunks(CHUNK_LEN)
        .enumerate()
        .map(|(c, run)| {
            let (a, b) = (c * CHUNK_LEN, c * CHUNK_LEN + run.len());
            let at = |k: usize| order[k] as usize;
            match mesh {
                Some(m) => Chunk::of(a, b, points, spacing_m, |k| {
                    m.triangles.get(at(k)).into_iter().flatten().map(|i| *i as usize).filter(|i| *i < points.len())
                }),
                None => Chunk::of(a, b, points, spacing_m, |k| std::iter::once(at(k)).filter(|i| *i < points.len())),
            }
        })
        .collect();
    Chunks { order, runs }
}

/// The part of another scan's surface that lies where this scan's LiDAR took no sample, in
/// this scan's LiDAR frame, with its own mesh's triangles over it: the occluders a camera
/// beside the LiDAR can meet that the scan's own surface does not hold. Elsewhere the scan's
/// own surface is the nearer one along every LiDAR ray, and its skirts close the space behind
/// its silhouettes, so the rest of the other scan adds nothing but its own noise.
#[derive(Debug, Clone, Default)]
pub struct SurfacePart {
    /// Points in this scan's LiDAR frame.
    pub points_in_lidar: Vec<[f64; 3]>,
    /// Their spacing (metres, as sampled by their own scan).
    pub spacing_m: Vec<f64>,
    /// Each point's index among the other scan's points.
    pub source: Vec<u32>,
    /// The other scan's triangles with a vertex outside the field of view, over these points
    /// (silhouette flags carried; no skirts or normals: only a scan's own skirts occlude).
    pub mesh: Option<ScanMesh>,
}

impl SurfacePart {
    /// The part of `points` (another scan's, in its LiDAR frame, mapped by `lidar_from_other`
    /// into this scan's) that lies outside `fov` (if given; without, everywhere counts as
    /// outside) and near `frustum` (if given; `reach_spacings`:
    /// how many of a point's spacings its triangles reach): with a mesh, every triangle with a
    /// vertex outside and a vertex near, with all its vertices; without one, the points both
    /// outside and near.
    ///
    /// `chunks` ([`chunks`] of this surface, if given) lets whole runs of triangles (points)
    /// that the frustum cannot hold go untested; the result is the same.
    #[allow(clippy::too_many_arguments)]
    pub fn outside(
        fov: Option<&FieldOfView>,
        frustum: Option<&Frustum>,
        reach_spacings: f64,
        lidar_from_other: ([[f64; 3]; 3], [f64; 3]),
        points: &[[f64; 3]],
        spacing_m: &[f64],
        mesh: Option<&ScanMesh>,
        chunks: Option<&Chunks>,
    ) -> SurfacePart {
        let (rot, trans) = lidar_from_other;
        const OUTSIDE: u8 = 1;
        const NEAR: u8 = 2;
        const TESTED: u8 = 4;
        // Per point, tested when first needed.
        let mut flags = vec![0u8; points.len()];
        let mut flag = |i: usize| {
            if flags[i] & TESTED == 0 {
                let q = apply_parts(&rot, &trans, points[i]);
                let reach = reach_spacings * spacing_m.get(i).copied().unwrap_or(0.0);
                flags[i] = TESTED
                    | if fov.is_some_and(|f| f.sampled(&q)) { 0 } else { OUTSIDE }
                    | if frustum.is_none_or(|f| f.near(&q, reach)) { NEAR } else { 0 };
            }
            flags[i]
        };
        let n = mesh.map_or(points.len(), |m| m.triangles.len());
        // The triangles (points) of the runs the frustum may hold, in their own order (all of
        // them without chunks or frustum).
        // Chunks of this surface (of its triangles, with a mesh), when given.
        let chunks = chunks.filter(|c| c.order.len() == n);
        let selected: Vec<u32> = match (frustum, chunks) {
            (Some(f), Some(chunks)) => {
                // Marked in a bit set, read back in order.
                let mut marked = vec![0u64; n.div_ceil(64)];
                for c in chunks.runs.iter().filter(|c| (c.end as usize) <= n && c.start <= c.end) {
                    if f.may_hold(&apply_parts(&rot, &trans, c.centre), c.radius_m, reach_spacings * c.max_spacing_m) {
                        for &k in &chunks.order[c.start as usize..c.end as usize] {
                            marked[k as usize >> 6] |= 1 << (k & 63);
                        }
                    }
                }
                let mut selected = Vec::new();
                for (w, &bits) in marked.iter().enumerate() {
                    let mut bits = bits;
                    while bits != 0 {
                        selected.push((w as u32) << 6 | bits.trailing_zeros());
                        bits &= bits - 1;
                    }
                }
                selected
            }
            _ => (0..n as u32).collect(),
        };
        let mut used = vec![false; points.len()];
        let mut triangles = Vec::new();
        // Without a field of view, every point counts as outside it, and a triangle of a run
        // the frustum may hold that has no vertex near the frustum cannot reach into the
        // image (its edges are shorter than the reach): the rasteriser drops it on its own,
        // so the runs are taken whole, with no test per vertex.
        let whole_runs = fov.is_none() && frustum.is_some() && chunks.is_some();
        match mesh {
            Some(m) => {
                for t in selected.iter().filter_map(|&k| m.triangles.get(k as usize)) {
                    let [i, j, k] = t.map(|i| i as usize);
                    if i.max(j).max(k) >= points.len() {
                        continue;
                    }
                    if whole_runs {
                        triangles.push(*t);
                        (used[i], used[j], used[k]) = (true, true, true);
                        continue;
                    }
                    let f = [flag(i), flag(j), flag(k)];
                    let any = f[0] | f[1] | f[2];
                    if any & NEAR != 0 && any & OUTSIDE != 0 {
                        triangles.push(*t);
                        (used[i], used[j], used[k]) = (true, true, true);
                    }
                }
            }
            None => selected
                .iter()
                .map(|&i| i as usize)
                .filter(|&i| i < points.len())
                .for_each(|i| used[i] = flag(i) & (OUTSIDE | NEAR) == OUTSIDE | NEAR),
        }
        // Old index → new, for the points kept.
        let mut index = vec![u32::MAX; points.len()];
        let mut part = SurfacePart::default();
        for (i, _) in used.iter().enumerate().filter(|(_, u)| **u) {
            index[i] = part.points_in_lidar.len() as u32;
            part.points_in_lidar.push(apply_parts(&rot, &trans, points[i]));
            part.spacing_m.push(spacing_m.get(i).copied().unwrap_or(0.0));
            part.source.push(i as u32);
        }
        if let Some(m) = mesh {
            let silhouette =
                used.iter().enumerate().filter(|(_, u)| **u).map(|(i, _)| m.silhouette.get(i).copied().unwrap_or(false)).collect();
            let triangles = triangles.into_iter().map(|t| t.map(|i| index[i as usize])).collect();
            part.mesh = Some(ScanMesh { triangles, silhouette, skirts: Vec::new(), normals: Vec::new() });
        }
        part
    }

    /// As an occluding [`Surface`].
    pub fn surface(&self) -> Surface<'_> {
        Surface { points_in_lidar: &self.points_in_lidar, spacing_m: &self.spacing_m, mesh: self.mesh.as_ref() }
    }
}

/// One projected occluder point: pixel (unbounded), camera-frame depth, spacing (m).
type Stage = (Result<Pixel, ProjectionReject>, [f64; 3], f64);

fn project_stage(
    camera: &Camera,
    rot: &[[f64; 3]; 3],
    trans: &[f64; 3],
    points: &[[f64; 3]],
    spacing: impl Fn(usize, &[f64; 3]) -> f64 + Sync,
) -> Vec<Stage> {
    points
        .par_iter()
        .enumerate()
        .map(|(i, p)| {
            let pc = apply_parts(rot, trans, *p);
            (camera.project_unbounded(pc), pc, spacing(i, p))
        })
        .collect()
}

/// Rasterises a surface's mesh, or its splats when it has none / the model is splat.
/// `own`: the surface is the target scan's (only its skirts occlude: another scan's shadow
/// holds points the target scan saw).
fn rasterize(
    buffer: &mut DepthBuffer,
    stage: &[Stage],
    mesh: Option<&ScanMesh>,
    own: bool,
    fx: f64,
    params: &VisibilityParams,
    cull: Option<&Cull>,
) {
    let scale = buffer.scale;
    match (params.occluders, mesh) {
        (Occluders::Mesh, Some(mesh)) => {
            // Each vertex in buffer coordinates once, with what it alone sets up of a triangle.
            let (w, h) = (buffer.width, buffer.height);
            let corners: Vec<Corner> =
                stage.iter().map(|(px, pc, _)| Corner::new(px.as_ref().ok().map(|p| buffer.to_buf(*p)), pc[2], w, h)).collect();
            let mut draw = |triangles: &[[u32; 3]]| {
                for t in triangles {
                    let (Some(a), Some(b), Some(c)) = (corners.get(t[0] as usize), corners.get(t[1] as usize), corners.get(t[2] as usize))
                    else {
                        continue;
                    };
                    if (a.outside | b.outside | c.outside) & Corner::UNPROJECTED != 0 || a.outside & b.outside & c.outside != 0 {
                        continue;
                    }
                    if let Some(cull) = cull {
                        let Some(pixels) = buffer.pixel_box([a, b, c]) else { continue };
                        if cull.hides_nothing(pixels, a.z.min(b.z).min(c.z)) {
                            continue;
                        }
                    }
                    #[cfg(test)]
                    DRAWN.with(|d| d.set(d.get() + 1));
                    buffer.triangle([a, b, c], params.gradient_tolerance);
                }
            };
            draw(&mesh.triangles);
            if params.skirts && own {
                draw(&mesh.skirts);
            }
        }
        _ => {
            for (px, pc, s) in stage {
                let Ok(px) = px else { continue };
                let r = (params.splat_scale * fx * s / pc[2] / scale).clamp(0.5, params.max_splat_px);
                buffer.splat(*px, pc[2], r, params.spacing_tolerance * s, None);
            }
        }
    }
}

/// The true silhouette of a surface lies between its last sample and the first sample behind
/// it: extends meshed surfaces there by a fraction of a spacing, over the background only
/// (never over the surface's own mesh, which already has the right depth).
fn extend_silhouettes(buffer: &mut DepthBuffer, stage: &[Stage], mesh: Option<&ScanMesh>, fx: f64, params: &VisibilityParams) {
    let scale = buffer.scale;
    for (px, pc, s, r) in silhouette_splats(stage, mesh, fx, scale, params) {
        buffer.splat(px, pc[2], r, params.spacing_tolerance * s, Some(params.max_edge_spacings * s));
    }
}

/// The discs [`extend_silhouettes`] splats: per silhouette point its pixel, camera-frame
/// position, spacing and the disc's radius in buffer pixels.
fn silhouette_splats<'a>(
    stage: &'a [Stage],
    mesh: Option<&'a ScanMesh>,
    fx: f64,
    scale: f64,
    params: &'a VisibilityParams,
) -> impl Iterator<Item = (Pixel, [f64; 3], f64, f64)> + 'a {
    let silhouette = match (params.occluders, mesh) {
        (Occluders::Mesh, Some(mesh)) => mesh.silhouette.as_slice(),
        _ => &[],
    };
    stage.iter().zip(silhouette).filter(|(_, on)| **on).filter_map(move |((px, pc, s), _)| {
        let px = px.as_ref().ok()?;
        Some((*px, *pc, *s, (params.silhouette_spacings * fx * s / pc[2] / scale).clamp(0.5, params.max_splat_px)))
    })
}

/// Which triangles cannot change any occlusion test, so need not be drawn.
///
/// A point `P` at camera depth `z` is visible when `z ≤ d + a + r·z + slack` (`d`: the depth
/// the buffer holds at its pixel, evaluated at `P`'s position along the pixel's surface plane;
/// `a`, `r`: the constant and relative tolerances; slack at least the drawn plane's
/// `gradient_tolerance × |∇d|`). Let `T` be a triangle whose nearest corner is at depth `z_T`
/// (depth is affine in 3D, so no point of `T` is nearer) and suppose every tested point whose
/// pixel lies in `T`'s pixel box has `(1 − r)·z − a < z_T`. Where `T` is the nearest surface
/// of such a pixel, the point is visible with `T` (its depth at the pixel centre is ≥ `z_T`,
/// and moving within half a pixel of the centre changes it by at most `|∇d|/√2`, which the
/// slack covers when `gradient_tolerance ≥ 1/√2`), and visible without it (whatever is left
/// there is farther at the centre, or nothing). So leaving out every such `T` changes no
/// point's visibility: `T` hides nothing. The bound is kept per block of buffer pixels; blocks
/// a silhouette disc reads (it is drawn only over what lies behind it) draw everything, so
/// what the disc reads is what it read before. Taps on the neighbouring pixels
/// ([`VisibilityParams::surface_taps`]) compare depths both ways and turn the cull off.
struct Cull {
    /// Blocks of `1 << shift` × `1 << shift` buffer pixels.
    shift: u32,
    blocks_x: i64,
    /// Per block, the largest `(1 − r)·z − a` of its tested points plus a rounding margin
    /// (−∞: none; +∞: a silhouette disc reads it).
    bound: Vec<f32>,
}

#[cfg(test)]
thread_local! {
    /// Triangles drawn on this thread (the cull's tests count them).
    static DRAWN: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
}

/// Blocks of 4 × 4 buffer pixels.
const CULL_SHIFT: u32 = 2;
/// Rounding margin of the cull's bound (metres): depths are stored as f32.
const CULL_MARGIN_M: f64 = 1e-4;

impl Cull {
    /// The cull of a buffer whose tests are those of `tested` (pixels inside `camera`), or
    /// `None` when the parameters allow none.
    fn new(buffer: &DepthBuffer, camera: &Camera, tested: &[&[Stage]], params: &VisibilityParams) -> Option<Cull> {
        if params.occluders != Occluders::Mesh || params.surface_taps || !(params.gradient_tolerance >= std::f64::consts::FRAC_1_SQRT_2) {
            return None;
        }
        let shift = CULL_SHIFT;
        let blocks_x = (buffer.width + (1 << shift) - 1) >> shift;
        let blocks_y = (buffer.height + (1 << shift) - 1) >> shift;
        let mut bound = vec![f32::NEG_INFINITY; (blocks_x * blocks_y) as usize];
        for (px, pc, _) in tested.iter().flat_map(|t| t.iter()) {
            let Some(px) = px.as_ref().ok().filter(|p| camera.contains(**p)) else { continue };
            let (x, y) = buffer.texel_of(*px);
            let b = &mut bound[((y >> shift) * blocks_x + (x >> shift)) as usize];
            let v = ((1.0 - params.rel_tolerance) * pc[2] - params.abs_tolerance_m + CULL_MARGIN_M) as f32;
            // Rounded up to the next f32, so the stored bound is never below the exact one.
            *b = b.max(next_up(v));
        }
        Some(Cull { shift, blocks_x, bound })
    }

    /// Every block a silhouette disc of `stage` reads draws all its triangles.
    fn read_by_silhouettes(&mut self, buffer: &DepthBuffer, stage: &[Stage], mesh: Option<&ScanMesh>, fx: f64, params: &VisibilityParams) {
        for (px, _, _, r) in silhouette_splats(stage, mesh, fx, buffer.scale, params) {
            let (bu, bv) = buffer.to_buf(px);
            let (u0, u1) = (crate::floor_i64(bu - r).max(0), crate::floor_i64(bu + r).min(buffer.width - 1));
            let (v0, v1) = (crate::floor_i64(bv - r).max(0), crate::floor_i64(bv + r).min(buffer.height - 1));
            for by in (v0 >> self.shift)..=(v1 >> self.shift) {
                for bx in (u0 >> self.shift)..=(u1 >> self.shift) {
                    self.bound[(by * self.blocks_x + bx) as usize] = f32::INFINITY;
                }
            }
        }
    }

    /// True when a triangle whose pixel box is `[x0, x1, y0, y1]` and whose nearest corner
    /// lies at depth `z_near` changes no test.
    #[inline]
    fn hides_nothing(&self, [x0, x1, y0, y1]: [i64; 4], z_near: f64) -> bool {
        let s = self.shift;
        for by in (y0 >> s)..=(y1 >> s) {
            let row = &self.bound[(by * self.blocks_x) as usize..];
            for bx in (x0 >> s)..=(x1 >> s) {
                if row[bx as usize] as f64 >= z_near {
                    return false;
                }
            }
        }
        true
    }
}

/// The least f32 above `v` (finite `v`).
fn next_up(v: f32) -> f32 {
    if v.is_nan() || v == f32::INFINITY {
        v
    } else if v == 0.0 {
        f32::from_bits(1)
    } else if v > 0.0 {
        f32::from_bits(v.to_bits() + 1)
    } else {
        f32::from_bits(v.to_bits() - 1)
    }
}

/// Projects `points_in_lidar` into `camera` (`X_C = R·X_L + t`) and tests occlusion against the
/// scan's own surface (`mesh`, see [`scan_mesh`], when the model is [`Occluders::Mesh`]; else
/// splats) and any `others` (e.g. the room's other scans). `angular_spacing_rad` is the LiDAR's
/// point spacing (see [`angular_spacing`]); the LiDAR origin is the frame origin.
pub fn project_visible(
    camera: &Camera,
    camera_from_lidar: ([[f64; 3]; 3], [f64; 3]),
    points_in_lidar: &[[f64; 3]],
    angular_spacing_rad: f64,
    mesh: Option<&ScanMesh>,
    others: &[Surface<'_>],
    params: &VisibilityParams,
) -> Vec<Projected> {
    project_checked(camera, camera_from_lidar, points_in_lidar, angular_spacing_rad, mesh, others, None, params, true)
}

/// Like [`project_visible`], but tests `queries` (points in the same LiDAR frame that are not
/// the scan's own, e.g. another scan's points seen by this scan's camera) against the scan's
/// surface; no back-face or normal tolerance for them (they have no normal here).
#[allow(clippy::too_many_arguments)]
pub fn project_queries(
    camera: &Camera,
    camera_from_lidar: ([[f64; 3]; 3], [f64; 3]),
    points_in_lidar: &[[f64; 3]],
    angular_spacing_rad: f64,
    mesh: Option<&ScanMesh>,
    others: &[Surface<'_>],
    queries: &[[f64; 3]],
    params: &VisibilityParams,
) -> Vec<Projected> {
    project_checked(camera, camera_from_lidar, points_in_lidar, angular_spacing_rad, mesh, others, Some(queries), params, true)
}

#[allow(clippy::too_many_arguments)]
fn project_checked(
    camera: &Camera,
    camera_from_lidar: ([[f64; 3]; 3], [f64; 3]),
    points_in_lidar: &[[f64; 3]],
    angular_spacing_rad: f64,
    mesh: Option<&ScanMesh>,
    others: &[Surface<'_>],
    queries: Option<&[[f64; 3]]>,
    params: &VisibilityParams,
    cull: bool,
) -> Vec<Projected> {
    let (rot, trans) = camera_from_lidar;
    let stage = own_stage(camera, &rot, &trans, points_in_lidar, angular_spacing_rad);
    let query_stage = queries.map(|q| project_stage(camera, &rot, &trans, q, |_, _| 0.0));
    let tested = query_stage.as_ref().unwrap_or(&stage);
    let buffer = fill_buffer(camera, &rot, &trans, &stage, mesh, others, cull.then_some(tested), params);
    let facing = |i: usize| if queries.is_some() { None } else { facing(params, mesh, points_in_lidar, &rot, &trans, i) };
    classify(camera, &buffer, tested, &facing, params)
}

/// Cosine between a scan point's surface normal (its mesh's) and its ray to the camera
/// (`X_C = rot·X_L + trans`); None without a normal or where the test does not use one.
fn facing(
    params: &VisibilityParams,
    mesh: Option<&ScanMesh>,
    points_in_lidar: &[[f64; 3]],
    rot: &[[f64; 3]; 3],
    trans: &[f64; 3],
    i: usize,
) -> Option<f64> {
    let (true, Occluders::Mesh, Some(mesh)) = (params.occlusion, params.occluders, mesh) else { return None };
    // The camera centre in the LiDAR frame: X_C = R·X_L + t = 0.
    let centre: [f64; 3] = std::array::from_fn(|k| -(rot[0][k] * trans[0] + rot[1][k] * trans[1] + rot[2][k] * trans[2]));
    cos_incidence(*mesh.normals.get(i)?, points_in_lidar[i], centre)
}

/// Cosine between a surface normal `n` at `p` and the ray from `p` to `centre` (a camera's);
/// None for a zero normal (none was estimated).
pub fn cos_incidence(n: [f32; 3], p: [f64; 3], centre: [f64; 3]) -> Option<f64> {
    if n == [0.0; 3] {
        return None;
    }
    let v = [centre[0] - p[0], centre[1] - p[1], centre[2] - p[2]];
    let len = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt().max(1e-12);
    Some((n[0] as f64 * v[0] + n[1] as f64 * v[1] + n[2] as f64 * v[2]) / len)
}

/// A surface's own points projected for its buffer, each with its footprint (range × the
/// scan's angular spacing).
fn own_stage(camera: &Camera, rot: &[[f64; 3]; 3], trans: &[f64; 3], points: &[[f64; 3]], angular_spacing_rad: f64) -> Vec<Stage> {
    project_stage(camera, rot, trans, points, |_, p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() * angular_spacing_rad)
}

/// The depth buffer of a scan's own surface (`stage`, `mesh`: with its skirts) and `others`,
/// at a resolution where the scan's typical point spacing is ≥ 2 pixels. With `tested`, the
/// triangles that can hide none of those points are culled.
#[allow(clippy::too_many_arguments)]
fn fill_buffer(
    camera: &Camera,
    rot: &[[f64; 3]; 3],
    trans: &[f64; 3],
    stage: &[Stage],
    mesh: Option<&ScanMesh>,
    others: &[Surface<'_>],
    tested: Option<&[Stage]>,
    params: &VisibilityParams,
) -> DepthBuffer {
    let others: Vec<(Vec<Stage>, Option<&ScanMesh>)> = if params.occlusion {
        others.iter().map(|o| (project_stage(camera, rot, trans, o.points_in_lidar, |i, _| o.spacing_m[i]), o.mesh)).collect()
    } else {
        Vec::new()
    };
    let others: Vec<(&[Stage], Option<&ScanMesh>)> = others.iter().map(|(s, m)| (s.as_slice(), *m)).collect();
    let tested = tested.map(|t| [t]);
    fill_staged(camera, stage, mesh, &others, tested.as_ref().map(|t| t.as_slice()), params)
}

/// The depth buffer's pixel size in image pixels: half the scan's median point spacing in the
/// image (`stage`: its own points projected), at least one; rounded down to whole image
/// pixels for a mesh. Splats are not: a disc of `splat_scale` = 0.8 spacings then has a radius
/// of 1.6 buffer pixels at the median spacing, where whole pixels gave 1.6–3.2 (half spacings
/// of 1–2 image pixels), and an image-based room's views draw four or five discs over each
/// surface (docs/image-based.md, "Throughput").
fn buffer_scale(camera: &Camera, stage: &[Stage], params: &VisibilityParams) -> f64 {
    let half = half_spacing_px(camera, stage);
    match params.occluders {
        Occluders::Splat => half.max(1.0),
        _ => half.floor().max(1.0),
    }
}

/// Half the median spacing in the image of `stage`'s points that fall inside it, pixels (1
/// where none does).
fn half_spacing_px(camera: &Camera, stage: &[Stage]) -> f64 {
    let fx = camera.intrinsics.fx;
    let mut spacing_px: Vec<f64> =
        stage.iter().filter_map(|(px, pc, s)| px.ok().filter(|p| camera.contains(*p)).map(|_| fx * s / pc[2])).collect();
    if spacing_px.is_empty() {
        return 1.0;
    }
    let mid = spacing_px.len() / 2;
    let (_, m, _) = spacing_px.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
    *m / 2.0
}

/// [`fill_buffer`] of surfaces already projected; `tested`: every set of points that will be
/// tested against the buffer (the cull must know them all).
fn fill_staged(
    camera: &Camera,
    stage: &[Stage],
    mesh: Option<&ScanMesh>,
    others: &[(&[Stage], Option<&ScanMesh>)],
    tested: Option<&[&[Stage]]>,
    params: &VisibilityParams,
) -> DepthBuffer {
    if !params.occlusion {
        // No test reads it: neither its pixels nor its scale.
        return DepthBuffer::unread();
    }
    let fx = camera.intrinsics.fx;
    let mut buffer = DepthBuffer::new(camera, buffer_scale(camera, stage, params));
    let cull = tested.and_then(|t| Cull::new(&buffer, camera, t, params)).map(|mut c| {
        c.read_by_silhouettes(&buffer, stage, mesh, fx, params);
        for (st, m) in others {
            c.read_by_silhouettes(&buffer, st, *m, fx, params);
        }
        c
    });
    rasterize(&mut buffer, stage, mesh, true, fx, params, cull.as_ref());
    for (st, m) in others {
        rasterize(&mut buffer, st, *m, false, fx, params, cull.as_ref());
    }
    extend_silhouettes(&mut buffer, stage, mesh, fx, params);
    for (st, m) in others {
        extend_silhouettes(&mut buffer, st, *m, fx, params);
    }
    buffer
}

/// Visibility of projected points against a filled buffer; `facing(i)`: the cosine between
/// point i's surface normal and its ray to the camera, when known.
fn classify(
    camera: &Camera,
    buffer: &DepthBuffer,
    tested: &[Stage],
    facing: &(dyn Fn(usize) -> Option<f64> + Sync),
    params: &VisibilityParams,
) -> Vec<Projected> {
    tested.par_iter().enumerate().map(|(i, (px, pc, _))| classify_one(camera, buffer, px, pc, facing(i), params)).collect()
}

/// [`classify`] of one projected point.
fn classify_one(
    camera: &Camera,
    buffer: &DepthBuffer,
    px: &Result<Pixel, ProjectionReject>,
    pc: &[f64; 3],
    facing: Option<f64>,
    params: &VisibilityParams,
) -> Projected {
    let (fx, scale) = (camera.intrinsics.fx, buffer.scale);
    let back_facing = |c: Option<f64>| matches!((c, params.backface_sin), (Some(c), Some(m)) if c < -m);
    // The point's own depth change per buffer pixel: depth · pixel size · tan(view angle).
    let own_slack = |c: Option<f64>, z: f64| {
        c.map_or(0.0, |c| {
            let c = c.abs().max(MIN_GRAZING_COS);
            params.normal_tolerance * z * scale / fx * (1.0 - c * c).sqrt() / c
        })
    };
    let (pixel, visibility) = match px {
        Err(ProjectionReject::Behind) => (None, Visibility::Behind),
        Err(ProjectionReject::BeyondTurningPoint) => (None, Visibility::BeyondTurningPoint),
        Err(ProjectionReject::OutOfImage) => (None, Visibility::OutOfImage),
        Ok(p) if !camera.contains(*p) => (None, Visibility::OutOfImage),
        Ok(p) if !params.occlusion => (Some(*p), Visibility::Visible),
        Ok(p) if back_facing(facing) => (Some(*p), Visibility::Occluded),
        Ok(p) => {
            let (nearest, slack) = buffer.at(*p);
            let tol = params.abs_tolerance_m + params.rel_tolerance * pc[2] + slack.max(own_slack(facing, pc[2]));
            let vis = if pc[2] <= nearest + tol { Visibility::Visible } else { Visibility::Occluded };
            (Some(*p), vis)
        }
    };
    let mut same_surface = 0u8;
    if let (Some(p), Visibility::Visible, true) = (pixel, visibility, params.surface_taps) {
        let (c0, r0) = (crate::floor_f64(p.u), crate::floor_f64(p.v));
        for (bit, (dc, dr)) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)].into_iter().enumerate() {
            let q = Pixel { u: c0 + dc, v: r0 + dr };
            let ok = !params.occlusion || {
                let (nearest, slack) = buffer.at(q);
                let tol = params.abs_tolerance_m + params.rel_tolerance * pc[2] + slack;
                !nearest.is_finite() || (nearest - pc[2]).abs() <= tol
            };
            if ok {
                same_surface |= 1 << bit;
            }
        }
    }
    Projected { pixel, visibility, point_in_camera: *pc, same_surface }
}

/// Another scan's surface as one view of the room tests it: the part of it that can occlude
/// there ([`SurfacePart`], in the view's LiDAR frame, with each point's index in its own scan)
/// and its points on no triangle, which occlude nothing but are tested too.
#[derive(Debug, Clone, Default)]
pub struct RoomPart {
    /// The occluding part (its points are tested as well).
    pub part: SurfacePart,
    /// Points of that scan on no triangle: index among its points, position in the view's
    /// LiDAR frame.
    pub loose: Vec<(u32, [f64; 3])>,
}

/// What one view sees of the whole room (see [`test_room_view`]).
#[derive(Debug, Clone)]
pub struct RoomViewTest<T> {
    /// The view's own points, as [`project_visible`] with the parts as others tests them.
    pub own: Vec<Projected>,
    /// Per part, what `keep` gave for the points the view sees, with their index in their scan.
    pub seen: Vec<Vec<(u32, T)>>,
}

/// One camera of an image-based room (or of a room's scan with room occluders and fusion)
/// against the whole room's surface: its own scan's surface (`points_in_lidar`, `mesh`) and
/// `parts`, drawn once into one depth buffer that tests every point of the room. The scan's
/// own points are tested as [`project_visible`] tests them (with normals); the parts' points
/// as [`project_queries`] tests its queries (no normals), and
/// `keep(projection)` is asked of each one the camera sees. Each point is
/// projected once, for drawing and testing alike, and with every tested point known the
/// triangles that hide none of them are not drawn (the result is the same).
#[allow(clippy::too_many_arguments)]
pub fn test_room_view<T: Send>(
    camera: &Camera,
    camera_from_lidar: ([[f64; 3]; 3], [f64; 3]),
    points_in_lidar: &[[f64; 3]],
    angular_spacing_rad: f64,
    mesh: Option<&ScanMesh>,
    parts: &[RoomPart],
    params: &VisibilityParams,
    keep: impl Fn(&Projected) -> Option<T> + Sync,
) -> RoomViewTest<T> {
    let (rot, trans) = camera_from_lidar;
    let stage = own_stage(camera, &rot, &trans, points_in_lidar, angular_spacing_rad);
    let staged: Vec<(Vec<Stage>, Vec<Stage>)> = parts
        .iter()
        .map(|p| {
            let part = project_stage(camera, &rot, &trans, &p.part.points_in_lidar, |i, _| p.part.spacing_m[i]);
            let loose = p.loose.iter().map(|(_, q)| {
                let pc = apply_parts(&rot, &trans, *q);
                (camera.project_unbounded(pc), pc, 0.0)
            });
            (part, loose.collect())
        })
        .collect();
    let others: Vec<(&[Stage], Option<&ScanMesh>)> =
        staged.iter().zip(parts).map(|((s, _), p)| (s.as_slice(), p.part.mesh.as_ref())).collect();
    let tested: Vec<&[Stage]> =
        std::iter::once(stage.as_slice()).chain(staged.iter().flat_map(|(a, b)| [a.as_slice(), b.as_slice()])).collect();
    let buffer = fill_staged(camera, &stage, mesh, &others, Some(&tested), params);
    let own = classify(camera, &buffer, &stage, &|i| facing(params, mesh, points_in_lidar, &rot, &trans, i), params);
    let seen = staged
        .par_iter()
        .zip(parts)
        .map(|((part, loose), p)| {
            let sources = p.part.source.iter().copied().chain(p.loose.iter().map(|(i, _)| *i));
            part.iter()
                .chain(loose)
                .zip(sources)
                .filter_map(|((px, pc, _), i)| {
                    let p = classify_one(camera, &buffer, px, pc, None, params);
                    if p.visibility != Visibility::Visible {
                        return None;
                    }
                    keep(&p).map(|t| (i, t))
                })
                .collect()
        })
        .collect();
    RoomViewTest { own, seen }
}

/// A room member's points as [`splat_room_view`] reads them: in Morton order (so that a run
/// of them is compact in space and read in one sweep), each with its index in its scan and
/// its spacing, and the runs of [`CHUNK_LEN`] over them with their bounds.
#[derive(Debug, Clone, Default)]
pub struct SplatCloud {
    /// Points, the scan's own frame, in Morton order.
    pub points: Vec<[f64; 3]>,
    /// Their spacing (metres, as their own scan sampled them).
    pub spacing_m: Vec<f64>,
    /// Each one's index among its scan's points.
    pub source: Vec<u32>,
    /// Runs over these arrays.
    pub runs: Vec<Chunk>,
}

impl SplatCloud {
    /// The cloud of a scan's points and spacings.
    pub fn of(points: &[[f64; 3]], spacing_m: &[f64]) -> SplatCloud {
        let c = chunks(points, spacing_m, None);
        let source = c.order;
        SplatCloud {
            points: source.iter().map(|&i| points[i as usize]).collect(),
            spacing_m: source.iter().map(|&i| spacing_m.get(i as usize).copied().unwrap_or(0.0)).collect(),
            source,
            runs: c.runs,
        }
    }
}

/// Another member of a room as [`splat_room_view`] reads it: its cloud and the transform from
/// its frame into the view's LiDAR frame.
#[derive(Debug, Clone, Copy)]
pub struct SplatMember<'a> {
    /// Its points.
    pub cloud: &'a SplatCloud,
    /// Its frame into the view's LiDAR frame.
    pub lidar_from_member: Transform<Lidar, Lidar>,
}

/// A disc of `radius` buffer pixels (of `scale` image pixels each) as a share of the depth
/// (`x / z`), twice over for the lens's local stretch; `fmin` the smaller focal length.
fn disc_share(radius: f64, scale: f64, fmin: f64) -> f64 {
    2.0 * radius * scale / fmin
}

/// Whether a disc of `reach_px` image pixels around `px` reaches a `width` × `height` image
/// (a pixel's square, not only its centre).
fn reaches_image(px: &Pixel, reach_px: f64, width: f64, height: f64) -> bool {
    px.u >= -0.5 - reach_px && px.u <= width - 0.5 + reach_px && px.v >= -0.5 - reach_px && px.v <= height - 0.5 + reach_px
}

/// One member's point that reaches into the view: index, pixel, camera-frame position.
type Splat = (u32, Pixel, [f64; 3]);

/// [`test_room_view`] with splat occluders ([`Occluders::Splat`]): the room's surface is a
/// disc around each of its points, so no mesh, no runs of triangles and no loose points are
/// needed. A member's runs of points that the view's frustum (widened by the largest disc)
/// cannot hold are passed over whole; each other point goes through one transform into the
/// camera and a test of its direction against the widened frustum before the lens model, and
/// is kept when its disc reaches into the image. The view's own points and those are splatted
/// (each as it is found, so the members' points are read once before the test), then tested
/// against that buffer: the own points as [`project_visible`] tests them with splats (every
/// point, with its projection), the members' in `seen`, in `members`' order.
#[allow(clippy::too_many_arguments)]
pub fn splat_room_view<T: Send>(
    camera: &Camera,
    camera_from_lidar: Transform<CameraFrame, Lidar>,
    points_in_lidar: &[[f64; 3]],
    angular_spacing_rad: f64,
    members: &[SplatMember<'_>],
    params: &VisibilityParams,
    keep: impl Fn(&Projected) -> Option<T> + Sync,
) -> RoomViewTest<T> {
    let (rot, trans) = camera_from_lidar.matrix_parts();
    let stage = own_stage(camera, &rot, &trans, points_in_lidar, angular_spacing_rad);
    let scale = buffer_scale(camera, &stage, params);
    let fx = camera.intrinsics.fx;
    let disc = |pc: &[f64; 3], s: f64| (params.splat_scale * fx * s / pc[2] / scale).clamp(0.5, params.max_splat_px);
    let (w, h) = (camera.intrinsics.width as f64, camera.intrinsics.height as f64);
    // Without occlusion only the points inside the image matter; with it, those whose disc
    // (`r` buffer pixels) reaches a buffer pixel.
    let reaches = |px: &Pixel, r: f64| reaches_image(px, if params.occlusion { r * scale } else { 0.0 }, w, h);
    // The widest disc widens the frustum the runs are culled by, each point's own disc the
    // test of that point.
    let fmin = camera.intrinsics.fx.abs().min(camera.intrinsics.fy.abs()).max(1e-9);
    let share = |r: f64| if params.occlusion { disc_share(r, scale, fmin) } else { 0.0 };
    let base = Frustum::of(camera, (rot, trans));
    let frustum = base.map(|f| f.widened(share(params.max_splat_px)));
    let mut buffer = DepthBuffer::new(camera, scale);
    let mut draw = |px: &Pixel, pc: &[f64; 3], r: f64, s: f64| {
        if params.occlusion {
            buffer.splat(*px, pc[2], r, params.spacing_tolerance * s, None);
        }
    };
    for (px, pc, s) in &stage {
        if let Ok(px) = px {
            draw(px, pc, disc(pc, *s), *s);
        }
    }
    // One member after another, as the discs are drawn in that order (the views of a room are
    // tested side by side: there is no core to spare inside one). The runs the frustum may
    // hold, per member, and room for all their points in one array (no growing, and one
    // allocation per view rather than one per member).
    let runs: Vec<Vec<std::ops::Range<usize>>> = members
        .iter()
        .map(|m| {
            let (lr, lt) = m.lidar_from_member.matrix_parts();
            let cloud = m.cloud;
            cloud
                .runs
                .iter()
                .filter(|run| frustum.as_ref().is_none_or(|f| f.may_hold(&apply_parts(&lr, &lt, run.centre), run.radius_m, 0.0)))
                .map(|run| run.start as usize..(run.end as usize).min(cloud.points.len()))
                .filter(|r| r.start < r.end)
                .collect()
        })
        .collect();
    let mut out: Vec<Splat> = Vec::with_capacity(runs.iter().flatten().map(|r| r.len()).sum());
    // Where each member's points begin in `out`, and one past the last's.
    let mut bounds = Vec::with_capacity(members.len() + 1);
    for (m, runs) in members.iter().zip(runs) {
        bounds.push(out.len());
        let (r, t) = (camera_from_lidar * m.lidar_from_member).matrix_parts();
        let cloud = m.cloud;
        for range in runs {
            for ((p, &s), &i) in cloud.points[range.clone()].iter().zip(&cloud.spacing_m[range.clone()]).zip(&cloud.source[range]) {
                let c = apply_parts(&r, &t, *p);
                if !(c[2] > 0.0) {
                    continue;
                }
                let r = disc(&c, s);
                if !base.as_ref().is_none_or(|f| f.reaches_in_camera(&c, share(r))) {
                    continue;
                }
                if let Ok(px) = camera.project_unbounded(c) {
                    if reaches(&px, r) {
                        draw(&px, &c, r, s);
                        out.push((i, px, c));
                    }
                }
            }
        }
    }
    bounds.push(out.len());
    let own = classify(camera, &buffer, &stage, &|_| None, params);
    let seen = bounds
        .par_windows(2)
        .map(|b| {
            let part = &out[b[0]..b[1]];
            // Room for all (most are seen) rather than growing by copies.
            let mut seen: Vec<(u32, T)> = Vec::with_capacity(part.len());
            seen.extend(part.iter().filter_map(|(i, px, pc)| {
                let p = classify_one(camera, &buffer, &Ok(*px), pc, None, params);
                if p.visibility != Visibility::Visible {
                    return None;
                }
                keep(&p).map(|t| (*i, t))
            }));
            seen
        })
        .collect();
    RoomViewTest { own, seen }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_splat_covers_the_pixels_whose_centre_is_in_its_disc() {
        // Against the test of every pixel of the buffer (dx = x + 0.5 − u, as written): the
        // same texels and planes, bit for bit, over random discs (tiny to large, on and off
        // the buffer's edges, on pixel centres), with and without the `behind` rule, in a
        // buffer of discs alone and in one a triangle wrote first.
        let cam = Camera::new(
            crate::camera::Intrinsics { width: 64, height: 48, fx: 60.0, fy: 60.0, cx: 31.5, cy: 23.5 },
            crate::camera::LensModel::Pinhole,
        )
        .unwrap();
        let mut rng = crate::rng::XorShift::new(29);
        for with_plane in [false, true] {
            let fresh = || {
                let mut b = DepthBuffer::new(&cam, 1.0);
                if with_plane {
                    b.write(5, 5, 3.0, 0.1, [0.2, -0.1]);
                }
                b
            };
            let (mut fast, mut slow) = (fresh(), fresh());
            for k in 0..20_000 {
                let px = if k % 7 == 0 {
                    Pixel { u: rng.below(70) as f64 - 3.0, v: rng.below(54) as f64 - 3.0 }
                } else {
                    Pixel { u: rng.unit() * 76.0 - 6.0, v: rng.unit() * 60.0 - 6.0 }
                };
                let radius = match k % 5 {
                    0 => 0.5,
                    1 => rng.unit() * 0.7 + 0.5,
                    2 => (rng.below(6) + 1) as f64,
                    _ => rng.unit() * 6.0 + 0.5,
                };
                let z = 1.0 + rng.unit() * 10.0;
                let behind = (k % 3 == 0).then_some(rng.unit());
                fast.splat(px, z, radius, 0.01, behind);
                let (bu, bv) = slow.to_buf(px);
                for y in 0..slow.height {
                    for x in 0..slow.width {
                        let (dx, dy) = (x as f64 + 0.5 - bu, y as f64 + 0.5 - bv);
                        let i = (y * slow.width + x) as usize;
                        let t = slow.texels[i];
                        let hidden = behind.is_some_and(|j| t.depth.is_finite() && t.depth as f64 <= z + j);
                        if dx * dx + dy * dy <= radius * radius && !hidden && (z as f32) < t.depth {
                            slow.texels[i] = Texel { depth: z as f32, slack: 0.01 };
                            if let Some(g) = slow.gradients.get_mut(i) {
                                *g = [0.0; 2];
                            }
                        }
                    }
                }
                if k % 1000 == 999 {
                    let bits = |b: &DepthBuffer| {
                        let t: Vec<_> = b.texels.iter().map(|t| (t.depth.to_bits(), t.slack.to_bits())).collect();
                        (t, b.gradients.iter().map(|g| g.map(f32::to_bits)).collect::<Vec<_>>())
                    };
                    assert_eq!(bits(&fast), bits(&slow), "after {k} discs");
                    (fast, slow) = (fresh(), fresh());
                }
            }
        }
    }

    #[test]
    fn the_grazing_cosine_has_its_digits() {
        assert_eq!(MIN_GRAZING_COS.to_bits(), (1.0 / MAX_GRAZING_TAN.hypot(1.0)).to_bits());
    }

    #[test]
    fn polynomial_atan2_is_atan2_to_1e_11() {
        let mut rng = crate::rng::XorShift::new(7);
        let mut worst = 0.0f64;
        for _ in 0..200_000 {
            let (y, x) = (rng.unit() * 2.0 - 1.0, rng.unit() * 2.0 - 1.0);
            let scale = 10f64.powi(rng.below(12) as i32 - 6);
            worst = worst.max((atan2_poly(y * scale, x * scale) - (y * scale).atan2(x * scale)).abs());
        }
        assert!(worst < 1e-11, "worst {worst:e}");
        for (y, x) in [
            (0.0, 0.0),
            (-0.0, 0.0),
            (0.0, -0.0),
            (-0.0, -0.0),
            (0.0, -1.0),
            (-0.0, -1.0),
            (1.0, 0.0),
            (-1.0, 0.0),
            (1.0, 1.0),
            (-1.0, -1.0),
        ] {
            let (a, b) = (atan2_poly(y, x), f64::atan2(y, x));
            assert!((a - b).abs() < 1e-15 && a.is_sign_negative() == b.is_sign_negative(), "atan2({y}, {x}): {a} against {b}");
        }
    }

    #[test]
    fn spacing_takes_the_cells_of_the_exact_angles() {
        // Scans of random directions and ranges, and directions placed on the cell borders of
        // 1°, 2°, 4° … (polar and azimuth on whole degrees, the poles, signed zeros): the
        // spacing is bit for bit that of acos/atan2 everywhere.
        let mut rng = crate::rng::XorShift::new(11);
        for scan in 0..6 {
            let n = 500 + 4000 * scan;
            let mut pts: Vec<[f64; 3]> = (0..n)
                .map(|_| {
                    let (z, phi, r) = (rng.unit() * 2.0 - 1.0, (rng.unit() * 2.0 - 1.0) * std::f64::consts::PI, 0.5 + 10.0 * rng.unit());
                    let s = (1.0 - z * z).sqrt();
                    [r * s * phi.cos(), r * s * phi.sin(), r * z]
                })
                .collect();
            for k in 0..360 {
                let (theta, phi) = (((k % 180) as f64).to_radians(), ((k as f64) - 180.0).to_radians());
                pts.push([theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos()]);
            }
            pts.extend([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [-1.0, -0.0, 0.0], [-1.0, 0.0, 0.0], [-0.0, -0.0, 2.0]]);
            assert_eq!(angular_spacing(&pts).to_bits(), spacing_of(&pts, 0.5).to_bits(), "scan {scan}");
        }
    }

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

#[cfg(test)]
mod edge_tests {
    use super::*;
    use crate::camera::{Intrinsics, LensModel};
    use crate::sampling::bilinear_taps;

    /// A wall at 4 m and a near board at 2 m covering x < 0: a wall point just right of the
    /// board's silhouette must not blend the board's pixels.
    #[test]
    fn bilinear_mask_excludes_the_occluder() {
        let cam =
            Camera::new(Intrinsics { width: 200, height: 200, fx: 200.0, fy: 200.0, cx: 99.5, cy: 99.5 }, LensModel::Pinhole).unwrap();
        let step = 0.004;
        let mut pts = Vec::new();
        for i in -100..=100 {
            for j in -100..=100 {
                let (a, b) = (i as f64 * step, j as f64 * step);
                if a < 0.0 {
                    pts.push([a * 2.0, b * 2.0, 2.0]);
                } else {
                    pts.push([a * 4.0, b * 4.0, 4.0]);
                }
            }
        }
        // One wall point behind the board (as another scan would have seen it).
        pts.push([-0.4, 0.1, 4.0]);
        let spacing = angular_spacing(&pts);
        let mesh = scan_mesh(&pts, spacing, DEFAULT_MAX_EDGE_SPACINGS);
        let ident = ([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], [0.0; 3]);
        let out = project_visible(&cam, ident, &pts, spacing, Some(&mesh), &[], &VisibilityParams::default());
        // Wall points whose bilinear footprint straddles the silhouette (u just right of cx).
        let mut checked = 0;
        for (p, o) in pts.iter().zip(&out) {
            let Some(px) = o.pixel else { continue };
            if p[2] == 4.0 && o.visibility == Visibility::Visible && px.u > 99.5 && px.u < 101.0 {
                let taps = bilinear_taps(px, 200, 200, o.same_surface).unwrap();
                for (i, w) in taps {
                    if w > 0.0 {
                        assert!((i % 200) as f64 >= 100.0, "blends column {} at {px:?}", i % 200);
                    }
                }
                checked += 1;
            }
        }
        assert!(checked > 10, "{checked}");
        // The board hides the wall behind it.
        assert_eq!(out.last().unwrap().visibility, Visibility::Occluded);
        // Without the taps: the same pixels, depths and visibility, and no mask.
        let params = VisibilityParams { surface_taps: false, ..Default::default() };
        let bare = project_visible(&cam, ident, &pts, spacing, Some(&mesh), &[], &params);
        assert!(out.iter().any(|o| o.same_surface != 0));
        for (a, b) in out.iter().zip(&bare) {
            assert_eq!((a.pixel, a.visibility, a.point_in_camera), (b.pixel, b.visibility, b.point_in_camera));
            assert_eq!(b.same_surface, 0);
        }
    }
}

#[cfg(test)]
mod surface_tests {
    use super::*;
    use crate::camera::{Intrinsics, LensModel};

    fn camera() -> Camera {
        Camera::new(Intrinsics { width: 400, height: 400, fx: 400.0, fy: 400.0, cx: 199.5, cy: 199.5 }, LensModel::Pinhole).unwrap()
    }

    /// Rays on a 0.25° grid over ±`half`° hitting the plane n·X = 1.
    fn plane_scan(n: [f64; 3], half: f64) -> Vec<[f64; 3]> {
        let step = 0.25_f64.to_radians();
        let k = (half / 0.25) as i64;
        let mut pts = Vec::new();
        for i in -k..=k {
            for j in -k..=k {
                let d = [(i as f64 * step).tan(), (j as f64 * step).tan(), 1.0];
                let dn = n[0] * d[0] + n[1] * d[1] + n[2] * d[2];
                if dn > 1e-3 {
                    pts.push(d.map(|c| c / dn));
                }
            }
        }
        pts
    }

    /// A surface seen at ≈ 84° incidence has mesh edges far longer than `max_edge_spacings`
    /// spacings: its triangles are dropped, yet it must stay opaque. Points behind it (as
    /// another scan would add them) are hidden with skirts; without, holes let some through.
    #[test]
    fn grazing_surfaces_stay_opaque_through_skirts() {
        // Plane z = 2 + 20·x, i.e. (−10, 0, 0.5)·X = 1.
        let mut pts = plane_scan([-10.0, 0.0, 0.5], 8.0);
        let n_surface = pts.len();
        for i in -10..=10 {
            for j in -10..=10 {
                pts.push([i as f64 * 0.002, j as f64 * 0.01, 4.0]);
            }
        }
        let spacing = angular_spacing(&pts[..n_surface]);
        let mesh = scan_mesh(&pts[..n_surface], spacing, DEFAULT_MAX_EDGE_SPACINGS);
        assert!(mesh.skirts.len() > 1000, "{} kept, {} skirts", mesh.triangles.len(), mesh.skirts.len());
        let ident = ([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], [0.0; 3]);
        let hidden = |skirts: bool| {
            let params = VisibilityParams { skirts, ..VisibilityParams::default() };
            let out = project_visible(&camera(), ident, &pts, spacing, Some(&mesh), &[], &params);
            out[n_surface..].iter().filter(|o| o.visibility == Visibility::Occluded).count()
        };
        let n_behind = pts.len() - n_surface;
        assert_eq!(hidden(true), n_behind);
        assert!(hidden(false) < n_behind * 9 / 10, "{} of {n_behind} hidden without skirts", hidden(false));
    }

    /// A wall that faces the LiDAR, seen by a camera behind its plane: every point hidden by
    /// the wall itself; with the back-face test off, the depth buffer alone cannot tell.
    #[test]
    fn back_faces_are_hidden() {
        let pts = plane_scan([0.0, 0.0, 0.5], 6.0); // z = 2
        let spacing = angular_spacing(&pts);
        let mesh = scan_mesh(&pts, spacing, DEFAULT_MAX_EDGE_SPACINGS);
        assert!(mesh.normals.iter().all(|n| n[2] < -0.99), "normals turn towards the LiDAR");
        // Camera at (0, 0, 4) looking back along −z: X_C = R·X_L + t with R = diag(−1, 1, −1).
        let rot = [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]];
        let pose = (rot, [0.0, 0.0, 4.0]);
        let run = |backface_sin| {
            let params = VisibilityParams { backface_sin, ..VisibilityParams::default() };
            project_visible(&camera(), pose, &pts, spacing, Some(&mesh), &[], &params)
        };
        let on = run(Some(0.0));
        assert!(on.iter().filter(|o| o.visibility.inside()).count() > 1000);
        assert!(on.iter().all(|o| o.visibility != Visibility::Visible));
        assert!(run(None).iter().filter(|o| o.visibility == Visibility::Visible).count() > 1000);
    }
}

#[cfg(test)]
mod cull_tests {
    use super::*;
    use crate::camera::{BrownConrady, Intrinsics, LensModel};

    /// First hit of the ray `t·d` (t > 0) in a scene of a back wall, a floor seen at a grazing
    /// angle, two boxes in front of the wall and a pole (a thin box) nearer still.
    pub(super) fn hit(d: [f64; 3]) -> Option<f64> {
        hit_from([0.0; 3], d)
    }

    /// First hit of the ray `o + t·d` (t > 0) in the same scene.
    pub(super) fn hit_from(o: [f64; 3], d: [f64; 3]) -> Option<f64> {
        let mut best = f64::INFINITY;
        let mut plane = |axis: usize, at: f64| {
            if d[axis].abs() > 1e-9 {
                let t = (at - o[axis]) / d[axis];
                if t > 0.0 {
                    best = best.min(t);
                }
            }
        };
        plane(2, 5.0); // wall z = 5
        plane(1, 1.2); // floor y = 1.2 (y down)
        for (lo, hi) in [([-0.6, -0.2, 2.0], [0.1, 0.6, 2.6]), ([0.4, 0.3, 3.4], [1.2, 1.2, 4.0]), ([-0.05, -1.0, 1.2], [0.0, 1.2, 1.25])] {
            if let Some(t) = ray_box(o, d, lo, hi) {
                best = best.min(t);
            }
        }
        best.is_finite().then_some(best)
    }

    /// Where the ray `o + t·d` (t > 0) enters the box `lo`–`hi` (slab test).
    pub(super) fn ray_box(o: [f64; 3], d: [f64; 3], lo: [f64; 3], hi: [f64; 3]) -> Option<f64> {
        let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
        for k in 0..3 {
            if d[k].abs() < 1e-12 {
                if !(lo[k]..=hi[k]).contains(&o[k]) {
                    return None;
                }
                continue;
            }
            let (a, b) = ((lo[k] - o[k]) / d[k], (hi[k] - o[k]) / d[k]);
            t0 = t0.max(a.min(b));
            t1 = t1.min(a.max(b));
        }
        (t0 <= t1 && t0 > 0.0).then_some(t0)
    }

    /// The points a LiDAR at the origin samples on a grid of `step`° over ±`half`° (first
    /// hits of `hit`, each range moved by `noise(range)`).
    pub(super) fn grid_scan(
        half: f64,
        step: f64,
        hit: impl Fn([f64; 3]) -> Option<f64>,
        mut noise: impl FnMut(f64) -> f64,
    ) -> Vec<[f64; 3]> {
        let k = (half / step) as i64;
        let step = step.to_radians();
        let mut pts = Vec::new();
        for i in -k..=k {
            for j in -k..=k {
                let (a, b) = (i as f64 * step, j as f64 * step);
                let d = [a.sin() * b.cos(), b.sin(), a.cos() * b.cos()];
                if let Some(t) = hit(d) {
                    let t = noise(t);
                    pts.push(d.map(|c| c * t));
                }
            }
        }
        pts
    }

    /// A scan on a 0.3° grid over ±`half`°, ranges with noise of `noise` metres.
    pub(super) fn scene(half: f64, noise: f64, seed: u64) -> Vec<[f64; 3]> {
        let mut rng = crate::rng::XorShift::new(seed);
        grid_scan(half, 0.3, hit, |t| t + noise * (rng.unit() * 2.0 - 1.0))
    }

    /// Leaving out the triangles that hide nothing changes no point's projection: cameras 8
    /// and 25 cm (and more) off the LiDAR, turned, with and without distortion, on a scene
    /// of occluders, grazing surfaces and range noise; the tolerances varied.
    #[test]
    fn culled_triangles_change_no_test() {
        let intrinsics = Intrinsics { width: 640, height: 480, fx: 520.0, fy: 520.0, cx: 319.5, cy: 239.5 };
        let lenses = [LensModel::Pinhole, LensModel::BrownConrady(BrownConrady { k: [-0.28, 0.09, 0.0, 0.0, 0.0, 0.0], p: [1e-3, -5e-4] })];
        let (c, s) = (0.05f64.cos(), 0.05f64.sin());
        let poses = [
            ([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], [-0.08, 0.0, 0.0]),
            ([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]], [0.25, -0.05, 0.02]),
            ([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]], [0.1, 0.4, -0.1]),
        ];
        let mut drawn_share = Vec::new();
        for (seed, noise) in [(1, 0.0), (2, 0.003), (3, 0.01)] {
            let pts = scene(30.0, noise, seed);
            let spacing = angular_spacing(&pts);
            let mesh = scan_mesh(&pts, spacing, DEFAULT_MAX_EDGE_SPACINGS);
            for lens in &lenses {
                let cam = Camera::new(intrinsics, *lens).unwrap();
                for pose in poses {
                    for params in [
                        VisibilityParams { surface_taps: false, ..Default::default() },
                        VisibilityParams { surface_taps: false, abs_tolerance_m: 0.005, rel_tolerance: 0.0, ..Default::default() },
                        VisibilityParams { surface_taps: false, gradient_tolerance: 0.75, skirts: false, ..Default::default() },
                    ] {
                        let run = |cull| {
                            DRAWN.with(|d| d.set(0));
                            let out = project_checked(&cam, pose, &pts, spacing, Some(&mesh), &[], None, &params, cull);
                            (out, DRAWN.with(|d| d.get()))
                        };
                        let ((with, drawn), (without, all)) = (run(true), run(false));
                        drawn_share.push(drawn as f64 / all as f64);
                        assert_eq!(with, without, "seed {seed}, pose {pose:?}, {params:?}");
                        let occluded = with.iter().filter(|p| p.visibility == Visibility::Occluded).count();
                        assert!(occluded > 100, "{occluded} occluded: the scene must test occlusion");
                    }
                }
            }
        }
        // Most triangles hide nothing; those that do lie near the occluders' silhouettes.
        let mean = drawn_share.iter().sum::<f64>() / drawn_share.len() as f64;
        eprintln!("drawn {mean:.3} of the triangles");
        assert!(mean < 0.6, "drawn {mean:.2} of the triangles ({drawn_share:?})");
    }
}

#[cfg(test)]
mod room_view_tests {
    use super::cull_tests::scene;
    use super::*;
    use crate::camera::{BrownConrady, Intrinsics, LensModel};

    /// One view's test of the room answers as the per-call projections do: its own points as
    /// `project_visible` with the part of the other scan's surface the frustum takes (which
    /// occludes as all its triangles do), the other scan's points (those of the part, plus
    /// those on no triangle) as `project_queries`.
    #[test]
    fn a_room_view_tests_as_each_projection_does() {
        let intrinsics = Intrinsics { width: 640, height: 480, fx: 520.0, fy: 520.0, cx: 319.5, cy: 239.5 };
        let cam = Camera::new(intrinsics, LensModel::BrownConrady(BrownConrady { k: [-0.2, 0.05, 0.0, 0.0, 0.0, 0.0], p: [5e-4, -3e-4] }))
            .unwrap();
        let own = scene(30.0, 0.002, 4);
        let spacing = angular_spacing(&own);
        let mesh = scan_mesh(&own, spacing, DEFAULT_MAX_EDGE_SPACINGS);
        // Another scan of the same scene from 0.3 m aside, wider than the camera sees, and its
        // points in this frame.
        let other = scene(40.0, 0.002, 5);
        let other_mesh = scan_mesh(&other, angular_spacing(&other), DEFAULT_MAX_EDGE_SPACINGS);
        let shift = ([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], [0.3, 0.0, 0.05]);
        let other_here: Vec<[f64; 3]> = other.iter().map(|p| apply_parts(&shift.0, &shift.1, *p)).collect();
        let other_spacing: Vec<f64> = other.iter().map(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() * spacing).collect();
        let mut on_triangle = vec![false; other.len()];
        other_mesh.triangles.iter().flatten().for_each(|&i| on_triangle[i as usize] = true);
        let pose = ([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], [-0.08, 0.03, 0.0]);
        let frustum = Frustum::of(&cam, pose);
        let other_chunks = chunks(&other, &other_spacing, Some(&other_mesh));
        for params in [VisibilityParams::default(), VisibilityParams { surface_taps: false, ..Default::default() }] {
            let part = SurfacePart::outside(
                None,
                frustum.as_ref(),
                params.max_edge_spacings,
                shift,
                &other,
                &other_spacing,
                Some(&other_mesh),
                Some(&other_chunks),
            );
            assert!(
                part.points_in_lidar.len() < other.len() * 9 / 10,
                "the frustum takes part of the other scan: {} of {}",
                part.points_in_lidar.len(),
                other.len()
            );
            let loose: Vec<(u32, [f64; 3])> = (0..other.len()).filter(|&i| !on_triangle[i]).map(|i| (i as u32, other_here[i])).collect();
            let room = [RoomPart { part, loose }];
            let whole = SurfacePart::outside(None, None, params.max_edge_spacings, shift, &other, &other_spacing, Some(&other_mesh), None);
            let test = test_room_view(&cam, pose, &own, spacing, Some(&mesh), &room, &params, |p| Some(*p));
            // The frustum's part occludes as all of the other scan's triangles do.
            let surfaces = [room[0].part.surface()];
            let each = project_visible(&cam, pose, &own, spacing, Some(&mesh), &surfaces, &params);
            assert_eq!(each, project_visible(&cam, pose, &own, spacing, Some(&mesh), &[whole.surface()], &params));
            assert_eq!(test.own, each);
            assert!(test.own.iter().filter(|p| p.visibility == Visibility::Occluded).count() > 100);
            let each = project_queries(&cam, pose, &own, spacing, Some(&mesh), &surfaces, &other_here, &params);
            let expected: Vec<(u32, Projected)> =
                each.into_iter().enumerate().filter(|(_, p)| p.visibility == Visibility::Visible).map(|(i, p)| (i as u32, p)).collect();
            let mut seen = test.seen[0].clone();
            seen.sort_by_key(|(i, _)| *i);
            assert_eq!(seen, expected);
            assert!(seen.len() > 100 && seen.len() < other.len() / 2);
        }
    }

    /// With splat occluders, a view's test of the room (runs of the other scan's points in
    /// Morton order, the frustum's test first) calls the same points visible as the per-call
    /// projections against every point of the other scan, and keeps what they keep.
    #[test]
    fn a_splat_room_view_tests_as_the_splat_projections_do() {
        let intrinsics = Intrinsics { width: 320, height: 240, fx: 260.0, fy: 260.0, cx: 159.5, cy: 119.5 };
        let cam = Camera::new(intrinsics, LensModel::BrownConrady(BrownConrady { k: [-0.2, 0.05, 0.0, 0.0, 0.0, 0.0], p: [5e-4, -3e-4] }))
            .unwrap();
        let own = scene(30.0, 0.002, 4);
        let spacing = angular_spacing(&own);
        // Another scan of the scene, wider than the camera sees, 0.3 m aside and turned 10°.
        let other = scene(40.0, 0.002, 5);
        let (c, s) = (10f64.to_radians().cos(), 10f64.to_radians().sin());
        let shift = ([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]], [0.3, 0.0, 0.05]);
        let lidar_from_member = Transform::<Lidar, Lidar>::from_rotation_translation(shift.0, shift.1).unwrap();
        let other_here: Vec<[f64; 3]> = other.iter().map(|p| apply_parts(&shift.0, &shift.1, *p)).collect();
        let other_spacing: Vec<f64> = other.iter().map(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() * spacing).collect();
        let cloud = SplatCloud::of(&other, &other_spacing);
        let pose = ([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], [-0.08, 0.03, 0.0]);
        for occlusion in [true, false] {
            let params = VisibilityParams { occlusion, occluders: Occluders::Splat, surface_taps: false, ..Default::default() };
            let member = [SplatMember { cloud: &cloud, lidar_from_member }];
            let camera_from_lidar = Transform::<CameraFrame, Lidar>::from_rotation_translation(pose.0, pose.1).unwrap();
            let test = splat_room_view(&cam, camera_from_lidar, &own, spacing, &member, &params, |p| Some(p.visibility));
            let surfaces = [Surface { points_in_lidar: &other_here, spacing_m: &other_spacing, mesh: None }];
            let each = project_visible(&cam, pose, &own, spacing, None, &surfaces, &params);
            let vis = |v: &[Projected]| v.iter().map(|p| p.visibility).collect::<Vec<_>>();
            assert_eq!(vis(&test.own), vis(&each));
            let queries = project_queries(&cam, pose, &own, spacing, None, &surfaces, &other_here, &params);
            let expected: Vec<u32> =
                queries.iter().enumerate().filter(|(_, p)| p.visibility == Visibility::Visible).map(|(i, _)| i as u32).collect();
            let mut seen: Vec<u32> = test.seen[0]
                .iter()
                .map(|(i, v)| {
                    assert_eq!(*v, Visibility::Visible);
                    *i
                })
                .collect();
            seen.sort_unstable();
            assert_eq!(seen, expected);
            if occlusion {
                assert!(test.own.iter().filter(|p| p.visibility == Visibility::Occluded).count() > 100);
                assert!(seen.len() > 100 && seen.len() < queries.iter().filter(|p| p.visibility.inside()).count());
            }
        }
    }
}

#[cfg(test)]
mod unseen_tests {
    use super::cull_tests::{grid_scan, ray_box, scene};
    use super::*;
    use crate::camera::{Intrinsics, LensModel};
    use crate::rng::XorShift;

    fn camera() -> Camera {
        Camera::new(Intrinsics { width: 640, height: 480, fx: 420.0, fy: 420.0, cx: 319.5, cy: 239.5 }, LensModel::Pinhole).unwrap()
    }

    const IDENTITY: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

    #[test]
    fn field_of_view_holds_the_sampled_directions_only() {
        let pts = scene(10.0, 0.0, 1);
        let fov = FieldOfView::of_scan(&pts, angular_spacing(&pts));
        let dir = |a: f64, b: f64| {
            let (a, b) = (a.to_radians(), b.to_radians());
            [a.sin() * b.cos() * 3.0, b.sin() * 3.0, a.cos() * b.cos() * 3.0]
        };
        for (a, b) in [(0.0, 0.0), (9.5, 9.5), (-9.5, 3.0), (4.1, -9.7)] {
            assert!(fov.sampled(&dir(a, b)), "{a} {b}");
        }
        for (a, b) in [(12.0, 0.0), (0.0, -12.5), (40.0, 20.0), (180.0, 0.0)] {
            assert!(!fov.sampled(&dir(a, b)), "{a} {b}");
        }
        assert!(!fov.sampled(&[0.0, 0.0, -1.0]));
        assert!(fov.sampled(&[0.0; 3]));
    }

    /// A ball passes `may_hold` whenever one of its points passes `near`.
    #[test]
    fn may_hold_is_never_stricter_than_near() {
        let r = nalgebra::Rotation3::from_euler_angles(0.1, -0.35, 0.15);
        let rot = [0, 1, 2].map(|i| [0, 1, 2].map(|j| r[(i, j)]));
        let f = Frustum::of(&camera(), (rot, [0.2, -0.1, 0.05])).unwrap();
        let mut rng = XorShift::new(9);
        let mut u = || rng.unit() * 2.0 - 1.0;
        let (mut held, mut passed) = (0, 0);
        for _ in 0..20_000 {
            let c = [4.0 * u(), 4.0 * u(), 4.0 * u()];
            let radius = 0.5 * (u() + 1.0);
            let reach = 0.05 * (u() + 1.0);
            let may = f.may_hold(&c, radius, reach);
            held += usize::from(may);
            for _ in 0..8 {
                let d = [u(), u(), u()];
                let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-9);
                let s = radius * (u() + 1.0) / 2.0 / n;
                let p = [c[0] + d[0] * s, c[1] + d[1] * s, c[2] + d[2] * s];
                if f.near(&p, reach) {
                    passed += 1;
                    assert!(may, "ball {c:?} r {radius} holds {p:?}, which is near");
                }
            }
        }
        // Both outcomes occur (the test is not vacuous).
        assert!(passed > 1000 && held < 20_000, "{passed} {held}");
    }

    /// Every point whose disc reaches the image (its pixel within the disc's radius of the
    /// border) passes the per-point cull of `splat_room_view`, for a pinhole and for a thermal
    /// lens with strong barrel distortion, discs of 0.5–6 pixels.
    #[test]
    fn reaches_in_camera_never_drops_a_disc_that_reaches_the_image() {
        let lenses = [LensModel::Pinhole, LensModel::from_name("brown-conrady", &[-0.19, 0.09, 0.001, 0.0007, -0.015]).unwrap()];
        for lens in lenses {
            let cam = Camera::new(Intrinsics { width: 320, height: 240, fx: 386.3, fy: 386.8, cx: 160.3, cy: 119.4 }, lens).unwrap();
            let r = nalgebra::Rotation3::from_euler_angles(0.1, -0.35, 0.15);
            let rot = [0, 1, 2].map(|i| [0, 1, 2].map(|j| r[(i, j)]));
            let f = Frustum::of(&cam, (rot, [0.2, -0.1, 0.05])).unwrap();
            let fmin = 386.3;
            let mut rng = XorShift::new(31);
            let (mut reached, mut dropped) = (0, 0);
            for _ in 0..200_000 {
                // Directions around the image's border, at depths of 0.5-10 m.
                let (a, b) = (rng.unit() * 1.3 - 0.65, rng.unit() * 1.0 - 0.5);
                let z = 0.5 + rng.unit() * 9.5;
                let c = [a * z, b * z, z];
                let (radius, scale) = (0.5 + rng.unit() * 5.5, 1.0 + rng.unit() * 2.0);
                let Ok(px) = cam.project_unbounded(c) else { continue };
                let e = radius * scale;
                let reaches = reaches_image(&px, e, 320.0, 240.0);
                let kept = f.reaches_in_camera(&c, disc_share(radius, scale, fmin));
                reached += usize::from(reaches);
                dropped += usize::from(!kept);
                assert!(kept || !reaches, "{lens:?}: {c:?} at {px:?} (disc {e} px) reaches the image but is culled");
            }
            // Both outcomes occur (the test is not vacuous).
            assert!(reached > 10_000 && dropped > 10_000, "{reached} {dropped}");
        }
    }

    /// First hit of `o + t·d` in a room of a wall at z = 5 and a small box near the rig to the
    /// right (x 0.15–0.35 m, z 0.9–1.0 m: beyond ±6° from the origin).
    fn hit(o: [f64; 3], d: [f64; 3]) -> Option<f64> {
        let wall = if d[2] > 1e-9 { (5.0 - o[2]) / d[2] } else { f64::INFINITY };
        let best = ray_box(o, d, [0.15, -0.3, 0.9], [0.35, 0.3, 1.0]).map_or(wall, |t| t.min(wall));
        best.is_finite().then_some(best)
    }

    /// A scan from `o` on a 0.25° grid over ±`half`°, in its own frame (origin at `o`).
    fn scan(o: [f64; 3], half: f64) -> Vec<[f64; 3]> {
        grid_scan(half, 0.25, |d| hit(o, d), |t| t)
    }

    /// An occluder beyond the LiDAR's field of view, seen by a camera 25 cm beside it: the
    /// points it hides are called visible against the scan's own surface, and occluded once
    /// another scan that saw it lends the part of its surface this scan did not sample; the
    /// chunked walk gives the same part as testing every triangle.
    #[test]
    fn unseen_occluders_hide_what_the_lidar_could_not_tell() {
        let own = scan([0.0; 3], 6.0);
        let spacing = angular_spacing(&own);
        let mesh = scan_mesh(&own, spacing, DEFAULT_MAX_EDGE_SPACINGS);
        // The other scan sees ±35° from 10 cm to the left.
        let o = [-0.1, 0.0, 0.0];
        let other = scan(o, 35.0);
        let other_spacing = angular_spacing(&other);
        let other_mesh = scan_mesh(&other, other_spacing, DEFAULT_MAX_EDGE_SPACINGS);
        let other_m: Vec<f64> = other.iter().map(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() * other_spacing).collect();
        let from_other = (IDENTITY, o);
        let centre = [0.25, 0.0, 0.0];
        let pose = (IDENTITY, [-centre[0], -centre[1], -centre[2]]);
        let cam = camera();
        let fov = FieldOfView::of_scan(&own, spacing);
        let frustum = Frustum::of(&cam, pose).unwrap();
        let chunks = chunks(&other, &other_m, Some(&other_mesh));
        let part = SurfacePart::outside(
            Some(&fov),
            Some(&frustum),
            DEFAULT_MAX_EDGE_SPACINGS,
            from_other,
            &other,
            &other_m,
            Some(&other_mesh),
            Some(&chunks),
        );
        let whole =
            SurfacePart::outside(Some(&fov), None, DEFAULT_MAX_EDGE_SPACINGS, from_other, &other, &other_m, Some(&other_mesh), None);
        let drawn = |p: &SurfacePart| p.mesh.as_ref().map_or(0, |m| m.triangles.len());
        assert!(drawn(&part) > 0 && drawn(&part) < drawn(&whole), "{} of {}", drawn(&part), drawn(&whole));
        let truth = |p: &[f64; 3]| {
            let d = [p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]];
            let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            hit(centre, d.map(|c| c / len)).is_none_or(|t| t >= len - 0.01)
        };
        let params = VisibilityParams::default();
        let count = |others: &[Surface]| {
            let proj = project_visible(&cam, pose, &own, spacing, Some(&mesh), others, &params);
            let (mut false_visible, mut false_occluded) = (0, 0);
            for (p, q) in own.iter().zip(&proj) {
                match (q.visibility, truth(p)) {
                    (Visibility::Visible, false) => false_visible += 1,
                    (Visibility::Occluded, true) => false_occluded += 1,
                    _ => {}
                }
            }
            (false_visible, false_occluded, proj.iter().map(|p| p.visibility).collect::<Vec<_>>())
        };
        let (fv_own, fo_own, _) = count(&[]);
        let (fv_part, fo_part, with_part) = count(&[part.surface()]);
        let (_, _, with_whole) = count(&[whole.surface()]);
        assert!(fv_own > 100, "the box hides points the scan's own surface cannot: {fv_own}");
        // Of the points near the box's silhouette a few go the other way (the silhouette lies
        // between samples): the errors as a whole drop tenfold.
        assert!((fv_part + fo_part) * 10 < fv_own + fo_own, "false visible {fv_own} -> {fv_part}, false occluded {fo_own} -> {fo_part}");
        assert_eq!(with_part, with_whole);
        // Room occluders (no field of view): the runs the frustum may hold, taken whole, hide
        // what every triangle does.
        let room = |frustum, chunks| {
            SurfacePart::outside(None, frustum, DEFAULT_MAX_EDGE_SPACINGS, from_other, &other, &other_m, Some(&other_mesh), chunks)
        };
        let (runs, every) = (room(Some(&frustum), Some(&chunks)), room(None, None));
        assert!(drawn(&runs) > 0 && drawn(&runs) < drawn(&every), "{} of {}", drawn(&runs), drawn(&every));
        assert_eq!(count(&[runs.surface()]).2, count(&[every.surface()]).2);
    }
}
