//! The benches' campaign: THERMOFLOW_BENCH_CAMPAIGN=DIR, or one generated into `dir`
//! (THERMOFLOW_BENCH_SHAPE=realistic: 4 rooms × 25 poses × 200 k points, 3840×2160 JPEG RGB;
//! otherwise `default_rooms` rooms × 6 poses × 50 k points, 640×360 PNG). THERMOFLOW_BENCH_ROOMS,
//! _POSES, _POINTS override the generated shape.
use std::path::{Path, PathBuf};
use thermoflow::engine::layout::Layout;
use thermoflow::engine::run::RunOptions;
use thermoflow_datasets::synth::{write_campaign, SynthConfig};

/// A quiet run of `campaign` into `out` on `workers` local workers: trimodal-360, or the
/// pipeline file THERMOFLOW_BENCH_PIPELINE names (e.g. `pipelines/image-based.toml` for a
/// campaign made by `thermoflow synth --views`).
pub fn run_options(campaign: &Path, out: PathBuf, workers: usize) -> RunOptions {
    let pipeline = match std::env::var_os("THERMOFLOW_BENCH_PIPELINE") {
        Some(p) => thermoflow::config::pipeline::read_pipeline(Path::new(&p)).unwrap_or_else(|e| panic!("THERMOFLOW_BENCH_PIPELINE: {e}")),
        None => thermoflow::config::pipeline::Pipeline::default(),
    };
    RunOptions {
        campaign: campaign.to_path_buf(),
        out,
        layout: Layout::local(workers),
        pipeline: pipeline.name,
        params: pipeline.params,
        progress: false,
    }
}

/// Whether the benches run a pipeline other than trimodal-360 (see [`run_options`]).
#[allow(dead_code)] // the campaign bench's; each bench compiles this module alone
pub fn other_pipeline() -> bool {
    std::env::var_os("THERMOFLOW_BENCH_PIPELINE").is_some()
}

fn env(name: &str, default: usize) -> usize {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

/// The campaign to bench (generated under `dir` unless THERMOFLOW_BENCH_CAMPAIGN names one).
pub fn bench_campaign_dir(dir: &Path, default_rooms: usize) -> PathBuf {
    if let Ok(p) = std::env::var("THERMOFLOW_BENCH_CAMPAIGN") {
        return PathBuf::from(p);
    }
    let realistic = std::env::var("THERMOFLOW_BENCH_SHAPE").is_ok_and(|s| s == "realistic");
    let cfg = SynthConfig {
        rooms: env("THERMOFLOW_BENCH_ROOMS", if realistic { 4 } else { default_rooms }),
        poses: env("THERMOFLOW_BENCH_POSES", if realistic { 25 } else { 6 }),
        points_per_scan: env("THERMOFLOW_BENCH_POINTS", if realistic { 200_000 } else { 50_000 }),
        rgb_size: if realistic { (3840, 2160) } else { (640, 360) },
        rgb_jpeg: realistic,
        ..SynthConfig::default()
    };
    let p = dir.join("generated");
    write_campaign(&p, &cfg).unwrap();
    p
}
