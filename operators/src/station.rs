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
//! Where the reference scan sees little but ceiling, its overlaps hold that rotation weakly,
//! so a last round adds the prior the error model gives on the mean yaw and the mean pitch
//! correction: independent errors of spread s over n scans have a mean of about s/√n, with s
//! the corrections' own spread.
//!
//! The solve is coarse to fine: the first round pairs points within `max_distance_m` (about
//! what a degree makes at the scans' ranges, plus the head's error), each later round within
//! less, down to `min_distance_m`; the Huber threshold follows the pairing distance, so wrong
//! pairs of the first rounds weigh little. Each round takes Gauss-Newton steps on all
//! parameters at once. A pair's derivatives follow from its two scans' world twists per
//! parameter (each pose differentiated numerically once per step, not each pair's residual).
use crate::registration::{
    apply_pose, feet_from_design, head_from, poses_of, rotate, round_distance, scan_trees, HeadAxes, Pair, RigidPose, ScanSurface, ScanTree,
};
use nalgebra::{DMatrix, DVector, Vector3};
use rayon::prelude::*;

/// Scans besides the reference that the priors on their mean yaw and mean pitch correction
/// need (their spread estimates the encoders' error).
const MIN_COMMON_SCANS: usize = 3;
/// The smallest spread of the corrections those priors assume (0.001°): corrections that agree
/// to less than that are taken to agree to that.
const MIN_COMMON_SPREAD_RAD: f64 = 1.745_329_251_994_33e-5;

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

/// The nearest point of `tree` to `p` within `dmax`: (squared distance, index). A bounded
/// query: a point far from a scan (outside its field of view) costs a few cells, where the
/// unbounded nearest point made the tree search far and wide.
fn nearest_within(tree: &kiddo::ImmutableKdTree<f64, 3>, p: &[f64; 3], dmax: f64) -> Option<(f64, u32)> {
    use kiddo::SquaredEuclidean;
    let one = std::num::NonZeroUsize::MIN;
    tree.query(p).nearest_n::<SquaredEuclidean<f64>>(one).within(dmax * dmax).execute().first().map(|n| (n.distance, n.item))
}

/// Which scans overlap: for each scan of `of`, the `partners` others that hold a point within `dmax`
/// of the most of about 200 of its points (of at least 2 % of them, and 3), at `poses`. A
/// point is paired with the nearest point of these only: the nearest-point queries are the
/// registration's cost, and a 360° station's scans all touch each other somewhere.
fn overlaps(scans: &[ScanSurface], trees: &[ScanTree], poses: &[RigidPose], dmax: f64, partners: usize, of: &[usize]) -> Vec<Vec<usize>> {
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
                            nearest_within(&trees[j], &local, dmax).is_some()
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

/// A sampled point of a scan with a normal, and the scans it may pair with: all the scan's
/// partners at first, then those that held a point within the last round's distance (the
/// distance only shrinks, so a partner once out of reach is not asked again).
struct Probe {
    scan: usize,
    point: [f64; 3],
    normal: [f64; 3],
    partners: Vec<u16>,
}

/// The probes of every scan: about `samples(i)` of scan i's points with a normal.
fn probes(scans: &[ScanSurface], samples: &dyn Fn(usize) -> usize, among: &[Vec<usize>]) -> Vec<Probe> {
    let mut out = Vec::new();
    for (i, (points, normals)) in scans.iter().enumerate() {
        let step = points.len().div_ceil(samples(i).max(1)).max(1);
        let partners: Vec<u16> = among[i].iter().map(|&j| j as u16).collect();
        for k in (0..points.len()).step_by(step) {
            if let Some(n) = normals.get(points, k) {
                out.push(Probe { scan: i, point: points[k], normal: n, partners: partners.clone() });
            }
        }
    }
    out
}

/// Pairs every probe with the nearest point of its partner scans within `dmax`, where the two
/// normals agree within 30°; partners with no point within `dmax` are dropped from the probe
/// (a probe asks about 1.5 scans a round instead of 7: the nearest-point queries are the
/// registration's cost).
fn pair_probes(scans: &[ScanSurface], trees: &[ScanTree], poses: &[RigidPose], probes: &mut [Probe], dmax: f64) -> Vec<Pair> {
    let chunks: Vec<Vec<Pair>> = probes
        .par_chunks_mut(1024)
        .map(|chunk| {
            let mut pairs = Vec::new();
            for pr in chunk {
                let i = pr.scan;
                let w = apply_pose(&poses[i], pr.point);
                let wn = rotate(&poses[i], pr.normal);
                let mut best: Option<(f64, usize, u32)> = None;
                pr.partners.retain(|&j| {
                    let j = j as usize;
                    // The world point in scan j's frame.
                    let (r, t) = &poses[j];
                    let d = w - Vector3::from(*t);
                    let local = [0, 1, 2].map(|c| r[0][c] * d[0] + r[1][c] * d[1] + r[2][c] * d[2]);
                    let Some((distance, item)) = nearest_within(&trees[j], &local, dmax) else { return false };
                    if best.is_none_or(|b| distance < b.0) {
                        best = Some((distance, j, item));
                    }
                    true
                });
                let Some((_, j, item)) = best else { continue };
                if let Some(n) = scans[j].1.get(&scans[j].0, item as usize) {
                    if rotate(&poses[j], n).dot(&wn) > 0.866 {
                        pairs.push((i, pr.point, j, scans[j].0[item as usize], n));
                    }
                }
            }
            pairs
        })
        .collect();
    chunks.concat()
}

/// The world-frame twist (ω, v) that moves pose `base` as the pair (`plus`, `minus`) does per
/// unit of a parameter changed by ±`h`: a point w moves by ω × w + v, a normal by ω × n.
fn twist(plus: &RigidPose, minus: &RigidPose, base: &RigidPose, h: f64) -> [f64; 6] {
    let dr = |a: usize, b: usize| (plus.0[a][b] - minus.0[a][b]) / (2.0 * h);
    // [ω]× = dR · Rᵀ (skew to first order; its antisymmetric part taken).
    let r = &base.0;
    let s = |a: usize, b: usize| (0..3).map(|k| dr(a, k) * r[b][k]).sum::<f64>();
    let w = [(s(2, 1) - s(1, 2)) / 2.0, (s(0, 2) - s(2, 0)) / 2.0, (s(1, 0) - s(0, 1)) / 2.0];
    let dt = [0, 1, 2].map(|k| (plus.1[k] - minus.1[k]) / (2.0 * h));
    let t = base.1;
    let wxt = [w[1] * t[2] - w[2] * t[1], w[2] * t[0] - w[0] * t[2], w[0] * t[1] - w[1] * t[0]];
    [w[0], w[1], w[2], dt[0] - wxt[0], dt[1] - wxt[1], dt[2] - wxt[2]]
}

fn dot6(a: &[f64; 6], b: &[f64; 6]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Registers one station: the head's axes (when `p.estimate_head`) and every scan's yaw and
/// pitch corrections, from the scans' points and normals (LiDAR frame), their recorded angles
/// (radians) and the design axes. None with fewer than 2 scans or too few pairs.
pub fn register_station(scans: &[ScanSurface], angles: &[(f64, f64)], design: &HeadAxes, p: &StationParams) -> Option<StationFit> {
    register_station_from(scans, angles, design, p, None)
}

/// [`register_station`] with the encoder corrections starting at `start` (radians, one per scan;
/// the reference scan's is ignored) instead of zero: another solve's corrections, refined with
/// other settings (the priors still hold the corrections themselves, not what is added to them).
pub fn register_station_from(
    scans: &[ScanSurface],
    angles: &[(f64, f64)],
    design: &HeadAxes,
    p: &StationParams,
    start: Option<&[(f64, f64)]>,
) -> Option<StationFit> {
    let n = scans.len();
    if n < 2 || angles.len() != n || n > usize::from(u16::MAX) {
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
    // nⱼᵀ(Tᵢ·m − Tⱼ·q) of a pair, at scan i's pose `pi` and scan j's `pj`.
    let residual = |pi: &RigidPose, pj: &RigidPose, pr: &Pair| rotate(pj, pr.4).dot(&(apply_pose(pi, pr.1) - apply_pose(pj, pr.3)));
    let rms = |poses: &[RigidPose], pairs: &[Pair]| {
        (pairs.iter().map(|pr| residual(&poses[pr.0], &poses[pr.2], pr).powi(2)).sum::<f64>() / pairs.len().max(1) as f64).sqrt()
    };
    let trees = scan_trees(scans);
    let mut x = DVector::<f64>::zeros(m);
    if let Some(start) = start.filter(|s| s.len() == n) {
        for (k, s) in slot.iter().enumerate() {
            if let Some(s) = *s {
                (x[s], x[s + 1]) = start[k];
            }
        }
    }
    let rounds = p.rounds.max(1);
    let (mut rms_before, mut pairs) = (None, Vec::new());
    let (mut iterations, mut converged) = (0, false);
    let mut probes_of_station: Vec<Probe> = Vec::new();
    const H: f64 = 1e-6;
    // The yaw and the pitch corrections' slots, for the priors on their means (`common`).
    let angle_slots: [Vec<usize>; 2] = [0, 1].map(|c| slot.iter().flatten().map(|s| s + c).collect());
    let extra = usize::from(reference.is_some() && angle_slots[0].len() >= MIN_COMMON_SCANS);
    // Empirical-Bayes priors on the mean yaw and the mean pitch correction, in a last round:
    // λ (per unit of the mean, in pairs of residual `huber`) from the corrections' own spread.
    let mut common: [Option<f64>; 2] = [None; 2];
    let mean_of = |slots: &[usize], x: &DVector<f64>| slots.iter().map(|&s| x[s]).sum::<f64>() / slots.len() as f64;
    for round in 0..rounds + extra {
        let last = round >= rounds;
        let dmax = round_distance(p.max_distance_m, p.min_distance_m, round.min(rounds - 1), rounds);
        if last {
            let huber = (p.huber_share * dmax).max(p.min_huber_m);
            for (c, slots) in angle_slots.iter().enumerate() {
                let nc = slots.len() as f64;
                let mean = mean_of(slots, &x);
                let spread = (slots.iter().map(|&s| (x[s] - mean).powi(2)).sum::<f64>() / (nc - 1.0)).sqrt();
                let sigma_mean = spread.max(MIN_COMMON_SPREAD_RAD) / nc.sqrt();
                common[c] = Some((huber / sigma_mean).powi(2));
            }
        }
        let poses = poses_at(&x);
        if round == 0 {
            let mut among = overlaps(scans, &trees, &poses, dmax, p.partners, &(0..n).collect::<Vec<_>>());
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
            let samples = |i: usize| if Some(i) == reference { p.reference_samples } else { p.samples };
            probes_of_station = probes(scans, &samples, &among);
        }
        pairs = pair_probes(scans, &trees, &poses, &mut probes_of_station, dmax);
        if pairs.len() < 50 {
            return None;
        }
        rms_before.get_or_insert_with(|| rms(&poses, &pairs));
        let huber = (p.huber_share * dmax).max(p.min_huber_m);
        for _ in 0..p.steps.max(1) {
            let poses = poses_at(&x);
            let moved = |k: usize, sign: f64| {
                let mut y = x.clone();
                y[k] += sign * H;
                y
            };
            // Per parameter, the world twist of each pose it moves: the head's move every pose,
            // a scan's its own.
            let head_twists: Vec<Vec<[f64; 6]>> = (0..nh)
                .into_par_iter()
                .map(|k| {
                    let (a, b) = (poses_at(&moved(k, 1.0)), poses_at(&moved(k, -1.0)));
                    (0..n).map(|s| twist(&a[s], &b[s], &poses[s], H)).collect()
                })
                .collect();
            let scan_twists: Vec<Option<[[f64; 6]; 2]>> = (0..n)
                .map(|k| {
                    slot[k].map(|s| {
                        [s, s + 1].map(|c| {
                            let (head, mut corrected) = split(&x);
                            let rig = head_from(design, &head);
                            corrected[k].0 += if c == s { H } else { 0.0 };
                            corrected[k].1 += if c == s { 0.0 } else { H };
                            let a = poses_of(&rig, &corrected[k..=k])[0];
                            corrected[k].0 -= if c == s { 2.0 * H } else { 0.0 };
                            corrected[k].1 -= if c == s { 0.0 } else { 2.0 * H };
                            let b = poses_of(&rig, &corrected[k..=k])[0];
                            twist(&a, &b, &poses[k], H)
                        })
                    })
                })
                .collect();
            // Sums over fixed chunks, added in order: the same sums whatever the threads did
            // (rayon's fold splits where work is stolen, and float sums depend on the order).
            let partial: Vec<(Vec<f64>, Vec<f64>)> = pairs
                .par_chunks(2048)
                .map(|chunk| {
                    let (mut h, mut g) = (vec![0.0; m * m], vec![0.0; m]);
                    for pr in chunk {
                        let (i, j) = (pr.0, pr.2);
                        let wi = apply_pose(&poses[i], pr.1);
                        let wj = apply_pose(&poses[j], pr.3);
                        let nw = rotate(&poses[j], pr.4);
                        let d = wi - wj;
                        let r = nw.dot(&d);
                        let w = if r.abs() <= huber { 1.0 } else { huber / r.abs() };
                        // dr = ωᵢ·(wᵢ × n) + vᵢ·n − ωⱼ·(wⱼ × n) + ωⱼ·(n × d) − vⱼ·n.
                        let (ci, cj) = (wi.cross(&nw), nw.cross(&d) - wj.cross(&nw));
                        let ji = [ci[0], ci[1], ci[2], nw[0], nw[1], nw[2]];
                        let jj = [cj[0], cj[1], cj[2], -nw[0], -nw[1], -nw[2]];
                        let mut jac = [(0usize, 0.0f64); 12];
                        let mut len = 0;
                        for (k, t) in head_twists.iter().enumerate() {
                            jac[len] = (k, dot6(&ji, &t[i]) + dot6(&jj, &t[j]));
                            len += 1;
                        }
                        for (scan, jrow) in [(i, &ji), (j, &jj)] {
                            let (Some(s), Some(tw)) = (slot[scan], scan_twists[scan].as_ref()) else { continue };
                            for (c, t) in tw.iter().enumerate() {
                                jac[len] = (s + c, dot6(jrow, t));
                                len += 1;
                            }
                        }
                        for (ia, &(a, ja)) in jac[..len].iter().enumerate() {
                            g[a] += w * ja * r;
                            let row = &mut h[a * m..(a + 1) * m];
                            for &(b, jb) in &jac[ia..len] {
                                row[b] += w * ja * jb;
                            }
                        }
                    }
                    (h, g)
                })
                .collect();
            let (mut h, mut g) = (DMatrix::<f64>::zeros(m, m), DVector::<f64>::zeros(m));
            for (ph, pg) in &partial {
                for a in 0..m {
                    g[a] += pg[a];
                    for b in 0..m {
                        h[(a, b)] += ph[a * m + b];
                    }
                }
            }
            // Only one of (a, b) and (b, a) was summed (the pair's parameters in one order).
            for a in 0..m {
                for b in a + 1..m {
                    let v = h[(a, b)] + h[(b, a)];
                    h[(a, b)] = v;
                    h[(b, a)] = v;
                }
            }
            // The prior on the corrections, as one pair of residual `huber` per σ.
            let lp = (huber / p.prior_rad).powi(2);
            for k in nh..m {
                h[(k, k)] += lp;
                g[k] += lp * x[k];
            }
            // ½·λ·(mean correction)²: its gradient λ·mean/n and curvature λ/n² on every slot
            // of that angle.
            for (slots, lc) in angle_slots.iter().zip(common) {
                let Some(lc) = lc else { continue };
                let nc = slots.len() as f64;
                let mean = mean_of(slots, &x);
                for &a in slots {
                    g[a] += lc * mean / nc;
                    for &b in slots {
                        h[(a, b)] += lc / (nc * nc);
                    }
                }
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A pair's derivative from the two scans' twists equals the numeric derivative of its
    /// residual, for the head's parameters and a scan's own angles.
    #[test]
    fn twists_give_the_residuals_derivatives() {
        let design: HeadAxes = [[0.0, 0.0, 1.0], [0.01, -0.02, -0.12], [1.0, 0.0, 0.0], [0.0, 0.003, -0.05]];
        let x0 = [0.01, -0.02, 0.003, 0.004, -0.015, 0.02, -0.002, 0.001];
        let angles = [(0.7, 0.9), (2.1, 1.6)];
        let pair: Pair = (0, [0.3, -1.2, 2.0], 1, [1.1, 0.4, 1.7], [0.6, 0.0, 0.8]);
        let residual =
            |poses: &[RigidPose]| rotate(&poses[1], pair.4).dot(&(apply_pose(&poses[0], pair.1) - apply_pose(&poses[1], pair.3)));
        let at = |x: &[f64; 8], a: &[(f64, f64)]| poses_of(&head_from(&design, x), a);
        let base = at(&x0, &angles);
        let (wi, wj, nw) = (apply_pose(&base[0], pair.1), apply_pose(&base[1], pair.3), rotate(&base[1], pair.4));
        let d = wi - wj;
        let (ci, cj) = (wi.cross(&nw), nw.cross(&d) - wj.cross(&nw));
        let ji = [ci[0], ci[1], ci[2], nw[0], nw[1], nw[2]];
        let jj = [cj[0], cj[1], cj[2], -nw[0], -nw[1], -nw[2]];
        let h = 1e-6;
        for k in 0..8 {
            let (mut xp, mut xm) = (x0, x0);
            xp[k] += h;
            xm[k] -= h;
            let (a, b) = (at(&xp, &angles), at(&xm, &angles));
            let numeric = (residual(&a) - residual(&b)) / (2.0 * h);
            let from_twists = dot6(&ji, &twist(&a[0], &b[0], &base[0], h)) + dot6(&jj, &twist(&a[1], &b[1], &base[1], h));
            assert!((numeric - from_twists).abs() < 1e-6, "head parameter {k}: {numeric} vs {from_twists}");
        }
        // Scan 1's pitch moves scan 1 alone.
        let (mut ap, mut am) = (angles, angles);
        ap[1].1 += h;
        am[1].1 -= h;
        let (a, b) = (at(&x0, &ap), at(&x0, &am));
        let numeric = (residual(&a) - residual(&b)) / (2.0 * h);
        let from_twist = dot6(&jj, &twist(&a[1], &b[1], &base[1], h));
        assert!(numeric.abs() > 0.1 && (numeric - from_twist).abs() < 1e-6, "{numeric} vs {from_twist}");
    }
}
