"""Cloud–DEM differences against analytic surfaces, SciPy interpolation, pyproj and the real lidR pair."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest
from affine import Affine
from pyproj import CRS, Geod, Transformer
from scipy.interpolate import RegularGridInterpolator

from toolkit.errors import InputError
from toolkit.evaluation.dem import bilinear, cross_section, dem_differences, fill_gaps
from toolkit.io.dem import DEM, read_dem


def _surface(x, y):
    return 100.0 + 0.02 * (x - 500000.0) - 0.01 * (y - 5600000.0) + 2.0 * np.sin((x - 500000.0) / 17.0)


def _grid_dem(f=_surface, cell=2.0, shape=(60, 80), crs="EPSG:32633"):
    t = Affine(cell, 0, 500000.0, 0, -cell, 5600000.0 + shape[0] * cell)
    dem = DEM(z=np.zeros(shape), transform=t, crs=CRS.from_user_input(crs) if crs else None)
    x, y = dem.cell_centers()
    dem.z = f(x, y)
    return dem


def test_bilinear_equals_scipy_between_cell_centres():
    dem = _grid_dem()
    x, y = dem.cell_centers()
    rng = np.random.default_rng(0)
    px = rng.uniform(x[0, 0], x[0, -1], 5000)
    py = rng.uniform(y[-1, 0], y[0, 0], 5000)
    v, ok = bilinear(dem, px, py)
    assert ok.all()
    # Independent: SciPy's linear interpolator on the grid of centres (y ascending).
    ref = RegularGridInterpolator((y[::-1, 0], x[0]), dem.z[::-1], method="linear")(np.column_stack([py, px]))
    np.testing.assert_allclose(v, ref, atol=1e-9)
    # Exact on the cell centres and for a planar DEM.
    v_c, _ = bilinear(dem, x.ravel(), y.ravel())
    np.testing.assert_allclose(v_c, dem.z.ravel(), atol=1e-9)
    plane = _grid_dem(lambda x, y: 3.0 + 0.1 * (x - 500000) + 0.2 * (y - 5600000))
    vp, _ = bilinear(plane, px, py)
    np.testing.assert_allclose(vp, 3.0 + 0.1 * (px - 500000) + 0.2 * (py - 5600000), atol=1e-7)


def test_no_extrapolation_and_nodata_exclusion():
    dem = _grid_dem()
    x, y = dem.cell_centers()
    # Outer half-cell border and outside: excluded.
    edge = np.array([[x[0, 0] - 0.5, y[5, 0]], [x[0, -1] + 0.01, y[5, 0]], [x[0, 3], y[0, 0] + 0.2],
                     [x[0, 0] - 100, y[0, 0]]])
    _, ok = bilinear(dem, edge[:, 0], edge[:, 1])
    assert not ok.any()
    # The last centres themselves are inside.
    _, ok = bilinear(dem, np.array([x[0, -1], x[-1, 0]]), np.array([y[0, -1], y[-1, 0]]))
    assert ok.all()
    # A nodata cell excludes points in the four squares around its centre only.
    dem.z[10, 20] = np.nan
    px = np.array([x[10, 20] + 0.3, x[10, 20] - 1.9, x[10, 20] + 2.1, x[10, 22]])
    py = np.array([y[10, 20] + 0.3, y[10, 20] - 1.9, y[10, 20], y[10, 22]])
    _, ok = bilinear(dem, px, py)
    assert ok.tolist() == [False, False, True, True]


def _points_inside(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Uniform easting/northing inside `_grid_dem()`'s extent, 1 m from its edges."""
    return rng.uniform(500000 + 1, 500000 + 159, n), rng.uniform(5600000 + 1, 5600000 + 119, n)


@pytest.mark.slow
def test_differences_statistics_and_outputs(tmp_path):
    dem = _grid_dem()
    rng = np.random.default_rng(1)
    n = 4000
    px, py = _points_inside(rng, n)
    off = rng.normal(0.05, 0.02, n)
    # True bilinear surface + offset; a few points outside the DEM (excluded).
    truth, _ = bilinear(dem, px, py)
    pts = np.column_stack([px, py, truth + off])
    pts[:10, 0] += 1000
    res = dem_differences(pts, dem)
    assert np.isnan(res.dz[:10]).all()
    np.testing.assert_allclose(res.dz[10:], off[10:], atol=1e-9)
    s = res.summary()
    assert s["count"] == n - 10 and s["excluded"] == 10
    assert s["mean"] == pytest.approx(off[10:].mean(), abs=1e-9)
    assert s["std"] == pytest.approx(off[10:].std(), abs=1e-9)
    assert s["median"] == pytest.approx(np.median(off[10:]), abs=1e-9)
    assert s["rms"] == pytest.approx(np.sqrt(np.mean(off[10:] ** 2)), abs=1e-9)
    res.save(tmp_path)
    js = json.loads((tmp_path / "dem.json").read_text())
    assert {"count", "excluded", "mean", "std", "median", "rms"} <= set(js)
    dz = pq.read_table(tmp_path / "differences.parquet").column("dz").to_numpy()
    assert dz.shape == (n,) and np.isnan(dz[:10]).all()
    assert (tmp_path / "dem_difference.png").stat().st_size > 1000 and (tmp_path / "dem_difference.svg").exists()


@pytest.mark.slow
def test_svg_figures_keep_points_raster_and_text_vector(tmp_path):
    """The scatters are rasterised inside the SVGs: small files, axes and titles still text."""
    dem = _grid_dem()
    rng = np.random.default_rng(2)
    n = 40_000
    px, py = _points_inside(rng, n)
    pts = np.column_stack([px, py, bilinear(dem, px, py)[0] + rng.normal(0, 0.05, n)])
    line = np.array([[500000.0 + 5, 5600060.0], [500000.0 + 155, 5600060.0]])
    res = dem_differences(pts, dem, polylines=[line], corridor_width=20.0, names=["S1"])
    res.save(tmp_path)
    for stem in ("dem_difference", "cross_section_S1"):
        svg = (tmp_path / f"{stem}.svg").read_text()
        assert "<image" in svg, stem  # the points, as one embedded raster
        assert svg.count("<use") < 1000, stem  # not one vector marker per point
        assert len(svg) < 50 * n, (stem, len(svg))  # vector markers take > 100 bytes per point
        assert 'id="text_' in svg and 'id="xtick_' in svg  # labels and axes stay vector


def test_cloud_crs_brought_into_dem_crs():
    dem = _grid_dem()
    rng = np.random.default_rng(2)
    px = rng.uniform(500010, 500150, 500)
    py = rng.uniform(5600010, 5600110, 500)
    truth, _ = bilinear(dem, px, py)
    lon, lat = Transformer.from_crs("EPSG:32633", "EPSG:4326", always_xy=True).transform(px, py)
    pts = np.column_stack([lon, lat, truth + 0.1])
    res = dem_differences(pts, dem, cloud_crs="EPSG:4326")
    np.testing.assert_allclose(res.dz, 0.1, atol=1e-6)
    # Without the CRS, lon/lat fall outside the UTM grid: nothing compared, which is an error
    # (issue 18: no count-0 / NaN statistics with exit 0) unless the caller accepts it.
    with pytest.raises(InputError, match="no point of the cloud lies on a valid DEM cell"):
        dem_differences(pts, dem)
    assert dem_differences(pts, dem, allow_empty=True).statistics["count"] == 0
    with pytest.raises(InputError):
        dem_differences(pts, dem, cloud_crs="EPSG:nonsense")


def test_cross_section_projected():
    dem = _grid_dem()
    rng = np.random.default_rng(3)
    px = rng.uniform(500000 + 1, 500000 + 159, 20000)
    py = rng.uniform(5600000 + 1, 5600000 + 119, 20000)
    pts = np.column_stack([px, py, _surface(px, py)])
    line = np.array([[500010.0, 5600060.0], [500150.0, 5600060.0]])
    res = dem_differences(pts, dem, polylines=[line], corridor_width=1.0, names=["AB"])
    cs = res.cross_sections[0]
    foot = np.clip(px, 500010.0, 500150.0)  # the corridor is a capsule around the segment
    sel = np.hypot(px - foot, py - 5600060.0) <= 0.5
    assert sorted(cs.index.tolist()) == np.flatnonzero(sel).tolist()
    np.testing.assert_allclose(cs.chainage, foot[cs.index] - 500010.0, atol=1e-9)
    inner = (px[cs.index] > 500010) & (px[cs.index] < 500150)
    np.testing.assert_allclose(cs.offset[inner], py[cs.index][inner] - 5600060.0, atol=1e-9)
    assert np.all(np.diff(cs.chainage) >= 0) and cs.length == pytest.approx(140.0)
    # The DEM profile follows the surface within the bilinear error of a 2 m grid.
    np.testing.assert_allclose(cs.dem_z, _surface(500010.0 + cs.dem_chainage, 5600060.0), atol=0.02)
    # An L-shaped polyline: chainage continues through the corner.
    L = np.array([[500010.0, 5600010.0], [500110.0, 5600010.0], [500110.0, 5600110.0]])
    cs2 = cross_section(pts, dem, L, 1.0)
    far = cs2.chainage > 105
    np.testing.assert_allclose(cs2.chainage[far], 100.0 + py[cs2.index[far]] - 5600010.0, atol=1e-9)
    with pytest.raises(InputError):
        cross_section(pts, dem, L[:1], 1.0)


def test_cross_section_geodesic_lengths():
    # DEM in lon/lat: chainage must be geodesic metres (GeographicLib), not degrees.
    t = Affine(0.0001, 0, 16.0, 0, -0.0001, 48.01)
    dem = DEM(z=np.full((100, 100), 200.0), transform=t, crs=CRS.from_epsg(4326))
    line = np.array([[16.001, 48.005], [16.009, 48.005], [16.009, 48.0015]])
    geod = Geod(ellps="WGS84")
    length = geod.line_length(line[:, 0], line[:, 1])
    rng = np.random.default_rng(4)
    lon = rng.uniform(16.0005, 16.0095, 60000)
    lat = rng.uniform(48.0005, 48.0095, 60000)
    pts = np.column_stack([lon, lat, np.full(60000, 201.0)])
    cs = cross_section(pts, dem, line, 4.0)
    assert cs.geodesic and cs.length == pytest.approx(length, rel=1e-9)
    # Corridor points: geodesic distance to the first leg (a parallel) is |Δlat| in metres.
    first = cs.chainage < 590
    _, _, dist_first = geod.inv(lon[cs.index[first]], lat[cs.index[first]], lon[cs.index[first]],
                                np.full(first.sum(), 48.005))
    assert np.all(dist_first <= 2.0 + 1e-3) and first.sum() > 50
    _, _, along = geod.inv(np.full(first.sum(), 16.001), np.full(first.sum(), 48.005), lon[cs.index[first]],
                           np.full(first.sum(), 48.005))
    np.testing.assert_allclose(cs.chainage[first], along, atol=0.05)
    assert np.allclose(cs.dem_z, 200.0)


@pytest.mark.slow
def test_fill_gaps_with_cloud_heights(tmp_path):
    truth = _grid_dem()
    dem = DEM(z=truth.z.copy(), transform=truth.transform, crs=truth.crs)
    dem.z[20:30, 30:45] = np.nan
    x, y = truth.cell_centers()
    rng = np.random.default_rng(5)
    # System points: 4 per cell around each centre of the gap, at the true height + 3 cm.
    cx, cy = x[20:30, 30:45].ravel(), y[20:30, 30:45].ravel()
    jitter = rng.uniform(-0.9, 0.9, (4, cx.size, 2))
    px = (cx + jitter[..., 0]).ravel()
    py = (cy + jitter[..., 1]).ravel()
    pz = _surface(px, py) + 0.03
    res = fill_gaps(dem, np.column_stack([px, py, pz]))
    assert res.filled.sum() == 150 and np.isfinite(res.dem.z).all()
    np.testing.assert_allclose(res.dem.z[20:30, 30:45], truth.z[20:30, 30:45] + 0.03, atol=0.05)
    assert np.array_equal(res.dem.z[:20], truth.z[:20])  # valid cells untouched
    paths = res.save(tmp_path)
    back = read_dem(paths["dem"])
    np.testing.assert_allclose(back.z, res.dem.z, atol=1e-4)
    assert back.crs.to_epsg() == 32633
    assert (tmp_path / "dem_gap_fill.png").exists() and (tmp_path / "dem_gap_fill.svg").exists()


@pytest.mark.slow
def test_real_lidr_dem_and_airborne_ground_points(realdata, tmp_path):
    import laspy

    dem = read_dem(realdata / "dem" / "Topography_2016.tif")
    las = laspy.read(realdata / "dem" / "Topography_2016.laz")
    xyz = np.column_stack([las.x, las.y, las.z])
    ground = np.asarray(las.classification) == 2
    res = dem_differences(xyz[ground], dem)  # DEM has no CRS: same grid
    s = res.summary()
    assert s["count"] >= 0.95 * ground.sum()
    # The DEM stores whole metres (int16): ground points agree to well under a metre.
    assert abs(s["median"]) < 0.3 and s["rms"] < 0.7
    # Unclassified points (vegetation, buildings) stand above the ground model.
    other = dem_differences(xyz[~ground], dem).statistics
    assert other["mean"] > s["mean"] + 1.0
    line = np.array([[684850.0, 5018150.0], [685100.0, 5018150.0]])
    res2 = dem_differences(xyz[ground], dem, polylines=[line], corridor_width=10.0)
    assert res2.cross_sections[0].z.size > 10
    res2.save(tmp_path)
    assert (tmp_path / "cross_section_S1.png").exists() and (tmp_path / "cross_section_S1.csv").exists()


def test_difference_map_axes_name_the_crs_and_its_unit():
    from pyproj import CRS

    from toolkit.evaluation.dem import _metres, axis_labels

    x, y = axis_labels(CRS.from_epsg(2180))
    assert x.startswith("easting [m]") and "2000" in x and y == "northing [m]"
    assert axis_labels(CRS.from_epsg(4326))[0].startswith("longitude [°]")
    assert "no CRS" in axis_labels(None)[0]
    assert _metres(-2.3e-5) == "0.000 m" and _metres(-0.0123) == "-0.012 m"
