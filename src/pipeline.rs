//! Pipeline specs (`pipelines/*.toml`): parsed with serde, then validated into
//! [`StageParams`] before any dataflow is built. Errors name the file and the dotted key.
use crate::error::{Error, Result};
use crate::process::{OccluderScope, Sampling, StageParams};
use serde::Deserialize;
use std::path::Path;
use thermoflow_operators::clustering::{ClusterParams, MergeParams};
use thermoflow_operators::fusion::Fusion;
use thermoflow_operators::selection::SelectionParams;
use thermoflow_operators::visibility::{Occluders, VisibilityParams};

/// The default pipeline's name.
pub const DEFAULT_PIPELINE: &str = "trimodal-360";

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct SpecFile {
    name: Option<String>,
    #[serde(default)]
    visibility: VisibilitySections,
    #[serde(default)]
    sampling: SamplingFile,
    #[serde(default)]
    fusion: FusionFile,
    #[serde(default)]
    elements: ElementsFile,
    #[serde(default)]
    registration: RegistrationFile,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RegistrationFile {
    /// Self-calibrate the head per room and register with it.
    head: Option<bool>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct FusionFile {
    rgb: Option<String>,
    tir: Option<String>,
}

fn fusion(path: &Path, key: &str, v: Option<&str>) -> Result<Fusion> {
    match v {
        None | Some("off") => Ok(Fusion::Off),
        Some("best") => Ok(Fusion::Best),
        Some("median") => Ok(Fusion::Median),
        Some(o) => Err(Error::input(path, format!("fusion.{key} = \"{o}\": expected \"off\", \"best\" or \"median\""))),
    }
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct ElementsFile {
    #[serde(default)]
    selection: SelectionFile,
    #[serde(default)]
    clustering: ClusteringFile,
    #[serde(default)]
    merge: MergeFile,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct MergeFile {
    gap_m: Option<Threshold>,
    max_dt_k: Option<f64>,
    absorb_m: Option<Threshold>,
}

/// A threshold: a number, or "off" to disable the test.
#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
enum Threshold {
    Value(f64),
    Word(String),
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct SelectionFile {
    hot_delta_k: Option<Threshold>,
    cold_delta_k: Option<Threshold>,
    hot_min_c: Option<Threshold>,
    cold_max_c: Option<Threshold>,
    neighbourhood_radius_m: Option<f64>,
    z_min_m: Option<Threshold>,
    z_max_m: Option<Threshold>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct ClusteringFile {
    radius_m: Option<f64>,
    min_points: Option<i64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct SamplingFile {
    method: Option<String>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct VisibilitySections {
    rgb: Option<VisibilityFile>,
    tir: Option<VisibilityFile>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct VisibilityFile {
    splat_scale: Option<f64>,
    max_splat_px: Option<f64>,
    abs_tolerance_m: Option<f64>,
    rel_tolerance: Option<f64>,
    gradient_tolerance: Option<f64>,
    max_edge_spacings: Option<f64>,
    silhouette_spacings: Option<f64>,
    skirts: Option<bool>,
    backface_sin: Option<Threshold>,
    normal_tolerance: Option<f64>,
    occlusion: Option<bool>,
    occluders: Option<String>,
    scope: Option<String>,
    spacing_tolerance: Option<f64>,
}

/// A validated pipeline.
#[derive(Debug, Clone, PartialEq)]
pub struct Pipeline {
    /// Name recorded in run.json.
    pub name: String,
    /// Stage parameters.
    pub params: StageParams,
}

impl Default for Pipeline {
    fn default() -> Self {
        Pipeline { name: DEFAULT_PIPELINE.into(), params: StageParams::default() }
    }
}

fn visibility(path: &Path, key: &str, f: Option<VisibilityFile>) -> Result<(VisibilityParams, OccluderScope)> {
    let d = VisibilityParams::default();
    let Some(f) = f else { return Ok((d, OccluderScope::default())) };
    let scope = match f.scope.as_deref() {
        None | Some("scan") => OccluderScope::Scan,
        Some("room") => OccluderScope::Room,
        Some(o) => return Err(Error::input(path, format!("{key}.scope = \"{o}\": expected \"scan\" or \"room\""))),
    };
    let check =
        |name: &str, v: Option<f64>, default: f64, lo: f64, hi: f64| range(path, &format!("{key}.{name}"), v.unwrap_or(default), lo, hi);
    let occluders = match f.occluders.as_deref() {
        None => d.occluders,
        Some("mesh") => Occluders::Mesh,
        Some("splat") => Occluders::Splat,
        Some(o) => return Err(Error::input(path, format!("{key}.occluders = \"{o}\": expected \"mesh\" or \"splat\""))),
    };
    Ok((
        VisibilityParams {
            occlusion: f.occlusion.unwrap_or(d.occlusion),
            skirts: f.skirts.unwrap_or(d.skirts),
            normal_tolerance: check("normal_tolerance", f.normal_tolerance, d.normal_tolerance, 0.0, 100.0)?,
            backface_sin: threshold(path, &format!("{key}.backface_sin"), f.backface_sin, d.backface_sin, -1.0, 1.0)?,
            occluders,
            gradient_tolerance: check("gradient_tolerance", f.gradient_tolerance, d.gradient_tolerance, 0.0, 100.0)?,
            silhouette_spacings: check("silhouette_spacings", f.silhouette_spacings, d.silhouette_spacings, 0.0, 10.0)?,
            max_edge_spacings: check("max_edge_spacings", f.max_edge_spacings, d.max_edge_spacings, 1.0, 1000.0)?,
            splat_scale: check("splat_scale", f.splat_scale, d.splat_scale, 0.0, 10.0)?,
            max_splat_px: check("max_splat_px", f.max_splat_px, d.max_splat_px, 0.5, 64.0)?,
            abs_tolerance_m: check("abs_tolerance_m", f.abs_tolerance_m, d.abs_tolerance_m, 0.0, 10.0)?,
            rel_tolerance: check("rel_tolerance", f.rel_tolerance, d.rel_tolerance, 0.0, 1.0)?,
            spacing_tolerance: check("spacing_tolerance", f.spacing_tolerance, d.spacing_tolerance, 0.0, 100.0)?,
        },
        scope,
    ))
}

fn range(path: &Path, key: &str, v: f64, lo: f64, hi: f64) -> Result<f64> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(v)
    } else {
        Err(Error::input(path, format!("{key} = {v} is out of range [{lo}, {hi}]")))
    }
}

fn threshold(path: &Path, key: &str, t: Option<Threshold>, default: Option<f64>, lo: f64, hi: f64) -> Result<Option<f64>> {
    match t {
        None => Ok(default),
        Some(Threshold::Value(v)) => range(path, key, v, lo, hi).map(Some),
        Some(Threshold::Word(w)) if w == "off" => Ok(None),
        Some(Threshold::Word(w)) => Err(Error::input(path, format!("{key} = \"{w}\": expected a number or \"off\""))),
    }
}

fn elements(path: &Path, f: ElementsFile) -> Result<(SelectionParams, ClusterParams, MergeParams)> {
    let (ds, dc) = (SelectionParams::default(), ClusterParams::default());
    let s = f.selection;
    let k = |name: &str| format!("elements.selection.{name}");
    let selection = SelectionParams {
        hot_delta_k: threshold(path, &k("hot_delta_k"), s.hot_delta_k, ds.hot_delta_k, 0.01, 1000.0)?,
        cold_delta_k: threshold(path, &k("cold_delta_k"), s.cold_delta_k, ds.cold_delta_k, 0.01, 1000.0)?,
        hot_min_c: threshold(path, &k("hot_min_c"), s.hot_min_c, ds.hot_min_c, -273.15, 2000.0)?,
        cold_max_c: threshold(path, &k("cold_max_c"), s.cold_max_c, ds.cold_max_c, -273.15, 2000.0)?,
        neighbourhood_radius_m: range(
            path,
            &k("neighbourhood_radius_m"),
            s.neighbourhood_radius_m.unwrap_or(ds.neighbourhood_radius_m),
            0.05,
            50.0,
        )?,
        z_min_m: threshold(path, &k("z_min_m"), s.z_min_m, ds.z_min_m, -1e4, 1e4)?,
        z_max_m: threshold(path, &k("z_max_m"), s.z_max_m, ds.z_max_m, -1e4, 1e4)?,
    };
    let c = f.clustering;
    let min_points = c.min_points.unwrap_or(dc.min_points as i64);
    if !(1..=1_000_000_000).contains(&min_points) {
        return Err(Error::input(path, format!("elements.clustering.min_points = {min_points} is out of range [1, 1000000000]")));
    }
    let clustering = ClusterParams {
        radius_m: range(path, "elements.clustering.radius_m", c.radius_m.unwrap_or(dc.radius_m), 0.001, 10.0)?,
        min_points: min_points as usize,
    };
    let dm = MergeParams::default();
    let merge = MergeParams {
        gap_m: threshold(path, "elements.merge.gap_m", f.merge.gap_m, dm.gap_m, 0.001, 10.0)?,
        max_dt_k: range(path, "elements.merge.max_dt_k", f.merge.max_dt_k.unwrap_or(dm.max_dt_k), 0.0, 1000.0)?,
        absorb_m: threshold(path, "elements.merge.absorb_m", f.merge.absorb_m, dm.absorb_m, 0.001, 10.0)?,
        small_points: clustering.min_points,
    };
    Ok((selection, clustering, merge))
}

/// Reads and validates a pipeline spec.
pub fn read_pipeline(path: &Path) -> Result<Pipeline> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::input(path, e))?;
    let f: SpecFile = toml::from_str(&text).map_err(|e| Error::input(path, format!("invalid pipeline spec: {}", e.message())))?;
    Ok(Pipeline {
        name: f.name.unwrap_or_else(|| path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()),
        params: {
            let (rgb_visibility, rgb_scope) = visibility(path, "visibility.rgb", f.visibility.rgb)?;
            let (tir_visibility, tir_scope) = visibility(path, "visibility.tir", f.visibility.tir)?;
            let sampling = match f.sampling.method.as_deref() {
                None | Some("nearest") => Sampling::Nearest,
                Some("bilinear") => Sampling::Bilinear,
                Some(o) => return Err(Error::input(path, format!("sampling.method = \"{o}\": expected \"nearest\" or \"bilinear\""))),
            };
            let (selection, clustering, merge) = elements(path, f.elements)?;
            let rgb_fusion = fusion(path, "rgb", f.fusion.rgb.as_deref())?;
            let tir_fusion = fusion(path, "tir", f.fusion.tir.as_deref())?;
            StageParams {
                rgb_visibility,
                tir_visibility,
                rgb_scope,
                tir_scope,
                sampling,
                rgb_fusion,
                tir_fusion,
                selection,
                clustering,
                merge,
                register_head: f.registration.head.unwrap_or(false),
            }
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_shipped_spec_is_valid() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines");
        let mut n = 0;
        for e in std::fs::read_dir(dir).unwrap() {
            let path = e.unwrap().path();
            if path.extension().is_some_and(|x| x == "toml") {
                let p = read_pipeline(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                assert_eq!(p.name, path.file_stem().unwrap().to_string_lossy());
                n += 1;
            }
        }
        assert!(n >= 2);
    }

    #[test]
    fn shipped_spec_equals_the_defaults() {
        let p = read_pipeline(&Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines/trimodal-360.toml")).unwrap();
        assert_eq!(p, Pipeline::default());
    }

    #[test]
    fn errors_name_file_and_key() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("p.toml");
        std::fs::write(&f, "[visibility.tir]\nrel_tolerance = 3.0\n").unwrap();
        let e = read_pipeline(&f).unwrap_err().to_string();
        assert!(e.contains("p.toml") && e.contains("visibility.tir.rel_tolerance"), "{e}");
        std::fs::write(&f, "[visibility.tir]\nsplat = 1.0\n").unwrap();
        let e = read_pipeline(&f).unwrap_err().to_string();
        assert!(e.contains("p.toml") && e.contains("splat"), "{e}");
    }
}
