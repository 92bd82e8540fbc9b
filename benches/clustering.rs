//! Element clustering cost (issue: adding the last scan of a 25-scan room must cost ≤ 10 % of
//! a batch clustering of the room). A room of 25 scans, each contributing selected points on
//! ceiling panels, a wall radiator and two long pipes (with overlap between scans); the
//! batch kernel (grid union-find), a from-scratch differential run, and the differential
//! update when the 25th scan arrives. Run: `cargo bench --bench clustering`.
use criterion::{criterion_group, criterion_main, Criterion};
use std::time::{Duration, Instant};
use thermoflow::elements::{IncrementalClusters, ScanSelection, SelectedPoint, Selection};
use thermoflow_operators::clustering::{components, ClusterParams};
use thermoflow_operators::selection::Kind;

const SCANS: u32 = 25;
const POINTS_PER_SCAN: usize = 8_000;

/// Points per scan: 8 000, or `THERMOFLOW_BENCH_SELECTED` / 25 (the 10 M-point run:
/// `THERMOFLOW_BENCH_SELECTED=10000000 cargo bench --bench clustering -- large`).
fn points_per_scan() -> usize {
    std::env::var("THERMOFLOW_BENCH_SELECTED").ok().and_then(|v| v.parse::<usize>().ok()).map_or(POINTS_PER_SCAN, |n| n / SCANS as usize)
}

/// Scan k sees a yaw sector of the room: the elements whose centre falls in it (plus a margin,
/// so neighbouring scans overlap), sampled at 1 cm jitter.
fn room(points_per_scan: usize) -> Vec<ScanSelection> {
    let mut rng = thermoflow_datasets::rng::Rng::new(7);
    let mut elements: Vec<([f64; 3], [f64; 3], Kind)> = Vec::new();
    for i in 0..4 {
        for j in 0..5 {
            let c = [0.9 + i as f64 * 1.8, 0.9 + j as f64 * 1.8, 3.0];
            let size = if (i + j) % 3 == 1 { [1.2, 0.6, 0.0] } else { [0.6, 0.6, 0.0] };
            elements.push((c, size, if (i + j) % 3 == 1 { Kind::Cold } else { Kind::Hot }));
        }
    }
    elements.push(([7.0, 4.5, 2.75], [0.0, 7.0, 0.06], Kind::Cold));
    elements.push(([7.0, 4.5, 2.64], [0.0, 7.0, 0.06], Kind::Cold));
    elements.push(([3.5, 0.05, 0.45], [1.0, 0.0, 0.6], Kind::Hot));
    let centre = [3.6, 4.5];
    (0..SCANS)
        .map(|k| {
            let sector = std::f64::consts::TAU * k as f64 / SCANS as f64;
            let mut points = Vec::with_capacity(points_per_scan);
            while points.len() < points_per_scan {
                let (c, s, kind) = elements[rng.int(0, elements.len() - 1)];
                let p = [c[0] + (rng.unit() - 0.5) * s[0], c[1] + (rng.unit() - 0.5) * s[1], c[2] + (rng.unit() - 0.5) * s[2]];
                let az = (p[1] - centre[1]).atan2(p[0] - centre[0]).rem_euclid(std::f64::consts::TAU);
                let d = (az - sector).rem_euclid(std::f64::consts::TAU);
                if d.min(std::f64::consts::TAU - d) < 0.6 * std::f64::consts::TAU / SCANS as f64 * 2.0 {
                    points.push(SelectedPoint { point: points.len() as u32, position: p, temperature_c: 30.0, kind });
                }
            }
            ScanSelection {
                room: 0,
                scan: k,
                name: format!("s{k:03}"),
                origin: [3.6, 4.5, 1.5],
                spacing_rad: 0.004,
                points: Selection { selected: points, unmeasured: Vec::new() },
            }
        })
        .collect()
}

/// An incremental clustering holding `scans`, settled.
fn settled(worker: &mut timely::worker::Worker, params: ClusterParams, scans: &[ScanSelection]) -> IncrementalClusters {
    let mut inc = IncrementalClusters::new(worker, params);
    for s in scans {
        inc.upsert(s);
    }
    inc.settle(worker);
    inc
}

fn bench_clustering(c: &mut Criterion) {
    if std::env::var("THERMOFLOW_BENCH_SELECTED").is_ok() {
        return large();
    }
    let scans = room(POINTS_PER_SCAN);
    let params = ClusterParams::default();
    let mut g = c.benchmark_group("clustering");
    g.sample_size(10).measurement_time(Duration::from_secs(8));
    let all: Vec<[f64; 3]> = scans.iter().flat_map(|s| s.points.selected.iter().map(|p| p.position)).collect();
    g.bench_function("batch kernel, 25 scans (200k points)", |b| b.iter(|| components(&all, &params)));
    let scans_for = scans.clone();
    g.bench_function("differential from scratch, 25 scans", |b| {
        b.iter_custom(|iters| {
            let scans = scans_for.clone();
            timely::execute_directly(move |worker| {
                let mut total = Duration::ZERO;
                for _ in 0..iters {
                    let t = Instant::now();
                    let mut inc = IncrementalClusters::new(worker, params);
                    for s in &scans {
                        inc.upsert(s);
                    }
                    inc.settle(worker);
                    total += t.elapsed();
                }
                total
            })
        })
    });
    g.bench_function("differential update: the 25th scan arrives", |b| {
        b.iter_custom(|iters| {
            let scans = scans.clone();
            timely::execute_directly(move |worker| {
                let mut inc = settled(worker, params, &scans[..scans.len() - 1]);
                let last = scans.last().expect("25 scans");
                let mut total = Duration::ZERO;
                for _ in 0..iters {
                    let t = Instant::now();
                    inc.upsert(last);
                    inc.settle(worker);
                    total += t.elapsed();
                    inc.retract(last.room, last.scan);
                    inc.settle(worker);
                }
                total
            })
        })
    });
    let scans_r = scans_for.clone();
    g.bench_function("differential update: the 25th scan is retracted", |b| {
        b.iter_custom(|iters| {
            let scans = scans_r.clone();
            timely::execute_directly(move |worker| {
                let mut inc = settled(worker, params, &scans);
                let last = scans.last().expect("25 scans");
                let mut total = Duration::ZERO;
                for _ in 0..iters {
                    let t = Instant::now();
                    inc.retract(last.room, last.scan);
                    inc.settle(worker);
                    total += t.elapsed();
                    inc.upsert(last);
                    inc.settle(worker);
                }
                total
            })
        })
    });
    g.finish();
}

/// One timed pass of the batch kernel and of the differential dataflow from scratch on a room
/// of `THERMOFLOW_BENCH_SELECTED` points (peak memory: run under `/usr/bin/time -v`).
fn large() {
    let scans = room(points_per_scan());
    let params = ClusterParams::default();
    let all: Vec<[f64; 3]> = scans.iter().flat_map(|s| s.points.selected.iter().map(|p| p.position)).collect();
    let t = Instant::now();
    let labels = components(&all, &params);
    let clusters = labels.iter().flatten().max().map_or(0, |m| m + 1);
    println!("batch kernel: {} points, {clusters} clusters, {:.2} s", all.len(), t.elapsed().as_secs_f64());
    drop(all);
    let t = Instant::now();
    let cubes = timely::execute_directly(move |worker| settled(worker, params, &scans).labels().len());
    println!("incremental from scratch: {cubes} labelled cubes, {:.2} s", t.elapsed().as_secs_f64());
}

criterion_group!(benches, bench_clustering);
criterion_main!(benches);
