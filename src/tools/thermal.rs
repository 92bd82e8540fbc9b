//! Temperature images written as camera vendors' tools export them: a 32-bit float TIFF
//! (one sample per pixel, °C, NaN where undefined) and a CSV matrix (one row of the image per
//! line, °C with 3 decimals, empty where undefined).
use crate::error::{Error, Result};
use crate::input::flir::TemperatureImage;
use crate::output::sink::write_atomic;
use std::io::Write;
use std::path::Path;

/// Writes the image as a single-channel 32-bit float TIFF, °C.
pub fn write_tiff(path: &Path, img: &TemperatureImage) -> Result<()> {
    let data: Vec<f32> = img.temperature_c.iter().map(|t| t.map_or(f32::NAN, |t| t as f32)).collect();
    let mut buf = std::io::Cursor::new(Vec::new());
    let mut enc = tiff::encoder::TiffEncoder::new(&mut buf).map_err(|e| Error::output(path, e))?;
    enc.write_image::<tiff::encoder::colortype::Gray32Float>(img.width, img.height, &data).map_err(|e| Error::output(path, e))?;
    write_atomic(path, |f| f.write_all(buf.get_ref()).map_err(|e| Error::output(path, e)))
}

/// Writes the image as a CSV matrix, °C.
pub fn write_csv(path: &Path, img: &TemperatureImage) -> Result<()> {
    let mut s = String::with_capacity(img.temperature_c.len() * 8);
    for row in img.temperature_c.chunks(img.width.max(1) as usize) {
        let cells: Vec<String> = row.iter().map(|t| t.map_or_else(String::new, |t| format!("{t:.3}"))).collect();
        s += &cells.join(",");
        s.push('\n');
    }
    write_atomic(path, |f| f.write_all(s.as_bytes()).map_err(|e| Error::output(path, e)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiff_and_csv_hold_the_temperatures() {
        let d = tempfile::tempdir().unwrap();
        let img = TemperatureImage {
            width: 3,
            height: 2,
            temperature_c: vec![Some(20.0), Some(21.25), None, Some(-5.5), Some(100.0), Some(0.001)],
        };
        let tif = d.path().join("t.tiff");
        write_tiff(&tif, &img).unwrap();
        let mut dec = tiff::decoder::Decoder::new(std::io::Cursor::new(std::fs::read(&tif).unwrap())).unwrap();
        assert_eq!(dec.dimensions().unwrap(), (3, 2));
        let tiff::decoder::DecodingResult::F32(v) = dec.read_image().unwrap() else { panic!("not f32") };
        assert_eq!(&v[..2], &[20.0, 21.25]);
        assert!(v[2].is_nan());
        let csv = d.path().join("t.csv");
        write_csv(&csv, &img).unwrap();
        assert_eq!(std::fs::read_to_string(&csv).unwrap(), "20.000,21.250,\n-5.500,100.000,0.001\n");
    }
}
