"""LAS/LAZ through laspy (lazrs for LAZ): standard dimensions, extra bytes and the CRS."""

from __future__ import annotations

import logging
import struct
from collections.abc import Iterator
from pathlib import Path

import laspy
import lazrs
import numpy as np

from toolkit.errors import InputError
from toolkit.io.clouds.base import Cloud, check_points, concat_clouds, first_line, flatten_fields

log = logging.getLogger(__name__)


def _crs_string(crs: object) -> str | None:
    if crs is None:
        return None
    epsg = crs.to_epsg()  # type: ignore[attr-defined]
    return f"EPSG:{epsg}" if epsg else crs.to_wkt()  # type: ignore[attr-defined]


def _las_fields(points: object, extra_names: list[str], point_format: object) -> dict[str, np.ndarray]:
    dims = set(point_format.dimension_names) - set(extra_names)  # type: ignore[attr-defined]
    fields: dict[str, np.ndarray] = {"intensity": np.asarray(points["intensity"])}  # type: ignore[index]
    fields["classification"] = np.asarray(points["classification"])  # type: ignore[index]
    if "gps_time" in dims:
        fields["t"] = np.asarray(points["gps_time"], dtype=np.float64)  # type: ignore[index]
    if "red" in dims:
        for c in ("red", "green", "blue"):
            fields[c] = np.asarray(points[c])  # type: ignore[index]
    for k in extra_names:
        # "scalar_<dim>" holds a field whose name is a standard dimension it does not fit (see write)
        name = k[7:] if k.startswith("scalar_") and (k[7:] in dims or k[7:] == "t") else k
        fields[name] = np.asarray(points[k])  # type: ignore[index]
    return fields


_LAS_MIN_RECORD = {0: 20, 1: 28, 2: 26, 3: 34, 4: 57, 5: 63, 6: 30, 7: 36, 8: 38, 9: 59, 10: 67}


def _check_las_header(path: Path) -> bool:
    """Validate the LAS public header block before laspy sees it (garbage can make it hang).

    Returns whether the points are LAZ-compressed. An uncompressed point count is checked
    against the file size; a compressed one cannot be (LASzip's ratio has no useful bound), so
    LAZ files are decoded in bounded chunks and a lying count fails on the first chunk.
    """
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(375)
    if len(head) < 227 or head[:4] != b"LASF":
        raise InputError(f"{path}: not a LAS/LAZ file (no LASF signature or header shorter than 227 bytes)")
    major, minor = head[24], head[25]
    hsize, offset, nvlr = struct.unpack_from("<HII", head, 94)
    fmt, reclen, legacy_n = struct.unpack_from("<BHI", head, 104)
    if major != 1 or minor > 4:
        raise InputError(f"{path}: unsupported LAS version {major}.{minor} (offset 24)")
    if not 227 <= hsize <= min(size, 375 + 1024):
        raise InputError(f"{path}: bad LAS header size {hsize} (offset 94)")
    if not hsize <= offset <= size:
        raise InputError(f"{path}: LAS point data offset {offset} outside the {size}-byte file (offset 96)")
    if nvlr * 54 > offset - hsize:
        raise InputError(f"{path}: {nvlr} VLRs do not fit before the point data (offset 100)")
    pid = fmt & 0x3F
    if pid not in _LAS_MIN_RECORD or reclen < _LAS_MIN_RECORD[pid]:
        raise InputError(f"{path}: bad LAS point format {pid} / record length {reclen} (offset 104)")
    compressed = bool(fmt & 0xC0)
    n = legacy_n
    if minor >= 4 and len(head) >= 255:
        n = struct.unpack_from("<Q", head, 247)[0] or legacy_n
    check_points(path, n, "LAS point count (offset 107 / 247)")
    if not compressed and offset + n * reclen > size:
        raise InputError(
            f"{path}: truncated LAS: {n} points of {reclen} bytes need {offset + n * reclen} bytes, file has {size}"
        )
    return compressed


_LAZ_CHUNK_POINTS = 1_000_000
_LAS_ERRORS: tuple[type[BaseException], ...] = (
    laspy.errors.LaspyException, lazrs.LazrsError, ValueError, OSError, EOFError
)  # fmt: skip


def read(path: Path) -> Cloud:
    """Read a LAS/LAZ file whole (LAZ through the chunk iterator, so memory follows the data)."""
    if _check_las_header(path):
        return concat_clouds(list(iter_chunks(path, _LAZ_CHUNK_POINTS)))
    try:
        las = laspy.read(path)
    except _LAS_ERRORS as exc:
        raise InputError(f"{path}: not a readable LAS/LAZ file ({first_line(exc)})") from exc
    try:
        crs = _crs_string(las.header.parse_crs())
    except Exception as exc:  # a malformed CRS VLR should not hide the points
        log.warning("%s: CRS record unreadable (%s); CRS ignored", path, exc)
        crs = None
    xyz = np.column_stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)]).astype(np.float64)
    extra = list(las.point_format.extra_dimension_names)
    return Cloud(xyz, _las_fields(las, extra, las.point_format), crs)


def iter_chunks(path: Path, chunk: int) -> Iterator[Cloud]:
    """Stream a LAS/LAZ file with laspy's chunk iterator (its callers have checked it exists)."""
    _check_las_header(path)
    try:
        reader = laspy.open(path)
    except _LAS_ERRORS as exc:
        raise InputError(f"{path}: not a readable LAS/LAZ file ({first_line(exc)})") from exc
    with reader:
        try:
            crs = _crs_string(reader.header.parse_crs())
        except Exception:
            crs = None
        extra = list(reader.header.point_format.extra_dimension_names)
        scale, offs = reader.header.scales, reader.header.offsets
        try:
            for pts in reader.chunk_iterator(chunk):
                xyz = np.column_stack([np.asarray(pts.X) * scale[0] + offs[0], np.asarray(pts.Y) * scale[1] + offs[1],
                                       np.asarray(pts.Z) * scale[2] + offs[2]])  # fmt: skip
                yield Cloud(xyz, _las_fields(pts, extra, reader.header.point_format), crs)
        except _LAS_ERRORS as exc:
            raise InputError(f"{path}: corrupt LAS/LAZ point data ({first_line(exc)})") from exc


def write(
    path: Path, xyz: np.ndarray, fields: dict[str, np.ndarray], crs: str | None, scale: float
) -> None:
    fields = flatten_fields(fields)
    has_rgb = all(c in fields for c in ("red", "green", "blue"))
    header = laspy.LasHeader(point_format=7 if has_rgb else 6, version="1.4")
    n = len(xyz)
    lo = np.floor(xyz.min(axis=0)) if n else np.zeros(3)
    hi = xyz.max(axis=0) if n else np.zeros(3)
    span = float(np.max(hi - lo)) if n else 0.0
    while span / scale > 2**31 - 2:
        scale *= 10.0
    header.offsets = lo
    header.scales = np.array([scale] * 3)
    standard: dict[str, np.ndarray] = {}
    extra: dict[str, np.ndarray] = {}
    reserved = set(header.point_format.dimension_names) | {"t"}
    for k, v in fields.items():
        if k == "intensity" and _fits_uint(v, 16):
            standard["intensity"] = v.astype(np.uint16)
        elif k == "classification" and _fits_uint(v, 8):
            standard["classification"] = v.astype(np.uint8)
        elif k == "t" and v.dtype.kind in "fiu":
            standard["gps_time"] = v.astype(np.float64)
        elif k in ("red", "green", "blue") and has_rgb and _fits_uint(v, 16):
            standard[k] = v.astype(np.uint16)
        elif k in reserved:  # a standard name whose values do not fit it: exact values as extra bytes
            extra[f"scalar_{k}"] = v
            if k in ("intensity", "classification") and v.dtype.kind in "fiub":  # viewers still see them
                top = 2**16 - 1 if k == "intensity" else 255
                standard[k] = np.clip(np.nan_to_num(np.round(v.astype(np.float64))), 0, top).astype(
                    np.uint16 if k == "intensity" else np.uint8
                )
        else:
            extra[k] = v
    for k, v in extra.items():
        dt = v.dtype if v.dtype.kind in "fiu" else np.dtype(np.float64)
        if dt == np.float16:
            dt = np.dtype(np.float32)
        header.add_extra_dim(laspy.ExtraBytesParams(name=k, type=dt))
    if crs:
        import pyproj

        try:
            header.add_crs(pyproj.CRS.from_user_input(crs))
        except pyproj.exceptions.CRSError as exc:
            raise InputError(f"unknown CRS {crs!r}: {exc}") from exc
    las = laspy.LasData(header)
    las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    for k, v in standard.items():
        las[k] = v
    for k, v in extra.items():
        las[k] = v
    las.write(str(path))


def _fits_uint(v: np.ndarray, bits: int) -> bool:
    if v.dtype.kind not in "fiu" or len(v) == 0:
        return v.dtype.kind in "fiu"
    return bool(np.all(v == np.round(v)) and v.min() >= 0 and v.max() < 2**bits)
