"""`thermoflow report`: the folder's data against the run's tables (the binary cloud decoded
here from its documented layout, independently of the page's own decoder), the vendored
files against their pins, bad input, and the page itself in headless Chromium (Debian's
package, driven by Playwright): no console errors, a drawn canvas, one row per element, a
clicked point's temperature equal to the points table's, a room toggle that changes the
picture, and the frame rate while orbiting.

THERMOFLOW_REPORT_RUN=DIR uses that run's output instead of the small fixture (the README's
screenshots come from the demo run, the benchmarks page's load time from big4);
THERMOFLOW_SCREENSHOTS=DIR writes the screenshots there; THERMOFLOW_REPORT_STATS=FILE writes
the measured load time, frame rate and size as JSON."""
import base64
import hashlib
import json
import os
import shutil
import time
import tomllib
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from pandas import isna as pd_isna

from conftest import ROOT, debian_program, thermoflow

VENDOR = ROOT / "src" / "tools" / "report" / "vendor"


@pytest.fixture(scope="module")
def source_run(run_out):
    d = os.environ.get("THERMOFLOW_REPORT_RUN")
    return Path(d) if d else run_out


@pytest.fixture(scope="module")
def report(source_run, tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "report"
    t = time.time()
    p = thermoflow("report", source_run, "--out", out, "--json")
    summary = json.loads(p.stdout)
    summary["seconds"] = time.time() - t
    return out, summary


def meta_of(report_dir):
    text = (report_dir / "data" / "meta.js").read_text()
    prefix = "window.THERMOFLOW_META = "
    assert text.startswith(prefix) and text.rstrip().endswith(";")
    return json.loads(text[len(prefix):].rstrip().rstrip(";"))


def decode_chunk(path):
    """A room's chunk, read by the layout docs/report.md gives (not by the page's code)."""
    text = path.read_text()
    head, b64, tail = text.split('"')
    ri, n = (int(v) for v in head[len("thermoflowCloud("):].rstrip(",").split(","))
    assert tail.strip() == ");"
    b = base64.b64decode(b64)
    assert len(b) == 22 * n
    u16 = lambda off, count: np.frombuffer(b, "<u2", count, off)
    return ri, {
        "point": np.frombuffer(b, "<u4", n, 0),
        "pos": u16(4 * n, 3 * n).reshape(n, 3),
        "temp": u16(10 * n, n),
        "scan": u16(12 * n, n),
        "emis": u16(14 * n, n),
        "range": u16(16 * n, n),
        "rgb": np.frombuffer(b, "u1", 3 * n, 18 * n).reshape(n, 3),
        "flags": np.frombuffer(b, "u1", n, 21 * n),
    }


def points_table(run, room):
    import pyarrow.dataset as ds
    t = ds.dataset(run / "points" / f"room={room}", format="parquet", partitioning="hive").to_table(
        columns=["scan", "point", "x", "y", "z", "temperature_c", "emissivity", "range_m", "r", "g", "b",
                 "rgb_visible", "tir_visible"])
    return t.to_pandas()


def test_the_cloud_holds_the_points_of_the_tables(report, source_run):
    out, summary = report
    meta = meta_of(out)
    t_lo, t_hi = meta["cloud"]["t_range_c"]
    total = 0
    for room in meta["rooms"]:
        ri, c = decode_chunk(out / room["cloud"])
        assert ri == room["index"]
        n = len(c["point"])
        total += n
        tab = points_table(source_run, room["name"])
        tab["scan"] = tab["scan"].astype(str)
        idx = {(s, int(p)): i for i, (s, p) in enumerate(zip(tab["scan"], tab["point"]))}
        rows = np.array([idx[(room["scans"][s], int(p))] for s, p in zip(c["scan"], c["point"])])
        assert len(set(rows.tolist())) == n, "a point appears twice"
        lo, span = np.array(room["lo"]), np.array(room["span"])
        xyz = lo + c["pos"] / 65535.0 * span
        want = tab[["x", "y", "z"]].to_numpy()[rows]
        assert np.all(np.abs(xyz - want) <= span / 65535.0 * 0.5 + 1e-9)
        temp = tab["temperature_c"].to_numpy(dtype=float, na_value=np.nan)[rows]
        q = c["temp"].astype(float)
        decoded = np.where(q == 0, np.nan, t_lo + (q - 1) / 65534.0 * (t_hi - t_lo))
        assert np.array_equal(np.isnan(decoded), np.isnan(temp))
        ok = ~np.isnan(temp)
        assert np.all(np.abs(decoded[ok] - temp[ok]) <= (t_hi - t_lo) / 65534.0 * 0.5 + 1e-4)
        assert np.allclose(c["emis"] / 1e4, tab["emissivity"].to_numpy()[rows], atol=5.1e-5)
        assert np.allclose(c["range"] / 1e3, np.minimum(tab["range_m"].to_numpy()[rows], 65.535), atol=5.1e-4)
        rgbv, tirv = tab["rgb_visible"].to_numpy()[rows], tab["tir_visible"].to_numpy()[rows]
        assert np.array_equal(c["flags"], rgbv.astype(np.uint8) | (tirv.astype(np.uint8) << 1))
        rgb = tab[["r", "g", "b"]].to_numpy(dtype=float, na_value=0)[rows]
        assert np.array_equal(c["rgb"][rgbv], rgb[rgbv].astype(np.uint8))
    assert total == summary["points_in_report"] == meta["cloud"]["points_in_report"]
    if summary["points_total"] <= 2_000_000:
        assert total == summary["points_total"], "below the default cap every point is in the report"


def test_a_capped_report_is_a_uniform_subsample(run_out, tmp_path):
    out = tmp_path / "r"
    s = json.loads(thermoflow("report", run_out, "--out", out, "--max-points", 10000, "--json").stdout)
    assert abs(s["points_in_report"] - 10000) < 400, s
    share = s["points_in_report"] / s["points_total"]
    for room in meta_of(out)["rooms"]:
        _, c = decode_chunk(out / room["cloud"])
        per_scan = np.bincount(c["scan"], minlength=len(room["scans"]))
        tab = pq.read_table(run_out / "scans").to_pandas()
        for si, scan in enumerate(room["scans"]):
            n = int(tab[(tab["room"] == room["name"]) & (tab["scan"] == scan)]["n_points"].iloc[0])
            assert abs(per_scan[si] - share * n) < 5 * np.sqrt(share * n) + 5, (scan, per_scan[si], share * n)
        # The chunk is ordered by its sampling key, so any prefix is spread over the scans too.
        first = np.bincount(c["scan"][: len(c["scan"]) // 4], minlength=len(room["scans"]))
        assert first.min() > 0.5 * first.mean()


def test_elements_and_their_thumbnails(report, source_run):
    out, _ = report
    meta = meta_of(out)
    el = pq.read_table(source_run / "elements").to_pandas()
    listed = [(r["name"], e["element"]) for r in meta["rooms"] for e in r["elements"]]
    assert sorted(listed) == sorted(zip(el["room"].astype(str), el["element"].astype(int)))
    thumbs = [e["thumbnail"] for r in meta["rooms"] for e in r["elements"] if e["thumbnail"]]
    assert len(thumbs) == len(listed), meta["warnings"]
    from PIL import Image
    for t in thumbs:
        img = Image.open(out / t["file"])
        assert img.width >= 96 and np.asarray(img).std() > 5, t


def test_vendored_files_match_their_pins():
    lock = tomllib.loads((VENDOR / "VENDOR.toml").read_text())
    for p in lock["package"]:
        assert hashlib.sha256((VENDOR / p["vendored"]).read_bytes()).hexdigest() == p["sha256"], p["name"]
        assert (VENDOR / p["licence_file"]).stat().st_size > 100
        assert p["tarball"].startswith("https://registry.npmjs.org/") and p["integrity"].startswith("sha512-")


def test_own_files_ask_for_nothing_over_the_network(report):
    out, _ = report
    for f in ["index.html", "report.js", "viewer.js", "report.css"]:
        text = (out / f).read_text()
        assert "http://" not in text and "https://" not in text, f


def test_bad_input_is_one_line_and_leaves_nothing(tmp_path, run_out):
    p = thermoflow("report", tmp_path / "nothing-here", check=False)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "run.json" in p.stderr, p.stderr
    busy = tmp_path / "mine"
    busy.mkdir()
    (busy / "notes.txt").write_text("keep me")
    p = thermoflow("report", run_out, "--out", busy, check=False)
    assert p.returncode != 0 and str(busy) in p.stderr and "not a thermoflow report" in p.stderr, p.stderr
    assert (busy / "notes.txt").read_text() == "keep me" and sorted(os.listdir(busy)) == ["notes.txt"]
    assert [f for f in os.listdir(tmp_path) if "partial" in f] == []
    p = thermoflow("report", run_out, "--out", tmp_path / "r", "--room", "no-such-room", check=False)
    assert p.returncode == 2 and "no-such-room" in p.stderr
    # A run whose campaign has moved: the report goes on without thumbnails and says why.
    moved = tmp_path / "moved"
    shutil.copytree(run_out, moved, ignore=shutil.ignore_patterns("report"))
    run = json.loads((moved / "run.json").read_text())
    run["campaign"] = str(tmp_path / "gone")
    (moved / "run.json").write_text(json.dumps(run))
    p = thermoflow("report", moved, "--out", tmp_path / "rm")
    assert "no element thumbnails or sensitivity" in p.stderr and "gone" in p.stderr, p.stderr
    meta = meta_of(tmp_path / "rm")
    assert meta["sensitivity"] is None and all(e["thumbnail"] is None for r in meta["rooms"] for e in r["elements"])
    # A second report into the same folder replaces the first.
    thermoflow("report", run_out, "--out", tmp_path / "r2", "--max-points", 1000)
    thermoflow("report", run_out, "--out", tmp_path / "r2", "--max-points", 2000)
    assert 1800 < meta_of(tmp_path / "r2")["cloud"]["points_in_report"] < 2200


# ---- the page in a real browser ----

CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--no-first-run", "--disable-quic"]


def chromium():
    """Debian's Chromium, installed when missing."""
    return debian_program("chromium", "chromium")


def canvas_pixels(page):
    from PIL import Image
    import io
    return np.asarray(Image.open(io.BytesIO(page.locator("#cloud").screenshot())).convert("RGB")).astype(int)


def test_the_page_in_headless_chromium(report, source_run):
    exe = chromium()
    from playwright.sync_api import sync_playwright
    out, summary = report
    meta = meta_of(out)
    shots = os.environ.get("THERMOFLOW_SCREENSHOTS")
    stats = {"points_in_report": summary["points_in_report"], "points_total": summary["points_total"],
             "bytes": summary["bytes"], "report_seconds": summary["seconds"]}
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS, headless=True)
        page = browser.new_page(viewport={"width": 1280, "height": 900})
        problems = []
        page.on("console", lambda m: problems.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: problems.append(str(e)))
        start = time.time()
        page.goto((out / "index.html").as_uri())
        page.wait_for_function("window.thermoflowReport && window.thermoflowReport.loadMs !== null", timeout=60000)
        stats["load_seconds"] = time.time() - start
        stats["load_ms_in_page"] = page.evaluate("window.thermoflowReport.loadMs")
        assert page.evaluate("window.thermoflowReport.stats().pointsLoaded") == summary["points_in_report"]

        # The canvas draws the cloud.
        before = canvas_pixels(page)
        background = np.array([18, 20, 26])
        drawn = np.abs(before - background).sum(axis=2) > 30
        assert drawn.mean() > 0.03, f"only {drawn.mean():.3%} of the canvas drawn"
        assert len(np.unique(before[drawn].reshape(-1, 3), axis=0)) > 50

        # One row per element of the tables.
        n_elements = pq.read_metadata(source_run / "elements" / f"room={meta['rooms'][0]['name']}" / "part-0.parquet").num_rows
        n_all = sum(len(r["elements"]) for r in meta["rooms"])
        assert page.locator("tr.element-row").count() == n_all
        assert page.locator("#elements-0 tr.element-row").count() == n_elements

        # Click known points: the front-most in view of a sample of the report's own points
        # with a temperature, until a click shows one (a nearer point without a temperature
        # may cover one); every pick must agree with the points table.
        ri, c = decode_chunk(out / meta["rooms"][0]["cloud"])
        room = meta["rooms"][0]
        lo, span = np.array(room["lo"]), np.array(room["span"])
        with_t = np.flatnonzero(c["temp"] != 0)[:600]
        box = page.locator("#cloud").bounding_box()
        inside = []
        for i in with_t:
            xyz = (lo + c["pos"][i] / 65535.0 * span).tolist()
            p = page.evaluate("([r, x]) => window.thermoflowReport.project(r, x)", [ri, xyz])
            if p and box["x"] + 10 < p["x"] < box["x"] + box["width"] - 10 and box["y"] + 10 < p["y"] < box["y"] + box["height"] - 10:
                inside.append((p["depth"], int(i), p))
        assert inside, "no point of the first room inside the view"
        tables = {}
        clicked = None
        for _, i, target in sorted(inside)[:20]:
            page.mouse.click(target["x"], target["y"])
            pick = page.evaluate("window.thermoflowReport.lastPick")
            assert pick is not None, "the click picked nothing"
            shown = page.locator("#pick-temperature td").nth(1).inner_text()
            if pick["room"] not in tables:
                tables[pick["room"]] = points_table(source_run, pick["room"])
            tab = tables[pick["room"]]
            row = tab[(tab["scan"].astype(str) == pick["scan"]) & (tab["point"] == pick["point"])]
            assert len(row) == 1
            # The picked point lies under the cursor.
            p = page.evaluate("([r, x]) => window.thermoflowReport.project(r, x)",
                              [[r["name"] for r in meta["rooms"]].index(pick["room"]), row[["x", "y", "z"]].iloc[0].tolist()])
            assert abs(p["x"] - target["x"]) <= 6.5 and abs(p["y"] - target["y"]) <= 6.5
            table_t = row["temperature_c"].iloc[0]
            if pd_isna(table_t):
                assert shown.startswith("none"), shown
                continue
            assert abs(float(shown.split()[0]) - float(table_t)) <= 0.01, (shown, table_t)
            clicked = {"room": pick["room"], "scan": pick["scan"], "point": pick["point"], "shown": shown,
                       "table_c": float(table_t), "is_the_target": pick["point"] == int(c["point"][i])}
            break
        assert clicked is not None, "no click showed a temperature"
        stats["clicked"] = clicked

        if shots:
            Path(shots).mkdir(parents=True, exist_ok=True)
            page.locator("#viewer").screenshot(path=str(Path(shots) / "report-viewer.png"))

        # Frame rate while orbiting at the default level of detail.
        orbit = page.evaluate("window.thermoflowReport.orbit(3000)")
        stats["orbit"] = orbit
        print(f"\nreport: {summary['points_in_report']} points, {summary['bytes'] / 1e6:.1f} MB, "
              f"loaded in {stats['load_seconds']:.2f} s, orbit {orbit['fps']:.1f} frames/s at {orbit['points']} points")

        # Hiding a room changes the picture.
        if len(meta["rooms"]) > 1:
            page.evaluate("window.thermoflowReport.viewer.draw()")
            shown_all = canvas_pixels(page)
            frames = page.evaluate("window.thermoflowReport.viewer.frames")
            page.locator("#room-toggle-0").click()
            page.wait_for_function(f"window.thermoflowReport.viewer.frames > {frames}", timeout=30000)
            page.evaluate("new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r)))")
            hidden = canvas_pixels(page)
            changed = (np.abs(shown_all - hidden).sum(axis=2) > 30).mean()
            assert changed > 0.005, f"hiding room 0 changed {changed:.3%} of the canvas"
            page.locator("#room-toggle-0").click()
            page.wait_for_timeout(300)

        if shots:
            page.locator("#reset").click()
            page.wait_for_timeout(1500)
            page.screenshot(path=str(Path(shots) / "report-page.png"), full_page=False)
            page.locator(".room").first.screenshot(path=str(Path(shots) / "report-room.png"))
        assert problems == [], problems
        browser.close()
    if os.environ.get("THERMOFLOW_REPORT_STATS"):
        Path(os.environ["THERMOFLOW_REPORT_STATS"]).write_text(json.dumps(stats, indent=1))
