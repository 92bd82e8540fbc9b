//! `thermoflow sensitivity`: how the object temperature of one raw count moves when one
//! scene parameter changes and the others stay at the seed's indoor values (the tri-modal scanning paper, Fig. 10:
//! ε = 0.9, T_refl = T_atm = 20 °C, RH = 60 %, d = 3 m), for both atmosphere models. Writes a
//! CSV table and a PNG plot.
use crate::error::{Error, Result};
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
    table_at(planck, atmosphere, base, BASE_DISTANCE_M, object_temp_c)
}

/// The same sweeps around another base scene and distance (a campaign's own `[thermal]`
/// settings, for the report).
pub fn table_at(
    planck: PlanckConstants,
    atmosphere: AtmosphereConstants,
    base: Scene,
    base_distance_m: f64,
    object_temp_c: f64,
) -> Vec<Row> {
    let mut rows = Vec::new();
    for (model, name) in [(AtmosphereModel::TwoPath, "two-path"), (AtmosphereModel::SinglePath, "single-path")] {
        let m = Radiometry { planck, atmosphere, model };
        let Some(raw) = m.temperature_to_raw(Celsius(object_temp_c).into(), base_distance_m, &base) else {
            continue;
        };
        for (parameter, values) in sweeps() {
            for v in values {
                let (mut s, mut d) = (base, base_distance_m);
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
    let p = dir.join("sensitivity.png");
    let img = plot(rows).map_err(|e| Error::output(&p, format!("chart: {e}")))?;
    crate::output::sink::write_atomic(&p, |f| img.write_to(f, image::ImageFormat::Png).map_err(|e| Error::output(&p, e)))
}

/// Four panels (one per parameter): ΔT against the parameter, two-path red, single-path blue.
/// The four sweeps as a 2×2 chart: ΔT of the object temperature against each parameter,
/// one line per atmosphere model.
fn plot(rows: &[Row]) -> std::result::Result<image::RgbImage, String> {
    use plotters::prelude::*;
    crate::tools::draw::ensure_font();
    let f = crate::tools::draw::FAMILY;
    let (w, h) = (1000u32, 720u32);
    let mut img = image::RgbImage::from_pixel(w, h, image::Rgb([255, 255, 255]));
    {
        let root = BitMapBackend::with_buffer(img.as_mut(), (w, h)).into_drawing_area();
        let panels = [
            ("emissivity", "emissivity ε", 1.0),
            ("reflected_temp_c", "reflected temperature (°C)", 1.0),
            ("relative_humidity", "relative humidity (%)", 100.0),
            ("distance_m", "distance (m)", 1.0),
        ];
        let e = |e: &dyn std::fmt::Display| e.to_string();
        for (area, (param, label, scale)) in root.split_evenly((2, 2)).iter().zip(panels) {
            let sel: Vec<&Row> = rows.iter().filter(|x| x.parameter == param).collect();
            let (lo, hi) = sel.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |a, x| (a.0.min(x.value * scale), a.1.max(x.value * scale)));
            if !(lo < hi) {
                continue;
            }
            let ymax = sel.iter().map(|x| x.delta_k.abs()).fold(1e-3, f64::max) * 1.15;
            let mut chart = ChartBuilder::on(area)
                .caption(format!("ΔT against {label}"), (f, 17))
                .margin(12)
                .x_label_area_size(42)
                .y_label_area_size(64)
                .build_cartesian_2d(lo..hi, -ymax..ymax)
                .map_err(|x| e(&x))?;
            chart
                .configure_mesh()
                .x_desc(label)
                .y_desc("ΔT (K)")
                .label_style((f, 13))
                .axis_desc_style((f, 14))
                .light_line_style(RGBColor(235, 235, 235))
                .draw()
                .map_err(|x| e(&x))?;
            for (model, colour) in [("two-path", RGBColor(220, 40, 40)), ("single-path", RGBColor(40, 80, 220))] {
                let line: Vec<(f64, f64)> = sel.iter().filter(|x| x.model == model).map(|x| (x.value * scale, x.delta_k)).collect();
                chart
                    .draw_series(LineSeries::new(line, colour.stroke_width(2)))
                    .map_err(|x| e(&x))?
                    .label(model)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 22, y)], colour.stroke_width(2)));
            }
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .background_style(WHITE.mix(0.85))
                .border_style(RGBColor(160, 160, 160))
                .label_font((f, 13))
                .draw()
                .map_err(|x| e(&x))?;
        }
        root.present().map_err(|x| e(&x))?;
    }
    Ok(img)
}
