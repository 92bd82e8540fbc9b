//! Calibration-target extraction (seed 000 §3.2.2: heated/cooled targets seen by LiDAR and
//! cameras): retro-reflective targets as clusters of high-intensity LiDAR points, hot, cold or
//! bright blobs in images as compact components standing out from their local background,
//! and proposed correspondences by mutual nearest neighbours after projecting the LiDAR
//! targets with the current calibration.
use crate::camera::Pixel;
use crate::clustering::{components, ClusterParams};

/// A target found in the LiDAR points (LiDAR frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LidarTarget {
    /// Centroid of the cluster, metres.
    pub centre: [f64; 3],
    /// Points in the cluster.
    pub points: usize,
    /// Largest distance of a point from the centroid, metres.
    pub radius_m: f64,
}

/// The intensity above which points count as retro-reflective when not given: the median of
/// all intensities plus 10 robust standard deviations (1.4826 × MAD), and at least 1.5 × the
/// median — diffuse surfaces spread little, retro-reflective tape returns many times more.
pub fn auto_intensity_threshold(intensity: &[f32]) -> Option<f64> {
    let mut v: Vec<f64> = intensity.iter().map(|&x| x as f64).filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    let med = median(&mut v);
    let mut dev: Vec<f64> = v.iter().map(|x| (x - med).abs()).collect();
    let mad = median(&mut dev);
    Some((med + 10.0 * 1.4826 * mad).max(1.5 * med))
}

/// Clusters (link radius `radius_m`, at least `min_points`) of the points with intensity at
/// least `min_intensity`, kept when no point is farther than `max_radius_m` from the centroid
/// (a target, not a reflective strip or a window frame). Sorted by cluster size, largest first.
pub fn lidar_targets(
    xyz: &[[f64; 3]],
    intensity: &[f32],
    min_intensity: f64,
    radius_m: f64,
    min_points: usize,
    max_radius_m: f64,
) -> Vec<LidarTarget> {
    let sel: Vec<[f64; 3]> = xyz.iter().zip(intensity).filter(|(_, &i)| i as f64 >= min_intensity).map(|(p, _)| *p).collect();
    let labels = components(&sel, &ClusterParams { radius_m, min_points: min_points.max(1) });
    let n = labels.iter().flatten().map(|&c| c as usize + 1).max().unwrap_or(0);
    let mut members: Vec<Vec<[f64; 3]>> = vec![Vec::new(); n];
    for (p, c) in sel.iter().zip(&labels) {
        if let Some(c) = c {
            members[*c as usize].push(*p);
        }
    }
    let mut out: Vec<LidarTarget> = members
        .iter()
        .filter(|m| !m.is_empty())
        .map(|m| {
            let k = m.len() as f64;
            let c = [0, 1, 2].map(|a| m.iter().map(|p| p[a]).sum::<f64>() / k);
            let r = m.iter().map(|p| ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt()).fold(0.0, f64::max);
            LidarTarget { centre: c, points: m.len(), radius_m: r }
        })
        .filter(|t| t.radius_m <= max_radius_m)
        .collect();
    out.sort_by(|a, b| b.points.cmp(&a.points).then(a.centre[0].total_cmp(&b.centre[0])));
    out
}

/// Which blobs to look for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Polarity {
    /// Above the local background (hot in TIR, bright in RGB).
    Above,
    /// Below it (cold in TIR, dark in RGB).
    Below,
}

/// A blob in an image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blob {
    /// Contrast-weighted centroid (pixel centres at integers, DESIGN §3).
    pub pixel: Pixel,
    /// Pixels.
    pub area: usize,
    /// Mean difference from the local background, image units (signed as the polarity).
    pub contrast: f64,
}

/// Blob detection parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlobParams {
    /// Side of the square window of the local background (box mean), pixels; odd.
    pub background_px: usize,
    /// A pixel belongs to a blob when it differs from its background by more than this many
    /// robust standard deviations of all such differences…
    pub k_sigma: f64,
    /// …and by at least this much, image units.
    pub min_contrast: f64,
    /// Blob area range, pixels.
    pub min_area: usize,
    /// See min_area.
    pub max_area: usize,
    /// Largest ratio of the bounding box's longer side to its shorter (rejects edges).
    pub max_elongation: f64,
}

impl Default for BlobParams {
    fn default() -> Self {
        BlobParams { background_px: 41, k_sigma: 6.0, min_contrast: 0.0, min_area: 4, max_area: 2500, max_elongation: 3.0 }
    }
}

/// Compact blobs standing out from the local background: residual = value − box mean over
/// `background_px`², thresholded, 8-connected components within the area and elongation
/// limits, centroid weighted by the residual. Sorted by |contrast|·area, strongest first.
pub fn find_blobs(values: &[f32], width: usize, height: usize, polarity: Polarity, p: &BlobParams) -> Vec<Blob> {
    if width == 0 || height == 0 || values.len() != width * height {
        return Vec::new();
    }
    // Integral image of the values for the box mean.
    let mut integral = vec![0.0f64; (width + 1) * (height + 1)];
    for y in 0..height {
        let mut row = 0.0;
        for x in 0..width {
            row += values[y * width + x] as f64;
            integral[(y + 1) * (width + 1) + x + 1] = integral[y * (width + 1) + x + 1] + row;
        }
    }
    let r = (p.background_px / 2).max(1);
    let sign = if polarity == Polarity::Above { 1.0 } else { -1.0 };
    let residual: Vec<f64> = (0..height)
        .flat_map(|y| (0..width).map(move |x| (x, y)))
        .map(|(x, y)| {
            let (x0, x1, y0, y1) = (x.saturating_sub(r), (x + r + 1).min(width), y.saturating_sub(r), (y + r + 1).min(height));
            let s = integral[y1 * (width + 1) + x1] - integral[y0 * (width + 1) + x1] - integral[y1 * (width + 1) + x0]
                + integral[y0 * (width + 1) + x0];
            let mean = s / ((x1 - x0) * (y1 - y0)) as f64;
            sign * (values[y * width + x] as f64 - mean)
        })
        .collect();
    let mut abs: Vec<f64> = residual.iter().map(|v| v.abs()).collect();
    let sigma = 1.4826 * median(&mut abs);
    let bar = (p.k_sigma * sigma).max(p.min_contrast).max(f64::MIN_POSITIVE);
    let mut seen = vec![false; values.len()];
    let mut out = Vec::new();
    let mut stack = Vec::new();
    for start in 0..values.len() {
        if seen[start] || residual[start] <= bar {
            continue;
        }
        seen[start] = true;
        stack.push(start);
        let (mut sw, mut su, mut sv, mut n) = (0.0, 0.0, 0.0, 0usize);
        let (mut xmin, mut xmax, mut ymin, mut ymax) = (usize::MAX, 0, usize::MAX, 0);
        while let Some(i) = stack.pop() {
            let (x, y) = (i % width, i / width);
            let w = residual[i];
            sw += w;
            su += w * x as f64;
            sv += w * y as f64;
            n += 1;
            (xmin, xmax, ymin, ymax) = (xmin.min(x), xmax.max(x), ymin.min(y), ymax.max(y));
            for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                    if nx < 0 || ny < 0 || nx >= width as i64 || ny >= height as i64 {
                        continue;
                    }
                    let j = ny as usize * width + nx as usize;
                    if !seen[j] && residual[j] > bar {
                        seen[j] = true;
                        stack.push(j);
                    }
                }
            }
        }
        let (bw, bh) = ((xmax - xmin + 1) as f64, (ymax - ymin + 1) as f64);
        // Touching the border: the centroid would be biased.
        let touches = xmin == 0 || ymin == 0 || xmax + 1 == width || ymax + 1 == height;
        if n >= p.min_area && n <= p.max_area && bw.max(bh) / bw.min(bh) <= p.max_elongation && !touches {
            out.push(Blob { pixel: Pixel { u: su / sw, v: sv / sw }, area: n, contrast: sign * sw / n as f64 });
        }
    }
    out.sort_by(|a, b| (b.contrast.abs() * b.area as f64).total_cmp(&(a.contrast.abs() * a.area as f64)));
    out
}

/// Mutual nearest neighbours between projected LiDAR targets (None: not in the image) and
/// blobs, within `max_px`: (target index, blob index, distance in pixels).
pub fn propose_correspondences(projected: &[Option<Pixel>], blobs: &[Blob], max_px: f64) -> Vec<(usize, usize, f64)> {
    let d = |a: &Pixel, b: &Pixel| (a.u - b.u).hypot(a.v - b.v);
    let nearest_blob = |p: &Pixel| blobs.iter().enumerate().map(|(k, b)| (k, d(p, &b.pixel))).min_by(|a, b| a.1.total_cmp(&b.1));
    let nearest_target =
        |b: &Blob| projected.iter().enumerate().filter_map(|(k, p)| Some((k, d(p.as_ref()?, &b.pixel)))).min_by(|a, b| a.1.total_cmp(&b.1));
    projected
        .iter()
        .enumerate()
        .filter_map(|(t, p)| {
            let (b, dist) = nearest_blob(p.as_ref()?)?;
            (dist <= max_px && nearest_target(&blobs[b]).map(|x| x.0) == Some(t)).then_some((t, b, dist))
        })
        .collect()
}

fn median(v: &mut [f64]) -> f64 {
    let n = v.len();
    if n == 0 {
        return 0.0;
    }
    let (_, m, _) = v.select_nth_unstable_by(n / 2, f64::total_cmp);
    *m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blobs_are_found_at_their_centroids_and_edges_are_not() {
        let (w, h) = (200usize, 120usize);
        let mut img: Vec<f32> = (0..w * h).map(|i| 1000.0 + ((i * 7919) % 13) as f32 - 6.0).collect();
        // A step edge (wall/ceiling): long, not compact.
        for y in 0..h {
            for x in 0..w {
                if y < 30 {
                    img[y * w + x] += 300.0;
                }
            }
        }
        // Hot square 6×6 with its centre at (50.5, 70.5); cold 5×5 at (150, 80).
        for y in 68..74 {
            for x in 48..54 {
                img[y * w + x] += 500.0;
            }
        }
        for y in 78..83 {
            for x in 148..153 {
                img[y * w + x] -= 400.0;
            }
        }
        let hot = find_blobs(&img, w, h, Polarity::Above, &BlobParams::default());
        assert_eq!(hot.len(), 1, "{hot:?}");
        assert!((hot[0].pixel.u - 50.5).abs() < 0.05 && (hot[0].pixel.v - 70.5).abs() < 0.05, "{hot:?}");
        let cold = find_blobs(&img, w, h, Polarity::Below, &BlobParams::default());
        assert_eq!(cold.len(), 1, "{cold:?}");
        assert!((cold[0].pixel.u - 150.0).abs() < 0.05 && (cold[0].pixel.v - 80.0).abs() < 0.05 && cold[0].contrast < 0.0);
    }

    #[test]
    fn lidar_targets_are_compact_bright_clusters() {
        let mut xyz = Vec::new();
        let mut int = Vec::new();
        // A wall of diffuse points, a 20 cm target at (1, 2, 0.5), a 2 m reflective strip.
        for i in 0..100 {
            for j in 0..100 {
                xyz.push([i as f64 * 0.02, 3.0, j as f64 * 0.02]);
                int.push(150.0 + (i % 7) as f32);
            }
        }
        for i in 0..10 {
            for j in 0..10 {
                xyz.push([0.91 + i as f64 * 0.02, 2.0, 0.41 + j as f64 * 0.02]);
                int.push(2000.0);
            }
        }
        for i in 0..100 {
            xyz.push([i as f64 * 0.02, 1.0, 1.5]);
            int.push(2000.0);
        }
        let thr = auto_intensity_threshold(&int).unwrap();
        assert!(thr > 160.0 && thr < 2000.0, "{thr}");
        let t = lidar_targets(&xyz, &int, thr, 0.05, 10, 0.3);
        assert_eq!(t.len(), 1, "{t:?}");
        assert!((t[0].centre[0] - 1.0).abs() < 1e-9 && (t[0].centre[2] - 0.5).abs() < 1e-9 && t[0].points == 100);
    }

    #[test]
    fn correspondences_are_mutual_nearest_within_reach() {
        let px = |u, v| Pixel { u, v };
        let blob = |u, v| Blob { pixel: px(u, v), area: 10, contrast: 1.0 };
        let projected = vec![Some(px(10.0, 10.0)), Some(px(12.0, 10.0)), None, Some(px(100.0, 100.0))];
        let blobs = vec![blob(11.5, 10.0), blob(300.0, 300.0), blob(104.0, 100.0)];
        let c = propose_correspondences(&projected, &blobs, 20.0);
        // Target 1 is nearer blob 0 than target 0 is; target 3 ↔ blob 2; blob 1 too far.
        assert_eq!(c.iter().map(|x| (x.0, x.1)).collect::<Vec<_>>(), vec![(1, 0), (3, 2)]);
    }
}
