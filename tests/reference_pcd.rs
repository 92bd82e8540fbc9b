//! PCL's own indoor clouds (`pointcloud_pcl_indoor`: organised 640×480, binary_compressed,
//! see its PROVENANCE.md) read as pypcd4 reads them: the count of valid points, their bounds
//! and mean, and the first valid point, all to float precision.
mod common;
use serde_json::Value;

#[test]
fn pcl_clouds_read_as_pypcd4_reads_them() {
    let Some(dir) = common::shared("reference/pointcloud_pcl_indoor") else { return };
    for stem in ["office1", "table_scene_mug_stereo_textured"] {
        let truth: Value = serde_json::from_str(&std::fs::read_to_string(dir.join(format!("{stem}.reference.json"))).unwrap()).unwrap();
        let f = |v: &Value| v.as_f64().unwrap();
        let pts = thermoflow::input::lidar::read_lidar(&dir.join(format!("{stem}.pcd"))).unwrap();
        assert_eq!(pts.len() as u64, truth["points_finite_xyz"].as_u64().unwrap(), "{stem}");
        for k in 0..3 {
            let lo = pts.xyz.iter().map(|p| p[k]).fold(f64::INFINITY, f64::min);
            let hi = pts.xyz.iter().map(|p| p[k]).fold(f64::NEG_INFINITY, f64::max);
            let mean = pts.xyz.iter().map(|p| p[k]).sum::<f64>() / pts.len() as f64;
            assert_eq!(lo, f(&truth["xyz_min"][k]), "{stem} min {k}");
            assert_eq!(hi, f(&truth["xyz_max"][k]), "{stem} max {k}");
            assert!((mean - f(&truth["xyz_mean"][k])).abs() < 1e-9, "{stem} mean {k}: {mean}");
            assert_eq!(pts.xyz[0][k], f(&truth["first_finite_point"]["xyz"][k]), "{stem} first point");
        }
    }
}
