"""Point clouds too big for memory: streamed reading and a spatial grid index (issue 20).

Tiled evaluation needs two things from a cloud: the points of one tile (with their row
numbers, so results go back in input order) and the points inside any box in x, y (a tile
plus its halo). A :class:`GridIndex` answers both. It comes in two kinds with one contract:

- :class:`MemoryGridIndex`: the points in memory, sorted by grid cell (a counting sort, one
  ``argsort``), each cell a slice;
- :class:`DiskGridIndex`: the points streamed once from the file (LAS/LAZ through laspy's
  chunk iterator, Parquet by row group: :func:`toolkit.io.clouds.iter_cloud_chunks`) into
  Arrow IPC files (LZ4) in a folder, one file per streamed chunk with one record batch per
  grid cell, described by ``index.json``. Arrow IPC, not Parquet: every read touches each
  chunk's file, and a Parquet footer of thousands of row groups costs ~0.1 s to parse and
  ~10 MB to keep (the 50 M x 200 M run held 1.1 GB of them), where the IPC footer is a flat
  table of batch offsets read in ~1 ms, so nothing needs caching. Building it is a single pass at bounded memory; a later run
  on the same file (same size, modification time and cell size) reuses it;
- :class:`CopcGridIndex`: a COPC file (``*.copc.laz``) answered by spatial queries (laspy's
  ``CopcReader``: only the octree nodes that meet the box are read and decompressed), with no
  copy on disk; the cells' point counts and z ranges come from one streamed pass, kept as
  ``copc.json`` and reused like the disk index. COPC stores points by octree node, so a
  query cannot say which row of the file a point is: :meth:`CopcGridIndex.cell_points` (the
  compared cloud's tiles, which need rows) is served by a :class:`DiskGridIndex` of the file,
  built on first use.

Points with a non-finite coordinate are left out, as :func:`toolkit.io.clouds.read_cloud`
drops them, and rows count the remaining points, so a streamed cloud and the same cloud read
whole are numbered alike. Coordinates are kept as float64 exactly as the reader returns them.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toolkit.errors import InputError

log = logging.getLogger(__name__)

CHUNK_POINTS = 2_000_000  # points per streamed chunk (~100 MB with their row numbers and keys)
IN_MEMORY_POINTS = 30_000_000  # a file with at most this many points is indexed in memory (~1.2 GB)
_INDEX_VERSION = 3  # 3: Arrow IPC parts (2 was Parquet)
_OFF = np.int64(1) << 30  # |cell index| < 2^30: (ix + _OFF) << 32 stays below 2^63

Transform = Callable[[np.ndarray], np.ndarray]  # (n,3) -> (n,3), e.g. into a DEM's CRS


def cell_keys(x: np.ndarray, y: np.ndarray, cell_m: float) -> np.ndarray:
    """One int64 key per point for the grid cell (floor(x / cell), floor(y / cell))."""
    ix = np.floor(x / cell_m).astype(np.int64) + _OFF
    iy = np.floor(y / cell_m).astype(np.int64) + _OFF
    if ix.size and (ix.min() < 0 or ix.max() >= 2 * _OFF or iy.min() < 0 or iy.max() >= 2 * _OFF):
        raise InputError(f"coordinates too large for a {cell_m:g} m grid (|x/cell| or |y/cell| >= 2^30)")
    return (ix << 32) | iy


def key_cells(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`cell_keys`: (ix, iy) of each key."""
    keys = np.asarray(keys, dtype=np.int64)
    return (keys >> 32) - _OFF, (keys & np.int64(0xFFFFFFFF)) - _OFF


def _box_keys(lo: np.ndarray, hi: np.ndarray, cell_m: float) -> np.ndarray:
    """Keys of every cell that can hold a point of the closed box [lo, hi] (one cell of slack
    each side, so a point on a cell edge whose floor(x / cell) rounded either way is found)."""
    i0, j0 = (np.floor(np.asarray(lo[:2]) / cell_m).astype(np.int64) - 1)
    i1, j1 = (np.floor(np.asarray(hi[:2]) / cell_m).astype(np.int64) + 1)
    ii, jj = np.meshgrid(np.arange(i0, i1 + 1), np.arange(j0, j1 + 1), indexing="ij")
    return (((ii.ravel() + _OFF) << 32) | (jj.ravel() + _OFF)).astype(np.int64)


def _in_box(P: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return (P[:, 0] >= lo[0]) & (P[:, 0] <= hi[0]) & (P[:, 1] >= lo[1]) & (P[:, 1] <= hi[1])


class GridIndex:
    """Points bucketed by a square grid of `cell_m` in x, y (see module doc)."""

    cell_m: float
    count: int
    bounds: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax of the points

    def keys(self) -> np.ndarray:
        """Keys of the non-empty cells, ascending."""
        raise NotImplementedError

    def cell_sizes(self) -> np.ndarray:
        """Number of points of each cell in :meth:`keys`."""
        raise NotImplementedError

    def cell_zrange(self) -> tuple[np.ndarray, np.ndarray]:
        """(z min, z max) of the points of each cell in :meth:`keys`."""
        raise NotImplementedError

    def cell_points(self, key: int) -> tuple[np.ndarray, np.ndarray]:
        """(xyz (n,3) float64, rows (n,) int64) of one cell."""
        raise NotImplementedError

    def _cells(self, keys: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def points_in_cells(self, keys: np.ndarray) -> np.ndarray:
        """All points of the given (existing, ascending) cells, (n,3) float64."""
        return self._cells(np.asarray(keys, dtype=np.int64))

    def cells_near(self, P: np.ndarray, radius: np.ndarray) -> np.ndarray:
        """Keys of the cells whose bounding box (x, y cell, z range of its points) comes within
        `radius[i]` of some point ``P[i]``: every reference point closer than that lies in one
        of them. Vectorised over cells x points, in blocks of points."""
        P = np.asarray(P, dtype=float)
        r = np.asarray(radius, dtype=float)
        if not len(P):
            return np.empty(0, np.int64)
        rmax = float(r.max())
        lo, hi = P[:, :2].min(axis=0) - rmax, P[:, :2].max(axis=0) + rmax
        blo, bhi = np.maximum(lo, self.bounds[:2]), np.minimum(hi, self.bounds[2:])
        if np.any(blo > bhi):
            return np.empty(0, np.int64)
        keys = self.keys()
        cand = np.intersect1d(_box_keys(blo, bhi, self.cell_m), keys, assume_unique=True)
        pos = np.searchsorted(keys, cand)
        zlo, zhi = (z[pos] for z in self.cell_zrange())
        ix, iy = key_cells(cand)
        c = self.cell_m
        eps = c * 1e-9 + 1e-9  # floor(x / c) may round a point just across its cell's edge
        x0, x1 = ix * c - eps, (ix + 1) * c + eps
        y0, y1 = iy * c - eps, (iy + 1) * c + eps
        need = np.zeros(len(cand), bool)
        step = max(1, 4_000_000 // max(len(cand), 1))
        for s in range(0, len(P), step):  # blocks of points, bounded memory
            q, rq = P[s:s + step], r[s:s + step]
            dx = np.maximum(np.maximum(x0[:, None] - q[None, :, 0], q[None, :, 0] - x1[:, None]), 0.0)
            dy = np.maximum(np.maximum(y0[:, None] - q[None, :, 1], q[None, :, 1] - y1[:, None]), 0.0)
            dz = np.maximum(np.maximum(zlo[:, None] - q[None, :, 2], q[None, :, 2] - zhi[:, None]), 0.0)
            need |= (dx * dx + dy * dy + dz * dz <= (rq * rq)[None, :] * (1 + 1e-12)).any(axis=1)
        return cand[need]

    def points_in_box(self, lo, hi) -> np.ndarray:
        """Points with lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1] (any z), (n,3) float64."""
        lo = np.asarray(lo, dtype=float)
        hi = np.asarray(hi, dtype=float)
        if not self.count:
            return np.empty((0, 3))
        # only the cells that can hold points: a huge halo must not enumerate empty cells
        blo = np.maximum(lo[:2], self.bounds[:2])
        bhi = np.minimum(hi[:2], self.bounds[2:])
        if np.any(blo > bhi):
            return np.empty((0, 3))
        P = self._cells(np.intersect1d(_box_keys(blo, bhi, self.cell_m), self.keys(), assume_unique=True))
        return P[_in_box(P, lo, hi)]


class MemoryGridIndex(GridIndex):
    """A :class:`GridIndex` over points held in memory."""

    def __init__(self, xyz: np.ndarray, cell_m: float, rows: np.ndarray | None = None) -> None:
        if not (np.isfinite(cell_m) and cell_m > 0):
            raise ValueError(f"cell size must be positive, got {cell_m}")
        P = np.asarray(xyz, dtype=np.float64)
        self.cell_m = float(cell_m)
        k = cell_keys(P[:, 0], P[:, 1], self.cell_m)
        order = np.argsort(k, kind="stable")
        self.xyz = P[order]
        self.rows = (order if rows is None else np.asarray(rows)[order]).astype(np.int64)
        ks = k[order]
        self._keys, self._starts = np.unique(ks, return_index=True)
        self._ends = np.append(self._starts[1:], len(ks))
        self.count = len(P)
        self.bounds = ((float(P[:, 0].min()), float(P[:, 1].min()), float(P[:, 0].max()), float(P[:, 1].max()))
                       if len(P) else (np.nan,) * 4)

    def keys(self) -> np.ndarray:
        return self._keys

    def cell_sizes(self) -> np.ndarray:
        return self._ends - self._starts

    def cell_zrange(self) -> tuple[np.ndarray, np.ndarray]:
        if not hasattr(self, "_zr"):
            z = self.xyz[:, 2]
            self._zr = ((np.minimum.reduceat(z, self._starts), np.maximum.reduceat(z, self._starts))
                        if len(z) else (np.empty(0), np.empty(0)))
        return self._zr

    def cell_points(self, key: int) -> tuple[np.ndarray, np.ndarray]:
        i = int(np.searchsorted(self._keys, key))
        if i == len(self._keys) or self._keys[i] != key:
            return np.empty((0, 3)), np.empty(0, np.int64)
        s, e = self._starts[i], self._ends[i]
        return self.xyz[s:e], self.rows[s:e]

    def _cells(self, keys: np.ndarray) -> np.ndarray:
        i = np.searchsorted(self._keys, keys)
        if not len(i):
            return np.empty((0, 3))
        return np.concatenate([self.xyz[self._starts[j]:self._ends[j]] for j in i])


@dataclass
class _Part:
    file: str
    keys: np.ndarray  # ascending cell keys, one row group each


class _RecordedCells(GridIndex):
    """A :class:`GridIndex` whose per-cell keys, sizes and z ranges come from a JSON record
    (``index.json`` of the disk index, ``copc.json`` of a COPC file)."""

    def _adopt_cells(self, meta: dict) -> None:
        self._keys = np.asarray(meta["keys"], dtype=np.int64)
        self._sizes = np.asarray(meta["sizes"], dtype=np.int64)
        self._zr = (np.asarray(meta["zmin"], dtype=float), np.asarray(meta["zmax"], dtype=float))

    def keys(self) -> np.ndarray:
        return self._keys

    def cell_sizes(self) -> np.ndarray:
        return self._sizes

    def cell_zrange(self) -> tuple[np.ndarray, np.ndarray]:
        return self._zr


class DiskGridIndex(_RecordedCells):
    """A :class:`GridIndex` stored as Arrow IPC files in a folder (built by :func:`build_disk_index`)."""

    def __init__(self, directory: str | os.PathLike) -> None:
        self.directory = Path(directory)
        meta = json.loads((self.directory / "index.json").read_text(encoding="utf-8"))
        self.cell_m = float(meta["cell_m"])
        self.count = int(meta["count"])
        self.bounds = tuple(meta["bounds"])
        self._parts = [_Part(p["file"], np.asarray(p["keys"], dtype=np.int64)) for p in meta["parts"]]
        self._adopt_cells(meta)

    def __getstate__(self) -> dict:  # pickled to Dask workers: the folder, not the open files
        return {"directory": str(self.directory)}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["directory"])

    def _read(self, keys: np.ndarray, columns: list[str]) -> dict[str, np.ndarray]:
        import pyarrow as pa

        out: dict[str, list[np.ndarray]] = {c: [] for c in columns}
        for part in self._parts:
            pos = np.searchsorted(part.keys, keys)
            pos = pos[(pos < len(part.keys))]
            groups = pos[np.isin(part.keys[pos], keys)] if len(pos) else pos
            if not len(groups):
                continue
            with pa.OSFile(str(self.directory / part.file), "rb") as f:  # read, not mapped: RSS = what is used
                reader = pa.ipc.open_file(f)
                for g in sorted(set(groups.tolist())):
                    batch = reader.get_batch(g)
                    for c in columns:
                        out[c].append(batch.column(c).to_numpy())
        return {c: (np.concatenate(v) if v else np.empty(0)) for c, v in out.items()}

    def cell_points(self, key: int) -> tuple[np.ndarray, np.ndarray]:
        c = self._read(np.array([key], dtype=np.int64), ["x", "y", "z", "row"])
        return np.column_stack([c["x"], c["y"], c["z"]]), c["row"].astype(np.int64, copy=False)

    def _cells(self, keys: np.ndarray) -> np.ndarray:
        c = self._read(keys, ["x", "y", "z"])
        return np.column_stack([c["x"], c["y"], c["z"]])


COPC_SUFFIX = ".copc.laz"


def is_copc(source) -> bool:
    """Whether `source` names a COPC file (by the format's ``.copc.laz`` name)."""
    return not isinstance(source, np.ndarray | GridIndex) and str(source).lower().endswith(COPC_SUFFIX)


class CopcGridIndex(_RecordedCells):
    """A :class:`GridIndex` over a COPC file: boxes by COPC spatial queries (see module doc).

    `directory` keeps ``copc.json`` (cell sizes, z ranges, fingerprinted as the disk index is)
    and, if the compared cloud's rows are asked for, that disk index."""

    def __init__(self, path: str | os.PathLike, cell_m: float, directory: str | os.PathLike | None = None) -> None:
        import laspy

        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(f"{self.path}: file not found")
        self.cell_m = float(cell_m)
        self.directory = Path(directory) if directory is not None else default_index_dir(self.path, self.cell_m,
                                                                                       "copc")
        try:
            with laspy.CopcReader.open(self.path) as r:
                self._scales, self._offsets = np.asarray(r.header.scales), np.asarray(r.header.offsets)
        except Exception as exc:  # laspy says what is wrong (no COPC info VLR, bad header...)
            raise InputError(f"{self.path}: not a readable COPC file ({exc})") from None
        self._lock = threading.Lock()
        self._disk: DiskGridIndex | None = None
        self._load_or_scan()

    def __getstate__(self) -> dict:  # pickled to Dask workers: the file and folder (copc.json exists)
        return {"path": str(self.path), "cell_m": self.cell_m, "directory": str(self.directory)}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["path"], state["cell_m"], state["directory"])

    def _load_or_scan(self) -> None:
        fp = _fingerprint(self.path, self.cell_m, "copc")
        meta_path = self.directory / "copc.json"
        meta = None
        if meta_path.is_file():
            try:
                meta = json.loads(meta_path.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                meta = None
            if meta is not None and meta.get("fingerprint") != fp:
                meta = None
        if meta is None:
            t0 = time.perf_counter()
            sizes: dict[int, int] = {}
            zmin: dict[int, float] = {}
            zmax: dict[int, float] = {}
            count, lo, hi = 0, np.full(2, np.inf), np.full(2, -np.inf)
            for P in iter_xyz(self.path):
                if not len(P):
                    continue
                count += len(P)
                lo, hi = np.minimum(lo, P[:, :2].min(axis=0)), np.maximum(hi, P[:, :2].max(axis=0))
                k = cell_keys(P[:, 0], P[:, 1], self.cell_m)
                order = np.argsort(k, kind="stable")
                k, z = k[order], P[order, 2]
                uk, starts, counts = np.unique(k, return_index=True, return_counts=True)
                a, b = np.minimum.reduceat(z, starts), np.maximum.reduceat(z, starts)
                for key, c, za, zb in zip(uk.tolist(), counts.tolist(), a.tolist(), b.tolist(), strict=True):
                    sizes[key] = sizes.get(key, 0) + c
                    zmin[key] = min(zmin.get(key, za), za)
                    zmax[key] = max(zmax.get(key, zb), zb)
            keys = sorted(sizes)
            meta = {"fingerprint": fp, "cell_m": self.cell_m, "count": count,
                    "bounds": [float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])] if count else [np.nan] * 4,
                    "keys": keys, "sizes": [sizes[k] for k in keys], "zmin": [zmin[k] for k in keys],
                    "zmax": [zmax[k] for k in keys]}
            from toolkit.io.atomic import write_json_atomic

            self.directory.mkdir(parents=True, exist_ok=True)
            write_json_atomic(meta_path, meta)
            log.info("%s: scanned %d COPC points into %d cells of %g m in %.1f s", self.path, count, len(keys),
                     self.cell_m, time.perf_counter() - t0)
        self.count = int(meta["count"])
        self.bounds = tuple(float(b) for b in meta["bounds"])
        self._adopt_cells(meta)

    def _query(self, lo, hi) -> np.ndarray:
        """The file's points in the x, y box [lo, hi] grown by one cell and two scale steps (so a
        query's own rounding cannot lose a point; callers filter exactly), (n,3) float64."""
        import laspy

        pad = self.cell_m + 2 * float(self._scales[:2].max())
        mins, maxs = np.asarray(lo[:2], float) - pad, np.asarray(hi[:2], float) + pad
        with laspy.CopcReader.open(self.path) as r:  # one reader per query: queries run in threads
            rec = r.query(laspy.copc.Bounds(mins=mins, maxs=maxs))
        P = np.column_stack([np.asarray(rec.x, np.float64), np.asarray(rec.y, np.float64),
                             np.asarray(rec.z, np.float64)])
        return P[np.isfinite(P).all(axis=1)]

    def _cells(self, keys: np.ndarray) -> np.ndarray:
        if not len(keys):
            return np.empty((0, 3))
        ix, iy = key_cells(keys)
        c = self.cell_m
        P = self._query((ix.min() * c, iy.min() * c), ((ix.max() + 1) * c, (iy.max() + 1) * c))
        return P[np.isin(cell_keys(P[:, 0], P[:, 1], c), keys)]

    def points_in_box(self, lo, hi) -> np.ndarray:
        lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
        if not self.count:
            return np.empty((0, 3))
        blo, bhi = np.maximum(lo[:2], self.bounds[:2]), np.minimum(hi[:2], self.bounds[2:])
        if np.any(blo > bhi):
            return np.empty((0, 3))
        P = self._query(blo, bhi)
        return P[_in_box(P, lo, hi)]

    def cell_points(self, key: int) -> tuple[np.ndarray, np.ndarray]:
        with self._lock:  # rows are the file's order, which a COPC query does not give: index once
            if self._disk is None:
                log.info("%s: a COPC query gives no row numbers; indexing the file on disk for its tiles",
                         self.path)
                self._disk = build_disk_index(self.path, self.cell_m, self.directory / "rows")
        return self._disk.cell_points(key)


def iter_xyz(source, chunk_points: int = CHUNK_POINTS) -> Iterator[np.ndarray]:
    """(n,3) float64 chunks of a cloud file (streamed where the format allows); points with a
    non-finite coordinate are dropped (as `read_cloud` does)."""
    from toolkit.io.clouds import iter_cloud_chunks

    dropped = 0
    for cloud in iter_cloud_chunks(source, chunk_points):
        P = np.asarray(cloud.xyz, dtype=np.float64)
        ok = np.isfinite(P).all(axis=1)
        if not ok.all():
            dropped += int((~ok).sum())
            P = P[ok]
        yield P
    if dropped:
        log.warning("%s: dropped %d points with non-finite coordinates", source, dropped)


def point_count(source) -> int | None:
    """Points in a cloud from its header (LAS/LAZ, Parquet) without reading them; None if unknown."""
    if isinstance(source, np.ndarray):
        return len(source)
    p = Path(source)
    ext = p.suffix.lower()
    try:
        if ext in (".las", ".laz"):
            import laspy

            with laspy.open(p) as r:
                return int(r.header.point_count)
        if ext == ".parquet":
            import pyarrow.parquet as pq

            return int(pq.read_metadata(p).num_rows)
    except Exception as exc:  # the reader proper reports a bad file with its own message
        log.debug("%s: no point count from the header (%s)", p, exc)
    return None


def _fingerprint(path: Path, cell_m: float, transform_id: str) -> dict:
    st = path.stat()
    return {"version": _INDEX_VERSION, "source": str(path.resolve()), "size": st.st_size,
            "mtime_ns": st.st_mtime_ns, "cell_m": cell_m, "transform": transform_id}


def default_index_dir(path: str | os.PathLike, cell_m: float, transform_id: str = "") -> Path:
    """Where the index of `path` is kept between runs: ``$MIRRORLIDAR_TILE_CACHE`` (default
    ``<tmp>/mirrorlidar-tiles``), a folder named by a hash of the file and the grid."""
    root = Path(os.environ.get("MIRRORLIDAR_TILE_CACHE", Path(tempfile.gettempdir()) / "mirrorlidar-tiles"))
    h = hashlib.sha1(json.dumps(_fingerprint(Path(path), float(cell_m), transform_id), sort_keys=True).encode())
    return root / f"{Path(path).name}-{h.hexdigest()[:16]}"


def build_disk_index(
    path: str | os.PathLike,
    cell_m: float,
    directory: str | os.PathLike | None = None,
    *,
    transform: Transform | None = None,
    transform_id: str = "",
    chunk_points: int = CHUNK_POINTS,
) -> DiskGridIndex:
    """Index the cloud file `path` on disk (one streamed pass) or reuse the index already in
    `directory` when it was built from the same file (size, mtime), cell size and transform.

    `transform` maps each chunk's points before they are indexed (e.g. into a DEM's CRS);
    `transform_id` names it in the fingerprint, so a different transform builds a new index.
    """
    import pyarrow as pa

    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: file not found")
    cell_m = float(cell_m)
    d = Path(directory) if directory is not None else default_index_dir(p, cell_m, transform_id)
    fp = _fingerprint(p, cell_m, transform_id)
    manifest = d / "index.json"
    if manifest.is_file():
        try:
            if json.loads(manifest.read_text(encoding="utf-8")).get("fingerprint") == fp:
                log.info("%s: reusing the tile index in %s", p, d)
                return DiskGridIndex(d)
        except (OSError, ValueError):
            pass
        log.info("%s: tile index in %s is stale, rebuilding", p, d)
    d.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    tmp = Path(tempfile.mkdtemp(prefix=d.name + ".part-", dir=d.parent))
    try:
        parts, sizes, zmin, zmax, row0 = [], {}, {}, {}, 0
        lo, hi = np.full(2, np.inf), np.full(2, -np.inf)
        for i, P in enumerate(iter_xyz(p, chunk_points)):
            if transform is not None:
                P = np.asarray(transform(P), dtype=np.float64)
            rows = np.arange(row0, row0 + len(P), dtype=np.int64)
            row0 += len(P)
            if not len(P):
                continue
            lo = np.minimum(lo, P[:, :2].min(axis=0))
            hi = np.maximum(hi, P[:, :2].max(axis=0))
            k = cell_keys(P[:, 0], P[:, 1], cell_m)
            order = np.argsort(k, kind="stable")
            k, P, rows = k[order], P[order], rows[order]
            uk, starts, counts = np.unique(k, return_index=True, return_counts=True)
            name = f"part-{i:05d}.arrow"
            batch = pa.record_batch({"x": P[:, 0], "y": P[:, 1], "z": P[:, 2], "row": rows})
            opts = pa.ipc.IpcWriteOptions(compression="lz4")
            with pa.OSFile(str(tmp / name), "wb") as sink, pa.ipc.new_file(sink, batch.schema, options=opts) as w:
                for s, c in zip(starts, counts, strict=True):  # one record batch per cell (a loop over cells)
                    w.write_batch(batch.slice(int(s), int(c)))
            parts.append({"file": name, "keys": uk.tolist()})
            zlo, zhi = np.minimum.reduceat(P[:, 2], starts), np.maximum.reduceat(P[:, 2], starts)
            for key, c, a, b in zip(uk.tolist(), counts.tolist(), zlo.tolist(), zhi.tolist(), strict=True):
                sizes[key] = sizes.get(key, 0) + c
                zmin[key] = min(zmin.get(key, a), a)
                zmax[key] = max(zmax.get(key, b), b)
        keys = sorted(sizes)
        meta = {"fingerprint": fp, "cell_m": cell_m, "count": row0,
                "bounds": [float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])],
                "keys": keys, "sizes": [sizes[k] for k in keys], "zmin": [zmin[k] for k in keys],
                "zmax": [zmax[k] for k in keys], "parts": parts}
        (tmp / "index.json").write_text(json.dumps(meta), encoding="utf-8")
        if d.exists():
            shutil.rmtree(d)
        os.replace(tmp, d)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    log.info("%s: indexed %d points into %d cells of %g m in %s in %.1f s", p, row0, len(keys), cell_m, d,
             time.perf_counter() - t0)
    return DiskGridIndex(d)


def grid_index(
    source,
    cell_m: float,
    *,
    index_dir: str | os.PathLike | None = None,
    in_memory_points: int = IN_MEMORY_POINTS,
    transform: Transform | None = None,
    transform_id: str = "",
) -> GridIndex:
    """A :class:`GridIndex` of `source` (an (N,3) array or a cloud file): in memory when it has
    at most `in_memory_points` points (or its count is unknown), else on disk (reused), or for
    a COPC file (``*.copc.laz``, no `transform`) by its spatial queries."""
    if isinstance(source, GridIndex):
        return source
    if isinstance(source, np.ndarray):
        P = np.asarray(source, dtype=np.float64)
        return MemoryGridIndex(P if transform is None else transform(P), cell_m)
    n = point_count(source)
    if index_dir is not None or (n is not None and n > in_memory_points):
        if is_copc(source) and transform is None:  # COPC queries are in the file's own coordinates
            return CopcGridIndex(source, cell_m, index_dir)
        return build_disk_index(source, cell_m, index_dir, transform=transform, transform_id=transform_id)
    chunks = [c if transform is None else np.asarray(transform(c), dtype=np.float64) for c in iter_xyz(source)]
    return MemoryGridIndex(np.concatenate(chunks) if chunks else np.empty((0, 3)), cell_m)
