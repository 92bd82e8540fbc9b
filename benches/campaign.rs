//! Whole-campaign bench: `thermoflow run` end to end (decode, register, project, Planck,
//! Parquet) on a generated campaign, in points/s. Default: 1 room × 6 scans × 50 k points;
//! scale with THERMOFLOW_BENCH_POINTS, THERMOFLOW_BENCH_POSES, THERMOFLOW_BENCH_ROOMS.
//! Run: `cargo bench --bench campaign`.
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use thermoflow::run::{run, RunOptions};
use thermoflow_datasets::synth::{write_campaign, SynthConfig};

fn env(name: &str, default: usize) -> usize {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn bench_campaign(c: &mut Criterion) {
    let cfg = SynthConfig {
        rooms: env("THERMOFLOW_BENCH_ROOMS", 1),
        poses: env("THERMOFLOW_BENCH_POSES", 6),
        points_per_scan: env("THERMOFLOW_BENCH_POINTS", 50_000),
        ..SynthConfig::default()
    };
    let dir = tempfile::tempdir().unwrap();
    let campaign = dir.path().join("campaign");
    write_campaign(&campaign, &cfg).unwrap();
    let total = (cfg.rooms * cfg.poses * cfg.points_per_scan) as u64;
    let mut g = c.benchmark_group("campaign");
    g.sample_size(10);
    g.throughput(Throughput::Elements(total));
    for workers in [1, 2] {
        let opts = RunOptions {
            campaign: campaign.clone(),
            out: dir.path().join(format!("out{workers}")),
            layout: thermoflow::engine::Layout::local(workers),
            pipeline: "trimodal-360".into(),
            params: Default::default(),
            progress: false,
        };
        let name = format!(
            "run {} rooms × {} scans × {} points, 640x360 RGB, 464x348 TIR, {workers} workers",
            cfg.rooms, cfg.poses, cfg.points_per_scan
        );
        g.bench_function(name, |b| b.iter(|| run(&opts).unwrap()));
    }
    g.finish();
}

criterion_group!(benches, bench_campaign);
criterion_main!(benches);
