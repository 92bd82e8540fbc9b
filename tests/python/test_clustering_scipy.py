"""Clustering against scipy: cKDTree.query_pairs + csgraph.connected_components on the same
points give the same partition as `thermoflow cluster` (the engine's incremental dataflow)."""
import numpy as np
import pandas as pd
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from conftest import thermoflow


def scipy_labels(xyz, radius, min_points):
    pairs = cKDTree(xyz).query_pairs(radius, output_type="ndarray")
    n = len(xyz)
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, lab = connected_components(g, directed=False)
    sizes = np.bincount(lab)
    return np.where(sizes[lab] >= min_points, lab, -1)


def same_partition(a, b):
    """Same groups, any numbering; -1 (dropped) must agree exactly."""
    if not np.array_equal(a < 0, b < 0):
        return False
    keep = a >= 0
    pairs = set(zip(a[keep], b[keep]))
    return len(pairs) == len(set(a[keep])) == len(set(b[keep]))


def ours(tmp_path, xyz, radius, min_points, chunk):
    f = tmp_path / "points.csv"
    pd.DataFrame(xyz, columns=["x", "y", "z"]).to_csv(f, index=False, float_format="%.17g")
    p = thermoflow("cluster", f, "--radius", radius, "--min-points", min_points, "--chunk", chunk)
    from io import StringIO
    t = pd.read_csv(StringIO(p.stdout))
    return t["cluster"].fillna(-1).astype(int).to_numpy()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_clumps_match_scipy(tmp_path, seed):
    rng = np.random.default_rng(seed)
    centres = rng.uniform(0, 3, size=(25, 3))
    xyz = np.concatenate([c + rng.normal(0, rng.uniform(0.02, 0.12), size=(rng.integers(5, 400), 3)) for c in centres])
    xyz = np.concatenate([xyz, rng.uniform(0, 3, size=(300, 3))])
    radius, min_points = [0.04, 0.06, 0.1][seed], [1, 20, 50][seed]
    a = ours(tmp_path, xyz, radius, min_points, chunk=997)
    b = scipy_labels(xyz, radius, min_points)
    assert (b >= 0).any() and len(set(b[b >= 0])) > 3
    assert same_partition(a, b)


def test_selected_points_of_a_run_match_scipy(tmp_path, run_out):
    """The points of a run's elements (selected points that reached a cluster) re-clustered."""
    pts = pd.read_parquet(run_out / "points")
    ep = pd.read_parquet(run_out / "element_points")
    for df in (pts, ep):
        df["room"] = df["room"].astype(str)
        df["scan"] = df["scan"].astype(str)
    m = ep.merge(pts, on=["room", "scan", "point"])
    room = m["room"].iloc[0]
    xyz = m[m["room"] == room][["x", "y", "z"]].to_numpy()
    a = ours(tmp_path, xyz, 0.04, 1, chunk=500)
    b = scipy_labels(xyz, 0.04, 1)
    assert same_partition(a, b)


def test_elements_tables_read_by_duckdb_and_pandas(run_out):
    import duckdb
    con = duckdb.connect()
    n, kinds = con.execute(
        f"SELECT count(*), count(DISTINCT kind) FROM read_parquet('{run_out}/elements/**/*.parquet', hive_partitioning = true)"
    ).fetchone()
    assert n > 0 and kinds >= 1
    # Every element's n_points equals its rows in element_points.
    bad = con.execute(
        f"""SELECT count(*) FROM read_parquet('{run_out}/elements/**/*.parquet', hive_partitioning = true) e
            LEFT JOIN (SELECT room, element, count(*) AS k FROM read_parquet('{run_out}/element_points/**/*.parquet',
                       hive_partitioning = true) GROUP BY room, element) p USING (room, element)
            WHERE p.k IS NULL OR p.k <> e.n_points"""
    ).fetchone()[0]
    assert bad == 0
    e = pd.read_parquet(run_out / "elements")
    assert set(e["kind"]) <= {"hot", "cold"}
    assert (e["x_min"] <= e["cx"]).all() and (e["cx"] <= e["x_max"]).all()
    assert not e[["cx", "cy", "cz", "t_mean_c"]].isna().any().any()
