//! `thermoflow register-stations`: a room's [station] (docs/campaign-format.md) from control points by
//! absolute orientation (Umeyama), with residuals.
use crate::config::edit::{fmt_matrix, fmt_vec, replace_keys};
use crate::error::{Error, Result};
use serde::Serialize;
use std::path::{Path, PathBuf};
use thermoflow_operators::registration::{absolute_orientation, Similarity};

/// A station fit.
#[derive(Debug, Clone, Serialize)]
pub struct StationFit {
    /// Room.
    pub room: String,
    /// Scale (1 unless fitted with scale).
    pub scale: f64,
    /// `X_room = scale · rotation · X_W + translation`, row-major.
    pub rotation: [[f64; 3]; 3],
    /// See rotation, metres.
    pub translation: [f64; 3],
    /// RMS of the control point residuals, metres.
    pub rms_m: f64,
    /// Per control point: name and residual, metres.
    pub residuals: Vec<(String, f64)>,
}

/// A control point: name, station-frame position, room-frame position (metres).
pub type ControlPoint = (String, [f64; 3], [f64; 3]);

/// Reads `name,{from}_x,{from}_y,{from}_z,{to}_x,{to}_y,{to}_z` (metres; columns found by
/// name, `name` optional, `#` lines skipped): control points known in two frames.
pub fn read_pairs(path: &Path, from: &str, to: &str) -> Result<Vec<ControlPoint>> {
    let cols: Vec<String> = [from, to].iter().flat_map(|f| ["x", "y", "z"].map(|a| format!("{f}_{a}"))).collect();
    let cols: Vec<&str> = cols.iter().map(String::as_str).collect();
    Ok(crate::tools::calibrate::read_csv_columns(path, &cols, "name")?
        .into_iter()
        .map(|(n, v)| (n, [v[0], v[1], v[2]], [v[3], v[4], v[5]]))
        .collect())
}

/// Reads `name,station_x,station_y,station_z,room_x,room_y,room_z` (station frame W ↔ room
/// frame, metres).
pub fn read_control(path: &Path) -> Result<Vec<ControlPoint>> {
    read_pairs(path, "station", "room")
}

/// Each control point's name and residual, metres.
pub type Residuals = Vec<(String, f64)>;

/// Umeyama's fit of the control points' second positions from their first (errors name
/// `path`): the similarity, the RMS of the residuals and each point's residual, metres.
pub fn fit_pairs(path: &Path, pts: &[ControlPoint], with_scale: bool) -> Result<(Similarity, f64, Residuals)> {
    let src: Vec<[f64; 3]> = pts.iter().map(|p| p.1).collect();
    let dst: Vec<[f64; 3]> = pts.iter().map(|p| p.2).collect();
    let sim = absolute_orientation(&src, &dst, with_scale).map_err(|e| Error::input(path, e))?;
    let res = sim.residuals(&src, &dst);
    let rms = (res.iter().map(|e| e * e).sum::<f64>() / res.len() as f64).sqrt();
    Ok((sim, rms, pts.iter().map(|p| p.0.clone()).zip(res).collect()))
}

/// The residuals table for the terminal (one line per control point, then the RMS line).
pub fn residuals_text(residuals: &[(String, f64)], rms_m: f64) -> String {
    let mut s = String::from("control point    residual_m\n");
    for (n, r) in residuals {
        s += &format!("{n:<16} {r:.4}\n");
    }
    s + &format!("RMS {rms_m:.4} m over {} points", residuals.len())
}

/// Fits the room's station from the control points.
pub fn fit_station(room: &str, control: &Path, with_scale: bool) -> Result<StationFit> {
    let (sim, rms_m, residuals) = fit_pairs(control, &read_control(control)?, with_scale)?;
    Ok(StationFit { room: room.to_string(), scale: sim.scale, rotation: sim.rotation, translation: sim.translation, rms_m, residuals })
}

impl StationFit {
    /// A table for the terminal.
    pub fn text(&self) -> String {
        format!(
            "{}\n{}: scale {:?}\nrotation = {}\ntranslation = {}\n",
            residuals_text(&self.residuals, self.rms_m),
            self.room,
            self.scale,
            fmt_matrix(&self.rotation),
            fmt_vec(&self.translation)
        )
    }

    /// Writes `[station]` into the room's room.toml (created if missing), other lines kept.
    /// [station] is rigid: a fit with a scale other than 1 cannot be written.
    pub fn write(&self, campaign: &Path) -> Result<PathBuf> {
        let path = campaign.join("rooms").join(&self.room).join("room.toml");
        if (self.scale - 1.0).abs() > 1e-9 {
            return Err(Error::input(
                &path,
                format!("[station] is rigid (docs/campaign-format.md) but the fit has scale {:?}; fit without --with-scale", self.scale),
            ));
        }
        let old = if path.exists() { std::fs::read_to_string(&path).map_err(|e| Error::input(&path, e))? } else { String::new() };
        let keys = [("rotation", fmt_matrix(&self.rotation)), ("translation", fmt_vec(&self.translation))];
        let new = replace_keys(&old, "station", &keys).unwrap_or_else(|| {
            let sep = if old.is_empty() || old.ends_with("\n\n") {
                ""
            } else if old.ends_with('\n') {
                "\n"
            } else {
                "\n\n"
            };
            format!("{old}{sep}[station]\nrotation = {}\ntranslation = {}\n", keys[0].1, keys[1].1)
        });
        crate::output::sink::write_bytes(&path, new.as_bytes())?;
        // The result must read back as a valid room.
        crate::config::campaign::Campaign::open(campaign)?;
        Ok(path)
    }
}
