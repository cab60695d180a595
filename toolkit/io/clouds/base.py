"""The `Cloud` container and the helpers every format module shares (columns, limits, messages)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from toolkit.errors import InputError

# Per-format sanity limit on a header's point count: PCL's PCD POINTS/WIDTH are 32-bit, PLY
# readers use 32-bit counts, and a single LAS file of more points is not read whole anyway.
MAX_POINTS = 2**32 - 1
# At least this many bytes per value of ASCII data (a digit; separators come on top): a claim
# beyond it is a lie, not a truncation (which the parser reports with its line).
MIN_ASCII_BYTES_PER_VALUE = 1


def check_claim(path: Path, what: str, claimed: int, available: int, offset: int) -> None:
    """Refuse a header claim before allocating for it (issue 18: lying headers).

    `claimed` is the number of bytes the header says follow at `offset` (or the most the data
    can hold, for compressed and text data); `available` what the file can back it with.
    """
    if claimed > available:
        raise InputError(
            f"{path}: {what} needs {claimed} bytes after offset {offset}, the file has {available}"
        )


def check_points(path: Path, n: int, key: str) -> None:
    """A header's point count must be a non-negative integer below `MAX_POINTS`."""
    if n < 0:
        raise InputError(f"{path}: {key} is negative ({n})")
    if n > MAX_POINTS:
        raise InputError(f"{path}: {key} = {n} exceeds the limit of {MAX_POINTS} points per file")


@dataclasses.dataclass
class Cloud:
    """A point cloud: `xyz` (N, 3) float64 metres, `fields` name → (N,) or (N, k) arrays.

    `crs` is an ``"EPSG:n"`` string or WKT when the file declares one (LAS/LAZ), else None.
    """

    xyz: np.ndarray
    fields: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    crs: str | None = None

    def __post_init__(self) -> None:
        self.xyz = np.ascontiguousarray(self.xyz, dtype=np.float64).reshape(-1, 3)
        for k, v in self.fields.items():
            if len(v) != len(self.xyz):
                raise ValueError(f"field {k!r} has {len(v)} rows, cloud has {len(self.xyz)} points")

    def __len__(self) -> int:
        return len(self.xyz)

    def subset(self, mask_or_index: np.ndarray) -> Cloud:
        """Points selected by a boolean mask or an index array, fields included."""
        return Cloud(self.xyz[mask_or_index], {k: v[mask_or_index] for k, v in self.fields.items()}, self.crs)


def cloud_from_columns(cols: Mapping[str, np.ndarray], path: Path, crs: str | None = None) -> Cloud:
    lower = {k.lower(): k for k in cols}
    try:
        keys = [lower[c] for c in ("x", "y", "z")]
    except KeyError:
        raise InputError(f"{path}: no x, y, z columns (has {', '.join(cols)})") from None
    xyz = (
        np.column_stack([np.asarray(cols[k], dtype=np.float64) for k in keys])
        if len(cols[keys[0]])
        else np.empty((0, 3))
    )
    fields = {k: np.asarray(v) for k, v in cols.items() if k not in keys}
    return Cloud(xyz, fields, crs)


def flatten_fields(fields: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """(N, k) fields → k columns ``name_0 .. name_{k-1}`` (for formats with scalar columns)."""
    out: dict[str, np.ndarray] = {}
    for k, v in fields.items():
        if v.ndim == 1:
            out[k] = v
        else:
            v2 = v.reshape(len(v), -1)
            for j in range(v2.shape[1]):
                out[f"{k}_{j}"] = v2[:, j]
    return out


def first_line(exc: BaseException) -> str:
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return lines[0] if lines else type(exc).__name__


def is_float(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def concat_clouds(parts: list[Cloud]) -> Cloud:
    """One cloud from the pieces of a chunked read (fields of the first piece, CRS of the first)."""
    if not parts:
        return Cloud(np.empty((0, 3)))
    if len(parts) == 1:
        return parts[0]
    return Cloud(
        np.concatenate([p.xyz for p in parts]),
        {k: np.concatenate([p.fields[k] for p in parts]) for k in parts[0].fields},
        parts[0].crs,
    )
