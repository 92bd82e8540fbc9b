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

use rayon::prelude::*;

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
/// order or the threads.
pub fn borrowed(pixel: &[Option<(f32, f32)>], depth_m: &[f64], temperature_c: &[Option<f32>], params: &BorrowParams) -> Vec<bool> {
    let n = pixel.len().min(depth_m.len()).min(temperature_c.len());
    let mut flags = vec![false; pixel.len()];
    let cell = params.own_px.max(params.occluder_px);
    if n == 0 || !(cell > 0.0) || !cell.is_finite() {
        return flags;
    }
    // The points that take part, bucketed by cells of the larger radius (row-major).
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
    let cell_of = |x: f64| (x / cell).floor() as i64;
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
        for rr in (r - 1).max(0)..=(r + 1).min(rows as i64 - 1) {
            let row = rr as usize * cols;
            let (a, b) = (row + (c - 1).max(0) as usize, row + (c + 1).min(cols as i64 - 1) as usize);
            for &(j, uj, vj) in &sorted[start[a] as usize..start[b + 1] as usize] {
                if (uj - u) * (uj - u) + (vj - v) * (vj - v) <= r2 {
                    visit(j as usize);
                }
            }
        }
    };
    // First, per member (in `sorted` order), the median temperature of the nearer surface's
    // points beside it, if any.
    let nearer: Vec<Option<f64>> = sorted
        .par_iter()
        .map(|&(i, u, v)| {
            let d = depth_m[i as usize];
            let mut temps = Vec::new();
            around(u, v, occ2, &mut |j| {
                if depth_m[j] < d - tolerance(d) {
                    temps.extend(temperature_c[j]);
                }
            });
            median(&mut temps)
        })
        .collect();
    let mut beside = vec![false; n];
    for (&(i, _, _), m) in sorted.iter().zip(&nearer) {
        beside[i as usize] = m.is_some();
    }
    // Then the own surface's median from its points with no nearer surface beside them (those
    // with one may hold it themselves).
    let found: Vec<u32> = sorted
        .par_iter()
        .zip(&nearer)
        .filter_map(|(&(i, u, v), tn)| {
            let tn = (*tn)?;
            let i = i as usize;
            let (t, d) = (temperature_c[i]? as f64, depth_m[i]);
            let mut own = Vec::new();
            around(u, v, own2, &mut |j| {
                if j != i && !beside[j] && (depth_m[j] - d).abs() <= tolerance(d) {
                    own.extend(temperature_c[j]);
                }
            });
            let to = median(&mut own)?;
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
    fn scene(rng: &mut XorShift, panel_c: f32) -> (Vec<Option<(f32, f32)>>, Vec<f64>, Vec<Option<f32>>, Vec<bool>) {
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
