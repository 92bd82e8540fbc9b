//! FLIR radiometric JPEG input: the APP1 "FLIR" segments hold an FFF file whose records carry
//! the raw thermal image (TIFF, PNG in either byte order, or plain 16-bit) and the camera's Planck,
//! atmospheric and scene constants (record layout as documented by exiftool's FLIR tags).
use crate::config::campaign::RadiometricConstants;
use crate::error::{Error, Result};
use serde::Serialize;
use std::path::Path;
use thermoflow_operators::radiometry::{AtmosphereModel, Celsius, IrWindow, Kelvin, Radiometry, Scene};

/// Constants embedded in a FLIR file (temperatures in °C, humidity as a fraction).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FlirConstants {
    /// Camera model string.
    pub model: String,
    /// Planck and atmospheric constants.
    #[serde(flatten)]
    pub radiometric: RadiometricConstants,
    /// Emissivity set in the camera.
    pub emissivity: f64,
    /// Object distance, metres.
    pub object_distance_m: f64,
    /// Reflected apparent temperature, °C.
    pub reflected_temp_c: f64,
    /// Atmosphere temperature, °C.
    pub atmosphere_temp_c: f64,
    /// IR window temperature, °C.
    pub ir_window_temp_c: f64,
    /// IR window transmission.
    pub ir_window_transmission: f64,
    /// Relative humidity, fraction.
    pub relative_humidity: f64,
}

/// A decoded FLIR radiometric image.
#[derive(Debug, Clone, PartialEq)]
pub struct FlirImage {
    /// Raw image width.
    pub width: u32,
    /// Raw image height.
    pub height: u32,
    /// Raw counts, row-major.
    pub raw: Vec<u16>,
    /// How the raw image is stored, named as exiftool's RawThermalImageType names it: "PNG",
    /// or "TIFF" (a TIFF, or plain 16-bit words, which exiftool hands out wrapped in a TIFF).
    pub container: &'static str,
    /// Embedded constants.
    pub constants: FlirConstants,
}

/// Collects the FFF payload of the APP1 "FLIR" segments, in chunk order.
fn fff_payload(path: &Path, jpg: &[u8]) -> Result<Vec<u8>> {
    if !jpg.starts_with(&[0xFF, 0xD8]) {
        return Err(Error::input(path, "not a JPEG file"));
    }
    let mut chunks: Vec<(u8, &[u8])> = Vec::new();
    let mut pos = 2;
    while pos + 4 <= jpg.len() {
        if jpg[pos] != 0xFF {
            return Err(Error::input(path, format!("corrupt JPEG marker at byte {pos}")));
        }
        let marker = jpg[pos + 1];
        if marker == 0xD9 || marker == 0xDA {
            break; // end of image / start of scan: metadata segments are over
        }
        if (0xD0..=0xD7).contains(&marker) || marker == 0x01 || marker == 0xFF {
            pos += if marker == 0xFF { 1 } else { 2 };
            continue;
        }
        let len = u16::from_be_bytes([jpg[pos + 2], jpg[pos + 3]]) as usize;
        let end = pos + 2 + len;
        if len < 2 || end > jpg.len() {
            return Err(Error::input(path, format!("truncated JPEG segment at byte {pos}")));
        }
        let body = &jpg[pos + 4..end];
        if marker == 0xE1 && body.len() > 8 && body.starts_with(b"FLIR\0") {
            chunks.push((body[6], &body[8..]));
        }
        pos = end;
    }
    if chunks.is_empty() {
        return Err(Error::input(path, "no FLIR APP1 segments (not a radiometric FLIR JPEG)"));
    }
    chunks.sort_by_key(|c| c.0);
    Ok(chunks.into_iter().flat_map(|c| c.1.iter().copied()).collect())
}

struct Reader<'a> {
    data: &'a [u8],
    le: bool,
}

impl Reader<'_> {
    fn bytes<const N: usize>(&self, at: usize) -> Option<[u8; N]> {
        self.data.get(at..at + N).map(|b| b.try_into().expect("length checked"))
    }
    fn u16(&self, at: usize) -> Option<u16> {
        self.bytes::<2>(at).map(|b| if self.le { u16::from_le_bytes(b) } else { u16::from_be_bytes(b) })
    }
    fn u32(&self, at: usize) -> Option<u32> {
        self.bytes::<4>(at).map(|b| if self.le { u32::from_le_bytes(b) } else { u32::from_be_bytes(b) })
    }
    fn i32(&self, at: usize) -> Option<i32> {
        self.u32(at).map(|v| v as i32)
    }
    fn f32(&self, at: usize) -> Option<f64> {
        self.u32(at).map(|v| f32::from_bits(v) as f64)
    }
}

/// Byte order of a FLIR record: its first 16-bit word reads 2 in the right order.
fn record_reader(data: &[u8]) -> Reader<'_> {
    let le = data.get(0..2).map(|b| u16::from_le_bytes([b[0], b[1]]) == 2).unwrap_or(true);
    Reader { data, le }
}

const RECORD_RAW: u16 = 0x01;
const RECORD_CAMERA_INFO: u16 = 0x20;
/// The camera info record's RawValueRangeMin and RawValueRangeMax (u16, as exiftool names them).
const CAMERA_INFO_RAW_RANGE_MIN: usize = 0x310;
const CAMERA_INFO_RAW_RANGE_MAX: usize = 0x312;

/// Whether a PNG raw's words are to be byte-swapped (`swapped`) rather than read as stored:
/// the reading whose counts lie within the file's own raw range (at least 90 % of them, the
/// other reading under half), when the file has a range that tells them apart; else the
/// smoother of the two (mean step between horizontal neighbours): in the wrong order the low
/// byte, the image's fine detail, becomes the high one.
fn png_words_are_swapped(stored: &[u16], swapped: &[u16], width: usize, range: Option<(u16, u16)>) -> bool {
    if let Some((lo, hi)) = range.filter(|(lo, hi)| lo < hi) {
        let inside = |d: &[u16]| d.iter().filter(|v| (lo..=hi).contains(*v)).count() as f64 / d.len().max(1) as f64;
        match (inside(stored), inside(swapped)) {
            (a, b) if a >= 0.9 && b < 0.5 => return false,
            (a, b) if b >= 0.9 && a < 0.5 => return true,
            _ => {}
        }
    }
    let roughness = |d: &[u16]| -> f64 {
        let steps = d.chunks(width.max(1)).flat_map(|row| row.windows(2).map(|w| (w[0] as f64 - w[1] as f64).abs()));
        steps.sum::<f64>() / d.len().max(1) as f64
    };
    roughness(swapped) < roughness(stored)
}

/// Reads a FLIR radiometric JPEG: raw counts and embedded constants.
pub fn read_flir_jpeg(path: &Path) -> Result<FlirImage> {
    let jpg = std::fs::read(path).map_err(|e| Error::input(path, e))?;
    let fff = fff_payload(path, &jpg)?;
    let bad = |what: &str| Error::input(path, format!("corrupt FLIR FFF block: {what}"));
    if !fff.starts_with(b"FFF\0") && !fff.starts_with(b"AFF\0") {
        return Err(bad("no FFF header"));
    }
    // The header's version (0x14) is 100..199 in the file's byte order.
    let be = Reader { data: &fff, le: false };
    let le = be.u32(0x14).is_some_and(|v| !(100..200).contains(&v));
    let hdr = Reader { data: &fff, le };
    let (index, count) = (hdr.u32(0x18).ok_or_else(|| bad("header"))? as usize, hdr.u32(0x1c).ok_or_else(|| bad("header"))? as usize);
    let mut raw_rec = None;
    let mut cam_rec = None;
    for i in 0..count.min(4096) {
        let e = index + 32 * i;
        let (Some(kind), Some(off), Some(len)) = (hdr.u16(e), hdr.u32(e + 12), hdr.u32(e + 16)) else { return Err(bad("directory")) };
        let (off, len) = (off as usize, len as usize);
        let Some(rec) = fff.get(off..off + len) else { return Err(bad("record outside the block")) };
        match kind {
            RECORD_RAW if raw_rec.is_none() => raw_rec = Some(rec),
            RECORD_CAMERA_INFO if cam_rec.is_none() => cam_rec = Some(rec),
            _ => {}
        }
    }
    let raw_rec = raw_rec.ok_or_else(|| bad("no raw data record"))?;
    let cam_rec = cam_rec.ok_or_else(|| bad("no camera info record"))?;
    let r = record_reader(raw_rec);
    let c = record_reader(cam_rec);
    let (width, height) = (r.u16(0x02).ok_or_else(|| bad("raw header"))? as u32, r.u16(0x04).ok_or_else(|| bad("raw header"))? as u32);
    let img = raw_rec.get(0x20..).ok_or_else(|| bad("raw data"))?;
    let n = width as usize * height as usize;
    let (raw, container) = if img.starts_with(b"II*\0") || img.starts_with(b"MM\0*") || img.starts_with(&[0x89, b'P', b'N', b'G']) {
        let png = img.starts_with(&[0x89, b'P', b'N', b'G']);
        let dec = image::load_from_memory(img).map_err(|e| Error::input(path, format!("raw thermal image: {e}")))?;
        let luma = match dec {
            image::DynamicImage::ImageLuma16(i) => i,
            other => return Err(Error::input(path, format!("raw thermal image is {:?}, expected 16-bit grey", other.color()))),
        };
        let mut data = luma.into_raw();
        if png {
            // The PNG standard's samples are big-endian; most FLIR cameras write little-endian
            // words into it, some (the ThermaCAM EX320) as the standard says: decided from
            // the data, not assumed from the container.
            let range = c.u16(CAMERA_INFO_RAW_RANGE_MIN).zip(c.u16(CAMERA_INFO_RAW_RANGE_MAX));
            let swapped: Vec<u16> = data.iter().map(|v| v.swap_bytes()).collect();
            if png_words_are_swapped(&data, &swapped, width as usize, range) {
                data = swapped;
            }
        }
        (data, if png { "PNG" } else { "TIFF" })
    } else {
        let data: Option<Vec<u16>> = (0..n).map(|i| r.u16(0x20 + 2 * i)).collect();
        (data.ok_or_else(|| bad("raw data shorter than width × height"))?, "TIFF")
    };
    if raw.len() != n {
        return Err(Error::input(path, format!("raw image holds {} values, header says {width}×{height}", raw.len())));
    }
    let f = |at: usize| c.f32(at).ok_or_else(|| bad("camera info"));
    let k_to_c = |k: f64| Celsius::from(Kelvin(k)).0;
    let rh = f(0x3c)?;
    let model =
        cam_rec.get(0xd4..0xd4 + 32).map(|b| String::from_utf8_lossy(b).trim_end_matches('\0').trim().to_string()).unwrap_or_default();
    let constants = FlirConstants {
        model,
        radiometric: RadiometricConstants {
            planck_r1: f(0x58)?,
            planck_b: f(0x5c)?,
            planck_f: f(0x60)?,
            planck_o: c.i32(0x308).ok_or_else(|| bad("camera info"))? as f64,
            planck_r2: f(0x30c)?,
            atm_alpha1: f(0x70)?,
            atm_alpha2: f(0x74)?,
            atm_beta1: f(0x78)?,
            atm_beta2: f(0x7c)?,
            atm_x: f(0x80)?,
        },
        emissivity: f(0x20)?,
        object_distance_m: f(0x24)?,
        reflected_temp_c: k_to_c(f(0x28)?),
        atmosphere_temp_c: k_to_c(f(0x2c)?),
        ir_window_temp_c: k_to_c(f(0x30)?),
        ir_window_transmission: f(0x34)?,
        relative_humidity: if rh > 2.0 { rh / 100.0 } else { rh },
    };
    let undefined = undefined_pixels(&raw, &constants);
    if undefined * 2 > raw.len() {
        return Err(Error::input(
            path,
            format!(
                "{undefined} of {} pixels ({:.0} %) have no temperature with the camera's embedded constants (raw {}..{}); \
                 the raw image or its constants are not what this reader understands",
                raw.len(),
                100.0 * undefined as f64 / raw.len().max(1) as f64,
                raw.iter().min().copied().unwrap_or(0),
                raw.iter().max().copied().unwrap_or(0),
            ),
        ));
    }
    Ok(FlirImage { width, height, raw, container, constants })
}

/// How many of the raw counts have no finite temperature with the embedded constants
/// (each distinct count converted once).
fn undefined_pixels(raw: &[u16], constants: &FlirConstants) -> usize {
    let mut seen = vec![0u32; 1 << 16];
    for &r in raw {
        seen[r as usize] += 1;
    }
    seen.iter().enumerate().filter(|(r, n)| **n > 0 && constants.temperature_c(*r as f64).is_none()).map(|(_, n)| *n as usize).sum()
}

impl FlirConstants {
    /// The two-path model with these constants.
    pub fn radiometry(&self) -> Radiometry {
        let k = self.radiometric.to_kernel();
        Radiometry { planck: k.planck, atmosphere: k.atmosphere, model: AtmosphereModel::TwoPath }
    }

    /// Object temperature (°C) of a raw count with the embedded settings (IR window included).
    pub fn temperature_c(&self, raw: f64) -> Option<f64> {
        let scene = Scene {
            emissivity: self.emissivity,
            reflected: Celsius(self.reflected_temp_c).into(),
            atmosphere: Celsius(self.atmosphere_temp_c).into(),
            relative_humidity: self.relative_humidity,
        };
        let ws =
            scene.with_window(IrWindow { transmission: self.ir_window_transmission, temperature: Celsius(self.ir_window_temp_c).into() });
        self.radiometry().raw_to_temperature_windowed(raw, self.object_distance_m, &ws).map(|k| Celsius::from(k).0)
    }
}

/// What `thermoflow thermal inspect` reports.
#[derive(Debug, Clone, Serialize)]
pub struct Inspection {
    /// The file.
    pub file: String,
    /// Raw image size.
    pub width: u32,
    /// Raw image height.
    pub height: u32,
    /// Raw container.
    pub raw_container: &'static str,
    /// Embedded constants.
    pub constants: FlirConstants,
    /// Raw minimum, maximum, mean.
    pub raw_min: u16,
    /// Raw maximum.
    pub raw_max: u16,
    /// Raw mean.
    pub raw_mean: f64,
    /// Temperatures with the embedded settings, °C.
    pub t_min_c: f64,
    /// Maximum.
    pub t_max_c: f64,
    /// Mean.
    pub t_mean_c: f64,
    /// Median.
    pub t_median_c: f64,
    /// Pixels without a finite temperature.
    pub n_undefined: u64,
    /// The pixels asked for, in the order asked.
    pub pixels: Vec<PixelTemperature>,
}

/// The raw count and temperature of one pixel.
#[derive(Debug, Clone, Serialize)]
pub struct PixelTemperature {
    /// Column.
    pub u: u32,
    /// Row.
    pub v: u32,
    /// Raw count.
    pub raw: u16,
    /// °C with the embedded settings; None where the formula has no finite value.
    pub temperature_c: Option<f64>,
}

/// A temperature image, row-major, °C (None where undefined).
#[derive(Debug, Clone)]
pub struct TemperatureImage {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Per pixel.
    pub temperature_c: Vec<Option<f64>>,
}

/// Reads a FLIR JPEG and summarises it with the camera's embedded settings; `pixels`
/// (column, row) are reported one by one (an error names one outside the image).
pub fn inspect(path: &Path, pixels: &[(u32, u32)]) -> Result<(Inspection, TemperatureImage)> {
    let img = read_flir_jpeg(path)?;
    let all: Vec<Option<f64>> = img.raw.iter().map(|r| img.constants.temperature_c(*r as f64)).collect();
    let mut temps: Vec<f64> = all.iter().flatten().copied().collect();
    temps.sort_by(f64::total_cmp);
    let n = temps.len().max(1) as f64;
    let median = match temps.len() {
        0 => f64::NAN,
        k if k % 2 == 1 => temps[k / 2],
        k => 0.5 * (temps[k / 2 - 1] + temps[k / 2]),
    };
    let mut asked = Vec::new();
    for &(u, v) in pixels {
        if u >= img.width || v >= img.height {
            return Err(Error::input(path, format!("pixel {u},{v} is outside the {}×{} raw image", img.width, img.height)));
        }
        let i = (v * img.width + u) as usize;
        asked.push(PixelTemperature { u, v, raw: img.raw[i], temperature_c: all[i] });
    }
    let inspection = Inspection {
        file: path.display().to_string(),
        width: img.width,
        height: img.height,
        raw_container: img.container,
        raw_min: img.raw.iter().copied().min().unwrap_or(0),
        raw_max: img.raw.iter().copied().max().unwrap_or(0),
        raw_mean: img.raw.iter().map(|v| *v as f64).sum::<f64>() / img.raw.len().max(1) as f64,
        t_min_c: temps.first().copied().unwrap_or(f64::NAN),
        t_max_c: temps.last().copied().unwrap_or(f64::NAN),
        t_mean_c: temps.iter().sum::<f64>() / n,
        t_median_c: median,
        n_undefined: (img.raw.len() - temps.len()) as u64,
        pixels: asked,
        constants: img.constants,
    };
    Ok((inspection, TemperatureImage { width: img.width, height: img.height, temperature_c: all }))
}

#[cfg(test)]
mod tests {
    use super::{png_words_are_swapped, undefined_pixels, FlirConstants, RadiometricConstants};

    /// The FLIR SC660 constants of the Thermimage reference image.
    fn sc660() -> FlirConstants {
        FlirConstants {
            model: "test".into(),
            radiometric: RadiometricConstants {
                planck_r1: 21106.77,
                planck_b: 1501.0,
                planck_f: 1.0,
                planck_o: -7340.0,
                planck_r2: 0.012545258,
                atm_alpha1: 0.006569,
                atm_alpha2: 0.01262,
                atm_beta1: -0.002276,
                atm_beta2: -0.00667,
                atm_x: 1.9,
            },
            emissivity: 0.95,
            object_distance_m: 1.0,
            reflected_temp_c: 20.0,
            atmosphere_temp_c: 20.0,
            ir_window_temp_c: 20.0,
            ir_window_transmission: 1.0,
            relative_humidity: 0.5,
        }
    }

    #[test]
    fn counts_below_the_planck_offset_have_no_temperature() {
        let c = sc660();
        // Room-temperature counts of this camera are about 18 000; under the offset (7340)
        // the radiance is negative.
        let raw: Vec<u16> = (0..1000).map(|i| if i < 600 { 18000 + i as u16 } else { 100 }).collect();
        assert_eq!(undefined_pixels(&raw, &c), 400);
        let all_low = vec![100u16; 10];
        assert_eq!(undefined_pixels(&all_low, &c), 10);
    }

    /// A smooth scene of counts (a warm blob on a 7000-count background) and its words with
    /// the bytes swapped.
    fn scene() -> (Vec<u16>, Vec<u16>) {
        let (w, h) = (64usize, 48usize);
        let counts: Vec<u16> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f64 - 30.0, (i / w) as f64 - 20.0);
                (7000.0 + 900.0 * (-(x * x + y * y) / 200.0).exp()) as u16
            })
            .collect();
        let swapped = counts.iter().map(|v| v.swap_bytes()).collect();
        (counts, swapped)
    }

    #[test]
    fn the_smoother_reading_wins_without_a_range() {
        let (counts, swapped) = scene();
        // Stored as the counts (big-endian, the PNG standard's order): keep them.
        assert!(!png_words_are_swapped(&counts, &swapped, 64, None));
        // Stored swapped (little-endian words, most FLIR cameras): swap them back.
        assert!(png_words_are_swapped(&swapped, &counts, 64, None));
        // A range of zeros (some cameras write none) decides nothing.
        assert!(png_words_are_swapped(&swapped, &counts, 64, Some((0, 0))));
    }

    #[test]
    fn the_files_own_range_decides_when_it_tells_the_readings_apart() {
        let (counts, swapped) = scene();
        assert!(!png_words_are_swapped(&counts, &swapped, 64, Some((4, 30588))));
        assert!(png_words_are_swapped(&swapped, &counts, 64, Some((4, 30588))));
        // A range that brackets both readings falls back on smoothness.
        assert!(png_words_are_swapped(&swapped, &counts, 64, Some((0, 65535))));
    }
}
