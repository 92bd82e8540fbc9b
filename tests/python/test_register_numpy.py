"""`thermoflow register-stations` against an independent Umeyama (numpy SVD): rotation,
translation and scale to 1e-9 on random and near-degenerate control point sets (3 points,
near-collinear, near-planar, site-scale coordinates), with and without scale; `--write`
puts a [station] into room.toml that reads back."""
import json
import shutil
import tomllib

import numpy as np
import pytest

from conftest import thermoflow

RNG = np.random.default_rng(8)


def umeyama(src, dst, with_scale):
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    cov = b.T @ a / len(src)
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    s = np.trace(np.diag(D) @ S) / (a ** 2).sum(1).mean() if with_scale else 1.0
    return s, R, mu_d - s * R @ mu_s


def random_rotation():
    q = RNG.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def cases():
    for n in (3, 4, 8, 30):
        yield f"random{n}", RNG.uniform(-10, 10, (n, 3)), 0.01
    # Near-collinear: 1 mm off a 10 m line, measured to 1 µm (with noise above the spread the
    # rotation about the line is set by the noise alone, for any implementation).
    line = np.outer(np.linspace(-5, 5, 8), [0.6, 0.8, 0.0])
    yield "near-collinear", line + RNG.normal(size=line.shape) * 1e-3, 1e-6
    plane = np.c_[RNG.uniform(-5, 5, (10, 2)), RNG.normal(size=10) * 1e-6]
    yield "near-planar", plane, 0.01
    yield "site-scale", RNG.uniform(-20, 20, (6, 3)) + [4.5e5, 5.4e6, 300.0], 0.01


@pytest.mark.parametrize("with_scale", [False, True])
def test_against_numpy_umeyama(campaign, tmp_path, with_scale):
    worst = 0.0
    for name, src, noise in cases():
        R0, s0 = random_rotation(), (RNG.uniform(0.3, 3) if with_scale else 1.0)
        dst = s0 * src @ R0.T + RNG.uniform(-50, 50, 3) + RNG.normal(size=src.shape) * noise
        csv = tmp_path / f"{name}.csv"
        rows = ["name,station_x,station_y,station_z,room_x,room_y,room_z"]
        rows += [f"p{i},{a[0]:.17g},{a[1]:.17g},{a[2]:.17g},{b[0]:.17g},{b[1]:.17g},{b[2]:.17g}" for i, (a, b) in enumerate(zip(src, dst))]
        csv.write_text("\n".join(rows) + "\n")
        args = ["register-stations", campaign, "--room", "room00", "--control", csv, "--json"]
        fit = json.loads(thermoflow(*args, *(["--with-scale"] if with_scale else [])).stdout)
        s, R, t = umeyama(src, dst, with_scale)
        dR = np.abs(np.array(fit["rotation"]) - R).max()
        dt = np.abs(np.array(fit["translation"]) - t).max() / (1 + np.abs(t).max())
        ds = abs(fit["scale"] - s)
        worst = max(worst, dR, dt, ds)
        assert dR <= 1e-9 and dt <= 1e-9 and ds <= 1e-9, (name, dR, dt, ds)
    print(f"register-stations vs numpy Umeyama (scale {with_scale}): max difference {worst:.2e}")


def test_write_station_and_collinear_refused(campaign, tmp_path):
    c = tmp_path / "c"
    shutil.copytree(campaign, c)
    src = RNG.uniform(-5, 5, (5, 3))
    R0 = random_rotation()
    dst = src @ R0.T + [1.0, 2.0, 0.5]
    csv = tmp_path / "cp.csv"
    csv.write_text("name,station_x,station_y,station_z,room_x,room_y,room_z\n" +
                   "".join(f"p{i},{a[0]:.17g},{a[1]:.17g},{a[2]:.17g},{b[0]:.17g},{b[1]:.17g},{b[2]:.17g}\n" for i, (a, b) in enumerate(zip(src, dst))))
    thermoflow("register-stations", c, "--room", "room01", "--control", csv, "--write")
    room = tomllib.loads((c / "rooms" / "room01" / "room.toml").read_text())
    assert np.abs(np.array(room["station"]["rotation"]) - R0).max() < 1e-9
    assert np.abs(np.array(room["station"]["translation"]) - [1.0, 2.0, 0.5]).max() < 1e-9
    assert "thermal" in room  # the other tables are kept
    line = tmp_path / "line.csv"
    line.write_text("station_x,station_y,station_z,room_x,room_y,room_z\n" + "".join(f"{i},{2*i},0,{i},{2*i},0\n" for i in range(4)))
    p = thermoflow("register-stations", c, "--room", "room01", "--control", line, check=False)
    assert p.returncode != 0 and "line.csv" in p.stderr and "collinear" in p.stderr and len(p.stderr.strip().splitlines()) == 1
