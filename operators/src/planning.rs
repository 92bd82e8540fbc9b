//! Acquisition planning (seed 000, Algorithm 1, DESIGN §6): head poses that cover the range
//! of motion with a requested overlap, and a visiting order of least weighted angular travel.
//!
//! A pose (yaw, pitch) points the boresight `R_z(yaw)·R_x(pitch)·ẑ`; pose (0, 0) looks up.
//! Its field of view is the pinhole rectangle ±h/2 across the yaw direction (local x) and
//! ±v/2 along the pitch direction (local y). The range of motion is every yaw and pitch up
//! to `rom_pitch` from up, so coverage means every direction within `rom_pitch` of up.
//!
//! Algorithm 1 as printed has misprints (θ_Δ = θ_fov/n_θ, φ_Δ = φ_fov/φ_Δ) and leaves the
//! "critical circumference" to the reader. Here: the up pose guarantees the cap of radius
//! min(h, v)/2; rings split the rest of the pitch range into bands no taller than v·(1 − o);
//! each ring takes the fewest yaw steps for which its poses cover its whole band (checked at
//! the band's critical edge, where the rectangle is narrowest in yaw) and neighbouring poses
//! of the ring share ≥ o of their image. [`coverage`] checks the result by Monte Carlo.
//!
//! ```
//! use thermoflow_operators::planning::{coverage, plan, Fov};
//! let fov = Fov { h_deg: 50.0, v_deg: 60.0 };
//! let poses = plan(fov, 150.0, 0.05);
//! assert!(poses.len() <= 29); // the seed needs 29
//! let c = coverage(&poses, fov, 150.0, 20_000, 1);
//! assert_eq!(c.uncovered, 0);
//! ```

/// A head pose, degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Yaw, degrees (not wrapped: the head travels back over its cables).
    pub yaw_deg: f64,
    /// Pitch from up, degrees.
    pub pitch_deg: f64,
}

/// A (common) field of view, full angles in degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fov {
    /// Across the yaw direction.
    pub h_deg: f64,
    /// Along the pitch direction.
    pub v_deg: f64,
}

fn rot(p: Pose) -> [[f64; 3]; 3] {
    let (sy, cy) = p.yaw_deg.to_radians().sin_cos();
    let (sp, cp) = p.pitch_deg.to_radians().sin_cos();
    // R_z(yaw) · R_x(pitch), columns = local x, y, z in the world.
    [[cy, -sy * cp, sy * sp], [sy, cy * cp, -cy * sp], [0.0, sp, cp]]
}

/// The boresight of a pose (unit, world frame; z up).
pub fn boresight(p: Pose) -> [f64; 3] {
    let r = rot(p);
    [r[0][2], r[1][2], r[2][2]]
}

/// A world direction in a pose's image plane: (x/z, y/z), None behind the camera.
fn to_plane(p: Pose, d: [f64; 3]) -> Option<(f64, f64)> {
    let r = rot(p);
    let l = [0, 1, 2].map(|k| r[0][k] * d[0] + r[1][k] * d[1] + r[2][k] * d[2]);
    (l[2] > 1e-12).then(|| (l[0] / l[2], l[1] / l[2]))
}

/// The world direction of image-plane point (x, y) of a pose (unit).
pub fn from_plane(p: Pose, x: f64, y: f64) -> [f64; 3] {
    let r = rot(p);
    let n = (x * x + y * y + 1.0).sqrt();
    [0, 1, 2].map(|i| (r[i][0] * x + r[i][1] * y + r[i][2]) / n)
}

/// True when direction `d` lies in the pose's field of view.
pub fn in_fov(p: Pose, fov: Fov, d: [f64; 3]) -> bool {
    let (tx, ty) = ((fov.h_deg / 2.0).to_radians().tan(), (fov.v_deg / 2.0).to_radians().tan());
    to_plane(p, d).is_some_and(|(x, y)| x.abs() <= tx && y.abs() <= ty)
}

/// The direction at polar angle `theta` from up and azimuth `phi` (degrees).
pub fn direction(theta_deg: f64, phi_deg: f64) -> [f64; 3] {
    // The boresight of pose (yaw, pitch > 0) lies at azimuth yaw − 90°.
    let (st, ct) = theta_deg.to_radians().sin_cos();
    let (sp, cp) = phi_deg.to_radians().sin_cos();
    [st * cp, st * sp, ct]
}

/// Share of pose `a`'s image (uniform over its image rectangle, `n`×`n` samples) that lies
/// in pose `b`'s field of view.
pub fn overlap(a: Pose, b: Pose, fov: Fov, n: usize) -> f64 {
    let (tx, ty) = ((fov.h_deg / 2.0).to_radians().tan(), (fov.v_deg / 2.0).to_radians().tan());
    let mut inside = 0;
    for i in 0..n {
        for j in 0..n {
            let x = -tx + (i as f64 + 0.5) / n as f64 * 2.0 * tx;
            let y = -ty + (j as f64 + 0.5) / n as f64 * 2.0 * ty;
            inside += usize::from(in_fov(b, fov, from_plane(a, x, y)));
        }
    }
    inside as f64 / (n * n) as f64
}

/// Poses covering every direction within `rom_pitch_deg` of up (all yaws), with neighbouring
/// poses sharing at least `overlap` of their image; the up pose first, then ring by ring.
pub fn plan(fov: Fov, rom_pitch_deg: f64, overlap_share: f64) -> Vec<Pose> {
    let mut poses = vec![Pose { yaw_deg: 0.0, pitch_deg: 0.0 }];
    let cap = fov.h_deg.min(fov.v_deg) / 2.0;
    if rom_pitch_deg <= cap {
        return poses;
    }
    let band_max = fov.v_deg * (1.0 - overlap_share);
    let rings = ((rom_pitch_deg - cap) / band_max).ceil().max(1.0) as usize;
    let band = (rom_pitch_deg - cap) / rings as f64;
    for k in 0..rings {
        let (lo, hi) = (cap + k as f64 * band, cap + (k + 1) as f64 * band);
        let pitch = (lo + hi) / 2.0;
        let mut m = 1usize;
        loop {
            let step = 360.0 / m as f64;
            let ring: Vec<Pose> = (0..m).map(|j| Pose { yaw_deg: j as f64 * step, pitch_deg: pitch }).collect();
            let covers = band_covered(&ring, fov, lo, hi, step);
            let overlaps = m == 1 || overlap(ring[0], ring[1], fov, 40) >= overlap_share;
            if covers && overlaps {
                poses.extend(ring);
                break;
            }
            m += 1;
        }
    }
    poses
}

/// Every direction of the band [lo, hi] (polar degrees) between the first two poses of an
/// evenly spaced ring (the rest follows by symmetry) lies in one of them.
fn band_covered(ring: &[Pose], fov: Fov, lo: f64, hi: f64, step: f64) -> bool {
    let a0 = ring[0].yaw_deg;
    let n = 48;
    for i in 0..=n {
        let theta = lo + (hi - lo) * i as f64 / n as f64;
        for j in 0..=n {
            // Boresight of yaw ψ points at azimuth ψ − 90° (see `boresight`).
            let phi = a0 - 90.0 + step * j as f64 / n as f64;
            let d = direction(theta, phi);
            if !ring.iter().any(|p| in_fov(*p, fov, d)) {
                return false;
            }
        }
    }
    true
}

/// Monte-Carlo check of a plan.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coverage {
    /// Directions sampled (uniform over the range of motion's cap).
    pub samples: usize,
    /// Of those, in no pose's field of view.
    pub uncovered: usize,
    /// Smallest image overlap of a pose with its most overlapping neighbour.
    pub min_neighbour_overlap: f64,
}

/// Samples `n` directions uniformly over the cap within `rom_pitch_deg` of up (seeded) and
/// counts those no pose sees; and the smallest image overlap of a pose with its best
/// neighbour.
pub fn coverage(poses: &[Pose], fov: Fov, rom_pitch_deg: f64, n: usize, seed: u64) -> Coverage {
    let mut rng = crate::rng::XorShift::new(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1);
    let mut unit = || rng.unit();
    let zmin = rom_pitch_deg.to_radians().cos();
    let mut uncovered = 0;
    for _ in 0..n {
        // Uniform on the cap: z uniform in [cos(rom), 1].
        let z = zmin + (1.0 - zmin) * unit();
        let phi = std::f64::consts::TAU * unit();
        let r = (1.0 - z * z).max(0.0).sqrt();
        let d = [r * phi.cos(), r * phi.sin(), z];
        if !poses.iter().any(|p| in_fov(*p, fov, d)) {
            uncovered += 1;
        }
    }
    let min_neighbour_overlap = (0..poses.len())
        .map(|i| (0..poses.len()).filter(|&j| j != i).map(|j| overlap(poses[i], poses[j], fov, 24)).fold(0.0, f64::max))
        .fold(f64::INFINITY, f64::min);
    Coverage { samples: n, uncovered, min_neighbour_overlap: if poses.len() < 2 { 0.0 } else { min_neighbour_overlap } }
}

/// Travel cost between two poses: w_yaw·|Δyaw| + w_pitch·|Δpitch| (degrees, yaw not wrapped).
pub fn travel(a: Pose, b: Pose, w_yaw: f64, w_pitch: f64) -> f64 {
    w_yaw * (a.yaw_deg - b.yaw_deg).abs() + w_pitch * (a.pitch_deg - b.pitch_deg).abs()
}

/// Total travel of visiting `order` (an open path).
pub fn tour_cost(poses: &[Pose], order: &[usize], w_yaw: f64, w_pitch: f64) -> f64 {
    order.windows(2).map(|w| travel(poses[w[0]], poses[w[1]], w_yaw, w_pitch)).sum()
}

/// Rounds of perturbation (double bridge) and local search after the first local optimum.
pub const TOUR_KICKS: usize = 400;

/// A visiting order starting at pose 0 (an open path) of small total travel: nearest
/// neighbour, then iterated local search — 2-opt and Or-opt (segments of 1–3, either
/// direction) to a local optimum, [`TOUR_KICKS`] times perturbed by a seeded double bridge,
/// keeping the best. Deterministic.
pub fn tour(poses: &[Pose], w_yaw: f64, w_pitch: f64) -> Vec<usize> {
    let n = poses.len();
    if n <= 2 {
        return (0..n).collect();
    }
    let d = |a: usize, b: usize| travel(poses[a], poses[b], w_yaw, w_pitch);
    let mut order = vec![0usize];
    let mut left: Vec<usize> = (1..n).collect();
    while !left.is_empty() {
        let last = *order.last().expect("non-empty");
        let (k, _) = left.iter().enumerate().min_by(|(_, a), (_, b)| d(last, **a).total_cmp(&d(last, **b))).expect("non-empty");
        order.push(left.swap_remove(k));
    }
    let cost = |o: &[usize]| o.windows(2).map(|w| d(w[0], w[1])).sum::<f64>();
    let mut best = local_search(order, &d);
    let mut best_cost = cost(&best);
    if n < 8 {
        return best;
    }
    let mut rng = crate::rng::XorShift::new(0x2545_F491_4F6C_DD1D);
    let mut pick = |lo: usize, hi: usize| lo + rng.below(hi - lo);
    for _ in 0..TOUR_KICKS {
        // Double bridge on the open path (the start stays): A B C D → A C B D.
        let mut cuts = [pick(1, n), pick(1, n), pick(1, n)];
        cuts.sort_unstable();
        let [a, b, c] = cuts;
        if a == b || b == c {
            continue;
        }
        let kicked: Vec<usize> = best[..a].iter().chain(&best[b..c]).chain(&best[a..b]).chain(&best[c..]).copied().collect();
        let candidate = local_search(kicked, &d);
        let c = cost(&candidate);
        if c < best_cost - 1e-9 {
            best = candidate;
            best_cost = c;
        }
    }
    best
}

/// 2-opt and Or-opt moves on an open path with a fixed start until none improves.
fn local_search(mut order: Vec<usize>, d: &impl Fn(usize, usize) -> f64) -> Vec<usize> {
    let n = order.len();
    let eps = 1e-9;
    loop {
        let mut improved = false;
        // 2-opt on an open path with a fixed start: reverse order[i..=j], 1 ≤ i < j.
        for i in 1..n - 1 {
            for j in i + 1..n {
                let before = d(order[i - 1], order[i]) + if j + 1 < n { d(order[j], order[j + 1]) } else { 0.0 };
                let after = d(order[i - 1], order[j]) + if j + 1 < n { d(order[i], order[j + 1]) } else { 0.0 };
                if after < before - eps {
                    order[i..=j].reverse();
                    improved = true;
                }
            }
        }
        // Or-opt: move a segment of 1–3 poses elsewhere, possibly reversed.
        for len in 1..=3usize {
            let mut i = 1;
            while i + len <= n {
                let seg: Vec<usize> = order[i..i + len].to_vec();
                let prev = order[i - 1];
                let next = order.get(i + len).copied();
                let removed_gain = d(prev, seg[0]) + next.map_or(0.0, |x| d(seg[len - 1], x)) - next.map_or(0.0, |x| d(prev, x));
                let rest: Vec<usize> = order[..i].iter().chain(&order[i + len..]).copied().collect();
                let mut best: Option<(f64, usize, bool)> = None;
                for p in 0..rest.len() {
                    let (a, b) = (rest[p], rest.get(p + 1).copied());
                    for rev in [false, true] {
                        let (first, last) = if rev { (seg[len - 1], seg[0]) } else { (seg[0], seg[len - 1]) };
                        let add = d(a, first) + b.map_or(0.0, |b| d(last, b)) - b.map_or(0.0, |b| d(a, b));
                        if add < removed_gain - eps && best.is_none_or(|(c, _, _)| add < c) {
                            best = Some((add, p, rev));
                        }
                    }
                }
                if let Some((_, p, rev)) = best {
                    let mut s = seg.clone();
                    if rev {
                        s.reverse();
                    }
                    let mut next_order = rest[..=p].to_vec();
                    next_order.extend(s);
                    next_order.extend(&rest[p + 1..]);
                    order = next_order;
                    improved = true;
                }
                i += 1;
            }
        }
        if !improved {
            return order;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SEED_FOV: Fov = Fov { h_deg: 50.0, v_deg: 60.0 };

    #[test]
    fn up_pose_looks_up_and_pitch_tilts_along_local_y() {
        let b = boresight(Pose { yaw_deg: 0.0, pitch_deg: 0.0 });
        assert!((b[2] - 1.0).abs() < 1e-12);
        let p = Pose { yaw_deg: 30.0, pitch_deg: 40.0 };
        // A direction 29° further in pitch is inside (v/2 = 30°), 31° is not.
        let q = |dp: f64| boresight(Pose { pitch_deg: p.pitch_deg + dp, ..p });
        assert!(in_fov(p, SEED_FOV, q(29.0)) && !in_fov(p, SEED_FOV, q(31.0)));
        // Across: 24° is inside (h/2 = 25°), 26° is not, whatever the pitch.
        let across = |a: f64| from_plane(p, a.to_radians().tan(), 0.0);
        assert!(in_fov(p, SEED_FOV, across(24.0)) && !in_fov(p, SEED_FOV, across(26.0)));
    }

    #[test]
    fn seed_example_is_covered_with_fewer_poses() {
        let poses = plan(SEED_FOV, 150.0, 0.05);
        assert!(poses.len() < 29, "{}", poses.len());
        let c = coverage(&poses, SEED_FOV, 150.0, 100_000, 7);
        assert_eq!(c.uncovered, 0, "{c:?}");
        assert!(c.min_neighbour_overlap >= 0.05, "{c:?}");
    }

    #[test]
    fn other_settings_are_covered_too() {
        for (fov, rom, o) in [
            (Fov { h_deg: 30.0, v_deg: 24.0 }, 150.0, 0.10),
            (Fov { h_deg: 70.0, v_deg: 50.0 }, 120.0, 0.20),
            (Fov { h_deg: 45.0, v_deg: 34.0 }, 170.0, 0.05),
        ] {
            let poses = plan(fov, rom, o);
            let c = coverage(&poses, fov, rom, 50_000, 3);
            assert_eq!(c.uncovered, 0, "{fov:?} {rom} {o}: {c:?}");
            assert!(c.min_neighbour_overlap >= o, "{fov:?}: {c:?}");
        }
    }

    #[test]
    fn a_missing_pose_leaves_a_hole() {
        let mut poses = plan(SEED_FOV, 150.0, 0.05);
        poses.remove(poses.len() / 2);
        assert!(coverage(&poses, SEED_FOV, 150.0, 100_000, 7).uncovered > 0);
    }

    #[test]
    fn tour_starts_up_and_visits_every_pose_once() {
        let poses = plan(SEED_FOV, 150.0, 0.05);
        let order = tour(&poses, 1.0, 1.0);
        assert_eq!(order[0], 0);
        let mut seen = order.clone();
        seen.sort_unstable();
        assert_eq!(seen, (0..poses.len()).collect::<Vec<_>>());
        // Never worse than visiting ring by ring in plan order.
        let naive: Vec<usize> = (0..poses.len()).collect();
        assert!(tour_cost(&poses, &order, 1.0, 1.0) <= tour_cost(&poses, &naive, 1.0, 1.0) + 1e-9);
    }
}
