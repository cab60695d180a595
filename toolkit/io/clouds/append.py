"""Point clouds written chunk by chunk: PLY (binary little endian) and LAS/LAZ (laspy's LasWriter).

`write_cloud` needs the whole cloud in memory; a map of a long run does not fit (issue 16: ~36 B
per map point, ~7 GiB for an hour of the rig). `appending_clouds(paths, schema)` opens one
writer per path (format from the extension), each under a temporary name beside its final one
(`toolkit.io.atomic.atomic_paths`), takes (xyz, fields) chunks and renames all files at the end;
on an error every temporary file is removed and earlier files keep their content.

- PLY: the header is written first with the vertex count as a fixed-width, zero-padded number
  (``element vertex 00000000000000012345``, read as 12345 by rply/Open3D/CloudCompare, plyfile
  and `toolkit.io.clouds.ply`), patched in place at close. Hand-written because no library
  here appends PLY vertices: Open3D and plyfile write a whole array at once.
- LAS/LAZ: laspy's `LasWriter` (lazrs compresses a ``.laz``), point format 6, LAS 1.4; the
  header counts and bounds are laspy's at close. The coordinate offset is the floor of the
  first chunk's minimum (the bounds of the whole cloud are not known yet) at `scale` (1e-4 m):
  ±214 km of int32 steps around it. A point outside that range is an error, never wrapped.

The `schema` ({name: dtype}) is fixed when the files are opened; the LAS layout follows the
rules of `toolkit.io.clouds.las.write` decided on dtypes instead of values: ``t`` → GPS time,
``intensity`` (uint8/16) and ``classification`` (uint8) → standard dimensions, otherwise exact
values as extra bytes ``scalar_<name>`` (read back under their own name by `read_cloud`) with
the standard dimension clipped, so viewers still see them; any other field → extra bytes.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path

import numpy as np

from toolkit.io.atomic import atomic_paths

#: width of the PLY vertex count in the header (the digits of the largest uint64)
PLY_COUNT_DIGITS = 20
APPEND_EXTENSIONS = (".ply", ".las", ".laz")


def _ply_dtype(dt: np.dtype) -> np.dtype:
    """The PLY type a field is stored as (as `ply.write`: bool → uchar, 64-bit ints → int or double)."""
    from toolkit.io.clouds.ply import _NP_TO_PLY

    dt = np.dtype(dt)
    if dt == np.bool_:
        return np.dtype(np.uint8)
    if dt.str[1:] in _NP_TO_PLY:
        return dt.newbyteorder("<")
    if dt.kind in "iu":
        return np.dtype("<i4")  # values are checked per chunk against int32
    return np.dtype("<f8")


class PlyAppender:
    """Binary little-endian PLY vertices appended chunk by chunk; count patched at `close`."""

    def __init__(self, path: str | os.PathLike, schema: Mapping[str, np.dtype]) -> None:
        from toolkit.io.clouds.ply import _NP_TO_PLY

        self.path = Path(path)
        cols = [("x", np.dtype("<f8")), ("y", np.dtype("<f8")), ("z", np.dtype("<f8"))]
        for k, dt in schema.items():
            if " " in k:
                raise ValueError(f"PLY property names cannot contain spaces: {k!r}")
            cols.append((k, _ply_dtype(dt)))
        self.dtype = np.dtype(cols)
        head = ["ply", "format binary_little_endian 1.0", "comment written by mirrorlidar"]
        count_line = "element vertex "
        text = "\n".join(head) + "\n" + count_line
        self._count_at = len(text.encode("ascii"))
        text += "0" * PLY_COUNT_DIGITS + "\n"
        text += "".join(f"property {_NP_TO_PLY[self.dtype[k].str[1:]]} {k}\n" for k, _ in cols) + "end_header\n"
        self._f = open(self.path, "wb")  # noqa: SIM115 (closed in close)
        self._f.write(text.encode("ascii"))
        self.count = 0

    def append(self, xyz: np.ndarray, fields: Mapping[str, np.ndarray]) -> None:
        """Write the rows of one chunk."""
        arr = np.empty(len(xyz), dtype=self.dtype)
        arr["x"], arr["y"], arr["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
        for k in self.dtype.names[3:]:
            v = np.asarray(fields[k])
            if self.dtype[k].kind == "i" and v.dtype.kind in "iu" and len(v) and np.abs(v).max() >= 2**31:
                raise ValueError(f"field {k!r}: values beyond int32 cannot be stored in this PLY")
            arr[k] = v
        arr.tofile(self._f)
        self.count += len(arr)

    def close(self) -> None:
        """Patch the vertex count into the header and close the file."""
        if self._f.closed:
            return
        self._f.seek(self._count_at)
        self._f.write(f"{self.count:0{PLY_COUNT_DIGITS}d}".encode("ascii"))
        self._f.close()

    def abort(self) -> None:
        """Close without finishing (the caller removes the file)."""
        self._f.close()


class LasAppender:
    """LAS/LAZ points appended with laspy's `LasWriter` (see the module docstring for the layout)."""

    def __init__(self, path: str | os.PathLike, schema: Mapping[str, np.dtype], scale: float = 1e-4) -> None:
        import laspy

        self.path, self.scale = Path(path), float(scale)
        self.header = laspy.LasHeader(point_format=6, version="1.4")
        self.header.scales = np.array([self.scale] * 3)
        reserved = set(self.header.point_format.dimension_names) | {"t"}
        self._standard: dict[str, str] = {}  # field -> standard dimension (exact)
        self._clipped: dict[str, tuple[str, int]] = {}  # field -> (standard dimension, its largest value)
        self._extra: dict[str, str] = {}  # field -> extra-bytes name
        for k, dt in schema.items():
            dt = np.dtype(dt)
            if k == "t" and dt.kind in "fiu":
                self._standard[k] = "gps_time"
            elif k == "intensity" and dt in (np.uint8, np.uint16):
                self._standard[k] = "intensity"
            elif k == "classification" and dt == np.uint8:
                self._standard[k] = "classification"
            elif k in reserved:
                self._extra[k] = f"scalar_{k}"
                if k in ("intensity", "classification") and dt.kind in "fiub":
                    self._clipped[k] = (k, 2**16 - 1 if k == "intensity" else 255)
            else:
                self._extra[k] = k
        for k, name in self._extra.items():
            dt = np.dtype(schema[k])
            dt = dt if dt.kind in "fiu" else np.dtype(np.float64)
            if dt == np.float16:
                dt = np.dtype(np.float32)
            self.header.add_extra_dim(laspy.ExtraBytesParams(name=name, type=dt))
        self._writer = None
        self.count = 0

    def append(self, xyz: np.ndarray, fields: Mapping[str, np.ndarray]) -> None:
        """Write the points of one chunk (the first non-empty chunk fixes the coordinate offset)."""
        import laspy

        if len(xyz) == 0:
            return
        if self._writer is None:
            self.header.offsets = np.floor(xyz.min(axis=0))
            self._writer = laspy.open(self.path, mode="w", header=self.header)
        off = self.header.offsets
        steps = np.round((xyz - off) / self.scale)
        if np.abs(steps).max() > 2**31 - 2:
            raise ValueError(f"{self.path.name}: a point lies {np.abs(xyz - off).max():.0f} m from the LAS offset "
                             f"{off.tolist()}, beyond int32 steps of {self.scale} m")
        pts = laspy.ScaleAwarePointRecord.zeros(len(xyz), header=self.header)
        pts.X, pts.Y, pts.Z = steps[:, 0].astype(np.int32), steps[:, 1].astype(np.int32), steps[:, 2].astype(np.int32)
        for k, dim in self._standard.items():
            pts[dim] = np.asarray(fields[k]).astype(pts[dim].dtype)
        for k, name in self._extra.items():
            pts[name] = np.asarray(fields[k])
        for k, (dim, top) in self._clipped.items():
            v = np.nan_to_num(np.round(np.asarray(fields[k], dtype=np.float64)))
            pts[dim] = np.clip(v, 0, top).astype(pts[dim].dtype)
        self._writer.write_points(pts)
        self.count += len(xyz)

    def close(self) -> None:
        """Finish the file (laspy writes the counts and bounds); an empty cloud is a valid empty file."""
        import laspy

        if self._writer is None:  # no point at all: an empty file with this layout
            self.header.offsets = np.zeros(3)
            self._writer = laspy.open(self.path, mode="w", header=self.header)
        self._writer.close()

    def abort(self) -> None:
        """Close without finishing (the caller removes the file)."""
        if self._writer is not None:
            with contextlib.suppress(Exception):
                self._writer.close()


def ply_vertex_count(path: str | os.PathLike) -> int:
    """The vertex count a PLY header declares (the header only is read)."""
    from toolkit.errors import InputError

    with open(path, "rb") as f:
        for _ in range(10_000):
            line = f.readline(1 << 16)
            if not line or line.strip() == b"end_header":
                break
            parts = line.split()
            if parts[:2] == [b"element", b"vertex"] and len(parts) == 3 and parts[2].isdigit():
                return int(parts[2])
    raise InputError(f"{path}: PLY header declares no vertex count")


def open_appender(path: str | os.PathLike, schema: Mapping[str, np.dtype]) -> PlyAppender | LasAppender:
    """The appending writer for `path`'s extension (``.ply``, ``.las``, ``.laz``)."""
    ext = Path(path).suffix.lower()
    if ext == ".ply":
        return PlyAppender(path, schema)
    if ext in (".las", ".laz"):
        return LasAppender(path, schema)
    raise ValueError(f"{path}: no appending writer for {ext!r} (known: {' '.join(APPEND_EXTENSIONS)})")


class CloudSink:
    """Where the chunks go: every open writer (none: the points are only counted)."""

    def __init__(self, writers: Sequence[PlyAppender | LasAppender], schema: Mapping[str, np.dtype]) -> None:
        self.writers, self.schema, self.count, self.chunks = list(writers), dict(schema), 0, 0

    def append(self, xyz: np.ndarray, fields: Mapping[str, np.ndarray]) -> None:
        """Append one chunk: xyz (N,3) float64 and every schema field (N,)."""
        xyz = np.asarray(xyz, dtype=np.float64)
        if xyz.ndim != 2 or xyz.shape[1] != 3:
            raise ValueError(f"xyz must be (N, 3), got {xyz.shape}")
        if set(fields) != set(self.schema):
            raise ValueError(f"fields {sorted(fields)} differ from the schema {sorted(self.schema)}")
        for k, v in fields.items():
            if len(v) != len(xyz):
                raise ValueError(f"field {k!r} has {len(v)} rows, xyz has {len(xyz)}")
        for w in self.writers:
            w.append(xyz, fields)
        self.count += len(xyz)
        self.chunks += 1


@contextlib.contextmanager
def appending_clouds(paths: Sequence[str | os.PathLike], schema: Mapping[str, np.dtype]) -> Iterator[CloudSink]:
    """A `CloudSink` writing every path in `paths` (atomically, see the module docstring)."""
    for k in schema:
        if k in ("x", "y", "z"):
            raise ValueError(f"field name {k!r} clashes with the coordinates")
    with atomic_paths(paths) as tmps:
        writers: list[PlyAppender | LasAppender] = []
        try:
            for tmp in tmps:
                writers.append(open_appender(tmp, schema))
            yield CloudSink(writers, schema)
        except BaseException:
            for w in writers:
                w.abort()
            raise
        for w in writers:
            w.close()


__all__ = ["APPEND_EXTENSIONS", "CloudSink", "LasAppender", "PlyAppender", "appending_clouds", "open_appender",
           "ply_vertex_count"]
