//! Image input: 8-bit RGB (`rgb.png`/`rgb.jpg`) and 16-bit grayscale raw counts
//! (`tir.png`/`tir.tiff`), validated against the calibration's image size.
use crate::error::{Error, Result};
use image::{DynamicImage, ImageReader};
use std::path::Path;
use thermoflow_operators::sampling::{RawImage, RgbImage};

/// Decodes an image whose header says `expect` (width, height): the size is checked before
/// anything is decoded, so a file whose header lies about it costs no memory.
fn decode(path: &Path, expect: (u32, u32)) -> Result<DynamicImage> {
    let bytes = std::fs::read(path).map_err(|e| Error::input(path, e))?;
    fn reader(bytes: &[u8]) -> std::io::Result<ImageReader<std::io::Cursor<&[u8]>>> {
        ImageReader::new(std::io::Cursor::new(bytes)).with_guessed_format()
    }
    let size = reader(&bytes)
        .map_err(|e| Error::input(path, e))?
        .into_dimensions()
        .map_err(|e| Error::input(path, format!("cannot decode image: {e}")))?;
    if size != expect {
        return Err(Error::input(path, format!("image is {}×{} but the calibration says {}×{}", size.0, size.1, expect.0, expect.1)));
    }
    reader(&bytes).map_err(|e| Error::input(path, e))?.decode().map_err(|e| Error::input(path, format!("cannot decode image: {e}")))
}

/// Reads an 8-bit RGB (or RGBA, alpha dropped) image of the expected size.
pub fn read_rgb(path: &Path, expect: (u32, u32)) -> Result<RgbImage> {
    let img = decode(path, expect)?;
    let rgb = match img {
        DynamicImage::ImageRgb8(i) => i,
        img @ (DynamicImage::ImageRgba8(_) | DynamicImage::ImageLuma8(_) | DynamicImage::ImageLumaA8(_)) => img.to_rgb8(),
        other => return Err(Error::input(path, format!("expected an 8-bit RGB image, found {:?}", other.color()))),
    };
    Ok(RgbImage { width: rgb.width(), height: rgb.height(), data: rgb.into_raw() })
}

/// Reads a 16-bit single-channel image of raw counts of the expected size.
pub fn read_raw16(path: &Path, expect: (u32, u32)) -> Result<RawImage> {
    match decode(path, expect)? {
        DynamicImage::ImageLuma16(i) => Ok(RawImage { width: i.width(), height: i.height(), data: i.into_raw() }),
        other => Err(Error::input(
            path,
            format!("expected 16-bit grayscale raw counts, found {:?} (an 8-bit or colour image has no radiometric counts)", other.color()),
        )),
    }
}

/// Reads a TIR image of the expected size: a 16-bit PNG/TIFF of raw counts, or a FLIR
/// radiometric JPEG (`.jpg`), whose raw image comes with the camera's embedded constants.
pub fn read_tir(path: &Path, expect: (u32, u32)) -> Result<(RawImage, Option<crate::input::flir::FlirConstants>)> {
    if path.extension().is_some_and(|e| e == "jpg") {
        let f = crate::input::flir::read_flir_jpeg(path)?;
        if (f.width, f.height) != expect {
            return Err(Error::input(
                path,
                format!("raw image is {}×{} but the calibration says {}×{}", f.width, f.height, expect.0, expect.1),
            ));
        }
        Ok((RawImage { width: f.width, height: f.height, data: f.raw }, Some(f.constants)))
    } else {
        Ok((read_raw16(path, expect)?, None))
    }
}

/// Extensions of the RGB image, in the order looked for.
pub const RGB_EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];

/// Extensions of the TIR image, in the order looked for.
pub const TIR_EXTENSIONS: [&str; 4] = ["png", "tiff", "tif", "jpg"];
