//! The built-in demo campaign: generated once by `thermoflow-datasets` and cached.
use crate::error::{Error, Result};
use std::path::PathBuf;
use thermoflow_datasets::synth::{self, SynthConfig};

/// The demo's generator settings (2 rooms × 12 poses × 40 k points).
pub fn config() -> SynthConfig {
    SynthConfig { rooms: 2, seed: 7, poses: 12, points_per_scan: 40_000, ..SynthConfig::default() }
}

/// The cache folder: `$THERMOFLOW_CACHE`, else `$XDG_CACHE_HOME/thermoflow`, else
/// `~/.cache/thermoflow`, else the system temp dir.
pub fn cache_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("THERMOFLOW_CACHE") {
        return PathBuf::from(d);
    }
    if let Some(d) = std::env::var_os("XDG_CACHE_HOME") {
        return PathBuf::from(d).join("thermoflow");
    }
    if let Some(h) = std::env::var_os("HOME") {
        return PathBuf::from(h).join(".cache").join("thermoflow");
    }
    std::env::temp_dir().join("thermoflow")
}

/// Returns the demo campaign's directory, generating it when the cache lacks it.
pub fn ensure_demo() -> Result<PathBuf> {
    let cfg = config();
    let dir = cache_dir().join(format!("demo-{}-{:016x}", synth::GENERATOR_VERSION, cfg.fingerprint()));
    if dir.join("campaign.toml").is_file() {
        return Ok(dir);
    }
    let tmp = dir.with_extension(format!("tmp{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    eprintln!("generating the demo campaign in {} …", dir.display());
    synth::write_campaign(&tmp, &cfg).map_err(|e| Error::output(&tmp, e))?;
    match std::fs::rename(&tmp, &dir) {
        Ok(()) => Ok(dir),
        Err(_) if dir.join("campaign.toml").is_file() => {
            let _ = std::fs::remove_dir_all(&tmp);
            Ok(dir)
        }
        Err(e) => Err(Error::output(&dir, e)),
    }
}
