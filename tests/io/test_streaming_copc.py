"""COPC references answered by spatial queries (issue 20): the tiled C2C over a COPC file gives
the in-memory distances exactly, and its box queries equal a brute-force selection.

The COPC files are written with copc-lib (``copclib``, a test-only tool: laspy reads COPC but
does not write it), as a real three-level octree, so laspy's ``CopcReader`` has to walk the
hierarchy and select nodes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from toolkit.evaluation.c2c import c2c_distances
from toolkit.evaluation.tiles import c2c_distances_tiled
from toolkit.io.clouds import read_cloud
from toolkit.io.streaming import CopcGridIndex, DiskGridIndex, MemoryGridIndex, grid_index

#: COPC files written and streamed: the whole module is left out of `make test-fast`
pytestmark = pytest.mark.slow

copc = pytest.importorskip("copclib", reason="copclib (copc-lib) writes the test's COPC files")


def write_copc(path: Path, P: np.ndarray, depths: int = 3, scale: float = 1e-3) -> Path:
    """A COPC file of `P`: a share of the points in every octree level, each in its voxel."""
    cfg = copc.CopcConfigWriter(6, copc.Vector3(scale, scale, scale), copc.Vector3(0.0, 0.0, 0.0))
    w = copc.FileWriter(str(path), cfg)
    h, info = w.copc_config.las_header, w.copc_config.copc_info
    lo, hi = P.min(axis=0), P.max(axis=0)
    h.min, h.max = copc.Vector3(*map(float, lo)), copc.Vector3(*map(float, hi))
    ctr, half = (lo + hi) / 2, float((hi - lo).max() / 2) + 1e-2
    info.center_x, info.center_y, info.center_z = map(float, ctr)
    info.halfsize, info.spacing = half, half / 16
    level = np.minimum(np.floor(np.log2(1 + np.arange(len(P)) * 7 / len(P))).astype(int), depths - 1)
    for d in range(depths):
        m = 2**d
        sel = np.flatnonzero(level == d)
        ijk = np.clip(np.floor((P[sel] - (ctr - half)) / (2 * half / m)).astype(int), 0, m - 1)
        node = (ijk[:, 0] * m + ijk[:, 1]) * m + ijk[:, 2]
        for v in np.unique(node):
            pts = copc.Points(h)
            for s in sel[node == v]:
                p = pts.CreatePoint()
                p.x, p.y, p.z = (float(c) for c in P[s])
                pts.AddPoint(p)
            i, j, k = (int(c) for c in ijk[np.flatnonzero(node == v)[0]])
            w.AddNode(copc.VoxelKey(d, i, j, k), pts)
    w.Close()
    return path


def terrain(rng, n, side, noise, outliers=0.0):
    xy = rng.uniform(0, side, (n, 2))
    z = 0.5 * np.sin(xy[:, 0] / 7) + 0.3 * np.cos(xy[:, 1] / 5) + rng.normal(0, noise, n)
    k = int(outliers * n)
    z[:k] += rng.uniform(2, 8, k) * rng.choice([-1, 1], k)
    return np.column_stack([xy, z])


@pytest.fixture(scope="module")
def clouds(tmp_path_factory):
    d = tmp_path_factory.mktemp("copc")
    rng = np.random.default_rng(7)
    ref = write_copc(d / "ref.copc.laz", terrain(rng, 30_000, 60.0, 0.01))
    cmp_path = write_copc(d / "cmp.copc.laz", terrain(rng, 4_000, 60.0, 0.02, outliers=0.03))
    return d, cmp_path, ref


def test_copc_reference_is_queried_not_copied(clouds, tmp_path):
    _, _, ref = clouds
    idx = grid_index(ref, 5.0, index_dir=tmp_path / "i")
    assert isinstance(idx, CopcGridIndex)
    assert [p.name for p in (tmp_path / "i").iterdir()] == ["copc.json"]  # no copy of the points
    P = read_cloud(ref).xyz
    mem = MemoryGridIndex(P, 5.0)
    assert idx.count == len(P) == mem.count
    np.testing.assert_array_equal(idx.keys(), mem.keys())
    np.testing.assert_array_equal(idx.cell_sizes(), mem.cell_sizes())
    for a, b in zip(idx.cell_zrange(), mem.cell_zrange(), strict=True):
        np.testing.assert_array_equal(a, b)
    for lo, hi in (((10.0, 12.5), (23.0, 31.0)), ((-5.0, -5.0), (3.0, 70.0)), ((30.0, 30.0), (30.5, 30.5))):
        got = idx.points_in_box(np.array(lo), np.array(hi))
        want = P[(P[:, 0] >= lo[0]) & (P[:, 0] <= hi[0]) & (P[:, 1] >= lo[1]) & (P[:, 1] <= hi[1])]
        assert len(want) > 0
        np.testing.assert_array_equal(np.unique(got, axis=0), np.unique(want, axis=0))
    keys = idx.keys()[[3, 4, 40]]
    np.testing.assert_array_equal(np.unique(idx.points_in_cells(keys), axis=0),
                                  np.unique(mem.points_in_cells(keys), axis=0))
    again = grid_index(ref, 5.0, index_dir=tmp_path / "i")  # copc.json reused
    np.testing.assert_array_equal(again.cell_sizes(), idx.cell_sizes())


@pytest.mark.parametrize("max_distance", [None, 0.5])
def test_tiled_c2c_on_copc_equals_in_memory(clouds, tmp_path, max_distance):
    _, cmp_path, ref = clouds
    C, R = read_cloud(cmp_path).xyz, read_cloud(ref).xyz
    want = c2c_distances(C, R, max_distance=max_distance, keep_points=False).distances
    # compared as an array, reference by COPC queries
    got = c2c_distances_tiled(C, ref, max_distance=max_distance, tile_m=12.0, index_dir=tmp_path / "a",
                              in_memory_points=0)
    np.testing.assert_array_equal(got.distances, want)
    # both COPC: the compared tiles' rows come from a disk index of the file
    got2 = c2c_distances_tiled(cmp_path, ref, max_distance=max_distance, tile_m=12.0, index_dir=tmp_path / "b",
                               in_memory_points=0)
    np.testing.assert_array_equal(got2.distances, want)
    assert got2.statistics == got.statistics
    assert sorted(p.name for p in (tmp_path / "b" / "reference").iterdir()) == ["copc.json"]  # queried
    rows = DiskGridIndex(tmp_path / "b" / "compared" / "rows")
    assert rows.count == len(C)
