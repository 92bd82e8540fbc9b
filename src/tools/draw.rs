//! Drawing on the PNG pictures: points, lines and text. Text is set in DejaVu Sans (embedded;
//! its licence is `fonts/LICENSE-DejaVu.txt`) through plotters, so labels carry every letter
//! and Δ, ε, °, ±.
use plotters::prelude::*;
use plotters::style::FontStyle;

/// The font family every picture's text is set in.
pub const FAMILY: &str = "DejaVu Sans";

static FONT: &[u8] = include_bytes!("fonts/DejaVuSans.ttf");

/// Registers the embedded font with plotters (once per process).
pub fn ensure_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        if plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_err() {
            unreachable!("the embedded DejaVu Sans parses");
        }
    });
}

/// Draws `s` with its top-left corner at (x, y), `size_px` pixels high, antialiased over
/// what is there.
pub fn text(img: &mut image::RgbImage, x: i64, y: i64, s: &str, size_px: u32, colour: [u8; 3]) {
    ensure_font();
    let (w, h) = img.dimensions();
    let root = BitMapBackend::with_buffer(img.as_mut(), (w, h)).into_drawing_area();
    let rgb = RGBColor(colour[0], colour[1], colour[2]);
    let style = TextStyle::from((FAMILY, f64::from(size_px)).into_font()).color(&rgb);
    let (x, y) = (x.clamp(i32::MIN as i64, i32::MAX as i64) as i32, y.clamp(i32::MIN as i64, i32::MAX as i64) as i32);
    // Text outside the image is clipped by the backend; nothing else can fail on a buffer.
    let _ = root.draw_text(s, &style, (x, y));
    let _ = root.present();
}

/// Sets one pixel, ignoring positions outside the image.
pub fn put(img: &mut image::RgbImage, x: i64, y: i64, c: [u8; 3]) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, image::Rgb(c));
    }
}

/// Draws a straight line between two points (pixel coordinates).
pub fn line(img: &mut image::RgbImage, (x0, y0): (f64, f64), (x1, y1): (f64, f64), c: [u8; 3]) {
    let n = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as i64).max(1);
    for i in 0..=n {
        let t = i as f64 / n as f64;
        let (x, y) = ((x0 + t * (x1 - x0)).round() as i64, (y0 + t * (y1 - y0)).round() as i64);
        for (dx, dy) in [(0, 0), (1, 0), (0, 1)] {
            put(img, x + dx, y + dy, c);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_puts_glyphs_where_asked() {
        let mut img = image::RgbImage::from_pixel(120, 40, image::Rgb([255, 255, 255]));
        text(&mut img, 10, 10, "ΔT 20 °C", 16, [0, 0, 0]);
        let dark: Vec<(u32, u32)> = img.enumerate_pixels().filter(|(_, _, p)| p.0[0] < 128).map(|(x, y, _)| (x, y)).collect();
        assert!(dark.len() > 40, "{} dark pixels", dark.len());
        assert!(dark.iter().all(|&(x, y)| (8..120).contains(&x) && (8..32).contains(&y)), "glyphs outside their box");
    }
}
