"""raw → temperature against an independent numpy port of Thermimage's raw2temp (R package
Thermimage 4.1.3, `raw2temp`, written out term by term, IR window included), over a grid of
raw counts, emissivity 0.5–1, distance 0.5–50 m, RH 0.1–0.95, object temperatures −20…120 °C."""
import itertools
import json

import numpy as np

from conftest import thermoflow

C = dict(planck_r1=21106.77, planck_r2=0.012545258, planck_b=1501.0, planck_f=1.0, planck_o=-7340.0,
         atm_alpha1=0.006569, atm_alpha2=0.01262, atm_beta1=-0.002276, atm_beta2=-0.00667, atm_x=1.9)


def raw2temp(raw, E, OD, RTemp, ATemp, IRWTemp, IRT, RH, PR1, PB, PF, PO, PR2, ATA1, ATA2, ATB1, ATB2, ATX):
    """Thermimage::raw2temp (RH in percent, temperatures in °C)."""
    emiss_wind = 1 - IRT
    refl_wind = 0
    h2o = (RH / 100) * np.exp(1.5587 + 0.06939 * ATemp - 0.00027816 * ATemp ** 2 + 0.00000068455 * ATemp ** 3)
    tau1 = ATX * np.exp(-np.sqrt(OD / 2) * (ATA1 + ATB1 * np.sqrt(h2o))) + (1 - ATX) * np.exp(-np.sqrt(OD / 2) * (ATA2 + ATB2 * np.sqrt(h2o)))
    tau2 = tau1
    raw_refl1 = PR1 / (PR2 * (np.exp(PB / (RTemp + 273.15)) - PF)) - PO
    raw_refl1_attn = (1 - E) / E * raw_refl1
    raw_atm1 = PR1 / (PR2 * (np.exp(PB / (ATemp + 273.15)) - PF)) - PO
    raw_atm1_attn = (1 - tau1) / E / tau1 * raw_atm1
    raw_wind = PR1 / (PR2 * (np.exp(PB / (IRWTemp + 273.15)) - PF)) - PO
    raw_wind_attn = emiss_wind / E / tau1 / IRT * raw_wind
    raw_refl2 = raw_refl1
    raw_refl2_attn = refl_wind / E / tau1 / IRT / tau2 * raw_refl2
    raw_atm2 = raw_atm1
    raw_atm2_attn = (1 - tau2) / E / tau1 / IRT / tau2 * raw_atm2
    raw_obj = raw / E / tau1 / IRT / tau2 - raw_atm1_attn - raw_atm2_attn - raw_wind_attn - raw_refl1_attn - raw_refl2_attn
    return PB / np.log(PR1 / (PR2 * (raw_obj + PO)) + PF) - 273.15


def planck_raw(t_c):
    return C["planck_r1"] / (C["planck_r2"] * (np.exp(C["planck_b"] / (t_c + 273.15)) - C["planck_f"])) - C["planck_o"]


def test_grid_against_numpy_thermimage(tmp_path):
    cases, expect = [], []
    # Raw counts spanning black bodies at −20…120 °C (and beyond, through the inversion).
    raws = planck_raw(np.linspace(-20, 120, 15))
    for raw, E, OD, RH, (RT, AT), (IRT, IRWT) in itertools.product(
            raws, [0.5, 0.7, 0.9, 1.0], [0.5, 3.0, 12.0, 50.0], [0.1, 0.5, 0.95],
            [(20.0, 20.0), (-5.0, 10.0), (35.0, 28.0)], [(1.0, 20.0), (0.96, 25.0)]):
        t = raw2temp(raw, E, OD, RT, AT, IRWT, IRT, RH * 100, C["planck_r1"], C["planck_b"], C["planck_f"], C["planck_o"],
                     C["planck_r2"], C["atm_alpha1"], C["atm_alpha2"], C["atm_beta1"], C["atm_beta2"], C["atm_x"])
        cases.append(dict(raw=float(raw), emissivity=E, distance_m=OD, reflected_c=RT, atmosphere_c=AT, relative_humidity=RH,
                          ir_window_c=IRWT, ir_window_transmission=IRT))
        expect.append(t)
    f = tmp_path / "batch.json"
    f.write_text(json.dumps({"constants": C, "model": "two-path", "cases": cases}))
    ours = json.loads(thermoflow("thermal", "batch", f).stdout)["temperature_c"]
    expect = np.array(expect)
    defined = np.isfinite(expect)
    got = np.array([np.nan if t is None else t for t in ours])
    # Where numpy has no finite temperature we must report null (never NaN), and vice versa.
    assert np.array_equal(np.isfinite(got), defined)
    worst = np.abs(got[defined] - expect[defined]).max()
    print(f"{defined.sum()} cases, max |ΔT| = {worst:.2e} K")
    assert defined.sum() > 0.9 * len(cases)
    assert worst <= 1e-3
