"""The one log projection (eq. 4–12): raw Livox chunks + mirror angles -> projected chunks.

Used by the ``project`` stage, the map stage's lidar stream, the calibration residuals and
``reproduce``. Rows whose raw point is (0, 0, 0) are the Livox's "no return" marker; they are
kept (one output row per input row, DESIGN.md §4 ``project``) unless a filter asks otherwise
(``drop_no_return`` or a raw-range floor), so every caller states its choice.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from toolkit.errors import InputError
from toolkit.io.calibration_file import MirrorCalibration

#: Rows per chunk when a log or table is streamed.
CHUNK_ROWS = 1_000_000
#: Columns a point table needs to be projected.
RAW_COLUMNS = ("x", "y", "z", "angle")


def iter_raw_chunks(path: str | os.PathLike, chunk_rows: int = CHUNK_ROWS,
                    columns: list[str] | None = None) -> tuple[Iterator[dict[str, np.ndarray]], int | None]:
    """Chunks of raw columns ``x y z angle`` (+ others) of a CSV log or a point table, and the
    row count when the file states it (Parquet footer)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: file not found")
    ext = p.suffix.lower()
    if ext == ".csv":
        from toolkit.io.csvlog import iter_log_chunks

        return iter_log_chunks(p, chunk_rows=chunk_rows), None
    if ext == ".parquet":
        from toolkit.io.tables import iter_table_chunks, table_num_rows

        n = table_num_rows(p)
        return (_require_columns(c, p) for c in iter_table_chunks(p, columns=columns, chunk_rows=chunk_rows)), n
    raise InputError(f"{p}: a log must be a reference CSV log (.csv) or a point table (.parquet)")


def _require_columns(chunk: dict[str, np.ndarray], path: Path) -> dict[str, np.ndarray]:
    missing = [c for c in RAW_COLUMNS if c not in chunk]
    if missing:
        raise InputError(f"{path}: point table has no column(s) {', '.join(missing)}")
    return chunk


def project_chunk(chunk: dict[str, np.ndarray], calib: MirrorCalibration, pose: np.ndarray | None = None,
                  min_range_m: float | None = None, drop_no_return: bool = False) -> dict[str, np.ndarray]:
    """Projected ``x y z`` replacing the raw ones, other columns kept, optional raw-range filters.

    `pose` (4×4, world <- Livox) is applied when given. `min_range_m` drops rows whose raw Livox
    range is below it; `drop_no_return` drops rows whose raw point is exactly (0, 0, 0).
    """
    raw = np.column_stack([chunk["x"], chunk["y"], chunk["z"]]).astype(np.float64, copy=False)
    P = calib.project(raw, np.asarray(chunk["angle"], dtype=np.float64), pose)
    out = {k: np.asarray(v) for k, v in chunk.items() if k not in ("x", "y", "z")}
    out["x"], out["y"], out["z"] = P[:, 0], P[:, 1], P[:, 2]
    keep = None
    if min_range_m is not None:
        keep = np.linalg.norm(raw, axis=1) >= min_range_m
    if drop_no_return:
        ret = np.any(raw != 0.0, axis=1)
        keep = ret if keep is None else keep & ret
    if keep is not None:
        out = {k: v[keep] for k, v in out.items()}
    return out


def iter_projected(path: str | os.PathLike, calib: MirrorCalibration, pose: np.ndarray | None = None,
                   min_range_m: float | None = None, drop_no_return: bool = False,
                   chunk_rows: int = CHUNK_ROWS) -> Iterator[dict[str, np.ndarray]]:
    """`project_chunk` over every chunk of a log or table (streamed)."""
    chunks, _ = iter_raw_chunks(path, chunk_rows)
    for ch in chunks:
        yield project_chunk(ch, calib, pose, min_range_m, drop_no_return)


def project_log(path: str | os.PathLike, calib: MirrorCalibration, pose: np.ndarray | None = None,
                min_range_m: float | None = None, drop_no_return: bool = False) -> np.ndarray:
    """The projected points (N, 3) of a whole log (for small logs: calibration stations)."""
    parts = [np.column_stack([c["x"], c["y"], c["z"]])
             for c in iter_projected(path, calib, pose, min_range_m, drop_no_return)]
    return np.concatenate(parts) if parts else np.empty((0, 3))
