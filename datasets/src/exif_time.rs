//! Capture times written into synthetic images as cameras write them: an EXIF block with
//! `DateTimeOriginal` and `SubSecTimeOriginal`, in a JPEG's APP1 segment or a PNG's `eXIf`
//! chunk.

use std::io;

/// The EXIF block (a little-endian TIFF) holding `seconds` since 1970-01-01 as
/// `DateTimeOriginal` (to the second) and `SubSecTimeOriginal` (hundredths).
pub fn exif_block(seconds: f64) -> io::Result<Vec<u8>> {
    let centis = (seconds * 100.0).round() as i64;
    let (secs, frac) = (centis.div_euclid(100), centis.rem_euclid(100));
    let (days, rest) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    let (y, m, d) = civil_from_days(days);
    let text = format!("{y:04}:{m:02}:{d:02} {:02}:{:02}:{:02}", rest / 3600, rest / 60 % 60, rest % 60);
    let fields = [
        exif::Field { tag: exif::Tag::DateTimeOriginal, ifd_num: exif::In::PRIMARY, value: exif::Value::Ascii(vec![text.into_bytes()]) },
        exif::Field {
            tag: exif::Tag::SubSecTimeOriginal,
            ifd_num: exif::In::PRIMARY,
            value: exif::Value::Ascii(vec![format!("{frac:02}").into_bytes()]),
        },
    ];
    let mut w = exif::experimental::Writer::new();
    for f in &fields {
        w.push_field(f);
    }
    let mut out = io::Cursor::new(Vec::new());
    w.write(&mut out, true).map_err(io::Error::other)?;
    Ok(out.into_inner())
}

/// Civil date of a day count from 1970-01-01 (proleptic Gregorian).
fn civil_from_days(z: i64) -> (i64, i64, i64) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    (yoe + era * 400 + i64::from(m <= 2), m, d)
}

/// A JPEG with `exif` in an APP1 segment right after its start-of-image marker.
pub fn jpeg_with_exif(jpeg: &[u8], exif: &[u8]) -> io::Result<Vec<u8>> {
    if jpeg.len() < 2 || jpeg[..2] != [0xFF, 0xD8] {
        return Err(io::Error::other("not a JPEG"));
    }
    let len = u16::try_from(2 + 6 + exif.len()).map_err(|_| io::Error::other("EXIF block too long"))?;
    let mut out = Vec::with_capacity(jpeg.len() + exif.len() + 10);
    out.extend_from_slice(&jpeg[..2]);
    out.extend_from_slice(&[0xFF, 0xE1]);
    out.extend_from_slice(&len.to_be_bytes());
    out.extend_from_slice(b"Exif\0\0");
    out.extend_from_slice(exif);
    out.extend_from_slice(&jpeg[2..]);
    Ok(out)
}

/// A 16-bit grey PNG of `pixels` (row-major, `width` × `height`), taken at `seconds` (an
/// EXIF block in it) when given.
pub fn png16(width: u32, height: u32, pixels: &[u16], seconds: Option<f64>) -> io::Result<Vec<u8>> {
    let mut png = Vec::new();
    let bytes: Vec<u8> = pixels.iter().flat_map(|v| v.to_ne_bytes()).collect();
    image::ImageEncoder::write_image(image::codecs::png::PngEncoder::new(&mut png), &bytes, width, height, image::ExtendedColorType::L16)
        .map_err(io::Error::other)?;
    match seconds {
        Some(s) => png_with_exif(&png, &exif_block(s)?),
        None => Ok(png),
    }
}

/// A PNG with `exif` in an `eXIf` chunk right after its IHDR chunk.
pub fn png_with_exif(png: &[u8], exif: &[u8]) -> io::Result<Vec<u8>> {
    // Signature (8 bytes), then IHDR: length (4), type (4), 13 bytes of data, CRC (4).
    let ihdr_end = 8 + 4 + 4 + 13 + 4;
    if png.len() < ihdr_end || &png[12..16] != b"IHDR" {
        return Err(io::Error::other("not a PNG"));
    }
    let mut chunk = Vec::with_capacity(exif.len() + 12);
    chunk.extend_from_slice(&(exif.len() as u32).to_be_bytes());
    chunk.extend_from_slice(b"eXIf");
    chunk.extend_from_slice(exif);
    let crc = crc32fast::hash(&chunk[4..]);
    chunk.extend_from_slice(&crc.to_be_bytes());
    Ok([&png[..ihdr_end], &chunk[..], &png[ihdr_end..]].concat())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn civil_dates() {
        assert_eq!(civil_from_days(0), (1970, 1, 1));
        assert_eq!(civil_from_days(20_809), (2026, 12, 22));
        assert_eq!(civil_from_days(11_016), (2000, 2, 29));
    }
}
