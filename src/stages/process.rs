//! The per-scan stages of the `trimodal-360` pipeline, each a thin composition of
//! `thermoflow-operators` kernels over one scan record. The dataflow (engine.rs) wires them.
use crate::config::campaign::{find_file, read_pose, CameraSetup, Campaign, Distance, Pose, RoomInfo, ScanRef};
use crate::config::params::{OccluderScope, Sampling, StageParams};
use crate::error::{Error, Result};
use crate::incremental::lineage::Recompute;
use crate::input::images::{read_rgb, read_tir};
use crate::input::images::{RGB_EXTENSIONS, TIR_EXTENSIONS};
use crate::input::lidar::read_lidar;
use crate::input::points::LidarPoints;
use crate::output::layout::points_path;
use crate::output::records::{ScanOutcome, ScanSummary, Skipped, StageTimes};
use crate::output::records::{ScanThermal, ThermalPoint, ThermalPoints, Unmeasured};
use crate::output::schema;
use arrow_array::types::{ArrowPrimitiveType, Float32Type, UInt16Type, UInt8Type};
use arrow_array::{ArrayRef, BooleanArray, Float32Array, Float64Array, Int32Array, PrimitiveArray, RecordBatch, UInt32Array};
use arrow_buffer::{BooleanBuffer, NullBuffer, ScalarBuffer};
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::OnceLock;
use std::time::Instant;
use thermoflow_operators::borrowed::{borrowed, BorrowParams};
use thermoflow_operators::camera::Pixel;
use thermoflow_operators::frames::{Lidar, Room, Transform, World};
use thermoflow_operators::fusion::{choose, Fusion, View};
use thermoflow_operators::radiometry::{AtmosphereModel, Celsius, Radiometry, Scene};
use thermoflow_operators::sampling::{RawImage, RgbImage};
use thermoflow_operators::triangulation::triangulate;
use thermoflow_operators::visibility::{
    angular_spacing, chunks, cos_incidence, mesh_from_triangulation, project_queries, project_visible, splat_room_view, test_room_view,
    Chunks, FieldOfView, Frustum, Occluders, Projected, RoomPart, RoomViewTest, ScanMesh, SplatCloud, SplatMember, Surface, SurfacePart,
    Visibility, VisibilityParams,
};

/// The registered surfaces of a room's scans, shared by the scans of that room.
#[derive(Debug, Default)]
pub struct RoomSurface {
    members: Vec<RoomMember>,
}

#[derive(Debug)]
struct RoomMember {
    scan: String,
    room_from_lidar: Transform<Room, Lidar>,
    /// Its points (LiDAR frame, scan order) and their spacing in metres; both empty where its
    /// splat cloud holds them instead (see [`attach_room`]): read through
    /// [`RoomMember::points`] and [`RoomMember::spacings`].
    xyz: Vec<[f64; 3]>,
    spacing_rad: f64,
    spacing_m: Vec<f64>,
    /// The points are in `splats` only.
    in_cloud: bool,
    /// Runs of its points with their bounds, made when a room or unseen-scope projection first
    /// asks.
    chunks: OnceLock<Chunks>,
    /// Its points in Morton order for splat occluders, made when first asked (or with the
    /// member, when they are kept only there).
    splats: OnceLock<SplatCloud>,
    mesh: Option<ScanMesh>,
    rgb: Arc<RgbImage>,
    tir: Arc<RawImage>,
    /// What each of its cameras sees of the whole room (its own points, and every other
    /// point it sees with the sample it offers), made when fusion with room occluders first
    /// asks, each part handed out once.
    seen_rgb: OnceLock<HeldTest<[u8; 3]>>,
    seen_tir: OnceLock<HeldTest<f64>>,
    /// Its points on no triangle, found when first asked.
    loose: OnceLock<Vec<u32>>,
}

/// A camera's test of the room whose parts are each read by one consumer only: its own points
/// by its own scan's projection, the points of each other member by that member's fusion. Each
/// part is handed over, not copied, and its memory goes with it (2 image-based rooms of 40
/// views × 16 000 points: peak RSS 529 → 499 MB).
#[derive(Debug)]
struct HeldTest<T> {
    own: std::sync::Mutex<Vec<Projected>>,
    seen: Vec<std::sync::Mutex<Seen<T>>>,
}

/// What a view sees of another member's points: their indices among that member's points,
/// and the samples it offers them. Samples that are whole raw counts (a nearest-pixel thermal
/// sample) are kept as counts, 2 bytes each instead of 8: what a room's views see of each
/// other is most of what the room holds until its views are fused.
#[derive(Debug)]
struct Seen<T> {
    index: Vec<u32>,
    samples: Samples<T>,
}

impl<T> Default for Seen<T> {
    fn default() -> Self {
        Seen { index: Vec::new(), samples: Samples::default() }
    }
}

/// A part's samples, in the order of its indices.
#[derive(Debug)]
enum Samples<T> {
    /// Each one a whole count, given back bit for bit by [`CameraImage::of_count`].
    Counts(Vec<u16>),
    Values(Vec<T>),
}

impl<T> Default for Samples<T> {
    fn default() -> Self {
        Samples::Counts(Vec::new())
    }
}

impl<T: Copy> Seen<T> {
    /// A part as the test gives it; `count`: the sample as a whole count, where it is one.
    fn of(part: Vec<(u32, T)>, count: impl Fn(&T) -> Option<u16>) -> Self {
        let index = part.iter().map(|(i, _)| *i).collect();
        let samples = match part.iter().map(|(_, s)| count(s)).collect::<Option<Vec<u16>>>() {
            Some(counts) => Samples::Counts(counts),
            None => {
                // Collected in place, the values would keep the pairs' room.
                let mut values: Vec<T> = part.into_iter().map(|(_, s)| s).collect();
                values.shrink_to_fit();
                Samples::Values(values)
            }
        };
        Seen { index, samples }
    }

    /// The part's (index, sample) pairs, in order.
    fn pairs(&self, of_count: fn(u16) -> T) -> impl Iterator<Item = (u32, T)> + '_ {
        self.index.iter().enumerate().map(move |(k, &i)| match &self.samples {
            Samples::Counts(c) => (i, of_count(c[k])),
            Samples::Values(v) => (i, v[k]),
        })
    }
}

impl<T: Copy> HeldTest<T> {
    fn of(test: RoomViewTest<T>, count: impl Fn(&T) -> Option<u16> + Copy) -> Self {
        let seen = test.seen.into_iter().map(|part| std::sync::Mutex::new(Seen::of(part, count))).collect();
        HeldTest { own: std::sync::Mutex::new(test.own), seen }
    }

    /// The view's own points (empty once taken).
    fn take_own(&self) -> Vec<Projected> {
        std::mem::take(&mut *self.own.lock().unwrap_or_else(|e| e.into_inner()))
    }

    /// What the view sees of part `j` (empty once taken).
    fn take_seen(&self, j: usize) -> Seen<T> {
        self.seen.get(j).map(|m| std::mem::take(&mut *m.lock().unwrap_or_else(|e| e.into_inner()))).unwrap_or_default()
    }
}

impl RoomSurface {
    /// The members other than `m`, in order: the parts of `m`'s view of the room.
    fn others(&self, m: &RoomMember) -> Vec<&RoomMember> {
        self.members.iter().filter(|o| o.scan != m.scan).collect()
    }

    /// The parts of `members`' surfaces, mapped into the LiDAR frame of a scan at
    /// `room_from_lidar`, that can occlude in `setup`'s camera: the runs of triangles near its
    /// frustum (outside `fov` too, when given).
    fn parts_near(
        &self,
        members: &[&RoomMember],
        room_from_lidar: Transform<Room, Lidar>,
        setup: &CameraSetup,
        params: &VisibilityParams,
        fov: Option<&FieldOfView>,
    ) -> Vec<SurfacePart> {
        let lidar_from_room = room_from_lidar.inverse();
        let frustum = Frustum::of(&setup.camera, setup.camera_from_lidar.matrix_parts());
        members
            .par_iter()
            .map(|m| {
                let (xyz, spacing_m) = (m.points(), m.spacings());
                SurfacePart::outside(
                    fov,
                    frustum.as_ref(),
                    params.max_edge_spacings,
                    (lidar_from_room * m.room_from_lidar).matrix_parts(),
                    &xyz,
                    &spacing_m,
                    m.mesh.as_ref(),
                    Some(m.chunks.get_or_init(|| chunks(&xyz, &spacing_m, m.mesh.as_ref()))),
                )
            })
            .collect()
    }
}

impl RoomMember {
    /// Its points, LiDAR frame, in scan order (put back from the splat cloud where only that
    /// holds them: the same values).
    fn points(&self) -> std::borrow::Cow<'_, [[f64; 3]]> {
        match self.splats.get().filter(|_| self.in_cloud) {
            Some(cloud) => std::borrow::Cow::Owned(in_scan_order(&cloud.points, &cloud.source)),
            None => std::borrow::Cow::Borrowed(&self.xyz),
        }
    }

    /// Its points' spacing in metres, in scan order (as [`RoomMember::points`]).
    fn spacings(&self) -> std::borrow::Cow<'_, [f64]> {
        match self.splats.get().filter(|_| self.in_cloud) {
            Some(cloud) => std::borrow::Cow::Owned(in_scan_order(&cloud.spacing_m, &cloud.source)),
            None => std::borrow::Cow::Borrowed(&self.spacing_m),
        }
    }

    /// Its number of points.
    fn len(&self) -> usize {
        match self.splats.get().filter(|_| self.in_cloud) {
            Some(cloud) => cloud.points.len(),
            None => self.xyz.len(),
        }
    }

    /// Its splat cloud.
    fn cloud(&self) -> &SplatCloud {
        self.splats.get_or_init(|| SplatCloud::of(&self.xyz, &self.spacing_m))
    }

    /// Its points on no triangle of its mesh (none without a mesh: then the surface is its
    /// points): tested, though they occlude nothing.
    fn loose(&self) -> &[u32] {
        self.loose.get_or_init(|| {
            let Some(mesh) = &self.mesh else { return Vec::new() };
            let n = self.len();
            let mut on = vec![false; n];
            for &i in mesh.triangles.iter().flatten() {
                if let Some(o) = on.get_mut(i as usize) {
                    *o = true;
                }
            }
            (0..n as u32).filter(|&i| !on[i as usize]).collect()
        })
    }

    /// What this scan's camera (`setup`, its image `I`) sees of the whole room, against the
    /// whole room's surface: its own points, and each other member's points it sees with the
    /// sample it offers them. Made once, each part handed out once ([`HeldTest`]); `params`
    /// as [`sampled_params`] gives them. `own`: its points in scan order where the caller holds
    /// them (its scan's record), so that they are not put back from its splat cloud.
    fn room_view<I: CameraImage>(
        &self,
        room: &RoomSurface,
        setup: &CameraSetup,
        params: &VisibilityParams,
        sampling: Sampling,
        own: Option<&[[f64; 3]]>,
    ) -> &HeldTest<I::Value> {
        I::seen(self).get_or_init(|| HeldTest::of(self.test_room::<I>(room, setup, params, sampling, own), I::count))
    }

    /// That test, made.
    fn test_room<I: CameraImage>(
        &self,
        room: &RoomSurface,
        setup: &CameraSetup,
        params: &VisibilityParams,
        sampling: Sampling,
        own: Option<&[[f64; 3]]>,
    ) -> RoomViewTest<I::Value> {
        let own = own.map(std::borrow::Cow::Borrowed).unwrap_or_else(|| self.points());
        let members = room.others(self);
        let image = I::of(self);
        let pose = setup.camera_from_lidar.matrix_parts();
        if params.occluders == Occluders::Splat {
            // Discs around every point of the room: no mesh, no runs of triangles.
            let lidar_from_room = self.room_from_lidar.inverse();
            let splats: Vec<SplatMember> =
                members.iter().map(|o| SplatMember { cloud: o.cloud(), lidar_from_member: lidar_from_room * o.room_from_lidar }).collect();
            return splat_room_view(&setup.camera, setup.camera_from_lidar, &own, self.spacing_rad, &splats, params, |p| {
                image.at(sampling, p)
            });
        }
        let parts = room.parts_near(&members, self.room_from_lidar, setup, params, None);
        let lidar_from_room = self.room_from_lidar.inverse();
        let frustum = Frustum::of(&setup.camera, pose);
        let parts: Vec<RoomPart> = parts
            .into_iter()
            .zip(&members)
            .map(|(part, o)| {
                let (r, t) = (lidar_from_room * o.room_from_lidar).matrix_parts();
                let xyz = o.points();
                let loose = o
                    .loose()
                    .iter()
                    .map(|&i| (i, thermoflow_operators::frames::apply_parts(&r, &t, xyz[i as usize])))
                    .filter(|(_, q)| frustum.as_ref().is_none_or(|f| f.near(q, 0.0)))
                    .collect();
                RoomPart { part, loose }
            })
            .collect();
        test_room_view(&setup.camera, pose, &own, self.spacing_rad, self.mesh.as_ref(), &parts, params, |p| image.at(sampling, p))
    }
}

/// Values of a splat cloud (in its Morton order) put back in their scan's order: `source[k]`
/// is the scan index of the cloud's `k`-th point, and every index occurs once.
fn in_scan_order<T: Copy + Default>(values: &[T], source: &[u32]) -> Vec<T> {
    let mut out = vec![T::default(); values.len()];
    for (v, &i) in values.iter().zip(source) {
        out[i as usize] = *v;
    }
    out
}

/// Stage "Gather room": attaches to every scan the surfaces of its room's scans. Called once
/// with all records of the rooms this worker holds.
/// `keep_rgb`: the members keep their photos (the RGB camera fuses the room's views); else each
/// photo is freed once its own scan is projected. `in_cloud`: the members keep their points
/// only in their splat clouds ([`crate::config::params::StageParams::room_in_splats`]). The
/// records are registered scans, or scans already projected into an RGB camera that does not
/// need the room (`S`: either).
pub fn attach_room<S>(works: Vec<Result<S, Skipped>>, keep_rgb: bool, in_cloud: bool) -> Vec<Result<S, Skipped>>
where
    S: std::borrow::BorrowMut<RegisteredScan>,
{
    let mut rooms: std::collections::BTreeMap<String, RoomSurface> = Default::default();
    for w in works.iter().flatten() {
        let w: &RegisteredScan = w.borrow();
        let spacing_m: Vec<f64> = w.lidar.xyz.iter().map(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() * w.spacing_rad).collect();
        let (xyz, spacing_m, splats) = if in_cloud {
            (Vec::new(), Vec::new(), OnceLock::from(SplatCloud::of(&w.lidar.xyz, &spacing_m)))
        } else {
            (w.lidar.xyz.clone(), spacing_m, OnceLock::new())
        };
        rooms.entry(w.scan.room.clone()).or_default().members.push(RoomMember {
            scan: w.scan.scan.clone(),
            room_from_lidar: w.room_from_lidar,
            xyz,
            spacing_rad: w.spacing_rad,
            in_cloud,
            rgb: if keep_rgb { w.rgb.clone() } else { Arc::new(RgbImage { width: 0, height: 0, data: Vec::new() }) },
            tir: w.tir.clone(),
            spacing_m,
            chunks: Default::default(),
            splats,
            mesh: w.mesh.clone(),
            seen_rgb: Default::default(),
            seen_tir: Default::default(),
            loose: Default::default(),
        });
    }
    let rooms: std::collections::BTreeMap<String, Arc<RoomSurface>> = rooms.into_iter().map(|(k, v)| (k, Arc::new(v))).collect();
    works
        .into_iter()
        .map(|r| {
            r.map(|mut w| {
                let r: &mut RegisteredScan = w.borrow_mut();
                r.room = rooms.get(&r.scan.room).cloned();
                w
            })
        })
        .collect()
}

/// Everything a stage needs besides the scan: the campaign, its rooms and the parameters.
#[derive(Debug)]
pub struct RunContext {
    /// The campaign.
    pub campaign: Campaign,
    /// Stage parameters.
    pub params: StageParams,
    /// Output directory.
    pub out: PathBuf,
    /// Per room, the head's axes estimated from its scans (stage "Head"); others use the
    /// calibration's.
    pub heads: std::collections::HashMap<String, thermoflow_operators::rig::RigAxes>,
    /// Per room and scan, the pose refined by ICP (stage "ICP"); others follow the head.
    pub poses: std::collections::HashMap<String, std::collections::HashMap<String, Transform<World, Lidar>>>,
    /// Per room registered by its encoder errors, what the registration found (run.json).
    pub registration: Vec<crate::stages::head::RegistrationReport>,
    /// The lineage keys written with every partition.
    pub keys: Arc<crate::incremental::lineage::CampaignKeys>,
}

impl RunContext {
    /// Index of a room in the campaign's name order.
    pub fn room_index(&self, name: &str) -> u32 {
        self.campaign.rooms.iter().position(|r| r.name == name).unwrap_or(0) as u32
    }

    fn room(&self, name: &str) -> &RoomInfo {
        self.campaign.rooms.iter().find(|r| r.name == name).expect("scan refs come from the campaign's rooms")
    }
}

/// A scan record flowing through the stages.
#[derive(Debug)]
pub struct ScanWork {
    /// Which scan.
    pub scan: ScanRef,
    pose: Pose,
    lidar: LidarPoints,
    rgb: Arc<RgbImage>,
    tir: Arc<RawImage>,
    /// Constants embedded in a radiometric tir.jpg.
    embedded: Option<crate::input::flir::FlirConstants>,
    range_m: Vec<f32>,
    spacing_rad: f64,
    /// The scan's cached surface, read by the loader when a projection will need it.
    cached: Option<crate::incremental::meshcache::Entry>,
    mesh: Option<ScanMesh>,
    room: Option<Arc<RoomSurface>>,
    /// Distance TIR camera → point, metres (for radiometry).
    tir_distance: Vec<f64>,
    emissivity: Vec<f32>,
    temperature_c: Vec<Option<f32>>,
    n_undefined: u64,
    /// TIR-visible points whose temperature the edge test dropped (stage "Planck").
    n_edge: u64,
    /// TIR-visible points whose temperature matched the nearer surface beside them (stage
    /// "Planck", `occluder_k`).
    n_occluder: u64,
    thermal: Option<Arc<ScanThermal>>,
    times: StageTimes,
    /// A rerun that recomputes only some column groups: which, the scan's stored summary,
    /// and the stored columns of the groups it keeps.
    redo: Option<Redo>,
}

/// What a partial recomputation keeps from a scan's partition.
#[derive(Debug)]
struct Redo {
    what: Recompute,
    old: Box<ScanSummary>,
    columns: RecordBatch,
    /// The partition's bytes, read once: the decoded columns above come from them and the
    /// rewrite copies the kept chunks out of them.
    file: bytes::Bytes,
    /// The stored TIR pixels (f32 as written), when the columns hold them: stage "Planck"'s
    /// edge and occluder tests read them where the TIR projection is kept.
    pixels: Option<Vec<Option<(f32, f32)>>>,
}

#[derive(Debug)]
struct CameraColumns<S> {
    pixel: Vec<Option<(f32, f32)>>,
    visible: Vec<bool>,
    sample: Vec<Option<S>>,
    n_occluded: u64,
}

impl<S> Default for CameraColumns<S> {
    fn default() -> Self {
        Self { pixel: Vec::new(), visible: Vec::new(), sample: Vec::new(), n_occluded: 0 }
    }
}

impl<S: Clone> CameraColumns<S> {
    /// The columns of a camera the pipeline does not use: null pixels and samples, nothing
    /// visible.
    fn absent(n: usize) -> Self {
        Self { pixel: vec![None; n], visible: vec![false; n], sample: vec![None; n], n_occluded: 0 }
    }
}

/// A scan after stage "Register": the loaded scan with its room-frame transform (stages
/// "Surface" and "Gather room" add its surfaces). Reads through to the loaded scan.
#[derive(Debug)]
pub struct RegisteredScan {
    work: ScanWork,
    room_from_lidar: Transform<Room, Lidar>,
}

impl RegisteredScan {
    /// Its points in the room frame (made when asked: the writer and the thermal points read
    /// them once each, and a room's scans wait for each other without them).
    fn room_points(&self) -> Vec<[f64; 3]> {
        let (r, t) = self.room_from_lidar.matrix_parts();
        self.lidar.xyz.par_iter().map(|p| thermoflow_operators::frames::apply_parts(&r, &t, *p)).collect()
    }
}

/// A scan after stage "Project RGB": its RGB columns (null ones when the pipeline does not
/// project into the RGB camera, or kept ones in a rerun).
#[derive(Debug)]
pub struct RgbScan {
    registered: RegisteredScan,
    rgb_cols: CameraColumns<[u8; 3]>,
}

/// A scan after stage "Project TIR": projected into both cameras; the record of the stages
/// "Fuse", "Planck", "Thermal points" and "Write points".
#[derive(Debug)]
pub struct ProjectedScan {
    rgb: RgbScan,
    tir_cols: CameraColumns<f64>,
    /// Per point sampled from its own TIR image, with stage "Planck"'s edge test on: the
    /// lowest and highest raw count of the four pixels around its pixel.
    tir_range: Vec<Option<(u16, u16)>>,
}

/// Each stage's record reads (and writes) through to the record it extends.
macro_rules! extends {
    ($outer:ty, $field:ident, $inner:ty) => {
        impl std::ops::Deref for $outer {
            type Target = $inner;
            fn deref(&self) -> &$inner {
                &self.$field
            }
        }
        impl std::ops::DerefMut for $outer {
            fn deref_mut(&mut self) -> &mut $inner {
                &mut self.$field
            }
        }
    };
}
extends!(RegisteredScan, work, ScanWork);
extends!(RgbScan, registered, RegisteredScan);
extends!(ProjectedScan, rgb, RgbScan);

/// A scan projected into its RGB camera before its room is gathered (when that camera does
/// not need the room) is gathered as its registered scan.
impl std::borrow::Borrow<RegisteredScan> for RgbScan {
    fn borrow(&self) -> &RegisteredScan {
        &self.registered
    }
}

impl std::borrow::BorrowMut<RegisteredScan> for RgbScan {
    fn borrow_mut(&mut self) -> &mut RegisteredScan {
        &mut self.registered
    }
}

/// Stage "Load scan": pose, LiDAR and the images the pipeline uses, validated against the
/// calibration.
/// With `redo` (a rerun recomputing some column groups) only the images those groups need are
/// read, and the kept groups' columns come from the scan's partition.
pub fn load(ctx: &RunContext, scan: ScanRef, redo: Option<(Recompute, Box<ScanSummary>)>) -> Result<ScanWork, Skipped> {
    let t0 = Instant::now();
    let skip = |e: Error| Skipped::new(&scan.room, &scan.scan, &e);
    let cal = &ctx.campaign.calibration;
    let size = |c: &CameraSetup| (c.camera.intrinsics.width, c.camera.intrinsics.height);
    let what = redo.as_ref().map(|r| r.0);
    let rgb_on = ctx.params.rgb.on && what.is_none_or(|r| r.rgb);
    let tir_on = ctx.params.tir.on && what.is_none_or(|r| r.tir || r.thermal);
    // New temperatures from kept raw counts still test their pixels' neighbours (the edge
    // test of stage "Planck") in the image.
    let edges = ctx.params.thermal_edge_k.is_some();
    // ... and the stored pixels (its edge test, and its occluder test).
    let pixels = edges || ctx.params.occluder_edge_k.is_some();
    type Tir = (Arc<RawImage>, Option<crate::input::flir::FlirConstants>);
    let read = || -> Result<(Pose, LidarPoints, Arc<RgbImage>, Tir)> {
        let pose = read_pose(&scan.dir.join("pose.toml"))?;
        let lidar = read_lidar(&find_file(&scan.dir, "lidar", &crate::input::lidar::LIDAR_EXTENSIONS)?)?;
        let rgb = if rgb_on {
            Arc::new(read_rgb(&find_file(&scan.dir, "rgb", &RGB_EXTENSIONS)?, size(&cal.rgb))?)
        } else {
            Arc::new(RgbImage { width: 0, height: 0, data: Vec::new() })
        };
        let tir_path = find_file(&scan.dir, "tir", &TIR_EXTENSIONS);
        // Temperatures alone from stored raw counts: the image is read again for the edge
        // test's pixels, or a radiometric JPEG for its embedded constants.
        let is_jpg = |p: &PathBuf| p.extension().is_some_and(|e| e == "jpg");
        let tir_on = tir_on && (what.is_none_or(|r| r.tir) || edges || tir_path.as_ref().is_ok_and(is_jpg));
        let tir = if !tir_on {
            (Arc::new(RawImage { width: 0, height: 0, data: Vec::new() }), None)
        } else {
            let (raw, embedded) = read_tir(&tir_path?, size(&cal.tir))?;
            (Arc::new(raw), embedded)
        };
        Ok((pose, lidar, rgb, tir))
    };
    let (pose, lidar, rgb, (tir, embedded)) = read().map_err(skip)?;
    let n = lidar.len();
    let redo = match redo {
        None => None,
        Some((what, old)) => {
            let path = points_path(&ctx.out, &scan.room, &scan.scan);
            let file = std::fs::read(&path).map(bytes::Bytes::from).map_err(|e| skip(Error::input(&path, e)))?;
            let columns = read_kept(&path, file.clone(), what, pixels, n).map_err(skip)?;
            let pixels = stored_pixels(&columns);
            Some(Redo { what, old, columns, file, pixels })
        }
    };
    // The cached surface when a projection will need it: read here, with the scan's files.
    let cached = match (crate::incremental::lineage::mesh_edge(&ctx.params), lidar_hash(ctx, &scan)) {
        (Some(_), Some(hash)) if projects(&redo) => crate::incremental::meshcache::load(&ctx.out, &scan.room, &scan.scan, hash, &lidar.xyz),
        _ => None,
    };
    Ok(ScanWork {
        scan,
        pose,
        lidar,
        rgb,
        tir,
        embedded,
        range_m: Vec::new(),
        spacing_rad: 0.0,
        cached,
        mesh: None,
        room: None,
        tir_distance: Vec::with_capacity(n),
        emissivity: Vec::new(),
        temperature_c: Vec::new(),
        n_undefined: 0,
        n_edge: 0,
        n_occluder: 0,
        thermal: None,
        times: StageTimes { load: t0.elapsed().as_secs_f64(), ..Default::default() },
        redo,
    })
}

/// Whether a scan (recomputed as `redo` says) projects into a camera, so needs its mesh.
fn projects(redo: &Option<Redo>) -> bool {
    redo.as_ref().is_none_or(|r| r.what.rgb || r.what.tir)
}

/// The content hash of the scan's LiDAR file (the mesh cache's key).
fn lidar_hash<'a>(ctx: &'a RunContext, scan: &ScanRef) -> Option<&'a str> {
    ctx.keys.scan(&scan.room, &scan.scan).and_then(|k| k.lidar_hash(&scan.scan))
}

/// The points columns of the RGB group (lineage).
pub const RGB_COLUMNS: [&str; 6] = ["rgb_u", "rgb_v", "rgb_visible", "r", "g", "b"];
/// The points columns of the TIR group.
pub const TIR_COLUMNS: [&str; 4] = ["tir_u", "tir_v", "tir_visible", "tir_raw"];
/// The points columns of the thermal group.
pub const THERMAL_COLUMNS: [&str; 2] = ["emissivity", "temperature_c"];

/// What the stages of a partial recomputation read from the scan's partition (`file`, the
/// bytes of `path`), in one batch of `n` rows; with `edges` (stage "Planck"'s edge test), the
/// kept TIR pixels too.
/// `pixels`: the Planck stage reads the stored TIR pixels (its edge or occluder test is on).
fn read_kept(path: &Path, file: bytes::Bytes, what: Recompute, pixels: bool, n: usize) -> Result<RecordBatch> {
    use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
    use parquet::arrow::ProjectionMask;
    // Kept columns are copied into the new partition undecoded; the stages need only the raw
    // counts (for new temperatures) and the temperatures (for the element recognition).
    // In the table's column order.
    let mut names: Vec<&str> = Vec::new();
    if !what.tir && what.thermal && pixels {
        names.extend(["tir_u", "tir_v"]);
    }
    if !what.tir {
        names.push("tir_raw");
    }
    if !what.thermal {
        names.push("temperature_c");
    }
    let schema = schema::points();
    if names.is_empty() {
        return Ok(RecordBatch::new_empty(Arc::new(arrow_schema::Schema::empty())));
    }
    let indices: Vec<usize> = names.iter().map(|c| schema.index_of(c).expect("points columns")).collect();
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| Error::input(path, e))?;
    if builder.schema().fields() != schema.fields() {
        return Err(Error::input(path, "not a points partition of this format"));
    }
    let mask = ProjectionMask::roots(builder.parquet_schema(), indices.iter().copied());
    let reader = builder.with_projection(mask).with_batch_size(n.max(1)).build().map_err(|e| Error::input(path, e))?;
    let batches = reader.collect::<std::result::Result<Vec<_>, _>>().map_err(|e| Error::input(path, e))?;
    let projected = Arc::new(schema.project(&indices).map_err(|e| Error::Internal(e.to_string()))?);
    let batch = arrow_select::concat::concat_batches(&projected, &batches).map_err(|e| Error::input(path, e))?;
    if batch.num_rows() != n {
        return Err(Error::input(path, format!("holds {} rows but the scan has {n} points: recompute it from scratch", batch.num_rows())));
    }
    Ok(batch)
}

/// Stage "Register": rig kinematics (docs/campaign-format.md), or the scan's explicit pose
/// where pose.toml gives one, and the room's station transform.
pub fn register(ctx: &RunContext, mut w: ScanWork) -> RegisteredScan {
    let t0 = Instant::now();
    let room = ctx.room(&w.scan.room);
    let rig = ctx.heads.get(&w.scan.room).unwrap_or(&ctx.campaign.calibration.rig);
    let world_from_lidar = match ctx.poses.get(&w.scan.room).and_then(|p| p.get(&w.scan.scan)) {
        Some(refined) => *refined,
        None => w.pose.explicit().unwrap_or_else(|| rig.world_from_lidar(w.pose.yaw_rad, w.pose.pitch_rad)),
    };
    let room_from_lidar = room.room_from_world * world_from_lidar;
    // The range is a geometry column: a partial recomputation keeps the stored one.
    if w.redo.is_none() {
        w.range_m = w.lidar.xyz.par_iter().map(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() as f32).collect();
    }
    w.times.register = t0.elapsed().as_secs_f64();
    RegisteredScan { work: w, room_from_lidar }
}

/// Stage "Surface": the LiDAR's angular point spacing and, when a camera's occlusion test
/// uses it, the scan's surface mesh.
pub fn surface(ctx: &RunContext, mut w: RegisteredScan) -> RegisteredScan {
    let t0 = Instant::now();
    // A partial recomputation keeps the geometry, so the spacing is the stored one; one that
    // projects into neither camera needs no mesh.
    let projects = projects(&w.redo);
    w.spacing_rad = match &w.redo {
        Some(r) => r.old.spacing_rad,
        None => angular_spacing(&w.lidar.xyz),
    };
    if let Some(edge) = crate::incremental::lineage::mesh_edge(&ctx.params).filter(|_| projects) {
        // The mesh from the cache when this LiDAR file was meshed before with this edge and
        // spacing; else from its cached triangulation; else from scratch (and cached).
        let derived = w.cached.take().map_or(Err(None), |e| e.mesh_for(edge, w.spacing_rad).map_err(Some));
        w.mesh = Some(match derived {
            Ok(mesh) => mesh,
            Err(cached) => {
                let tri = cached.unwrap_or_else(|| triangulate(&w.lidar.xyz));
                let mesh = mesh_from_triangulation(&w.lidar.xyz, w.spacing_rad, edge, &tri.indices);
                if let Some(h) = lidar_hash(ctx, &w.scan) {
                    let _ =
                        crate::incremental::meshcache::store(&ctx.out, &w.scan.room, &w.scan.scan, h, &tri, (edge, w.spacing_rad, &mesh));
                }
                mesh
            }
        });
    }
    w.times.surface = t0.elapsed().as_secs_f64();
    w
}

/// A camera's image as the projection and fusion read it: sampled at a projected point (the
/// nearest pixel, or bilinear over the taps on the point's own surface), and found in each
/// room member with what that member's camera sees of the room.
trait CameraImage: Sync + Sized {
    type Value: Copy + Default + Send + Sync;
    fn at(&self, sampling: Sampling, p: &Projected) -> Option<Self::Value>;
    /// The member's image from this camera.
    fn of(m: &RoomMember) -> &Self;
    /// The member's view of the room from this camera.
    fn seen(m: &RoomMember) -> &OnceLock<HeldTest<Self::Value>>;
    /// What ranks a sample for the median.
    fn key(s: &Self::Value) -> f64;
    /// The sample as a whole raw count, where it is one and [`CameraImage::of_count`] gives
    /// it back bit for bit.
    fn count(s: &Self::Value) -> Option<u16>;
    /// The sample a count stands for.
    fn of_count(c: u16) -> Self::Value;
}

impl CameraImage for RgbImage {
    type Value = [u8; 3];
    fn at(&self, sampling: Sampling, p: &Projected) -> Option<[u8; 3]> {
        match sampling {
            Sampling::Nearest => self.nearest(p.pixel?),
            Sampling::Bilinear => self.bilinear(p.pixel?, p.same_surface),
        }
    }
    fn of(m: &RoomMember) -> &Self {
        &m.rgb
    }
    fn seen(m: &RoomMember) -> &OnceLock<HeldTest<[u8; 3]>> {
        &m.seen_rgb
    }
    fn key(c: &[u8; 3]) -> f64 {
        // Luminance.
        0.299 * c[0] as f64 + 0.587 * c[1] as f64 + 0.114 * c[2] as f64
    }
    fn count(_: &[u8; 3]) -> Option<u16> {
        None
    }
    fn of_count(_: u16) -> [u8; 3] {
        unreachable!("no colour is kept as a count")
    }
}

impl CameraImage for RawImage {
    type Value = f64;
    fn at(&self, sampling: Sampling, p: &Projected) -> Option<f64> {
        match sampling {
            Sampling::Nearest => self.nearest(p.pixel?).map(f64::from),
            Sampling::Bilinear => self.bilinear(p.pixel?, p.same_surface),
        }
    }
    fn of(m: &RoomMember) -> &Self {
        &m.tir
    }
    fn seen(m: &RoomMember) -> &OnceLock<HeldTest<f64>> {
        &m.seen_tir
    }
    fn key(r: &f64) -> f64 {
        *r
    }
    fn count(r: &f64) -> Option<u16> {
        let c = *r as u16;
        (f64::from(c).to_bits() == r.to_bits()).then_some(c)
    }
    fn of_count(c: u16) -> f64 {
        f64::from(c)
    }
}

/// The visibility parameters a projection sampled with `sampling` tests with: nearest-pixel
/// sampling needs no neighbouring-pixel mask.
fn sampled_params(params: &VisibilityParams, sampling: Sampling) -> VisibilityParams {
    VisibilityParams { surface_taps: sampling == Sampling::Bilinear, ..*params }
}

/// `fused`: the camera's samples may be fused with the room's other views.
fn project<I: CameraImage>(
    setup: &CameraSetup,
    params: &VisibilityParams,
    scope: OccluderScope,
    fused: bool,
    w: &RegisteredScan,
    sampling: Sampling,
    image: &I,
) -> (CameraColumns<I::Value>, Vec<Projected>) {
    let params = &sampled_params(params, sampling);
    // With room occluders and fusion, this scan's camera tests the whole room once, for the
    // other scans' fusion too: its own points are among what it tests.
    let own = match (scope, fused, &w.room) {
        (OccluderScope::Room, true, Some(room)) => room.members.iter().find(|m| m.scan == w.scan.scan).map(|m| (m, room)),
        _ => None,
    };
    let mut parts: Vec<SurfacePart> = Vec::new();
    if let (OccluderScope::Room | OccluderScope::Unseen, Some(room), None) = (scope, &w.room, own) {
        // Unseen: where this scan's LiDAR took no sample; room: all of the others. Either way
        // only the runs of triangles near the camera's frustum.
        let fov = (scope == OccluderScope::Unseen).then(|| FieldOfView::of_scan(&w.lidar.xyz, w.spacing_rad));
        let members: Vec<&RoomMember> = room.members.iter().filter(|m| m.scan != w.scan.scan).collect();
        parts = room.parts_near(&members, w.room_from_lidar, setup, params, fov.as_ref());
    }
    let surfaces: Vec<Surface> = parts.iter().filter(|p| !p.points_in_lidar.is_empty()).map(SurfacePart::surface).collect();
    let pose = setup.camera_from_lidar.matrix_parts();
    let proj = match own {
        Some((m, room)) => m.room_view::<I>(room, setup, params, sampling, Some(&w.lidar.xyz)).take_own(),
        None => project_visible(&setup.camera, pose, &w.lidar.xyz, w.spacing_rad, w.mesh.as_ref(), &surfaces, params),
    };
    let sample = proj.par_iter().map(|p| if p.visibility == Visibility::Visible { image.at(sampling, p) } else { None }).collect();
    // The other columns in one pass over the projections (7 MB for a 120 k-point scan).
    let (mut pixel, mut visible, mut n_occluded) = (Vec::with_capacity(proj.len()), Vec::with_capacity(proj.len()), 0u64);
    for p in &proj {
        pixel.push(p.pixel.map(|px| (px.u as f32, px.v as f32)));
        visible.push(p.visibility == Visibility::Visible);
        n_occluded += u64::from(p.visibility == Visibility::Occluded);
    }
    (CameraColumns { pixel, visible, sample, n_occluded }, proj)
}

/// A camera's visibility parameters for one scan: without the occlusion test where the
/// pipeline trusts the observations and the scan's room says its reference views observed
/// their points ([`crate::config::params::CameraParams::trust_observations`]).
fn trusted(ctx: &RunContext, camera: &crate::config::params::CameraParams, scan: &ScanRef) -> VisibilityParams {
    let observed = ctx.room(&scan.room).sfm.as_ref().is_some_and(|s| s.observed);
    VisibilityParams { occlusion: camera.visibility.occlusion && !(camera.trust_observations && observed), ..camera.visibility }
}

/// Stage "Project RGB": visibility-checked projection and nearest-pixel colour.
pub fn project_rgb(ctx: &RunContext, mut w: RegisteredScan) -> RgbScan {
    let t0 = Instant::now();
    if !ctx.params.rgb.on {
        let rgb_cols = CameraColumns::absent(w.lidar.len());
        return RgbScan { registered: w, rgb_cols };
    }
    if let Some(n_occluded) = w.redo.as_ref().filter(|r| !r.what.rgb).map(|r| r.old.n_rgb_occluded) {
        // Kept: the stored columns are copied as they are.
        return RgbScan { registered: w, rgb_cols: CameraColumns { n_occluded, ..Default::default() } };
    }
    let (cols, _) = project(
        &ctx.campaign.calibration.rgb,
        &trusted(ctx, &ctx.params.rgb, &w.scan),
        ctx.params.rgb.scope,
        ctx.params.rgb.fusion != Fusion::Off,
        &w,
        ctx.params.rgb.sampling,
        w.rgb.as_ref(),
    );
    w.rgb = Arc::new(RgbImage { width: 0, height: 0, data: Vec::new() });
    w.times.project_rgb = t0.elapsed().as_secs_f64();
    RgbScan { registered: w, rgb_cols: cols }
}

/// Stage "Project TIR": visibility-checked projection, nearest-pixel raw count and the
/// radiometric distance of each point.
pub fn project_tir(ctx: &RunContext, mut w: RgbScan) -> ProjectedScan {
    let t0 = Instant::now();
    if !ctx.params.tir.on {
        let tir_cols = CameraColumns::absent(w.lidar.len());
        return ProjectedScan { rgb: w, tir_cols, tir_range: Vec::new() };
    }
    let edges = ctx.params.thermal_edge_k.is_some();
    let kept = w.redo.as_ref().filter(|r| !r.what.tir).map(|r| {
        use arrow_array::{cast::AsArray, types::UInt16Type};
        // Kept: the stored columns are copied; the raw counts feed new temperatures.
        let raw = r.columns.column_by_name("tir_raw").expect("read_kept reads tir_raw").as_primitive::<UInt16Type>();
        let sample: Vec<Option<f64>> = raw.iter().map(|v| v.map(f64::from)).collect();
        // The stored pixels (f32, as the projection rounds them) of the sampled points.
        let range = match &r.pixels {
            Some(pixels) if edges && r.what.thermal => (0..sample.len())
                .into_par_iter()
                .map(|i| {
                    let (u, v) = pixels[i]?;
                    sample[i].and_then(|_| w.tir.block_range(Pixel { u: u as f64, v: v as f64 }))
                })
                .collect(),
            _ => Vec::new(),
        };
        (CameraColumns { sample, n_occluded: r.old.n_tir_occluded, ..Default::default() }, range)
    });
    if let Some((tir_cols, tir_range)) = kept {
        // The radiometric distance exactly as the projection computes it.
        let (rot, trans) = ctx.campaign.calibration.tir.camera_from_lidar.matrix_parts();
        w.tir_distance = w
            .lidar
            .xyz
            .par_iter()
            .map(|p| {
                let c = thermoflow_operators::frames::apply_parts(&rot, &trans, *p);
                (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt()
            })
            .collect();
        w.tir = Arc::new(RawImage { width: 0, height: 0, data: Vec::new() });
        w.times.project_tir = t0.elapsed().as_secs_f64();
        return ProjectedScan { rgb: w, tir_cols, tir_range };
    }
    let (cols, proj) = project(
        &ctx.campaign.calibration.tir,
        &trusted(ctx, &ctx.params.tir, &w.scan),
        ctx.params.tir.scope,
        ctx.params.tir.fusion != Fusion::Off,
        &w,
        ctx.params.tir.sampling,
        w.tir.as_ref(),
    );
    w.tir_distance = proj
        .iter()
        .map(|p| {
            let c = p.point_in_camera;
            (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt()
        })
        .collect();
    // The edge test's pixels as the table stores them (f32), so that a rerun reading them
    // back tests the same four pixels.
    let tir_range = if edges {
        proj.par_iter()
            .zip(&cols.sample)
            .map(|(p, s)| {
                let px = p.pixel?;
                s.and_then(|_| w.tir.block_range(Pixel { u: px.u as f32 as f64, v: px.v as f32 as f64 }))
            })
            .collect()
    } else {
        Vec::new()
    };
    w.tir = Arc::new(RawImage { width: 0, height: 0, data: Vec::new() });
    w.times.project_tir = t0.elapsed().as_secs_f64();
    ProjectedScan { rgb: w, tir_cols: cols, tir_range }
}

/// Per point of a list, the candidate views other scans' cameras add: one flat array in
/// point order (each point's views in the room's member order), and where each point's begin.
struct OtherViews<S> {
    start: Vec<u32>,
    /// Per entry, the sample.
    samples: Vec<S>,
    /// Per entry, the view (empty where the views' geometry is `deferred`).
    views: Vec<View>,
    /// Where the views' geometry is left out, what gives their keys and a chosen one's distance.
    deferred: Option<Deferred<S>>,
}

/// Without the views' geometry: the median ranks by key (which the sample gives), so only the
/// chosen view's distance is needed, and no view's incidence angle.
struct Deferred<S> {
    /// The key a sample is ranked by.
    key: fn(&S) -> f64,
    /// Per entry, the member (of `to_camera`) whose camera saw it.
    origin: Vec<u32>,
    /// Per member, this scan's LiDAR frame into that member's camera frame, as two transforms.
    to_camera: Vec<TwoTransforms>,
}

/// A frame into another and that one into a third, as (rotation, translation) pairs.
type TwoTransforms = (([[f64; 3]; 3], [f64; 3]), ([[f64; 3]; 3], [f64; 3]));

impl<S: Copy> OtherViews<S> {
    /// From (place in the list, view, sample) triples in member order: a counting sort by place,
    /// which keeps that order within a point.
    fn of(n: usize, found: Vec<(u32, View, S)>) -> Self {
        let mut start = vec![0u32; n + 1];
        for (k, _, _) in &found {
            start[*k as usize + 1] += 1;
        }
        for k in 0..n {
            start[k + 1] += start[k];
        }
        // Per slot of the flat array, which triple fills it.
        let mut next: Vec<u32> = start[..n].to_vec();
        let mut from = vec![0u32; found.len()];
        for (j, (k, _, _)) in found.iter().enumerate() {
            from[next[*k as usize] as usize] = j as u32;
            next[*k as usize] += 1;
        }
        let samples = from.iter().map(|&j| found[j as usize].2).collect();
        OtherViews { start, samples, views: from.iter().map(|&j| found[j as usize].1).collect(), deferred: None }
    }

    /// How many views the list's point `k` has.
    fn count(&self, k: usize) -> usize {
        (self.start[k + 1] - self.start[k]) as usize
    }

    /// The `j`-th view of the list's point `k` (with `deferred`, its key alone).
    fn view(&self, k: usize, j: usize) -> View {
        let entry = self.start[k] as usize + j;
        match &self.deferred {
            None => self.views[entry],
            Some(d) => View { cos_incidence: None, distance_m: 0.0, key: (d.key)(&self.samples[entry]) },
        }
    }

    /// The sample of that view.
    fn sample(&self, k: usize, j: usize) -> S {
        self.samples[self.start[k] as usize + j]
    }

    /// The distance of that view, for a point at `xyz` (its LiDAR frame).
    fn distance(&self, k: usize, j: usize, xyz: [f64; 3]) -> f64 {
        let entry = self.start[k] as usize + j;
        match &self.deferred {
            None => self.views[entry].distance_m,
            Some(d) => {
                let ((r, t), (cam_rot, cam_trans)) = &d.to_camera[d.origin[entry] as usize];
                let q = thermoflow_operators::frames::apply_parts(r, t, xyz);
                let c = thermoflow_operators::frames::apply_parts(cam_rot, cam_trans, q);
                (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt()
            }
        }
    }
}

/// The views of a scan's points that other scans' cameras of the room add: per point of
/// `visible`, the candidates (view, sample) besides its own camera's. With `room_occluders`,
/// each of those cameras tests the whole room against the whole room's surface (once, for
/// every scan of the room); without, against its own scan's surface. `geometry`: the views'
/// distances and incidence angles are wanted for every view (else, with room occluders, only
/// their keys are, and [`OtherViews::distance`] computes a chosen one's distance).
fn other_views<I: CameraImage>(
    setup: &CameraSetup,
    params: &VisibilityParams,
    sampling: Sampling,
    room_occluders: bool,
    geometry: bool,
    w: &RegisteredScan,
    visible: &[usize],
) -> OtherViews<I::Value> {
    let mut found: Vec<(u32, View, I::Value)> = Vec::new();
    let Some(room) = &w.room else { return OtherViews::of(visible.len(), found) };
    let here = w.room_from_lidar;
    let pose = setup.camera_from_lidar.matrix_parts();
    let centre_in_lidar = setup.camera_from_lidar.inverse().apply([0.0; 3]);
    let normals = w.mesh.as_ref().map(|m| &m.normals);
    // Point → its place in `visible`.
    let mut place = vec![u32::MAX; w.lidar.len()];
    for (k, &i) in visible.iter().enumerate() {
        place[i] = k as u32;
    }
    let sampled = sampled_params(params, sampling);
    if room_occluders {
        // The other views' tests of the room, made side by side where the pool has threads
        // (each is the same made alone).
        room.members.par_iter().filter(|m| m.scan != w.scan.scan).for_each(|m| {
            m.room_view::<I>(room, setup, &sampled, sampling, None);
        });
    }
    let (cam_rot, cam_trans) = pose;
    // That camera's centre in this scan's LiDAR frame (for the incidence angle), and the
    // transform from this scan's LiDAR frame into that scan's.
    let frames = |m: &RoomMember| {
        let centre = (here.inverse() * m.room_from_lidar).apply(centre_in_lidar);
        (centre, (m.room_from_lidar.inverse() * here).matrix_parts())
    };
    let view = |i: usize, c: [f64; 3], s: &I::Value, centre: [f64; 3]| View {
        cos_incidence: normals.and_then(|n| cos_incidence(n[i], w.lidar.xyz[i], centre)),
        distance_m: (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt(),
        key: I::key(s),
    };
    if room_occluders {
        // Each other camera's test of the room, whose parts are its room's other members in
        // turn: the part that is this scan, handed over. The views go straight into their
        // place in the flat array (counted, then filled in member order), each point seen
        // mapped into that camera as the test mapped it.
        let parts: Vec<(&RoomMember, Seen<I::Value>)> = room
            .members
            .iter()
            .filter(|m| m.scan != w.scan.scan)
            .map(|m| {
                let test = m.room_view::<I>(room, setup, &sampled, sampling, None);
                let part = room.others(m).iter().position(|o| o.scan == w.scan.scan);
                (m, part.map(|j| test.take_seen(j)).unwrap_or_default())
            })
            .collect();
        let place_of = |i: u32| place.get(i as usize).copied().filter(|k| *k != u32::MAX);
        let mut start = vec![0u32; visible.len() + 1];
        for (_, seen) in &parts {
            for i in &seen.index {
                if let Some(k) = place_of(*i) {
                    start[k as usize + 1] += 1;
                }
            }
        }
        for k in 0..visible.len() {
            start[k + 1] += start[k];
        }
        let mut next: Vec<u32> = start[..visible.len()].to_vec();
        let total = start[visible.len()] as usize;
        // Without the geometry no point's position is read here (those reads, in the seen
        // lists' order, missed the cache): each entry keeps the member that saw it instead.
        let mut samples = vec![I::Value::default(); total];
        let unset = View { cos_incidence: None, distance_m: 0.0, key: 0.0 };
        let mut views = if geometry { vec![unset; total] } else { Vec::new() };
        let mut origin = if geometry { Vec::new() } else { vec![0u32; total] };
        let mut to_camera = Vec::with_capacity(parts.len());
        for (n, (m, seen)) in parts.into_iter().enumerate() {
            let (centre, (r, t)) = frames(m);
            to_camera.push(((r, t), pose));
            for (i, s) in seen.pairs(I::of_count) {
                let Some(k) = place_of(i) else { continue };
                let at = next[k as usize] as usize;
                next[k as usize] += 1;
                samples[at] = s;
                if geometry {
                    let i = i as usize;
                    let q = thermoflow_operators::frames::apply_parts(&r, &t, w.lidar.xyz[i]);
                    let c = thermoflow_operators::frames::apply_parts(&cam_rot, &cam_trans, q);
                    views[at] = view(i, c, &s, centre);
                } else {
                    origin[at] = n as u32;
                }
            }
        }
        let deferred = (!geometry).then_some(Deferred { key: I::key, origin, to_camera });
        return OtherViews { start, samples, views, deferred };
    }
    for m in room.members.iter().filter(|m| m.scan != w.scan.scan) {
        let (centre, (r, t)) = frames(m);
        let queries: Vec<[f64; 3]> =
            visible.par_iter().map(|&i| thermoflow_operators::frames::apply_parts(&r, &t, w.lidar.xyz[i])).collect();
        let proj = project_queries(&setup.camera, pose, &m.points(), m.spacing_rad, m.mesh.as_ref(), &[], &queries, params);
        let image = I::of(m);
        for (k, p) in proj.iter().enumerate().filter(|(_, p)| p.visibility == Visibility::Visible) {
            let Some(s) = image.at(sampling, p) else { continue };
            found.push((k as u32, view(visible[k], p.point_in_camera, &s, centre), s));
        }
    }
    OtherViews::of(visible.len(), found)
}

/// Replaces the samples of a camera's visible points by the chosen view's (and returns, per
/// replaced point, the chosen distance).
#[allow(clippy::too_many_arguments)]
fn fuse_camera<I: CameraImage>(
    setup: &CameraSetup,
    params: &VisibilityParams,
    sampling: Sampling,
    room_occluders: bool,
    any_view: bool,
    mode: Fusion,
    w: &RegisteredScan,
    cols: &mut CameraColumns<I::Value>,
) -> Vec<(usize, f64)> {
    // The points this camera sees (with `any_view`, every point: the other views may see
    // what this one does not).
    let visible: Vec<usize> = (0..cols.visible.len()).filter(|&i| any_view || (cols.visible[i] && cols.sample[i].is_some())).collect();
    let all = other_views::<I>(setup, params, sampling, room_occluders, mode != Fusion::Median, w, &visible);
    let (rot, trans) = setup.camera_from_lidar.matrix_parts();
    let centre = setup.camera_from_lidar.inverse().apply([0.0; 3]);
    let normals = w.mesh.as_ref().map(|m| &m.normals);
    let mut replaced = Vec::new();
    // One list of a point's views, reused.
    let mut views: Vec<View> = Vec::new();
    for (k, &i) in visible.iter().enumerate() {
        let n = all.count(k);
        if n == 0 {
            continue;
        }
        let Some(own) = cols.sample[i].filter(|_| cols.visible[i]) else {
            // Seen by other views only: their choice.
            views.clear();
            views.extend((0..n).map(|j| all.view(k, j)));
            if let Some(j) = choose(&views, mode) {
                cols.sample[i] = Some(all.sample(k, j));
                cols.visible[i] = true;
                replaced.push((i, all.distance(k, j, w.lidar.xyz[i])));
            }
            continue;
        };
        let c = thermoflow_operators::frames::apply_parts(&rot, &trans, w.lidar.xyz[i]);
        let own_view = View {
            cos_incidence: normals.and_then(|n| cos_incidence(n[i], w.lidar.xyz[i], centre)),
            distance_m: (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt(),
            key: I::key(&own),
        };
        views.clear();
        views.push(own_view);
        views.extend((0..n).map(|j| all.view(k, j)));
        match choose(&views, mode) {
            Some(j) if j > 0 => {
                cols.sample[i] = Some(all.sample(k, j - 1));
                replaced.push((i, all.distance(k, j - 1, w.lidar.xyz[i])));
            }
            _ => {}
        }
    }
    replaced
}

/// Stage "Fuse views": with multi-view fusion on, each visible point's colour and raw count
/// may come from another scan's camera of the room (see [`Fusion`]); the radiometric
/// distance follows the chosen TIR view. In an image-based room (room.toml's `[sfm]`) a
/// point its own view does not see is visible when another view sees it, and takes that
/// view's sample. A no-op otherwise.
pub fn fuse(ctx: &RunContext, mut w: ProjectedScan) -> ProjectedScan {
    let t0 = Instant::now();
    let p = &ctx.params;
    let cal = &ctx.campaign.calibration;
    // An image-based room's scan is one view among many, none privileged: a point its own
    // view does not see takes what the others that see it do.
    let any_view = ctx.room(&w.scan.room).sfm.is_some();
    if p.rgb.on && p.rgb.fusion != Fusion::Off && w.room.is_some() {
        let mut cols = std::mem::take(&mut w.rgb_cols);
        let room = p.rgb.scope == OccluderScope::Room;
        fuse_camera::<RgbImage>(&cal.rgb, &p.rgb.visibility, p.rgb.sampling, room, any_view, p.rgb.fusion, &w, &mut cols);
        w.rgb_cols = cols;
    }
    if p.tir.on && p.tir.fusion != Fusion::Off && w.room.is_some() {
        let mut cols = std::mem::take(&mut w.tir_cols);
        let room = p.tir.scope == OccluderScope::Room;
        let replaced = fuse_camera::<RawImage>(&cal.tir, &p.tir.visibility, p.tir.sampling, room, any_view, p.tir.fusion, &w, &mut cols);
        for (i, d) in replaced {
            w.tir_distance[i] = d;
            // Another camera's sample: its neighbours are not this image's.
            if let Some(r) = w.tir_range.get_mut(i) {
                *r = None;
            }
        }
        w.tir_cols = cols;
    }
    w.room = None;
    w.times.fuse = t0.elapsed().as_secs_f64();
    w
}

/// A kept partition's stored TIR pixels (f32 as written), when it holds both columns.
fn stored_pixels(columns: &RecordBatch) -> Option<Vec<Option<(f32, f32)>>> {
    use arrow_array::{cast::AsArray, Array};
    let (u, v) =
        (columns.column_by_name("tir_u")?.as_primitive::<Float32Type>(), columns.column_by_name("tir_v")?.as_primitive::<Float32Type>());
    Some((0..u.len()).map(|i| (u.is_valid(i) && v.is_valid(i)).then(|| (u.value(i), v.value(i)))).collect())
}

/// Stage "Planck": per-point emissivity (by label) and object temperature (two-path or
/// single-path, docs/radiometry.md). Undefined results are null and counted.
pub fn planck(ctx: &RunContext, mut w: ProjectedScan) -> ProjectedScan {
    let t0 = Instant::now();
    let kept = w.redo.as_ref().filter(|r| !r.what.thermal).map(|r| {
        use arrow_array::{cast::AsArray, types::Float32Type};
        let t = r.columns.column_by_name("temperature_c").expect("read_kept reads temperature_c").as_primitive::<Float32Type>();
        (t.iter().collect(), r.old.n_temperature_undefined, r.old.n_temperature_edge, r.old.n_temperature_occluder)
    });
    if let Some((temperature_c, n_undefined, n_edge, n_occluder)) = kept {
        (w.temperature_c, w.n_undefined, w.n_edge, w.n_occluder) = (temperature_c, n_undefined, n_edge, n_occluder);
        w.times.planck = t0.elapsed().as_secs_f64();
        return w;
    }
    let room = ctx.room(&w.scan.room);
    let th = &room.thermal;
    let rad = &ctx.campaign.calibration.radiometry;
    // Planck and atmospheric constants: the calibration's, unless the room asks for those
    // embedded in a radiometric JPEG.
    let model = match (&w.embedded, th.embedded_constants) {
        (Some(c), true) => Radiometry { model: th.model, ..c.radiometry() },
        _ => Radiometry { planck: rad.planck, atmosphere: rad.atmosphere, model: th.model },
    };
    let labels = w.lidar.label.as_deref();
    let n = w.lidar.len();
    // Neighbouring points mostly share a label: one map lookup per run of equal labels, not
    // one per point.
    let mut last: Option<(Option<i32>, f32)> = None;
    w.emissivity = (0..n)
        .map(|i| {
            let label = labels.map(|l| l[i]);
            match last {
                Some((l, e)) if l == label => e,
                _ => {
                    let e = th.emissivity_for(label) as f32;
                    last = Some((label, e));
                    e
                }
            }
        })
        .collect();
    let tir = &w.tir_cols;
    let scene_for =
        |e: f64| Scene { emissivity: e, reflected: th.reflected, atmosphere: th.atmosphere, relative_humidity: th.relative_humidity };
    let uniform_e = w.emissivity.first().filter(|e0| w.emissivity.iter().all(|e| e == *e0)).copied();
    let integral = tir.sample.iter().flatten().all(|r| r.fract() == 0.0);
    let to_c = |k: Option<thermoflow_operators::radiometry::Kelvin>| match k {
        Some(k) => (Some(Celsius::from(k).0 as f32).filter(|t| t.is_finite()), false),
        None => (None, true),
    };
    // Seen through an IR window (two-path only): Thermimage's full form.
    let window = th.ir_window.filter(|_| th.model == AtmosphereModel::TwoPath);
    let terms = model.scene_terms(&scene_for(th.emissivity));
    // The edge test: the temperatures of the lowest and highest count around the pixel, at the
    // point's own emissivity and distance, more than `edge_k` apart.
    let edge_k = ctx.params.thermal_edge_k;
    let range = |i: usize| edge_k.and_then(|k| w.tir_range.get(i).copied().flatten().map(|r| (k, r)));
    let straddles = |k: f64, lo: Option<f32>, hi: Option<f32>| matches!((lo, hi), (Some(lo), Some(hi)) if (hi - lo).abs() as f64 > k);
    // Per point: (temperature, undefined, on an edge).
    let temps: Vec<(Option<f32>, bool, bool)> = match (th.distance, uniform_e, integral, window) {
        // Constant distance and emissivity: one 65,536-entry table for the scan.
        (Distance::Fixed(d), Some(e), true, None) if n > 65_536 => {
            let lut = model.lookup_table(d, &scene_for(e as f64));
            let at = |raw: u16| to_c(lut[raw as usize]).0;
            tir.sample
                .iter()
                .enumerate()
                .map(|(i, r)| {
                    let Some(raw) = r else { return (None, false, false) };
                    let (t, undefined) = to_c(lut[*raw as usize]);
                    let edge = t.is_some() && range(i).is_some_and(|(k, (lo, hi))| straddles(k, at(lo), at(hi)));
                    (t.filter(|_| !edge), undefined, edge)
                })
                .collect()
        }
        _ => (0..n)
            .into_par_iter()
            .map(|i| {
                let Some(raw) = tir.sample[i] else { return (None, false, false) };
                let d = match th.distance {
                    Distance::Range => w.tir_distance[i],
                    Distance::Fixed(m) => m,
                };
                let scene = scene_for(w.emissivity[i] as f64);
                // The transmission once for the point and its neighbours' counts.
                let tr = model.transmission_with(d, &terms, scene.emissivity);
                let kelvin_at = |r: f64| match window {
                    Some(win) => model.raw_to_temperature_windowed(r, d, &scene.with_window(win)),
                    None => model.raw_to_temperature_with(r, &tr),
                };
                let at = |r: f64| to_c(kelvin_at(r));
                let kelvin = kelvin_at(raw);
                let (t, undefined) = to_c(kelvin);
                let edge = t.is_some()
                    && range(i).is_some_and(|(k, (lo, hi))| {
                        let (lo, hi) = (lo as f64, hi as f64);
                        // Most points lie on no edge: a bound of the spread clears them without
                        // the two logarithms (slack for the two °C values' f32 rounding).
                        let cleared = window.is_none()
                            && kelvin.zip(t).is_some_and(|(kr, t)| {
                                let slack = 1e-6 + 2.0 * (t.abs() as f64 + k) * f32::EPSILON as f64;
                                model.spread_surely_below(lo, hi, raw, kr, &tr, k - slack)
                            });
                        !cleared && straddles(k, at(lo).0, at(hi).0)
                    });
                (t.filter(|_| !edge), undefined, edge)
            })
            .collect(),
    };
    w.n_undefined = temps.iter().filter(|t| t.1).count() as u64;
    w.n_edge = temps.iter().filter(|t| t.2).count() as u64;
    w.temperature_c = temps.into_iter().map(|t| t.0).collect();
    w.n_occluder = 0;
    if let Some(k) = ctx.params.occluder_edge_k.filter(|_| ctx.params.tir.fusion == Fusion::Off) {
        // The pixels as the table stores them (f32; the kept ones where the TIR projection is
        // kept), so that a rerun tests the same neighbourhoods as the run before.
        let pixel = w.redo.as_ref().and_then(|r| r.pixels.as_deref()).unwrap_or(&w.tir_cols.pixel);
        let vis = &ctx.params.tir.visibility;
        let flags = borrowed(pixel, &w.tir_distance, &w.temperature_c, &BorrowParams::with(k, vis.abs_tolerance_m, vis.rel_tolerance));
        let mut n_occluder = 0;
        for (t, b) in w.temperature_c.iter_mut().zip(flags) {
            // A flagged point holds a temperature (only those take part).
            if b && t.take().is_some() {
                n_occluder += 1;
            }
        }
        w.n_occluder = n_occluder;
    }
    w.times.planck = t0.elapsed().as_secs_f64();
    w
}

/// Stage "Thermal points": the scan's points with a temperature, in the room frame, for the
/// room-level hot/cold selection of the element recognition.
pub fn thermal_points(ctx: &RunContext, mut w: ProjectedScan) -> ProjectedScan {
    let t0 = Instant::now();
    let room = ctx.room_index(&w.scan.room);
    let scan = ctx.campaign.rooms[room as usize].scans.iter().position(|s| s.scan == w.scan.scan).unwrap_or(0);
    let room_from_lidar = w.room_from_lidar;
    let sampled = w.tir_cols.sample.iter().map(Option::is_some);
    let points = ThermalPoints::from_scan(&w.temperature_c, sampled, &w.lidar.xyz, &w.room_points(), room_from_lidar.matrix_parts());
    let origin = room_from_lidar.apply([0.0, 0.0, 0.0]);
    w.thermal =
        Some(Arc::new(ScanThermal { room, scan: scan as u32, name: w.scan.scan.clone(), origin, spacing_rad: w.spacing_rad, points }));
    w.times.select = t0.elapsed().as_secs_f64();
    w
}

/// Stage "Read back": a scan whose points partition this output already holds (written
/// earlier in a watched capture) contributes its points with a temperature to the room-level
/// stages, read from the partition: positions and temperatures are stored exactly, so the
/// element recognition sees what it would have seen had the scan been processed now.
pub fn read_back(ctx: &RunContext, scan: &ScanRef, mut summary: ScanSummary) -> ScanOutcome {
    let t0 = Instant::now();
    let path = points_path(&ctx.out, &scan.room, &scan.scan);
    let skip = |e: Error| ScanOutcome::Skipped(Skipped::new(&scan.room, &scan.scan, &e));
    let points = match read_thermal_points(&path).and_then(|(p, unmeasured)| {
        ThermalPoints::from_points(&p, unmeasured).ok_or_else(|| Error::input(&path, "column point is not increasing"))
    }) {
        Ok(p) => p,
        Err(e) => return skip(e),
    };
    let room = ctx.room_index(&scan.room);
    let index = ctx.campaign.rooms[room as usize].scans.iter().position(|s| s.scan == scan.scan).unwrap_or(0);
    let m = &summary.lidar_to_world;
    let origin = if m.len() == 16 { [m[3], m[7], m[11]] } else { [0.0; 3] };
    summary.thermal =
        Some(Arc::new(ScanThermal { room, scan: index as u32, name: scan.scan.clone(), origin, spacing_rad: summary.spacing_rad, points }));
    summary.times.load += t0.elapsed().as_secs_f64();
    ScanOutcome::Done(summary)
}

/// The rows of a points partition that have a temperature, and the positions of those with a
/// TIR raw count but none (the unmeasured rows of [`ThermalPoints`]).
fn read_thermal_points(path: &Path) -> Result<(Vec<ThermalPoint>, Vec<Unmeasured>)> {
    use crate::output::read::{column, read_batches};
    use arrow_array::cast::AsArray;
    use arrow_array::types::{Float32Type, Float64Type, UInt16Type, UInt32Type};
    use arrow_array::Array;
    let (mut out, mut unmeasured) = (Vec::new(), Vec::new());
    for b in read_batches(path)? {
        let typed = |name: &str| -> Result<&dyn Array> { column(path, &b, name) };
        let bad = |name: &str| Error::input(path, format!("column {name} has the wrong type"));
        let point = typed("point")?.as_primitive_opt::<UInt32Type>().ok_or_else(|| bad("point"))?;
        let xyz = ["x", "y", "z"].map(|c| typed(c).and_then(|a| a.as_primitive_opt::<Float64Type>().ok_or_else(|| bad(c))));
        let [x, y, z] = xyz;
        let (x, y, z) = (x?, y?, z?);
        let t = typed("temperature_c")?.as_primitive_opt::<Float32Type>().ok_or_else(|| bad("temperature_c"))?;
        let raw = typed("tir_raw")?.as_primitive_opt::<UInt16Type>().ok_or_else(|| bad("tir_raw"))?;
        out.extend((0..b.num_rows()).filter(|i| t.is_valid(*i)).map(|i| ThermalPoint {
            point: point.value(i),
            position: [x.value(i), y.value(i), z.value(i)],
            temperature_c: t.value(i),
        }));
        unmeasured.extend(
            (0..b.num_rows()).filter(|i| t.is_null(*i) && raw.is_valid(*i)).map(|i| (point.value(i), [x.value(i), y.value(i), z.value(i)])),
        );
    }
    Ok((out, unmeasured))
}

/// Builds the columns of a scan's points table (docs/tables.md) of the groups in `build`, in
/// schema order.
fn points_columns(w: &ProjectedScan, build: Recompute, geometry: bool) -> Vec<ArrayRef> {
    let n = w.lidar.len();
    let mut columns: Vec<ArrayRef> = Vec::new();
    let uv = |cols: &[Option<(f32, f32)>], k: usize| {
        Arc::new(nullable::<Float32Type>(n, |i| cols[i].map(|p| if k == 0 { p.0 } else { p.1 }))) as ArrayRef
    };
    let flags = |v: &[bool]| Arc::new(BooleanArray::new(BooleanBuffer::collect_bool(n, |i| v[i]), None)) as ArrayRef;
    if geometry {
        let xyz_room = w.room_points();
        let coord = |k: usize| Arc::new(Float64Array::from_iter_values(xyz_room.iter().map(|p| p[k]))) as ArrayRef;
        let intensity: ArrayRef = match &w.lidar.intensity {
            Some(v) => Arc::new(Float32Array::from(v.clone())),
            None => Arc::new(Float32Array::new_null(n)),
        };
        let label: ArrayRef = match &w.lidar.label {
            Some(v) => Arc::new(Int32Array::from(v.clone())),
            None => Arc::new(Int32Array::new_null(n)),
        };
        columns.extend([
            Arc::new(UInt32Array::from_iter_values(0..n as u32)) as ArrayRef,
            coord(0),
            coord(1),
            coord(2),
            Arc::new(Float32Array::from(w.range_m.clone())),
            intensity,
            label,
        ]);
    }
    if build.rgb {
        let rgb = &w.rgb_cols;
        let chan = |k: usize| Arc::new(nullable::<UInt8Type>(n, |i| rgb.sample[i].map(|c| c[k]))) as ArrayRef;
        columns.extend([uv(&rgb.pixel, 0), uv(&rgb.pixel, 1), flags(&rgb.visible), chan(0), chan(1), chan(2)]);
    }
    if build.tir {
        let tir = &w.tir_cols;
        let raw = nullable::<UInt16Type>(n, |i| tir.sample[i].map(|r| r.round().clamp(0.0, 65535.0) as u16));
        columns.extend([uv(&tir.pixel, 0), uv(&tir.pixel, 1), flags(&tir.visible), Arc::new(raw)]);
    }
    if build.thermal {
        let temp = nullable::<Float32Type>(n, |i| w.temperature_c[i]);
        columns.extend([Arc::new(Float32Array::from(w.emissivity.clone())) as ArrayRef, Arc::new(temp)]);
    }
    columns
}

/// A nullable column of `n` rows from each row's value (`None`: null), its values and its
/// validity each in one pass: the builders' appends row by row were most of building a
/// partition's columns. Without nulls it has no validity, as a builder's array.
fn nullable<T: ArrowPrimitiveType>(n: usize, at: impl Fn(usize) -> Option<T::Native>) -> PrimitiveArray<T> {
    let values: ScalarBuffer<T::Native> = (0..n).map(|i| at(i).unwrap_or_default()).collect();
    let valid = NullBuffer::new(BooleanBuffer::collect_bool(n, |i| at(i).is_some()));
    PrimitiveArray::new(values, (valid.null_count() > 0).then_some(valid))
}

/// Builds the points table of a scan (docs/tables.md).
fn points_batch(w: &ProjectedScan) -> Result<RecordBatch> {
    let columns = points_columns(w, Recompute { rgb: true, tir: true, thermal: true }, true);
    RecordBatch::try_new(schema::points(), columns).map_err(|e| Error::Internal(format!("points batch: {e}")))
}

/// Stage "Write points": the scan's partition with its lineage, atomically; returns the
/// scan's summary.
/// With `committer`, the partition's fsync and rename are left to it (its failures are the
/// caller's to report).
pub fn write_points(ctx: &RunContext, mut w: ProjectedScan, committer: Option<&crate::output::sink::Committer>) -> ScanOutcome {
    let t0 = Instant::now();
    let (rgb, tir) = (&w.rgb_cols, &w.tir_cols);
    let temps = w.temperature_c.iter().flatten();
    let t_min = temps.clone().copied().reduce(f32::min);
    let t_max = temps.copied().reduce(f32::max);
    let mut summary = ScanSummary {
        room: w.scan.room.clone(),
        scan: w.scan.scan.clone(),
        yaw_deg: w.pose.yaw_deg,
        pitch_deg: w.pose.pitch_deg,
        n_points: w.lidar.len() as u64,
        n_rgb_visible: match &w.redo {
            Some(r) if !r.what.rgb => r.old.n_rgb_visible,
            _ => rgb.visible.iter().filter(|v| **v).count() as u64,
        },
        n_tir_visible: match &w.redo {
            Some(r) if !r.what.tir => r.old.n_tir_visible,
            _ => tir.visible.iter().filter(|v| **v).count() as u64,
        },
        n_rgb_occluded: rgb.n_occluded,
        n_tir_occluded: tir.n_occluded,
        n_temperature_undefined: w.n_undefined,
        n_temperature_edge: w.n_edge,
        n_temperature_occluder: w.n_occluder,
        t_min_c: t_min,
        t_max_c: t_max,
        lidar_to_world: w.room_from_lidar.to_row_major().to_vec(),
        spacing_rad: w.spacing_rad,
        registration: ctx
            .registration
            .iter()
            .filter(|r| r.room == w.scan.room)
            .find_map(|r| r.scans.iter().find(|s| s.scan == w.scan.scan))
            .map(|s| Box::new(s.clone())),
        times: StageTimes::default(),
        thermal: None,
    };
    let path = points_path(&ctx.out, &w.scan.room, &w.scan.scan);
    let lineage = ctx.keys.scan(&w.scan.room, &w.scan.scan).map(|keys| {
        let l = crate::incremental::lineage::ScanLineage {
            version: crate::incremental::lineage::LINEAGE_VERSION,
            keys: keys.clone(),
            summary: summary.clone(),
        };
        (crate::incremental::lineage::METADATA_KEY, serde_json::to_string(&l).expect("lineage serialises"))
    });
    let result = match &w.redo {
        None => points_batch(&w).and_then(|b| crate::output::sink::write_parquet_with(&path, &schema::points(), &[b], lineage, committer)),
        // A partial recomputation encodes the recomputed groups' columns and copies the others.
        Some(r) => {
            let mut names: Vec<&str> = Vec::new();
            for (on, group) in [(r.what.rgb, &RGB_COLUMNS[..]), (r.what.tir, &TIR_COLUMNS[..]), (r.what.thermal, &THERMAL_COLUMNS[..])] {
                if on {
                    names.extend(group);
                }
            }
            let schema = schema::points();
            let indices = names.iter().map(|c| schema.index_of(c).expect("group columns are points columns"));
            let replace = indices.zip(points_columns(&w, r.what, false)).collect();
            crate::output::sink::rewrite_parquet(&path, (&path, r.file.clone()), &schema, &replace, lineage, committer)
        }
    };
    if let Err(e) = result {
        return ScanOutcome::Skipped(Skipped::new(&w.scan.room, &w.scan.scan, &e));
    }
    w.times.write = t0.elapsed().as_secs_f64();
    summary.times = std::mem::take(&mut w.times);
    summary.thermal = w.thermal.take();
    ScanOutcome::Done(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A view's part keeps whole raw counts as counts and anything else as it is, and gives
    /// back every sample bit for bit, in order.
    #[test]
    fn seen_parts_give_back_their_samples() {
        let bits = |v: &[(u32, f64)]| v.iter().map(|(i, s)| (*i, s.to_bits())).collect::<Vec<_>>();
        let whole: Vec<(u32, f64)> = vec![(7, 0.0), (3, 65535.0), (9, 1200.0), (0, 1.0)];
        let seen = Seen::of(whole.clone(), <RawImage as CameraImage>::count);
        assert!(matches!(seen.samples, Samples::Counts(_)));
        assert_eq!(bits(&seen.pairs(<RawImage as CameraImage>::of_count).collect::<Vec<_>>()), bits(&whole));
        // One sample that is not a whole count (a fraction, beyond u16, a negative zero, NaN)
        // keeps the part's values.
        for odd in [1200.5, 65536.0, -0.0, -1.0, f64::NAN] {
            let mut part = whole.clone();
            part.insert(2, (4, odd));
            let seen = Seen::of(part.clone(), <RawImage as CameraImage>::count);
            assert!(matches!(seen.samples, Samples::Values(_)), "{odd}");
            assert_eq!(bits(&seen.pairs(<RawImage as CameraImage>::of_count).collect::<Vec<_>>()), bits(&part), "{odd}");
        }
        let colours = Seen::of(vec![(1, [1u8, 2, 3])], <RgbImage as CameraImage>::count);
        assert!(matches!(colours.samples, Samples::Values(_)));
        assert_eq!(colours.pairs(<RgbImage as CameraImage>::of_count).collect::<Vec<_>>(), vec![(1, [1, 2, 3])]);
    }

    /// A room member that keeps its points only in its splat cloud gives back its scan's
    /// points and spacings bit for bit, in scan order.
    #[test]
    fn a_splat_cloud_gives_back_the_scan_order() {
        let mut rng = thermoflow_operators::rng::XorShift::new(5);
        let points: Vec<[f64; 3]> = (0..5000).map(|_| [rng.unit() * 8.0 - 4.0, rng.unit() * 6.0 - 3.0, rng.unit() * 3.0]).collect();
        let spacing: Vec<f64> = points.iter().map(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() * 0.002).collect();
        let cloud = SplatCloud::of(&points, &spacing);
        assert_ne!(cloud.points, points, "a Morton order that changes nothing tests nothing");
        let back = in_scan_order(&cloud.points, &cloud.source);
        assert!(back.iter().zip(&points).all(|(a, b)| a.map(f64::to_bits) == b.map(f64::to_bits)));
        let back = in_scan_order(&cloud.spacing_m, &cloud.source);
        assert!(back.iter().zip(&spacing).all(|(a, b)| a.to_bits() == b.to_bits()));
    }
}
