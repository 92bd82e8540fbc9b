//! Capture times of images from their EXIF: `DateTimeOriginal` (else `DateTime`), with
//! `SubSecTimeOriginal` and `OffsetTimeOriginal` when present. JPEG (photos and FLIR
//! radiometric JPEGs), TIFF and PNG (`eXIf`) alike, read with the `kamadak-exif` crate.

use std::path::Path;

/// When an image was taken: seconds since 1970-01-01 00:00:00 of the camera's clock (UTC when
/// the file gives its offset, else the clock's own local time), and the EXIF text it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct CaptureTime {
    /// Seconds.
    pub seconds: f64,
    /// As written in the file (`YYYY:MM:DD HH:MM:SS`, sub-seconds and offset appended).
    pub text: String,
}

/// Days from 1970-01-01 to a civil date (proleptic Gregorian).
fn days_from_civil(y: i64, m: i64, d: i64) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let doy = (153 * (m + if m > 2 { -3 } else { 9 }) + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

fn ascii(field: Option<&exif::Field>) -> Option<Vec<u8>> {
    match &field?.value {
        exif::Value::Ascii(v) => v.first().cloned(),
        _ => None,
    }
}

/// The capture time of `path`, None when its EXIF holds none. An unreadable file is an error;
/// a file without EXIF is None.
pub fn capture_time(path: &Path) -> std::result::Result<Option<CaptureTime>, String> {
    let file = std::fs::File::open(path).map_err(|e| e.to_string())?;
    let exif = match exif::Reader::new().read_from_container(&mut std::io::BufReader::new(file)) {
        Ok(e) => e,
        Err(exif::Error::NotFound(_)) | Err(exif::Error::NotSupported(_)) => return Ok(None),
        Err(e) => return Err(format!("its EXIF: {e}")),
    };
    let get = |tag| ascii(exif.get_field(tag, exif::In::PRIMARY));
    let (raw, subsec, offset) = match get(exif::Tag::DateTimeOriginal) {
        Some(t) => (t, get(exif::Tag::SubSecTimeOriginal), get(exif::Tag::OffsetTimeOriginal)),
        None => match get(exif::Tag::DateTime) {
            Some(t) => (t, get(exif::Tag::SubSecTime), get(exif::Tag::OffsetTime)),
            None => return Ok(None),
        },
    };
    let mut dt = exif::DateTime::from_ascii(&raw).map_err(|e| format!("its EXIF date {:?}: {e}", String::from_utf8_lossy(&raw)))?;
    let mut text = String::from_utf8_lossy(&raw).trim().to_string();
    if let Some(s) = subsec.filter(|s| dt.parse_subsec(s).is_ok()) {
        text.push_str(&format!(".{}", String::from_utf8_lossy(&s).trim()));
    }
    if let Some(o) = offset.filter(|o| dt.parse_offset(o).is_ok()) {
        text.push_str(&String::from_utf8_lossy(&o));
    }
    if !(1..=12).contains(&dt.month) || !(1..=31).contains(&dt.day) || dt.hour > 23 || dt.minute > 59 || dt.second > 60 {
        return Err(format!("its EXIF date {text:?} is not a date"));
    }
    let days = days_from_civil(dt.year as i64, dt.month as i64, dt.day as i64);
    let seconds = days as f64 * 86_400.0
        + dt.hour as f64 * 3600.0
        + dt.minute as f64 * 60.0
        + dt.second as f64
        + dt.nanosecond.unwrap_or(0) as f64 * 1e-9
        - dt.offset.unwrap_or(0) as f64 * 60.0;
    Ok(Some(CaptureTime { seconds, text }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn civil_days() {
        assert_eq!(days_from_civil(1970, 1, 1), 0);
        assert_eq!(days_from_civil(2000, 3, 1), 11_017);
        assert_eq!(days_from_civil(2026, 12, 22), 20_809);
        assert_eq!(days_from_civil(1969, 12, 31), -1);
    }
}
