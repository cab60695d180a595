"""DEM inputs that used to give count 0 / NaN statistics or internal errors (issue 18)."""

from __future__ import annotations

import numpy as np
import pytest
from affine import Affine
from pyproj import CRS

from toolkit.errors import InputError
from toolkit.evaluation.dem import cross_section, dem_differences
from toolkit.io.dem import DEM, read_dem, write_dem

T = Affine(1.0, 0, 500000.0, 0, -1.0, 5600050.0)


def _dem(z=None, crs="EPSG:32633"):
    return DEM(z=np.full((50, 50), 100.0) if z is None else z, transform=T, crs=CRS.from_user_input(crs))


def test_all_nodata_dem_is_an_input_error(tmp_path):
    write_dem(tmp_path / "d.tif", _dem(np.full((50, 50), np.nan)))
    with pytest.raises(InputError, match="every one of the 2500 DEM cells is nodata"):
        read_dem(tmp_path / "d.tif")


def test_zero_cell_size_is_an_input_error(tmp_path):
    p = tmp_path / "zero.asc"
    p.write_text("ncols 4\nnrows 4\nxllcorner 0\nyllcorner 0\ncellsize 0\nNODATA_value -9999\n"
                 + "1 1 1 1\n" * 4)
    with pytest.raises(InputError, match="cell size is zero"):
        read_dem(p)


def test_dem_in_another_crs_is_an_error_not_count_zero():
    # The cloud lies on the DEM's area in UTM 33N, but the DEM says UTM 34N: nothing overlaps.
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(500005, 500045, 200), rng.uniform(5600005, 5600045, 200), np.full(200, 100.5)])
    assert dem_differences(pts, _dem(), cloud_crs="EPSG:32633").statistics["count"] == 200
    with pytest.raises(InputError, match="no point of the cloud lies on a valid DEM cell"):
        dem_differences(pts, _dem(crs="EPSG:32634"), cloud_crs="EPSG:32633")


def test_cloud_crs_option_contradicting_the_header_is_an_error(tmp_path):
    from click.testing import CliRunner

    from cli.main import app
    from toolkit.io.clouds import write_cloud

    pts = np.array([[500010.0, 5600010.0, 100.0], [500020.0, 5600020.0, 100.5], [500030.0, 5600012.0, 99.0]])
    write_cloud(tmp_path / "c.laz", pts, crs="EPSG:32633")
    write_dem(tmp_path / "d.tif", _dem())
    base = ["evaluate", "dem", str(tmp_path / "c.laz"), str(tmp_path / "d.tif")]
    ok = CliRunner().invoke(app, base + ["--cloud-crs", "EPSG:32633", "-o", str(tmp_path / "ok")])
    assert ok.exit_code == 0, ok.output
    bad = CliRunner().invoke(app, base + ["--cloud-crs", "EPSG:4326", "-o", str(tmp_path / "bad")])
    assert bad.exit_code == 2 and "contradicts" in bad.output
    assert not (tmp_path / "bad" / "dem.json").exists()


def test_nan_polyline_and_nan_width_are_input_errors():
    pts = np.array([[500010.0, 5600010.0, 100.0], [500020.0, 5600020.0, 100.0]])
    with pytest.raises(InputError, match="non-finite"):
        cross_section(pts, _dem(), np.array([[500001.0, 5600001.0], [np.nan, 5600040.0]]), 2.0)
    with pytest.raises(InputError, match="corridor width"):
        cross_section(pts, _dem(), np.array([[500001.0, 5600001.0], [500040.0, 5600040.0]]), float("nan"))
