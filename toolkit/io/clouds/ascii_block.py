"""Whitespace-separated numeric rows after a header (ASCII PCD and PLY data), through pandas.

pandas is imported on the first ASCII block only: binary PCD and PLY files, the common case,
are read without it (~0.5 s of imports).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from toolkit.errors import InputError
from toolkit.io.clouds.base import MIN_ASCII_BYTES_PER_VALUE, check_claim, is_float


def parse_numeric_block(
    path: Path, offset: int, first_line: int, n: int, ncols: int, what: str
) -> np.ndarray:
    """Parse `n` whitespace-separated rows of `ncols` numbers starting at byte `offset`.

    Blank lines are skipped; anything else that is not `ncols` numbers raises InputError with
    the line number (`first_line` is the number of the line at `offset`).
    """
    check_claim(path, f"{what} data of {n} rows x {ncols} values", n * ncols * MIN_ASCII_BYTES_PER_VALUE,
                path.stat().st_size - offset, offset)  # fmt: skip
    with open(path, "rb") as f:
        f.seek(offset)
        text = f.read()
    if n == 0:
        return np.empty((0, ncols))
    import pandas as pd

    try:
        df = pd.read_csv(io.BytesIO(text), sep=r"\s+", header=None, nrows=n, dtype=np.float64, engine="c")
        ok = df.shape == (n, ncols)
    except (ValueError, pd.errors.ParserError, pd.errors.EmptyDataError):
        ok, df = False, None
    if ok:
        arr = df.to_numpy()
        nan_rows = np.flatnonzero(np.isnan(arr).any(axis=1))
        if not len(nan_rows):
            return arr
        # pandas pads short rows with NaN: only the rows with a NaN are told from literal "nan"
        # values (PCL's invalid points), not every token of the file
        line, start, end = _nonblank_lines(text)
        for r in nan_rows:
            _check_row(path, first_line + int(line[r]), text[start[r] : end[r]], ncols)
        return arr
    count = 0
    for i, raw in enumerate(text.split(b"\n")):
        if not raw.split():
            continue
        if count == n:
            break
        _check_row(path, first_line + i, raw, ncols)
        count += 1
    raise InputError(f"{path}: truncated {what}: header says {n} rows, found {count}")


def _check_row(path: Path, lineno: int, raw: bytes, ncols: int) -> None:
    toks = raw.split()
    if len(toks) != ncols:
        raise InputError(f"{path}: line {lineno}: expected {ncols} values, found {len(toks)}")
    for t in toks:
        if not is_float(t.decode("utf-8", "replace")):
            raise InputError(f"{path}: line {lineno}: not a number ({t[:30].decode('utf-8', 'replace')!r})")


def _nonblank_lines(text: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(index, start, end) of the lines of `text` that hold a non-whitespace byte, in order."""
    b = np.frombuffer(text, dtype=np.uint8)
    newline = np.flatnonzero(b == 10)
    start = np.r_[0, newline + 1]
    end = np.r_[newline, len(b)]
    solid = ~np.isin(b, np.frombuffer(b" \t\r\n\x0b\x0c", dtype=np.uint8))  # bytes.split()'s whitespace
    keep = start < end  # empty lines: nothing to look at (and reduceat needs indices < len(b))
    any_solid = np.zeros(len(start), dtype=bool)
    any_solid[keep] = np.logical_or.reduceat(solid, start[keep])  # spans end in non-solid newlines
    idx = np.flatnonzero(any_solid)
    return idx, start[idx], end[idx]
