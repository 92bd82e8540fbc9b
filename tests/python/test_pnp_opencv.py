"""`thermoflow calibrate pnp` against OpenCV (opencv-python-headless): SQPnP followed by
Levenberg-Marquardt (ours: SQPnP + RANSAC + LM; OpenCV: solvePnP SOLVEPNP_SQPNP +
solvePnPRefineLM) on random and near-planar target sets through the calibration's lens
model; with 20 % outliers our RANSAC must land on OpenCV's inlier-only solution."""
import json
import tomllib

import cv2
import numpy as np
import pytest

from conftest import thermoflow

RNG = np.random.default_rng(20261214)


def camera_of(campaign, which):
    cal = tomllib.loads((campaign / "calibration.toml").read_text())
    c = cal["cameras"][which]
    K = np.array([[c["fx"], 0, c["cx"]], [0, c["fy"], c["cy"]], [0, 0, 1.0]])
    dist = np.array(c.get("distortion", []), dtype=float)
    assert c["model"] in ("brown-conrady", "pinhole")
    return K, dist, (c["width"], c["height"])


def rot_angle_deg(Ra, Rb):
    return np.degrees(np.arccos(np.clip((np.trace(Ra @ Rb.T) - 1) / 2, -1, 1)))


def targets(K, dist, size, n, planar, noise_px):
    rvec = RNG.normal(size=3) * 0.6
    tvec = RNG.uniform(-0.3, 0.3, 3)
    R, _ = cv2.Rodrigues(rvec)
    pts, px = [], []
    while len(pts) < n:
        # Camera-frame points over the image at 2–8 m (near-planar: one plane ± 5 mm).
        x, y = RNG.uniform(-0.45, 0.45), RNG.uniform(-0.3, 0.3)
        z = 4.0 + (RNG.normal() * 0.005 + 0.8 * x if planar else RNG.uniform(-2, 4))
        c = np.array([x * z, y * z, z])
        X = R.T @ (c - tvec)
        p, _ = cv2.projectPoints(X.reshape(1, 1, 3), rvec, tvec, K, dist)
        u, v = p.ravel()
        if 10 < u < size[0] - 10 and 10 < v < size[1] - 10:
            pts.append(X)
            px.append([u, v])
    px = np.array(px) + RNG.normal(size=(n, 2)) * noise_px
    return np.array(pts), px, R, tvec


def ours(tmp_path, campaign, which, pts, px, *extra):
    f = tmp_path / "targets.csv"
    f.write_text("target,x,y,z,u,v\n" + "".join(
        f"t{i},{float(X[0])!r},{float(X[1])!r},{float(X[2])!r},{float(p[0])!r},{float(p[1])!r}\n" for i, (X, p) in enumerate(zip(pts, px))))
    out = thermoflow("calibrate", "pnp", "--calibration", campaign / "calibration.toml", "--camera", which,
                     "--targets", f, "--json", *extra).stdout
    return json.loads(out)


def opencv(pts, px, K, dist, lm=True):
    ok, rvec, tvec = cv2.solvePnP(pts, px, K, dist, flags=cv2.SOLVEPNP_SQPNP)
    assert ok
    if lm:
        rvec, tvec = cv2.solvePnPRefineLM(pts, px, K, dist, rvec, tvec,
                                          criteria=(cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 200, 1e-15))
    proj, _ = cv2.projectPoints(pts, rvec, tvec, K, dist)
    rms = np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - px) ** 2, axis=1)))
    return cv2.Rodrigues(rvec)[0], tvec.ravel(), rms


@pytest.mark.parametrize("lm", [False, True])
@pytest.mark.parametrize("which", ["rgb", "tir"])
@pytest.mark.parametrize("planar", [False, True])
def test_pose_agrees_with_opencv(tmp_path, campaign, which, planar, lm):
    """lm=False: SQPnP alone on both sides (the object-space optimum); lm=True: both refined."""
    K, dist, size = camera_of(campaign, which)
    worst = [0.0, 0.0, 0.0]
    for trial in range(6):
        n = [6, 8, 15, 30, 60, 15][trial]
        pts, px, R_true, t_true = targets(K, dist, size, n, planar, noise_px=0.5)
        r = ours(tmp_path, campaign, which, pts, px, *([] if lm else ["--no-refine"]))
        assert not any(t["outlier"] for t in r["targets"]), r
        R_cv, t_cv, rms_cv = opencv(pts, px, K, dist, lm)
        dr = rot_angle_deg(np.array(r["rotation"]), R_cv)
        dt = np.linalg.norm(np.array(r["translation"]) - t_cv)
        drms = abs(r["rms_px"] - rms_cv) / rms_cv
        worst = [max(worst[0], dr), max(worst[1], dt), max(worst[2], drms)]
        assert dr < 0.01 and dt < 0.001 and drms < 0.01, (n, dr, dt, r["rms_px"], rms_cv)
    print(f"{which} planar={planar} lm={lm}: max Δrotation {worst[0]:.2e}°, Δtranslation {worst[1]:.2e} m, ΔRMS {worst[2]:.2e}")


@pytest.mark.parametrize("which", ["rgb", "tir"])
def test_ransac_recovers_the_inlier_solution(tmp_path, campaign, which):
    K, dist, size = camera_of(campaign, which)
    pts, px, R_true, t_true = targets(K, dist, size, 40, False, noise_px=0.5)
    bad = RNG.choice(40, 8, replace=False)  # 20 %
    px_bad = px.copy()
    px_bad[bad] += RNG.uniform(30, 120, (8, 2)) * RNG.choice([-1, 1], (8, 2))
    r = ours(tmp_path, campaign, which, pts, px_bad)
    flagged = {int(t["target"][1:]) for t in r["targets"] if t["outlier"]}
    assert flagged == set(bad.tolist()), (flagged, sorted(bad))
    good = np.setdiff1d(np.arange(40), bad)
    R_cv, t_cv, rms_cv = opencv(pts[good], px_bad[good], K, dist)
    dr = rot_angle_deg(np.array(r["rotation"]), R_cv)
    dt = np.linalg.norm(np.array(r["translation"]) - t_cv)
    print(f"{which} RANSAC, 8 of 40 outliers: Δrotation {dr:.2e}°, Δtranslation {dt:.2e} m, RMS {r['rms_px']:.3f} vs {rms_cv:.3f} px")
    assert dr < 0.01 and dt < 0.001 and abs(r["rms_px"] - rms_cv) / rms_cv < 0.01
