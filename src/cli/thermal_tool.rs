//! `thermoflow thermal batch`: raw → temperature for a JSON batch of cases, for checking our
//! radiometry against other implementations (a numpy Thermimage port in the tests).
//!
//! Input: `{"constants": {"planck_r1", "planck_r2", "planck_b", "planck_f", "planck_o",
//! "atm_alpha1", "atm_alpha2", "atm_beta1", "atm_beta2", "atm_x"}, "model": "two-path" |
//! "single-path", "cases": [{"raw", "emissivity", "distance_m", "reflected_c", "atmosphere_c",
//! "relative_humidity", "ir_window_c"?, "ir_window_transmission"?}]}`. Output: one
//! temperature (°C) or null per case.
use serde::Deserialize;
use std::path::Path;
use thermoflow::config::campaign::RadiometricConstants;
use thermoflow::error::{Error, Result};
use thermoflow_operators::radiometry::{AtmosphereModel, Celsius, IrWindow, Radiometry, Scene};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CaseJson {
    raw: f64,
    emissivity: f64,
    distance_m: f64,
    reflected_c: f64,
    atmosphere_c: f64,
    relative_humidity: f64,
    ir_window_c: Option<f64>,
    ir_window_transmission: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct BatchJson {
    constants: RadiometricConstants,
    #[serde(default)]
    model: Option<String>,
    cases: Vec<CaseJson>,
}

/// Runs a batch file; one temperature in °C (or None where undefined) per case.
pub fn batch(input: &Path) -> Result<Vec<Option<f64>>> {
    let text = std::fs::read_to_string(input).map_err(|e| Error::input(input, e))?;
    let b: BatchJson = serde_json::from_str(&text).map_err(|e| Error::input(input, format!("invalid batch JSON: {e}")))?;
    let c = b.constants.validate().map_err(|e| Error::input(input, format!("constants: {e}")))?;
    let model = match b.model.as_deref() {
        None | Some("two-path") => AtmosphereModel::TwoPath,
        Some("single-path") => AtmosphereModel::SinglePath,
        Some(m) => return Err(Error::input(input, format!("unknown model \"{m}\""))),
    };
    let m = Radiometry { planck: c.planck, atmosphere: c.atmosphere, model };
    Ok(b.cases
        .iter()
        .map(|k| {
            let scene = Scene {
                emissivity: k.emissivity,
                reflected: Celsius(k.reflected_c).into(),
                atmosphere: Celsius(k.atmosphere_c).into(),
                relative_humidity: k.relative_humidity,
            };
            let t = match (k.ir_window_transmission, k.ir_window_c) {
                (Some(irt), Some(tw)) => m.raw_to_temperature_windowed(
                    k.raw,
                    k.distance_m,
                    &scene.with_window(IrWindow { transmission: irt, temperature: Celsius(tw).into() }),
                ),
                _ => m.raw_to_temperature(k.raw, k.distance_m, &scene),
            };
            t.map(|t| Celsius::from(t).0)
        })
        .collect())
}
