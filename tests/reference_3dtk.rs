//! ICP on real scans: 3DTK's three sample scans (`../shared/reference/registration_3dtk_dat`,
//! see its PROVENANCE.md), from the odometry start poses, against the registration 3DTK's
//! slam6D published for them (2009). Coordinates stay in 3DTK's frame (left-handed, cm → m);
//! the start pose follows 3DTK's `EulerToMatrix4` (angles in degrees in the .pose file), and
//! the procedure is slam6D's default one: scans matched in order, each against the one before
//! it, its start pose extrapolated by the correction the one before it received,
//! point-to-point ICP with pairs within 25 cm and at most 50 iterations.
mod common;
use std::path::Path;
use thermoflow_operators::frames::{Lidar, Transform, World};
use thermoflow_operators::metrics::pose_error;
use thermoflow_operators::registration::{icp_point_to_point, PointIcpParams, PointIcpResult, PointMap};

fn numbers(path: &Path) -> Vec<f64> {
    std::fs::read_to_string(path).unwrap().split_whitespace().map(|x| x.parse().unwrap()).collect()
}

fn read_scan(path: &Path) -> Vec<[f64; 3]> {
    numbers(path).chunks_exact(3).map(|v| [v[0] / 100.0, v[1] / 100.0, v[2] / 100.0]).collect()
}

/// A pose of a scan in 3DTK's frame (the nearest rotation: the files print 6 digits).
type Pose = Transform<World, Lidar>;

fn pose(r: [[f64; 3]; 3], t: [f64; 3]) -> Pose {
    let m = nalgebra::Matrix3::from_fn(|i, j| r[i][j]);
    let q = nalgebra::UnitQuaternion::from_matrix(&m);
    Transform::from_isometry(nalgebra::Isometry3::from_parts(nalgebra::Translation3::new(t[0], t[1], t[2]), q))
}

/// 3DTK's EulerToMatrix4; metres.
fn odometry(path: &Path) -> Pose {
    let v = numbers(path);
    let (sx, cx) = v[3].to_radians().sin_cos();
    let (sy, cy) = v[4].to_radians().sin_cos();
    let (sz, cz) = v[5].to_radians().sin_cos();
    pose(
        [
            [cy * cz, -cy * sz, sy],
            [sx * sy * cz + cx * sz, -sx * sy * sz + cx * cz, -sx * cy],
            [-cx * sy * cz + sx * sz, cx * sy * sz + sx * cz, cx * cy],
        ],
        [v[0] / 100.0, v[1] / 100.0, v[2] / 100.0],
    )
}

/// The last frame of a .frames file: 16 numbers, column-major (OpenGL), cm.
fn slam6d(path: &Path) -> Pose {
    let v = numbers(path);
    let last = &v[v.len() - 17..v.len() - 1];
    pose([0, 1, 2].map(|i| [last[i], last[4 + i], last[8 + i]]), [last[12] / 100.0, last[13] / 100.0, last[14] / 100.0])
}

fn error(a: &Pose, b: &Pose) -> (f64, f64) {
    pose_error(&a.to_row_major(), &b.to_row_major())
}

fn icp(target: &PointMap, scan: &[[f64; 3]], start: &Pose, params: &PointIcpParams) -> (Pose, PointIcpResult) {
    let r = icp_point_to_point(target, scan, start.matrix_parts(), params).unwrap();
    (pose(r.pose.0, r.pose.1), r)
}

fn map_of(p: &Pose, pts: &[[f64; 3]]) -> PointMap {
    PointMap::new(pts.iter().map(|x| p.apply(*x)).collect()).unwrap()
}

#[test]
fn icp_from_odometry_against_slam6d() {
    let Some(dir) = common::shared("reference/registration_3dtk_dat") else { return };
    let f = |name: &str| dir.join(name);
    let scans: Vec<Vec<[f64; 3]>> = (0..3).map(|k| read_scan(&f(&format!("scan{k:03}.3d")))).collect();
    let odo: Vec<Pose> = (0..3).map(|k| odometry(&f(&format!("scan{k:03}.pose")))).collect();
    let theirs: Vec<Pose> = (0..3).map(|k| slam6d(&f(&format!("scan{k:03}.frames")))).collect();
    let params = PointIcpParams::default();
    let mut ours: Vec<Pose> = vec![odo[0]];
    let mut found = Vec::new();
    for k in 1..3 {
        // slam6D's extrapolation: the correction of scan k−1 applied to scan k's odometry.
        let start = ours[k - 1] * odo[k - 1].inverse() * odo[k];
        let target = map_of(&ours[k - 1], &scans[k - 1]);
        let (mine, r) = icp(&target, &scans[k], &start, &params);
        let (e0, e1) = (error(&odo[k], &theirs[k]), error(&mine, &theirs[k]));
        // Started from slam6D's own pose for the scan, against slam6D's pose of the scan before.
        let (fixed, _) = icp(&map_of(&theirs[k - 1], &scans[k - 1]), &scans[k], &theirs[k], &params);
        let drift = error(&fixed, &theirs[k]);
        // One iteration from the extrapolated start.
        let (one, _) = icp(&target, &scans[k], &start, &PointIcpParams { iterations: 1, ..params });
        let e_one = error(&one, &theirs[k]);
        eprintln!(
            "scan{k:03}: odometry {:.3}° / {:.4} m from slam6D → ICP {:.3}° / {:.4} m ({} iterations, {} pairs, RMS {:.4} m); \
             ICP started at slam6D's pose moves {:.3}° / {:.4} m; one iteration from the start lands {:.3}° / {:.4} m from slam6D",
            e0.0, e0.1, e1.0, e1.1, r.iterations, r.pairs, r.rms_m, drift.0, drift.1, e_one.0, e_one.1
        );
        found.push((e1, drift, e_one));
        ours.push(mine);
    }
    // scan001: we land on slam6D's pose (required 0.2° / 2 cm), and it is a fixed point of
    // the same ICP.
    let ((e1, d1, _), (e2, d2, one2)) = (found[0], found[1]);
    assert!(e1.0 <= 0.2 && e1.1 <= 0.02, "scan001 {e1:?}");
    assert!(d1.0 <= 0.2 && d1.1 <= 0.02, "scan001: slam6D's pose is a fixed point of the same ICP: {d1:?}");
    // scan002: slam6D's published pose is one ICP step from the extrapolated start, not a
    // converged one: started there, the same ICP moves on by about 1°, to where ours lands.
    // This is what keeps the 0.2° from being met for scan002 (stated in the README).
    assert!(one2.0 <= 0.2 && one2.1 <= 0.02, "scan002: one iteration from the start {one2:?}");
    assert!(d2.0 > 0.5, "scan002: slam6D's pose became a fixed point: compare again ({d2:?}, ours {e2:?})");
    // And ours stays where the converged ICP goes (a regression guard: 1.0° / 3.1 cm measured).
    assert!(e2.0 < 1.2 && e2.1 < 0.04, "scan002 {e2:?}");
}
