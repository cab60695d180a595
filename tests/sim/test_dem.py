"""DEM data set: raster in EPSG:2180 with airborne gaps, classified ALS cloud, long-range rig cloud."""

from __future__ import annotations

import json

import numpy as np
import pytest

from toolkit.io.clouds import read_cloud
from toolkit.io.dem import read_dem
from toolkit.sim.dem import ORIGIN_EN, DemDatasetConfig, simulate_dem
from toolkit.sim.scenes import terrain_height

pytestmark = pytest.mark.slow  # simulates a DEM survey


@pytest.fixture(scope="module")
def dem_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("dem")
    simulate_dem(out, seed=1, cfg=DemDatasetConfig(als_density_per_m2=0.3, rig_seconds=1.2))
    return out


def test_dem_raster_is_bare_earth_with_gaps(dem_dir):
    dem = read_dem(dem_dir / "dem.tif")
    assert dem.crs.to_epsg() == 2180
    assert dem.cell_size == (1.0, 1.0)
    rows, cols = np.indices(dem.shape)
    T = dem.transform  # pixel-is-area: cell centres
    e = T.c + T.a * (cols + 0.5) + T.b * (rows + 0.5)
    n = T.f + T.d * (cols + 0.5) + T.e * (rows + 0.5)
    z = terrain_height(e - ORIGIN_EN[0], n - ORIGIN_EN[1], seed=1)
    ok = np.isfinite(dem.z)
    np.testing.assert_allclose(dem.z[ok], z[ok], atol=1e-4)  # float32 storage
    assert 0.01 < (~ok).mean() < 0.2


def test_als_cloud_is_classified_and_matches_the_dem(dem_dir):
    als = read_cloud(dem_dir / "als.laz")
    cls = als.fields["classification"]
    assert set(np.unique(cls)) >= {2, 5, 6}
    dem = read_dem(dem_dir / "dem.tif")
    g = als.xyz[cls == 2]
    col = np.floor((g[:, 0] - ORIGIN_EN[0]) / 1.0).astype(int)
    row = np.floor((ORIGIN_EN[1] + 400.0 - g[:, 1]) / 1.0).astype(int)
    inside = (row >= 0) & (row < 400) & (col >= 0) & (col < 400)
    dz = g[inside, 2] - dem.z[row[inside], col[inside]]
    dz = dz[np.isfinite(dz)]
    assert abs(np.median(dz)) < 0.03 and np.percentile(np.abs(dz), 90) < 0.3
    # roofs stand above the ground
    b = als.xyz[cls == 6]
    assert np.median(b[:, 2] - terrain_height(b[:, 0] - ORIGIN_EN[0], b[:, 1] - ORIGIN_EN[1], seed=1)) > 3.0


def test_rig_cloud_reaches_beyond_150m(dem_dir):
    truth = json.loads((dem_dir / "truth.json").read_text())
    assert truth["rig_points_beyond_150m"] > 0 and truth["rig_max_range_m"] > 150
    rig = read_cloud(dem_dir / "rig_cloud.laz")
    T = np.array(truth["rig_pose_world_from_livox"])
    d = np.linalg.norm(rig.xyz - (T[:3, 3] + [ORIGIN_EN[0], ORIGIN_EN[1], 0]), axis=1)
    assert d.max() > 150.0
