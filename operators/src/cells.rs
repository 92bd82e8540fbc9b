//! Points bucketed in cubic cells for neighbour queries that return what a k-d tree's
//! would, bit for bit: the radius and nearest-n queries of the element weights, whose radius
//! is about the cells' side (a few cells to read instead of a tree's descent).

/// Points bucketed in cubic cells for radius queries: sorted by cell (x, y, then z), with
/// each (x, y) column's run of cells found by a map and the z cells by a binary search; the
/// positions copied in that order, so that a query reads them in runs.
pub(crate) struct CellIndex {
    side: f64,
    /// Per point in cell order: its z cell, position and index.
    z: Vec<i64>,
    at: Vec<[f64; 3]>,
    index: Vec<u32>,
    /// (x, y) cell → that column's run.
    columns: foldhash::HashMap<[i64; 2], (u32, u32)>,
}

impl CellIndex {
    /// Cells along an axis a query may span (its radius in cells, at most).
    pub(crate) const MAX_SPAN: i64 = 16;

    pub(crate) fn new(points: &[[f64; 3]], side: f64) -> CellIndex {
        let cell = |p: &[f64; 3]| p.map(|c| crate::floor_i64(c / side));
        let mut order: Vec<([i64; 3], u32)> = points.iter().enumerate().map(|(i, p)| (cell(p), i as u32)).collect();
        order.sort_unstable();
        let mut columns = foldhash::HashMap::default();
        let mut start = 0;
        for end in 1..=order.len() {
            if end == order.len() || order[end].0[..2] != order[start].0[..2] {
                columns.insert([order[start].0[0], order[start].0[1]], (start as u32, end as u32));
                start = end;
            }
        }
        CellIndex {
            side,
            z: order.iter().map(|(c, _)| c[2]).collect(),
            at: order.iter().map(|(_, i)| points[*i as usize]).collect(),
            index: order.iter().map(|(_, i)| *i).collect(),
            columns,
        }
    }

    /// Calls `f(squared distance, index)` for the points of the cells `lo..=hi` (per axis),
    /// the distance summed over the axes in order as kiddo's `SquaredEuclidean` sums it (so
    /// the same bits as a k-d tree's).
    fn visit(&self, q: [f64; 3], lo: [i64; 3], hi: [i64; 3], mut f: impl FnMut(f64, u32)) {
        for x in lo[0]..=hi[0] {
            for y in lo[1]..=hi[1] {
                let Some(&(a, b)) = self.columns.get(&[x, y]) else { continue };
                let (a, b) = (a as usize, b as usize);
                let z = &self.z[a..b];
                let (from, to) = (a + z.partition_point(|c| *c < lo[2]), a + z.partition_point(|c| *c <= hi[2]));
                for (p, &i) in self.at[from..to].iter().zip(&self.index[from..to]) {
                    let mut d = 0.0;
                    for a in 0..3 {
                        let e = p[a] - q[a];
                        d += e * e;
                    }
                    f(d, i);
                }
            }
        }
    }

    /// Appends to `out` (squared distance, index) the points of the cells `lo..=hi` (per axis)
    /// within squared distance `r2` of `q`.
    fn gather(&self, q: [f64; 3], lo: [i64; 3], hi: [i64; 3], r2: f64, out: &mut Vec<(f64, u32)>) {
        self.visit(q, lo, hi, |d, i| {
            if d <= r2 {
                out.push((d, i));
            }
        });
    }

    /// The `n` points nearest `q` into `out` (cleared), as (squared distance, index) ordered
    /// by distance, then index; false where they lie farther than [`Self::MAX_SPAN`] cells
    /// (or there are fewer than `n`).
    pub(crate) fn nearest(&self, q: [f64; 3], n: usize, out: &mut Vec<(f64, u32)>) -> bool {
        if self.index.len() < n || n == 0 {
            return false;
        }
        let c = q.map(|x| crate::floor_i64(x / self.side));
        let by = |a: &(f64, u32), b: &(f64, u32)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
        // Shells of cells around q's own: after shell s, every point not gathered lies in a
        // cell more than s away along some axis, so farther than s sides (less a margin for
        // the cells' rounding). Shell 1 holds too few where this is asked (fewer than n
        // within 1.5 footprints, about one side): the search starts at 2.
        for shell in 2..=Self::MAX_SPAN {
            out.clear();
            self.gather(q, c.map(|x| x - shell), c.map(|x| x + shell), f64::INFINITY, out);
            if out.len() < n {
                continue;
            }
            out.select_nth_unstable_by(n - 1, by);
            let bound = shell as f64 * self.side * (1.0 - 1e-9);
            if out[n - 1].0 < bound * bound {
                out.truncate(n);
                out.sort_unstable_by(by);
                return true;
            }
        }
        false
    }

    /// Appends to `out` (squared distance, index) of every point within squared distance
    /// `r2` of `q`, inclusive. False, with nothing appended, where the query's box spans more
    /// than [`Self::MAX_SPAN`] cells along an axis (or `r2` is not finite): the caller asks
    /// the tree.
    pub(crate) fn within(&self, q: [f64; 3], r2: f64, out: &mut Vec<(f64, u32)>) -> bool {
        let r = r2.sqrt();
        if !r.is_finite() || r / self.side > Self::MAX_SPAN as f64 {
            return false;
        }
        // The cells of the query's box: a point within r lies within r·(1 + 1e-9) + 1 nm of q
        // along each axis whatever the rounding, and floor of a quotient is monotonic.
        let r = r * (1.0 + 1e-9) + 1e-9;
        let lo = q.map(|c| crate::floor_i64((c - r) / self.side));
        let hi = q.map(|c| crate::floor_i64((c + r) / self.side));
        self.gather(q, lo, hi, r2, out);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The cells' radius and nearest queries give the brute force's points and distance bits:
    /// points on cell borders (multiples of the side), repeated points, queries of every
    /// radius up to beyond the span the cells answer.
    #[test]
    fn cell_queries_are_the_brute_forces() {
        let mut rng = crate::rng::XorShift::new(0x51ed_270b_2733_0d17);
        let mut next = || rng.unit();
        let side = 0.05;
        let mut points: Vec<[f64; 3]> = (0..3000)
            .map(|i| match i % 3 {
                0 => [next() * 0.6, next() * 0.4, next() * 0.2],
                1 => [(next() * 12.0).floor() * side, next() * 0.4, (next() * 4.0).floor() * side],
                _ => [next() * 0.6, 0.25, next() * 0.2 - 0.1],
            })
            .collect();
        points.extend_from_within(..200);
        let cells = CellIndex::new(&points, side);
        let brute = |q: [f64; 3]| -> Vec<(f64, u32)> {
            let mut all: Vec<(f64, u32)> = points
                .iter()
                .enumerate()
                .map(|(i, p)| {
                    let mut d = 0.0;
                    for a in 0..3 {
                        d += (p[a] - q[a]) * (p[a] - q[a]);
                    }
                    (d, i as u32)
                })
                .collect();
            all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            all
        };
        let mut out = Vec::new();
        for t in 0..300 {
            let q = if t % 4 == 0 { points[t * 7] } else { [next() * 0.7 - 0.05, next() * 0.5 - 0.05, next() * 0.3 - 0.15] };
            let all = brute(q);
            let r = [0.0, 0.01, 0.05, 0.12, 0.5, 1.0][t % 6];
            out.clear();
            if cells.within(q, r * r, &mut out) {
                out.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                let expected: Vec<(f64, u32)> = all.iter().copied().filter(|(d, _)| *d <= r * r).collect();
                assert_eq!(out, expected, "within {r} of {q:?}");
            } else {
                assert!(r / side > CellIndex::MAX_SPAN as f64);
            }
            let n = [1, 11, 40][t % 3];
            if cells.nearest(q, n, &mut out) {
                assert_eq!(out, all[..n], "{n} nearest {q:?}");
            }
        }
        // Far from every point: beyond the cells' span.
        assert!(!cells.nearest([50.0, 0.0, 0.0], 11, &mut out));
    }
}
