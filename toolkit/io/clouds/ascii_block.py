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
        if not np.isnan(arr).any():
            return arr
        # pandas pads short rows with NaN: tell them from literal "nan" values below
    count = 0
    for i, raw in enumerate(text.split(b"\n")):
        toks = raw.split()
        if not toks:
            continue
        if count == n:
            break
        if len(toks) != ncols:
            raise InputError(f"{path}: line {first_line + i}: expected {ncols} values, found {len(toks)}")
        for t in toks:
            if not is_float(t.decode("utf-8", "replace")):
                raise InputError(
                    f"{path}: line {first_line + i}: not a number ({t[:30].decode('utf-8', 'replace')!r})"
                )
        count += 1
    if ok and count == n:
        return arr
    raise InputError(f"{path}: truncated {what}: header says {n} rows, found {count}")
