//! Incremental reprocessing: after every edit of a seeded random sequence of calibration,
//! settings, pipeline and input edits, a rerun on the previous output recomputes only what
//! the edit affects (checked against `--explain`) and gives the tables of a from-scratch run,
//! byte for byte.
mod common;
use common::{assert_same_tables, copy_campaign, run, spec_with, thermoflow, Rng};
use std::path::{Path, PathBuf};

fn edit_toml(path: &Path, f: impl FnOnce(&mut toml::Table)) {
    let mut doc: toml::Table = toml::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    f(&mut doc);
    std::fs::write(path, toml::to_string(&doc).unwrap()).unwrap();
}

fn table<'a>(doc: &'a mut toml::Table, path: &[&str]) -> &'a mut toml::Table {
    let mut t = doc;
    for k in path {
        t = t.entry(k.to_string()).or_insert_with(|| toml::Value::Table(Default::default())).as_table_mut().unwrap();
    }
    t
}

fn nudge(v: &mut toml::Value, by: f64) {
    *v = toml::Value::Float(v.as_float().unwrap() + by);
}

/// What an edit is expected to recompute: per scan (room, scan) the groups, or None when the
/// expectation is not checked for that scan; and whether elements are recomputed.
#[derive(Debug)]
struct Expect {
    scans: Vec<((String, String), Vec<&'static str>)>,
    others: Option<Vec<&'static str>>,
    elements: Option<bool>,
}

fn explain(campaign: &Path, out: &Path, spec: &Path) -> serde_json::Value {
    let o = thermoflow(&[
        "run",
        campaign.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--pipeline",
        spec.to_str().unwrap(),
        "--explain",
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

fn check(plan: &serde_json::Value, e: &Expect, what: &str) {
    for s in plan["scans"].as_array().unwrap() {
        let key = (s["room"].as_str().unwrap().to_string(), s["scan"].as_str().unwrap().to_string());
        let got: Vec<&str> = s["recompute"].as_array().unwrap().iter().map(|v| v.as_str().unwrap()).collect();
        let want = e.scans.iter().find(|(k, _)| *k == key).map(|(_, w)| w.clone()).or(e.others.clone());
        if let Some(want) = want {
            assert_eq!(got, want, "{what}: {}/{} (reasons {})", key.0, key.1, s["reasons"]);
        }
    }
    if let Some(el) = e.elements {
        for r in plan["rooms"].as_array().unwrap() {
            assert_eq!(r["recompute_elements"].as_bool().unwrap(), el, "{what}: elements of {}", r["room"]);
        }
    }
}

const ALL: [&str; 4] = ["geometry", "rgb", "tir", "thermal"];

fn scan_dirs(campaign: &Path) -> Vec<(String, String, PathBuf)> {
    let mut out = Vec::new();
    for room in ["room00", "room01"] {
        let dir = campaign.join("rooms").join(room).join("scans");
        let mut names: Vec<String> =
            std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
        names.sort();
        out.extend(names.into_iter().map(|n| (room.to_string(), n.clone(), dir.join(n))));
    }
    out
}

/// Applies edit `k` with random magnitude; returns what it should recompute.
/// The spec's parameters set so far (they accumulate, as the campaign's edits do).
type Settings = std::collections::BTreeMap<&'static str, String>;

fn respec(specs: &Path, step: usize, settings: &Settings) -> PathBuf {
    let set: Vec<(&str, &str)> = settings.iter().map(|(k, v)| (*k, v.as_str())).collect();
    spec_with(specs, &format!("spec{step}"), &set)
}

fn apply(
    k: usize,
    rng: &mut Rng,
    campaign: &Path,
    spec: &mut PathBuf,
    specs: &Path,
    settings: &mut Settings,
    step: usize,
) -> (String, Expect) {
    let cal = campaign.join("calibration.toml");
    let some = |scans: Vec<((String, String), Vec<&'static str>)>, others: Option<Vec<&'static str>>, elements: Option<bool>| Expect {
        scans,
        others,
        elements,
    };
    match k {
        0 => {
            let e = 0.85 + 0.1 * rng.unit();
            edit_toml(&campaign.join("campaign.toml"), |d| {
                table(d, &["thermal"]).insert("emissivity".into(), toml::Value::Float(e));
            });
            (format!("emissivity {e:.3}"), some(vec![], Some(vec!["thermal"]), Some(true)))
        }
        1 => {
            let t = 15.0 + 10.0 * rng.unit();
            edit_toml(&campaign.join("rooms/room00/room.toml"), |d| {
                table(d, &["thermal"]).insert("reflected_temp_c".into(), toml::Value::Float(t));
            });
            let room00: Vec<_> =
                scan_dirs(campaign).into_iter().filter(|s| s.0 == "room00").map(|s| ((s.0, s.1), vec!["thermal"])).collect();
            (format!("room00 reflected {t:.2} °C"), some(room00, Some(vec![]), None))
        }
        2 => {
            let by = 0.004 * (rng.unit() - 0.5);
            edit_toml(&cal, |d| nudge(&mut table(d, &["cameras", "tir"])["translation"].as_array_mut().unwrap()[0], by));
            ("TIR extrinsics".into(), some(vec![], Some(vec!["tir", "thermal"]), Some(true)))
        }
        3 => {
            edit_toml(&cal, |d| nudge(&mut table(d, &["cameras", "rgb"])["fx"], 2.0 * (rng.unit() - 0.5)));
            ("RGB intrinsics".into(), some(vec![], Some(vec!["rgb"]), Some(false)))
        }
        4 => {
            edit_toml(&cal, |d| nudge(&mut table(d, &["rig"])["yaw_axis_point_m"].as_array_mut().unwrap()[0], 0.002 * (rng.unit() - 0.5)));
            ("rig axis point".into(), some(vec![], Some(ALL.to_vec()), Some(true)))
        }
        5 => {
            let tol = format!("{:.4}", 0.01 + 0.03 * rng.unit());
            settings.insert("tir.abs_tolerance_m", tol.clone());
            *spec = respec(specs, step, settings);
            (format!("pipeline tir.abs_tolerance_m {tol}"), some(vec![], Some(vec!["tir", "thermal"]), None))
        }
        6 => {
            let n = (30 + rng.below(40)).to_string();
            settings.insert("elements.min_points", n.clone());
            *spec = respec(specs, step, settings);
            (format!("pipeline elements.min_points {n}"), some(vec![], Some(vec![]), Some(true)))
        }
        7 => {
            let scans = scan_dirs(campaign);
            let (room, scan, dir) = &scans[rng.below(scans.len())];
            let path = dir.join("tir.png");
            let mut img = image::open(&path).unwrap().into_luma16();
            let (x, y) = (rng.below(img.width() as usize) as u32, rng.below(img.height() as usize) as u32);
            img.get_pixel_mut(x, y).0[0] ^= 0x0101;
            img.save(&path).unwrap();
            (format!("{room}/{scan} tir.png pixel"), some(vec![((room.clone(), scan.clone()), vec!["tir", "thermal"])], Some(vec![]), None))
        }
        8 => {
            let scans = scan_dirs(campaign);
            let (room, scan, dir) = &scans[rng.below(scans.len())];
            edit_toml(&dir.join("pose.toml"), |d| nudge(d.get_mut("yaw_deg").unwrap(), 0.5));
            (format!("{room}/{scan} pose"), some(vec![((room.clone(), scan.clone()), ALL.to_vec())], Some(vec![]), None))
        }
        9 => {
            let scans = scan_dirs(campaign);
            let (room, _, dir) = &scans[rng.below(scans.len())];
            let name = format!("t{step:03}");
            let to = dir.parent().unwrap().join(&name);
            std::fs::create_dir_all(&to).unwrap();
            for f in std::fs::read_dir(dir).unwrap() {
                let f = f.unwrap();
                std::fs::copy(f.path(), to.join(f.file_name())).unwrap();
            }
            (format!("{room}/{name} added"), some(vec![((room.clone(), name), ALL.to_vec())], Some(vec![]), None))
        }
        10 => {
            let scans = scan_dirs(campaign);
            if scans.len() <= 4 {
                return ("nothing (too few scans to remove one)".into(), some(vec![], Some(vec![]), Some(false)));
            }
            let (room, scan, dir) = &scans[rng.below(scans.len())];
            std::fs::remove_dir_all(dir).unwrap();
            (format!("{room}/{scan} removed"), some(vec![], Some(vec![]), None))
        }
        _ => {
            // A comment and reformatting only: nothing changes.
            let text = std::fs::read_to_string(&cal).unwrap();
            std::fs::write(&cal, format!("# edited at step {step}\n\n{text}")).unwrap();
            ("comment in calibration.toml".into(), some(vec![], Some(vec![]), Some(false)))
        }
    }
}

#[test]
fn seeded_random_edits_reprocess_to_the_from_scratch_tables() {
    let dir = tempfile::tempdir().unwrap();
    let campaign = copy_campaign(dir.path());
    let specs = dir.path().join("specs");
    std::fs::create_dir_all(&specs).unwrap();
    let mut spec = spec_with(&specs, "base", &[]);
    let out = dir.path().join("out");
    let spec_arg = |s: &Path| vec!["--pipeline".to_string(), s.to_str().unwrap().to_string()];
    let runs = |out: &Path, s: &Path| {
        let args = spec_arg(s);
        let o = run(&campaign, out, &args.iter().map(String::as_str).collect::<Vec<_>>());
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    runs(&out, &spec);
    let mut rng = Rng(0x0007_e571_ea9e_5eed);
    let mut settings = Settings::new();
    // Every kind of edit once in a seeded random order, then seeded random repeats.
    let mut kinds: Vec<usize> = (0..12).collect();
    for i in (1..kinds.len()).rev() {
        kinds.swap(i, rng.below(i + 1));
    }
    kinds.extend((0..6).map(|_| rng.below(12)));
    for (step, k) in kinds.into_iter().enumerate() {
        let (what, expect) = apply(k, &mut rng, &campaign, &mut spec, &specs, &mut settings, step);
        check(&explain(&campaign, &out, &spec), &expect, &what);
        runs(&out, &spec);
        assert!(explain(&campaign, &out, &spec)["current"].as_bool().unwrap(), "{what}: not current after the rerun");
        let scratch = dir.path().join(format!("scratch{step}"));
        runs(&scratch, &spec);
        assert_same_tables(&out, &scratch);
        std::fs::remove_dir_all(&scratch).unwrap();
        eprintln!("step {step}: {what}: equal to a from-scratch run");
    }
}
