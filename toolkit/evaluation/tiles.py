"""Tiled C2C and DEM differences: the in-memory numbers, one spatial tile at a time (issue 20).

The compared cloud is cut into square tiles in x, y (:class:`toolkit.io.streaming.GridIndex`
cells of ``tile_m``); each tile is one task (:func:`toolkit.parallel.map_tasks`) that loads the
tile's points and only the reference points within the tile's bounding box grown by a halo:

- with a maximum distance ``b``: halo ``b``. Every reference point within ``b`` (in 3-D) of a
  tile point is within ``b`` in x, y of the tile's box, so the bounded nearest neighbour of
  each point is the one the whole reference gives (CloudCompare's ``-MAX_DIST``).
- exact: a first halo ``h`` gives each point a candidate distance ``d``. A reference point
  outside the loaded box is farther than the point's distance ``m`` to the box's edge in x, y,
  so ``d <= m`` proves the candidate is the nearest neighbour. The unproven points are queried
  again against every reference cell whose 3-D bounding box (cell square, z range of its
  points) comes within their ``d``: a real reference point lies at ``d``, so the nearest lies
  within it, and that second query is exact for all of them.

Each point's distance is then the same number the in-memory path computes (the same nearest
point, or one at the same distance), so per-point distances and statistics are identical
(tests/evaluation/test_tiles.py). DEM differences need no neighbours: a tile reads the DEM
window under it (:func:`toolkit.io.dem.read_dem_window`) and interpolates with the full
raster's cell indices, bit-identical to the whole DEM.

Memory per task: the tile's compared points plus the reference points in its grown box, about
``24 B x (n_tile + density_ref x (tile_m + 2 halo)^2)`` plus the KD-tree (~2x the reference
points); one task per worker thread at a time. The assembled result is one float64 distance
and one flag per compared point.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Sequence

import numpy as np

from toolkit.errors import InputError
from toolkit.evaluation.c2c import (
    C2CResult,
    check_max_distance,
    nearest_distances,
    query_threads,
    reference_tree,
    spatial_order,
)
from toolkit.evaluation.stats import DEFAULT_PERCENTILES, DEFAULT_THRESHOLDS_M, distance_statistics
from toolkit.io.streaming import IN_MEMORY_POINTS, GridIndex, grid_index, point_count
from toolkit.parallel import local_workers, map_tasks, scheduler_address

log = logging.getLogger(__name__)

TILE_POINTS = 200_000  # compared points per tile when the tile size is derived from the data
REFERENCE_CELLS_PER_TILE = 4  # reference index cells per tile side: a halo box loads little extra
_PROOF_RTOL = 1e-12  # a candidate within this relative slack of its margin is re-checked


def auto_tile_m(bounds: Sequence[float], count: int, tile_points: int = TILE_POINTS) -> float:
    """A square tile holding about `tile_points` of `count` points spread over `bounds` (x, y)."""
    area = max((bounds[2] - bounds[0]) * (bounds[3] - bounds[1]), 1e-6)
    side = math.sqrt(area * tile_points / max(count, 1))
    return float(max(side, 1e-3))


def wants_tiles(tile_m: float | None, scheduler: str | None, *sources) -> bool:
    """Whether an evaluation should go tile by tile: asked for (a tile size, or a Dask scheduler
    given or in ``$DASK_SCHEDULER_ADDRESS``), or needed (a source file with more than
    ``IN_MEMORY_POINTS`` points in its header)."""
    if tile_m is not None or scheduler_address(scheduler) is not None:
        return True
    return any((point_count(p) or 0) > IN_MEMORY_POINTS for p in sources)


def source_bounds(source) -> tuple[tuple[float, float, float, float], int] | None:
    """((xmin, ymin, xmax, ymax), count) of an array, a `GridIndex` or a LAS/LAZ file (its header);
    None for other files (their bounds need a pass over the points)."""
    if isinstance(source, np.ndarray):
        P = np.asarray(source, dtype=float)
        fin = P[np.isfinite(P).all(axis=1)]
        if not len(fin):
            return None
        return (fin[:, 0].min(), fin[:, 1].min(), fin[:, 0].max(), fin[:, 1].max()), len(fin)
    if isinstance(source, GridIndex):
        return source.bounds, source.count
    p = str(source).lower()
    if p.endswith((".las", ".laz")):
        import laspy

        with laspy.open(source) as r:
            h = r.header
            return (h.mins[0], h.mins[1], h.maxs[0], h.maxs[1]), int(h.point_count)
    return None


def _nearest(P: np.ndarray, Q: np.ndarray, bound: float, workers: int) -> np.ndarray:
    if not len(Q):
        return np.full(len(P), np.inf)
    # The tree and the query order of c2c_distances (cache locality); the distances depend on neither.
    _, tree = reference_tree(Q)
    o = spatial_order(P)
    d = np.empty(len(P))
    with query_threads(workers):
        d[o] = nearest_distances(tree, np.take(P, o, axis=0), bound)
    return d


def c2c_tile(
    key: int,
    *,
    compared: GridIndex,
    reference: GridIndex,
    max_distance: float | None,
    halo_m: float,
    threads: int = 1,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest-neighbour distances of one tile of `compared`: (rows, distances, beyond_max).
    `threads`: of the KD-tree query (-1: all cores, for few large tiles)."""
    workers = threads
    P, rows = compared.cell_points(key)
    lo, hi = P[:, :2].min(axis=0), P[:, :2].max(axis=0)
    if max_distance is not None:
        b = float(max_distance)
        d = _nearest(P, reference.points_in_box(lo - b, hi + b), b, workers)
        beyond = ~np.isfinite(d)
        d[beyond] = b
        return rows, d, beyond
    rb = np.asarray(reference.bounds, dtype=float)
    h = float(halo_m)
    while True:
        qlo, qhi = lo - h, hi + h
        covers = bool(np.all(qlo <= rb[:2]) and np.all(qhi >= rb[2:]))
        Q = reference.points_in_box(qlo, qhi)
        if len(Q) or covers:
            break
        h *= 4.0  # no reference point near this tile yet: grow until one is found
    if not len(Q):
        raise InputError("the reference cloud has no points")
    d = _nearest(P, Q, np.inf, workers)
    if covers:
        return rows, d, np.zeros(len(P), bool)
    margin = np.minimum.reduce([P[:, 0] - qlo[0], qhi[0] - P[:, 0], P[:, 1] - qlo[1], qhi[1] - P[:, 1]])
    unproven = d >= margin * (1.0 - _PROOF_RTOL)
    if unproven.any():
        # A real reference point lies at d, so the nearest lies within d: load every cell whose
        # 3-D bounding box comes within d of an unproven point (a point 50 m above a surface
        # needs the cells near its foot, not a 100 m square of them).
        S = P[unproven]
        r = d[unproven] * (1.0 + 1e-9) + 1e-9
        d[unproven] = _nearest(S, reference.points_in_cells(reference.cells_near(S, r)), np.inf, workers)
    return rows, d, np.zeros(len(P), bool)


def _plan(compared, tile_m: float | None) -> float:
    if tile_m is not None:
        if not (np.isfinite(tile_m) and tile_m > 0):
            raise InputError(f"tile size must be a positive number of metres, got {tile_m}")
        return float(tile_m)
    b = source_bounds(compared)
    if b is None:
        return 50.0
    return auto_tile_m(b[0], b[1])


def c2c_distances_tiled(
    compared,
    reference,
    *,
    max_distance: float | None = None,
    tile_m: float | None = None,
    scheduler: str | None = None,
    halo_m: float | None = None,
    index_dir: str | os.PathLike | None = None,
    in_memory_points: int = IN_MEMORY_POINTS,
    workers: int | None = None,
    percentiles=DEFAULT_PERCENTILES,
    thresholds=DEFAULT_THRESHOLDS_M,
) -> C2CResult:
    """CloudCompare C2C (method ``nearest``) of `compared` to `reference`, tile by tile.

    `compared`, `reference`: (N,3) arrays, cloud files (LAS/LAZ and Parquet stream; a file
    over `in_memory_points` points, or any file when `index_dir` is given, is indexed on disk
    under `index_dir` and the index reused by later runs) or :class:`GridIndex` objects.
    `tile_m`: tile side (default: about 200 k compared points per tile). `halo_m`: the first
    halo of the exact search (default a tenth of the tile). `scheduler`: a Dask scheduler
    address (or ``$DASK_SCHEDULER_ADDRESS``); default this machine's cores.
    Distances come back one per compared point in input order, as from
    :func:`toolkit.evaluation.c2c.c2c_distances`, and equal to them.
    """
    check_max_distance(max_distance)
    t = _plan(compared, tile_m)
    sub = (lambda name: None) if index_dir is None else (lambda name: os.path.join(index_dir, name))
    cmp_idx = grid_index(compared, t, index_dir=sub("compared"), in_memory_points=in_memory_points)
    ref_cell = t / REFERENCE_CELLS_PER_TILE
    if max_distance is not None:
        ref_cell = max(ref_cell, min(t, float(max_distance)))
    ref_idx = grid_index(reference, ref_cell, index_dir=sub("reference"), in_memory_points=in_memory_points)
    if cmp_idx.count == 0:
        raise InputError(f"{compared if not isinstance(compared, np.ndarray) else 'compared'}: no points")
    if ref_idx.count == 0:
        raise InputError(f"{reference if not isinstance(reference, np.ndarray) else 'reference'}: no points")
    keys = cmp_idx.keys()
    n_threads = workers or local_workers()
    per_task = 1 if len(keys) >= 2 * n_threads else -1  # few tiles: let each query use every core
    log.info("c2c tiled: %d compared points in %d tiles of %.3g m, %d reference points", cmp_idx.count,
             len(keys), t, ref_idx.count)
    results = map_tasks(c2c_tile, keys, scheduler=scheduler, workers=n_threads,
                        shared={"compared": cmp_idx, "reference": ref_idx, "max_distance": max_distance,
                                "halo_m": float(halo_m) if halo_m is not None else t / 10.0,
                                "threads": per_task})
    n = cmp_idx.count
    dist = np.empty(n, dtype=np.float64)
    beyond = np.zeros(n, dtype=bool)
    filled = np.zeros(n, dtype=bool)
    for i, (rows, d, b) in enumerate(results):
        dist[rows] = d
        beyond[rows] = b
        filled[rows] = True
        results[i] = None  # free each tile's arrays as they are placed
    if not filled.all():  # a programming error, never a silent hole in the output
        raise RuntimeError(f"c2c tiled: {int((~filled).sum())} compared points were in no tile")
    stats = distance_statistics(dist, percentiles, thresholds)
    return C2CResult(distances=dist, method="nearest", max_distance=max_distance, beyond_max=beyond,
                     statistics=stats, compared_xyz=None)


# ---------------------------------------------------------------------------------------------- DEM
def dem_tile(key: int, *, compared: GridIndex, dem, dem_path: str | None) -> tuple[np.ndarray, ...]:
    """dz of one tile: (rows, dz with NaN where excluded, xyz in the DEM's CRS)."""
    from toolkit.evaluation.dem import bilinear
    from toolkit.io.dem import read_dem_window

    P, rows = compared.cell_points(key)
    lo, hi = P[:, :2].min(axis=0), P[:, :2].max(axis=0)
    grid = dem if dem_path is None else read_dem_window(dem_path, (lo[0], lo[1], hi[0], hi[1]))
    v, valid = bilinear(grid, P[:, 0], P[:, 1])
    return rows, np.where(valid, P[:, 2] - v, np.nan), P


def dem_differences_tiled(
    cloud,
    dem,
    *,
    cloud_crs=None,
    tile_m: float | None = None,
    scheduler: str | None = None,
    polylines: Sequence[np.ndarray] | None = None,
    corridor_width: float = 2.0,
    names: Sequence[str] | None = None,
    index_dir: str | os.PathLike | None = None,
    in_memory_points: int = IN_MEMORY_POINTS,
    allow_empty: bool = False,
):
    """:func:`toolkit.evaluation.dem.dem_differences` tile by tile.

    `cloud`: (N,3) array or cloud file (streamed, see :func:`c2c_distances_tiled`); `dem`: a
    :class:`toolkit.io.dem.DEM` in memory or the path of a GeoTIFF/ASC, read one window per
    tile. The cloud is brought into the DEM's CRS as it is indexed. Returns a
    :class:`toolkit.evaluation.dem.DEMResult` equal to the in-memory one; its ``dem`` is the
    window under the cloud (and the polylines), for the figures and cross sections.
    """
    from toolkit.evaluation.dem import DEMResult, cross_section, no_overlap_message, to_dem_crs
    from toolkit.io.dem import DEM, read_dem_header, read_dem_window

    dem_path = None if isinstance(dem, DEM) else str(dem)
    hdr = read_dem_header(dem_path) if dem_path is not None else dem

    def into_dem_crs(P: np.ndarray) -> np.ndarray:
        return to_dem_crs(P, cloud_crs, hdr.crs)

    tid = f"{cloud_crs}->{hdr.crs.to_wkt() if hdr.crs is not None else None}"
    if tile_m is None:
        n = point_count(cloud)
        t = auto_tile_m(hdr.full_bounds(), n) if n else 50.0 * max(hdr.cell_size)
        t = max(t, 2.0 * max(hdr.cell_size))
    else:
        t = _plan(cloud, tile_m)
    cmp_idx = grid_index(cloud, t, index_dir=index_dir, in_memory_points=in_memory_points,
                         transform=into_dem_crs, transform_id=tid)
    if cmp_idx.count == 0:
        raise InputError("the cloud has no points")
    results = map_tasks(dem_tile, cmp_idx.keys(), scheduler=scheduler,
                        shared={"compared": cmp_idx, "dem": None if dem_path else dem, "dem_path": dem_path})
    n = cmp_idx.count
    dz = np.empty(n)
    xyz = np.empty((n, 3))
    for i, (rows, d, P) in enumerate(results):
        dz[rows] = d
        xyz[rows] = P
        results[i] = None
    stats = distance_statistics(dz)
    if stats["count"] == 0 and not allow_empty:
        raise InputError(no_overlap_message(xyz, hdr, cloud_crs))
    lines = [np.asarray(pl, dtype=float) for pl in (polylines or [])]
    if dem_path is not None:
        lo, hi = xyz[:, :2].min(axis=0), xyz[:, :2].max(axis=0)
        for pl in lines:
            if pl.ndim == 2 and pl.shape[1] == 2 and np.isfinite(pl).all():
                lo, hi = np.minimum(lo, pl.min(axis=0)), np.maximum(hi, pl.max(axis=0))
        grid = read_dem_window(dem_path, (lo[0], lo[1], hi[0], hi[1]))
    else:
        grid = dem
    res = DEMResult(dz=dz, statistics=stats, xyz=xyz, dem=grid)
    for i, pl in enumerate(lines):
        res.cross_sections.append(cross_section(xyz, grid, pl, corridor_width,
                                                names[i] if names is not None else f"S{i + 1}"))
    return res
