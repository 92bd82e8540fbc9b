//! Image input: 8-bit RGB (`rgb.png`/`rgb.jpg`) and 16-bit grayscale raw counts
//! (`tir.png`/`tir.tiff`), validated against the calibration's image size.
use crate::error::{Error, Result};
use image::{DynamicImage, ImageReader};
use std::path::Path;
use thermoflow_operators::sampling::{RawImage, RgbImage};

fn decode(path: &Path) -> Result<DynamicImage> {
    let reader = ImageReader::open(path).map_err(|e| Error::input(path, e))?;
    let reader = reader.with_guessed_format().map_err(|e| Error::input(path, e))?;
    reader.decode().map_err(|e| Error::input(path, format!("cannot decode image: {e}")))
}

fn check_size(path: &Path, img: &DynamicImage, expect: (u32, u32)) -> Result<()> {
    if (img.width(), img.height()) != expect {
        return Err(Error::input(
            path,
            format!("image is {}×{} but the calibration says {}×{}", img.width(), img.height(), expect.0, expect.1),
        ));
    }
    Ok(())
}

/// Reads an 8-bit RGB (or RGBA, alpha dropped) image of the expected size.
pub fn read_rgb(path: &Path, expect: (u32, u32)) -> Result<RgbImage> {
    let img = decode(path)?;
    check_size(path, &img, expect)?;
    let rgb = match img {
        DynamicImage::ImageRgb8(i) => i,
        DynamicImage::ImageRgba8(_) | DynamicImage::ImageLuma8(_) | DynamicImage::ImageLumaA8(_) => img.to_rgb8(),
        other => return Err(Error::input(path, format!("expected an 8-bit RGB image, found {:?}", other.color()))),
    };
    Ok(RgbImage { width: rgb.width(), height: rgb.height(), data: rgb.into_raw() })
}

/// Reads a 16-bit single-channel image of raw counts of the expected size.
pub fn read_raw16(path: &Path, expect: (u32, u32)) -> Result<RawImage> {
    let img = decode(path)?;
    check_size(path, &img, expect)?;
    match img {
        DynamicImage::ImageLuma16(i) => Ok(RawImage { width: i.width(), height: i.height(), data: i.into_raw() }),
        other => Err(Error::input(
            path,
            format!("expected 16-bit grayscale raw counts, found {:?} (an 8-bit or colour image has no radiometric counts)", other.color()),
        )),
    }
}

/// Extensions of the RGB image, in the order looked for.
pub const RGB_EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];

/// Extensions of the TIR image, in the order looked for.
pub const TIR_EXTENSIONS: [&str; 4] = ["png", "tiff", "tif", "jpg"];
