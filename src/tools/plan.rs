//! `thermoflow plan`: head poses for full coverage of the range of motion (the tri-modal scanning paper,
//! Algorithm 1) and a visiting order (TSP heuristic), as CSV / JSON and a picture of the
//! frusta on the sphere with the tour. Kernels in `thermoflow_operators::planning`.
use crate::error::{Error, Result};
use crate::tools::draw::{line, put, text};
use serde::Serialize;
use std::path::Path;
use thermoflow_operators::planning::{coverage, direction, from_plane, plan, tour, tour_cost, Coverage, Fov, Pose};

/// Directions sampled by the coverage check.
pub const COVERAGE_SAMPLES: usize = 200_000;

/// A plan in visiting order with its checks.
#[derive(Debug, Clone, Serialize)]
pub struct Plan {
    /// Field of view (h × v, degrees).
    pub fov_deg: [f64; 2],
    /// Range of motion (yaw × pitch from up, degrees).
    pub rom_deg: [f64; 2],
    /// Requested overlap share of neighbouring poses.
    pub overlap: f64,
    /// Travel weights (yaw, pitch).
    pub weights: [f64; 2],
    /// Poses in visiting order, the up pose first.
    pub poses: Vec<PlannedPose>,
    /// Weighted angular travel of the order, degrees.
    pub travel_deg: f64,
    /// Travel visiting the poses ring by ring in plan order, for comparison.
    pub travel_ring_order_deg: f64,
    /// Monte-Carlo directions sampled over the range of motion.
    pub coverage_samples: usize,
    /// Of those, seen by no pose.
    pub uncovered: usize,
    /// Smallest image share a pose has in common with its best neighbour.
    pub min_neighbour_overlap: f64,
}

/// One pose of the plan.
#[derive(Debug, Clone, Serialize)]
pub struct PlannedPose {
    /// Position in the visiting order.
    pub index: usize,
    /// Yaw, degrees.
    pub yaw_deg: f64,
    /// Pitch from up, degrees.
    pub pitch_deg: f64,
}

/// Reads poses to be ordered (CSV with columns yaw_deg and pitch_deg, any others ignored);
/// the first row is where the tour starts.
pub fn read_poses(path: &Path) -> Result<Vec<Pose>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::input(path, e))?;
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header: Vec<&str> = lines.next().ok_or_else(|| Error::input(path, "empty file"))?.split(',').map(str::trim).collect();
    let col = |name: &str| header.iter().position(|h| *h == name).ok_or_else(|| Error::input(path, format!("no column {name}")));
    let (y, p) = (col("yaw_deg")?, col("pitch_deg")?);
    let mut poses = Vec::new();
    for (k, l) in lines.enumerate() {
        let f: Vec<&str> = l.split(',').map(str::trim).collect();
        let num = |i: usize| {
            f.get(i)
                .and_then(|v| v.parse::<f64>().ok())
                .filter(|v| v.is_finite())
                .ok_or_else(|| Error::input(path, format!("row {}: '{}' is not a number", k + 2, f.get(i).unwrap_or(&""))))
        };
        poses.push(Pose { yaw_deg: num(y)?, pitch_deg: num(p)? });
    }
    if poses.is_empty() {
        return Err(Error::input(path, "no poses"));
    }
    Ok(poses)
}

/// Plans poses (or takes `given` ones) and their order; an invalid argument gives its
/// one-line cause.
pub fn make_plan(fov: Fov, rom: [f64; 2], overlap: f64, weights: [f64; 2], given: Option<Vec<Pose>>) -> std::result::Result<Plan, String> {
    let bad = |m: String| Err(m);
    if !(fov.h_deg > 0.0 && fov.h_deg < 180.0 && fov.v_deg > 0.0 && fov.v_deg < 180.0) {
        return bad(format!("--fov {}x{}: each angle must be in (0, 180) degrees", fov.h_deg, fov.v_deg));
    }
    if rom[0] != 360.0 && given.is_none() {
        return bad(format!("--rom {}x{}: the planner covers a full 360° yaw range (seed Algorithm 1)", rom[0], rom[1]));
    }
    if !(rom[1] > 0.0 && rom[1] <= 180.0) {
        return bad(format!("--rom {}x{}: the pitch range must be in (0, 180] degrees", rom[0], rom[1]));
    }
    if !(0.0..0.9).contains(&overlap) {
        return bad(format!("--overlap {overlap}: expected a share in [0, 0.9)"));
    }
    if !(weights.iter().all(|w| w.is_finite() && *w >= 0.0) && weights.iter().any(|w| *w > 0.0)) {
        return bad(format!("--weights {},{}: expected two non-negative weights, not both 0", weights[0], weights[1]));
    }
    let poses = given.unwrap_or_else(|| plan(fov, rom[1], overlap));
    let order = tour(&poses, weights[0], weights[1]);
    let Coverage { samples, uncovered, min_neighbour_overlap } = coverage(&poses, fov, rom[1], COVERAGE_SAMPLES, 1);
    let ring_order: Vec<usize> = (0..poses.len()).collect();
    Ok(Plan {
        fov_deg: [fov.h_deg, fov.v_deg],
        rom_deg: rom,
        overlap,
        weights,
        travel_deg: tour_cost(&poses, &order, weights[0], weights[1]),
        travel_ring_order_deg: tour_cost(&poses, &ring_order, weights[0], weights[1]),
        poses: order
            .iter()
            .enumerate()
            .map(|(index, &i)| PlannedPose { index, yaw_deg: poses[i].yaw_deg, pitch_deg: poses[i].pitch_deg })
            .collect(),
        coverage_samples: samples,
        uncovered,
        min_neighbour_overlap,
    })
}

impl Plan {
    /// `index,yaw_deg,pitch_deg` in visiting order (docs/commands.md).
    pub fn csv(&self) -> String {
        let mut s = String::from("index,yaw_deg,pitch_deg\n");
        for p in &self.poses {
            s += &format!("{},{},{}\n", p.index, p.yaw_deg, p.pitch_deg);
        }
        s
    }

    /// One line for the terminal.
    pub fn summary(&self) -> String {
        format!(
            "{} poses; coverage: {} of {} directions unseen; least neighbour overlap {:.3}; travel {:.1}° (ring order {:.1}°)",
            self.poses.len(),
            self.uncovered,
            self.coverage_samples,
            self.min_neighbour_overlap,
            self.travel_deg,
            self.travel_ring_order_deg
        )
    }

    /// The frusta on the sphere seen from above (azimuthal equidistant about up: radius ∝
    /// angle from up, the outer circle the range of motion), each pose's field of view
    /// outlined, the tour drawn from the up pose and numbered in visiting order.
    pub fn write_png(&self, path: &Path) -> Result<()> {
        let size = 900u32;
        let mut img = image::RgbImage::from_pixel(size, size, image::Rgb([255, 255, 255]));
        let c = size as f64 / 2.0;
        let radius = c - 40.0;
        let max_angle = self.rom_deg[1].max(1.0) * 1.05;
        let to_xy = |d: [f64; 3]| {
            let theta = d[2].clamp(-1.0, 1.0).acos().to_degrees();
            let phi = d[1].atan2(d[0]);
            let r = theta / max_angle * radius;
            (c + r * phi.cos(), c - r * phi.sin())
        };
        // Range of motion and 30° rings.
        for a in (30..=180).step_by(30).map(f64::from).chain([self.rom_deg[1]]) {
            if a > max_angle {
                continue;
            }
            let grey = if a == self.rom_deg[1] { [0, 0, 0] } else { [200, 200, 200] };
            let n = 360;
            for k in 0..n {
                let (p, q) = (direction(a, k as f64), direction(a, (k + 1) as f64));
                line(&mut img, to_xy(p), to_xy(q), grey);
            }
        }
        let fov = Fov { h_deg: self.fov_deg[0], v_deg: self.fov_deg[1] };
        let (tx, ty) = ((fov.h_deg / 2.0).to_radians().tan(), (fov.v_deg / 2.0).to_radians().tan());
        let palette = [[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189], [140, 86, 75]];
        for p in &self.poses {
            let pose = Pose { yaw_deg: p.yaw_deg, pitch_deg: p.pitch_deg };
            let colour = palette[(p.pitch_deg / 10.0).round() as usize % palette.len()];
            // The rectangle's edge, sampled in its image plane.
            let corners = [(-tx, -ty), (tx, -ty), (tx, ty), (-tx, ty), (-tx, -ty)];
            for w in corners.windows(2) {
                let n = 40;
                for k in 0..n {
                    let at = |t: f64| {
                        let (x, y) = (w[0].0 + (w[1].0 - w[0].0) * t, w[0].1 + (w[1].1 - w[0].1) * t);
                        to_xy(from_plane(pose, x, y))
                    };
                    line(&mut img, at(k as f64 / n as f64), at((k + 1) as f64 / n as f64), colour);
                }
            }
        }
        let centres: Vec<(f64, f64)> =
            self.poses.iter().map(|p| to_xy(from_plane(Pose { yaw_deg: p.yaw_deg, pitch_deg: p.pitch_deg }, 0.0, 0.0))).collect();
        for w in centres.windows(2) {
            line(&mut img, w[0], w[1], [0, 0, 0]);
        }
        for (p, (x, y)) in self.poses.iter().zip(&centres) {
            for dy in -3..=3 {
                for dx in -3..=3 {
                    put(&mut img, *x as i64 + dx, *y as i64 + dy, [0, 0, 0]);
                }
            }
            text(&mut img, *x as i64 + 6, *y as i64 - 16, &p.index.to_string(), 13, [0, 0, 0]);
        }
        text(
            &mut img,
            12,
            12,
            &format!(
                "{} poses · field of view {}° × {}° · overlap {} %",
                self.poses.len(),
                self.fov_deg[0],
                self.fov_deg[1],
                self.overlap * 100.0
            ),
            15,
            [0, 0, 0],
        );
        crate::output::sink::write_atomic(path, |f| img.write_to(f, image::ImageFormat::Png).map_err(|e| Error::output(path, e)))
    }
}
