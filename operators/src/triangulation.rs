//! Triangulating a single-viewpoint scan in its angular domain, the half of the occlusion
//! surface that depends on the points alone.
//!
//! A scanning LiDAR writes its points line by line (rows of a raster, columns of a
//! rotating head, or lines that run back and forth): along a line the points are monotone
//! in one angular coordinate, and the lines follow each other across the other. When a
//! scan has that structure, [`triangulate`] joins neighbouring lines by a zipper walk, in
//! O(n) and with every point a vertex. Otherwise (points in no particular order) it falls
//! back to the general Delaunay triangulation, O(n log n) and about 8× slower on a
//! 120 k-point scan (about 90 ms against 11, projection onto the plane included).
//!
//! ```
//! use thermoflow_operators::triangulation::{triangulate, Method};
//! // A 30 × 20 raster, row by row, in front of the LiDAR.
//! let pts: Vec<[f64; 3]> = (0..20).flat_map(|j| (0..30).map(move |i| [i as f64 * 0.01 - 0.15, j as f64 * 0.01 - 0.1, 1.0])).collect();
//! let t = triangulate(&pts);
//! assert_eq!(t.method(), Method::ScanLines);
//! assert_eq!(t.indices.len() / 3, 2 * 29 * 19); // two triangles per grid cell
//! ```

/// How a triangulation was made.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    /// Neighbouring scan lines joined by a zipper walk (the points came in scan order).
    ScanLines,
    /// The general Delaunay triangulation (no scan-line structure found).
    Delaunay,
}

/// A scan's triangulation: point indices, three per triangle, ordered by their smallest
/// index (see [`order_by_first_vertex`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Triangulation {
    /// Three point indices per triangle.
    pub indices: Vec<usize>,
    /// A scan-line triangulation's lines and the zipper's choices, from which
    /// [`ZipSteps::replay`] makes it again without the points; `None` for Delaunay.
    pub steps: Option<ZipSteps>,
}

impl Triangulation {
    /// How it was made.
    pub fn method(&self) -> Method {
        if self.steps.is_some() {
            Method::ScanLines
        } else {
            Method::Delaunay
        }
    }
}

/// What a scan-line triangulation is made of besides the points: the lines (the axis along
/// them, each line's index range and direction) and, for each step of the zipper where both
/// lines go on, whether it advanced on the first. About one bit per triangle (30 KB for a
/// 120 k-point scan, against 5.8 MB of indices), so a cache can keep it where keeping the
/// indices cost their compression.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ZipSteps {
    axis: u8,
    runs: Vec<(u32, u32, bool)>,
    /// The choices, eight a byte from the lowest bit.
    choices: Vec<u8>,
    count: usize,
}

impl ZipSteps {
    /// The triangulation these steps make of `n` points, as [`triangulate`] made it; `None`
    /// when they do not fit `n` points (a line beyond them, choices left over or missing).
    pub fn replay(self, n: usize) -> Option<Triangulation> {
        let runs: Vec<(usize, usize, bool)> = self.runs.iter().map(|&(s, e, up)| (s as usize, e as usize, up)).collect();
        if runs.len() < 2 || runs.iter().any(|&(s, e, _)| s >= e || e > n) {
            return None;
        }
        let mut choices = (0..self.count).map(|k| self.choices[k / 8] >> (k % 8) & 1 == 1);
        let indices = zip_with(&runs, n, |_, _, _, _, _| choices.next())?;
        let whole = choices.next().is_none();
        whole.then(|| Triangulation { indices: order_by_first_vertex(indices, n), steps: Some(self) })
    }

    /// The steps as bytes: the axis (one byte), the number of lines (u32 LE), per line its
    /// first and end index (u32 LE) and direction (one byte), the number of choices (u64 LE)
    /// and the choices' bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(13 + 9 * self.runs.len() + self.choices.len());
        out.push(self.axis);
        out.extend((self.runs.len() as u32).to_le_bytes());
        for &(s, e, up) in &self.runs {
            out.extend(s.to_le_bytes());
            out.extend(e.to_le_bytes());
            out.push(u8::from(up));
        }
        out.extend((self.count as u64).to_le_bytes());
        out.extend(&self.choices);
        out
    }

    /// Steps from [`ZipSteps::to_bytes`]'s bytes, and the bytes after them; `None` when
    /// they are not such steps.
    pub fn from_bytes(bytes: &[u8]) -> Option<(ZipSteps, &[u8])> {
        let (&axis, mut rest) = bytes.split_first()?;
        let mut take = |n: usize| -> Option<&[u8]> {
            let (head, tail) = (rest.get(..n)?, rest.get(n..)?);
            rest = tail;
            Some(head)
        };
        let lines = u32::from_le_bytes(take(4)?.try_into().ok()?) as usize;
        let mut runs = Vec::with_capacity(lines.min(1 << 20));
        for _ in 0..lines {
            let r = take(9)?;
            let (s, e) = (u32::from_le_bytes(r[..4].try_into().ok()?), u32::from_le_bytes(r[4..8].try_into().ok()?));
            runs.push((
                s,
                e,
                match r[8] {
                    0 => false,
                    1 => true,
                    _ => return None,
                },
            ));
        }
        let count = usize::try_from(u64::from_le_bytes(take(8)?.try_into().ok()?)).ok()?;
        let choices = take(count.div_ceil(8))?.to_vec();
        (axis < 2).then_some((ZipSteps { axis, runs, choices, count }, rest))
    }
}

/// Shortest mean scan line, points, for the scan-line structure to be used: points in random
/// order form monotone runs of about two.
const MIN_MEAN_LINE: f64 = 6.0;

/// Triangulates a single-viewpoint scan (points in the LiDAR frame, the LiDAR at the origin)
/// in its angular domain: gnomonic projection about the mean direction, or azimuth/elevation
/// when the scan spans more than 80° from it; by its scan lines when it has them, else by
/// Delaunay.
pub fn triangulate(points_in_lidar: &[[f64; 3]]) -> Triangulation {
    let plane = angular_plane(points_in_lidar);
    let zip = |lines: Lines| {
        let (indices, choices, count) = match lines.axis {
            0 => zip_lines::<0>(points_in_lidar, &plane, &lines),
            _ => zip_lines::<1>(points_in_lidar, &plane, &lines),
        };
        let runs = lines.runs.iter().map(|&(s, e, up)| (s as u32, e as u32, up)).collect();
        (indices, ZipSteps { axis: lines.axis as u8, runs, choices, count })
    };
    match scan_lines(&plane).filter(|_| plane.len() <= u32::MAX as usize).map(zip) {
        Some((indices, steps)) => Triangulation { indices: order_by_first_vertex(indices, plane.len()), steps: Some(steps) },
        None => {
            let pts: Vec<delaunator::Point> = plane.iter().map(|p| delaunator::Point { x: p[0], y: p[1] }).collect();
            Triangulation { indices: order_by_first_vertex(delaunator::triangulate(&pts).triangles, plane.len()), steps: None }
        }
    }
}

/// The plane a scan's directions are laid on: gnomonic about their mean direction when all
/// lie within 80° of it, else (azimuth, elevation) about it.
struct AngularPlane {
    axes: [[f64; 3]; 3],
    narrow: bool,
}

fn unit(p: &[f64; 3]) -> [f64; 3] {
    let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt().max(1e-12);
    [p[0] / r, p[1] / r, p[2] / r]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

impl AngularPlane {
    /// The plane of these unit directions.
    fn of(directions: &[[f64; 3]]) -> AngularPlane {
        let mut m = [0.0; 3];
        for d in directions {
            (0..3).for_each(|k| m[k] += d[k]);
        }
        let m = unit(&m);
        let helper = if m[0].abs() < 0.9 { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
        let cross = |a: [f64; 3], b: [f64; 3]| [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
        let e1 = unit(&cross(helper, m));
        let e2 = cross(m, e1);
        let narrow = directions.iter().all(|d| dot(*d, m) > 0.17);
        AngularPlane { axes: [e1, e2, m], narrow }
    }

    /// A unit direction's place on the plane.
    fn at(&self, d: [f64; 3]) -> [f64; 2] {
        let [a, b, c] = self.axes.map(|e| dot(d, e));
        if self.narrow {
            [a / c, b / c]
        } else {
            [a.atan2(c), b.clamp(-1.0, 1.0).asin()]
        }
    }
}

/// The points' directions on their [`AngularPlane`].
fn angular_plane(points_in_lidar: &[[f64; 3]]) -> Vec<[f64; 2]> {
    let directions: Vec<[f64; 3]> = points_in_lidar.iter().map(unit).collect();
    let plane = AngularPlane::of(&directions);
    directions.iter().map(|d| plane.at(*d)).collect()
}

/// The scan's lines: runs of consecutive points strictly monotone along one axis of the
/// plane, the runs following each other monotonically across the other axis. `None` when
/// neither axis shows that structure. Returns the axis along the lines and each line's index
/// range with its direction (true: ascending).
struct Lines {
    axis: usize,
    runs: Vec<(usize, usize, bool)>,
}

fn scan_lines(plane: &[[f64; 2]]) -> Option<Lines> {
    let n = plane.len();
    if n < 16 {
        return None;
    }
    // A new line starts where the sequence turns back along the axis, or jumps: a step
    // longer than four times the median step (a raster's return to the next row's start).
    // Squared lengths throughout.
    // `steps[i - 1]`: from point i − 1 to point i.
    let steps: Vec<f64> = (1..n).map(|i| (plane[i][0] - plane[i - 1][0]).powi(2) + (plane[i][1] - plane[i - 1][1]).powi(2)).collect();
    let mut sorted = steps.clone();
    let mid = sorted.len() / 2;
    let jump = 16.0 * *sorted.select_nth_unstable_by(mid, f64::total_cmp).1;
    let step = |i: usize| steps[i - 1];
    let mut best: Option<(f64, Lines)> = None;
    for axis in 0..2 {
        let mut runs = Vec::new();
        let mut s = 0;
        while s < n {
            let mut e = s + 1;
            let mut up = true;
            if e < n && plane[e][axis] != plane[s][axis] && step(e) <= jump {
                up = plane[e][axis] > plane[s][axis];
                while e < n && plane[e][axis] != plane[e - 1][axis] && (plane[e][axis] > plane[e - 1][axis]) == up && step(e) <= jump {
                    e += 1;
                }
            }
            runs.push((s, e, up));
            s = e;
        }
        if (n as f64) < MIN_MEAN_LINE * runs.len() as f64 || runs.len() < 2 {
            continue;
        }
        let across = 1 - axis;
        let mean = |s: usize, e: usize| plane[s..e].iter().map(|p| p[across]).sum::<f64>() / (e - s) as f64;
        // Lines that run back and forth turn where one ends and the next begins, and the
        // turning point can fall to the wrong line: it goes to the line it lies nearer
        // across, judged by the four points of each line nearest it (lines may be tilted).
        const LOCAL: usize = 4;
        for k in 0..runs.len() - 1 {
            let ((s, e, up), (s2, e2, up2)) = (runs[k], runs[k + 1]);
            if e - s <= LOCAL || e2 - s2 <= LOCAL {
                continue;
            }
            let last = plane[e - 1][across];
            let (here, there) = (mean(e - 1 - LOCAL, e - 1), mean(s2, s2 + LOCAL));
            if (last - there).abs() < (last - here).abs() && (plane[s2][axis] > plane[e - 1][axis]) == up2 {
                runs[k].1 -= 1;
                runs[k + 1].0 -= 1;
                continue;
            }
            let first = plane[s2][across];
            let (here, there) = (mean(s2 + 1, s2 + 1 + LOCAL), mean(e - LOCAL, e));
            if (first - there).abs() < (first - here).abs() && (plane[s2][axis] > plane[e - 1][axis]) == up {
                runs[k].1 += 1;
                runs[k + 1].0 += 1;
            }
        }
        // The lines must step across the other axis in one direction: each line's mean there
        // beyond the previous one's.
        let means: Vec<f64> = runs.iter().map(|&(s, e, _)| mean(s, e)).collect();
        let up = means[1] > means[0];
        if !means.windows(2).all(|w| (w[1] > w[0]) == up && w[1] != w[0]) {
            continue;
        }
        // Of two axes with the same lines, the one they run along more closely.
        let along: f64 = runs.iter().map(|&(s, e, _)| (plane[e - 1][axis] - plane[s][axis]).abs()).sum();
        let score = along / runs.len() as f64 / runs.len() as f64;
        if best.as_ref().is_none_or(|(b, _)| score > *b) {
            best = Some((score, Lines { axis, runs }));
        }
    }
    best.map(|(_, l)| l)
}

/// Joins each pair of neighbouring lines by a zipper walk: from the lines' first points to
/// their last, each step adds the triangle whose new edge across the lines is the shorter in
/// space, unless it would turn over on the plane (then the other). On a smooth surface that is
/// the shorter on the plane too (as Delaunay's choice on a regular grid); at a depth
/// discontinuity it keeps the cell's triangle on the near surface whole, where the plane's
/// choice could bridge both triangles to the far one (measured against the synthetic truth:
/// RGB visibility within 10 px of occlusion edges 0.9718 → 0.9735 with cameras 25 cm off).
///
/// `PA` is the axis along the lines (`lines.axis`), a constant so that the orientation test
/// indexes the plane without a bounds check (a fifth of the triangulation's time went to it).
fn zip_lines<const PA: usize>(points: &[[f64; 3]], plane: &[[f64; 2]], lines: &Lines) -> (Vec<usize>, Vec<u8>, usize) {
    debug_assert_eq!(PA, lines.axis);
    let (pa, qa) = (PA, 1 - PA);
    let d2 = |i: usize, j: usize| (0..3).map(|k| (points[i][k] - points[j][k]).powi(2)).sum::<f64>();
    // Orientation of (i, j, k) in (along, across) coordinates.
    let orient = |i: usize, j: usize, k: usize| {
        let (p, q) = (plane[i], [plane[j], plane[k]]);
        (q[0][pa] - p[pa]) * (q[1][qa] - p[qa]) - (q[0][qa] - p[qa]) * (q[1][pa] - p[pa])
    };
    // Per pair of lines: B lies beyond A across the lines, so both kinds of triangle turn the
    // same way.
    let first = |&(s, e, up): &(usize, usize, bool)| if up { s } else { e - 1 };
    let senses: Vec<f64> =
        lines.runs.windows(2).map(|w| if plane[first(&w[1])][qa] > plane[first(&w[0])][qa] { 1.0 } else { -1.0 }).collect();
    let (mut choices, mut count) = (Vec::with_capacity(plane.len() / 4), 0usize);
    let indices = zip_with(&lines.runs, plane.len(), |k, a, b, i, j| {
        let sense = senses[k];
        let prefer_a = d2(a[i + 1], b[j]) <= d2(a[i], b[j + 1]);
        let a_ok = orient(a[i], a[i + 1], b[j]) * sense > 0.0;
        let b_ok = orient(a[i], b[j + 1], b[j]) * sense > 0.0;
        let take_a = match (a_ok, b_ok) {
            (true, false) => true,
            (false, true) => false,
            _ => prefer_a,
        };
        if count % 8 == 0 {
            choices.push(0);
        }
        choices[count / 8] |= u8::from(take_a) << (count % 8);
        count += 1;
        Some(take_a)
    })
    .expect("the geometric choice is always made");
    (indices, choices, count)
}

/// The zipper walk over each pair of neighbouring lines (index ranges with their direction),
/// with `choose(k, a, b, i, j)` deciding whether a step of pair `k` where both lines go on
/// advances on line `a` (at its `i`-th point, `b` at its `j`-th); `None` from it ends the
/// walk with `None`.
fn zip_with(
    runs: &[(usize, usize, bool)],
    n: usize,
    mut choose: impl FnMut(usize, &[usize], &[usize], usize, usize) -> Option<bool>,
) -> Option<Vec<usize>> {
    let line = |&(s, e, up): &(usize, usize, bool)| -> Vec<usize> {
        if up {
            (s..e).collect()
        } else {
            (s..e).rev().collect()
        }
    };
    let mut out = Vec::with_capacity(n * 6);
    let mut prev = line(&runs[0]);
    for (k, run) in runs[1..].iter().enumerate() {
        let next = line(run);
        let (a, b) = (&prev, &next);
        let (mut i, mut j) = (0, 0);
        while i + 1 < a.len() || j + 1 < b.len() {
            let take_a = if i + 1 >= a.len() {
                false
            } else if j + 1 >= b.len() {
                true
            } else {
                choose(k, a, b, i, j)?
            };
            if take_a {
                out.extend([a[i], a[i + 1], b[j]]);
                i += 1;
            } else {
                out.extend([a[i], b[j + 1], b[j]]);
                j += 1;
            }
        }
        prev = next;
    }
    Some(out)
}

/// Triangles (three indices each, below `n`) reordered by their smallest index, ties in their
/// given order, each keeping its winding. A LiDAR's points come in scan order, so neighbouring
/// indices are neighbouring samples: in this order the passes over the mesh (edge tests,
/// normals, rasterisation) read points, pixels and depths nearly in sequence, not at random
/// as in the sweep order Delaunay builds them in. Measured on a 200 k-point synthetic scan:
/// deriving its mesh 25 → 11 ms (with the squared edge test), projecting it into the RGB
/// camera 74 → 66 ms. A counting sort, O(triangles + n).
pub fn order_by_first_vertex(triangles: Vec<usize>, n: usize) -> Vec<usize> {
    let first = |t: &[usize]| t[0].min(t[1]).min(t[2]);
    // Lines that all run the same way are zipped in this order already: kept as they are.
    let tris = || triangles.chunks_exact(3);
    if triangles.len().is_multiple_of(3) && tris().zip(tris().skip(1)).all(|(a, b)| first(a) <= first(b)) {
        return triangles;
    }
    let mut start = vec![0usize; n + 1];
    for t in triangles.chunks_exact(3) {
        start[first(t) + 1] += 1;
    }
    for i in 0..n {
        start[i + 1] += start[i];
    }
    let mut out = vec![0usize; triangles.len() - triangles.len() % 3];
    for t in triangles.chunks_exact(3) {
        let at = &mut start[first(t)];
        out[*at * 3..*at * 3 + 3].copy_from_slice(t);
        *at += 1;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::XorShift;

    /// A jittered raster as the LiDAR writes it: `rows` lines of `cols` points, in the given
    /// order, on a plane 2 m ahead.
    pub(super) fn raster(cols: usize, rows: usize, jitter: f64, by_columns: bool, back_and_forth: bool) -> Vec<[f64; 3]> {
        let mut rng = XorShift::new(7);
        let (outer, inner) = if by_columns { (cols, rows) } else { (rows, cols) };
        let mut pts = Vec::new();
        for o in 0..outer {
            for k in 0..inner {
                let k = if back_and_forth && o % 2 == 1 { inner - 1 - k } else { k };
                let (i, j) = if by_columns { (o, k) } else { (k, o) };
                let a = (i as f64 + 0.5 + jitter * (rng.unit() - 0.5)) * 0.004 - 0.4;
                let b = (j as f64 + 0.5 + jitter * (rng.unit() - 0.5)) * 0.004 - 0.3;
                pts.push([a.tan() * 2.0, b.tan() * 2.0, 2.0]);
            }
        }
        pts
    }

    fn area(plane: &[[f64; 2]], t: &[usize]) -> f64 {
        let [a, b, c] = [plane[t[0]], plane[t[1]], plane[t[2]]];
        ((b[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (b[1] - a[1])) / 2.0
    }

    /// Every point a vertex, at most two triangles in a thousand turned over (where two lines'
    /// jitter crosses, the zipper can only fold), and the triangles tile the scan: a direction
    /// inside its footprint (two spacings in from the border) lies in exactly one, but for
    /// the folds.
    fn assert_tiles(pts: &[[f64; 3]], cols: usize, rows: usize) {
        let t = triangulate(pts);
        assert_eq!(t.method(), Method::ScanLines);
        let plane = angular_plane(pts);
        let mut used = vec![false; pts.len()];
        t.indices.iter().for_each(|&i| used[i] = true);
        assert!(used.iter().all(|u| *u), "every point is a vertex");
        let areas: Vec<f64> = t.indices.chunks(3).map(|tri| area(&plane, tri)).collect();
        let sign = areas.iter().sum::<f64>().signum();
        let flipped = areas.iter().filter(|a| **a * sign <= 0.0).count();
        assert!(flipped * 500 <= areas.len(), "{flipped} of {} triangles turned over", areas.len());
        // Directions on the raster's regular (unjittered) grid, in from its border.
        let basis = AngularPlane::of(&pts.iter().map(unit).collect::<Vec<_>>());
        let mut rng = XorShift::new(11);
        let mut not_once = 0;
        for _ in 0..400 {
            let i = 2.0 + rng.unit() * (cols as f64 - 4.0);
            let j = 2.0 + rng.unit() * (rows as f64 - 4.0);
            let (a, b) = (i * 0.004 - 0.4, j * 0.004 - 0.3);
            let q = basis.at(unit(&[a.tan() * 2.0, b.tan() * 2.0, 2.0]));
            let inside = t
                .indices
                .chunks(3)
                .filter(|tri| {
                    let [p0, p1, p2] = [plane[tri[0]], plane[tri[1]], plane[tri[2]]];
                    let o = |u: [f64; 2], v: [f64; 2]| (v[0] - u[0]) * (q[1] - u[1]) - (v[1] - u[1]) * (q[0] - u[0]);
                    let (s0, s1, s2) = (o(p0, p1), o(p1, p2), o(p2, p0));
                    (s0 > 0.0 && s1 > 0.0 && s2 > 0.0) || (s0 < 0.0 && s1 < 0.0 && s2 < 0.0)
                })
                .count();
            not_once += usize::from(inside != 1);
        }
        assert!(not_once <= 2, "{not_once} of 400 directions lie in no triangle or in more than one");
    }

    #[test]
    fn raster_rows_columns_and_back_and_forth_lines_are_zipped() {
        for (by_columns, back_and_forth) in [(false, false), (true, false), (false, true), (true, true)] {
            assert_tiles(&raster(60, 40, 0.8, by_columns, back_and_forth), 60, 40);
        }
    }

    /// The recorded steps make the same triangulation again without the points, through
    /// their bytes; steps that do not fit the points are refused.
    #[test]
    fn zipper_steps_replay_the_triangulation() {
        for (by_columns, back_and_forth) in [(false, false), (true, false), (false, true), (true, true)] {
            let pts = raster(60, 40, 0.8, by_columns, back_and_forth);
            let t = triangulate(&pts);
            let steps = t.steps.clone().expect("a scan-line triangulation keeps its steps");
            let bytes = steps.to_bytes();
            assert!(bytes.len() < t.indices.len() / 8 + 64 + 9 * 60, "{} bytes", bytes.len());
            let (back, rest) = ZipSteps::from_bytes(&bytes).unwrap();
            assert!(rest.is_empty());
            assert_eq!(back.clone().replay(pts.len()), Some(t.clone()));
            assert_eq!(back.clone().replay(pts.len() - 1), None, "a line beyond the points");
            let mut short = bytes.clone();
            short.pop();
            assert!(ZipSteps::from_bytes(&short).is_none());
            let mut fewer = back.clone();
            fewer.count -= 1;
            assert_eq!(fewer.replay(pts.len()), None, "choices missing");
        }
        // Lines taken the other way round are lines too, and keep their steps.
        let mut pts = raster(60, 40, 0.8, false, false);
        pts.reverse();
        let t = triangulate(&pts);
        assert_eq!(t.steps.clone().expect("scan lines").replay(pts.len()), Some(t));
    }

    #[test]
    fn a_regular_grid_gets_two_triangles_per_cell() {
        let pts = raster(50, 40, 0.0, false, false);
        let t = triangulate(&pts);
        assert_eq!(t.indices.len() / 3, 2 * 49 * 39);
        // Each triangle joins grid neighbours: no edge longer than a cell's diagonal.
        let plane = angular_plane(&pts);
        for tri in t.indices.chunks(3) {
            for k in 0..3 {
                let (p, q) = (plane[tri[k]], plane[tri[(k + 1) % 3]]);
                assert!((p[0] - q[0]).hypot(p[1] - q[1]) < 0.0045 * 2f64.sqrt(), "{tri:?}");
            }
        }
    }

    #[test]
    fn points_in_no_order_fall_back_to_delaunay() {
        let mut pts = raster(60, 40, 0.8, false, false);
        let mut rng = XorShift::new(3);
        for i in (1..pts.len()).rev() {
            pts.swap(i, (rng.unit() * (i + 1) as f64) as usize % (i + 1));
        }
        let t = triangulate(&pts);
        assert_eq!(t.method(), Method::Delaunay);
        assert!(t.indices.len() / 3 > pts.len());
    }

    #[test]
    fn triangles_ordered_by_their_smallest_index_keep_winding_and_ties() {
        let tris = [5, 1, 3, 0, 4, 2, 9, 2, 7, 1, 8, 6, 3, 0, 2, 2, 9, 4];
        let out = order_by_first_vertex(tris.to_vec(), 10);
        // Smallest indices 1, 0, 2, 1, 0, 2 → stable: (0 4 2), (3 0 2), (5 1 3), (1 8 6), (9 2 7), (2 9 4).
        assert_eq!(out, vec![0, 4, 2, 3, 0, 2, 5, 1, 3, 1, 8, 6, 9, 2, 7, 2, 9, 4]);
    }

    #[test]
    fn a_scan_triangulation_is_in_first_vertex_order() {
        let pts: Vec<[f64; 3]> =
            (0..30).flat_map(|i| (0..30).map(move |j| [i as f64 * 0.01 + 0.002 * (j % 3) as f64, j as f64 * 0.01, 1.0])).collect();
        let tri = triangulate(&pts).indices;
        assert!(tri.len() >= 3 * 29 * 29 * 2 - 3 * 60, "{}", tri.len() / 3);
        let firsts: Vec<usize> = tri.chunks(3).map(|t| t[0].min(t[1]).min(t[2])).collect();
        assert!(firsts.windows(2).all(|w| w[0] <= w[1]));
    }
}
