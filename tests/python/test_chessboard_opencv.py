"""`thermoflow calibrate intrinsics --images` against OpenCV (opencv-python-headless): our
corners, detected in the real LWIR images of the MRT coded target (an ArUco marker hides the
board's centre, so plain findChessboardCorners cannot find it), calibrated by OpenCV's
calibrateCamera give the camera and RMS we report; and on OpenCV's own chessboard samples
our detection calibrates to OpenCV's K."""
import json

import cv2
import numpy as np
import pytest

from conftest import shared, thermoflow



def opencv_calibrate(corners, cols, square, size):
    obj, img = [], []
    for pts in corners.values():
        o = [[k % cols * square, k // cols * square, 0.0] for k, p in enumerate(pts) if p is not None]
        obj.append(np.array(o, np.float32))
        img.append(np.array([p for p in pts if p is not None], np.float32))
    rms, K, dist, _, _ = cv2.calibrateCamera(obj, img, size, None, None)
    return rms, K, dist.ravel()


def test_lwir_coded_target_against_opencv(tmp_path):
    lwir = shared("reference", "calib_thermal_mrt_coded_target", "imageDataset")
    saved = tmp_path / "corners.json"
    p = thermoflow("calibrate", "intrinsics", "--images", lwir, "--board", "11x9", "--square", 0.0505,
                   "--min-corners", 40, "--half-outer-squares", "--save-corners", saved, "--json")
    ours = json.loads(p.stdout)
    corners = json.loads(saved.read_text())
    found = sum(p is not None for v in corners.values() for p in v)
    # 60 images; the marker hides 21 of the 99 corners: at most 78 per view.
    assert len(corners) >= 40 and found >= 40 * 50
    assert all(sum(p is not None for p in v) <= 78 for v in corners.values())
    # One view's fit is an outlier (1.72 px against a median of 0.45): refused, and OpenCV
    # calibrates on the views we kept.
    kept = [name for name, _ in ours["views"]]
    assert [name for name, _ in ours["refused"]] == ["temp_19-01-21_10-58-12.png"]
    assert len(kept) + 1 == len(corners)
    rms, K, dist = opencv_calibrate({k: corners[k] for k in kept}, 11, 0.0505, (ours["width"], ours["height"]))
    print(f"LWIR: {len(corners)} views, {found} corners; ours RMS {ours['rms_px']:.4f} px fx {ours['fx']:.3f}; "
          f"OpenCV on our corners RMS {rms:.4f} px fx {K[0, 0]:.3f}")
    for a, b in [(ours["fx"], K[0, 0]), (ours["fy"], K[1, 1]), (ours["cx"], K[0, 2]), (ours["cy"], K[1, 2])]:
        assert abs(a - b) <= 1e-4 * abs(b)
    assert abs(ours["rms_px"] - rms) <= 1e-4 * rms
    # Sub-pixel corners on a 382x288 thermal camera: well under a pixel.
    assert ours["rms_px"] < 0.6
    assert abs(ours["fx"] / ours["fy"] - 1) < 0.02
    assert abs(ours["cx"] - 191) < 40 and abs(ours["cy"] - 144) < 30


def test_samples_detected_and_calibrated_like_opencv(tmp_path):
    samples = shared("reference", "calib_opencv_chessboard")
    saved = tmp_path / "corners.json"
    p = thermoflow("calibrate", "intrinsics", "--images", samples, "--board", "9x6", "--square", 0.025,
                   "--save-corners", saved, "--json")
    ours = json.loads(p.stdout)
    corners = json.loads(saved.read_text())
    assert len(corners) == 13
    theirs = json.loads((samples / "detected_corners_subpix_opencv4.json").read_text())
    # left02's steep board fits at 1.13 px against a median of 0.19: refused as an outlier.
    # OpenCV calibrates on its own corners of the views we kept.
    assert [name for name, _ in ours["refused"]] == ["left02.jpg"]
    kept = [name for name, _ in ours["views"]]
    _, K_theirs, _ = opencv_calibrate({k: theirs[k] for k in kept}, 9, 0.025, (640, 480))
    for a, b in [(ours["fx"], K_theirs[0, 0]), (ours["fy"], K_theirs[1, 1]),
                 (ours["cx"], K_theirs[0, 2]), (ours["cy"], K_theirs[1, 2])]:
        assert abs(a - b) <= 5e-3 * abs(b)
    # The saved order is OpenCV's: the same turn (never a mirror image) in every view, and the
    # same first corner in 12 of 13 (OpenCV's choice between the two ends of the diagonal
    # comes from its quad search; ours is the end higher in the image).
    def turn(c):
        c = np.asarray(c, float)
        u, v = c[8] - c[0], c[9] - c[0]
        return np.sign(u[0] * v[1] - u[1] * v[0])
    same = 0
    for name, pts in theirs.items():
        a, b = np.asarray(corners[name], float), np.asarray(pts, float)
        assert turn(a) == turn(b), name
        # Within 4 px: OpenCV's window pulls left02's bottom row off by up to 3.6 px.
        if np.abs(a - b).max() < 4:
            same += 1
        else:
            assert np.abs(a[::-1] - b).max() < 4, name
    assert same >= 12, same
