"""Conventions checked against independent peers: the shared sample campaign (written by
another program with plyfile and OpenCV, with its own ground truth), OpenCV's projectPoints,
and campaigns rewritten by plyfile (ascii, big endian, double) and OpenCV (PNG, JPEG, TIFF)."""
import shutil
import tomllib

import cv2
import duckdb
import numpy as np
import pyarrow.parquet as pq
import pytest
from plyfile import PlyData, PlyElement

from conftest import shared, thermoflow

def hive(path):
    return f"read_parquet('{path}/**/*.parquet', hive_partitioning = true, hive_types = {{'room': VARCHAR, 'scan': VARCHAR}})"


def test_sample_campaign_matches_its_truth(tmp_path):
    sample = shared("sample-campaign")
    out = tmp_path / "out"
    thermoflow("run", sample, "--out", out, "--quiet")
    con = duckdb.connect()
    acc_tir, acc_rgb, mae = con.execute(f"""
        select avg((p.tir_visible = t.tir_visible)::int), avg((p.rgb_visible = t.rgb_visible)::int),
               avg(abs(p.temperature_c - t.temperature_c)) filter (where p.tir_visible)
        from {hive(out / 'points')} p join {hive(sample / 'ground_truth' / 'points')} t using (room, scan, point)""").fetchone()
    # Measured 0.9994 / 0.9995 / 0.011 K (README); these bounds leave room, not slack for a convention bug.
    assert acc_tir >= 0.995 and acc_rgb >= 0.995, (acc_tir, acc_rgb)
    assert mae <= 0.05, mae
    ours = {(r["room"], r["scan"]): np.array(r["lidar_to_world"]) for r in pq.read_table(out / "scans").to_pylist()}
    truth = np.genfromtxt(sample / "ground_truth" / "poses.csv", delimiter=",", dtype=None, names=True, encoding="utf-8")
    for row in truth:
        m = np.array([row[f"m{i}{j}"] for i in range(4) for j in range(4)], dtype=float)
        assert np.abs(ours[(str(row["room"]), str(row["scan"]))] - m).max() < 1e-9


def test_projection_matches_opencv(campaign, run_out):
    cal = tomllib.loads((campaign / "calibration.toml").read_text())
    ply = PlyData.read(str(campaign / "rooms" / "room00" / "scans" / "s001" / "lidar.ply"))
    xyz = np.stack([ply["vertex"][k] for k in "xyz"], axis=1).astype(np.float64)
    t = pq.read_table(run_out / "points" / "room=room00" / "scan=s001" / "part-0.parquet").to_pandas()
    for cam in ["rgb", "tir"]:
        c = cal["cameras"][cam]
        K = np.array([[c["fx"], 0, c["cx"]], [0, c["fy"], c["cy"]], [0, 0, 1]])
        rvec, _ = cv2.Rodrigues(np.array(c["rotation"]))
        uv, _ = cv2.projectPoints(xyz, rvec, np.array(c["translation"]), K, np.array(c["distortion"]))
        uv = uv.reshape(-1, 2)
        inside = t[f"{cam}_u"].notna().to_numpy()
        assert inside.sum() > 1000
        du = np.abs(uv[inside, 0] - t[f"{cam}_u"].to_numpy()[inside])
        dv = np.abs(uv[inside, 1] - t[f"{cam}_v"].to_numpy()[inside])
        # float32 storage: 464 px × 2^-24 ≈ 3e-5 px
        assert max(du.max(), dv.max()) < 1e-3, (cam, du.max(), dv.max())


def rewrite_campaign(src, dst, ply_mode, rgb_ext, tir_ext):
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("ground_truth"))
    for scan in sorted(dst.glob("rooms/*/scans/*")):
        v = PlyData.read(str(scan / "lidar.ply"))["vertex"]
        n = v.count
        arr = np.empty(n, dtype=[("x", "f8"), ("y", "f8"), ("z", "f8"), ("red", "u1"),
                                 ("intensity", "u2"), ("label", "i2"), ("confidence", "f4")])
        for k in "xyz":
            arr[k] = v[k]
        arr["red"] = 7
        arr["intensity"] = np.asarray(v["intensity"]).astype(np.uint16)
        arr["label"] = v["label"]
        arr["confidence"] = 0.5
        (scan / "lidar.ply").unlink()
        PlyData([PlyElement.describe(arr, "vertex")], text=(ply_mode == "ascii"),
                byte_order=">" if ply_mode == "be" else "<").write(str(scan / "lidar.ply"))
        bgr = cv2.imread(str(scan / "rgb.png"), cv2.IMREAD_COLOR)
        raw = cv2.imread(str(scan / "tir.png"), cv2.IMREAD_UNCHANGED)
        assert raw.dtype == np.uint16
        (scan / "rgb.png").unlink()
        (scan / "tir.png").unlink()
        assert cv2.imwrite(str(scan / f"rgb.{rgb_ext}"), bgr)
        assert cv2.imwrite(str(scan / f"tir.{tir_ext}"), raw)


@pytest.mark.parametrize("ply_mode,rgb_ext,tir_ext", [("ascii", "png", "png"), ("be", "jpg", "tiff")])
def test_campaign_from_plyfile_and_opencv(campaign, run_out, tmp_path, ply_mode, rgb_ext, tir_ext):
    dst = tmp_path / "foreign"
    rewrite_campaign(campaign, dst, ply_mode, rgb_ext, tir_ext)
    out = tmp_path / "out"
    thermoflow("run", dst, "--out", out, "--quiet")
    con = duckdb.connect()
    a = con.execute(f"select * from {hive(run_out / 'points')} order by room, scan, point").df()
    b = con.execute(f"select * from {hive(out / 'points')} order by room, scan, point").df()
    assert len(a) == len(b)
    for col in ["x", "y", "z", "rgb_visible", "tir_visible", "tir_raw", "temperature_c", "label"]:
        assert a[col].equals(b[col]), col
    assert (np.floor(a["intensity"]) == b["intensity"]).all()  # written as uint16 (truncated)
    if rgb_ext == "png":
        assert a["r"].equals(b["r"]) and a["b"].equals(b["b"])
    else:  # JPEG is lossy: colours close, channels not swapped
        vis = a["rgb_visible"]
        assert (a["r"][vis].astype(int) - b["r"][vis].astype(int)).abs().mean() < 6
