//! `thermoflow sensitivity`: how the object temperature of one raw count moves when one
//! scene parameter changes and the others stay at the seed's indoor values (seed 000, Fig. 10:
//! ε = 0.9, T_refl = T_atm = 20 °C, RH = 60 %, d = 3 m), for both atmosphere models. Writes a
//! CSV table and a PNG plot.
use crate::error::{Error, Result};
use crate::tools::draw::{line, text};
use serde::Serialize;
use std::path::Path;
use thermoflow_operators::radiometry::{AtmosphereConstants, AtmosphereModel, Celsius, PlanckConstants, Radiometry, Scene};

/// The seed's indoor settings.
pub const BASE_EMISSIVITY: f64 = 0.9;
/// Reflected and atmosphere temperature, °C.
pub const BASE_TEMP_C: f64 = 20.0;
/// Relative humidity, fraction.
pub const BASE_RH: f64 = 0.6;
/// Object distance, m.
pub const BASE_DISTANCE_M: f64 = 3.0;

/// One row of the table.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// "emissivity", "reflected_temp_c", "relative_humidity", "distance_m".
    pub parameter: &'static str,
    /// The parameter's value.
    pub value: f64,
    /// "two-path" or "single-path".
    pub model: &'static str,
    /// Object temperature, °C.
    pub t_obj_c: f64,
    /// Difference to the base setting, K.
    pub delta_k: f64,
}

/// The sweeps: (parameter, values).
pub fn sweeps() -> Vec<(&'static str, Vec<f64>)> {
    let range = |a: f64, b: f64, n: usize| (0..n).map(|i| a + (b - a) * i as f64 / (n - 1) as f64).collect::<Vec<_>>();
    vec![
        ("emissivity", range(0.5, 1.0, 11)),
        ("reflected_temp_c", range(0.0, 40.0, 9)),
        ("relative_humidity", range(0.5, 0.9, 9)),
        ("distance_m", range(5.0, 25.0, 9)),
    ]
}

/// Computes the table for an object at `object_temp_c` under the base settings.
pub fn table(planck: PlanckConstants, atmosphere: AtmosphereConstants, object_temp_c: f64) -> Vec<Row> {
    let base = Scene {
        emissivity: BASE_EMISSIVITY,
        reflected: Celsius(BASE_TEMP_C).into(),
        atmosphere: Celsius(BASE_TEMP_C).into(),
        relative_humidity: BASE_RH,
    };
    let mut rows = Vec::new();
    for (model, name) in [(AtmosphereModel::TwoPath, "two-path"), (AtmosphereModel::SinglePath, "single-path")] {
        let m = Radiometry { planck, atmosphere, model };
        let raw = m.temperature_to_raw(Celsius(object_temp_c).into(), BASE_DISTANCE_M, &base).expect("finite raw for the base scene");
        for (parameter, values) in sweeps() {
            for v in values {
                let (mut s, mut d) = (base, BASE_DISTANCE_M);
                match parameter {
                    "emissivity" => s.emissivity = v,
                    "reflected_temp_c" => s.reflected = Celsius(v).into(),
                    "relative_humidity" => s.relative_humidity = v,
                    _ => d = v,
                }
                if let Some(t) = m.raw_to_temperature(raw, d, &s) {
                    let t = Celsius::from(t).0;
                    rows.push(Row { parameter, value: v, model: name, t_obj_c: t, delta_k: t - object_temp_c });
                }
            }
        }
    }
    rows
}

/// Half the range of T_obj over a parameter's sweep for a model (the seed's "±").
pub fn spread(rows: &[Row], parameter: &str, model: &str) -> f64 {
    let t = rows.iter().filter(|r| r.parameter == parameter && r.model == model).map(|r| r.t_obj_c);
    let (lo, hi) = t.fold((f64::INFINITY, f64::NEG_INFINITY), |a, v| (a.0.min(v), a.1.max(v)));
    if lo.is_finite() {
        (hi - lo) / 2.0
    } else {
        0.0
    }
}

/// Writes `sensitivity.csv` and `sensitivity.png` into `dir`.
pub fn write(dir: &Path, rows: &[Row]) -> Result<()> {
    let mut csv = String::from("parameter,value,model,t_obj_c,delta_k\n");
    for r in rows {
        csv += &format!("{},{},{},{},{}\n", r.parameter, r.value, r.model, r.t_obj_c, r.delta_k);
    }
    let p = dir.join("sensitivity.csv");
    crate::output::sink::write_atomic(&p, |f| std::io::Write::write_all(f, csv.as_bytes()).map_err(|e| Error::output(&p, e)))?;
    let img = plot(rows);
    let p = dir.join("sensitivity.png");
    crate::output::sink::write_atomic(&p, |f| img.write_to(f, image::ImageFormat::Png).map_err(|e| Error::output(&p, e)))
}

/// Four panels (one per parameter): ΔT against the parameter, two-path red, single-path blue.
fn plot(rows: &[Row]) -> image::RgbImage {
    let (pw, ph) = (460i64, 320i64);
    let mut img = image::RgbImage::from_pixel(2 * pw as u32, 2 * ph as u32, image::Rgb([255, 255, 255]));
    let titles = [
        ("emissivity", "EMISSIVITY"),
        ("reflected_temp_c", "REFLECTED TEMPERATURE C"),
        ("relative_humidity", "RELATIVE HUMIDITY"),
        ("distance_m", "DISTANCE M"),
    ];
    for (k, (param, title)) in titles.iter().enumerate() {
        let (ox, oy) = ((k as i64 % 2) * pw, (k as i64 / 2) * ph);
        let (l, r, t, b) = (ox + 70, ox + pw - 20, oy + 40, oy + ph - 40);
        let sel: Vec<&Row> = rows.iter().filter(|x| x.parameter == *param).collect();
        let (xmin, xmax) = sel.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |a, x| (a.0.min(x.value), a.1.max(x.value)));
        let ymax = sel.iter().map(|x| x.delta_k.abs()).fold(1e-6, f64::max) * 1.1;
        let to_px = |x: f64, y: f64| {
            (l as f64 + (x - xmin) / (xmax - xmin) * (r - l) as f64, (t + b) as f64 / 2.0 - y / ymax * (b - t) as f64 / 2.0)
        };
        let grey = [120, 120, 120];
        line(&mut img, (l as f64, t as f64), (l as f64, b as f64), grey);
        line(&mut img, (l as f64, b as f64), (r as f64, b as f64), grey);
        line(&mut img, to_px(xmin, 0.0), to_px(xmax, 0.0), [200, 200, 200]);
        text(&mut img, l, oy + 12, title, 3, [0, 0, 0]);
        text(&mut img, l - 6, b + 10, &format!("{xmin}"), 2, [0, 0, 0]);
        text(&mut img, r - 40, b + 10, &format!("{xmax}"), 2, [0, 0, 0]);
        text(&mut img, ox + 4, t, &format!("+{ymax:.3}"), 2, [0, 0, 0]);
        text(&mut img, ox + 4, b - 10, &format!("-{ymax:.3}"), 2, [0, 0, 0]);
        text(&mut img, ox + 4, (t + b) / 2 - 5, "DT K", 2, [0, 0, 0]);
        for (model, colour) in [("two-path", [220, 40, 40]), ("single-path", [40, 80, 220])] {
            let pts: Vec<(f64, f64)> = sel.iter().filter(|x| x.model == model).map(|x| to_px(x.value, x.delta_k)).collect();
            for w in pts.windows(2) {
                line(&mut img, w[0], w[1], colour);
            }
        }
    }
    text(&mut img, pw - 150, 2 * ph - 16, "RED: TWO-PATH  BLUE: SINGLE-PATH", 2, [0, 0, 0]);
    img
}
