//! Temperatures borrowed from a nearer surface.
//!
//! A LiDAR samples an occluder's silhouette only every point spacing, so the depth test puts
//! the silhouette up to half a spacing off: a few thermal pixels where the camera sits beside
//! the LiDAR. A point just behind the true silhouette is then called visible, its pixel sees
//! the occluder, and it takes the occluder's temperature. Its four pixels all lie on the
//! occluder, so the edge test (their spread) cannot see it; its neighbours in the image can.
//! Around such a point lie the projections of the nearer surface's points and of its own
//! surface's, and its temperature matches the nearer surface's rather than its own's.
//!
//! [`borrowed`] flags a point when, among the points with a temperature whose pixels lie near
//! its own, those of a nearer surface (within `occluder_px`, nearer than the point by more than
//! the depth tolerance) and those of its own surface (within `own_px`, within the tolerance,
//! and themselves with no nearer surface within `occluder_px`: the band beside a silhouette
//! may hold the borrowed temperatures) have median temperatures more than `contrast_k` apart,
//! and the point's temperature is nearer the nearer surface's median than its own surface's.
//! A point with no nearer surface beside it, or no such point of its own surface, keeps its
//! temperature.

/// Parameters of [`borrowed`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BorrowParams {
    /// Smallest difference between the two surfaces' median temperatures, kelvin.
    pub contrast_k: f64,
    /// Nearer-surface points counted within this many pixels of the point's pixel.
    pub occluder_px: f64,
    /// Own-surface points counted within this many pixels (wider, so that some lie beyond the
    /// band the silhouette's error leaves).
    pub own_px: f64,
    /// Depth tolerance, metres: constant part.
    pub abs_tolerance_m: f64,
    /// Depth tolerance: share of the point's depth.
    pub rel_tolerance: f64,
}

/// Default nearer-surface radius, pixels (the silhouettes' error with cameras 8–25 cm beside
/// the LiDAR: 187 of 189 borrowed temperatures of a synthetic campaign had a nearer surface
/// within 3 px).
pub const DEFAULT_OCCLUDER_PX: f64 = 3.0;
/// Default own-surface radius, pixels.
pub const DEFAULT_OWN_PX: f64 = 4.0;

impl BorrowParams {
    /// The defaults with a contrast of `contrast_k` and the occlusion test's depth tolerance.
    pub fn with(contrast_k: f64, abs_tolerance_m: f64, rel_tolerance: f64) -> Self {
        BorrowParams { contrast_k, occluder_px: DEFAULT_OCCLUDER_PX, own_px: DEFAULT_OWN_PX, abs_tolerance_m, rel_tolerance }
    }
}

/// The median of `v` (the mean of the two middle values of an even count); `v` is reordered.
fn median(v: &mut [f32]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let (mid, odd) = (v.len() / 2, v.len() % 2 == 1);
    let (below, m, _) = v.select_nth_unstable_by(mid, f32::total_cmp);
    let m = *m as f64;
    if odd {
        return Some(m);
    }
    let lower = below.iter().copied().max_by(f32::total_cmp).expect("an even count above zero has a lower half") as f64;
    Some(0.5 * (lower + m))
}

/// Per point, true where its temperature is taken to be a nearer surface's (see the module).
/// `pixel`: the point's pixel in the thermal image (None outside); `depth_m`: its distance
/// from the thermal camera; `temperature_c`: its temperature (None without one: such points
/// are neither tested nor neighbours). The result depends on the points only, not on their
/// order. One thread: a scan's points take a few milliseconds, and the scans run side by side.
pub fn borrowed(pixel: &[Option<(f32, f32)>], depth_m: &[f64], temperature_c: &[Option<f32>], params: &BorrowParams) -> Vec<bool> {
    let n = pixel.len().min(depth_m.len()).min(temperature_c.len());
    let mut flags = vec![false; pixel.len()];
    // Cells of half the larger radius, five by five around a point's own: a tighter bound of
    // the least depth around it than three by three cells of the whole radius.
    let cell = 0.5 * params.own_px.max(params.occluder_px);
    if n == 0 || !(cell > 0.0) || !cell.is_finite() {
        return flags;
    }
    // The points that take part, bucketed by cells (row-major).
    let at = |i: usize| -> Option<(f64, f64)> {
        let (u, v) = pixel[i]?;
        temperature_c[i]?;
        let (u, v) = (u as f64, v as f64);
        (u.is_finite() && v.is_finite() && depth_m[i].is_finite()).then_some((u, v))
    };
    let members: Vec<(u32, f64, f64)> = (0..n).filter_map(|i| at(i).map(|(u, v)| (i as u32, u, v))).collect();
    if members.is_empty() {
        return flags;
    }
    let per_cell = 1.0 / cell;
    let cell_of = |x: f64| (x * per_cell).floor() as i64;
    let (mut c0, mut c1, mut r0, mut r1) = (i64::MAX, i64::MIN, i64::MAX, i64::MIN);
    for &(_, u, v) in &members {
        (c0, c1, r0, r1) = (c0.min(cell_of(u)), c1.max(cell_of(u)), r0.min(cell_of(v)), r1.max(cell_of(v)));
    }
    let (cols, rows) = ((c1 - c0 + 1) as usize, (r1 - r0 + 1) as usize);
    let key = |u: f64, v: f64| (cell_of(v) - r0) as usize * cols + (cell_of(u) - c0) as usize;
    let mut start = vec![0u32; cols * rows + 1];
    for &(_, u, v) in &members {
        start[key(u, v) + 1] += 1;
    }
    for k in 0..cols * rows {
        start[k + 1] += start[k];
    }
    let mut next = start.clone();
    let mut sorted = vec![(0u32, 0.0f64, 0.0f64); members.len()];
    for &m in &members {
        let k = key(m.1, m.2);
        sorted[next[k] as usize] = m;
        next[k] += 1;
    }
    let (occ2, own2) = (params.occluder_px * params.occluder_px, params.own_px * params.own_px);
    let tolerance = |d: f64| params.abs_tolerance_m + params.rel_tolerance * d;
    // The members within `r2` (squared pixels) of member `(u, v)`, by their cells.
    let around = |u: f64, v: f64, r2: f64, visit: &mut dyn FnMut(usize)| {
        let (c, r) = (cell_of(u) - c0, cell_of(v) - r0);
        for rr in (r - 2).max(0)..=(r + 2).min(rows as i64 - 1) {
            let row = rr as usize * cols;
            let (a, b) = (row + (c - 2).max(0) as usize, row + (c + 2).min(cols as i64 - 1) as usize);
            for &(j, uj, vj) in &sorted[start[a] as usize..start[b + 1] as usize] {
                if (uj - u) * (uj - u) + (vj - v) * (vj - v) <= r2 {
                    visit(j as usize);
                }
            }
        }
    };
    // Per cell, its members' least depth and their temperatures' span: most points lie where
    // no cell around holds a nearer point or another temperature, and are passed over after
    // 25 lookups.
    let span = |k: usize| {
        sorted[start[k] as usize..start[k + 1] as usize].iter().fold((f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY), |(d, lo, hi), m| {
            let (j, t) = (m.0 as usize, temperature_c[m.0 as usize].map_or(f64::NAN, f64::from));
            (d.min(depth_m[j]), lo.min(t), hi.max(t))
        })
    };
    let cells: Vec<(f64, f64, f64)> = (0..cols * rows).map(span).collect();
    let any_cell = |u: f64, v: f64, test: &dyn Fn(&(f64, f64, f64)) -> bool| {
        let (c, r) = (cell_of(u) - c0, cell_of(v) - r0);
        ((r - 2).max(0)..=(r + 2).min(rows as i64 - 1))
            .any(|rr| ((c - 2).max(0)..=(c + 2).min(cols as i64 - 1)).any(|cc| test(&cells[rr as usize * cols + cc as usize])))
    };
    // Which members have a nearer surface's point beside them.
    let mut beside = vec![false; n];
    for &(i, u, v) in &sorted {
        let d = depth_m[i as usize];
        let below = d - tolerance(d);
        if any_cell(u, v, &|c| c.0 < below) {
            let mut found = false;
            around(u, v, occ2, &mut |j| found |= depth_m[j] < below);
            beside[i as usize] = found;
        }
    }
    // A flagged point's temperature is more than half the contrast from its own surface's
    // median (|tn − to| > k and |t − tn| < |t − to| give |t − to| > k/2), so some point
    // around it holds such a temperature: the others are not tested.
    let half = 0.5 * params.contrast_k;
    let found: Vec<u32> = sorted
        .iter()
        .filter(|m| beside[m.0 as usize])
        .filter_map(|&(i, u, v)| {
            let i = i as usize;
            let (t, d) = (temperature_c[i]? as f64, depth_m[i]);
            if !any_cell(u, v, &|c| c.1 < t - half || c.2 > t + half) {
                return None;
            }
            let (mut nearer, mut own) = (Vec::new(), Vec::new());
            around(u, v, occ2.max(own2), &mut |j| {
                let e2 = {
                    let (uj, vj) = pixel[j].map_or((f64::NAN, f64::NAN), |(a, b)| (a as f64, b as f64));
                    (uj - u) * (uj - u) + (vj - v) * (vj - v)
                };
                if e2 <= occ2 && depth_m[j] < d - tolerance(d) {
                    nearer.extend(temperature_c[j]);
                } else if e2 <= own2 && j != i && !beside[j] && (depth_m[j] - d).abs() <= tolerance(d) {
                    own.extend(temperature_c[j]);
                }
            });
            let (tn, to) = (median(&mut nearer)?, median(&mut own)?);
            ((tn - to).abs() > params.contrast_k && (t - tn).abs() < (t - to).abs()).then_some(i as u32)
        })
        .collect();
    for i in found {
        flags[i as usize] = true;
    }
    flags
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::XorShift;

    /// A wall at 5 m and 20 °C behind a panel at 3 m and 40 °C covering the image's left half
    /// (u < 100), every point visible. The silhouette is taken to lie 2 px off: the wall's
    /// points at 100 ≤ u < 102 hold the panel's temperature.
    /// Pixels, depths, temperatures, and which temperatures are borrowed.
    type Scene = (Vec<Option<(f32, f32)>>, Vec<f64>, Vec<Option<f32>>, Vec<bool>);

    fn scene(rng: &mut XorShift, panel_c: f32) -> Scene {
        let (mut px, mut depth, mut temp, mut wrong) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for _ in 0..20_000 {
            let (u, v) = (rng.unit() * 200.0, rng.unit() * 100.0);
            let panel = u < 100.0;
            let noise = (rng.unit() as f32 - 0.5) * 0.1;
            let borrowed = !panel && u < 102.0;
            px.push(Some((u as f32, v as f32)));
            depth.push(if panel { 3.0 } else { 5.0 } + 0.003 * (rng.unit() - 0.5));
            temp.push(Some(if panel || borrowed { panel_c } else { 20.0 } + noise));
            wrong.push(borrowed);
        }
        (px, depth, temp, wrong)
    }

    #[test]
    fn flags_the_wall_points_that_hold_the_panels_temperature() {
        let mut rng = XorShift::new(3);
        let (px, depth, temp, wrong) = scene(&mut rng, 40.0);
        let flags = borrowed(&px, &depth, &temp, &BorrowParams::with(1.0, 0.02, 0.005));
        let caught = (0..px.len()).filter(|&i| wrong[i] && flags[i]).count();
        let n_wrong = wrong.iter().filter(|w| **w).count();
        let false_flags = (0..px.len()).filter(|&i| !wrong[i] && flags[i]).count();
        assert!(n_wrong > 150, "{n_wrong}");
        assert!(caught as f64 >= 0.95 * n_wrong as f64, "{caught} of {n_wrong}");
        assert_eq!(false_flags, 0, "the panel's points and the wall's right ones keep theirs");
    }

    #[test]
    fn without_contrast_nothing_is_flagged() {
        let mut rng = XorShift::new(4);
        let (px, depth, temp, _) = scene(&mut rng, 20.4);
        let flags = borrowed(&px, &depth, &temp, &BorrowParams::with(1.0, 0.02, 0.005));
        assert!(flags.iter().all(|f| !f));
    }

    #[test]
    fn a_point_without_a_nearer_surface_keeps_its_temperature_whatever_it_is() {
        // One plane, random temperatures: no point has a nearer neighbour.
        let mut rng = XorShift::new(5);
        let n = 5000;
        let px: Vec<_> = (0..n).map(|_| Some(((rng.unit() * 50.0) as f32, (rng.unit() * 50.0) as f32))).collect();
        let depth: Vec<f64> = (0..n).map(|_| 4.0 + 0.01 * rng.unit()).collect();
        let temp: Vec<_> = (0..n).map(|_| Some((rng.unit() * 60.0) as f32)).collect();
        assert!(borrowed(&px, &depth, &temp, &BorrowParams::with(1.0, 0.02, 0.005)).iter().all(|f| !f));
    }

    #[test]
    fn the_flags_do_not_depend_on_the_points_order() {
        let mut rng = XorShift::new(6);
        let (px, depth, temp, _) = scene(&mut rng, 40.0);
        let p = BorrowParams::with(1.0, 0.02, 0.005);
        let flags = borrowed(&px, &depth, &temp, &p);
        let order: Vec<usize> = (0..px.len()).rev().collect();
        let px2: Vec<_> = order.iter().map(|&i| px[i]).collect();
        let temp2: Vec<_> = order.iter().map(|&i| temp[i]).collect();
        let depth2: Vec<f64> = order.iter().map(|&i| depth[i]).collect();
        let flags2 = borrowed(&px2, &depth2, &temp2, &p);
        assert!(order.iter().enumerate().all(|(k, &i)| flags2[k] == flags[i]));
        assert!(flags.iter().any(|f| *f));
    }

    #[test]
    fn the_median_of_an_even_count_is_the_middle_pairs_mean() {
        assert_eq!(median(&mut Vec::new()), None);
        assert_eq!(median(&mut [3.0f32]), Some(3.0));
        assert_eq!(median(&mut [4.0f32, 1.0, 3.0, 2.0]), Some(2.5));
        assert_eq!(median(&mut [5.0f32, 1.0, 3.0]), Some(3.0));
    }
}
