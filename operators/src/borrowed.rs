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

/// A point that takes part: its depth, pixel, temperature and place in the input. The pixel
/// and the temperature stay f32 as given (each test widens them to f64, as exactly as the
/// caller's values allow), so that a member takes 24 bytes.
#[derive(Debug, Clone, Copy)]
struct Member {
    d: f64,
    u: f32,
    v: f32,
    t: f32,
    i: u32,
}

impl Member {
    #[inline]
    fn uv(&self) -> (f64, f64) {
        (self.u as f64, self.v as f64)
    }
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
    /// The points that take part (a pixel, a temperature, all finite), bucketed by a counting
    /// sort straight from the inputs: stable, so within a cell in the input's order.
    fn new(pixel: &[Option<(f32, f32)>], depth_m: &[f64], temperature_c: &[Option<f32>], n: usize, cell: f64) -> Option<Self> {
        let member = |i: usize| -> Option<Member> {
            let ((u, v), t, d) = (pixel[i]?, temperature_c[i]?, depth_m[i]);
            (u.is_finite() && v.is_finite() && d.is_finite()).then_some(Member { d, u, v, t, i: i as u32 })
        };
        let (mut u0, mut v0, mut u1, mut v1, mut count) = (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY, 0usize);
        for m in (0..n).filter_map(member) {
            let (u, v) = m.uv();
            (u0, v0, u1, v1, count) = (u0.min(u), v0.min(v), u1.max(u), v1.max(v), count + 1);
        }
        if count == 0 {
            return None;
        }
        let per_cell = 1.0 / cell;
        let (cols, rows) = (((u1 - u0) * per_cell) as usize + 1, ((v1 - v0) * per_cell) as usize + 1);
        let key = |m: &Member| {
            let (u, v) = m.uv();
            ((v - v0) * per_cell) as usize * cols + ((u - u0) * per_cell) as usize
        };
        // Each member's cell, computed once (u32::MAX: not a member).
        let mut start = vec![0u32; cols * rows + 1];
        let keys: Vec<u32> = (0..n)
            .map(|i| match member(i) {
                Some(m) => {
                    let k = key(&m);
                    start[k + 1] += 1;
                    k as u32
                }
                None => u32::MAX,
            })
            .collect();
        for k in 0..cols * rows {
            start[k + 1] += start[k];
        }
        let mut next = start.clone();
        let mut members = vec![Member { d: 0.0, u: 0.0, v: 0.0, t: 0.0, i: 0 }; count];
        for (i, &k) in keys.iter().enumerate().filter(|(_, k)| **k != u32::MAX) {
            let k = k as usize;
            members[next[k] as usize] = member(i).expect("a point with a cell takes part");
            next[k] += 1;
        }
        Some(Grid { members, start, cols, rows, u0, v0, per_cell })
    }

    /// The cell of `(u, v)`, as column and row (a member's own lies in the grid).
    #[inline]
    fn cell_of(&self, (u, v): (f64, f64)) -> (i64, i64) {
        (((u - self.u0) * self.per_cell) as i64, ((v - self.v0) * self.per_cell) as i64)
    }

    /// The cells that may hold a point within `radius` pixels of `(u, v)` (at most the five
    /// by five around its own when the radius is at most two cells), as a range of columns
    /// and one of rows, clipped to the grid.
    #[inline]
    fn reach(&self, (u, v): (f64, f64), radius: f64) -> (std::ops::RangeInclusive<usize>, std::ops::RangeInclusive<usize>) {
        // A negative coordinate truncates towards zero, to the first cell, as clipping would.
        let cell = |x: f64, x0: f64| ((x - x0) * self.per_cell).max(0.0) as usize;
        let (ca, cb) = (cell(u - radius, self.u0), cell(u + radius, self.u0).min(self.cols - 1));
        let (ra, rb) = (cell(v - radius, self.v0), cell(v + radius, self.v0).min(self.rows - 1));
        (ca..=cb, ra..=rb)
    }

    /// The members of cell `k`.
    #[inline]
    fn in_cell(&self, k: usize) -> &[Member] {
        &self.members[self.start[k] as usize..self.start[k + 1] as usize]
    }

    /// The members (their places in `members`) of the cells that may hold a point within
    /// `radius` of `(u, v)`.
    fn around(&self, uv: (f64, f64), radius: f64) -> impl Iterator<Item = usize> + '_ {
        let (cs, rs) = self.reach(uv, radius);
        rs.flat_map(move |r| self.start[r * self.cols + cs.start()] as usize..self.start[r * self.cols + cs.end() + 1] as usize)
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
    let Some(grid) = Grid::new(pixel, depth_m, temperature_c, n, cell) else { return flags };
    let m = &grid.members;
    let (occ2, own2) = (params.occluder_px * params.occluder_px, params.own_px * params.own_px);
    let tolerance = |d: f64| params.abs_tolerance_m + params.rel_tolerance * d;
    let e2 = |a: &Member, b: &Member| {
        let ((au, av), (bu, bv)) = (a.uv(), b.uv());
        (au - bu) * (au - bu) + (av - bv) * (av - bv)
    };
    // Per cell, its members' least depth and their temperatures' span: most points lie where
    // no cell around holds a nearer point or another temperature, and are passed over after
    // one lookup of their cell's neighbourhood (below).
    let cells: Vec<(f64, f64, f64)> = (0..grid.cols * grid.rows)
        .map(|k| {
            grid.in_cell(k).iter().fold((f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY), |(d, lo, hi), x| {
                let t = x.t as f64;
                (d.min(x.d), lo.min(t), hi.max(t))
            })
        })
        .collect();
    // The same over each cell's neighbourhood (the five by five cells around it, clipped to the
    // grid), so that a member's test of its neighbourhood is one lookup, not 25.
    let around = neighbourhood(&cells, grid.cols, grid.rows);
    let around_of = |x: &Member| {
        let (c, r) = grid.cell_of(x.uv());
        &around[r as usize * grid.cols + c as usize]
    };
    // Which members (in grid order) have a nearer surface's point beside them: only the cells
    // within the radius whose least depth is nearer are searched.
    // The cells' least depths apart (8 bytes a cell, not 24): the search reads only them.
    let least: Vec<f64> = cells.iter().map(|c| c.0).collect();
    let beside: Vec<bool> = m
        .iter()
        .map(|x| {
            let below = x.d - tolerance(x.d);
            if around_of(x).0 >= below {
                return false;
            }
            let (cs, rs) = grid.reach(x.uv(), params.occluder_px);
            for r in rs {
                let row = r * grid.cols;
                // Indexed: the cell's number is needed beside its least depth (a zip of the two
                // was 8 % slower in the kernel bench).
                #[allow(clippy::needless_range_loop)]
                for k in row + cs.start()..=row + cs.end() {
                    if least[k] < below && grid.in_cell(k).iter().any(|y| y.d < below && e2(x, y) <= occ2) {
                        return true;
                    }
                }
            }
            false
        })
        .collect();
    // A flagged point's temperature is more than half the contrast from its own surface's
    // median (|tn − to| > k and |t − tn| < |t − to| give |t − to| > k/2), so some point
    // around it holds such a temperature: the others are not tested.
    let half = 0.5 * params.contrast_k;
    let (mut nearer, mut own) = (Vec::new(), Vec::new());
    for (k, x) in m.iter().enumerate() {
        let (_, lo, hi) = *around_of(x);
        let t = x.t as f64;
        if !beside[k] || !(lo < t - half || hi > t + half) {
            continue;
        }
        let tol = tolerance(x.d);
        nearer.clear();
        own.clear();
        for j in grid.around(x.uv(), params.own_px.max(params.occluder_px)) {
            let y = &m[j];
            let e = e2(x, y);
            if e <= occ2 && y.d < x.d - tol {
                nearer.push(y.t);
            } else if e <= own2 && j != k && !beside[j] && (y.d - x.d).abs() <= tol {
                own.push(y.t);
            }
        }
        let (Some(tn), Some(to)) = (median(&mut nearer), median(&mut own)) else { continue };
        if (tn - to).abs() > params.contrast_k && (t - tn).abs() < (t - to).abs() {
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

    /// The definition written out over all pairs of points, without the grid, the cells'
    /// bounds or the half-contrast shortcut.
    fn borrowed_by_brute_force(
        pixel: &[Option<(f32, f32)>],
        depth_m: &[f64],
        temperature_c: &[Option<f32>],
        p: &BorrowParams,
    ) -> Vec<bool> {
        let n = pixel.len();
        let takes_part = |i: usize| {
            pixel[i]
                .zip(temperature_c[i])
                .filter(|((u, v), _)| u.is_finite() && v.is_finite() && depth_m[i].is_finite())
                .map(|((u, v), t)| (u as f64, v as f64, t))
        };
        let tol = |d: f64| p.abs_tolerance_m + p.rel_tolerance * d;
        let e2 = |a: (f64, f64, f32), b: (f64, f64, f32)| (a.0 - b.0) * (a.0 - b.0) + (a.1 - b.1) * (a.1 - b.1);
        let nearer_of = |i: usize| -> Vec<f32> {
            let Some(x) = takes_part(i) else { return Vec::new() };
            (0..n)
                .filter_map(|j| takes_part(j).map(|y| (j, y)))
                .filter(|&(j, y)| e2(x, y) <= p.occluder_px * p.occluder_px && depth_m[j] < depth_m[i] - tol(depth_m[i]))
                .map(|(_, y)| y.2)
                .collect()
        };
        let beside: Vec<bool> = (0..n).map(|i| !nearer_of(i).is_empty()).collect();
        (0..n)
            .map(|i| {
                let Some(x) = takes_part(i) else { return false };
                let mut own: Vec<f32> = (0..n)
                    .filter_map(|j| takes_part(j).map(|y| (j, y)))
                    .filter(|&(j, y)| {
                        j != i && e2(x, y) <= p.own_px * p.own_px && !beside[j] && (depth_m[j] - depth_m[i]).abs() <= tol(depth_m[i])
                    })
                    .map(|(_, y)| y.2)
                    .collect();
                let (Some(tn), Some(to)) = (median(&mut nearer_of(i)), median(&mut own)) else { return false };
                let t = x.2 as f64;
                (tn - to).abs() > p.contrast_k && (t - tn).abs() < (t - to).abs()
            })
            .collect()
    }

    #[test]
    fn the_flags_are_the_definitions_over_all_pairs() {
        // Three surfaces at random depths in layers, with random temperatures per surface and
        // pixels clustered so that neighbourhoods hold several; some points without a pixel,
        // a temperature or a finite depth.
        let mut rng = XorShift::new(11);
        let mut total = 0;
        for round in 0..6 {
            let n = 2500;
            let (mut px, mut depth, mut temp) = (Vec::new(), Vec::new(), Vec::new());
            let plates: Vec<(f64, f64, f64, f32)> =
                (0..6).map(|_| (rng.unit() * 60.0, rng.unit() * 40.0, 1.0 + rng.unit() * 6.0, (15.0 + rng.unit() * 30.0) as f32)).collect();
            for _ in 0..n {
                let (u, v) = (rng.unit() * 60.0 - 2.0, rng.unit() * 40.0 - 2.0);
                // The nearest plate whose disc of radius 12 px holds the pixel, else the wall.
                let hit = plates.iter().filter(|q| (q.0 - u).hypot(q.1 - v) < 12.0).min_by(|a, b| a.2.total_cmp(&b.2));
                let (d, t) = match hit {
                    Some(q) => (q.2 + 0.01 * rng.unit(), q.3),
                    None => (8.0 + 0.05 * u, 20.0),
                };
                // A band of wrongly called visible points beside each plate borrows its value.
                let borrowed_from = plates.iter().find(|q| {
                    let r = (q.0 - u).hypot(q.1 - v);
                    (12.0..13.5).contains(&r) && q.2 < d
                });
                let t = borrowed_from.map_or(t, |q| q.3) + (rng.unit() as f32 - 0.5) * 0.2;
                let k = rng.unit();
                px.push(if k < 0.02 {
                    None
                } else if k < 0.03 {
                    Some((f32::NAN, v as f32))
                } else {
                    Some((u as f32, v as f32))
                });
                depth.push(if (0.03..0.04).contains(&k) { f64::NAN } else { d });
                temp.push(if (0.04..0.06).contains(&k) { None } else { Some(t) });
            }
            let p = BorrowParams { contrast_k: 1.0 + round as f64 * 0.5, ..BorrowParams::with(1.0, 0.02, 0.005) };
            let want = borrowed_by_brute_force(&px, &depth, &temp, &p);
            assert_eq!(borrowed(&px, &depth, &temp, &p), want, "round {round}");
            total += want.iter().filter(|f| **f).count();
        }
        assert!(total > 50, "the scenes hold borrowed temperatures: {total}");
    }

    #[test]
    fn the_median_of_an_even_count_is_the_middle_pairs_mean() {
        assert_eq!(median(&mut Vec::new()), None);
        assert_eq!(median(&mut [3.0f32]), Some(3.0));
        assert_eq!(median(&mut [4.0f32, 1.0, 3.0, 2.0]), Some(2.5));
        assert_eq!(median(&mut [5.0f32, 1.0, 3.0]), Some(3.0));
    }
}
