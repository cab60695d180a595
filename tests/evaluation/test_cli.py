"""`mirrorlidar evaluate ...` end to end on small files: outputs of DESIGN.md §4, exit codes."""

from __future__ import annotations

import csv
import json

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml
from affine import Affine
from click.testing import CliRunner
from pyproj import CRS

from cli.main import app
from toolkit.io.clouds import read_cloud, write_cloud
from toolkit.io.dem import DEM, write_dem
from toolkit.io.trajectory import Trajectory, write_tum


def _run(*args):
    return CliRunner().invoke(app, list(args), catch_exceptions=False)


def test_c2c_command(tmp_path):
    rng = np.random.default_rng(0)
    ref = np.column_stack([rng.uniform(0, 5, (5000, 2)), np.zeros(5000)])
    cmp_ = np.column_stack([rng.uniform(0, 5, (800, 2)), rng.normal(0, 0.02, 800)])
    write_cloud(tmp_path / "ref.ply", ref)
    write_cloud(tmp_path / "cmp.pcd", cmp_, pcd_xyz_dtype="float64")
    r = _run("evaluate", "c2c", str(tmp_path / "cmp.pcd"), str(tmp_path / "ref.ply"), "--max-distance", "0.5",
             "--export", str(tmp_path / "colored.ply"), "-o", str(tmp_path / "out"))
    assert r.exit_code == 0, r.output
    js = json.loads((tmp_path / "out" / "c2c.json").read_text())
    from scipy.spatial import cKDTree

    d_ref = cKDTree(ref).query(cmp_)[0]
    assert js["count"] == 800 and js["mean"] == pytest.approx(d_ref.mean(), abs=1e-9)
    d = pq.read_table(tmp_path / "out" / "distances.parquet").column("distance").to_numpy()
    np.testing.assert_allclose(d, d_ref, atol=1e-9)
    col = read_cloud(tmp_path / "colored.ply")
    np.testing.assert_allclose(col.fields["distance"], d_ref, atol=1e-6)
    assert (tmp_path / "out" / "c2c_histogram.svg").exists()

    assert "warnings" not in js  # the clouds overlap


@pytest.mark.parametrize("tiled", [False, True])
def test_c2c_of_clouds_that_do_not_overlap_warns(tmp_path, tiled):
    # a cloud in another frame (here 3 km east, 40 m up) still gets its distances, but the run says
    # they measure the gap between the clouds, on the terminal, in stage.json and in c2c.json
    rng = np.random.default_rng(2)
    ref = np.column_stack([rng.uniform(0, 5, (3000, 2)), np.zeros(3000)])
    cmp_ = ref[:500] + [3005.0, 0.0, 40.0]
    write_cloud(tmp_path / "ref.laz", ref, crs="EPSG:32633")
    write_cloud(tmp_path / "cmp.laz", cmp_, crs="EPSG:32633")
    extra = ["--tile-m", "2"] if tiled else []
    r = CliRunner().invoke(app, ["evaluate", "c2c", str(tmp_path / "cmp.laz"), str(tmp_path / "ref.laz"),
                                 "-o", str(tmp_path / "out"), *extra], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    assert "Warning: the compared and reference clouds do not overlap" in r.output
    js = json.loads((tmp_path / "out" / "c2c.json").read_text())
    gap = cmp_[:, 0].min() - ref[:, 0].max()
    expected = gap if tiled else np.hypot(gap, 40.0)  # LAS headers: x, y; in memory: x, y, z
    assert js["bounding_boxes_apart_m"] == pytest.approx(expected, abs=0.01)  # LAZ's 1 cm scale
    assert len(js["warnings"]) == 1 and ("(x, y)" if tiled else "(x, y, z)") in js["warnings"][0]
    stage = json.loads((tmp_path / "out" / "stage.json").read_text())
    assert stage["warnings"] == js["warnings"] and "warnings" not in stage["statistics"]  # said once there
    assert js["min"] >= expected - 0.01


def test_boxes_apart_is_the_gap_between_boxes():
    from toolkit.evaluation.c2c import boxes_apart_m, disjoint_warning

    lo, hi = np.zeros(3), np.ones(3)
    assert boxes_apart_m(lo, hi, lo + 0.5, hi + 0.5) == 0.0 and disjoint_warning(0.0) is None
    assert boxes_apart_m(lo, hi, lo + [3, 0, 0], hi + [3, 0, 0]) == pytest.approx(2.0)
    assert boxes_apart_m(lo + [3, 5, 0], hi + [3, 5, 0], lo, hi) == pytest.approx(np.hypot(2, 4))


@pytest.mark.slow
def test_planes_command(tmp_path):
    rng = np.random.default_rng(1)
    ref = np.column_stack([rng.uniform(0, 4, (4000, 2)), rng.normal(0, 0.002, 4000)])
    sys_ = np.column_stack([rng.uniform(0, 4, (2000, 2)), rng.normal(0.02, 0.01, 2000)])
    write_cloud(tmp_path / "ref.las", ref)
    write_cloud(tmp_path / "sys.ply", sys_)
    (tmp_path / "f.yaml").write_text(yaml.safe_dump({"sensor": [2, 2, 3], "features": [
        {"name": "A", "box": [0.5, 0.5, -0.2, 2.0, 3.5, 0.2]}, {"name": "B", "center": [3, 2, 0], "radius": 0.8}]}))
    r = _run("evaluate", "planes", "--reference", str(tmp_path / "ref.las"), "--cloud", str(tmp_path / "sys.ply"),
             "--features", str(tmp_path / "f.yaml"), "-o", str(tmp_path / "out"))
    assert r.exit_code == 0, r.output
    rows = list(csv.DictReader(open(tmp_path / "out" / "table.csv")))
    assert [x["feature"] for x in rows] == ["A", "B", "cumulative"]
    assert float(rows[0]["mu_sys_m"]) == pytest.approx(0.02, abs=0.002)
    assert float(rows[0]["distance_m"]) == pytest.approx(np.linalg.norm([1.25 - 2, 2 - 2, 0.02 - 3]), abs=0.1)
    for ext in ("md", "tex", "html"):
        assert (tmp_path / "out" / f"table.{ext}").exists()
    bad = _run("evaluate", "planes", "--reference", str(tmp_path / "ref.las"), "--cloud", str(tmp_path / "sys.ply"),
               "-o", str(tmp_path / "x"))
    assert bad.exit_code == 2 and "--features" in bad.output


@pytest.mark.slow
def test_dem_command_with_crs_cross_section_and_fill(tmp_path):
    t = Affine(1.0, 0, 500000.0, 0, -1.0, 5600050.0)
    x, y = np.meshgrid(np.arange(60) + 500000.5, 5600050 - np.arange(50) - 0.5)
    z = 100 + 0.05 * (x - 500000)
    z[20:25, 20:30] = np.nan
    write_dem(tmp_path / "dem.tif", DEM(z=z, transform=t, crs=CRS.from_epsg(32633)))
    rng = np.random.default_rng(2)
    px = rng.uniform(500002, 500058, 20000)
    py = rng.uniform(5600002, 5600048, 20000)
    pz = 100 + 0.05 * (px - 500000) + 0.1
    write_cloud(tmp_path / "c.laz", np.column_stack([px, py, pz]), crs="EPSG:32633")
    r = _run("evaluate", "dem", str(tmp_path / "c.laz"), str(tmp_path / "dem.tif"), "--polyline",
             "500005,5600010;500055,5600010", "--corridor", "2", "--fill-gaps", str(tmp_path / "filled.tif"),
             "-o", str(tmp_path / "out"))
    assert r.exit_code == 0, r.output
    js = json.loads((tmp_path / "out" / "dem.json").read_text())
    assert js["median"] == pytest.approx(0.1, abs=1e-3) and js["excluded"] > 0
    dz = pq.read_table(tmp_path / "out" / "differences.parquet").column("dz").to_numpy()
    assert dz.shape == (20000,) and np.isnan(dz).sum() == js["excluded"]
    assert (tmp_path / "out" / "cross_section_S1.png").exists()
    from toolkit.io.dem import read_dem

    filled = read_dem(tmp_path / "filled.tif")
    assert np.isfinite(filled.z[20:25, 20:30]).all()
    bad = _run("evaluate", "dem", str(tmp_path / "c.laz"), str(tmp_path / "dem.tif"), "--polyline", "1,2",
               "-o", str(tmp_path / "o2"))
    assert bad.exit_code == 2


@pytest.mark.slow
def test_trajectory_command(tmp_path):
    n = 100
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3] = np.linspace(0, 30, n)
    poses[:, 1, 3] = np.sin(np.linspace(0, 3, n)) * 5
    write_tum(tmp_path / "ref.txt", Trajectory(np.arange(n) * 0.1, poses))
    est = poses.copy()
    est[:, :3, 3] += 10.0 + np.random.default_rng(3).normal(0, 0.02, (n, 3))
    write_tum(tmp_path / "est.txt", Trajectory(np.arange(n) * 0.1, est))
    r = _run("evaluate", "trajectory", str(tmp_path / "ref.txt"), str(tmp_path / "est.txt"), "-o", str(tmp_path / "o"))
    assert r.exit_code == 0, r.output
    js = json.loads((tmp_path / "o" / "trajectory.json").read_text())
    assert js["ape"]["rmse"] < 0.06 and js["n_matched"] == n
    (tmp_path / "bad.txt").write_text("0 1 2\n")
    bad = _run("evaluate", "trajectory", str(tmp_path / "ref.txt"), str(tmp_path / "bad.txt"), "-o", str(tmp_path / "b"))
    assert bad.exit_code == 2 and "line 1" in bad.output


@pytest.mark.slow
def test_coverage_command(tmp_path):
    r = _run("evaluate", "coverage", "--simulate", "0.3", "--resolution", "1.0", "-o", str(tmp_path / "o"))
    assert r.exit_code == 0, r.output
    js = json.loads((tmp_path / "o" / "coverage.json").read_text())
    s = js["sensors"]
    assert set(s) == {"livox", "rig", "vlp16"}
    # Bare Livox fills its small cone fastest; the rig spreads the same rays over 360°.
    assert s["livox"]["final_coverage"] > s["rig"]["final_coverage"]
    assert s["rig"]["observed_el_span_deg"] == pytest.approx(38.4, abs=1.5)
    from toolkit.evaluation.coverage import pattern_directions

    t, d, _ = pattern_directions("livox", 0.1)
    write_cloud(tmp_path / "dirs.parquet", d, {"t": t})
    r2 = _run("evaluate", "coverage", "--input", f"mid40={tmp_path / 'dirs.parquet'}:livox", "-o", str(tmp_path / "o2"))
    assert r2.exit_code == 0, r2.output
    assert "mid40" in json.loads((tmp_path / "o2" / "coverage.json").read_text())["sensors"]
    bad = _run("evaluate", "coverage", "-o", str(tmp_path / "o3"))
    assert bad.exit_code == 2
