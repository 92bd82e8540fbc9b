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
    let c = (px.u + 0.5).floor();
    let r = (px.v + 0.5).floor();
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

impl RgbImage {
    /// Nearest-pixel colour.
    #[inline]
    pub fn nearest(&self, px: Pixel) -> Option<[u8; 3]> {
        let i = nearest_index(px, self.width, self.height)? * 3;
        Some([self.data[i], self.data[i + 1], self.data[i + 2]])
    }
}

impl RawImage {
    /// Nearest-pixel raw count.
    #[inline]
    pub fn nearest(&self, px: Pixel) -> Option<u16> {
        nearest_index(px, self.width, self.height).map(|i| self.data[i])
    }
}
