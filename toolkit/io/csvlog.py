"""The reference CSV log of the authors' calibration code (DESIGN.md §4).

One header line ``x,y,z,angle_rad,intensity,timestamp``, then one raw Livox point per line:
x y z in metres (Livox frame), the mirror's encoder angle in radians, reflectivity and time in
seconds. Logs can hold tens of millions of rows, so they are read in chunks (pyarrow's streaming
CSV reader) and written in chunks; a malformed row is reported with the file and line number.

Columns are returned under the library's names: ``x y z angle intensity t`` (float64).
"""

from __future__ import annotations

import itertools
import logging
import math
import os
import re
import warnings
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

from toolkit.errors import InputError, PartialInputWarning
from toolkit.io.atomic import atomic_path

log = logging.getLogger(__name__)

#: Header names in the file, in the reference order.
LOG_HEADER = ("x", "y", "z", "angle_rad", "intensity", "timestamp")
#: Library column names, same order as LOG_HEADER.
LOG_COLUMNS = ("x", "y", "z", "angle", "intensity", "t")
_FILE_TO_LIB = dict(zip(LOG_HEADER, LOG_COLUMNS, strict=True))
_LIB_TO_FILE = dict(zip(LOG_COLUMNS, LOG_HEADER, strict=True))
#: Decimals written per library column (metres: 1 µm, angle: 1 nrad, time: 1 ns).
LOG_DECIMALS = {"x": 6, "y": 6, "z": 6, "angle": 9, "intensity": 6, "t": 9}


_NUMBER = re.compile(r"[+-]?(\d+\.?\d*(e[+-]?\d+)?|\.\d+(e[+-]?\d+)?|nan|inf|infinity)\Z", re.IGNORECASE)


class _BadRow(Exception):
    """Raised by the streaming loop when a row cannot be used."""


def iter_log_chunks(
    path: str | os.PathLike, chunk_rows: int = 1_000_000, *, on_bad_rows: str = "error"
) -> Iterator[dict[str, np.ndarray]]:
    """Stream a reference CSV log as dicts of float64 columns ``x y z angle intensity t``.

    Every chunk but the last has exactly `chunk_rows` rows. Extra columns in the file are
    kept under their header names. A row with the wrong number of fields, a non-numeric or a
    non-finite value raises `InputError` naming the file and line (``on_bad_rows="error"``);
    with ``on_bad_rows="skip"`` such rows are dropped and one `PartialInputWarning` at the end
    counts them.
    """
    if chunk_rows < 1:
        raise ValueError("chunk_rows must be >= 1")
    if on_bad_rows not in ("error", "skip"):
        raise ValueError("on_bad_rows must be 'error' or 'skip'")
    path = Path(path)
    names, start, has_header = _read_header(path)
    columns = [_FILE_TO_LIB.get(n, n) for n in names]
    bad: list[int] = []
    pending: list[dict[str, np.ndarray]] = []
    n_pending = 0
    for chunk in _stream_numeric(path, names, start, 2 if has_header else 1, on_bad_rows, bad):
        cols = dict(zip(columns, chunk, strict=True))
        pending.append(cols)
        n_pending += len(chunk[0])
        while n_pending >= chunk_rows:
            merged = _concat(pending)
            yield {k: v[:chunk_rows] for k, v in merged.items()}
            rest = {k: v[chunk_rows:] for k, v in merged.items()}
            n_pending -= chunk_rows
            pending = [rest] if n_pending else []
    if n_pending:
        yield _concat(pending)
    if bad:
        msg = (
            f"{path}: skipped {len(bad)} malformed row(s) (first at line {bad[0]}"
            + (f", last at line {bad[-1]}" if len(bad) > 1 else "")
            + ")"
        )
        warnings.warn(msg, PartialInputWarning, stacklevel=2)


def read_log(path: str | os.PathLike, *, on_bad_rows: str = "error") -> dict[str, np.ndarray]:
    """Read a whole reference CSV log into float64 columns ``x y z angle intensity t``."""
    chunks = list(iter_log_chunks(path, chunk_rows=4_000_000, on_bad_rows=on_bad_rows))
    if not chunks:
        names, _, _ = _read_header(Path(path))
        return {_FILE_TO_LIB.get(n, n): np.empty(0) for n in names}
    return _concat(chunks)


def write_log(
    path: str | os.PathLike,
    columns: Mapping[str, np.ndarray] | Iterable[Mapping[str, np.ndarray]],
) -> int:
    """Write a reference CSV log atomically; return the number of rows written.

    `columns` is one dict of arrays ``x y z angle intensity t`` or an iterable of such dicts
    (chunks, for logs that do not fit in memory). Values are rounded to `LOG_DECIMALS`
    (1 µm, 1 nrad, 1 ns) and written in the shortest form that reads back to that value.
    """
    chunks: Iterable[Mapping[str, np.ndarray]] = [columns] if isinstance(columns, Mapping) else columns
    n = 0
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write((",".join(LOG_HEADER) + "\n").encode())
        opts = pacsv.WriteOptions(include_header=False, quoting_style="none")
        for chunk in chunks:
            missing = [c for c in LOG_COLUMNS if c not in chunk]
            if missing:
                raise ValueError(f"write_log: missing column(s) {missing}")
            arrays = []
            length = None
            for c in LOG_COLUMNS:
                a = np.asarray(chunk[c], dtype=np.float64).reshape(-1)
                if length is None:
                    length = len(a)
                elif len(a) != length:
                    raise ValueError(f"write_log: column {c!r} has {len(a)} rows, expected {length}")
                arrays.append(pa.array(np.round(a, LOG_DECIMALS[c])))
            if not length:
                continue
            table = pa.Table.from_arrays(arrays, names=list(LOG_HEADER))
            pacsv.write_csv(table, f, write_options=opts)
            n += length
    return n


# ----------------------------------------------------------------------------- internals


def _read_header(path: Path) -> tuple[list[str], int, bool]:
    """Return (column names in the file, byte offset of the first data row, has_header)."""
    try:
        with open(path, "rb") as f:
            first = f.readline(1 << 16)
    except OSError as exc:
        raise InputError(f"{path}: cannot read CSV log ({exc.strerror})") from exc
    if not first.strip():
        raise InputError(f"{path}: empty CSV log (line 1: expected header {','.join(LOG_HEADER)})")
    try:
        text = first.decode("utf-8-sig").strip()
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: line 1 is not text (not a CSV log?)") from exc
    names = [s.strip().strip('"').strip() for s in text.split(",")]
    if all(_is_number(s) for s in names):
        if len(names) != len(LOG_HEADER):
            raise InputError(
                f"{path}: line 1: no header and {len(names)} fields, expected {len(LOG_HEADER)} "
                f"({','.join(LOG_HEADER)})"
            )
        log.warning("%s: no header line; assuming columns %s", path, ",".join(LOG_HEADER))
        return list(LOG_HEADER), 0, False
    missing = [n for n in LOG_HEADER if n not in names]
    if missing:
        raise InputError(
            f"{path}: line 1: header {text[:120]!r} lacks column(s) {','.join(missing)} "
            f"(expected {','.join(LOG_HEADER)})"
        )
    if len(set(names)) != len(names):
        raise InputError(f"{path}: line 1: duplicate column names in header {text[:120]!r}")
    return names, len(first), True


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def _stream_numeric(
    path: Path, names: list[str], start: int, first_line: int, on_bad_rows: str, bad: list[int]
) -> Iterator[list[np.ndarray]]:
    """Yield lists of float64 column arrays; raise InputError (or record skips) on bad rows.

    pyarrow parses blocks in C++; when it rejects a block, the offending line is found by a
    short Python scan starting at the first row of that block, and (when skipping) parsing
    resumes just after it.
    """
    ncol = len(names)
    offset, line = start, first_line
    size = path.stat().st_size
    while offset < size:
        consumed = 0
        try:
            for cols in _arrow_segment(path, names, offset):
                arrays = [np.asarray(c, dtype=np.float64) for c in cols]
                finite = np.ones(len(arrays[0]), dtype=bool)
                for a in arrays:
                    finite &= np.isfinite(a)
                if not finite.all():
                    idx = np.flatnonzero(~finite)
                    if on_bad_rows == "error":
                        col = next(names[j] for j, a in enumerate(arrays) if not np.isfinite(a[idx[0]]))
                        bad_line, reason, *_ = _locate_bad_line(
                            path, offset, line, consumed + int(idx[0]), ncol
                        )
                        if bad_line != line + consumed + int(idx[0]):
                            reason = "non-finite value"
                        raise InputError(
                            f"{path}: line {line + consumed + int(idx[0])}: {reason} in column {col}"
                        )
                    bad.extend((line + consumed + idx).tolist())
                    arrays = [a[finite] for a in arrays]
                consumed += len(finite)
                if len(arrays[0]):
                    yield arrays
            return
        except _BadRow:
            pass
        bad_line, reason, good_start, bad_start, next_offset = _locate_bad_line(
            path, offset, line, consumed, ncol
        )
        if bad_line is None:  # pyarrow failed but every line parses: report the block start
            raise InputError(f"{path}: line {line + consumed}: malformed CSV ({reason})")
        if on_bad_rows == "error":
            raise InputError(f"{path}: line {bad_line}: {reason}")
        bad.append(bad_line)
        if bad_start > good_start:  # good rows of the rejected block, before the bad line
            with open(path, "rb") as f:
                f.seek(good_start)
                block = f.read(bad_start - good_start)
            try:
                table = pacsv.read_csv(
                    pa.BufferReader(block),
                    read_options=pacsv.ReadOptions(column_names=names),
                    convert_options=pacsv.ConvertOptions(column_types={n: pa.float64() for n in names}),
                )
            except (pa.ArrowInvalid, pa.ArrowTypeError) as exc:  # our row check and pyarrow disagree
                raise InputError(
                    f"{path}: lines {line + consumed}-{bad_line - 1}: malformed CSV ({exc})"
                ) from exc
            yield [np.asarray(table.column(i), dtype=np.float64) for i in range(ncol)]
        offset, line = next_offset, bad_line + 1


def _arrow_segment(path: Path, names: list[str], offset: int) -> Iterator[list[pa.Array]]:
    """Stream columns from byte `offset` of `path` with pyarrow; raise _BadRow on any parse error."""

    f = open(path, "rb")
    reader = None
    try:
        f.seek(offset)
        reader = pacsv.open_csv(
            f,
            read_options=pacsv.ReadOptions(column_names=names, block_size=1 << 20),
            parse_options=pacsv.ParseOptions(ignore_empty_lines=False, newlines_in_values=False),
            convert_options=pacsv.ConvertOptions(
                column_types={n: pa.float64() for n in names},
                strings_can_be_null=False,
                quoted_strings_can_be_null=False,
            ),
        )
        while True:
            try:
                batch = reader.read_next_batch()
            except StopIteration:
                return
            except (pa.ArrowInvalid, pa.ArrowTypeError) as exc:
                raise _BadRow(str(exc)) from exc
            if batch.num_rows:
                yield [batch.column(i) for i in range(len(names))]
    except (pa.ArrowInvalid, pa.ArrowTypeError) as exc:  # raised while opening (first block)
        raise _BadRow(str(exc)) from exc
    finally:
        if reader is not None:
            reader.close()
        f.close()


def _locate_bad_line(
    path: Path, offset: int, line: int, skip_rows: int, ncol: int
) -> tuple[int | None, str, int, int, int]:
    """Find the first unusable line at or after row `skip_rows` of the segment at `offset`.

    Returns (line number, reason, byte offset of row `skip_rows`, byte offset of the bad line,
    byte offset just after it).
    """
    with open(path, "rb") as f:
        f.seek(offset)
        pos = offset
        for raw in itertools.islice(f, skip_rows):
            pos += len(raw)
        good_start = pos
        lineno = line + skip_rows
        for raw in f:
            reason = _row_problem(raw, ncol)
            if reason:
                return lineno, reason, good_start, pos, pos + len(raw)
            pos += len(raw)
            lineno += 1
    return None, "unparseable block", good_start, pos, pos


def _row_problem(raw: bytes, ncol: int) -> str | None:
    """Why a CSV line is unusable, or None if it is a good row."""
    try:
        text = raw.decode("utf-8").rstrip("\r\n")
    except UnicodeDecodeError:
        return "not UTF-8 text"
    if not text.strip():
        return "empty line (missing values)"
    fields = text.split(",")
    if len(fields) != ncol:
        return f"expected {ncol} fields, found {len(fields)}"
    for j, s in enumerate(fields):
        s = s.strip().strip('"')
        if not _NUMBER.match(s):  # what pyarrow's float parser accepts (no "1_0", no hex)
            return f"field {j + 1} is not a number ({s[:40]!r})"
        v = float(s)
        if not math.isfinite(v):
            return f"non-finite value {s[:40]!r} (field {j + 1})"
    return None


def _concat(chunks: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    if len(chunks) == 1:
        return dict(chunks[0])
    return {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]}


__all__ = ["LOG_COLUMNS", "LOG_DECIMALS", "LOG_HEADER", "iter_log_chunks", "read_log", "write_log"]
