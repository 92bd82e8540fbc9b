//! FLIR radiometry (DESIGN §5): raw counts ↔ object temperature for the `two-path`
//! model (Thermimage `raw2temp` without IR window) and the seed's `single-path` model.
//! Formulas work in kelvin; °C appears only at the edges ([`Celsius`]).
//!
//! ```
//! use thermoflow_operators::radiometry::*;
//! let p = PlanckConstants { r1: 21106.77, r2: 0.012545258, b: 1501.0, f: 1.0, o: -7340.0 };
//! let a = AtmosphereConstants { alpha1: 0.006569, alpha2: 0.01262, beta1: -0.002276, beta2: -0.00667, x: 1.9 };
//! let s = Scene { emissivity: 0.95, reflected: Celsius(20.0).into(), atmosphere: Celsius(20.0).into(), relative_humidity: 0.5 };
//! let m = Radiometry { planck: p, atmosphere: a, model: AtmosphereModel::TwoPath };
//! let raw = m.temperature_to_raw(Celsius(35.0).into(), 3.0, &s).unwrap();
//! let t = m.raw_to_temperature(raw, 3.0, &s).unwrap();
//! assert!((Celsius::from(t).0 - 35.0).abs() < 1e-9);
//! ```

/// Absolute temperature in kelvin.
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd, serde::Serialize)]
pub struct Kelvin(pub f64);
/// Temperature in degrees Celsius (files, tables, display).
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd)]
pub struct Celsius(pub f64);

/// 0 °C in kelvin.
pub const ZERO_CELSIUS_K: f64 = 273.15;

impl From<Celsius> for Kelvin {
    fn from(c: Celsius) -> Self {
        Kelvin(c.0 + ZERO_CELSIUS_K)
    }
}
impl From<Kelvin> for Celsius {
    fn from(k: Kelvin) -> Self {
        Celsius(k.0 - ZERO_CELSIUS_K)
    }
}

/// Planck constants of a radiometric camera (seed: R = r1, J1 = r2, J0 = o).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PlanckConstants {
    /// R1.
    pub r1: f64,
    /// R2 (global gain J1).
    pub r2: f64,
    /// B.
    pub b: f64,
    /// F.
    pub f: f64,
    /// O (global offset J0).
    pub o: f64,
}

impl PlanckConstants {
    /// Raw signal of a black body at `t`.
    #[inline]
    pub fn radiance(&self, t: Kelvin) -> f64 {
        self.r1 / (self.r2 * ((self.b / t.0).exp() - self.f)) - self.o
    }

    /// Black-body temperature of a raw signal; `None` where no finite positive temperature exists.
    #[inline]
    pub fn temperature(&self, s: f64) -> Option<Kelvin> {
        let denom = self.r2 * (s + self.o);
        if !(denom > 0.0) {
            return None;
        }
        let arg = self.r1 / denom + self.f;
        if !(arg > 1.0) || !arg.is_finite() {
            return None;
        }
        let t = self.b / arg.ln();
        (t.is_finite() && t > 0.0).then_some(Kelvin(t))
    }
}

/// Atmospheric transmission constants (per camera, never hard-coded).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct AtmosphereConstants {
    /// α1.
    pub alpha1: f64,
    /// α2.
    pub alpha2: f64,
    /// β1.
    pub beta1: f64,
    /// β2.
    pub beta2: f64,
    /// X.
    pub x: f64,
}

/// Which transmission formula (DESIGN §5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub enum AtmosphereModel {
    /// FLIR / Thermimage: τ = τ1·τ2 with each path d/2.
    #[default]
    TwoPath,
    /// The seed's Eqs. 5–10: one path of length d.
    SinglePath,
}

/// An external IR window between camera and scene (Thermimage's IRT, IRWTemp; its
/// reflection is taken as zero, as Thermimage does).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct IrWindow {
    /// Transmission, (0, 1].
    pub transmission: f64,
    /// Window temperature.
    pub temperature: Kelvin,
}

/// The scene parameters that apply to a point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scene {
    /// Object emissivity, (0, 1].
    pub emissivity: f64,
    /// Reflected apparent temperature.
    pub reflected: Kelvin,
    /// Atmosphere temperature.
    pub atmosphere: Kelvin,
    /// Relative humidity as a fraction, 0..1.
    pub relative_humidity: f64,
}

impl Scene {
    /// The same scene seen through an IR window.
    pub fn with_window(self, window: IrWindow) -> WindowedScene {
        WindowedScene { scene: self, window }
    }
}

/// A scene seen through an IR window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowedScene {
    /// The scene.
    pub scene: Scene,
    /// The window.
    pub window: IrWindow,
}

/// A camera's radiometric model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Radiometry {
    /// Planck constants.
    pub planck: PlanckConstants,
    /// Atmospheric constants.
    pub atmosphere: AtmosphereConstants,
    /// Transmission formula.
    pub model: AtmosphereModel,
}

/// Water vapour content H from relative humidity (fraction) and atmosphere temperature
/// (°C in the polynomial, as Thermimage and FLIR's tools).
#[inline]
pub fn water_vapour(relative_humidity: f64, atmosphere: Kelvin) -> f64 {
    let ta = Celsius::from(atmosphere).0;
    relative_humidity * (1.5587 + 0.06939 * ta - 0.00027816 * ta * ta + 0.00000068455 * ta * ta * ta).exp()
}

/// The terms of a scene shared by all its points (see [`Radiometry::scene_terms`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneTerms {
    sqrt_h: f64,
    s_atm: f64,
    s_refl: f64,
}

/// The per-(distance, scene) terms of the inversion, computed once and reused.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transmission {
    /// Total transmission τ.
    pub tau: f64,
    s_atm: f64,
    s_refl: f64,
    emissivity: f64,
}

impl Radiometry {
    /// Thermimage's full `raw2temp` with an IR window (the path halves τ1, τ2 on either side of
    /// the window; two-path model only: single-path has no window form and ignores it).
    pub fn raw_to_temperature_windowed(&self, raw: f64, distance_m: f64, ws: &WindowedScene) -> Option<Kelvin> {
        let (t1, t2, s_atm, s_refl, s_wind) = self.window_terms(distance_m, ws);
        let e = ws.scene.emissivity;
        let irt = ws.window.transmission;
        let s_obj = raw / e / t1 / irt / t2
            - (1.0 - t1) / e / t1 * s_atm
            - (1.0 - t2) / e / t1 / irt / t2 * s_atm
            - (1.0 - irt) / e / t1 / irt * s_wind
            - (1.0 - e) / e * s_refl;
        self.planck.temperature(s_obj)
    }

    /// Inverse of [`Self::raw_to_temperature_windowed`].
    pub fn temperature_to_raw_windowed(&self, t: Kelvin, distance_m: f64, ws: &WindowedScene) -> Option<f64> {
        let (t1, t2, s_atm, s_refl, s_wind) = self.window_terms(distance_m, ws);
        let e = ws.scene.emissivity;
        let irt = ws.window.transmission;
        let inner = self.planck.radiance(t)
            + (1.0 - t1) / e / t1 * s_atm
            + (1.0 - t2) / e / t1 / irt / t2 * s_atm
            + (1.0 - irt) / e / t1 / irt * s_wind
            + (1.0 - e) / e * s_refl;
        let raw = inner * e * t1 * irt * t2;
        raw.is_finite().then_some(raw)
    }

    fn window_terms(&self, distance_m: f64, ws: &WindowedScene) -> (f64, f64, f64, f64, f64) {
        let a = &self.atmosphere;
        let sc = &ws.scene;
        let h = water_vapour(sc.relative_humidity, sc.atmosphere).sqrt();
        let path = |len: f64| {
            let sq = len.max(0.0).sqrt();
            a.x * (-sq * (a.alpha1 + a.beta1 * h)).exp() + (1.0 - a.x) * (-sq * (a.alpha2 + a.beta2 * h)).exp()
        };
        let t1 = path(distance_m / 2.0);
        (t1, t1, self.planck.radiance(sc.atmosphere), self.planck.radiance(sc.reflected), self.planck.radiance(ws.window.temperature))
    }
}

impl Radiometry {
    /// Transmission and background signals for a point at `distance_m`.
    pub fn transmission(&self, distance_m: f64, scene: &Scene) -> Transmission {
        self.transmission_with(distance_m, &self.scene_terms(scene), scene.emissivity)
    }

    /// The terms of a scene that do not depend on distance or emissivity (water vapour, the
    /// atmosphere's and the reflected radiance): computed once for many points.
    pub fn scene_terms(&self, scene: &Scene) -> SceneTerms {
        SceneTerms {
            sqrt_h: water_vapour(scene.relative_humidity, scene.atmosphere).sqrt(),
            s_atm: self.planck.radiance(scene.atmosphere),
            s_refl: self.planck.radiance(scene.reflected),
        }
    }

    /// [`Self::transmission`] with the scene's terms precomputed (the same values).
    pub fn transmission_with(&self, distance_m: f64, terms: &SceneTerms, emissivity: f64) -> Transmission {
        let a = &self.atmosphere;
        let h = terms.sqrt_h;
        let path = |len: f64| {
            let sq = len.max(0.0).sqrt();
            a.x * (-sq * (a.alpha1 + a.beta1 * h)).exp() + (1.0 - a.x) * (-sq * (a.alpha2 + a.beta2 * h)).exp()
        };
        let tau = match self.model {
            AtmosphereModel::TwoPath => {
                let t1 = path(distance_m / 2.0);
                t1 * t1
            }
            AtmosphereModel::SinglePath => path(distance_m),
        };
        Transmission { tau, s_atm: terms.s_atm, s_refl: terms.s_refl, emissivity }
    }

    /// Object temperature from a raw count with precomputed terms; `None` where undefined.
    #[inline]
    pub fn raw_to_temperature_with(&self, raw: f64, tr: &Transmission) -> Option<Kelvin> {
        let (e, tau) = (tr.emissivity, tr.tau);
        let s_obj = (raw - (1.0 - tau) * tr.s_atm - (1.0 - e) * tau * tr.s_refl) / (e * tau);
        self.planck.temperature(s_obj)
    }

    /// Whether the object temperatures of two raw counts `lo ≤ raw ≤ hi` seen through `tr`
    /// surely differ by less than `limit` kelvin, decided without their logarithms from the
    /// temperature `t_raw` of `raw`; `false` where it cannot tell (then compute both).
    ///
    /// With u = s_obj + O (so u·e·τ = count − (1 − τ)·S_atm − (1 − e)·τ·S_refl + O·e·τ, linear
    /// in the count), A = R1/R2, g(u) = ln(A/u + F) and T = B/g:
    /// |T'(u)| = B·A / (u·(A + F·u)·g(u)²) ≤ B / (u·g(u)²) for F ≥ 0. Where the counts span at
    /// most a quarter of u_raw, every u between them is ≥ ¾·u_raw, and g, falling with u, is
    /// ≥ g(u_raw) + ln 0.8 ≥ 0.7768·g(u_raw) when g(u_raw) = B/t_raw ≥ 1; so
    /// |T(hi) − T(lo)| ≤ 2.21 · t_raw² · (hi − lo) / (B · u_raw·e·τ). The test takes 3 for 2.21.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    pub fn spread_surely_below(&self, lo: f64, hi: f64, raw: f64, t_raw: Kelvin, tr: &Transmission, limit: f64) -> bool {
        let p = &self.planck;
        let (e, tau) = (tr.emissivity, tr.tau);
        let et = e * tau;
        // u_raw · e · τ.
        let w = raw - (1.0 - tau) * tr.s_atm - (1.0 - e) * tau * tr.s_refl + p.o * et;
        let (span, t) = (hi - lo, t_raw.0);
        p.r1 > 0.0
            && p.r2 > 0.0
            && p.b > 0.0
            && p.f >= 0.0
            && et > 0.0
            && lo <= raw
            && raw <= hi
            && 4.0 * span <= w
            && t > 0.0
            && t <= p.b
            && 3.0 * t * t * span < limit * p.b * w
    }

    /// A 65,536-entry table raw count → object temperature for one distance and scene (the
    /// per-point path computes the same values; use it when both are constant over a scan).
    pub fn lookup_table(&self, distance_m: f64, scene: &Scene) -> Vec<Option<Kelvin>> {
        let tr = self.transmission(distance_m, scene);
        (0..=u16::MAX).map(|raw| self.raw_to_temperature_with(raw as f64, &tr)).collect()
    }

    /// Object temperature of a raw count seen at `distance_m`.
    pub fn raw_to_temperature(&self, raw: f64, distance_m: f64, scene: &Scene) -> Option<Kelvin> {
        self.raw_to_temperature_with(raw, &self.transmission(distance_m, scene))
    }

    /// The raw signal an object at `t` produces at `distance_m` (inverse of the above).
    pub fn temperature_to_raw(&self, t: Kelvin, distance_m: f64, scene: &Scene) -> Option<f64> {
        let tr = self.transmission(distance_m, scene);
        let s_obj = self.planck.radiance(t);
        let e = tr.emissivity;
        let s = e * tr.tau * s_obj + (1.0 - e) * tr.tau * tr.s_refl + (1.0 - tr.tau) * tr.s_atm;
        s.is_finite().then_some(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model(m: AtmosphereModel) -> Radiometry {
        Radiometry {
            planck: PlanckConstants { r1: 21106.77, r2: 0.012545258, b: 1501.0, f: 1.0, o: -7340.0 },
            atmosphere: AtmosphereConstants { alpha1: 0.006569, alpha2: 0.01262, beta1: -0.002276, beta2: -0.00667, x: 1.9 },
            model: m,
        }
    }

    /// Thermimage's raw2temp written out term by term (IRT = 1, no window).
    fn thermimage_raw2temp(raw: f64, e: f64, od: f64, rtemp: f64, atemp: f64, rh_percent: f64) -> f64 {
        let (r1, r2, b, f, o) = (21106.77, 0.012545258, 1501.0, 1.0, -7340.0);
        let (ata1, ata2, atb1, atb2, atx) = (0.006569_f64, 0.01262, -0.002276, -0.00667, 1.9);
        let h2o = (rh_percent / 100.0) * (1.5587 + 0.06939 * atemp - 0.00027816 * atemp.powi(2) + 0.00000068455 * atemp.powi(3)).exp();
        let tau1 = atx * (-(od / 2.0).sqrt() * (ata1 + atb1 * h2o.sqrt())).exp()
            + (1.0 - atx) * (-(od / 2.0).sqrt() * (ata2 + atb2 * h2o.sqrt())).exp();
        let tau2 = tau1;
        let raw_refl1 = r1 / (r2 * ((b / (rtemp + 273.15)).exp() - f)) - o;
        let raw_refl1_attn = (1.0 - e) / e * raw_refl1;
        let raw_atm1 = r1 / (r2 * ((b / (atemp + 273.15)).exp() - f)) - o;
        let raw_atm1_attn = (1.0 - tau1) / e / tau1 * raw_atm1;
        let raw_atm2_attn = (1.0 - tau2) / e / tau1 / tau2 * raw_atm1;
        let raw_obj = raw / e / tau1 / tau2 - raw_atm1_attn - raw_atm2_attn - raw_refl1_attn;
        b / (r1 / (r2 * (raw_obj + o)) + f).ln() - 273.15
    }

    #[test]
    fn matches_thermimage_formula() {
        let m = model(AtmosphereModel::TwoPath);
        for raw in [12000.0, 15000.0, 18000.0, 25000.0] {
            for (e, d, rh) in [(0.95, 1.0, 50.0), (0.6, 20.0, 90.0), (0.9, 0.5, 10.0)] {
                let scene = Scene {
                    emissivity: e,
                    reflected: Celsius(22.0).into(),
                    atmosphere: Celsius(18.0).into(),
                    relative_humidity: rh / 100.0,
                };
                let ours = Celsius::from(m.raw_to_temperature(raw, d, &scene).unwrap()).0;
                let theirs = thermimage_raw2temp(raw, e, d, 22.0, 18.0, rh);
                assert!((ours - theirs).abs() < 1e-9, "{raw} {e} {d}: {ours} vs {theirs}");
            }
        }
    }

    #[test]
    fn round_trip_both_models() {
        for mm in [AtmosphereModel::TwoPath, AtmosphereModel::SinglePath] {
            let m = model(mm);
            let scene =
                Scene { emissivity: 0.7, reflected: Celsius(25.0).into(), atmosphere: Celsius(15.0).into(), relative_humidity: 0.8 };
            for tc in [-20.0, 0.0, 20.0, 60.0, 120.0] {
                for d in [0.5, 5.0, 50.0] {
                    let raw = m.temperature_to_raw(Celsius(tc).into(), d, &scene).unwrap();
                    let back = Celsius::from(m.raw_to_temperature(raw, d, &scene).unwrap()).0;
                    assert!((back - tc).abs() < 1e-6, "{mm:?} {tc} {d}: {back}");
                }
            }
        }
    }

    #[test]
    fn window_form_reduces_and_matches_thermimage_example() {
        let m = model(AtmosphereModel::TwoPath);
        let scene = Scene { emissivity: 0.95, reflected: Celsius(20.0).into(), atmosphere: Celsius(20.0).into(), relative_humidity: 0.5 };
        // Thermimage README: raw2temp(17994.06, E=0.95, OD=1, RTemp=20, ATemp=20, IRWTemp=20,
        // IRT=0.96, RH=50, PR1=21106.77, PB=1501, PF=1, PO=-7340, PR2=0.012545258) = 23.31223
        let ws = scene.with_window(IrWindow { transmission: 0.96, temperature: Celsius(20.0).into() });
        let t = Celsius::from(m.raw_to_temperature_windowed(17994.06, 1.0, &ws).unwrap()).0;
        assert!((t - 23.31223).abs() < 5e-6, "{t}");
        let raw = m.temperature_to_raw_windowed(Celsius(t).into(), 1.0, &ws).unwrap();
        assert!((raw - 17994.06).abs() < 1e-6);
        // IRT = 1 is the plain two-path form.
        let clear = scene.with_window(IrWindow { transmission: 1.0, temperature: Celsius(35.0).into() });
        for raw in [15000.0, 19000.0, 30000.0] {
            let a = m.raw_to_temperature_windowed(raw, 7.0, &clear).unwrap().0;
            let b = m.raw_to_temperature(raw, 7.0, &scene).unwrap().0;
            assert!((a - b).abs() < 1e-9);
        }
    }

    #[test]
    fn lookup_table_equals_per_point_path() {
        let m = model(AtmosphereModel::TwoPath);
        let scene = Scene { emissivity: 0.9, reflected: Celsius(21.0).into(), atmosphere: Celsius(19.0).into(), relative_humidity: 0.6 };
        let lut = m.lookup_table(3.0, &scene);
        for raw in [0u16, 7340, 9000, 15000, 18000, 40000, 65535] {
            assert_eq!(lut[raw as usize], m.raw_to_temperature(raw as f64, 3.0, &scene), "{raw}");
        }
    }

    proptest::proptest! {
        /// Where the spread test says "below", the exact spread is below (counts near and far
        /// from each other, the constants of three cameras, emissivities down to 0.3, 0.5–30 m);
        /// and it says so for the spans of a noisy, edge-free neighbourhood (≤ 30 counts
        /// between 0 and 60 °C, spreads below a quarter of the limit), so that it spares the
        /// logarithms it is for.
        #[test]
        fn spread_test_is_sound_and_clears_noise(
            lo in 7400.0f64..60000.0,
            span in proptest::prop_oneof![0.0f64..30.0, 0.0f64..20000.0],
            at in 0.0f64..=1.0,
            e in 0.3f64..1.0,
            d in 0.5f64..30.0,
            planck in 0usize..3,
            limit in proptest::prop_oneof![proptest::strategy::Just(1.0f64), 0.01f64..5.0],
        ) {
            let mut m = model(AtmosphereModel::TwoPath);
            m.planck = [
                m.planck,
                PlanckConstants { r1: 14364.633, r2: 0.026311325, b: 1385.4, f: 1.0, o: -5753.0 },
                PlanckConstants { r1: 17096.453, r2: 0.046642166, b: 1428.0, f: 1.5, o: -1211.0 },
            ][planck];
            let hi = (lo + span).min(65535.0);
            let raw = lo + at * (hi - lo);
            let scene = Scene { emissivity: e, reflected: Celsius(20.0).into(), atmosphere: Celsius(18.0).into(), relative_humidity: 0.5 };
            let tr = m.transmission(d, &scene);
            let t = |r: f64| m.raw_to_temperature_with(r, &tr);
            if let (Some(t_lo), Some(t_hi), Some(t_raw)) = (t(lo), t(hi), t(raw)) {
                let exact = t_hi.0 - t_lo.0;
                let below = m.spread_surely_below(lo, hi, raw, t_raw, &tr, limit);
                proptest::prop_assert!(!below || exact < limit, "said below {limit} for a spread of {exact}");
                let celsius = Celsius::from(t_raw).0;
                // The bound is about 3 (1 + F·u·R2/R1) times the spread it bounds (≤ 3.3 for
                // these constants): it clears what lies well below the limit, not all below it
                // (30 counts of a cold scene are 0.43 K for the second camera, bounded by 1.3 K).
                if hi - lo <= 30.0 && (0.0..=60.0).contains(&celsius) && e >= 0.5 && limit == 1.0 && exact < 0.25 * limit {
                    proptest::prop_assert!(below, "a {}-count span at {celsius} °C not cleared (spread {exact})", hi - lo);
                }
            }
        }
    }

    #[test]
    fn spread_test_refuses_what_it_cannot_bound() {
        let m = model(AtmosphereModel::TwoPath);
        let scene = Scene { emissivity: 0.9, reflected: Celsius(20.0).into(), atmosphere: Celsius(20.0).into(), relative_humidity: 0.5 };
        let tr = m.transmission(2.0, &scene);
        let raw = m.temperature_to_raw(Celsius(25.0).into(), 2.0, &scene).unwrap().round();
        let t = m.raw_to_temperature_with(raw, &tr).unwrap();
        assert!(m.spread_surely_below(raw - 10.0, raw + 10.0, raw, t, &tr, 1.0));
        // The count outside its neighbours' range; a span beyond a quarter of the signal; no
        // emissivity; a limit the spread may exceed.
        assert!(!m.spread_surely_below(raw + 10.0, raw + 20.0, raw, t, &tr, 1.0));
        assert!(!m.spread_surely_below(100.0, raw, raw, t, &tr, 1000.0));
        assert!(!m.spread_surely_below(raw - 10.0, raw + 10.0, raw, t, &Transmission { emissivity: 0.0, ..tr }, 1.0));
        assert!(!m.spread_surely_below(raw - 10.0, raw + 10.0, raw, t, &tr, 1e-3));
    }

    #[test]
    fn undefined_is_none_not_nan() {
        let m = model(AtmosphereModel::TwoPath);
        let scene = Scene { emissivity: 0.9, reflected: Celsius(20.0).into(), atmosphere: Celsius(20.0).into(), relative_humidity: 0.5 };
        assert_eq!(m.raw_to_temperature(0.0, 2.0, &scene), None);
        assert_eq!(m.raw_to_temperature(f64::NAN, 2.0, &scene), None);
        assert!(m.raw_to_temperature(65535.0, 2.0, &scene).is_some());
    }
}
