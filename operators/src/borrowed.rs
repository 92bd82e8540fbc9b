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

/// A point that takes part: its place in the input, pixel, depth and temperature.
#[derive(Debug, Clone, Copy)]
struct Member {
    i: u32,
    u: f64,
    v: f64,
    d: f64,
    t: f64,
}

/// The members bucketed by square cells of the image (row-major), each cell's members
/// contiguous; a neighbourhood is the five by five cells around a member's own.
struct Grid {
    members: Vec<Member>,
    start: Vec<u32>,
    cols: usize,
    rows: usize,
    /// The least pixel coordinates: cells count from them, so that a cast truncates as floor
    /// would (no call to floor: it is not an instruction on the baseline x86-64 target).
    u0: f64,
    v0: f64,
    per_cell: f64,
}

impl Grid {
    fn new(mut members: Vec<Member>, cell: f64) -> Self {
        let per_cell = 1.0 / cell;
        let (u0, v0) = members.iter().fold((f64::INFINITY, f64::INFINITY), |(u, v), m| (u.min(m.u), v.min(m.v)));
        let (u1, v1) = members.iter().fold((f64::NEG_INFINITY, f64::NEG_INFINITY), |(u, v), m| (u.max(m.u), v.max(m.v)));
        let (cols, rows) = (((u1 - u0) * per_cell) as usize + 1, ((v1 - v0) * per_cell) as usize + 1);
        let key = |m: &Member| ((m.v - v0) * per_cell) as usize * cols + ((m.u - u0) * per_cell) as usize;
        let mut start = vec![0u32; cols * rows + 1];
        for m in &members {
            start[key(m) + 1] += 1;
        }
        for k in 0..cols * rows {
            start[k + 1] += start[k];
        }
        // A stable counting sort: within a cell, the input's order.
        let mut next = start.clone();
        let mut sorted = members.clone();
        for m in members.drain(..) {
            let k = key(&m);
            sorted[next[k] as usize] = m;
            next[k] += 1;
        }
        Grid { members: sorted, start, cols, rows, u0, v0, per_cell }
    }

    /// The cell of `(u, v)`, as column and row (a member's own lies in the grid).
    #[inline]
    fn cell_of(&self, u: f64, v: f64) -> (i64, i64) {
        (((u - self.u0) * self.per_cell) as i64, ((v - self.v0) * self.per_cell) as i64)
    }

    /// Per row of the neighbourhood of `(u, v)`, the range of cells it spans.
    fn rows_around(&self, u: f64, v: f64) -> impl Iterator<Item = (usize, usize)> + '_ {
        let (c, r) = self.cell_of(u, v);
        let (ca, cb) = ((c - 2).max(0) as usize, (c + 2).min(self.cols as i64 - 1) as usize);
        ((r - 2).max(0)..=(r + 2).min(self.rows as i64 - 1)).map(move |rr| (rr as usize * self.cols + ca, rr as usize * self.cols + cb))
    }

    /// The members of the neighbourhood of `(u, v)` (their places in `members`).
    fn around(&self, u: f64, v: f64) -> impl Iterator<Item = usize> + '_ {
        self.rows_around(u, v).flat_map(|(a, b)| self.start[a] as usize..self.start[b + 1] as usize)
    }
}

/// Per cell of a `cols` × `rows` grid, the least depth, least temperature and greatest
/// temperature of `cells` over the five by five cells around it (clipped to the grid): a row
/// pass, then a column pass.
fn neighbourhood(cells: &[(f64, f64, f64)], cols: usize, rows: usize) -> Vec<(f64, f64, f64)> {
    let join = |a: (f64, f64, f64), b: &(f64, f64, f64)| (a.0.min(b.0), a.1.min(b.1), a.2.max(b.2));
    let empty = (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    let window = |k: usize, n: usize| k.saturating_sub(2)..(k + 3).min(n);
    let mut by_row = vec![empty; cols * rows];
    for r in 0..rows {
        let row = &cells[r * cols..(r + 1) * cols];
        for c in 0..cols {
            by_row[r * cols + c] = row[window(c, cols)].iter().fold(empty, join);
        }
    }
    let mut out = vec![empty; cols * rows];
    for r in 0..rows {
        for c in 0..cols {
            out[r * cols + c] = window(r, rows).map(|rr| &by_row[rr * cols + c]).fold(empty, join);
        }
    }
    out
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
    // what lies around it than three by three cells of the whole radius.
    let cell = 0.5 * params.own_px.max(params.occluder_px);
    if n == 0 || !(cell > 0.0) || !cell.is_finite() {
        return flags;
    }
    let members: Vec<Member> = (0..n)
        .filter_map(|i| {
            let ((u, v), t, d) = (pixel[i]?, temperature_c[i]?, depth_m[i]);
            let (u, v) = (u as f64, v as f64);
            (u.is_finite() && v.is_finite() && d.is_finite()).then_some(Member { i: i as u32, u, v, d, t: t as f64 })
        })
        .collect();
    if members.is_empty() {
        return flags;
    }
    let grid = Grid::new(members, cell);
    let m = &grid.members;
    let (occ2, own2) = (params.occluder_px * params.occluder_px, params.own_px * params.own_px);
    let tolerance = |d: f64| params.abs_tolerance_m + params.rel_tolerance * d;
    let e2 = |a: &Member, b: &Member| (a.u - b.u) * (a.u - b.u) + (a.v - b.v) * (a.v - b.v);
    // Per cell, its members' least depth and their temperatures' span: most points lie where
    // no cell around holds a nearer point or another temperature, and are passed over after
    // 25 lookups.
    let cells: Vec<(f64, f64, f64)> = (0..grid.cols * grid.rows)
        .map(|k| {
            m[grid.start[k] as usize..grid.start[k + 1] as usize]
                .iter()
                .fold((f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY), |(d, lo, hi), x| (d.min(x.d), lo.min(x.t), hi.max(x.t)))
        })
        .collect();
    // The same over each cell's neighbourhood (the five by five cells around it, clipped to the
    // grid), so that a member's test of its neighbourhood is one lookup, not 25.
    let around = neighbourhood(&cells, grid.cols, grid.rows);
    let around_of = |x: &Member| {
        let (c, r) = grid.cell_of(x.u, x.v);
        &around[r as usize * grid.cols + c as usize]
    };
    // Which members (in grid order) have a nearer surface's point beside them.
    let beside: Vec<bool> = m
        .iter()
        .map(|x| {
            let below = x.d - tolerance(x.d);
            around_of(x).0 < below && grid.around(x.u, x.v).any(|j| m[j].d < below && e2(x, &m[j]) <= occ2)
        })
        .collect();
    // A flagged point's temperature is more than half the contrast from its own surface's
    // median (|tn − to| > k and |t − tn| < |t − to| give |t − to| > k/2), so some point
    // around it holds such a temperature: the others are not tested.
    let half = 0.5 * params.contrast_k;
    let (mut nearer, mut own) = (Vec::new(), Vec::new());
    for (k, x) in m.iter().enumerate() {
        let (_, lo, hi) = *around_of(x);
        if !beside[k] || !(lo < x.t - half || hi > x.t + half) {
            continue;
        }
        let tol = tolerance(x.d);
        nearer.clear();
        own.clear();
        for j in grid.around(x.u, x.v) {
            let y = &m[j];
            let e = e2(x, y);
            if e <= occ2 && y.d < x.d - tol {
                nearer.push(y.t as f32);
            } else if e <= own2 && j != k && !beside[j] && (y.d - x.d).abs() <= tol {
                own.push(y.t as f32);
            }
        }
        let (Some(tn), Some(to)) = (median(&mut nearer), median(&mut own)) else { continue };
        if (tn - to).abs() > params.contrast_k && (x.t - tn).abs() < (x.t - to).abs() {
            flags[x.i as usize] = true;
        }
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
    fn a_cells_neighbourhood_is_the_five_by_five_cells_around_it() {
        // Grids narrower and wider than the window, empty cells among them: each cell's
        // neighbourhood equals the fold over the 5 × 5 cells around it, clipped to the grid.
        let mut rng = XorShift::new(8);
        for (cols, rows) in [(1, 1), (1, 7), (3, 2), (6, 9), (17, 5)] {
            let cells: Vec<(f64, f64, f64)> = (0..cols * rows)
                .map(|_| {
                    if rng.unit() < 0.3 {
                        (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY)
                    } else {
                        let (a, b) = (rng.unit() * 40.0, rng.unit() * 40.0);
                        (rng.unit() * 10.0, a.min(b), a.max(b))
                    }
                })
                .collect();
            let around = neighbourhood(&cells, cols, rows);
            for r in 0..rows as i64 {
                for c in 0..cols as i64 {
                    let mut want = (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY);
                    for rr in (r - 2).max(0)..=(r + 2).min(rows as i64 - 1) {
                        for cc in (c - 2).max(0)..=(c + 2).min(cols as i64 - 1) {
                            let x = cells[rr as usize * cols + cc as usize];
                            want = (want.0.min(x.0), want.1.min(x.1), want.2.max(x.2));
                        }
                    }
                    assert_eq!(around[r as usize * cols + c as usize], want, "{cols}×{rows} at ({c}, {r})");
                }
            }
        }
    }

    #[test]
    fn the_median_of_an_even_count_is_the_middle_pairs_mean() {
        assert_eq!(median(&mut Vec::new()), None);
        assert_eq!(median(&mut [3.0f32]), Some(3.0));
        assert_eq!(median(&mut [4.0f32, 1.0, 3.0, 2.0]), Some(2.5));
        assert_eq!(median(&mut [5.0f32, 1.0, 3.0]), Some(3.0));
    }
}
