"""COLMAP sparse models written by pycolmap (COLMAP's own library), text and binary, read by
`thermoflow colmap inspect`: cameras (model, size, parameters), every image's pose
(cam_from_world) and camera centre equal pycolmap's to 1e-9, keypoint, point and
observation counts equal; a damaged model is one line naming the file."""
import json

import numpy as np
import pycolmap
import pytest

from conftest import debian_program, thermoflow

CAMERAS = [
    ("PINHOLE", 640, 480, [500.0, 501.5, 320.25, 239.75]),
    ("OPENCV", 1920, 1080, [1400.0, 1401.0, 960.5, 540.25, -0.12, 0.03, 0.0007, -0.0004]),
    ("SIMPLE_RADIAL", 464, 348, [390.0, 232.0, 174.0, -0.21]),
    ("FULL_OPENCV", 800, 600, [620.0, 621.0, 400.0, 300.0, -0.1, 0.02, 0.001, 0.0005, 0.003, 0.0, 0.0001, -0.0002]),
]


@pytest.fixture(scope="module")
def reconstruction():
    rng = np.random.default_rng(23)
    rec = pycolmap.Reconstruction()
    for cid, (model, w, h, params) in enumerate(CAMERAS, start=1):
        rec.add_camera_with_trivial_rig(pycolmap.Camera(model=model, width=w, height=h, params=params, camera_id=cid))
    for iid in range(1, 41):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(q), rng.normal(scale=3.0, size=3))
        keypoints = [pycolmap.Point2D(rng.uniform(0, 400, size=2)) for _ in range(30)]
        img = pycolmap.Image(name=f"view_{iid:03d}.jpg", camera_id=1 + iid % len(CAMERAS), image_id=iid, points2D=keypoints)
        rec.add_image_with_trivial_frame(img, pose)
    for _ in range(150):
        track = pycolmap.Track()
        for iid in rng.choice(np.arange(1, 41), size=3, replace=False):
            free = [k for k, p in enumerate(rec.images[int(iid)].points2D) if not p.has_point3D()]
            if free:
                track.add_element(int(iid), free[0])
        rec.add_point3D(rng.normal(size=3) * 4, track, rng.integers(0, 255, size=3).astype(np.uint8))
    return rec


@pytest.mark.parametrize("encoding", ["text", "binary"])
def test_pycolmap_models_read_back_exactly(reconstruction, tmp_path, encoding):
    d = written(reconstruction, tmp_path / encoding, encoding)
    got = json.loads(thermoflow("colmap", "inspect", d, "--json").stdout)
    assert got["encoding"] == encoding
    # pycolmap reads the files it wrote: thermoflow must agree with that, not with the
    # objects in memory (the text files round floats to 17 digits).
    rec = pycolmap.Reconstruction(str(d))
    cams = {c["id"]: c for c in got["cameras"]}
    assert sorted(cams) == sorted(rec.cameras)
    for cid, c in rec.cameras.items():
        assert cams[cid]["model"] == c.model.name and (cams[cid]["width"], cams[cid]["height"]) == (c.width, c.height)
        assert np.allclose(cams[cid]["params"], c.params, rtol=0, atol=1e-9)
    imgs = {i["id"]: i for i in got["images"]}
    assert sorted(imgs) == sorted(rec.images)
    for iid, im in rec.images.items():
        mine = imgs[iid]
        pose = im.cam_from_world()
        x, y, z, w = pose.rotation.quat
        q = np.array([w, x, y, z])
        q_mine = np.array(mine["q_wxyz"])
        assert min(np.abs(q_mine - q).max(), np.abs(q_mine + q).max()) <= 1e-9, (iid, q_mine, q)
        assert np.abs(np.array(mine["t"]) - pose.translation).max() <= 1e-9
        assert np.abs(np.array(mine["centre"]) - im.projection_center()).max() <= 1e-9
        assert (mine["name"], mine["camera_id"], mine["keypoints"]) == (im.name, im.camera_id, len(im.points2D))
    assert got["points"] == len(rec.points3D)
    assert got["observations"] == sum(p.track.length() for p in rec.points3D.values())


def test_damaged_models_are_one_line_naming_the_file(reconstruction, tmp_path):
    d = written(reconstruction, tmp_path / "bin", "binary")
    data = (d / "images.bin").read_bytes()
    (d / "images.bin").write_bytes(data[: len(data) // 2])
    p = thermoflow("colmap", "inspect", d, check=False)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "images.bin" in p.stderr, p.stderr
    t = written(reconstruction, tmp_path / "txt", "text")
    lines = (t / "cameras.txt").read_text().splitlines()
    (t / "cameras.txt").write_text("\n".join(l for l in lines if not l.startswith("2 ")) + "\n")
    p = thermoflow("colmap", "inspect", t, check=False)
    assert p.returncode == 2 and "images.txt" in p.stderr and "uses camera 2" in p.stderr, p.stderr


def written(reconstruction, d, encoding):
    """The reconstruction written into the new folder `d` as text or binary."""
    d.mkdir()
    (reconstruction.write_text if encoding == "text" else reconstruction.write_binary)(str(d))
    return d


def sim3(rng, scale):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return pycolmap.Sim3d(scale, pycolmap.Rotation3d(q), rng.normal(scale=5.0, size=3))


def control_csv(path, rec, site_from_model, ids, noise_m, rng):
    rows = ["name,model_x,model_y,model_z,site_x,site_y,site_z"]
    for k, pid in enumerate(ids):
        x = rec.points3D[pid].xyz
        y = site_from_model * x + rng.normal(scale=noise_m, size=3)
        rows.append(",".join([f"cp{k}"] + [repr(float(v)) for v in (*x, *y)]))
    path.write_text("\n".join(rows) + "\n")


def test_alignment_by_control_points_equals_pycolmaps_transform(reconstruction, tmp_path):
    rng = np.random.default_rng(5)
    model = written(reconstruction, tmp_path / "model", "binary")
    rec = pycolmap.Reconstruction(str(model))
    site_from_model = sim3(rng, 0.37)
    # Four control points spread over the model, exact.
    ids = sorted(rec.points3D, key=lambda p: rec.points3D[p].xyz[0])
    chosen = [ids[0], ids[len(ids) // 3], ids[2 * len(ids) // 3], ids[-1]]
    control_csv(tmp_path / "cp.csv", rec, site_from_model, chosen, 0.0, rng)
    out = tmp_path / "aligned"
    fit = json.loads(thermoflow("colmap", "align", model, "--control", tmp_path / "cp.csv", "--out", out, "--json").stdout)
    assert abs(fit["scale"] - 0.37) < 1e-9 and fit["rms_m"] < 1e-9
    want = pycolmap.Reconstruction(str(model))
    want.transform(site_from_model)
    got = pycolmap.Reconstruction(str(out))
    for iid, im in want.images.items():
        a, b = im.cam_from_world(), got.images[iid].cam_from_world()
        assert np.abs(a.rotation.matrix() - b.rotation.matrix()).max() < 1e-9
        assert np.abs(a.translation - b.translation).max() < 1e-9
        assert len(got.images[iid].points2D) == len(im.points2D)
    for pid, p in want.points3D.items():
        assert np.abs(p.xyz - got.points3D[pid].xyz).max() < 1e-9
        assert p.track.length() == got.points3D[pid].track.length()


def test_scale_from_four_noisy_control_points(reconstruction, tmp_path):
    rng = np.random.default_rng(8)
    model = written(reconstruction, tmp_path / "model", "text")
    rec = pycolmap.Reconstruction(str(model))
    # The model spans about 10 model units; a scale of 2.5 makes it about 25 m; control points
    # measured with 5 mm noise (a total station does better).
    site_from_model = sim3(rng, 2.5)
    ids = list(rec.points3D)
    xyz = np.array([rec.points3D[p].xyz for p in ids])
    # Four points far apart: the extremes along the model's three axes and its centre's far side.
    chosen = {ids[int(np.argmin(xyz[:, 0]))], ids[int(np.argmax(xyz[:, 0]))], ids[int(np.argmin(xyz[:, 1]))], ids[int(np.argmax(xyz[:, 2]))]}
    assert len(chosen) == 4
    control_csv(tmp_path / "cp.csv", rec, site_from_model, sorted(chosen), 0.005, rng)
    fit = json.loads(thermoflow("colmap", "align", model, "--control", tmp_path / "cp.csv", "--out", tmp_path / "a", "--json").stdout)
    assert abs(fit["scale"] / 2.5 - 1) < 1e-3, fit["scale"]
    assert 0 < fit["rms_m"] < 0.02 and len(fit["residuals"]) == 4


def test_degenerate_control_is_one_line(reconstruction, tmp_path):
    model = written(reconstruction, tmp_path / "model", "text")
    (tmp_path / "cp.csv").write_text("name,model_x,model_y,model_z,site_x,site_y,site_z\n"
                                     "a,0,0,0,0,0,0\nb,1,1,1,2,2,2\nc,2,2,2,4,4,4\n")
    p = thermoflow("colmap", "align", model, "--control", tmp_path / "cp.csv", "--out", tmp_path / "a", check=False)
    assert p.returncode == 2 and "cp.csv" in p.stderr and "collinear" in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert not (tmp_path / "a").exists()


def test_synthetic_captures_are_models_pycolmap_reads_and_projects(tmp_path):
    """`thermoflow synth --views` writes what COLMAP would: pycolmap reads the capture's model,
    and its own camera model and poses put every sparse point on its recorded keypoints (the
    generator adds 0.3 px of noise to them); the imported scans' poses are pycolmap's cameras
    brought to the room frame by the room's control-point fit."""
    out = tmp_path / "c"
    thermoflow("synth", "--out", out, "--views", "8", "--view-points", "600", "--seed", "5")
    cap = out / "captures" / "room00"
    rec = pycolmap.Reconstruction(str(cap / "sparse"))
    assert len(rec.images) == 8 and len(rec.cameras) == 1 and rec.num_points3D() > 100
    cam = rec.cameras[1]
    assert cam.model.name == "OPENCV"
    errors = []
    for p in rec.points3D.values():
        for el in p.track.elements:
            im = rec.images[el.image_id]
            xy = cam.img_from_cam(im.cam_from_world() * p.xyz)
            errors.append(np.linalg.norm(xy - im.points2D[el.point2D_idx].xy))
    errors = np.array(errors)
    assert len(errors) > 200 and np.median(errors) < 0.6 and errors.max() < 2.5, (np.median(errors), errors.max())
    # Imported poses: room_from_camera = site_from_model · model_from_camera, rigid after scale.
    import tomllib
    frame = tomllib.loads((cap / "model_frame.toml").read_text())
    s, R, t = frame["scale"], np.array(frame["rotation"]), np.array(frame["translation"])
    for iid, im in rec.images.items():
        pose = tomllib.loads((out / "rooms" / "room00" / "scans" / im.name[:-4] / "pose.toml").read_text())["lidar_to_world"]
        centre_model = im.projection_center()
        centre_room = R.T @ (centre_model - t) / s
        assert np.linalg.norm(np.array(pose["translation"]) - centre_room) < 0.01
        r_model = im.cam_from_world().rotation.matrix()
        r_room = (r_model @ R).T  # room_from_camera
        assert np.degrees(np.arccos(np.clip((np.trace(np.array(pose["rotation"]).T @ r_room) - 1) / 2, -1, 1))) < 0.05


def test_capture_times_agree_with_exiftool(tmp_path):
    """The capture times `synth --views` writes (EXIF in the JPEG photos and the PNG thermal
    images) are what exiftool reads; and thermal images whose times exiftool wrote, in local
    time with an offset and under other names, pair with their photos by time."""
    import shutil
    import subprocess
    exiftool = debian_program("exiftool", "libimage-exiftool-perl")
    out = tmp_path / "c"
    thermoflow("synth", "--out", out, "--views", "6", "--view-points", "300", "--seed", "5")
    cap = out / "captures" / "room00"

    def tags(path, *names):
        p = subprocess.run([exiftool, "-json", "-s", *[f"-{n}" for n in names], str(path)],
                           capture_output=True, text=True, check=True)
        return json.loads(p.stdout)[0]

    photo = tags(cap / "images" / "v002.jpg", "DateTimeOriginal", "SubSecTimeOriginal")
    assert photo["DateTimeOriginal"] == "2026:03:02 10:00:04" and str(photo["SubSecTimeOriginal"]) in ("0", "00")
    ir = tags(cap / "thermal" / "v002.png", "DateTimeOriginal", "SubSecTimeOriginal")
    assert ir["DateTimeOriginal"] == "2026:03:02 10:00:04" and str(ir["SubSecTimeOriginal"]) == "20"
    # The thermal camera's clock in local time (UTC+01:00), 0.4 s after each photo.
    thermal = tmp_path / "ir"
    thermal.mkdir()
    for k in range(6):
        dst = thermal / f"FLIR{k:04d}.png"
        shutil.copy(cap / "thermal" / f"v{k:03d}.png", dst)
        s = 2 * k
        subprocess.run([exiftool, "-q", "-overwrite_original", f"-DateTimeOriginal=2026:03:02 11:00:{s:02d}",
                        "-SubSecTimeOriginal=40", "-OffsetTimeOriginal=+01:00", str(dst)], check=True)
        assert tags(dst, "OffsetTimeOriginal")["OffsetTimeOriginal"] == "+01:00"
    campaign = tmp_path / "x"
    p = thermoflow("import", "colmap", cap, "--campaign", campaign, "--room", "r", "--thermal", thermal,
                   "--pair-by", "time", "--json")
    report = json.loads(p.stdout)
    assert report["paired_by"] == "time" and abs(report["max_pair_dt_s"] - 0.4) < 1e-6, report["max_pair_dt_s"]
    assert sorted((v["image"], v["thermal"]) for v in report["views"]) == [
        (f"v{k:03d}.jpg", f"FLIR{k:04d}.png") for k in range(6)]

