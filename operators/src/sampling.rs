//! Image sampling at projected pixels (DESIGN §3: nearest pixel is
//! (floor(u + 0.5), floor(v + 0.5))).
//!
//! ```
//! use thermoflow_operators::{camera::Pixel, sampling::nearest_index};
//! assert_eq!(nearest_index(Pixel { u: 0.49, v: -0.5 }, 4, 3), Some(0));
//! assert_eq!(nearest_index(Pixel { u: 0.5, v: 0.5 }, 4, 3), Some(5));
//! ```
use crate::camera::Pixel;

/// Row-major index of the pixel nearest to `px`, `None` outside the image.
#[inline]
pub fn nearest_index(px: Pixel, width: u32, height: u32) -> Option<usize> {
    let c = crate::floor_f64(px.u + 0.5);
    let r = crate::floor_f64(px.v + 0.5);
    if c < 0.0 || r < 0.0 || c >= width as f64 || r >= height as f64 {
        return None;
    }
    Some(r as usize * width as usize + c as usize)
}

/// An interleaved 8-bit RGB image.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width·height·3` bytes, row-major.
    pub data: Vec<u8>,
}

/// A 16-bit single-channel image of raw counts.
#[derive(Debug, Clone, PartialEq)]
pub struct RawImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width·height` counts, row-major.
    pub data: Vec<u16>,
}

/// Bilinear weights of the four pixels around `px` (top-left, top-right, bottom-left,
/// bottom-right) restricted to `mask` (see `visibility::Projected::same_surface`) and
/// renormalised; `None` when no allowed pixel is inside the image.
///
/// ```
/// use thermoflow_operators::{camera::Pixel, sampling::bilinear_taps};
/// let taps = bilinear_taps(Pixel { u: 0.25, v: 0.0 }, 4, 3, 0b1111).unwrap();
/// assert_eq!((taps[0].1, taps[1].1), (0.75, 0.25));
/// // Only the left column holds the point's surface: all weight there.
/// let taps = bilinear_taps(Pixel { u: 0.25, v: 0.0 }, 4, 3, 0b0101).unwrap();
/// assert_eq!(taps.iter().map(|t| t.1).sum::<f64>(), 1.0);
/// assert_eq!(taps[1].1, 0.0);
/// ```
pub fn bilinear_taps(px: Pixel, width: u32, height: u32, mask: u8) -> Option<[(usize, f64); 4]> {
    let (c0, r0) = (crate::floor_f64(px.u), crate::floor_f64(px.v));
    let (fu, fv) = (px.u - c0, px.v - r0);
    let weights = [(1.0 - fu) * (1.0 - fv), fu * (1.0 - fv), (1.0 - fu) * fv, fu * fv];
    let mut taps = [(0usize, 0.0f64); 4];
    let mut total = 0.0;
    for (k, (dc, dr)) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)].into_iter().enumerate() {
        let (c, r) = (c0 + dc, r0 + dr);
        if mask & (1 << k) == 0 || c < 0.0 || r < 0.0 || c >= width as f64 || r >= height as f64 {
            continue;
        }
        taps[k] = (r as usize * width as usize + c as usize, weights[k]);
        total += weights[k];
    }
    if total <= 1e-12 {
        return None;
    }
    taps.iter_mut().for_each(|t| t.1 /= total);
    Some(taps)
}

impl RgbImage {
    /// Bilinear colour over the allowed taps (falls back to the nearest pixel).
    pub fn bilinear(&self, px: Pixel, mask: u8) -> Option<[u8; 3]> {
        let Some(taps) = bilinear_taps(px, self.width, self.height, mask) else { return self.nearest(px) };
        let mut c = [0.0f64; 3];
        for (i, w) in taps {
            for (k, ck) in c.iter_mut().enumerate() {
                *ck += w * self.data[i * 3 + k] as f64;
            }
        }
        Some(c.map(|v| v.round().clamp(0.0, 255.0) as u8))
    }
    /// Nearest-pixel colour.
    #[inline]
    pub fn nearest(&self, px: Pixel) -> Option<[u8; 3]> {
        let i = nearest_index(px, self.width, self.height)? * 3;
        Some([self.data[i], self.data[i + 1], self.data[i + 2]])
    }
}

impl RawImage {
    /// Bilinear raw count over the allowed taps (falls back to the nearest pixel), unrounded.
    pub fn bilinear(&self, px: Pixel, mask: u8) -> Option<f64> {
        let Some(taps) = bilinear_taps(px, self.width, self.height, mask) else { return self.nearest(px).map(f64::from) };
        Some(taps.iter().map(|(i, w)| w * self.data[*i] as f64).sum())
    }

    /// Nearest-pixel raw count.
    #[inline]
    pub fn nearest(&self, px: Pixel) -> Option<u16> {
        nearest_index(px, self.width, self.height).map(|i| self.data[i])
    }

    /// The lowest and highest raw count of the four pixels around `px` (those a bilinear
    /// sample blends, each inside the image): the nearest pixel is one of them, and where
    /// they differ by more than the noise the point's thermal footprint straddles an edge
    /// (its own surface may be the other side's). `None` when none is inside.
    ///
    /// ```
    /// use thermoflow_operators::{camera::Pixel, sampling::RawImage};
    /// let img = RawImage { width: 3, height: 2, data: vec![10, 10, 90, 10, 12, 90] };
    /// assert_eq!(img.block_range(Pixel { u: 0.4, v: 0.5 }), Some((10, 12)));
    /// assert_eq!(img.block_range(Pixel { u: 1.2, v: 0.1 }), Some((10, 90))); // the edge
    /// assert_eq!(img.block_range(Pixel { u: 2.3, v: 1.2 }), Some((90, 90))); // border: one pixel
    /// assert_eq!(img.block_range(Pixel { u: 3.6, v: 0.0 }), None);
    /// ```
    #[inline]
    pub fn block_range(&self, px: Pixel) -> Option<(u16, u16)> {
        let (c0, r0) = (crate::floor_f64(px.u), crate::floor_f64(px.v));
        let (w, h) = (self.width as f64, self.height as f64);
        if c0 >= 0.0 && r0 >= 0.0 && c0 + 1.0 < w && r0 + 1.0 < h {
            // The usual case: all four inside.
            let i = r0 as usize * self.width as usize + c0 as usize;
            let j = i + self.width as usize;
            let (a, b, c, d) = (self.data[i], self.data[i + 1], self.data[j], self.data[j + 1]);
            return Some((a.min(b).min(c.min(d)), a.max(b).max(c.max(d))));
        }
        let mut range: Option<(u16, u16)> = None;
        for (dc, dr) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)] {
            let (c, r) = (c0 + dc, r0 + dr);
            if c < 0.0 || r < 0.0 || c >= w || r >= h {
                continue;
            }
            let v = self.data[r as usize * self.width as usize + c as usize];
            range = Some(range.map_or((v, v), |(lo, hi)| (lo.min(v), hi.max(v))));
        }
        range
    }
}

/// Resamples an interleaved image with `channels` channels through a map of source pixels
/// (bilinear; `None` entries become zero).
pub fn remap<T: Copy + Into<f64> + Default>(
    src: &[T],
    width: u32,
    height: u32,
    channels: usize,
    map: &[Option<Pixel>],
    from: impl Fn(f64) -> T,
) -> Vec<T> {
    let mut out = vec![T::default(); map.len() * channels];
    for (k, m) in map.iter().enumerate() {
        let Some(px) = m else { continue };
        let Some(taps) = bilinear_taps(*px, width, height, 0b1111) else { continue };
        for c in 0..channels {
            let v: f64 = taps.iter().map(|(i, w)| w * src[i * channels + c].into()).sum();
            out[k * channels + c] = from(v);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{rectification_map, BrownConrady, Camera, Intrinsics, LensModel};

    #[test]
    fn rectified_pinhole_is_identity_and_distortion_moves_pixels() {
        let intr = Intrinsics { width: 40, height: 30, fx: 30.0, fy: 30.0, cx: 19.5, cy: 14.5 };
        let img: Vec<u16> = (0..1200).map(|i| i as u16).collect();
        let pin = Camera::new(intr, LensModel::Pinhole).unwrap();
        let out = remap(&img, 40, 30, 1, &rectification_map(&pin), |v| v.round() as u16);
        assert_eq!(out, img);
        let bc = Camera::new(intr, LensModel::BrownConrady(BrownConrady::from_slice(&[-0.3, 0.1, 0.0, 0.0]).unwrap())).unwrap();
        let map = rectification_map(&bc);
        // The centre stays, the corners pull inwards (barrel distortion).
        let centre = map[15 * 40 + 20].unwrap();
        assert!((centre.u - 20.0).abs() < 0.01 && (centre.v - 15.0).abs() < 0.01);
        let corner = map[0].unwrap();
        assert!(corner.u > 0.5 && corner.v > 0.5, "{corner:?}");
    }
}
