//! Incremental reprocessing bench (the lineage issue): after a full run of a campaign, a
//! rerun on the same output after an edit, against a full run from scratch, per worker count:
//!
//! - `tir extrinsics`: [cameras.tir] translation x moved by 1 mm (TIR and thermal columns of
//!   every scan, every room's elements);
//! - `emissivity`: campaign.toml [thermal] emissivity 0.93 ↔ 0.94 (thermal columns, elements);
//! - `reflected temperature`: every room.toml's reflected_temp_c ± 0.5 K;
//! - `nothing changed`.
//!
//! Each timed iteration follows a real edit (values alternate between two states), so every
//! iteration recomputes; the edit itself is not timed. Prints the median of each and its share
//! of the full run's median at the end.
//!
//! The campaign is THERMOFLOW_BENCH_CAMPAIGN (left untouched: the bench edits a shadow copy
//! whose scan directories are symlinks to it), or a generated one (THERMOFLOW_BENCH_SHAPE=
//! realistic: 4 rooms × 25 poses × 200 k points, 3840×2160 JPEG RGB; default: 2 rooms × 6 ×
//! 50 k, quick). THERMOFLOW_BENCH_WORKERS=1,2 picks the worker counts.
//! Run: `THERMOFLOW_BENCH_CAMPAIGN=/tmp/big4 cargo bench --bench reprocess`.
mod common;
use criterion::{criterion_group, criterion_main, Criterion};
use std::path::Path;
use std::time::{Duration, Instant};
use thermoflow::engine::run::run;

/// A copy of `from`'s settings files whose scan directories are symlinks to `from`'s.
fn shadow(from: &Path, to: &Path) {
    for f in ["campaign.toml", "calibration.toml"] {
        std::fs::create_dir_all(to).unwrap();
        std::fs::copy(from.join(f), to.join(f)).unwrap();
    }
    for room in std::fs::read_dir(from.join("rooms")).unwrap() {
        let room = room.unwrap().path();
        let dest = to.join("rooms").join(room.file_name().unwrap());
        std::fs::create_dir_all(dest.join("scans")).unwrap();
        if room.join("room.toml").is_file() {
            std::fs::copy(room.join("room.toml"), dest.join("room.toml")).unwrap();
        }
        for scan in std::fs::read_dir(room.join("scans")).unwrap() {
            let scan = scan.unwrap().path();
            std::os::unix::fs::symlink(&scan, dest.join("scans").join(scan.file_name().unwrap())).unwrap();
        }
    }
}

fn edit(path: &Path, f: impl FnOnce(&mut toml::Table)) {
    let mut doc: toml::Table = toml::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    f(&mut doc);
    std::fs::write(path, toml::to_string(&doc).unwrap()).unwrap();
}

fn sub<'a>(t: &'a mut toml::Table, key: &str) -> &'a mut toml::Table {
    t.entry(key.to_string()).or_insert_with(|| toml::Value::Table(Default::default())).as_table_mut().unwrap()
}

/// The edit of a case, to state `k % 2`.
fn apply(case: &str, campaign: &Path, k: u64) {
    let sign = if k.is_multiple_of(2) { 1.0 } else { -1.0 };
    match case {
        "tir extrinsics" => edit(&campaign.join("calibration.toml"), |d| {
            let t = sub(sub(d, "cameras"), "tir")["translation"].as_array_mut().unwrap();
            t[0] = toml::Value::Float(t[0].as_float().unwrap() + sign * 0.001);
        }),
        "emissivity" => edit(&campaign.join("campaign.toml"), |d| {
            sub(d, "thermal").insert("emissivity".into(), toml::Value::Float(if k.is_multiple_of(2) { 0.94 } else { 0.93 }));
        }),
        "reflected temperature" => {
            for room in std::fs::read_dir(campaign.join("rooms")).unwrap() {
                let p = room.unwrap().path().join("room.toml");
                if p.is_file() {
                    edit(&p, |d| {
                        let th = sub(d, "thermal");
                        let t = th.get("reflected_temp_c").and_then(|v| v.as_float()).unwrap_or(20.0);
                        th.insert("reflected_temp_c".into(), toml::Value::Float(t + sign * 0.5));
                    });
                }
            }
        }
        _ => {}
    }
}

fn median(v: &mut [Duration]) -> f64 {
    v.sort();
    v[v.len() / 2].as_secs_f64()
}

fn bench_reprocess(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    let source = common::bench_campaign_dir(dir.path(), 2);
    let campaign = dir.path().join("campaign");
    shadow(&source, &campaign);
    let workers: Vec<usize> = std::env::var("THERMOFLOW_BENCH_WORKERS")
        .unwrap_or_else(|_| "1,2".into())
        .split(',')
        .filter_map(|w| w.trim().parse().ok())
        .collect();
    let mut report = Vec::new();
    let mut g = c.benchmark_group("reprocess");
    g.sample_size(10);
    for w in workers {
        let opts = common::run_options(&campaign, dir.path().join(format!("out{w}")), w);
        let points = run(&opts).unwrap().counts.points;
        let mut times: Vec<(String, Vec<Duration>)> = Vec::new();
        let mut full = Vec::new();
        g.bench_function(format!("{w} workers: full run, {points} points"), |b| {
            b.iter_custom(|iters| {
                let mut total = Duration::ZERO;
                for _ in 0..iters {
                    std::fs::remove_dir_all(&opts.out).unwrap();
                    let t = Instant::now();
                    run(&opts).unwrap();
                    full.push(t.elapsed());
                    total += t.elapsed();
                }
                total
            })
        });
        for case in ["tir extrinsics", "emissivity", "reflected temperature", "nothing changed"] {
            let mut samples = Vec::new();
            let mut k = 0u64;
            g.bench_function(format!("{w} workers: {case}"), |b| {
                b.iter_custom(|iters| {
                    let mut total = Duration::ZERO;
                    for _ in 0..iters {
                        apply(case, &campaign, k);
                        k += 1;
                        let t = Instant::now();
                        run(&opts).unwrap();
                        samples.push(t.elapsed());
                        total += t.elapsed();
                    }
                    total
                })
            });
            times.push((case.to_string(), samples));
        }
        let f = median(&mut full);
        report.push(format!("{w} worker(s): full run {f:.2} s ({:.2} M points/s)", points as f64 / f / 1e6));
        for (case, mut s) in times {
            let m = median(&mut s);
            report.push(format!("  {case:<22} {m:>7.2} s  {:>5.1} % of the full run", 100.0 * m / f));
        }
    }
    g.finish();
    eprintln!("\nreprocess medians ({}):\n{}", source.display(), report.join("\n"));
}

criterion_group!(benches, bench_reprocess);
criterion_main!(benches);
