//! The engine's execution modes give the tables of a plain run: a timely cluster of two
//! processes on loopback, several workers, and a watch over a campaign captured scan by scan.
mod common;
use common::{assert_same_tables, campaign, copy_campaign, run};
use std::io::Write;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// Runs `campaign` as a 2-process timely cluster on loopback into `out`.
fn run_cluster(campaign: &Path, out: &Path, hostfile: &Path, extra: &[&str]) {
    std::fs::write(hostfile, format!("# two processes on loopback\n127.0.0.1:{}\n127.0.0.1:{}\n", free_port(), free_port())).unwrap();
    let spawn = |i: usize| {
        Command::new(env!("CARGO_BIN_EXE_thermoflow"))
            .args(["run", campaign.to_str().unwrap(), "--out", out.to_str().unwrap(), "--quiet"])
            .args(["--processes", "2", "--process", &i.to_string(), "--hostfile", hostfile.to_str().unwrap()])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let (p0, p1) = (spawn(0), spawn(1));
    let (o0, o1) = (p0.wait_with_output().unwrap(), p1.wait_with_output().unwrap());
    assert!(o0.status.success(), "process 0: {}", String::from_utf8_lossy(&o0.stderr));
    assert!(o1.status.success(), "process 1: {}", String::from_utf8_lossy(&o1.stderr));
    assert!(String::from_utf8_lossy(&o1.stdout).contains("process 0 writes"));
}

#[test]
fn two_processes_on_loopback_equal_one_process() {
    let t = tempfile::tempdir().unwrap();
    let (one, two_workers, cluster) = (t.path().join("one"), t.path().join("two-workers"), t.path().join("cluster"));
    assert!(run(campaign(), &one, &["--workers", "1"]).status.success());
    assert!(run(campaign(), &two_workers, &["--workers", "2"]).status.success());
    run_cluster(campaign(), &cluster, &t.path().join("hosts"), &[]);
    assert_same_tables(&one, &two_workers);
    assert_same_tables(&one, &cluster);
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(cluster.join("run.json")).unwrap()).unwrap();
    assert_eq!(report["processes"], 2);
    assert_eq!(report["counts"]["scans_processed"], 6);
}

/// Room-level pipelines pin each room to one worker; in a cluster the rooms of the two
/// processes are processed apart and the tables are still those of one process.
#[test]
fn room_level_pipeline_on_two_processes_equals_one_process() {
    let t = tempfile::tempdir().unwrap();
    let spec = Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines/trimodal-360-room.toml");
    let spec = spec.to_str().unwrap();
    let (one, cluster) = (t.path().join("one"), t.path().join("cluster"));
    assert!(run(campaign(), &one, &["--pipeline", spec]).status.success());
    run_cluster(campaign(), &cluster, &t.path().join("hosts"), &["--pipeline", spec, "--workers", "2"]);
    assert_same_tables(&one, &cluster);
}

/// Every process of a cluster plans a rerun from the lineage on its own (before the cluster
/// connects, so before anything is written): after an edit the rerun recomputes the affected
/// columns of every process's scans and equals a from-scratch run.
#[test]
fn a_cluster_rerun_after_an_edit_equals_a_from_scratch_run() {
    let t = tempfile::tempdir().unwrap();
    let camp = copy_campaign(t.path());
    let (cluster, scratch, hosts) = (t.path().join("cluster"), t.path().join("scratch"), t.path().join("hosts"));
    run_cluster(&camp, &cluster, &hosts, &[]);
    let toml = camp.join("campaign.toml");
    let text = std::fs::read_to_string(&toml).unwrap();
    let edited: String =
        text.lines().map(|l| if l.starts_with("emissivity") { "emissivity = 0.86".to_string() } else { l.to_string() } + "\n").collect();
    assert_ne!(text, edited);
    std::fs::write(&toml, edited).unwrap();
    std::fs::remove_dir_all(camp.join("rooms/room01/scans/s002")).unwrap();
    run_cluster(&camp, &cluster, &hosts, &[]);
    assert!(run(&camp, &scratch, &[]).status.success());
    assert_same_tables(&scratch, &cluster);
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(cluster.join("run.json")).unwrap()).unwrap();
    assert_eq!(report["counts"]["scans_processed"], 5);
}

#[test]
fn cluster_flags_are_checked() {
    let t = tempfile::tempdir().unwrap();
    let out = t.path().join("o");
    let o = run(campaign(), &out, &["--processes", "2"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--hostfile"));
    let hosts = t.path().join("hosts");
    std::fs::write(&hosts, "127.0.0.1:2101\nnot-an-address\n").unwrap();
    let o = run(campaign(), &out, &["--processes", "2", "--hostfile", hosts.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("hosts") && err.contains("not-an-address"), "{err}");
    let o = run(campaign(), &out, &["--processes", "2", "--process", "2", "--hostfile", hosts.to_str().unwrap()]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("--process 2"));
}

/// Copies a scan into place the way a slow rig writes it: the LiDAR file in pieces (pausing
/// longer than the poll interval, before pose.toml exists), the images, pose.toml last.
fn capture_scan(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    let ply = std::fs::read(from.join("lidar.ply")).unwrap();
    let mut f = std::fs::File::create(to.join("lidar.ply")).unwrap();
    let half = ply.len() / 2;
    f.write_all(&ply[..half]).unwrap();
    f.flush().unwrap();
    std::thread::sleep(Duration::from_millis(700));
    f.write_all(&ply[half..]).unwrap();
    drop(f);
    for name in ["rgb.png", "tir.png"] {
        std::fs::copy(from.join(name), to.join(name)).unwrap();
    }
    std::fs::copy(from.join("pose.toml"), to.join("pose.toml")).unwrap();
}

/// A scan whose pose.toml is there before its images, which keep growing for a while in
/// small steps (faster than the poll interval): it must not be taken until they stop.
fn capture_scan_pose_first(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    std::fs::copy(from.join("pose.toml"), to.join("pose.toml")).unwrap();
    std::fs::copy(from.join("lidar.ply"), to.join("lidar.ply")).unwrap();
    std::fs::copy(from.join("rgb.png"), to.join("rgb.png")).unwrap();
    let tir = std::fs::read(from.join("tir.png")).unwrap();
    let mut f = std::fs::File::create(to.join("tir.png")).unwrap();
    for chunk in tir.chunks(tir.len().div_ceil(12)) {
        f.write_all(chunk).unwrap();
        f.flush().unwrap();
        std::thread::sleep(Duration::from_millis(60));
    }
}

#[test]
fn watch_mode_equals_a_batch_run() {
    watch_equals_batch(None, false);
}

/// A scan whose LiDAR file is truncated is skipped while watching, tried again at the end,
/// and reported like a batch run reports it; the other scans go on.
#[test]
fn watch_mode_skips_a_bad_scan_like_a_batch_run() {
    watch_equals_batch(None, true);
}

/// A room-level pipeline under watch: nothing can run before the rooms are complete, and the
/// end gives the batch tables.
#[test]
fn watch_mode_with_a_room_level_pipeline_equals_a_batch_run() {
    watch_equals_batch(Some("trimodal-360-room.toml"), false);
}

fn watch_equals_batch(pipeline: Option<&str>, broken: bool) {
    let t = tempfile::tempdir().unwrap();
    let full = copy_campaign(t.path());
    let bad = full.join("rooms/room01/scans/s001/lidar.ply");
    if broken {
        let bytes = std::fs::read(&bad).unwrap();
        std::fs::write(&bad, &bytes[..bytes.len() / 2]).unwrap();
    }
    let live = t.path().join("live");
    // The campaign without its scans: what exists before the rig starts.
    std::fs::create_dir_all(&live).unwrap();
    for f in ["campaign.toml", "calibration.toml"] {
        std::fs::copy(full.join(f), live.join(f)).unwrap();
    }
    let mut scans = Vec::new();
    for room in std::fs::read_dir(full.join("rooms")).unwrap() {
        let room = room.unwrap().path();
        let name = room.file_name().unwrap().to_owned();
        std::fs::create_dir_all(live.join("rooms").join(&name).join("scans")).unwrap();
        if room.join("room.toml").is_file() {
            std::fs::copy(room.join("room.toml"), live.join("rooms").join(&name).join("room.toml")).unwrap();
        }
        for s in std::fs::read_dir(room.join("scans")).unwrap() {
            let s = s.unwrap().path();
            scans.push((s.clone(), live.join("rooms").join(&name).join("scans").join(s.file_name().unwrap())));
        }
    }
    scans.sort();
    let out = t.path().join("watched");
    let spec = pipeline.map(|p| Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines").join(p).display().to_string());
    let spec_args: Vec<&str> = spec.as_deref().map(|s| vec!["--pipeline", s]).unwrap_or_default();
    let child = Command::new(env!("CARGO_BIN_EXE_thermoflow"))
        .args(["run", live.to_str().unwrap(), "--out", out.to_str().unwrap(), "--watch", "--poll", "0.25", "--idle-exit", "2.5"])
        .args(&spec_args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    for (k, (from, to)) in scans.iter().enumerate() {
        if k == 2 {
            capture_scan_pose_first(from, to);
        } else {
            capture_scan(from, to);
        }
    }
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    // Exit code 3: a scan was skipped (the tables are complete for the rest).
    assert_eq!(o.status.code(), Some(if broken { 3 } else { 0 }), "{err}");
    // Scans were processed while the capture went on, and none was read half-written.
    let (first, end) = (err.find("room00/s000: 4000 points"), err.find("finishing"));
    if broken {
        let live_skip = err.find("room01/s001: skipped");
        assert!(live_skip.is_some() && live_skip < end, "{err}");
    } else if pipeline.is_none() {
        assert!(first.is_some() && end.is_some() && first < end, "{err}");
    } else {
        assert!(err.contains("needs whole rooms") && err.contains("room00/s000: complete") && first > end, "{err}");
    }
    assert_eq!(err.matches("skipped").count(), if broken { 2 } else { 0 }, "{err}");
    let batch = t.path().join("batch");
    assert_eq!(run(&full, &batch, &spec_args).status.code(), Some(if broken { 3 } else { 0 }));
    assert_same_tables(&batch, &out);
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("run.json")).unwrap()).unwrap();
    assert_eq!(report["counts"]["scans_processed"], if broken { 5 } else { 6 });
    let skipped = report["skipped"].as_array().unwrap();
    assert_eq!(skipped.len(), usize::from(broken));
    if broken {
        assert!(skipped[0]["error"].as_str().unwrap().contains("lidar.ply"), "{skipped:?}");
    }
}

#[test]
fn watch_mode_replaces_only_what_a_settings_edit_affects() {
    let t = tempfile::tempdir().unwrap();
    let live = copy_campaign(t.path());
    let out = t.path().join("watched");
    let child = Command::new(env!("CARGO_BIN_EXE_thermoflow"))
        .args(["run", live.to_str().unwrap(), "--out", out.to_str().unwrap(), "--watch", "--poll", "0.25", "--idle-exit", "3"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Every scan written live…
    let partitions = || common::files(&out.join("points")).len();
    let t0 = std::time::Instant::now();
    while partitions() < 6 {
        assert!(t0.elapsed() < Duration::from_secs(60), "the watch wrote {} partitions", partitions());
        std::thread::sleep(Duration::from_millis(50));
    }
    // …then room00's reflected temperature is corrected while the watch goes on.
    let room = live.join("rooms/room00/room.toml");
    let text = std::fs::read_to_string(&room).unwrap();
    let edited: String = text
        .lines()
        .map(|l| if l.starts_with("reflected_temp_c") { "reflected_temp_c = 24.5".to_string() } else { l.to_string() } + "\n")
        .collect();
    assert_ne!(text, edited);
    std::fs::write(&room, edited).unwrap();
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    let (changed, end) = (err.find("campaign settings changed").expect(&err), err.find("finishing").expect(&err));
    assert!(changed < end, "{err}");
    // Only room00's temperatures were recomputed, live.
    for s in ["s000", "s001", "s002"] {
        let line = format!("room00/{s}: recompute thermal columns");
        assert!(err.find(&line).is_some_and(|i| i > changed && i < end), "{line}: {err}");
    }
    assert!(!err.contains("room01/s000: recompute"), "{err}");
    // The final tables are those of a batch run over the edited campaign.
    let batch = t.path().join("batch");
    assert!(run(&live, &batch, &[]).status.success());
    assert_same_tables(&batch, &out);
}

/// Kills one process of a 2-process run at moments spread over the run (seeded), either
/// process in turn: the other ends within 10 s with one line naming the lost process (exit 6),
/// or had finished (exit 0); never a panic's text. The same command run again then finishes
/// the work, and its tables equal a fresh run's byte for byte, with no temporary file left.
///
/// The tests of this file run side by side, so a run's length here varies several-fold. A
/// kill that comes after the run ended shrinks the window the next kills are drawn from,
/// and the kills go on (at most 20) until 5 of them caught a run before its end.
#[test]
fn a_lost_process_ends_the_run_in_one_line_and_the_rerun_finishes_it() {
    use std::time::Instant;
    let t = tempfile::tempdir().unwrap();
    let campaign = t.path().join("campaign");
    let config = thermoflow_datasets::synth::SynthConfig { poses: 4, points_per_scan: 20_000, ..common::small_config() };
    thermoflow_datasets::synth::write_campaign(&campaign, &config).unwrap();
    let fresh = t.path().join("fresh");
    assert!(run(&campaign, &fresh, &[]).status.success());
    let hosts = t.path().join("hosts");
    let spawn = |out: &Path, i: usize| {
        Command::new(env!("CARGO_BIN_EXE_thermoflow"))
            .args(["run", campaign.to_str().unwrap(), "--out", out.to_str().unwrap(), "--quiet", "--join-timeout", "3"])
            .args(["--processes", "2", "--process", &i.to_string(), "--hostfile", hosts.to_str().unwrap()])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    // How long a whole run takes here, to spread the kills over it.
    let whole = {
        let out = t.path().join("whole");
        let start = Instant::now();
        run_cluster(&campaign, &out, &hosts, &["--join-timeout", "3"]);
        start.elapsed()
    };
    let (mut lost, mut kills, mut window) = (0, 0, whole);
    let mut rng = common::Rng(0x9e37_79b9_7f4a_7c15);
    while kills < 20 && (kills < 10 || lost < 5) {
        let k = kills;
        kills += 1;
        let at = window.mul_f64(rng.unit());
        let out = t.path().join(format!("killed{k}"));
        std::fs::write(&hosts, format!("127.0.0.1:{}\n127.0.0.1:{}\n", free_port(), free_port())).unwrap();
        let mut procs = [spawn(&out, 0), spawn(&out, 1)];
        let victim = k % 2;
        std::thread::sleep(at);
        let _ = procs[victim].kill();
        let _ = procs[victim].wait();
        let survivor = &mut procs[1 - victim];
        let start = Instant::now();
        let status = loop {
            if let Some(s) = survivor.try_wait().unwrap() {
                break s;
            }
            assert!(start.elapsed() < Duration::from_secs(10), "kill {k} (process {victim} at {at:?}): the other still runs after 10 s");
            std::thread::sleep(Duration::from_millis(20));
        };
        let mut err = String::new();
        std::io::Read::read_to_string(survivor.stderr.as_mut().unwrap(), &mut err).unwrap();
        assert!(!err.contains("panicked") && !err.contains("MergeQueue"), "kill {k}: {err}");
        match status.code() {
            Some(0) => window = window.mul_f64(0.7),
            Some(6) => {
                lost += 1;
                let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
                assert_eq!(lines.len(), 1, "kill {k}: {err}");
                let named = format!("process {victim} (127.0.0.1:");
                assert!(lines[0].contains(&named) && lines[0].contains("rerun the same command"), "kill {k}: {err}");
            }
            other => panic!("kill {k} (process {victim} at {at:?}): exit {other:?}: {err}"),
        }
        // The same command again finishes the work.
        std::fs::write(&hosts, format!("127.0.0.1:{}\n127.0.0.1:{}\n", free_port(), free_port())).unwrap();
        run_cluster(&campaign, &out, &hosts, &["--join-timeout", "3"]);
        assert_same_tables(&fresh, &out);
        let temps: Vec<_> = common::files(&out).into_iter().filter(|f| f.to_string_lossy().ends_with(".tmp")).collect();
        assert!(temps.is_empty(), "kill {k}: {temps:?}");
    }
    eprintln!("{lost} of {kills} kills caught the run before it ended (a whole run took {whole:?}; last window {window:?})");
    assert!(lost >= 5, "{lost}");
}

/// A process that never joins ends the others after --join-timeout, naming it.
#[test]
fn a_process_that_never_joins_ends_the_run() {
    let t = tempfile::tempdir().unwrap();
    let hosts = t.path().join("hosts");
    std::fs::write(&hosts, format!("127.0.0.1:{}\n127.0.0.1:{}\n", free_port(), free_port())).unwrap();
    let out = t.path().join("out");
    let start = std::time::Instant::now();
    let o = run(campaign(), &out, &["--processes", "2", "--hostfile", hosts.to_str().unwrap(), "--join-timeout", "1"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(6), "{err}");
    assert!(start.elapsed() < Duration::from_secs(10));
    assert!(err.contains("process 1 (127.0.0.1:") && err.contains("did not join within 1 s"), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
}
