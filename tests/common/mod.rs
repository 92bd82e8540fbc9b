//! Shared helpers of the end-to-end tests: a small synthetic campaign made once per test
//! binary, copies to damage, and the CLI.
#![allow(dead_code)]
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;
use thermoflow_datasets::synth::{write_campaign, SynthConfig};

/// A small but complete campaign: 2 rooms × 3 scans × 4000 points, small images.
pub fn small_config() -> SynthConfig {
    SynthConfig {
        rooms: 2,
        seed: 11,
        poses: 3,
        points_per_scan: 4000,
        rgb_size: (320, 180),
        tir_size: (232, 174),
        ..SynthConfig::default()
    }
}

/// The shared pristine campaign (do not modify; use [`copy_campaign`]).
pub fn campaign() -> &'static Path {
    static DIR: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    &DIR.get_or_init(|| {
        let t = tempfile::tempdir().unwrap();
        let p = t.path().join("campaign");
        write_campaign(&p, &small_config()).unwrap();
        (t, p)
    })
    .1
}

pub fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let target = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), target).unwrap();
        }
    }
}

/// A private copy of the campaign under `dir`.
pub fn copy_campaign(dir: &Path) -> PathBuf {
    let p = dir.join("campaign");
    copy_dir(campaign(), &p);
    p
}

/// Runs the thermoflow binary.
pub fn thermoflow(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_thermoflow"))
        .args(args)
        .env("THERMOFLOW_CACHE", std::env::temp_dir().join("thermoflow-test-cache"))
        .output()
        .unwrap()
}

/// Runs `thermoflow run CAMPAIGN --out OUT --quiet` plus extra args.
pub fn run(campaign: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["run", campaign.to_str().unwrap(), "--out", out.to_str().unwrap(), "--quiet"];
    args.extend_from_slice(extra);
    thermoflow(&args)
}

/// Every file under `dir`, relative, sorted.
pub fn files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    fn walk(base: &Path, d: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(d).unwrap() {
            let e = e.unwrap();
            if e.file_type().unwrap().is_dir() {
                walk(base, &e.path(), out);
            } else {
                out.push(e.path().strip_prefix(base).unwrap().to_path_buf());
            }
        }
    }
    if dir.exists() {
        walk(dir, dir, &mut out);
    }
    out.sort();
    out
}

/// Writes `dir/NAME.toml`: the trimodal-360 spec with parameters set, each as
/// ("operator.key", TOML value), e.g. ("tir.scope", "\"room\"").
pub fn spec_with(dir: &Path, name: &str, set: &[(&str, &str)]) -> PathBuf {
    let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines/trimodal-360.toml");
    let mut doc: toml::Table = toml::from_str(&std::fs::read_to_string(base).unwrap()).unwrap();
    doc.insert("name".into(), toml::Value::String(name.into()));
    for (key, lit) in set {
        let (op, param) = key.split_once('.').unwrap();
        let v: toml::Table = toml::from_str(&format!("v = {lit}")).unwrap();
        doc["operators"][op].as_table_mut().unwrap().insert(param.into(), v["v"].clone());
    }
    let p = dir.join(format!("{name}.toml"));
    std::fs::write(&p, toml::to_string(&doc).unwrap()).unwrap();
    p
}

/// Asserts that `a` and `b` hold the same Parquet files with the same bytes.
pub fn assert_same_tables(a: &Path, b: &Path) {
    let tables = |d: &Path| -> Vec<PathBuf> { files(d).into_iter().filter(|f| f.extension().is_some_and(|e| e == "parquet")).collect() };
    let (ta, tb) = (tables(a), tables(b));
    assert_eq!(ta, tb, "different partitions");
    assert!(ta.len() >= 10, "{} tables", ta.len());
    for f in ta {
        assert!(std::fs::read(a.join(&f)).unwrap() == std::fs::read(b.join(&f)).unwrap(), "{} differs", f.display());
    }
}

/// A file or folder of the shared reference data laid beside the repository
/// (`../shared/<rel>`). Missing, the test says "skipped: …" and returns `None`; under
/// `CI=true` it fails instead, since CI always lays that data beside its clone and a skip there
/// would hide a check.
pub fn shared(rel: &str) -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared").join(rel);
    if p.exists() {
        return Some(p);
    }
    assert!(std::env::var("CI").as_deref() != Ok("true"), "{} not present under CI=true", p.display());
    eprintln!("skipped: {} not present (the shared reference data lies beside the repository)", p.display());
    None
}

/// A small deterministic generator (xorshift64*), for seeded test sequences.
pub struct Rng(pub u64);

impl Rng {
    /// The next 64 random bits.
    pub fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    /// Uniform in 0..n (0 for n = 0).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}
