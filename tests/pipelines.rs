//! The shipped pipeline subsets compute only their columns, and specs that do not fit are
//! refused before anything runs, with the file and key named.
mod common;
use arrow_array::cast::AsArray;
use arrow_array::types::Float32Type;
use arrow_array::{Array, RecordBatch};
use common::{campaign, copy_campaign, files, run, thermoflow};
use std::path::Path;
use thermoflow::config::pipeline::OperatorKind;

fn spec(name: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines").join(name).display().to_string()
}

fn read(path: &Path) -> RecordBatch {
    let f = std::fs::File::open(path).unwrap();
    let r = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(f).unwrap().with_batch_size(1 << 20).build().unwrap();
    let mut batches: Vec<RecordBatch> = r.map(|b| b.unwrap()).collect();
    assert_eq!(batches.len(), 1);
    batches.pop().unwrap()
}

/// A private copy of the shared campaign with every file named `image` removed.
fn campaign_without(dir: &Path, image: &str) -> std::path::PathBuf {
    let c = copy_campaign(dir);
    for f in files(&c).into_iter().filter(|f| f.file_name().is_some_and(|n| n == image)) {
        std::fs::remove_file(c.join(f)).unwrap();
    }
    c
}

fn points_files(out: &Path) -> Vec<std::path::PathBuf> {
    files(out).into_iter().filter(|f| f.starts_with("points")).collect()
}

#[test]
fn lidar_thermal_reads_no_rgb_and_keeps_the_temperatures() {
    let t = tempfile::tempdir().unwrap();
    let c = campaign_without(t.path(), "rgb.png");
    let (full, lt) = (t.path().join("full"), t.path().join("lt"));
    assert!(run(campaign(), &full, &[]).status.success());
    let o = run(&c, &lt, &["--pipeline", &spec("lidar-thermal.toml")]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let parts = points_files(&lt);
    assert_eq!(parts, points_files(&full));
    assert_eq!(parts.len(), 6);
    for p in &parts {
        let (a, b) = (read(&full.join(p)), read(&lt.join(p)));
        for col in ["rgb_u", "rgb_v", "r", "g", "b"] {
            assert_eq!(b.column_by_name(col).unwrap().null_count(), b.num_rows(), "{col} of {}", p.display());
        }
        assert_eq!(b.column_by_name("rgb_visible").unwrap().as_boolean().true_count(), 0);
        for col in ["x", "tir_u", "tir_raw", "temperature_c", "emissivity"] {
            assert_eq!(a.column_by_name(col).unwrap(), b.column_by_name(col).unwrap(), "{col} of {}", p.display());
        }
        assert!(b.column_by_name("temperature_c").unwrap().as_primitive::<Float32Type>().iter().flatten().count() > 100);
    }
    // The elements depend on temperatures only: the same tables.
    for f in files(&full).into_iter().filter(|f| f.starts_with("elements") || f.starts_with("element_points")) {
        assert_eq!(std::fs::read(full.join(&f)).unwrap(), std::fs::read(lt.join(&f)).unwrap(), "{}", f.display());
    }
}

#[test]
fn rgb_only_computes_no_temperatures_and_no_elements() {
    let t = tempfile::tempdir().unwrap();
    let c = campaign_without(t.path(), "tir.png");
    let (full, rgb) = (t.path().join("full"), t.path().join("rgb"));
    assert!(run(campaign(), &full, &[]).status.success());
    // An earlier run's elements tables do not survive a pipeline without elements.
    std::fs::create_dir_all(&rgb).unwrap();
    assert!(run(campaign(), &rgb, &[]).status.success());
    let o = run(&c, &rgb, &["--pipeline", &spec("rgb-only.toml")]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!rgb.join("elements").exists() && !rgb.join("element_points").exists());
    for p in points_files(&full) {
        let (a, b) = (read(&full.join(&p)), read(&rgb.join(&p)));
        for col in ["tir_u", "tir_v", "tir_raw", "temperature_c"] {
            assert_eq!(b.column_by_name(col).unwrap().null_count(), b.num_rows(), "{col}");
        }
        for col in ["rgb_u", "rgb_visible", "r", "g", "b", "emissivity"] {
            assert_eq!(a.column_by_name(col).unwrap(), b.column_by_name(col).unwrap(), "{col} of {}", p.display());
        }
    }
}

#[test]
fn rgb_columns_without_rgb_images_are_refused_before_running() {
    let t = tempfile::tempdir().unwrap();
    let c = campaign_without(t.path(), "rgb.png");
    let out = t.path().join("out");
    let o = run(&c, &out, &[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(err.contains("'trimodal-360' computes RGB columns") && err.contains("lidar-thermal"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(!out.exists(), "nothing is written");
}

#[test]
fn a_malformed_spec_names_the_key() {
    let t = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(spec("lidar-thermal.toml")).unwrap();
    let bad = t.path().join("bad.toml");
    std::fs::write(&bad, text.replace("camera = \"tir\"", "camera = \"tir\"\nrel_tolerance = 2.0")).unwrap();
    let o = run(campaign(), &t.path().join("o"), &["--pipeline", bad.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("bad.toml") && err.contains("operators.tir.rel_tolerance = 2 is out of range"), "{err}");
    std::fs::write(&bad, text.replace("input = \"tir\"", "input = \"surface\"")).unwrap();
    let o = thermoflow(&["pipeline", "show", bad.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("operators.temperature.input = \"surface\": type mismatch"), "{err}");
}

#[test]
fn pipeline_show_lists_every_parameter() {
    let o = thermoflow(&["pipeline", "show", &spec("trimodal-360-room.toml")]);
    assert!(o.status.success());
    let s = String::from_utf8_lossy(&o.stdout);
    for key in [
        "tir            project       ← rgb",
        "abs_tolerance_m",
        "scope                    = \"room\"      (default \"scan\")",
        "min_points",
        "head",
    ] {
        assert!(s.contains(key), "{key} missing:\n{s}");
    }
    let n_params: usize = [OperatorKind::Register, OperatorKind::Project, OperatorKind::Planck, OperatorKind::Elements]
        .iter()
        .map(|k| thermoflow::config::pipeline::params_of(*k).len())
        .sum::<usize>()
        + thermoflow::config::pipeline::params_of(OperatorKind::Project).len();
    assert_eq!(s.lines().filter(|l| l.starts_with("    ") && l.contains(" = ")).count(), n_params);
}
