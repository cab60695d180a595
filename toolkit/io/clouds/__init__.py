"""Point-cloud files: PCD, PLY, LAS/LAZ, E57, XYZ/TXT/CSV text and Parquet.

`read_cloud(path)` returns a `Cloud` (float64 xyz, per-point scalar fields, optional CRS);
`write_cloud(path, xyz, fields)` writes atomically, the format chosen by the extension.
Scalar fields (intensity, distance, submap_id, t, ...) survive every format that can hold
them: PCD fields, PLY vertex properties (shown as scalar fields by CloudCompare), LAS standard
dimensions or extra bytes, text and Parquet columns. E57 holds only intensity and colour.

One module per format (`pcd`, `ply`, `las`, `e57`, `text`, `parquet`; `lzf_codec` wraps
liblzf for PCD's compression), each imported on first use. Libraries do the formats they cover
(laspy/lazrs, pye57, pyarrow, pandas, liblzf); the PCD and PLY headers are parsed here (see
`pcd` for why), so real files with inconsistent headers (``WIDTH 0 HEIGHT 0`` with ``POINTS
240887``) read, and a truncated, malformed or lying file is an InputError naming its byte
offset or line. Every allocation a header sizes is checked against the file first. Points with non-finite coordinates (PCL's "invalid" points) are dropped with a
`PartialInputWarning` that counts them, unless ``nonfinite="keep"`` or ``"error"``.
"""

from __future__ import annotations

import importlib
import os
import warnings
from collections.abc import Iterator, Mapping
from pathlib import Path
from types import ModuleType

import numpy as np

from toolkit.errors import InputError, PartialInputWarning
from toolkit.io.atomic import atomic_path
from toolkit.io.clouds.base import Cloud
from toolkit.io.clouds.lzf_codec import lzf_compress, lzf_decompress

CLOUD_EXTENSIONS = (".pcd", ".ply", ".las", ".laz", ".e57", ".xyz", ".txt", ".csv", ".parquet")
_FORMAT_MODULES = {".pcd": "pcd", ".ply": "ply", ".las": "las", ".laz": "las", ".e57": "e57", ".parquet": "parquet",
                   ".xyz": "text", ".txt": "text", ".csv": "text"}  # fmt: skip


def _format(ext: str) -> ModuleType:
    """The module of one format, imported on first use: laspy, pye57, pandas and pyarrow are
    heavy (~1 s together), and a script that reads PCD files should not pay for the others."""
    return importlib.import_module(f"toolkit.io.clouds.{_FORMAT_MODULES[ext]}")


def read_cloud(path: str | os.PathLike, *, nonfinite: str = "drop") -> Cloud:
    """Read a point cloud; format from the extension (see `CLOUD_EXTENSIONS`).

    `nonfinite`: what to do with points whose x, y or z is NaN/inf — ``"drop"`` (warn with the
    count), ``"error"`` (InputError naming the first point) or ``"keep"``.
    """
    p = Path(path)
    ext = p.suffix.lower()
    if ext not in CLOUD_EXTENSIONS:
        raise InputError(
            f"{p}: unknown point-cloud extension {p.suffix!r} (known: {' '.join(CLOUD_EXTENSIONS)})"
        )
    if not p.is_file():
        raise InputError(f"{p}: file not found")
    if p.stat().st_size == 0:
        raise InputError(f"{p}: empty file (0 bytes)")
    cloud = _format(ext).read(p)
    return _handle_nonfinite(cloud, p, nonfinite)


def write_cloud(
    path: str | os.PathLike,
    xyz: np.ndarray,
    fields: Mapping[str, np.ndarray] | None = None,
    *,
    crs: str | None = None,
    pcd_data: str = "binary",
    pcd_xyz_dtype: str = "float32",
    las_scale: float = 1e-4,
) -> None:
    """Write a point cloud atomically; format from the extension.

    `fields`: per-point arrays (N,) (or (N, k) for PCD/PLY/text/Parquet columns ``name_i``).
    `crs`: EPSG code string or WKT, stored in LAS/LAZ headers. `pcd_data`: ``ascii``,
    ``binary`` or ``binary_compressed``. `pcd_xyz_dtype`: ``float32`` (PCL's convention, read
    by PCL, Open3D and CloudCompare; ~4 µm steps at 100 m) or ``float64`` (lossless, but
    Open3D's reader cannot load it). `las_scale`: LAS coordinate resolution in metres
    (coarsened automatically if the extent does not fit int32).
    """
    p = Path(path)
    ext = p.suffix.lower()
    if ext not in CLOUD_EXTENSIONS:
        raise InputError(
            f"{p}: unknown point-cloud extension {p.suffix!r} (known: {' '.join(CLOUD_EXTENSIONS)})"
        )
    xyz = np.asarray(xyz, dtype=np.float64)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise ValueError(f"xyz must be (N, 3), got {xyz.shape}")
    flds = {str(k): np.asarray(v) for k, v in (fields or {}).items()}
    for k, v in flds.items():
        if len(v) != len(xyz):
            raise ValueError(f"field {k!r} has {len(v)} rows, xyz has {len(xyz)}")
        if k in ("x", "y", "z"):
            raise ValueError(f"field name {k!r} clashes with the coordinates")
    with atomic_path(p) as tmp:
        options = {".pcd": {"data": pcd_data, "xyz_dtype": np.dtype(pcd_xyz_dtype)}, ".las": {"crs": crs, "scale": las_scale},
                   ".laz": {"crs": crs, "scale": las_scale}, ".e57": {"final": p}, ".xyz": {"ext": ext}, ".txt": {"ext": ext}, ".csv": {"ext": ext}}.get(ext, {})  # fmt: skip
        _format(ext).write(tmp, xyz, flds, **options)


def write_cloud_obj(path: str | os.PathLike, cloud: Cloud, **kwargs: object) -> None:
    """`write_cloud` for a `Cloud` (keeps its CRS unless `crs=` is given)."""
    kwargs.setdefault("crs", cloud.crs)
    write_cloud(path, cloud.xyz, cloud.fields, **kwargs)  # type: ignore[arg-type]


def iter_cloud_chunks(path: str | os.PathLike, chunk_points: int = 1_000_000) -> Iterator[Cloud]:
    """Stream a cloud in pieces of at most `chunk_points` points.

    LAS/LAZ, Parquet, text and binary PCD files stream from disk (PCD through a memory map);
    other PCD, PLY and E57 files are read whole and sliced. Non-finite points are kept.
    """
    if chunk_points < 1:
        raise ValueError("chunk_points must be >= 1")
    p = Path(path)
    ext = p.suffix.lower()
    module = _format(ext) if ext in _FORMAT_MODULES else None
    if module is not None and hasattr(module, "iter_chunks"):
        if not p.is_file():
            raise InputError(f"{p}: file not found")
        yield from module.iter_chunks(p, chunk_points)
    else:
        cloud = read_cloud(p, nonfinite="keep")
        for i in range(0, len(cloud), chunk_points):
            yield cloud.subset(slice(i, i + chunk_points))


def _handle_nonfinite(cloud: Cloud, path: Path, mode: str) -> Cloud:
    if mode not in ("drop", "error", "keep"):
        raise ValueError("nonfinite must be 'drop', 'error' or 'keep'")
    if mode == "keep" or len(cloud) == 0:
        return cloud
    finite = np.isfinite(cloud.xyz)
    if finite.all():  # one flat pass; the per-point all(axis=1) is ~5x slower, needed only with a bad point
        return cloud
    ok = finite.all(axis=1)
    first = int(np.flatnonzero(~ok)[0])
    nbad = int((~ok).sum())
    if mode == "error":
        raise InputError(f"{path}: point {first} has non-finite coordinates ({nbad} such points)")
    msg = f"{path}: dropped {nbad} of {len(cloud)} points with non-finite coordinates (first: point {first})"
    warnings.warn(msg, PartialInputWarning, stacklevel=3)
    return cloud.subset(ok)


__all__ = [
    "CLOUD_EXTENSIONS",
    "Cloud",
    "iter_cloud_chunks",
    "lzf_compress",
    "lzf_decompress",
    "read_cloud",
    "write_cloud",
    "write_cloud_obj",
]
