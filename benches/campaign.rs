//! Whole-campaign bench: `thermoflow run` end to end (decode, register, project, Planck,
//! elements, zstd Parquet) on a generated campaign, in points/s, with 1 and 2 workers; the
//! first run of each prints scans/s and the per-stage breakdown.
//!
//! Default: 1 room × 6 scans × 50 k points, 640×360 PNG RGB (quick). The realistic shape of
//! the engine issue — 25 poses per room, 200 k points per scan, 3840×2160 JPEG RGB, 464×348
//! 16-bit TIR, 4 rooms (20 M points) — with `THERMOFLOW_BENCH_SHAPE=realistic`. Override any
//! of THERMOFLOW_BENCH_ROOMS, _POSES, _POINTS; THERMOFLOW_BENCH_CAMPAIGN=DIR runs an existing
//! campaign instead of generating one (the realistic one takes ~80 s per room to generate).
//! Run: `THERMOFLOW_BENCH_SHAPE=realistic cargo bench --bench campaign`.
mod common;
use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use thermoflow::engine::run::run;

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
             select {:.2}, write {:.2} (zstd Parquet), elements {:.2}",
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
        g.throughput(Throughput::Elements(total));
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
