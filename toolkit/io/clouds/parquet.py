"""Parquet point tables (x, y, z and any scalar columns) through pyarrow."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from toolkit.io.clouds.base import Cloud, cloud_from_columns, flatten_fields
from toolkit.io.tables import _ordered, iter_table_chunks, read_table


def read(path: Path) -> Cloud:
    return cloud_from_columns(read_table(path), path)


def iter_chunks(path: Path, chunk_points: int) -> Iterator[Cloud]:
    """Stream a Parquet cloud one slice of row groups at a time."""
    for cols in iter_table_chunks(path, chunk_rows=chunk_points):
        yield cloud_from_columns(cols, path)


def write(path: Path, xyz: np.ndarray, fields: dict[str, np.ndarray]) -> None:
    cols = {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2], **flatten_fields(fields)}
    names = _ordered(list(cols))
    pq.write_table(pa.table({k: cols[k] for k in names}), path, row_group_size=1_000_000, compression="zstd")
