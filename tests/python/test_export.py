"""`thermoflow export` read by the programs people use: the PLY by plyfile, the LAS by laspy;
each attribute equal to the points table as pyarrow reads it (nulls as the documented
stand-ins: NaN temperatures, raw 0, colour 0, label -1)."""
import os
import subprocess

import laspy
import numpy as np
import pytest
import pye57
from pye57 import libe57
import pyarrow.dataset as ds
from plyfile import PlyData

from conftest import debian_program, thermoflow


def table(run_out, room=None, visible_only=False):
    t = ds.dataset(run_out / "points", format="parquet", partitioning="hive").to_table()
    df = t.to_pandas()
    df = df.sort_values(["room", "scan", "point"], kind="stable")
    if room:
        df = df[df["room"] == room]
    if visible_only:
        df = df[df["tir_visible"]]
    return df


def test_ply_equals_the_points_table(run_out, tmp_path):
    out = tmp_path / "cloud.ply"
    thermoflow("export", run_out, "--format", "ply", "--output", out)
    v = PlyData.read(str(out))["vertex"].data
    df = table(run_out)
    assert len(v) == len(df) > 0
    for c in "xyz":
        np.testing.assert_array_equal(v[c], df[c].to_numpy())
    for ply, col in [("red", "r"), ("green", "g"), ("blue", "b")]:
        np.testing.assert_array_equal(v[ply], df[col].fillna(0).to_numpy(np.uint8))
    t = df["temperature_c"].to_numpy(np.float32, na_value=np.nan)
    np.testing.assert_array_equal(np.isnan(v["temperature_c"]), np.isnan(t))
    np.testing.assert_array_equal(v["temperature_c"][~np.isnan(t)], t[~np.isnan(t)])
    np.testing.assert_array_equal(v["tir_raw"], df["tir_raw"].fillna(0).to_numpy(np.uint16))
    np.testing.assert_array_equal(v["tir_visible"].astype(bool), df["tir_visible"].to_numpy())
    np.testing.assert_array_equal(v["rgb_visible"].astype(bool), df["rgb_visible"].to_numpy())
    np.testing.assert_array_equal(v["emissivity"], df["emissivity"].to_numpy(np.float32))


def test_las_equals_the_points_table(run_out, tmp_path):
    out = tmp_path / "cloud.las"
    p = thermoflow("export", run_out, "--format", "las", "--output", out, "--room", "room01", "--visible-only")
    las = laspy.read(str(out))
    df = table(run_out, room="room01", visible_only=True)
    assert las.header.version.major == 1 and las.header.version.minor == 4
    assert las.header.point_format.id == 7
    assert len(las.points) == len(df) > 0
    assert f"{len(df)} points" in p.stdout
    # Coordinates in 0.1 mm steps.
    for c in "xyz":
        assert np.abs(np.asarray(las[c]) - df[c].to_numpy()).max() <= 0.5e-4 + 1e-9
    np.testing.assert_array_equal(np.asarray(las.red), df["r"].fillna(0).to_numpy(np.uint16) * 257)
    names = set(las.point_format.extra_dimension_names)
    assert {"temperature_c", "tir_raw", "emissivity", "rgb_visible", "tir_visible", "label"} <= names
    t = df["temperature_c"].to_numpy(np.float32, na_value=np.nan)
    got = np.asarray(las["temperature_c"], np.float32)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(t))
    np.testing.assert_array_equal(got[~np.isnan(t)], t[~np.isnan(t)])
    np.testing.assert_array_equal(np.asarray(las["tir_raw"]), df["tir_raw"].fillna(0).to_numpy(np.uint16))
    assert np.asarray(las["tir_visible"]).all()
    np.testing.assert_array_equal(np.asarray(las["label"]), df["label"].fillna(-1).to_numpy(np.int32))


def test_laz_equals_las(run_out, tmp_path):
    las, laz = tmp_path / "cloud.las", tmp_path / "cloud.laz"
    thermoflow("export", run_out, "--format", "las", "--output", las, "--room", "room00")
    thermoflow("export", run_out, "--format", "laz", "--output", laz, "--room", "room00")
    a, b = laspy.read(str(las)), laspy.read(str(laz))
    assert laz.stat().st_size < las.stat().st_size
    assert len(a.points) == len(b.points) > 0
    for dim in ["X", "Y", "Z", "red", "temperature_c", "tir_raw", "tir_visible", "label"]:
        np.testing.assert_array_equal(np.asarray(a[dim]), np.asarray(b[dim]))


def test_e57_read_by_libe57format(run_out, tmp_path):
    """pye57 (libE57Format) reads one scan per partition; its pose puts the points where the
    table has them; the extension fields hold the temperatures and raw counts."""
    out = tmp_path / "cloud.e57"
    thermoflow("export", run_out, "--format", "e57", "--output", out)
    e = pye57.E57(str(out))
    df = table(run_out)
    scans = df[["room", "scan"]].drop_duplicates().to_records(index=False)
    assert e.scan_count == len(scans) > 0
    for i, (room, scan) in enumerate(scans):
        h = e.get_header(i)
        assert h["name"].value() == f"{room}/{scan}"
        rows = df[(df["room"] == room) & (df["scan"] == scan)]
        assert h.point_count == len(rows)
        raw = e.read_scan_raw(i, ignore_unsupported_fields=True)
        local = np.stack([raw["cartesianX"], raw["cartesianY"], raw["cartesianZ"]], axis=1)
        world = local @ h.rotation_matrix.T + h.translation
        np.testing.assert_allclose(world, rows[["x", "y", "z"]].to_numpy(), atol=1e-9)
        n = h.point_count
        temp, tir_raw = np.empty(n, np.float32), np.empty(n, np.float64)
        buffers = libe57.VectorSourceDestBuffer()
        buffers.append(libe57.SourceDestBuffer(e.image_file, "thermoflow:temperatureC", temp, n, True, True))
        buffers.append(libe57.SourceDestBuffer(e.image_file, "thermoflow:tirRaw", tir_raw, n, True, True))
        reader = h.points.reader(buffers)
        reader.read()
        reader.close()
        t = rows["temperature_c"].to_numpy(np.float32, na_value=np.nan)
        np.testing.assert_array_equal(np.isnan(temp), np.isnan(t))
        np.testing.assert_array_equal(temp[~np.isnan(t)], t[~np.isnan(t)])
        np.testing.assert_array_equal(tir_raw, rows["tir_raw"].fillna(0).to_numpy(np.float64))


def test_export_refuses_what_is_not_there(run_out, tmp_path):
    p = thermoflow("export", run_out, "--format", "ply", "--output", tmp_path / "x.ply", "--room", "nosuch", check=False)
    assert p.returncode == 2 and "no room 'nosuch'" in p.stderr
    assert not (tmp_path / "x.ply").exists()
    p = thermoflow("export", tmp_path, "--format", "ply", "--output", tmp_path / "x.ply", check=False)
    assert p.returncode == 2 and "no points table here" in p.stderr


def test_ply_with_cloudcompare_names(run_out, tmp_path):
    out = tmp_path / "cc.ply"
    thermoflow("export", run_out, "--format", "ply", "--output", out, "--cloudcompare-names", "--scan", "s000")
    names = [p.name for p in PlyData.read(str(out))["vertex"].properties]
    assert names[:6] == ["x", "y", "z", "red", "green", "blue"]
    assert "scalar_temperature_c" in names and "scalar_tir_visible" in names and "intensity" in names
    assert len(PlyData.read(str(out))["vertex"].data) == len(table(run_out).query("scan == 's000'"))


def test_ifc_elements_read_by_ifcopenshell(tmp_path):
    """IfcOpenShell reads the IFC4 file: one entity per element of the tables, in its room's
    space, of the class its points' synthetic labels say (light, cooling panel, radiator,
    pipe), its property set equal to the elements table, its box where the table's is. Its own
    campaign: the shared one is too sparse (4 poses) to show a radiator or a whole pipe."""
    import duckdb
    import ifcopenshell
    import ifcopenshell.geom
    import ifcopenshell.util.element as ue
    import ifcopenshell.util.placement
    campaign, run_out = tmp_path / "campaign", tmp_path / "run"
    thermoflow("synth", "--out", campaign, "--rooms", 2, "--seed", 5, "--poses", 12, "--points", 20000,
               "--rgb-size", "320x180", "--tir-size", "232x174")
    thermoflow("run", campaign, "--out", run_out, "--workers", 2, "--quiet")
    out = tmp_path / "elements.ifc"
    thermoflow("export", run_out, "--format", "ifc", "--output", out)
    f = ifcopenshell.open(str(out))
    assert f.schema == "IFC4"
    rows = duckdb.sql(f"""select * from read_parquet('{run_out}/elements/**/*.parquet', hive_partitioning = true)""").df()
    proxies = f.by_type("IfcElement")
    assert len(proxies) == len(rows) > 0
    # The truth: the synthetic label most of an element's points carry.
    truth = duckdb.sql(f"""
        select e.room, e.element, mode(p.label) as label
        from read_parquet('{run_out}/element_points/**/*.parquet', hive_partitioning = true) e
        join read_parquet('{run_out}/points/**/*.parquet', hive_partitioning = true) p
          on p.room = e.room and p.scan = e.scan and p.point = e.point
        group by e.room, e.element""").df()
    want = {6: ("IfcSpaceHeater", None), 8: ("IfcLightFixture", None), 9: ("IfcBuildingElementProxy", "cooling panel"),
            10: ("IfcPipeSegment", None)}
    classes = set()
    assert sorted(s.Name for s in f.by_type("IfcSpace")) == sorted(rows["room"].unique())
    settings = ifcopenshell.geom.settings()
    settings.set(settings.USE_WORLD_COORDS, True)
    for p in proxies:
        pset = ue.get_psets(p)["Pset_ThermoflowElement"]
        row = rows[(rows["room"] == pset["Room"]) & (rows["element"] == pset["Element"])].iloc[0]
        assert pset["Kind"] == row["kind"] and pset["Points"] == row["n_points"] and pset["Scans"] == row["n_scans"]
        label = int(truth[(truth["room"] == pset["Room"]) & (truth["element"] == pset["Element"])]["label"].iloc[0])
        entity, object_type = want[label]
        assert p.is_a() == entity, (pset["Room"], pset["Element"], label, p.is_a(), pset["Class"])
        if object_type:
            assert p.ObjectType == object_type and p.PredefinedType == "USERDEFINED"
        classes.add(p.is_a())
        assert abs(pset["MeanTemperature"] - row["t_mean_c"]) < 1e-4
        assert ue.get_container(p).Name == row["room"]
        # Placed at its centroid (the placements composed into room coordinates), within 1 mm.
        at = ifcopenshell.util.placement.get_local_placement(p.ObjectPlacement)[:3, 3]
        np.testing.assert_allclose(at, row[["cx", "cy", "cz"]].to_numpy(float), atol=1e-3)
        v = np.array(ifcopenshell.geom.create_shape(settings, p).geometry.verts).reshape(-1, 3)
        lo = row[["x_min", "y_min", "z_min"]].to_numpy(float)
        hi = row[["x_max", "y_max", "z_max"]].to_numpy(float)
        np.testing.assert_allclose(v.min(axis=0), lo, atol=1e-6)
        np.testing.assert_allclose(v.max(axis=0), np.maximum(hi, lo + 0.01), atol=1e-6)
    # The campaign holds every class.
    assert classes == {"IfcSpaceHeater", "IfcLightFixture", "IfcBuildingElementProxy", "IfcPipeSegment"}
    # Schema-valid: attribute types, counts, where-rules of IFC4, as IfcOpenShell checks them.
    import ifcopenshell.validate
    logger = ifcopenshell.validate.json_logger()
    ifcopenshell.validate.validate(f, logger, express_rules=True)
    assert logger.statements == [], logger.statements[:5]


def cloudcompare():
    """CloudCompare's command-line program, installed from Debian's packages when missing."""
    return debian_program("CloudCompare", "cloudcompare")


def test_cloudcompare_opens_and_resaves_the_ply(run_out, tmp_path):
    exe = cloudcompare()
    cloud = tmp_path / "cloud.ply"
    thermoflow("export", run_out, "--format", "ply", "--output", cloud, "--cloudcompare-names")
    before = PlyData.read(str(cloud), mmap=False)["vertex"].data  # CloudCompare rewrites the file in place
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
    p = subprocess.run([exe, "-SILENT", "-NO_TIMESTAMP", "-O", str(cloud), "-C_EXPORT_FMT", "PLY",
                        "-PLY_EXPORT_FMT", "BINARY_LE", "-SAVE_CLOUDS"], env=env, capture_output=True, text=True,
                       timeout=300, cwd=tmp_path)
    assert p.returncode == 0, p.stdout + p.stderr
    after = PlyData.read(str(cloud))["vertex"]
    names = {q.name for q in after.properties}
    assert len(after.data) == len(before) > 0
    wanted = {"temperature_c", "tir_raw", "emissivity", "rgb_visible", "tir_visible", "label", "range_m"}
    assert {f"scalar_{n}" for n in wanted} <= names, names
    t0, t1 = before["scalar_temperature_c"], after.data["scalar_temperature_c"]
    np.testing.assert_array_equal(np.isnan(t0), np.isnan(t1))
    np.testing.assert_array_equal(t0[~np.isnan(t0)], t1[~np.isnan(t0)])
