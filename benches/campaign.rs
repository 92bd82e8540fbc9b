//! Whole-campaign bench: `thermoflow run` end to end (decode, register, project, Planck,
//! elements, LZ4 Parquet) on a generated campaign, in points/s, with 1 and 2 workers; the
//! first run of each prints scans/s and the per-stage breakdown.
//!
//! Default: 1 room × 6 scans × 50 k points, 640×360 PNG RGB (quick). The realistic shape of
//! the engine issue — 25 poses per room, 200 k points per scan, 3840×2160 JPEG RGB, 464×348
//! 16-bit TIR, 4 rooms (20 M points) — with `THERMOFLOW_BENCH_SHAPE=realistic`. Override any
//! of THERMOFLOW_BENCH_ROOMS, _POSES, _POINTS; THERMOFLOW_BENCH_CAMPAIGN=DIR runs an existing
//! campaign instead of generating one (the realistic one takes ~80 s per room to generate).
//! Run: `THERMOFLOW_BENCH_SHAPE=realistic cargo bench --bench campaign`. Another pipeline:
//! THERMOFLOW_BENCH_PIPELINE=FILE (an image-based campaign: `thermoflow synth --out C --views
//! 40 …`, then THERMOFLOW_BENCH_CAMPAIGN=C THERMOFLOW_BENCH_PIPELINE=pipelines/image-based.toml).
//!
//! Beside the run, two measures to compare it with, each printed with the run's time as a
//! multiple of it and benched for criterion's medians:
//! - the floor: what no program doing this job can avoid on the same campaign and threads —
//!   decode every PLY, JPEG and PNG, and encode the run's own points columns to Parquet as
//!   the run does (into memory; the columns are read back before the clock starts);
//! - the peer: `benches/peer/fast_trimodal.py`, the job as a fast numpy + OpenCV + pyarrow
//!   script, with as many processes as workers (it needs `.venv`, which the README's test
//!   command creates, or THERMOFLOW_PEER_PYTHON; otherwise it is skipped and says so).
mod common;
use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::time::Instant;
use thermoflow::config::campaign::{find_file, Campaign};
use thermoflow::engine::run::run;
use thermoflow::input::images::{read_raw16, read_rgb, RGB_EXTENSIONS, TIR_EXTENSIONS};
use thermoflow::input::lidar::{read_lidar, LIDAR_EXTENSIONS};

/// Decodes every scan's files and encodes its points partition (read from `out`), on
/// `threads` threads; seconds.
fn floor(campaign: &Path, out: &Path, threads: usize) -> f64 {
    let c = Campaign::open(campaign).unwrap();
    let cal = &c.calibration;
    let size = |cam: &thermoflow::config::campaign::CameraSetup| (cam.camera.intrinsics.width, cam.camera.intrinsics.height);
    let scans: Vec<_> = c
        .scans()
        .map(|s| {
            let part = thermoflow::output::layout::points_path(out, &s.room, &s.scan);
            (s.dir.clone(), thermoflow::output::read::read_batches(&part).unwrap())
        })
        .collect();
    let schema = thermoflow::output::schema::points();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    let t0 = Instant::now();
    let bytes: usize = pool.install(|| {
        scans
            .par_iter()
            .with_max_len(1)
            .map(|(dir, batches)| {
                let lidar = read_lidar(&find_file(dir, "lidar", &LIDAR_EXTENSIONS).unwrap()).unwrap();
                let rgb = read_rgb(&find_file(dir, "rgb", &RGB_EXTENSIONS).unwrap(), size(&cal.rgb)).unwrap();
                let tir = read_raw16(&find_file(dir, "tir", &TIR_EXTENSIONS).unwrap(), size(&cal.tir)).unwrap();
                let encoded = thermoflow::output::sink::parquet_bytes(&schema, batches).unwrap();
                std::hint::black_box((lidar.len(), rgb.data.len(), tir.data.len()));
                encoded.len()
            })
            .sum()
    });
    let secs = t0.elapsed().as_secs_f64();
    std::hint::black_box(bytes);
    secs
}

/// The peer script's interpreter: THERMOFLOW_PEER_PYTHON, else the test command's `.venv`.
fn peer_python() -> Option<PathBuf> {
    let p = std::env::var_os("THERMOFLOW_PEER_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python"));
    p.exists().then_some(p)
}

/// One run of the peer script with `processes` processes; its wall seconds.
fn peer(python: &Path, campaign: &Path, out: &Path, processes: usize) -> f64 {
    let _ = std::fs::remove_dir_all(out);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/peer/fast_trimodal.py");
    let o = std::process::Command::new(python)
        .arg(script)
        .arg(campaign)
        .arg(out)
        .arg("--processes")
        .arg(processes.to_string())
        .output()
        .unwrap();
    assert!(o.status.success(), "peer script failed: {}", String::from_utf8_lossy(&o.stderr));
    let line = String::from_utf8_lossy(&o.stdout);
    let v: serde_json::Value = serde_json::from_str(line.trim()).unwrap();
    v["wall_seconds"].as_f64().unwrap()
}

fn bench_campaign(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    let campaign = common::bench_campaign_dir(dir.path(), 1);
    let probe = thermoflow::config::campaign::Campaign::open(&campaign).unwrap();
    let n_scans = probe.scans().count();
    let mut g = c.benchmark_group("campaign");
    g.sample_size(10);
    for workers in [1, 2] {
        let opts = common::run_options(&campaign, dir.path().join(format!("out{workers}")), workers);
        // Throughput in points: the first run's count.
        let first = run(&opts).unwrap();
        let total = first.counts.points;
        let s = &first.stage_seconds;
        eprintln!(
            "{workers} worker(s): {} scans, {} points in {:.2} s: {:.0} points/s, {:.2} scans/s; stage seconds summed over scans: \
             load {:.2} (decode PLY/PNG/JPEG), register {:.2}, surface {:.2}, project rgb {:.2}, project tir {:.2}, planck {:.2}, \
             select {:.2}, write {:.2} (LZ4 Parquet), elements {:.2}",
            n_scans,
            total,
            first.wall_seconds,
            total as f64 / first.wall_seconds,
            n_scans as f64 / first.wall_seconds,
            s.load,
            s.register,
            s.surface,
            s.project_rgb,
            s.project_tir,
            s.planck,
            s.select,
            s.write,
            s.elements
        );
        let floor_s = floor(&campaign, &opts.out, workers);
        eprintln!(
            "{workers} worker(s): floor (decode PLY/JPEG/PNG + encode the points to Parquet) {floor_s:.2} s; the run is {:.2}× the floor",
            first.wall_seconds / floor_s
        );
        // The peer script does the trimodal-360 job only.
        let python = peer_python().filter(|_| !common::other_pipeline());
        match &python {
            Some(py) => {
                let peer_s = peer(py, &campaign, &dir.path().join("peer"), workers);
                eprintln!(
                    "{workers} process(es): peer script {peer_s:.2} s ({:.0} points/s); the run is {:.2}× as fast",
                    total as f64 / peer_s,
                    peer_s / first.wall_seconds
                );
            }
            None if common::other_pipeline() => eprintln!("peer script skipped: it does the trimodal-360 job only"),
            None => eprintln!("peer script skipped: no .venv (run the README's test command) and no THERMOFLOW_PEER_PYTHON"),
        }
        g.throughput(Throughput::Elements(total));
        g.bench_function(format!("floor {n_scans} scans, {total} points, {workers} threads"), |b| {
            b.iter(|| floor(&campaign, &opts.out, workers))
        });
        if let Some(py) = &python {
            g.bench_function(format!("peer script {n_scans} scans, {total} points, {workers} processes"), |b| {
                b.iter(|| peer(py, &campaign, &dir.path().join("peer"), workers))
            });
        }
        let name = format!("run {n_scans} scans, {total} points, {workers} workers");
        // Every iteration from scratch: on an existing output a run recomputes only what
        // its lineage shows out of date (benches/reprocess.rs measures that).
        g.bench_function(name, |b| {
            b.iter_batched(|| std::fs::remove_dir_all(&opts.out).unwrap(), |_| run(&opts).unwrap(), BatchSize::PerIteration)
        });
    }
    g.finish();
}

criterion_group!(benches, bench_campaign);
criterion_main!(benches);
