//! Writes that fail: past a file-size limit (`ulimit -f`), on a full file system (a small
//! tmpfs), on a read-only one. Each run recomputes every scan (a changed setting) over an OUT
//! holding a complete earlier run, and must end with exit code 1 and one line naming the file
//! it could not write, leave every earlier file as it was and no temporary file; the same
//! command once the disk is fine again finishes the work, its tables equal to a fresh run's.
mod common;
use common::*;
use std::path::{Path, PathBuf};
use std::process::Command;

/// A spec that changes one setting of every scan's points, so every partition is rewritten.
fn changed_spec(dir: &Path) -> PathBuf {
    spec_with(dir, "changed", &[("temperature.edge_k", "1.5")])
}

fn contents(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    files(dir).into_iter().filter(|f| !f.ends_with(".thermoflow.lock")).map(|f| (f.clone(), std::fs::read(dir.join(&f)).unwrap())).collect()
}

/// Runs `thermoflow run` in a shell that first runs `limit` (e.g. "ulimit -f 64").
fn run_limited(limit: &str, out: &Path, spec: &Path) -> std::process::Output {
    let exe = env!("CARGO_BIN_EXE_thermoflow");
    let script = format!("{limit}; exec \"$0\" run \"$1\" --out \"$2\" --quiet --pipeline \"$3\"");
    Command::new("bash")
        .args(["-c", &script, exe, campaign().to_str().unwrap(), out.to_str().unwrap(), spec.to_str().unwrap()])
        .output()
        .unwrap()
}

/// Exit code 1, one `error:` line naming a file under `out` and holding `cause`, `out` as before.
fn assert_failed_cleanly(o: &std::process::Output, out: &Path, before: &[(PathBuf, Vec<u8>)], cause: &str) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "{err}");
    assert!(lines[0].starts_with(&format!("error: {}", out.display())) && lines[0].contains(cause), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(contents(out) == before, "an earlier file changed: {err}");
    assert!(files(out).iter().all(|f| !f.to_string_lossy().ends_with(".tmp")), "{:?}", files(out));
}

/// Finishes the work with the disk fine again: equal to a fresh run of the same spec.
fn assert_rerun_finishes(out: &Path, spec: &Path, fresh: &Path) {
    let o = run(campaign(), out, &["--pipeline", spec.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_same_tables(fresh, out);
}

#[test]
fn a_file_size_limit() {
    let t = tempfile::tempdir().unwrap();
    let spec = changed_spec(t.path());
    let fresh = t.path().join("fresh");
    assert!(run(campaign(), &fresh, &["--pipeline", spec.to_str().unwrap()]).status.success());
    let out = t.path().join("out");
    assert!(run(campaign(), &out, &[]).status.success());
    let before = contents(&out);
    // 64 KiB: every points partition is larger.
    let o = run_limited("ulimit -f 64", &out, &spec);
    assert_failed_cleanly(&o, &out, &before, "File too large");
    assert_rerun_finishes(&out, &spec, &fresh);
}

/// A tmpfs mounted for the test (root only), unmounted when dropped.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(at: &Path, size: &str) -> Option<Tmpfs> {
        std::fs::create_dir_all(at).unwrap();
        let o = Command::new("mount").args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs", at.to_str().unwrap()]).output().ok()?;
        if !o.status.success() {
            eprintln!("skipped: cannot mount a tmpfs here ({})", String::from_utf8_lossy(&o.stderr).trim());
            return None;
        }
        Some(Tmpfs(at.to_path_buf()))
    }
    fn remount(&self, options: &str) {
        let o = Command::new("mount").args(["-o", &format!("remount,{options}"), self.0.to_str().unwrap()]).output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    fn used_kib(&self) -> u64 {
        let o = Command::new("df").args(["-k", "--output=used", self.0.to_str().unwrap()]).output().unwrap();
        String::from_utf8_lossy(&o.stdout).lines().nth(1).unwrap().trim().parse().unwrap()
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

#[test]
fn a_full_and_a_read_only_file_system() {
    let t = tempfile::tempdir().unwrap();
    let spec = changed_spec(t.path());
    let fresh = t.path().join("fresh");
    assert!(run(campaign(), &fresh, &["--pipeline", spec.to_str().unwrap()]).status.success());
    let Some(fs) = Tmpfs::mount(&t.path().join("disk"), "64m") else { return };
    let out = fs.0.join("out");
    assert!(run(campaign(), &out, &[]).status.success());
    let before = contents(&out);
    // Full: room for the earlier run and 32 KiB more, not for a partition written aside.
    fs.remount(&format!("size={}k", fs.used_kib() + 32));
    let o = run(campaign(), &out, &["--pipeline", spec.to_str().unwrap()]);
    assert_failed_cleanly(&o, &out, &before, "No space left on device");
    // Read-only.
    fs.remount("size=64m,ro");
    let o = run(campaign(), &out, &["--pipeline", spec.to_str().unwrap()]);
    assert_failed_cleanly(&o, &out, &before, "Read-only file system");
    fs.remount("rw");
    assert_rerun_finishes(&out, &spec, &fresh);
}
