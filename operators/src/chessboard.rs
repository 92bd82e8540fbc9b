//! Chessboard corner detection for intrinsic calibration: saddle points of the smoothed
//! image (negative Hessian determinant), a lattice grown from a seed by predicting each
//! next corner from its neighbours, and OpenCV's `cornerSubPix` refinement (gradients
//! orthogonal to the corner offset, Gaussian-weighted window) on the original image.

/// A grey image, row-major, any value range.
#[derive(Debug, Clone, PartialEq)]
pub struct GrayImage {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Values, row-major.
    pub data: Vec<f32>,
}

impl GrayImage {
    #[inline]
    fn at(&self, x: i64, y: i64) -> f32 {
        let x = x.clamp(0, self.width as i64 - 1) as usize;
        let y = y.clamp(0, self.height as i64 - 1) as usize;
        self.data[y * self.width + x]
    }

    /// Bilinear sample at (x, y) (pixel centres at integers), replicated border.
    pub fn bilinear(&self, x: f64, y: f64) -> f64 {
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let (x0, y0) = (x0 as i64, y0 as i64);
        let p = |dx: i64, dy: i64| self.at(x0 + dx, y0 + dy) as f64;
        (1.0 - fy) * ((1.0 - fx) * p(0, 0) + fx * p(1, 0)) + fy * ((1.0 - fx) * p(0, 1) + fx * p(1, 1))
    }

    fn blur(&self, sigma: f64) -> GrayImage {
        let r = (3.0 * sigma).ceil() as i64;
        let k: Vec<f32> = (-r..=r).map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp() as f32).collect();
        let s: f32 = k.iter().sum();
        let k: Vec<f32> = k.iter().map(|v| v / s).collect();
        let (w, h) = (self.width as i64, self.height as i64);
        let mut tmp = vec![0.0f32; self.data.len()];
        for y in 0..h {
            for x in 0..w {
                tmp[(y * w + x) as usize] = (-r..=r).map(|i| k[(i + r) as usize] * self.at(x + i, y)).sum();
            }
        }
        let t = GrayImage { width: self.width, height: self.height, data: tmp };
        let mut out = vec![0.0f32; self.data.len()];
        for y in 0..h {
            for x in 0..w {
                out[(y * w + x) as usize] = (-r..=r).map(|i| k[(i + r) as usize] * t.at(x, y + i)).sum();
            }
        }
        GrayImage { width: self.width, height: self.height, data: out }
    }
}

/// Saddle points: local maxima (radius `nms`) of −det(Hessian) of the image smoothed by
/// `sigma`, strongest first, at least `rel` of the strongest.
pub fn saddle_points(img: &GrayImage, sigma: f64, nms: i64, rel: f64) -> Vec<(f64, f64, f64)> {
    let b = img.blur(sigma);
    let (w, h) = (img.width as i64, img.height as i64);
    let mut resp = vec![0.0f32; img.data.len()];
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let c = b.at(x, y);
            let ixx = b.at(x + 1, y) - 2.0 * c + b.at(x - 1, y);
            let iyy = b.at(x, y + 1) - 2.0 * c + b.at(x, y - 1);
            let ixy = (b.at(x + 1, y + 1) - b.at(x - 1, y + 1) - b.at(x + 1, y - 1) + b.at(x - 1, y - 1)) / 4.0;
            resp[(y * w + x) as usize] = (ixy * ixy - ixx * iyy).max(0.0);
        }
    }
    let max = resp.iter().cloned().fold(0.0f32, f32::max);
    let mut out = Vec::new();
    for y in nms..h - nms {
        for x in nms..w - nms {
            let v = resp[(y * w + x) as usize];
            if v <= 0.0 || (v as f64) < rel * max as f64 {
                continue;
            }
            let mut is_max = true;
            'n: for dy in -nms..=nms {
                for dx in -nms..=nms {
                    let u = resp[((y + dy) * w + x + dx) as usize];
                    if u > v || (u == v && (dy, dx) < (0, 0)) {
                        is_max = false;
                        break 'n;
                    }
                }
            }
            if is_max {
                out.push((x as f64, y as f64, v as f64));
            }
        }
    }
    out.sort_by(|a, b| b.2.total_cmp(&a.2));
    out
}

/// OpenCV's `cornerSubPix`: each corner moves to where the image gradients in a
/// (2·half+1)² Gaussian-weighted window are orthogonal to the offsets from it; at most
/// `max_iter` steps, stopping when a step is below `eps` pixels; a corner that leaves its
/// window goes back to where it started.
pub fn corner_subpix(img: &GrayImage, corners: &mut [(f64, f64)], half: i64, max_iter: usize, eps: f64) {
    let win = 2 * half + 1;
    let mask: Vec<f64> = (0..win)
        .flat_map(|i| {
            let y = (i - half) as f64 / half as f64;
            (0..win).map(move |j| {
                let x = (j - half) as f64 / half as f64;
                (-y * y).exp() * (-x * x).exp()
            })
        })
        .collect();
    for c in corners.iter_mut() {
        let start = *c;
        let mut cur = *c;
        for _ in 0..max_iter {
            // Patch of (win + 2)² around cur, bilinear.
            let patch: Vec<f64> = (0..win + 2)
                .flat_map(|i| (0..win + 2).map(move |j| (i, j)))
                .map(|(i, j)| img.bilinear(cur.0 + (j - half - 1) as f64, cur.1 + (i - half - 1) as f64))
                .collect();
            let p = |i: i64, j: i64| patch[(i * (win + 2) + j) as usize];
            let (mut a, mut b, mut cc, mut bb1, mut bb2) = (0.0, 0.0, 0.0, 0.0, 0.0);
            for i in 0..win {
                for j in 0..win {
                    let m = mask[(i * win + j) as usize];
                    let gx = p(i + 1, j + 2) - p(i + 1, j);
                    let gy = p(i + 2, j + 1) - p(i, j + 1);
                    let (gxx, gxy, gyy) = (gx * gx * m, gx * gy * m, gy * gy * m);
                    let (px, py) = ((j - half) as f64, (i - half) as f64);
                    a += gxx;
                    b += gxy;
                    cc += gyy;
                    bb1 += gxx * px + gxy * py;
                    bb2 += gxy * px + gyy * py;
                }
            }
            let det = a * cc - b * b;
            if det.abs() < f64::EPSILON {
                break;
            }
            let s = 1.0 / det;
            let next = (cur.0 + cc * s * bb1 - b * s * bb2, cur.1 - b * s * bb1 + a * s * bb2);
            let step = (next.0 - cur.0).hypot(next.1 - cur.1);
            cur = next;
            if step <= eps {
                break;
            }
        }
        if (cur.0 - start.0).abs() > half as f64 || (cur.1 - start.1).abs() > half as f64 {
            cur = start;
        }
        *c = cur;
    }
}

/// A board's corners row by row, None where not found.
pub type Corners = Vec<Option<(f64, f64)>>;

/// A board found in an image.
#[derive(Debug, Clone, PartialEq)]
pub struct FoundBoard {
    /// The `cols`×`rows` corners row by row (rows of `cols`), None where not found.
    pub corners: Corners,
    /// Corners of the grown lattice outside the `cols`×`rows` window: a whole row or column
    /// of them means the printed board is larger than the one asked for (a sub-grid).
    pub beyond: usize,
    /// The grown lattice's extent: corners along the board's rows, and along its columns.
    pub extent: (usize, usize),
}

impl FoundBoard {
    /// Whether the board in the image is larger than the one asked for: at least half a row or
    /// column (of the shorter side) of corners found beyond it.
    pub fn is_sub_grid(&self, cols: usize, rows: usize) -> bool {
        self.beyond * 2 >= cols.min(rows) && (self.extent.0 > cols || self.extent.1 > rows)
    }
}

/// Puts a board's corners in a documented order: row by row (rows of `cols`), turned as
/// OpenCV's `findChessboardCorners` turns them (the row direction, turned clockwise in the
/// image, is the column direction: never a mirror image), and of the orders that leaves (two, or
/// four on a square board), the one whose first corner lies highest in the image (smallest v,
/// then u). OpenCV leaves that last choice to its quad search: on its 13 samples it agrees
/// with this rule on 12.
pub fn canonical_order(corners: &mut Corners, cols: usize, rows: usize) {
    let at = |c: &Corners, r: usize, k: usize| c[r * cols + k];
    let mean_step = |c: &Corners| {
        let (mut du, mut dv, mut nu, mut nv) = ((0.0, 0.0), (0.0, 0.0), 0.0, 0.0);
        for r in 0..rows {
            for k in 0..cols {
                let Some(p) = at(c, r, k) else { continue };
                if let Some(q) = (k + 1 < cols).then(|| at(c, r, k + 1)).flatten() {
                    (du.0, du.1, nu) = (du.0 + q.0 - p.0, du.1 + q.1 - p.1, nu + 1.0);
                }
                if let Some(q) = (r + 1 < rows).then(|| at(c, r + 1, k)).flatten() {
                    (dv.0, dv.1, nv) = (dv.0 + q.0 - p.0, dv.1 + q.1 - p.1, nv + 1.0);
                }
            }
        }
        if nu == 0.0 || nv == 0.0 {
            return None;
        }
        Some(((du.0 / nu, du.1 / nu), (dv.0 / nv, dv.1 / nv)))
    };
    let Some((du, dv)) = mean_step(corners) else { return };
    if du.0 * dv.1 - du.1 * dv.0 < 0.0 {
        for row in corners.chunks_mut(cols) {
            row.reverse();
        }
    }
    let Some((du, dv)) = mean_step(corners) else { return };
    // Where corner (r, k) lies, from every corner found.
    let found: Vec<(usize, usize, (f64, f64))> =
        (0..rows).flat_map(|r| (0..cols).map(move |k| (r, k))).filter_map(|(r, k)| Some((r, k, at(corners, r, k)?))).collect();
    let n = found.len() as f64;
    let origin = found.iter().fold((0.0, 0.0), |o, &(r, k, p)| {
        (o.0 + (p.0 - k as f64 * du.0 - r as f64 * dv.0) / n, o.1 + (p.1 - k as f64 * du.1 - r as f64 * dv.1) / n)
    });
    let place = |r: usize, k: usize| (origin.0 + k as f64 * du.0 + r as f64 * dv.0, origin.1 + k as f64 * du.1 + r as f64 * dv.1);
    // The turns of the index grid (two, four on a square board), as the old (row, column) of
    // the new corner (r, k).
    let last = (rows - 1, cols - 1);
    let turn = |t: usize, r: usize, k: usize| match t {
        0 => (r, k),
        1 => (last.0 - r, last.1 - k),
        2 => (k, last.1 - r),
        _ => (last.0 - k, r),
    };
    let first = |t: usize| {
        let (r, k) = turn(t, 0, 0);
        let p = place(r, k);
        (p.1, p.0)
    };
    let turns = if cols == rows { 4 } else { 2 };
    let best = (0..turns).min_by(|&a, &b| first(a).partial_cmp(&first(b)).unwrap_or(std::cmp::Ordering::Equal)).unwrap_or(0);
    let old = corners.clone();
    for r in 0..rows {
        for k in 0..cols {
            let (r0, k0) = turn(best, r, k);
            corners[r * cols + k] = old[r0 * cols + k0];
        }
    }
}

/// Assembles a `cols`×`rows` lattice from candidate points (x, y, saddle strength): from a
/// seed, each next corner is predicted from its known neighbours and taken if a candidate lies
/// within 30 % of the local spacing. When the lattice grows beyond the board (junctions of
/// the outer squares with the background), the `cols`×`rows` window (either orientation) with
/// the most corners, then the strongest saddles, is the board; it must hold at least
/// `min_corners` (all of them for a plain board; fewer where a coded target's marker hides
/// squares). Of up to 30 seeds (the strongest candidates), the best window wins. Returns the
/// corners row by row (rows of `cols`), None where a corner was not found, in the lattice's own
/// order (see [`canonical_order`]), with what of the lattice lies beyond the window.
pub fn lattice(img: &GrayImage, cands: &[(f64, f64, f64)], cols: usize, rows: usize, min_corners: usize) -> Option<FoundBoard> {
    use std::collections::HashMap;
    let near = |p: (f64, f64), used: &HashMap<usize, (i64, i64)>, tol: f64| {
        cands
            .iter()
            .enumerate()
            .filter(|(k, _)| !used.contains_key(k))
            .map(|(k, q)| (k, (q.0 - p.0).hypot(q.1 - p.1)))
            .filter(|(_, d)| *d < tol)
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(k, _)| k)
    };
    let pts: Vec<(f64, f64)> = cands.iter().map(|c| (c.0, c.1)).collect();
    let mut best: Option<((usize, f64), FoundBoard)> = None;
    for seed in 0..pts.len().min(30) {
        let s = pts[seed];
        // Two lattice directions from the nearest neighbours.
        let mut nb: Vec<(f64, f64)> = pts.iter().filter(|q| **q != s).map(|q| (q.0 - s.0, q.1 - s.1)).collect();
        nb.sort_by(|a, b| a.0.hypot(a.1).total_cmp(&b.0.hypot(b.1)));
        let Some(&a) = nb.first() else { continue };
        let la = a.0.hypot(a.1);
        let Some(&b) = nb.iter().skip(1).take(6).find(|v| {
            let cos = (v.0 * a.0 + v.1 * a.1) / (la * v.0.hypot(v.1));
            cos.abs() < 0.5 && v.0.hypot(v.1) < 1.8 * la
        }) else {
            continue;
        };
        // The seed must be a chessboard corner; its contrast sets the others' bar.
        let seed_score = corner_score(img, s, a, b);
        if seed_score == 0.0 {
            continue;
        }
        let parity = seed_score.signum();
        let bar = 0.3 * seed_score.abs();
        let mut at: HashMap<(i64, i64), usize> = HashMap::from([((0, 0), seed)]);
        let mut used: HashMap<usize, (i64, i64)> = HashMap::from([(seed, (0, 0))]);
        let mut queue = vec![(0i64, 0i64)];
        while let Some((i, j)) = queue.pop() {
            let p = pts[at[&(i, j)]];
            for (di, dj, step) in [(1, 0, a), (-1, 0, (-a.0, -a.1)), (0, 1, b), (0, -1, (-b.0, -b.1))] {
                let key = (i + di, j + dj);
                if at.contains_key(&key) {
                    continue;
                }
                // Step from the neighbour behind, when known (follows perspective).
                let step = at.get(&(i - di, j - dj)).map_or(step, |&q| (p.0 - pts[q].0, p.1 - pts[q].1));
                let pred = (p.0 + step.0, p.1 + step.1);
                // The +i and +j lattice vectors at p, for the corner test.
                let local = |oi: i64, oj: i64, default: (f64, f64)| {
                    at.get(&(i + oi, j + oj))
                        .map(|&q| (pts[q].0 - p.0, pts[q].1 - p.1))
                        .or_else(|| at.get(&(i - oi, j - oj)).map(|&q| (p.0 - pts[q].0, p.1 - pts[q].1)))
                        .unwrap_or(default)
                };
                let u = if di != 0 { (step.0 * di as f64, step.1 * di as f64) } else { local(1, 0, a) };
                let v = if dj != 0 { (step.0 * dj as f64, step.1 * dj as f64) } else { local(0, 1, b) };
                let sign = if (key.0 + key.1).rem_euclid(2) == 0 { parity } else { -parity };
                let is_corner = |k: usize| corner_score(img, pts[k], u, v) * sign > bar;
                if let Some(k) = near(pred, &used, 0.3 * step.0.hypot(step.1)).filter(|&k| is_corner(k)) {
                    at.insert(key, k);
                    used.insert(k, key);
                    queue.push(key);
                }
            }
        }
        if at.len() < min_corners {
            continue;
        }
        let (i0, i1) = (at.keys().map(|k| k.0).min()?, at.keys().map(|k| k.0).max()?);
        let (j0, j1) = (at.keys().map(|k| k.1).min()?, at.keys().map(|k| k.1).max()?);
        for (wi, wj) in [(cols as i64, rows as i64), (rows as i64, cols as i64)] {
            // Windows may reach past the grown lattice by the missing rows/columns.
            for si in (i1 - wi + 1).min(i0)..=i0.max(i1 - wi + 1) {
                for sj in (j1 - wj + 1).min(j0)..=j0.max(j1 - wj + 1) {
                    let keys: Vec<(i64, i64)> = if wi == cols as i64 {
                        (sj..sj + wj).flat_map(|j| (si..si + wi).map(move |i| (i, j))).collect()
                    } else {
                        (si..si + wi).flat_map(|i| (sj..sj + wj).map(move |j| (i, j))).collect()
                    };
                    let found: Vec<Option<usize>> = keys.iter().map(|k| at.get(k).copied()).collect();
                    let count = found.iter().flatten().count();
                    if count < min_corners {
                        continue;
                    }
                    let strength: f64 = found.iter().flatten().map(|&k| cands[k].2).sum();
                    if best.as_ref().is_none_or(|((c, s), _)| (count, strength) > (*c, *s)) {
                        let (ei, ej) = ((i1 - i0 + 1) as usize, (j1 - j0 + 1) as usize);
                        let board = FoundBoard {
                            corners: found.iter().map(|k| k.map(|k| pts[k])).collect(),
                            beyond: at.len() - count,
                            extent: if wi == cols as i64 { (ei, ej) } else { (ej, ei) },
                        };
                        best = Some(((count, strength), board));
                    }
                }
            }
        }
        // A complete board from the strongest seeds is final.
        if best.as_ref().is_some_and(|((c, _), _)| *c == cols * rows) {
            break;
        }
    }
    best.map(|(_, board)| board)
}

/// Finds the `cols`×`rows` inner corners of a chessboard: candidates, lattice, sub-pixel
/// refinement with OpenCV's sample settings (30 iterations, 1e-4 px) and a half-window of
/// `max_half` (OpenCV's sample: 11) — smaller where the squares are smaller, so that no window
/// reaches the neighbouring corners: 0.45 of the distance to the nearest lattice neighbour.
/// The saddle candidates can be several pixels off where the board is steeply inclined, so the
/// window sizes are set again from the refined corners and the corners refined once more.
pub fn find_chessboard(img: &GrayImage, cols: usize, rows: usize, max_half: i64) -> Option<Vec<(f64, f64)>> {
    find_partial_chessboard(img, cols, rows, max_half, cols * rows, false)?.corners.into_iter().collect()
}

/// As [`find_chessboard`], for a board of which some corners may be hidden (a coded target's
/// marker) or lost: at least `min_corners` found, None for the others. `half_outer`: the
/// squares beyond the outer corners are cut to half their size (as on the MRT coded target),
/// so the outer corners' windows are kept to 0.3 of the spacing. Corners in
/// [`canonical_order`].
pub fn find_partial_chessboard(
    img: &GrayImage,
    cols: usize,
    rows: usize,
    max_half: i64,
    min_corners: usize,
    half_outer: bool,
) -> Option<FoundBoard> {
    let cands = saddle_points(img, 1.5, 4, 0.02);
    let top: Vec<(f64, f64, f64)> = cands.iter().take(cols * rows * 4).copied().collect();
    let mut board = lattice(img, &top, cols, rows, min_corners)?;
    for _pass in 0..2 {
        let halves = half_windows(&board.corners, cols, rows, max_half, half_outer);
        for (c, half) in board.corners.iter_mut().zip(halves) {
            if let Some(c) = c {
                corner_subpix(img, std::slice::from_mut(c), half, 30, 1e-4);
            }
        }
    }
    canonical_order(&mut board.corners, cols, rows);
    Some(board)
}

/// How much `p` looks like a chessboard corner with lattice vectors `u` and `v` (to the next
/// corners): the four squares around it, sampled inside each (0.3 of the way to the next
/// corner diagonally: a board's outer squares may be cut to half), must alternate. Returns
/// min(pair) − max(other pair) for the diagonal pairs (+u+v, −u−v) and (+u−v, −u+v), signed
/// positive when the first pair is the brighter; 0 when they do not alternate. A junction of
/// the board's outer squares with its frame, or a point of a coded target's marker, gives 0.
pub fn corner_score(img: &GrayImage, p: (f64, f64), u: (f64, f64), v: (f64, f64)) -> f64 {
    let cell = |su: f64, sv: f64| {
        let c = (p.0 + 0.3 * (su * u.0 + sv * v.0), p.1 + 0.3 * (su * u.1 + sv * v.1));
        let mut acc = 0.0;
        for a in [-0.1, 0.0, 0.1] {
            for b in [-0.1, 0.0, 0.1] {
                acc += img.bilinear(c.0 + a * u.0 + b * v.0, c.1 + a * u.1 + b * v.1);
            }
        }
        acc / 9.0
    };
    let (pp, mm, pm, mp) = (cell(1.0, 1.0), cell(-1.0, -1.0), cell(1.0, -1.0), cell(-1.0, 1.0));
    let first = pp.min(mm) - pm.max(mp);
    let second = pm.min(mp) - pp.max(mm);
    // Each pair must be even compared with the contrast between the pairs: a junction of the
    // board's squares with a frame of a third grey level alternates too, but unevenly.
    let contrast = ((pp + mm) - (pm + mp)).abs() / 2.0;
    if first > 0.0 && first >= 0.6 * contrast {
        first
    } else if second > 0.0 && second >= 0.6 * contrast {
        -second
    } else {
        0.0
    }
}

fn half_windows(corners: &[Option<(f64, f64)>], cols: usize, rows: usize, max_half: i64, half_outer: bool) -> Vec<i64> {
    (0..corners.len())
        .map(|k| {
            let (r, c) = (k / cols, k % cols);
            let Some(p) = corners[k] else { return 2 };
            let mut near = f64::INFINITY;
            for (dr, dc) in [(0i64, 1i64), (0, -1), (1, 0), (-1, 0)] {
                let (r2, c2) = (r as i64 + dr, c as i64 + dc);
                if (0..rows as i64).contains(&r2) && (0..cols as i64).contains(&c2) {
                    if let Some(q) = corners[r2 as usize * cols + c2 as usize] {
                        near = near.min((p.0 - q.0).hypot(p.1 - q.1));
                    }
                }
            }
            // Where the squares beyond the outer corners are cut to half (a coded target's top
            // and bottom rows), their windows stay inside.
            let outer = half_outer && (r == 0 || c == 0 || r + 1 == rows || c + 1 == cols);
            let f = if outer { 0.3 } else { 0.45 };
            if near.is_finite() {
                ((f * near).round() as i64).clamp(2, max_half.max(2))
            } else {
                max_half.max(2)
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A rendered board (anti-aliased by supersampling) under a projective warp.
    fn board(cols: usize, rows: usize) -> (GrayImage, Vec<(f64, f64)>) {
        let (w, h) = (400usize, 300usize);
        // Board coordinates → image: a homography.
        let hm = [[28.0, 4.0, 60.0], [-3.0, 27.0, 50.0], [0.0004, 0.0006, 1.0]];
        let map = |x: f64, y: f64| {
            let d = hm[2][0] * x + hm[2][1] * y + hm[2][2];
            ((hm[0][0] * x + hm[0][1] * y + hm[0][2]) / d, (hm[1][0] * x + hm[1][1] * y + hm[1][2]) / d)
        };
        let inv = {
            let m = nalgebra::Matrix3::new(hm[0][0], hm[0][1], hm[0][2], hm[1][0], hm[1][1], hm[1][2], hm[2][0], hm[2][1], hm[2][2]);
            m.try_inverse().unwrap()
        };
        let mut data = vec![0.0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0.0;
                for sy in 0..4 {
                    for sx in 0..4 {
                        let (u, v) = (x as f64 + (sx as f64 + 0.5) / 4.0 - 0.5, y as f64 + (sy as f64 + 0.5) / 4.0 - 0.5);
                        let p = inv * nalgebra::Vector3::new(u, v, 1.0);
                        let (bx, by) = (p[0] / p[2], p[1] / p[2]);
                        let inside = bx > 0.0 && by > 0.0 && bx < cols as f64 && by < rows as f64;
                        let white = inside && ((bx.floor() as i64 + by.floor() as i64) % 2 == 0);
                        acc += if !inside {
                            0.8
                        } else if white {
                            1.0
                        } else {
                            0.0
                        };
                    }
                }
                data[y * w + x] = (acc / 16.0) as f32 * 200.0 + 20.0;
            }
        }
        let truth =
            (0..rows - 1).flat_map(|j| (0..cols - 1).map(move |i| (i, j))).map(|(i, j)| map(i as f64 + 1.0, j as f64 + 1.0)).collect();
        (GrayImage { width: w, height: h, data }, truth)
    }

    #[test]
    fn finds_a_warped_board_within_a_tenth_of_a_pixel() {
        // 10×7 squares → 9×6 inner corners.
        let (img, truth) = board(10, 7);
        let found = find_chessboard(&img, 9, 6, 11).expect("board found");
        assert_eq!(found.len(), 54);
        for t in &truth {
            let d = found.iter().map(|f| (f.0 - t.0).hypot(f.1 - t.1)).fold(f64::INFINITY, f64::min);
            assert!(d < 0.1, "corner {t:?} off by {d}");
        }
    }

    #[test]
    fn corners_come_in_opencvs_turn_from_the_top() {
        let (img, truth) = board(10, 7);
        let found = find_chessboard(&img, 9, 6, 11).unwrap();
        // The rendered board's corner (1, 1) is the highest of the two ends of its diagonal.
        for (f, t) in found.iter().zip(&truth) {
            assert!((f.0 - t.0).hypot(f.1 - t.1) < 0.1, "{f:?} vs {t:?}");
        }
        // Any mirror image or turn of the order is put back.
        let good: Corners = found.iter().map(|p| Some(*p)).collect();
        let mirrored: Corners = good.chunks(9).flat_map(|r| r.iter().rev().copied()).collect();
        let turned: Corners = good.iter().rev().copied().collect();
        let flipped: Corners = good.chunks(9).rev().flatten().copied().collect();
        for mut c in [mirrored, turned, flipped, good.clone()] {
            canonical_order(&mut c, 9, 6);
            assert_eq!(c, good);
        }
        // A square board: each of its four turns, with a corner missing.
        let sq: Corners =
            (0..25).map(|k| if k == 7 { None } else { Some(((k % 5) as f64 * 10.0 + 3.0, (k / 5) as f64 * 9.0 + 1.0)) }).collect();
        let turn = |c: &Corners| -> Corners { (0..25).map(|k| c[(k % 5) * 5 + 4 - k / 5]).collect() };
        let mut c = sq.clone();
        for _ in 0..4 {
            c = turn(&c);
            let mut d = c.clone();
            canonical_order(&mut d, 5, 5);
            assert_eq!(d, sq);
        }
    }

    #[test]
    fn a_sub_grid_of_a_larger_board_is_told_apart() {
        let (img, _) = board(10, 7);
        let full = find_partial_chessboard(&img, 9, 6, 11, 54, false).unwrap();
        assert_eq!((full.beyond, full.extent, full.is_sub_grid(9, 6)), (0, (9, 6), false));
        for (c, r) in [(8, 6), (9, 5), (7, 4)] {
            let sub = find_partial_chessboard(&img, c, r, 11, c * r, false).unwrap();
            assert_eq!((sub.beyond, sub.extent), (54 - c * r, (9, 6)), "{c}x{r}");
            assert!(sub.is_sub_grid(c, r), "{c}x{r}");
        }
    }

    #[test]
    fn no_board_no_corners() {
        let img =
            GrayImage { width: 200, height: 150, data: (0..200 * 150).map(|i| ((i % 200) as f32 * 0.7).sin() * 5.0 + 100.0).collect() };
        assert!(find_chessboard(&img, 9, 6, 11).is_none());
    }
}
