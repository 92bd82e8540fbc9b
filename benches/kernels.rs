//! Per-stage kernel benches: projection alone, projection + occlusion + sampling, raw→temperature,
//! the occluder test of the temperatures.
//! Data come from the seeded synthetic generator; sizes follow the realistic scan shape
//! (1 M points, 464×348 TIR, 3840×2160 RGB intrinsics). Run: `cargo bench --bench kernels`.
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use std::hint::black_box;
use thermoflow_operators::camera::{BrownConrady, Camera, Intrinsics, LensModel};
use thermoflow_operators::radiometry::*;
use thermoflow_operators::visibility::{angular_spacing, mesh_from_triangulation, project_visible, scan_mesh, VisibilityParams};

const N: usize = 1_000_000;

/// A LiDAR-like scan, seeded and deterministic: a wall 1.6 m ahead with a column 0.9 m ahead
/// in front of it (depth discontinuities), 5 mm range noise.
fn scan() -> Vec<[f64; 3]> {
    let mut rng = thermoflow_datasets::rng::Rng::new(42);
    (0..N)
        .map(|_| {
            let (a, b) = (rng.range(-0.6, 0.6), rng.range(-0.5, 0.5));
            let n = (a * a + b * b + 1.0_f64).sqrt();
            let depth = if a.abs() < 0.1 { 0.9 } else { 1.6 };
            let t = depth * n + 0.005 * rng.normal();
            [a / n * t, b / n * t, t / n]
        })
        .collect()
}

fn camera(w: u32, h: u32, half_fov_deg: f64) -> Camera {
    let fx = (w as f64 / 2.0) / half_fov_deg.to_radians().tan();
    let intr = Intrinsics { width: w, height: h, fx, fy: fx, cx: (w as f64 - 1.0) / 2.0, cy: (h as f64 - 1.0) / 2.0 };
    Camera::new(intr, LensModel::BrownConrady(BrownConrady::from_slice(&[-0.21, 0.11, 0.0011, 0.0008, -0.02]).unwrap())).unwrap()
}

fn bench_projection(c: &mut Criterion) {
    let pts = scan();
    let mut g = c.benchmark_group("project");
    g.throughput(Throughput::Elements(N as u64));
    let cam = camera(3840, 2160, 33.0);
    g.bench_function("1M points, brown-conrady, 1 thread", |b| {
        b.iter(|| pts.iter().filter_map(|p| cam.project_unbounded(black_box(*p)).ok()).map(|p| p.u).sum::<f64>())
    });
    g.finish();
    let spacing = angular_spacing(&pts);
    let mesh = scan_mesh(&pts, spacing, 8.0);
    let ident = ([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], [0.0; 3]);
    let mut g = c.benchmark_group("project+visibility+sampling");
    g.sample_size(10);
    g.throughput(Throughput::Elements(N as u64));
    let rgb = thermoflow_operators::sampling::RgbImage { width: 3840, height: 2160, data: vec![128; 3840 * 2160 * 3] };
    for (name, cam) in [
        ("1M points, brown-conrady, TIR 464x348", camera(464, 348, 25.5)),
        ("1M points, brown-conrady, RGB 3840x2160", camera(3840, 2160, 33.0)),
    ] {
        g.bench_function(name, |b| {
            b.iter(|| {
                let out = project_visible(black_box(&cam), ident, black_box(&pts), spacing, Some(&mesh), &[], &VisibilityParams::default());
                out.iter().filter_map(|o| o.pixel.and_then(|p| rgb.bilinear(p, o.same_surface))).map(|c| c[0] as u64).sum::<u64>()
            })
        });
    }
    g.finish();
}

fn bench_planck(c: &mut Criterion) {
    let m = Radiometry {
        planck: PlanckConstants { r1: 21106.77, r2: 0.012545258, b: 1501.0, f: 1.0, o: -7340.0 },
        atmosphere: AtmosphereConstants { alpha1: 0.006569, alpha2: 0.01262, beta1: -0.002276, beta2: -0.00667, x: 1.9 },
        model: AtmosphereModel::TwoPath,
    };
    let scene = Scene { emissivity: 0.93, reflected: Celsius(20.0).into(), atmosphere: Celsius(20.0).into(), relative_humidity: 0.5 };
    let raws: Vec<(f64, f64)> = (0..N).map(|i| (15000.0 + (i % 5000) as f64, 1.0 + (i % 97) as f64 * 0.05)).collect();
    let mut g = c.benchmark_group("planck");
    g.throughput(Throughput::Elements(N as u64));
    g.bench_function("raw→temperature 1M points, two-path, per-point distance", |b| {
        b.iter(|| raws.iter().filter_map(|(r, d)| m.raw_to_temperature(*r, *d, &scene)).map(|k| k.0).sum::<f64>())
    });
    let lut_raws: Vec<u16> = raws.iter().map(|(r, _)| *r as u16).collect();
    g.bench_function("raw→temperature 1M points, two-path, lookup table (fixed distance, one emissivity)", |b| {
        b.iter(|| {
            let lut = m.lookup_table(3.0, &scene);
            lut_raws.iter().filter_map(|r| lut[*r as usize]).map(|k| k.0).sum::<f64>()
        })
    });
    g.finish();
}

/// The Planck stage's occluder test on one scan's worth of points in a 464×348 TIR image
/// (120 k points, about 0.75 per pixel): a wall at 20 °C, a panel at 40 °C in front of its
/// upper left quarter whose silhouette is 2 px off (a band of the wall holds the panel's
/// temperature), and a floor in the lower third whose depth changes 5 cm per pixel row (every
/// floor point has nearer points beside it).
fn bench_occluder_test(c: &mut Criterion) {
    use thermoflow_operators::borrowed::{borrowed, BorrowParams};
    let n = 120_000;
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut unit = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let pixel: Vec<Option<(f32, f32)>> = (0..n).map(|_| Some(((unit() * 464.0) as f32, (unit() * 348.0) as f32))).collect();
    let panel = |u: f32, v: f32| u < 200.0 && v < 150.0;
    let depth: Vec<f64> = pixel
        .iter()
        .map(|p| {
            let (u, v) = p.expect("all inside");
            if panel(u, v) {
                2.0
            } else if v > 232.0 {
                3.0 + 0.05 * (348.0 - v as f64)
            } else {
                5.0
            }
        })
        .collect();
    let temperature: Vec<Option<f32>> = pixel
        .iter()
        .map(|p| {
            let (u, v) = p.expect("all inside");
            Some(if panel(u - 2.0, v - 2.0) { 40.0 } else { 20.0 + 0.001 * u })
        })
        .collect();
    let params = BorrowParams::with(1.0, 0.02, 0.005);
    let mut g = c.benchmark_group("occluder test");
    g.throughput(Throughput::Elements(n as u64));
    g.bench_function("120k points, 464×348 TIR, one thread", |b| {
        b.iter(|| borrowed(black_box(&pixel), &depth, &temperature, &params).iter().filter(|f| **f).count())
    });
    g.finish();
}

/// One scan of the held-out campaign's shape (a synthetic room's scan at pose s002, 120 k
/// points in scan order, 1920×1080 RGB, 464×348 TIR, cameras 8 cm from the LiDAR): its
/// surface (triangulation and mesh) and its occlusion test in each camera, as a run does them.
fn bench_scan_visibility(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    let cfg = thermoflow_datasets::synth::SynthConfig {
        rooms: 1,
        poses: 3,
        points_per_scan: 120_000,
        rgb_size: (1920, 1080),
        ..Default::default()
    };
    thermoflow_datasets::synth::write_campaign(dir.path(), &cfg).unwrap();
    let calib = thermoflow::config::campaign::read_calibration(&dir.path().join("calibration.toml")).unwrap();
    let scan = dir.path().join("rooms/room00/scans/s002");
    let lidar = thermoflow::input::lidar::read_lidar(&thermoflow::config::campaign::find_file(&scan, "lidar", &["ply"]).unwrap()).unwrap();
    let pts = lidar.xyz;
    let spacing = angular_spacing(&pts);
    let params = VisibilityParams::default();
    let mut g = c.benchmark_group("scan (120k points, scan order)");
    g.sample_size(20);
    g.throughput(Throughput::Elements(pts.len() as u64));
    g.bench_function("surface: triangulation + mesh", |b| {
        b.iter(|| {
            let tri = thermoflow_operators::triangulation::triangulate(black_box(&pts));
            mesh_from_triangulation(&pts, spacing, params.max_edge_spacings, &tri.indices).triangles.len()
        })
    });
    let mesh = scan_mesh(&pts, spacing, params.max_edge_spacings);
    for (name, setup) in [("occlusion test, RGB 1920x1080", &calib.rgb), ("occlusion test, TIR 464x348", &calib.tir)] {
        let pose = setup.camera_from_lidar.matrix_parts();
        g.bench_function(name, |b| {
            b.iter(|| {
                let out = project_visible(&setup.camera, pose, black_box(&pts), spacing, Some(&mesh), &[], &params);
                out.iter().filter(|o| o.visibility == thermoflow_operators::visibility::Visibility::Visible).count()
            })
        });
    }
    // The same test with a disc around each point instead of the mesh (`occluders = "splat"`,
    // the image-based pipeline's surface): mostly the drawing of small discs.
    let splats = VisibilityParams { occluders: thermoflow_operators::visibility::Occluders::Splat, ..params };
    let pose = calib.tir.camera_from_lidar.matrix_parts();
    g.bench_function("occlusion test, TIR 464x348, splat occluders", |b| {
        b.iter(|| {
            let out = project_visible(&calib.tir.camera, pose, black_box(&pts), spacing, None, &[], &splats);
            out.iter().filter(|o| o.visibility == thermoflow_operators::visibility::Visibility::Visible).count()
        })
    });
    g.finish();
}

criterion_group!(benches, bench_projection, bench_planck, bench_occluder_test, bench_scan_visibility);
criterion_main!(benches);
