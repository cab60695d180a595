"""DEM read/write round trips (GeoTIFF, ASC) and the real lidR DEM."""

from __future__ import annotations

import numpy as np
import pytest
import rasterio
from affine import Affine
from pyproj import CRS

from toolkit.errors import InputError
from toolkit.io.dem import DEM, read_dem, write_dem


def _dem(crs="EPSG:32633"):
    rng = np.random.default_rng(0)
    z = rng.uniform(100, 200, (7, 9))
    z[2, 3] = np.nan
    return DEM(z=z, transform=Affine(2.0, 0, 500000.0, 0, -2.0, 5600000.0), crs=CRS.from_user_input(crs) if crs else None)


@pytest.mark.parametrize("ext", [".tif", ".asc"])
def test_roundtrip(tmp_path, ext):
    dem = _dem()
    path = write_dem(tmp_path / f"d{ext}", dem, dtype="float64")
    back = read_dem(path)
    np.testing.assert_array_equal(np.isnan(back.z), np.isnan(dem.z))
    np.testing.assert_allclose(back.z[np.isfinite(back.z)], dem.z[np.isfinite(dem.z)], rtol=1e-12)
    assert back.transform.almost_equals(dem.transform)
    assert back.crs is not None and back.crs.to_epsg() == 32633
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temp leftovers
    with rasterio.open(path) as ds:  # independent reader sees nodata where we had NaN
        raw = ds.read(1)
        assert raw[2, 3] == ds.nodata


def test_no_crs_and_geometry(tmp_path):
    dem = _dem(crs=None)
    back = read_dem(write_dem(tmp_path / "d.tif", dem))
    assert back.crs is None
    assert back.cell_size == (2.0, 2.0)
    assert back.bounds() == (500000.0, 5600000.0 - 14, 500000.0 + 18, 5600000.0)
    x, y = back.cell_centers()
    assert (x[0, 0], y[0, 0]) == (500001.0, 5599999.0)
    fr, fc = back.fractional_index(x, y)
    np.testing.assert_allclose(fr, np.mgrid[0:7, 0:9][0], atol=1e-9)
    np.testing.assert_allclose(fc, np.mgrid[0:7, 0:9][1], atol=1e-9)


def test_errors(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_dem(tmp_path / "missing.tif")
    with pytest.raises(InputError, match="extension"):
        read_dem(tmp_path / "x.png")
    (tmp_path / "bad.tif").write_bytes(b"not a tiff at all")
    with pytest.raises(InputError, match="readable"):
        read_dem(tmp_path / "bad.tif")


def test_real_lidr_dem(realdata):
    dem = read_dem(realdata / "dem" / "Topography_2016.tif")
    assert dem.z.shape == (300, 350) and dem.crs is None
    assert np.nanmin(dem.z) == 420 and np.nanmax(dem.z) == 489
    assert dem.cell_size == (1.0, 1.0)
