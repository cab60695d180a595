"""The report read as a reader would: provenance on every page, honest statistics, captions whose
counts are the artefacts', safe opening of artefacts, and the 3-D view in a real browser."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from reports.build import build_report
from toolkit.evaluation.stats import distance_statistics
from toolkit.io.clouds import read_cloud, write_cloud

pytestmark = pytest.mark.slow  # builds the report and opens it in a browser (~1 min)

CAP = 0.09


def _with_extras(run: Path) -> Path:
    """Add what make_run lacks: a capped C2C, a cross section, a DEM with its gap fill, the TLS
    cloud behind the calibration, and Table 1 flags (planes.json)."""
    import affine

    from toolkit.io.dem import DEM, write_dem

    rng = np.random.default_rng(7)
    c2c = run / "evaluation" / "c2c_livox_vlp16"
    d = pd.read_parquet(c2c / "distances.parquet")["distance"].to_numpy()
    beyond = d >= CAP
    d = np.where(beyond, CAP, d)
    pd.DataFrame({"distance": d}).to_parquet(c2c / "distances.parquet")
    s = json.loads((c2c / "c2c.json").read_text())
    s.update(distance_statistics(d), max_distance=CAP, n_beyond_max=int(beyond.sum()), n_undefined=0)
    (c2c / "c2c.json").write_text(json.dumps(s))
    # the stages' own figures that the report redraws (and so must leave out)
    from reports.figures import histogram

    histogram(d, c2c / "c2c_histogram.png", "distance (m)", "the stage's histogram")
    histogram(np.sin(np.arange(500)), run / "evaluation" / "dem" / "cross_section_east-west.png", "dz (m)",
              "the stage's cross section")
    # DEM: 60 x 50 cells of 1 m with a 6 x 5 hole; the gap fill filled 12 of its cells
    z = np.fromfunction(lambda r, c: 100 + 0.05 * c + 0.02 * r, (60, 50))
    z[20:26, 30:35] = np.nan
    filled = z.copy()
    filled[21:23, 31:37] = 101.0  # 2 x 4 of the hole's cells (and 2 x 2 already valid)
    t = affine.Affine(1.0, 0, 500000.0, 0, -1.0, 400060.0)
    write_dem(run / "data" / "dem.tif", DEM(z=z, transform=t))
    write_dem(run / "evaluation" / "dem" / "dem_filled.tif", DEM(z=filled, transform=t))
    n = 400
    dz = np.r_[rng.normal(0, 0.05, n - 30), rng.uniform(0.6, 4.0, 30)]
    pd.DataFrame({"chainage_m": np.sort(rng.uniform(0, 80, n)), "offset_m": rng.uniform(-1, 1, n),
                  "z": 100 + dz, "dz": dz, "index": np.arange(n)}).to_csv(
        run / "evaluation" / "dem" / "cross_section_east-west.csv", index=False)
    # the TLS cloud of the calibration (a run input named like one)
    write_cloud(run / "data" / "gt.ply", np.column_stack([rng.uniform(-5, 10, 5000), rng.uniform(-5, 8, 5000),
                                                          rng.uniform(0, 2.5, 5000)]))
    log = json.loads((run / "run.json").read_text())
    log["inputs"] += ["data/dem.tif", "data/gt.ply"]
    (run / "run.json").write_text(json.dumps(log))
    # Table 1 with a feature hit by few points, a negative zero and planes.json's flags
    planes = run / "evaluation" / "planes"
    df = pd.read_csv(planes / "table.csv")
    df.loc[1, "n_sys"] = 44
    df.loc[2, "mu_sys_m"] = -0.00004
    df.to_csv(planes / "table.csv", index=False)
    rows = [{"feature": f, "few_points": bool(n_ < 100)} for f, n_ in zip(df["feature"], df["n_sys"], strict=True)]
    (planes / "planes.json").write_text(json.dumps({"rows": rows, "min_system_points": 100,
                                                    "note": "cumulative: every feature resampled to one point "
                                                            "per in-plane grid cell, then pooled."}))
    return run


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory, run_factory) -> Path:
    return _with_extras(run_factory(tmp_path_factory.mktemp("reader"), simulated=True))


@pytest.fixture(scope="module")
def built(sim_run):
    return build_report(sim_run)


def _pages(pdf: Path) -> list[str]:
    out = subprocess.run(["pdftotext", "-layout", str(pdf), "-"], capture_output=True, text=True, check=True).stdout
    pages = out.split("\f")
    return [p for p in pages if p.strip()]


def test_every_pdf_page_says_simulated(built):
    pages = _pages(built.pdf)
    assert len(pages) >= 8
    for i, p in enumerate(pages, 1):
        assert "simulated" in p.lower(), f"page {i} does not say simulated:\n{p[:300]}"
    html = built.html.read_text(encoding="utf-8")
    assert "SIMULATED by mirrorlidar simulate" in html and "seed 1" in html
    # every section header and every figure caption says what data it shows
    assert len(re.findall(r"<h2>\d+\. [^<]*<span class=\"prov\">\(simulated data", html)) == len(built.sections)
    caps = re.findall(r"<figcaption>(.*?)</figcaption>", html, flags=re.S)
    assert len(caps) >= 15 and all("[simulated data" in c for c in caps)
    # paper numbers are labelled as real data, the run's as simulated
    assert "paper (real data)" in html and "this run (simulated)" in html
    m = json.loads(built.manifest.read_text())
    assert m["provenance"]["origin"] == "simulated" and m["provenance"]["seeds"] == [1]


def test_unrecorded_origin_is_said_not_implied_real(run_dir, tmp_path):
    part = tmp_path / "part"
    shutil.copytree(run_dir / "evaluation" / "planes", part / "planes")
    res = build_report(part, pdf=False)
    html = res.html.read_text(encoding="utf-8")
    assert "origin of the data is not recorded" in html and "SIMULATED by" not in html
    assert "this run (simulated)" not in html
    assert all(s.provenance.origin == "unknown" for s in res.sections)


def test_c2c_reports_the_cap_honestly(built, sim_run):
    s = json.loads((sim_run / "evaluation" / "c2c_livox_vlp16" / "c2c.json").read_text())
    html = built.html.read_text(encoding="utf-8")
    n, nb = s["count"], s["n_beyond_max"]
    assert nb > 0
    assert f"{nb:,} ({nb / n * 100:.2f} %)" in html
    assert "counted AT the cap" in html  # c2c.json has no statistics within the cap: said loudly
    assert "capped ones counted at the cap" in html
    d = pd.read_parquet(sim_run / "evaluation" / "c2c_livox_vlp16" / "distances.parquet")["distance"].to_numpy()
    below = int(np.count_nonzero(d < CAP))
    assert f"Histogram of {below:,} distances below the cap" in html
    assert f"{nb:,} points had no reference point within it" in html
    # the section is named by what was compared (the reference's kind)
    maps = next(sec for sec in built.sections if sec.id == "maps")
    assert "VLP-16 map" in maps.title and "the VLP-16 map" in html
    # the stage's own histogram (its spike at the cap unexplained) is replaced by the report's
    assert "c2c_histogram.png" not in html


def test_c2c_within_cap_statistics_are_shown_when_present(sim_run, tmp_path):
    run = tmp_path / "r"
    shutil.copytree(sim_run / "evaluation" / "c2c_livox_vlp16", run / "c2c")
    s = json.loads((run / "c2c" / "c2c.json").read_text())
    d = pd.read_parquet(run / "c2c" / "distances.parquet")["distance"].to_numpy()
    s["within_max"] = distance_statistics(d[d < CAP])
    (run / "c2c" / "c2c.json").write_text(json.dumps(s))
    html = build_report(run, pdf=False).html.read_text(encoding="utf-8")
    assert "mean (within the cap)" in html and f"{s['within_max']['mean'] * 100:.2f} cm" in html
    assert "counted AT the cap" not in html



def test_c2c_warnings_reach_the_report(sim_run, tmp_path):
    # a stage warning in c2c.json (e.g. clouds that do not overlap) is shown beside the statistics
    run = tmp_path / "r"
    shutil.copytree(sim_run / "evaluation" / "c2c_livox_vlp16", run / "c2c")
    s = json.loads((run / "c2c" / "c2c.json").read_text())
    s["warnings"] = ["the compared and reference clouds do not overlap: test"]
    (run / "c2c" / "c2c.json").write_text(json.dumps(s))
    html = build_report(run, pdf=False).html.read_text(encoding="utf-8")
    assert "the compared and reference clouds do not overlap: test" in html

def test_table1_note_flags_and_no_negative_zero(built):
    html = built.html.read_text(encoding="utf-8")
    assert "Note: cumulative: every feature resampled" in html
    assert "B *" in html and "fewer than 100 system points" in html
    assert "-0.0" not in html and "−0.0" not in html


def test_caption_counts_equal_the_artefacts(built, sim_run):
    import html as htmllib

    html = htmllib.unescape(built.html.read_text(encoding="utf-8"))
    # Fig. 17: the slab through both maps, counted independently
    liv = read_cloud(sim_run / "mapping" / "livox" / "map.ply").xyz
    vlp = read_cloud(sim_run / "mapping" / "vlp16" / "map.ply").xyz
    c = np.median(liv[:, 1])  # the room is 20 m along x, 10 m along y: the cut is across y
    n_l = int(np.count_nonzero(np.abs(liv[:, 1] - c) <= 0.15))
    n_v = int(np.count_nonzero(np.abs(vlp[:, 1] - c) <= 0.15))
    assert f"{n_l:,} Livox + mirror points (blue, drawn on top) and {n_v:,} VLP-16 points" in html
    # DEM cross section: non-ground = more than 0.5 m above the DEM (the cloud has no classes)
    cs = pd.read_csv(sim_run / "evaluation" / "dem" / "cross_section_east-west.csv")
    assert f"{len(cs):,} points of the corridor, {int((cs['dz'] > 0.5).sum()):,} of them non-ground" in html
    assert "dem/cross_section_east-west.png" not in html  # the stage's own profile, redrawn above
    # gap fill: the cells nodata in the DEM and finite in the filled one
    assert "8 of the DEM's 30 nodata cells filled" in html
    # station layout: the calibration's stations
    assert "2 stations (1 calibration, 1 validation)" in html
    # mapping: the drawn edges are the graph's (11 consecutive accepted, 1 loop, 1 rejected)
    assert "11 accepted NDT edges (grey), 1 accepted loop closures (green), 1 rejected candidates" in html
    # the timing diagram: PPS rising edges counted from the series
    t = pd.read_csv(sim_run / "sync" / "timing.csv")
    edges = int(np.count_nonzero((t["pps"].to_numpy()[1:] > 0) & (t["pps"].to_numpy()[:-1] == 0)))
    assert f"{edges} PPS rising edge" in html


def test_special_files_are_never_read(run_dir, tmp_path):
    part = tmp_path / "part"
    shutil.copytree(run_dir / "evaluation" / "planes", part / "planes")
    (part / "c2c").mkdir()
    os.symlink("/dev/zero", part / "c2c" / "c2c.json")
    (part / "fifo").mkdir()
    os.mkfifo(part / "fifo" / "c2c.json")
    (part / "big").mkdir()
    with open(part / "big" / "dem.json", "wb") as fh:  # sparse: 100 MB claimed, nothing written
        fh.truncate(100 << 20)
    t0 = time.perf_counter()
    res = build_report(part, pdf=False)
    assert time.perf_counter() - t0 < 60
    skipped = {Path(s["path"]).parent.name for s in json.loads(res.manifest.read_text())["skipped_files"]}
    assert skipped == {"c2c", "fifo"}
    reasons = {n["id"]: n["reason"] for n in res.not_run}
    assert "more than" in reasons["dem"]  # the oversized JSON is refused before it is read


def _chromium() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("chromium is not installed (scripts/bootstrap.sh installs it)")
    return exe


def _browse(exe: str, url: str, tmp: Path, *args: str) -> subprocess.CompletedProcess:
    cmd = [exe, "--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
           "--enable-logging=stderr", "--log-level=0", f"--user-data-dir={tmp / 'profile'}",
           "--virtual-time-budget=20000", "--hide-scrollbars", *args, url]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=180)


def test_html_opens_offline_in_chromium_and_the_3d_view_draws(built, tmp_path):
    exe = _chromium()
    html = built.html.read_text(encoding="utf-8")
    assert built.html.stat().st_size <= 20 << 20
    assert not re.search(r"""<script[^>]+src=["']https?:""", html)  # nothing fetched: works offline
    url = built.html.resolve().as_uri()
    dom = _browse(exe, url, tmp_path, "--dump-dom")
    # the page logs nothing but Chromium's own performance hint about plotly's canvas reads
    console = [ln for ln in dom.stderr.splitlines() if "CONSOLE" in ln and "Canvas2D: Multiple readback" not in ln]
    assert console == [], console
    body = re.search(r"<body[^>]*>", dom.stdout).group(0)
    assert "data-errors" not in body, body  # no uncaught error on the page
    drawn = re.findall(r'id="(view3d_[^"]+)"[^>]*data-drawn="1"', dom.stdout)
    assert {"view3d_maps", "view3d_c2c_0"} <= set(drawn), drawn
    shot = tmp_path / "view.png"
    r = _browse(exe, url, tmp_path, f"--screenshot={shot}", "--window-size=1200,2400")
    assert shot.is_file(), r.stderr[-2000:]
    import matplotlib.image as mpimg

    img = mpimg.imread(str(shot))[..., :3]
    # the view's points: many pixels of the two map colours (blue #1f5fbf, red #d62728)
    blue = np.all(np.abs(img - np.array([0x1F, 0x5F, 0xBF]) / 255) < 0.12, axis=-1)
    red = np.all(np.abs(img - np.array([0xD6, 0x27, 0x28]) / 255) < 0.12, axis=-1)
    assert blue.sum() > 500 and red.sum() > 200, (blue.sum(), red.sum())
