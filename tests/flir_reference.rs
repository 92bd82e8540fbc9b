//! FLIR radiometric JPEGs from `../shared/reference/` (FLIR SC660, AX8, E40, FLIR One; see
//! each PROVENANCE.md): embedded constants equal exiftool's `-n` values, raw counts equal the
//! recorded raw images, temperatures match Thermimage fed full-precision constants.
use serde_json::Value;
mod common;
use common::shared;
use thermoflow::input::flir::read_flir_jpeg;

const FILES: [&str; 4] = ["flir_thermimage/IR_2412", "flir_read_thermal/ax8", "flir_read_thermal/flir_example", "flir_thermstats/FLIR8565"];

fn num(v: &Value) -> f64 {
    match v {
        Value::String(s) => s.parse().unwrap(),
        v => v.as_f64().unwrap(),
    }
}

#[test]
fn flir_files_match_exiftool_and_thermimage() {
    let Some(base) = shared("reference") else { return };
    let mut worst_t = 0.0f64;
    for stem in FILES {
        let p = base.join(format!("{stem}.jpg"));
        let img = read_flir_jpeg(&p).unwrap();
        let consts: Value = serde_json::from_str(&std::fs::read_to_string(base.join(format!("{stem}.constants.json"))).unwrap()).unwrap();
        let ex = &consts["exiftool_numeric(-n)"];
        let c = &img.constants;
        for (key, ours) in [
            ("PlanckR1", c.radiometric.planck_r1),
            ("PlanckR2", c.radiometric.planck_r2),
            ("PlanckB", c.radiometric.planck_b),
            ("PlanckF", c.radiometric.planck_f),
            ("PlanckO", c.radiometric.planck_o),
            ("Emissivity", c.emissivity),
            ("ObjectDistance", c.object_distance_m),
            ("ReflectedApparentTemperature", c.reflected_temp_c),
            ("AtmosphericTemperature", c.atmosphere_temp_c),
            ("IRWindowTemperature", c.ir_window_temp_c),
            ("IRWindowTransmission", c.ir_window_transmission),
            ("RelativeHumidity", c.relative_humidity),
            ("AtmosphericTransAlpha1", c.radiometric.atm_alpha1),
            ("AtmosphericTransAlpha2", c.radiometric.atm_alpha2),
            ("AtmosphericTransBeta1", c.radiometric.atm_beta1),
            ("AtmosphericTransBeta2", c.radiometric.atm_beta2),
            ("AtmosphericTransX", c.radiometric.atm_x),
        ] {
            let theirs = num(&ex[key]);
            // exiftool prints float32 values with 15 significant digits.
            assert!((ours - theirs).abs() <= 1e-12 * theirs.abs().max(1.0) * 1e3, "{stem} {key}: {ours} vs exiftool {theirs}");
        }
        assert_eq!((img.width, img.height), (num(&ex["RawThermalImageWidth"]) as u32, num(&ex["RawThermalImageHeight"]) as u32));
        assert_eq!(Some(img.container), ex["RawThermalImageType"].as_str(), "{stem}: raw container named otherwise than exiftool");
        let png = image::open(base.join(format!("{stem}.raw16.png"))).unwrap().into_luma16();
        assert_eq!(img.raw, png.into_raw(), "{stem}: raw counts differ from the recorded raw image");
        let reference: Value =
            serde_json::from_str(&std::fs::read_to_string(base.join(format!("{stem}.reference.json"))).unwrap()).unwrap();
        let tm = &reference["tools"]["Thermimage_R_fullprecision"]["pixels_C"];
        for (key, t) in tm.as_object().unwrap() {
            let (r, col) = key.split_once(',').unwrap();
            let i = r.parse::<usize>().unwrap() * img.width as usize + col.parse::<usize>().unwrap();
            let ours = c.temperature_c(img.raw[i] as f64).unwrap();
            let d = (ours - t.as_f64().unwrap()).abs();
            worst_t = worst_t.max(d);
            assert!(d <= 1e-3, "{stem} pixel {key}: {ours} vs Thermimage {t}");
        }
    }
    eprintln!("max |ΔT| vs Thermimage (full precision) over the recorded pixels: {worst_t:.2e} K");
}

/// A FLIR ThermaCAM EX320 JPEG (Wikimedia Commons; PROVENANCE.md beside it) whose PNG raw holds
/// big-endian words, as the PNG standard says, where most FLIR cameras write little-endian ones:
/// the byte order is decided from the data. Its counts are OpenCV's reading of the PNG that
/// exiftool extracts (6525 … 7302); with the file's own constants a person's skin and the room,
/// 19–38 °C, no pixel undefined. Read swapped they gave −152 … 484 °C with 3702 undefined.
#[test]
fn a_big_endian_png_raw_is_read_as_such() {
    let Some(p) = shared("reference/flir_wikimedia_ex320/BillHotFlashThermography.jpg") else { return };
    let img = read_flir_jpeg(&p).unwrap();
    assert_eq!((img.width, img.height, img.container), (320, 240, "PNG"));
    let (lo, hi) = (img.raw.iter().min().copied().unwrap(), img.raw.iter().max().copied().unwrap());
    assert_eq!((lo, hi), (6525, 7302), "raw counts");
    let mean = img.raw.iter().map(|v| *v as f64).sum::<f64>() / img.raw.len() as f64;
    assert!((mean - 6869.2).abs() < 0.05, "mean raw {mean}");
    let t: Vec<Option<f64>> = img.raw.iter().map(|r| img.constants.temperature_c(*r as f64)).collect();
    assert!(t.iter().all(|t| t.is_some()), "{} undefined pixels", t.iter().filter(|t| t.is_none()).count());
    let (tmin, tmax) = t.iter().flatten().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), t| (a.min(*t), b.max(*t)));
    assert!(tmin >= 19.0 && tmax <= 38.0, "{tmin} … {tmax} °C");
}
