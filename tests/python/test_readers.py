"""DuckDB, pandas and pyarrow read thermoflow's tables as they are (DESIGN §4)."""
import json

import duckdb
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

POINTS = [
    ("point", pa.uint32(), False), ("x", pa.float64(), False), ("y", pa.float64(), False),
    ("z", pa.float64(), False), ("range_m", pa.float32(), False), ("intensity", pa.float32(), True),
    ("label", pa.int32(), True), ("rgb_u", pa.float32(), True), ("rgb_v", pa.float32(), True),
    ("rgb_visible", pa.bool_(), False), ("r", pa.uint8(), True), ("g", pa.uint8(), True),
    ("b", pa.uint8(), True), ("tir_u", pa.float32(), True), ("tir_v", pa.float32(), True),
    ("tir_visible", pa.bool_(), False), ("tir_raw", pa.uint16(), True),
    ("emissivity", pa.float32(), False), ("temperature_c", pa.float32(), True),
]


def test_pyarrow_schema_is_exact(run_out):
    f = next((run_out / "points").glob("room=*/scan=*/part-0.parquet"))
    schema = pq.read_schema(f)
    assert [(x.name, x.type, x.nullable) for x in schema] == POINTS
    scans = pq.read_schema(run_out / "scans" / "part-0.parquet")
    assert scans.field("room").type == pa.string()  # Utf8, not LargeUtf8 / Utf8View
    assert scans.field("lidar_to_world").type == pa.list_(pa.field("item", pa.float64(), nullable=False))
    assert [x.name for x in scans] == ["room", "scan", "yaw_deg", "pitch_deg", "n_points",
                                       "n_rgb_visible", "n_tir_visible", "lidar_to_world"]


def test_duckdb_reads_points_hive_partitioned(run_out):
    con = duckdb.connect()
    q = f"read_parquet('{run_out}/points/**/*.parquet', hive_partitioning = true)"
    types = dict(con.execute(f"select column_name, column_type from (describe select * from {q})").fetchall())
    assert types["point"] == "UINTEGER" and types["x"] == "DOUBLE" and types["tir_raw"] == "USMALLINT"
    assert types["r"] == "UTINYINT" and types["rgb_visible"] == "BOOLEAN" and types["temperature_c"] == "FLOAT"
    assert types["room"] == "VARCHAR" and types["scan"] == "VARCHAR"  # names start with a letter
    n, rooms, scans = con.execute(f"select count(*), count(distinct room), count(distinct room || scan) from {q}").fetchone()
    total = con.execute(f"select sum(n_points) from read_parquet('{run_out}/scans/part-0.parquet')").fetchone()[0]
    assert n == total == 2 * 4 * 6000 and rooms == 2 and scans == 8
    # Columns hold what they say: temperatures exactly where TIR-visible and not undefined.
    bad = con.execute(f"""select count(*) from {q} where (temperature_c is not null and not tir_visible)
                      or (tir_raw is null) = tir_visible or (r is null) = rgb_visible
                      or isnan(temperature_c) or (rgb_visible and rgb_u is null)""").fetchone()[0]
    assert bad == 0
    per_scan = con.execute(f"""select room, scan, count(*) filter (where tir_visible) from {q} group by all order by all""").fetchall()
    table = con.execute(f"""select room, scan, n_tir_visible from read_parquet('{run_out}/scans/part-0.parquet') order by all""").fetchall()
    assert per_scan == table


def test_pandas_reads_the_dataset(run_out):
    df = pd.read_parquet(run_out / "points", dtype_backend="pyarrow")
    assert len(df) == 2 * 4 * 6000
    assert set(df["room"].astype(str)) == {"room00", "room01"}
    scans = pd.read_parquet(run_out / "scans")
    assert all(len(m) == 16 for m in scans["lidar_to_world"])
    report = json.loads((run_out / "run.json").read_text())
    assert report["format_version"] == 1 and report["counts"]["points"] == len(df)
    # Every TIR-visible point has a temperature but those run.json counts apart.
    null = report["counts"]["null_temperature"]
    assert df["temperature_c"].notna().sum() == (
        df["tir_visible"].sum() - null["formula_undefined"] - null["thermal_edge"] - null["occluder_edge"]
    )
    assert null["not_tir_visible"] == (~df["tir_visible"]).sum()
