"""`evaluate c2c` / `evaluate dem` with --tile-m and --scheduler give the in-memory outputs (issue 20)."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest
from affine import Affine
from click.testing import CliRunner
from pyproj import CRS

from cli.main import app
from toolkit.io.clouds import write_cloud
from toolkit.io.dem import DEM, write_dem


def _run(*args):
    return CliRunner().invoke(app, [str(a) for a in args], catch_exceptions=False)


def _files(tmp_path):
    rng = np.random.default_rng(0)
    ref = np.column_stack([rng.uniform(0, 30, (40_000, 2)), rng.normal(0, 0.01, 40_000)])
    cmp_ = np.column_stack([rng.uniform(0, 30, (8_000, 2)), rng.normal(0, 0.02, 8_000)])
    cmp_[:200, 2] += rng.uniform(2, 20, 200)
    write_cloud(tmp_path / "ref.laz", ref, crs="EPSG:32633")
    write_cloud(tmp_path / "cmp.laz", cmp_, crs="EPSG:32633")
    return tmp_path / "cmp.laz", tmp_path / "ref.laz"


def _outputs(d):
    js = json.loads((d / "c2c.json").read_text())
    return js, pq.read_table(d / "distances.parquet").column("distance").to_numpy()


@pytest.mark.slow
@pytest.mark.parametrize("max_distance", [None, "1"])
def test_tiled_c2c_command_equals_in_memory(tmp_path, max_distance):
    cmp_, ref = _files(tmp_path)
    extra = [] if max_distance is None else ["--max-distance-m", max_distance]
    r = _run("evaluate", "c2c", cmp_, ref, *extra, "-o", tmp_path / "mem")
    assert r.exit_code == 0, r.output
    r = _run("evaluate", "c2c", cmp_, ref, *extra, "--tile-m", "4", "-o", tmp_path / "tiled")
    assert r.exit_code == 0, r.output
    (a, da), (b, db) = _outputs(tmp_path / "mem"), _outputs(tmp_path / "tiled")
    np.testing.assert_array_equal(db, da)
    assert b == a
    stage = json.loads((tmp_path / "tiled" / "stage.json").read_text())
    assert "--tile-m" in stage["command"]


def test_tiled_options_reject_other_methods(tmp_path):
    cmp_, ref = _files(tmp_path)
    r = CliRunner().invoke(app, ["evaluate", "c2c", str(cmp_), str(ref), "--method", "local_plane", "--tile-m", "4",
                                 "-o", str(tmp_path / "o")])
    assert r.exit_code == 2 and "nearest" in r.output


@pytest.mark.slow
def test_tiled_dem_command_equals_in_memory(tmp_path):
    cmp_, _ = _files(tmp_path)
    t = Affine(0.5, 0, -1.0, 0, -0.5, 31.0)
    dem = DEM(z=np.zeros((64, 64)), transform=t, crs=CRS.from_epsg(32633))
    x, y = dem.cell_centers()
    dem.z = 0.01 * x - 0.02 * y
    write_dem(tmp_path / "dem.tif", dem, dtype="float64")
    for name, extra in (("mem", []), ("tiled", ["--tile-m", "5"])):
        r = _run("evaluate", "dem", cmp_, tmp_path / "dem.tif", "--polyline", "2,2;25,20", *extra, "-o", tmp_path / name)
        assert r.exit_code == 0, r.output
    a = pq.read_table(tmp_path / "mem" / "differences.parquet").column("dz").to_numpy()
    b = pq.read_table(tmp_path / "tiled" / "differences.parquet").column("dz").to_numpy()
    np.testing.assert_array_equal(b, a)
    ja = json.loads((tmp_path / "mem" / "dem.json").read_text())
    jb = json.loads((tmp_path / "tiled" / "dem.json").read_text())
    assert ja == jb
