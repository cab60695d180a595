"""Text clouds (.xyz .txt .csv): whitespace, comma or semicolon separated, optional header line."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.csv as pacsv

from toolkit.errors import InputError
from toolkit.io.clouds.base import Cloud, cloud_from_columns, concat_clouds, flatten_fields, is_float

log = logging.getLogger(__name__)


def _text_layout(path: Path) -> tuple[list[str], str, int, int]:
    """(column names, separator, bytes of header, number of header lines) of a text cloud."""
    with open(path, "rb") as f:
        first = b""
        header_bytes, header_lines = 0, 0
        while True:
            raw = f.readline(1 << 16)
            if not raw:
                raise InputError(f"{path}: no data lines in text cloud")
            if raw.strip() and not raw.lstrip().startswith((b"//", b"#")) or _is_named_header(raw):
                first = raw
                break
            header_bytes += len(raw)
            header_lines += 1
        second = f.readline(1 << 16)
    try:
        text = first.decode("utf-8-sig").strip()
    except UnicodeDecodeError:
        raise InputError(f"{path}: line {header_lines + 1}: not text") from None
    sep = "," if "," in text else (";" if ";" in text else None)
    tokens = [s.strip().strip('"') for s in (text.split(sep) if sep else text.split())]
    numeric = all(is_float(s) for s in tokens)
    if numeric:
        names = tokens
        ncol = len(names)
        if ncol < 3:
            raise InputError(f"{path}: line {header_lines + 1}: {ncol} columns, need at least x y z")
        names = ["x", "y", "z"] + (["intensity"] if ncol == 4 else [f"field{j}" for j in range(3, ncol)])
        return names, sep or " ", header_bytes, header_lines
    names = [t.lstrip("/#").strip() for t in tokens]
    names = [t for t in names if t]
    if len(names) < 3:
        raise InputError(f"{path}: header {text[:80]!r} names fewer than 3 columns")
    if not second.strip():
        log.info("%s: header only, no points", path)
    return names, sep or " ", header_bytes + len(first), header_lines + 1


def _is_named_header(raw: bytes) -> bool:
    s = raw.strip().lstrip(b"/#").strip().lower()
    return s.startswith((b"x,", b"x ", b"x;", b"x\t"))


def iter_chunks(path: Path, chunk: int) -> Iterator[Cloud]:
    names, sep, start, nheader = _text_layout(path)
    lower = [n.lower() for n in names]
    for c in ("x", "y", "z"):
        if c not in lower:
            raise InputError(f"{path}: text cloud has no {c!r} column (columns: {', '.join(names)})")
    with open(path, "rb") as f:
        f.seek(start)
        reader = pd.read_csv(
            f,
            sep=r"\s+" if sep == " " else sep,
            header=None,
            names=names,
            chunksize=chunk,
            skip_blank_lines=True,
            engine="c",
            dtype=np.float64,
        )
        row0 = 0
        scanned = False
        try:
            for df in reader:
                cols = {k: df[k].to_numpy() for k in names}
                if not scanned and any(np.isnan(v).any() for v in cols.values()):
                    # pandas pads short rows with NaN: tell them from literal "nan" values
                    scanned = True
                    line = _first_bad_text_line(path, start, nheader, len(names), sep)
                    if line is not None:
                        raise InputError(f"{path}: line {line}: expected {len(names)} numeric fields")
                c = cloud_from_columns(cols, path)
                row0 += len(df)
                yield c
        except (ValueError, pd.errors.ParserError) as exc:
            line = _first_bad_text_line(path, start, nheader, len(names), sep)
            where = f"line {line}" if line else f"after data row {row0}"
            raise InputError(
                f"{path}: {where}: malformed text cloud ({str(exc).splitlines()[0][:120]})"
            ) from exc


def _first_bad_text_line(path: Path, start: int, nheader: int, ncol: int, sep: str) -> int | None:
    with open(path, "rb") as f:
        f.seek(start)
        for i, raw in enumerate(f):
            s = raw.decode("utf-8", "replace").strip()
            if not s:
                continue
            toks = s.split(sep) if sep != " " else s.split()
            if len(toks) != ncol or not all(is_float(t.strip()) for t in toks):
                return nheader + 1 + i
    return None


def read(path: Path) -> Cloud:
    parts = list(iter_chunks(path, 2_000_000))
    if not parts:
        names, *_ = _text_layout(path)
        return Cloud(np.empty((0, 3)), {n: np.empty(0) for n in names if n.lower() not in ("x", "y", "z")})
    return concat_clouds(parts)


def write(path: Path, xyz: np.ndarray, fields: dict[str, np.ndarray], ext: str) -> None:
    flat = flatten_fields(fields)
    cols = {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2], **flat}
    for k, v in flat.items():
        if v.dtype.kind not in "fiub":
            raise ValueError(f"cannot write a {v.dtype} field {k!r} to a text cloud")
    sep = "," if ext == ".csv" else " "
    for k in cols:
        if sep in k:
            raise ValueError(f"column name {k!r} contains the separator")
    table = pa.table(
        {
            k: (np.asarray(v).astype(np.uint8) if np.asarray(v).dtype == np.bool_ else v)
            for k, v in cols.items()
        }
    )
    with open(path, "wb") as f:
        f.write((sep.join(cols) + "\n").encode())
        pacsv.write_csv(
            table,
            f,
            write_options=pacsv.WriteOptions(include_header=False, delimiter=sep, quoting_style="none"),
        )
