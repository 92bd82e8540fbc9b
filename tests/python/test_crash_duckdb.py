"""Crash safety: SIGKILL at random moments of a run and of a reprocess leaves the output
readable by DuckDB and pyarrow (every file either the old or the new complete one), the
lineage tells what is left to do, and a rerun finishes to the tables of a clean run."""
import json
import os
import random
import re
import shutil
import signal
import subprocess
import time
from pathlib import Path

import duckdb
import pyarrow.parquet as pq

from conftest import thermoflow


def exe():
    from conftest import ROOT
    return os.environ.get("THERMOFLOW_BIN", str(ROOT / "target" / "debug" / "thermoflow"))


def parquet_files(d: Path):
    return sorted(p.relative_to(d) for p in d.rglob("*.parquet"))


def assert_readable(out: Path):
    files = parquet_files(out)
    for f in files:
        pq.ParquetFile(out / f).read()  # complete, valid files only
    con = duckdb.connect()
    for table in ["points", "elements", "element_points", "scans"]:
        if (out / table).is_dir() and list((out / table).rglob("*.parquet")):
            con.execute(f"SELECT count(*) FROM read_parquet('{out}/{table}/**/*.parquet', hive_partitioning = true)").fetchone()
    return files


def explain(campaign, out):
    return json.loads(thermoflow("run", campaign, "--out", out, "--explain", "--json").stdout)


def set_emissivity(campaign: Path, e: float):
    p = campaign / "campaign.toml"
    text = p.read_text()
    text = re.sub(r"(?m)^emissivity = .*$", f"emissivity = {e}", text)
    p.write_text(text)


def kill_at_random(campaign, out, rng, seconds, times, reset=None):
    """Starts runs on `out` and SIGKILLs each at a random moment; checks the output after each.
    Returns how many kills left work undone. With `reset` (a copy of `out` before the run),
    each attempt starts from it, so every kill interrupts a whole run, however short; then
    attempts go on (up to 3 × `times`) until one left work undone."""
    interrupted = 0
    attempts = 0
    while attempts < times or (reset is not None and interrupted == 0 and attempts < 3 * times):
        if reset is not None:
            shutil.rmtree(out, ignore_errors=True)
            shutil.copytree(reset, out)
        p = subprocess.Popen([exe(), "run", str(campaign), "--out", str(out), "--quiet"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(min(0.05, 0.2 * seconds), 0.9 * seconds))
        p.send_signal(signal.SIGKILL)
        p.wait()
        assert_readable(out)
        plan = explain(campaign, out)  # the lineage says what is left
        interrupted += not plan["current"]
        attempts += 1
    return interrupted


def finish_and_compare(campaign, out, clean):
    thermoflow("run", campaign, "--out", out, "--quiet")
    assert explain(campaign, out)["current"]
    assert parquet_files(out) == parquet_files(clean)
    for f in parquet_files(clean):
        assert (out / f).read_bytes() == (clean / f).read_bytes(), f
    assert not [p for p in out.rglob("*.tmp")], "temporary files left behind"


def test_sigkill_during_run_and_reprocess(tmp_path):
    camp = tmp_path / "campaign"  # 16 scans: a run long enough to be killed mid-way
    thermoflow("synth", "--out", camp, "--rooms", 2, "--seed", 9, "--poses", 8, "--points", 20000,
               "--rgb-size", "320x180", "--tir-size", "232x174")
    rng = random.Random(20261214)
    clean_a = tmp_path / "clean_a"
    t0 = time.monotonic()
    thermoflow("run", camp, "--out", clean_a, "--quiet")
    seconds = time.monotonic() - t0
    out = tmp_path / "out"
    # A first run killed several times, then finished.
    assert kill_at_random(camp, out, rng, seconds, 4) >= 1
    finish_and_compare(camp, out, clean_a)
    # A reprocess after a calibration edit, killed several times, then finished.
    set_emissivity(camp, 0.87)
    clean_b = tmp_path / "clean_b"
    thermoflow("run", camp, "--out", clean_b, "--quiet")
    plan = explain(camp, out)
    assert not plan["current"] and all(s["recompute"] == ["thermal"] for s in plan["scans"]), plan
    before = tmp_path / "before"  # the output before the reprocess; each kill starts from it
    probe = tmp_path / "probe"  # how long the reprocess takes (well under a second)
    shutil.copytree(out, before)
    shutil.copytree(out, probe)
    t0 = time.monotonic()
    thermoflow("run", camp, "--out", probe, "--quiet")
    assert kill_at_random(camp, out, rng, time.monotonic() - t0, 4, reset=before) >= 1
    finish_and_compare(camp, out, clean_b)
