"""Tiled C2C and DEM differences equal the in-memory path exactly (issue 20), from arrays,
from LAZ/Parquet files streamed through an on-disk tile index, and on a Dask LocalCluster."""

from __future__ import annotations

import numpy as np
import pytest
from affine import Affine
from pyproj import CRS, Transformer

from toolkit.evaluation.c2c import c2c_distances
from toolkit.evaluation.dem import dem_differences
from toolkit.evaluation.tiles import c2c_distances_tiled, dem_differences_tiled
from toolkit.io.clouds import write_cloud
from toolkit.io.dem import DEM, read_dem, write_dem
from toolkit.io.streaming import DiskGridIndex, MemoryGridIndex, build_disk_index

#: tiled runs against the in-memory path: the whole module is left out of `make test-fast`
pytestmark = pytest.mark.slow


def _terrain(x, y):
    return 0.5 * np.sin(x / 7.0) + 0.3 * np.cos(y / 5.0)


def _pair(seed=0, n_ref=60_000, n_cmp=12_000, size=60.0):
    """A rolling surface, compared points with 2 cm noise, 2 % outliers 5-50 m off it and a few
    points far outside the reference's extent (their nearest neighbour is tiles away)."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, size, (n_ref, 2))
    ref = np.column_stack([xy, _terrain(xy[:, 0], xy[:, 1])])
    xy = rng.uniform(0, size, (n_cmp, 2))
    cmp_ = np.column_stack([xy, _terrain(xy[:, 0], xy[:, 1]) + rng.normal(0, 0.02, n_cmp)])
    k = n_cmp // 50
    i = rng.choice(n_cmp, k, replace=False)
    cmp_[i, 2] += rng.uniform(5, 50, k) * rng.choice([-1, 1], k)
    cmp_[:5, :2] += [size + 30, -40]  # off the reference's edge
    return ref, cmp_


@pytest.mark.parametrize("max_distance", [None, 1.0, 0.05])
@pytest.mark.parametrize("tile_m", [4.0, 17.0, 1000.0])
def test_tiled_distances_identical_to_in_memory(max_distance, tile_m):
    ref, cmp_ = _pair()
    a = c2c_distances(cmp_, ref, max_distance=max_distance)
    b = c2c_distances_tiled(cmp_, ref, max_distance=max_distance, tile_m=tile_m, halo_m=0.5)
    np.testing.assert_array_equal(b.distances, a.distances)
    np.testing.assert_array_equal(b.beyond_max, a.beyond_max)
    assert b.summary() == {k: v for k, v in a.summary().items()}
    if max_distance is None:
        brute_sample = np.sqrt(((cmp_[:5, None, :] - ref[None]) ** 2).sum(-1)).min(axis=1)
        np.testing.assert_allclose(b.distances[:5], brute_sample, rtol=0, atol=1e-12)
        assert b.distances[:5].min() > 25  # the far points really needed the grown halo


def test_tiny_first_halo_grows_until_each_nearest_neighbour_is_proven():
    # Tiles that hold no reference point within the first halo, and points whose candidate
    # lies outside it: the proof (d <= margin, else regrow) must still give exact distances.
    ref, cmp_ = _pair(seed=3, n_ref=5_000, n_cmp=3_000)
    ref = ref[ref[:, 0] < 20]  # the reference covers a third of the compared area
    a = c2c_distances(cmp_, ref)
    b = c2c_distances_tiled(cmp_, ref, tile_m=3.0, halo_m=1e-3)
    np.testing.assert_array_equal(b.distances, a.distances)


def test_grid_index_box_queries_equal_a_mask(tmp_path):
    rng = np.random.default_rng(4)
    P = rng.uniform(-50, 50, (20_000, 3))
    write_cloud(tmp_path / "p.parquet", P)
    mem = MemoryGridIndex(P, 7.0)
    disk = build_disk_index(tmp_path / "p.parquet", 7.0, tmp_path / "idx", chunk_points=6_000)
    assert disk.count == mem.count == 20_000
    np.testing.assert_array_equal(disk.keys(), mem.keys())
    np.testing.assert_array_equal(disk.cell_sizes(), mem.cell_sizes())
    for lo, hi in [((-3.3, -7.0), (14.0, 14.0)), ((-80, -80), (80, 80)), ((49.9, 49.9), (60, 60))]:
        inside = (P[:, 0] >= lo[0]) & (P[:, 0] <= hi[0]) & (P[:, 1] >= lo[1]) & (P[:, 1] <= hi[1])
        want = P[inside][np.lexsort(P[inside].T)]
        for idx in (mem, disk):
            got = idx.points_in_box(lo, hi)
            np.testing.assert_array_equal(got[np.lexsort(got.T)], want)
    key = int(mem.keys()[3])
    (pm, rm), (pd_, rd) = mem.cell_points(key), disk.cell_points(key)
    np.testing.assert_array_equal(pm[np.argsort(rm)], pd_[np.argsort(rd)])
    np.testing.assert_array_equal(np.sort(rm), np.sort(rd))
    np.testing.assert_array_equal(P[rd], pd_)  # rows number the points in file order
    # Built once: a second call reuses the folder; a changed file rebuilds it.
    mtime = (tmp_path / "idx" / "index.json").stat().st_mtime_ns
    again = build_disk_index(tmp_path / "p.parquet", 7.0, tmp_path / "idx")
    assert (tmp_path / "idx" / "index.json").stat().st_mtime_ns == mtime and isinstance(again, DiskGridIndex)
    write_cloud(tmp_path / "p.parquet", P[:1000])
    assert build_disk_index(tmp_path / "p.parquet", 7.0, tmp_path / "idx").count == 1000


@pytest.mark.parametrize("max_distance", [None, 1.0])
def test_tiled_from_laz_files_through_disk_index(tmp_path, max_distance):
    from toolkit.io.clouds import read_cloud

    ref, cmp_ = _pair(seed=5, n_ref=40_000, n_cmp=8_000)
    write_cloud(tmp_path / "ref.laz", ref, las_scale=1e-4)
    write_cloud(tmp_path / "cmp.laz", cmp_, las_scale=1e-4)
    R, C = read_cloud(tmp_path / "ref.laz").xyz, read_cloud(tmp_path / "cmp.laz").xyz
    a = c2c_distances(C, R, max_distance=max_distance)
    b = c2c_distances_tiled(tmp_path / "cmp.laz", tmp_path / "ref.laz", max_distance=max_distance, tile_m=9.0,
                            index_dir=tmp_path / "tiles")
    np.testing.assert_array_equal(b.distances, a.distances)
    assert (tmp_path / "tiles" / "reference" / "index.json").is_file()
    assert b.statistics == a.statistics


def _dem(cell=1.0, shape=(70, 90), crs="EPSG:32633"):
    t = Affine(cell, 0, 500000.0, 0, -cell, 5600000.0 + shape[0] * cell)
    dem = DEM(z=np.zeros(shape), transform=t, crs=CRS.from_user_input(crs))
    x, y = dem.cell_centers()
    dem.z = 100 + _terrain(x, y) + 0.01 * (x - 500000)
    dem.z[10:14, 20:30] = np.nan  # a nodata patch
    return dem


def test_tiled_dem_differences_identical(tmp_path):
    dem = _dem()
    write_dem(tmp_path / "dem.tif", dem, dtype="float64")
    dem = read_dem(tmp_path / "dem.tif")
    rng = np.random.default_rng(6)
    n = 30_000
    px, py = rng.uniform(499990, 500100, n), rng.uniform(5599990, 5600080, n)  # some off the DEM
    lon, lat = Transformer.from_crs("EPSG:32633", "EPSG:4326", always_xy=True).transform(px, py)
    pts = np.column_stack([lon, lat, rng.normal(100.0, 1.0, n)])
    a = dem_differences(pts, dem, cloud_crs="EPSG:4326")
    line = np.array([[500010.0, 5600010.0], [500080.0, 5600060.0]])
    for source in (dem, tmp_path / "dem.tif"):
        b = dem_differences_tiled(pts, source, cloud_crs="EPSG:4326", tile_m=7.0, polylines=[line])
        np.testing.assert_array_equal(b.dz, a.dz)
        np.testing.assert_array_equal(b.xyz, a.xyz)
        assert b.statistics == a.statistics
        assert 0 < b.statistics["count"] < n
        cs = b.cross_sections[0]
        ref_cs = dem_differences(pts, dem, cloud_crs="EPSG:4326", polylines=[line]).cross_sections[0]
        np.testing.assert_array_equal(cs.index, ref_cs.index)
        np.testing.assert_array_equal(cs.dem_z, ref_cs.dem_z)
        b.save(tmp_path / "out")


def test_cell_keys_round_trip_and_order():
    from toolkit.io.streaming import cell_keys, key_cells

    x = np.array([-1e6, -0.5, 0.0, 0.5, 3.2e5, 1e6])
    y = np.array([7.0, -1e6, 5.6e6, -3.0, 0.0, 2.5])
    ix, iy = key_cells(cell_keys(x, y, 0.5))
    np.testing.assert_array_equal(ix, np.floor(x / 0.5))
    np.testing.assert_array_equal(iy, np.floor(y / 0.5))
    k = cell_keys(np.array([-2.0, -1.0, 1.0]), np.zeros(3), 1.0)
    assert np.all(np.diff(k) > 0)  # keys sort like (ix, iy)


def test_tiled_dem_no_overlap_error_gives_the_whole_dem_extent(tmp_path):
    # The tiled path reads only the DEM's header first: its extent is still the whole raster's.
    from toolkit.errors import InputError
    from toolkit.io.dem import read_dem_header

    dem = _dem()
    write_dem(tmp_path / "dem.tif", dem)
    assert read_dem_header(tmp_path / "dem.tif").full_bounds() == dem.bounds() == (500000.0, 5600000.0,
                                                                                   500090.0, 5600070.0)
    far = np.column_stack([np.full(10, 100.0), np.full(10, 200.0), np.zeros(10)])
    with pytest.raises(InputError) as mem:
        dem_differences(far, dem)
    with pytest.raises(InputError) as tiled:
        dem_differences_tiled(far, tmp_path / "dem.tif", tile_m=5.0)
    assert "DEM [500000, 5.6e+06] – [500090, 5.60007e+06]" in str(mem.value)
    assert str(tiled.value) == str(mem.value)


def test_local_tasks_come_back_in_item_order():
    from toolkit.parallel import map_tasks

    assert map_tasks(pow, range(40), shared={"exp": 2}, workers=3) == [i * i for i in range(40)]
    assert map_tasks(pow, [7], shared={"exp": 3}, workers=3) == [343]
