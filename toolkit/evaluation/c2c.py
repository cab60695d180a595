"""Cloud-to-cloud distances as CloudCompare computes them (paper Fig. 12, 16, 18).

``nearest`` is CloudCompare's C2C: for each compared point, the exact distance to the nearest
reference point; with a maximum distance, points with no reference point within it get exactly
that maximum (CloudCompare's ``-MAX_DIST`` behaviour), which also makes far outliers cheap
because the k-d tree search is bounded. ``local_plane`` is the local-model variant: a
least-squares (PCA) plane through the ``k`` reference neighbours of each compared point and the
signed distance to it, the plane normal oriented towards ``viewpoint``. :func:`m3c2_distances`
is M3C2 (Lague et al. 2013) through py4dgeo, an optional dependency (``pip install py4dgeo``).

The search is pykdtree's k-d tree (OpenMP queries over all cores): it builds ~2x faster than
SciPy's ``cKDTree`` and answers the same queries in fewer CPU seconds, with the same exact
distances; for ``nearest`` the reference is cut into slabs whose trees are built in parallel
(:class:`ReferenceSlabs`, same distances again). Distances match CloudCompare's to float32
precision (tests/evaluation/test_c2c.py runs the CloudCompare CLI when installed; speed in
benchmarks/results/c2c.md).
"""

from __future__ import annotations

import contextlib
import logging
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pykdtree.kdtree import KDTree

from toolkit.errors import InputError
from toolkit.evaluation.figures import Histogram, histogram
from toolkit.evaluation.stats import DEFAULT_PERCENTILES, DEFAULT_THRESHOLDS_M, distance_statistics
from toolkit.io.atomic import atomic_path, write_json_atomic
from toolkit.parallel import local_workers, map_threads

log = logging.getLogger(__name__)

METHODS = ("nearest", "local_plane")
ALL_METHODS = METHODS + ("m3c2",)
_CHUNK = 250_000
#: Points per k-d tree leaf. pykdtree's default is 16; on the benchmark's surface pair (5 M
#: reference points, spatially sorted; 1 M queries bounded at 1 m) 32 built in 0.48 instead of
#: 0.60 CPU s and queried in 0.68 instead of 0.94 (pykdtree 1.4.3, one run each, load ~7).
LEAFSIZE = 32


def boxes_apart_m(lo_a: np.ndarray, hi_a: np.ndarray, lo_b: np.ndarray, hi_b: np.ndarray) -> float:
    """Distance between two axis-aligned bounding boxes (corners `lo`, `hi` over the same axes;
    0 when they touch or overlap)."""
    gap = np.maximum(0.0, np.maximum(np.asarray(lo_a, float) - hi_b, np.asarray(lo_b, float) - hi_a))
    return float(np.linalg.norm(gap))


def disjoint_warning(apart_m: float, axes: str = "x, y, z") -> str | None:
    """The warning for clouds whose bounding boxes (over `axes`) are `apart_m` apart, or None when
    they meet: every distance is then at least that gap, a measure of where the clouds are (another
    frame or CRS, a wrong file), not of how their surfaces differ."""
    if not apart_m > 0:
        return None
    return (f"the compared and reference clouds do not overlap: their bounding boxes ({axes}) are "
            f"{apart_m:.6g} m apart, so every distance is at least that gap (clouds in different frames or "
            f"CRSs?); these are not distances between the same surfaces")


@dataclass
class C2CResult:
    """Per-point distances of a compared cloud to a reference, with their statistics.

    ``distances`` has one entry per compared point in input order (metres; signed for
    ``local_plane``); ``beyond_max`` marks points with no reference point within
    ``max_distance`` (their distance is set to ``max_distance``, as CloudCompare does).
    """

    distances: np.ndarray
    method: str
    max_distance: float | None
    beyond_max: np.ndarray
    statistics: dict
    k: int | None = None
    compared_xyz: np.ndarray | None = field(default=None, repr=False)
    level_of_detection: np.ndarray | None = field(default=None, repr=False)  # M3C2 only, metres

    def summary(self) -> dict:
        """The ``c2c.json`` content (DESIGN.md §4): count, mean, std, median, rms, max,
        percentiles, plus the share below thresholds and the method's settings.

        The top-level statistics include the capped points (each at ``max_distance``, as
        CloudCompare reports them); ``within_max`` holds the same statistics over the points
        whose nearest reference point lies within the cap only, ``n_beyond_max`` and
        ``share_beyond_max`` count the capped ones (issue 19), and ``n_undefined`` the points
        with no defined distance (NaN: e.g. a degenerate local plane)."""
        s = dict(self.statistics)
        s["method"] = self.method
        s["max_distance"] = self.max_distance
        s["k"] = self.k
        n_beyond = int(np.count_nonzero(self.beyond_max))
        s["n_beyond_max"] = n_beyond
        s["n_undefined"] = int(np.count_nonzero(~np.isfinite(self.distances)))
        defined = int(self.distances.size) - s["n_undefined"]
        s["share_beyond_max"] = n_beyond / defined if defined else float("nan")
        if self.max_distance is not None:
            pct = [float(k[1:]) for k in self.statistics.get("percentiles", {})]
            thr = [float(k) for k in self.statistics.get("share_below", {})]
            s["within_max"] = distance_statistics(self.distances[~self.beyond_max], pct, thr)
        if self.level_of_detection is not None:
            lod = self.level_of_detection[np.isfinite(self.level_of_detection)]
            s["level_of_detection_median"] = float(np.median(lod)) if lod.size else float("nan")
            ok = np.isfinite(self.distances) & np.isfinite(self.level_of_detection)
            s["share_significant"] = float(np.mean(np.abs(self.distances[ok]) > self.level_of_detection[ok])) \
                if ok.any() else float("nan")
        return s

    def save(self, outdir: str | os.PathLike, export: str | os.PathLike | None = None,
             summary: dict | None = None) -> dict[str, Path]:
        """Write ``c2c.json``, ``distances.parquet`` (column ``distance``), the histogram
        ``c2c_histogram.png/.svg`` and, when `export` is a path (.ply .las .laz .pcd),
        the compared cloud with a ``distance`` scalar field and a colour ramp. `summary`:
        :meth:`summary`'s dict when the caller has it already (it sorts the distances twice)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        out = Path(outdir)
        out.mkdir(parents=True, exist_ok=True)
        paths: dict[str, Path] = {}
        paths["json"] = out / "c2c.json"
        write_json_atomic(paths["json"], self.summary() if summary is None else summary)
        paths["parquet"] = out / "distances.parquet"
        with atomic_path(paths["parquet"]) as tmp:
            cols = {"distance": np.asarray(self.distances, dtype=np.float64)}
            if self.level_of_detection is not None:
                cols["level_of_detection"] = np.asarray(self.level_of_detection, dtype=np.float64)
            # Arrow arrays straight over the float64 buffers (zero copy), not pa.table / pa.array:
            # those ask whether their input is a pandas object, which imports pandas (~0.5 s of
            # the command).
            arrays = [pa.Array.from_buffers(pa.float64(), len(v), [None, pa.py_buffer(np.ascontiguousarray(v))])
                      for v in cols.values()]
            table = pa.Table.from_arrays(arrays, names=list(cols))
            pq.write_table(table, tmp)
        paths["png"], paths["svg"] = self.histogram().save(out, "c2c_histogram")
        if export is not None:
            paths["cloud"] = self.export_cloud(export)
        return paths

    def histogram(self, bins: int = 100) -> Histogram:
        """Fig. 12/18-like histogram with a 10 cm mark (:class:`toolkit.evaluation.figures.Histogram`)."""
        d = self.distances
        if self.method == "nearest":
            hi = self.max_distance if self.max_distance else float(np.nanpercentile(d, 99.5)) if d.size else 1.0
            rng = (0.0, max(hi, 1e-9))
            marks = (0.10,) if hi > 0.10 else ()
        else:
            hi = float(np.nanpercentile(np.abs(d), 99.5)) if d.size else 1.0
            rng = (-max(hi, 1e-9), max(hi, 1e-9))
            marks = (-0.10, 0.10) if hi > 0.10 else ()
        share = self.statistics["share_below"].get("0.1", float("nan"))
        title = f"C2C ({self.method}): n={self.statistics['count']}, mean={self.statistics['mean'] * 100:.2f} cm, "\
                f"{share * 100:.1f}% < 10 cm"
        return histogram(d, "distance to reference [m]", title, bins=bins, value_range=rng, marks=marks)

    def export_cloud(self, path: str | os.PathLike) -> Path:
        """The compared cloud with a ``distance`` field and RGB from a colour ramp (Fig. 16)."""
        if self.compared_xyz is None:
            raise ValueError("export needs the compared points (compute with keep_points=True)")
        from toolkit.io.clouds import write_cloud

        rgb = distance_colors(self.distances, self.max_distance)
        fields = {"distance": np.asarray(self.distances, dtype=np.float64),
                  "red": rgb[:, 0], "green": rgb[:, 1], "blue": rgb[:, 2]}
        path = Path(path)
        write_cloud(path, self.compared_xyz, fields)  # atomic, format from the extension
        return path


def distance_colors(distances: np.ndarray, vmax: float | None = None, cmap: str = "jet") -> np.ndarray:
    """8-bit RGB (N,3) from a colour ramp over |distance| in [0, vmax] (vmax: 99th percentile)."""
    from matplotlib import colormaps

    a = np.abs(np.asarray(distances, dtype=float))
    if vmax is None or not np.isfinite(vmax) or vmax <= 0:
        fin = a[np.isfinite(a)]
        vmax = float(np.percentile(fin, 99)) if fin.size else 1.0
        vmax = vmax if vmax > 0 else 1.0
    rgba = colormaps[cmap](np.clip(np.nan_to_num(a / vmax, nan=1.0), 0, 1))
    return np.round(rgba[:, :3] * 255).astype(np.uint8)


def c2c_distances(
    compared: np.ndarray,
    reference: np.ndarray,
    max_distance: float | None = None,
    method: str = "nearest",
    k: int = 6,
    viewpoint: np.ndarray | None = None,
    workers: int = -1,
    percentiles=DEFAULT_PERCENTILES,
    thresholds=DEFAULT_THRESHOLDS_M,
    keep_points: bool = True,
    tree: KDTree | None = None,
) -> C2CResult:
    """Distances from each `compared` point (N,3) to the `reference` cloud (M,3).

    method ``nearest``: CloudCompare C2C (unsigned, exact nearest neighbour).
    method ``local_plane``: signed distance to the PCA plane of the `k` nearest reference
    points, normals oriented towards `viewpoint` (default the origin of the reference frame,
    i.e. the sensor of a single scan; Open3D's ``orient_normals_towards_camera_location``).
    `max_distance` bounds the search; points beyond it get ``max_distance``. `workers`: threads
    of the k-d tree queries (-1: all cores). `tree`: the reference's :func:`reference_tree`
    (then `reference` must be the spatially sorted points it returned).
    """
    P = _as_points(compared, "compared")
    Q = _as_points(reference, "reference")
    if method not in METHODS:
        raise ValueError(f"unknown C2C method {method!r}; choose from {METHODS}")
    if method == "local_plane" and Q.shape[0] < 3:
        raise InputError(f"local_plane needs at least 3 reference points, the reference has {Q.shape[0]}")
    check_max_distance(max_distance)
    bound = np.inf if max_distance is None else float(max_distance)
    n_threads = local_workers() if workers is None or workers < 0 else int(workers)
    # The compared points' spatial order is computed beside the reference's index: the index's
    # cut along its axis runs on one core and leaves the other free for it.
    with ThreadPoolExecutor(1) as beside:
        ordering = beside.submit(_ordered, P) if n_threads > 1 else None
        if method == "nearest" and tree is None:
            # Two slabs per core: on the surface pair of benchmarks/bench_c2c.py (5 M points) four
            # slabs on 2 cores built + queried in 1.26 s against 1.44 s for two (the smaller
            # gathers and builds stay in cache); on the room pair the same within noise.
            index: ReferenceSlabs | KDTree = ReferenceSlabs(Q, SLABS_PER_THREAD * n_threads)
        else:
            if tree is None:
                Q, tree = reference_tree(Q)
            index = tree
        order, P_sorted = _ordered(P) if ordering is None else ordering.result()
    n = P.shape[0]
    dist = np.empty(n, dtype=np.float64)
    beyond = np.zeros(n, dtype=bool)
    vp = np.zeros(3) if viewpoint is None else np.asarray(viewpoint, dtype=float).reshape(3)
    kk = max(3, min(int(k), Q.shape[0]))
    with query_threads(workers):
        if method == "nearest":  # one call: its result is one float64 per point anyway
            dist[order] = nearest_distances(index, P_sorted, bound)
            beyond = ~np.isfinite(dist)
            dist[beyond] = bound
        else:  # k neighbours per point: in chunks, to bound the memory
            for s in range(0, n, _CHUNK):
                sl = order[s:s + _CHUNK]
                dist[sl], beyond[sl] = _local_plane_chunk(index, Q, P_sorted[s:s + _CHUNK], kk, bound, vp)
    stats = distance_statistics(dist, percentiles, thresholds)
    log.info("c2c %s: %d points, mean %.4f m, %d beyond max", method, n, stats["mean"], beyond.sum())
    n_undef = n - stats["count"]
    if n_undef:
        log.warning("c2c %s: %d of %d points have no defined distance (fewer than 3 reference neighbours "
                    "within the bound, or coincident/collinear neighbours); they are NaN and left out of "
                    "the statistics", method, n_undef, n)
    return C2CResult(distances=dist, method=method, max_distance=max_distance, beyond_max=beyond,
                     statistics=stats, k=kk if method == "local_plane" else None,
                     compared_xyz=P if keep_points else None)


def _ordered(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(:func:`spatial_order` of `P`, `P` in that order)."""
    order = spatial_order(P)
    return order, np.take(P, order, axis=0, mode="clip")  # take: ~4x faster than P[order]


def m3c2_distances(
    compared: np.ndarray,
    reference: np.ndarray,
    normal_radius: float = 0.5,
    cylinder_radius: float = 0.25,
    max_distance: float = 1.0,
    orientation: np.ndarray | None = None,
    registration_error: float = 0.0,
    percentiles=DEFAULT_PERCENTILES,
    thresholds=DEFAULT_THRESHOLDS_M,
    keep_points: bool = True,
) -> C2CResult:
    """M3C2 distances (py4dgeo) from the `reference` epoch to the `compared` epoch, with every
    compared point a core point (one signed distance per compared point, in order; NaN where
    M3C2 finds no points in the cylinder). Normals from the reference over `normal_radius`,
    oriented towards `orientation` (default +Z); the cylinder reaches ±`max_distance`."""
    try:
        import py4dgeo
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("M3C2 needs py4dgeo: pip install 'mirrorlidar[m3c2]'") from exc
    P = _as_points(compared, "compared")
    Q = _as_points(reference, "reference")
    if not (normal_radius > 0 and cylinder_radius > 0 and max_distance > 0):
        raise ValueError("normal_radius, cylinder_radius and max_distance must be positive")
    ori = np.array([0.0, 0.0, 1.0]) if orientation is None else np.asarray(orientation, dtype=float).reshape(3)
    m = py4dgeo.M3C2(epochs=(py4dgeo.Epoch(Q), py4dgeo.Epoch(P)), corepoints=P, normal_radii=(float(normal_radius),),
                     cyl_radius=float(cylinder_radius), max_distance=float(max_distance),
                     registration_error=float(registration_error), orientation_vector=ori)
    d, unc = m.run()
    d = np.asarray(d, dtype=np.float64)
    stats = distance_statistics(d, percentiles, thresholds)
    return C2CResult(distances=d, method="m3c2", max_distance=float(max_distance), beyond_max=np.zeros(len(d), bool),
                     statistics=stats, compared_xyz=P if keep_points else None,
                     level_of_detection=np.asarray(unc["lodetection"], dtype=np.float64))


def reference_tree(Q: np.ndarray) -> tuple[np.ndarray, KDTree]:
    """(`Q` in spatial order, its k-d tree), the tree C2C queries. pykdtree (leaves of
    :data:`LEAFSIZE` points) over the points in spatial order, queried in spatial order
    (:func:`spatial_order`): the build's partitioning and neighbouring queries then walk memory
    that is in cache (at 1 M x 5 M: the build ~3x, the queries ~1.5x fewer CPU seconds than in
    input order, the sort included; same answers)."""
    Q = np.take(Q, spatial_order(Q), axis=0)  # ~4x faster than Q[order] (one gather per row)
    return Q, KDTree(Q, leafsize=LEAFSIZE)


def nearest_distances(tree: KDTree | ReferenceSlabs, P: np.ndarray, bound: float = np.inf) -> np.ndarray:
    """Exact distance from each point of `P` (N,3) to its nearest point in `tree`; ``inf`` where
    none lies within `bound` (a point at exactly `bound` counts as beyond, as in SciPy)."""
    if isinstance(tree, ReferenceSlabs):
        return tree.nearest(P, bound)
    d, _ = tree.query(np.ascontiguousarray(P, dtype=np.float64), k=1,
                      distance_upper_bound=None if not np.isfinite(bound) else float(bound))
    return d


#: Fewest reference points per slab of :class:`ReferenceSlabs`: below, threads cost more than they save.
SLAB_MIN_POINTS = 250_000
#: Slabs of :class:`ReferenceSlabs` per query thread in :func:`c2c_distances`.
SLABS_PER_THREAD = 2


class ReferenceSlabs:
    """The reference cut into slabs along its longest axis, one k-d tree per slab, everything
    after the cut done in parallel threads (NumPy's gathers and sorts and pykdtree's build
    release the GIL): one tree over 5 M points is one core's work for most of a C2C command;
    slabs each spatially sorted (:func:`spatial_order`) and built on a core of their own take
    half the wall time on two cores. Only the cut (the cell of each point along the axis) runs
    on one core.

    :meth:`nearest` gives the same distances as one tree over all points: each point queries
    its own slab's tree first; another slab can only hold a nearer point if the point's
    distance to that slab's extent along the axis is below the distance found (and the bound),
    and only those points query it too. The distance to a given reference point is computed
    the same way in either tree, so the minimum is the same number.
    """

    def __init__(self, Q: np.ndarray, parts: int = 2, min_points: int = SLAB_MIN_POINTS) -> None:
        """`Q` (M,3); up to `parts` slabs of at least `min_points` points each."""
        Q = np.asarray(Q, dtype=np.float64)
        n = len(Q)
        parts = int(max(1, min(parts, n // max(int(min_points), 1))))
        # Per column: NumPy's Q.max(axis=0) over (N, 3) rows is ~20x slower than three column passes.
        extent = [float(np.ptp(Q[:, a])) for a in range(3)] if n else [0.0, 0.0, 0.0]
        if not np.isfinite(extent).all():  # a NaN slab extent would prove nothing
            raise InputError("the reference has points with non-finite coordinates; drop them first")
        self.axis = int(np.argmax(extent))
        if parts == 1:
            selections: list[np.ndarray | None] = [None]
        else:
            # Slab ends at cell boundaries along the axis (32 cells), as near to equal counts as they go.
            col = Q[:, self.axis]
            cell = _grid_cells(col, float(col.min()), extent[self.axis])
            ends = np.cumsum(np.bincount(cell, minlength=_GRID_CELLS))
            last = sorted({int(np.argmin(np.abs(ends - n * i / parts))) for i in range(1, parts)})
            bounds = [0] + [c + 1 for c in last if 0 < ends[c] < n] + [_GRID_CELLS]
            selections = [np.flatnonzero((cell >= a) & (cell < b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
            selections = [rows for rows in selections if len(rows)]

        def build(rows: np.ndarray | None) -> tuple[KDTree, float, float]:
            S = Q if rows is None else np.take(Q, rows, axis=0)
            # mode="clip": with the default "raise" NumPy buffers the result (one more copy); the
            # indices are a permutation, always in range.
            S = np.take(S, spatial_order(S, self.axis), axis=0, mode="clip")
            return KDTree(S, leafsize=LEAFSIZE), float(S[:, self.axis].min()), float(S[:, self.axis].max())

        built = map_threads(build, selections)
        self.trees = [b[0] for b in built]
        self.lo = np.array([b[1] for b in built])
        self.hi = np.array([b[2] for b in built])

    def nearest(self, P: np.ndarray, bound: float = np.inf) -> np.ndarray:
        """Like :func:`nearest_distances` over all the reference points (see the class doc)."""
        P = np.ascontiguousarray(P, dtype=np.float64)
        if len(self.trees) == 1:
            return nearest_distances(self.trees[0], P, bound)
        x = P[:, self.axis]
        own = np.searchsorted(self.lo[1:], x, side="right")  # the slab whose extent starts below x
        d = np.full(len(P), np.inf)
        for s, tree in enumerate(self.trees):
            rows = np.flatnonzero(own == s)
            if rows.size:
                d[rows] = nearest_distances(tree, np.take(P, rows, axis=0), bound)
        for s, tree in enumerate(self.trees):
            gap = np.maximum(self.lo[s] - x, x - self.hi[s])  # every point of slab s is >= gap away
            rows = np.flatnonzero((own != s) & (gap < np.minimum(d, bound)))
            if rows.size:
                d[rows] = np.minimum(d[rows], nearest_distances(tree, np.take(P, rows, axis=0), bound))
        return d


def query_threads(workers: int | None):
    """Context limiting pykdtree's OpenMP query threads to `workers` (-1 or None: all cores)."""
    if workers is None or workers < 0:
        return contextlib.nullcontext()
    from threadpoolctl import threadpool_limits

    return threadpool_limits(int(workers), user_api="openmp")


#: Cells per axis of :func:`spatial_order`'s grid: 2**5 = 32, so a 32³ key fits 15 bits.
_GRID_BITS = 5
_GRID_CELLS = 1 << _GRID_BITS


def _grid_cells(col: np.ndarray, lo: float, extent: float) -> np.ndarray:
    """uint16 cell (0..31) of each coordinate in `col` on a 32-cell grid from `lo` over `extent`."""
    c = ((col - lo) * (_GRID_CELLS / max(extent, 1e-300))).astype(np.uint16)
    return np.minimum(c, _GRID_CELLS - 1, out=c)


def spatial_key(P: np.ndarray, major: int = 0) -> np.ndarray:
    """uint16 cell key of each point (N,3) in a 32³ grid over their bounding box, axis `major`
    the most significant digit (then the others in x, y, z order)."""
    key = np.zeros(len(P), dtype=np.uint16)
    for a in [major] + [b for b in range(3) if b != major]:
        col = P[:, a]
        lo = float(col.min())
        key *= _GRID_CELLS
        key += _grid_cells(col, lo, float(col.max()) - lo)
    return key


def spatial_order(P: np.ndarray, major: int = 0) -> np.ndarray:
    """A permutation putting points (N,3) in the row-major order of a 32³ grid over their
    bounding box (:func:`spatial_key`), so that points close in space are close in memory. The
    cell key fits 15 bits, so NumPy's stable sort of uint16 is a radix sort (~4x faster than a
    quicksort of int64)."""
    if len(P) < 2:
        return np.arange(len(P))
    return np.argsort(spatial_key(P, major), kind="stable")


def check_max_distance(max_distance: float | None) -> None:
    """`max_distance` must be None or a finite positive number (metres): InputError otherwise."""
    if max_distance is not None and not (np.isfinite(max_distance) and max_distance > 0):
        raise InputError(f"max distance must be a positive finite number of metres, got {max_distance}")


# A local plane is defined only when its neighbours span two directions: the middle eigenvalue of
# their covariance must not vanish against the largest (coincident or collinear neighbours,
# e.g. duplicated reference points, leave the normal arbitrary).
_PLANE_RANK_TOL = 1e-10


def local_plane_fit(neighbours: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batched PCA planes: neighbours (N,k,3) -> (centroids (N,3), unit normals (N,3),
    defined (N,) bool); normal = eigenvector of the smallest eigenvalue of each covariance,
    `defined` False where the neighbours are coincident or collinear (no unique plane)."""
    c = neighbours.mean(axis=1)
    X = neighbours - c[:, None, :]
    cov = np.einsum("nki,nkj->nij", X, X)
    w, V = np.linalg.eigh(cov)
    defined = w[:, 1] > _PLANE_RANK_TOL * np.maximum(w[:, 2], np.finfo(float).tiny)
    return c, V[:, :, 0], defined


def _local_plane_chunk(tree, Q, P, k, bound, vp):
    d, idx = tree.query(np.ascontiguousarray(P), k=k, distance_upper_bound=None if not np.isfinite(bound) else bound)
    # A neighbour beyond the bound comes back as index M; the local model uses the neighbours
    # within the bound, and needs at least 3 of them.
    valid = np.isfinite(d)
    nvalid = valid.sum(axis=1)
    miss = nvalid == 0
    out = np.full(P.shape[0], bound)
    ok = nvalid >= 3
    if ok.any():
        idx_ok = idx[ok]
        v_ok = valid[ok]
        # Replace missing neighbours by the nearest one (duplicates do not tilt a PCA plane much,
        # but they do change it; they are only used when fewer than k lie within the bound).
        idx_ok = np.where(v_ok, idx_ok, idx_ok[:, :1])
        c, nrm, defined = local_plane_fit(Q[idx_ok])
        flip = np.einsum("ni,ni->n", vp - c, nrm) < 0
        nrm[flip] *= -1
        out[ok] = np.where(defined, np.einsum("ni,ni->n", P[ok] - c, nrm), np.nan)
    # 1–2 neighbours within the bound: no plane, so no signed distance (NaN, counted as
    # undefined; an unsigned nearest distance among signed ones would bias the statistics).
    out[~ok & ~miss] = np.nan
    return out, miss


def _as_points(a: np.ndarray, what: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{what} points must be (N,3), got shape {a.shape}")
    if a.shape[0] == 0:
        raise ValueError(f"{what} cloud is empty")
    return a
