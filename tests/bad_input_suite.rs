//! The bad-input suite: every case damages one file of a copy of a campaign that was already
//! run once into OUT, runs again on that OUT, and checks what the user gets: for a bad scan,
//! exit code 3 with that scan skipped and named in run.json by its file and cause, every other
//! scan's partition byte for byte as before; for a bad campaign, calibration, pipeline or
//! argument, exit code 2 with one `error:` line naming the file (or option) and the cause, and
//! OUT byte for byte as before. In every case: no panic, no temporary file, no NaN written.
mod common;
use common::*;
use std::path::{Path, PathBuf};

/// What a case damages, and what it must give.
struct Case {
    name: &'static str,
    /// Damages the campaign copy; returns the file the message must name, and extra arguments.
    damage: fn(&Path) -> (PathBuf, Vec<String>),
    /// The scan that is skipped (room, scan), or None for a fatal error.
    skipped: Option<(&'static str, &'static str)>,
    /// A fragment the message must hold.
    cause: &'static str,
}

fn scan(c: &Path, room: &str, scan: &str, file: &str) -> PathBuf {
    c.join("rooms").join(room).join("scans").join(scan).join(file)
}

fn edit(f: &Path, what: impl FnOnce(Vec<u8>) -> Vec<u8>) {
    let bytes = std::fs::read(f).unwrap();
    std::fs::write(f, what(bytes)).unwrap();
}

fn replace(f: &Path, from: &str, to: &str) {
    let text = std::fs::read_to_string(f).unwrap();
    assert!(text.contains(from), "{} lacks {from:?}", f.display());
    std::fs::write(f, text.replacen(from, to, 1)).unwrap();
}

fn ply_body(bytes: &[u8]) -> usize {
    bytes.windows(11).position(|w| w == b"end_header\n").unwrap() + 11
}

fn none() -> Vec<String> {
    Vec::new()
}

const S: Option<(&str, &str)> = Some(("room00", "s001"));

/// A real E57 file that holds images and no point cloud (the shared reference data beside the
/// repository; its case is left out, with a line saying so, where that data is not there).
const IMAGES_ONLY_E57: &str = "reference/e57_libe57format_testdata/PinholeImageWithDistortionParameters.e57";

fn cases() -> Vec<Case> {
    let mut cases = all_cases();
    if shared(IMAGES_ONLY_E57).is_none() {
        cases.retain(|c| c.name != "an E57 file of images only");
    }
    cases
}

fn all_cases() -> Vec<Case> {
    vec![
        // LiDAR files.
        Case {
            name: "truncated PLY",
            damage: |c| {
                let f = scan(c, "room00", "s001", "lidar.ply");
                edit(&f, |b| b[..b.len() / 2].to_vec());
                (f, none())
            },
            skipped: S,
            cause: "truncated",
        },
        Case {
            name: "empty PLY",
            damage: |c| {
                let f = scan(c, "room00", "s001", "lidar.ply");
                std::fs::write(&f, b"").unwrap();
                (f, none())
            },
            skipped: S,
            cause: "not a PLY file",
        },
        Case {
            name: "not a PLY at all",
            damage: |c| {
                let f = scan(c, "room00", "s001", "lidar.ply");
                std::fs::write(&f, b"garbage").unwrap();
                (f, none())
            },
            skipped: S,
            cause: "not a PLY file",
        },
        Case {
            name: "PLY header claims fewer vertices",
            damage: |c| {
                let f = scan(c, "room00", "s001", "lidar.ply");
                let n = small_config().points_per_scan;
                replace_bytes(&f, &format!("element vertex {n}\n"), &format!("element vertex {}\n", n - 10));
                (f, none())
            },
            skipped: S,
            cause: "declares 3990 vertices",
        },
        Case {
            name: "PLY header claims a billion vertices",
            damage: |c| {
                let f = scan(c, "room00", "s001", "lidar.ply");
                let n = small_config().points_per_scan;
                replace_bytes(&f, &format!("element vertex {n}\n"), "element vertex 1000000000\n");
                (f, none())
            },
            skipped: S,
            cause: "1000000000",
        },
        Case {
            name: "PLY of an unknown format",
            damage: |c| {
                let f = scan(c, "room00", "s001", "lidar.ply");
                replace_bytes(&f, "format binary_little_endian 1.0", "format binary_middle_endian 1.0");
                (f, none())
            },
            skipped: S,
            cause: "format",
        },
        Case {
            name: "PLY without a z property",
            damage: |c| {
                let f = scan(c, "room00", "s001", "lidar.ply");
                replace_bytes(&f, "property float z\n", "property float w\n");
                (f, none())
            },
            skipped: S,
            cause: "z",
        },
        Case {
            name: "PLY with a NaN coordinate",
            damage: |c| {
                let f = scan(c, "room00", "s001", "lidar.ply");
                edit(&f, |mut b| {
                    let body = ply_body(&b);
                    b[body + 20 * 7 + 4..body + 20 * 7 + 8].copy_from_slice(&f32::NAN.to_le_bytes());
                    b
                });
                (f, none())
            },
            skipped: S,
            cause: "vertex 7 has a non-finite coordinate",
        },
        Case {
            name: "PLY with an infinite coordinate",
            damage: |c| {
                let f = scan(c, "room00", "s001", "lidar.ply");
                edit(&f, |mut b| {
                    let body = ply_body(&b);
                    b[body + 20 * 9..body + 20 * 9 + 4].copy_from_slice(&f32::INFINITY.to_le_bytes());
                    b
                });
                (f, none())
            },
            skipped: S,
            cause: "vertex 9 has a non-finite coordinate",
        },
        Case {
            name: "ASCII PLY with a word for a number",
            damage: |c| {
                let f = scan(c, "room00", "s001", "lidar.ply");
                std::fs::write(
                    &f,
                    "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n1 two 3\n",
                )
                .unwrap();
                (f, none())
            },
            skipped: S,
            cause: "vertex 1: 'two' is not a number",
        },
        Case {
            name: "no LiDAR file",
            damage: |c| {
                let f = scan(c, "room00", "s001", "lidar.ply");
                std::fs::remove_file(&f).unwrap();
                (f.parent().unwrap().to_path_buf(), none())
            },
            skipped: S,
            cause: "lidar",
        },
        Case {
            name: "a LAS file that is not one",
            damage: |c| {
                let f = scan(c, "room00", "s001", "lidar.ply");
                std::fs::remove_file(&f).unwrap();
                let las = f.with_extension("las");
                std::fs::write(&las, b"LASF\x00\x00\x00\x00short").unwrap();
                (las, none())
            },
            skipped: S,
            cause: "truncated: 13 bytes, shorter than a LAS header",
        },
        Case {
            name: "a Parquet LiDAR file that is not one",
            damage: |c| {
                let f = scan(c, "room00", "s001", "lidar.ply");
                std::fs::remove_file(&f).unwrap();
                let pq = f.with_extension("parquet");
                std::fs::write(&pq, b"PAR1 this is not parquet PAR1").unwrap();
                (pq, none())
            },
            skipped: S,
            cause: "not a readable Parquet file",
        },
        Case {
            name: "a PCD whose compressed data is cut short",
            damage: |c| {
                let f = scan(c, "room00", "s001", "lidar.ply");
                std::fs::remove_file(&f).unwrap();
                let pcd = f.with_extension("pcd");
                let mut b = b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 100\nHEIGHT 1\nPOINTS 100\nDATA binary_compressed\n".to_vec();
                b.extend_from_slice(&1000u32.to_le_bytes());
                b.extend_from_slice(&1200u32.to_le_bytes());
                b.extend_from_slice(&[31; 40]);
                std::fs::write(&pcd, b).unwrap();
                (pcd, none())
            },
            skipped: S,
            cause: "truncated: 1000 compressed bytes announced, 40 there",
        },
        Case {
            name: "a PCD without a z field",
            damage: |c| {
                let f = scan(c, "room00", "s001", "lidar.ply");
                std::fs::remove_file(&f).unwrap();
                let pcd = f.with_extension("pcd");
                std::fs::write(&pcd, "VERSION 0.7\nFIELDS x y w\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n1 2 3\n")
                    .unwrap();
                (pcd, none())
            },
            skipped: S,
            cause: "no x, y and z fields",
        },
        Case {
            name: "an E57 file cut short",
            damage: |c| {
                let f = scan(c, "room00", "s001", "lidar.ply");
                std::fs::remove_file(&f).unwrap();
                let e57 = f.with_extension("e57");
                let real = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/reference/e57_cry_inc/tinyCartesianFloatRgb.e57");
                let bytes = std::fs::read(&real).unwrap_or_else(|_| b"ASTM-E57".to_vec());
                std::fs::write(&e57, &bytes[..bytes.len() / 2]).unwrap();
                (e57, none())
            },
            skipped: S,
            cause: "not a readable E57 file",
        },
        Case {
            name: "an E57 file of images only",
            damage: |c| {
                let f = scan(c, "room00", "s001", "lidar.ply");
                std::fs::remove_file(&f).unwrap();
                let e57 = f.with_extension("e57");
                std::fs::copy(shared(IMAGES_ONLY_E57).expect("the case is listed only with the file"), &e57).unwrap();
                (e57, none())
            },
            skipped: S,
            cause: "holds no point cloud",
        },
        // Images.
        Case {
            name: "8-bit TIR image",
            damage: |c| {
                let f = scan(c, "room00", "s001", "tir.png");
                image::open(&f).unwrap().to_luma8().save(&f).unwrap();
                (f, none())
            },
            skipped: S,
            cause: "16-bit",
        },
        Case {
            name: "truncated TIR image",
            damage: |c| {
                let f = scan(c, "room00", "s001", "tir.png");
                edit(&f, |b| b[..b.len() / 3].to_vec());
                (f, none())
            },
            skipped: S,
            cause: "",
        },
        Case {
            name: "no TIR image",
            damage: |c| {
                let f = scan(c, "room00", "s001", "tir.png");
                std::fs::remove_file(&f).unwrap();
                (f.parent().unwrap().to_path_buf(), none())
            },
            skipped: S,
            cause: "tir",
        },
        Case {
            name: "a FLIR JPEG without FLIR data",
            damage: |c| {
                let f = scan(c, "room00", "s001", "tir.png");
                std::fs::remove_file(&f).unwrap();
                let jpg = f.with_extension("jpg");
                let rgb = image::RgbImage::from_pixel(232, 174, image::Rgb([90, 90, 90]));
                rgb.save(&jpg).unwrap();
                (jpg, none())
            },
            skipped: S,
            cause: "FLIR",
        },
        Case {
            name: "RGB image of the wrong size",
            damage: |c| {
                let f = scan(c, "room00", "s001", "rgb.png");
                let img = image::open(&f).unwrap().to_rgb8();
                image::imageops::resize(&img, 100, 50, image::imageops::FilterType::Nearest).save(&f).unwrap();
                (f, none())
            },
            skipped: S,
            cause: "calibration says 320×180",
        },
        Case {
            name: "RGB image that is not an image",
            damage: |c| {
                let f = scan(c, "room00", "s001", "rgb.png");
                std::fs::write(&f, b"\x89PNG\r\n\x1a\nrubbish").unwrap();
                (f, none())
            },
            skipped: S,
            cause: "",
        },
        // Poses.
        Case {
            name: "pose.toml that is not TOML",
            damage: |c| {
                let f = scan(c, "room00", "s001", "pose.toml");
                std::fs::write(&f, "yaw_deg = = 3\n").unwrap();
                (f, none())
            },
            skipped: S,
            cause: "invalid TOML",
        },
        Case {
            name: "pose.toml without its yaw",
            damage: |c| {
                let f = scan(c, "room00", "s001", "pose.toml");
                let text = std::fs::read_to_string(&f).unwrap();
                let kept: String = text.lines().filter(|l| !l.starts_with("yaw_deg")).map(|l| format!("{l}\n")).collect();
                std::fs::write(&f, kept).unwrap();
                (f, none())
            },
            skipped: S,
            cause: "yaw_deg",
        },
        Case {
            name: "pose.toml whose lidar_to_world is no rotation",
            damage: |c| {
                let f = scan(c, "room00", "s001", "pose.toml");
                let mut text = std::fs::read_to_string(&f).unwrap();
                text.push_str(
                    "\n[lidar_to_world]\nrotation = [[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 1.0]]\ntranslation = [0.0, 0.0, 0.0]\n",
                );
                std::fs::write(&f, text).unwrap();
                (f, none())
            },
            skipped: S,
            cause: "lidar_to_world: rotation is not orthonormal",
        },
        Case {
            name: "pose.toml with an infinite pitch",
            damage: |c| {
                let f = scan(c, "room00", "s001", "pose.toml");
                let text = std::fs::read_to_string(&f).unwrap();
                let kept: String = text
                    .lines()
                    .map(|l| if l.starts_with("pitch_deg") { "pitch_deg = inf".to_string() } else { l.to_string() })
                    .map(|l| format!("{l}\n"))
                    .collect();
                std::fs::write(&f, kept).unwrap();
                (f, none())
            },
            skipped: S,
            cause: "pitch",
        },
        // The campaign, its calibration, the pipeline, the arguments: fatal.
        Case {
            name: "campaign.toml that is not TOML",
            damage: |c| {
                let f = c.join("campaign.toml");
                std::fs::write(&f, "name = \"x\nformat_version = 1\n").unwrap();
                (f, none())
            },
            skipped: None,
            cause: "TOML",
        },
        Case {
            name: "campaign.toml of a future format",
            damage: |c| {
                let f = c.join("campaign.toml");
                replace(&f, "format_version = 1", "format_version = 99");
                (f, none())
            },
            skipped: None,
            cause: "99",
        },
        Case {
            name: "no calibration.toml",
            damage: |c| {
                let f = c.join("calibration.toml");
                std::fs::remove_file(&f).unwrap();
                (f, none())
            },
            skipped: None,
            cause: "",
        },
        Case {
            name: "calibration.toml that is not TOML",
            damage: |c| {
                let f = c.join("calibration.toml");
                std::fs::write(&f, "format_version = 1\n[rig\n").unwrap();
                (f, none())
            },
            skipped: None,
            cause: "TOML",
        },
        Case {
            name: "a rotation that is not one",
            damage: |c| {
                let f = c.join("calibration.toml");
                replace(&f, "rotation = [[", "rotation = [[1.5, 0.0, 0.0], [");
                (f, none())
            },
            skipped: None,
            cause: "rotation",
        },
        Case {
            name: "a negative focal length",
            damage: |c| {
                let f = c.join("calibration.toml");
                let text = std::fs::read_to_string(&f).unwrap();
                let at = text.find("\nfx = ").unwrap() + 6;
                std::fs::write(&f, format!("{}-{}", &text[..at], &text[at..])).unwrap();
                (f, none())
            },
            skipped: None,
            cause: "fx",
        },
        Case {
            name: "a room with a space in its name",
            damage: |c| {
                let d = c.join("rooms").join("bad room");
                std::fs::rename(c.join("rooms").join("room01"), &d).unwrap();
                (d, none())
            },
            skipped: None,
            cause: "invalid name",
        },
        Case {
            name: "a room named ..x",
            damage: |c| {
                let d = c.join("rooms").join("..x");
                std::fs::rename(c.join("rooms").join("room01"), &d).unwrap();
                (d, none())
            },
            skipped: None,
            cause: "invalid name",
        },
        Case {
            name: "a pipeline spec that is not TOML",
            damage: |c| {
                let f = c.join("spec.toml");
                std::fs::write(&f, "name = [\n").unwrap();
                let args = vec!["--pipeline".to_string(), f.display().to_string()];
                (f, args)
            },
            skipped: None,
            cause: "",
        },
        Case {
            name: "a pipeline spec with an unknown parameter",
            damage: |c| {
                let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines/trimodal-360.toml");
                let f = c.join("spec.toml");
                let text = std::fs::read_to_string(base).unwrap();
                std::fs::write(&f, text.replacen("[operators.tir]", "[operators.tir]\nno_such_knob = 3", 1)).unwrap();
                let args = vec!["--pipeline".to_string(), f.display().to_string()];
                (f, args)
            },
            skipped: None,
            cause: "no_such_knob",
        },
        Case {
            name: "a campaign directory that does not exist",
            damage: |c| {
                std::fs::remove_dir_all(c).unwrap();
                (c.to_path_buf(), none())
            },
            skipped: None,
            cause: "",
        },
    ]
}

fn replace_bytes(f: &Path, from: &str, to: &str) {
    edit(f, |bytes| {
        let at = bytes.windows(from.len()).position(|w| w == from.as_bytes()).unwrap_or_else(|| panic!("{from:?} not found"));
        let mut out = bytes[..at].to_vec();
        out.extend_from_slice(to.as_bytes());
        out.extend_from_slice(&bytes[at + from.len()..]);
        out
    });
}

fn contents(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    files(dir).into_iter().filter(|f| !f.ends_with(".thermoflow.lock")).map(|f| (f.clone(), std::fs::read(dir.join(&f)).unwrap())).collect()
}

#[test]
fn the_bad_input_suite() {
    let t = tempfile::tempdir().unwrap();
    // The output every case starts from: a complete run of the pristine campaign.
    let before = t.path().join("before");
    assert!(run(campaign(), &before, &[]).status.success());
    let before_files = contents(&before);
    let cases = cases();
    let mut failures = Vec::new();
    for (k, case) in cases.iter().enumerate() {
        let dir = t.path().join(format!("case{k}"));
        let c = dir.join("campaign");
        copy_dir(campaign(), &c);
        let out = dir.join("out");
        copy_dir(&before, &out);
        let (file, extra) = (case.damage)(&c);
        let extra: Vec<&str> = extra.iter().map(String::as_str).collect();
        let o = run(&c, &out, &extra);
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        let mut problems = Vec::new();
        if err.contains("panicked") || err.contains("RUST_BACKTRACE") {
            problems.push("a panic".to_string());
        }
        if files(&out).iter().any(|f| f.to_string_lossy().ends_with(".tmp")) {
            problems.push("a temporary file left".into());
        }
        let named = file.display().to_string();
        let mut said = String::new();
        match case.skipped {
            Some((room, scan)) => {
                if o.status.code() != Some(3) {
                    problems.push(format!("exit {:?}, not 3", o.status.code()));
                }
                let report: serde_json::Value =
                    std::fs::read(out.join("run.json")).ok().and_then(|b| serde_json::from_slice(&b).ok()).unwrap_or_default();
                let skipped = report["skipped"].as_array().cloned().unwrap_or_default();
                let message = skipped.first().and_then(|s| s["error"].as_str()).unwrap_or("").to_string();
                said.clone_from(&message);
                if skipped.len() != 1 || skipped[0]["room"] != room || skipped[0]["scan"] != scan {
                    problems.push(format!("skipped {skipped:?}, not {room}/{scan} alone"));
                }
                if message.contains('\n') || !message.contains(&named) || !message.contains(case.cause) {
                    problems.push(format!("message {message:?} does not name {named} and '{}'", case.cause));
                }
                // Every other scan's partition is as it was.
                let part = format!("points/room={room}/scan={scan}/");
                let now = contents(&out);
                for (f, bytes) in before_files.iter().filter(|(f, _)| f.starts_with("points") && !f.to_string_lossy().starts_with(&part)) {
                    if now.iter().find(|(g, _)| g == f).is_none_or(|(_, b)| b != bytes) {
                        problems.push(format!("{} changed", f.display()));
                    }
                }
                if out.join(&part).exists() {
                    problems.push(format!("{part} still there"));
                }
            }
            None => {
                if o.status.code() != Some(2) {
                    problems.push(format!("exit {:?}, not 2", o.status.code()));
                }
                let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
                said = lines.join(" / ");
                if lines.len() != 1 || !lines[0].starts_with("error:") || !lines[0].contains(&named) || !lines[0].contains(case.cause) {
                    problems.push(format!("not one error line naming {named} and '{}': {err:?}", case.cause));
                }
                if contents(&out) != before_files {
                    problems.push("OUT changed".into());
                }
            }
        }
        let said = said.replace(&c.display().to_string(), "CAMPAIGN");
        eprintln!("{:<45} {}: {said}", case.name, if problems.is_empty() { "ok".to_string() } else { problems.join("; ") });
        if !problems.is_empty() {
            failures.push(format!("{}: {}", case.name, problems.join("; ")));
        }
    }
    eprintln!("{} cases, {} failed", cases.len(), failures.len());
    assert!(failures.is_empty(), "{failures:#?}");
    assert!(cases.len() >= 30);
}
