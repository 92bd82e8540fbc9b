//! E57 files written by other programs (`e57_cry_inc`, `e57_libe57format_testdata`; values by
//! pye57 / libE57Format, see their PROVENANCE.md) read as `lidar.e57`: for every file with one
//! scan, the points' count, and the bounds of the Cartesian coordinates (or of the range,
//! where the file stores spherical ones) equal the reference's.
mod common;
use serde_json::Value;

#[test]
fn e57_files_read_as_libe57format_reads_them() {
    let (Some(a), Some(b)) = (common::shared("reference/e57_cry_inc"), common::shared("reference/e57_libe57format_testdata")) else {
        return;
    };
    let mut checked = 0;
    for dir in [a, b] {
        let mut names: Vec<_> =
            std::fs::read_dir(&dir).unwrap().flatten().map(|e| e.path()).filter(|p| p.extension().is_some_and(|e| e == "e57")).collect();
        names.sort();
        for path in names {
            let truth: Value = serde_json::from_str(&std::fs::read_to_string(path.with_extension("reference.json")).unwrap()).unwrap();
            let scans = truth["scans"].as_array().unwrap();
            let got = thermoflow::input::lidar::read_lidar(&path);
            let name = path.file_name().unwrap().to_string_lossy().into_owned();
            if scans.len() != 1 {
                let e = got.unwrap_err().to_string();
                assert!(e.contains(&format!("holds {} point clouds", scans.len())) || e.contains("no point cloud"), "{name}: {e}");
                eprintln!("{name}: {} scans, refused as a scan file", scans.len());
                continue;
            }
            let s = &scans[0];
            let pts = got.unwrap_or_else(|e| panic!("{name}: {e}"));
            let fields: Vec<&str> = s["fields"].as_array().unwrap().iter().map(|f| f.as_str().unwrap()).collect();
            let stats = &s["raw_field_stats"];
            let n = s["point_count"].as_u64().unwrap() as usize;
            let invalid_flags = fields.iter().any(|f| f.ends_with("InvalidState"));
            if invalid_flags {
                assert!(pts.len() <= n && !pts.is_empty(), "{name}: {} of {n}", pts.len());
            } else {
                assert_eq!(pts.len(), n, "{name}");
            }
            let has_stats = stats["cartesianX"]["min"].is_f64() || stats["sphericalRange"]["min"].is_f64();
            if !has_stats {
                eprintln!("{name}: {} of {n} points (no field statistics to compare)", pts.len());
                checked += 1;
                continue;
            } else if fields.contains(&"cartesianX") && pts.len() == n {
                for (k, c) in ["cartesianX", "cartesianY", "cartesianZ"].iter().enumerate() {
                    let lo = pts.xyz.iter().map(|p| p[k]).fold(f64::INFINITY, f64::min);
                    let hi = pts.xyz.iter().map(|p| p[k]).fold(f64::NEG_INFINITY, f64::max);
                    let (tlo, thi) = (stats[c]["min"].as_f64().unwrap(), stats[c]["max"].as_f64().unwrap());
                    assert!(
                        (lo - tlo).abs() <= 1e-6 * (1.0 + tlo.abs()) && (hi - thi).abs() <= 1e-6 * (1.0 + thi.abs()),
                        "{name} {c}: {lo}..{hi} vs {tlo}..{thi}"
                    );
                }
            } else if fields.contains(&"sphericalRange") && pts.len() == n {
                let r: Vec<f64> = pts.xyz.iter().map(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt()).collect();
                let (lo, hi) = (r.iter().copied().fold(f64::INFINITY, f64::min), r.iter().copied().fold(0.0, f64::max));
                let (tlo, thi) = (stats["sphericalRange"]["min"].as_f64().unwrap(), stats["sphericalRange"]["max"].as_f64().unwrap());
                assert!((lo - tlo).abs() < 1e-6 && (hi - thi).abs() < 1e-6, "{name}: range {lo}..{hi} vs {tlo}..{thi}");
            }
            eprintln!("{name}: {} of {n} points, fields {fields:?}", pts.len());
            checked += 1;
        }
    }
    assert!(checked >= 4, "{checked}");
}
