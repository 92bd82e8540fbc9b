"""Lens models against OpenCV (pip-installed opencv-python-headless): projectPoints,
fisheye.projectPoints and undistortPoints with a tight criterion, over random cameras
including strong distortion and points near and beyond the image border."""
import json

import cv2
import numpy as np
import pytest

from conftest import thermoflow

RNG = np.random.default_rng(20261214)


def random_camera(model):
    w, h = [(640, 480), (464, 348), (3840, 2160), (1280, 1024)][RNG.integers(4)]
    f = RNG.uniform(0.5, 1.6) * w
    cam = {"model": model, "width": int(w), "height": int(h), "fx": f, "fy": f * RNG.uniform(0.97, 1.03),
           "cx": (w - 1) / 2 + RNG.uniform(-20, 20), "cy": (h - 1) / 2 + RNG.uniform(-20, 20)}
    if model == "brown-conrady":
        n = [4, 5, 8][RNG.integers(3)]
        strong = RNG.random() < 0.5
        k = [RNG.uniform(-0.45, 0.3) if strong else RNG.uniform(-0.2, 0.1), RNG.uniform(-0.1, 0.2),
             RNG.uniform(-0.003, 0.003), RNG.uniform(-0.003, 0.003), RNG.uniform(-0.05, 0.05),
             RNG.uniform(-0.1, 0.1), RNG.uniform(-0.05, 0.05), RNG.uniform(-0.02, 0.02)]
        cam["distortion"] = k[:n]
    else:
        cam["distortion"] = list(RNG.uniform(-0.05, 0.05, 4))
    return cam


def K_of(c):
    return np.array([[c["fx"], 0, c["cx"]], [0, c["fy"], c["cy"]], [0, 0, 1.0]])


def points_for(c, n=2000):
    # Normalised coordinates spanning the image and 15 % beyond, at depths 0.3–60 m.
    u = RNG.uniform(-0.15 * c["width"], 1.15 * c["width"], n)
    v = RNG.uniform(-0.15 * c["height"], 1.15 * c["height"], n)
    x, y = (u - c["cx"]) / c["fx"], (v - c["cy"]) / c["fy"]
    if c["model"] == "kannala-brandt":
        x, y = x * 1.5, y * 1.5
    z = RNG.uniform(0.3, 60.0, n)
    return np.stack([x * z, y * z, z], axis=1)


def run_batch(tmp_path, cases):
    f = tmp_path / "batch.json"
    f.write_text(json.dumps({"cases": cases}))
    return json.loads(thermoflow("camera", "batch", f).stdout)["cases"]


@pytest.mark.parametrize("model", ["brown-conrady", "pinhole", "kannala-brandt"])
def test_project_points_parity(tmp_path, model):
    cams = [random_camera(model) for _ in range(40)]
    if model == "pinhole":
        for c in cams:
            c["distortion"] = []
    pts = [points_for(c) for c in cams]
    res = run_batch(tmp_path, [{"camera": c, "points": p.tolist()} for c, p in zip(cams, pts)])
    worst, compared, rejected = 0.0, 0, 0
    for c, p, r in zip(cams, pts, res):
        if model == "kannala-brandt":
            ref, _ = cv2.fisheye.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K_of(c), np.array(c["distortion"]))
        else:
            ref, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), K_of(c), np.array(c["distortion"] or np.zeros(5)))
        ref = ref.reshape(-1, 2)
        ours = r["projected"]
        for i, q in enumerate(ours):
            if q is None:
                rejected += 1
                assert r["reject"][i] == "beyond-turning-point", r["reject"][i]
                continue
            compared += 1
            worst = max(worst, abs(q[0] - ref[i, 0]), abs(q[1] - ref[i, 1]))
    print(f"{model}: {compared} points, {rejected} beyond the turning point, max |Δ| = {worst:.2e} px")
    assert compared > 40 * 1500
    assert worst <= 1e-6


def test_undistort_points_parity(tmp_path):
    cams = [random_camera("brown-conrady") for _ in range(40)]
    pix = []
    for c in cams:
        pix.append(np.stack([RNG.uniform(-0.5, c["width"] - 0.5, 1500), RNG.uniform(-0.5, c["height"] - 0.5, 1500)], axis=1))
    res = run_batch(tmp_path, [{"camera": c, "pixels": p.tolist()} for c, p in zip(cams, pix)])
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 1000, 1e-15)
    worst, compared = 0.0, 0
    for c, p, r in zip(cams, pix, res):
        D = np.array(c["distortion"])
        ref = cv2.undistortPoints(p.reshape(-1, 1, 2), K_of(c), D, None, None, criteria=crit).reshape(-1, 2)
        # Where OpenCV converged: its answer reprojects onto the pixel.
        back, _ = cv2.projectPoints(np.column_stack([ref, np.ones(len(ref))]), np.zeros(3), np.zeros(3), K_of(c), D)
        ok = np.abs(back.reshape(-1, 2) - p).max(axis=1) < 1e-6
        # ...and lies before the distortion's turning point: beyond it the polynomial folds
        # back, OpenCV may return that second root, and DESIGN §3 calls such rays outside.
        if r["max_radius"] is not None:
            ok &= np.hypot(ref[:, 0], ref[:, 1]) < r["max_radius"]
        for i in np.flatnonzero(ok):
            q = r["undistorted"][i]
            assert q is not None, (c, p[i])
            compared += 1
            worst = max(worst, abs(q[0] - ref[i, 0]), abs(q[1] - ref[i, 1]))
    print(f"undistort: {compared} of {40 * 1500} pixels where OpenCV converged, max |Δ| = {worst:.2e} (normalised)")
    assert compared > 40 * 1200
    assert worst <= 1e-6
