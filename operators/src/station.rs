//! Station registration from the head's own error model: the head's 8 observable axis
//! parameters (as [`crate::registration::calibrate_head`]) and each scan's encoder errors (a
//! yaw and a pitch correction) estimated together from the point-to-plane distances between
//! the station's overlapping scans.
//!
//! A pan-tilt head errs in two ways: its axes are not where the design puts them (a few
//! centimetres, a degree or two), and each scan's recorded angles are off by the encoders'
//! error, backlash and slip (up to about a degree). Both move a scan's pose only through the
//! kinematic chain, so a scan has 2 unknowns of its own, not 6: its position follows from its
//! angles and the axes, and nothing slides along a plane. The scan recorded at yaw 0, pitch 0
//! defines the station frame (DESIGN §3) and keeps its angles; it pins the station's free
//! rotation about the yaw axis. Without such a scan a weak prior on the corrections does.
//!
//! The solve is coarse to fine: the first round pairs points within `max_distance_m` (about
//! what a degree makes at the scans' ranges, plus the head's error), each later round within
//! less, down to `min_distance_m`; the Huber threshold follows the pairing distance, so wrong
//! pairs of the first rounds weigh little. Each round takes Gauss-Newton steps on all
//! parameters at once (numeric derivatives, each pair depending on the head and its two scans).
use crate::registration::{
    apply_pose, feet_from_design, head_from, pair_scans, poses_of, rotate, round_distance, scan_trees, HeadAxes, Pair, RigidPose,
    ScanSurface,
};
use nalgebra::{DMatrix, DVector, Vector3};
use rayon::prelude::*;

/// Settings of [`register_station`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StationParams {
    /// Estimate the head's axes (false: the design axes are exact, only the encoder errors
    /// are estimated).
    pub estimate_head: bool,
    /// Pairing distance of the first round, metres.
    pub max_distance_m: f64,
    /// …of the last round.
    pub min_distance_m: f64,
    /// Rounds of (pairing, Gauss-Newton steps).
    pub rounds: usize,
    /// Gauss-Newton steps per round.
    pub steps: usize,
    /// Points per scan paired each round.
    pub samples: usize,
    /// …of the reference scan (it alone pins the station's turn about the yaw axis).
    pub reference_samples: usize,
    /// Scans a scan's points are paired with: those it overlaps most (the reference scan
    /// pairs with every scan it overlaps, and they with it).
    pub partners: usize,
    /// Huber threshold as a share of the round's pairing distance…
    pub huber_share: f64,
    /// …and never below this, metres (about the LiDAR's range noise).
    pub min_huber_m: f64,
    /// Prior σ of each encoder correction, radians (holds a scan the surfaces hold weakly).
    pub prior_rad: f64,
    /// A scan whose correction exceeds this, or with fewer than `min_pairs` pairs, keeps the
    /// head's pose and is reported.
    pub max_correction_rad: f64,
    /// See `max_correction_rad`.
    pub min_pairs: usize,
}

impl Default for StationParams {
    fn default() -> Self {
        StationParams {
            estimate_head: true,
            max_distance_m: 0.3,
            min_distance_m: 0.02,
            rounds: 10,
            steps: 3,
            samples: 3000,
            reference_samples: 12_000,
            partners: 6,
            huber_share: 0.25,
            min_huber_m: 0.005,
            prior_rad: 2f64.to_radians(),
            max_correction_rad: 5f64.to_radians(),
            min_pairs: 30,
        }
    }
}

/// One scan's part of a [`StationFit`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScanFit {
    /// Yaw and pitch corrections applied (added to the recorded angles), radians; zero for
    /// the reference scan and for a scan that keeps the head's pose.
    pub correction_rad: (f64, f64),
    /// RMS point-to-plane distance of the scan's pairs at the final poses, metres.
    pub rms_m: f64,
    /// Pairs of the last round that involve the scan.
    pub pairs: usize,
    /// The scan keeps the head's pose (correction beyond the limit, or too few pairs).
    pub held: bool,
    /// The scan is the station's reference (yaw 0, pitch 0): its angles are not corrected.
    pub reference: bool,
}

/// The outcome of [`register_station`].
#[derive(Debug, Clone, PartialEq)]
pub struct StationFit {
    /// The head's axes (the design's when not estimated), axis points at the foot of the
    /// perpendicular from the design points.
    pub axes: HeadAxes,
    /// Per scan, in the order given.
    pub scans: Vec<ScanFit>,
    /// Poses (LiDAR → station), in the order given: the axes at the corrected angles.
    pub poses: Vec<RigidPose>,
    /// RMS point-to-plane distance of the first round's pairs at the initial poses, metres.
    pub rms_before_m: f64,
    /// RMS of the last round's pairs at the final poses, metres.
    pub rms_after_m: f64,
    /// Pairs of the last round.
    pub pairs: usize,
    /// Gauss-Newton steps taken.
    pub iterations: usize,
    /// The last step moved no parameter by more than 1e-5 (radians or metres: 0.0006°, 10 µm).
    pub converged: bool,
}

/// Which scans overlap: for each scan of `of`, the `partners` others that hold a point within `dmax`
/// of the most of about 200 of its points (of at least 2 % of them, and 3), at `poses`. A
/// point is paired with the nearest point of these only: the nearest-point queries are the
/// registration's cost, and a 360° station's scans all touch each other somewhere.
fn overlaps(
    scans: &[ScanSurface],
    trees: &[kiddo::ImmutableKdTree<f64, 3>],
    poses: &[RigidPose],
    dmax: f64,
    partners: usize,
    of: &[usize],
) -> Vec<Vec<usize>> {
    use kiddo::SquaredEuclidean;
    of.par_iter()
        .map(|&i| {
            let step = scans[i].0.len().div_ceil(200).max(1);
            let probes: Vec<Vector3<f64>> = scans[i].0.iter().step_by(step).map(|m| apply_pose(&poses[i], *m)).collect();
            let need = (probes.len() / 50).max(3);
            let mut hits: Vec<(usize, usize)> = (0..scans.len())
                .filter(|&j| j != i)
                .map(|j| {
                    let (r, t) = &poses[j];
                    let hits = probes
                        .iter()
                        .filter(|w| {
                            let d = *w - Vector3::from(*t);
                            let local = [0, 1, 2].map(|c| r[0][c] * d[0] + r[1][c] * d[1] + r[2][c] * d[2]);
                            trees[j].query(&local).nearest_one::<SquaredEuclidean<f64>>().execute().distance <= dmax * dmax
                        })
                        .count();
                    (hits, j)
                })
                .filter(|(h, _)| *h >= need)
                .collect();
            hits.sort_by(|a, b| b.cmp(a));
            hits.into_iter().take(partners).map(|(_, j)| j).collect()
        })
        .collect()
}

/// Registers one station: the head's axes (when `p.estimate_head`) and every scan's yaw and
/// pitch corrections, from the scans' points and normals (LiDAR frame), their recorded angles
/// (radians) and the design axes. None with fewer than 2 scans or too few pairs.
pub fn register_station(scans: &[ScanSurface], angles: &[(f64, f64)], design: &HeadAxes, p: &StationParams) -> Option<StationFit> {
    let n = scans.len();
    if n < 2 || angles.len() != n {
        return None;
    }
    let reference = angles.iter().position(|(y, q)| y.abs() < 1e-9 && q.abs() < 1e-9);
    // Parameter layout: the head's 8 (when estimated), then yaw and pitch of each scan but the
    // reference.
    let nh = if p.estimate_head { 8 } else { 0 };
    let slot: Vec<Option<usize>> = {
        let mut next = nh;
        (0..n)
            .map(|k| {
                (Some(k) != reference).then(|| {
                    next += 2;
                    next - 2
                })
            })
            .collect()
    };
    let m = nh + 2 * slot.iter().flatten().count();
    let split = |x: &DVector<f64>| -> ([f64; 8], Vec<(f64, f64)>) {
        let mut head = [0.0; 8];
        head[..nh].copy_from_slice(&x.as_slice()[..nh]);
        let corrected = (0..n).map(|k| slot[k].map_or(angles[k], |s| (angles[k].0 + x[s], angles[k].1 + x[s + 1]))).collect();
        (head, corrected)
    };
    let poses_at = |x: &DVector<f64>| {
        let (head, corrected) = split(x);
        poses_of(&head_from(design, &head), &corrected)
    };
    // Scan k's pose alone.
    let pose_at = |x: &DVector<f64>, k: usize| {
        let (head, corrected) = split(x);
        poses_of(&head_from(design, &head), &corrected[k..=k])[0]
    };
    // nⱼᵀ(Tᵢ·m − Tⱼ·q) of a pair, at scan i's pose `pi` and scan j's `pj`.
    let residual = |pi: &RigidPose, pj: &RigidPose, pr: &Pair| rotate(pj, pr.4).dot(&(apply_pose(pi, pr.1) - apply_pose(pj, pr.3)));
    let rms = |poses: &[RigidPose], pairs: &[Pair]| {
        (pairs.iter().map(|pr| residual(&poses[pr.0], &poses[pr.2], pr).powi(2)).sum::<f64>() / pairs.len().max(1) as f64).sqrt()
    };
    let trees = scan_trees(scans);
    let mut x = DVector::<f64>::zeros(m);
    let rounds = p.rounds.max(1);
    let (mut rms_before, mut pairs, mut among) = (None, Vec::new(), Vec::new());
    let (mut iterations, mut converged) = (0, false);
    const H: f64 = 1e-6;
    for round in 0..rounds {
        let dmax = round_distance(p.max_distance_m, p.min_distance_m, round, rounds);
        let poses = poses_at(&x);
        if round == 0 {
            among = overlaps(scans, &trees, &poses, dmax, p.partners, &(0..n).collect::<Vec<_>>());
            // The reference scan alone pins the station's turn about the yaw axis: it pairs
            // with every scan it overlaps, and they with it.
            if let Some(r) = reference {
                among[r] = overlaps(scans, &trees, &poses, dmax, n, &[r]).swap_remove(0);
                for j in among[r].clone() {
                    if !among[j].contains(&r) {
                        among[j].push(r);
                    }
                }
            }
        }
        let samples = |i: usize| if Some(i) == reference { p.reference_samples } else { p.samples };
        pairs = pair_scans(scans, &trees, &poses, &samples, dmax, Some(&among));
        if pairs.len() < 50 {
            return None;
        }
        rms_before.get_or_insert_with(|| rms(&poses, &pairs));
        let huber = (p.huber_share * dmax).max(p.min_huber_m);
        for _ in 0..p.steps.max(1) {
            let poses = poses_at(&x);
            // Poses with one parameter moved by ±H: the head's move every pose, a scan's its own.
            let moved = |k: usize, sign: f64| {
                let mut y = x.clone();
                y[k] += sign * H;
                y
            };
            let head_moves: Vec<(Vec<RigidPose>, Vec<RigidPose>)> =
                (0..nh).into_par_iter().map(|k| (poses_at(&moved(k, 1.0)), poses_at(&moved(k, -1.0)))).collect();
            let scan_moves: Vec<Option<[(RigidPose, RigidPose); 2]>> =
                (0..n).map(|k| slot[k].map(|s| [s, s + 1].map(|c| (pose_at(&moved(c, 1.0), k), pose_at(&moved(c, -1.0), k))))).collect();
            // Sums over fixed chunks, added in order: the same sums whatever the threads did
            // (rayon's fold splits where work is stolen, and float sums depend on the order).
            let partial: Vec<(DMatrix<f64>, DVector<f64>)> = pairs
                .par_chunks(2048)
                .map(|chunk| {
                    chunk.iter().fold((DMatrix::<f64>::zeros(m, m), DVector::<f64>::zeros(m)), |(mut h, mut g), pr| {
                        let (i, j) = (pr.0, pr.2);
                        let r = residual(&poses[i], &poses[j], pr);
                        let w = if r.abs() <= huber { 1.0 } else { huber / r.abs() };
                        // The pair's derivatives: by the head's parameters and its two scans'.
                        let mut jac = [(0usize, 0.0f64); 12];
                        let mut len = 0;
                        for (k, (a, b)) in head_moves.iter().enumerate() {
                            jac[len] = (k, (residual(&a[i], &a[j], pr) - residual(&b[i], &b[j], pr)) / (2.0 * H));
                            len += 1;
                        }
                        for (scan, first) in [(i, true), (j, false)] {
                            let (Some(s), Some(mv)) = (slot[scan], scan_moves[scan].as_ref()) else { continue };
                            for (c, (a, b)) in mv.iter().enumerate() {
                                let d = if first {
                                    residual(a, &poses[j], pr) - residual(b, &poses[j], pr)
                                } else {
                                    residual(&poses[i], a, pr) - residual(&poses[i], b, pr)
                                };
                                jac[len] = (s + c, d / (2.0 * H));
                                len += 1;
                            }
                        }
                        for &(a, ja) in &jac[..len] {
                            g[a] += w * ja * r;
                            for &(b, jb) in &jac[..len] {
                                h[(a, b)] += w * ja * jb;
                            }
                        }
                        (h, g)
                    })
                })
                .collect();
            let (mut h, mut g) =
                partial.into_iter().fold((DMatrix::<f64>::zeros(m, m), DVector::<f64>::zeros(m)), |(h1, g1), (h2, g2)| (h1 + h2, g1 + g2));
            // The prior on the corrections, as one pair of residual `huber` per σ.
            let lp = (huber / p.prior_rad).powi(2);
            for k in nh..m {
                h[(k, k)] += lp;
                g[k] += lp * x[k];
            }
            let damping = 1e-9 * h.trace() / m as f64;
            for k in 0..m {
                h[(k, k)] += damping;
            }
            let Some(step) = h.cholesky().map(|c| c.solve(&(-g))) else { break };
            x += &step;
            iterations += 1;
            converged = step.amax() < 1e-5;
            if converged {
                break;
            }
        }
    }
    // Scans the surfaces do not hold, or held far from their recorded angles, keep the head's
    // pose: their corrections are dropped.
    let final_poses = poses_at(&x);
    let mut per_scan = vec![(0.0f64, 0usize); n];
    for pr in &pairs {
        let r2 = residual(&final_poses[pr.0], &final_poses[pr.2], pr).powi(2);
        for k in [pr.0, pr.2] {
            per_scan[k].0 += r2;
            per_scan[k].1 += 1;
        }
    }
    let mut fits = Vec::with_capacity(n);
    for k in 0..n {
        let correction = slot[k].map_or((0.0, 0.0), |s| (x[s], x[s + 1]));
        let held = slot[k].is_some()
            && (per_scan[k].1 < p.min_pairs || correction.0.hypot(correction.1) > p.max_correction_rad || !correction.0.is_finite());
        if held {
            let s = slot[k].expect("held scans have a slot");
            (x[s], x[s + 1]) = (0.0, 0.0);
        }
        fits.push(ScanFit {
            correction_rad: if held { (0.0, 0.0) } else { correction },
            rms_m: (per_scan[k].0 / per_scan[k].1.max(1) as f64).sqrt(),
            pairs: per_scan[k].1,
            held,
            reference: Some(k) == reference,
        });
    }
    let poses = poses_at(&x);
    let (head, _) = split(&x);
    Some(StationFit {
        axes: feet_from_design(head_from(design, &head), design),
        scans: fits,
        rms_after_m: rms(&poses, &pairs),
        poses,
        rms_before_m: rms_before.unwrap_or(0.0),
        pairs: pairs.len(),
        iterations,
        converged,
    })
}
