//! Fuzzing every reader on the stable toolchain: inputs made by mutating real files (the
//! reference data's FLIR images, OpenCV's calibration files, the shared sample campaign) and
//! files of a synthetic campaign — bytes flipped, set to boundary values, inserted, deleted,
//! duplicated, spliced between seeds, cut short; in text formats numbers replaced by boundary
//! values and lines deleted or repeated — each read by the reader as a run reads it. A reader
//! may refuse an input (an error), never panic, never take over a second, never ask for
//! memory the file cannot justify (the process's address space is limited to 4 GiB, so such
//! an allocation aborts the test).
//!
//! The test command runs a short round (2000 inputs per reader); a long one is
//! `THERMOFLOW_FUZZ_EXECS=1000000 cargo test --release --test fuzz -- --nocapture --test-threads 1`.
//! A failing input is kept under `target/fuzz/` and becomes a regression case below.
mod common;
use common::Rng;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The longest a reader may take over one input, accepted or refused: a hang or a runaway
/// allocation shows as far more, a loaded machine as less.
const MAX_READ: Duration = Duration::from_secs(1);

const WORDS: [u64; 12] = [0, 1, 2, 0x7f, 0x80, 0xff, 0x7fff, 0xffff, 0x7fff_ffff, 0xffff_ffff, 0x8000_0000, u64::MAX];
const NUMBERS: [&str; 12] = ["0", "-1", "1", "-0", "nan", "inf", "-inf", "1e309", "4294967296", "99999999999999999999", "0.5", "1e-320"];

/// One mutated input from the seeds: 1–4 mutations of one seed.
fn mutate(rng: &mut Rng, seeds: &[Vec<u8>], text: bool) -> Vec<u8> {
    let mut d = seeds[rng.below(seeds.len())].clone();
    for _ in 0..1 + rng.below(4) {
        let len = d.len();
        let at = rng.below(len + 1);
        match rng.below(if text { 10 } else { 8 }) {
            0 if len > 0 => d[at.min(len - 1)] ^= 1 << rng.below(8),
            1 if len > 0 => d[at.min(len - 1)] = WORDS[rng.below(WORDS.len())] as u8,
            2 => {
                let n = 1 + rng.below(16);
                let bytes: Vec<u8> = (0..n).map(|_| rng.next() as u8).collect();
                d.splice(at..at, bytes);
            }
            3 => {
                let most = if rng.below(4) == 0 { len / 4 + 1 } else { 64 };
                let n = 1 + rng.below(most);
                d.drain(at..(at + n).min(len));
            }
            4 if len > 0 => {
                let n = 1 + rng.below(64.min(len));
                let from = rng.below(len - n + 1);
                let piece = d[from..from + n].to_vec();
                d.splice(at..at, piece);
            }
            5 => d.truncate(at),
            6 => {
                let other = &seeds[rng.below(seeds.len())];
                let from = rng.below(other.len() + 1);
                d.truncate(at);
                d.extend_from_slice(&other[from..]);
            }
            7 if len >= 8 => {
                let w = [1usize, 2, 4, 8][rng.below(4)];
                let at = rng.below(len - w + 1);
                let v = WORDS[rng.below(WORDS.len())];
                let bytes = if rng.below(2) == 0 { v.to_le_bytes() } else { v.to_be_bytes() };
                d[at..at + w].copy_from_slice(&bytes[..w]);
            }
            8 => {
                // A number token (a run of digits, signs, dots) replaced by a boundary value.
                let is_num = |c: u8| c.is_ascii_digit() || c == b'.' || c == b'-' || c == b'e';
                if let Some(start) = (at..len).find(|&i| d[i].is_ascii_digit()) {
                    let end = (start..len).find(|&i| !is_num(d[i])).unwrap_or(len);
                    let start = (0..start).rev().take_while(|&i| is_num(d[i])).last().unwrap_or(start);
                    d.splice(start..end, NUMBERS[rng.below(NUMBERS.len())].bytes());
                }
            }
            9 => {
                let lines: Vec<&[u8]> = d.split_inclusive(|c| *c == b'\n').collect();
                if !lines.is_empty() {
                    let k = rng.below(lines.len());
                    let mut out: Vec<u8> = Vec::with_capacity(len + 64);
                    let repeat = rng.below(2) == 0;
                    for (i, l) in lines.iter().enumerate() {
                        if i != k || repeat {
                            out.extend_from_slice(l);
                        }
                        if i == k && repeat {
                            out.extend_from_slice(l);
                        }
                    }
                    d = out;
                }
            }
            _ => d.reverse(),
        }
    }
    d
}

/// CRC-32 (ISO-HDLC, as PNG chunks carry it).
fn crc32(bytes: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in bytes {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 { 0xedb8_8320 ^ (c >> 1) } else { c >> 1 };
        }
    }
    !c
}

/// Sets the CRC of every whole chunk of a PNG, so that a mutation reaches the decoder
/// instead of stopping at the checksum (the structure-aware part of PNG fuzzing).
fn fix_png_crcs(d: &mut [u8]) {
    let mut i = 8;
    while i + 12 <= d.len() {
        let len = u32::from_be_bytes([d[i], d[i + 1], d[i + 2], d[i + 3]]) as usize;
        let Some(end) = (i + 8).checked_add(len).filter(|e| e + 4 <= d.len()) else { break };
        let crc = crc32(&d[i + 4..end]);
        d[end..end + 4].copy_from_slice(&crc.to_be_bytes());
        i = end + 4;
    }
}

/// Runs `read` over mutated inputs written to a file named `name`; asserts no panic and no
/// input over a second. Returns (inputs, refused).
fn fuzz(reader: &str, name: &str, seeds: Vec<Vec<u8>>, text: bool, read: impl Fn(&Path) -> bool) -> (usize, usize) {
    limit_memory();
    assert!(!seeds.is_empty(), "{reader}: no seeds");
    let execs: usize = std::env::var("THERMOFLOW_FUZZ_EXECS").ok().and_then(|v| v.parse().ok()).unwrap_or(2000);
    let shm = Path::new("/dev/shm");
    let dir = if shm.is_dir() { tempfile::tempdir_in(shm) } else { tempfile::tempdir() }.unwrap();
    let file = dir.path().join(name);
    let mut rng = Rng(0x5eed_0000 ^ reader.bytes().fold(0u64, |h, b| h.wrapping_mul(31).wrapping_add(b as u64)));
    let mut failures: Vec<String> = Vec::new();
    let (mut refused, mut slowest, mut done) = (0usize, Duration::ZERO, 0usize);
    let start = Instant::now();
    for k in 0..execs {
        done = k + 1;
        // The seeds themselves first: they must read.
        let mut input = if k < seeds.len() { seeds[k].clone() } else { mutate(&mut rng, &seeds, text) };
        if name.ends_with(".png") && rng.below(4) != 0 {
            fix_png_crcs(&mut input);
        }
        std::fs::write(&file, &input).unwrap();
        let t = Instant::now();
        let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| read(&file)));
        let took = t.elapsed();
        slowest = slowest.max(took);
        let problem = match outcome {
            Err(_) => Some("panicked"),
            Ok(_) if took > MAX_READ => Some("took longer than MAX_READ"),
            Ok(false) if k < seeds.len() => Some("refused a seed"),
            Ok(ok) => {
                refused += usize::from(!ok);
                None
            }
        };
        if let Some(p) = problem {
            let keep = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/fuzz").join(format!("{reader}-{k}-{name}"));
            std::fs::create_dir_all(keep.parent().unwrap()).unwrap();
            std::fs::write(&keep, &input).unwrap();
            failures.push(format!("input {k} {p}: kept as {}", keep.display()));
            if failures.len() >= 5 {
                break;
            }
        }
    }
    let s = start.elapsed().as_secs_f64();
    eprintln!(
        "fuzz {reader:<12} {done} inputs in {s:.1} s ({:.0}/s), {refused} refused, slowest {:.1} ms, {} seeds",
        done as f64 / s,
        slowest.as_secs_f64() * 1e3,
        seeds.len()
    );
    assert!(failures.is_empty(), "{reader}: {failures:#?}");
    (done, refused)
}

/// Limits this test process's address space, so that a reader asking for memory on a lying
/// header's word aborts the test instead of passing by the kernel's overcommit.
fn limit_memory() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let pid = std::process::id().to_string();
        let ok = std::process::Command::new("prlimit").args(["--pid", &pid, "--as=4294967296"]).status().is_ok_and(|s| s.success());
        if !ok {
            eprintln!("note: prlimit not available; fuzzing without an address-space limit");
        }
    });
}

fn read(p: impl AsRef<Path>) -> Vec<u8> {
    std::fs::read(p).unwrap()
}

fn scan_file(name: &str) -> PathBuf {
    common::campaign().join("rooms/room00/scans/s000").join(name)
}

/// A binary PLY cut to its first `n` vertices (the header's count rewritten).
fn small_ply(bytes: &[u8], n: usize) -> Vec<u8> {
    let end = bytes.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    let header = String::from_utf8_lossy(&bytes[..end]).into_owned();
    let count_line = header.lines().find(|l| l.starts_with("element vertex ")).unwrap();
    let total: usize = count_line["element vertex ".len()..].parse().unwrap();
    let stride = (bytes.len() - end) / total;
    let mut out = header.replace(count_line, &format!("element vertex {n}")).into_bytes();
    out.extend_from_slice(&bytes[end..end + n * stride]);
    out
}

#[test]
fn png_crc_of_a_known_chunk() {
    // The IEND chunk's CRC, as every PNG ends.
    assert_eq!(crc32(b"IEND"), 0xae42_6082);
}

#[test]
fn fuzz_ply() {
    let ours = read(scan_file("lidar.ply"));
    let mut seeds = vec![small_ply(&ours, 40), small_ply(&ours, 3)];
    if let Some(p) = common::shared("sample-campaign/rooms/room00/scans/s000/lidar.ply") {
        seeds.push(small_ply(&read(p), 30));
    }
    seeds.push(b"ply\nformat ascii 1.0\ncomment c\nelement camera 1\nproperty float fx\nelement vertex 3\nproperty double x\nproperty double y\nproperty double z\nproperty uchar red\nproperty list uchar int idx\nproperty short label\nend_header\n500\n1 2 3 255 2 0 1 4\n4 5 6 0 0 -1\n7 8 9 1 1 5 2\n".to_vec());
    let mut be = b"ply\nformat binary_big_endian 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nproperty ushort intensity\nend_header\n".to_vec();
    for v in [1.0f32, 2.0, 3.0] {
        be.extend_from_slice(&v.to_be_bytes());
    }
    be.extend_from_slice(&7u16.to_be_bytes());
    for v in [4.0f32, 5.0, 6.0] {
        be.extend_from_slice(&v.to_be_bytes());
    }
    be.extend_from_slice(&9u16.to_be_bytes());
    seeds.push(be);
    fuzz("ply", "lidar.ply", seeds, true, |p| thermoflow::input::lidar::read_lidar(p).is_ok());
}

#[test]
fn fuzz_las_and_laz() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["lidar.las", "lidar.laz"] {
        let path = dir.path().join(format!("seed-{name}"));
        let mut header = las::Builder::default();
        header.point_format = las::point::Format::new(1).unwrap();
        header.point_format.is_compressed = name.ends_with(".laz");
        let mut w = las::Writer::from_path(&path, header.into_header().unwrap()).unwrap();
        for k in 0..20 {
            let p = las::Point { x: k as f64 * 0.5, y: 1.0, z: -2.0, intensity: k, gps_time: Some(k as f64), ..Default::default() };
            w.write_point(p).unwrap();
        }
        w.close().unwrap();
        drop(w);
        fuzz(&name[6..], name, vec![read(&path)], false, |p| thermoflow::input::lidar::read_lidar(p).is_ok());
    }
}

#[test]
fn fuzz_parquet_lidar() {
    use arrow_array::{Float32Array, Int32Array, RecordBatch};
    use std::sync::Arc;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("seed.parquet");
    let xs = Float32Array::from((0..30).map(|k| k as f32).collect::<Vec<_>>());
    let batch = RecordBatch::try_from_iter([
        ("x", Arc::new(xs.clone()) as arrow_array::ArrayRef),
        ("y", Arc::new(xs.clone()) as _),
        ("z", Arc::new(xs) as _),
        ("label", Arc::new(Int32Array::from((0..30).collect::<Vec<i32>>())) as _),
    ])
    .unwrap();
    let mut w = parquet::arrow::ArrowWriter::try_new(std::fs::File::create(&path).unwrap(), batch.schema(), None).unwrap();
    w.write(&batch).unwrap();
    w.close().unwrap();
    fuzz("parquet", "lidar.parquet", vec![read(&path)], false, |p| thermoflow::input::lidar::read_lidar(p).is_ok());
}

/// A FLIR JPEG cut to what the reader reads: the start marker, the "FLIR" APP1 segments and
/// the end marker (the visible JPEG's data is never looked at).
fn flir_segments(jpg: &[u8]) -> Vec<u8> {
    let mut out = vec![0xff, 0xd8];
    let mut i = 2;
    while i + 4 <= jpg.len() && jpg[i] == 0xff && jpg[i + 1] != 0xda {
        let len = u16::from_be_bytes([jpg[i + 2], jpg[i + 3]]) as usize;
        if jpg[i + 1] == 0xe1 && jpg[i + 4..].starts_with(b"FLIR\0") {
            out.extend_from_slice(&jpg[i..i + 2 + len]);
        }
        i += 2 + len;
    }
    out.extend_from_slice(&[0xff, 0xd9]);
    out
}

#[test]
fn fuzz_flir_jpeg() {
    let Some(base) = common::shared("reference") else { return };
    let seeds: Vec<Vec<u8>> = [
        "flir_read_thermal/ax8.jpg",
        "flir_read_thermal/flir_example.jpg",
        "flir_thermimage/IR_2412.jpg",
        "flir_thermstats/FLIR8565.jpg",
        "flir_wikimedia_ex320/BillHotFlashThermography.jpg",
    ]
    .iter()
    .map(|f| flir_segments(&read(base.join(f))))
    .collect();
    fuzz("flir", "tir.jpg", seeds, false, |p| thermoflow::input::flir::read_flir_jpeg(p).is_ok());
}

#[test]
fn fuzz_raw16_png_and_tiff() {
    let mut seeds = vec![read(scan_file("tir.png"))];
    if let Some(p) = common::shared("reference/flir_read_thermal/ax8.raw16.png") {
        seeds.push(read(p));
    }
    let raw = image::ImageBuffer::<image::Luma<u16>, _>::from_fn(40, 30, |x, y| image::Luma([(x * 1000 + y * 7) as u16]));
    let dir = tempfile::tempdir().unwrap();
    let tif = dir.path().join("seed.tif");
    raw.save(&tif).unwrap();
    let tiff_seeds = vec![read(&tif)];
    // The sizes of the seeds, as a run gets them from its calibration.
    let sizes: Vec<(u32, u32)> =
        seeds.iter().chain(&tiff_seeds).map(|b| image::load_from_memory(b).map(|i| (i.width(), i.height())).unwrap()).collect();
    let read16 = |p: &Path| sizes.iter().any(|s| thermoflow::input::images::read_raw16(p, *s).is_ok());
    fuzz("png16", "tir.png", seeds, false, read16);
    fuzz("tiff16", "tir.tif", tiff_seeds, false, read16);
}

#[test]
fn fuzz_rgb_png() {
    let seeds = vec![read(scan_file("rgb.png"))];
    let size = image::load_from_memory(&seeds[0]).map(|i| (i.width(), i.height())).unwrap();
    fuzz("rgb", "rgb.png", seeds, false, |p| thermoflow::input::images::read_rgb(p, size).is_ok());
}

#[test]
fn fuzz_toml_files() {
    let c = common::campaign();
    let mut cal = vec![read(c.join("calibration.toml"))];
    if let Some(p) = common::shared("sample-campaign/calibration.toml") {
        cal.push(read(p));
    }
    fuzz("calibration", "calibration.toml", cal, true, |p| thermoflow::config::campaign::read_calibration(p).is_ok());
    fuzz("pose", "pose.toml", vec![read(scan_file("pose.toml"))], true, |p| thermoflow::config::campaign::read_pose(p).is_ok());
    let specs: Vec<Vec<u8>> = ["trimodal-360.toml", "trimodal-360-icp.toml", "trimodal-360-encoders.toml"]
        .iter()
        .map(|f| read(Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines").join(f)))
        .collect();
    fuzz("pipeline", "spec.toml", specs, true, |p| thermoflow::config::pipeline::read_pipeline(p).is_ok());
    // campaign.toml is read with its rooms: a campaign directory of its own.
    let dir = tempfile::tempdir().unwrap();
    let copy = dir.path().join("campaign");
    common::copy_dir(c, &copy);
    let seeds = vec![read(c.join("campaign.toml"))];
    let target = copy.join("campaign.toml");
    fuzz("campaign", "campaign.toml", seeds, true, |p| {
        std::fs::copy(p, &target).unwrap();
        thermoflow::config::campaign::Campaign::open(&copy).is_ok()
    });
}

#[test]
fn fuzz_calibration_imports() {
    let colmap = b"# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n1 PINHOLE 640 480 520.5 521.0 319.5 239.5\n2 OPENCV 1920 1080 1500 1501 959.5 539.5 -0.1 0.01 0.001 -0.0005\n3 SIMPLE_RADIAL 800 600 700 400 300 0.02\n".to_vec();
    fuzz("colmap", "cameras.txt", vec![colmap], true, |p| thermoflow::tools::calibrate::read_colmap(p, None).is_ok());
    let Some(base) = common::shared("reference/calib_opencv_chessboard") else { return };
    fuzz("opencv-yaml", "camera.yml", vec![read(base.join("left_intrinsics.yml"))], true, |p| {
        thermoflow::tools::calibrate::read_opencv(p, false).is_ok()
    });
    let corners = read(base.join("detected_corners_subpix_opencv4.json"));
    fuzz("corners", "corners.json", vec![corners], true, |p| thermoflow::tools::calibrate::read_corners(p, 9, 6).is_ok());
    let targets = b"target,x,y,z,u,v\na,1.0,2.0,3.5,10.25,20\nb,-1,0.5,4,300,200.5\nc,0,0,4,5,5\nd,1,1,4,6,6\n".to_vec();
    fuzz("targets", "targets.csv", vec![targets], true, |p| thermoflow::tools::calibrate::read_targets(p).is_ok());
}

/// Every input the fuzzing found a reader failing on, kept in `tests/fuzz-regressions/`:
/// each is now refused with an error naming the file, within [`MAX_READ`] as in the fuzzing.
#[test]
fn inputs_the_fuzzing_found() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz-regressions");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        let start = Instant::now();
        let result = if name.ends_with(".tir.png") {
            thermoflow::input::images::read_raw16(&p, (232, 174)).map(|_| ())
        } else {
            thermoflow::input::lidar::read_lidar(&p).map(|_| ())
        };
        let e = result.expect_err(&name).to_string();
        assert!(e.contains(&name) && !e.contains('\n'), "{e}");
        assert!(start.elapsed() < MAX_READ, "{name}: {:?}", start.elapsed());
        eprintln!("{e}");
        n += 1;
    }
    assert!(n >= 7, "{n}");
}

#[test]
fn fuzz_pcd() {
    let header = |fields: &str, size: &str, ty: &str, n: usize, data: &str| {
        format!("# .PCD v0.7\nVERSION 0.7\nFIELDS {fields}\nSIZE {size}\nTYPE {ty}\nCOUNT 1 1 1 1\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n")
    };
    let rows: Vec<[f32; 4]> =
        (0..12).map(|k| [k as f32 * 0.1, 1.0 - k as f32, 2.5, if k % 5 == 0 { f32::NAN } else { k as f32 }]).collect();
    let ascii = header("x y z intensity", "4 4 4 4", "F F F F", rows.len(), "ascii")
        + &rows.iter().map(|r| format!("{} {} {} {}\n", r[0], r[1], r[2], r[3])).collect::<String>();
    let mut binary = header("x y z label", "4 4 4 4", "F F F U", rows.len(), "binary").into_bytes();
    for r in &rows {
        for v in &r[..3] {
            binary.extend_from_slice(&v.to_le_bytes());
        }
        binary.extend_from_slice(&(r[3] as u32).to_le_bytes());
    }
    let mut plain = Vec::new();
    for f in 0..4 {
        for r in &rows {
            plain.extend_from_slice(&r[f].to_le_bytes());
        }
    }
    // LZF: a literal run of the first 8 bytes, then literal runs, one back reference.
    let mut packed = vec![7];
    packed.extend_from_slice(&plain[..8]);
    packed.extend_from_slice(&[0x20, 7]); // 3 bytes from 8 back
    let mut at = 11;
    while at < plain.len() {
        let n = (plain.len() - at).min(32);
        packed.push(n as u8 - 1);
        packed.extend_from_slice(&plain[at..at + n]);
        at += n;
    }
    let mut compressed = header("x y z intensity", "4 4 4 4", "F F F F", rows.len(), "binary_compressed").into_bytes();
    compressed.extend_from_slice(&(packed.len() as u32).to_le_bytes());
    compressed.extend_from_slice(&(plain.len() as u32).to_le_bytes());
    compressed.extend_from_slice(&packed);
    fuzz("pcd", "lidar.pcd", vec![ascii.into_bytes(), binary, compressed], true, |p| thermoflow::input::lidar::read_lidar(p).is_ok());
}

#[test]
fn fuzz_e57() {
    let Some(dir) = common::shared("reference/e57_cry_inc") else { return };
    let seeds: Vec<Vec<u8>> =
        ["tinyCartesianFloatRgb.e57", "tiny_spherical.e57", "tiny_pc_and_images.e57"].iter().map(|f| read(dir.join(f))).collect();
    fuzz("e57", "lidar.e57", seeds, false, |p| thermoflow::input::lidar::read_lidar(p).is_ok());
}
