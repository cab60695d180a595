"""Parquet point tables (DESIGN.md §4): one row per point, written in row groups.

Standard columns come first in this order when present: ``t x y z intensity angle``
(float64 seconds, metres, reflectivity, radians), then stage-specific columns in the order
they were given. Writing is streamed (`PointTableWriter`) and atomic: rows go to a temporary
file beside the target, renamed onto it only when the writer closes without error.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from types import TracebackType

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from toolkit.errors import InputError
from toolkit.io.atomic import atomic_path

#: The standard point-table columns, in file order.
STANDARD_COLUMNS = ("t", "x", "y", "z", "intensity", "angle")
#: Default number of rows per Parquet row group.
ROW_GROUP_ROWS = 1_000_000
#: Codecs of `PointTableWriter`: "fast" is a per-column choice (below); the others apply to all columns.
CODECS = ("fast", "lz4", "zstd", "snappy", "none")


def codec_options(compression: str, schema: pa.Schema) -> dict[str, object]:
    """pyarrow ParquetWriter options for a codec name (see `CODECS`).

    "fast" spends encoding time only where it is cheap: coordinates and angles are stored plain
    (Livox coordinates lie on a 1 mm grid, so dictionary + lz4 shrinks them ~3.5×, but that
    doubles the write time, which bounds sync's throughput); the time column, smooth in row
    order, gets byte-stream-split + lz4 (~9:1); intensity and narrow integer columns (flags,
    mostly one value) plain + lz4 (a dictionary took 2.4× as long; either way the column is
    well under 1 % of the file).
    About 33 bytes a point; "lz4" (dictionary + lz4 on every column) is ~30 % smaller. Any
    Parquet reader opens either.
    """
    if compression not in CODECS:
        raise ValueError(f"unknown Parquet codec {compression!r} (choose from {', '.join(CODECS)})")
    if compression != "fast":  # pyarrow's own layout, so these files keep their bytes
        return {"compression": compression}
    base: dict[str, object] = {"data_page_size": 4 << 20, "write_batch_size": 65536}  # fewer, larger pages
    codec: dict[str, str] = {}
    encoding: dict[str, str] = {}
    for f in schema:
        if f.name == "t" and pa.types.is_floating(f.type):
            codec[f.name], encoding[f.name] = "lz4", "BYTE_STREAM_SPLIT"
        elif f.name == "intensity" or (pa.types.is_integer(f.type) and f.type.bit_width <= 16):
            codec[f.name] = "lz4"
        else:
            codec[f.name] = "none"
    return {**base, "compression": codec, "use_dictionary": False, "column_encoding": encoding or None}


def _ordered(names: Sequence[str]) -> list[str]:
    std = [c for c in STANDARD_COLUMNS if c in names]
    return std + [c for c in names if c not in STANDARD_COLUMNS]


def _to_arrow(a: np.ndarray) -> pa.Array:
    a = np.asarray(a)
    if a.ndim != 1:
        raise ValueError(f"point-table columns must be 1-D, got shape {a.shape}")
    return pa.array(a)


class PointTableWriter:
    """Streaming, atomic Parquet writer for point tables.

    >>> with PointTableWriter("points.parquet") as w:   # doctest: +SKIP
    ...     for chunk in chunks:
    ...         w.write(chunk)            # dict of 1-D arrays, same columns every time

    The schema is fixed by the first chunk (or by `schema=`); later chunks are cast to it.
    `metadata` (str → str) is stored in the file's key-value metadata; `inputs` (role → path)
    adds their SHA-256 (`input_fingerprints`) so `stale_inputs` can detect outdated results. The
    inputs are hashed in a background thread while rows are written (hashlib releases the GIL)
    and the digests go into the file footer at close, so no row group waits for them.
    `compression` is one of `CODECS` (see `codec_options`); `writer_options` are passed on to
    `pyarrow.parquet.ParquetWriter` and override the codec's choices.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        schema: pa.Schema | None = None,
        row_group_rows: int = ROW_GROUP_ROWS,
        metadata: Mapping[str, str] | None = None,
        compression: str = "zstd",  # or any of CODECS
        writer_options: Mapping[str, object] | None = None,
        inputs: Mapping[str, str | os.PathLike] | None = None,
    ) -> None:
        self.path = Path(path)
        self.row_group_rows = int(row_group_rows)
        self.metadata = {str(k): str(v) for k, v in (metadata or {}).items()}
        self._fingerprints = _Background(input_fingerprints, dict(inputs)) if inputs else None
        self.compression = compression
        self.writer_options = dict(writer_options or {})  # extra pyarrow.parquet.ParquetWriter options
        self.rows_written = 0
        self._schema = schema
        self._writer: pq.ParquetWriter | None = None
        self._ctx: contextlib.AbstractContextManager[Path] | None = None
        self._tmp: Path | None = None
        self._buf: list[pa.Table] = []
        self._buf_rows = 0

    def __enter__(self) -> PointTableWriter:
        self._ctx = atomic_path(self.path)
        self._tmp = self._ctx.__enter__()
        return self

    def write(self, columns: Mapping[str, np.ndarray]) -> None:
        """Append rows: a dict of equally long 1-D arrays."""
        if self._tmp is None:
            raise RuntimeError("PointTableWriter.write() outside its `with` block")
        if self._schema is None:
            names = _ordered(list(columns))
            table = pa.table({n: _to_arrow(columns[n]) for n in names})
            schema = table.schema
            if self.metadata:
                schema = schema.with_metadata(self.metadata)
            self._schema = schema
        else:
            missing = [n for n in self._schema.names if n not in columns]
            extra = [n for n in columns if n not in self._schema.names]
            if missing or extra:
                raise ValueError(
                    f"chunk columns differ from the table schema: missing {missing}, extra {extra}"
                )
            table = pa.table({n: _to_arrow(columns[n]) for n in self._schema.names})
            if self.metadata and not self._schema.metadata:
                self._schema = self._schema.with_metadata(self.metadata)
        table = table.cast(self._schema)
        self._buf.append(table)
        self._buf_rows += table.num_rows
        while self._buf_rows >= self.row_group_rows:
            self._flush(self.row_group_rows)

    def _open_writer(self, schema: pa.Schema) -> pq.ParquetWriter:
        opts = {**codec_options(self.compression, schema), **self.writer_options}
        return pq.ParquetWriter(self._tmp, schema, **opts)

    def _flush(self, rows: int | None = None) -> None:
        if not self._buf:
            return
        table = pa.concat_tables(self._buf)
        rows = table.num_rows if rows is None else rows
        head, rest = table.slice(0, rows), table.slice(rows)
        if self._writer is None:
            self._writer = self._open_writer(self._schema)
        self._writer.write_table(head, row_group_size=max(rows, 1))
        self.rows_written += head.num_rows
        self._buf = [rest] if rest.num_rows else []
        self._buf_rows = rest.num_rows

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        assert self._ctx is not None
        try:
            if exc_type is None:
                self._flush()
                if self._writer is None:  # no rows at all: still a valid, empty table
                    schema = self._schema if self._schema is not None else pa.schema([])
                    if self.metadata and not schema.metadata:
                        schema = schema.with_metadata(self.metadata)
                    self._writer = self._open_writer(schema)
            if self._writer is not None:
                if exc_type is None and self._fingerprints is not None:
                    self._writer.add_key_value_metadata(self._fingerprints.result())
                self._writer.close()
        except BaseException as err:
            self._ctx.__exit__(type(err), err, err.__traceback__)
            raise
        self._ctx.__exit__(exc_type, exc, tb)


class _Background:
    """`fn(*args)` in a daemon thread; `result()` waits for it and re-raises its error here."""

    def __init__(self, fn, *args) -> None:
        self._value: object = None
        self._error: BaseException | None = None

        def run() -> None:
            try:
                self._value = fn(*args)
            except BaseException as exc:
                self._error = exc

        self._thread = threading.Thread(target=run, name="input-hash", daemon=True)
        self._thread.start()

    def result(self):
        self._thread.join()
        if self._error is not None:
            raise self._error
        return self._value


def write_table(
    path: str | os.PathLike,
    columns: Mapping[str, np.ndarray],
    *,
    row_group_rows: int = ROW_GROUP_ROWS,
    metadata: Mapping[str, str] | None = None,
) -> None:
    """Write one dict of columns as a point table (atomic)."""
    with PointTableWriter(path, row_group_rows=row_group_rows, metadata=metadata) as w:
        w.write(columns)


def _open(path: str | os.PathLike, pre_buffer: bool = True) -> pq.ParquetFile:
    p = Path(path)
    try:
        return pq.ParquetFile(p, pre_buffer=pre_buffer)
    except FileNotFoundError as exc:
        raise InputError(f"{p}: file not found") from exc
    except (pa.ArrowInvalid, pa.ArrowIOError, OSError) as exc:
        raise InputError(f"{p}: not a readable Parquet table ({exc})") from exc


def _check_columns(pf: pq.ParquetFile, path: str | os.PathLike, columns: Sequence[str] | None) -> None:
    if columns is None:
        return
    missing = [c for c in columns if c not in pf.schema_arrow.names]
    if missing:
        raise InputError(
            f"{path}: point table has no column(s) {', '.join(missing)} (has {pf.schema_arrow.names})"
        )


def _numpy(batch: pa.RecordBatch | pa.Table) -> dict[str, np.ndarray]:
    return {n: batch.column(i).to_numpy(zero_copy_only=False) for i, n in enumerate(batch.schema.names)}


def iter_table_chunks(
    path: str | os.PathLike, *, columns: Sequence[str] | None = None, chunk_rows: int | None = None
) -> Iterator[dict[str, np.ndarray]]:
    """Stream a point table as dicts of numpy columns: one per row group, or `chunk_rows` rows."""
    # pre_buffer off: with it, iter_batches keeps every row group it has read buffered (issue 16:
    # 0.75 GB of Arrow memory after streaming a 150 s rig table in 1e6-row batches, 0.3 GB without)
    pf = _open(path, pre_buffer=False)
    _check_columns(pf, path, columns)
    try:
        if chunk_rows is None:
            for i in range(pf.num_row_groups):
                yield _numpy(pf.read_row_group(i, columns=list(columns) if columns else None))
        else:
            for batch in pf.iter_batches(
                batch_size=int(chunk_rows), columns=list(columns) if columns else None
            ):
                yield _numpy(batch)
    except (pa.ArrowInvalid, OSError) as exc:
        raise InputError(f"{path}: corrupt Parquet data ({exc})") from exc


def read_table(path: str | os.PathLike, *, columns: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """Read a whole point table into a dict of numpy columns."""
    pf = _open(path)
    _check_columns(pf, path, columns)
    try:
        table = pf.read(columns=list(columns) if columns else None)
    except (pa.ArrowInvalid, OSError) as exc:
        raise InputError(f"{path}: corrupt Parquet data ({exc})") from exc
    return _numpy(table)


def table_num_rows(path: str | os.PathLike) -> int:
    """Row count from the Parquet footer (no data read)."""
    return int(_open(path).metadata.num_rows)


def read_table_metadata(path: str | os.PathLike) -> dict[str, str]:
    """The key-value metadata stored by `PointTableWriter` (`metadata=` and the `inputs=` digests:
    the file footer's entries, pandas/arrow keys removed)."""
    md = _open(path).metadata.metadata or {}
    out = {k.decode(): v.decode() for k, v in md.items()}
    return {k: v for k, v in out.items() if k not in ("pandas", "ARROW:schema")}


def file_sha256(path: str | os.PathLike, block: int = 1 << 22) -> str:
    """Hex SHA-256 of a file (streamed), for recording an output's inputs."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(block):
            h.update(chunk)
    return h.hexdigest()


def input_fingerprints(paths: Mapping[str, str | os.PathLike]) -> dict[str, str]:
    """Metadata entries ``input.<role>`` = ``<sha256> <path>`` for `PointTableWriter(metadata=...)`.

    A later run compares them with `file_sha256` of the current inputs to detect stale results.
    """
    return {f"input.{role}": f"{file_sha256(p)} {p}" for role, p in paths.items()}


def stale_inputs(path: str | os.PathLike) -> list[str]:
    """Roles of the recorded inputs of a table that changed or vanished since it was written."""
    stale = []
    for key, value in read_table_metadata(path).items():
        if not key.startswith("input."):
            continue
        digest, _, src = value.partition(" ")
        if not Path(src).is_file() or file_sha256(src) != digest:
            stale.append(key[len("input.") :])
    return stale


__all__ = [
    "CODECS",
    "ROW_GROUP_ROWS",
    "STANDARD_COLUMNS",
    "PointTableWriter",
    "codec_options",
    "file_sha256",
    "input_fingerprints",
    "iter_table_chunks",
    "read_table",
    "read_table_metadata",
    "stale_inputs",
    "table_num_rows",
    "write_table",
]
