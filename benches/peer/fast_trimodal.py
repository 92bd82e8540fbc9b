#!/usr/bin/env python3
"""The campaign bench's peer: the tri-modal job as a fast hand-written numpy + OpenCV +
pyarrow script would do it, on a thermoflow campaign (docs/campaign-format.md).

Per scan (in a pool of processes): read the PLY, the RGB and TIR images and the pose; the
head's kinematics and the room's station; the OpenCV lens model (vectorised numpy) into each camera; occlusion by
a splat z-buffer (each point's depth at its pixel of a buffer of about two point spacings,
spread to the 3×3 neighbours by a minimum filter); nearest-pixel colour and raw count;
Thermimage's two-path raw → temperature; one snappy Parquet file with the points table's
columns. Per room: hot and cold points against the median of their 1 m cell, and clusters
as connected components of occupied 4 cm cells (26 neighbours), 50 points at least.

It keeps no lineage, tests no surface mesh, skirts or back faces, and writes no element
tables: a lower bound on what a script costs, not an equal of the engine.

    fast_trimodal.py CAMPAIGN OUT [--processes N]

prints one JSON line: wall seconds, points, points/s, processes, elements found.
"""
import argparse
import json
import os
import time
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

# One thread per process: the pool gives the parallelism (BLAS, OpenCV and Arrow threads on
# top of it only contend for the same cores).
for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

PLY_TYPES = {"float": "<f4", "float32": "<f4", "double": "<f8", "float64": "<f8", "int": "<i4", "int32": "<i4",
             "uint": "<u4", "uint32": "<u4", "uchar": "u1", "uint8": "u1", "short": "<i2", "ushort": "<u2"}


def read_ply(path):
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    fields = []
    for line in data[:end].decode("ascii").splitlines():
        words = line.split()
        if words[:1] == ["format"] and words[1] != "binary_little_endian":
            raise ValueError(f"{path}: only binary little-endian PLY")
        if words[:1] == ["property"]:
            fields.append((words[2], PLY_TYPES[words[1]]))
    return np.frombuffer(data, dtype=np.dtype(fields), offset=end)


def rotation(axis, angle):
    return cv2.Rodrigues(np.asarray(axis, float) / np.linalg.norm(axis) * angle)[0]


def first(scan_dir, stem, exts):
    for e in exts:
        p = scan_dir / f"{stem}.{e}"
        if p.exists():
            return p
    raise FileNotFoundError(f"{scan_dir}: no {stem} file")


def camera(c):
    K = np.array([[c["fx"], 0, c["cx"]], [0, c["fy"], c["cy"]], [0, 0, 1.0]])
    dist = np.array(c.get("distortion", [0.0] * 5), float)
    R, t = np.array(c["rotation"], float), np.array(c["translation"], float)
    return K, dist, R, t


def project(P, cam, size, spacing_rad):
    """Pixel, camera-frame points and the visible mask of the LiDAR points P in one camera."""
    K, dist, R, t = cam
    w, h = size
    pc = P @ R.T + t
    z = pc[:, 2]
    # OpenCV's Brown-Conrady model (k1 k2 p1 p2 k3), vectorised: cv2.projectPoints gives the
    # same pixels (tests/python/test_camera_opencv.py checks ours against it) at 4× the time.
    k1, k2, p1, p2, k3 = (list(dist) + [0.0] * 5)[:5]
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = pc[:, 0] / z, pc[:, 1] / z
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    uv = np.stack([K[0, 0] * xd + K[0, 2], K[1, 1] * yd + K[1, 2]], axis=1)
    inside = (z > 0.05) & (uv[:, 0] >= -0.5) & (uv[:, 0] < w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < h - 0.5)
    # A buffer of about two point spacings per pixel: a surface leaves no gaps in it.
    spacing_px = np.median(K[0, 0] * spacing_rad * np.linalg.norm(P[inside], axis=1) / z[inside]) if inside.any() else 2.0
    s = max(1.0, np.floor(spacing_px / 2.0))
    bw, bh = int(np.ceil(w / s)), int(np.ceil(h / s))
    bx = np.clip(((uv[:, 0] + 0.5) / s).astype(np.int64), 0, bw - 1)
    by = np.clip(((uv[:, 1] + 0.5) / s).astype(np.int64), 0, bh - 1)
    idx = by * bw + bx
    zbuf = np.full(bw * bh, np.inf, np.float32)
    np.minimum.at(zbuf, idx[inside], z[inside].astype(np.float32))
    zbuf = cv2.erode(zbuf.reshape(bh, bw), np.ones((3, 3), np.uint8)).ravel()
    tol = 0.02 + 0.005 * z + 2.0 * spacing_rad * np.linalg.norm(P, axis=1)
    visible = inside & (z <= zbuf[idx] + tol)
    return uv, pc, inside, visible


def raw2temp(raw, E, OD, RTemp, ATemp, RH, c):
    """Thermimage::raw2temp, two paths, no IR window (RH in percent, °C)."""
    PR1, PB, PF, PO, PR2 = c["planck_r1"], c["planck_b"], c["planck_f"], c["planck_o"], c["planck_r2"]
    h2o = (RH / 100) * np.exp(1.5587 + 0.06939 * ATemp - 0.00027816 * ATemp ** 2 + 0.00000068455 * ATemp ** 3)
    sq = np.sqrt(OD / 2)
    tau = c["atm_x"] * np.exp(-sq * (c["atm_alpha1"] + c["atm_beta1"] * np.sqrt(h2o))) + \
        (1 - c["atm_x"]) * np.exp(-sq * (c["atm_alpha2"] + c["atm_beta2"] * np.sqrt(h2o)))
    raw_refl = PR1 / (PR2 * (np.exp(PB / (RTemp + 273.15)) - PF)) - PO
    raw_atm = PR1 / (PR2 * (np.exp(PB / (ATemp + 273.15)) - PF)) - PO
    raw_obj = raw / E / tau - (1 - tau) / E / tau * raw_atm - (1 - E) / E * raw_refl
    with np.errstate(invalid="ignore", divide="ignore"):
        t = PB / np.log(PR1 / (PR2 * (raw_obj + PO)) + PF) - 273.15
    return np.where(np.isfinite(t), t, np.nan)


def one_thread():
    cv2.setNumThreads(1)
    pa.set_cpu_count(1)
    pa.set_io_thread_count(1)


def scan_job(job):
    campaign, out, room, scan = job
    cal = tomllib.loads((campaign / "calibration.toml").read_text())
    camp = tomllib.loads((campaign / "campaign.toml").read_text())
    room_toml = tomllib.loads((campaign / "rooms" / room / "room.toml").read_text())
    sdir = campaign / "rooms" / room / "scans" / scan
    pose = tomllib.loads((sdir / "pose.toml").read_text())
    ply = read_ply(first(sdir, "lidar", ["ply"]))
    P = np.stack([ply["x"], ply["y"], ply["z"]], axis=1).astype(np.float64)
    n = len(P)
    rig = cal["rig"]
    o_y, o_p = np.array(rig["yaw_axis_point_m"]), np.array(rig["pitch_axis_point_m"])
    Ry = rotation(rig["yaw_axis"], np.radians(pose["yaw_deg"]))
    Rp = rotation(rig["pitch_axis"], np.radians(pose["pitch_deg"]))
    world = ((P - o_p) @ Rp.T + o_p - o_y) @ Ry.T + o_y
    st = room_toml.get("station", {})
    Rs, ts = np.array(st.get("rotation", np.eye(3))), np.array(st.get("translation", [0.0, 0, 0]))
    xyz = world @ Rs.T + ts
    rng = np.linalg.norm(P, axis=1)
    # Mean angular spacing: the solid angle of the occupied 1° cells over the point count.
    theta, phi = np.arccos(np.clip(P[:, 2] / rng, -1, 1)), np.arctan2(P[:, 1], P[:, 0])
    cells = np.unique(np.floor(theta / np.radians(1)) * 1000 + np.floor((phi + np.pi) / np.radians(1)))
    spacing = np.sqrt(len(cells) * np.radians(1) ** 2 / n)

    cols = {"point": pa.array(np.arange(n, dtype=np.uint32)), "x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2],
            "range_m": rng.astype(np.float32)}
    cols["intensity"] = ply["intensity"].astype(np.float32) if "intensity" in ply.dtype.names else pa.nulls(n, pa.float32())
    label = ply["label"].astype(np.int32) if "label" in ply.dtype.names else None
    cols["label"] = label if label is not None else pa.nulls(n, pa.int32())

    rgb = cv2.imread(str(first(sdir, "rgb", ["jpg", "jpeg", "png"])), cv2.IMREAD_COLOR)[:, :, ::-1]
    c = cal["cameras"]["rgb"]
    uv, _, _, vis = project(P, camera(c), (c["width"], c["height"]), spacing)
    px = np.floor(uv + 0.5).astype(np.int64)
    colour = np.zeros((n, 3), np.uint8)
    colour[vis] = rgb[px[vis, 1], px[vis, 0]]
    cols["rgb_u"] = pa.array(uv[:, 0].astype(np.float32), mask=~vis)
    cols["rgb_v"] = pa.array(uv[:, 1].astype(np.float32), mask=~vis)
    cols["rgb_visible"] = vis
    for k, ch in enumerate("rgb"):
        cols[ch] = pa.array(colour[:, k], mask=~vis)

    tir = cv2.imread(str(first(sdir, "tir", ["png", "tif", "tiff"])), cv2.IMREAD_UNCHANGED)
    c = cal["cameras"]["tir"]
    uv, pc, _, vis = project(P, camera(c), (c["width"], c["height"]), spacing)
    px = np.floor(uv + 0.5).astype(np.int64)
    raw = np.zeros(n, np.uint16)
    raw[vis] = tir[px[vis, 1], px[vis, 0]]
    th = {**camp.get("thermal", {}), **room_toml.get("thermal", {})}
    eps = np.full(n, th.get("emissivity", 0.95), np.float32)
    if label is not None:
        for lab, e in camp.get("thermal", {}).get("emissivity_by_label", {}).items():
            eps[label == int(lab)] = e
    dist = np.linalg.norm(pc, axis=1)
    t = raw2temp(raw.astype(np.float64), eps.astype(np.float64), dist, th.get("reflected_temp_c", 20.0),
                 th.get("atmosphere_temp_c", 20.0), 100 * th.get("relative_humidity", 0.5), c["radiometric"]).astype(np.float32)
    t_ok = vis & np.isfinite(t)
    cols["tir_u"] = pa.array(uv[:, 0].astype(np.float32), mask=~vis)
    cols["tir_v"] = pa.array(uv[:, 1].astype(np.float32), mask=~vis)
    cols["tir_visible"] = vis
    cols["tir_raw"] = pa.array(raw, mask=~vis)
    cols["emissivity"] = eps
    cols["temperature_c"] = pa.array(np.nan_to_num(t), mask=~t_ok)
    part = out / "points" / f"room={room}" / f"scan={scan}"
    part.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(cols), part / "part-0.parquet", compression="snappy", use_dictionary=False)
    return room, xyz[t_ok].astype(np.float32), t[t_ok]


def elements(xyz, t, radius=0.04, min_points=50, delta=2.5):
    """Hot and cold clusters of a room's points: (kind, point count) per element."""
    found = []
    cell = np.floor(xyz / 1.0).astype(np.int64)
    key = (cell[:, 0] * 1_000_003 + cell[:, 1]) * 1_000_003 + cell[:, 2]
    uniq, inv = np.unique(key, return_inverse=True)
    order = np.argsort(inv, kind="stable")
    bounds = np.searchsorted(inv[order], np.arange(len(uniq) + 1))
    median = np.empty(len(uniq), np.float32)
    ts = t[order]
    for k in range(len(uniq)):
        median[k] = np.median(ts[bounds[k]:bounds[k + 1]])
    d = t - median[inv]
    for kind, sel in (("hot", d >= delta), ("cold", d <= -delta)):
        p = xyz[sel]
        if len(p) < min_points:
            continue
        g = np.floor(p / radius).astype(np.int64)
        g -= g.min(axis=0)
        dims = g.max(axis=0) + 1
        lin = (g[:, 0] * dims[1] + g[:, 1]) * dims[2] + g[:, 2]
        cells, point_cell = np.unique(lin, return_inverse=True)
        rows, cols = [], []
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                for dz in (-1, 0, 1):
                    nb = cells + (dx * dims[1] + dy) * dims[2] + dz
                    at = np.searchsorted(cells, nb).clip(0, len(cells) - 1)
                    hit = cells[at] == nb
                    rows.append(np.nonzero(hit)[0])
                    cols.append(at[hit])
        r, c = np.concatenate(rows), np.concatenate(cols)
        graph = coo_matrix((np.ones(len(r), np.int8), (r, c)), shape=(len(cells), len(cells)))
        _, label = connected_components(graph, directed=False)
        counts = np.bincount(label[point_cell])
        found += [(kind, int(k)) for k in counts if k >= min_points]
    return found


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("campaign", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--processes", type=int, default=os.cpu_count())
    a = ap.parse_args()
    t0 = time.perf_counter()
    jobs = [(a.campaign, a.out, r.name, s.name) for r in sorted((a.campaign / "rooms").iterdir()) if r.is_dir()
            for s in sorted((r / "scans").iterdir()) if s.is_dir()]
    rooms, points = {}, 0
    with ProcessPoolExecutor(a.processes, initializer=one_thread) as pool:
        for room, xyz, t in pool.map(scan_job, jobs, chunksize=1):
            rooms.setdefault(room, []).append((xyz, t))
        t_scans = time.perf_counter() - t0
        found = list(pool.map(elements, [np.concatenate([x for x, _ in v]) for v in rooms.values()],
                              [np.concatenate([t for _, t in v]) for v in rooms.values()]))
    wall = time.perf_counter() - t0
    points = sum(pq.ParquetFile(p).metadata.num_rows for p in (a.out / "points").rglob("*.parquet"))
    print(json.dumps({"wall_seconds": wall, "scan_seconds": t_scans, "points": points, "points_per_second": points / wall, "processes": a.processes,
                      "elements": sum(len(f) for f in found)}))


if __name__ == "__main__":
    main()
